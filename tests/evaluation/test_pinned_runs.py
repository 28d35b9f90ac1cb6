"""Benchmark runs pinned to their seeds: a speed-up must not change what a run computes.

The figures were made by the benchmark before it was made faster (``rgx bench --maps
empty,grid --compute-time ignored --trials 1``, December 2026) and every later version
must give them to the last bit. A change that deliberately changes what a run computes
(a fix of the method) updates them, and says so: rgx and ctr were updated by the
RegionGraph's cost model of issue 13 (travel distances between touching regions,
workloads of the observable unknown, no robot left empty, local goals done when their
observable part is known, a local replan every 1.5 s; was rgx 82.0 s and 70.4 m, ctr
86.0 s); rgx again by its center's compiled routing descent (session 20; was 80.0 s,
79.5 m: one run of one seed; the paired 10-map comparison is in
``bench/results/2026-12-24-session20.md``).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rgx.evaluation.simrun import RunSpec, run_once, solver_time_limits_ms

PINNED = [
    # method, map, robots: AET [s], ADT [m], AOR, center plans, client plans
    ("rgx", "grid", 4, 84.0, 83.53931946990011, 1.9479818638805382),
    ("ctr", "empty", 4, 61.0, 60.68430275676383, 1.6923139675590422),
    ("mtsp", "empty", 2, 159.0, 157.92373635160132, 1.8219293421061566),
    ("gre", "grid", 4, 71.0, 70.73427467654076, 1.7283487867429472),
]


@pytest.mark.parametrize(("method", "map_name", "robots", "aet", "adt", "aor"), PINNED)
def test_runs_give_their_pinned_results(
    method: str, map_name: str, robots: int, aet: float, adt: float, aor: float
) -> None:
    spec = RunSpec(method=method, map_name=map_name, robots=robots, compute_time="ignored")  # type: ignore[arg-type]
    rec = run_once(spec).record
    assert rec.outcome == "complete", rec.reason
    assert (rec.aet_s, rec.adt_m, rec.aor) == (aet, adt, aor)


def test_ignored_mode_has_no_wall_clock_limit() -> None:
    spec = RunSpec(compute_time="ignored")
    assert solver_time_limits_ms(spec) == (math.inf, math.inf)
    measured = solver_time_limits_ms(RunSpec(compute_time="measured"))
    assert all(math.isfinite(v) and v > 0 for v in measured), "measured keeps a guard"
    live = solver_time_limits_ms(RunSpec(compute_time="ignored", solver_solutions=None))
    assert live == (50.0, 20.0), "without a solution budget, the live time limits"


_RUN = """
import json, sys
from dataclasses import asdict
from rgx.evaluation.simrun import RunSpec, run_once
# Solver time limits of microseconds: the guard of old bound in every plan, so a run's
# results depended on how fast the machine happened to be.
spec = RunSpec(method=sys.argv[1], map_name="grid", robots=2, compute_time="ignored",
               center_solver_ms=0.001, client_solver_ms=0.001, time_cap_s=20.0)
rec = asdict(run_once(spec).record)
for k in ("wall_time_s", "center_latency", "client_latency"):
    rec.pop(k)
print(json.dumps(rec))
"""

_HOG = "import time\nend = time.monotonic() + 120\nwhile time.monotonic() < end: pass\n"


def _run(method: str, cwd: Path) -> dict[str, object]:
    out = subprocess.run(
        [sys.executable, "-c", _RUN, method],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
    )
    return dict(json.loads(out.stdout.strip().splitlines()[-1]))


@pytest.mark.slow
@pytest.mark.processes
@pytest.mark.parametrize("method", ["rgx"])
def test_an_ignored_mode_run_is_the_same_beside_a_cpu_hog(method: str, tmp_path: Path) -> None:
    alone = _run(method, tmp_path)
    hogs = [
        subprocess.Popen([sys.executable, "-c", _HOG], stdout=subprocess.DEVNULL)
        for _ in range(os.cpu_count() or 1)
    ]
    try:
        time.sleep(0.5)
        loaded = _run(method, tmp_path)
    finally:
        for h in hogs:
            h.kill()
        for h in hogs:
            h.wait(timeout=30)
    assert loaded == alone
    assert alone["center_plans"] > 0


SHARED_MAPS = Path(__file__).resolve().parents[2].parent / "shared" / "maps"


@pytest.mark.slow
@pytest.mark.shared_maps
@pytest.mark.skipif(not (SHARED_MAPS / "intel_lab.yaml").exists(), reason="no shared maps")
def test_one_robot_explores_the_cluttered_intel_lab_to_the_coverage_goal() -> None:
    # Seed 1 used to stop at 96.1% with "35 unreachable regions": the robot stood between
    # clutter, no RRG node could be joined to it, and one plan declared the end.
    spec = RunSpec(
        method="rgx",
        map_name=str(SHARED_MAPS / "intel_lab.yaml"),
        robots=1,
        seed=1,
        compute_time="ignored",
    )
    rec = run_once(spec).record
    assert rec.outcome == "complete", rec.reason
    assert rec.coverage >= rec.coverage_goal
