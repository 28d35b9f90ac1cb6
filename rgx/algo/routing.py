"""Routing: the open vehicle routing problem over the RegionGraph.

Nodes are the regions plus one start node per robot. Costs (metres):

* region i -> region j: d*_ij = (w_i + w_j) / 2 + d_ij;
* robot -> region j: the travel distance to j's viewpoint (+ w_j / 2, see below);
* region i -> route end: 0 (+ w_i / 2); routes are open, robots do not return.

With ``count_end_workloads`` (the default) the half workloads on the first and last arcs
make a route's cost equal to its travel plus the whole workload of its regions, so the
longest route is the exploration time the plan predicts (the makespan). Without it, the
costs are DESIGN.md's literal d*, where a route's two end regions count half.

One robot gives an open travelling-salesman path. The solver sits behind a small seam
(:class:`RoutingSolver`); OR-Tools is the default back end.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from rgx.algo.descent import cheapest_insertions, descend, objective_cm
from rgx.algo.grid import BoolArray, FloatArray, IntArray
from rgx.algo.kernels import HELD_KARP_MAX_NODES, open_path_held_karp
from rgx.algo.region_graph import RegionGraph
from rgx.algo.settings import Objective, RouteSearch, RouteStart

CENTIMETRES_PER_METRE = 100
_FORBIDDEN_CM = 10**9
"""Integer cost (cm) standing for 'no such arc' in solver matrices (10,000 km)."""


class RoutingError(RuntimeError):
    """The routing solver found no solution."""


@dataclass(frozen=True, eq=False)
class RoutingProblem:
    """The open VRP instance, costs in metres; ``inf`` marks an impossible arc."""

    region_cost_m: FloatArray
    """(n, n) d*_ij between regions (diagonal 0)."""
    start_cost_m: FloatArray
    """(k, n) robot -> region."""
    end_cost_m: FloatArray
    """(n,) region -> route end."""
    idle_cost_m: float = 0.0
    """Charged in the objective (not in any route's cost) for each robot with no region:
    a robot left idle until the next plan wastes time the plan's makespan does not see."""
    weight: FloatArray | None = None
    """(n,) what each region is worth to the 'latency' objective (its workload); None:
    the objective weighs every region alike."""
    weight_total: float | None = None
    """What the whole map is worth in the same unit (at least the regions' sum): the
    'latency' objective's mean arrival time is taken over it, with what is already known
    arriving at 0, so that it fades as the map fills in. None: the regions' sum."""
    hint: tuple[tuple[int, ...], ...] | None = None
    """Per robot, regions in order to start the search from (a solver started "warm"):
    the last plan's routes carried over. Regions may be missing or repeated; see
    :func:`complete_routes`. None: no hint."""

    @property
    def n_regions(self) -> int:
        return int(self.end_cost_m.shape[0])

    @property
    def n_robots(self) -> int:
        return int(self.start_cost_m.shape[0])

    @property
    def reachable(self) -> BoolArray:
        """(k, n): whether robot v can reach region j."""
        return np.isfinite(self.start_cost_m)

    def route_cost(self, robot: int, sequence: Sequence[int]) -> float:
        """Cost in metres of ``robot`` visiting ``sequence`` (the sum of its arcs)."""
        if not sequence:
            return 0.0
        cost = float(self.start_cost_m[robot, sequence[0]])
        for a, b in itertools.pairwise(sequence):
            cost += float(self.region_cost_m[a, b])
        return cost + float(self.end_cost_m[sequence[-1]])


def makespan_lower_bound(problem: RoutingProblem) -> float:
    """A lower bound (metres) on the longest route of any solution visiting every region.

    Every region has one arc in and one arc out (to another region or the route end), so
    the bound is the larger of: the most expensive region's cheapest arc in plus cheapest
    arc out, and the total of every region's cheapest arc in plus the cheapest route end,
    shared evenly by the robots. No triangle inequality is assumed (d = 0 between
    touching regions breaks it).
    """
    n, k = problem.n_regions, problem.n_robots
    if n == 0:
        return 0.0
    reachable = problem.reachable.any(axis=0)
    if not reachable.any():
        return 0.0
    start = problem.start_cost_m[:, reachable]
    region = problem.region_cost_m[np.ix_(reachable, reachable)].copy()
    end = problem.end_cost_m[reachable]
    np.fill_diagonal(region, np.inf)
    incoming = np.minimum(start.min(axis=0), region.min(axis=0))
    outgoing = np.minimum(end, region.min(axis=1))
    single = float(np.max(incoming + outgoing))
    total = float(incoming.sum() + end.min())
    return max(single, total / k)


def complete_routes(
    problem: RoutingProblem, hint: Sequence[Sequence[int]], span_coefficient: float
) -> list[list[int]]:
    """Routes visiting every region some robot can reach once, from ``hint``: each robot
    keeps, in order, the hinted regions it can reach and that no route before it took;
    every region left is then inserted, lowest index first, where the makespan objective
    (``span_coefficient`` x the longest route + the total) grows least (ties: the first
    robot, the first place), whatever objective the search then minimises: this is only
    where it starts. Robots beyond the hint start empty."""
    routes, missing = kept_hint(problem, hint)
    if missing.size == 0:
        return routes
    cost = np.array([problem.route_cost(v, q) for v, q in enumerate(routes)])
    places = cheapest_insertions(
        insertion_arcs(problem), problem.reachable, routes, cost, missing, span_coefficient
    )
    for j, (v, position) in zip(missing.tolist(), places, strict=True):
        routes[v].insert(position, j)
    return routes


def kept_hint(
    problem: RoutingProblem, hint: Sequence[Sequence[int]]
) -> tuple[list[list[int]], IntArray]:
    """The part of ``hint`` that :func:`complete_routes` keeps (per robot, in order, the
    hinted regions it can reach and that no route before it took), and the regions some
    robot can reach that it leaves out, in index order."""
    n, k = problem.n_regions, problem.n_robots
    reach = problem.reachable
    taken = np.zeros(n, dtype=bool)
    routes: list[list[int]] = []
    for v in range(k):
        seq = []
        for j in hint[v] if v < len(hint) else ():
            if 0 <= j < n and not taken[j] and reach[v, j]:
                taken[j] = True
                seq.append(int(j))
        routes.append(seq)
    return routes, np.flatnonzero(~taken & reach.any(axis=0))


def insertion_arcs(problem: RoutingProblem) -> FloatArray:
    """One matrix of arcs (n + k, n + 1): rows the regions and then the robots' starts,
    columns the regions and then the route end (a robot's start to the end costs
    nothing)."""
    n, k = problem.n_regions, problem.n_robots
    arc = np.zeros((n + k, n + 1))
    arc[:n, :n] = problem.region_cost_m
    arc[n:, :n] = problem.start_cost_m
    arc[:n, n] = problem.end_cost_m
    return arc


def build_routing_problem(
    graph: RegionGraph,
    robot_distance_m: FloatArray,
    *,
    count_end_workloads: bool = True,
    idle_cost_m: float = 0.0,
) -> RoutingProblem:
    """Cost matrices of the open VRP from the graph and robot -> viewpoint distances (k, n)."""
    w = graph.workload_m
    n = graph.size
    region_cost = (w[:, None] + w[None, :]) / 2.0 + graph.distance_m
    np.fill_diagonal(region_cost, 0.0)
    start = np.array(robot_distance_m, dtype=np.float64)
    if start.ndim != 2 or start.shape[1] != n:
        raise ValueError(f"robot distances must be (robots, {n}), got {start.shape}")
    end = np.zeros(n)
    if count_end_workloads:
        start = start + w[None, :] / 2.0
        end = w / 2.0
    return RoutingProblem(region_cost, start, end, idle_cost_m, weight=w.copy())


def switch_penalty(
    labels: npt.NDArray[np.integer[Any]],
    region_labels: npt.NDArray[np.integer[Any]],
    owner: npt.NDArray[np.integer[Any]],
    n_robots: int,
    cost_m: float,
) -> FloatArray:
    """(k, n) the cost of giving robot v region j as its first: ``cost_m`` when v is at
    work on a subtask (some cell of ``owner`` is v) and less than half of region j's cells
    are v's, 0 otherwise.

    ``labels`` is the partition (a region's cells carry its label), ``region_labels[j]``
    region j's label, ``owner`` (same shape) each cell's robot index in the current
    subtasks (-1: nobody's). Charged on the first arc only, this is what changing a
    robot's target costs: the path already driven towards the old one is lost, and a new
    guide path begins.
    """
    n = len(region_labels)
    out = np.zeros((n_robots, n))
    if n == 0 or cost_m <= 0:
        return out
    if labels.shape != owner.shape:
        raise ValueError(f"owner shape {owner.shape} differs from the partition's {labels.shape}")
    index = np.full(int(max(labels.max(initial=-1), region_labels.max(initial=-1))) + 2, -1)
    index[np.asarray(region_labels, dtype=np.intp)] = np.arange(n)
    inside = labels >= 0
    region = index[labels[inside]]
    keep = region >= 0
    region = region[keep]
    who = np.asarray(owner[inside][keep], dtype=np.intp)
    who = np.where((who >= 0) & (who < n_robots), who, n_robots)
    counts = np.bincount(region * (n_robots + 1) + who, minlength=n * (n_robots + 1))
    counts = counts.reshape(n, n_robots + 1)
    total = counts.sum(axis=1)
    working = np.isin(np.arange(n_robots), owner)
    for v in np.flatnonzero(working):
        out[v, 2 * counts[:, v] < total] = cost_m
    return out


@dataclass(frozen=True)
class Routes:
    """A solution: one region sequence per robot and its cost.

    Attributes:
        sequences: per robot, the region indices in visiting order.
        costs_m: per robot, the route cost (metres).
        unassigned: regions that no robot can reach (left out of every route).
        solver: back end name. objective: what it minimised. solve_time_s: wall time.
    """

    sequences: tuple[tuple[int, ...], ...]
    costs_m: tuple[float, ...]
    unassigned: tuple[int, ...]
    solver: str
    objective: Objective
    solve_time_s: float

    @property
    def makespan_m(self) -> float:
        return max(self.costs_m, default=0.0)

    @property
    def total_m(self) -> float:
        return float(sum(self.costs_m))


class RoutingSolver(Protocol):
    """A back end: returns one sequence per robot covering every region it is given.

    ``problem`` only holds regions that some robot can reach; a region may be given only
    to robots for which ``problem.reachable`` is True.
    """

    name: str

    def solve(
        self,
        problem: RoutingProblem,
        *,
        objective: Objective,
        time_limit_s: float,
        solution_limit: int | None,
    ) -> list[list[int]]: ...


def to_centimetres(cost_m: FloatArray) -> np.ndarray:
    """Metres to integer centimetres, with ``inf`` as a large forbidden cost."""
    out = np.full(cost_m.shape, _FORBIDDEN_CM, dtype=np.int64)
    fin = np.isfinite(cost_m)
    out[fin] = np.minimum(np.rint(cost_m[fin] * CENTIMETRES_PER_METRE), _FORBIDDEN_CM)
    return out


LATENCY_SCALE = 1000
"""'latency' in OR-Tools: the arc costs are multiplied by this, and the regions' weights,
as shares of ``RoutingProblem.weight_total``, times this become integer coefficients on
their arrival times."""


def _latency_shares(problem: RoutingProblem) -> FloatArray:
    """(n,) each region's share of the map's worth for the 'latency' objective (summing to
    at most 1; all zero when no region has any weight)."""
    n = problem.n_regions
    w = np.ones(n) if problem.weight is None else np.asarray(problem.weight, dtype=np.float64)
    w = np.where(np.isfinite(w) & (w > 0), w, 0.0)
    total = float(w.sum())
    if problem.weight_total is not None and math.isfinite(problem.weight_total):
        total = max(total, float(problem.weight_total))
    return w / total if total > 0 else np.zeros(n)


def latency_weights(problem: RoutingProblem) -> npt.NDArray[np.int64]:
    """(n,) integer coefficients on the regions' arrival times for the 'latency'
    objective: their shares (:func:`_latency_shares`) times :data:`LATENCY_SCALE`."""
    return np.rint(LATENCY_SCALE * _latency_shares(problem)).astype(np.int64)


def latency_cost(problem: RoutingProblem, sequences: Sequence[Sequence[int]]) -> float:
    """The 'latency' objective of a solution, in metres: the routes' total cost plus the
    mean arrival time over the map's worth (``RoutingProblem.weight_total``; a region's
    arrival is its route's cost up to and including the arc into it, which with
    ``count_end_workloads`` ends halfway through its workload; what is known counts 0)."""
    share = _latency_shares(problem)
    total, mean_arrival = 0.0, 0.0
    for v, seq in enumerate(sequences):
        t = 0.0
        for i, j in enumerate(seq):
            arc = problem.start_cost_m[v, j] if i == 0 else problem.region_cost_m[seq[i - 1], j]
            t += float(arc)
            mean_arrival += share[j] * t
        total += problem.route_cost(v, seq)
    return total + mean_arrival


NO_WALL_CLOCK_S = 10**9
"""The wall-clock limits OR-Tools gets when a plan must not depend on time (about 32
years: never reached)."""


def search_parameters(
    time_limit_s: float, solution_limit: int | None, search: RouteSearch = "guided"
) -> Any:
    """OR-Tools' search parameters: parallel cheapest insertion, then guided local search
    (``search="guided"``) or greedy descent (``"descent"``, which also ends at its first
    local optimum), stopped after ``time_limit_s`` or ``solution_limit`` solutions.

    With ``time_limit_s`` infinite nothing in the search depends on the wall clock: not
    the search, and not the large-neighbourhood sub-searches, which OR-Tools otherwise
    stops after 100 ms each (``lns_time_limit``) however long the search may run. On a
    loaded machine that limit could bind and change a benchmark run that is meant to be a
    pure function of its seed; on an idle one it never binds for rgx's problem sizes, so
    lifting it changes no result.
    """
    from ortools.constraint_solver import pywrapcp, routing_enums_pb2

    params = pywrapcp.DefaultRoutingSearchParameters()
    params.first_solution_strategy = (
        routing_enums_pb2.FirstSolutionStrategy.PARALLEL_CHEAPEST_INSERTION
    )
    heuristics = routing_enums_pb2.LocalSearchMetaheuristic
    if search == "guided":
        params.local_search_metaheuristic = heuristics.GUIDED_LOCAL_SEARCH
    elif search in ("descent", "compiled"):
        # "compiled" with the latency objective, which the compiled descent does not model.
        params.local_search_metaheuristic = heuristics.GREEDY_DESCENT
    else:
        raise ValueError(f"search must be 'guided', 'descent' or 'compiled', got {search!r}")
    if math.isfinite(time_limit_s):
        params.time_limit.FromMilliseconds(max(1, round(time_limit_s * 1000)))
    else:
        params.lns_time_limit.FromSeconds(NO_WALL_CLOCK_S)
    if solution_limit is not None:
        params.solution_limit = solution_limit
    return params


_NO_SOLUTION_LIMIT = 10**9
"""The solution limit of a search that only its stall stop ends (never reached: OR-Tools
warns on every solve without a time or solution limit that it may run for ever)."""


class OrToolsSolver:
    """OR-Tools routing: parallel cheapest insertion, then guided local search.

    With ``start="cheaper"`` the search starts from the cheaper of two first solutions:
    parallel cheapest insertion, which looks at arc costs only, and local cheapest cost
    insertion, which places each region where the whole objective (with the makespan's
    span cost) grows least. The first piles a large team's regions onto a few robots
    (its longest route 2-3 times the best at 50 ms, 16 robots); the second starts 3-7
    times closer there, and is the worse start on small problems
    (``bench/results/2026-12-23-session15.md``). When parallel insertion is the cheaper,
    the search is exactly the "parallel" one.

    ``stall_solutions``: the search also ends once that many solutions in a row found no
    better one (see :meth:`_stop_when_stalled`), whatever the time and solution limits.

    ``search``: what improves the first solution: "guided" local search, which escapes
    local optima and runs until a limit or the stall stop ends it, or greedy "descent",
    which ends at its first local optimum (see :func:`search_parameters`). "compiled"
    is rgx's compiled descent instead (:mod:`rgx.algo.descent`: the same objective, in
    milliseconds where OR-Tools' descent takes seconds past 100 regions and 16 robots;
    see :meth:`_compiled_search`). It needs the 'makespan' or 'sum' objective; with
    'latency' it is OR-Tools' descent. It has no clock: it ends at its local optimum.

    'makespan' adds a cost dimension with a global span cost (coefficient
    ``span_coefficient``) so the longest route dominates and the total breaks ties.
    'latency' adds the mean time at which the map's area becomes known to the total (see
    :func:`latency_cost`): a route that reaches the heavy regions early wins among routes
    of about the same length, the more so the more of the map is still unknown.
    """

    name = "ortools"

    def __init__(
        self,
        span_coefficient: int = 100,
        start: RouteStart = "parallel",
        stall_solutions: int | None = None,
        search: RouteSearch = "guided",
    ) -> None:
        if start not in ("parallel", "cheaper", "warm"):
            raise ValueError(f"start must be 'parallel', 'cheaper' or 'warm', got {start!r}")
        if search not in ("guided", "descent", "compiled"):
            raise ValueError(f"search must be 'guided', 'descent' or 'compiled', got {search!r}")
        if stall_solutions is not None and stall_solutions < 1:
            raise ValueError(f"stall_solutions must be >= 1 or None, got {stall_solutions!r}")
        self.span_coefficient = span_coefficient
        self.start = start
        self.stall_solutions = stall_solutions
        self.search = search

    def _stop_when_stalled(self, routing: Any) -> None:
        """With ``stall_solutions``, end the search of ``routing`` once that many solutions
        in a row were no better than the best so far (counted, so the stop is the same on
        any machine). OR-Tools' own improvement limit is no such stop: it fires only on a
        slow improvement, never when improvements cease."""
        if self.stall_solutions is None:
            return
        stall = self.stall_solutions
        best, since = [math.inf], [0]

        def at_solution() -> None:
            cost = routing.CostVar().Value()
            if cost < best[0]:
                best[0], since[0] = cost, 0
                return
            since[0] += 1
            if since[0] >= stall:
                routing.solver().FinishCurrentSearch()

        routing.AddAtSolutionCallback(at_solution)

    def solve(
        self,
        problem: RoutingProblem,
        *,
        objective: Objective,
        time_limit_s: float,
        solution_limit: int | None,
    ) -> list[list[int]]:
        t0 = time.perf_counter()
        if solution_limit is None and self.stall_solutions is not None:
            solution_limit = _NO_SOLUTION_LIMIT
        params = search_parameters(time_limit_s, solution_limit, self.search)
        if self.search == "compiled" and objective != "latency":
            return self._compiled_search(problem, objective, time_limit_s, t0)
        if self.start == "warm" and problem.hint is not None:
            hinted = complete_routes(problem, problem.hint, self.span_coefficient)
            routing, manager = self._model(problem, objective)
            first = [[manager.NodeToIndex(j) for j in q] for q in hinted]
            routes = self._search_from(routing, manager, first, params, time_limit_s, t0, problem)
            if routes is not None:
                return routes
            # The completed hint is no solution of the model (a forbidden arc): start anew.
        if self.start == "cheaper":
            better = self._cost_insertion_start(problem, objective, time_limit_s)
            if better is not None:
                routing, manager, first = better
                routes = self._search_from(
                    routing, manager, first, params, time_limit_s, t0, problem
                )
                return _routes_of(manager, first, problem) if routes is None else routes
        routing, manager = self._model(problem, objective)
        self._stop_when_stalled(routing)
        solution = routing.SolveWithParameters(params)
        if solution is None:
            # The time limit ran out before the first solution was built (a starved CPU):
            # take the first solution alone, without a limit. Every region is reachable by
            # some robot, so cheapest insertion always completes.
            first = first_solution_parameters(params.first_solution_strategy)
            solution = routing.SolveWithParameters(first)
        if solution is None:
            raise RoutingError(
                f"OR-Tools found no route for {problem.n_regions} regions and "
                f"{problem.n_robots} robots"
            )
        return _routes_of_solution(routing, manager, solution, problem)

    def _compiled_search(
        self, problem: RoutingProblem, objective: Objective, time_limit_s: float, t0: float
    ) -> list[list[int]]:
        """The "compiled" search: the compiled descent from two first solutions, the
        start's (see :meth:`_first_routes`) and the makespan rule's cheapest insertion
        (:func:`complete_routes` from empty routes), and the better of the two local
        optima (the start's on a tie).

        Why two: a min-max objective has many local optima, and which one a descent ends
        in depends on where it starts. Over 24 routing problems of the small maps (4 and
        8 robots) the descent from parallel cheapest insertion alone ended 4.9% above
        OR-Tools' descent in objective, from the makespan rule's insertion 0.65%, and the
        better of both 0.25%; over 24 problems of a 16-robot warehouse run (41-178
        regions) the better of both was 1.0% below OR-Tools' descent, which took 0.5-53 s
        a problem against 1-16 ms (``bench/results/2026-12-24-session20.md``). Letting
        OR-Tools' descent go on from the result was tried: its first scan over its moves
        alone takes 4-8 s past 150 regions and 16 robots, and it improved none of those.

        A finite ``time_limit_s`` (since ``t0``) is a guard: each descent stops at it, and
        the second is left out once it has passed. Without one nothing depends on the
        clock."""
        deadline = t0 + time_limit_s if math.isfinite(time_limit_s) else None
        transit, arc = self._matrices(problem, objective)
        k = problem.n_robots
        coefficient = self.span_coefficient if objective == "makespan" and k > 1 else 0
        best: list[list[int]] = []
        best_cost = 0
        for which in ("start", "makespan insertion"):
            if best and deadline is not None and time.perf_counter() >= deadline:
                break  # the live guard: the first start's local optimum (or its way there)
            if which == "start":
                start = self._first_routes(problem, objective, time_limit_s)
            else:
                start = complete_routes(problem, [[] for _ in range(k)], self.span_coefficient)
            routes, _ = descend(arc, transit, problem.reachable, start, coefficient, None, deadline)
            cost = objective_cm(arc, transit, routes, coefficient)
            if not best or cost < best_cost:
                best, best_cost = routes, cost
        return best

    def _first_routes(
        self, problem: RoutingProblem, objective: Objective, time_limit_s: float
    ) -> list[list[int]]:
        """Region routes to start a search from, by ``start``: the completed hint
        ("warm", when there is one), the cheaper of the two insertions ("cheaper"), or
        parallel cheapest insertion."""
        if self.start == "warm" and problem.hint is not None:
            return complete_routes(problem, problem.hint, self.span_coefficient)
        if self.start == "cheaper":
            better = self._cost_insertion_start(problem, objective, time_limit_s)
            if better is not None:
                _, manager, first = better
                return _routes_of(manager, first, problem)
        from ortools.constraint_solver import routing_enums_pb2

        routing, manager = self._model(problem, objective)
        strategy = routing_enums_pb2.FirstSolutionStrategy.PARALLEL_CHEAPEST_INSERTION
        solution = routing.SolveWithParameters(first_solution_parameters(strategy))
        if solution is None:
            raise RoutingError(
                f"OR-Tools found no first route for {problem.n_regions} regions and "
                f"{problem.n_robots} robots"
            )
        return _routes_of_solution(routing, manager, solution, problem)

    def _search_from(
        self,
        routing: Any,
        manager: Any,
        first: list[list[int]],
        params: Any,
        time_limit_s: float,
        t0: float,
        problem: RoutingProblem,
    ) -> list[list[int]] | None:
        """The search of ``routing`` (not yet closed) from ``first`` (routes of solver
        indices), on what is left of ``time_limit_s`` since ``t0``: its routes, or
        ``first``'s when the clock runs out before it finds better; None when ``first`` is
        no solution of the model."""
        if math.isfinite(time_limit_s):
            rest = time_limit_s - (time.perf_counter() - t0)
            if rest <= 0.001:
                return _routes_of(manager, first, problem)
            params.time_limit.FromMilliseconds(max(1, round(rest * 1000)))
        self._stop_when_stalled(routing)
        routing.CloseModelWithParameters(params)
        start = routing.ReadAssignmentFromRoutes(first, True)
        if start is None:
            return None
        solution = routing.SolveFromAssignmentWithParameters(start, params)
        if solution is None:
            return _routes_of(manager, first, problem)
        return _routes_of_solution(routing, manager, solution, problem)

    def _cost_insertion_start(
        self, problem: RoutingProblem, objective: Objective, time_limit_s: float
    ) -> tuple[Any, Any, list[list[int]]] | None:
        """A fresh model and, as routes of solver indices, the first solution of local
        cheapest cost insertion, when it is cheaper than parallel cheapest insertion's;
        None otherwise (or when it finds none within ``time_limit_s``)."""
        from ortools.constraint_solver import routing_enums_pb2

        strategies = routing_enums_pb2.FirstSolutionStrategy
        found = []
        for strategy in (
            strategies.PARALLEL_CHEAPEST_INSERTION,
            strategies.LOCAL_CHEAPEST_COST_INSERTION,
        ):
            routing, _ = self._model(problem, objective)
            params = first_solution_parameters(strategy)
            if math.isfinite(time_limit_s):
                params.time_limit.FromMilliseconds(max(1, round(time_limit_s * 1000)))
            solution = routing.SolveWithParameters(params)
            found.append(
                None if solution is None else (solution.ObjectiveValue(), routing, solution)
            )
        parallel, cost_insertion = found
        if cost_insertion is None or (parallel is not None and parallel[0] <= cost_insertion[0]):
            return None
        _, routing, solution = cost_insertion
        fresh, manager = self._model(problem, objective)
        return fresh, manager, _index_routes(routing, solution)

    @staticmethod
    def _matrices(problem: RoutingProblem, objective: Objective) -> tuple[np.ndarray, np.ndarray]:
        """The model's (transit, arc cost) matrices in integer centimetres over the
        regions, then the robots' starts, then the one route end. The arc cost (the
        objective) charges an empty route start -> end the idle cost (and is scaled for
        'latency'); the transit (the makespan, or the arrival times) keeps the true,
        zero cost."""
        n, k = problem.n_regions, problem.n_robots
        size = n + k + 1
        end = n + k
        m = np.full((size, size), np.inf)
        m[:n, :n] = problem.region_cost_m
        m[n:end, :n] = problem.start_cost_m
        m[:n, end] = problem.end_cost_m
        m[n:end, end] = 0.0
        m[end, :] = 0.0
        np.fill_diagonal(m, 0.0)
        cm = to_centimetres(m)
        # 'latency': LATENCY_SCALE x (the routes' total + the mean arrival time). A span
        # cost on top (the makespan in the total's place) was tried: it gave later
        # exploration times (see PlannerSettings.objective).
        scale = LATENCY_SCALE if objective == "latency" else 1
        if problem.idle_cost_m <= 0 and scale == 1:
            return cm, cm
        arc = cm.copy()
        if problem.idle_cost_m > 0:
            arc[n:end, end] = round(problem.idle_cost_m * CENTIMETRES_PER_METRE)
        return cm, np.minimum(arc * scale, _FORBIDDEN_CM * scale)

    def _model(self, problem: RoutingProblem, objective: Objective) -> tuple[Any, Any]:
        """rgx's OR-Tools model of ``problem``: (routing model, index manager)."""
        from ortools.constraint_solver import pywrapcp

        n, k = problem.n_regions, problem.n_robots
        size = n + k + 1
        end = n + k
        cm, arc = self._matrices(problem, objective)
        latency = objective == "latency"

        manager = pywrapcp.RoutingIndexManager(size, k, [n + v for v in range(k)], [end] * k)
        routing = pywrapcp.RoutingModel(manager)
        transit = routing.RegisterTransitMatrix(cm.tolist())
        if arc is not cm:
            routing.SetArcCostEvaluatorOfAllVehicles(routing.RegisterTransitMatrix(arc.tolist()))
        else:
            routing.SetArcCostEvaluatorOfAllVehicles(transit)
        if (objective == "makespan" and k > 1) or latency:
            routing.AddDimension(transit, 0, 2**62, True, "cost")
            dimension = routing.GetDimensionOrDie("cost")
            if latency:
                for j, coefficient in enumerate(latency_weights(problem)):
                    if coefficient > 0:
                        index = manager.NodeToIndex(j)
                        dimension.SetCumulVarSoftUpperBound(index, 0, int(coefficient))
            else:
                dimension.SetGlobalSpanCostCoefficient(self.span_coefficient)
        reach = problem.reachable
        for j in range(n):
            if not reach[:, j].all():
                banned = [int(v) for v in np.flatnonzero(~reach[:, j])]
                routing.VehicleVar(manager.NodeToIndex(j)).RemoveValues(banned)

        return routing, manager


def first_solution_parameters(strategy: Any) -> Any:
    """Search parameters that build one first solution with ``strategy`` and stop."""
    from ortools.constraint_solver import pywrapcp

    params = pywrapcp.DefaultRoutingSearchParameters()
    params.first_solution_strategy = strategy
    params.solution_limit = 1
    return params


def _index_routes(routing: Any, solution: Any) -> list[list[int]]:
    """Per vehicle, the solver indices a solution visits between its start and end."""
    out = []
    for v in range(routing.vehicles()):
        seq, index = [], solution.Value(routing.NextVar(routing.Start(v)))
        while not routing.IsEnd(index):
            seq.append(int(index))
            index = solution.Value(routing.NextVar(index))
        out.append(seq)
    return out


def _routes_of_solution(
    routing: Any, manager: Any, solution: Any, problem: RoutingProblem
) -> list[list[int]]:
    return _routes_of(manager, _index_routes(routing, solution), problem)


def _routes_of(
    manager: Any, index_routes: list[list[int]], problem: RoutingProblem
) -> list[list[int]]:
    """Region sequences (problem indices) of routes of solver indices."""
    n = problem.n_regions
    return [
        [int(node) for node in map(manager.IndexToNode, seq) if node < n] for seq in index_routes
    ]


class HeldKarpSolver:
    """Exact for one robot and at most :data:`~rgx.algo.kernels.HELD_KARP_MAX_NODES`
    regions (Held-Karp, on the costs in metres); OR-Tools otherwise.

    A client's local plan is such an open TSP. Held-Karp takes under 5 ms for it where
    OR-Tools' search (50 solutions) took 6-27 ms, and its route is the cheapest one, not a
    local optimum. Its routes differ from OR-Tools' wherever that search stopped short or
    broke a tie otherwise, so every run that uses it changes (see
    ``PlannerSettings.solver``).
    """

    name = "held-karp"

    def __init__(self, fallback: RoutingSolver | None = None) -> None:
        self.fallback = fallback or OrToolsSolver()

    def solve(
        self,
        problem: RoutingProblem,
        *,
        objective: Objective,
        time_limit_s: float,
        solution_limit: int | None,
    ) -> list[list[int]]:
        if (
            objective != "latency"
            and problem.n_robots == 1
            and problem.n_regions <= HELD_KARP_MAX_NODES
        ):
            order, cost = open_path_held_karp(
                problem.start_cost_m[0], problem.region_cost_m, problem.end_cost_m
            )
            if math.isfinite(cost):
                return [[int(j) for j in order]]
        return self.fallback.solve(
            problem, objective=objective, time_limit_s=time_limit_s, solution_limit=solution_limit
        )


def greedy_assign(
    gain_m2: FloatArray,
    robot_distance_m: FloatArray,
    viewpoint_xy: FloatArray,
    *,
    distance_weight_m2_per_m: float,
    spread_radius_m: float,
    cluster: IntArray | None = None,
) -> list[int | None]:
    """Coordinated greedy assignment: per robot, its goal (column index) or None.

    While some robot and some point it can reach are both unassigned, the pair with the
    highest utility ``gain - weight * distance`` is assigned (first robot, then first point,
    on a tie); then every point within ``spread_radius_m`` (Euclidean, between viewpoints)
    of the chosen one has its gain multiplied by ``distance / spread_radius_m``.

    ``cluster`` (one id per point, or None): points with the same id are one body of work
    (touching regions of unknown). Each point's gain then also counts its cluster's share,
    the cluster's whole original gain over one more than the robots already sent into it:
    the work a robot's goal leads to, shared with the robots that went there before it.
    Points of one cluster get the same share, so while all the unknown is one cluster the
    assignment is the one without clusters.
    """
    gain = np.array(gain_m2, dtype=np.float64)
    d = np.asarray(robot_distance_m, dtype=np.float64)
    xy = np.asarray(viewpoint_xy, dtype=np.float64).reshape(-1, 2)
    k, n = d.shape
    goal: list[int | None] = [None] * k
    open_robot = np.ones(k, dtype=bool)
    open_point = np.ones(n, dtype=bool)
    if cluster is not None:
        ids = np.asarray(cluster, dtype=np.intp).reshape(n)
        backlog = np.bincount(ids, weights=gain)
        sent = np.zeros(backlog.shape[0], dtype=np.float64)
    while True:
        ok = np.isfinite(d) & open_robot[:, None] & open_point[None, :]
        if not ok.any():
            return goal
        value = gain if cluster is None else gain + (backlog / (1.0 + sent))[ids]
        utility = np.where(ok, value[None, :] - distance_weight_m2_per_m * d, -np.inf)
        v, j = np.unravel_index(int(np.argmax(utility)), utility.shape)
        goal[int(v)] = int(j)
        open_robot[v] = False
        open_point[j] = False
        if cluster is not None:
            sent[ids[j]] += 1.0
        near = np.linalg.norm(xy - xy[j], axis=1)
        gain *= np.minimum(1.0, near / spread_radius_m)


def unreachable_regions(problem: RoutingProblem) -> tuple[int, ...]:
    """The regions no robot of ``problem`` can reach."""
    return tuple(int(j) for j in np.flatnonzero(~problem.reachable.any(axis=0)))


def _hint_within(
    hint: tuple[tuple[int, ...], ...] | None, keep: IntArray, n: int
) -> tuple[tuple[int, ...], ...] | None:
    """``hint`` in the indices of the sub-problem of regions ``keep`` (of ``n``)."""
    if hint is None:
        return None
    position = np.full(n, -1, dtype=np.intp)
    position[keep] = np.arange(keep.size)
    return tuple(
        tuple(int(position[j]) for j in seq if 0 <= j < n and position[j] >= 0) for seq in hint
    )


def make_solver(
    name: str,
    start: RouteStart = "parallel",
    stall_solutions: int | None = None,
    search: RouteSearch = "guided",
) -> RoutingSolver:
    """The back end called ``name`` (one of :data:`SOLVERS`); ``start``,
    ``stall_solutions`` and ``search``: how its OR-Tools search starts, stops and improves
    (see :class:`OrToolsSolver`)."""
    ortools = OrToolsSolver(start=start, stall_solutions=stall_solutions, search=search)
    if name == "ortools":
        return ortools
    if name == "held-karp":
        return HeldKarpSolver(ortools)
    raise ValueError(f"unknown routing solver {name!r}; choose one of {', '.join(SOLVERS)}")


SOLVERS = ("ortools", "held-karp")


def solve_open_vrp(
    problem: RoutingProblem,
    *,
    objective: Objective = "makespan",
    solver: RoutingSolver | None = None,
    time_limit_s: float = 0.05,
    solution_limit: int | None = None,
) -> Routes:
    """Give every reachable region to exactly one robot, minimising ``objective``.

    Regions no robot can reach are returned in ``Routes.unassigned``. Raises
    :class:`RoutingError` when the back end fails and ``ValueError`` for an empty team
    or for region-to-region costs that are NaN (a plan basis made without the travel
    between viewpoints, ``plan_basis(viewpoint_pairs=False)``).
    """
    k = problem.n_robots
    if k == 0:
        raise ValueError("routing needs at least one robot")
    if problem.n_regions > 1 and np.isnan(problem.region_cost_m).any():
        raise ValueError(
            "region-to-region costs are NaN: the plan basis was made without the travel "
            "between viewpoints (viewpoint_pairs=False), which routes need"
        )
    solver = solver or OrToolsSolver()
    t0 = time.perf_counter()
    reachable_any = problem.reachable.any(axis=0)
    keep = np.flatnonzero(reachable_any)
    unassigned = tuple(int(j) for j in np.flatnonzero(~reachable_any))
    if keep.size == 0:
        seqs: list[list[int]] = [[] for _ in range(k)]
    elif keep.size == 1:
        v = int(np.argmin(problem.start_cost_m[:, keep[0]]))
        seqs = [[int(keep[0])] if u == v else [] for u in range(k)]
    else:
        sub = RoutingProblem(
            problem.region_cost_m[np.ix_(keep, keep)],
            problem.start_cost_m[:, keep],
            problem.end_cost_m[keep],
            problem.idle_cost_m,
            weight=None if problem.weight is None else problem.weight[keep],
            weight_total=problem.weight_total,
            hint=_hint_within(problem.hint, keep, problem.n_regions),
        )
        local = solver.solve(
            sub, objective=objective, time_limit_s=time_limit_s, solution_limit=solution_limit
        )
        seqs = [[int(keep[j]) for j in route] for route in local]
    elapsed = time.perf_counter() - t0
    return Routes(
        sequences=tuple(tuple(s) for s in seqs),
        costs_m=tuple(problem.route_cost(v, s) for v, s in enumerate(seqs)),
        unassigned=unassigned,
        solver=solver.name,
        objective=objective,
        solve_time_s=elapsed,
    )


def fill_empty_routes(
    sequences: Sequence[Sequence[int]], start_cost_m: FloatArray
) -> list[list[int]]:
    """``sequences`` with no robot left empty while it could take a region: each empty
    robot in turn (by index) takes the region nearest to it (``start_cost_m``, (k, n))
    that is no other robot's first region, and that region leaves the route that had it
    (the rest keeps its order). The other robots' immediate goals are left untouched; a
    robot stays empty only when every region it can reach is somebody's next goal.

    A makespan objective over indivisible regions leaves robots empty by design (one
    robot taking two nearby regions can finish no later than two robots would), but an
    idle robot is wasted time in exploration, where every plan is redone long before its
    predicted end.
    """
    seqs = [list(q) for q in sequences]
    for v in range(len(seqs)):
        if seqs[v]:
            continue
        firsts = {q[0] for q in seqs if q}
        reach = start_cost_m[v]
        free = [j for j in np.argsort(reach, kind="stable") if np.isfinite(reach[j])]
        pick = next((int(j) for j in free if int(j) not in firsts), None)
        if pick is None:
            continue
        for q in seqs:
            if pick in q:
                q.remove(pick)
        seqs[v] = [pick]
    return seqs
