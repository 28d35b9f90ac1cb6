"""Profile benchmark-mode runs: where one run's wall time goes.

    python bench/profile_runs.py --maps grid --robots 4 --methods rgx --top 30 \
        --out bench/results/profile-grid-4r-rgx.txt

Each run is one :class:`rgx.evaluation.simrun.TeamRun` with plan time ignored, under
cProfile, in this process; the arena (lower bound, observable area) is built outside the
profile, as ``rgx bench`` builds it once per map and team size. Prints, per run, the
simulated seconds per wall-second (with the profiler's own overhead, so a lower figure
than an unprofiled run) and the functions with the most cumulative and internal time;
``--aggregate`` sums one profile over all the runs instead.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import sys
import time
from pathlib import Path

from cases import add_case_options, cases


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    add_case_options(ap, maps="grid", robots="4", methods="rgx")
    ap.add_argument(
        "--time-cap", type=float, default=3600.0, help="simulated seconds a run may last"
    )
    ap.add_argument("--top", type=int, default=25)
    ap.add_argument("--out", type=Path, help="also write the report to this file")
    ap.add_argument(
        "--aggregate", action="store_true", help="one profile over all the runs (as well)"
    )
    args = ap.parse_args()

    from rgx.evaluation.simrun import TeamRun

    text = io.StringIO()
    total = cProfile.Profile()
    command = "python bench/profile_runs.py " + " ".join(sys.argv[1:])
    print(f"# {command}\n", file=text)
    for spec, arena in cases(args, time_cap_s=args.time_cap):
        run = TeamRun(spec, arena)
        prof = total if args.aggregate else cProfile.Profile()
        t0 = time.perf_counter()
        prof.enable()
        result = run.run()
        prof.disable()
        wall = time.perf_counter() - t0
        rec = result.record
        print(
            f"## {spec.label}: {rec.outcome}, {rec.sim_time_s:.1f} simulated s in "
            f"{wall:.2f} s ({rec.sim_time_s / wall:.1f}x real time, profiled); "
            f"AET {rec.aet_s}, {rec.center_plans} center and {rec.client_plans} "
            "client plans\n",
            file=text,
        )
        if not args.aggregate:
            _print_stats(prof, args.top, text)
    if args.aggregate:
        print("## All the runs together\n", file=text)
        _print_stats(total, args.top, text)
    report = text.getvalue()
    print(report)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(report, encoding="utf-8")
    return 0


def _print_stats(prof: cProfile.Profile, top: int, text: io.StringIO) -> None:
    for order in ("cumulative", "tottime"):
        buf = io.StringIO()
        stats = pstats.Stats(prof, stream=buf)
        stats.strip_dirs().sort_stats(order).print_stats(top)
        body = buf.getvalue()
        start = body.find("   ncalls")
        print(f"### by {order}\n\n```\n{body[start:].rstrip()}\n```\n", file=text)


if __name__ == "__main__":
    sys.exit(main())
