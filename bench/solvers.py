"""Routing back ends on the problems a large team's plan makes: quality per millisecond.

    pip install -e '.[solvers]'        # elkai (LKH-3)
    python bench/solvers.py --maps warehouse,hospital --robots 16 --explored 0.3,0.5,0.7 \
        --budgets-ms 10,25,50,100,250,1000 --out bench/results/solvers.json

For every map and explored share, the planner plans once on a partly explored map
(:func:`rgx.algo.sensor.partially_explored`, the start poses of the map), and its routing
problem (the open VRP over the RegionGraph: ``Plan.problem``) is solved again by each back
end with each time budget:

- ``ortools``: rgx's own :class:`~rgx.algo.routing.OrToolsSolver` (parallel cheapest
  insertion, guided local search, the makespan as a span cost), stopped by the budget;
- ``ortools-stop`` (with ``--stop-rate``): the same, stopped once it stops improving
  (OR-Tools' improvement limit: ``improvement_rate_coefficient`` over
  ``improvement_rate_solutions_distance`` solutions), with the budget as a cap;
- ``ortools <strategy>`` (with ``--first-solution``): rgx's model and search from another
  of OR-Tools' first-solution strategies;
- ``lkh``: LKH-3 through elkai, as a min-max multiple travelling salesman problem: one
  depot, whose arcs lead only to the robots' start nodes (one per salesman), routes that
  end back at the depot for free (open routes), ``MTSP_OBJECTIVE = MINMAX``, stopped by
  ``TIME_LIMIT``. Each solve runs in a child process (elkai crashes on a call after an
  mTSP one in the same process), and its time is measured inside the child.

With ``--searches``, rgx's center's own searches (``--route-search``: OR-Tools' greedy
"descent", rgx's "compiled" descent, "guided" local search) also run once per problem as
the benchmark runs them: without a clock, ended by their local optimum or their stall stop.

Reported: the makespan (the longest route, what the exploration time follows) and the
total, the gap of the makespan above the best any back end found on that problem, and the
solve's wall time. Pure measurement: rgx's planner is not changed by this script.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from rgx.algo.planner import plan
from rgx.algo.routing import OrToolsSolver, RoutingProblem
from rgx.algo.sensor import partially_explored
from rgx.algo.settings import PlannerSettings
from rgx.maps import resolve_map, team_start_poses

_DM = 10  # LKH costs in decimetres: LKH aborts on costs above about 1e7
_FORBIDDEN = 1_000_000


def lkh_matrix(problem: RoutingProblem) -> np.ndarray:
    """The ATSP matrix of the min-max mTSP: node 0 the depot, 1..k the robots, then the
    regions (integer decimetres, forbidden arcs a large cost)."""
    n, k = problem.n_regions, problem.n_robots
    size = 1 + k + n
    c = np.full((size, size), _FORBIDDEN, dtype=np.int64)

    def dm(a: np.ndarray) -> np.ndarray:
        out = np.full(a.shape, _FORBIDDEN, dtype=np.int64)
        fin = np.isfinite(a)
        out[fin] = np.minimum(np.rint(a[fin] * _DM), _FORBIDDEN)
        return out

    c[0, 1 : 1 + k] = 0  # the depot leads to the robots only
    c[1 : 1 + k, 0] = 0  # an empty route
    c[1 : 1 + k, 1 + k :] = dm(problem.start_cost_m)
    c[1 + k :, 1 + k :] = dm(problem.region_cost_m)
    c[1 + k :, 0] = dm(problem.end_cost_m)  # routes end at the depot: open routes
    np.fill_diagonal(c, 0)
    return c


def _lkh_child(matrix: list[list[int]], k: int, limit_s: float, queue: mp.Queue) -> None:
    import elkai._elkai as lkh

    size = len(matrix)
    params = (
        "PROBLEM_FILE = :stdin:\nRUNS = 1\nMAX_TRIALS = 100000\n"
        f"SALESMEN = {k}\nMTSP_OBJECTIVE = MINMAX\nMTSP_MIN_SIZE = 1\nDEPOT = 1\n"
        f"TIME_LIMIT = {limit_s:.3f}\nTRACE_LEVEL = 0\n"
    )
    rows = "\n".join(" ".join(map(str, r)) for r in matrix)
    text = (
        f"TYPE : ATSP\nDIMENSION : {size}\nEDGE_WEIGHT_TYPE : EXPLICIT\n"
        f"EDGE_WEIGHT_FORMAT : FULL_MATRIX\nEDGE_WEIGHT_SECTION\n{rows}\n"
    )
    t0 = time.perf_counter()
    tour = lkh.solve_problem(params, text)
    queue.put((list(tour), time.perf_counter() - t0))


def solve_lkh(problem: RoutingProblem, limit_s: float) -> tuple[list[list[int]], float]:
    """The routes LKH-3 finds within ``limit_s``, and its solve time (s)."""
    k, n = problem.n_robots, problem.n_regions
    matrix = lkh_matrix(problem).tolist()
    ctx = mp.get_context("spawn")
    queue: mp.Queue = ctx.Queue()
    child = ctx.Process(target=_lkh_child, args=(matrix, k, limit_s, queue))
    child.start()
    tour, took = queue.get(timeout=120 + 10 * limit_s)
    child.join()
    size = 1 + k + n
    # The tour visits the depot (1) and its copies (numbers above the dimension) between
    # routes; each route starts at its robot's node (2..k+1).
    routes: dict[int, list[int]] = {}
    robot = None
    for node in tour:
        i = node - 1
        if i == 0 or i >= size:
            robot = None
        elif 1 <= i <= k:
            robot = i - 1
            routes[robot] = []
        elif robot is not None:
            routes[robot].append(i - 1 - k)
    return [routes.get(v, []) for v in range(k)], took


def solve_with(
    problem: RoutingProblem, limit_s: float, edit: Callable[[Any], None]
) -> list[list[int]]:
    """rgx's OR-Tools model and search, with ``edit`` applied to its search parameters."""
    from rgx.algo import routing

    base = routing.search_parameters

    def parameters(time_limit_s: float, solution_limit: int | None) -> object:
        params = base(time_limit_s, solution_limit)
        edit(params)
        return params

    routing.search_parameters = parameters  # this script's process only
    try:
        return OrToolsSolver().solve(
            problem, objective="makespan", time_limit_s=limit_s, solution_limit=None
        )
    finally:
        routing.search_parameters = base


def solve_until_flat(
    problem: RoutingProblem, limit_s: float, coefficient: float, solutions: int
) -> list[list[int]]:
    """rgx's OR-Tools model, stopped by OR-Tools' improvement limit (or ``limit_s``)."""

    def edit(params: Any) -> None:
        params.improvement_limit_parameters.improvement_rate_coefficient = coefficient
        params.improvement_limit_parameters.improvement_rate_solutions_distance = solutions

    return solve_with(problem, limit_s, edit)


def solve_with_first_solution(
    problem: RoutingProblem, limit_s: float, strategy: str
) -> list[list[int]]:
    """rgx's OR-Tools model with another first-solution strategy (an OR-Tools
    ``FirstSolutionStrategy`` name), then the same guided local search, for ``limit_s``."""
    from ortools.constraint_solver import routing_enums_pb2

    value = getattr(routing_enums_pb2.FirstSolutionStrategy, strategy)

    def edit(params: Any) -> None:
        params.first_solution_strategy = value

    return solve_with(problem, limit_s, edit)


def evaluate(problem: RoutingProblem, seqs: list[list[int]]) -> tuple[float, float]:
    covered = sorted(j for s in seqs for j in s)
    if covered != list(range(problem.n_regions)):
        return float("inf"), float("inf")
    costs = [problem.route_cost(v, s) for v, s in enumerate(seqs)]
    return max(costs, default=0.0), float(sum(costs))


def problems(names: list[str], robots: int, shares: list[float]) -> list[dict]:
    settings = PlannerSettings()
    out = []
    for name in names:
        truth, poses = resolve_map(name)
        team = np.asarray(team_start_poses(truth, poses, robots))[:, :2]
        for share in shares:
            known = partially_explored(
                truth, team, share, range_m=settings.sensor_range_m,
                robot_radius_m=settings.robot_radius_m,
            )  # fmt: skip
            p = plan(known, team, rng=np.random.default_rng(0), settings=settings)
            out.append({"map": name, "explored": share, "problem": p.problem})
            print(
                f"... {name} {share:.0%}: {p.problem.n_regions} regions, {robots} robots",
                file=sys.stderr,
                flush=True,
            )
    return out


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--maps", default="warehouse,hospital")
    ap.add_argument("--robots", type=int, default=16)
    ap.add_argument("--explored", default="0.3,0.5,0.7")
    ap.add_argument("--budgets-ms", default="10,25,50,100,250,1000")
    ap.add_argument("--out", type=Path, default=None, help="write the rows as JSON here")
    ap.add_argument(
        "--stop-rate",
        default=None,
        help="COEF,SOLUTIONS: also run OR-Tools stopped by its improvement limit",
    )
    ap.add_argument(
        "--first-solution",
        default="",
        help="comma-separated OR-Tools FirstSolutionStrategy names: also run rgx's model "
        "starting from each (for example LOCAL_CHEAPEST_COST_INSERTION)",
    )
    ap.add_argument("--no-lkh", action="store_true", help="leave LKH-3 (elkai) out")
    ap.add_argument(
        "--searches",
        default="",
        help="comma-separated route searches of rgx's center (descent, compiled, guided): "
        "also run each as the benchmark does, without a clock, ended by its local optimum "
        "or its stall stop (20 solutions); budget 'inf' in the table",
    )
    args = ap.parse_args()
    searches = [v for v in args.searches.split(",") if v]
    strategies = [v for v in args.first_solution.split(",") if v]
    budgets = [float(v) for v in args.budgets_ms.split(",")]
    cases = problems(
        args.maps.split(","), args.robots, [float(v) for v in args.explored.split(",")]
    )
    rows = []
    ortools = OrToolsSolver()
    for case in cases:
        problem: RoutingProblem = case["problem"]
        for search in searches:
            solver = OrToolsSolver(stall_solutions=20, search=search)  # type: ignore[arg-type]
            t0 = time.perf_counter()
            seqs = solver.solve(
                problem, objective="makespan", time_limit_s=float("inf"), solution_limit=None
            )
            took = time.perf_counter() - t0
            rows.append({**case, "solver": f"ortools {search}", "budget_ms": float("inf"),
                         "ms": 1000 * took, "result": evaluate(problem, seqs)})  # fmt: skip
        for ms in budgets:
            t0 = time.perf_counter()
            seqs = ortools.solve(
                problem, objective="makespan", time_limit_s=ms / 1000, solution_limit=None
            )
            took = time.perf_counter() - t0
            rows.append({**case, "solver": "ortools", "budget_ms": ms, "ms": 1000 * took,
                         "result": evaluate(problem, seqs)})  # fmt: skip
            if args.stop_rate:
                coef, dist = args.stop_rate.split(",")
                t0 = time.perf_counter()
                seqs = solve_until_flat(problem, ms / 1000, float(coef), int(dist))
                took = time.perf_counter() - t0
                rows.append({**case, "solver": "ortools-stop", "budget_ms": ms,
                             "ms": 1000 * took, "result": evaluate(problem, seqs)})  # fmt: skip
            for strategy in strategies:
                t0 = time.perf_counter()
                seqs = solve_with_first_solution(problem, ms / 1000, strategy)
                took = time.perf_counter() - t0
                rows.append({**case, "solver": f"ortools {strategy.lower()}", "budget_ms": ms,
                             "ms": 1000 * took, "result": evaluate(problem, seqs)})  # fmt: skip
            if args.no_lkh:
                continue
            seqs, took = solve_lkh(problem, ms / 1000)
            rows.append({**case, "solver": "lkh", "budget_ms": ms, "ms": 1000 * took,
                         "result": evaluate(problem, seqs)})  # fmt: skip
    print(table(rows))
    if args.out is not None:
        keep = [{k: v for k, v in r.items() if k != "problem"} for r in rows]
        args.out.write_text(json.dumps(keep, indent=1) + "\n")
    return 0


def table(rows: list[dict]) -> str:
    best: dict[tuple[str, float], float] = {}
    for r in rows:
        key = (r["map"], r["explored"])
        best[key] = min(best.get(key, float("inf")), r["result"][0])
    out = [
        "| map | explored | regions | solver | budget ms | solve ms | makespan m | total m "
        "| makespan gap % |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        makespan, total = r["result"]
        gap = 100 * (makespan / best[(r["map"], r["explored"])] - 1)
        out.append(
            f"| {r['map']} | {r['explored']:.0%} | {r['problem'].n_regions} | {r['solver']} | "
            f"{r['budget_ms']:.0f} | {r['ms']:.0f} | {makespan:.1f} | {total:.1f} | {gap:.1f} |"
        )
    return "\n".join(out)


if __name__ == "__main__":
    raise SystemExit(main())
