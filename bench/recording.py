"""What recording costs: exploration time and CPU of a live team with and without
``--record`` (and ``--live``), the file size per minute of exploration, and the time
``rgx render`` takes to animate the recording.

Every case is a live ``rgx team`` (router, simulator, center and clients as separate
processes over Zenoh). For each seed the plain run and the recorded run go back to back,
so the ratios compare runs made under the same load:

    python bench/recording.py --map grid --robots 3 --seeds 0,1,2 --speed 10 --out results/recording

The same is done in the benchmark mode (``rgx bench --record``): a simulated-clock run with
compute time ignored is a pure function of its seed, so with and without a recording it
must give the same AET exactly, and the ratio of their wall times is the recorder's cost.

The report (``recording.md`` and ``recording.json`` in ``--out``) gives, per seed, the
recorded run's AET and CPU time as ratios to the plain run of the same seed, the file's
size, and the render times of a GIF and an MP4. CPU time is the team process's own (where
the recorder runs) plus every node process's; the nodes do the same work either way, so
their share shows the noise.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import statistics
import time
from pathlib import Path
from typing import Any

from rgx.team import TeamOptions, run_team


def geo_mean(values: list[float]) -> float:
    return math.exp(statistics.fmean(math.log(v) for v in values)) if values else math.nan


def render_time(recording: Path, out: Path) -> dict[str, Any]:
    from rgx.recording.video import render_recording

    t0 = time.perf_counter()
    stats = render_recording(recording, out)
    return {
        "seconds": time.perf_counter() - t0,
        "frames": stats.frames,
        "size": f"{stats.width}x{stats.height}",
        "bytes": out.stat().st_size,
    }


def bench_mode(map_name: str, robots: int, seed: int, folder: Path) -> dict[str, Any]:
    from rgx.evaluation.simrun import RunSpec, make_arena, run_once

    spec = RunSpec(map_name=map_name, robots=robots, seed=seed, compute_time="ignored")
    arena = make_arena(spec)
    t0 = time.perf_counter()
    plain = run_once(spec, arena).record
    t1 = time.perf_counter()
    path = folder / f"bench-s{seed}.mcap"
    recorded = run_once(spec, arena, record=path).record
    t2 = time.perf_counter()
    return {
        "aet_plain_s": plain.aet_s,
        "aet_recorded_s": recorded.aet_s,
        "wall_plain_s": t1 - t0,
        "wall_recorded_s": t2 - t1,
        "bytes": path.stat().st_size,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--map", default="grid")
    ap.add_argument("--robots", type=int, default=3)
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--speed", type=float, default=10.0)
    ap.add_argument("--live", action="store_true", help="Also serve the recorded runs live.")
    ap.add_argument("--out", type=Path, default=Path("results/recording"))
    args = ap.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    args.out.mkdir(parents=True, exist_ok=False)
    rows: list[dict[str, Any]] = []
    for seed in seeds:
        pair: dict[str, dict[str, Any]] = {}
        for case in ("plain", "recorded"):
            rec = args.out / f"s{seed}.mcap" if case == "recorded" else None
            opts = TeamOptions(
                map_name=args.map,
                robots=args.robots,
                time_scale=args.speed,
                seed=seed,
                out=args.out / f"s{seed}-{case}",
                progress=False,
                log_level="WARNING",
                record=rec,
                live=("127.0.0.1", 0) if rec is not None and args.live else None,
            )
            m = asyncio.run(run_team(opts)).metrics
            pair[case] = m
            print(f"seed {seed} {case}: {m['outcome']} AET {m['exploration_time_s']} s, "
                  f"cpu {m['cpu_s']}", flush=True)  # fmt: skip
        plain, recorded = pair["plain"], pair["recorded"]
        info = recorded["recording"]
        minutes = (recorded["exploration_time_s"] or math.nan) / 60
        row = {
            "seed": seed,
            "complete": plain["outcome"] == recorded["outcome"] == "complete",
            "aet_plain_s": plain["exploration_time_s"],
            "aet_recorded_s": recorded["exploration_time_s"],
            "cpu_plain_s": plain["cpu_s"],
            "cpu_recorded_s": recorded["cpu_s"],
            "bytes": info["bytes"],
            "messages": sum(info["messages"].values()),
            "mb_per_min": info["bytes"] / 1e6 / minutes,
            "gif": render_time(args.out / f"s{seed}.mcap", args.out / f"s{seed}.gif"),
            "mp4": render_time(args.out / f"s{seed}.mcap", args.out / f"s{seed}.mp4"),
            "bench_mode": bench_mode(args.map, args.robots, seed, args.out),
        }
        rows.append(row)
    (args.out / "recording.json").write_text(json.dumps(rows, indent=1))

    def ratio(row: dict[str, Any], a: str, b: str) -> float:
        return float(row[b]) / float(row[a])

    lines = [
        f"# Recording overhead: {args.map}, {args.robots} robots, speed {args.speed:g}x",
        "",
        "| seed | AET plain s | AET recorded s | AET ratio | team CPU s plain / rec | "
        "node CPU s plain / rec | file MB | MB per min explored | GIF render s (frames) | "
        "MP4 render s |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        cp, cr = r["cpu_plain_s"], r["cpu_recorded_s"]
        lines.append(
            f"| {r['seed']} | {r['aet_plain_s']:.0f} | {r['aet_recorded_s']:.0f} | "
            f"{ratio(r, 'aet_plain_s', 'aet_recorded_s'):.2f} | {cp['team']:.1f} / "
            f"{cr['team']:.1f} | {cp['nodes']:.1f} / {cr['nodes']:.1f} | "
            f"{r['bytes'] / 1e6:.2f} | {r['mb_per_min']:.2f} | "
            f"{r['gif']['seconds']:.1f} ({r['gif']['frames']}) | {r['mp4']['seconds']:.1f} |"
        )
    aet = geo_mean([ratio(r, "aet_plain_s", "aet_recorded_s") for r in rows])
    team_cpu = geo_mean([r["cpu_recorded_s"]["team"] / r["cpu_plain_s"]["team"] for r in rows])
    all_cpu = geo_mean(
        [
            (r["cpu_recorded_s"]["team"] + r["cpu_recorded_s"]["nodes"])
            / (r["cpu_plain_s"]["team"] + r["cpu_plain_s"]["nodes"])
            for r in rows
        ]
    )
    lines += [
        "",
        f"Geometric means over {len(rows)} seeds: AET recorded / plain {aet:.2f}; team "
        f"process CPU {team_cpu:.2f}x; whole team CPU {all_cpu:.2f}x.",
        "",
        "Benchmark mode (simulated clock, compute time ignored), same seeds:",
        "",
        "| seed | AET plain s | AET recorded s | wall s plain / recorded | ratio | file MB |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        b = r["bench_mode"]
        lines.append(
            f"| {r['seed']} | {b['aet_plain_s']} | {b['aet_recorded_s']} | "
            f"{b['wall_plain_s']:.1f} / {b['wall_recorded_s']:.1f} | "
            f"{b['wall_recorded_s'] / b['wall_plain_s']:.2f} | {b['bytes'] / 1e6:.2f} |"
        )
    walls = geo_mean([r["bench_mode"]["wall_recorded_s"] / r["bench_mode"]["wall_plain_s"]
                      for r in rows])  # fmt: skip
    lines += ["", f"Benchmark-mode wall time with a recording: {walls:.2f}x (geometric mean)."]
    (args.out / "recording.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
