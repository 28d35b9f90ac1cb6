"""Export a recording (an MCAP file of :mod:`rgx.record`) as a ROS 2 bag.

:func:`export_rosbag` turns the map, the robots' poses and their trajectories into the
standard ROS 2 messages, so ``ros2 bag play``, RViz and Nav2 tools can use a run:

========================  ==========================  ==========================================
recording channel         ROS 2 topic                 ROS 2 type
========================  ==========================  ==========================================
``/map``                  ``/map``                    ``nav_msgs/msg/OccupancyGrid``: the Grid's
                                                      ``occupancy`` field (int8 -1 / 0 / 100,
                                                      row 0 = lowest y, as in ROS), its cell
                                                      size and its pose as the map's origin
``/robots/<r>/pose``      ``/<r>/pose``               ``geometry_msgs/msg/PoseStamped``
``/robots/<r>/path``      ``/<r>/path``               ``nav_msgs/msg/Path``
========================  ==========================  ==========================================

The other channels (regions, subtasks, goals, log, stats) have no standard ROS message and
are left out. Every message keeps the recording's frame (``map``); header stamps are the
messages' own timestamps and bag times the MCAP log times, both the simulated time (seconds
since the simulator started), so play the bag with ``ros2 bag play --clock`` and
``use_sim_time``.

The bag is a rosbag2 folder (``metadata.yaml`` and one ``.mcap`` file, CDR-serialized,
its chunks zstd-compressed by MCAP itself) written by the ``rosbags`` package, metadata
version 8: the version ROS 2 Jazzy writes and Humble can read. (Version 9, rosbag2's format
since Kilted, stores the offered QoS profiles as a YAML list with the policies' names; older
releases read that field as a string of YAML with the policies as integers.) ``/map`` is
offered like Nav2's map_server offers it, RELIABLE and TRANSIENT_LOCAL with depth 1 (a late
subscriber still gets the last map on playback); the robot topics RELIABLE and VOLATILE with
depth 10. Humble needs its MCAP storage plugin (``ros-humble-rosbag2-storage-mcap``); Jazzy
has it by default.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final, Literal

import numpy as np
import numpy.typing as npt
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from rosbags.interfaces import (
    Connection,
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.stores import ros2_humble as ros2

from rgx.protocol import valid_robot_id
from rgx.record import FRAME, TOPIC_MAP, path_topic, pose_topic

__all__ = [
    "BAG_VERSION",
    "MAP_QOS",
    "ROBOT_QOS",
    "RosExportStats",
    "export_rosbag",
    "ros_path_topic",
    "ros_pose_topic",
]

BAG_VERSION: Final = 8
"""rosbag2 metadata version written (ROS 2 Jazzy's; Humble reads it)."""

# The message classes (the same for Humble and Jazzy, and so are their type hashes).
RosTime = ros2.builtin_interfaces__msg__Time
RosPoint = ros2.geometry_msgs__msg__Point
RosPose = ros2.geometry_msgs__msg__Pose
RosPoseStamped = ros2.geometry_msgs__msg__PoseStamped
RosQuaternion = ros2.geometry_msgs__msg__Quaternion
RosMapMetaData = ros2.nav_msgs__msg__MapMetaData
RosOccupancyGrid = ros2.nav_msgs__msg__OccupancyGrid
RosPath = ros2.nav_msgs__msg__Path
RosHeader = ros2.std_msgs__msg__Header

_NO_TIME: Final = QosTime(0, 0)  # RMW_DURATION_UNSPECIFIED: the rclcpp default

MAP_QOS: Final = Qos(
    QosHistory.KEEP_LAST,
    1,
    QosReliability.RELIABLE,
    QosDurability.TRANSIENT_LOCAL,
    _NO_TIME,
    _NO_TIME,
    QosLiveliness.AUTOMATIC,
    _NO_TIME,
    False,
)
"""What ``/map`` is offered with: like Nav2's map_server (latched)."""

ROBOT_QOS: Final = Qos(
    QosHistory.KEEP_LAST,
    10,
    QosReliability.RELIABLE,
    QosDurability.VOLATILE,
    _NO_TIME,
    _NO_TIME,
    QosLiveliness.AUTOMATIC,
    _NO_TIME,
    False,
)
"""What the robots' pose and path topics are offered with (the rclcpp default)."""

_GRID_SCHEMA: Final = "foxglove.Grid"
_POSE_SCHEMA: Final = "foxglove.PoseInFrame"
_PATH_SCHEMA: Final = "foxglove.PosesInFrame"

_Kind = Literal["map", "pose", "path"]


def ros_pose_topic(robot: str) -> str:
    """The ROS topic of a robot's pose."""
    return f"/{robot}/pose"


def ros_path_topic(robot: str) -> str:
    """The ROS topic of a robot's trajectory."""
    return f"/{robot}/path"


@dataclass(frozen=True)
class RosExportStats:
    """What :func:`export_rosbag` wrote.

    Attributes:
        messages: message count per ROS topic, in the order the topics first appeared.
        path: the bag's folder.
    """

    messages: dict[str, int]
    path: Path


def export_rosbag(recording: Path, out: Path) -> RosExportStats:
    """Write the recording's map, poses and paths as a ROS 2 bag (see the module docstring).

    The recording is read in one pass. The bag is written into a temporary folder next to
    ``out`` and renamed to ``out`` at the end, so a failure leaves nothing behind.

    Args:
        recording: an MCAP file written by :mod:`rgx.record`.
        out: the bag folder to create; its parent folder must exist.

    Returns:
        The message count per ROS topic and the bag's folder.

    Raises:
        FileNotFoundError: ``recording``, or the folder ``out`` goes into, does not exist.
        FileExistsError: ``out`` exists already (it is never overwritten).
        ValueError: ``recording`` is not a readable MCAP file, has no map, pose or path
            messages, or holds one that cannot be converted.
    """
    recording = Path(recording)
    out = Path(out)
    if not recording.exists():
        raise FileNotFoundError(f"recording {recording} not found")
    if not recording.is_file():
        raise ValueError(f"recording {recording} is not a file")
    if out.exists() or out.is_symlink():
        raise FileExistsError(f"{out} exists; choose another name for the bag")
    if not out.parent.is_dir():
        raise FileNotFoundError(f"folder {out.parent} of the bag does not exist")

    typestore = get_typestore(Stores.ROS2_HUMBLE)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".partial", dir=out.parent))
    try:
        # Named like the target, so the bag's file is <out.name>.mcap after the rename.
        staged = tmp / out.name
        counts: dict[str, int] = {}
        writer = Writer(staged, version=BAG_VERSION, storage_plugin=StoragePlugin.MCAP)
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        with writer:
            connections: dict[str, Connection] = {}
            for kind, robot, log_time, msg in _read_recording(recording):
                topic, ros_msg, qos = _convert(kind, robot, msg, recording)
                conn = connections.get(topic)
                if conn is None:
                    conn = writer.add_connection(
                        topic,
                        ros_msg.__msgtype__,
                        typestore=typestore,
                        offered_qos_profiles=[qos],
                    )
                    connections[topic] = conn
                    counts[topic] = 0
                data = typestore.serialize_cdr(ros_msg, ros_msg.__msgtype__, little_endian=True)
                writer.write(conn, log_time, data)
                counts[topic] += 1
            if not counts:
                raise ValueError(
                    f"recording {recording} has no {TOPIC_MAP}, robot pose or path messages "
                    "to export"
                )
        if out.exists() or out.is_symlink():
            raise FileExistsError(f"{out} appeared while the bag was written; not replacing it")
        os.rename(staged, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return RosExportStats(messages=counts, path=out)


# -- reading -------------------------------------------------------------------------------


def _affixes(topic_of: Callable[[str], str]) -> tuple[str, str]:
    """The text before and after the robot's name in ``topic_of(robot)``."""
    marker = "\x00"
    prefix, suffix = topic_of(marker).split(marker)
    return prefix, suffix


_ROBOT_CHANNELS: Final[tuple[tuple[_Kind, Callable[[str], str], str], ...]] = (
    ("pose", pose_topic, _POSE_SCHEMA),
    ("path", path_topic, _PATH_SCHEMA),
)


def _classify(topic: str) -> tuple[_Kind, str, str] | None:
    """(kind, robot, expected schema) of an exported recording channel, None for the rest."""
    if topic == TOPIC_MAP:
        return "map", "", _GRID_SCHEMA
    for kind, topic_of, schema in _ROBOT_CHANNELS:
        prefix, suffix = _affixes(topic_of)
        if (
            topic.startswith(prefix)
            and topic.endswith(suffix)
            and len(topic) > len(prefix) + len(suffix)
        ):
            robot = topic[len(prefix) : len(topic) - len(suffix)]
            if topic_of(robot) == topic:
                return kind, robot, schema
    return None


def _read_recording(recording: Path) -> Iterator[tuple[_Kind, str, int, Any]]:
    """(kind, robot, log time [ns], decoded Foxglove message) of every exported message,
    in log-time order. Only those channels are decoded (``/stats`` is JSON, the others are
    not needed)."""
    factory = DecoderFactory()
    wanted: dict[int, tuple[_Kind, str, Callable[[bytes], Any]] | None] = {}
    try:
        with recording.open("rb") as f:
            reader = make_reader(f)
            for schema, channel, message in reader.iter_messages(log_time_order=True):
                if channel.id not in wanted:
                    wanted[channel.id] = _channel_target(recording, channel, schema, factory)
                target = wanted[channel.id]
                if target is None:
                    continue
                kind, robot, decode = target
                msg = decode(message.data)
                yield kind, robot, message.log_time, msg
    except _RecordingError as exc:
        raise ValueError(str(exc)) from None
    except Exception as exc:  # whatever the MCAP or protobuf decoder trips over
        raise ValueError(
            f"recording {recording} is not a readable MCAP file "
            f"({type(exc).__name__}: {_one_line(str(exc))})"
        ) from exc


class _RecordingError(Exception):
    """A well-formed MCAP file whose channels are not what rgx records."""


def _channel_target(
    recording: Path, channel: Any, schema: Any, factory: DecoderFactory
) -> tuple[_Kind, str, Callable[[bytes], Any]] | None:
    found = _classify(channel.topic)
    if found is None:
        return None
    kind, robot, expected = found
    got = schema.name if schema is not None else "none"
    if got != expected:
        raise _RecordingError(
            f"recording {recording}: channel {channel.topic} has schema {got}, expected {expected}"
        )
    if robot and not valid_robot_id(robot):
        raise _RecordingError(
            f"recording {recording}: channel {channel.topic}: robot name {robot!r} cannot "
            "be used in a ROS topic name"
        )
    decode = factory.decoder_for(channel.message_encoding, schema)
    if decode is None:
        raise _RecordingError(
            f"recording {recording}: channel {channel.topic} is not protobuf-encoded "
            f"({channel.message_encoding or 'no encoding'})"
        )
    return kind, robot, decode


def _one_line(text: str) -> str:
    return " ".join(text.split()) or "no details"


# -- conversion ------------------------------------------------------------------------------


def _convert(kind: _Kind, robot: str, msg: Any, recording: Path) -> tuple[str, Any, Qos]:
    if kind == "map":
        return TOPIC_MAP, _occupancy_grid(msg, recording), MAP_QOS
    if kind == "pose":
        return ros_pose_topic(robot), _pose_stamped(msg), ROBOT_QOS
    header = _header(msg)
    poses = [RosPoseStamped(header=header, pose=_pose(p)) for p in msg.poses]
    return ros_path_topic(robot), RosPath(header=header, poses=poses), ROBOT_QOS


def _stamp(ts: Any) -> RosTime:
    return RosTime(sec=int(ts.seconds), nanosec=int(ts.nanos))


def _header(msg: Any) -> RosHeader:
    return RosHeader(stamp=_stamp(msg.timestamp), frame_id=msg.frame_id or FRAME)


def _pose(p: Any) -> RosPose:
    q = p.orientation
    return RosPose(
        position=RosPoint(x=p.position.x, y=p.position.y, z=p.position.z),
        orientation=RosQuaternion(x=q.x, y=q.y, z=q.z, w=q.w),
    )


def _pose_stamped(msg: Any) -> RosPoseStamped:
    return RosPoseStamped(header=_header(msg), pose=_pose(msg.pose))


def _occupancy_grid(msg: Any, recording: Path) -> RosOccupancyGrid:
    def bad(problem: str) -> ValueError:
        return ValueError(f"recording {recording}: a {TOPIC_MAP} message {problem}")

    fields = {f.name: f for f in msg.fields}
    occ = fields.get("occupancy")
    if occ is None:
        raise bad("has no 'occupancy' field")
    numeric = occ.DESCRIPTOR.fields_by_name["type"].enum_type.values_by_name
    if occ.type not in (numeric["INT8"].number, numeric["UINT8"].number):
        raise bad("has an 'occupancy' field that is not 8-bit")
    cols, stride, row_stride = msg.column_count, msg.cell_stride, msg.row_stride
    size = len(msg.data)
    if (
        cols <= 0
        or not 0 <= occ.offset < stride
        or row_stride < cols * stride
        or size == 0
        or size % row_stride
    ):
        raise bad(
            f"has an inconsistent layout ({cols} columns, cell stride {stride}, row stride "
            f"{row_stride}, {size} bytes)"
        )
    if msg.cell_size.x != msg.cell_size.y or not msg.cell_size.x > 0:
        raise bad(f"has cells of {msg.cell_size.x} x {msg.cell_size.y} m, not square")
    rows = size // row_stride
    raw = np.frombuffer(msg.data, dtype=np.uint8).reshape(rows, row_stride)
    cells = raw[:, : cols * stride].reshape(rows, cols, stride)[:, :, occ.offset]
    data: npt.NDArray[np.int8] = np.ascontiguousarray(cells).view(np.int8).reshape(-1)
    header = _header(msg)
    info = RosMapMetaData(
        map_load_time=header.stamp,
        resolution=float(msg.cell_size.x),
        width=cols,
        height=rows,
        origin=_pose(msg.pose),
    )
    return RosOccupancyGrid(header=header, info=info, data=data)
