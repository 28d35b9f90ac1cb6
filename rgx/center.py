"""The center: merges the robots' maps, plans globally, hands out subtasks.

:class:`CenterCore` holds every decision and no I/O: messages and the simulated time go
in through :meth:`CenterCore.handle`, messages to publish and plan requests come out; its
states are the table :data:`TRANSITIONS`. :func:`run_center` is configuration: its
subscriptions, its liveliness token and log forwarding, served by
:func:`rgx.node.serving.serve_core` (plans in a worker process, so the loop keeps
receiving while OR-Tools works).

Replanning triggers: the start command or a ``replan`` command; a robot's current subtask
reported done or failed; abnormal progress, ``explored + remaining - expected >=
abnormal_threshold_m`` (workloads in metres, see :class:`rgx.protocol.Progress`; for a
greedy plan's regions only with ``CenterSettings.abnormal_when_greedy``), summed over
the subtasks of one assignment (a plan that hands a robot its current region again
continues the assignment: ``Subtask.assignment_id``, matched by overlap).
Triggers that arrive while a plan is running are merged into one plan after it.

Faults. A robot takes part in plans while its client's liveliness token
(``alive/client/<robot>``) exists: when the token goes (the client was killed, hung past
the Zenoh lease, or lost its network) the center replans without the robot, so the others
take over its regions; when it comes back the center replans with it. A subtask that a
robot's progress reports have not acknowledged within ``subtask_resend_s`` is sent again
(a repeated subtask is harmless: clients ignore ids they have seen). A center that starts
while clients already report subtasks (it was restarted) takes the exploration over:
subtask ids continue above every id the clients report. The first plan, a fresh
center's as a restarted one's, waits for a map from every robot (robots publish full maps,
so one of each is the whole picture), for at most ``map_wait_s``.

``method`` chooses the framework. "rgx" is the hierarchy above. The centralized baselines
("ctr": the same RegionGraph plan, "mtsp", "gre") send each robot its navigation goal as a
"goal" subtask and replan, for the whole team, whenever any robot reaches or fails its
goal; a robot that has reached its goal waits for that plan.

May import: rgx.node, rgx.transport, rgx.protocol, rgx.algo.
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections import Counter
from collections.abc import Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, field, replace
from typing import Final, Literal

import numpy as np
from pydantic import Field

from rgx.algo.baselines import Method
from rgx.algo.grid import BoolArray, FloatArray, OccupancyGrid, mostly_within
from rgx.algo.partition import observable_unknown
from rgx.algo.region_graph import ExplorationStats
from rgx.algo.rrg import RRG
from rgx.algo.settings import Assignment, PlannerSettings, RouteSearch, RouteStart
from rgx.node.planjob import KeptGraph, PlanOutcome, PlanRequest, RobotPart, run_plan
from rgx.node.serving import (
    EARLY_S,
    Inbound,
    Input,
    Liveliness,
    NodePlanning,
    PlanFn,
    SimClock,
    logs_on_bus,
    serve_core,
)
from rgx.node.states import from_any, next_state
from rgx.protocol import (
    GLOBAL,
    CenterState,
    CenterStatus,
    Command,
    DropCounter,
    GridPayload,
    Keys,
    MapUpdate,
    MaskPayload,
    Message,
    Pose,
    Progress,
    Subtask,
    path_to_wire,
    robot_of,
)
from rgx.transport.bus import Bus

TriggerKind = Literal[
    "start",
    "team",
    "takeover",
    "idle",
    "done",
    "failed",
    "abnormal",
    "command",
    "retry",
    "periodic",
    "stale",
]
"""Why the center planned: the start command, a robot lost or back, a restarted center
taking over, an empty robot asking again, a subtask done or failed, abnormal progress, a
replan command, a failed plan retried, the periodic replan, or a plan made stale by the
work done since it (``replan_work_share``)."""

log = logging.getLogger("rgx.center")

CENTER_STATES: Final[tuple[CenterState, ...]] = ("waiting", "exploring", "complete", "stopped")
TRANSITIONS: Final[dict[tuple[CenterState, str], CenterState]] = {
    ("waiting", "start"): "exploring",  # the start command
    ("waiting", "takeover"): "exploring",  # clients already at work: a restarted center
    ("exploring", "complete"): "complete",  # a plan found no reachable frontier left
    **from_any(CENTER_STATES, "stop", "stopped"),  # a stop command, in any state
}
"""The center's states: every change of :attr:`CenterCore.state` goes through this table."""

Out = tuple[str, Message]


class CenterSettings(NodePlanning):
    """Center parameters (simulated seconds, metres)."""

    method: Method = "rgx"
    """The planning framework: "rgx" (hierarchical) or a centralized baseline."""
    abnormal_threshold_m: float = Field(20.0, gt=0)
    """Replan when a subtask looks this many metres longer than the center expected."""
    abnormal_share: float | None = Field(None, gt=0)
    """rgx: the abnormal-progress excess must also reach this share of the subtask's
    expected workload (``max(abnormal_threshold_m, share * expected)``). None: the fixed
    threshold alone, the default. Why it was tried: with 16 robots on the warehouse (seed
    0) abnormal progress was a reason for 629 of 264 plans, and 4,175 of 4,224 subtasks
    were cut short; 20 m is within the estimate's error on a 50-170 m subtask. Measured
    (rgx AET paired against None, geometric mean over 10 maps, 2 / 4 / 8 robots): 0.5 gave
    1.000 / 1.012 / 1.000 on tuning seeds 10-11 and 1.019 / 1.011 / 1.000 on fresh seeds
    12-13; 1.0 gave 1.001 / 1.020 / 1.007 on seeds 10-11. With 16 robots on the warehouse
    0.5 made 191 plans against 264 and sent 3,056 subtasks against 4,224, the robots spent
    5,128 robot-seconds on guide paths against 7,100, and the team knew more until 700 s
    (28.5% against 25.4% at 200 s, 41.9% against 38.2% at 300 s), but the AET was 935 s
    against 920 s: the last tenth of the map, where the subtasks are small and the 20 m
    floor rules, took longer (``bench/results/2026-12-24-session21.md``)."""
    abnormal_when_greedy: bool = True
    """rgx: watch abnormal progress on the subtasks of a greedy plan too (one region per
    robot; ``PlannerSettings.assigns_greedily``). False: a greedy plan's regions bring a
    plan only when they end. Why False was tried: the signal is the hierarchy's check that
    a robot's route still matches the plan that made it, a greedy plan makes no route,
    and its team replans whenever any robot ends its region. Left at True: measured (rgx
    AET paired against True, benchmark mode) it gave 0.968 with 8 robots on 10 maps on
    tuning seeds 20-23 (40 runs; 95% interval 0.933-1.004) and 1.002 with 16; with
    ``ClientSettings.end_greedy_guide_when_known`` on fresh seeds 40-43, 0.993 with 8
    robots (0.965-1.021) and 0.998 with 16, and with 16 robots on the two 200 x 200 m maps
    (fresh seeds 3-4) 1.028 over four runs that ranged from 0.87 to 1.21
    (``bench/results/2026-12-25-session26.md``): no gain that the runs can show."""
    min_replan_interval_s: float | None = Field(None, ge=0)
    """Simulated seconds between two plans (triggers in between are merged). Default: 1 s
    for rgx; 0 for the centralized baselines, which replan at every goal reached."""
    map_publish_hz: float = Field(1.0, gt=0)
    """Merged map rate, per simulated second."""
    status_hz: float = Field(1.0, gt=0)
    idle_replan_s: float = Field(10.0, gt=0)
    """A robot left without a region asks for a new plan this often (simulated s)."""
    subtask_resend_s: float = Field(3.0, gt=0)
    """Send a subtask again when no progress report acknowledged it this long (simulated s)."""
    map_wait_s: float = Field(10.0, gt=0)
    """The first plan, and a restarted center's, waits this long (simulated s) for a map
    from every robot, then plans with the maps it has (a robot whose map never comes
    must not hold the team back)."""
    keep_assignments: bool = False
    """rgx: a plan does not re-issue a robot's subtask when the robot is still working on
    it and the new first region lies mostly in its current ROI (see
    :meth:`CenterCore._keeps`). Off: on tuning seeds 0-1 of 10 maps it gave rgx AET 0.996
    at 2 robots and 1.086 at 4 (paired against off): a kept subtask keeps its old ROI,
    and the robot works through a partition that the map has outgrown."""
    periodic_replan_s: float | None = Field(None, gt=0)
    """rgx: plan again when no plan was made this long (simulated s), so that the regions
    and their owners follow the map as it grows (None: only on the other triggers). The
    centralized baselines replan at every goal anyway."""

    replan_work_share: float | None = Field(None, gt=0, le=1)
    """rgx: plan again once the team has made this share of the last plan's work known:
    the observable unknown area of the merged map when the plan was asked for (the area
    its regions' workloads count), against the area known since. The plan's partition and
    routes were made for a map that has changed by that much. With more robots the map
    changes faster, so the plans come more often in time. None: off, the default.
    Measured on tuning seeds 0-4 of 10 maps (rgx AET paired against off, 2 / 4 robots;
    about 30 runs each before the sweeps were stopped): 0.25 gave 1.064 / 0.990 (plans per
    run 4.2 -> 14.4 and 5.9 -> 15.6), 0.5 gave 1.032 / 1.002. As with a plan every 6 s
    (``periodic_replan_s``), the fresher plans help a little at 4 robots and cost more at
    2, where a plan re-routes robots that were working through large ROIs."""
    ratio_area: Literal["team", "own"] = "team"
    """The area under the travel-per-area ratio: "team", what the merged map knows (the
    paper's); "own", the sum of what each robot's own map knows, so that a robot's drive
    through space a teammate has seen counts the area it sees again, as a region's
    workload does (a robot must see the region itself). Left at "team": on tuning seeds
    0-1 of 10 maps, "own" brought the finished subtasks' driven / predicted cost from
    0.43 to 0.62 at 4 robots (fewer cut, 252 against 301; abnormal plans 24 against 38),
    but rgx AET moved by 1.005 at 2 robots and 1.006 at 4 (paired; intervals 0.98-1.03,
    0.97-1.05)."""
    switch_cost_m: float = Field(0.0, ge=0)
    """rgx: what changing a working robot's target costs in the routing (metres on its
    first arc; see :func:`rgx.algo.routing.switch_penalty`). 0: nothing, the default.
    Measured on tuning seeds 0-1 of 10 maps (rgx AET paired against 0, geometric mean):
    6 m (the sensor range, about how far a viewpoint moves between two plans) gave 1.016
    at 2 robots and 1.018 at 4, 12 m 1.024 and 1.075. It stops the targets flapping
    between plans late in a run (hotel_L2, 4 robots: 73 to 66 s, 70 to 66 s), but on the
    whole the center's changes of target pay for themselves."""

    progress_over_assignment: bool = True
    """rgx: the abnormal-progress signal spans an assignment, not one subtask. A plan
    that hands a working robot its current region again (the new first region lies mostly
    in the current one: the same work, matched by overlap) continues the assignment: the
    excess that the robot's reports showed on the subtask it replaces (explored + remaining
    - expected, signed) is carried into the new one, so a robot that drives on and on
    without clearing its region reaches the threshold even though every plan re-issues its
    subtask. An abnormal trigger resets the carry: the plan it causes is the new judgment.
    False: every subtask starts from 0 (the signal then can only fire within one subtask,
    a few seconds between two plans)."""

    route_start: RouteStart = "parallel"
    """rgx: how the center's routing search starts (``PlannerSettings.route_start``); the
    centralized baselines keep "parallel" whatever this says. Left at "parallel": on 10
    maps (rgx AET paired against it, geometric mean) "cheaper" gave 1.033 at 2 robots,
    1.003 at 4 and 1.003 at 8 on tuning seeds 0-1, and 1.044, 0.962 and 0.969 on fresh
    seeds 2-3. With 16 robots on warehouse it halved the plans' longest route, and in two
    runs capped at 400 s the team explored faster (49.0% against 43.8% at 400 s, and
    48.6% against 48.2%), but there is no AET at 16 robots yet
    (``bench/results/2026-12-23-session15.md``). "warm" (the last plan's routes carried
    over) gave 1.032, 1.036 and 0.978 on fresh seeds 6-7; with 16 robots it found a
    shorter longest route in 0.32-0.63 of the routing time without a clock, and under the
    live 50 ms guard a longest route 0.57-0.79 of the parallel start's, while a capped
    16-robot benchmark run explored the same (24.9% against 25.1% at 200 s, 40.6% against
    40.3% at 300 s; ``bench/results/2026-12-24-session19.md``)."""

    assignment: Assignment = "auto"
    """rgx: how the center gives robots regions (``PlannerSettings.assignment``): "routes",
    the RegionGraph's open VRP; "greedy", one region per robot by GRE's coordinated greedy
    utility, explored locally by the robot's client; "auto" (the default), greedy for a
    plan of 8 robots or more (``PlannerSettings.greedy_from_robots``) or on a map of
    3,600 m2 or more per robot (``PlannerSettings.greedy_from_area_m2_per_robot``), and
    routes otherwise. The centralized baselines keep "routes" (GRE assigns greedily in any
    case).

    Why the map's area as well (session 31): with 4 robots on the 200 x 200 m maps
    (10,000 m2 per robot) the routes fell far behind: the team knew 14.5% of the warehouse
    at 400 s against the greedy center's 26.2%, and 46.2% of the hospital at 800 s against
    61.6% (seed 1); on fresh seed 2, 29.9% against 54.2% and 52.6% against 61.3% at
    800 s. A routed robot's regions there are a quarter of the site, its route
    grew to 380 m within 400 s, and the robots drove over known ground 41% of the time
    (20% greedy); on the small maps (at most 2,540 m2 of map, so at most 1,270 m2 per
    robot with 2) the routes are driven (3-7 center plans in a 4-robot run) and win
    (greedy / routes 1.082 at 4 robots, fresh seeds 50-51). 3,600 m2 (a 60 m square per
    robot) lies in the gap between the two scales measured, nearer the small one because
    routes on a large site cost more than greedy plans on a small one; sites between are
    untested (``bench/results/2026-12-25-session31.md``).

    Why 8: the greedy center against the routes (rgx AET paired, 10 maps) was 1.079 at 2
    robots (seeds 6-7), 1.065 and 0.990 at 4 (seeds 4-5, 6-7), and 0.994, 0.975 and, on
    the fresh seeds 15-19, 0.985 at 8 (50 runs; 95% interval 0.954-1.016); with 16 robots
    on the warehouse it completed in 742 s against the routes' 920 s (seed 0). A larger
    team replans more often (any robot's end or abnormal progress starts a plan), so only
    each robot's first region is driven, and the routes' balance of the work the team can
    see matters less than reaching much unknown soon
    (``bench/results/2026-12-24-session18.md``, ``2026-12-24-session24.md``)."""

    route_search: RouteSearch = "compiled"
    """rgx: how the center's routing search improves its first solution
    (``PlannerSettings.route_search``); the centralized baselines keep "guided" whatever
    this says. "compiled" (rgx's compiled descent on the same objective, the better of
    two starts' local optima; :meth:`rgx.algo.routing.OrToolsSolver._compiled_search`):
    the same exploration as OR-Tools' descent with 2-8 robots (rgx AET paired against it,
    geometric mean over 10 maps: 0.985 / 0.990 / 0.985 at 2 / 4 / 8 robots on seeds 6-7,
    0.971 / 1.003 / 1.020 on fresh seeds 8-9), and a 16-robot plan's routing in 1-50 ms
    where OR-Tools' descent takes 0.5-53 s without a clock and stops near its first
    solution within the live 50 ms guard (``bench/results/2026-12-24-session20.md``).
    Before it, "descent" (OR-Tools' greedy descent, which ends at its first local
    optimum): on the small built-in maps with 4 robots, half explored, a warm plan's
    routing took 8-33 ms
    against 21-52 ms for guided local search within the live 50 ms guard
    (``rgx bench-plan --team-sizes 4 --route-search``, a loaded machine); over 28 such
    routing problems under that guard its objective (the longest route, then the total)
    was 2.1% above the best against 1.9%. In the benchmark (rgx AET paired against
    "guided", geometric mean, 10 maps): 1.000 / 1.013 / 1.002 at 2 / 4 / 8 robots on
    tuning seeds 4-5, and 1.002 / 0.975 / 1.000 on fresh seeds 6-7, with 0.91-0.97 of the
    runs' wall time (``bench/results/2026-12-24-session18.md``): the same exploration
    for less plan time."""

    solver_stall_solutions: int | None = Field(20, ge=1)
    """rgx: the center's routing search also ends once this many solutions in a row found
    no better one, whatever its limits (``PlannerSettings.solver_stall_solutions``); the
    centralized baselines never stop so. A live center keeps its time limit as a guard;
    the benchmark gives rgx's center no other budget (``RunSpec.solver_stall_solutions``).
    Why: a fixed budget does not follow the problem. Over the routing problems of six small
    maps with 4 robots and of the two large ones with 16 (30-70% explored), 50 solutions
    left the best route 3.5% and 103% above the best of a 1-3 s search on average, 50 ms
    5.4% and 117%; 20 solutions without a better one stopped within 0.9% and 2.0%, at a
    median of 40 ms on the small problems (10: 1.3%; 50: 0.5% at three times the time).
    In the benchmark, against 50 solutions (rgx AET paired, geometric mean, 10 maps): the
    stop in every plan gave 1.003 / 1.001 / 0.985 at 2 / 4 / 8 robots on tuning seeds
    0-1 and 1.025 / 0.989 / 0.999 on seeds 2-3, the loss at 2 robots from the clients'
    local routes (campus 1.26 and 1.24); in the center's plans only, 1.006 / 0.986 /
    0.999 on seeds 2-3, and 1.008 / 0.989 / 1.001 on seeds 4-5, the report: neutral for
    small teams. With 16 robots on warehouse it halved the planned longest route, and in
    two runs capped at 400 s the team knew 53.8% and 49.9% of the map against 48.2% and
    43.8%, for 1-6 s of routing per plan (``bench/results/2026-12-23-session16.md``)."""

    def planner(self) -> PlannerSettings:
        start = "parallel" if self.centralized else self.route_start
        stall = None if self.centralized else self.solver_stall_solutions
        return replace(
            super().planner(),
            switch_cost_m=self.switch_cost_m,
            route_start=start,
            route_search="guided" if self.centralized else self.route_search,
            assignment="routes" if self.centralized else self.assignment,
            solver_stall_solutions=stall,
        )

    @property
    def centralized(self) -> bool:
        return self.method != "rgx"

    @property
    def replan_interval_s(self) -> float:
        if self.min_replan_interval_s is not None:
            return self.min_replan_interval_s
        return 0.0 if self.centralized else 1.0


@dataclass
class RobotView:
    """What the center knows of one robot."""

    pose: Pose | None = None
    subtask: Subtask | None = None
    progress: Progress | None = None
    abnormal_reported: bool = False
    finish_reported: bool = False
    """Whether this subtask's done/failed report has triggered a plan already."""
    idle_trigger_t: float = -math.inf
    alive: bool = True
    """Whether the robot's client is up (its liveliness token exists)."""
    sent_t: float = -math.inf
    """When its current subtask was last sent (simulated s)."""
    roi: BoolArray | None = None
    """The current subtask's ROI, decoded (for :meth:`CenterCore._keeps`)."""
    first_region: BoolArray | None = None
    """The cells of the current subtask's first region when it was planned: the
    assignment's region, for matching the next plan's (see :meth:`CenterCore._continues`)."""
    assignment_id: int = -1
    """The current subtask's assignment (``Subtask.assignment_id``)."""
    carried_excess_m: float = 0.0
    """The abnormal-progress excess of the assignment's earlier subtasks (metres)."""
    barren: list[tuple[float, float]] = field(default_factory=list)
    """The goals it reached without seeing a cell of their region (its latest report):
    no plan chooses a viewpoint near one."""
    route_xy: FloatArray | None = None
    """The viewpoints of its route's regions in the last plan that had it, in order (the
    warm start of the next plan's routing, ``route_start="warm"``)."""


@dataclass(frozen=True)
class PlanRecord:
    plan_id: int
    reasons: tuple[str, ...]
    requested_t: float
    compute_s: float
    regions: int
    makespan_m: float


@dataclass
class CenterCore:
    """The center's decisions. Every method takes the simulated time ``now`` (seconds)."""

    settings: CenterSettings
    robots: Sequence[str]
    state: CenterState = "waiting"
    views: dict[str, RobotView] = field(default_factory=dict)
    mapped: set[str] = field(default_factory=set)
    """The robots whose maps have come."""
    local_maps: dict[str, OccupancyGrid] = field(default_factory=dict)
    """Each robot's latest map, kept only for ``ratio_area="own"``, which counts what
    each knows: a grid held keeps the wire's receiver copying the whole map for every
    message (a tenth of the center's time in a live 16-robot team)."""
    merged: OccupancyGrid | None = None
    plan_id: int = 0
    subtask_id: int = 0
    in_flight: int | None = None
    pending: list[str] = field(default_factory=list)
    triggers: list[tuple[float, str]] = field(default_factory=list)
    kept: int = 0
    """Subtasks a plan did not re-issue because the robot kept its work (keep_assignments)."""
    assignment_seq: int = 0
    """The last assignment id handed out (an id names a robot's work on one region)."""
    continued: int = 0
    """Subtasks that continued the robot's assignment (the same region again)."""
    trigger_counts: Counter[TriggerKind] = field(default_factory=Counter)
    """How often each kind of trigger fired (triggers merged into one plan all count)."""
    history: list[PlanRecord] = field(default_factory=list)
    last_plan_t: float = -math.inf
    _in_flight_reasons: tuple[str, ...] = ()
    _in_flight_t: float = 0.0
    _rrg: RRG | KeptGraph | None = None
    _map_seq: int = 0
    _status_seq: int = 0
    _next_map_t: float = 0.0
    _next_status_t: float = 0.0
    _map_dirty: bool = False
    _in_flight_robots: tuple[str, ...] = ()
    _planned_known_m2: float = 0.0
    """The merged map's known area when the last plan was asked for."""
    _planned_work_m2: float = math.inf
    """Its observable unknown area then (see ``CenterSettings.replan_work_share``)."""
    _map_seqs: dict[str, int] = field(default_factory=dict)
    taking_over: bool = False
    """Started while the clients were already exploring (a restarted center)."""
    membership_changes: list[tuple[float, str, bool]] = field(default_factory=list)
    """(simulated s, robot, alive) for every liveliness change seen."""
    reason: str = ""
    drops: DropCounter = field(default_factory=lambda: DropCounter(log))
    """Inputs refused by :meth:`handle` (not a team robot's, a pose off the map)."""
    _merges: int = 0
    """Maps merged so far (the stale trigger's input changes with each)."""
    _stale_checked: tuple[int, float] | None = None
    """(merges, planned known area) when the stale trigger was last judged."""
    _map_wait_t: float | None = None
    """When the first plan (or a restarted center's) began to wait for robots' maps."""

    def __post_init__(self) -> None:
        self.views = {r: RobotView() for r in self.robots}

    def _event(self, event: str) -> None:
        self.state = next_state(TRANSITIONS, self.state, event)

    @property
    def finished(self) -> bool:
        return self.state == "stopped"

    # -- the one way in -------------------------------------------------------------------
    def handle(self, key: str, msg: Inbound, now: float) -> list[Out]:
        """One input, off ``key``: a robot's map, pose or progress, a command, or a client's
        liveliness change. What is not a team robot's, or is a pose off the map, is
        dropped (counted in ``drops``)."""
        if isinstance(msg, Liveliness):
            robot = robot_of(key)
            if robot is None or robot not in self.views:
                self.drops.drop(key, "liveliness token of a robot not in the team")
                return []
            self.on_robot_alive(robot, msg.alive, now)
            return [self.status_message(now)]  # who takes part, at once
        if isinstance(msg, Command):
            self.on_command(msg, now)
            return [self.status_message(now)] if self.state == "stopped" else []
        if isinstance(msg, MapUpdate) and msg.source == GLOBAL:
            return []  # our own merged map, back from the bus
        if isinstance(msg, MapUpdate) and self._member(key, msg.source):
            self.on_map(msg, now)
        elif isinstance(msg, Pose) and self._member(key, msg.robot):
            if self.merged is not None and not on_map(self.merged, msg.x, msg.y):
                self.drops.drop(key, f"pose outside the map: ({msg.x:.1f}, {msg.y:.1f})")
            else:
                self.on_pose(msg, now)
        elif isinstance(msg, Progress) and self._member(key, msg.robot):
            self.on_progress(msg, now)
        elif not isinstance(msg, MapUpdate | Pose | Progress):
            self.drops.drop(key, f"not an input of the center: {msg.TYPE}")
        return []

    def _member(self, key: str, robot: str) -> bool:
        """A message about a robot (on its own key) counts only for a robot of the team."""
        if robot in self.views:
            return True
        self.drops.drop(key, f"not a team robot's key: message for {robot}")
        return False

    # -- inputs ---------------------------------------------------------------------------
    def track_liveliness(self) -> None:
        """From now on, robots take part only while their client's token is seen."""
        for view in self.views.values():
            view.alive = False

    @property
    def active(self) -> list[str]:
        """The robots that take part in plans (in team order)."""
        return [r for r, v in self.views.items() if v.alive]

    def on_robot_alive(self, robot: str, alive: bool, now: float) -> None:
        """The client of ``robot`` appeared or disappeared."""
        view = self.views.get(robot)
        if view is None or view.alive == alive:
            return
        view.alive = alive
        self.membership_changes.append((now, robot, alive))
        if not alive:
            view.subtask = None  # it may come back with a fresh client: a new subtask then
            view.progress = None
            view.route_xy = None  # back, it starts afresh: no old route for a warm start
        if self.state == "exploring":
            what = "rejoined" if alive else "lost"
            log.warning(
                "robot %s %s (client liveliness) at t=%.1f; replanning with %s",
                robot,
                what,
                now,
                ", ".join(self.active) or "no robot",
            )
            self._trigger(now, f"{robot} {what}", "team")
        else:
            log.info("robot %s %s", robot, "up" if alive else "down")

    def on_map(self, msg: MapUpdate, now: float) -> None:
        if msg.source not in self.views:
            return
        if msg.seq < self._map_seqs.get(msg.source, -1):
            return  # older than one already merged (reordered); the newer one holds it all
        self._map_seqs[msg.source] = msg.seq
        grid = msg.grid.to_grid()
        if self.merged is not None and not grid.same_geometry(self.merged):
            log.warning("map from %s has a different geometry; ignored", msg.source)
            return
        self.mapped.add(msg.source)
        if self.settings.ratio_area == "own":
            self.local_maps[msg.source] = grid
        self.merged = grid if self.merged is None else self.merged.merged_with(grid)
        self._map_dirty = True
        self._merges += 1

    def on_pose(self, msg: Pose, now: float) -> None:
        view = self.views.get(msg.robot)
        if view is None:
            return
        if view.pose is None or msg.seq > view.pose.seq or msg.t > view.pose.t:
            view.pose = msg

    def on_progress(self, msg: Progress, now: float) -> None:
        view = self.views.get(msg.robot)
        if view is None:
            return
        if view.progress is not None and msg.seq <= view.progress.seq and msg.t <= view.progress.t:
            return  # stale or repeated
        view.progress = msg
        if msg.barren:
            view.barren = list(msg.barren)
        if msg.subtask_id > self.subtask_id:
            # A restarted center: go on numbering above every subtask the robots hold, or
            # they would ignore ours as old.
            self.subtask_id = msg.subtask_id
        if self.state == "waiting" and (msg.subtask_id >= 0 or msg.autonomous):
            # A robot on a subtask, or exploring alone (which a client does only once the
            # exploration has started and the center is gone): a restarted center. Without
            # the second case, a center restarted after every client had finished its last
            # subtask would wait for a start command that never comes again.
            self._event("takeover")
            self.taking_over = True
            log.warning(
                "%s reports %s: taking over a running exploration",
                msg.robot,
                f"subtask {msg.subtask_id}" if msg.subtask_id >= 0 else "exploring alone",
            )
            self._trigger(now, "taking over a running exploration", "takeover")
        current = view.subtask
        if self.state != "exploring" or current is None or msg.subtask_id != current.subtask_id:
            return  # a report on an old subtask changes nothing
        if msg.state == "idle" and current.regions == 0:
            # An empty subtask is finished at once; the map has grown since, so ask again,
            # but no more often than idle_replan_s.
            if now - view.idle_trigger_t >= self.settings.idle_replan_s:
                view.idle_trigger_t = now
                self._trigger(now, f"{msg.robot} idle", "idle")
            return
        if msg.state in ("done", "failed"):
            if not view.finish_reported:  # reports repeat every period: plan once
                view.finish_reported = True
                self._trigger(now, f"{msg.robot} subtask {msg.subtask_id} {msg.state}", msg.state)
            return
        if current.mode == "goal":
            return  # a goal has no workload to watch: its end triggers the next plan
        if current.greedy and not self.settings.abnormal_when_greedy:
            return  # a greedy plan's region: its end triggers the next plan
        excess = view.carried_excess_m + _excess(msg)
        if excess >= self._abnormal_at(msg) and not view.abnormal_reported:
            view.abnormal_reported = True
            self._trigger(
                now,
                f"{msg.robot} abnormal progress (+{excess:.1f} m"
                f" over {msg.expected_workload_m:.1f} m expected)",
                "abnormal",
            )

    def _abnormal_at(self, report: Progress) -> float:
        """The excess (metres) at which ``report``'s subtask counts as abnormal."""
        s = self.settings
        if s.abnormal_share is None:
            return s.abnormal_threshold_m
        return max(s.abnormal_threshold_m, s.abnormal_share * report.expected_workload_m)

    def on_command(self, msg: Command, now: float) -> None:
        if msg.kind == "stop":
            self._event("stop")
            self.reason = f"stopped by {msg.issued_by}"
            self.pending.clear()
            return
        if self.state in ("complete", "stopped"):
            return
        if msg.kind == "start":
            if self.state == "waiting":
                self._event("start")
                self._trigger(now, "start", "start")
        elif self.state == "exploring":
            self._trigger(now, f"replan requested by {msg.issued_by}", "command")

    def _trigger(self, now: float, reason: str, kind: TriggerKind) -> None:
        self.triggers.append((now, reason))
        self.trigger_counts[kind] += 1
        self.pending.append(reason)
        log.info("replan trigger at t=%.1f: %s", now, reason)

    # -- planning -------------------------------------------------------------------------
    def plan_request(self, now: float) -> PlanRequest | None:
        """A plan to run now, if one is due and possible (one at a time)."""
        if self.state != "exploring" or not self.pending or self.in_flight is not None:
            return None
        if now - self.last_plan_t < self.settings.replan_interval_s:
            return None
        robots = self.active
        if not robots or self.merged is None:
            return None
        if any(self.views[r].pose is None for r in robots):
            return None
        missing = (
            [r for r in robots if r not in self.mapped]
            if self.taking_over or self.plan_id == 0
            else []
        )
        if missing:
            # The first plan, and a restarted center's: wait for the whole picture. A
            # first plan made on the first robots' scans alone gave 11 regions for 16
            # robots instead of 19, and five robots stood 30 s for the next plan.
            if self._map_wait_t is None:
                self._map_wait_t = now
            if now - self._map_wait_t < self.settings.map_wait_s:
                return None
            log.warning(
                "planning without a map from %s after %.0f s",
                ", ".join(missing),
                now - self._map_wait_t,
            )
        self.plan_id += 1
        self.in_flight = self.plan_id
        self._in_flight_reasons = tuple(self.pending)
        self._in_flight_t = now
        self.pending.clear()
        self.last_plan_t = now
        self._in_flight_robots = tuple(robots)
        poses = [self.views[r].pose for r in robots]
        xy = np.array([[p.x, p.y] for p in poses if p is not None])
        odometry = sum(v.pose.odometry_m for v in self.views.values() if v.pose is not None)
        area = self.merged.known_area_m2()
        if self.settings.replan_work_share is not None and not self.settings.centralized:
            self._planned_known_m2 = area
            work = observable_unknown(self.merged, None, self.settings.sensor_range_m)
            self._planned_work_m2 = int(np.count_nonzero(work)) * self.merged.cell_area_m2
        if self.settings.ratio_area == "own":
            own = [
                self.local_maps[r].known_area_m2()
                for r, v in self.views.items()
                if v.pose is not None and r in self.local_maps
            ]
            area = max(area, sum(own))
        return PlanRequest(
            plan_id=self.plan_id,
            grid=self.merged,
            robots_xy=xy,
            settings=self.settings.planner(),
            seed=self.settings.seed + self.plan_id,
            rrg=self._rrg,
            stats=ExplorationStats(odometry, area),
            method=self.settings.method,
            avoid_xy=self._barren_xy(),
            owner=self._owner(robots),
            route_hint_xy=self._route_hint(robots),
        )

    def _route_hint(self, robots: Sequence[str]) -> tuple[FloatArray, ...] | None:
        """rgx with ``route_start="warm"``: each robot's route in the last plan (empty for
        a robot that had none); None otherwise, or before the first plan."""
        if self.settings.centralized or self.settings.route_start != "warm":
            return None
        routes = [self.views[r].route_xy for r in robots]
        if all(q is None for q in routes):
            return None
        return tuple(np.zeros((0, 2)) if q is None else q for q in routes)

    def _owner(self, robots: Sequence[str]) -> np.ndarray | None:
        """rgx: each cell's robot (its position in ``robots``) in the subtasks the robots
        are working on (guiding or exploring, by their latest reports), -1 for nobody's;
        None when no robot is at work, or without a switch cost."""
        if self.settings.centralized or self.settings.switch_cost_m <= 0:
            return None
        owner: np.ndarray | None = None
        for v, robot in enumerate(robots):
            view = self.views[robot]
            current = view.subtask
            if current is None or view.roi is None or current.regions == 0:
                continue
            if not _working_on(view.progress, current):
                continue
            if owner is None:
                owner = np.full(view.roi.shape, -1, dtype=np.int16)
            if view.roi.shape == owner.shape:
                owner[view.roi] = v
        return owner

    def _barren_xy(self) -> np.ndarray | None:
        """Every robot's barren goals, (m, 2), or None without one."""
        points = [p for v in self.views.values() for p in v.barren]
        return np.array(points, dtype=np.float64) if points else None

    def on_plan_done(self, outcome: PlanOutcome, now: float) -> list[Out]:
        if outcome.plan_id != self.in_flight:
            return []
        self.in_flight = None
        self._rrg = outcome.rrg
        self.history.append(
            PlanRecord(
                outcome.plan_id,
                self._in_flight_reasons,
                self._in_flight_t,
                outcome.compute_s,
                outcome.regions,
                outcome.makespan_m,
            )
        )
        if self.state != "exploring":
            return []
        if outcome.complete and outcome.unassigned > 0 and outcome.unattached > 0:
            # Regions are left, and some robot could not be placed on the graph (its
            # pose or the map around it is stale, or was lost): that is no proof that
            # nothing is reachable. Plan again rather than end the exploration.
            log.warning(
                "plan %d: %d regions unreachable and %d robot(s) off the graph; will retry",
                outcome.plan_id,
                outcome.unassigned,
                outcome.unattached,
            )
            self._retry(f"retry: robots off the graph in plan {outcome.plan_id}")
            return []
        if outcome.complete:
            self._event("complete")
            self.reason = (
                "no reachable frontier left"
                if outcome.unassigned == 0
                else f"no reachable frontier left ({outcome.unassigned} unreachable regions)"
            )
            log.info("exploration complete at t=%.1f: %s", now, self.reason)
            return [self.status_message(now)]
        out: list[Out] = []
        goal_mode = self.settings.centralized
        greedy = outcome.greedy and not goal_mode
        for robot, part in zip(self._in_flight_robots, outcome.parts, strict=True):
            view = self.views[robot]
            if not view.alive:
                continue  # lost while the plan ran; a replan without it is pending
            view.route_xy = part.route_viewpoints_xy
            if not goal_mode and self.settings.keep_assignments and self._keeps(view, part):
                self.kept += 1
                continue
            self.subtask_id += 1
            self._assign(view, part, goal_mode)
            msg = Subtask(
                robot=robot,
                subtask_id=self.subtask_id,
                plan_id=outcome.plan_id,
                t=now,
                # A goal's ROI is only its target region (for pictures and the record).
                roi=MaskPayload.from_mask(part.first_region if goal_mode else part.roi),
                guide_path=path_to_wire(part.guide_path_xy),
                expected_workload_m=part.cost_m,
                regions=min(part.regions, 1) if goal_mode else part.regions,
                travel_per_area_m_per_m2=outcome.travel_per_area_m_per_m2,
                mode="goal" if goal_mode else "region",
                assignment_id=view.assignment_id,
                greedy=greedy,
            )
            view.subtask = msg
            view.roi = None if goal_mode else part.roi
            view.first_region = None if goal_mode or part.regions == 0 else part.first_region
            view.sent_t = now
            view.abnormal_reported = False
            view.finish_reported = False
            if part.regions == 0:
                view.idle_trigger_t = now  # its idle reports wait idle_replan_s from here
            out.append((Keys.subtask(robot), msg))
        log.info(
            "plan %d: %d regions, makespan %.1f m, %.0f ms (%s)",
            outcome.plan_id,
            outcome.regions,
            outcome.makespan_m,
            outcome.compute_s * 1000,
            "; ".join(self._in_flight_reasons),
        )
        return out

    def _assign(self, view: RobotView, part: RobotPart, goal_mode: bool) -> None:
        """The assignment ``part`` belongs to: the robot's current one continued (its
        abnormal-progress excess carried on), or a new one (goals have none: -1)."""
        if not goal_mode and self._continues(view, part):
            self.continued += 1
            report = view.progress
            if view.abnormal_reported or not self.settings.progress_over_assignment:
                view.carried_excess_m = 0.0  # the plan that it caused is the new judgment
            elif report is not None and _working_on(report, view.subtask):
                view.carried_excess_m += _excess(report)
            return
        view.carried_excess_m = 0.0
        view.assignment_id = -1
        if not goal_mode and part.regions > 0:
            self.assignment_seq += 1
            view.assignment_id = self.assignment_seq

    @staticmethod
    def _keeps(view: RobotView, part: RobotPart) -> bool:
        """Whether the robot should keep its current subtask rather than get ``part``: it is
        still working on it (its latest report is on it, guiding or exploring) and most of
        the new first region (half its cells) lies in its current ROI. Re-issuing the same
        work would restart its guide path and reset its progress to the new plan's."""
        current = view.subtask
        if current is None or current.regions == 0 or view.roi is None or part.regions == 0:
            return False
        return _working_on(view.progress, current) and mostly_within(part.first_region, view.roi)

    @staticmethod
    def _continues(view: RobotView, part: RobotPart) -> bool:
        """Whether ``part`` continues the robot's assignment: the robot holds a region
        subtask and at least half the cells of the new first region lie in the current
        first region as it was planned (a region shrinks as it is seen, and a partition of
        a grown map may split it, so the match is by overlap, not equality)."""
        current = view.subtask
        if current is None or current.regions == 0 or view.first_region is None:
            return False
        return part.regions > 0 and mostly_within(part.first_region, view.first_region)

    def on_plan_failed(self, plan_id: int, error: str, now: float) -> None:
        if plan_id != self.plan_id:
            return  # an older plan: a newer one has been asked for since
        self.in_flight = None
        log.error("plan %d failed: %s; will retry", plan_id, error)
        self._retry(f"retry after failed plan {plan_id}")

    def _retry(self, reason: str) -> None:
        """Ask for another plan (trigger kind 'retry')."""
        self.pending.append(reason)
        self.trigger_counts["retry"] += 1

    # -- periodic output ------------------------------------------------------------------
    @property
    def _quiet(self) -> bool:
        """No plan asked for or running: rgx's own triggers may fire."""
        return (
            not self.settings.centralized
            and self.state == "exploring"
            and not self.pending
            and self.in_flight is None
        )

    def next_deadline(self) -> float | None:
        """When :meth:`tick` may next have work (see :class:`rgx.node.serving.NodeCore`):
        the status, the merged map once it changed, a subtask's resend, rgx's periodic
        replan; at once when the stale trigger has a new map to judge."""
        s = self.settings
        times = [self._next_status_t]
        if self.merged is not None and self._map_dirty:
            times.append(self._next_map_t)
        times += [view.sent_t + s.subtask_resend_s for view in self._unacknowledged()]
        if self._quiet and s.periodic_replan_s is not None:
            times.append(self.last_plan_t + s.periodic_replan_s)
        stale_open = s.replan_work_share is not None and self.merged is not None
        judged = self._stale_checked == (self._merges, self._planned_known_m2)
        if self._quiet and stale_open and not judged:
            return -math.inf
        return min(times) - EARLY_S

    def tick(self, now: float) -> list[Out]:
        out: list[Out] = self._resend(now)
        period, share = self.settings.periodic_replan_s, self.settings.replan_work_share
        # rgx's own triggers, while no plan is asked for or running:
        quiet = self._quiet
        if quiet and period is not None and now - self.last_plan_t >= period:
            self._trigger(now, f"no plan for {period:g} s", "periodic")
        elif quiet and share is not None and self.merged is not None:
            self._stale_checked = (self._merges, self._planned_known_m2)
            done = self.merged.known_area_m2() - self._planned_known_m2
            if done >= share * self._planned_work_m2:
                self._trigger(now, f"{done:.0f} m2 known since the last plan", "stale")
        if self.merged is not None and self._map_dirty and now >= self._next_map_t:
            self._map_dirty = False
            self._next_map_t = now + 1.0 / self.settings.map_publish_hz
            self._map_seq += 1
            grid_msg = MapUpdate(
                source=GLOBAL,
                seq=self._map_seq,
                t=now,
                grid=GridPayload.wrap(self.merged),  # the wire sends its changed tiles
            )
            out.append((Keys.MAPS_GLOBAL, grid_msg))
        if now >= self._next_status_t:
            self._next_status_t = now + 1.0 / self.settings.status_hz
            out.append(self.status_message(now))
        return out

    def _unacknowledged(self) -> list[RobotView]:
        """The views of robots up whose current subtask no report has acknowledged yet."""
        if self.state != "exploring":
            return []
        return [
            view
            for view in self.views.values()
            if view.subtask is not None
            and view.alive
            and (view.progress is None or view.progress.subtask_id < view.subtask.subtask_id)
        ]

    def _resend(self, now: float) -> list[Out]:
        """Subtasks the robots have not acknowledged in time, sent again (same id)."""
        out: list[Out] = []
        for view in self._unacknowledged():
            sub = view.subtask
            if sub is None or now - view.sent_t < self.settings.subtask_resend_s:
                continue
            view.sent_t = now
            log.info("subtask %d to %s not acknowledged; sent again", sub.subtask_id, sub.robot)
            out.append((Keys.subtask(sub.robot), sub))
        return out

    def status_message(self, now: float) -> Out:
        self._status_seq += 1
        last = self.history[-1] if self.history else None
        msg = CenterStatus(
            seq=self._status_seq,
            t=now,
            state=self.state,
            plans=len(self.history),
            explored_area_m2=self.merged.known_area_m2() if self.merged is not None else 0.0,
            regions=last.regions if last else 0,
            last_plan_ms=last.compute_s * 1000 if last else 0.0,
            reason=self.reason,
            robots=self.active,
        )
        return (Keys.STATUS, msg)


# -- runner -------------------------------------------------------------------------------


def on_map(grid: OccupancyGrid, x: float, y: float) -> bool:
    """Whether the point (world metres) lies on ``grid``."""
    ((row, col),) = grid.world_to_continuous([[x, y]])  # floats: no overflow for 1e300
    rows, cols = grid.shape
    return bool(0.0 <= row < rows and 0.0 <= col < cols)


async def run_center(
    bus: Bus,
    core: CenterCore,
    *,
    stop: asyncio.Event,
    executor: Executor | None = None,
    plan_fn: PlanFn = run_plan,
) -> None:
    """Serve the center until ``stop`` is set (or a stop command arrives).

    Plans run through ``executor`` (a worker process in production; None runs them in a
    thread, for tests with a fake planner).
    """
    bus.declare_liveliness(Keys.alive("center"))
    inputs = (
        # Maps come as tiles: every message counts (a lost one costs a snapshot query).
        Input(Keys.MAPS_ALL, "fifo", 512, skip=(Keys.MAPS_GLOBAL,)),
        Input(Keys.POSE_ALL, "latest", 64),
        Input(Keys.PROGRESS_ALL, "fifo", 256),
        Input(Keys.CMD, "fifo", 64),
        Input(Keys.alive("client", "*"), liveliness=True),
    )
    core.track_liveliness()
    # The center's decisions (plans, triggers, failures) go on log/center for recordings.
    clock = SimClock()
    with logs_on_bus(bus, "center", lambda: clock.t, ("rgx.center", "rgx.node")):
        await serve_core(
            core, bus, inputs=inputs, stop=stop, executor=executor, plan_fn=plan_fn, clock=clock
        )


def _excess(report: Progress) -> float:
    """How far a report's subtask runs over the center's estimate, metres: what the robot
    drove on it plus what is left minus what the plan expected (signed)."""
    return report.explored_workload_m + report.remaining_workload_m - report.expected_workload_m


def _working_on(report: Progress | None, subtask: Subtask | None) -> bool:
    """Whether the robot's latest report is on ``subtask`` and it is still at it."""
    return (
        report is not None
        and subtask is not None
        and report.subtask_id == subtask.subtask_id
        and report.state in ("guiding", "exploring")
    )
