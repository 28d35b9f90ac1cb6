"""bench/phases.py: the time to each coverage share, and the paired comparison."""

import importlib.util
import math
from pathlib import Path

import pytest

_PATH = Path(__file__).resolve().parents[2] / "bench" / "phases.py"
_spec = importlib.util.spec_from_file_location("phases", _PATH)
assert _spec is not None and _spec.loader is not None
phases = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(phases)


def record(method, seed, aet, curve, robots=2, **kw):
    return {
        "method": method, "map": "m", "robots": robots, "seed": seed, "outcome": "complete",
        "aet_s": aet, "curve": curve, "aor": 1.5, "adt_m": 10.0, **kw,
    }  # fmt: skip


def test_the_time_to_a_share_is_the_first_sample_at_or_above_it():
    curve = [[0.0, 0.2], [1.0, 0.5], [2.0, 0.79], [3.0, 0.8], [4.0, 0.99]]
    assert phases.time_to(curve, 0.5, 4.0) == 1.0
    assert phases.time_to(curve, 0.8, 4.0) == 3.0
    assert phases.time_to(curve, 0.995, 4.0) == 4.0, "never reached: the AET"


def test_the_summary_takes_geometric_means_and_the_area_per_metre():
    curve_a = [[0.0, 0.1], [10.0, 0.5], [20.0, 0.8], [30.0, 0.9], [40.0, 0.95], [50.0, 0.98]]
    curve_b = [[0.0, 0.1], [40.0, 0.5], [80.0, 0.8], [120.0, 0.9], [160.0, 0.95], [200.0, 0.98]]
    rows = [
        record("rgx", 0, 60.0, curve_a, observable_m2=100.0, coverage=0.99),
        record("rgx", 1, 240.0, curve_b, observable_m2=100.0, coverage=0.99),
        record("gre", 0, 70.0, curve_a),  # no observable area: no area per metre
        {**record("gre", 1, 80.0, curve_a), "outcome": "time_cap"},  # left out
    ]
    lines = phases.summarise(rows)
    gre, rgx = lines[2].split(" | "), lines[3].split(" | ")
    assert rgx[:3] == ["| 2", "rgx", "2"]
    assert float(rgx[3]) == pytest.approx(20.0), "sqrt(10 * 40)"
    assert float(rgx[8]) == pytest.approx(120.0), "sqrt(60 * 240)"
    assert float(rgx[10].rstrip(" |")) == pytest.approx(100 * 0.99 * 1.5 / (2 * 10.0), abs=0.01)
    assert gre[2] == "1" and gre[10].startswith("-")


def test_paired_ratios_follow_each_run_to_its_base():
    base = [record("rgx", 0, 100.0, [[0.0, 0.1], [50.0, 0.5], [90.0, 0.99]])]
    base.append(record("gre", 0, 10.0, [[0.0, 0.99]]))  # not rgx: ignored
    other = [record("rgx", 0, 110.0, [[0.0, 0.1], [25.0, 0.5], [99.0, 0.99]])]
    other.append(record("rgx", 7, 50.0, [[0.0, 0.99]]))  # no base run: ignored
    lines = phases.paired(base, other)
    cells = lines[2].strip("| ").split(" | ")
    assert cells[:2] == ["2", "1"]
    assert float(cells[2]) == pytest.approx(0.5), "half the time to 50%"
    assert float(cells[-1]) == pytest.approx(1.1), "AET"
    assert math.isclose(float(cells[3]), 99 / 90, rel_tol=1e-3), "80%: the 99% sample"
