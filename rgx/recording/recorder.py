"""The :class:`Recorder`: fed the team's messages (decoded, with their keys), it logs
them on the Foxglove channels, stamped with simulated time, to every sink of its context.
"""

from __future__ import annotations

import json
import logging
import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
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
    KeyValuePair,
    LinePrimitive,
    LinePrimitiveLineType,
    Log,
    LogLevel,
    Pose,
    PoseInFrame,
    PosesInFrame,
    SceneEntity,
    SceneEntityDeletion,
    SceneEntityDeletionType,
    SceneUpdate,
    SpherePrimitive,
    TextPrimitive,
    Vector3,
)

from rgx.algo.grid import BoolArray, OccupancyGrid, merge_grids
from rgx.protocol import (
    GLOBAL,
    CenterStatus,
    DropCounter,
    LogLine,
    MapUpdate,
    Message,
    NavGoal,
    Progress,
    Subtask,
    topic_of,
)
from rgx.protocol import Pose as PoseMsg
from rgx.recording.channels import (
    _LOG_LEVELS,
    _STATS_SCHEMA,
    FRAME,
    MAP_BASE_ID,
    MAP_COLOURS,
    MAP_TILE_PREFIX,
    REGION_TILE_PREFIX,
    TOPIC_GOALS,
    TOPIC_LOG,
    TOPIC_MAP,
    TOPIC_MAP_TILES,
    TOPIC_REGION_TILES,
    TOPIC_REGIONS,
    TOPIC_STATS,
    TOPIC_SUBTASKS,
    _colour,
    _points,
    _RobotView,
    _stamp,
    _yaw_quaternion,
    cell_states,
    changed_tiles,
    map_base_entity,
    map_grid_message,
    ns,
    outline_segments,
    path_topic,
    pose_topic,
    region_colours,
    region_values,
    regions_grid_message,
    robot_colour,
    tile_entities,
)
from rgx.transport.bus import Sample

log = logging.getLogger("rgx.record")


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
    most every ``pose_period_s`` per robot. The map and the regions go out as the tiles
    that changed (``/map/tiles``, ``/regions/tiles``), so that their bytes grow with what
    changed, not with the map; the whole grids (``/map``, ``/regions``) go out as
    keyframes, for seeking and for the exporters: the first, one when a viewer subscribes,
    the last, and in between no more bytes than ``keyframe_bytes_per_s`` per simulated
    second (a 50 x 30 m map at 0.1 m every 75 s, a 200 x 200 m one every 2000 s).
    A trajectory (the whole path so far, in one message) is logged every
    ``path_period_s``, or every ``path_s_per_pose`` per pose in it when that is longer, so
    that a trajectory costs a constant number of bytes per second of the
    run. :meth:`finish` logs what is still pending.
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
        keyframe_bytes_per_s: float = 10_000.0,
        tile_refresh_s: float = 60.0,
    ) -> None:
        self.context = context
        self.order: list[str] = list(robots)
        self.observable = observable
        self.map_period_s = map_period_s
        self.path_period_s = path_period_s
        self.path_s_per_pose = path_s_per_pose
        self.pose_period_s = pose_period_s
        self.path_spacing_m = path_spacing_m
        self.keyframe_bytes_per_s = keyframe_bytes_per_s
        self.tile_refresh_s = max(tile_refresh_s, 1e-9)
        self._tiles_t: dict[str, float] = {}
        """When each tile channel was last logged."""
        self.robots: dict[str, _RobotView] = {}
        self.global_map: OccupancyGrid | None = None
        self.t = 0.0
        self._map_dirty = False
        self._regions_dirty = False
        self._next_map_t = 0.0
        self.drops = DropCounter(log)
        self.stats = RecordingStats()
        self._scene: dict[str, dict[str, SceneEntity]] = {
            TOPIC_SUBTASKS: {},
            TOPIC_GOALS: {},
            TOPIC_MAP_TILES: {},
            TOPIC_REGION_TILES: {},
        }
        """The latest entity of each id on the scene channels (for viewers joining): per
        robot for subtasks and goals, per tile for the tiles."""
        self._values: dict[str, npt.NDArray[np.uint8] | None] = {
            TOPIC_MAP_TILES: None,
            TOPIC_REGION_TILES: None,
        }
        """What the tiles sent so far show: cell states, robot per cell."""
        self._next_keyframe_t = {TOPIC_MAP: -math.inf, TOPIC_REGIONS: -math.inf}
        self._resend: set[str] = set()
        self._resend_lock = threading.Lock()
        self._pose_channels: dict[str, PoseInFrameChannel] = {}
        self._path_channels: dict[str, PosesInFrameChannel] = {}
        ctx = context
        self._map = GridChannel(TOPIC_MAP, context=ctx)
        self._regions = GridChannel(TOPIC_REGIONS, context=ctx)
        self._map_tiles = SceneUpdateChannel(TOPIC_MAP_TILES, context=ctx)
        self._region_tiles = SceneUpdateChannel(TOPIC_REGION_TILES, context=ctx)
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
        """A sample off the bus; ``decoded``: its message if the caller decoded it already.
        Map tiles are not taken here: a map comes whole through :meth:`feed`, once the
        caller's :class:`~rgx.transport.maplink.MapLink` has rebuilt it."""
        topic = topic_of(s.key)
        if topic is None or topic.type not in _RECORDED:
            return
        msg = decoded if isinstance(decoded, topic.type) else None
        if msg is None:
            msg = self.drops.parse(s.key, s.payload, topic.type)
        if msg is not None:
            self.feed(s.key, msg)  # held to its key there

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
        channels = {
            TOPIC_SUBTASKS: self._subtasks,
            TOPIC_GOALS: self._goals,
            TOPIC_MAP_TILES: self._map_tiles,
            TOPIC_REGION_TILES: self._region_tiles,
        }
        for topic in topics:
            if topic == TOPIC_MAP:
                self._map_dirty = True
                self._next_map_t = self.t
                self._next_keyframe_t[TOPIC_MAP] = -math.inf
            elif topic == TOPIC_REGIONS:
                self._regions_dirty = any(v.roi is not None for v in self.robots.values())
                self._next_keyframe_t[TOPIC_REGIONS] = -math.inf
            elif self._scene.get(topic):
                update = SceneUpdate(entities=list(self._scene[topic].values()))
                self._emit(channels[topic], topic, update, self.t)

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
        """Log everything still pending (the last map, the whole trajectories) and the last
        keyframes."""
        self._next_keyframe_t = dict.fromkeys(self._next_keyframe_t, -math.inf)
        if self._map_dirty or self._values[TOPIC_MAP_TILES] is not None:
            self._log_map()
        if self._regions_dirty or self._values[TOPIC_REGION_TILES] is not None:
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
        self._log_tiles(TOPIC_MAP_TILES, grid, cell_states(grid))
        if self._keyframe_due(TOPIC_MAP, grid):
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
        self._log_tiles(TOPIC_REGION_TILES, grid, region_values(grid.shape, rois, self.order))
        if self._keyframe_due(TOPIC_REGIONS, grid):
            msg = regions_grid_message(grid, rois, self.order, self.t)
            self._emit(self._regions, TOPIC_REGIONS, msg, self.t)

    def _keyframe_due(self, topic: str, grid: OccupancyGrid) -> bool:
        """Whether the whole grid goes out now; if so, when the next one may."""
        if self.t < self._next_keyframe_t[topic]:
            return False
        whole = grid.data.size * 5  # bytes per cell of the map's and the regions' grids
        wait = max(self.map_period_s, whole / max(self.keyframe_bytes_per_s, 1e-9))
        self._next_keyframe_t[topic] = self.t + wait
        return True

    def _log_tiles(self, topic: str, grid: OccupancyGrid, values: npt.NDArray[np.uint8]) -> None:
        """Log the tiles of ``values`` that differ from what the tiles sent so far show,
        and again the tiles sent longest ago, so that each is sent at least once every
        ``tile_refresh_s``: a viewer that lost an update (the live view drops the oldest
        messages of a client that cannot keep up) shows the whole map again within that."""
        old = self._values[topic]
        kept = self._scene[topic]  # in the order they were last sent
        deletions = []
        entities = []
        if old is None or old.shape != values.shape:
            if old is not None:  # another geometry: the old tiles go
                deletions.append(SceneEntityDeletion(type=SceneEntityDeletionType.All))
                kept.clear()
            old = None
            if topic == TOPIC_MAP_TILES:
                kept[MAP_BASE_ID] = map_base_entity(grid, self.t)
                entities.append(kept[MAP_BASE_ID])
        tiles = changed_tiles(values, old)
        self._values[topic] = values
        if topic == TOPIC_MAP_TILES:
            prefix, colours, channel = MAP_TILE_PREFIX, MAP_COLOURS, self._map_tiles
        else:
            prefix, colours = REGION_TILE_PREFIX, region_colours(self.order)
            channel = self._region_tiles
        changed = {f"{prefix}{ti}-{tj}" for ti, tj in tiles}
        elapsed = self.t - self._tiles_t.get(topic, self.t)
        self._tiles_t[topic] = self.t
        due = math.ceil(len(kept) * elapsed / self.tile_refresh_s) if kept else 0
        for key in [k for k in kept if k not in changed][:due]:  # sent longest ago
            entities.append(kept.pop(key))
            kept[key] = entities[-1]
        for (ti, tj), entity in zip(
            tiles, tile_entities(values, grid, tiles, colours, prefix, self.t), strict=True
        ):
            key = f"{prefix}{ti}-{tj}"
            kept.pop(key, None)
            kept[key] = entity
            entities.append(entity)
        if entities or deletions:
            update = SceneUpdate(deletions=deletions, entities=entities)
            self._emit(channel, topic, update, self.t)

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
