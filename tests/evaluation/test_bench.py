"""``rgx bench``: map expansion, the parallel runner and its results folder, the CLI."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from rgx.algo.grid import OccupancyGrid
from rgx.cli import app
from rgx.evaluation.bench import BenchError, BenchOptions, expand_maps, map_label, run_bench
from rgx.evaluation.report import read_runs
from rgx.evaluation.simrun import RunSpec
from rgx.maps import save_map
from rgx.maps.mapserver import start_pose_comment


def small_room(folder: Path, name: str = "room") -> Path:
    d = np.full((42, 62), 100, np.int8)
    d[1:-1, 1:-1] = 0
    d[10:32, 30] = 100  # a half wall
    path = folder / f"{name}.yaml"
    poses = [start_pose_comment((1.0, 2.0, 0.0)), start_pose_comment((1.0, 3.0, 0.0))]
    save_map(OccupancyGrid(d, 0.1), path, comments=poses)
    return path


def test_expand_maps_takes_names_files_and_folders_once_each(tmp_path: Path) -> None:
    a = small_room(tmp_path, "a")
    b = small_room(tmp_path, "b")
    assert expand_maps(["empty", str(tmp_path), str(a), "empty"]) == ["empty", str(a), str(b)]
    assert map_label(str(a)) == "a" and map_label("grid") == "grid"
    (tmp_path / "broken.yaml").write_text("image: nowhere.pgm\nresolution: 0.1\n")
    with pytest.raises(BenchError, match=r"broken\.yaml"):
        expand_maps([str(tmp_path)])
    with pytest.raises(BenchError, match="unknown map"):
        expand_maps(["atlantis"])
    empty = tmp_path / "none"
    empty.mkdir()
    with pytest.raises(BenchError, match="no map_server YAML"):
        expand_maps([str(empty)])


def test_run_bench_writes_every_run_and_the_report(tmp_path: Path) -> None:
    room = str(small_room(tmp_path))
    out = tmp_path / "results"
    opts = BenchOptions(
        methods=("rgx", "gre"),
        maps=(room,),
        robots=(1, 2),
        seeds=(0,),
        compute_times=("measured", "ignored"),
        out=out,
        workers=2,
        base=RunSpec(time_cap_s=600.0),
    )
    seen: list[int] = []
    result = run_bench(opts, command="rgx bench (test)", on_done=lambda r, n, of: seen.append(n))
    assert seen == list(range(1, 9)) and len(result.records) == 8
    assert {r.outcome for r in result.records} == {"complete"}
    assert sorted(r.to_json()["method"] for r in read_runs(out)) == ["gre"] * 4 + ["rgx"] * 4
    lines = (out / "runs.jsonl").read_text().splitlines()
    assert len(lines) == 8 and json.loads(lines[0])["map"] == "room"
    summary = (out / "summary.md").read_text()
    assert "rgx bench (test)" in summary and "### room, 2 robots, compute measured" in summary
    assert "## Headline" in summary
    for name in ("runs.csv", "bars_aet_measured.png", "curves_ignored.png"):
        assert (out / name).stat().st_size > 0
    assert len(list((out / "overlap").glob("room-*r-*.png"))) == 8
    with pytest.raises(BenchError, match="exists"):
        run_bench(opts, command="again")


def test_cli_rejects_bad_options_before_running(tmp_path: Path) -> None:
    runner = CliRunner()
    cases = [
        (["--methods", "rgx,magic"], "unknown magic"),
        (["--robots", "1,x"], "integers"),
        (["--robots", "0"], "must be in"),
        (["--maps", "atlantis"], "unknown map"),
        (["--compute-time", "sometimes"], "unknown sometimes"),
        (["--coverage", "1.5"], "--coverage"),
        (["--robots", "33"], "[1, 32]"),
    ]
    for args, message in cases:
        res = runner.invoke(app, ["bench", *args, "--out", str(tmp_path / "x")])
        assert res.exit_code == 2, (args, res.output)
        assert message in res.output, (args, res.output)
        assert not (tmp_path / "x").exists()


def tiny_bench(room: Path, out: Path, *extra: str) -> Any:
    """``rgx bench`` of rgx alone on ``room``, one seed, no pictures."""
    args = ["bench", "--maps", str(room), "--trials", "1", "--methods", "rgx", "--no-pictures"]
    return CliRunner().invoke(app, [*args, *extra, "--out", str(out)])


def test_cli_runs_a_tiny_benchmark(tmp_path: Path) -> None:
    room = small_room(tmp_path)
    out = tmp_path / "r"
    res = tiny_bench(room, out, "--robots", "1", "--workers", "1")
    assert res.exit_code == 0, res.output
    assert "1/1 runs" in res.output and (out / "summary.md").exists()
    assert not (out / "overlap").exists() or not any((out / "overlap").iterdir())
    shutil.rmtree(out)
    # Fresh seeds for a report, after tuning on the first ones.
    res = tiny_bench(room, out, "--robots", "1", "--workers", "1", "--first-seed", "7")
    assert res.exit_code == 0, res.output
    assert [r.seed for r in read_runs(out)] == [7]
    shutil.rmtree(out)


def test_bench_records_every_run_on_request(tmp_path: Path) -> None:
    from rgx.recording.channels import TOPIC_MAP, pose_topic
    from rgx.recording.reader import read_recording

    room = small_room(tmp_path)
    out = tmp_path / "r"
    res = tiny_bench(room, out, "--robots", "1,2", "--record", "--compute-time", "ignored")
    assert res.exit_code == 0, res.output
    files = sorted(p.name for p in (out / "recordings").iterdir())
    assert files == ["room-1r-rgx-ignored-s0.mcap", "room-2r-rgx-ignored-s0.mcap"]
    runs = {r.robots: r for r in read_runs(out)}
    msgs = list(read_recording(out / "recordings" / files[1]))
    assert {TOPIC_MAP, pose_topic("r1"), pose_topic("r2")} <= {m.topic for m in msgs}
    # The recording spans the run: its last message is at the run's end.
    assert max(m.t for m in msgs) == pytest.approx(runs[2].sim_time_s, abs=0.5)


@pytest.mark.slow
@pytest.mark.processes
def test_workers_end_when_the_benchmark_process_is_killed(tmp_path: Path) -> None:
    """The LocalCluster's worker processes (spawned by the nannies that live in the rgx
    bench process) end when it is SIGKILLed: dask's worker process watches its parent."""
    import os
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "killed"
    proc = subprocess.Popen(
        [sys.executable, "-m", "rgx", "bench", "--maps", "campus", "--robots", "1",
         "--trials", "2", "--methods", "rgx", "--workers", "2", "--out", str(out),
         "--no-progress"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip

    def workers() -> list[str]:
        ps = subprocess.run(
            ["ps", "-ww", "-eo", "ppid,args"], capture_output=True, text=True
        ).stdout
        return [line for line in ps.splitlines() if "spawn_main" in line and str(proc.pid) in line]

    deadline = time.monotonic() + 60
    while len(workers()) < 2 and time.monotonic() < deadline:
        time.sleep(0.2)
    assert workers(), "the benchmark started no workers"
    pids = [int(p) for p in subprocess.run(
        ["pgrep", "-P", str(proc.pid), "-f", "spawn_main"], capture_output=True, text=True
    ).stdout.split()]  # fmt: skip
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)
    deadline = time.monotonic() + 10
    while any(os.path.exists(f"/proc/{p}") for p in pids) and time.monotonic() < deadline:
        time.sleep(0.2)
    alive = [p for p in pids if os.path.exists(f"/proc/{p}")]
    assert not alive, f"orphaned workers {alive}"


def test_bench_report_rebuilds_the_report_from_runs_jsonl(tmp_path: Path) -> None:
    room = str(small_room(tmp_path))
    out = tmp_path / "r"
    opts = BenchOptions(
        methods=("rgx",), maps=(room,), robots=(1,), seeds=(0, 1), compute_times=("ignored",),
        out=out, workers=1, pictures=False,
    )  # fmt: skip
    run_bench(opts, command="first")
    (out / "summary.md").unlink()
    (out / "runs.json").unlink()
    with (out / "runs.jsonl").open("a") as fh:
        fh.write('{"method": "rgx", "map"')  # a kill in mid-write
    res = CliRunner().invoke(app, ["bench-report", str(out)])
    assert res.exit_code == 0, res.output
    assert "2 runs" in res.output
    assert "not recorded" in (out / "summary.md").read_text()
    assert len(read_runs(out)) == 2
    (out / "runs.jsonl").write_text("garbage\n{}\n")
    res = CliRunner().invoke(app, ["bench-report", str(out)])
    assert res.exit_code == 2 and "line 1 is not JSON" in res.output
    res = CliRunner().invoke(app, ["bench-report", str(tmp_path / "nowhere")])
    assert res.exit_code == 2 and "no such file" in res.output


def test_resume_keeps_finished_runs_and_runs_only_the_rest(tmp_path: Path) -> None:
    room = str(small_room(tmp_path))
    out = tmp_path / "r"
    first = BenchOptions(
        methods=("rgx", "gre"), maps=(room,), robots=(1,), seeds=(0,),
        compute_times=("ignored",), out=out, workers=1, pictures=False,
    )  # fmt: skip
    run_bench(first, command="first")
    before = (out / "runs.jsonl").read_text()
    with open(out / "runs.jsonl", "a") as fh:
        fh.write('{"method": "rgx", "ma')  # a line cut short by a kill
    more = replace(first, seeds=(0, 1), resume=True)
    seen: list[tuple[int, int]] = []
    result = run_bench(more, command="resumed", on_done=lambda r, n, of: seen.append((n, of)))
    assert seen == [(3, 4), (4, 4)], "only seed 1 runs; the counts include the kept runs"
    assert sorted((r.method, r.seed) for r in result.records) == [
        ("gre", 0),
        ("gre", 1),
        ("rgx", 0),
        ("rgx", 1),
    ]
    lines = (out / "runs.jsonl").read_text().splitlines()
    assert len(lines) == 4 and "\n".join(lines[:2]) + "\n" == before
    assert len(read_runs(out)) == 4
    with pytest.raises(BenchError, match="another benchmark"):
        run_bench(replace(first, methods=("mtsp",), resume=True), command="x")
    with pytest.raises(BenchError, match="does not exist"):
        run_bench(replace(first, out=tmp_path / "none", resume=True), command="x")


def sigint_ignored() -> None:
    """In a child before exec: SIGINT ignored, as a non-interactive shell starts a job in
    the background (the child inherits it)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)


@pytest.mark.slow
@pytest.mark.processes
def test_ctrl_c_stops_the_runs_in_progress_and_writes_the_report(tmp_path: Path) -> None:
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "interrupted"
    room = small_room(tmp_path)  # a first run of a few seconds
    # Started with SIGINT ignored, as a script's background job is: it still stops.
    proc = subprocess.Popen(
        [sys.executable, "-m", "rgx", "bench", "--maps", f"{room},campus", "--robots", "1",
         "--trials", "1", "--methods", "rgx", "--compute-time", "ignored", "--workers", "1",
         "--out", str(out), "--no-progress", "--no-pictures", "--no-reference"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        preexec_fn=sigint_ignored,
    )  # fmt: skip
    deadline = time.monotonic() + 120
    jsonl = out / "runs.jsonl"
    while time.monotonic() < deadline and not (jsonl.exists() and jsonl.read_text()):
        time.sleep(0.2)
    assert jsonl.read_text(), "the first run (the room) finished"
    time.sleep(1.0)  # campus runs now (rgx, 1 robot: 65-105 s in a sweep of two at a time)
    sent = time.monotonic()
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    # Stopping takes a few seconds (8 s once under a load of 4 on 2 cores): well apart
    # from waiting for the campus run, on a quiet machine or a loaded one.
    assert time.monotonic() - sent < 25.0, "the run in progress was stopped, not awaited"
    assert proc.returncode == 130, err[-2000:]
    assert len(read_runs(out)) == 1 and (out / "summary.md").is_file()


def test_a_worker_builds_the_arena_from_the_map_the_client_sent(tmp_path: Path) -> None:
    from rgx.evaluation.bench import build_arena, load_map_data
    from rgx.evaluation.simrun import make_arena

    room = small_room(tmp_path)
    spec = RunSpec(map_name=str(room), robots=2)
    data = load_map_data(str(room), 0)
    want = make_arena(spec)
    room.unlink()
    room.with_suffix(".pgm").unlink()  # the worker has no map file
    got = build_arena(data, spec)
    assert got.starts == want.starts and got.bound == want.bound
    assert np.array_equal(got.truth.data, want.truth.data)
    assert np.array_equal(got.observable, want.observable)
    with pytest.raises(Exception, match="room"):
        make_arena(spec)  # outside the task, the file is read (and gone)


def test_a_scheduler_that_does_not_answer_is_one_error_line(tmp_path: Path) -> None:
    import socket
    import time

    with socket.socket() as s:  # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    started = time.monotonic()
    res = CliRunner().invoke(
        app,
        ["bench", "--maps", "empty", "--robots", "1", "--methods", "rgx", "--trials", "1",
         "--scheduler", f"tcp://127.0.0.1:{port}", "--out", str(tmp_path / "r")],
    )  # fmt: skip
    assert time.monotonic() - started < 20
    assert res.exit_code == 2, res.output
    errors = [line for line in res.output.splitlines() if line.startswith("rgx: error:")]
    assert len(errors) == 1 and f"no dask scheduler answers at tcp://127.0.0.1:{port}" in errors[0]
    assert "Traceback" not in res.output
    assert not (tmp_path / "r").exists()


def _malloc_trim() -> str | None:
    import os

    return os.environ.get("MALLOC_TRIM_THRESHOLD_")


def _profiling() -> bool:
    import dask.config

    return bool(dask.config.get("distributed.worker.profile.enabled"))


@pytest.mark.slow
@pytest.mark.processes
def test_local_workers_run_with_the_default_malloc_trimming(tmp_path: Path) -> None:
    """dask's nanny would set MALLOC_TRIM_THRESHOLD_=65536 in every worker: glibc then
    returns memory at every free, and a run took twice as long on a loaded machine. Nor
    do the workers profile themselves (no dashboard to show it)."""
    from rgx.evaluation.bench import _dask_client

    opts = BenchOptions(
        methods=("rgx",), maps=("empty",), robots=(1,), seeds=(0,), compute_times=("ignored",),
        out=tmp_path / "r", workers=1,
    )  # fmt: skip
    with _dask_client(opts) as client:
        assert set(client.run(_malloc_trim).values()) == {None}
        assert set(client.run(_profiling).values()) == {False}
