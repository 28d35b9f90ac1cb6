"""Recordings: what a Recorder writes is what the team said, read back with the mcap packages."""

from __future__ import annotations

import base64
import itertools
import json
import os
import socket
import struct
from collections import Counter, defaultdict
from pathlib import Path
from typing import Any

import foxglove
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from rgx.algo.grid import OccupancyGrid
from rgx.evaluation.simrun import RunSpec, TeamRun, make_arena
from rgx.node.serving import forward_logs
from rgx.protocol import (
    GridPayload,
    Keys,
    MapUpdate,
    MaskPayload,
    Message,
    NavGoal,
    Pose,
    Subtask,
    encode,
)
from rgx.recording.channels import (
    MAP_COLOURS,
    MAP_TILE_PREFIX,
    METADATA_NAME,
    REGION_TILE_PREFIX,
    TOPIC_GOALS,
    TOPIC_LOG,
    TOPIC_MAP,
    TOPIC_MAP_TILES,
    TOPIC_REGION_TILES,
    TOPIC_REGIONS,
    TOPIC_STATS,
    TOPIC_SUBTASKS,
    cell_states,
    changed_tiles,
    outline_segments,
    path_topic,
    pose_topic,
    rectangles,
    robot_colour,
    tile_entities,
    tile_from_entity,
)
from rgx.recording.live import RecordSession, open_recording
from rgx.recording.reader import RecordingError, RecordingReader, read_recording, recording_counts
from rgx.recording.recorder import Recorder
from rgx.transport.bus import Sample


def read_all(path: Path) -> tuple[dict[str, int], list[tuple[str, int, Any]]]:
    """Messages per topic (the file's summary) and every (topic, log time, decoded
    message), in log-time order."""
    messages = [(m.topic, m.log_time_ns, m.message) for m in read_recording(path)]
    return recording_counts(path), messages


def schema_names(path: Path) -> dict[str, str]:
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    return {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}


class Tap:
    """What the run sent, as a bus listener would have seen it."""

    def __init__(self, recorder: Recorder) -> None:
        self.recorder = recorder
        self.counts: Counter[str] = Counter()
        self.subtasks: dict[str, Subtask] = {}
        """The latest subtask of each robot."""
        self.all_subtasks: list[Subtask] = []
        self.goals = 0
        self.last_maps: dict[str, MapUpdate] = {}
        self.poses: dict[str, list[Pose]] = defaultdict(list)

    def __call__(self, key: str, msg: Message) -> None:
        self.counts[type(msg).__name__] += 1
        if isinstance(msg, Subtask):
            self.all_subtasks.append(msg)
            latest = self.subtasks.get(msg.robot)
            if latest is None or msg.subtask_id > latest.subtask_id:
                self.subtasks[msg.robot] = msg
        elif isinstance(msg, NavGoal):
            self.goals += 1
        elif isinstance(msg, MapUpdate):
            self.last_maps[msg.source] = msg
        elif isinstance(msg, Pose):
            self.poses[msg.robot].append(msg)
        self.recorder.feed(key, msg)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """A two-robot benchmark run on the empty map, recorded with a tap on its messages."""
    path = tmp_path_factory.mktemp("rec") / "run.mcap"
    spec = RunSpec(method="rgx", map_name="empty", robots=2, seed=0, compute_time="ignored")
    arena = make_arena(spec)
    context = foxglove.Context()
    with open_recording(path, context):
        recorder = Recorder(context, robots=list(arena.starts), observable=arena.observable)
        tap = Tap(recorder)
        run = TeamRun(spec, arena, observer=tap)
        with forward_logs(
            lambda line: recorder.feed(Keys.log("center"), line),
            "center",
            lambda: run.t,
            ("rgx.center",),
        ):
            result = run.run()
        stats = recorder.finish()
    counts, messages = read_all(path)
    return {
        "path": path,
        "run": run,
        "result": result,
        "tap": tap,
        "stats": stats,
        "counts": counts,
        "messages": messages,
        "arena": arena,
        "recorder": recorder,
    }


def test_the_recording_has_every_channel_with_its_schema(recorded: dict[str, Any]) -> None:
    assert schema_names(recorded["path"]) == {
        TOPIC_MAP: "foxglove.Grid",
        TOPIC_REGIONS: "foxglove.Grid",
        TOPIC_MAP_TILES: "foxglove.SceneUpdate",
        TOPIC_REGION_TILES: "foxglove.SceneUpdate",
        TOPIC_SUBTASKS: "foxglove.SceneUpdate",
        TOPIC_GOALS: "foxglove.SceneUpdate",
        TOPIC_LOG: "foxglove.Log",
        TOPIC_STATS: "rgx.Stats",
        pose_topic("r1"): "foxglove.PoseInFrame",
        pose_topic("r2"): "foxglove.PoseInFrame",
        path_topic("r1"): "foxglove.PosesInFrame",
        path_topic("r2"): "foxglove.PosesInFrame",
    }


def test_message_counts_match_what_the_run_sent(recorded: dict[str, Any]) -> None:
    counts, tap, run = recorded["counts"], recorded["tap"], recorded["run"]
    assert counts == recorded["stats"].messages | {TOPIC_STATS: counts[TOPIC_STATS]}
    # Every pose the simulator published (10 Hz simulated: none is throttled away).
    for r in ("r1", "r2"):
        assert counts[pose_topic(r)] == len(tap.poses[r]) == run.sim.pose_rounds
    # One scene update per new subtask and per navigation goal.
    assert counts[TOPIC_SUBTASKS] == len({(m.robot, m.subtask_id) for m in tap.all_subtasks})
    assert counts[TOPIC_GOALS] == tap.goals > 0
    # The map's state at most once per simulated second, and at least once per 2 s of the
    # run; its tiles only when some changed; the whole map only as keyframes: the first,
    # the last, and as many in between as the byte budget allows.
    assert run.t / 2 <= counts[TOPIC_STATS] <= run.t + 2
    assert 1 <= counts[TOPIC_MAP_TILES] <= counts[TOPIC_STATS]
    cells = recorded["arena"].truth.data.size
    period = cells * 5 / recorded["recorder"].keyframe_bytes_per_s
    assert 2 <= counts[TOPIC_MAP] <= 2 + run.t / period
    assert 1 <= counts[TOPIC_REGIONS] <= 2 + run.t / period


def test_time_stamps_are_simulated_time(recorded: dict[str, Any]) -> None:
    run, messages = recorded["run"], recorded["messages"]
    end_ns = round(run.t * 1e9)
    last: dict[str, int] = {}
    for topic, log_time, msg in messages:
        assert 0 <= log_time <= end_ns, topic
        assert log_time >= last.get(topic, 0), f"{topic} goes back in time"
        last[topic] = log_time
        stamp = getattr(msg, "timestamp", None)
        if stamp is not None and topic not in (TOPIC_SUBTASKS, TOPIC_GOALS):
            assert stamp.seconds * 10**9 + stamp.nanos == log_time, topic
    poses = [(lt, m) for t, lt, m in messages if t == pose_topic("r1")]
    sent = recorded["tap"].poses["r1"]
    assert [lt for lt, _ in poses] == [round(p.t * 1e9) for p in sent]
    assert poses[-1][1].pose.position.x == pytest.approx(sent[-1].x)
    assert poses[-1][1].pose.position.y == pytest.approx(sent[-1].y)
    # The SDK's quaternion defaults to w=0; every pose must be a proper rotation.
    q = poses[-1][1].pose.orientation
    assert q.x**2 + q.y**2 + q.z**2 + q.w**2 == pytest.approx(1.0)


def test_the_last_map_is_the_union_of_what_the_robots_sent(recorded: dict[str, Any]) -> None:
    tap, messages = recorded["tap"], recorded["messages"]
    expected = None
    for msg in tap.last_maps.values():
        g = msg.grid.to_grid()
        expected = g if expected is None else expected.merged_with(g)
    assert expected is not None
    grid = [m for t, _, m in messages if t == TOPIC_MAP][-1]
    rows, cols = expected.shape
    assert (grid.column_count, grid.cell_stride, grid.row_stride) == (cols, 5, 5 * cols)
    assert [f.name for f in grid.fields] == ["red", "green", "blue", "alpha", "occupancy"]
    cells = np.frombuffer(grid.data, dtype=np.uint8).reshape(rows, cols, 5)
    occupancy = cells[..., 4].view(np.int8)
    np.testing.assert_array_equal(occupancy, expected.data)
    assert grid.cell_size.x == expected.resolution
    assert (grid.pose.position.x, grid.pose.position.y) == expected.origin[:2]
    stats = [m for t, _, m in messages if t == TOPIC_STATS][-1]
    assert stats["explored_share"] == pytest.approx(recorded["result"].record.coverage, abs=0.02)


def test_regions_show_each_robots_last_roi_in_its_colour(recorded: dict[str, Any]) -> None:
    tap, messages = recorded["tap"], recorded["messages"]
    grid = [m for t, _, m in messages if t == TOPIC_REGIONS][-1]
    rows = len(grid.data) // grid.row_stride
    cells = np.frombuffer(grid.data, dtype=np.uint8).reshape(rows, grid.column_count, 5)
    roi1, roi2 = (tap.subtasks[r].roi.to_mask() for r in ("r1", "r2"))
    assert roi1.any() or roi2.any()
    # Robots are painted in order: r2's ROI is on top where they overlap.
    np.testing.assert_array_equal(cells[..., 4] == 1, roi1 & ~roi2)
    np.testing.assert_array_equal(cells[..., 4] == 2, roi2)
    np.testing.assert_array_equal(cells[..., 3] > 0, roi1 | roi2)
    r, g, b = cells[roi2][0, :3]
    assert (r, g, b) == robot_colour("r2")


def rebuild(
    messages: list[tuple[str, int, Any]], topic: str, prefix: str, like: OccupancyGrid
) -> np.ndarray:
    """The values that the tiles on ``topic`` draw, applied in order (what a viewer that
    watched from the start shows); -1 where no tile came."""
    out = np.full(like.shape, -1, dtype=np.int16)
    for t, _, update in messages:
        if t != topic:
            continue
        if any(int(d.type) == 1 for d in update.deletions):
            out[:] = -1
        for entity in update.entities:
            if not entity.id.startswith(prefix):
                continue
            tile = tile_from_entity(entity, like.resolution)
            assert tile is not None, entity.id
            tile.paste(out, tile.first_cell(like.origin, like.resolution), fill=0)
    return out


def test_the_tiles_draw_the_same_map_and_regions_as_the_whole_grids(
    recorded: dict[str, Any],
) -> None:
    messages, truth = recorded["messages"], recorded["arena"].truth
    grid = [m for t, _, m in messages if t == TOPIC_MAP][-1]
    rows, cols = truth.shape
    occupancy = np.frombuffer(grid.data, np.uint8).reshape(rows, cols, 5)[..., 4].view(np.int8)
    states = np.select([occupancy == 0, occupancy == 100], [1, 2], 0)
    drawn = rebuild(messages, TOPIC_MAP_TILES, MAP_TILE_PREFIX, truth)
    np.testing.assert_array_equal(np.where(drawn < 0, 0, drawn), states)
    assert (drawn == 1).sum() > 1000, "the run saw free space"
    regions = [m for t, _, m in messages if t == TOPIC_REGIONS][-1]
    labels = np.frombuffer(regions.data, np.uint8).reshape(rows, cols, 5)[..., 4]
    drawn = rebuild(messages, TOPIC_REGION_TILES, REGION_TILE_PREFIX, truth)
    np.testing.assert_array_equal(np.where(drawn < 0, 0, drawn), labels)


def test_tile_bytes_follow_what_changed_not_the_map(recorded: dict[str, Any]) -> None:
    sizes = Counter[str]()
    for m in read_recording(recorded["path"], [TOPIC_MAP, TOPIC_MAP_TILES]):
        sizes[m.topic] += len(m.data)
    counts = recorded["counts"]
    # Each tile update is much smaller than a whole map, and all of them together cost
    # less than one whole map per keyframe.
    per_update = sizes[TOPIC_MAP_TILES] / counts[TOPIC_MAP_TILES]
    per_map = sizes[TOPIC_MAP] / counts[TOPIC_MAP]
    assert per_update < per_map / 20, (per_update, per_map)


@given(
    st.lists(
        st.tuples(
            st.integers(0, 149),
            st.integers(0, 139),
            st.integers(1, 80),
            st.integers(1, 80),
            st.sampled_from([-1, 0, 100]),
        ),
        min_size=1,
        max_size=8,
    ),
    st.floats(-3.0, 3.0),
)
@settings(max_examples=40, deadline=None)
def test_tiles_round_trip_any_sequence_of_changes(
    boxes: list[tuple[int, int, int, int, int]], yaw: float
) -> None:
    """Tiles sent as a map changes, decoded and pasted in order, give the map, whatever
    the changes and the map's rotation."""
    grid = OccupancyGrid(np.full((150, 140), -1, np.int8), 0.1, (3.0, -2.0, yaw))
    shown = np.zeros(grid.shape, np.int16)  # a viewer's scene: unknown until a tile comes
    old = None
    for r, c, h, w, v in boxes:
        data = grid.data.copy()
        data[r : r + h, c : c + w] = v
        grid = grid.with_data(data)
        values = cell_states(grid)
        tiles = changed_tiles(values, old)
        for entity in tile_entities(values, grid, tiles, MAP_COLOURS, MAP_TILE_PREFIX, 1.0):
            decoded = tile_from_entity(decode_entity(entity), grid.resolution)
            assert decoded is not None
            decoded.paste(shown, decoded.first_cell(grid.origin, grid.resolution))
        np.testing.assert_array_equal(shown, values)
        old = values


def decode_entity(entity: Any) -> Any:
    """A SceneEntity as a reader sees it: encoded in a SceneUpdate, decoded by mcap's
    protobuf decoder."""
    from foxglove.messages import SceneUpdate
    from mcap.records import Schema
    from mcap_protobuf.decoder import DecoderFactory

    schema = SceneUpdate.get_schema()
    decode = DecoderFactory().decoder_for(
        "protobuf", Schema(id=1, name=schema.name, encoding=schema.encoding, data=schema.data)
    )
    assert decode is not None
    return decode(SceneUpdate(entities=[entity]).encode()).entities[0]


def test_a_tile_says_which_cells_its_rectangles_cover() -> None:
    block = np.array([[0, 0, 1], [0, 0, 1], [2, 1, 1]], np.uint8)
    rects = rectangles(block)
    assert sorted(rects[0]) == [(0, 0, 2, 2)]
    assert sorted(rects[2]) == [(2, 0, 3, 1)]
    cover = np.zeros((3, 3), int)
    for r0, c0, r1, c1 in rects[1]:
        cover[r0:r1, c0:c1] += 1
    np.testing.assert_array_equal(cover, block == 1)  # each cell exactly once


def test_the_log_carries_the_centers_decisions(recorded: dict[str, Any]) -> None:
    lines = [m for t, _, m in recorded["messages"] if t == TOPIC_LOG]
    texts = [m.message for m in lines]
    history = recorded["run"].center.history
    assert any(t.startswith("plan 1:") for t in texts)
    assert sum(t.startswith("plan ") and "regions" in t for t in texts) == sum(
        1 for h in history if h.regions > 0
    )
    # The benchmark ends at its coverage goal, before the center would say "complete".
    assert any(t.startswith("replan trigger at t=0.0: start") for t in texts)
    assert all(m.name == "center:rgx.center" for m in lines)


def test_outline_of_a_rectangle_is_its_four_sides() -> None:
    mask = np.zeros((5, 6), dtype=bool)
    mask[1:3, 2:5] = True  # 2 rows x 3 cols
    grid = OccupancyGrid(np.zeros((5, 6), np.int8), 0.5, (10.0, 20.0, 0.0))
    segs = outline_segments(mask, grid)
    assert segs.shape == (4, 2, 2)
    lengths = np.linalg.norm(segs[:, 1] - segs[:, 0], axis=1)
    assert sorted(lengths.tolist()) == [1.0, 1.0, 1.5, 1.5]
    assert segs[..., 0].min() == 11.0 and segs[..., 0].max() == 12.5
    assert segs[..., 1].min() == 20.5 and segs[..., 1].max() == 21.5
    # An L shape: six sides, perimeter 12 cell edges.
    mask[3, 2] = True
    segs = outline_segments(mask, grid)
    assert len(segs) == 6
    assert np.linalg.norm(segs[:, 1] - segs[:, 0], axis=1).sum() == pytest.approx(12 * 0.5)


def test_garbage_on_the_bus_is_dropped_and_counted(tmp_path: Path) -> None:
    context = foxglove.Context()
    with open_recording(tmp_path / "g.mcap", context):
        rec = Recorder(context)
        rec.feed_sample(Sample("pose/r1", b"\x00garbage"))
        rec.feed_sample(Sample("subtask/r1", encode(Pose(robot="r1", seq=0, t=0, x=0, y=0,
                                                         yaw=0, odometry_m=0))))  # fmt: skip
        rec.feed_sample(Sample("pose/r2", encode(Pose(robot="r1", seq=0, t=0, x=0, y=0, yaw=0,
                                                      odometry_m=0))))  # fmt: skip
        rec.feed_sample(Sample("nav/result/r1", b"ignored: not recorded"))
        rec.finish()
    # bad bytes, a pose on a subtask key, and r1's pose on r2's key: each dropped and counted
    # (maps come whole through feed(): their tiles are rebuilt by the caller's MapLink)
    assert rec.drops.total == 3
    assert rec.stats.messages == {}


def test_a_recording_is_never_left_half_written(tmp_path: Path) -> None:
    path = tmp_path / "x.mcap"

    def failing_team() -> None:
        context = foxglove.Context()
        with open_recording(path, context):
            rec = Recorder(context, robots=["r1"])
            grid = OccupancyGrid(np.zeros((4, 4), np.int8), 1.0)
            update = MapUpdate(source="r1", seq=0, t=1.0, grid=GridPayload.from_grid(grid))
            rec.feed("maps/r1", update)
            raise RuntimeError("the team failed")

    with pytest.raises(RuntimeError):
        failing_team()
    # Closed properly on the way out: a complete file with its summary, and no partial.
    counts, messages = read_all(path)
    assert counts == {TOPIC_MAP: 1, TOPIC_MAP_TILES: 1, TOPIC_STATS: 1}
    # pending at the failure
    assert [t for t, _, _ in messages] == [TOPIC_MAP_TILES, TOPIC_MAP, TOPIC_STATS]
    assert [p.name for p in tmp_path.iterdir()] == ["x.mcap"]
    with pytest.raises(FileExistsError, match="exists"):
        RecordSession(record=path)


def _ws_connect(port: int) -> tuple[socket.socket, bytes]:
    sock = socket.create_connection(("127.0.0.1", port), timeout=5)
    key = base64.b64encode(os.urandom(16)).decode()
    sock.sendall(
        (
            f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
            f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
            "Sec-WebSocket-Protocol: foxglove.sdk.v1, foxglove.websocket.v1\r\n\r\n"
        ).encode()
    )
    buf = b""
    while b"\r\n\r\n" not in buf:
        buf += sock.recv(4096)
    head, _, rest = buf.partition(b"\r\n\r\n")
    assert head.startswith(b"HTTP/1.1 101"), head
    return sock, rest


class _Frames:
    """Server-to-client WebSocket frames (unmasked), read from a socket."""

    def __init__(self, sock: socket.socket, data: bytes) -> None:
        self.sock = sock
        self.data = data

    def _need(self, n: int) -> None:
        while len(self.data) < n:
            chunk = self.sock.recv(65536)
            if not chunk:
                raise ConnectionError("the server closed the connection")
            self.data += chunk

    def next(self) -> tuple[int, bytes]:
        """(opcode, payload); socket.timeout if none is complete in time (nothing lost)."""
        self._need(2)
        n, off = self.data[1] & 0x7F, 2
        if n in (126, 127):
            width = 2 if n == 126 else 8
            self._need(2 + width)
            n = int.from_bytes(self.data[2 : 2 + width], "big")
            off = 2 + width
        self._need(off + n)
        op, payload = self.data[0] & 0x0F, self.data[off : off + n]
        self.data = self.data[off + n :]
        return op, payload


def _ws_send_text(sock: socket.socket, text: str) -> None:
    payload = text.encode()
    mask = os.urandom(4)
    assert len(payload) < 1 << 16
    masked = bytes(b ^ mask[i % 4] for i, b in enumerate(payload))
    n = len(payload)
    size = bytes([0x80 | n]) if n < 126 else bytes([0x80 | 126]) + n.to_bytes(2, "big")
    sock.sendall(bytes([0x81]) + size + mask + masked)


def test_the_live_view_serves_the_channels_over_foxglove_websocket() -> None:
    session = RecordSession(live=("127.0.0.1", 0), robots=["r1"])
    try:
        assert session.live is not None
        sock, rest = _ws_connect(session.live.port)
        frames = _Frames(sock, rest)
        op, info = frames.next()
        assert op == 1 and json.loads(info)["op"] == "serverInfo"
        channels: dict[str, int] = {}
        while TOPIC_MAP_TILES not in channels:
            op, payload = frames.next()
            msg = json.loads(payload)
            if msg["op"] == "advertise":
                channels |= {c["topic"]: c["id"] for c in msg["channels"]}
        assert pose_topic("r1") in channels and TOPIC_LOG in channels
        # The whole grids stay in recordings: a viewer has the tiles.
        assert TOPIC_MAP not in channels and TOPIC_REGIONS not in channels
        tiles = channels[TOPIC_MAP_TILES]
        sub = {"op": "subscribe", "subscriptions": [{"id": 7, "channelId": tiles}]}
        _ws_send_text(sock, json.dumps(sub))
        grid = OccupancyGrid(np.zeros((3, 4), np.int8), 1.0)
        update = MapUpdate(source="r1", seq=0, t=5.0, grid=GridPayload.from_grid(grid))
        # Keep sending maps until the subscription has taken effect.
        for i in range(100):
            session.recorder.feed("maps/r1", update.model_copy(update={"t": 5.0 + i}))
            sock.settimeout(0.1)
            try:
                op, payload = frames.next()
            except TimeoutError:
                continue
            if op == 2:
                break
        else:
            pytest.fail("no map message reached the subscriber")
        # Binary message data: opcode 1, subscription id, log time (ns), the Grid.
        assert payload[0] == 1
        sub_id, log_time = struct.unpack_from("<IQ", payload, 1)
        assert sub_id == 7 and log_time % 10**9 == 0 and log_time >= 5 * 10**9
        sock.close()
    finally:
        session.close()


def test_a_viewer_that_joins_late_gets_the_current_subtasks_and_map_at_once() -> None:
    """Subtasks change only at a plan, and the map stops changing at the end: a viewer
    that subscribes later must get them without waiting for the next change."""
    session = RecordSession(live=("127.0.0.1", 0), robots=["r1"])
    rec = session.recorder
    try:
        grid = OccupancyGrid(np.zeros((6, 8), np.int8), 0.5)
        rec.feed("maps/r1", MapUpdate(source="r1", seq=0, t=1.0, grid=GridPayload.from_grid(grid)))
        roi = np.zeros((6, 8), bool)
        roi[1:4, 2:6] = True
        subtask = Subtask(
            robot="r1", subtask_id=1, plan_id=1, t=2.0, roi=MaskPayload.from_mask(roi),
            guide_path=[(0.5, 0.5), (2.0, 1.5)], expected_workload_m=3.0, regions=1,
        )  # fmt: skip
        rec.feed("subtask/r1", subtask)
        rec.advance(3.0)
        before = dict(rec.stats.messages)
        assert before[TOPIC_SUBTASKS] == 1 and before[TOPIC_MAP] == 1
        assert session.live is not None
        sock, rest = _ws_connect(session.live.port)
        frames = _Frames(sock, rest)
        channels: dict[str, int] = {}
        wanted = {1: TOPIC_SUBTASKS, 4: TOPIC_MAP_TILES, 5: TOPIC_REGION_TILES}
        while not set(wanted.values()) <= set(channels):
            op, payload = frames.next()
            msg = json.loads(payload)
            if msg["op"] == "advertise":
                channels |= {c["topic"]: c["id"] for c in msg["channels"]}
        subs = [{"id": i, "channelId": channels[t]} for i, t in wanted.items()]
        _ws_send_text(sock, json.dumps({"op": "subscribe", "subscriptions": subs}))
        got: set[int] = set()
        sock.settimeout(0.1)
        for i in range(100):  # nothing new is fed: only time passes
            rec.advance(3.0 + i * 0.1)
            try:
                op, payload = frames.next()
            except TimeoutError:
                continue
            if op == 2 and payload[0] == 1:
                got.add(struct.unpack_from("<I", payload, 1)[0])
            if got == set(wanted):
                break
        assert got == set(wanted), f"got only {[wanted[i] for i in got]}"
        sock.close()
    finally:
        session.close()


def test_reading_bad_recordings_says_what_is_wrong(
    recorded: dict[str, Any], tmp_path: Path
) -> None:
    with pytest.raises(FileNotFoundError, match="does not exist"):
        list(read_recording(tmp_path / "none.mcap"))
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"not an mcap file" * 100)
    with pytest.raises(RecordingError, match=r"garbage\.mcap is not a readable MCAP"):
        list(read_recording(garbage))
    with pytest.raises(RecordingError, match="not a readable"):
        recording_counts(garbage)
    # A file cut short (a team killed while recording) reads up to the cut.
    data = recorded["path"].read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    partial = list(read_recording(cut))
    total = sum(recorded["counts"].values())
    assert 0 < len(partial) < total
    assert {m.topic for m in partial} >= {TOPIC_MAP, pose_topic("r1")}
    with pytest.raises(RecordingError, match=r"not a readable|no summary"):
        recording_counts(cut)


def test_the_file_says_what_run_it_is(tmp_path: Path) -> None:
    path = tmp_path / "m.mcap"
    session = RecordSession(record=path, robots=["r1", "r2"], metadata={"map": "grid", "seed": "3"})
    session.close()
    with path.open("rb") as f:
        (meta,) = list(make_reader(f).iter_metadata())
    assert meta.name == METADATA_NAME
    assert meta.metadata == {"robots": "r1,r2", "map": "grid", "seed": "3"}


def test_the_reader_says_what_the_file_holds_before_reading_it(
    recorded: dict[str, Any], tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path / "m.mcap"
    session = RecordSession(record=path, robots=["r1", "r2"], metadata={"map": "grid"})
    for k in range(3):
        for robot in ("r2", "r1"):
            session.recorder.feed(
                Keys.pose(robot), Pose(robot=robot, t=k + 1.0, x=k, y=0, yaw=0, seq=k, odometry_m=k)
            )
    session.close()
    reader = RecordingReader(path)
    assert reader.complete and reader.cut is None
    assert reader.metadata == {"robots": "r1,r2", "map": "grid"}
    assert reader.robots == ["r2", "r1"]  # channel-id order: that of their first messages
    assert (reader.start_ns, reader.end_ns) == (10**9, 3 * 10**9)
    assert reader.counts == recording_counts(path)
    poses = list(reader.messages(lambda topic: topic.endswith("/pose")))
    assert [m.topic for m in poses] == [pose_topic(r) for _ in range(3) for r in ("r2", "r1")]
    assert [m.t for m in poses[::2]] == [1.0, 2.0, 3.0]
    first = poses[0]
    assert first.schema_name == "foxglove.PoseInFrame" and "message" not in vars(first)
    assert first.message is first.message and first.message.pose.position.x == 0
    # Cut short: the same, learnt by reading the file up to the cut.
    data = recorded["path"].read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    whole, part = RecordingReader(recorded["path"]), RecordingReader(cut)
    assert not part.complete and part.cut and part.counts is None
    assert part.robots == whole.robots == ["r1", "r2"]
    assert whole.start_ns <= part.start_ns < part.end_ns < whole.end_ns
    caplog.clear()
    read = list(part.messages([TOPIC_MAP]))
    assert read and {m.topic for m in read} == {TOPIC_MAP}
    assert caplog.text.count("cut short") == 1


def test_a_long_trajectory_costs_bytes_in_proportion_to_its_length(tmp_path: Path) -> None:
    """The whole path goes out in each message, so the messages must thin out as it grows:
    an hour at 1 m/s must not cost the square of its length."""
    context = foxglove.Context()
    rec = Recorder(context, robots=["r1"])
    logged = 0
    original = rec._emit

    def count(channel: Any, topic: str, msg: Any, t: float) -> None:
        nonlocal logged
        if topic == path_topic("r1"):
            logged += len(rec.robots["r1"].path)  # the SDK message hides its fields
        original(channel, topic, msg, t)

    rec._emit = count  # type: ignore[method-assign]
    hour = 3600
    for i in range(hour * 10):  # 10 Hz, 1 m/s along a line
        t = i / 10
        rec.feed("pose/r1", Pose(robot="r1", seq=i, t=t, x=t, y=0.0, yaw=0.0, odometry_m=t))
    rec.finish()
    poses = rec.robots["r1"].path
    assert len(poses) == pytest.approx(hour / rec.path_spacing_m, rel=0.01)
    # Every message costs about path_period_s / path_s_per_pose poses per period: linear.
    per_second = 1 / rec.path_s_per_pose
    assert logged <= 1.5 * per_second * hour, logged
    assert rec.stats.messages[path_topic("r1")] >= 50  # still a fresh path every minute or so


def test_every_tile_is_sent_again_within_the_refresh_period(tmp_path: Path) -> None:
    """A live viewer that lost a tile update (the server drops the oldest messages of a
    client that cannot keep up) has the whole map again within ``tile_refresh_s``, at a
    cost of about one resend per tile and period."""
    path = tmp_path / "refresh.mcap"
    grid = OccupancyGrid(np.zeros((200, 200), np.int8), 0.1)  # all free: 16 tiles
    context = foxglove.Context()
    with open_recording(path, context):
        rec = Recorder(context, robots=["r1"], tile_refresh_s=30.0)
        for i in range(61):  # the same map every simulated second: no tile changes
            payload = GridPayload.from_grid(grid)
            rec.feed("maps/r1", MapUpdate(source="r1", seq=i, t=float(i), grid=payload))
        rec.finish()
    sent: dict[str, list[float]] = defaultdict(list)
    for m in read_recording(path, [TOPIC_MAP_TILES]):
        for entity in m.message.entities:
            sent[entity.id].append(m.log_time_ns / 1e9)
    tiles = [k for k in sent if k.startswith(MAP_TILE_PREFIX)]
    assert len(tiles) == 16
    for k in [*tiles, "map-base"]:
        times = [0.0, *sent[k], 60.0]
        assert max(b - a for a, b in itertools.pairwise(times)) <= 30.0 + 1.0, (k, sent[k])
        assert len(sent[k]) <= 1 + 2 * 2 + 1, (k, sent[k])  # first, ~2 per period, rounding
