"""What failures cost the team: exploration time with and without a fault, how fast the
center notices a dead or hung client, and how much garbage the team survives.

Every case is a live ``rgx team`` (router, simulator, center and clients as separate
processes over Zenoh), run one after the other, with the same map, team and seeds:

- ``none``: no fault (the reference);
- ``kill:r2@T`` (SIGKILL), ``stop:r2@T`` (SIGSTOP, a hung process), ``restart:center@T+10``
  and ``kill:center@T`` (the clients finish alone);
- ``rogue H``: a rogue session (``rgx rogue``) publishes H invalid messages per second on
  every key in turn, and floods ``pose/r1`` with as many again.

    python bench/faults.py --map grid --robots 3 --seeds 0,1,2 --speed 10 \
        --rogue-hz 200,2000 --out results/faults

The report (``faults.md`` and ``faults.json`` in ``--out``) gives each case's AET as a
ratio to the no-fault run of the same seed, measured in the same invocation. Nothing else
should run meanwhile: the team is real time.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import signal
import statistics
import sys
from pathlib import Path
from typing import Any

from rgx.team import Fault, TeamOptions, free_port, run_team


async def one_run(
    opts: TeamOptions, rogue_hz: float, robots: list[str]
) -> tuple[dict[str, Any], dict[str, Any] | None]:
    rogue = None
    if rogue_hz > 0:
        rogue = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "rgx", "rogue", "--connect", str(opts.router),
            "--robots", ",".join(robots), "--hz", str(rogue_hz), "--flood-key", "pose/r1",
            "--flood-hz", str(rogue_hz), "--log-level", "ERROR",
            stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.DEVNULL,
        )  # fmt: skip
    try:
        report = await run_team(opts)
    finally:
        sent = None
        if rogue is not None:
            if rogue.returncode is None:
                rogue.send_signal(signal.SIGINT)
            out, _ = await rogue.communicate()
            lines = out.decode().strip().splitlines()
            sent = json.loads(lines[-1]) if lines else None
    return report.metrics, sent


def geo(values: list[float]) -> float | None:
    return math.exp(statistics.fmean(math.log(v) for v in values)) if values else None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--map", default="grid")
    ap.add_argument("--robots", type=int, default=3)
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--speed", type=float, default=10.0)
    ap.add_argument("--at", type=float, default=30.0, help="Simulated s of every fault.")
    ap.add_argument("--rogue-hz", default="200,2000")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    if args.out.exists():
        print(f"{args.out} exists; choose another --out", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True)
    seeds = [int(s) for s in args.seeds.split(",")]
    robots = [f"r{i + 1}" for i in range(args.robots)]
    at = f"{args.at:g}"
    faults = (f"kill:r2@{at}", f"stop:r2@{at}", f"restart:center@{at}+10", f"kill:center@{at}")
    cases: list[tuple[str, tuple[Fault, ...], float]] = [("none", (), 0.0)]
    cases += [(text, (Fault.parse(text),), 0.0) for text in faults]
    cases += [(f"rogue {h:g}/s", (), h) for h in (float(x) for x in args.rogue_hz.split(",") if x)]
    rows: list[dict[str, Any]] = []
    for seed in seeds:
        for name, plan, hz in cases:
            folder = (
                args.out / f"{name.replace(':', '_').replace('/', '_').replace(' ', '_')}-s{seed}"
            )
            opts = TeamOptions(
                map_name=args.map, robots=args.robots, time_scale=args.speed, seed=seed,
                out=folder, progress=False, faults=plan, timeout_s=600.0,
                router=f"tcp/127.0.0.1:{free_port()}",
            )  # fmt: skip
            m, sent = asyncio.run(one_run(opts, hz, robots))
            row: dict[str, Any] = {
                "case": name, "seed": seed, "outcome": m["outcome"],
                "aet_s": m["exploration_time_s"], "share": m["explored_share_of_observable"],
                "faults": m["faults"], "dropped": sum(m["dropped_messages"].values()),
                "rogue": sent, "folder": str(folder),
            }  # fmt: skip
            rows.append(row)
            print(json.dumps({k: v for k, v in row.items() if k != "faults"}), flush=True)
    (args.out / "faults.json").write_text(json.dumps(rows, indent=1))
    (args.out / "faults.md").write_text(report(rows, args, cases))
    print((args.out / "faults.md").read_text())
    return 0


def report(rows: list[dict[str, Any]], args: argparse.Namespace, cases: list[Any]) -> str:
    ref = {r["seed"]: r["aet_s"] for r in rows if r["case"] == "none"}
    cmd = "python bench/faults.py " + " ".join(sys.argv[1:])
    lines = [
        f"# Faults: {args.map}, {args.robots} robots, speed {args.speed:g}, seeds {args.seeds}",
        "",
        f"Command: `{cmd}` (host {os.uname().nodename}, {os.cpu_count()} cores)",
        "",
        "| case | completed | AET s (per seed) | AET / no fault (geo-mean) | noticed after s |",
        "|---|---|---|---|---|",
    ]
    for name, _, _ in cases:
        mine = [r for r in rows if r["case"] == name]
        done = sum(r["outcome"] == "complete" for r in mine)
        aets = [r["aet_s"] for r in mine]
        ratios = [r["aet_s"] / ref[r["seed"]] for r in mine if r["aet_s"] and ref.get(r["seed"])]
        noticed = []
        for r in mine:
            for ev in r["faults"]:
                key = "center_noticed_after_s" if "client" in ev["target"] else "token_gone_after_s"
                if ev["event"] in ("kill", "stop", "restart") and key in ev:
                    noticed.append(ev[key])
        g = geo(ratios)
        per_seed = ", ".join(f"{a:.0f}" if a else "-" for a in aets)
        ratio = f"{g:.2f}" if g is not None else "-"
        seen = ", ".join(f"{n:.3f}" for n in noticed) or "-"
        lines.append(f"| {name} | {done}/{len(mine)} | {per_seed} | {ratio} | {seen} |")
    rogue = [r for r in rows if r["rogue"]]
    if rogue:
        head = "| rogue case | seed | sent | per s | dropped by the team's monitor | completed |"
        lines += ["", head, "|---|---|---|---|---|---|"]
        for r in rogue:
            s = r["rogue"]
            lines.append(
                f"| {r['case']} | {r['seed']} | {s.get('sent', '?')} | "
                f"{s.get('rate_hz', 0):.0f} | {r['dropped']} | {r['outcome']} |"
            )
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
