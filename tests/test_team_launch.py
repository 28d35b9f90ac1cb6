"""What the team supervisor hands each node: the simulator gets every robot's start pose."""

from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from rgx.cli import app
from rgx.maps import parse_pose, resolve_map, team_start_poses
from rgx.team.monitor import Monitor
from rgx.team.options import TeamOptions
from rgx.team.supervisor import _Team


def _team(opts: TeamOptions, tmp_path: Path) -> _Team:
    truth, poses = resolve_map(opts.map_name)
    team = team_start_poses(truth, poses, opts.robots, given=opts.starts)
    starts = np.asarray(team, dtype=np.float64)
    robots = [f"r{i + 1}" for i in range(opts.robots)]
    monitor = Monitor(robots, np.ones(truth.shape, bool), truth, 0.0)
    return _Team(opts, robots, starts, tmp_path, monitor, tmp_path, truth, 0.0)


@pytest.mark.parametrize("given", [(), ((20.0, 13.0, 1.5), (21.0, 13.0, 0.0))])
def test_the_simulator_is_given_every_robots_start_pose_in_order(tmp_path, given) -> None:
    async def args() -> dict[str, list[str]]:  # the supervisor lives on an event loop
        opts = TeamOptions(map_name="campus", robots=12, starts=given)
        return dict(_team(opts, tmp_path)._node_args())

    launched = asyncio.run(args())
    sim = launched["sim"]
    poses = [parse_pose(a.removeprefix("--start=")) for a in sim if a.startswith("--start=")]
    truth, map_poses = resolve_map("campus")
    assert poses == list(team_start_poses(truth, map_poses, 12, given=given))
    assert "--robots" not in sim  # the poses say how many
    assert sorted(k for k in launched if k.startswith("client-")) == sorted(
        f"client-r{i}" for i in range(1, 13)
    )


@pytest.mark.parametrize(
    ("extra", "want"),
    [
        ([], ("compiled", "parallel", "auto")),
        (
            ["--route-search", "guided", "--route-start", "warm", "--assignment", "greedy"],
            ("guided", "warm", "greedy"),
        ),
    ],
)
def test_rgx_team_hands_its_routing_options_to_the_center(tmp_path, monkeypatch, extra, want):
    """``rgx team --route-search/--route-start/--assignment`` reach the center."""
    import rgx.team

    seen: dict[str, list[str]] = {}

    async def fake_run_team(opts: TeamOptions) -> object:
        seen.update(_team(opts, tmp_path)._node_args())
        raise ValueError("stop here")

    monkeypatch.setattr(rgx.team, "run_team", fake_run_team)
    r = CliRunner().invoke(app, ["team", "--map", "campus", "--robots", "2", *extra])
    assert r.exit_code == 2 and "stop here" in r.stderr, r.output
    center = seen["center"]
    options = ("route-search", "route-start", "assignment")
    assert tuple(center[center.index(f"--{o}") + 1] for o in options) == want
    assert "--route-search" not in seen["client-r1"]


def test_a_teams_center_defaults_are_the_centers() -> None:
    from rgx.center import CenterSettings

    opts, default = TeamOptions(map_name="campus"), CenterSettings()
    assert (opts.route_search, opts.route_start, opts.assignment) == (
        default.route_search,
        default.route_start,
        default.assignment,
    )


def test_rgx_sim_takes_the_given_poses_and_refuses_bad_ones(tmp_path) -> None:
    r = CliRunner().invoke(app, ["sim", "--map", "campus", "--start=0.05,0.05"])
    assert r.exit_code == 2 and "not on a free cell" in r.stderr
    r = CliRunner().invoke(app, ["sim", "--map", "campus", "--start=1.55,1.55", "--start=1.6,1.55"])
    assert r.exit_code == 2 and "overlap" in r.stderr


def test_a_process_groups_cpu_counts_what_its_children_spend() -> None:
    """A node's CPU is its process group's: the node and the worker it starts."""
    import subprocess
    import sys

    from rgx.team.launch import process_group_cpu

    worker = "import time\nwhile time.process_time() < 0.4: pass\nprint(flush=True)\ntime.sleep(60)"
    node = (
        "import subprocess, sys\n"
        f"w = subprocess.Popen([sys.executable, '-c', {worker!r}], stdout=subprocess.PIPE)\n"
        "w.stdout.readline()\n"
        "print(w.pid, flush=True)\n"
        "w.wait()\n"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", node], stdout=subprocess.PIPE, text=True, start_new_session=True
    )
    try:
        assert proc.stdout is not None
        child = int(proc.stdout.readline())
        seen = process_group_cpu({proc.pid})
        assert set(seen) == {proc.pid, child}
        assert all(group == proc.pid for group, _ in seen.values())
        assert seen[child][1] >= 0.3, seen  # the worker's own CPU, counted with the node
        assert process_group_cpu({2**22 + 7}) == {}  # no such group
    finally:
        import os
        import signal

        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        proc.stdout.close()


def test_checkpoints_take_at_most_a_twentieth_of_the_supervisors_cpu(tmp_path, monkeypatch) -> None:
    """A large map's checkpoint (its picture) takes seconds of CPU: the next waits 20
    times that, and never less than ``--checkpoint-s``."""
    import rgx.team.supervisor as sup

    team = _team(TeamOptions(map_name="campus", robots=2, checkpoint_s=10.0), tmp_path)
    cpu = iter([0.0, 0.1, 5.0, 8.0, 20.0, 20.0])  # the thread's CPU around each checkpoint
    monkeypatch.setattr(sup.time, "thread_time", lambda: next(cpu))
    monkeypatch.setattr(team, "checkpoint", lambda: None)
    waits: list[float] = []

    async def sleep(s: float) -> None:
        waits.append(s)
        if len(waits) == 4:
            raise asyncio.CancelledError

    monkeypatch.setattr(sup.asyncio, "sleep", sleep)
    with pytest.raises(asyncio.CancelledError):
        asyncio.run(team._checkpoints())
    assert waits == [10.0, 10.0, pytest.approx(60.0), 10.0]
