"""Export a recording (an MCAP file of :mod:`rgx.recording`) as a ROS 2 bag.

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

``/map`` carries the recording's keyframes of the whole map (the first, the last, and a
few between, see :mod:`rgx.recording`), not its tiles: the last map, which is what Nav2
tools want, is always there. The other channels (regions, tiles, subtasks, goals, log,
stats) have no standard ROS message and are left out. Every message keeps the recording's
frame (``map``); header stamps are the messages' own timestamps and bag times the MCAP
log times, both the simulated time (seconds since the simulator started), so play the bag
with ``ros2 bag play --clock`` and ``use_sim_time``.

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
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final, Literal

import numpy as np
import numpy.typing as npt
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
from rgx.recording.channels import FRAME, TOPIC_MAP, path_topic, pose_topic
from rgx.recording.reader import RecordingError, RecordingReader, topic_robot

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

_Kind = Literal["map", "pose", "path"]
_SCHEMAS: Final[dict[_Kind, str]] = {
    "map": "foxglove.Grid",
    "pose": "foxglove.PoseInFrame",
    "path": "foxglove.PosesInFrame",
}
"""The schema each exported kind of channel must have."""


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
        recording: an MCAP file written by :mod:`rgx.recording`.
        out: the bag folder to create; its parent folder must exist.

    Returns:
        The message count per ROS topic and the bag's folder.

    Raises:
        FileNotFoundError: ``recording``, or the folder ``out`` goes into, does not exist.
        FileExistsError: ``out`` exists already (it is never overwritten).
        ValueError: ``recording`` is not a readable MCAP file (or is one cut short), has
            no map, pose or path messages, or holds one that cannot be converted.
    """
    recording = Path(recording)
    out = Path(out)
    reader, exported = _open(recording)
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
            for msg in reader.messages(exported):
                kind, robot = exported[msg.topic]
                topic, ros_msg, qos = _convert(kind, robot, msg.message, recording)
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
                writer.write(conn, msg.log_time_ns, data)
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


def _classify(topic: str) -> tuple[_Kind, str] | None:
    """(kind, robot) of an exported recording channel, None for the rest."""
    if topic == TOPIC_MAP:
        return "map", ""
    if (robot := topic_robot(topic, pose_topic)) is not None:
        return "pose", robot
    if (robot := topic_robot(topic, path_topic)) is not None:
        return "path", robot
    return None


def _open(recording: Path) -> tuple[RecordingReader, dict[str, tuple[_Kind, str]]]:
    """The recording, and (kind, robot) by topic of its exported channels, once they are
    checked. A recording cut short is refused: its bag would end at a random point."""
    reader = RecordingReader(recording)
    if not reader.complete:
        raise RecordingError(
            f"recording {recording} is not a readable MCAP file: it has no summary "
            f"(cut short{f': {reader.cut}' if reader.cut else ''})"
        )
    exported: dict[str, tuple[_Kind, str]] = {}
    for channel in reader.channels:
        found = _classify(channel.topic)
        if found is None:
            continue
        kind, robot = found
        got, expected = channel.schema_name or "none", _SCHEMAS[kind]
        where = f"recording {recording}: channel {channel.topic}"
        if got != expected:
            raise RecordingError(f"{where} has schema {got}, expected {expected}")
        if robot and not valid_robot_id(robot):
            raise RecordingError(
                f"{where}: robot name {robot!r} cannot be used in a ROS topic name"
            )
        if channel.encoding != "protobuf":
            raise RecordingError(
                f"{where} is not protobuf-encoded ({channel.encoding or 'no encoding'})"
            )
        exported[channel.topic] = found
    return reader, exported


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
