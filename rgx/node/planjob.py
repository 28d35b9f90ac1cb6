"""Planning off the event loop: a picklable job, its slim result, and the worker pool.

OR-Tools holds the GIL for most of a solve, so a plan in a thread would still stall the
node's event loop; plans run in a separate worker process (spawned, never forked: the
parent holds Zenoh threads). The RRG travels with each job and comes back grown, so the
worker keeps no state of its own.
"""

from __future__ import annotations

import logging
import math
import multiprocessing
import time
from collections import Counter
from collections.abc import Iterator
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np

from rgx.algo.baselines import Method, plan_method
from rgx.algo.grid import BoolArray, FloatArray, IntArray, OccupancyGrid
from rgx.algo.planner import label_masks
from rgx.algo.region_graph import ExplorationStats
from rgx.algo.rrg import RRG
from rgx.algo.settings import PlannerSettings

log = logging.getLogger("rgx.planjob")


@dataclass(frozen=True, eq=False)
class PlanRequest:
    """Everything a plan needs. ``robots_xy`` is (k, 2), world metres."""

    plan_id: int
    grid: OccupancyGrid
    robots_xy: FloatArray
    settings: PlannerSettings
    seed: int
    roi: BoolArray | None = None
    rrg: RRG | None = None
    stats: ExplorationStats | None = None
    method: Method = "rgx"
    """The planner behind the seam (:func:`rgx.algo.baselines.plan_method`)."""
    avoid_xy: FloatArray | None = None
    """(m, 2) viewpoints that showed nothing: no viewpoint is chosen near one."""
    owner: IntArray | None = None
    """Each cell's robot (row of ``robots_xy``) in the subtasks being worked on, -1 for
    nobody's (the switch cost of :func:`rgx.algo.planner.plan`)."""
    route_hint_xy: tuple[FloatArray, ...] | None = None
    """Per robot (row of ``robots_xy``), the viewpoints of its route's regions in the last
    plan: a warm start of the routing (:func:`rgx.algo.planner.match_route_hint`)."""


@dataclass(frozen=True, eq=False)
class RobotPart:
    """One robot's share of a plan."""

    regions: int
    roi: BoolArray
    guide_path_xy: FloatArray
    cost_m: float
    first_region: BoolArray
    """Cells of the first region in the sequence (empty mask when there is none)."""
    first_viewpoint_xy: FloatArray | None
    route_viewpoints_xy: FloatArray = field(default_factory=lambda: np.zeros((0, 2)))
    """(m, 2) the viewpoints of the route's regions, in order (the next plan's warm start)."""


@dataclass(frozen=True, eq=False)
class PlanOutcome:
    plan_id: int
    parts: tuple[RobotPart, ...]
    regions: int
    unassigned: int
    makespan_m: float
    travel_per_area_m_per_m2: float
    rrg: RRG
    compute_s: float
    """Wall time of plan() in the worker."""
    stages_ms: dict[str, float]
    dropped: dict[str, int] = field(default_factory=dict)
    """Frontiers left without a viewpoint, by reason (:class:`DropReason` names)."""
    unattached: int = 0
    """Robots the plan could not join to its graph (no free way out of where the map says
    they stand): every region is unreachable for them."""

    @property
    def complete(self) -> bool:
        """No region any robot can reach: nothing left to explore."""
        return all(p.regions == 0 for p in self.parts)


def run_plan(request: PlanRequest) -> PlanOutcome:
    """Run the request's planner and keep what a node needs (picklable)."""
    t0 = time.perf_counter()
    p = plan_method(
        request.method,
        request.grid,
        request.robots_xy,
        rng=np.random.default_rng(request.seed),
        settings=request.settings,
        roi=request.roi,
        rrg=request.rrg,
        stats=request.stats,
        avoid_xy=request.avoid_xy,
        owner=request.owner,
        route_hint_xy=request.route_hint_xy,
    )
    regions = p.graph.regions
    first_labels = [[regions[a.regions[0]].label] if a.regions else [] for a in p.assignments]
    firsts = label_masks(p.labels, first_labels)
    parts = []
    for a, first in zip(p.assignments, firsts, strict=True):
        vp: FloatArray | None = regions[a.regions[0]].viewpoint_xy if a.regions else None
        route = np.array([regions[j].viewpoint_xy for j in a.regions], dtype=np.float64)
        parts.append(
            RobotPart(
                len(a.regions), a.roi, a.guide_path_xy, a.cost_m, first, vp, route.reshape(-1, 2)
            )
        )
    return PlanOutcome(
        plan_id=request.plan_id,
        parts=tuple(parts),
        regions=p.graph.size,
        unassigned=len(p.routes.unassigned),
        makespan_m=p.routes.makespan_m,
        travel_per_area_m_per_m2=p.graph.travel_per_area_m_per_m2,
        rrg=p.rrg,
        compute_s=time.perf_counter() - t0,
        stages_ms={k: 1000 * v for k, v in p.timings_s.items()},
        dropped=dict(Counter(reason.name for reason in p.viewpoints.dropped.values())),
        unattached=int(np.count_nonzero(~p.robot_attached)),
    )


def _warm_up() -> None:
    """Import the planner's dependencies in the worker before the first real plan."""
    import ortools.constraint_solver.pywrapcp  # noqa: F401


def warm_up_request() -> PlanRequest:
    """A small plan that touches every stage of the planner: a 12 x 12 m map, unknown but
    for 6 x 4 m around its two robots, with a wall inside that."""
    data = np.full((120, 120), -1, dtype=np.int8)
    data[0, :] = data[-1, :] = data[:, 0] = data[:, -1] = 100
    data[40:80, 30:90] = 0
    data[60, 50:70] = 100
    grid = OccupancyGrid(data, 0.1)
    xy = np.array([[4.0, 5.0], [8.0, 5.0]])
    # The center's compiled routing descent too: its machine code is loaded (or, the first
    # time on a machine, compiled: seconds) here rather than in the first real plan.
    settings = PlannerSettings(
        solver_time_limit_s=math.inf, solver_solution_limit=5, route_search="compiled"
    )
    return PlanRequest(plan_id=-1, grid=grid, robots_xy=xy, settings=settings, seed=0)


def _warm_up_plan() -> float:
    """Run :func:`warm_up_request`'s plan (its compute time, seconds)."""
    return run_plan(warm_up_request()).compute_s


def _log_warm_up(done: Future[float]) -> None:
    error = done.exception()
    if error is not None:
        log.warning("plan worker: the warm-up plan failed: %s", error)
    else:
        log.debug("plan worker ready (warm-up plan %.0f ms)", 1000 * done.result())


def make_executor(*, warm: bool = False) -> Executor:
    """One spawned worker process for plans (kept alive between plans).

    A pool spawns its worker at the first job, and a fresh worker pays for its imports
    and the planner's first calls: 1.8 s for a 0.1 s plan on an idle machine, more while
    a team's processes start together. With ``warm`` the worker starts now and runs a
    small plan, which spends that while the node waits for its first work. The center
    warms its worker: its first plan is what every robot waits for. A client's first
    local plan comes after its first guide path; 16 clients warming at once load a
    2-core machine while every node starts, and in three live 16-robot runs their robots
    moved no sooner (21-66 s after launch, against 22-61 s without).
    """
    ctx = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(max_workers=1, mp_context=ctx, initializer=_warm_up)
    if warm:
        pool.submit(_warm_up_plan).add_done_callback(_log_warm_up)
    return pool


@contextmanager
def plan_worker(*, warm: bool = False) -> Iterator[Executor]:
    """A node's plan worker (:func:`make_executor`), shut down at the end of the block
    without waiting for a plan in progress."""
    executor = make_executor(warm=warm)
    try:
        yield executor
    finally:
        executor.shutdown(wait=False, cancel_futures=True)
