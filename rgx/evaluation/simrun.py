"""The fast, deterministic benchmark mode: a whole team in one process on a simulated clock.

The same :class:`~rgx.center.CenterCore`, :class:`~rgx.client.ClientCore`, planner
(:func:`rgx.node.planjob.run_plan`) and :class:`~rgx.sim_world.WorldSim` as the live team,
driven the same way: every message goes in through a core's ``handle`` (which makes the
same checks as live) after the key check a live sample gets, cores are ticked by their
``next_deadline`` (:func:`rgx.node.serving.tick_if_due`), and the world publishes by its
own :class:`~rgx.sim_world.Schedule`. Only the transport and the clock differ: messages go
from core to core directly and at once, and simulated time advances in steps of
``step_s``, or to the moment a plan's result is due, whichever comes first.

A plan is computed when a core asks for it, on the inputs of that moment. Its result is
handed back ``compute_s * compute_scale`` simulated seconds later (``compute_time
"measured"``: the robots keep moving meanwhile, as they do while a real computer thinks),
or at once (``"ignored"``). Every robot and the center count as computers of their own:
the center's plan and a client's plan may be in flight together.

Reproducibility: the world, the cores and the planner take every random number from the
spec's seed; the routing search stops after a number of solutions rather than a time
(``solver_solutions``) and, with ``"ignored"``, has no wall-clock limit at all, so its
answer does not depend on the machine or its load. With ``"ignored"`` a run is a pure
function of its spec. With ``"measured"`` the decisions are
the same given the same timing, but timing varies between runs by the machine's noise.
"""

from __future__ import annotations

import heapq
import itertools
import logging
import math
import time
import traceback
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from rgx.algo.bounds import LowerBound, exploration_lower_bound, observable_mask
from rgx.algo.grid import BoolArray, OccupancyGrid
from rgx.center import CenterCore, CenterSettings
from rgx.client import ClientCore, ClientSettings
from rgx.evaluation.records import (
    ACTIVITIES,
    ComputeTime,
    Latency,
    Method,
    Outcome,
    RunRecord,
)
from rgx.evaluation.reference import reference_time_s
from rgx.maps import StartPoseError, resolve_map, team_start_poses
from rgx.node.planjob import PlanOutcome, PlanRequest, run_plan
from rgx.node.serving import NodeCore, deliver_plan, tick_if_due
from rgx.protocol import (
    GLOBAL,
    CenterStatus,
    Command,
    DropCounter,
    Keys,
    MapUpdate,
    Message,
    NavGoal,
    NavResult,
    Progress,
    Subtask,
)
from rgx.sim_world import Schedule, SimSettings, WorldSim

log = logging.getLogger("rgx.bench")

Out = tuple[str, Message]


@dataclass(frozen=True)
class RunSpec:
    """One benchmark run. Times in simulated seconds, distances in metres."""

    method: Method = "rgx"
    map_name: str = "campus"
    """A built-in map name or a map_server YAML path."""
    robots: int = 4
    seed: int = 0
    starts: tuple[tuple[float, float, float], ...] = ()
    """Given start poses of r1, r2, ... (``--start``); empty: the map's start area. Robots
    beyond them start near the first (:func:`rgx.maps.team_start_poses`)."""
    compute_time: ComputeTime = "measured"
    compute_scale: float = 1.0
    """Simulated seconds charged per second of measured compute (1: real time)."""
    time_cap_s: float = 3600.0
    coverage_goal: float = 0.99
    """Share of the observable area that counts as explored."""
    sensor_range_m: float = 6.0
    robot_radius_m: float = 0.3
    speed_mps: float = 1.0
    step_s: float = 0.25
    pose_hz: float = 10.0
    map_hz: float = 2.0
    """Rate of each robot's local map, per simulated second (the live simulator's rates
    are per real second: at --speed 10 its maps come 10 times less often per simulated
    second)."""
    solver_solutions: int | None = 50
    """Routing search budget in solutions (None: the live team's time limits)."""
    solver_stall_solutions: int | None = 20
    """rgx's center: its routing search ends once this many solutions in a row found no
    better one, with no solution budget (``CenterSettings.solver_stall_solutions``); the
    clients and the baselines keep ``solver_solutions``. None: rgx's center stops at
    ``solver_solutions`` too."""
    center_solver_ms: float = 50.0
    client_solver_ms: float = 20.0
    reference: bool = False
    """Build the full-knowledge reference with the arena (:mod:`rgx.evaluation.reference`:
    seconds to a minute per map and team size; ``rgx bench`` does by default); False
    leaves ``reference_s`` None."""
    """Time limits: the budget when ``solver_solutions`` is None; with a solution budget,
    20 times these as a guard in ``"measured"`` mode and no wall-clock limit at all in
    ``"ignored"`` mode (see :func:`solver_time_limits_ms`)."""

    def __post_init__(self) -> None:
        if self.robots < 1:
            raise ValueError("a team needs at least one robot")
        for name in ("compute_scale", "time_cap_s", "step_s", "pose_hz", "map_hz"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive")
        if not 0.0 < self.coverage_goal <= 1.0:
            raise ValueError("coverage_goal must be in (0, 1]")
        if self.solver_stall_solutions is not None and self.solver_stall_solutions < 1:
            raise ValueError("solver_stall_solutions must be >= 1 or None")

    @property
    def label(self) -> str:
        return f"{self.method} {self.map_name} {self.robots}r seed {self.seed} {self.compute_time}"


def solver_time_limits_ms(spec: RunSpec) -> tuple[float, float]:
    """The routing solver's wall-clock limits (center, client) for ``spec``, in ms.

    With a solution budget and compute time ignored there is none (``inf``): nothing
    that depends on the machine's speed or load may decide a run that is meant to be a
    pure function of its seed. (A guard of 20 times the live limits used to stay; on a
    slow or loaded machine it bound, and the same run gave other results.) With compute
    time measured the guard stays: the run depends on timing anyway, and the guard keeps
    a starved machine from charging the clock for an endless search.
    """
    if spec.solver_solutions is None:
        # The live team's limits (rgx's search may also end at its stall count).
        return spec.center_solver_ms, spec.client_solver_ms
    if spec.compute_time == "ignored":
        return math.inf, math.inf
    return 20.0 * spec.center_solver_ms, 20.0 * spec.client_solver_ms


@dataclass(frozen=True)
class Arena:
    """What a map and a team size fix for every run on them (computed once, shared)."""

    truth: OccupancyGrid
    starts: dict[str, tuple[float, float, float]]
    observable: BoolArray
    bound: LowerBound
    reference_s: float | None = None
    """The full-knowledge team's exploration time (None: not built, or it failed)."""


def make_arena(spec: RunSpec) -> Arena:
    truth, poses = resolve_map(spec.map_name, seed=spec.seed)
    try:
        team = team_start_poses(
            truth, poses, spec.robots, given=spec.starts, robot_radius_m=spec.robot_radius_m
        )
    except StartPoseError as exc:
        raise StartPoseError(f"{spec.map_name}: {exc}") from None
    starts = {f"r{i + 1}": p for i, p in enumerate(team)}
    xy = np.array([s[:2] for s in starts.values()])
    obs = observable_mask(truth, xy, spec.sensor_range_m, spec.robot_radius_m)
    bound = exploration_lower_bound(
        truth, xy, obs, sensor_range_m=spec.sensor_range_m, speed_mps=spec.speed_mps
    )
    reference = None
    if spec.reference:
        reference = reference_time_s(
            truth,
            starts,
            obs,
            sensor_range_m=spec.sensor_range_m,
            robot_radius_m=spec.robot_radius_m,
            speed_mps=spec.speed_mps,
            coverage_goal=spec.coverage_goal,
            step_s=spec.step_s,
            time_cap_s=spec.time_cap_s,
        )
    return Arena(truth, starts, obs, bound, reference)


@dataclass
class RunResult:
    """A run's record, and what the pictures need."""

    record: RunRecord
    known_by_robot: list[BoolArray]
    trajectories: dict[str, list[tuple[float, float, float]]]
    final_map: OccupancyGrid


@dataclass(order=True)
class _Due:
    t: float
    order: int
    deliver: Callable[[], list[Out]] = field(compare=False)


def _cores(spec: RunSpec, arena: Arena) -> tuple[WorldSim, CenterCore, dict[str, ClientCore]]:
    """The world, the center and the clients of a run, set up as the live team's are."""
    robots = list(arena.starts)
    sim = WorldSim(
        arena.truth,
        arena.starts,
        SimSettings(
            speed_mps=spec.speed_mps,
            sensor_range_m=spec.sensor_range_m,
            robot_radius_m=spec.robot_radius_m,
        ),
        # Rates per simulated second, on the exact clock. No byte leaves this process:
        # every reader takes the grid a map's payload holds (nothing is compressed).
        schedule=Schedule(spec.pose_hz, spec.map_hz),
        journal=True,  # the coverage samples count the cells each robot saw first
    )
    common = {
        "sensor_range_m": spec.sensor_range_m,
        "robot_radius_m": spec.robot_radius_m,
        "solver_solution_limit": spec.solver_solutions,
        "seed": spec.seed,
    }
    center_ms, client_ms = solver_time_limits_ms(spec)
    stall = spec.solver_stall_solutions if spec.method == "rgx" else None
    center = CenterCore(
        CenterSettings(
            method=spec.method,
            solver_time_limit_ms=center_ms,
            **common
            | {
                "solver_solution_limit": spec.solver_solutions if stall is None else None,
                "solver_stall_solutions": stall,
            },
        ),
        robots,
    )
    clients = {
        r: ClientCore(ClientSettings(robot=r, solver_time_limit_ms=client_ms, **common))
        for r in robots
    }
    return sim, center, clients


class TeamRun:
    """A team run on a simulated clock (see the module docstring)."""

    def __init__(
        self,
        spec: RunSpec,
        arena: Arena,
        *,
        plan_fn: Callable[[PlanRequest], PlanOutcome] = run_plan,
        observer: Callable[[str, Message], None] | None = None,
    ) -> None:
        """``observer`` sees every message with its key, as a bus listener would (for
        recordings); it must not change them."""
        self.spec = spec
        self.observer = observer
        self.arena = arena
        self.plan_fn = plan_fn
        robots = list(arena.starts)
        self.robots = robots
        self.sim, self.center, self.clients = _cores(spec, arena)
        self.t = 0.0
        self._queue: list[_Due] = []
        self._order = itertools.count()
        self.status: CenterStatus | None = None
        self.center_ms: list[float] = []
        self.client_ms: list[float] = []
        self.curve: list[tuple[float, float]] = []
        self._observable_cells = max(1, int(arena.observable.sum()))
        # Diagnostics (see RunRecord): robot time by activity, pre-empted goals and the
        # distance driven on them, frontiers the center's plans dropped.
        self.robot_s: dict[str, float] = dict.fromkeys(ACTIVITIES, 0.0)
        self.reroutes = 0
        self.abandoned_m = 0.0
        self.dropped: Counter[str] = Counter()
        self._goal_start_m: dict[tuple[str, int], float] = {}
        # rgx's region subtasks in progress: robot -> (subtask id, odometry at arrival,
        # predicted cost); each ends done (its cost ratio kept) or cut by a newer one.
        self._open_subtask: dict[str, tuple[int, float, float]] = {}
        self.subtasks_sent = 0
        self._assignments: set[tuple[str, int]] = set()
        self.subtasks_cut = 0
        self.subtask_cost_ratios: list[float] = []
        # rgx's assignments in progress: robot -> (assignment id, its latest subtask's id,
        # odometry at its first subtask's arrival, the cost predicted then); each ends done
        # or cut by a subtask of another assignment, and re-issues carry it on.
        self._open_assignment: dict[str, tuple[int, int, float, float]] = {}
        self.assignments_cut = 0
        self.assignment_cost_ratios: list[float] = []
        # Driving that showed the team nothing (see RunRecord.dry_s), judged at each
        # coverage sample against the team's map at the previous one.
        self.dry_s = 0.0
        self._last_sample: tuple[float, dict[str, float]] | None = None
        # The team's map at the last sample (flat: known to some robot) and its known
        # observable cells, carried along by the cells each robot saw first since.
        self._union = np.zeros(0, dtype=bool)
        self._union_observable = 0
        self._footprint_m2 = math.pi * spec.robot_radius_m**2
        self.drops = DropCounter(log)
        """Messages a core sent on a key that may not carry them (a bug; none expected)."""

    # -- message routing ------------------------------------------------------------------
    def _route(self, out: Iterable[Out]) -> None:
        """Deliver each message, held to its key as a live receiver holds a sample (see
        :meth:`DropCounter.sample`): the cores never go through bytes here."""
        todo = list(out)
        while todo:
            key, msg = todo.pop(0)
            if not self.drops.on_its_key(key, msg):
                continue
            if self.observer is not None:
                self.observer(key, msg)
            todo.extend(self._deliver(key, msg))

    def _deliver(self, key: str, msg: Message) -> list[Out]:
        """Hand ``msg`` to the cores that subscribe to ``key`` live, through their
        :meth:`~rgx.node.serving.NodeCore.handle` (a robot's map and pose: see
        :meth:`_publish_world`; the others' maps and goals, which a client reads only for
        exploring without a center, are not routed: the center never goes here)."""
        t = self.t
        if isinstance(msg, Subtask):
            client = self.clients[msg.robot]
            before = client.subtask
            out = client.handle(key, msg, t)
            if client.subtask is not before:  # taken up (not late or repeated)
                self._track_subtask(msg)
            return out
        if isinstance(msg, NavGoal):
            outcome = self.sim.handle_goal(msg, t)
            if outcome.decision == "accepted":
                odometry = self.sim.odometry(msg.robot)
                self._goal_start_m.setdefault((msg.robot, msg.goal_id), odometry)
            for res in outcome.results:
                if res.status == "cancelled":
                    start = self._goal_start_m.pop((res.robot, res.goal_id), None)
                    self.reroutes += 1
                    if start is not None:
                        self.abandoned_m += self.sim.odometry(res.robot) - start
            return [o for res in outcome.results for o in self._nav_result(res)]
        if isinstance(msg, Progress):
            if msg.state == "done":
                self._subtask_done(msg)
            self.center.handle(key, msg, t)
        elif isinstance(msg, MapUpdate) and msg.source == GLOBAL:
            for c in self.clients.values():
                c.handle(key, msg, t)
            self.sim.share_map(msg.grid.to_grid())
        elif isinstance(msg, CenterStatus):
            self.status = msg
        elif isinstance(msg, Command):
            out = self.center.handle(key, msg, t)
            for c in self.clients.values():
                out += c.handle(key, msg, t)
            return out
        return []

    def _track_subtask(self, msg: Subtask) -> None:
        """A subtask the client took up starts (the one it replaces, if still open, was
        cut); only a region subtask with work is followed."""
        if self._open_subtask.pop(msg.robot, None) is not None:
            self.subtasks_cut += 1
        if msg.mode == "region" and msg.regions > 0:
            self.subtasks_sent += 1
            if msg.assignment_id >= 0:
                self._assignments.add((msg.robot, msg.assignment_id))
        if msg.mode == "region" and msg.regions > 0 and msg.expected_workload_m > 0:
            start = self.sim.odometry(msg.robot)
            self._open_subtask[msg.robot] = (msg.subtask_id, start, msg.expected_workload_m)
        self._track_assignment(msg)

    def _track_assignment(self, msg: Subtask) -> None:
        open_ = self._open_assignment.get(msg.robot)
        work = msg.mode == "region" and msg.regions > 0 and msg.assignment_id >= 0
        if open_ is not None and work and msg.assignment_id == open_[0]:
            self._open_assignment[msg.robot] = (open_[0], msg.subtask_id, open_[2], open_[3])
            return  # the same work handed out again
        if self._open_assignment.pop(msg.robot, None) is not None:
            self.assignments_cut += 1
        if work and msg.expected_workload_m > 0:
            start = self.sim.odometry(msg.robot)
            self._open_assignment[msg.robot] = (
                msg.assignment_id,
                msg.subtask_id,
                start,
                msg.expected_workload_m,
            )

    def _subtask_done(self, msg: Progress) -> None:
        assignment = self._open_assignment.get(msg.robot)
        if assignment is not None and assignment[1] == msg.subtask_id:
            del self._open_assignment[msg.robot]
            driven = self.sim.odometry(msg.robot) - assignment[2]
            self.assignment_cost_ratios.append(driven / assignment[3])
        open_ = self._open_subtask.get(msg.robot)
        if open_ is None or open_[0] != msg.subtask_id:
            return
        del self._open_subtask[msg.robot]
        driven = self.sim.odometry(msg.robot) - open_[1]
        self.subtask_cost_ratios.append(driven / open_[2])

    def _nav_result(self, res: NavResult) -> list[Out]:
        return self.clients[res.robot].handle(Keys.nav_result(res.robot), res, self.t)

    # -- planning -------------------------------------------------------------------------
    def _plans(self) -> None:
        """Start every plan the cores ask for; hand back those due by now.

        A core starts at most one plan per simulated instant: with compute time ignored, a
        plan whose goals fail at once (unreachable) would otherwise be followed by another
        at the same instant, for ever, and the clock would never move.
        """
        planned: set[int] = set()
        cores: list[tuple[NodeCore, list[float]]] = [(self.center, self.center_ms)]
        cores += [(c, self.client_ms) for c in self.clients.values()]
        while True:
            started = False
            for core, latencies in cores:
                if id(core) in planned:
                    continue
                request = core.plan_request(self.t)
                if request is not None:
                    self._start(request, core, latencies)
                    planned.add(id(core))
                    started = True
            delivered = False
            while self._queue and self._queue[0].t <= self.t + 1e-9:
                due = heapq.heappop(self._queue)
                self._route(due.deliver())
                delivered = True
            if not started and not delivered:
                return

    def _start(self, request: PlanRequest, core: NodeCore, latencies: list[float]) -> None:
        outcome = self.plan_fn(request)
        if core is self.center:
            self.dropped.update(outcome.dropped)
        latencies.append(outcome.compute_s * 1000.0)
        delay = 0.0
        if self.spec.compute_time == "measured":
            delay = outcome.compute_s * self.spec.compute_scale
        item = _Due(self.t + delay, next(self._order), lambda: deliver_plan(core, outcome, self.t))
        heapq.heappush(self._queue, item)

    # -- the world ------------------------------------------------------------------------
    def _publish_world(self) -> None:
        """The poses and maps the world's schedule has due, each to the center and to its
        own robot's client (as the live cores subscribe)."""
        t = self.t
        for key, msg in self.sim.due(t, t):
            if self.observer is not None:
                self.observer(key, msg)
            self.center.handle(key, msg, t)
            self.clients[key.rsplit("/", 1)[-1]].handle(key, msg, t)

    def _ticks(self) -> None:
        self._route(tick_if_due(self.center, self.t))
        for c in self.clients.values():
            self._route(tick_if_due(c, self.t))

    def _account(self, dt: float) -> None:
        """Add ``dt`` of each robot's time to what it is doing over that step."""
        for r in self.robots:
            client = self.clients[r]
            if self.sim.current_goal(r) < 0:
                activity = "standing"
            elif client.state == "guiding" and not client.goal_mode:
                activity = "guiding"
            else:
                activity = "exploring"
            self.robot_s[activity] += dt

    def _known(self) -> list[BoolArray]:
        return [np.asarray(~self.sim.known(r).unknown, dtype=bool) for r in self.robots]

    def coverage(self) -> float:
        return self._share(np.logical_or.reduce(self._known()))

    def _share(self, union: BoolArray) -> float:
        """The known share of the observable area, for the team's union of maps."""
        return int(np.count_nonzero(union & self.arena.observable)) / self._observable_cells

    def _sample(self) -> float:
        """The coverage now, with the dry driving since the last sample accounted: a robot
        that drove, and whose map holds less new observable area (not in the team's map
        at the last sample) than its own footprint per second, drove dry.

        The team's map is carried from sample to sample by the cells each robot saw first
        (:meth:`WorldSim.take_sensed`): the same counts as the union of every robot's
        map, at the cost of what changed, not of 16 maps of 4M cells each second."""
        observable = self.arena.observable.ravel()
        sensed = {r: self.sim.take_sensed(r) for r in self.robots}
        odometry = {r: self.sim.odometry(r) for r in self.robots}
        last = self._last_sample
        if last is None:
            self._union = np.logical_or.reduce(self._known()).ravel()
            self._union_observable = int(np.count_nonzero(self._union & observable))
        else:
            union = self._union
            if self.t > last[0]:
                dt = self.t - last[0]
                for r in self.robots:
                    if odometry[r] <= last[1][r]:
                        continue  # standing: counted as such
                    cells = sensed[r]
                    fresh = int(np.count_nonzero(observable[cells] & ~union[cells]))
                    if fresh * self.arena.truth.cell_area_m2 < self._footprint_m2 * dt:
                        self.dry_s += dt
            for cells in sensed.values():
                gained = cells[~union[cells]]
                union[gained] = True
                self._union_observable += int(np.count_nonzero(observable[gained]))
        self._last_sample = (self.t, odometry)
        return self._union_observable / self._observable_cells

    # -- the run --------------------------------------------------------------------------
    def run(self) -> RunResult:
        wall0 = time.perf_counter()
        spec = self.spec
        outcome: Outcome = "time cap"
        reason = f"time cap of {spec.time_cap_s:g} s reached"
        aet: float | None = None
        try:
            self._publish_world()
            self._route([(Keys.CMD, Command(kind="start", issued_by="bench"))])
            next_sample = 0.0
            while True:
                self._ticks()
                self._plans()
                if self.t + 1e-9 >= next_sample:
                    share = self._sample()
                    self.curve.append((round(self.t, 3), share))
                    next_sample += 1.0
                    if share >= spec.coverage_goal:
                        outcome, aet, reason = "complete", self.t, ""
                        break
                if self.center.state == "complete":
                    share = self.coverage()
                    if share >= spec.coverage_goal:
                        outcome, aet, reason = "complete", self.t, ""
                    else:
                        outcome = "stopped early"
                        reason = (
                            f"{self.center.reason} at {100 * share:.1f}% of the observable area"
                        )
                    self.curve.append((round(self.t, 3), share))
                    break
                if self.t >= spec.time_cap_s:
                    break
                target = self.t + spec.step_s
                if self._queue:
                    target = min(target, self._queue[0].t)
                dt = max(0.0, target - self.t)
                self.t = target
                self._account(dt)
                for res in self.sim.step(self.t, dt):
                    self._route(self._nav_result(res))
                self._publish_world()
        except Exception as exc:  # a broken run is a result, not a crashed benchmark
            outcome = "error"
            reason = f"{type(exc).__name__}: {exc}"
            log.error("%s failed at t=%.1f s:\n%s", spec.label, self.t, traceback.format_exc())
        return self._result(outcome, aet, reason, time.perf_counter() - wall0)

    def _result(self, outcome: Outcome, aet: float | None, reason: str, wall_s: float) -> RunResult:
        known = self._known()
        union = np.logical_or.reduce(known)
        total = sum(int(k.sum()) for k in known)
        aor = total / int(union.sum()) if union.any() else None
        res = self.arena.truth.cell_area_m2
        record = RunRecord(
            method=self.spec.method,
            map=self.spec.map_name,
            robots=self.spec.robots,
            seed=self.spec.seed,
            compute_time=self.spec.compute_time,
            outcome=outcome,
            aet_s=aet,
            adt_m=float(np.mean([self.sim.odometry(r) for r in self.robots])),
            aor=aor,
            coverage=self.coverage(),
            coverage_goal=self.spec.coverage_goal,
            observable_m2=self._observable_cells * res,
            lower_bound_s=self.arena.bound.time_s,
            reference_s=self.arena.reference_s,
            time_cap_s=self.spec.time_cap_s,
            sim_time_s=self.t,
            wall_time_s=wall_s,
            center_plans=len(self.center_ms),
            client_plans=len(self.client_ms),
            center_latency=latency(self.center_ms),
            client_latency=latency(self.client_ms),
            reason=reason,
            curve=self.curve,
            robot_s=dict(self.robot_s),
            plans_by_trigger=dict(sorted(self.center.trigger_counts.items())),
            reroutes=self.reroutes,
            abandoned_m=self.abandoned_m,
            frontiers_dropped=dict(sorted(self.dropped.items())),
            barren_goals=sum(c.barren for c in self.clients.values()),
            subtasks_cut=self.subtasks_cut,
            subtask_cost_ratios=list(self.subtask_cost_ratios),
            subtasks_sent=self.subtasks_sent,
            assignments=len(self._assignments),
            assignments_cut=self.assignments_cut,
            assignment_cost_ratios=list(self.assignment_cost_ratios),
            dry_s=self.dry_s,
        )
        merged = self.center.merged or OccupancyGrid.unknown_like(self.arena.truth)
        return RunResult(
            record,
            known,
            {r: self.sim.trajectory(r) for r in self.robots},
            merged,
        )


def live_like(spec: RunSpec, time_scale: float, sim: SimSettings | None = None) -> RunSpec:
    """``spec`` with the conditions of a live team at ``rgx team --speed time_scale``: plan
    time charged at the effective speed, the live simulator's map and pose rates (per real
    second there), and the live solver time limits. Its runs are what the live team should
    reproduce (see bench/agreement.py)."""
    s = sim or SimSettings()
    speed = min(time_scale, s.max_step_s * s.tick_hz)  # the live sim's steps are capped
    return replace(
        spec,
        compute_time="measured",
        compute_scale=speed,
        map_hz=s.map_hz / speed,
        pose_hz=s.pose_hz / speed,
        step_s=min(s.max_step_s, speed / s.tick_hz),
        solver_solutions=None,
    )


def latency(values_ms: list[float]) -> Latency | None:
    if not values_ms:
        return None
    v = np.asarray(values_ms)
    return Latency(
        count=len(values_ms),
        median_ms=float(np.median(v)),
        p95_ms=float(np.percentile(v, 95)),
        max_ms=float(v.max()),
    )


def run_once(spec: RunSpec, arena: Arena | None = None, record: Path | None = None) -> RunResult:
    """Run ``spec`` (building its arena unless given); ``record``: write the run as an MCAP
    file there (see :mod:`rgx.recording`), with the center's log."""
    arena = arena or make_arena(spec)
    if record is None:
        return TeamRun(spec, arena).run()
    import foxglove

    from rgx.node.serving import forward_logs
    from rgx.recording.channels import METADATA_NAME
    from rgx.recording.live import open_recording
    from rgx.recording.recorder import Recorder

    context = foxglove.Context()
    with open_recording(record, context, overwrite=True) as writer:
        robots = list(arena.starts)
        info = {
            "robots": ",".join(robots), "map": spec.map_name, "method": spec.method,
            "seed": str(spec.seed), "compute_time": spec.compute_time, "mode": "benchmark",
        }  # fmt: skip
        writer.write_metadata(METADATA_NAME, info)
        recorder = Recorder(context, robots=robots, observable=arena.observable)
        run = TeamRun(spec, arena, observer=recorder.feed)
        with forward_logs(
            lambda line: recorder.feed(Keys.log("center"), line),
            "center",
            lambda: run.t,
            ("rgx.center", "rgx.node"),
        ):
            result = run.run()
        recorder.finish()
    return result
