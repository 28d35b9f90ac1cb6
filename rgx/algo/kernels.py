"""Compiled inner loops (numba) for the grid queries the planner and the simulator repeat,
and the exact open-path TSP of a client's local route.

Each kernel computes exactly what the numpy expression it replaces computes, with the
same float operations in the same order (numba compiles without ``fastmath``, so no
reassociation and no fused multiply-adds), but walks one segment or one cell at a time
and stops at the first answer. The numpy forms stay the reference in the tests
(``tests/algo/test_kernels.py``).

``cache=True`` keeps the machine code on disk beside this module (or in numba's user
cache where that is not writable), keyed by this file's stamp, numba's version and the
CPU, so a process compiles a kernel only the first time it is used after an install or
an edit (:mod:`rgx.evaluation.precompile` does that once, before a team starts).
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np
import numpy.typing as npt
from numba import njit

BoolArray = npt.NDArray[np.bool_]
FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]

_JIT: dict[str, Any] = {"cache": True, "nogil": True, "fastmath": False, "error_model": "numpy"}


@njit(**_JIT)  # type: ignore[untyped-decorator]
def _first_invalid_cell(flat: npt.NDArray[np.int8]) -> int:
    n = flat.shape[0]
    for start in range(0, n, 4096):
        stop = min(n, start + 4096)
        bad = False
        for i in range(start, stop):  # branch-free, so that it vectorises
            v = flat[i]
            bad |= (v != 0) & (v != 100) & (v != -1)
        if bad:
            for i in range(start, stop):
                v = flat[i]
                if v != 0 and v != 100 and v != -1:
                    return i
    return -1


def valid_cells(data: npt.NDArray[np.int8]) -> bool:
    """Whether every cell of an int8 grid is 0 (free), 100 (occupied) or -1 (unknown)."""
    return bool(_first_invalid_cell(np.ascontiguousarray(data).reshape(-1)) < 0)


@njit(**_JIT)  # type: ignore[untyped-decorator]
def _segments_clear(
    a: FloatArray,
    b: FloatArray,
    mask: BoolArray,
    exempt: IntArray,
    spacing: float,
    out: BoolArray,
) -> None:
    rows, cols = mask.shape
    for i in range(a.shape[0]):
        a0, a1, b0, b1 = a[i, 0], a[i, 1], b[i, 0], b[i, 1]
        if a0 > b0 or (a0 == b0 and a1 > b1):
            s0, s1, e0, e1 = b0, b1, a0, a1
        else:
            s0, s1, e0, e1 = a0, a1, b0, b1
        d0 = e0 - s0
        d1 = e1 - s1
        length = math.sqrt(d0 * d0 + d1 * d1)
        norm = max(length, 1e-12)
        u0 = d0 / norm
        u1 = d1 / norm
        steps = max(2, math.ceil(length / spacing) + 1)
        target = exempt[i]
        clear = True
        for j in range(steps):
            along = min(j * spacing, length)
            r = math.floor(s0 + u0 * along)
            c = math.floor(s1 + u1 * along)
            inside = r >= 0 and r < rows and c >= 0 and c < cols
            if inside and mask[r, c]:
                continue
            if target >= 0:
                # The target cell counts as clear, also through a clipped outside sample.
                rc = min(max(r, 0), rows - 1)
                cc = min(max(c, 0), cols - 1)
                if rc * cols + cc == target:
                    continue
            clear = False
            break
        out[i] = clear


def segments_clear(
    a_rc: FloatArray,
    b_rc: FloatArray,
    mask: BoolArray,
    spacing_cells: float = 0.5,
    exempt_flat: IntArray | None = None,
) -> BoolArray:
    """For segments ``a[i] -> b[i]`` in continuous cell coordinates (row, col), whether
    every sample of :meth:`rgx.algo.grid.OccupancyGrid.segment_cells` lies inside the
    grid on a ``mask`` cell; a sample whose (clipped) flat cell index is
    ``exempt_flat[i]`` counts as clear (the target of a line of sight)."""
    a = np.ascontiguousarray(a_rc, dtype=np.float64).reshape(-1, 2)
    b = np.ascontiguousarray(b_rc, dtype=np.float64).reshape(-1, 2)
    out = np.empty(a.shape[0], dtype=bool)
    if a.shape[0] == 0:
        return out
    if exempt_flat is None:
        exempt = np.full(a.shape[0], -1, dtype=np.intp)
    else:
        exempt = np.ascontiguousarray(exempt_flat, dtype=np.intp)
    _segments_clear(a, b, np.ascontiguousarray(mask, dtype=np.bool_), exempt, spacing_cells, out)
    return out


@njit(**_JIT)  # type: ignore[untyped-decorator]
def _beam_walk(
    blocking: BoolArray,
    base_r: float,
    base_c: float,
    off_x: FloatArray,
    off_y: FloatArray,
    r0: int,
    c0: int,
    size: int,
    seen: BoolArray,
) -> None:
    n_beams, steps = off_x.shape
    for b in range(n_beams):
        for k in range(steps):
            r = math.floor(base_r + off_y[b, k])
            c = math.floor(base_c + off_x[b, k])
            if r < r0 or r >= r0 + size or c < c0 or c >= c0 + size:
                raise IndexError("a beam sample lies outside the scan window")
            i = (r - r0) * size + (c - c0)
            seen[i] = True
            if blocking[i]:
                break


def beam_walk(
    blocking: BoolArray,
    base_rc: tuple[float, float],
    offsets: tuple[FloatArray, FloatArray],
    corner: tuple[int, int],
) -> BoolArray:
    """The cells a fan of beams sees in a square window: each beam's samples, at cell
    ``floor(base + offset)`` (``base_rc`` and the (beams, steps) ``offsets`` in x and y,
    in cells of the grid), in order until and including the first ``blocking`` one.

    ``blocking`` is the (size, size) window whose top-left cell is ``corner`` (row, col of
    the grid); every sample must land in it (IndexError otherwise). A beam stops at its
    first blocking sample, where the vectorised form looks at every sample of every beam.
    """
    size = blocking.shape[0]
    seen = np.zeros(size * size, dtype=np.bool_)
    _beam_walk(
        np.ascontiguousarray(blocking, dtype=np.bool_).reshape(-1),
        float(base_rc[0]),
        float(base_rc[1]),
        offsets[0],
        offsets[1],
        int(corner[0]),
        int(corner[1]),
        size,
        seen,
    )
    return seen.reshape(size, size)


@njit(**_JIT)  # type: ignore[untyped-decorator]
def _stamp(cells: IntArray, half: IntArray, rows: int, cols: int, out: BoolArray) -> None:
    """Mark, around each cell, the disc whose row ``r0 + dr`` spans the columns
    ``c0 - half[dr + reach] .. c0 + half[dr + reach]`` (no row where ``half`` is -1).
    Each row of a disc is one interval, so a run of +1 at its start and -1 past its end
    marks it: O(cells x diameter) instead of O(cells x area), then one pass a row."""
    reach = (half.shape[0] - 1) // 2
    diff = np.zeros((rows, cols + 1), dtype=np.int32)
    # Only the rows and columns some disc touches need the pass at the end.
    r_lo, r_hi, c_lo, c_hi = rows, 0, cols, 0
    for i in range(cells.shape[0]):
        r0, c0 = cells[i, 0], cells[i, 1]
        for k in range(half.shape[0]):
            w = half[k]
            r = r0 + k - reach
            if w < 0 or r < 0 or r >= rows:
                continue
            lo = max(0, c0 - w)
            hi = min(cols, c0 + w + 1)
            if lo < hi:
                diff[r, lo] += 1
                diff[r, hi] -= 1
                r_lo, r_hi = min(r_lo, r), max(r_hi, r + 1)
                c_lo, c_hi = min(c_lo, lo), max(c_hi, hi)
    for r in range(r_lo, r_hi):
        run = 0
        for c in range(c_lo, c_hi):
            run += diff[r, c]
            if run > 0:
                out[r, c] = True


@njit(**_JIT)  # type: ignore[untyped-decorator]
def _boundary(mask: BoolArray) -> IntArray:
    """Cells of ``mask`` with a 4-neighbour inside the grid that is not in ``mask``."""
    rows, cols = mask.shape
    n = 0
    out = np.empty((rows * cols, 2), dtype=np.intp)
    for r in range(rows):
        for c in range(cols):
            if not mask[r, c]:
                continue
            if (
                (r > 0 and not mask[r - 1, c])
                or (r + 1 < rows and not mask[r + 1, c])
                or (c > 0 and not mask[r, c - 1])
                or (c + 1 < cols and not mask[r, c + 1])
            ):
                out[n, 0] = r
                out[n, 1] = c
                n += 1
    return out[:n].copy()


def disc_offsets(radius_m: float, resolution: float) -> tuple[IntArray, IntArray]:
    """Cell offsets (dr, dc) whose centre distance is *not* farther than ``radius_m``,
    decided as :func:`scipy.ndimage.distance_transform_edt` times ``resolution`` would
    decide ``distance > radius_m`` (the same float operations)."""
    reach = max(0, math.ceil(radius_m / resolution) + 1)
    dr, dc = np.mgrid[-reach : reach + 1, -reach : reach + 1]
    dist = np.sqrt((dr.astype(np.float64) ** 2) + (dc.astype(np.float64) ** 2)) * resolution
    near = ~(dist > radius_m)
    return dr[near].astype(np.intp), dc[near].astype(np.intp)


@functools.lru_cache(maxsize=64)
def _disc_half_widths(radius_m: float, resolution: float) -> IntArray:
    """Per row of :func:`disc_offsets`' disc (row ``dr + reach``), its half-width in
    columns, -1 for an empty row: a disc's cells in one row are one interval, symmetric
    about the centre column (the distance grows with ``|dc|``). Cached (read-only): every
    mask of one map is stamped with the same few discs."""
    off_r, off_c = disc_offsets(radius_m, resolution)
    reach = int(np.abs(off_r).max())
    half = np.full(2 * reach + 1, -1, dtype=np.intp)
    np.maximum.at(half, off_r + reach, np.abs(off_c))
    half.flags.writeable = False
    return half


def within_distance(
    cells: IntArray, shape: tuple[int, int], radius_m: float, resolution: float
) -> BoolArray:
    """Mask of the cells not farther than ``radius_m`` from any of ``cells`` (k, 2) (row,
    col), centre to centre: ``~(distance_transform_edt(~mask) * resolution > radius_m)``
    for the mask of ``cells``, without the transform."""
    out = np.zeros(shape, dtype=bool)
    if cells.shape[0] == 0:
        return out
    half = _disc_half_widths(float(radius_m), float(resolution))
    _stamp(np.ascontiguousarray(cells, dtype=np.intp), half, shape[0], shape[1], out)
    return out


def near_mask(mask: BoolArray, radius_m: float, resolution: float) -> BoolArray:
    """Cells not farther than ``radius_m`` from a cell of ``mask`` (centre to centre),
    for the cells *outside* ``mask`` (inside it the answer is True anyway). Only the
    boundary of ``mask`` is stamped: the nearest mask cell to any outside cell has a
    4-neighbour outside the mask (the step from it towards that cell)."""
    edge = _boundary(np.ascontiguousarray(mask, dtype=np.bool_))
    out = within_distance(edge, (int(mask.shape[0]), int(mask.shape[1])), radius_m, resolution)
    out |= mask
    return out


@njit(**_JIT)  # type: ignore[untyped-decorator]
def _fov_counts(
    a_rc: FloatArray,
    a_xy: FloatArray,
    b_rc: FloatArray,
    b_xy: FloatArray,
    b_flat: IntArray,
    transparent: BoolArray,
    range_m: float,
    spacing: float,
    out: IntArray,
) -> None:
    one = np.empty(1, dtype=np.bool_)
    for i in range(a_rc.shape[0]):
        n = 0
        for j in range(b_rc.shape[0]):
            dx = b_xy[j, 0] - a_xy[i, 0]
            dy = b_xy[j, 1] - a_xy[i, 1]
            if not math.sqrt(dx * dx + dy * dy) <= range_m:
                continue
            _segments_clear(
                a_rc[i : i + 1], b_rc[j : j + 1], transparent, b_flat[j : j + 1], spacing, one
            )
            if one[0]:
                n += 1
        out[i] = n


def fov_counts(
    a_rc: FloatArray,
    a_xy: FloatArray,
    b_rc: FloatArray,
    b_xy: FloatArray,
    b_flat: IntArray,
    transparent: BoolArray,
    range_m: float,
    spacing_cells: float = 0.5,
) -> IntArray:
    """For each point ``a[i]`` (continuous cell and world coordinates), how many target
    cells ``b[j]`` (their centres, in both coordinates, and flat indices) lie within
    ``range_m`` of it (``sqrt(dx * dx + dy * dy) <= range_m``) and in its line of sight:
    :func:`segments_clear` from ``a[i]`` to ``b[j]`` through ``transparent`` with the
    target cell exempt."""
    out = np.zeros(a_rc.shape[0], dtype=np.intp)
    if a_rc.shape[0] == 0 or b_rc.shape[0] == 0:
        return out
    _fov_counts(
        np.ascontiguousarray(a_rc, dtype=np.float64),
        np.ascontiguousarray(a_xy, dtype=np.float64),
        np.ascontiguousarray(b_rc, dtype=np.float64),
        np.ascontiguousarray(b_xy, dtype=np.float64),
        np.ascontiguousarray(b_flat, dtype=np.intp),
        np.ascontiguousarray(transparent, dtype=np.bool_),
        range_m,
        spacing_cells,
        out,
    )
    return out


@njit(**_JIT)  # type: ignore[untyped-decorator]
def _disc_cells(
    mask: BoolArray,
    window: IntArray,
    geometry: FloatArray,
    centre_x: float,
    centre_y: float,
    range_m: float,
) -> FloatArray:
    r0, r1, c0, c1 = window[0], window[1], window[2], window[3]
    res, ox, oy, cos, sin = geometry[0], geometry[1], geometry[2], geometry[3], geometry[4]
    out = np.empty(((r1 - r0) * (c1 - c0), 2), dtype=np.float64)
    n = 0
    for r in range(r0, r1):
        for c in range(c0, c1):
            if not mask[r, c]:
                continue
            lx = (float(c) + 0.5) * res
            ly = (float(r) + 0.5) * res
            x = ox + cos * lx - sin * ly
            y = oy + sin * lx + cos * ly
            dx = x - centre_x
            dy = y - centre_y
            if math.sqrt(dx * dx + dy * dy) <= range_m:
                out[n, 0] = x
                out[n, 1] = y
                n += 1
    return out[:n].copy()


def disc_cell_centres(
    mask: BoolArray,
    window: tuple[int, int, int, int],
    geometry: tuple[float, float, float, float, float],
    centre_xy: FloatArray,
    range_m: float,
) -> FloatArray:
    """World centres (k, 2) of the ``mask`` cells in ``window`` (r0, r1, c0, c1) within
    ``range_m`` of ``centre_xy``, in row-major order: what
    ``OccupancyGrid.cell_to_world`` of the window's ``np.nonzero`` cells, kept where
    ``np.linalg.norm(xy - centre_xy, axis=1) <= range_m``, gives. ``geometry`` is
    (resolution, origin x, origin y, cos yaw, sin yaw)."""
    return np.asarray(
        _disc_cells(
            np.ascontiguousarray(mask, dtype=np.bool_),
            np.asarray(window, dtype=np.intp),
            np.asarray(geometry, dtype=np.float64),
            float(centre_xy[0]),
            float(centre_xy[1]),
            range_m,
        )
    )


@njit(**_JIT)  # type: ignore[untyped-decorator]
def _drop_later(pairs: IntArray, keep: BoolArray) -> None:
    for k in range(pairs.shape[0]):
        if keep[pairs[k, 0]]:
            keep[pairs[k, 1]] = False


def drop_later_of_pairs(pairs: IntArray, n: int) -> BoolArray:
    """Greedy thinning: going through ``pairs`` (i, j) in order, drop j while i is kept.
    Returns the mask of the kept of ``n`` items."""
    keep = np.ones(n, dtype=bool)
    if pairs.shape[0]:
        _drop_later(np.ascontiguousarray(pairs, dtype=np.intp), keep)
    return keep


def bounding_box(mask: BoolArray) -> tuple[int, int, int, int] | None:
    """``(r0, r1, c0, c1)``: rows ``r0..r1 - 1`` and columns ``c0..c1 - 1`` hold every cell
    of ``mask``; None for an empty mask."""
    rows = np.flatnonzero(mask.any(axis=1))
    if rows.size == 0:
        return None
    cols = np.flatnonzero(mask.any(axis=0))
    return int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1


@njit(**_JIT)  # type: ignore[untyped-decorator]
def _boxes_touch_cells(
    a: FloatArray,
    b: FloatArray,
    cells: IntArray,
    start: IntArray,
    block: int,
    block_cols: int,
    rows: int,
    cols: int,
    out: BoolArray,
) -> None:
    for i in range(a.shape[0]):
        r0 = max(0, min(math.floor(a[i, 0]), math.floor(b[i, 0])) - 1)
        r1 = min(rows, max(math.floor(a[i, 0]), math.floor(b[i, 0])) + 2)
        c0 = max(0, min(math.floor(a[i, 1]), math.floor(b[i, 1])) - 1)
        c1 = min(cols, max(math.floor(a[i, 1]), math.floor(b[i, 1])) + 2)
        hit = False
        if r0 < r1 and c0 < c1:
            for br in range(r0 // block, (r1 - 1) // block + 1):
                for bc in range(c0 // block, (c1 - 1) // block + 1):
                    k = br * block_cols + bc
                    for j in range(start[k], start[k + 1]):
                        r, c = cells[j, 0], cells[j, 1]
                        if r0 <= r < r1 and c0 <= c < c1:
                            hit = True
                            break
                    if hit:
                        break
                if hit:
                    break
        out[i] = hit


def boxes_touch_cells(
    a_rc: FloatArray, b_rc: FloatArray, cells_rc: IntArray, shape: tuple[int, int]
) -> BoolArray:
    """For segments ``a[i] -> b[i]`` (continuous cell coordinates), whether one of
    ``cells_rc`` (n, 2), in a grid of ``shape``, lies in the segment's bounding box of
    cells, widened by one cell (one cell of margin: a sample's floor may stray a cell past
    an end by rounding). A segment whose box holds none has no sample on those cells (see
    :func:`segments_clear`). The cells are sorted into blocks of 16 x 16 cells, and each
    box looks only at the cells of the blocks it overlaps. A few scattered cells of a
    large map cost their number, not the map's area."""
    a = np.ascontiguousarray(a_rc, dtype=np.float64).reshape(-1, 2)
    b = np.ascontiguousarray(b_rc, dtype=np.float64).reshape(-1, 2)
    out = np.zeros(a.shape[0], dtype=bool)
    cells = np.asarray(cells_rc, dtype=np.intp).reshape(-1, 2)
    if a.shape[0] == 0 or cells.shape[0] == 0:
        return out
    block = 16
    rows, cols = int(shape[0]), int(shape[1])
    block_rows, block_cols = -(-rows // block), -(-cols // block)
    key = (cells[:, 0] // block) * block_cols + cells[:, 1] // block
    order = np.argsort(key, kind="stable")
    start = np.searchsorted(key[order], np.arange(block_rows * block_cols + 1)).astype(np.intp)
    _boxes_touch_cells(
        a, b, np.ascontiguousarray(cells[order]), start, block, block_cols, rows, cols, out
    )
    return out


@njit(**_JIT)  # type: ignore[untyped-decorator]
def _find(parent: IntArray, i: int) -> int:
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


@njit(**_JIT)  # type: ignore[untyped-decorator]
def _open_unknown(unknown: BoolArray, free: BoolArray, out: BoolArray) -> None:
    """Runs of unknown cells along the rows, joined across rows where they overlap
    (4-connectivity) with a union-find; a component is open when one of its cells has a
    free 4-neighbour."""
    rows, cols = unknown.shape
    cap = rows * ((cols + 1) // 2 + 1)
    run_row = np.empty(cap, dtype=np.intp)
    run_c0 = np.empty(cap, dtype=np.intp)
    run_c1 = np.empty(cap, dtype=np.intp)
    first = np.empty(rows + 1, dtype=np.intp)
    n = 0
    for r in range(rows):
        first[r] = n
        c = 0
        while c < cols:
            if unknown[r, c]:
                c0 = c
                while c < cols and unknown[r, c]:
                    c += 1
                run_row[n] = r
                run_c0[n] = c0
                run_c1[n] = c
                n += 1
            else:
                c += 1
    first[rows] = n
    parent = np.arange(n)
    for r in range(1, rows):
        a, a_end = first[r - 1], first[r]
        b, b_end = first[r], first[r + 1]
        while a < a_end and b < b_end:
            if run_c0[a] < run_c1[b] and run_c0[b] < run_c1[a]:
                ra, rb = _find(parent, a), _find(parent, b)
                if ra != rb:
                    parent[max(ra, rb)] = min(ra, rb)
            if run_c1[a] < run_c1[b]:
                a += 1
            else:
                b += 1
    seeded = np.zeros(n, dtype=np.bool_)
    for k in range(n):
        r, c0, c1 = run_row[k], run_c0[k], run_c1[k]
        touch = (c0 > 0 and free[r, c0 - 1]) or (c1 < cols and free[r, c1])
        c = c0
        while not touch and c < c1:
            touch = (r > 0 and free[r - 1, c]) or (r + 1 < rows and free[r + 1, c])
            c += 1
        if touch:
            seeded[_find(parent, k)] = True
    for k in range(n):
        if seeded[_find(parent, k)]:
            r = run_row[k]
            for c in range(run_c0[k], run_c1[k]):
                out[r, c] = True


def open_unknown_cells(unknown: BoolArray, free: BoolArray) -> BoolArray:
    """The ``unknown`` cells 4-connected, through ``unknown`` cells, to an unknown cell
    with a ``free`` 4-neighbour: the same mask as labelling the unknown cells and keeping
    the components that touch free space."""
    out = np.zeros(unknown.shape, dtype=bool)
    _open_unknown(
        np.ascontiguousarray(unknown, dtype=np.bool_),
        np.ascontiguousarray(free, dtype=np.bool_),
        out,
    )
    return out


@njit(**_JIT)  # type: ignore[untyped-decorator]
def _reaches_free(data: npt.NDArray[np.int8], seeds: IntArray, out: BoolArray) -> None:
    # Cell states as in rgx.algo.grid (which imports this module): -1 unknown, 0 free.
    # Each walk is breadth first: it meets the nearest cell beside a free one after the
    # cells around the seed out to that distance. A depth-first walk went straight on
    # through a large unknown component (a building not yet entered) and could cover
    # most of it before turning back to the free space beside the seed: a twelfth of a
    # live client's time in a 16-robot team. The answer is the same either way.
    rows, cols = data.shape
    seen = np.zeros(rows * cols, dtype=np.int32)  # seed number + 1 of the walk that met it
    queue = np.empty(rows * cols, dtype=np.intp)  # each cell joins one walk, once
    step_r = (-1, 1, 0, 0)
    step_c = (0, 0, -1, 1)
    for i in range(seeds.shape[0]):
        start = seeds[i, 0] * cols + seeds[i, 1]
        if seen[start] > 0:  # met by an earlier walk: the same component
            out[i] = out[seen[start] - 1]
            continue
        seen[start] = i + 1
        queue[0] = start
        head, tail = 0, 1
        found = False
        met = False  # an earlier walk's cell: its answer is this one's
        while head < tail and not found and not met:
            r = queue[head] // cols
            c = queue[head] - r * cols
            head += 1
            for k in range(4):
                rr = r + step_r[k]
                cc = c + step_c[k]
                if rr < 0 or rr >= rows or cc < 0 or cc >= cols:
                    continue
                if data[rr, cc] == 0:
                    found = True
                    break
                cell = rr * cols + cc
                if data[rr, cc] != -1:
                    continue
                if seen[cell] == 0:
                    seen[cell] = i + 1
                    queue[tail] = cell
                    tail += 1
                elif seen[cell] != i + 1:
                    # An earlier walk in this component: it went on to the first cell
                    # beside a free one, or it walked the whole component and found none.
                    found = out[seen[cell] - 1]
                    met = True
                    break
        out[i] = found


def unknown_reaches_free(data: npt.NDArray[np.int8], seeds_rc: IntArray) -> BoolArray:
    """For each seed cell (k, 2) (row, col; an unknown cell of the grid cells ``data``),
    whether its component of unknown cells (4-connected) has a cell with a free
    4-neighbour: the answer of :func:`open_unknown_cells` at the seed, from a walk that
    stops at the first such cell (a component's cost, at most, not the map's). The cells
    are read as they are: no mask of the whole map is made."""
    seeds = np.ascontiguousarray(np.asarray(seeds_rc).reshape(-1, 2), dtype=np.intp)
    out = np.zeros(seeds.shape[0], dtype=bool)
    if seeds.shape[0]:
        _reaches_free(np.ascontiguousarray(data, dtype=np.int8), seeds, out)
    return out


@njit(**_JIT)  # type: ignore[untyped-decorator]
def _pool_nth(
    mask: BoolArray, row_count: npt.NDArray[np.int64], ranks: npt.NDArray[np.int64]
) -> IntArray:
    cols = mask.shape[1]
    cum = np.cumsum(row_count)
    out = np.empty(ranks.shape[0], dtype=np.intp)
    for k in range(ranks.shape[0]):
        rank = ranks[k]
        row = np.searchsorted(cum, rank, side="right")
        left = rank - (cum[row] - row_count[row])
        col = 0
        for c in range(cols):
            if mask[row, c]:
                if left == 0:
                    col = c
                    break
                left -= 1
        out[k] = row * cols + col
    return out


def pool_nth(mask: BoolArray, row_count: npt.NDArray[np.int64], ranks: IntArray) -> IntArray:
    """Flat indices of the True cells of ``mask`` of the given ranks in row-major order
    (each below the count of True cells), ``np.flatnonzero(mask)[ranks]``; ``row_count``
    holds the True cells of each row."""
    ranks = np.asarray(ranks)
    if ranks.size and not 0 <= int(ranks.min()) <= int(ranks.max()) < int(row_count.sum()):
        raise IndexError(f"ranks must be in [0, {int(row_count.sum())})")
    return np.asarray(
        _pool_nth(
            np.ascontiguousarray(mask, dtype=np.bool_),
            np.ascontiguousarray(row_count, dtype=np.int64),
            np.ascontiguousarray(ranks, dtype=np.int64),
        )
    )


@njit(**_JIT)  # type: ignore[untyped-decorator]
def _pool_discard(mask: BoolArray, row_count: npt.NDArray[np.int64], flat: IntArray) -> int:
    cols = mask.shape[1]
    cells = mask.reshape(-1)
    removed = 0
    for k in range(flat.shape[0]):
        i = flat[k]
        if cells[i]:
            cells[i] = False
            row_count[i // cols] -= 1
            removed += 1
    return removed


def pool_discard(mask: BoolArray, row_count: npt.NDArray[np.int64], flat: IntArray) -> int:
    """Set the cells of the flat indices ``flat`` (present or not, repeated or not) False
    in ``mask`` (C-contiguous, changed in place), keep ``row_count`` (int64, in place) the
    count of True cells per row, and return how many cells were True."""
    assert mask.flags.c_contiguous and row_count.dtype == np.int64
    return int(_pool_discard(mask, row_count, np.ascontiguousarray(flat, dtype=np.intp)))


@njit(**_JIT)  # type: ignore[untyped-decorator]
def _label_nearest(
    near_r: npt.NDArray[np.int32],
    near_c: npt.NDArray[np.int32],
    inside: BoolArray,
    owner: npt.NDArray[np.int32],
    resolution: float,
    labels: npt.NDArray[np.int32],
    depth: FloatArray,
) -> None:
    h, w = inside.shape
    for i in range(h):
        for j in range(w):
            if inside[i, j]:
                tr, tc = near_r[i, j], near_c[i, j]
                labels[i, j] = owner[tr, tc]
                dr = np.float64(tr - np.int32(i))
                dc = np.float64(tc - np.int32(j))
                depth[i, j] = math.sqrt(dr * dr + dc * dc) * resolution


def label_nearest(
    near: tuple[npt.NDArray[np.int32], npt.NDArray[np.int32]],
    inside: BoolArray,
    owner: npt.NDArray[np.int32],
    resolution: float,
    labels: npt.NDArray[np.int32],
    depth: FloatArray,
) -> None:
    """At every ``inside`` cell, the label ``owner`` holds at its nearest feature cell
    (``near``: the row and column indices of a feature transform) into ``labels``, and its
    distance to that cell in metres into ``depth`` (both changed in place, views allowed):
    ``labels[inside] = owner[near_r[inside], near_c[inside]]`` and the offsets, squared and
    summed, as ``distance_transform_edt`` takes them."""
    near_r, near_c = near
    _label_nearest(
        np.asarray(near_r, dtype=np.int32),
        np.asarray(near_c, dtype=np.int32),
        np.asarray(inside, dtype=np.bool_),
        np.asarray(owner, dtype=np.int32),
        float(resolution),
        labels,
        depth,
    )


# -- a bucket grid of points, for the RRG's nearest-node queries --------------------------


@njit(**_JIT)  # type: ignore[untyped-decorator]
def _bounds(points: FloatArray) -> FloatArray:
    out = np.zeros(4)  # x min, y min, x max, y max
    if points.shape[0]:
        out[0], out[1] = points[0, 0], points[0, 1]
        out[2], out[3] = points[0, 0], points[0, 1]
    for i in range(1, points.shape[0]):
        out[0] = min(out[0], points[i, 0])
        out[1] = min(out[1], points[i, 1])
        out[2] = max(out[2], points[i, 0])
        out[3] = max(out[3], points[i, 1])
    return out


@njit(**_JIT)  # type: ignore[untyped-decorator]
def _bucket_points(
    points: FloatArray, x0: float, y0: float, cell: float, nx: int, ny: int
) -> tuple[IntArray, IntArray]:
    n = points.shape[0]
    key = np.empty(n, dtype=np.intp)
    start = np.zeros(nx * ny + 1, dtype=np.intp)
    for i in range(n):
        cx = min(max(math.floor((points[i, 0] - x0) / cell), 0), nx - 1)
        cy = min(max(math.floor((points[i, 1] - y0) / cell), 0), ny - 1)
        key[i] = cy * nx + cx
        start[key[i] + 1] += 1
    for c in range(nx * ny):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    order = np.empty(n, dtype=np.intp)
    for i in range(n):  # in index order: each bucket lists its points by index
        order[fill[key[i]]] = i
        fill[key[i]] += 1
    return start, order


@njit(**_JIT)  # type: ignore[untyped-decorator]
def _cell_of(v: float, v0: float, cell: float, n: int) -> tuple[int, float]:
    """The bucket of coordinate ``v`` along one axis (clamped into the grid) and how far
    ``v`` lies outside that bucket."""
    c = math.floor((v - v0) / cell)
    if c < 0:
        return 0, v0 - v
    if c > n - 1:
        return n - 1, v - (v0 + n * cell)
    return c, 0.0


@njit(**_JIT)  # type: ignore[untyped-decorator]
def _bucket_knn(
    points: FloatArray,
    start: IntArray,
    order: IntArray,
    grid: FloatArray,
    queries: FloatArray,
    k: int,
    bound: float,
    dist: FloatArray,
    idx: IntArray,
) -> None:
    x0, y0, cell = grid[0], grid[1], grid[2]
    nx, ny = int(grid[3]), int(grid[4])
    n = points.shape[0]
    bound2 = bound * bound
    best2 = np.empty(k, dtype=np.float64)
    besti = np.empty(k, dtype=np.intp)
    for q in range(queries.shape[0]):
        qx, qy = queries[q, 0], queries[q, 1]
        best2[:] = np.inf
        besti[:] = n
        cx, ox = _cell_of(qx, x0, cell, nx)
        cy, oy = _cell_of(qy, y0, cell, ny)
        outside = math.sqrt(ox * ox + oy * oy)
        rmax = max(cx, nx - 1 - cx, cy, ny - 1 - cy)
        for r in range(rmax + 1):
            # Every point of ring r lies at least (r - 1) cells from the query's bucket.
            low = (r - 1) * cell - outside - 1e-9 * cell
            if r > 0 and low > 0.0:
                low2 = low * low
                if best2[k - 1] < low2 or low2 >= bound2:
                    break
            for gy in range(max(cy - r, 0), min(cy + r, ny - 1) + 1):
                ring_row = gy == cy - r or gy == cy + r
                step = 1 if ring_row else 2 * r
                gx = cx - r
                while gx <= cx + r:
                    if 0 <= gx < nx:
                        c = gy * nx + gx
                        for s in range(start[c], start[c + 1]):
                            i = order[s]
                            dx = qx - points[i, 0]
                            dy = qy - points[i, 1]
                            d2 = dx * dx + dy * dy
                            if d2 >= bound2:
                                continue
                            if d2 > best2[k - 1] or (d2 == best2[k - 1] and i > besti[k - 1]):
                                continue
                            j = k - 1
                            while j > 0 and (
                                best2[j - 1] > d2 or (best2[j - 1] == d2 and besti[j - 1] > i)
                            ):
                                best2[j] = best2[j - 1]
                                besti[j] = besti[j - 1]
                                j -= 1
                            best2[j] = d2
                            besti[j] = i
                    if r == 0:
                        break
                    gx += step
        for j in range(k):
            dist[q, j] = math.sqrt(best2[j]) if best2[j] < np.inf else np.inf
            idx[q, j] = besti[j]


@njit(**_JIT)  # type: ignore[untyped-decorator]
def _bucket_ball(
    points: FloatArray,
    start: IntArray,
    order: IntArray,
    grid: FloatArray,
    queries: FloatArray,
    radius: float,
    count_only: bool,
    counts: IntArray,
    found: IntArray,
) -> None:
    x0, y0, cell = grid[0], grid[1], grid[2]
    nx, ny = int(grid[3]), int(grid[4])
    r2 = radius * radius
    at = 0
    for q in range(queries.shape[0]):
        qx, qy = queries[q, 0], queries[q, 1]
        # A hair wider than the radius: a point at the radius across a bucket edge counts.
        reach = radius + 1e-9 * cell
        gx0 = max(math.floor((qx - reach - x0) / cell), 0)
        gx1 = min(math.floor((qx + reach - x0) / cell), nx - 1)
        gy0 = max(math.floor((qy - reach - y0) / cell), 0)
        gy1 = min(math.floor((qy + reach - y0) / cell), ny - 1)
        first = at
        for gy in range(gy0, gy1 + 1):
            for gx in range(gx0, gx1 + 1):
                c = gy * nx + gx
                for s in range(start[c], start[c + 1]):
                    i = order[s]
                    dx = qx - points[i, 0]
                    dy = qy - points[i, 1]
                    if dx * dx + dy * dy <= r2:
                        if not count_only:
                            found[at] = i
                        at += 1
        counts[q] = at - first
        if not count_only:
            found[first:at].sort()


class BucketGrid:
    """Points in square buckets, for nearest-``k`` and within-radius queries that answer
    as a k-d tree over the same points does (``scipy.spatial.cKDTree.query`` and
    ``query_ball_point``: the same squared distances compared the same way). Ties in
    distance go to the lower index, where a tree's order among them depends on its shape;
    the RRG's nodes, at least ``min_spacing_m`` apart at random positions, make none.

    A query costs the buckets it looks into, so it is cheap where points are dense around
    it, as the RRG's nodes are around the points its growth asks about; building is one
    pass over the points, so a grid is rebuilt rather than updated.
    """

    def __init__(self, points: FloatArray, cell: float) -> None:
        pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 2)
        self.points = pts
        box = _bounds(pts)  # numpy's min and max along axis 0 cost 10 times more
        lo, hi = box[:2], box[2:]
        nx = math.floor((hi[0] - lo[0]) / cell) + 1
        ny = math.floor((hi[1] - lo[1]) / cell) + 1
        self._grid = np.array([lo[0], lo[1], cell, nx, ny], dtype=np.float64)
        self._start, self._order = _bucket_points(pts, lo[0], lo[1], cell, nx, ny)

    @property
    def size(self) -> int:
        return int(self.points.shape[0])

    def query(
        self, queries: FloatArray, k: int, distance_upper_bound: float = np.inf
    ) -> tuple[FloatArray, IntArray]:
        """(m, k) distances and indices of the ``k`` nearest points strictly closer than
        ``distance_upper_bound``, nearest first; missing ones get inf and :attr:`size`."""
        q = np.ascontiguousarray(queries, dtype=np.float64).reshape(-1, 2)
        dist = np.empty((q.shape[0], k))
        idx = np.empty((q.shape[0], k), dtype=np.intp)
        _bucket_knn(
            self.points, self._start, self._order, self._grid, q, k,
            float(distance_upper_bound), dist, idx,
        )  # fmt: skip
        return dist, idx

    def within(self, queries: FloatArray, radius: float) -> tuple[IntArray, IntArray]:
        """Every (query, point) pair at most ``radius`` apart, as the row in ``queries``
        and the point's index, ordered by row and then index."""
        q = np.ascontiguousarray(queries, dtype=np.float64).reshape(-1, 2)
        counts = np.empty(q.shape[0], dtype=np.intp)
        args = (self.points, self._start, self._order, self._grid, q, float(radius))
        _bucket_ball(*args, True, counts, np.empty(0, dtype=np.intp))
        found = np.empty(int(counts.sum()), dtype=np.intp)
        _bucket_ball(*args, False, counts, found)
        return np.repeat(np.arange(q.shape[0]), counts), found


# -- routing -------------------------------------------------------------------------------


@njit(**_JIT)  # type: ignore[untyped-decorator]
def _held_karp(start: FloatArray, region: FloatArray, end: FloatArray, seq: IntArray) -> float:
    """Held-Karp dynamic programme over subsets: the cheapest open path from the robot
    through every one of the n nodes (``start[j]`` to enter j first, ``region[i, j]`` from
    i to j, ``end[j]`` to stop at j). Writes the order into ``seq``; returns its cost (inf
    when none is finite). Ties go to the lowest index met first."""
    n = start.shape[0]
    full = 1 << n
    dp = np.full((full, n), np.inf)
    parent = np.full((full, n), -1, dtype=np.int64)
    for j in range(n):
        dp[1 << j, j] = start[j]
    for mask in range(1, full):  # every subset before its supersets
        for j in range(n):
            cur = dp[mask, j]
            if (mask >> j) & 1 == 0 or cur == np.inf:
                continue
            for k in range(n):
                if (mask >> k) & 1:
                    continue
                nxt = mask | (1 << k)
                c = cur + region[j, k]
                if c < dp[nxt, k]:
                    dp[nxt, k] = c
                    parent[nxt, k] = j
    best = np.inf
    last = -1
    for j in range(n):
        c = dp[full - 1, j] + end[j]
        if c < best:
            best = c
            last = j
    mask = full - 1
    i = n - 1
    j = last
    while j >= 0 and i >= 0:
        seq[i] = j
        prev = parent[mask, j]
        mask ^= 1 << j
        j = prev
        i -= 1
    return best


HELD_KARP_MAX_NODES = 13
"""Above this many nodes the table (2^n x n) outgrows a few milliseconds."""


def open_path_held_karp(
    start: FloatArray, region: FloatArray, end: FloatArray
) -> tuple[IntArray, float]:
    """The exact cheapest open path through every node (see :func:`_held_karp`) and its
    cost, for at most :data:`HELD_KARP_MAX_NODES` nodes; the cost is inf (and the order
    meaningless) when no path has a finite cost."""
    n = int(start.shape[0])
    if n > HELD_KARP_MAX_NODES:
        raise ValueError(f"Held-Karp is for at most {HELD_KARP_MAX_NODES} nodes, got {n}")
    seq = np.zeros(n, dtype=np.intp)
    if n == 0:
        return seq, 0.0
    cost = _held_karp(
        np.ascontiguousarray(start, dtype=np.float64),
        np.ascontiguousarray(region, dtype=np.float64),
        np.ascontiguousarray(end, dtype=np.float64),
        seq,
    )
    return seq, float(cost)


@njit(**_JIT)  # type: ignore[untyped-decorator]
def _unknown_in_view(
    points_rc: FloatArray,
    data: npt.NDArray[np.int8],
    range_cells: float,
    n_beams: int,
    mask: BoolArray,
    masked: bool,
    out: FloatArray,
) -> None:
    rows, cols = data.shape
    d_theta = 2.0 * math.pi / n_beams
    steps = math.floor(range_cells)
    for i in range(points_rc.shape[0]):
        total = 0.0
        for b in range(n_beams):
            dy = math.sin(b * d_theta)
            dx = math.cos(b * d_theta)
            for k in range(1, steps + 1):
                r = math.floor(points_rc[i, 0] + dy * k)
                c = math.floor(points_rc[i, 1] + dx * k)
                if r < 0 or r >= rows or c < 0 or c >= cols:
                    break
                v = data[r, c]
                if v > 0:  # occupied: the beam stops here
                    break
                if v < 0 and (not masked or mask[r, c]):
                    # unknown: the ring sample k cells out stands for k * dtheta cells
                    total += k * d_theta
        out[i] = total


def unknown_in_view(
    points_rc: FloatArray,
    data: npt.NDArray[np.int8],
    range_cells: float,
    n_beams: int,
    mask: BoolArray | None = None,
) -> FloatArray:
    """For each point (continuous row, col), an estimate of how many unknown cells of the
    grid ``data`` (``rgx.algo.grid`` states) a range sensor there would see if every
    unknown cell were free: ``n_beams`` beams, sampled every cell up to ``range_cells``,
    each stopped by the first occupied cell or the grid's edge. A sample on an unknown cell
    k cells out counts for the k * (2 pi / n_beams) cells of its ring segment, so the sum
    estimates an area (in cells) whatever the beam count. With ``mask`` (the grid's
    shape), only the unknown cells inside it count."""
    pts = np.ascontiguousarray(points_rc, dtype=np.float64).reshape(-1, 2)
    out = np.zeros(pts.shape[0], dtype=np.float64)
    masked = mask is not None
    inside = np.ascontiguousarray(mask, dtype=np.bool_) if masked else np.zeros((1, 1), np.bool_)
    if pts.shape[0]:
        _unknown_in_view(
            pts, np.ascontiguousarray(data), float(range_cells), int(n_beams), inside, masked, out
        )
    return out


@njit(**_JIT)  # type: ignore[untyped-decorator]
def _heap_sift_up(
    heap: IntArray, keys: FloatArray, pos: IntArray, i: int, item: int, key: float
) -> None:
    """Place ``item`` with ``key`` at slot ``i`` of the indexed heap, or above it."""
    while i > 0:
        parent = (i - 1) // 2
        if keys[parent] <= key:
            break
        heap[i] = heap[parent]
        keys[i] = keys[parent]
        pos[heap[i]] = i
        i = parent
    heap[i] = item
    keys[i] = key
    pos[item] = i


@njit(**_JIT)  # type: ignore[untyped-decorator]
def _heap_pop_root(heap: IntArray, keys: FloatArray, pos: IntArray, size: int) -> int:
    """Remove the root of the indexed heap (read it before the call); the new size."""
    size -= 1
    if size == 0:
        return 0
    item, key = heap[size], keys[size]
    i = 0
    while True:
        child = 2 * i + 1
        if child >= size:
            break
        if child + 1 < size and keys[child + 1] < keys[child]:
            child += 1
        if keys[child] >= key:
            break
        heap[i] = heap[child]
        keys[i] = keys[child]
        pos[heap[i]] = i
        i = child
    heap[i] = item
    keys[i] = key
    pos[item] = i
    return size


@njit(**_JIT)  # type: ignore[untyped-decorator]
def _dijkstra_until_targets(
    indptr: IntArray,
    indices: IntArray,
    weights: FloatArray,
    sources: IntArray,
    target_slot: IntArray,
    n_targets: int,
    out: FloatArray,
    pred: npt.NDArray[np.int32],
) -> None:
    # An indexed heap: each node holds at most one entry, whose key falls as shorter
    # paths are found (a lazy heap pushed one entry per improvement, several per node on
    # a graph of 20 arcs a node). Only the first pred.shape[0] sources keep predecessors.
    n = indptr.shape[0] - 1
    dist = np.empty(n, dtype=np.float64)
    state = np.zeros(n, dtype=np.int8)  # 0: not reached, 1: in the heap, 2: settled
    pos = np.empty(n, dtype=np.intp)
    heap = np.empty(n, dtype=np.intp)
    keys = np.empty(n, dtype=np.float64)
    n_paths = pred.shape[0]
    for s in range(sources.shape[0]):
        dist[:] = np.inf
        state[:] = 0
        paths = s < n_paths
        src = sources[s]
        dist[src] = 0.0
        state[src] = 1
        _heap_sift_up(heap, keys, pos, 0, src, 0.0)
        size = 1
        left = n_targets
        while size > 0 and left > 0:
            u = heap[0]
            d = keys[0]
            size = _heap_pop_root(heap, keys, pos, size)
            state[u] = 2
            if target_slot[u] >= 0:
                out[s, target_slot[u]] = d
                left -= 1
            for a in range(indptr[u], indptr[u + 1]):
                v = indices[a]
                if state[v] == 2:
                    continue
                nd = d + weights[a]
                if nd < dist[v]:
                    dist[v] = nd
                    if paths:
                        pred[s, v] = u
                    if state[v] == 0:
                        state[v] = 1
                        _heap_sift_up(heap, keys, pos, size, v, nd)
                        size += 1
                    else:
                        _heap_sift_up(heap, keys, pos, pos[v], v, nd)


def _spread_bits(v: npt.NDArray[np.uint64]) -> npt.NDArray[np.uint64]:
    """The low 32 bits of each value, one bit apart (bit i to bit 2 i)."""
    v = v & np.uint64(0xFFFFFFFF)
    for shift, mask in (
        (16, 0x0000FFFF0000FFFF),
        (8, 0x00FF00FF00FF00FF),
        (4, 0x0F0F0F0F0F0F0F0F),
        (2, 0x3333333333333333),
        (1, 0x5555555555555555),
    ):
        v = (v | (v << np.uint64(shift))) & np.uint64(mask)
    return v


def morton_order(cells_rc: IntArray) -> IntArray:
    """The order of the cells (n, 2; non-negative) along a Z-order curve: cells near each
    other in the plane come near each other in the order (ties keep their order)."""
    rc = np.asarray(cells_rc, dtype=np.int64).reshape(-1, 2)
    if rc.shape[0] and rc.min() < 0:
        raise ValueError("morton_order needs non-negative cells")
    u = rc.astype(np.uint64)
    code = _spread_bits(u[:, 0]) << np.uint64(1) | _spread_bits(u[:, 1])
    return np.argsort(code, kind="stable").astype(np.intp)


@njit(**_JIT)  # type: ignore[untyped-decorator]
def _renumbered_csr(
    indptr: IntArray, indices: IntArray, weights: FloatArray, order: IntArray, rank: IntArray
) -> tuple[IntArray, IntArray, FloatArray]:
    """The CSR graph with node ``order[i]`` renamed ``i`` (``rank`` is the inverse); each
    row keeps its arcs in their order."""
    n = order.shape[0]
    ptr = np.zeros(n + 1, dtype=np.intp)
    for i in range(n):
        u = order[i]
        ptr[i + 1] = ptr[i] + indptr[u + 1] - indptr[u]
    idx = np.empty(indices.shape[0], dtype=np.intp)
    w = np.empty(indices.shape[0], dtype=np.float64)
    for i in range(n):
        u = order[i]
        j = ptr[i]
        for a in range(indptr[u], indptr[u + 1]):
            idx[j] = rank[indices[a]]
            w[j] = weights[a]
            j += 1
    return ptr, idx, w


def shortest_paths_to_targets(
    indptr: IntArray,
    indices: IntArray,
    weights: FloatArray,
    sources: IntArray,
    targets: IntArray,
    paths_from: int | None = None,
    cells_rc: IntArray | None = None,
) -> tuple[FloatArray, npt.NDArray[np.int32]]:
    """Dijkstra from each of ``sources`` over a CSR graph (arc weights > 0), stopped when
    every one of ``targets`` is settled: the (sources, targets) distances (inf for a
    target not reached) and the predecessor rows (-9999 where none) of the first
    ``paths_from`` sources (default all; the planner walks only the robots' paths).

    The distances are :func:`scipy.sparse.csgraph.dijkstra`'s, by the same float
    operations (a settled node's distance is the least ``dist[u] + w`` over its settled
    in-neighbours, whatever the order among ties), and so is the predecessor on the
    shortest path to every settled node, but for exact ties between two paths. A search
    whose targets lie near its source, as a client's ROI does, settles the nodes around
    them and not the whole graph.

    With ``cells_rc`` (a grid cell per node), the search runs on the graph renumbered
    along a Z-order curve of the cells, so that nodes near each other in the plane lie
    near each other in memory: an RRG's nodes are numbered as they were grown, all over
    the map, and a search over 20,000 of them spent its time waiting for memory (the
    renumbered one took 0.6-0.7 of the time on the 200 x 200 m warehouse). The answer is
    the same, but for the predecessor among exact ties.
    """
    n = indptr.shape[0] - 1
    src = np.ascontiguousarray(sources, dtype=np.intp)
    tgt = np.asarray(targets, dtype=np.intp)
    if np.unique(tgt).shape[0] != tgt.shape[0]:
        raise ValueError("targets must be distinct")
    n_paths = src.shape[0] if paths_from is None else int(paths_from)
    if not 0 <= n_paths <= src.shape[0]:
        raise ValueError(f"paths_from {paths_from} is not within 0..{src.shape[0]}")
    ptr = np.ascontiguousarray(indptr, dtype=np.intp)
    idx = np.ascontiguousarray(indices, dtype=np.intp)
    w = np.ascontiguousarray(weights, dtype=np.float64)
    order: IntArray | None = None
    if cells_rc is not None:
        cells = np.asarray(cells_rc).reshape(-1, 2)
        if cells.shape[0] != n:
            raise ValueError(f"cells_rc has {cells.shape[0]} cells for {n} nodes")
        order = morton_order(cells)
        rank = np.empty(n, dtype=np.intp)
        rank[order] = np.arange(n)
        ptr, idx, w = _renumbered_csr(ptr, idx, w, order, rank)
        src, tgt = rank[src], rank[tgt]
    slot = np.full(n, -1, dtype=np.intp)
    slot[tgt] = np.arange(tgt.shape[0])
    out = np.full((src.shape[0], tgt.shape[0]), np.inf)
    pred = np.full((n_paths, n), -9999, dtype=np.int32)
    if src.shape[0] and n:
        _dijkstra_until_targets(ptr, idx, w, src, slot, int(tgt.shape[0]), out, pred)
    if order is not None:
        # Back to the caller's numbers: row i of the renumbered search is node order[i].
        reached = pred >= 0
        back = np.where(reached, order[np.where(reached, pred, 0)], pred).astype(np.int32)
        pred = back[:, rank]
    return out, pred


@njit(**_JIT)  # type: ignore[untyped-decorator]
def _cells_near(
    cells: IntArray,
    others: IntArray,
    start: IntArray,
    block: int,
    r_lo: int,
    c_lo: int,
    block_rows: int,
    block_cols: int,
    reach: int,
    out: BoolArray,
) -> None:
    for i in range(cells.shape[0]):
        r, c = cells[i, 0], cells[i, 1]
        br, bc = (r - r_lo) // block, (c - c_lo) // block
        hit = False
        for rr in range(max(0, br - 1), min(block_rows, br + 2)):
            for cc in range(max(0, bc - 1), min(block_cols, bc + 2)):
                k = rr * block_cols + cc
                for j in range(start[k], start[k + 1]):
                    if abs(others[j, 0] - r) <= reach and abs(others[j, 1] - c) <= reach:
                        hit = True
                        break
                if hit:
                    break
            if hit:
                break
        out[i] = hit


def cells_near(cells_rc: IntArray, others_rc: IntArray, reach: int) -> BoolArray:
    """For each cell (n, 2), whether one of ``others_rc`` (m, 2) lies within ``reach``
    cells of it in both rows and columns. The others are sorted into blocks of ``reach``
    cells, and each cell looks at the blocks around its own: O(n + m), not O(n m)."""
    cells = np.ascontiguousarray(np.asarray(cells_rc).reshape(-1, 2), dtype=np.intp)
    others = np.asarray(others_rc, dtype=np.intp).reshape(-1, 2)
    out = np.zeros(cells.shape[0], dtype=bool)
    if cells.shape[0] == 0 or others.shape[0] == 0:
        return out
    block = max(1, int(reach))
    r_lo, c_lo = int(others[:, 0].min()), int(others[:, 1].min())
    block_rows = (int(others[:, 0].max()) - r_lo) // block + 1
    block_cols = (int(others[:, 1].max()) - c_lo) // block + 1
    key = ((others[:, 0] - r_lo) // block) * block_cols + (others[:, 1] - c_lo) // block
    order = np.argsort(key, kind="stable")
    start = np.searchsorted(key[order], np.arange(block_rows * block_cols + 1)).astype(np.intp)
    _cells_near(
        cells,
        np.ascontiguousarray(others[order]),
        start,
        block,
        r_lo,
        c_lo,
        block_rows,
        block_cols,
        int(reach),
        out,
    )
    return out


@njit(**_JIT)  # type: ignore[untyped-decorator]
def _grid_csr(
    passable: BoolArray, indptr: npt.NDArray[np.int32], fill: bool
) -> tuple[npt.NDArray[np.int32], FloatArray]:
    rows, cols = passable.shape
    total = indptr[rows * cols] if fill else 0
    indices = np.empty(total, dtype=np.int32)
    data = np.empty(total, dtype=np.float64)
    diagonal = math.sqrt(2.0)
    k = 0
    for r in range(rows):
        for c in range(cols):
            if fill:
                k = indptr[r * cols + c]
            n = 0
            if passable[r, c]:
                # The neighbours in the order of their flat indices (a CSR row's order).
                for dr in (-1, 0, 1):
                    rr = r + dr
                    if rr < 0 or rr >= rows:
                        continue
                    for dc in (-1, 0, 1):
                        cc = c + dc
                        if (dr == 0 and dc == 0) or cc < 0 or cc >= cols:
                            continue
                        if not passable[rr, cc]:
                            continue
                        if dr != 0 and dc != 0 and not (passable[rr, c] and passable[r, cc]):
                            continue  # a diagonal step never cuts a wall corner
                        if fill:
                            indices[k + n] = rr * cols + cc
                            data[k + n] = diagonal if dr != 0 and dc != 0 else 1.0
                        n += 1
            if not fill:
                indptr[r * cols + c + 1] = n
    return indices, data


def grid_csr(
    passable: BoolArray,
) -> tuple[npt.NDArray[np.int32], npt.NDArray[np.int32], FloatArray]:
    """(indptr, indices, data) of the 8-connected graph of the ``passable`` cells (flat
    indices, lengths in cells; a diagonal step needs both cells beside it passable), in
    the canonical CSR form: each row's columns sorted, no duplicates."""
    cells = np.ascontiguousarray(passable, dtype=np.bool_)
    indptr = np.zeros(cells.size + 1, dtype=np.int32)
    _grid_csr(cells, indptr, False)
    np.cumsum(indptr, out=indptr)
    indices, data = _grid_csr(cells, indptr, True)
    return indptr, indices, data
