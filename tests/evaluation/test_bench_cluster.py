"""``rgx bench --scheduler``: a real ``dask scheduler`` and ``dask worker`` processes on
127.0.0.1, started from a folder without any map files, and ``rgx bench`` as a process of
its own (SIGINT and SIGKILL as a user or a crash would send them)."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

import rgx
from rgx.evaluation.report import read_jsonl

from .test_bench import sigint_ignored, small_room

pytestmark = [pytest.mark.slow, pytest.mark.processes]

REPO = Path(rgx.__file__).resolve().parents[1]
# What a run computes; wall times and retries are the machine's, not the run's.
SAME = ("outcome", "aet_s", "adt_m", "aor", "coverage", "sim_time_s", "curve", "reason")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def env() -> dict[str, str]:
    path = os.environ.get("PYTHONPATH", "")
    return dict(os.environ, PYTHONPATH=f"{REPO}{os.pathsep}{path}" if path else str(REPO))


@dataclass
class Cluster:
    address: str
    folder: Path
    procs: list[subprocess.Popen[bytes]] = field(default_factory=list)

    def client(self) -> Any:
        from distributed import Client

        return Client(self.address, timeout="20s", set_as_default=False)


def wait_until(
    what: str, check: Callable[[], bool], timeout_s: float, period_s: float = 0.2
) -> None:
    deadline = time.monotonic() + timeout_s
    while not check():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.2)


@pytest.fixture
def cluster(tmp_path: Path) -> Iterator[Cluster]:
    """A scheduler and two single-threaded workers (with nannies), their cwd a folder with
    no maps in it or next to it (no ``../shared/maps`` either)."""
    cwd = tmp_path / "cluster" / "cwd"
    cwd.mkdir(parents=True)
    address = f"tcp://127.0.0.1:{free_port()}"
    config = tmp_path / "cluster" / "dask"
    config.mkdir()
    (config / "rgx.yaml").write_text(  # as deploy/README.md says
        "distributed:\n  nanny:\n    pre-spawn-environ:\n      MALLOC_TRIM_THRESHOLD_: null\n"
    )
    log = (tmp_path / "cluster" / "log.txt").open("wb")
    c = Cluster(address, cwd)
    dask = [sys.executable, "-m", "dask"]
    try:
        c.procs.append(subprocess.Popen(
            [*dask, "scheduler", "--host", "127.0.0.1", "--port", address.rsplit(":", 1)[1],
             "--no-dashboard"],
            cwd=cwd, env=env(), stdout=log, stderr=subprocess.STDOUT,
        ))  # fmt: skip
        for _ in range(2):
            c.procs.append(subprocess.Popen(
                [*dask, "worker", address, "--nthreads", "1", "--host", "127.0.0.1",
                 "--no-dashboard", "--memory-limit", "0", "--local-directory", str(cwd)],
                cwd=cwd, env={**env(), "DASK_CONFIG": str(config)}, stdout=log,
                stderr=subprocess.STDOUT,
            ))  # fmt: skip
        with c.client() as client:
            client.wait_for_workers(2, timeout=60)
            trim = client.run(lambda: os.environ.get("MALLOC_TRIM_THRESHOLD_"))
            assert set(trim.values()) == {None}, "the config file took no effect"
        yield c
    finally:
        for p in reversed(c.procs):
            p.terminate()
        for p in reversed(c.procs):
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=5)
        log.close()


def client_folder(tmp_path: Path) -> Path:
    """The client's cwd, with the map in ``maps/room.yaml`` (given to rgx bench relatively:
    a worker that tried to read it from its own cwd would not find it)."""
    home = tmp_path / "client"
    (home / "maps").mkdir(parents=True)
    small_room(home / "maps")
    return home


def bench(home: Path, out: str, *args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "rgx", "bench", *args, "--out", out],
        cwd=home, env=env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        preexec_fn=sigint_ignored,  # however the tests were started: SIGINT must still work
    )  # fmt: skip


def finish(proc: subprocess.Popen[str], timeout_s: float) -> tuple[int, str]:
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate(timeout=10)
        raise AssertionError(f"rgx bench did not end in {timeout_s} s:\n{err[-3000:]}") from None
    return proc.returncode, out + err


def by_key(folder: Path) -> dict[tuple[Any, ...], dict[str, Any]]:
    return {
        (r.method, r.map, r.robots, r.seed, r.compute_time): r.to_json() for r in read_jsonl(folder)
    }


SWEEP = ("--maps", "maps/room.yaml,empty", "--robots", "1", "--methods", "rgx,gre",
         "--trials", "1", "--compute-time", "ignored", "--time-cap-s", "25",
         "--no-reference")  # fmt: skip


def test_a_sweep_on_a_cluster_gives_the_records_of_the_local_cluster(
    cluster: Cluster, tmp_path: Path
) -> None:
    home = client_folder(tmp_path)
    code, text = finish(bench(home, "remote", *SWEEP, "--scheduler", cluster.address), 120)
    assert code == 0, text[-3000:]
    assert "on the dask cluster at" in text
    code, text = finish(bench(home, "local", *SWEEP, "--workers", "2", "--no-pictures"), 120)
    assert code == 0, text[-3000:]
    remote, local = by_key(home / "remote"), by_key(home / "local")
    assert len(remote) == 4 and remote.keys() == local.keys()
    for key, rec in remote.items():
        assert {k: rec[k] for k in SAME} == {k: local[key][k] for k in SAME}, key
        assert rec["retries"] == 0
    # The pictures came back from the workers as bytes; the client wrote them.
    pictures = sorted(p.name for p in (home / "remote" / "overlap").iterdir())
    assert pictures == [
        f"{m}-1r-{x}-ignored.png" for m in ("empty", "room") for x in ("gre", "rgx")
    ]
    assert all((home / "remote" / "overlap" / p).read_bytes()[:4] == b"\x89PNG" for p in pictures)
    assert "## Speed" in (home / "remote" / "summary.md").read_text()


def executing_runs(client: Any) -> dict[str, list[str]]:
    """Each worker's run tasks that are executing now."""

    def runs(dask_worker: Any) -> list[str]:
        return [str(ts.key) for ts in dask_worker.state.executing if "rgx-run" in str(ts.key)]

    result: dict[str, list[str]] = client.run(runs)
    return result


def test_a_worker_killed_mid_run_costs_only_a_retry(cluster: Cluster, tmp_path: Path) -> None:
    home = client_folder(tmp_path)
    # 120 simulated seconds: every run lasts a few wall seconds, even the fastest method's
    # on a fast machine (at 40 s an MTSP run could end within the pause below).
    args = ("--maps", "empty", "--robots", "1", "--methods", "rgx,mtsp", "--trials", "2",
            "--compute-time", "ignored", "--time-cap-s", "120", "--no-pictures",
            "--no-reference")  # fmt: skip
    proc = bench(home, "r", *args, "--scheduler", cluster.address)
    try:
        with cluster.client() as client:
            victim = ""

            def running_after_a_pause() -> bool:
                # A worker still running the same run a moment later: the kill lands in the
                # middle of a run, not between two.
                nonlocal victim
                before = executing_runs(client)
                time.sleep(0.3)
                now = executing_runs(client)
                still = sorted(w for w, k in now.items() if set(k) & set(before.get(w, [])))
                victim = still[0] if still else ""
                return bool(victim)

            wait_until("a run well under way on a worker", running_after_a_pause, 90)
            pid = client.run(os.getpid, workers=[victim])[victim]
            os.kill(pid, signal.SIGKILL)
        code, text = finish(proc, 150)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    assert code == 0, text[-3000:]
    records = read_jsonl(home / "r")
    assert len(records) == 4 and all(r.outcome != "error" for r in records), text[-3000:]
    retried = [r for r in records if r.retries > 0]
    assert len(retried) >= 1, text[-3000:]
    assert f"{len(retried)} retried after a worker died" in text
    summary = (home / "r" / "summary.md").read_text()
    noun = "run" if len(retried) == 1 else "runs"
    assert f"{len(retried)} {noun} retried after a worker died" in summary
    print(f"killed worker pid {pid}: {len(records)} runs, {len(retried)} retried")


def test_resume_after_ctrl_c_on_the_cluster_runs_only_what_is_missing(
    cluster: Cluster, tmp_path: Path
) -> None:
    home = client_folder(tmp_path)
    args = ("--maps", "maps/room.yaml", "--robots", "1", "--methods", "rgx,gre", "--trials",
            "3", "--compute-time", "ignored", "--time-cap-s", "25", "--no-pictures",
            "--scheduler", cluster.address)  # fmt: skip
    proc = bench(home, "r", *args)
    jsonl = home / "r" / "runs.jsonl"
    try:
        wait_until("a finished run", lambda: jsonl.exists() and bool(jsonl.read_text()), 90)
        proc.send_signal(signal.SIGINT)
        code, text = finish(proc, 30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    assert code == 130, text[-3000:]
    kept = jsonl.read_text()
    done = len(kept.splitlines())
    assert 1 <= done < 6, "interrupted before the end"
    assert (home / "r" / "summary.md").is_file()
    code, text = finish(bench(home, "r", *args, "--resume"), 120)
    assert code == 0, text[-3000:]
    assert f"{done} runs done, {6 - done} to go" in text
    assert f"[{done + 1}/6]" in text and f"[{done}/6]" not in text, "the kept runs ran again"
    assert jsonl.read_text().startswith(kept)
    lines = [json.loads(x) for x in jsonl.read_text().splitlines()]
    assert len(lines) == 6
    assert len({(x["method"], x["seed"]) for x in lines}) == 6
