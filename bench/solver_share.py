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
which changes the results.
"""

from __future__ import annotations

import argparse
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
    args = ap.parse_args()

    from rgx.algo import routing
    from rgx.evaluation.simrun import TeamRun

    spent = [0.0]
    solve = routing.OrToolsSolver.solve

    def timed(self, *a, **kw):  # type: ignore[no-untyped-def]
        t = time.perf_counter()
        try:
            return solve(self, *a, **kw)
        finally:
            spent[0] += time.perf_counter() - t

    routing.OrToolsSolver.solve = timed  # type: ignore[method-assign]

    lines = ["# python bench/solver_share.py " + " ".join(sys.argv[1:]), ""]
    lines += [
        "| run | simulated s | wall s | in OR-Tools | x real time | x with the rest twice as fast "
        "| x without the rest |",
        "|---|---|---|---|---|---|---|",
    ]
    speed: dict[str, list[float]] = {}
    ceiling: dict[str, list[float]] = {}
    halved: dict[str, list[float]] = {}
    extra = {} if args.solutions is None else {"solver_solutions": args.solutions}
    for spec, arena in cases(args, **extra):
        run = TeamRun(spec, arena)
        spent[0] = 0.0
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
            f"{spent[0] / wall:.0%} | {x:.1f} | {half:.1f} | {bound:.1f} |"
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


if __name__ == "__main__":
    sys.exit(main())
