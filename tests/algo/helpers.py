"""Shared maps for the planner tests (imported by the test modules of this folder)."""

from __future__ import annotations

import numpy as np

from rgx.algo.grid import OCCUPIED, OccupancyGrid


def rooms(seed: int, rows: int = 80, cols: int = 120) -> OccupancyGrid:
    """A walled 12 m x 8 m map with random blocks (0.1 m cells), start area kept clear."""
    rng = np.random.default_rng(seed)
    d = np.zeros((rows, cols), np.int8)
    d[:2, :] = d[-2:, :] = d[:, :2] = d[:, -2:] = OCCUPIED
    for _ in range(rng.integers(3, 9)):
        r, c = rng.integers(2, rows - 10), rng.integers(15, cols - 10)
        d[r : r + rng.integers(3, 15), c : c + rng.integers(3, 15)] = OCCUPIED
    return OccupancyGrid(d, 0.1)
