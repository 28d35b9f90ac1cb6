"""Shared maps for the planner tests (imported by the test modules of this folder)."""

from __future__ import annotations

import numpy as np

from rgx.algo.grid import OCCUPIED, FloatArray, OccupancyGrid
from rgx.algo.planner import Plan, RobotAssignment
from rgx.algo.rrg import segments_free


def rooms(seed: int, rows: int = 80, cols: int = 120) -> OccupancyGrid:
    """A walled 12 m x 8 m map with random blocks (0.1 m cells), start area kept clear."""
    rng = np.random.default_rng(seed)
    d = np.zeros((rows, cols), np.int8)
    d[:2, :] = d[-2:, :] = d[:, :2] = d[:, -2:] = OCCUPIED
    for _ in range(rng.integers(3, 9)):
        r, c = rng.integers(2, rows - 10), rng.integers(15, cols - 10)
        d[r : r + rng.integers(3, 15), c : c + rng.integers(3, 15)] = OCCUPIED
    return OccupancyGrid(d, 0.1)


def add_pocket(d: np.ndarray, r: int, c: int) -> None:
    """Clutter around cell (r, c) of ``d`` (in place): a 3 x 3 free pocket walled 0.2 m
    from its centre, open at the top, with a cap above the opening so that the way out
    turns sideways and no straight line leaves the pocket."""
    d[r - 2 : r + 3, c - 2 : c + 3] = OCCUPIED
    d[r - 1 : r + 2, c - 1 : c + 2] = 0
    d[r - 2, c] = 0
    d[r - 4, c - 2 : c + 3] = OCCUPIED


def check_guide_path(p: Plan, a: RobotAssignment, grid: OccupancyGrid) -> FloatArray | None:
    """The assignment's guide path, checked: empty without a region, else from the robot
    to its first region's viewpoint through free cells only (None when empty)."""
    if not a.regions:
        assert a.guide_path_xy.shape == (0, 2)
        return None
    path = a.guide_path_xy
    assert np.allclose(path[0], p.robots_xy[a.robot])
    assert np.allclose(path[-1], p.graph.regions[a.regions[0]].viewpoint_xy)
    assert segments_free(grid, grid.free, path[:-1], path[1:]).all()
    return path
