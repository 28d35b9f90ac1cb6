"""rgx.recording.rosbag: a recording exported as a ROS 2 bag, read back with rosbags' own reader.

The recording comes from a short simulated run (:func:`rgx.evaluation.simrun.run_once`) on a
map with a non-zero origin and an odd size; the expected values are read from the MCAP file
independently of the exporter (the occupancy bytes are picked out of the Grid by the
field's own offset and stride).
"""

from __future__ import annotations

import json
import math
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import foxglove
import numpy as np
import pytest
import yaml
from foxglove.channels import GridChannel, LogChannel, PoseInFrameChannel
from foxglove.messages import Log, LogLevel, Pose, PoseInFrame, Quaternion, Timestamp, Vector3
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from rosbags.interfaces import QosDurability, QosHistory, QosReliability
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from rgx.algo.grid import FREE, OCCUPIED, UNKNOWN, OccupancyGrid
from rgx.evaluation.simrun import RunSpec, run_once
from rgx.maps import builtin_map, save_map, start_pose_comment
from rgx.recording.channels import TOPIC_MAP, map_grid_message, ns, path_topic, pose_topic
from rgx.recording.live import open_recording
from rgx.recording.rosbag import (
    BAG_VERSION,
    RosExportStats,
    export_rosbag,
    ros_path_topic,
    ros_pose_topic,
)

TYPESTORE = get_typestore(Stores.ROS2_HUMBLE)
ORIGIN = (-4.25, 3.5, 0.0)
ROBOTS = ("r1", "r2")


# -- the recording, read independently ------------------------------------------------------


@dataclass
class Source:
    """What the MCAP recording holds on the exported channels, by recording topic."""

    log_times: dict[str, list[int]] = field(default_factory=lambda: defaultdict(list))
    messages: dict[str, list[Any]] = field(default_factory=lambda: defaultdict(list))
    summary_counts: dict[str, int] = field(default_factory=dict)


def _occupancy(grid_msg: Any) -> np.ndarray:
    """The Grid's ``occupancy`` field as an int8 (rows, cols) array."""
    (occ,) = [f for f in grid_msg.fields if f.name == "occupancy"]
    raw = np.frombuffer(grid_msg.data, dtype=np.uint8)
    rows = len(raw) // grid_msg.row_stride
    cols, step = grid_msg.column_count, grid_msg.cell_stride
    out = np.empty((rows, cols), dtype=np.uint8)
    for r in range(rows):
        row = raw[r * grid_msg.row_stride : (r + 1) * grid_msg.row_stride]
        out[r] = row[occ.offset : occ.offset + cols * step : step]
    return out.view(np.int8)


def _read_source(path: Path) -> Source:
    exported = {TOPIC_MAP} | {pose_topic(r) for r in ROBOTS} | {path_topic(r) for r in ROBOTS}
    src = Source()
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        for cid, count in summary.statistics.channel_message_counts.items():
            src.summary_counts[summary.channels[cid].topic] = count
        for _, channel, message, decoded in reader.iter_decoded_messages(topics=exported):
            src.log_times[channel.topic].append(message.log_time)
            src.messages[channel.topic].append(decoded)
    return src


@dataclass
class Bag:
    stats: RosExportStats
    types: dict[str, str]
    connections: dict[str, Any]
    times: dict[str, list[int]]
    messages: dict[str, list[Any]]
    metadata: dict[str, Any]


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, OccupancyGrid]:
    """A short run on the 'empty' map cut to an odd size and moved to a non-zero origin."""
    folder = tmp_path_factory.mktemp("run")
    bm = builtin_map("empty")
    grid = OccupancyGrid(np.ascontiguousarray(bm.grid.data[:121, :203]), 0.1, ORIGIN)
    poses = [(x + ORIGIN[0], y + ORIGIN[1], yaw) for x, y, yaw in bm.start_poses]
    yaml_path = save_map(grid, folder / "map.yaml", comments=map(start_pose_comment, poses))
    spec = RunSpec(
        method="rgx",
        map_name=str(yaml_path),
        robots=len(ROBOTS),
        seed=0,
        compute_time="ignored",
        time_cap_s=12.0,
    )
    recording = folder / "run.mcap"
    result = run_once(spec, record=recording)
    return recording, result.final_map


@pytest.fixture(scope="module")
def source(run: tuple[Path, OccupancyGrid]) -> Source:
    return _read_source(run[0])


@pytest.fixture(scope="module")
def bag(run: tuple[Path, OccupancyGrid], tmp_path_factory: pytest.TempPathFactory) -> Bag:
    out = tmp_path_factory.mktemp("export") / "run_bag"
    stats = export_rosbag(run[0], out)
    times: dict[str, list[int]] = defaultdict(list)
    messages: dict[str, list[Any]] = defaultdict(list)
    with Reader(out) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        connections = {c.topic: c for c in reader.connections}
        for conn, timestamp, raw in reader.messages():
            times[conn.topic].append(timestamp)
            messages[conn.topic].append(TYPESTORE.deserialize_cdr(raw, conn.msgtype))
    metadata = yaml.safe_load((out / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    return Bag(stats, types, connections, times, messages, metadata)


def _ros_topic(recording_topic: str) -> str:
    if recording_topic == TOPIC_MAP:
        return TOPIC_MAP
    for r in ROBOTS:
        if recording_topic == pose_topic(r):
            return ros_pose_topic(r)
        if recording_topic == path_topic(r):
            return ros_path_topic(r)
    raise AssertionError(recording_topic)


def _ns(stamp: Any) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


# -- the exported bag -----------------------------------------------------------------------


def test_topics_and_types(bag: Bag) -> None:
    expected = {TOPIC_MAP: "nav_msgs/msg/OccupancyGrid"}
    for r in ROBOTS:
        expected[ros_pose_topic(r)] = "geometry_msgs/msg/PoseStamped"
        expected[ros_path_topic(r)] = "nav_msgs/msg/Path"
    assert bag.types == expected
    assert bag.stats.path.name == "run_bag"
    assert bag.metadata["version"] == BAG_VERSION == 8
    assert bag.metadata["storage_identifier"] == "mcap"
    assert bag.metadata["relative_file_paths"] == ["run_bag.mcap"]
    assert (bag.stats.path / "run_bag.mcap").is_file()
    assert not [p for p in bag.stats.path.parent.iterdir() if p.name != "run_bag"]


def test_message_counts_equal_the_recordings(bag: Bag, source: Source) -> None:
    expected = {_ros_topic(t): len(v) for t, v in source.messages.items()}
    assert all(n > 0 for n in expected.values())
    assert expected == {_ros_topic(t): source.summary_counts[t] for t in source.messages}
    assert bag.stats.messages == expected
    assert {t: len(v) for t, v in bag.times.items()} == expected
    listed = {
        x["topic_metadata"]["name"]: x["message_count"]
        for x in bag.metadata["topics_with_message_count"]
    }
    assert listed == expected


def test_stamps_are_the_recordings_log_times(bag: Bag, source: Source) -> None:
    for topic, log_times in source.log_times.items():
        ros = _ros_topic(topic)
        assert bag.times[ros] == log_times, ros
        assert [_ns(m.header.stamp) for m in bag.messages[ros]] == log_times, ros
        assert {m.header.frame_id for m in bag.messages[ros]} == {"map"}
    for r in ROBOTS:
        for msg in bag.messages[ros_path_topic(r)]:
            assert {_ns(p.header.stamp) for p in msg.poses} == {_ns(msg.header.stamp)}
            assert {p.header.frame_id for p in msg.poses} == {"map"}


def test_last_map_is_the_recordings_last_map(
    bag: Bag, source: Source, run: tuple[Path, OccupancyGrid]
) -> None:
    last_grid = source.messages[TOPIC_MAP][-1]
    occupancy = _occupancy(last_grid)
    last = bag.messages[TOPIC_MAP][-1]
    assert last.data.dtype == np.int8
    assert (last.info.height, last.info.width) == occupancy.shape == (121, 203)
    np.testing.assert_array_equal(last.data.reshape(occupancy.shape), occupancy)
    # ... and that is the run's final map, row 0 the lowest y as in ROS
    final_map = run[1]
    np.testing.assert_array_equal(last.data.reshape(final_map.shape), final_map.data)
    assert set(np.unique(last.data)) == {UNKNOWN, FREE, OCCUPIED}
    assert last.info.resolution == pytest.approx(0.1)
    origin = last.info.origin
    assert (origin.position.x, origin.position.y, origin.position.z) == (*ORIGIN[:2], 0.0)
    q = origin.orientation
    assert (q.x, q.y, q.z, q.w) == (0.0, 0.0, 0.0, 1.0)
    assert last.info.map_load_time == last.header.stamp
    for msg, grid in zip(bag.messages[TOPIC_MAP], source.messages[TOPIC_MAP], strict=True):
        np.testing.assert_array_equal(msg.data.reshape(-1), _occupancy(grid).reshape(-1))


def _xyz_quat(pose: Any) -> tuple[float, ...]:
    p, q = pose.position, pose.orientation
    return (p.x, p.y, p.z, q.x, q.y, q.z, q.w)


def test_poses_and_paths_equal_the_recordings(bag: Bag, source: Source) -> None:
    for r in ROBOTS:
        recorded = [_xyz_quat(m.pose) for m in source.messages[pose_topic(r)]]
        exported = [_xyz_quat(m.pose) for m in bag.messages[ros_pose_topic(r)]]
        assert exported == recorded
        assert len({x[:2] for x in exported}) > 1  # the robot moved
        recorded_paths = [[_xyz_quat(p) for p in m.poses] for m in source.messages[path_topic(r)]]
        exported_paths = [
            [_xyz_quat(p.pose) for p in m.poses] for m in bag.messages[ros_path_topic(r)]
        ]
        assert exported_paths == recorded_paths


def test_map_is_offered_transient_local_and_reliable(bag: Bag) -> None:
    (qos,) = bag.connections[TOPIC_MAP].ext.offered_qos_profiles
    assert qos.durability == QosDurability.TRANSIENT_LOCAL
    assert qos.reliability == QosReliability.RELIABLE
    assert (qos.history, qos.depth) == (QosHistory.KEEP_LAST, 1)
    for r in ROBOTS:
        (robot_qos,) = bag.connections[ros_pose_topic(r)].ext.offered_qos_profiles
        assert robot_qos.durability == QosDurability.VOLATILE
    # As rosbag2 (Humble, Jazzy) reads it: metadata version 8, offered_qos_profiles a YAML
    # string holding a list of profiles with the rmw enums as integers.
    (entry,) = [
        x["topic_metadata"]
        for x in bag.metadata["topics_with_message_count"]
        if x["topic_metadata"]["name"] == TOPIC_MAP
    ]
    assert isinstance(entry["offered_qos_profiles"], str)
    (profile,) = yaml.safe_load(entry["offered_qos_profiles"])
    assert profile["durability"] == 1  # RMW_QOS_POLICY_DURABILITY_TRANSIENT_LOCAL
    assert profile["reliability"] == 1  # RMW_QOS_POLICY_RELIABILITY_RELIABLE
    assert (profile["history"], profile["depth"]) == (1, 1)  # KEEP_LAST, 1
    assert profile["deadline"] == {"sec": 0, "nsec": 0}
    assert profile["avoid_ros_namespace_conventions"] is False
    # The MCAP storage plugin reads the same string from the channel's metadata.
    with (bag.stats.path / "run_bag.mcap").open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    (channel,) = [c for c in summary.channels.values() if c.topic == TOPIC_MAP]
    assert channel.message_encoding == "cdr"
    assert channel.metadata["offered_qos_profiles"] == entry["offered_qos_profiles"]


# -- hand-made recordings ---------------------------------------------------------------------


def _write_recording(path: Path, write: Any) -> Path:
    context = foxglove.Context()
    with open_recording(path, context):
        write(context)
    return path


def _stamp(t: float) -> Timestamp:
    n = ns(t)
    return Timestamp(n // 1_000_000_000, n % 1_000_000_000)


def test_grid_geometry_with_yaw_and_odd_size(tmp_path: Path) -> None:
    rng = np.random.default_rng(5)
    data = rng.choice(np.array([FREE, OCCUPIED, UNKNOWN], dtype=np.int8), size=(7, 13))
    yaw = 0.7
    grid = OccupancyGrid(data, 0.25, (1.5, -2.75, yaw))

    def write(context: foxglove.Context) -> None:
        channel = GridChannel(TOPIC_MAP, context=context)
        channel.log(map_grid_message(grid, 3.25), log_time=ns(3.25))
        poses = PoseInFrameChannel(pose_topic("scout_2"), context=context)
        pose = Pose(
            position=Vector3(x=1.0, y=2.0, z=0.0),
            orientation=Quaternion(x=0.0, y=0.0, z=math.sin(0.2), w=math.cos(0.2)),
        )
        poses.log(PoseInFrame(timestamp=_stamp(4.5), frame_id="map", pose=pose), log_time=ns(4.5))

    recording = _write_recording(tmp_path / "rec.mcap", write)
    stats = export_rosbag(recording, tmp_path / "bag")
    assert stats == RosExportStats({TOPIC_MAP: 1, "/scout_2/pose": 1}, tmp_path / "bag")
    with Reader(tmp_path / "bag") as reader:
        got = {
            c.topic: (t, TYPESTORE.deserialize_cdr(raw, c.msgtype))
            for c, t, raw in reader.messages()
        }
    t, msg = got[TOPIC_MAP]
    assert t == _ns(msg.header.stamp) == 3_250_000_000
    np.testing.assert_array_equal(msg.data.reshape(msg.info.height, msg.info.width), data)
    assert msg.info.resolution == 0.25
    o = msg.info.origin
    assert (o.position.x, o.position.y) == (1.5, -2.75)
    assert 2 * math.atan2(o.orientation.z, o.orientation.w) == pytest.approx(yaw)
    t, pose_msg = got["/scout_2/pose"]
    assert t == _ns(pose_msg.header.stamp) == 4_500_000_000
    assert _xyz_quat(pose_msg.pose) == (1.0, 2.0, 0.0, 0.0, 0.0, math.sin(0.2), math.cos(0.2))


# -- refusals -------------------------------------------------------------------------------


def _one_line(exc: pytest.ExceptionInfo[BaseException]) -> str:
    text = str(exc.value)
    assert text and "\n" not in text
    return text


def test_missing_recording(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError) as exc:
        export_rosbag(tmp_path / "nope.mcap", tmp_path / "bag")
    assert "nope.mcap" in _one_line(exc)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    "content",
    [b"", b"not an MCAP file at all", b"\x89MCAP0\r\n", b"\x89MCAP0\r\n" + b"\xff" * 64],
    ids=["empty", "text", "magic-only", "garbage-after-magic"],
)
def test_garbage_recording(tmp_path: Path, content: bytes) -> None:
    recording = tmp_path / "bad.mcap"
    recording.write_bytes(content)
    with pytest.raises(ValueError, match="not a readable MCAP file") as exc:
        export_rosbag(recording, tmp_path / "bag")
    assert "bad.mcap" in _one_line(exc)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.mcap"]  # nothing left behind


def test_truncated_recording(tmp_path: Path, run: tuple[Path, OccupancyGrid]) -> None:
    whole = run[0].read_bytes()
    recording = tmp_path / "cut.mcap"
    recording.write_bytes(whole[: len(whole) // 2])
    with pytest.raises(ValueError, match="not a readable MCAP file") as exc:
        export_rosbag(recording, tmp_path / "bag")
    _one_line(exc)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cut.mcap"]


def test_recording_is_a_folder(tmp_path: Path) -> None:
    (tmp_path / "rec.mcap").mkdir()
    with pytest.raises(ValueError, match="not a file") as exc:
        export_rosbag(tmp_path / "rec.mcap", tmp_path / "bag")
    _one_line(exc)


def test_refuses_to_overwrite(tmp_path: Path, run: tuple[Path, OccupancyGrid]) -> None:
    out = tmp_path / "bag"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    with pytest.raises(FileExistsError, match="exists") as exc:
        export_rosbag(run[0], out)
    assert str(out) in _one_line(exc)
    assert [p.name for p in out.iterdir()] == ["keep.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bag"]
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(FileExistsError):
        export_rosbag(run[0], empty)
    a_file = tmp_path / "file"
    a_file.write_text("x")
    with pytest.raises(FileExistsError):
        export_rosbag(run[0], a_file)


def test_missing_output_folder(tmp_path: Path, run: tuple[Path, OccupancyGrid]) -> None:
    with pytest.raises(FileNotFoundError, match="does not exist") as exc:
        export_rosbag(run[0], tmp_path / "no" / "bag")
    _one_line(exc)
    assert list(tmp_path.iterdir()) == []


def test_recording_without_map_or_robots(tmp_path: Path) -> None:
    def write(context: foxglove.Context) -> None:
        log = LogChannel("/log", context=context)
        log.log(Log(timestamp=_stamp(1.0), level=LogLevel.Info, message="hi", name="x"))

    recording = _write_recording(tmp_path / "rec.mcap", write)
    with pytest.raises(ValueError, match="no /map, robot pose or path messages") as exc:
        export_rosbag(recording, tmp_path / "bag")
    _one_line(exc)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rec.mcap"]


def test_map_channel_with_another_schema(tmp_path: Path) -> None:
    def write(context: foxglove.Context) -> None:
        channel = foxglove.Channel(
            TOPIC_MAP,
            schema=foxglove.Schema(name="other.Map", encoding="jsonschema", data=b"{}"),
            message_encoding="json",
            context=context,
        )
        channel.log(json.dumps({"cells": []}).encode(), log_time=0)

    recording = _write_recording(tmp_path / "rec.mcap", write)
    with pytest.raises(ValueError, match=r"schema other\.Map, expected foxglove\.Grid") as exc:
        export_rosbag(recording, tmp_path / "bag")
    _one_line(exc)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rec.mcap"]


def test_robot_name_that_is_no_ros_name(tmp_path: Path) -> None:
    def write(context: foxglove.Context) -> None:
        channel = PoseInFrameChannel(pose_topic("Bad-Name"), context=context)
        channel.log(PoseInFrame(timestamp=_stamp(0.0), frame_id="map", pose=Pose()), log_time=0)

    recording = _write_recording(tmp_path / "rec.mcap", write)
    with pytest.raises(ValueError, match="cannot be used in a ROS topic name") as exc:
        export_rosbag(recording, tmp_path / "bag")
    _one_line(exc)
