"""The world simulator: ground truth, robot motion, range sensors and navigation.

:class:`WorldSim` is the pure core (no asyncio, no bus, no wall clock): it holds the
ground-truth grid and, per robot, a pose, the odometry, the robot's *known* map (what its
own sensor has seen) and the navigation goal it is executing. Time is passed in, and the
same calls always give the same results.

Navigation plans on the robot's known map only. A goal's path is followed when it is
collision free there; otherwise the simulator plans its own path over known cells that
keep the robot radius from every known obstacle (or over any known free cell when no such
path exists), with Dijkstra on an 8-connected grid graph restricted to a window around
the start and the goal, and shortens the cell path into straight segments.

Robots are points: they never enter a cell that is occupied in the ground truth (every
cell a move crosses is checked), and they do **not** collide with each other; two robots
may share a cell. The radius only shapes the paths that navigation plans.

:func:`run_sim` is the asynchronous runner: it advances simulated time at ``time_scale``
simulated seconds per real second, receives goals and commands from the bus, and
publishes the clock, the poses, the robots' maps and navigation results.

May import: rgx.node, rgx.transport, rgx.protocol, rgx.algo.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Annotated, Any, Final, Literal

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field
from scipy import ndimage
from scipy.sparse.csgraph import dijkstra

from rgx.algo.geodesic import grid_graph
from rgx.algo.grid import OCCUPIED, UNKNOWN, BoolArray, CellArray, FloatArray, OccupancyGrid
from rgx.algo.rrg import segments_free, traversable_mask
from rgx.algo.sensor import scan_window
from rgx.protocol import (
    GLOBAL,
    Clock,
    Command,
    DropCounter,
    GridPayload,
    Keys,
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

log = logging.getLogger("rgx.sim_world")

REACHED_TOLERANCE_M: Final = 0.05
"""A goal is reached when the robot is this close to the last waypoint [m]."""
GOAL_SNAP_M: Final = 1.0
"""A goal off the reachable known free space moves to the nearest such cell this close [m]."""
TRAJECTORY_SPACING_M: Final = 0.1
"""A trajectory sample is kept once the robot moved this far from the previous one [m]."""
_MIN_WINDOW_MARGIN_CELLS: Final = 30
"""Least margin [cells] of the planning window around the start and the goal."""
_SHORTCUT_LOOKAHEAD: Final = 160
"""Cell-path points tried ahead of each waypoint when shortening a path."""
_SHORTCUT_EXACT_TRIES: Final = 16
_CORNER_EPS: Final = 1e-9

LabelArray = npt.NDArray[np.integer[Any]]
"""Component labels from :func:`scipy.ndimage.label`."""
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


# -- results of the core ---------------------------------------------------------------------


class NoPathError(ValueError):
    """Navigation found no path on the robot's known map."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


PlanMask = Literal["clearance", "free"]
Route = Literal["given", "planned", "connected"]
"""``given``: the goal's path as sent; ``planned``: the simulator's own path to the last
point; ``connected``: a planned path to the goal path's first point, then the goal path."""


@dataclass(frozen=True)
class PlannedPath:
    """A path on a known map, with the numbers that explain it.

    Attributes:
        waypoints: (n, 2) world points [m], the start first; n >= 2.
        length_m: length of the polyline [m].
        snapped_m: how far the goal was moved onto reachable known free space [m].
        mask: ``clearance`` if the path keeps the robot radius from known obstacles,
            ``free`` if it only stays on known free cells.
        window_cells: cells of the last search window (0 when no search was needed).
    """

    waypoints: FloatArray
    length_m: float
    snapped_m: float
    mask: PlanMask
    window_cells: int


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


# -- geometry helpers -------------------------------------------------------------------------


def crossed_cells(
    a_rc: tuple[float, float], b_rc: tuple[float, float]
) -> Iterator[tuple[int, int]]:
    """Every cell (row, col) a straight segment crosses, in continuous cell coordinates
    (cell (r, c) spans [r, r + 1) x [c, c + 1)).

    Exact (a grid traversal, not sampling). Where the segment passes through a cell corner
    both cells beside the corner are included, so a path never slips diagonally between
    two cells that touch at a corner. Cells may repeat; both end cells are included.
    """
    ar, ac = a_rc
    br, bc = b_rc
    r, c = math.floor(ar), math.floor(ac)
    er, ec = math.floor(br), math.floor(bc)
    yield r, c
    dr, dc = br - ar, bc - ac
    step_r = 1 if dr > 0 else -1
    step_c = 1 if dc > 0 else -1
    if dr != 0.0:
        t_r = ((r + 1 - ar) if dr > 0 else (ar - r)) / abs(dr)
        d_r = 1.0 / abs(dr)
    else:
        t_r = d_r = math.inf
    if dc != 0.0:
        t_c = ((c + 1 - ac) if dc > 0 else (ac - c)) / abs(dc)
        d_c = 1.0 / abs(dc)
    else:
        t_c = d_c = math.inf
    guard = abs(er - r) + abs(ec - c) + 2
    while (r, c) != (er, ec) and guard > 0:
        guard -= 1
        t = min(t_r, t_c)
        if t > 1.0 + _CORNER_EPS:
            break
        if abs(t_r - t_c) <= _CORNER_EPS:
            yield r + step_r, c
            yield r, c + step_c
            r += step_r
            c += step_c
            t_r += d_r
            t_c += d_c
            guard -= 1
        elif t_r < t_c:
            r += step_r
            t_r += d_r
        else:
            c += step_c
            t_c += d_c
        yield r, c
    yield er, ec


def segment_clear(
    grid: OccupancyGrid, passable: BoolArray, a_xy: Sequence[float], b_xy: Sequence[float]
) -> bool:
    """Whether every cell the segment ``a -> b`` (world metres) crosses is inside the grid
    and ``passable`` (exact; see :func:`crossed_cells`)."""
    ends = grid.world_to_continuous(np.array([a_xy, b_xy], dtype=np.float64))
    rows, cols = passable.shape
    for r, c in crossed_cells((ends[0, 0], ends[0, 1]), (ends[1, 0], ends[1, 1])):
        if not (0 <= r < rows and 0 <= c < cols) or not passable[r, c]:
            return False
    return True


def polyline_length(points: FloatArray) -> float:
    """Length of a polyline (n, 2) [m]."""
    if points.shape[0] < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())


def _cell_of(grid: OccupancyGrid, xy: Sequence[float]) -> tuple[int, int] | None:
    rc = grid.world_to_cell(np.asarray(xy, dtype=np.float64))
    if not grid.in_bounds(rc):
        return None
    return int(rc[0]), int(rc[1])


# -- path planning on a known map ---------------------------------------------------------


def plan_path(
    known: OccupancyGrid,
    start_xy: Sequence[float],
    goal_xy: Sequence[float],
    robot_radius_m: float,
    *,
    traversable: BoolArray | None = None,
) -> PlannedPath:
    """The simulator's own path from ``start_xy`` to ``goal_xy`` (world metres) on ``known``.

    First over cells that keep ``robot_radius_m`` from known obstacles, then (if the start
    is too close to a wall, or no such path exists) over any known free cell. A goal that
    is off the reachable cells of the mask moves to the nearest reachable cell within
    :data:`GOAL_SNAP_M`. ``traversable`` may pass a precomputed clearance mask.

    Raises:
        NoPathError: no path on either mask.
    """
    start = _cell_of(known, start_xy)
    if start is None:
        raise NoPathError("the robot is outside the map")
    masks: list[tuple[PlanMask, BoolArray]] = []
    if robot_radius_m > 0.0:
        trav = traversable if traversable is not None else traversable_mask(known, robot_radius_m)
        masks.append(("clearance", trav))
    masks.append(("free", known.free))
    reason = ""
    for name, mask in masks:
        if not mask[start]:
            reason = "the robot's cell is not known free"
            continue
        labels, _ = ndimage.label(mask)
        target, snapped = _goal_cell(known, labels, labels[start], goal_xy)
        if target is None:
            reason = f"no reachable known free cell within {GOAL_SNAP_M:g} m of the goal"
            continue
        cells, window = _cell_path(mask, start, target)
        # Cell centres, but the exact start and (unless it moved) goal: each lies in its
        # end cell, so the first and last segments stay inside cells the search allowed.
        points = known.cell_to_world(np.array(cells, dtype=np.intp))
        end = np.asarray(goal_xy, dtype=np.float64) if snapped == 0.0 else points[-1].copy()
        if len(cells) == 1:
            points = np.vstack([points, end[None, :]])
        else:
            points[-1] = end
        points[0] = start_xy
        waypoints = _shortcut(known, mask, points)
        return PlannedPath(waypoints, polyline_length(waypoints), snapped, name, window)
    raise NoPathError(reason)


def _goal_cell(
    grid: OccupancyGrid, labels: LabelArray, label: int, goal_xy: Sequence[float]
) -> tuple[tuple[int, int] | None, float]:
    """The goal's cell if it is in component ``label``, else the nearest such cell within
    :data:`GOAL_SNAP_M` (by distance from the goal point to the cell centre)."""
    cell = _cell_of(grid, goal_xy)
    if cell is not None and labels[cell] == label:
        return cell, 0.0
    reach = math.ceil(GOAL_SNAP_M / grid.resolution) + 1
    g = grid.world_to_cell(np.asarray(goal_xy, dtype=np.float64))
    rows, cols = labels.shape
    r0, r1 = max(0, int(g[0]) - reach), min(rows, int(g[0]) + reach + 1)
    c0, c1 = max(0, int(g[1]) - reach), min(cols, int(g[1]) + reach + 1)
    if r0 >= r1 or c0 >= c1:
        return None, 0.0
    rr, cc = np.nonzero(labels[r0:r1, c0:c1] == label)
    if rr.size == 0:
        return None, 0.0
    cand = np.stack([rr + r0, cc + c0], axis=1)
    d = np.linalg.norm(grid.cell_to_world(cand) - np.asarray(goal_xy, dtype=np.float64), axis=1)
    best = int(np.argmin(d))
    if d[best] > GOAL_SNAP_M:
        return None, 0.0
    return (int(cand[best, 0]), int(cand[best, 1])), float(d[best])


def _cell_path(
    mask: BoolArray, start: tuple[int, int], target: tuple[int, int]
) -> tuple[list[tuple[int, int]], int]:
    """Shortest 8-connected cell path (no corner cutting) inside ``mask``, start and target
    in one component. Searches a window around both, doubling its margin until it holds a
    path. Returns (cells from start to target, cells in the last window)."""
    if start == target:
        return [start], 0
    rows, cols = mask.shape
    span = max(abs(start[0] - target[0]), abs(start[1] - target[1]))
    margin = max(_MIN_WINDOW_MARGIN_CELLS, span // 4)
    while True:
        r0 = max(0, min(start[0], target[0]) - margin)
        r1 = min(rows, max(start[0], target[0]) + margin + 1)
        c0 = max(0, min(start[1], target[1]) - margin)
        c1 = min(cols, max(start[1], target[1]) + margin + 1)
        width = c1 - c0
        graph = grid_graph(mask[r0:r1, c0:c1])
        s = (start[0] - r0) * width + (start[1] - c0)
        t = (target[0] - r0) * width + (target[1] - c0)
        dist, pred = dijkstra(graph, directed=True, indices=s, return_predecessors=True)
        if math.isfinite(dist[t]):
            flat = [t]
            while flat[-1] != s:
                flat.append(int(pred[flat[-1]]))
            flat.reverse()
            cells = [(r0 + i // width, c0 + i % width) for i in flat]
            return cells, (r1 - r0) * width
        if r0 == 0 and c0 == 0 and r1 == rows and c1 == cols:
            # Cannot happen for cells of one 4-connected component; be explicit anyway.
            raise NoPathError("no path between cells of one component")
        margin *= 2


def _shortcut(grid: OccupancyGrid, mask: BoolArray, points: FloatArray) -> FloatArray:
    """Greedy line-of-sight shortening: from each kept point jump to the farthest point
    (at most :data:`_SHORTCUT_LOOKAHEAD` ahead) whose segment is clear in ``mask``.

    Consecutive points of a grid path are always joinable, so the result is a valid path.
    """
    n = points.shape[0]
    keep = [0]
    i = 0
    while i < n - 1:
        js = np.arange(i + 1, min(n, i + 1 + _SHORTCUT_LOOKAHEAD))
        ok = segments_free(grid, mask, np.repeat(points[i : i + 1], js.size, axis=0), points[js])
        chosen = i + 1
        for tries, j in enumerate(js[ok][::-1]):
            if j == i + 1 or tries >= _SHORTCUT_EXACT_TRIES:
                break
            if segment_clear(grid, mask, points[i], points[j]):
                chosen = int(j)
                break
        keep.append(chosen)
        i = chosen
    return np.asarray(points[keep], dtype=np.float64)


def _path_clear(grid: OccupancyGrid, mask: BoolArray, points: FloatArray) -> bool:
    if points.shape[0] < 2:
        return False
    if not segments_free(grid, mask, points[:-1], points[1:]).all():
        return False
    return all(segment_clear(grid, mask, points[k], points[k + 1]) for k in range(len(points) - 1))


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
    ) -> None:
        if not starts:
            raise ValueError("the simulator needs at least one robot")
        self.truth = truth
        self.settings = settings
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
            cell = _cell_of(truth, (x, y))
            if cell is None or not truth.free[cell]:
                raise ValueError(f"start pose of {rid} ({x:g}, {y:g}) is not on a free cell")
            robot = _Robot(x, y, yaw, np.full(truth.shape, UNKNOWN, dtype=np.int8))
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
            r.snapshot = self.truth.with_data(data)
        return r.snapshot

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
        """The robot's whole known map (compressed here)."""
        return MapUpdate(
            source=robot, seq=seq, t=now, grid=GridPayload.from_grid(self.known(robot))
        )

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
        return self.truth.with_data(self._nav_cells(self._robots[robot]))

    def _nav_cells(self, robot: _Robot) -> CellArray:
        shared = self._shared
        if shared is None:
            return robot.known
        merged = np.where(robot.known == UNKNOWN, shared, robot.known)
        merged[shared == OCCUPIED] = OCCUPIED
        return merged.astype(np.int8)

    def _route(self, robot: _Robot, goal: NavGoal) -> tuple[Route, PlannedPath]:
        known = self.truth.with_data(self._nav_cells(robot))
        here = (robot.x, robot.y)
        radius = self.settings.robot_radius_m
        given = np.asarray(goal.path, dtype=np.float64).reshape(-1, 2)
        trav = traversable_mask(known, radius) if radius > 0.0 else known.free
        cell = _cell_of(known, here)
        clear_here = cell is not None and bool(trav[cell])
        mask: BoolArray = trav if clear_here else known.free
        mask_name: PlanMask = "clearance" if clear_here and radius > 0.0 else "free"
        given_clear = given.shape[0] >= 2 and _path_clear(known, mask, given)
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


class _Every:
    """A rate limiter on a clock: due once per period, without bursts after a stall."""

    def __init__(self, hz: float) -> None:
        self.period = 1.0 / hz
        self.next = -math.inf

    def due(self, now: float) -> bool:
        """Whether to send at ``now``; a quarter period early counts (tick jitter)."""
        if now < self.next - 0.25 * self.period:
            return False
        self.next += self.period
        if self.next < now:  # the first call, or far behind after a stall: start afresh
            self.next = now + self.period
        return True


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
        self.pose_seq = dict.fromkeys(sim.robots, 0)
        self.map_seq = dict.fromkeys(sim.robots, 0)
        self.map_cache: dict[str, tuple[int, GridPayload]] = {}
        self.subs: list[Subscription] = []

    async def run(self) -> SimStats:
        goals = self.bus.subscribe(Keys.NAV_GOAL_ALL, policy="fifo", depth=256)
        commands = self.bus.subscribe(Keys.CMD, policy="fifo", depth=64)
        shared = self.bus.subscribe(Keys.MAPS_GLOBAL, policy="latest", depth=1)
        centers = self.bus.watch_liveliness(Keys.alive("center"))
        self.subs = [goals, commands, shared, centers]
        # Declared once the subscriptions exist: "alive" means goals will be received.
        self.bus.declare_liveliness(Keys.alive("sim"))
        try:
            async with asyncio.TaskGroup() as tg:
                tg.create_task(self._ticks(), name="sim-ticks")
                tg.create_task(self._goals(goals), name="sim-goals")
                tg.create_task(self._commands(commands), name="sim-commands")
                tg.create_task(self._shared_maps(shared), name="sim-shared-maps")
                tg.create_task(self._new_centers(centers), name="sim-new-centers")
        finally:
            self._finish()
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
        self.bus.publish(key, encode(msg))
        self.published[kind] += 1

    # -- tasks ----------------------------------------------------------------------------
    async def _ticks(self) -> None:
        loop = asyncio.get_running_loop()
        period = 1.0 / self.s.tick_hz
        clock_rate = _Every(self.s.clock_hz)
        pose_rate = _Every(self.s.pose_hz)
        map_rate = _Every(self.s.map_hz)
        last = self.clock()
        async with self.core:
            self._publish(last, clock_rate, pose_rate, map_rate)  # initial clock, poses, maps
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
                self._publish(now, clock_rate, pose_rate, map_rate)
        self._send("clock", Keys.CLOCK, Clock(t=self.t, speed=self.s.time_scale, running=False))
        self._finish()

    def _publish(self, now: float, clock_rate: _Every, pose_rate: _Every, map_rate: _Every) -> None:
        if clock_rate.due(now):
            self._send("clock", Keys.CLOCK, Clock(t=self.t, speed=self.s.time_scale))
        if pose_rate.due(now):
            for rid in self.sim.robots:
                self._send(
                    "pose", Keys.pose(rid), self.sim.pose_message(rid, self.pose_seq[rid], self.t)
                )
                self.pose_seq[rid] += 1
        if map_rate.due(now):
            for rid in self.sim.robots:
                self._send("maps", Keys.maps(rid), self._map_update(rid))
                self.map_seq[rid] += 1

    def _map_update(self, rid: str) -> MapUpdate:
        """The robot's map; compressed again only when it changed (about 1 ms on 500 x 300
        cells, so on the loop)."""
        version = self.sim.map_version(rid)
        cached = self.map_cache.get(rid)
        if cached is None or cached[0] != version:
            cached = (version, GridPayload.from_grid(self.sim.known(rid)))
            self.map_cache[rid] = cached
        return MapUpdate(source=rid, seq=self.map_seq[rid], t=self.t, grid=cached[1])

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
        async for sample in sub:  # ends when _finish closes it
            if self.done.is_set():
                break
            msg = self.drops.sample(sample.key, sample.payload, MapUpdate)
            if msg is None:
                continue
            if msg.source != GLOBAL or not self.sim.share_map(msg.grid.to_grid()):
                self.drops.drop(sample.key, "not the team map of this world")

    async def _new_centers(self, sub: Subscription) -> None:
        """A center appeared (a restarted one): every robot's whole map at once, so it
        has the full picture without waiting for the next map period."""
        async for sample in sub:  # ends when _finish closes it
            if self.done.is_set():
                break
            if sample.payload != b"1":
                continue
            async with self.core:
                for rid in self.sim.robots:
                    self._send("maps", Keys.maps(rid), self._map_update(rid))
                    self.map_seq[rid] += 1
            log.info("a center is up: sent every robot's map")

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
