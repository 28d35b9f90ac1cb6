"""Baseline planners behind the same seam as :func:`rgx.algo.planner.plan`.

Each baseline takes the planner's inputs and returns a :class:`~rgx.algo.planner.Plan`
built on the same :class:`~rgx.algo.planner.PlanBasis` (RRG, frontiers, viewpoints,
partition into regions, RRG travel distances), so only the assignment of regions to
robots differs:

``mtsp`` (:func:`plan_mtsp`)
    Geodesic Voronoi partition by robot: each region goes to the robot nearest to its
    viewpoint by RRG travel distance (ties to the lower robot index); each robot then
    visits the viewpoints of its own cell along an open TSP path (OR-Tools, one robot,
    travel only). A robot whose cell is empty takes the nearest viewpoint that no other
    robot's route starts with, and that region leaves its owner's route (the rest keeps its
    order): so no robot stands idle while a region it could take is not the next goal of
    another robot, and the owners' immediate goals are left untouched.
``gre`` (:func:`plan_greedy`)
    Coordinated greedy assignment (Burgard et al.): one goal region per robot, by
    repeatedly picking the (robot, viewpoint) pair of highest utility
    ``gain - beta * travel`` and discounting the gain of viewpoints near the chosen one.

Costs: a baseline's ``Plan.problem`` is the travel-only :class:`RoutingProblem` (see
:func:`travel_problem`): region -> region is the RRG travel distance between the two
viewpoints (no workloads, and touching regions are *not* free to pass between, unlike
the RegionGraph's d_ij), robot -> region the RRG distance to the viewpoint, and the route
end costs 0. Every ``cost_m`` is that problem's ``route_cost``: the route's travel.
Timings use the stage names of :data:`~rgx.algo.planner.STAGES` ('routing' is the
assignment).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any, Literal, Unpack

import numpy as np
import numpy.typing as npt

from rgx.algo.grid import BoolArray, FloatArray, IntArray, OccupancyGrid
from rgx.algo.planner import (
    Inputs,
    Plan,
    PlanBasis,
    assemble_plan,
    greedy_routes,
    plan,
    plan_basis,
)
from rgx.algo.region_graph import ExplorationStats
from rgx.algo.routing import (
    Routes,
    RoutingProblem,
    fill_empty_routes,
    make_solver,
    solve_open_vrp,
    unreachable_regions,
)
from rgx.algo.rrg import RRG
from rgx.algo.settings import PlannerSettings

Method = Literal["rgx", "ctr", "mtsp", "gre"]
"""A planner name (see :func:`plan_method`)."""
PLANNER_METHODS: tuple[Method, ...] = ("rgx", "ctr", "mtsp", "gre")
"""Planner names accepted by :func:`plan_method`."""


def travel_problem(basis: PlanBasis) -> RoutingProblem:
    """The travel-only routing problem over the basis's regions (metres, ``inf`` = no path).

    Region i -> j costs the RRG travel distance between their viewpoints, robot v -> j
    the distance from v to j's viewpoint, region -> route end 0; no workloads, no idle cost.
    """
    region = np.array(basis.region_viewpoint_distance_m, dtype=np.float64)
    np.fill_diagonal(region, 0.0)
    start = np.array(basis.region_robot_distance_m, dtype=np.float64)
    return RoutingProblem(region, start, np.zeros(basis.graph.size), 0.0)


def voronoi_owner(robot_distance_m: FloatArray) -> npt.NDArray[np.intp]:
    """(n,) for each region (columns of the (k, n) robot distances), the nearest robot
    (the lowest index on a tie), or -1 when no robot can reach it."""
    d = np.asarray(robot_distance_m, dtype=np.float64)
    if d.shape[1] == 0:
        return np.zeros(0, dtype=np.intp)
    owner: npt.NDArray[np.intp] = np.argmin(d, axis=0).astype(np.intp)
    owner[~np.isfinite(d).any(axis=0)] = -1
    return owner


def plan_mtsp(
    grid: OccupancyGrid,
    robots_xy: npt.ArrayLike,
    *,
    rng: np.random.Generator,
    **inputs: Unpack[Inputs],
) -> Plan:
    """MTSP baseline: geodesic Voronoi cells by robot, then one open TSP per robot.

    Arguments as :func:`rgx.algo.planner.plan`. Each robot's TSP gets an equal share of
    ``settings.solver_time_limit_s`` (the budget is per plan) and the whole
    ``solver_solution_limit``. Empty cells: see the module docstring.
    """
    s = inputs.get("settings") or PlannerSettings()
    basis = plan_basis(grid, robots_xy, rng=rng, **(inputs | {"settings": s}))
    timings = dict(basis.timings_s)
    t = time.perf_counter()
    problem = travel_problem(basis)
    k = basis.n_robots
    owner = voronoi_owner(problem.start_cost_m)
    cells = [np.flatnonzero(owner == v) for v in range(k)]
    solver = make_solver(s.solver)
    solved = sum(1 for c in cells if c.size >= 2)
    time_limit = s.solver_time_limit_s / max(1, solved)
    seqs: list[list[int]] = []
    for v, cell in enumerate(cells):
        if cell.size == 0:
            seqs.append([])
            continue
        sub = RoutingProblem(
            problem.region_cost_m[np.ix_(cell, cell)],
            problem.start_cost_m[v : v + 1, cell],
            problem.end_cost_m[cell],
            0.0,
        )
        tsp = solve_open_vrp(
            sub,
            objective="sum",
            solver=solver,
            time_limit_s=time_limit,
            solution_limit=s.solver_solution_limit,
        )
        seqs.append([int(cell[j]) for j in tsp.sequences[0]])
    seqs = fill_empty_routes(seqs, problem.start_cost_m)
    routes = Routes(
        sequences=tuple(tuple(q) for q in seqs),
        costs_m=tuple(problem.route_cost(v, q) for v, q in enumerate(seqs)),
        unassigned=unreachable_regions(problem),
        solver=solver.name,
        objective="sum",
        solve_time_s=time.perf_counter() - t,
    )
    timings["routing"] = time.perf_counter() - t
    return assemble_plan(basis, problem, routes, timings)


def plan_greedy(
    grid: OccupancyGrid,
    robots_xy: npt.ArrayLike,
    *,
    rng: np.random.Generator,
    **inputs: Unpack[Inputs],
) -> Plan:
    """GRE baseline: one goal region per robot by coordinated greedy utility
    (:func:`rgx.algo.planner.greedy_routes`), on the travel-only problem.

    Arguments as :func:`rgx.algo.planner.plan`. One region per robot needs no travel
    between viewpoints: the basis is made without those searches
    (``viewpoint_pairs=False``), and the problem's region-to-region costs are NaN.
    """
    s = inputs.get("settings") or PlannerSettings()
    basis = plan_basis(
        grid, robots_xy, rng=rng, viewpoint_pairs=False, **(inputs | {"settings": s})
    )
    timings = dict(basis.timings_s)
    t = time.perf_counter()
    problem = travel_problem(basis)
    routes = greedy_routes(basis, problem, s)
    timings["routing"] = time.perf_counter() - t
    return assemble_plan(basis, problem, routes, timings)


_Planner = Callable[..., Plan]


def plan_method(
    method: str,
    grid: OccupancyGrid,
    robots_xy: npt.ArrayLike,
    *,
    rng: np.random.Generator,
    settings: PlannerSettings | None = None,
    roi: BoolArray | None = None,
    rrg: RRG | None = None,
    stats: ExplorationStats | None = None,
    avoid_xy: npt.ArrayLike | None = None,
    owner: IntArray | None = None,
    route_hint_xy: Sequence[npt.ArrayLike] | None = None,
) -> Plan:
    """Plan with the method called ``method`` (one of :data:`PLANNER_METHODS`).

    'rgx' and 'ctr' both run :func:`rgx.algo.planner.plan` (CTR is the same algorithm in
    a different framework), 'mtsp' :func:`plan_mtsp`, 'gre' :func:`plan_greedy`.

    Raises:
        ValueError: an unknown method.
    """
    planners: dict[str, _Planner] = {
        "rgx": plan,
        "ctr": plan,
        "mtsp": plan_mtsp,
        "gre": plan_greedy,
    }
    if method not in planners:
        raise ValueError(
            f"unknown planner method {method!r}; choose one of {', '.join(PLANNER_METHODS)}"
        )
    extra: dict[str, Any] = {}
    if owner is not None and method in ("rgx", "ctr"):
        extra["owner"] = owner
    if route_hint_xy is not None and method == "rgx":
        extra["route_hint_xy"] = route_hint_xy
    return planners[method](
        grid, robots_xy, rng=rng, settings=settings, roi=roi, rrg=rrg, stats=stats,
        avoid_xy=avoid_xy, **extra,
    )  # fmt: skip
