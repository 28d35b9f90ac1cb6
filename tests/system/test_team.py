"""The team as users run it: every node a real process on a real Zenoh router (slow)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from rgx.evaluation.precompile import ANNOUNCEMENT

pytestmark = [pytest.mark.slow, pytest.mark.processes]


def run_team(out: Path, *extra: str, timeout: float = 240.0) -> subprocess.CompletedProcess[str]:
    cmd = [
        sys.executable,
        "-m",
        "rgx",
        "team",
        "--map",
        "empty",
        "--robots",
        "2",
        "--speed",
        "25",
        "--out",
        str(out),
        "--timeout-s",
        str(timeout - 30),
        *extra,
    ]
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True
    )
    try:
        stdout, stderr = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, 9)
        stdout, stderr = proc.communicate()
        pytest.fail(f"rgx team did not finish in {timeout} s\n{stderr[-3000:]}")
    return subprocess.CompletedProcess(cmd, proc.returncode, stdout, stderr)


def no_rgx_processes_left(marker: str) -> bool:
    out = subprocess.run(
        ["ps", "-ww", "-eo", "args"], capture_output=True, text=True, check=True
    ).stdout
    return not [
        line
        for line in out.splitlines()
        if marker in line and "rgx" in line and "ps -eo" not in line
    ]


def test_a_two_robot_team_explores_the_empty_map(tmp_path):
    out = tmp_path / "run"
    r = run_team(out)
    assert r.returncode == 0, r.stderr[-3000:]
    m = json.loads((out / "metrics.json").read_text())
    assert m["outcome"] == "complete"
    assert m["explored_share_of_observable"] >= 0.95
    assert m["exploration_time_s"] < 900
    assert all(code == 0 for code in m["exit_codes"].values()), m["exit_codes"]
    assert set(m["distance_m"]) == {"r1", "r2"} and min(m["distance_m"].values()) > 5
    # Every robot moved, and each node's CPU (with its plan worker) is reported.
    assert all(v is not None and v > 0 for v in m["first_motion_by_robot_s"].values())
    assert set(m["first_motion_by_robot_s"]) == {"r1", "r2"}
    by_node = m["cpu_s"]["by_node"]
    assert {"router", "sim", "center", "client-r1", "client-r2"} <= set(by_node), by_node
    assert all(v > 0 for k, v in by_node.items() if k != "router"), by_node
    for name in ("map.yaml", "map.pgm", "final.png", "trajectories.json", "logs/center.log"):
        assert (out / name).is_file(), name
    # The kernels were precompiled (or found cached) before the nodes started.
    said = (out / "logs" / "precompile.log").read_text().strip().splitlines()[-1]
    assert said.startswith(("compiled ", "rgx's kernels are compiled already")), said
    # A user who waits for the compiling (a fresh install: CI's first team) is told why.
    assert (ANNOUNCEMENT in r.stderr) is said.startswith("compiled "), r.stderr[-2000:]
    assert no_rgx_processes_left(str(out))
    # How closely the live AET follows the benchmark mode's is a measurement, not a test:
    # it moves with the machine's load (plan time is wall time in a live team). It lives
    # in bench/agreement.py.


def test_a_live_team_runs_a_centralized_baseline(tmp_path):
    out = tmp_path / "gre"
    r = run_team(out, "--method", "gre")
    assert r.returncode == 0, r.stderr[-3000:]
    m = json.loads((out / "metrics.json").read_text())
    assert m["outcome"] == "complete" and m["method"] == "gre"
    assert m["explored_share_of_observable"] >= 0.95
    assert "goal" in (out / "logs" / "center.log").read_text() or m["center_plans"] > 5
    assert no_rgx_processes_left(str(out))


def test_garbage_on_every_key_leaves_the_team_exploring(tmp_path):
    """``rgx rogue`` publishes invalid messages on every key and floods pose/r1 while the
    team runs (the rogue retries until the team's router is up)."""
    import signal

    from rgx.team import free_port

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    out = tmp_path / "run"
    rogue = subprocess.Popen(
        [sys.executable, "-m", "rgx", "rogue", "--connect", endpoint, "--robots", "r1,r2",
         "--hz", "500", "--flood-key", "pose/r1", "--flood-hz", "1500", "--log-level",
         "ERROR"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        r = run_team(out, "--router", endpoint)
    finally:
        rogue.send_signal(signal.SIGINT)
        rogue_out, _ = rogue.communicate(timeout=30)
    assert r.returncode == 0, r.stderr[-3000:]
    m = json.loads((out / "metrics.json").read_text())
    assert m["outcome"] == "complete" and m["explored_share_of_observable"] >= 0.95
    sent = json.loads(rogue_out.strip().splitlines()[-1])
    assert sent["sent"] > 5000 and sent["flood"]["sent"] > 2000, sent
    assert sum(m["dropped_messages"].values()) > 1000, "the garbage reached the team"
    assert all(code == 0 for code in m["exit_codes"].values()), m["exit_codes"]


def _children_of(pid: int) -> list[str]:
    out = subprocess.run(
        ["ps", "-ww", "-eo", "pid,args"], capture_output=True, text=True, check=True
    ).stdout
    return [line for line in out.splitlines() if f"--exit-with-parent {pid}" in line]


def _start_and_wait_for_progress(out: Path) -> subprocess.Popen[str]:
    cmd = [
        sys.executable,
        "-m",
        "rgx",
        "team",
        "--map",
        "campus",
        "--robots",
        "2",
        "--speed",
        "2",
        "--out",
        str(out),
        "--timeout-s",
        "120",
        "--checkpoint-s",
        "1",
    ]
    proc = subprocess.Popen(
        cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True
    )
    assert proc.stderr is not None
    for line in proc.stderr:  # "explored  12.3%  t=..." every 5 s
        if line.startswith("explored") and float(line.split()[1].rstrip("%")) > 1.0:
            return proc
    pytest.fail(f"no progress from rgx team (exit {proc.wait()})")


def _wait_gone(pid: int, within_s: float) -> list[str]:
    import time

    deadline = time.monotonic() + within_s
    left = _children_of(pid)
    while left and time.monotonic() < deadline:
        time.sleep(0.2)
        left = _children_of(pid)
    return left


def test_ctrl_c_stops_every_process_and_keeps_the_results(tmp_path):
    import signal

    out = tmp_path / "run"
    proc = _start_and_wait_for_progress(out)
    try:
        assert _children_of(proc.pid), "the nodes run as child processes"
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=60)  # drains and closes the pipe
        assert proc.returncode == 1
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, 9)
            proc.communicate()
    assert _wait_gone(proc.pid, 5.0) == []
    m = json.loads((out / "metrics.json").read_text())
    assert m["outcome"] == "interrupted"
    assert all(isinstance(code, int) for code in m["exit_codes"].values()), m["exit_codes"]
    assert (out / "map.yaml").is_file() and m["explored_share_of_observable"] > 0


def _wait_for_a_checkpoint_with_progress(folder: Path, within_s: float) -> None:
    """Until a checkpoint in ``folder``'s work folder shows explored area: the progress
    line can come before the next checkpoint, and on a loaded machine well before."""
    import time

    deadline = time.monotonic() + within_s
    while time.monotonic() < deadline:
        for metrics in folder.parent.glob(f"{folder.name}.partial-*/metrics.json"):
            try:
                if json.loads(metrics.read_text())["explored_share_of_observable"] > 0:
                    return
            except (OSError, ValueError, KeyError):
                pass  # not there yet (each checkpoint replaces the file atomically)
        time.sleep(0.2)
    pytest.fail(f"no checkpoint with explored area within {within_s} s")


def test_a_killed_team_leaves_no_orphaned_nodes(tmp_path):
    proc = _start_and_wait_for_progress(tmp_path / "run")
    try:
        assert len(_children_of(proc.pid)) == 5  # router, sim, center, 2 clients
        _wait_for_a_checkpoint_with_progress(tmp_path / "run", 60.0)
        proc.kill()
        proc.communicate(timeout=10)
        assert _wait_gone(proc.pid, 10.0) == []
        # Nothing lost: the last checkpoint is in the work folder.
        (partial,) = tmp_path.glob("run.partial-*")
        m = json.loads((partial / "metrics.json").read_text())
        assert m["outcome"] == "running" and m["explored_share_of_observable"] > 0
        assert (partial / "map.yaml").is_file() and (partial / "final.png").is_file()
    finally:
        for line in _children_of(proc.pid):
            os.kill(int(line.split()[0]), 9)
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
