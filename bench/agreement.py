"""Does the benchmark mode reproduce the live team? Same map, team, method and seed, run
three ways, side by side:

- **live**: ``rgx team`` (router, simulator, center and clients as separate processes over
  Zenoh) at ``--speed``; its AET is the first time its team map held the coverage goal of
  the observable area, its ADT the mean distance driven until then (from the trajectories);
- **bench, live-like**: :func:`rgx.evaluation.simrun.live_like`: plan time charged at the
  live team's effective speed, the live map and pose rates, the live solver time limits;
- **bench, default**: ``rgx bench``'s settings (plan time charged 1:1, solution budget).

    python bench/agreement.py --maps grid,campus --robots 2,4 --seeds 0,1,2 --speed 10 \
        --out results/agreement

Live runs are sequential, and nothing else should run meanwhile: the live team is real
time, and a busy machine slows its planners and its simulator.
"""

from __future__ import annotations

import argparse
import asyncio
import itertools
import json
import math
import statistics
import sys
from pathlib import Path

from rgx.evaluation.records import RunRecord
from rgx.evaluation.simrun import RunSpec, TeamRun, live_like, make_arena
from rgx.team import TeamOptions, run_team


def distance_until(trajectory: list[list[float]], t_end: float) -> float:
    """Path length of (t, x, y) samples up to simulated time ``t_end``."""
    total = 0.0
    for (_, x0, y0), (t1, x1, y1) in itertools.pairwise(trajectory):
        if t1 > t_end:
            break
        total += math.hypot(x1 - x0, y1 - y0)
    return total


def live_run(name: str, robots: int, seed: int, method: str, speed: float, out: Path) -> dict:
    opts = TeamOptions(
        map_name=name, robots=robots, time_scale=speed, seed=seed, out=out, progress=False,
        method=method,  # type: ignore[arg-type]
    )  # fmt: skip
    report = asyncio.run(run_team(opts))
    m = report.metrics
    t99 = m["time_to_coverage_s"]["0.99"]  # type: ignore[index]
    row = {"outcome": report.outcome, "aet_s": t99, "adt_m": None}
    if t99 is not None:
        trajectories = json.loads((out / "trajectories.json").read_text())
        start = m["started_at_s"] or 0.0
        row["adt_m"] = statistics.fmean(
            distance_until(tr, start + t99) for tr in trajectories.values()
        )
    return row


def bench_run(spec: RunSpec) -> RunRecord:
    return TeamRun(spec, make_arena(spec)).run().record


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--maps", default="grid,campus")
    ap.add_argument("--robots", default="2,4")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--method", default="rgx")
    ap.add_argument("--speed", type=float, default=10.0)
    ap.add_argument("--out", type=Path, required=True, help="folder for the runs (must not exist)")
    args = ap.parse_args()
    if args.out.exists():
        ap.error(f"{args.out} exists")
    args.out.mkdir(parents=True)
    rows = []
    for name in args.maps.split(","):
        for k in (int(v) for v in args.robots.split(",")):
            for seed in (int(v) for v in args.seeds.split(",")):
                base = RunSpec(method=args.method, map_name=name, robots=k, seed=seed)
                print(f"... {name} {k} robots seed {seed}", file=sys.stderr, flush=True)
                live = live_run(
                    name, k, seed, args.method, args.speed, args.out / f"{name}-{k}r-s{seed}"
                )
                like = bench_run(live_like(base, args.speed))
                default = bench_run(base)
                rows.append((name, k, seed, live, like, default))
    text = table(rows, args.speed, args.method)
    print(text)
    (args.out / "summary.md").write_text(text + "\n")
    return 0


def _f(x: float | None, digits: int = 0) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def _ratio(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None or b == 0 else a / b


def table(rows: list, speed: float, method: str) -> str:
    out = [
        f"Live `rgx team --speed {speed:g} --method {method}` against the benchmark mode; "
        "AET = simulated s to 99% of the observable area, ADT = mean m per robot until then.",
        "",
        "| map | robots | seed | live AET | live-like AET | default AET | live / live-like "
        "| live / default | live ADT | live-like ADT | default ADT |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    r_like, r_default = [], []
    for name, k, seed, live, like, default in rows:
        a, b = _ratio(live["aet_s"], like.aet_s), _ratio(live["aet_s"], default.aet_s)
        if a is not None:
            r_like.append(a)
        if b is not None:
            r_default.append(b)
        out.append(
            f"| {name} | {k} | {seed} | {_f(live['aet_s'])} | {_f(like.aet_s)} | "
            f"{_f(default.aet_s)} | {_f(a, 2)} | {_f(b, 2)} | {_f(live['adt_m'])} | "
            f"{_f(like.adt_m)} | {_f(default.adt_m)} |"
        )

    def geo(v: list[float]) -> str:
        return f"{math.exp(statistics.fmean(math.log(x) for x in v)):.2f}" if v else "-"

    out += [
        "",
        f"Geometric mean of live / live-like AET: {geo(r_like)} over {len(r_like)} runs; "
        f"live / default: {geo(r_default)} over {len(r_default)} runs.",
    ]
    return "\n".join(out)


if __name__ == "__main__":
    raise SystemExit(main())
