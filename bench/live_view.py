"""What a live viewer receives: bytes per second on every channel of ``rgx team --live``,
counted by Foxglove's own WebSocket client (``@foxglove/ws-protocol``, run with node)
subscribed to every channel the team advertises.

    python bench/live_view.py --map campus --robots 2 --speed 10 --seconds 15 --out results/live

Each case starts a whole local team with ``--live``, connects the client as soon as the
server listens, counts for ``--seconds`` of wall time, then stops the team (Ctrl-C, which
keeps its results). The report (``live_view.md`` and ``live_view.json`` in ``--out``)
gives, per case, kB per wall second and per simulated second, per channel and in all.
To compare two versions, run this script with each on ``PYTHONPATH`` one after the other:
the team is started with the same interpreter and environment as the script.

Needs node and npm; the client's packages are installed into ``bench/live_view`` on the
first run (``npm install``, versions pinned in its package-lock.json).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent / "live_view"


def ensure_client() -> None:
    if shutil.which("node") is None or shutil.which("npm") is None:
        raise SystemExit("bench/live_view.py needs node and npm (apt install nodejs npm)")
    if not (HERE / "node_modules" / "@foxglove" / "ws-protocol").is_dir():
        subprocess.run(["npm", "install", "--silent", "--no-audit"], cwd=HERE, check=True)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_listening(port: int, timeout_s: float, team: subprocess.Popen[bytes]) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if team.poll() is not None:
            raise SystemExit(
                f"rgx team ended before serving the live view (exit {team.returncode})"
            )
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.1)
    raise SystemExit(f"no live view on port {port} after {timeout_s:g} s")


def run_case(map_name: str, robots: int, speed: float, seconds: float, out: Path) -> dict[str, Any]:
    port = free_port()
    folder = out / f"{map_name}-{robots}r"
    cmd = [
        sys.executable, "-m", "rgx", "team", "--map", map_name, "--robots", str(robots),
        "--speed", f"{speed:g}", "--live", "--live-port", str(port), "--out", str(folder),
        "--no-progress", "--timeout-s", str(seconds + 600),
    ]  # fmt: skip
    log = (out / f"{map_name}-{robots}r.log").open("wb")
    # Started from the results folder: ``python -m`` puts its working directory first on
    # the path, and this one must not shadow the rgx on PYTHONPATH.
    team = subprocess.Popen(
        cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True, cwd=out
    )
    try:
        wait_listening(port, 300.0, team)
        client = subprocess.run(
            ["node", str(HERE / "client.mjs"), f"ws://127.0.0.1:{port}", f"{seconds:g}"],
            capture_output=True,
            text=True,
            timeout=seconds + 120,
            check=True,
        )
        counted = json.loads(client.stdout.strip().splitlines()[-1])
    finally:
        if team.poll() is None:
            os.killpg(team.pid, signal.SIGINT)
            try:
                team.wait(timeout=120)
            except subprocess.TimeoutExpired:
                os.killpg(team.pid, signal.SIGKILL)
                team.wait()
        log.close()
    wall = max(float(counted["wall_s"]), 1e-9)
    sim_t = counted["sim_t"]
    sim = float(sim_t[1] - sim_t[0]) if len(sim_t) == 2 else float("nan")
    topics = {
        t: {"messages": m, "bytes": b, "kB_per_s": b / wall / 1e3, "kB_per_sim_s": b / sim / 1e3}
        for t, (m, b) in sorted(counted["topics"].items())
    }
    total = sum(v["bytes"] for v in topics.values())
    return {
        "map": map_name,
        "robots": robots,
        "speed": speed,
        "wall_s": wall,
        "sim_s": sim,
        "bytes": total,
        "kB_per_s": total / wall / 1e3,
        "kB_per_sim_s": total / sim / 1e3 if sim > 0 else None,
        "topics": topics,
    }


def report(cases: list[dict[str, Any]]) -> str:
    lines = ["# Live view bytes (Foxglove ws-protocol client, every channel)", ""]
    lines += [
        "| map | robots | speed | wall s | sim s | kB/s | kB per sim s |",
        "|---|---|---|---|---|---|---|",
    ]
    for c in cases:
        per_sim = "-" if c["kB_per_sim_s"] is None else f"{c['kB_per_sim_s']:.1f}"
        lines.append(
            f"| {c['map']} | {c['robots']} | {c['speed']:g} | {c['wall_s']:.1f} | "
            f"{c['sim_s']:.1f} | {c['kB_per_s']:.1f} | {per_sim} |"
        )
    for c in cases:
        lines += ["", f"## {c['map']}, {c['robots']} robots: by channel", ""]
        lines += ["| channel | messages | kB | kB/s |", "|---|---|---|---|"]
        for t, v in sorted(c["topics"].items(), key=lambda kv: -kv[1]["bytes"]):
            lines.append(
                f"| {t} | {v['messages']} | {v['bytes'] / 1e3:.1f} | {v['kB_per_s']:.1f} |"
            )
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--map", default="campus", help="comma-separated maps")
    ap.add_argument("--robots", default="2", help="comma-separated team sizes")
    ap.add_argument("--speed", type=float, default=10.0)
    ap.add_argument("--seconds", type=float, default=15.0, help="wall seconds counted per case")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    ensure_client()
    args.out.mkdir(parents=True, exist_ok=False)
    cases = []
    for map_name in args.map.split(","):
        for n in args.robots.split(","):
            case = run_case(map_name, int(n), args.speed, args.seconds, args.out)
            cases.append(case)
            print(
                f"{map_name} {n}r: {case['kB_per_s']:.1f} kB/s over {case['wall_s']:.1f} s",
                flush=True,
            )
    (args.out / "live_view.json").write_text(json.dumps(cases, indent=1))
    text = report(cases)
    (args.out / "live_view.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
