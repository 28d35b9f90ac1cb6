"""A client: one per robot. Follows its subtask's guide path, then explores its ROI.

:class:`ClientCore` makes the decisions (no I/O; inputs through :meth:`ClientCore.handle`,
states in the table :data:`TRANSITIONS`); :func:`run_client` is its subscriptions, served
by :func:`rgx.node.serving.serve_core`.

Inside the ROI the client plans with the same RegionGraph planner and one robot
(an open TSP over its regions), sends the first region's viewpoint (with the RRG path to
it) as the navigation goal, and plans again when the goal is reached or fails, or early
when the region it is heading for is already mostly known (rolling horizon). It keeps
working on its subtask while the center replans, and switches as soon as a newer subtask
arrives; late or repeated subtasks (an id not above the current one) change nothing.

A "goal" subtask (the centralized baselines) is simpler: drive the guide path, report
the subtask done when the goal is reached (failed when it fails), and wait for the next.

Without a center. A client watches the center's liveliness token. Once the exploration
has started (a subtask or a start command was seen) and the center is gone, the client
finishes its current subtask and then explores on its own: its ROI is the whole map minus
a disc around every other robot's announced navigation goal (``nav/goal/*``), and its map
merges every robot's map (``maps/*``), since nobody publishes the merged one. When
nothing is left outside the others' discs it tries the whole map; when nothing is left at
all it reports "done" (with ``autonomous`` set) and looks again every
``autonomous_retry_s``. A subtask from a (restarted) center ends the autonomy.

May import: rgx.center (its settings and shared rules), rgx.node, rgx.transport,
rgx.protocol, rgx.algo.
"""

from __future__ import annotations

import asyncio
import logging
import math
from concurrent.futures import Executor
from dataclasses import dataclass, field
from typing import Final

import numpy as np
from pydantic import Field

from rgx.algo.grid import UNKNOWN, BoolArray, IntArray, OccupancyGrid, merge_grids, mostly_within
from rgx.algo.kernels import bounding_box, within_distance
from rgx.algo.partition import Box, count_observable_unknown, observable_unknown
from rgx.algo.region_graph import ExplorationStats
from rgx.algo.rrg import RRG
from rgx.algo.viewpoints import view_gain_m2
from rgx.center import on_map
from rgx.node.planjob import KeptGraph, PlanOutcome, PlanRequest, run_plan
from rgx.node.serving import EARLY_S, Inbound, Input, Liveliness, NodePlanning, PlanFn, serve_core
from rgx.node.states import from_any, next_state
from rgx.protocol import (
    GLOBAL,
    MAX_PATH_POINTS,
    ClientState,
    Command,
    DropCounter,
    Keys,
    MapUpdate,
    Message,
    NavGoal,
    NavResult,
    Pose,
    Progress,
    Subtask,
    path_from_wire,
    path_to_wire,
)
from rgx.transport.bus import Bus

log = logging.getLogger("rgx.client")

CLIENT_STATES: Final[tuple[ClientState, ...]] = ("idle", "guiding", "exploring", "done", "failed")
_FINISHED: Final[tuple[ClientState, ...]] = ("idle", "done", "failed")
TRANSITIONS: Final[dict[tuple[ClientState, str], ClientState]] = {
    # A subtask, in any state: nothing to do, already at its goal, a guide path to drive,
    # or a region to explore at once.
    **from_any(CLIENT_STATES, "subtask empty", "idle"),
    **from_any(CLIENT_STATES, "subtask at goal", "done"),
    **from_any(CLIENT_STATES, "subtask guide", "guiding"),
    **from_any(CLIENT_STATES, "subtask explore", "exploring"),
    # Driving the guide path: its end's surroundings became known, or the goal ended.
    ("guiding", "target known"): "exploring",
    ("guiding", "goal over"): "exploring",
    ("exploring", "goal over"): "exploring",
    # A "goal" subtask's goal reached or failed; too many failed goals (any state: a
    # result names only its goal).
    **from_any(CLIENT_STATES, "goal reached", "done"),
    **from_any(CLIENT_STATES, "goal failed", "failed"),
    **from_any(CLIENT_STATES, "gave up", "failed"),
    # A local plan found nothing left in the ROI.
    ("exploring", "nothing left"): "done",
    # No center: a finished robot explores on its own.
    **from_any(_FINISHED, "autonomous", "exploring"),
}
"""The client's states: every change of :attr:`ClientCore.state` goes through this table."""

Out = tuple[str, Message]


class ClientSettings(NodePlanning):
    """Client parameters (simulated seconds, metres). A client plans for one robot (a
    TSP), so its solver budget defaults lower than the center's."""

    robot: str = Field(pattern=r"^[a-z][a-z0-9_]{0,31}$")
    solver_time_limit_ms: float = Field(20.0, gt=0)
    progress_hz: float = Field(1.0, gt=0)
    """Progress reports per simulated second."""
    max_goal_failures: int = Field(3, ge=1)
    """Failed goals in a row before the subtask is reported failed."""
    region_known_replan: float = Field(0.9, gt=0, le=1)
    """Plan again early once this share of the target region's observable unknown (what
    lay within the sensor range of a frontier when the goal was chosen) is known."""
    local_replan_s: float | None = Field(1.5, gt=0)
    """While driving to a local goal, plan again after this long (simulated s); the new
    plan replaces the goal only when its target is another region (None: only when the
    goal ends or its region is known). 1.5 s is a quarter of the time a robot takes to
    drive one sensor range (6 m at 1 m/s), about three of its own map updates: a target
    that the last metres made worthless is dropped within a metre or two. Measured on
    seeds 0-1 of 10 maps against no periodic replan (paired geometric mean of AET): 3 s
    gave 0.91 at 2 robots and 0.98 at 4, 1.5 s 0.88 and 0.94, 0.5 s no better than 1.5 s."""
    follow_guide_path: bool = True
    """Drive a region subtask's guide path before planning locally; False: plan locally
    over the ROI at once (the local plan starts from where the robot is)."""
    end_guide_when_known: bool = False
    """Leave the guide path for a local plan once its target is known: the ROI's
    observable unknown within the sensor range of the path's end, as it was when the
    subtask came, known to the share ``region_known_replan`` (the local goals' rule).
    Off by default: on tuning seeds 0-1 of 10 maps it gave no gain (rgx AET, paired
    against it off: 1.00 at 1 robot, 1.03 at 2, 1.01 at 4). The 1.5 s local replan
    already drops most such targets once the robot plans locally, and a robot that
    stops short plans from where its ROI's other regions may lie behind it."""
    end_greedy_guide_when_known: bool = False
    """``end_guide_when_known`` for the subtasks of a greedy plan (``Subtask.greedy``, the
    center's plans from 8 robots). Why it was tried: with many robots a teammate often
    sees a robot's target before it gets there (a greedy plan's guide paths run 50-150 m
    with 16 robots on a 200 x 200 m map), and driving on to it shows nothing. Left off:
    measured (rgx AET paired against off, benchmark mode) it gave 0.970 with 8 robots on
    10 maps on tuning seeds 20-23 (40 runs; 95% interval 0.934-1.008) and 0.986 with 16
    (0.966-1.006), but with ``CenterSettings.abnormal_when_greedy = False`` on fresh seeds
    40-43, 0.993 with 8 robots (0.965-1.021) and 0.998 with 16, and with 16 robots on the
    two 200 x 200 m maps (fresh seeds 3-4) 1.028 over four runs that ranged from 0.87 to
    1.21 (``bench/results/2026-12-25-session26.md``): no gain that the runs can show."""
    end_unseeable_goals: bool = False
    """Plan again once nothing more of the goal's region could be seen from its target (a
    scan there, through unknown as if free, would show less than the robot's footprint
    of it): the rest lies behind walls that are known by now, and driving on shows
    nothing. Off by default: paired against it off, rgx's AET on 10 maps was 0.971 at 2
    robots and 0.981 at 4 on tuning seeds 0-4, and 0.958 and 0.958 on fresh seeds 5-9
    (0.935 with 1 robot, seeds 5-6), but on the cluttered intel_lab, which the tuning did
    not use, 1.39 and 1.13 at 2 robots (seeds 5, 6) and 1.56 and 0.95 at 4: among clutter
    what a scan from the target would see is no guide to what driving there shows."""
    skip_barren_goals: bool = True
    """When the robot reached a goal and not one cell of its region became known (the
    planner thought the region visible from there; clutter, glass or a thin wall said
    otherwise), no later plan, local or the center's, chooses a viewpoint near that goal
    (``PlannerSettings.barren_radius_m``): the region is looked at from elsewhere.
    Without this, the same viewpoint is chosen again and again, and a run can spend its
    hour driving to it."""
    avoid_radius_m: float | None = Field(None, gt=0)
    """Without a center: keep out of this radius around the others' goals (default: the
    sensor range)."""
    goal_resend_s: float = Field(3.0, gt=0)
    """Send a goal again when the robot's pose has not shown it (or its result has not
    come) this long (simulated s): the goal or its result was lost."""
    autonomous_retry_s: float = Field(10.0, gt=0)
    """Without a center: look for work again this often once none is left (simulated s)."""


@dataclass
class Goal:
    goal_id: int
    target_xy: np.ndarray
    region: BoolArray | None
    """Unknown cells of the region this goal is for (a goal subtask's: its ROI; None for a
    region subtask's guide path)."""
    sent_t: float
    msg: NavGoal | None = None
    """The message, to send again if the robot does not take it up."""
    region_cells: IntArray = field(init=False)
    """Flat indices of the region's cells (none for a guide path), for the checks made at
    every map."""
    checked_t: float = field(init=False)
    """When a plan last chose (or confirmed) this goal, for the periodic local replan."""
    known_at_send: int = 0
    """How many of the region's cells were known when the goal was sent."""
    target_cells: IntArray | None = None
    """A guide path's target (flat indices of unknown cells): once it is known, the guide
    path ends (see ``ClientSettings.end_guide_when_known``); None: driven to its end."""
    shown_t: float = -math.inf
    """The stamp of the latest pose that showed this goal being driven."""

    @property
    def resend_from(self) -> float:
        """Since when the goal counts as not taken up: its sending, or the last pose that
        showed it. A goal just reached has a pose without it a moment before its result
        comes (another key, so either may come first); counted from its sending, a goal
        driven for longer than ``goal_resend_s`` was sent again at once."""
        return max(self.sent_t, self.shown_t)

    def __post_init__(self) -> None:
        self.checked_t = self.sent_t
        region = self.region
        self.region_cells = np.flatnonzero(region) if region is not None else np.zeros(0, np.intp)


@dataclass
class ClientCore:
    settings: ClientSettings
    state: ClientState = "idle"
    subtask: Subtask | None = None
    roi: BoolArray | None = None
    pose: Pose | None = None
    global_map: OccupancyGrid | None = None
    own_map: OccupancyGrid | None = None
    view: OccupancyGrid | None = None
    goal: Goal | None = None
    goal_seq: int = 0
    failures: int = 0
    need_plan: bool = False
    in_flight: int | None = None
    plan_seq: int = 0
    plans: int = 0
    plan_ms: list[float] = field(default_factory=list)
    odometry_at_start: float = 0.0
    progress_seq: int = 0
    _next_progress_t: float = 0.0
    _rrg: RRG | KeptGraph | None = None
    _plan_subtask: int = -1
    center_alive: bool = True
    started: bool = False
    """The exploration has begun (a subtask or a start command was seen)."""
    autonomous: bool = False
    others_goals: dict[str, np.ndarray] = field(default_factory=dict)
    others_maps: dict[str, OccupancyGrid] = field(default_factory=dict)
    _avoiding: bool = True
    _idle_since: float = 0.0
    failed_cells: BoolArray | None = None
    """Regions of this subtask's goals that failed: kept out of its later local plans."""
    _roi_box: tuple[BoolArray, Box | None] | None = None
    """The ROI the box was found for, and its box (masks are replaced, never changed)."""
    barren_xy: list[tuple[float, float]] = field(default_factory=list)
    """Goals reached that showed nothing of their region (see
    ``ClientSettings.skip_barren_goals``), for the rest of the run."""
    _judge: Goal | None = None
    """A goal just reached, whose yield the next map tells."""
    _periodic: bool = False
    """The plan in flight was asked for by the periodic local replan."""
    stopped: bool = False
    """A stop command came: the node ends."""
    drops: DropCounter = field(default_factory=lambda: DropCounter(log))
    """Inputs refused by :meth:`handle` (another robot's, a pose off the map)."""

    def _event(self, event: str) -> None:
        self.state = next_state(TRANSITIONS, self.state, event)

    @property
    def finished(self) -> bool:
        return self.stopped

    # -- the one way in -------------------------------------------------------------------
    def handle(self, key: str, msg: Inbound, now: float) -> list[Out]:
        """One input, off ``key``: a subtask, a map (the merged one, its own, or another
        robot's), its pose, a navigation result, another robot's goal, a command, or the
        center's liveliness change."""
        me = self.robot
        if isinstance(msg, Liveliness):
            self.on_center_alive(msg.alive, now)
        elif isinstance(msg, Command):
            self.stopped = self.stopped or msg.kind == "stop"
            if msg.kind == "start":
                self.on_start(now)
        elif isinstance(msg, Subtask):
            return self.on_subtask(msg, now)
        elif isinstance(msg, MapUpdate):
            self.on_map(msg, now)
        elif isinstance(msg, NavResult):
            return self.on_nav_result(msg, now)
        elif isinstance(msg, NavGoal) and msg.robot != me:
            self.on_other_goal(msg, now)
        elif isinstance(msg, Pose) and msg.robot == me:
            if self.view is not None and not on_map(self.view, msg.x, msg.y):
                self.drops.drop(key, f"pose outside the map: ({msg.x:.1f}, {msg.y:.1f})")
            else:
                self.on_pose(msg, now)
        else:
            self.drops.drop(key, f"not an input of client {me}: {msg.TYPE}")
        return []

    @property
    def robot(self) -> str:
        return self.settings.robot

    @property
    def subtask_id(self) -> int:
        return self.subtask.subtask_id if self.subtask is not None else -1

    @property
    def goal_mode(self) -> bool:
        """Driving a centralized baseline's goal (not exploring a region)."""
        return self.subtask is not None and self.subtask.mode == "goal" and not self.autonomous

    # -- the center's presence ------------------------------------------------------------
    def track_center(self) -> None:
        """From now on, the center counts as up only while its token is seen."""
        self.center_alive = False

    def on_center_alive(self, alive: bool, now: float) -> None:
        if alive == self.center_alive:
            return
        self.center_alive = alive
        if alive:
            log.info("%s: a center is up", self.robot)
        else:
            log.warning("%s: the center is gone at t=%.1f", self.robot, now)

    def on_start(self, now: float) -> None:
        self.started = True

    def on_other_goal(self, msg: NavGoal, now: float) -> None:
        if msg.robot != self.robot and msg.path:
            self.others_goals[msg.robot] = np.asarray(msg.path[-1], dtype=np.float64)
            # Another robot drives to an exploration goal: the exploration has started,
            # though this client missed the start command and got no subtask before the
            # center went (a busy machine, a center killed early). Without this it would
            # wait for ever while the others explore alone.
            self.started = True

    def _go_autonomous(self, now: float) -> list[Out]:
        if not self.autonomous:
            log.warning("%s: no center; exploring on my own", self.robot)
        self.autonomous = True
        self._avoiding = True
        self.failures = 0
        self._event("autonomous")
        self.need_plan = True
        self.view = self._merge()
        return [self._progress(now)]

    def _autonomous_roi(self) -> BoolArray | None:
        """The whole map, minus the discs around the other robots' goals (if avoiding)."""
        if self.view is None:
            return None
        roi = np.ones(self.view.shape, dtype=bool)
        if not self._avoiding or not self.others_goals:
            return roi
        radius = self.settings.avoid_radius_m or self.settings.sensor_range_m
        rows, cols = self.view.shape
        centers = self.view.world_to_continuous(np.array(list(self.others_goals.values())))
        rr, cc = np.ogrid[:rows, :cols]
        r_cells = radius / self.view.resolution
        for row, col in centers:
            roi &= (rr + 0.5 - row) ** 2 + (cc + 0.5 - col) ** 2 > r_cells**2
        return roi

    # -- inputs ---------------------------------------------------------------------------
    def on_subtask(self, msg: Subtask, now: float) -> list[Out]:
        if msg.robot != self.robot:
            return []
        if self.subtask is not None and msg.subtask_id <= self.subtask.subtask_id:
            return []  # late or repeated: the current subtask stands
        self.started = True
        if self.autonomous:
            log.info("%s: subtask %d from a center; autonomy ends", self.robot, msg.subtask_id)
            self.autonomous = False
            self.others_maps.clear()  # the center's merged map holds them again
            self.view = self._merge()
        previous, was_exploring = self.goal, self.state == "exploring"
        self.subtask = msg
        self.roi = msg.roi.to_mask()
        self.failures = 0
        self.failed_cells = None
        self.goal = None
        self.odometry_at_start = self.pose.odometry_m if self.pose else 0.0
        if msg.regions > 0 and was_exploring and self._still_inside(previous, self.roi):
            # Already heading for work the new ROI keeps: drive on rather than re-route
            # along the new guide path (every center plan re-issues every subtask).
            self.goal = previous
            self._event("subtask explore")
            self.need_plan = False
            return [self._progress(now)]
        if msg.regions == 0:
            self._event("subtask empty")
            self.need_plan = False
            return [self._progress(now)]
        path = path_from_wire(msg.guide_path)
        if msg.mode == "goal":
            self.need_plan = False
            if path.shape[0] < 2:  # already there
                self._event("subtask at goal")
                return [self._progress(now)]
            self._event("subtask guide")
            # The region is the goal's only (for the yield of the goal, see _judge_yield).
            return [self._send_goal(path, self.roi, now), self._progress(now)]
        if path.shape[0] >= 2 and self.settings.follow_guide_path:
            self._event("subtask guide")
            self.need_plan = False
            leave = self.settings.end_guide_when_known or (
                msg.greedy and self.settings.end_greedy_guide_when_known
            )
            target = self._guide_target(path[-1]) if leave else None
            return [self._send_goal(path, None, now, target), self._progress(now)]
        self._event("subtask explore")
        self.need_plan = True
        return [self._progress(now)]

    def _guide_target(self, end_xy: np.ndarray) -> IntArray | None:
        """The ROI's observable unknown within the sensor range of ``end_xy`` (flat
        indices), or None when there is none to watch (the guide path is driven out)."""
        view, roi = self.view, self.roi
        if view is None or roi is None or roi.shape != view.shape:
            return None
        r_range = self.settings.sensor_range_m
        end = view.world_to_cell(np.asarray(end_xy, dtype=np.float64).reshape(1, 2))
        near = within_distance(end.astype(np.intp), view.shape, r_range, view.resolution)
        cells = np.flatnonzero(observable_unknown(view, roi & near, r_range))
        return cells if cells.size else None

    @staticmethod
    def _still_inside(goal: Goal | None, roi: BoolArray) -> bool:
        """Whether most of the region ``goal`` heads for lies in ``roi``."""
        return goal is not None and goal.region is not None and mostly_within(goal.region, roi)

    def on_map(self, msg: MapUpdate, now: float) -> None:
        grid = msg.grid.to_grid()
        if msg.source == GLOBAL:
            self.global_map = grid
        elif msg.source == self.robot:
            self.own_map = grid
        elif not self.autonomous:
            # The center's merged map holds it. Not kept: a grid held keeps the wire's
            # receiver copying the whole map for every message from every teammate (a
            # sixth of a live client's time with 16 robots). A client that goes
            # autonomous has the center's last merged map, and then subscribes to the
            # teammates' maps (``run_client``), each of which comes whole, as a snapshot.
            self.others_maps.pop(msg.source, None)
            return
        else:
            self.others_maps[msg.source] = grid
        self.view = self._merge()
        if self._judge is not None and msg.source == self.robot:
            self._judge_yield()
        g = self.goal
        if g is None or self.view is None or self.need_plan:
            return
        if self.state == "exploring":
            if g.region is not None and g.region.shape == self.view.shape:
                self.need_plan = self._known(g.region_cells) or (
                    self.settings.end_unseeable_goals and self._unseeable(g)
                )
            return
        target = g.target_cells
        if self.state != "guiding" or target is None or self.goal_mode:
            return
        if target.max() < self.view.data.size and self._known(target):
            log.debug("%s: guide path target known; planning locally", self.robot)
            self._event("target known")
            self.need_plan = True

    def _unseeable(self, g: Goal) -> bool:
        """Whether a scan from the goal's target would show less of its region's unknown
        than the robot's footprint (see ``ClientSettings.end_unseeable_goals``)."""
        assert self.view is not None and g.region is not None
        target = g.target_xy[None, :]
        gain = view_gain_m2(self.view, target, self.settings.sensor_range_m, g.region)
        return bool(gain[0] < math.pi * self.settings.robot_radius_m**2)

    def _known(self, cells: IntArray) -> bool:
        """Whether the share ``region_known_replan`` of ``cells`` (flat) is known (also
        for no cells at all)."""
        assert self.view is not None
        known = _known_count(self.view, cells)
        return cells.size == 0 or known >= self.settings.region_known_replan * cells.size

    def _merge(self) -> OccupancyGrid | None:
        maps = [m for m in (self.global_map, self.own_map) if m is not None]
        if self.autonomous:
            maps += list(self.others_maps.values())
        if not maps:
            return None
        base = maps[-1] if self.own_map is None else self.own_map
        maps = [m for m in maps if m.shape == base.shape]
        return merge_grids(maps)

    def on_pose(self, msg: Pose, now: float) -> None:
        if msg.robot == self.robot and (self.pose is None or msg.seq > self.pose.seq):
            self.pose = msg
            if self.goal is not None and msg.goal_id == self.goal.goal_id:
                self.goal.shown_t = max(self.goal.shown_t, msg.t)

    def on_nav_result(self, msg: NavResult, now: float) -> list[Out]:
        g = self.goal
        if msg.robot != self.robot or g is None or msg.goal_id != g.goal_id:
            return []  # a result for an old goal
        self.goal = None
        if self.goal_mode:
            if msg.status == "cancelled":
                return []  # pre-empted: a newer subtask is on its way or here
            self._event("goal reached" if msg.status == "reached" else "goal failed")
            if msg.status == "reached" and self.settings.skip_barren_goals:
                self._judge = g  # a goal's region is its subtask's ROI
            return [self._progress(now)]
        if msg.status == "reached":
            self.failures = 0
            if g.region is not None and self.settings.skip_barren_goals:
                self._judge = g  # by the next map, which holds the scan from the goal
        elif msg.status != "cancelled":
            self.failures += 1
            log.info("%s: goal %d failed (%s)", self.robot, msg.goal_id, msg.status)
            if g.region is not None and self.roi is not None and g.region.shape == self.roi.shape:
                # Not the same goal again: its region leaves this subtask's local plans.
                self.failed_cells = (
                    g.region if self.failed_cells is None else self.failed_cells | g.region
                )
            if self.failures >= self.settings.max_goal_failures:
                self._event("gave up")
                self._idle_since = now
                self.need_plan = False
                return [self._progress(now)]
        if self.state in ("guiding", "exploring"):
            self._event("goal over")
            self.need_plan = True
        return []

    def _judge_yield(self) -> None:
        """Record the goal reached last as barren (its point, to be avoided by later
        viewpoints) if not one cell of its region became known between the goal's sending
        and the robot's own map after its arrival."""
        g, view, self._judge = self._judge, self.view, None
        if g is None or g.region is None or g.region_cells.size == 0 or view is None:
            return
        if g.region.shape != view.shape:
            return
        if _known_count(view, g.region_cells) > g.known_at_send:
            return
        if len(self.barren_xy) >= MAX_PATH_POINTS:
            return
        log.info("%s: goal %d showed nothing of its region", self.robot, g.goal_id)
        self.barren_xy.append((float(g.target_xy[0]), float(g.target_xy[1])))

    @property
    def barren(self) -> int:
        """Goals that yielded nothing (see ``barren_xy``)."""
        return len(self.barren_xy)

    # -- planning -------------------------------------------------------------------------
    def plan_request(self, now: float) -> PlanRequest | None:
        if not self.need_plan or self.in_flight is not None or self.state != "exploring":
            return None
        if self.autonomous:
            self.roi = self._autonomous_roi()
        elif self.subtask is None:
            return None
        if self.view is None or self.pose is None or self.roi is None:
            return None
        if self.roi.shape != self.view.shape:
            log.warning("%s: subtask ROI does not match the map; waiting", self.robot)
            return None
        self.need_plan = False
        self.plan_seq += 1
        self.in_flight = self.plan_seq
        self._plan_subtask = self.subtask_id
        ratio = self._ratio()
        area = self.view.known_area_m2()
        return PlanRequest(
            plan_id=self.plan_seq,
            grid=self.view,
            robots_xy=np.array([[self.pose.x, self.pose.y]]),
            settings=self.settings.planner(),
            seed=self.settings.seed * 100_003 + self.plan_seq,
            roi=self.roi if self.failed_cells is None else self.roi & ~self.failed_cells,
            rrg=self._rrg,
            stats=ExplorationStats(ratio * area, area),
            avoid_xy=np.array(self.barren_xy, dtype=np.float64) if self.barren_xy else None,
        )

    def on_plan_done(self, outcome: PlanOutcome, now: float) -> list[Out]:
        if outcome.plan_id != self.in_flight:
            return []
        self.in_flight = None
        periodic, self._periodic = self._periodic, False
        self._rrg = outcome.rrg
        self.plans += 1
        self.plan_ms.append(outcome.compute_s * 1000)
        if self._plan_subtask != self.subtask_id:
            self.need_plan = self.state == "exploring"  # planned for an old subtask
            return []
        if self.state != "exploring":
            return []
        part = outcome.parts[0]
        if part.regions == 0:
            if self.autonomous and self._avoiding and self.others_goals:
                self._avoiding = False  # nothing away from the others: try everywhere
                self.need_plan = True
                return []
            self._event("nothing left")
            self._idle_since = now
            return [self._progress(now)]
        path = part.guide_path_xy
        # The goal is done when what can be seen of its region is: unknown beyond the
        # sensor range of every frontier (behind an outer wall, deep in a hall) would
        # keep a robot on a goal whose frontier is long cleared.
        region = part.first_region
        if self.view is not None and region.shape == self.view.shape:
            region = observable_unknown(self.view, region, self.settings.sensor_range_m)
        g = self.goal
        if periodic and g is not None and g.region is not None and mostly_within(region, g.region):
            g.checked_t = now  # a periodic replan that confirms the goal: drive on
            return []
        return [self._send_goal(path, region, now)]

    def on_plan_failed(self, plan_id: int, error: str, now: float) -> None:
        if plan_id == self.plan_seq:  # the latest plan (in flight, or just delivered)
            self.in_flight = None
            self.need_plan = self.state == "exploring"
            log.error("%s: local plan failed: %s", self.robot, error)

    def _send_goal(
        self,
        path: np.ndarray,
        region: BoolArray | None,
        now: float,
        target: IntArray | None = None,
    ) -> Out:
        self.goal_seq += 1
        msg = NavGoal(robot=self.robot, goal_id=self.goal_seq, t=now, path=path_to_wire(path))
        g = Goal(self.goal_seq, path[-1], region, now, msg, target_cells=target)
        view = self.view
        if region is not None and view is not None and region.shape == view.shape:
            g.known_at_send = _known_count(view, g.region_cells)
        self.goal = g
        return (Keys.nav_goal(self.robot), msg)

    def _resend_goal(self, now: float) -> list[Out]:
        g, p = self.goal, self.pose
        if g is None or g.msg is None or p is None or p.goal_id == g.goal_id:
            return []
        if now - g.resend_from < self.settings.goal_resend_s or p.t < g.sent_t:
            return []
        g.sent_t = now
        log.info("%s: goal %d not taken up (or its result lost); sent again", self.robot, g.goal_id)
        return [(Keys.nav_goal(self.robot), g.msg)]

    # -- reports --------------------------------------------------------------------------
    def next_deadline(self) -> float | None:
        """When :meth:`tick` may next have work (see :class:`rgx.node.serving.NodeCore`):
        going (or looking again) on its own without a center, a goal's resend, the
        periodic local replan, the next progress report."""
        s = self.settings
        if self.state in _FINISHED and not self.center_alive and self.started:
            if not self.autonomous:
                return -math.inf
            return self._idle_since + s.autonomous_retry_s - EARLY_S
        times = [self._next_progress_t]
        g, p = self.goal, self.pose
        if g is not None and g.msg is not None and p is not None and p.goal_id != g.goal_id:
            times.append(g.resend_from + s.goal_resend_s)
        period = self._replan_period(g)
        if g is not None and period is not None:
            times.append(g.checked_t + period)
        return min(times) - EARLY_S

    def _replan_period(self, g: Goal | None) -> float | None:
        """The periodic local replan's period while it watches goal ``g``, else None."""
        watched = (
            self.state == "exploring"
            and g is not None
            and g.region is not None
            and not self.need_plan
            and self.in_flight is None
        )
        return self.settings.local_replan_s if watched else None

    def tick(self, now: float) -> list[Out]:
        finished = self.state in _FINISHED
        if finished and not self.center_alive and self.started:
            if not self.autonomous:
                return self._go_autonomous(now)
            if now - self._idle_since >= self.settings.autonomous_retry_s:
                self._idle_since = now
                return self._go_autonomous(now)  # the others' maps may have grown
        out = self._resend_goal(now)
        g = self.goal
        period = self._replan_period(g)
        if g is not None and period is not None and now - g.checked_t >= period:
            self.need_plan = True
            self._periodic = True
        if now >= self._next_progress_t:
            out.append(self._progress(now))
        return out

    def _ratio(self) -> float:
        if self.subtask is not None:
            return self.subtask.travel_per_area_m_per_m2
        return float(Subtask.model_fields["travel_per_area_m_per_m2"].default)

    def remaining_workload_m(self) -> float:
        if self.roi is None or self.view is None or (self.subtask is None and not self.autonomous):
            return 0.0
        if self.roi.shape != self.view.shape:
            return 0.0
        if self._roi_box is None or self._roi_box[0] is not self.roi:
            self._roi_box = (self.roi, bounding_box(self.roi))
        # With every progress report: counted in a window around the ROI, whose box is
        # found once per ROI (on a 4M-cell map the whole-map form cost 8 ms a report).
        box = self._roi_box[1]
        if box is None:
            return 0.0
        cells = count_observable_unknown(self.view, self.roi, self.settings.sensor_range_m, box)
        return self._ratio() * cells * self.view.cell_area_m2

    def _progress(self, now: float) -> Out:
        self._next_progress_t = now + 1.0 / self.settings.progress_hz
        self.progress_seq += 1
        odo = self.pose.odometry_m if self.pose else 0.0
        sub = self.subtask
        msg = Progress(
            robot=self.robot,
            seq=self.progress_seq,
            t=now,
            subtask_id=sub.subtask_id if sub else -1,
            state=self.state,
            explored_workload_m=max(0.0, odo - self.odometry_at_start) if sub else 0.0,
            remaining_workload_m=self.remaining_workload_m(),
            expected_workload_m=sub.expected_workload_m if sub else 0.0,
            plans=self.plans,
            last_plan_ms=self.plan_ms[-1] if self.plan_ms else 0.0,
            autonomous=self.autonomous,
            barren=list(self.barren_xy),
        )
        return (Keys.progress(self.robot), msg)


def _known_count(view: OccupancyGrid, cells: IntArray) -> int:
    """How many of ``cells`` (flat indices into ``view``) are known."""
    return int(np.count_nonzero(np.take(view.data, cells) != UNKNOWN))


# -- runner -------------------------------------------------------------------------------


async def run_client(
    bus: Bus,
    core: ClientCore,
    *,
    stop: asyncio.Event,
    executor: Executor | None = None,
    plan_fn: PlanFn = run_plan,
) -> None:
    """Serve one robot until ``stop`` is set or a stop command arrives."""
    me = core.robot
    bus.declare_liveliness(Keys.alive("client", me))
    inputs = (
        Input(Keys.subtask(me), "fifo", 16),
        # Maps come as tiles: every message counts (a lost one costs a snapshot query).
        Input(Keys.MAPS_GLOBAL, "fifo", 64),
        Input(Keys.maps(me), "fifo", 64),
        Input(Keys.pose(me), "latest", 1),
        Input(Keys.nav_result(me), "fifo", 64),
        Input(Keys.CMD, "fifo", 16),
        # For exploring without a center: the others' maps and goals (the merged map and
        # our own come on their own inputs). The maps only while without one: they are
        # most of what a client would receive, and then it asks for each map's snapshot.
        Input(
            Keys.MAPS_ALL,
            "fifo",
            512,
            skip=(Keys.MAPS_GLOBAL, Keys.maps(me)),
            open_while=lambda: core.autonomous,
        ),
        Input(Keys.NAV_GOAL_ALL, "latest", 64, skip=(Keys.nav_goal(me),)),
        Input(Keys.alive("center"), liveliness=True),
    )
    core.track_center()
    await serve_core(core, bus, inputs=inputs, stop=stop, executor=executor, plan_fn=plan_fn)
