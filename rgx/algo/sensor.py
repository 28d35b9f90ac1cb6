"""A 2D range sensor on a ground-truth grid, and maps revealed by it.

Used by the world simulator and by benchmarks that need a partly explored map.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from rgx.algo.geodesic import geodesic_distance
from rgx.algo.grid import UNKNOWN, BoolArray, OccupancyGrid
from rgx.algo.rrg import traversable_mask


def scan(
    truth: OccupancyGrid, xy: npt.ArrayLike, range_m: float, beams: int | None = None
) -> BoolArray:
    """Cells seen by a 360-degree range sensor at ``xy`` (world metres).

    Each beam travels up to ``range_m`` and stops at (and includes) the first occupied cell.
    ``beams`` defaults to one per cell of arc at full range.
    """
    res = truth.resolution
    n_beams = beams or max(8, math.ceil(2 * math.pi * range_m / res))
    steps = max(2, math.ceil(range_m / (0.5 * res)) + 1)
    ang = np.linspace(0.0, 2 * math.pi, n_beams, endpoint=False)
    dist = np.linspace(0.0, range_m, steps)
    p = np.asarray(xy, dtype=np.float64)
    pts = (
        p[None, None, :]
        + dist[None, :, None] * np.stack([np.cos(ang), np.sin(ang)], axis=1)[:, None, :]
    )
    rc = truth.world_to_cell(pts)
    inside = truth.in_bounds(rc)
    rows = np.clip(rc[..., 0], 0, truth.shape[0] - 1)
    cols = np.clip(rc[..., 1], 0, truth.shape[1] - 1)
    blocked = ~inside | truth.occupied[rows, cols]
    # Index of the first blocking sample per beam (steps if none).
    first = np.where(blocked.any(axis=1), blocked.argmax(axis=1), steps)
    upto = np.arange(steps)[None, :] <= first[:, None]
    seen = upto & inside
    mask = np.zeros(truth.shape, dtype=bool)
    mask[rows[seen], cols[seen]] = True
    return mask


def reveal(known: OccupancyGrid, truth: OccupancyGrid, seen: BoolArray) -> OccupancyGrid:
    """``known`` with the ``seen`` cells set to their true state."""
    data = known.data.copy()
    data[seen] = truth.data[seen]
    return known.with_data(data)


def partially_explored(
    truth: OccupancyGrid,
    starts_xy: npt.ArrayLike,
    fraction: float,
    range_m: float = 6.0,
    spacing_m: float = 1.0,
    robot_radius_m: float = 0.3,
) -> OccupancyGrid:
    """A map as if the robots had explored outward from ``starts_xy`` until ``fraction``
    (0..1) of the free space reachable from them is known.

    Scans are taken from points on a ``spacing_m`` lattice of the cells a robot of radius
    ``robot_radius_m`` can reach, in order of geodesic distance from the starts, so the
    known part is one blob around the starts. Deterministic.
    """
    if not 0.0 <= fraction <= 1.0:
        raise ValueError(f"fraction must be in [0, 1], got {fraction}")
    starts = np.asarray(starts_xy, dtype=np.float64).reshape(-1, 2)
    start_rc = truth.world_to_cell(starts)
    reachable = np.isfinite(geodesic_distance(truth.free, start_rc))
    target = fraction * float(reachable.sum())
    dist = geodesic_distance(traversable_mask(truth, robot_radius_m), start_rc)
    step = max(1, round(spacing_m / truth.resolution))
    lattice = np.zeros(truth.shape, dtype=bool)
    lattice[::step, ::step] = True
    cand = np.argwhere(lattice & np.isfinite(dist))
    order = np.argsort(dist[cand[:, 0], cand[:, 1]], kind="stable")
    points = np.vstack([starts, truth.cell_to_world(cand[order])])
    known = np.full(truth.shape, UNKNOWN, dtype=np.int8)
    seen_free = 0
    for xy in points:
        if seen_free >= target:
            break
        seen = scan(truth, xy, range_m)
        known[seen] = truth.data[seen]
        seen_free = int(np.count_nonzero((known == 0) & reachable))
    return truth.with_data(known)
