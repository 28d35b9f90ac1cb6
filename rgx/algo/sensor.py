"""A 2D range sensor on a ground-truth grid, and maps revealed by it.

Used by the world simulator and by benchmarks that need a partly explored map.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import numpy.typing as npt

from rgx.algo.geodesic import geodesic_distance
from rgx.algo.grid import OCCUPIED, UNKNOWN, BoolArray, FloatArray, OccupancyGrid
from rgx.algo.kernels import beam_walk
from rgx.algo.traversable import traversable_mask

Window = tuple[slice, slice]
"""(rows, cols) slices of a grid."""


def scan(
    truth: OccupancyGrid, xy: npt.ArrayLike, range_m: float, beams: int | None = None
) -> BoolArray:
    """Cells seen by a 360-degree range sensor at ``xy`` (world metres).

    Each beam travels up to ``range_m`` and stops at (and includes) the first occupied cell.
    ``beams`` defaults to one per cell of arc at full range. The whole-grid mask of
    :func:`scan_window`.
    """
    window, seen = scan_window(truth, xy, range_m, beams)
    mask = np.zeros(truth.shape, dtype=bool)
    mask[window] = seen
    return mask


def scan_window(
    truth: OccupancyGrid, xy: npt.ArrayLike, range_m: float, beams: int | None = None
) -> tuple[Window, BoolArray]:
    """The cells :func:`scan` sees, as a window of the grid around the sensor: the
    ``(rows, cols)`` slices of ``truth`` and the mask of the seen cells in them (every
    seen cell lies in the window, which is cut to the grid).

    Works in a square of cells around the sensor's cell, big enough for every beam
    sample, so its cost does not grow with the grid. Cells outside the grid block a beam
    and are not seen.
    """
    res = truth.resolution
    n_beams = beams or max(8, math.ceil(2 * math.pi * range_m / res))
    steps = max(2, math.ceil(range_m / (0.5 * res)) + 1)
    p = np.asarray(xy, dtype=np.float64)
    rotated = truth.origin[2] != 0.0
    if not rotated:
        inv = 1.0 / res
        base_r = (p[1] - truth.origin[1]) * inv
        base_c = (p[0] - truth.origin[0]) * inv
        r_s, c_s = math.floor(base_r), math.floor(base_c)
    else:
        r_s, c_s = (int(v) for v in truth.world_to_cell(p))
    # Every sample lies within `reach` cells of the sensor's cell: at most range_m / res
    # away, plus one cell for the floor and one for rounding.
    reach = math.ceil(range_m / res) + 2
    size = 2 * reach + 1
    r0, c0 = r_s - reach, c_s - reach
    n_rows, n_cols = truth.shape
    rows = _cut(r0, size, n_rows)
    cols = _cut(c0, size, n_cols)
    # The square: occupied cells of the grid, and the outside, block a beam.
    blocking = np.ones((size, size), dtype=bool)
    inner = (slice(rows.start - r0, rows.stop - r0), slice(cols.start - c0, cols.stop - c0))
    blocking[inner] = truth.data[rows, cols] == OCCUPIED
    if not rotated:
        # Beam samples as offsets in cells from the sensor (cached), walked beam by beam
        # up to the first blocking one: the same cells as converting every sample point.
        # Outside samples land in the square's margin, which is cut off below.
        offsets = _beam_offsets(range_m, res, n_beams, steps)
        return (rows, cols), beam_walk(blocking, (base_r, base_c), offsets, (r0, c0))[inner]
    ang = np.linspace(0.0, 2 * math.pi, n_beams, endpoint=False)
    dist = np.linspace(0.0, range_m, steps)
    dirs = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    rc = truth.world_to_cell(p[None, None, :] + dist[None, :, None] * dirs[:, None, :])
    idx = ((rc[..., 0] - r0) * size + (rc[..., 1] - c0)).astype(np.intp)
    blocked = blocking.reshape(-1).take(idx)
    # Index of the first blocking sample per beam (steps if none).
    first = blocked.argmax(axis=1)
    first[~blocked[np.arange(n_beams), first]] = steps
    upto = _upto(steps).take(first, axis=0)
    seen = np.zeros(size * size, dtype=bool)
    seen[idx[upto]] = True
    return (rows, cols), seen.reshape(size, size)[inner]


def _cut(start: int, size: int, n: int) -> slice:
    """``start:start + size`` cut to ``0:n`` (possibly empty)."""
    a = min(max(0, start), n)
    return slice(a, max(a, min(n, start + size)))


@functools.lru_cache(maxsize=16)
def _upto(steps: int) -> BoolArray:
    """(steps + 1, steps): row k marks the samples 0..k of a beam (all for k = steps)."""
    table = np.arange(steps)[None, :] <= np.arange(steps + 1)[:, None]
    table.flags.writeable = False
    return table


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
    counted = reachable & (truth.data == 0)  # a free reachable cell counts once it is seen
    seen_free = 0
    for xy in points:
        if seen_free >= target:
            break
        window, seen = scan_window(truth, xy, range_m)
        part = known[window]
        new = seen & (part == UNKNOWN)
        part[new] = truth.data[window][new]
        seen_free += int(np.count_nonzero(new & counted[window]))
    return truth.with_data(known)
