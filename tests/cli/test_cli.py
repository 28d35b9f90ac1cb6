import json

import numpy as np
from typer.testing import CliRunner

from rgx.cli import app
from rgx.maps import load_map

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
    r = runner.invoke(app, ["plan", "--map", "empty", "--robots", "9"])
    assert r.exit_code == 2 and "start poses for 8 robots" in r.stderr
    blocker = tmp_path / "file"
    blocker.write_text("")
    r = runner.invoke(app, ["plan", "--map", "empty", "-o", str(blocker / "x.png")])
    assert r.exit_code == 2 and "cannot write" in r.stderr
    r = runner.invoke(app, ["bench-plan", "--team-sizes", "1,x"])
    assert r.exit_code == 2 and "--team-sizes" in r.stderr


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
    ]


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
