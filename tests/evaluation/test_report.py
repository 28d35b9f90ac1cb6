import csv
import math

import numpy as np
import pytest
from PIL import Image

from rgx.algo.grid import OCCUPIED, OccupancyGrid
from rgx.evaluation.records import Latency, RunRecord
from rgx.evaluation.report import (
    METHOD_COLOURS,
    ReportError,
    diagnostics_section,
    headlines,
    plot_bars,
    plot_curves,
    read_runs,
    reference_section,
    resample_curve,
    summarise,
    summary_markdown,
    table_row,
    write_report,
    write_runs,
)
from rgx.recording.render import (
    OVERLAP_RGB,
    OVERLAP_ROBOT_RGB,
    ROBOT_RGB,
    UNKNOWN_RGB,
    overlap_image,
)


def rec(
    method="rgx",
    map="m1",
    robots=2,
    seed=0,
    compute_time="measured",
    *,
    aet=100.0,
    adt=50.0,
    aor=1.2,
    outcome="complete",
    lb=50.0,
    center=(5.0, 9.0),
    curve=None,
    reference=None,
):
    """A synthetic run; ``aet=None`` or a non-complete outcome is a failure."""
    if outcome != "complete":
        aet = None
    end = aet if aet is not None else 300.0
    top = 1.0 if aet is not None else 0.8  # a failed run stalls below the goal
    if curve is None:
        curve = [(float(t), min(top, 0.1 + 0.9 * t / end)) for t in range(int(end) + 1)]
    return RunRecord(
        method=method,
        map=map,
        robots=robots,
        seed=seed,
        compute_time=compute_time,
        outcome=outcome,
        aet_s=aet,
        adt_m=adt,
        aor=aor,
        coverage=curve[-1][1] if curve else 0.0,
        coverage_goal=0.95,
        observable_m2=400.0,
        lower_bound_s=lb,
        time_cap_s=300.0,
        sim_time_s=end,
        wall_time_s=1.5,
        center_plans=10 if center else 0,
        client_plans=20,
        center_latency=Latency(10, center[0], center[0], center[1]) if center else None,
        client_latency=Latency(20, 1.0, 2.0, 3.0),
        reason="" if outcome == "complete" else "reached the cap",
        curve=curve,
        reference_s=reference,
    )


def one_group():
    return [
        rec("rgx", seed=0, aet=100.0, adt=50.0, aor=1.1, center=(5.0, 9.0), reference=80.0),
        rec("rgx", seed=1, aet=110.0, adt=60.0, aor=1.2, center=(7.0, 40.0), reference=80.0),
        rec("rgx", seed=2, aet=120.0, adt=70.0, aor=1.3, center=(30.0, 31.0), reference=80.0),
        rec("ctr", seed=0, aet=220.0, adt=90.0, aor=1.5, lb=100.0),
        rec("ctr", seed=1, aet=220.0, adt=150.0, aor=1.5, lb=100.0),
        rec("ctr", seed=2, outcome="time cap", adt=999.0, aor=9.0, lb=100.0),
    ]


def test_json_round_trip_and_csv(tmp_path):
    runs = [*one_group(), rec("gre", robots=4, compute_time="ignored", center=None, aor=None)]
    paths = write_runs(runs, tmp_path / "out")
    assert [p.name for p in paths] == ["runs.json", "runs.csv"]
    assert read_runs(tmp_path / "out") == runs
    with (tmp_path / "out" / "runs.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == len(runs)
    assert list(rows[0])[:3] == ["method", "map", "robots"]
    assert "center_median_ms" in rows[0]
    assert "curve" not in rows[0]
    assert "aet_over_lower_bound" in rows[0]
    assert rows[5]["outcome"] == "time cap"
    assert rows[5]["aet_s"] == ""
    assert rows[6]["center_max_ms"] == ""
    assert float(rows[1]["aet_s"]) == 110.0


def test_read_runs_names_the_file_when_missing_or_broken(tmp_path):
    with pytest.raises(ReportError, match=r"runs\.json.*no such file"):
        read_runs(tmp_path)
    (tmp_path / "runs.json").write_text("[{")
    with pytest.raises(ReportError, match=r"runs\.json"):
        read_runs(tmp_path)
    (tmp_path / "runs.json").write_text('[{"method": "rgx"}]')
    with pytest.raises(ReportError, match=r"runs\.json: run 0"):
        read_runs(tmp_path)


def test_summarise_means_std_ratios_and_failures():
    (g,) = summarise(one_group())
    assert (g.map, g.robots, g.compute_time) == ("m1", 2, "measured")
    assert list(g.methods) == ["rgx", "ctr"]
    ours, ctr = g.methods["rgx"], g.methods["ctr"]
    assert (ours.runs, ours.successes, ours.all_succeeded) == (3, 3, True)
    assert ours.aet is not None and ours.adt is not None and ours.aor is not None
    assert ours.aet.mean == pytest.approx(110.0)
    assert ours.aet.std == pytest.approx(10.0)  # sample std, ddof=1
    assert ours.adt.mean == pytest.approx(60.0)
    assert ours.adt.std == pytest.approx(10.0)
    assert ours.aor.mean == pytest.approx(1.2)
    assert ours.aor.std == pytest.approx(0.1)
    assert ours.aet_over_lb is not None
    assert ours.aet_over_lb.mean == pytest.approx(2.2)
    assert ours.center_plan_median_ms == pytest.approx(7.0)  # median of 5, 7, 30
    assert ours.center_plan_max_ms == pytest.approx(40.0)
    # The failed ctr run is counted but not averaged in.
    assert (ctr.runs, ctr.successes, ctr.succeeded, ctr.all_succeeded) == (3, 2, "2/3", False)
    assert ctr.aet is not None and ctr.adt is not None and ctr.aor is not None
    assert ctr.aet.mean == pytest.approx(220.0)
    assert ctr.aet.std == 0.0
    assert ctr.adt.mean == pytest.approx(120.0)
    assert ctr.aor.mean == pytest.approx(1.5)
    assert g.flagged
    assert [(f.method, f.seed, f.outcome) for f in g.failed] == [("ctr", 2, "time cap")]
    assert g.ratio("ctr", "aet") == pytest.approx(2.0)
    assert g.ratio("ctr", "adt") == pytest.approx(2.0)
    assert g.ratio("ctr", "aor") == pytest.approx(1.25)
    assert g.ratio("gre", "aet") is None


def test_single_run_has_zero_std_and_no_success_gives_none():
    (g,) = summarise(
        [rec("rgx", aet=80.0), rec("mtsp", outcome="error"), rec("mtsp", seed=1, outcome="error")]
    )
    assert g.methods["rgx"].aet is not None
    assert g.methods["rgx"].aet.std == 0.0
    m = g.methods["mtsp"]
    assert (m.successes, m.aet, m.adt, m.aor) == (0, None, None, None)
    assert g.ratio("mtsp") is None


def headline_runs():
    return [
        # map a: best baseline gre (150), rgx 100 -> 2/3, rgx fastest.
        rec("rgx", "a", aet=100.0),
        rec("ctr", "a", aet=200.0),
        rec("gre", "a", aet=150.0),
        rec("mtsp", "a", outcome="error"),
        # map b: only ctr (40; mtsp failed everywhere), rgx 80 -> 2, rgx slower.
        rec("rgx", "b", aet=80.0),
        rec("ctr", "b", aet=40.0),
        rec("mtsp", "b", outcome="time cap"),
        # map c: rgx never succeeded -> left out.
        rec("rgx", "c", outcome="time cap"),
        rec("ctr", "c", aet=10.0),
        # another team size on map a.
        rec("rgx", "a", robots=4, aet=50.0),
        rec("ctr", "a", robots=4, aet=100.0),
    ]


def test_headline_geometric_mean_over_maps():
    h2, h4 = headlines(summarise(headline_runs()))
    assert (h2.robots, h2.compute_time, h4.robots) == (2, "measured", 4)
    assert [v.map for v in h2.maps] == ["a", "b"]
    assert [v.best_baseline for v in h2.maps] == ["gre", "ctr"]
    assert h2.geomean_ratio == pytest.approx(math.sqrt(2 / 3 * 2))
    assert h2.rgx_fastest == 1
    assert h2.left_out == ("c",)
    line = h2.line()
    assert line.startswith(
        "2 robots, compute measured: rgx AET = 1.15 x best baseline "
        "(geometric mean over 2 maps; rgx fastest on 1/2)"
    )
    assert "1 map left out" in line
    assert "c" in line.split("left out")[1]
    assert h4.geomean_ratio == pytest.approx(0.5)
    assert h4.line() == (
        "4 robots, compute measured: rgx AET = 0.50 x best baseline "
        "(geometric mean over 1 map; rgx fastest on 1/1)"
    )


def test_headline_details_each_baseline_and_the_maps_behind():
    h2, _ = headlines(summarise(headline_runs()))
    # map a: rgx 100 against ctr 200 and gre 150; map b: rgx 80 against ctr 40.
    assert h2.maps[0].against == {"ctr": pytest.approx(0.5), "gre": pytest.approx(2 / 3)}
    assert h2.against_each() == {"ctr": pytest.approx(1.0), "gre": pytest.approx(2 / 3)}
    assert [v.map for v in h2.behind()] == ["b"]
    assert h2.tie_ratio() is None  # one run per method and map: no spread to judge by
    details = h2.details()
    assert details[0] == (
        "rgx AET / each baseline's (geometric mean over the maps): ctr 1.000, gre 0.667"
    )
    assert details[1] == "rgx behind the best baseline on: b (2.00, ctr)"
    # Failed runs at the time cap (300 s): a: rgx 100, mtsp 300 -> best gre 150 (2/3);
    # b: rgx 80, ctr 40; c: rgx 300 (failed), ctr 10.
    assert h2.capped == pytest.approx((2 / 3, 2.0, 30.0))
    assert details[2] == (
        "with every run counted, a failed one at the time cap: 3.420 x best baseline (over 3 maps)"
    )
    assert len(details) == 3


def test_expected_maximum_of_standard_normals():
    from rgx.evaluation.report import _expected_max_normal

    assert _expected_max_normal(1) == 0.0
    assert _expected_max_normal(2) == pytest.approx(1 / math.sqrt(math.pi), abs=1e-6)
    assert _expected_max_normal(3) == pytest.approx(0.846284, abs=1e-5)


def test_tie_ratio_is_what_equally_fast_methods_show():
    # Four methods with the same expected AET on every map, noisy over 5 seeds: the
    # headline's rgx / best baseline lies above 1 by what tie_ratio predicts.
    rng = np.random.default_rng(7)
    sigma, seeds, maps = 0.12, 5, 400
    runs = [
        rec(m, f"map{i}", seed=s, aet=float(100.0 * math.exp(sigma * rng.standard_normal())))
        for i in range(maps)
        for m in ("rgx", "ctr", "mtsp", "gre")
        for s in range(seeds)
    ]
    (h,) = headlines(summarise(runs))
    assert h.seeds == seeds
    assert h.spread == pytest.approx(sigma, rel=0.05)
    tie = h.tie_ratio()
    assert tie == pytest.approx(math.exp(0.8463 * sigma / math.sqrt(seeds)), rel=0.01)
    assert h.geomean_ratio == pytest.approx(tie, abs=0.015)
    assert h.geomean_ratio > 1.02  # the bias is real, not rounding
    assert "four equally fast methods would show" in h.details()[-1]


def test_summary_markdown_has_tables_failures_and_headline():
    groups = summarise(one_group() + headline_runs())
    md = summary_markdown(
        groups, command="rgx bench --maps m1", wall_time_s=125.0, run_time_s=7200.0
    )
    assert "rgx bench --maps m1" in md
    assert "125.0 s (2.1 min)" in md
    assert "7200 worker-seconds (2.00 h of one core)" in md
    assert "### m1, 2 robots, compute measured" in md
    g = next(g for g in groups if g.map == "m1")
    rgx_row = (
        "| **rgx** (ours) | 3/3 | 110.0 ± 10.0 | 1.38 | 2.20 | 60.0 ± 10.0 | 1.20 ± 0.10 "
        "| 7.0 / 40.0 | — | — | — |"
    )
    ctr_row = (
        "| ctr | **2/3** ⚠ | 220.0 ± 0.0 | — | 2.20 | 120.0 ± 42.4 | 1.50 ± 0.00 "
        "| 5.0 / 9.0 | 2.00 | 2.00 | 1.25 |"
    )
    assert table_row(g, "rgx") == rgx_row
    assert table_row(g, "ctr") == ctr_row
    assert rgx_row in md and ctr_row in md
    assert md.index(rgx_row) < md.index(ctr_row)
    assert "- ctr seed 2: time cap" in md
    # AET / the full-knowledge reference: (100 + 110 + 120) / 80 / 3; its median, apart.
    fk = reference_section(one_group())
    assert "| rgx | 2 | measured | 3 | 1.38 | 1.25 | 1.50 |" in fk
    assert "| ctr | 2 | measured | 3 | - | - | - |" in fk
    assert "## Headline" in md
    assert md.index("## Headline") > md.index(ctr_row)
    assert "- 2 robots, compute measured: rgx AET = " in md
    assert "- 4 robots, compute measured: rgx AET = 0.50 x best baseline" in md
    assert "  - rgx behind the best baseline on: b (2.00, ctr)" in md


def _rgb(hex_colour):
    return tuple(int(hex_colour[i : i + 2], 16) for i in (1, 3, 5))


def _colours(path):
    img = Image.open(path)
    img.load()
    return img, {tuple(int(v) for v in p) for p in np.asarray(img.convert("RGB")).reshape(-1, 3)}


def test_plot_bars_and_curves(tmp_path):
    runs = [
        *one_group(),
        *(
            rec(m, "m2", n, s, aet=a + 10 * s)
            for m, a in (("rgx", 90.0), ("gre", 130.0))
            for n in (2, 4)
            for s in range(2)
        ),
    ]
    paths = plot_bars(summarise(runs), tmp_path, "measured")
    assert [p.name for p in paths] == [
        "bars_aet_measured.png",
        "bars_adt_measured.png",
        "bars_aor_measured.png",
    ]
    for p in paths:
        img, colours = _colours(p)
        assert img.format == "PNG"
        assert 600 <= img.width <= 1200 and 300 <= img.height <= 700
        assert {_rgb(METHOD_COLOURS[m]) for m in ("rgx", "ctr", "gre")} <= colours
    curves = plot_curves(runs, tmp_path, "measured")
    assert curves.name == "curves_measured.png"
    img, colours = _colours(curves)
    # rows = maps (2), columns = team sizes (2)
    assert 600 <= img.width <= 1200 and 500 <= img.height <= 900
    assert _rgb(METHOD_COLOURS["rgx"]) in colours
    with pytest.raises(ReportError, match="ignored"):
        plot_curves(runs, tmp_path, "ignored")


def test_resample_holds_last_value():
    times = np.array([0.0, 0.5, 2.0, 10.0])
    got = resample_curve([(0.0, 0.2), (1.0, 0.4), (2.0, 0.9)], times)
    assert got.tolist() == pytest.approx([0.2, 0.3, 0.9, 0.9])


def test_write_report_writes_everything(tmp_path):
    runs = [*one_group(), rec("rgx", compute_time="ignored"), rec("gre", compute_time="ignored")]
    paths = write_report(runs, tmp_path / "r", command="rgx bench", wall_time_s=3.0)
    names = sorted(p.name for p in paths)
    assert names == sorted(
        [
            "runs.json",
            "runs.csv",
            "summary.md",
            *(f"bars_{m}_{c}.png" for m in ("aet", "adt", "aor") for c in ("measured", "ignored")),
            "curves_measured.png",
            "curves_ignored.png",
        ]
    )
    assert all(p.stat().st_size > 0 for p in paths)
    assert read_runs(tmp_path / "r") == runs
    assert not list((tmp_path / "r").glob(".*"))


def test_overlap_image_colours():
    d = np.zeros((60, 100), np.int8)
    d[0, :] = d[-1, :] = d[:, 0] = d[:, -1] = OCCUPIED
    truth = OccupancyGrid(d, 0.1)
    a = np.zeros(truth.shape, bool)
    b = np.zeros(truth.shape, bool)
    a[1:20, 1:60] = True
    b[1:20, 40:99] = True  # overlap: rows 1..19, cols 40..59
    scale = 3
    img = overlap_image(truth, [a, b], scale=scale)
    assert img.width == 100 * scale
    assert img.height > 60 * scale  # legend strip below the map

    def px(row, col):
        return img.getpixel((col * scale + 1, (59 - row) * scale + 1))

    assert OVERLAP_ROBOT_RGB[0] != ROBOT_RGB[0], "robot 0 must not be red here"
    assert OVERLAP_RGB not in OVERLAP_ROBOT_RGB
    assert px(10, 50) == OVERLAP_RGB
    assert px(10, 10) == OVERLAP_ROBOT_RGB[0]
    assert px(10, 80) == OVERLAP_ROBOT_RGB[1]
    r, g, bl = px(40, 50)  # nobody knows it: grey
    assert r == g == bl
    assert px(40, 50) != px(0, 50)  # ...with the true wall showing through faintly
    assert abs(r - UNKNOWN_RGB[0]) < 40
    # Red only where two robots overlap: count it in the map part (the caption is at the top).
    arr = np.asarray(img.convert("RGB"))[: 60 * scale]
    red = np.all(arr == OVERLAP_RGB, axis=-1)
    assert int(red.sum()) == 19 * 20 * scale * scale
    with pytest.raises(ValueError, match="shape"):
        overlap_image(truth, [a[:10]])


def test_diagnostics_count_barren_goals():
    from dataclasses import replace

    runs = [
        replace(rec(seed=0), robot_s={"exploring": 10.0}, barren_goals=2),
        replace(rec(seed=1), robot_s={"exploring": 10.0}, barren_goals=5),
        replace(rec(seed=2), robot_s={"exploring": 10.0}, barren_goals=0),
    ]
    text = "\n".join(diagnostics_section(runs))
    (row,) = [line for line in text.splitlines() if line.startswith("| rgx |")]
    assert [c.strip() for c in row.strip("|").split("|")][10] == "2", "the median run's count"


def test_diagnostics_compare_finished_assignments_with_their_predicted_cost():
    from dataclasses import replace

    runs = [
        replace(rec(seed=0), robot_s={"exploring": 10.0}, assignments_cut=3,
                assignment_cost_ratios=[0.5, 2.0], subtasks_sent=6, assignments=2,
                subtasks_cut=7, subtask_cost_ratios=[9.0]),
        replace(rec(seed=1), robot_s={"exploring": 10.0}, assignments_cut=1,
                assignment_cost_ratios=[0.9], subtasks_sent=4, assignments=2),
        replace(rec(method="gre", seed=0), robot_s={"exploring": 10.0}),
    ]  # fmt: skip
    text = "\n".join(diagnostics_section(runs))
    rows = {line.split("|")[1].strip(): line for line in text.splitlines() if "| 2 |" in line}
    cells = [c.strip() for c in rows["rgx"].strip("|").split("|")]
    assert cells[13:] == ["3 / 4", "0.90", "2.50"], "the finished median, counts, re-issues"
    assert [c.strip() for c in rows["gre"].strip("|").split("|")][13:] == ["-", "-", "-"]
    csv = runs[0].csv_row()
    assert csv["assignments_finished"] == 2 and csv["assignment_cost_ratio_median"] == 1.25
    assert csv["subtasks_finished"] == 1 and csv["subtask_cost_ratio_median"] == 9.0
    assert "subtask_cost_ratios" not in csv and "assignment_cost_ratios" not in csv
    again = RunRecord.from_json(runs[0].to_json())
    assert again.assignment_cost_ratios == [0.5, 2.0] and again.assignments_cut == 3
    assert again.subtask_cost_ratios == [9.0] and again.subtasks_cut == 7
    assert (again.subtasks_sent, again.assignments) == (6, 2)


def test_diagnostics_give_the_dry_share_of_the_driving_time():
    from dataclasses import replace

    runs = [
        replace(rec(seed=0), robot_s={"standing": 50.0, "guiding": 10.0, "exploring": 30.0},
                dry_s=8.0),
        replace(rec(seed=1), robot_s={"exploring": 60.0}, dry_s=22.0),
        replace(rec(method="gre", seed=0), robot_s={"standing": 10.0}),
    ]  # fmt: skip
    text = "\n".join(diagnostics_section(runs))
    rows = {line.split("|")[1].strip(): line for line in text.splitlines() if "| 2 |" in line}
    cells = [c.strip() for c in rows["rgx"].strip("|").split("|")]
    assert cells[7] == "30%", "30 dry of 100 driving robot-seconds; standing time is not driving"
    assert [c.strip() for c in rows["gre"].strip("|").split("|")][7] == "-", "nobody drove"
    assert RunRecord.from_json(runs[1].to_json()).dry_s == 22.0
    assert runs[1].csv_row()["dry_s"] == 22.0
