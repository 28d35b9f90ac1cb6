"""Run ``rgx team`` on maps x team sizes, one after the other, and tabulate the metrics.

    python bench/team.py --maps empty,grid,random,campus --robots 1,2,4 --speed 10 \
        --out results/bench-team

Every run is a real team (router, simulator, center and clients as separate processes);
runs are sequential so that they do not compete for the two cores.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--maps", default="empty,grid,random,campus")
    ap.add_argument("--robots", default="1,2,4")
    ap.add_argument("--speed", type=float, default=10.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--timeout-s", type=float, default=900.0, help="real seconds before a run is cut short"
    )
    ap.add_argument("--out", type=Path, required=True, help="folder for the runs (must not exist)")
    args = ap.parse_args()
    if args.out.exists():
        ap.error(f"{args.out} exists")
    args.out.mkdir(parents=True)
    rows = []
    for name in args.maps.split(","):
        for k in (int(v) for v in args.robots.split(",")):
            folder = args.out / f"{Path(name).stem}-{k}r"
            cmd = [
                sys.executable,
                "-m",
                "rgx",
                "team",
                "--map",
                name,
                "--robots",
                str(k),
                "--speed",
                str(args.speed),
                "--seed",
                str(args.seed),
                "--out",
                str(folder),
                "--no-progress",
                "--timeout-s",
                str(args.timeout_s),
            ]
            print("$", " ".join(cmd[1:]), file=sys.stderr, flush=True)
            subprocess.run(cmd, check=False)
            m = json.loads((folder / "metrics.json").read_text())
            rows.append((name, k, m))
    print(table(rows, args.speed))
    (args.out / "summary.md").write_text(table(rows, args.speed) + "\n")
    return 0


def _ms(d: dict | None, key: str) -> str:
    return f"{d[key]:.0f}" if d else "-"


def table(rows: list[tuple[str, int, dict]], speed: float) -> str:
    out = [
        f"rgx team at --speed {speed:g} (simulated s per real s); times in simulated seconds.",
        "",
        "| map | robots | outcome | explored % | AET s | ADT m | AOR | center plans "
        "| center plan ms median / max | client plan ms median / max | first motion s |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, k, m in rows:
        aet = m.get("exploration_time_s")
        aor = m.get("overlap_ratio")
        out.append(
            f"| {name} | {k} | {m['outcome']} | {100 * m['explored_share_of_observable']:.1f} | "
            f"{aet:.0f} | {m['mean_distance_m']:.0f} | {aor:.2f} | {m['center_plans']} | "
            f"{_ms(m['center_plan_ms'], 'median')} / {_ms(m['center_plan_ms'], 'max')} | "
            f"{_ms(m['client_plan_ms'], 'median')} / {_ms(m['client_plan_ms'], 'max')} | "
            f"{m['first_motion_after_s']:.1f} |"
            if aet is not None and aor is not None
            else f"| {name} | {k} | {m['outcome']} | "
            f"{100 * m['explored_share_of_observable']:.1f} | - | - | - | - | - | - | - |"
        )
    out += [
        "",
        "Bus bytes per robot per simulated second (every message the team's monitor "
        "receives; maps: the robots' maps and the merged map):",
        "",
        "| map | robots | simulated s | all B/robot/s | maps B/robot/s | maps/global B/robot/s |",
        "|---|---|---|---|---|---|",
    ]
    for name, k, m in rows:
        sim_s = m.get("sim_time_s") or 0.0
        per = max(1e-9, sim_s * k)
        msgs = m["messages"]
        total = sum(st["bytes"] for st in msgs.values())
        maps_b = msgs.get("maps", {}).get("bytes", 0)
        glob_b = msgs.get("maps/global", {}).get("bytes", 0)
        out.append(
            f"| {name} | {k} | {sim_s:.0f} | {total / per:.0f} | {maps_b / per:.0f} | "
            f"{glob_b / per:.0f} |"
        )
    # Message rates and sizes, from the last run with the largest team.
    top = max(r[1] for r in rows)
    name, k, m = [r for r in rows if r[1] == top][-1]
    wall = m.get("wall_time_s") or 1.0
    out += [
        "",
        f"Bus traffic of {name} with {k} robots ({wall:.0f} s of wall time):",
        "",
        "| key | messages | msg/s | mean bytes | kB/s |",
        "|---|---|---|---|---|",
    ]
    for key, st in m["messages"].items():
        n, b = st["messages"], st["bytes"]
        out.append(
            f"| {key} | {n} | {n / wall:.1f} | {b / max(1, n):.0f} | {b / wall / 1000:.1f} |"
        )
    return "\n".join(out)


if __name__ == "__main__":
    raise SystemExit(main())
