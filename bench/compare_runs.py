"""Compare two benchmarks run for run: are the results the same, and how fast was each?

    python bench/compare_runs.py OLD_FOLDER NEW_FOLDER

Runs are matched by method, map, team size, seed and compute-time mode. For each pair
the outcome, AET, ADT, AOR, coverage, plan counts and the coverage curve are compared
exactly (a speed-up must not change what a run computes); every difference is listed.
Then the speed of each side: simulated seconds per wall-second of every run (the
record's ``sim_time_s / wall_time_s``, the run loop alone, without building the arena),
as the median per method and over all runs, and the ratio new / old run for run.
Exit status 1 when any result differs, 0 otherwise.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

from rgx.evaluation.records import RunRecord
from rgx.evaluation.report import read_jsonl

FIELDS = ("outcome", "aet_s", "adt_m", "aor", "coverage", "center_plans", "client_plans", "curve")


def key(r: RunRecord) -> tuple[str, str, int, int, str]:
    return (r.method, r.map, r.robots, r.seed, r.compute_time)


def rate(r: RunRecord) -> float:
    return r.sim_time_s / r.wall_time_s if r.wall_time_s > 0 else float("nan")


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("old", type=Path)
    ap.add_argument("new", type=Path)
    ap.add_argument("--rates", action="store_true", help="print every run's rates")
    args = ap.parse_args()
    old = {key(r): r for r in read_jsonl(args.old)}
    new = {key(r): r for r in read_jsonl(args.new)}
    common = sorted(old.keys() & new.keys())
    only = sorted(old.keys() ^ new.keys())
    differ = 0
    for k in common:
        a, b = old[k], new[k]
        diffs = [f for f in FIELDS if getattr(a, f) != getattr(b, f)]
        if diffs:
            differ += 1
            detail = ", ".join(
                f"{f} {getattr(a, f)!r} -> {getattr(b, f)!r}" for f in diffs if f != "curve"
            )
            if "curve" in diffs:
                detail += (", curve differs" if detail else "curve differs") + (
                    f" ({len(a.curve)} and {len(b.curve)} samples)"
                )
            print(f"DIFFERENT {' '.join(map(str, k))}: {detail}")
    print(f"{len(common)} runs in both, {differ} with different results, {len(only)} in one only")
    if args.rates:
        for k in common:
            a, b = old[k], new[k]
            print(
                f"{' '.join(map(str, k))}: {rate(a):.1f} -> {rate(b):.1f} sim s per wall s "
                f"({rate(b) / rate(a):.2f}x)"
            )
    methods = sorted({k[0] for k in common})
    print("\n| method | runs | old sim s / wall s, median | new | new / old, median run |")
    print("|---|---|---|---|---|")
    for m in [*methods, "all"]:
        ks = [k for k in common if m in ("all", k[0])]
        if not ks:
            continue
        ro = [rate(old[k]) for k in ks]
        rn = [rate(new[k]) for k in ks]
        ratio = [b / a for a, b in zip(ro, rn, strict=True)]
        print(
            f"| {m} | {len(ks)} | {statistics.median(ro):.1f} ({min(ro):.1f}-{max(ro):.1f}) | "
            f"{statistics.median(rn):.1f} ({min(rn):.1f}-{max(rn):.1f}) | "
            f"{statistics.median(ratio):.2f} |"
        )
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
