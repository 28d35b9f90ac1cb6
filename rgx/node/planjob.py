"""Planning off the event loop: a picklable job, its slim result, and the worker pool.

OR-Tools holds the GIL for most of a solve, so a plan in a thread would still stall the
node's event loop; plans run in a separate worker process (spawned, never forked: the
parent holds Zenoh threads). In a node's worker the RRG stays between plans and the node
holds a token for it (:class:`KeptGraph`); a worker that lost it grows a new one. What
does cross (the grid, the masks of the ROIs) travels packed to the box of its cells.
"""

from __future__ import annotations

import logging
import math
import multiprocessing
import random
import time
from collections import Counter
from collections.abc import Iterator
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field, replace

import numpy as np

from rgx.algo.baselines import Method, plan_method
from rgx.algo.grid import BoolArray, FloatArray, IntArray, OccupancyGrid
from rgx.algo.kernels import bounding_box
from rgx.algo.planner import label_masks
from rgx.algo.region_graph import ExplorationStats
from rgx.algo.rrg import RRG
from rgx.algo.settings import PlannerSettings

log = logging.getLogger("rgx.planjob")

PackedMask = tuple[tuple[int, int], tuple[int, int, int, int] | None, bytes]
PackedCells = tuple[
    tuple[int, int], tuple[int, int, int, int] | None, np.ndarray | tuple[np.ndarray, str]
]


def pack_mask(mask: BoolArray) -> PackedMask:
    """A mask as its shape, the bounding box of its cells and their bits there.

    Plans cross a process boundary twice. The masks of a large map's plan are mostly
    empty: a 16-robot center outcome on the half-explored 4M-cell warehouse held 32 of
    them, 128 MB pickled, where their boxes' bits took 1.7 MB."""
    box = bounding_box(mask)
    if box is None:
        return (mask.shape[0], mask.shape[1]), None, b""
    r0, r1, c0, c1 = box
    return (mask.shape[0], mask.shape[1]), box, np.packbits(mask[r0:r1, c0:c1]).tobytes()


def unpack_mask(packed: PackedMask) -> BoolArray:
    """The mask :func:`pack_mask` packed."""
    shape, box, bits = packed
    out = np.zeros(shape, dtype=bool)
    if box is not None:
        r0, r1, c0, c1 = box
        n = (r1 - r0) * (c1 - c0)
        cells = np.unpackbits(np.frombuffer(bits, dtype=np.uint8), count=n)
        out[r0:r1, c0:c1] = cells.reshape(r1 - r0, c1 - c0).astype(bool)
    return out


def pack_cells(values: np.ndarray, empty: int) -> PackedCells:
    """An integer array as its shape, its dtype and the box of the cells that are not
    ``empty`` (as int8 when they fit: a robot's number does)."""
    shape = (values.shape[0], values.shape[1])
    box = bounding_box(values != empty)
    if box is None:
        return shape, None, values[:0, :0].copy()
    r0, r1, c0, c1 = box
    inside = values[r0:r1, c0:c1]
    if inside.dtype != np.int8 and inside.min() >= -128 and inside.max() <= 127:
        return shape, box, (inside.astype(np.int8), inside.dtype.str)
    return shape, box, inside.copy()


def unpack_cells(packed: PackedCells, empty: int) -> np.ndarray:
    """The array :func:`pack_cells` packed."""
    shape, box, inside = packed
    if isinstance(inside, tuple):
        cells, dtype = inside[0], np.dtype(inside[1])
    else:
        cells, dtype = inside, inside.dtype
    out = np.full(shape, empty, dtype=dtype)
    if box is not None:
        out[box[0] : box[1], box[2] : box[3]] = cells
    return out


@dataclass(frozen=True, eq=False)
class PlanRequest:
    """Everything a plan needs. ``robots_xy`` is (k, 2), world metres."""

    plan_id: int
    grid: OccupancyGrid
    robots_xy: FloatArray
    settings: PlannerSettings
    seed: int
    roi: BoolArray | None = None
    rrg: RRG | KeptGraph | None = None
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

    def __getstate__(self) -> dict[str, object]:
        state = dict(self.__dict__)
        if self.roi is not None:
            state["roi"] = pack_mask(self.roi)
        if self.owner is not None and self.owner.ndim == 2:
            state["owner"] = pack_cells(self.owner, -1)
        return state

    def __setstate__(self, state: dict[str, object]) -> None:
        if isinstance(state["roi"], tuple):
            state["roi"] = unpack_mask(state["roi"])
        if isinstance(state["owner"], tuple):
            state["owner"] = unpack_cells(state["owner"], -1)
        self.__dict__.update(state)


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

    def __getstate__(self) -> dict[str, object]:
        state = dict(self.__dict__)
        state["roi"] = pack_mask(self.roi)
        state["first_region"] = pack_mask(self.first_region)
        return state

    def __setstate__(self, state: dict[str, object]) -> None:
        state["roi"] = unpack_mask(state["roi"])  # type: ignore[arg-type]
        state["first_region"] = unpack_mask(state["first_region"])  # type: ignore[arg-type]
        self.__dict__.update(state)


@dataclass(frozen=True, eq=False)
class PlanOutcome:
    plan_id: int
    parts: tuple[RobotPart, ...]
    regions: int
    unassigned: int
    makespan_m: float
    travel_per_area_m_per_m2: float
    rrg: RRG | KeptGraph
    """The grown graph, or with :func:`run_plan_keeping_graph` the worker's token for it."""
    compute_s: float
    """Wall time of plan() in the worker."""
    stages_ms: dict[str, float]
    dropped: dict[str, int] = field(default_factory=dict)
    """Frontiers left without a viewpoint, by reason (:class:`DropReason` names)."""
    unattached: int = 0
    """Robots the plan could not join to its graph (no free way out of where the map says
    they stand): every region is unreachable for them."""
    greedy: bool = False
    """The plan gave each robot one region greedily (``PlannerSettings.assigns_greedily``),
    not a route."""

    @property
    def complete(self) -> bool:
        """No region any robot can reach: nothing left to explore."""
        return all(p.regions == 0 for p in self.parts)


@dataclass(frozen=True)
class KeptGraph:
    """The RRG a plan worker kept after a plan, as the node holds it: a token.

    A graph crossed to the worker and back with every plan: on the 4M-cell warehouse,
    1.6 MB each way, and the worker rebuilt its masks (:mod:`rgx.algo.traversable`) from
    the grid every time, about 50 ms of a 16-robot client's plan. With
    :func:`run_plan_keeping_graph` the worker keeps it between plans and the node sends
    the token back. A worker that does not hold the token (it was restarted, or its last
    plan failed) grows a graph afresh, as a new node would.
    """

    token: int


_kept: dict[int, RRG] = {}
"""In a plan worker: the graph of the last plan, by its token (at most one)."""


def run_plan_keeping_graph(request: PlanRequest) -> PlanOutcome:
    """:func:`run_plan` in a plan worker that keeps the graph (see :class:`KeptGraph`)."""
    rrg = request.rrg
    if isinstance(rrg, KeptGraph):
        rrg = _kept.get(rrg.token)
        if rrg is None:
            log.info("plan worker: the node's graph is not here (a new worker): growing one")
    _kept.clear()  # a failed plan leaves no half-updated graph behind
    outcome = run_plan(replace(request, rrg=rrg))
    token = random.getrandbits(62)
    assert isinstance(outcome.rrg, RRG)
    _kept[token] = outcome.rrg
    return replace(outcome, rrg=KeptGraph(token))


def run_plan(request: PlanRequest) -> PlanOutcome:
    """Run the request's planner and keep what a node needs (picklable).

    A :class:`KeptGraph` in the request stands for no graph here: only the worker that
    kept it (:func:`run_plan_keeping_graph`) has it.
    """
    t0 = time.perf_counter()
    p = plan_method(
        request.method,
        request.grid,
        request.robots_xy,
        rng=np.random.default_rng(request.seed),
        settings=request.settings,
        roi=request.roi,
        rrg=request.rrg if isinstance(request.rrg, RRG) else None,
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
        greedy=p.routes.solver == "greedy",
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


def stop_workers(executor: Executor) -> None:
    """Shut ``executor`` down without waiting, and end its worker processes now.

    ``shutdown(wait=False)`` alone leaves a plan in progress running, and the interpreter
    then waits for it at exit (``concurrent.futures`` joins its workers): in live 16-robot
    teams every node outlived the 5 s that ``rgx team`` grants after its stop command, on
    a plan whose result nobody would read, and ended on SIGTERM. The worker holds nothing
    to lose: a plan is a pure function of its request.
    """
    terminate = getattr(executor, "terminate_workers", None)  # Python >= 3.14
    if terminate is not None:
        terminate()
        return
    # Before shutdown(), which forgets them; a pool that never started a worker has none.
    workers = list((getattr(executor, "_processes", None) or {}).values())
    executor.shutdown(wait=False, cancel_futures=True)
    for proc in workers:
        with suppress(Exception):  # gone already
            proc.terminate()


@contextmanager
def plan_worker(*, warm: bool = False) -> Iterator[Executor]:
    """A node's plan worker (:func:`make_executor`), ended at the end of the block
    without waiting for a plan in progress (:func:`stop_workers`)."""
    executor = make_executor(warm=warm)
    try:
        yield executor
    finally:
        stop_workers(executor)
