import math

import numpy as np
import pytest

from rgx.algo.bounds import OCTILE_STRETCH, exploration_lower_bound, observable_mask
from rgx.algo.grid import OccupancyGrid


def corridor(length_cells: int = 300, width_cells: int = 12) -> OccupancyGrid:
    d = np.full((width_cells + 2, length_cells + 2), 100, np.int8)
    d[1:-1, 1:-1] = 0
    return OccupancyGrid(d, 0.1)


def test_observable_excludes_a_sealed_room_and_includes_the_walls_seen():
    g = corridor(100)
    d = g.data.copy()
    d[4:10, 60:70] = 100
    d[6:8, 63:67] = 0  # a free room inside a solid block: never seen
    g = g.with_data(d)
    obs = observable_mask(g, [[0.5, 0.7]], 6.0, 0.2)
    assert not obs[6:8, 63:67].any()
    assert obs[1:-1, 1:50].all() and obs[0, 1:50].all(), "free cells and the walls in range"


def test_reach_bound_of_a_corridor_is_its_length_less_the_range():
    g = corridor(300)  # 30 m long, start near one end
    start = [[0.5, 0.7]]
    obs = observable_mask(g, start, 6.0, 0.2)
    lb = exploration_lower_bound(g, start, obs, sensor_range_m=6.0, speed_mps=1.0)
    far = 30.1 - 0.5  # the far wall from the start, metres
    r = 6.0 + math.sqrt(2) * 0.1
    assert lb.reach_s == pytest.approx(far / OCTILE_STRETCH - r, abs=0.3)
    assert lb.reach_s < far - 6.0, "the bound may only be loose, never above the truth"
    # Twice as fast: half the time. Two robots at the same start: no faster to reach.
    fast = exploration_lower_bound(g, start, obs, sensor_range_m=6.0, speed_mps=2.0)
    assert fast.reach_s == pytest.approx(lb.reach_s / 2)
    two = exploration_lower_bound(g, start * 2, obs, sensor_range_m=6.0, speed_mps=1.0)
    assert two.reach_s == pytest.approx(lb.reach_s)
    assert two.sweep_s <= lb.sweep_s == 0.0, "42 m2 is less than one scan disc"
    assert lb.time_s == max(lb.reach_s, lb.sweep_s)


def test_sweep_bound_counts_the_area_per_robot():
    g = OccupancyGrid(np.zeros((400, 400), np.int8), 0.1)  # 40 x 40 m, no walls
    start = [[20.0, 20.0]]
    obs = np.ones(g.shape, bool)
    lb = exploration_lower_bound(g, start, obs, sensor_range_m=2.0, speed_mps=1.0)
    r = 2.0 + math.sqrt(2) * 0.1
    assert lb.sweep_s == pytest.approx((1600.0 - math.pi * r * r) / (2 * r), rel=1e-3)
    assert lb.time_s == lb.sweep_s, "a big open area: sweeping dominates reaching"


def test_bad_arguments():
    g = corridor(50)
    obs = np.ones(g.shape, bool)
    with pytest.raises(ValueError, match="positive"):
        exploration_lower_bound(g, [[0.5, 0.7]], obs, sensor_range_m=6.0, speed_mps=0.0)
    with pytest.raises(ValueError, match="start"):
        exploration_lower_bound(g, np.zeros((0, 2)), obs, sensor_range_m=6.0, speed_mps=1.0)
    empty = exploration_lower_bound(
        g, [[0.5, 0.7]], np.zeros(g.shape, bool), sensor_range_m=6.0, speed_mps=1.0
    )
    assert empty.time_s == 0.0
