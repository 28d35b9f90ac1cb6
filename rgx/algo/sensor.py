"""A 2D range sensor on a ground-truth grid, and maps revealed by it.

Used by the world simulator and by benchmarks that need a partly explored map.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import numpy.typing as npt

from rgx.algo.geodesic import geodesic_distance
from rgx.algo.grid import UNKNOWN, BoolArray, FloatArray, OccupancyGrid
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
    p = np.asarray(xy, dtype=np.float64)
    if truth.origin[2] == 0.0:
        # Beam samples as offsets in cells from the sensor (cached): the same cells as
        # converting every sample point, without building the points.
        off_x, off_y = _beam_offsets(range_m, res, n_beams, steps)
        inv = 1.0 / res
        rr = np.floor((p[1] - truth.origin[1]) * inv + off_y).astype(np.intp)
        cc = np.floor((p[0] - truth.origin[0]) * inv + off_x).astype(np.intp)
    else:
        ang = np.linspace(0.0, 2 * math.pi, n_beams, endpoint=False)
        dist = np.linspace(0.0, range_m, steps)
        dirs = np.stack([np.cos(ang), np.sin(ang)], axis=1)
        rc = truth.world_to_cell(p[None, None, :] + dist[None, :, None] * dirs[:, None, :])
        rr, cc = rc[..., 0], rc[..., 1]
    n_rows, n_cols = truth.shape
    inside = (rr >= 0) & (rr < n_rows) & (cc >= 0) & (cc < n_cols)
    flat = np.clip(rr, 0, n_rows - 1) * n_cols + np.clip(cc, 0, n_cols - 1)
    blocked = ~inside | truth.occupied.reshape(-1)[flat]
    # Index of the first blocking sample per beam (steps if none).
    first = np.where(blocked.any(axis=1), blocked.argmax(axis=1), steps)
    upto = np.arange(steps)[None, :] <= first[:, None]
    seen = upto & inside
    mask = np.zeros(n_rows * n_cols, dtype=bool)
    mask[flat[seen]] = True
    return mask.reshape(n_rows, n_cols)


@functools.lru_cache(maxsize=16)
def _beam_offsets(
    range_m: float, res: float, n_beams: int, steps: int
) -> tuple[FloatArray, FloatArray]:
    """(beams, steps) x and y offsets of the beam samples, in cells."""
    ang = np.linspace(0.0, 2 * math.pi, n_beams, endpoint=False)
    dist = np.linspace(0.0, range_m, steps) / res
    off_x = np.cos(ang)[:, None] * dist[None, :]
    off_y = np.sin(ang)[:, None] * dist[None, :]
    off_x.flags.writeable = False
    off_y.flags.writeable = False
    return off_x, off_y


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
