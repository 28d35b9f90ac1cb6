"""The world simulator: ground truth, robot motion, range sensors and navigation.

:class:`WorldSim` is the pure core (no asyncio, no bus, no wall clock): it holds the
ground-truth grid and, per robot, a pose, the odometry, the robot's *known* map (what its
own sensor has seen) and the navigation goal it is executing. Time is passed in, and the
same calls always give the same results.

Navigation plans on the robot's known map only. A goal's path is followed when it is
collision free there; otherwise the simulator plans its own path
(:func:`rgx.algo.navigation.plan_path`: over known cells that keep the robot radius from
every known obstacle, or over any known free cell when no such path exists).

Robots are points: they never enter a cell that is occupied in the ground truth (every
cell a move crosses is checked), and they do **not** collide with each other; two robots
may share a cell. The radius only shapes the paths that navigation plans.

What the world publishes, and when, is the core's too (:class:`Schedule`,
:meth:`WorldSim.due`: one rate limiter, the sequence numbers, the maps' encoding cache),
so that the live simulator and the benchmark publish by the same rules.
:func:`run_sim` is the asynchronous runner: it advances simulated time at ``time_scale``
simulated seconds per real second, receives goals and commands from the bus, and
publishes what the core has due, and navigation results.

May import: rgx.node, rgx.transport, rgx.protocol, rgx.algo.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Annotated, Final, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from rgx.algo.grid import UNKNOWN, BoolArray, CellArray, FloatArray, IntArray, OccupancyGrid
from rgx.algo.navigation import (
    NoPathError,
    PlanMask,
    PlannedPath,
    cell_of,
    path_clear,
    plan_path,
    polyline_length,
    segment_clear,
)
from rgx.algo.sensor import scan_window
from rgx.algo.traversable import TraversableMask
from rgx.protocol import (
    GLOBAL,
    Clock,
    Command,
    DropCounter,
    GridPayload,
    Keys,
    MapTiles,
    MapUpdate,
    Message,
    NavGoal,
    NavResult,
    NavStatus,
    Pose,
    encode,
    valid_robot_id,
)
from rgx.transport.bus import Bus, Subscription
from rgx.transport.maplink import MapLink

log = logging.getLogger("rgx.sim_world")

REACHED_TOLERANCE_M: Final = 0.05
"""A goal is reached when the robot is this close to the last waypoint [m]."""
TRAJECTORY_SPACING_M: Final = 0.1
"""A trajectory sample is kept once the robot moved this far from the previous one [m]."""

Positive = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
Rate = Annotated[float, Field(gt=0.0, le=1000.0, allow_inf_nan=False)]


class SimSettings(BaseModel):
    """Simulator parameters. Distances in metres, times in seconds, rates in hertz of
    *real* (wall-clock) time unless the name says otherwise."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    speed_mps: Annotated[float, Field(gt=0.0, le=100.0, allow_inf_nan=False)] = 1.0
    """Robot maximum speed [m per simulated second]."""
    sensor_range_m: Annotated[float, Field(gt=0.0, le=100.0, allow_inf_nan=False)] = 6.0
    """Range sensor radius [m]; beams stop at the first occupied cell."""
    robot_radius_m: Annotated[float, Field(ge=0.0, le=10.0, allow_inf_nan=False)] = 0.3
    """Clearance navigation keeps from known obstacles when it can [m]."""
    time_scale: Annotated[float, Field(gt=0.0, le=1000.0, allow_inf_nan=False)] = 1.0
    """Simulated seconds per real second (the CLI's ``--speed``)."""
    tick_hz: Rate = 20.0
    """Simulation steps per real second."""
    pose_hz: Rate = 10.0
    """Pose messages per robot per real second."""
    map_hz: Rate = 2.0
    """Map messages per robot per real second."""
    clock_hz: Rate = 10.0
    """Clock messages per real second."""
    max_step_s: Positive = 0.5
    """Most simulated time one tick advances, so a stalled loop does not teleport robots."""
    nav_timeout_factor: Annotated[float, Field(ge=1.0, allow_inf_nan=False)] = 3.0
    """A goal times out after factor * path length / speed + extra [simulated s]."""
    nav_timeout_extra_s: Annotated[float, Field(ge=0.0, allow_inf_nan=False)] = 10.0


# -- the publishing schedule ---------------------------------------------------------------


class Every:
    """A rate limiter on a clock: due once per period, without bursts after a stall.

    ``slack``: the share of a period early that still counts (the live simulator's tick
    jitter; 0 on the benchmark's exact clock). After a stall the next one is due at once,
    then once per period again.
    """

    def __init__(self, hz: float, slack: float = 0.0) -> None:
        self.period = 1.0 / hz
        self.slack = slack
        self.next: float | None = None

    def due(self, now: float) -> bool:
        if self.next is not None and now + 1e-9 < self.next - self.slack * self.period:
            return False
        self.next = now + self.period if self.next is None else max(self.next + self.period, now)
        return True


@dataclass(frozen=True)
class Schedule:
    """What the world publishes, and how often (hertz of the clock that
    :meth:`WorldSim.due` is given: real time live, simulated time in the benchmark)."""

    pose_hz: float
    map_hz: float
    clock_hz: float | None = None
    """None: no clock messages (the benchmark's cores are handed the time)."""
    slack: float = 0.0
    """See :class:`Every`."""
    time_scale: float = 1.0
    """The clock messages' ``speed``."""

    @classmethod
    def live(cls, settings: SimSettings) -> Schedule:
        """The live simulator's: its real-time rates, a quarter period of tick jitter."""
        return cls(
            settings.pose_hz,
            settings.map_hz,
            settings.clock_hz,
            slack=0.25,
            time_scale=settings.time_scale,
        )


# -- results of the core ---------------------------------------------------------------------


Route = Literal["given", "planned", "connected"]
"""``given``: the goal's path as sent; ``planned``: the simulator's own path to the last
point; ``connected``: a planned path to the goal path's first point, then the goal path."""


GoalDecision = Literal["accepted", "unreachable", "unknown_robot", "stale"]


@dataclass(frozen=True)
class GoalOutcome:
    """What :meth:`WorldSim.handle_goal` did.

    Attributes:
        decision: ``accepted`` (the robot now drives), ``unreachable`` (a NavResult says
            so), ``unknown_robot`` (the goal was ignored; the caller counts it) or
            ``stale`` (older than a goal already taken: a late, reordered message; ignored).
        results: messages to publish: the pre-empted goal's "cancelled" and/or the new
            goal's "unreachable".
        route: how the path was made (``None`` unless accepted).
        path: the path (``None`` unless accepted).
    """

    decision: GoalDecision
    results: tuple[NavResult, ...] = ()
    route: Route | None = None
    path: PlannedPath | None = None


# -- the core ---------------------------------------------------------------------------------


@dataclass
class _Goal:
    goal_id: int
    waypoints: FloatArray
    """(n, 2) world points [m]; the robot's position when the goal started first."""
    length_m: float
    started_s: float
    deadline_s: float
    detail: str
    next_index: int = 1


@dataclass
class _Robot:
    x: float
    y: float
    yaw: float
    known: CellArray
    odometry_m: float = 0.0
    scan_xy: tuple[float, float] = (math.nan, math.nan)
    """Where the last scan was taken [m]."""
    map_version: int = 0
    goal: _Goal | None = None
    trajectory: list[tuple[float, float, float]] = field(default_factory=list)
    last_goal: tuple[float, int] = (-math.inf, -1)
    """(t, goal_id) of the newest goal taken: an older one arriving late is ignored."""
    snapshot: OccupancyGrid | None = None
    """The known map as a read-only grid, made on demand; None once the map changes."""
    clearance: TraversableMask | None = None
    """The traversable mask of what navigation plans on, kept between goals."""
    sensed: list[IntArray] | None = None
    """With ``journal``: the flat indices of the cells seen first since the last
    :meth:`WorldSim.take_sensed`, one array per scan."""


class WorldSim:
    """The simulated world: robots on a ground-truth grid (pure, deterministic).

    Robots are points that never enter a truth-occupied cell; they do not collide with
    each other. Navigation plans on each robot's own known map merged with the team's
    shared map (:meth:`share_map`, the center's merged map), as a robot's navigation stack
    does when it receives the team map; sensing and the published local maps stay the
    robot's own.

    Args:
        truth: the ground-truth grid.
        starts: robot id -> start pose (x [m], y [m], yaw [rad]) on a truth-free cell.
        settings: simulator parameters (speed, sensor, radius, navigation timeouts).
        start_time_s: simulated time of the first trajectory samples.
        schedule: what :meth:`due` publishes and how often (default: the live
            simulator's, :meth:`Schedule.live`).
        journal: keep, per robot, the cells it sees first, for :meth:`take_sensed` (the
            benchmark counts the team's coverage by them, not by a pass over every map).

    Raises:
        ValueError: an invalid robot id, or a start pose outside the map or not on a
            free cell.
    """

    def __init__(
        self,
        truth: OccupancyGrid,
        starts: Mapping[str, Sequence[float]],
        settings: SimSettings,
        *,
        start_time_s: float = 0.0,
        schedule: Schedule | None = None,
        journal: bool = False,
    ) -> None:
        if not starts:
            raise ValueError("the simulator needs at least one robot")
        self.truth = truth
        self.settings = settings
        self.schedule = schedule or Schedule.live(settings)
        sch = self.schedule
        self._clock_rate = Every(sch.clock_hz, sch.slack) if sch.clock_hz is not None else None
        self._pose_rate = Every(sch.pose_hz, sch.slack)
        self._map_rate = Every(sch.map_hz, sch.slack)
        self._pose_seq = 0
        self._map_seq = 0
        self._map_cache: dict[str, tuple[int, GridPayload]] = {}
        self._free_truth = np.asarray(~truth.occupied, dtype=bool)
        """Cells a robot may enter: everything that is not occupied in the ground truth."""
        self._shared: CellArray | None = None
        self._robots: dict[str, _Robot] = {}
        for rid, pose in starts.items():
            if not valid_robot_id(rid):
                raise ValueError(f"invalid robot id {rid!r}")
            if len(pose) < 2:
                raise ValueError(f"start pose of {rid} needs x and y, got {list(pose)}")
            x, y = float(pose[0]), float(pose[1])
            yaw = float(pose[2]) if len(pose) > 2 else 0.0
            cell = cell_of(truth, (x, y))
            if cell is None or not truth.free[cell]:
                raise ValueError(f"start pose of {rid} ({x:g}, {y:g}) is not on a free cell")
            robot = _Robot(x, y, yaw, np.full(truth.shape, UNKNOWN, dtype=np.int8))
            if journal:
                robot.sensed = []
            robot.trajectory.append((start_time_s, x, y))
            self._robots[rid] = robot
            self._sense(robot)

    # -- accessors ------------------------------------------------------------------------
    @property
    def robots(self) -> tuple[str, ...]:
        """Robot ids, in the order they were given."""
        return tuple(self._robots)

    def known(self, robot: str) -> OccupancyGrid:
        """The robot's known map (truth values where seen, UNKNOWN elsewhere), as a
        read-only copy: the same grid until the map changes (see :meth:`map_version`)."""
        r = self._robots[robot]
        if r.snapshot is None:
            data = r.known.copy()
            data.flags.writeable = False
            r.snapshot = self.truth.with_valid_data(data)
        return r.snapshot

    def take_sensed(self, robot: str) -> IntArray:
        """The flat indices (into the grid's cells, row-major) of the cells ``robot`` has
        seen for the first time since the last call, each once: the start's scan on the
        first call. Its known map only ever gains cells, so these are all it gained.
        RuntimeError unless the simulator keeps a journal."""
        r = self._robots[robot]
        if r.sensed is None:
            raise RuntimeError("take_sensed needs a WorldSim made with journal=True")
        taken = np.concatenate(r.sensed) if r.sensed else np.zeros(0, dtype=np.intp)
        r.sensed = []
        return taken

    def map_version(self, robot: str) -> int:
        """Increases whenever the robot's known map changes (for caching encodings)."""
        return self._robots[robot].map_version

    def position(self, robot: str) -> tuple[float, float, float]:
        """(x [m], y [m], yaw [rad])."""
        r = self._robots[robot]
        return (r.x, r.y, r.yaw)

    def odometry(self, robot: str) -> float:
        """Distance driven since the start [m]."""
        return self._robots[robot].odometry_m

    def trajectory(self, robot: str) -> list[tuple[float, float, float]]:
        """Samples (t [simulated s], x [m], y [m]), one each time the robot has moved at
        least :data:`TRAJECTORY_SPACING_M` since the previous one."""
        return list(self._robots[robot].trajectory)

    def current_goal(self, robot: str) -> int:
        """The goal id being executed, or -1."""
        goal = self._robots[robot].goal
        return -1 if goal is None else goal.goal_id

    def waypoints(self, robot: str) -> FloatArray | None:
        """The path of the current goal (n, 2) [m], or None."""
        goal = self._robots[robot].goal
        return None if goal is None else goal.waypoints.copy()

    def pose_message(self, robot: str, seq: int, now: float) -> Pose:
        r = self._robots[robot]
        return Pose(
            robot=robot,
            seq=seq,
            t=now,
            x=r.x,
            y=r.y,
            yaw=r.yaw,
            odometry_m=r.odometry_m,
            goal_id=self.current_goal(robot),
        )

    def map_message(self, robot: str, seq: int, now: float) -> MapUpdate:
        """The robot's whole known map (the same payload while it has not changed; the
        wire sends only the tiles that changed, :mod:`rgx.transport.tiles`)."""
        version = self.map_version(robot)
        cached = self._map_cache.get(robot)
        if cached is None or cached[0] != version:
            cached = (version, GridPayload.wrap(self.known(robot)))
            self._map_cache[robot] = cached
        return MapUpdate(source=robot, seq=seq, t=now, grid=cached[1])

    # -- publishing -----------------------------------------------------------------------
    @property
    def pose_rounds(self) -> int:
        """How many times :meth:`due` has published every robot's pose."""
        return self._pose_seq

    def due(self, rate_now: float, t: float) -> list[tuple[str, Message]]:
        """What is due by the schedule at ``rate_now`` (on the schedule's clock), stamped
        with the simulated time ``t``: the clock, then every robot's pose, then every
        robot's map."""
        out: list[tuple[str, Message]] = []
        if self._clock_rate is not None and self._clock_rate.due(rate_now):
            out.append((Keys.CLOCK, Clock(t=t, speed=self.schedule.time_scale)))
        if self._pose_rate.due(rate_now):
            out += [(Keys.pose(r), self.pose_message(r, self._pose_seq, t)) for r in self.robots]
            self._pose_seq += 1
        if self._map_rate.due(rate_now):
            out += self.all_maps(t)
        return out

    def all_maps(self, t: float) -> list[tuple[str, Message]]:
        """Every robot's map now, out of schedule (for a center that just came up)."""
        out: list[tuple[str, Message]] = [
            (Keys.maps(r), self.map_message(r, self._map_seq, t)) for r in self.robots
        ]
        self._map_seq += 1
        return out

    # -- navigation -----------------------------------------------------------------------
    def handle_goal(self, goal: NavGoal, now: float) -> GoalOutcome:
        """Start driving ``goal.robot`` to the goal; pre-empts the goal it was executing.

        The pre-empted goal gets a "cancelled" result, unless the new goal has the same
        id (a re-sent goal replaces its namesake silently). A goal with no path on the
        robot's known map gets "unreachable" at once and leaves the robot standing.
        ``now`` is the simulated time [s].
        """
        robot = self._robots.get(goal.robot)
        if robot is None:
            return GoalOutcome("unknown_robot")
        # Goals are ordered by their time, then id (a restarted client counts ids from 1
        # again, at a later time); a goal sent again has the same (t, id) and is taken.
        if (goal.t, goal.goal_id) < robot.last_goal:
            return GoalOutcome("stale")
        robot.last_goal = (goal.t, goal.goal_id)
        results: list[NavResult] = []
        old = robot.goal
        if old is not None and old.goal_id != goal.goal_id:
            results.append(self._result(goal.robot, old.goal_id, now, "cancelled", "pre-empted"))
        robot.goal = None
        try:
            route, path = self._route(robot, goal)
        except NoPathError as exc:
            results.append(self._result(goal.robot, goal.goal_id, now, "unreachable", exc.reason))
            return GoalOutcome("unreachable", tuple(results))
        s = self.settings
        detail = f"{route} path, {path.mask} mask"
        if path.snapped_m > 0.0:
            detail += f", goal moved {path.snapped_m:.2f} m"
        robot.goal = _Goal(
            goal_id=goal.goal_id,
            waypoints=path.waypoints,
            length_m=path.length_m,
            started_s=now,
            deadline_s=now
            + s.nav_timeout_factor * path.length_m / s.speed_mps
            + s.nav_timeout_extra_s,
            detail=detail,
        )
        return GoalOutcome("accepted", tuple(results), route, path)

    def share_map(self, grid: OccupancyGrid) -> bool:
        """Take the team's merged map for navigation; False (ignored) if its geometry is not
        the world's."""
        if (
            grid.shape != self.truth.shape
            or grid.resolution != self.truth.resolution
            or grid.origin != self.truth.origin
        ):
            return False
        self._shared = grid.data  # replaced, never modified in place
        return True

    def nav_map(self, robot: str) -> OccupancyGrid:
        """What ``robot``'s navigation plans on: its own map, gaps filled from the shared map
        (an obstacle in either counts)."""
        return self.truth.with_valid_data(self._nav_cells(self._robots[robot]))

    def _nav_cells(self, robot: _Robot) -> CellArray:
        shared = self._shared
        if shared is None:
            return robot.known
        # The larger state of the two, as UNKNOWN < FREE < OCCUPIED (OccupancyGrid.merged_with).
        return np.maximum(robot.known, shared)

    def _route(self, robot: _Robot, goal: NavGoal) -> tuple[Route, PlannedPath]:
        known = self.truth.with_valid_data(self._nav_cells(robot))
        here = (robot.x, robot.y)
        radius = self.settings.robot_radius_m
        given = np.asarray(goal.path, dtype=np.float64).reshape(-1, 2)
        if radius > 0.0:
            if robot.clearance is None:
                robot.clearance = TraversableMask(radius)
            trav = robot.clearance.update(known)
        else:
            trav = known.free
        cell = cell_of(known, here)
        clear_here = cell is not None and bool(trav[cell])
        mask: BoolArray = trav if clear_here else known.free
        mask_name: PlanMask = "clearance" if clear_here and radius > 0.0 else "free"
        given_clear = given.shape[0] >= 2 and path_clear(known, mask, given)
        if given_clear and segment_clear(known, mask, here, given[0]):
            pts = np.vstack([np.asarray(here)[None, :], given])
            return "given", PlannedPath(pts, polyline_length(pts), 0.0, mask_name, 0)
        if given_clear:
            try:
                link = plan_path(known, here, given[0], radius, traversable=trav)
            except NoPathError:
                pass
            else:
                if link.snapped_m == 0.0:
                    pts = np.vstack([link.waypoints, given[1:]])
                    return "connected", PlannedPath(pts, polyline_length(pts), 0.0, link.mask, 0)
        return "planned", plan_path(known, here, given[-1], radius, traversable=trav)

    # -- time -----------------------------------------------------------------------------
    def step(self, now: float, dt: float) -> list[NavResult]:
        """Advance every robot by ``dt`` simulated seconds; ``now`` is the simulated time at
        the end of the step. Returns the navigation results this step produced.

        A robot scans once it has moved at least one cell since its last scan, and where
        it stops, so a slow tick rate and a fast one reveal the same cells (to a cell).
        """
        results: list[NavResult] = []
        for rid, robot in self._robots.items():
            goal = robot.goal
            if goal is None:
                continue
            status, moved = self._drive(robot, goal, self.settings.speed_mps * max(dt, 0.0))
            if status is None and now > goal.deadline_s:
                status = "timeout"
            if moved:
                last = robot.trajectory[-1]
                if math.hypot(robot.x - last[1], robot.y - last[2]) >= TRAJECTORY_SPACING_M:
                    robot.trajectory.append((now, robot.x, robot.y))
            scanned = math.hypot(robot.x - robot.scan_xy[0], robot.y - robot.scan_xy[1])
            if scanned >= self.truth.resolution or (status is not None and scanned > 0.0):
                self._sense(robot)
            if status is not None:
                robot.goal = None
                detail = goal.detail
                if status == "timeout":
                    detail = f"after {now - goal.started_s:.1f} s; {detail}"
                results.append(self._result(rid, goal.goal_id, now, status, detail))
        return results

    def _drive(self, robot: _Robot, goal: _Goal, distance: float) -> tuple[NavStatus | None, bool]:
        """Move up to ``distance`` metres along the goal's waypoints; (status, moved)."""
        moved = False
        wp = goal.waypoints
        while goal.next_index < wp.shape[0]:
            tx, ty = float(wp[goal.next_index, 0]), float(wp[goal.next_index, 1])
            d = math.hypot(tx - robot.x, ty - robot.y)
            if d > 1e-12:
                if distance <= 1e-12:
                    break
                step = min(d, distance)
                f = step / d
                nx, ny = (
                    (tx, ty)
                    if step >= d
                    else (robot.x + f * (tx - robot.x), robot.y + f * (ty - robot.y))
                )
                if not segment_clear(self.truth, self._free_truth, (robot.x, robot.y), (nx, ny)):
                    return "blocked", moved
                robot.yaw = math.atan2(ty - robot.y, tx - robot.x)
                robot.x, robot.y = nx, ny
                robot.odometry_m += step
                distance -= step
                moved = True
                if step < d:
                    break
            goal.next_index += 1
        if goal.next_index >= wp.shape[0]:
            return "reached", moved
        lx, ly = float(wp[-1, 0]), float(wp[-1, 1])
        rest = math.hypot(lx - robot.x, ly - robot.y)
        if goal.next_index == wp.shape[0] - 1 and rest <= REACHED_TOLERANCE_M:
            # Close enough: finish the last few centimetres now rather than next tick.
            if not segment_clear(self.truth, self._free_truth, (robot.x, robot.y), (lx, ly)):
                return "blocked", moved
            robot.x, robot.y = lx, ly
            robot.odometry_m += rest
            return "reached", moved or rest > 0.0
        return None, moved

    def _sense(self, robot: _Robot) -> None:
        robot.scan_xy = (robot.x, robot.y)
        window, seen = scan_window(self.truth, (robot.x, robot.y), self.settings.sensor_range_m)
        known = robot.known[window]  # a view: written through
        new = seen & (known == UNKNOWN)
        if new.any():
            known[new] = self.truth.data[window][new]
            if robot.sensed is not None:
                rows, cols = np.nonzero(new)
                width = robot.known.shape[1]
                start_r, start_c = window[0].start or 0, window[1].start or 0
                robot.sensed.append((rows + start_r) * width + cols + start_c)
            robot.map_version += 1
            robot.snapshot = None

    @staticmethod
    def _result(robot: str, goal_id: int, now: float, status: NavStatus, detail: str) -> NavResult:
        return NavResult(robot=robot, goal_id=goal_id, t=now, status=status, detail=detail[:500])


# -- the runner -------------------------------------------------------------------------------

StopReason = Literal["event", "command"]


@dataclass(frozen=True)
class SimStats:
    """What one :func:`run_sim` did.

    Attributes:
        ticks: simulation steps taken.
        sim_time_s: simulated time reached [s].
        published: messages sent per kind (``clock``, ``pose``, ``maps``, ``nav_result``).
        dropped: refused inputs per kind (see :class:`rgx.protocol.DropCounter`).
        queue_overflow: samples lost because a subscription queue was full.
        goals: goals accepted, unreachable and ignored (unknown robot).
        max_plan_ms: longest :meth:`WorldSim.handle_goal` call [real ms].
        max_step_ms: longest :meth:`WorldSim.step` call [real ms].
        stopped_by: ``event`` (the caller's stop event) or ``command`` (a stop Command).
    """

    ticks: int
    sim_time_s: float
    published: dict[str, int]
    dropped: dict[str, int]
    queue_overflow: int
    goals: dict[str, int]
    max_plan_ms: float
    max_step_ms: float
    stopped_by: StopReason


class _SimRunner:
    def __init__(
        self,
        bus: Bus,
        sim: WorldSim,
        settings: SimSettings,
        stop: asyncio.Event,
        clock: Callable[[], float],
    ) -> None:
        self.bus = bus
        self.sim = sim
        self.s = settings
        self.stop = stop
        self.clock = clock
        self.done = asyncio.Event()
        self.core = asyncio.Lock()
        """Held around every use of the core: planning runs in a worker thread."""
        self.drops = DropCounter(log)
        self.t = 0.0
        self.ticks = 0
        self.published = {"clock": 0, "pose": 0, "maps": 0, "nav_result": 0}
        self.goals = {"accepted": 0, "unreachable": 0, "unknown_robot": 0, "stale": 0}
        self.max_plan_ms = 0.0
        self.max_step_ms = 0.0
        self.stopped_by: StopReason = "event"
        self.subs: list[Subscription] = []
        self.maps = MapLink(bus, self.drops, self._share)
        """Maps as tiles: the robots' maps out (with a queryable for the whole map, which a
        restarted center asks for), the team's map in."""

    async def run(self) -> SimStats:
        goals = self.bus.subscribe(Keys.NAV_GOAL_ALL, policy="fifo", depth=256)
        commands = self.bus.subscribe(Keys.CMD, policy="fifo", depth=64)
        shared = self.bus.subscribe(Keys.MAPS_GLOBAL, policy="fifo", depth=64)
        self.subs = [goals, commands, shared]
        # Declared once the subscriptions exist: "alive" means goals will be received.
        self.bus.declare_liveliness(Keys.alive("sim"))
        try:
            async with asyncio.TaskGroup() as tg:
                tg.create_task(self._ticks(), name="sim-ticks")
                tg.create_task(self._goals(goals), name="sim-goals")
                tg.create_task(self._commands(commands), name="sim-commands")
                tg.create_task(self._shared_maps(shared), name="sim-shared-maps")
        finally:
            self._finish()
            await self.maps.aclose()
        return SimStats(
            ticks=self.ticks,
            sim_time_s=self.t,
            published=dict(self.published),
            dropped=dict(self.drops.counts),
            queue_overflow=sum(sub.dropped for sub in self.subs),
            goals=dict(self.goals),
            max_plan_ms=self.max_plan_ms,
            max_step_ms=self.max_step_ms,
            stopped_by=self.stopped_by,
        )

    def _finish(self) -> None:
        self.done.set()
        for sub in self.subs:
            sub.close()

    def _send(self, kind: str, key: str, msg: Message) -> None:
        self.bus.publish(key, encode(self.maps.outgoing(msg)))
        self.published[kind] += 1

    def _send_all(self, out: list[tuple[str, Message]]) -> None:
        for key, msg in out:
            self._send(key.split("/", 1)[0], key, msg)

    # -- tasks ----------------------------------------------------------------------------
    async def _ticks(self) -> None:
        loop = asyncio.get_running_loop()
        period = 1.0 / self.s.tick_hz
        last = self.clock()
        async with self.core:
            self._send_all(self.sim.due(last, self.t))  # initial clock, poses, maps
        deadline = loop.time() + period
        while not self.stop.is_set():
            try:
                await asyncio.wait_for(self.done.wait(), timeout=max(0.0, deadline - loop.time()))
            except TimeoutError:
                pass
            else:
                break  # a stop command
            deadline = max(deadline + period, loop.time() + 0.5 * period)
            now = self.clock()
            dt = min(self.s.time_scale * max(0.0, now - last), self.s.max_step_s)
            last = now
            async with self.core:  # the core is read while publishing, too
                t0 = time.perf_counter()
                self.t += dt
                results = self.sim.step(self.t, dt)
                self.max_step_ms = max(self.max_step_ms, (time.perf_counter() - t0) * 1e3)
                self.ticks += 1
                for res in results:
                    self._send("nav_result", Keys.nav_result(res.robot), res)
                self._send_all(self.sim.due(now, self.t))
        self._send("clock", Keys.CLOCK, Clock(t=self.t, speed=self.s.time_scale, running=False))
        self._finish()

    async def _goals(self, sub: Subscription) -> None:
        async for sample in sub:  # ends when _finish closes it
            if self.done.is_set():
                break
            goal = self.drops.sample(sample.key, sample.payload, NavGoal)
            if goal is None:
                continue
            async with self.core:
                t0 = time.perf_counter()
                outcome = await asyncio.to_thread(self.sim.handle_goal, goal, self.t)
                self.max_plan_ms = max(self.max_plan_ms, (time.perf_counter() - t0) * 1e3)
            self.goals[outcome.decision] += 1
            if outcome.decision == "unknown_robot":
                self.drops.drop(sample.key, f"unknown robot: {goal.robot}")
            for res in outcome.results:
                self._send("nav_result", Keys.nav_result(res.robot), res)
            log.debug("goal %s/%d: %s", goal.robot, goal.goal_id, outcome.decision)

    async def _shared_maps(self, sub: Subscription) -> None:
        """The team's merged map, rebuilt from its tiles (a snapshot when one was missed);
        the latest of each burst is shared with the robots."""
        latest: MapUpdate | None = None
        async for sample in sub:  # ends when _finish closes it
            if self.done.is_set():
                break
            msg = self.drops.sample(sample.key, sample.payload, MapTiles)
            if msg is not None:
                latest = self.maps.receive(sample.key, msg) or latest
            if latest is not None and sub.pending == 0:
                self._share(sample.key, latest)
                latest = None

    def _share(self, key: str, msg: MapUpdate) -> None:
        if msg.source != GLOBAL or not self.sim.share_map(msg.grid.to_grid()):
            self.drops.drop(key, "not the team map of this world")

    async def _commands(self, sub: Subscription) -> None:
        async for sample in sub:  # ends when _finish closes it
            if self.done.is_set():
                break
            cmd = self.drops.sample(sample.key, sample.payload, Command)
            if cmd is not None and cmd.kind == "stop":
                log.info("stop command from %s", cmd.issued_by)
                self.stopped_by = "command"
                self.done.set()


async def run_sim(
    bus: Bus,
    sim: WorldSim,
    settings: SimSettings,
    *,
    stop: asyncio.Event,
    clock: Callable[[], float] = time.monotonic,
) -> SimStats:
    """Run the simulator on ``bus`` until ``stop`` is set or a "stop" Command arrives.

    Every ``1 / tick_hz`` real seconds simulated time advances by
    ``min(time_scale * real elapsed, max_step_s)`` (real time read from ``clock``, once
    per tick) and the robots move. The clock, poses and maps go out at their real-time
    rates (and once right at the start); navigation results as soon as they exist.
    Goals are planned in a worker thread while the core is locked, so the loop keeps
    receiving. Bad input is counted, never raised. The ``alive/sim`` liveliness token is
    declared once the subscriptions exist and lasts until the caller closes ``bus``.
    """
    return await _SimRunner(bus, sim, settings, stop, clock).run()
