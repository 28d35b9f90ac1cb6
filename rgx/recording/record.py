"""Recordings and live views: a team's messages as Foxglove channels.

A :class:`Recorder` is fed the team's messages (decoded, with their keys) and logs them on
Foxglove channels, stamped with simulated time. The channels go to every sink of the
recorder's :class:`foxglove.Context`: an MCAP file (:func:`open_recording`), a Foxglove
WebSocket server (:func:`start_live_view`), or both at once. The live team, ``rgx view``
and the benchmark feed the same recorder, so a recording looks the same whichever made it.

Every channel is in the frame ``map``; message timestamps and MCAP log times are the
simulated time (seconds since the simulator started, as nanoseconds).

A recording is read back with :class:`RecordingReader` (``rgx render`` and ``rgx export-ros``
do): its channels, robots, time span and run metadata when opened, then its messages,
decoded when asked for; also one cut short by a killed writer.

=====================  =====================  ==============================================
channel                schema                 what
=====================  =====================  ==============================================
``/map``               foxglove.Grid          the team's map: the merged map with every
                                              robot's own map added; fields ``red``,
                                              ``green``, ``blue``, ``alpha`` (its colours)
                                              and ``occupancy`` (int8: -1, 0, 100)
``/regions``           foxglove.Grid          each robot's current ROI (the regions it was
                                              given) in the robot's colour; ``robot``
                                              field: the robot's index + 1, 0 for none
``/subtasks``          foxglove.SceneUpdate   per robot: ROI outline and guide path
``/goals``             foxglove.SceneUpdate   per robot: navigation path and goal
``/robots/<r>/pose``   foxglove.PoseInFrame   the robot's pose
``/robots/<r>/path``   foxglove.PosesInFrame  its trajectory so far
``/log``               foxglove.Log           the center's log (plans, triggers, failures)
                                              and the team's own events
``/stats``             JSON                   explored area and share, robot states
=====================  =====================  ==============================================
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import re
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any, Final

import foxglove
import numpy as np
import numpy.typing as npt
from foxglove.channels import (
    GridChannel,
    LogChannel,
    PoseInFrameChannel,
    PosesInFrameChannel,
    SceneUpdateChannel,
)
from foxglove.messages import (
    Color,
    Grid,
    KeyValuePair,
    LinePrimitive,
    LinePrimitiveLineType,
    Log,
    LogLevel,
    PackedElementField,
    PackedElementFieldNumericType,
    Point3,
    Pose,
    PoseInFrame,
    PosesInFrame,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    TextPrimitive,
    Timestamp,
    Vector2,
    Vector3,
)
from foxglove.websocket import ServerListener, WebSocketServer

from rgx.algo.grid import BoolArray, OccupancyGrid, merge_grids
from rgx.protocol import (
    GLOBAL,
    CenterStatus,
    DropCounter,
    Keys,
    LogLine,
    MapUpdate,
    Message,
    NavGoal,
    Progress,
    Subtask,
    topic_of,
)
from rgx.protocol import Pose as PoseMsg
from rgx.recording.render import FREE_RGB, OCCUPIED_RGB, ROBOT_RGB, UNKNOWN_RGB
from rgx.transport.bus import Bus, Sample

log = logging.getLogger("rgx.record")

FRAME: Final = "map"
TOPIC_MAP: Final = "/map"
TOPIC_REGIONS: Final = "/regions"
TOPIC_SUBTASKS: Final = "/subtasks"
TOPIC_GOALS: Final = "/goals"
TOPIC_LOG: Final = "/log"
TOPIC_STATS: Final = "/stats"
METADATA_NAME: Final = "rgx"
"""The MCAP metadata record describing the run (robots in colour order, map, method...)."""


def pose_topic(robot: str) -> str:
    return f"/robots/{robot}/pose"


def path_topic(robot: str) -> str:
    return f"/robots/{robot}/path"


_STATS_SCHEMA: Final = {
    "type": "object",
    "properties": {
        "t_s": {"type": "number"},
        "known_m2": {"type": "number"},
        "explored_share": {"type": ["number", "null"]},
        "states": {"type": "object"},
    },
}
_LOG_LEVELS: Final = {
    "debug": LogLevel.Debug,
    "info": LogLevel.Info,
    "warning": LogLevel.Warning,
    "error": LogLevel.Error,
    "critical": LogLevel.Fatal,
}


def robot_colour(robot: str, order: Sequence[str] = ()) -> tuple[int, int, int]:
    """The robot's colour in every picture: ``rN`` takes palette entry N - 1, another name
    its position in ``order``."""
    m = re.fullmatch(r"r([0-9]+)", robot)
    if m is not None and int(m.group(1)) > 0:
        i = int(m.group(1)) - 1
    else:
        i = list(order).index(robot) if robot in order else len(order)
    return ROBOT_RGB[i % len(ROBOT_RGB)]


def ns(t_s: float) -> int:
    """Simulated seconds as integer nanoseconds (MCAP log time)."""
    return max(0, round(t_s * 1e9))


def _stamp(t_s: float) -> Timestamp:
    n = ns(t_s)
    return Timestamp(n // 1_000_000_000, n % 1_000_000_000)


def _yaw_quaternion(yaw: float) -> Quaternion:
    # The SDK's Quaternion defaults to w=0, which is no rotation at all: always set w.
    return Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2.0), w=math.cos(yaw / 2.0))


def _colour(rgb: tuple[int, int, int], a: float = 1.0) -> Color:
    return Color(r=rgb[0] / 255.0, g=rgb[1] / 255.0, b=rgb[2] / 255.0, a=a)


def _grid_pose(grid: OccupancyGrid) -> Pose:
    x, y, yaw = grid.origin
    return Pose(position=Vector3(x=x, y=y, z=0.0), orientation=_yaw_quaternion(yaw))


_MAP_LUT: Final = np.zeros((3, 5), dtype=np.uint8)
"""Row by cell state (unknown, free, occupied): red, green, blue, alpha, occupancy."""
_MAP_LUT[0] = (*UNKNOWN_RGB, 255, 255)  # occupancy 255: int8 -1
_MAP_LUT[1] = (*FREE_RGB, 255, 0)
_MAP_LUT[2] = (*OCCUPIED_RGB, 255, 100)

_MAP_FIELDS: Final = [
    PackedElementField(name=n, offset=i, type=PackedElementFieldNumericType.Uint8)
    for i, n in enumerate(("red", "green", "blue", "alpha"))
] + [PackedElementField(name="occupancy", offset=4, type=PackedElementFieldNumericType.Int8)]
_REGION_FIELDS: Final = [
    PackedElementField(name=n, offset=i, type=PackedElementFieldNumericType.Uint8)
    for i, n in enumerate(("red", "green", "blue", "alpha", "robot"))
]


def map_grid_message(grid: OccupancyGrid, t_s: float) -> Grid:
    """The map as a Foxglove Grid: colours for the 3D panel, and the occupancy itself."""
    state = np.zeros(grid.shape, dtype=np.intp)  # unknown
    state[grid.data == 0] = 1
    state[grid.data == 100] = 2
    return _grid_message(grid, _MAP_LUT[state], _MAP_FIELDS, t_s)


def regions_grid_message(
    grid: OccupancyGrid, rois: dict[str, BoolArray], order: Sequence[str], t_s: float
) -> Grid:
    """Each robot's ROI in its colour (half transparent), transparent elsewhere."""
    cells = np.zeros((*grid.shape, 5), dtype=np.uint8)
    for robot, mask in rois.items():
        if mask.shape != grid.shape:
            continue
        index = list(order).index(robot) + 1 if robot in order else 255
        cells[mask] = (*robot_colour(robot, order), 110, min(index, 255))
    return _grid_message(grid, cells, _REGION_FIELDS, t_s)


def _grid_message(
    grid: OccupancyGrid,
    cells: npt.NDArray[np.uint8],
    fields: list[PackedElementField],
    t_s: float,
) -> Grid:
    cols = grid.shape[1]
    stride = cells.shape[-1]
    return Grid(
        timestamp=_stamp(t_s),
        frame_id=FRAME,
        pose=_grid_pose(grid),
        column_count=cols,
        cell_size=Vector2(x=grid.resolution, y=grid.resolution),
        row_stride=cols * stride,
        cell_stride=stride,
        fields=fields,
        data=np.ascontiguousarray(cells).tobytes(),
    )


def outline_segments(mask: BoolArray, grid: OccupancyGrid) -> npt.NDArray[np.float64]:
    """The boundary of ``mask`` as line segments in world metres, shape (n, 2, 2): the cell
    edges between a cell inside and one outside (or the map's edge), with edges that
    continue each other joined into one segment."""
    m = np.pad(np.asarray(mask, dtype=bool), 1)
    segs: list[tuple[float, float, float, float]] = []
    # Horizontal edges: between rows i-1 and i of the padded mask (grid row boundary i-1).
    horizontal = m[1:, 1:-1] != m[:-1, 1:-1]  # (rows + 1, cols)
    for y, x0, x1 in _runs(horizontal):
        segs.append((x0, y, x1, y))
    vertical = (m[1:-1, 1:] != m[1:-1, :-1]).T  # (cols + 1, rows)
    for x, y0, y1 in _runs(vertical):
        segs.append((x, y0, x, y1))
    if not segs:
        return np.zeros((0, 2, 2))
    local = np.asarray(segs, dtype=np.float64).reshape(-1, 2, 2) * grid.resolution
    ox, oy, yaw = grid.origin
    c, s = math.cos(yaw), math.sin(yaw)
    world = np.empty_like(local)
    world[..., 0] = ox + c * local[..., 0] - s * local[..., 1]
    world[..., 1] = oy + s * local[..., 0] + c * local[..., 1]
    return world


def _runs(edges: BoolArray) -> Iterator[tuple[int, int, int]]:
    """(line, start, end) of every run of True along each line of ``edges``."""
    for line in np.flatnonzero(edges.any(axis=1)):
        row = np.concatenate(([False], edges[line], [False])).astype(np.int8)
        d = np.diff(row)
        for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=True):
            yield int(line), int(a), int(b)


def _points(xy: npt.ArrayLike, z: float = 0.05) -> list[Point3]:
    return [Point3(x=float(p[0]), y=float(p[1]), z=z) for p in np.asarray(xy).reshape(-1, 2)]


@dataclass
class _RobotView:
    pose: PoseMsg | None = None
    last_pose_t: float = -math.inf
    path: list[tuple[float, float, float, float]] = field(default_factory=list)
    """(t, x, y, yaw) samples at least :attr:`Recorder.path_spacing_m` apart."""
    path_dirty: bool = False
    next_path_t: float = 0.0
    local_map: OccupancyGrid | None = None
    roi: BoolArray | None = None
    subtask: Subtask | None = None
    state: str = "-"


@dataclass
class RecordingStats:
    """What a recorder logged, by channel (messages), and the simulated span."""

    messages: dict[str, int] = field(default_factory=dict)
    first_t: float | None = None
    last_t: float | None = None


class Recorder:
    """Turns rgx messages into Foxglove channels of ``context`` (see the module docstring).

    Feed it with :meth:`feed` (a decoded message and its key), :meth:`feed_sample` (bytes
    off the bus: invalid ones are counted and dropped) and :meth:`event` (a line for the
    log). The map is logged at most every ``map_period_s`` simulated seconds and poses at
    most every ``pose_period_s`` per robot. A trajectory (the whole path so far, in one
    message) is logged every ``path_period_s``, or every ``path_s_per_pose`` per pose in it
    when that is longer, so that a trajectory costs a constant number of bytes per second
    of the run, not more and more; :meth:`finish` logs what is still pending.
    ``observable`` (cells a robot could see, from :func:`rgx.algo.bounds.observable_mask`)
    makes ``/stats`` carry the explored share.
    """

    def __init__(
        self,
        context: foxglove.Context,
        *,
        robots: Sequence[str] = (),
        observable: BoolArray | None = None,
        map_period_s: float = 1.0,
        path_period_s: float = 2.0,
        path_s_per_pose: float = 0.02,
        pose_period_s: float = 0.1,
        path_spacing_m: float = 0.5,
    ) -> None:
        self.context = context
        self.order: list[str] = list(robots)
        self.observable = observable
        self.map_period_s = map_period_s
        self.path_period_s = path_period_s
        self.path_s_per_pose = path_s_per_pose
        self.pose_period_s = pose_period_s
        self.path_spacing_m = path_spacing_m
        self.robots: dict[str, _RobotView] = {}
        self.global_map: OccupancyGrid | None = None
        self.t = 0.0
        self._map_dirty = False
        self._regions_dirty = False
        self._next_map_t = 0.0
        self.drops = DropCounter(log)
        self.stats = RecordingStats()
        self._scene: dict[str, dict[str, SceneEntity]] = {TOPIC_SUBTASKS: {}, TOPIC_GOALS: {}}
        """The latest entity of each robot on the scene channels (for viewers joining)."""
        self._resend: set[str] = set()
        self._resend_lock = threading.Lock()
        self._pose_channels: dict[str, PoseInFrameChannel] = {}
        self._path_channels: dict[str, PosesInFrameChannel] = {}
        ctx = context
        self._map = GridChannel(TOPIC_MAP, context=ctx)
        self._regions = GridChannel(TOPIC_REGIONS, context=ctx)
        self._subtasks = SceneUpdateChannel(TOPIC_SUBTASKS, context=ctx)
        self._goals = SceneUpdateChannel(TOPIC_GOALS, context=ctx)
        self._log = LogChannel(TOPIC_LOG, context=ctx)
        self._stats = foxglove.Channel(
            TOPIC_STATS,
            schema=foxglove.Schema(
                name="rgx.Stats", encoding="jsonschema", data=json.dumps(_STATS_SCHEMA).encode()
            ),
            message_encoding="json",
            context=ctx,
        )
        for r in robots:
            self._robot(r)

    # -- input ----------------------------------------------------------------------------
    def feed_sample(self, s: Sample, decoded: Message | None = None) -> None:
        """A sample off the bus; ``decoded``: its message if the caller decoded it already."""
        topic = topic_of(s.key)
        if topic is None or topic.type not in _RECORDED:
            return
        msg = decoded if isinstance(decoded, topic.type) else None
        if msg is None:
            msg = self.drops.any_sample(s.key, s.payload)
        if msg is not None:
            self.feed(s.key, msg)

    def feed(self, key: str, msg: Message) -> None:
        """One message of the team, with the key it came on (a message that may not come on
        that key is counted and left out)."""
        if not self.drops.on_its_key(key, msg):
            return
        t = float(getattr(msg, "t", self.t))
        if isinstance(msg, PoseMsg):
            self._pose(msg)
        elif isinstance(msg, MapUpdate):
            self._map_update(msg)
        elif isinstance(msg, Subtask):
            self._subtask(msg)
        elif isinstance(msg, NavGoal):
            self._goal(msg)
        elif isinstance(msg, Progress):
            self._robot(msg.robot).state = msg.state
        elif isinstance(msg, LogLine):
            self._log_line(t, msg.level, f"{msg.node}:{msg.logger}", msg.text)
        elif isinstance(msg, CenterStatus):
            pass  # its news (plans, completion) comes with the center's log
        self.advance(t)

    def event(self, t: float, text: str, level: str = "info", name: str = "team") -> None:
        """A line for ``/log`` from outside the bus (the team's own events)."""
        self._log_line(t, level, name, text)

    def resend(self, topic: str) -> None:
        """A viewer subscribed to ``topic``: send its current state again at the next
        :meth:`advance` (the map, the regions, the subtasks and goals), since they change
        only now and then. Safe to call from any thread (the live view's)."""
        with self._resend_lock:
            self._resend.add(topic)

    def _resend_due(self) -> None:
        with self._resend_lock:
            topics, self._resend = self._resend, set()
        for topic in topics:
            if topic == TOPIC_MAP:
                self._map_dirty = True
                self._next_map_t = self.t
            elif topic == TOPIC_REGIONS:
                self._regions_dirty = any(v.roi is not None for v in self.robots.values())
            elif self._scene.get(topic):
                channel = self._subtasks if topic == TOPIC_SUBTASKS else self._goals
                update = SceneUpdate(entities=list(self._scene[topic].values()))
                self._emit(channel, topic, update, self.t)

    def advance(self, t: float) -> None:
        """Simulated time has reached ``t``: log the map and paths if they are due."""
        self.t = max(self.t, t)
        if self._resend:
            self._resend_due()
        if self._map_dirty and self.t >= self._next_map_t:
            self._log_map()
        if self._regions_dirty:
            self._log_regions()
        self._log_paths()

    def finish(self) -> RecordingStats:
        """Log everything still pending (the last map, the whole trajectories)."""
        if self._map_dirty:
            self._log_map()
        if self._regions_dirty:
            self._log_regions()
        self._log_paths(force=True)
        return self.stats

    # -- state ----------------------------------------------------------------------------
    def _robot(self, robot: str) -> _RobotView:
        view = self.robots.get(robot)
        if view is None:
            view = self.robots[robot] = _RobotView()
            if robot not in self.order:
                self.order.append(robot)
            ctx = self.context
            self._pose_channels[robot] = PoseInFrameChannel(pose_topic(robot), context=ctx)
            self._path_channels[robot] = PosesInFrameChannel(path_topic(robot), context=ctx)
        return view

    def _maps(self) -> list[OccupancyGrid | None]:
        return [self.global_map, *(v.local_map for v in self.robots.values())]

    def team_map(self) -> OccupancyGrid | None:
        """The merged map with every robot's own map added (what the team knows)."""
        return merge_grids(self._maps())

    def _geometry(self) -> OccupancyGrid | None:
        """A map of the team's geometry (which cells are where), without merging."""
        return next((m for m in self._maps() if m is not None), None)

    def _pose(self, msg: PoseMsg) -> None:
        view = self._robot(msg.robot)
        if view.pose is not None and msg.t < view.pose.t:
            return  # reordered
        view.pose = msg
        last = view.path[-1] if view.path else None
        if last is None or math.hypot(msg.x - last[1], msg.y - last[2]) >= self.path_spacing_m:
            view.path.append((msg.t, msg.x, msg.y, msg.yaw))
            view.path_dirty = True
        if msg.t - view.last_pose_t < self.pose_period_s - 1e-9:
            return
        view.last_pose_t = msg.t
        p = PoseInFrame(
            timestamp=_stamp(msg.t),
            frame_id=FRAME,
            pose=Pose(
                position=Vector3(x=msg.x, y=msg.y, z=0.0), orientation=_yaw_quaternion(msg.yaw)
            ),
        )
        self._emit(self._pose_channels[msg.robot], pose_topic(msg.robot), p, msg.t)

    def _map_update(self, msg: MapUpdate) -> None:
        grid = msg.grid.to_grid()
        if msg.source == GLOBAL:
            self.global_map = grid
        else:
            self._robot(msg.source).local_map = grid
        self._map_dirty = True

    def _subtask(self, msg: Subtask) -> None:
        view = self._robot(msg.robot)
        if view.subtask is not None and msg.subtask_id <= view.subtask.subtask_id:
            return  # a resend, or older
        view.subtask = msg
        view.roi = msg.roi.to_mask()
        self._regions_dirty = True
        grid = self._geometry()
        rgb = robot_colour(msg.robot, self.order)
        lines = []
        if grid is not None and view.roi.shape == grid.shape and view.roi.any():
            segs = outline_segments(view.roi, grid)
            lines.append(
                LinePrimitive(
                    type=LinePrimitiveLineType.LineList,
                    thickness=0.08,
                    points=_points(segs.reshape(-1, 2)),
                    color=_colour(rgb),
                )
            )
        if msg.guide_path:
            lines.append(
                LinePrimitive(
                    type=LinePrimitiveLineType.LineStrip,
                    thickness=0.15,
                    points=_points(msg.guide_path, z=0.1),
                    color=_colour(rgb, 0.6),
                )
            )
        texts = []
        if msg.guide_path:
            x, y = msg.guide_path[-1]
            texts.append(
                TextPrimitive(
                    pose=Pose(position=Vector3(x=x, y=y, z=0.3), orientation=_yaw_quaternion(0)),
                    billboard=True,
                    font_size=14.0,
                    scale_invariant=True,
                    color=_colour(rgb),
                    text=f"{msg.robot}: subtask {msg.subtask_id} ({msg.regions} regions)",
                )
            )
        entity = SceneEntity(
            timestamp=_stamp(msg.t),
            frame_id=FRAME,
            id=f"subtask-{msg.robot}",
            lines=lines,
            texts=texts,
            metadata=[
                KeyValuePair(key="robot", value=msg.robot),
                KeyValuePair(key="kind", value="subtask"),
                KeyValuePair(key="subtask_id", value=str(msg.subtask_id)),
                KeyValuePair(key="mode", value=msg.mode),
            ],
        )
        self._scene[TOPIC_SUBTASKS][msg.robot] = entity
        self._emit(self._subtasks, TOPIC_SUBTASKS, SceneUpdate(entities=[entity]), msg.t)

    def _goal(self, msg: NavGoal) -> None:
        rgb = robot_colour(msg.robot, self.order)
        x, y = msg.path[-1]
        entity = SceneEntity(
            timestamp=_stamp(msg.t),
            frame_id=FRAME,
            id=f"goal-{msg.robot}",
            metadata=[
                KeyValuePair(key="robot", value=msg.robot),
                KeyValuePair(key="kind", value="goal"),
                KeyValuePair(key="goal_id", value=str(msg.goal_id)),
            ],
            lines=[
                LinePrimitive(
                    type=LinePrimitiveLineType.LineStrip,
                    thickness=0.06,
                    points=_points(msg.path, z=0.15),
                    color=_colour(rgb),
                )
            ],
            spheres=[
                SpherePrimitive(
                    pose=Pose(position=Vector3(x=x, y=y, z=0.15), orientation=_yaw_quaternion(0)),
                    size=Vector3(x=0.5, y=0.5, z=0.5),
                    color=_colour(rgb),
                )
            ],
        )
        self._scene[TOPIC_GOALS][msg.robot] = entity
        self._emit(self._goals, TOPIC_GOALS, SceneUpdate(entities=[entity]), msg.t)

    # -- output ---------------------------------------------------------------------------
    def _emit(self, channel: Any, topic: str, msg: Any, t: float) -> None:
        channel.log(msg, log_time=ns(t))
        st = self.stats
        st.messages[topic] = st.messages.get(topic, 0) + 1
        st.first_t = t if st.first_t is None else min(st.first_t, t)
        st.last_t = t if st.last_t is None else max(st.last_t, t)

    def _log_line(self, t: float, level: str, name: str, text: str) -> None:
        msg = Log(
            timestamp=_stamp(t),
            level=_LOG_LEVELS.get(level, LogLevel.Info),
            message=text,
            name=name,
        )
        self._emit(self._log, TOPIC_LOG, msg, t)

    def _log_map(self) -> None:
        self._map_dirty = False
        self._next_map_t = self.t + self.map_period_s
        grid = self.team_map()
        if grid is None:
            return
        self._emit(self._map, TOPIC_MAP, map_grid_message(grid, self.t), self.t)
        known = ~grid.unknown
        share = None
        if self.observable is not None and self.observable.shape == grid.shape:
            share = int(np.count_nonzero(known & self.observable)) / max(
                1, int(self.observable.sum())
            )
        stats = {
            "t_s": self.t,
            "known_m2": float(np.count_nonzero(known)) * grid.cell_area_m2,
            "explored_share": share,
            "states": {r: v.state for r, v in self.robots.items()},
        }
        self._emit(self._stats, TOPIC_STATS, json.dumps(stats).encode(), self.t)

    def _log_regions(self) -> None:
        self._regions_dirty = False
        grid = self._geometry()
        if grid is None:
            return
        rois = {r: v.roi for r, v in self.robots.items() if v.roi is not None}
        msg = regions_grid_message(grid, rois, self.order, self.t)
        self._emit(self._regions, TOPIC_REGIONS, msg, self.t)

    def _log_paths(self, force: bool = False) -> None:
        for robot, view in self.robots.items():
            if not view.path or not view.path_dirty or (self.t < view.next_path_t and not force):
                continue
            view.path_dirty = False
            wait = max(self.path_period_s, self.path_s_per_pose * len(view.path))
            view.next_path_t = self.t + wait
            poses = [
                Pose(position=Vector3(x=x, y=y, z=0.0), orientation=_yaw_quaternion(yaw))
                for _, x, y, yaw in view.path
            ]
            msg = PosesInFrame(timestamp=_stamp(self.t), frame_id=FRAME, poses=poses)
            self._emit(self._path_channels[robot], path_topic(robot), msg, self.t)


_RECORDED: Final[tuple[type[Message], ...]] = (
    PoseMsg,
    MapUpdate,
    Subtask,
    NavGoal,
    Progress,
    LogLine,
    CenterStatus,
)
"""The messages a recording shows (the rest: clock, commands, navigation results)."""


# -- sinks ----------------------------------------------------------------------------------


@contextmanager
def open_recording(
    path: str | Path, context: foxglove.Context, *, overwrite: bool = False
) -> Iterator[foxglove.MCAPWriter]:
    """An MCAP file receiving every channel of ``context`` while inside; closed (and
    complete, with its summary and index) on the way out, also after an error. It is
    written next to its final name and moved there when closed, so ``path`` is never a
    half-written file."""
    target = Path(path)
    if target.exists() and not overwrite:
        raise FileExistsError(f"recording {target} exists; choose another name")
    if not target.parent.is_dir():
        raise FileNotFoundError(f"folder {target.parent} of the recording does not exist")
    part = target.with_name(f".{target.name}.partial")
    writer = foxglove.open_mcap(part, allow_overwrite=True, context=context)
    try:
        yield writer
    finally:
        writer.close()
        part.replace(target)


@dataclass
class LiveView:
    """A Foxglove WebSocket server serving a recorder's channels."""

    server: WebSocketServer
    host: str

    @property
    def port(self) -> int:
        return int(self.server.port)

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def banner(self) -> str:
        return (
            f"live view: open Foxglove (app.foxglove.dev or the desktop app), "
            f"'Open connection', Foxglove WebSocket, {self.url}"
        )

    def stop(self) -> None:
        self.server.stop()


class _Rejoin(ServerListener):
    """Tells the recorder when a viewer subscribes, so it sends the current state."""

    def __init__(self, recorder: Recorder) -> None:
        self.recorder = recorder

    def on_subscribe(self, client: Any, channel: Any) -> None:
        self.recorder.resend(str(channel.topic))


def start_live_view(
    context: foxglove.Context,
    host: str = "127.0.0.1",
    port: int = 8765,
    recorder: Recorder | None = None,
) -> LiveView:
    """Serve ``context``'s channels over the Foxglove WebSocket protocol (port 0: any free
    port); with ``recorder``, a viewer that subscribes gets the current map, regions,
    subtasks and goals at once. OSError with the address if it cannot listen."""
    try:
        server = foxglove.start_server(
            name="rgx",
            host=host,
            port=port,
            context=context,
            session_id=str(time.time_ns()),
            server_listener=_Rejoin(recorder) if recorder is not None else None,
        )
    except Exception as exc:  # the SDK raises its own error types for bind failures
        raise OSError(f"cannot serve the live view on {host}:{port}: {exc}") from exc
    return LiveView(server, host)


class RecordSession:
    """A recorder with its sinks: an MCAP file, a live view, or both; :meth:`close` logs
    what is pending and closes them (the file complete and in place)."""

    def __init__(
        self,
        *,
        record: Path | None = None,
        live: tuple[str, int] | None = None,
        robots: Sequence[str] = (),
        observable: BoolArray | None = None,
        metadata: dict[str, str] | None = None,
    ) -> None:
        """``metadata``: what the run is (map, method, seed...), written into the file as
        its ``rgx`` metadata record, with the robots in colour order."""
        self.context = foxglove.Context()
        self.path = record
        self.live: LiveView | None = None
        self._sinks = ExitStack()
        try:
            if record is not None:
                writer = self._sinks.enter_context(open_recording(record, self.context))
                info = {"robots": ",".join(robots), **(metadata or {})}
                writer.write_metadata(METADATA_NAME, {k: str(v) for k, v in info.items()})
            self.recorder = Recorder(self.context, robots=robots, observable=observable)
            if live is not None:
                self.live = start_live_view(self.context, *live, recorder=self.recorder)
                self._sinks.callback(self.live.stop)
        except BaseException:
            self._sinks.close()
            raise
        self.closed = False

    def close(self) -> dict[str, object]:
        """Finish and close; what was recorded (for the metrics)."""
        if self.closed:
            return {}
        self.closed = True
        try:
            stats = self.recorder.finish()
        finally:
            self._sinks.close()
        out: dict[str, object] = {
            "messages": dict(sorted(stats.messages.items())),
            "first_t_s": stats.first_t,
            "last_t_s": stats.last_t,
        }
        if self.path is not None and self.path.exists():
            out["path"] = str(self.path)
            out["bytes"] = self.path.stat().st_size
        return out


async def run_view(bus: Bus, recorder: Recorder, stop: asyncio.Event) -> None:
    """Feed ``recorder`` with everything on ``bus`` until ``stop`` is set (``rgx view``)."""
    everything = bus.subscribe("**", policy="fifo", depth=1 << 14)
    live = bus.watch_liveliness(Keys.ALIVE_ALL)
    try:
        while not stop.is_set():
            s = await everything.get(wait_s=0.1)
            while s is not None:
                recorder.feed_sample(s)
                s = everything.get_nowait()
            while (ev := live.get_nowait()) is not None:
                recorder.event(recorder.t, f"{ev.key} {'up' if ev.payload == b'1' else 'gone'}")
            recorder.advance(recorder.t)
    finally:
        everything.close()
        live.close()


# -- reading recordings back ----------------------------------------------------------------


class RecordingError(ValueError):
    """A file that is not a readable rgx recording (the message says which and why)."""


def topic_robot(topic: str, topic_of: Callable[[str], str]) -> str | None:
    """The robot ``r`` with ``topic_of(r) == topic`` (``topic_of``: :func:`pose_topic` or
    :func:`path_topic`), or None."""
    prefix, suffix = topic_of("\x00").split("\x00")
    long_enough = len(topic) > len(prefix) + len(suffix)
    if long_enough and topic.startswith(prefix) and topic.endswith(suffix):
        return topic[len(prefix) : len(topic) - len(suffix)]
    return None


def find_recording(path: Path) -> Path:
    """``path`` if it is an ``.mcap`` file (or the ``.mcap.partial`` of a killed writer);
    the one ``*.mcap`` in it if it is a folder.

    FileNotFoundError if it does not exist; ValueError if it is another kind of file or a
    folder with no or several recordings (naming what it holds)."""
    p = Path(path)
    if p.is_dir():
        found = sorted(q for q in p.glob("*.mcap") if q.is_file())
        if len(found) == 1:
            return found[0]
        if not found:
            raise ValueError(f"folder {p} holds no *.mcap recording")
        names = ", ".join(q.name for q in found[:5]) + (", ..." if len(found) > 5 else "")
        raise ValueError(f"folder {p} holds {len(found)} recordings ({names}); name one of them")
    if not p.exists():
        raise FileNotFoundError(f"recording {p} does not exist")
    if p.suffix.lower() != ".mcap" and not p.name.lower().endswith(".mcap.partial"):
        # (a killed writer leaves its recording as .NAME.mcap.partial: that one is taken)
        raise ValueError(f"{p} is not an MCAP recording (expected a .mcap file or a folder)")
    return p


@dataclass(frozen=True)
class RecordedChannel:
    id: int
    topic: str
    schema_name: str
    """The schema's name (``foxglove.Grid``...), "" for a channel without a schema."""
    encoding: str
    """The message encoding: ``protobuf`` or ``json``."""


@dataclass(frozen=True, eq=False)
class RecordedMessage:
    """One message of a recording, decoded when :attr:`message` is first asked for."""

    channel: RecordedChannel
    log_time_ns: int
    data: bytes = field(repr=False)
    _decode: Callable[[RecordedMessage], Any] = field(repr=False)

    @property
    def topic(self) -> str:
        return self.channel.topic

    @property
    def schema_name(self) -> str:
        return self.channel.schema_name

    @property
    def t(self) -> float:
        return self.log_time_ns / 1e9

    @cached_property
    def message(self) -> Any:
        """The decoded message: a foxglove protobuf object, or a dict for JSON channels
        (RecordingError if it cannot be decoded)."""
        return self._decode(self)


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


class RecordingReader:
    """An MCAP recording opened for reading: what it holds (:attr:`channels`,
    :attr:`robots`, the time span, the run's :attr:`metadata`) and its :meth:`messages`.

    A complete recording (one with a summary) is read in log-time order through its index.
    One cut short (a killed writer leaves no summary) is read in file order up to the cut:
    once when opened, to learn its channels and time span, and again for each
    :meth:`messages`. Every error of the MCAP library becomes a one-line
    :class:`RecordingError` naming the file; FileNotFoundError for a missing file.
    """

    def __init__(self, path: str | Path) -> None:
        from mcap.exceptions import InvalidMagic
        from mcap.reader import make_reader
        from mcap_protobuf.decoder import DecoderFactory

        self.path = Path(path)
        if not self.path.exists():
            raise FileNotFoundError(f"recording {self.path} does not exist")
        if not self.path.is_file():
            raise RecordingError(f"recording {self.path} is not a file")
        if self.path.stat().st_size == 0:
            raise RecordingError(
                f"recording {self.path} is empty (0 bytes), not a readable MCAP file"
            )
        self.metadata: dict[str, str] = {}
        """The run's :data:`METADATA_NAME` metadata record (empty without one)."""
        self.counts: dict[str, int] | None = None
        """Messages per topic, from the summary (None without one)."""
        self.cut: str | None = None
        """Why a recording cut short ends where it does (None if it does not)."""
        self.start_ns = self.end_ns = 0
        """Log times of the first and last message (0 without messages)."""
        self._channels: dict[int, RecordedChannel] = {}
        self._schemas: dict[int, Any] = {}  # by channel id (mcap Schema or None)
        self._factory = DecoderFactory()
        self._decoders: dict[int, Callable[[bytes], Any]] = {}
        with self.path.open("rb") as f:
            try:
                reader = make_reader(f)
                summary = reader.get_summary()
            except InvalidMagic as exc:
                raise self._error(exc) from None
            except Exception:
                summary = None  # no usable summary: read it in file order
            self.complete = summary is not None and bool(
                summary.statistics or summary.chunk_indexes
            )
            if summary is not None and self.complete:
                self._summary(summary)
                try:
                    for record in reader.iter_metadata():
                        self._metadata(record)
                except Exception as exc:
                    raise self._error(exc) from None
        if not self.complete:
            self._scan()
        self.channels = [self._channels[i] for i in sorted(self._channels)]
        """In channel-id order."""
        self.topics = [c.topic for c in self.channels]
        self.robots = [r for t in self.topics if (r := topic_robot(t, pose_topic)) is not None]
        """The robots with a pose channel, in channel-id order."""

    def _error(self, exc: BaseException | str) -> RecordingError:
        why = exc if isinstance(exc, str) else _first_line(exc)
        return RecordingError(f"recording {self.path} is not a readable MCAP file: {why}")

    def _summary(self, summary: Any) -> None:
        for channel in summary.channels.values():
            self._channel(channel, summary.schemas.get(channel.schema_id))
        stats = summary.statistics
        if stats is not None:
            counts = stats.channel_message_counts.items()
            self.counts = {summary.channels[cid].topic: n for cid, n in counts}
        if stats is not None and stats.message_count > 0:
            self.start_ns, self.end_ns = stats.message_start_time, stats.message_end_time
        elif summary.chunk_indexes:
            self.start_ns = min(c.message_start_time for c in summary.chunk_indexes)
            self.end_ns = max(c.message_end_time for c in summary.chunk_indexes)

    def _channel(self, channel: Any, schema: Any) -> None:
        name = schema.name if schema is not None else ""
        self._channels[channel.id] = RecordedChannel(
            channel.id, channel.topic, name, channel.message_encoding
        )
        self._schemas[channel.id] = schema

    def _metadata(self, record: Any) -> None:
        if record.name == METADATA_NAME:
            self.metadata = dict(record.metadata)

    def _scan(self) -> None:
        """Channels, metadata and time span of a recording without a summary."""
        n = 0
        for _, t, _ in self._stream():
            self.start_ns = t if n == 0 else min(self.start_ns, t)
            self.end_ns = max(self.end_ns, t)
            n += 1
        if n == 0:
            raise self._error(
                f"no complete message ({self.cut})" if self.cut else "it holds no messages"
            )

    def _stream(self) -> Iterator[tuple[RecordedChannel, int, bytes]]:
        """(channel, log time, data) in file order, up to the first unreadable record (its
        error in :attr:`cut`)."""
        from mcap.records import Channel, Metadata, Schema
        from mcap.records import Message as McapMessage
        from mcap.stream_reader import StreamReader

        schemas: dict[int, Any] = {}
        with self.path.open("rb") as f:
            try:  # (the caller's errors do not come in here: only the MCAP library's)
                for record in StreamReader(f, skip_magic=False).records:
                    if isinstance(record, Schema):
                        schemas[record.id] = record
                    elif isinstance(record, Channel):
                        self._channel(record, schemas.get(record.schema_id))
                    elif isinstance(record, Metadata):
                        self._metadata(record)
                    elif isinstance(record, McapMessage) and record.channel_id in self._channels:
                        yield self._channels[record.channel_id], record.log_time, record.data
            except Exception as exc:
                self.cut = _first_line(exc)

    def messages(
        self, topics: Iterable[str] | Callable[[str], bool] | None = None
    ) -> Iterator[RecordedMessage]:
        """The messages (those on ``topics``, or on the topics it accepts) in log-time order,
        or in file order up to the cut for a recording cut short (with a warning there)."""
        from mcap.reader import make_reader

        if topics is None:
            wanted = set(self.topics)
        elif callable(topics):
            wanted = {t for t in self.topics if topics(t)}
        else:
            wanted = set(topics)
        if not wanted:
            return
        if not self.complete:
            n = 0
            for channel, t, data in self._stream():
                if channel.topic in wanted:
                    n += 1
                    yield RecordedMessage(channel, t, data, self._decode)
            if self.cut is not None:
                to = f"read its first {n} messages, to t = {self.end_ns / 1e9:.0f} s"
                log.warning("recording %s is cut short (%s): %s", self.path, self.cut, to)
            return
        with self.path.open("rb") as f:
            only = None if topics is None else sorted(wanted)
            try:  # (the caller's errors do not come in here: only the MCAP library's)
                for _, c, m in make_reader(f).iter_messages(topics=only, log_time_order=True):
                    yield RecordedMessage(self._channels[c.id], m.log_time, m.data, self._decode)
            except Exception as exc:
                raise self._error(exc) from None

    def _decode(self, msg: RecordedMessage) -> Any:
        channel = msg.channel
        try:
            decoder = self._decoders.get(channel.id)
            if decoder is None:
                if channel.encoding == "json":
                    decoder = json.loads
                else:
                    decoder = self._factory.decoder_for(channel.encoding, self._schemas[channel.id])
                if decoder is None:
                    raise RecordingError(
                        f"channel {channel.topic} is {channel.encoding or 'not encoded'}, "
                        "not protobuf or JSON"
                    )
                self._decoders[channel.id] = decoder
            return decoder(msg.data)
        except Exception as exc:
            raise RecordingError(
                f"recording {self.path}: cannot decode a {channel.topic} message: "
                f"{_first_line(exc)}"
            ) from None


def read_recording(
    path: str | Path, topics: Iterable[str] | Callable[[str], bool] | None = None
) -> Iterator[RecordedMessage]:
    """The messages of a recording (see :meth:`RecordingReader.messages`)."""
    return RecordingReader(path).messages(topics)


def recording_counts(path: str | Path) -> dict[str, int]:
    """Messages per topic, from the recording's summary (RecordingError without one)."""
    reader = RecordingReader(path)
    if reader.counts is None:
        raise RecordingError(f"recording {reader.path} has no summary (was it cut short?)")
    return reader.counts
