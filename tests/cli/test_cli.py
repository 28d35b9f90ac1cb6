import json
from collections import Counter

import numpy as np
import pytest
from typer.testing import CliRunner

from rgx.center import CenterSettings
from rgx.cli import app
from rgx.maps import load_map
from rgx.tools.rogue import rogue_keys

runner = CliRunner()


def test_plan_writes_a_picture_and_a_summary(tmp_path):
    out = tmp_path / "plan.png"
    r = runner.invoke(
        app,
        ["plan", "--map", "empty", "--robots", "2", "--explored", "0.3", "-o", str(out), "--json"],
    )
    assert r.exit_code == 0, r.output
    summary = json.loads(r.stdout)
    assert summary["robots"] == 2 and summary["regions"] >= 1
    assert sorted(i for s in summary["routes"] for i in s) == list(range(summary["regions"]))
    assert out.stat().st_size > 1000


@pytest.mark.parametrize("search", ["guided", "descent", "compiled"])
def test_plan_routes_every_region_with_either_route_search(tmp_path, search):
    args = ["plan", "--map", "grid", "--robots", "4", "-o", str(tmp_path / "p.png"), "--json"]
    r = runner.invoke(app, [*args, "--route-search", search, "--time-limit-ms", "5000"])
    assert r.exit_code == 0, r.output
    summary = json.loads(r.stdout)
    assert sorted(i for s in summary["routes"] for i in s) == list(range(summary["regions"]))


def test_a_team_larger_than_the_start_area_starts_beside_it(tmp_path):
    r = runner.invoke(
        app,
        ["plan", "--map", "campus", "--robots", "16", "-o", str(tmp_path / "p.png"), "--json"],
    )
    assert r.exit_code == 0, r.output
    summary = json.loads(r.stdout)
    assert summary["robots"] == 16
    # As the center plans a team this large (assignment "auto"): one region per robot.
    assert all(len(s) <= 1 for s in summary["routes"]) and summary["regions"] > 16
    r = runner.invoke(
        app,
        ["plan", "--map", "campus", "--robots", "16", "--assignment", "routes", "--json",
         "-o", str(tmp_path / "q.png")],
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    summary = json.loads(r.stdout)
    assert sorted(i for s in summary["routes"] for i in s) == list(range(summary["regions"]))


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["team", "--start", "1.55,1.55", "--starts", "s.txt"], "not both"),
        (["team", "--starts", "missing.txt"], "cannot read"),
        (["team", "--start", "0.05,0.05"], "not on a free cell"),
        (["team", "--start", "1.55,1.55", "--start", "1.75,1.55", "-n", "2"], "overlap"),
        (["team", "--start", "x,1"], "expected 'x,y' or 'x,y,yaw'"),
        (["bench", "--maps", "campus,grid", "--start", "1.55,1.55"], "exactly one"),
        (["bench", "--maps", "campus", "--start", "60,1.55"], "outside the map"),
        (["bench", "--maps", "campus", "-n", "33"], "[1, 32]"),
    ],
)
def test_bad_start_poses_fail_before_anything_runs(tmp_path, monkeypatch, args, message):
    monkeypatch.chdir(tmp_path)
    r = runner.invoke(app, args)
    assert r.exit_code == 2, r.output
    assert message in r.stderr and "Traceback" not in r.output
    assert not (tmp_path / "results").exists()


def test_bad_inputs_exit_2_with_one_clear_line(tmp_path):
    r = runner.invoke(app, ["plan", "--map", "atlantis"])
    assert r.exit_code == 2
    assert "atlantis" in r.stderr and "Traceback" not in r.output
    broken = tmp_path / "broken.yaml"
    broken.write_text("image: nowhere.pgm\nresolution: 0.1\norigin: [0, 0, 0]\n")
    r = runner.invoke(app, ["plan", "--map", str(broken)])
    assert r.exit_code == 2
    assert "broken.yaml" in r.stderr
    r = runner.invoke(app, ["plan", "--map", "empty", "--sensor-range-m", "-1"])
    assert r.exit_code == 2 and "sensor_range_m" in r.stderr
    r = runner.invoke(app, ["plan", "--map", "empty", "--robots", "33"])
    assert r.exit_code == 2 and "--robots" in r.stderr
    blocker = tmp_path / "file"
    blocker.write_text("")
    r = runner.invoke(app, ["plan", "--map", "empty", "-o", str(blocker / "x.png")])
    assert r.exit_code == 2 and "cannot write" in r.stderr
    r = runner.invoke(app, ["bench-plan", "--team-sizes", "1,x"])
    assert r.exit_code == 2 and "--team-sizes" in r.stderr
    r = runner.invoke(app, ["plan", "--map", "empty", "--route-search", "sideways"])
    assert r.exit_code == 2 and "--route-search" in r.stderr and "Traceback" not in r.output


def test_export_map_round_trips_a_builtin_map(tmp_path):
    target = tmp_path / "new" / "grid.yaml"
    r = runner.invoke(app, ["export-map", "grid", str(target)])
    assert r.exit_code == 0, r.output
    mf = load_map(target)
    assert mf.grid.shape == (300, 500)
    assert len(mf.start_poses) == 8
    assert np.isclose(mf.grid.resolution, 0.1)


def test_maps_lists_the_builtin_maps():
    r = runner.invoke(app, ["maps"])
    assert r.exit_code == 0
    assert [line.split()[0] for line in r.stdout.splitlines()] == [
        "empty",
        "grid",
        "random",
        "campus",
        "warehouse",
        "hospital",
    ]
    assert "200 m x 200 m" in r.stdout and "32 start poses" in r.stdout


def test_bench_plan_runs_a_tiny_case(tmp_path):
    out = tmp_path / "b.json"
    r = runner.invoke(
        app,
        ["bench-plan", "--map", "empty", "--team-sizes", "1", "--repeats", "1", "--out", str(out)],
    )
    assert r.exit_code == 0, r.output
    data = json.loads(out.read_text())
    assert {c["mode"] for c in data["cases"]} == {"cold", "warm"}
    assert "| empty |" in r.stdout
    # It times the center's plan unless told otherwise: the center's routing search.
    assert data["settings"]["route_search"] == CenterSettings().route_search


def test_node_commands_refuse_bad_options_with_one_line():
    r = runner.invoke(app, ["sim", "--map", "empty", "--start", "1,x"])
    assert r.exit_code == 2 and "--start" in r.stderr
    r = runner.invoke(app, ["sim", "--map", "empty", "--start", "0.05,0.05"])
    assert r.exit_code == 2 and "not on a free cell" in r.stderr
    r = runner.invoke(app, ["center", "--robots", "r1,global"])
    assert r.exit_code == 2 and "--robots" in r.stderr
    r = runner.invoke(app, ["client", "--robot", "R1"])
    assert r.exit_code == 2
    r = runner.invoke(app, ["center", "--connect", "localhost:7447"])
    assert r.exit_code == 2 and "proto/address" in r.stderr
    r = runner.invoke(app, ["team", "--map", "empty", "--speed", "0"])
    assert r.exit_code == 2 and "--speed" in r.stderr


# -- rgx rogue, and bad files and options of the node commands -----------------------------


def one_error_line(r) -> str:
    """The single ``rgx: error:`` line of a refused command (exit status 2, no traceback)."""
    assert r.exit_code == 2, r.output
    assert not r.exception or isinstance(r.exception, SystemExit), r.exception
    lines = r.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("rgx: error: "), r.stderr
    return lines[0]


def test_rogue_refuses_bad_options_with_one_line(tmp_path):
    cases = [
        (["--hz", "-1"], "--hz must be"),
        (["--hz", "nan"], "--hz must be"),
        (["--flood-hz", "inf", "--flood-key", "pose/r1"], "--flood-hz must be"),
        (["--flood-hz", "100"], "--flood-hz needs --flood-key"),
        (["--flood-key", "pose/r9", "--flood-hz", "100"], "not a key of this team"),
        (["--flood-key", "alive/center", "--flood-hz", "100"], "not a key of this team"),
        (["--hz", "0"], "nothing to send"),
        (["--duration-s", "-2"], "--duration-s must be"),
        (["--robots", "r1,R2"], "--robots"),
        (["--robots", "r1,r1"], "--robots"),
        (["--robots", ""], "--robots"),
        (["--connect", "localhost:7447"], "proto/address"),
        (["--zenoh-config", str(tmp_path / "none.json5")], "is not a file"),
    ]
    for args, problem in cases:
        line = one_error_line(runner.invoke(app, ["rogue", *args]))
        assert problem in line, (args, line)


def test_a_corrupt_zenoh_config_is_one_line_for_every_node_command(tmp_path):
    broken = tmp_path / "broken.json5"
    broken.write_text('{"mode": ')
    for cmd in (
        ["sim", "--map", "empty"],
        ["center"],
        ["client"],
        ["router"],
        ["rogue"],
        ["stop"],
        ["replan"],
    ):
        line = one_error_line(runner.invoke(app, [*cmd, "--zenoh-config", str(broken)]))
        assert "broken.json5" in line, cmd


def test_a_router_that_cannot_listen_is_one_line():
    # 192.0.2.1 is TEST-NET-1: no machine has it, so the listener cannot bind.
    line = one_error_line(runner.invoke(app, ["router", "--listen", "tcp/192.0.2.1:7447"]))
    assert "192.0.2.1" in line


def test_bad_map_files_are_one_line_for_every_map_command(tmp_path):
    not_png = tmp_path / "map.png"
    not_png.write_bytes(b"\x89PNG\r\n\x1a\n but not really an image")
    yaml_of = tmp_path / "fake.yaml"
    yaml_of.write_text(
        "image: map.png\nresolution: 0.1\norigin: [0, 0, 0]\nnegate: 0\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    corrupt = tmp_path / "corrupt.yaml"
    corrupt.write_text("image: map.pgm\nresolution: [0.1\n")
    for path, problem in [
        (tmp_path / "missing.yaml", "not found"),
        (corrupt, "YAML syntax error"),
        (yaml_of, "cannot decode image"),
        (not_png, "not UTF-8"),
    ]:
        for cmd in (
            ["plan", "--map", str(path), "-o", str(tmp_path / "p.png")],
            ["sim", "--map", str(path)],
            ["export-map", str(path), str(tmp_path / "out" / "x.yaml")],
            ["team", "--map", str(path), "--out", str(tmp_path / "team")],
            ["bench", "--maps", str(path), "--out", str(tmp_path / "bench")],
        ):
            line = one_error_line(runner.invoke(app, cmd))
            assert problem in line, (cmd, line)


def test_the_clis_center_defaults_are_the_centers():
    """The CLI names the center's defaults without importing the center (its start-up)."""
    from rgx.cli.common import CENTER_ASSIGNMENT, CENTER_SEARCH, CENTER_START

    default = CenterSettings()
    assert (CENTER_SEARCH.value, CENTER_START.value, CENTER_ASSIGNMENT.value) == (
        default.route_search,
        default.route_start,
        default.assignment,
    )


def test_the_centers_routing_options_reach_its_settings(monkeypatch):
    import asyncio
    import contextlib

    from rgx.cli.common import NodeOptions

    seen = {}

    async def fake_center(bus, core, **kw):
        seen["settings"] = core.settings

    monkeypatch.setattr("rgx.center.run_center", fake_center)
    monkeypatch.setattr("rgx.node.planjob.plan_worker", lambda warm=False: contextlib.nullcontext())
    monkeypatch.setattr(NodeOptions, "run", lambda self, name, body: asyncio.run(body(None, None)))
    r = runner.invoke(app, ["center"])
    assert r.exit_code == 0, r.output
    default = CenterSettings()
    assert (seen["settings"].route_search, seen["settings"].assignment) == (
        default.route_search,
        default.assignment,
    )
    r = runner.invoke(
        app,
        ["center", "--route-search", "guided", "--route-start", "warm", "--assignment", "greedy"],
    )
    assert r.exit_code == 0, r.output
    assert (seen["settings"].route_search, seen["settings"].assignment) == ("guided", "greedy")
    assert seen["settings"].route_start == "warm"
    assert seen["settings"].planner().assignment == "greedy"
    r = runner.invoke(app, ["center", "--assignment", "auction"])
    assert r.exit_code == 2 and "--assignment" in r.stderr and "Traceback" not in r.output


def test_bad_option_values_are_one_line():
    for cmd, problem in [
        (["sim", "--map", "empty", "--speed", "-1"], "time_scale"),
        (["sim", "--map", "empty", "--speed-mps", "nan"], "speed_mps"),
        (["center", "--abnormal-threshold-m", "-5"], "abnormal_threshold_m"),
        (["client", "--robot-radius-m", "-1"], "robot_radius_m"),
        (["team", "--map", "empty", "--speed", "-3"], "--speed"),
        (["team", "--map", "empty", "--router", "tcp/127.0.0.1"], "needs a port"),
        (["bench", "--methods", "foo"], "unknown foo"),
        (["bench", "--time-cap-s", "-1"], "--time-cap-s"),
        (["stop", "--connect", "nonsense"], "proto/address"),
    ]:
        assert problem in one_error_line(runner.invoke(app, cmd)), cmd


def test_bad_recording_and_view_options_are_one_line(tmp_path):
    taken = tmp_path / "taken.mcap"
    taken.write_bytes(b"")
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"no mcap here" * 10)
    for cmd, problem in [
        (["team", "--map", "empty", "--record", str(tmp_path / "run.txt")], "must name a .mcap"),
        (["team", "--map", "empty", "--record", str(taken)], "exists"),
        (["team", "--map", "empty", "--record", str(tmp_path / "no" / "r.mcap")], "does not exist"),
        (["view", "--record", str(taken)], "exists"),
        (["render", str(garbage), "--out", str(tmp_path / "a.gif")], "not a readable MCAP"),
        (["render", str(tmp_path / "none.mcap"), "--out", str(tmp_path / "a.gif")], "none.mcap"),
        (["render", str(garbage), "--out", str(tmp_path / "a.avi")], ".gif or .mp4"),
        (["render", str(tmp_path), "--out", str(tmp_path / "a.gif")], "mcap"),
        (["export-ros", str(garbage), "--out", str(tmp_path / "bag")], "not a readable MCAP"),
    ]:
        assert problem in one_error_line(runner.invoke(app, cmd)), cmd
    assert not (tmp_path / "bag").exists() and not (tmp_path / "a.gif").exists()


def test_a_live_view_port_in_use_fails_before_any_process_starts(tmp_path):
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        out = tmp_path / "team"
        r = runner.invoke(
            app, ["team", "--map", "empty", "--live", "--live-port", str(port), "--out", str(out)]
        )
    assert f"cannot serve the live view on 127.0.0.1:{port}" in one_error_line(r)
    assert list(tmp_path.iterdir()) == []  # no results folder, no partial one


@pytest.mark.slow
@pytest.mark.processes
def test_stop_without_a_router_is_one_line():
    """The client session waits 10 s for a router, then the command gives up cleanly."""
    line = one_error_line(runner.invoke(app, ["stop", "--connect", "tcp/127.0.0.1:1"]))
    assert "cannot open a Zenoh client session" in line


@pytest.mark.slow
@pytest.mark.processes
@pytest.mark.asyncio
async def test_rogue_publishes_over_zenoh_and_prints_a_summary(tmp_path):
    import asyncio
    import sys
    import tempfile

    from rgx.transport.bus import ZenohBus, ZenohConfig

    with tempfile.TemporaryDirectory(prefix="rgx-") as short:  # a socket path is short
        endpoint = f"unixsock-stream/{short}/router.sock"
        router = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "rgx", "router", "--listen", endpoint, "--log-level", "WARNING"
        )
        try:
            async with asyncio.timeout(60):
                bus = await ZenohBus.open(ZenohConfig(connect=(endpoint,)))
                got = bus.subscribe("**", policy="fifo", depth=1 << 16)
                rogue = await asyncio.create_subprocess_exec(
                    *[sys.executable, "-m", "rgx", "rogue", "--connect", endpoint],
                    *["--robots", "r1,r2", "--hz", "300", "--duration-s", "1.5", "--seed", "4"],
                    *["--flood-key", "pose/r2", "--flood-hz", "200", "--log-level", "WARNING"],
                    stdout=asyncio.subprocess.PIPE,
                )
                out, _ = await rogue.communicate()
                await asyncio.sleep(0.5)
                received = []
                while (s := got.get_nowait()) is not None:
                    received.append(s)
                await bus.aclose()
        finally:
            router.terminate()
            await router.wait()
    assert rogue.returncode == 0
    lines = out.decode().splitlines()
    assert len(lines) == 1
    summary = json.loads(lines[0])
    # Paced: never above the asked rates (a loaded machine may send fewer).
    assert 0 < summary["sent"] <= 1.1 * 500 * 1.5
    assert summary["flood"]["key"] == "pose/r2" and summary["flood"]["sent"] > 0
    assert summary["sent"] == sum(summary["kinds"].values()) == sum(summary["keys"].values())
    assert len(received) >= 0.9 * (summary["sent"] - summary["kinds"]["oversized"])
    # Every message that arrived is one the summary counts, on its key. A loaded machine
    # may lose the first batch, sent before the router's routes reach the rogue's session
    # (a key then arrives with fewer messages, or none): within the budget above.
    seen = Counter(s.key for s in received)
    assert set(seen) <= set(summary["keys"]) and set(summary["keys"]) == set(
        rogue_keys(["r1", "r2"])
    )
    assert all(seen[key] <= sent for key, sent in summary["keys"].items())


@pytest.mark.parametrize(
    "args",
    [
        ["team", "--robots", "0"],
        ["team", "--method", "foo"],
        ["bench", "--workers", "-1"],
        ["sim", "--speed", "abc"],
        ["nosuch"],
        ["team", "--timeout-s", "-1"],
        ["team", "--fault", "kill:r2"],
        ["team", "--live-port", "70000"],
        ["render", "x.mcap"],
        ["view", "--port", "-1"],
    ],
)
def test_the_script_reports_a_bad_option_in_one_line_with_status_2(args):
    import subprocess
    import sys

    r = subprocess.run(
        [sys.executable, "-m", "rgx", *args], capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "error:" in lines[0], r.stderr
    assert "Traceback" not in r.stderr and "╭" not in r.stderr
