import numpy as np

from rgx.algo.grid import OccupancyGrid, grid_from_strings
from rgx.algo.sensor import partially_explored, reveal, scan


def test_scan_stops_at_the_first_wall():
    g = grid_from_strings(
        [
            "..........",
            "....#.....",
            "....#.....",
            "..........",
        ]
    )
    seen = scan(g, [1.5, 1.5], range_m=20.0)
    # The wall cells are seen; the cells right behind them (same rows) are not.
    assert seen[1, 4] and seen[2, 4]
    assert not seen[1, 6] and not seen[2, 6]
    assert seen[:, :4].all(), "everything on the robot's side of the wall is seen"


def test_scan_respects_the_range():
    g = OccupancyGrid(np.zeros((50, 50), np.int8), 0.1)
    seen = scan(g, [2.5, 2.5], range_m=1.0)
    rc = np.argwhere(seen)
    d = np.linalg.norm(g.cell_to_world(rc) - [2.5, 2.5], axis=1)
    assert d.max() <= 1.0 + 0.1
    assert seen.sum() > 0.8 * np.pi * 10 * 10


def test_reveal_and_partial_exploration():
    d = np.zeros((60, 100), np.int8)
    d[0, :] = d[-1, :] = d[:, 0] = d[:, -1] = 100
    truth = OccupancyGrid(d, 0.1)
    known = reveal(OccupancyGrid.unknown_like(truth), truth, scan(truth, [1.0, 1.0], 2.0))
    assert (known.data[known.data != -1] == truth.data[known.data != -1]).all()
    half = partially_explored(truth, [[1.0, 1.0]], 0.5, range_m=2.0)
    share = half.free.sum() / truth.free.sum()
    assert 0.5 <= share < 0.75
    assert half.data[5, 5] == 0 and half.data[50, 95] == -1
