"""How much of a benchmark run is the routing search: the ceiling on speed-ups that leave
every run's result as it is.

    python bench/solver_share.py --maps empty,grid,random,campus --robots 1,2,4 \
        --methods rgx,ctr,mtsp,gre

Each run is one :class:`rgx.evaluation.simrun.TeamRun` with plan time ignored, in this
process and without a profiler, timed whole and inside OR-Tools' search
(:meth:`rgx.algo.routing.OrToolsSolver.solve`). Per run it prints simulated seconds per
wall-second as it is, and as it would be if everything but the search took no time at all
(the search unchanged: a run's routes, and so its result, depend on every step of it).
The median of that second figure bounds what any speed-up that keeps the results can
reach. ``--solutions`` runs with another search budget (``RunSpec.solver_solutions``),
which changes the results. ``--repeats`` also counts, per run, the routing problems that
came more than once (same costs, robots and budget): the search a cache of solved problems
could skip without changing a result.
"""

from __future__ import annotations

import argparse
import hashlib
import statistics
import sys
import time
from pathlib import Path

from cases import add_case_options, cases


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    add_case_options(ap)
    ap.add_argument("--solutions", type=int, default=None, help="routing search budget")
    ap.add_argument("--out", type=Path, help="also write the report to this file")
    ap.add_argument(
        "--repeats", action="store_true", help="count routing problems that came before"
    )
    args = ap.parse_args()

    from rgx.algo import routing
    from rgx.evaluation.simrun import TeamRun

    spent = [0.0]
    seen: set[str] = set()
    repeated = [0, 0.0]  # solves of a problem seen before in the run, and their time
    solves = [0]
    solve = routing.OrToolsSolver.solve

    def timed(self, problem, **kw):  # type: ignore[no-untyped-def]
        key = _problem_key(problem, kw) if args.repeats else ""
        t = time.perf_counter()
        try:
            return solve(self, problem, **kw)
        finally:
            took = time.perf_counter() - t
            spent[0] += took
            solves[0] += 1
            if args.repeats:
                if key in seen:
                    repeated[0] += 1
                    repeated[1] += took
                seen.add(key)

    routing.OrToolsSolver.solve = timed  # type: ignore[method-assign]

    lines = ["# python bench/solver_share.py " + " ".join(sys.argv[1:]), ""]
    lines += [
        "| run | simulated s | wall s | in OR-Tools | x real time | x with the rest twice as fast "
        "| x without the rest | solves | repeated (their s) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    speed: dict[str, list[float]] = {}
    ceiling: dict[str, list[float]] = {}
    halved: dict[str, list[float]] = {}
    extra = {} if args.solutions is None else {"solver_solutions": args.solutions}
    for spec, arena in cases(args, **extra):
        run = TeamRun(spec, arena)
        spent[0] = 0.0
        seen.clear()
        repeated[:] = [0, 0.0]
        solves[0] = 0
        t0 = time.perf_counter()
        rec = run.run().record
        wall = time.perf_counter() - t0
        x = rec.sim_time_s / wall
        bound = rec.sim_time_s / spent[0] if spent[0] > 0 else float("inf")
        half = rec.sim_time_s / (spent[0] + (wall - spent[0]) / 2)
        speed.setdefault(spec.method, []).append(x)
        halved.setdefault(spec.method, []).append(half)
        ceiling.setdefault(spec.method, []).append(bound)
        lines.append(
            f"| {spec.label} | {rec.sim_time_s:.0f} | {wall:.2f} | "
            f"{spent[0] / wall:.0%} | {x:.1f} | {half:.1f} | {bound:.1f} | {solves[0]} | "
            + (f"{repeated[0]} ({repeated[1]:.2f}) |" if args.repeats else "- |")
        )
        print(lines[-1], flush=True)
    every = [v for vs in speed.values() for v in vs]
    halves = [v for vs in halved.values() for v in vs]
    bounds = [v for vs in ceiling.values() for v in vs]
    lines += [
        "",
        "| method | median x real time | the rest twice as fast | without the rest |",
        "|---|---|---|---|",
    ]
    for method in speed:
        lines.append(
            f"| {method} | {statistics.median(speed[method]):.1f} | "
            f"{statistics.median(halved[method]):.1f} | {statistics.median(ceiling[method]):.1f} |"
        )
    lines.append(
        f"| all {len(every)} | {statistics.median(every):.1f} | {statistics.median(halves):.1f} "
        f"| {statistics.median(bounds):.1f} |"
    )
    report = "\n".join(lines) + "\n"
    print(report)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(report, encoding="utf-8")
    return 0


def _problem_key(problem, kw) -> str:  # type: ignore[no-untyped-def]
    """A digest of everything a solve depends on: the costs, the budget, the objective."""
    h = hashlib.sha1()
    for a in (problem.region_cost_m, problem.start_cost_m, problem.end_cost_m):
        h.update(repr(a.shape).encode())
        h.update(a.tobytes())
    weight = None if problem.weight is None else problem.weight.tobytes()
    h.update(repr((problem.idle_cost_m, weight, problem.weight_total, sorted(kw.items()))).encode())
    return h.hexdigest()


if __name__ == "__main__":
    sys.exit(main())
