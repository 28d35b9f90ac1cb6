"""Voronoi-like partition of the unknown space into regions, one per surviving frontier."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
from scipy import ndimage

from rgx.algo.frontiers import Frontier, frontier_mask
from rgx.algo.grid import FREE, UNKNOWN, BoolArray, FloatArray, IntArray, OccupancyGrid
from rgx.algo.kernels import (
    bounding_box,
    label_nearest,
    near_mask,
    open_unknown_cells,
    unknown_reaches_free,
)

NO_REGION = -1


Box = tuple[int, int, int, int]
"""Rows ``r0..r1 - 1`` and columns ``c0..c1 - 1`` (see :func:`rgx.algo.kernels.bounding_box`)."""
Windowed = tuple[tuple[slice, slice], BoolArray] | None
"""A mask as a window of the map and the mask's cells there (None: no cell)."""


def open_unknown(
    grid: OccupancyGrid, roi: BoolArray | None = None, roi_box: Box | None = None
) -> BoolArray:
    """Unknown cells inside ``roi`` that a robot could still uncover: those 4-connected,
    through unknown cells (anywhere in the map), to an unknown cell beside a free cell.

    Unknown pockets sealed by obstacles (the inside of a wall or a block, a closed room)
    are nobody's work and belong to no region. Only the cells of ``roi`` in ``roi_box``
    are asked: the ROI's own bounding box (the default) asks them all, and giving it
    spares finding it.
    """
    if roi is None:
        return open_unknown_cells(grid.unknown, grid.free)
    return _full(grid.shape, _open_window(grid, roi, roi_box))


def _full(shape: tuple[int, int], found: Windowed) -> BoolArray:
    out = np.zeros(shape, dtype=bool)
    if found is not None:
        out[found[0]] = found[1]
    return out


def _open_window(grid: OccupancyGrid, roi: BoolArray, roi_box: Box | None) -> Windowed:
    """:func:`open_unknown` for the cells of ``roi`` in ``roi_box`` (by default the ROI's
    bounding box, which holds them all), in a window around them."""
    box = bounding_box(roi) if roi_box is None else roi_box
    if box is None:
        return None
    # A client's ROI is a small part of a large map: decide in a window around it, and
    # look beyond it only where the window cannot tell. In the window, a component with
    # an unknown cell beside a free cell is open (it is part of an open component of the
    # map); one without is closed unless it reaches the window's edge inside the map,
    # beyond which it may go on to free space. Such a component is followed through the
    # map's unknown cells from one of its cells, up to the first cell beside a free one.
    around = _window(grid.shape, box, 0)
    inner = bounding_box((grid.data[around] == UNKNOWN) & roi[around])
    if inner is None:
        return None
    r, c = around[0].start, around[1].start
    window = _window(grid.shape, (inner[0] + r, inner[1] + r, inner[2] + c, inner[3] + c), 1)
    cells = grid.data[window]
    unknown_w, roi_w = cells == UNKNOWN, roi[window]
    open_w = open_unknown_cells(unknown_w, cells == FREE)
    doubtful = unknown_w & ~open_w
    if doubtful[roi_w].any():
        labels, _ = ndimage.label(doubtful)  # 4-connected, as open_unknown_cells
        asked = np.unique(labels[doubtful & roi_w])
        edge = _inner_edge_cells(window, grid.shape)
        edge_labels = labels[edge[:, 0], edge[:, 1]]
        beyond, first = np.unique(edge_labels, return_index=True)
        leaves = np.isin(beyond, asked)  # labels 0 (not doubtful) are never asked
        if leaves.any():
            beyond = beyond[leaves]
            seeds = edge[first[leaves]] + (window[0].start, window[1].start)
            opened = beyond[unknown_reaches_free(grid.data, seeds)]
            if opened.size:
                open_w |= np.isin(labels, opened)
    found = open_w & roi_w
    # The window reaches a cell beyond the box on each side; those cells were not asked.
    found[: max(0, box[0] - window[0].start)] = False
    found[max(0, box[1] - window[0].start) :] = False
    found[:, : max(0, box[2] - window[1].start)] = False
    found[:, max(0, box[3] - window[1].start) :] = False
    return window, found


def _window(
    shape: tuple[int, int], box: tuple[int, int, int, int], pad: int
) -> tuple[slice, slice]:
    """The cells of ``box`` (see :func:`rgx.algo.kernels.bounding_box`) and ``pad`` more
    on each side."""
    r0, r1, c0, c1 = box
    return (
        slice(max(0, r0 - pad), min(shape[0], r1 + pad)),
        slice(max(0, c0 - pad), min(shape[1], c1 + pad)),
    )


def _inner_edge_cells(window: tuple[slice, slice], shape: tuple[int, int]) -> IntArray:
    """(m, 2) cells (window coordinates) on the edges of ``window`` that are not edges of
    the map."""
    rows, cols = window
    h, w = rows.stop - rows.start, cols.stop - cols.start
    r, c = np.arange(h), np.arange(w)
    edges = [np.zeros((0, 2), dtype=np.intp)]
    if rows.start > 0:
        edges.append(np.stack([np.zeros_like(c), c], axis=1))
    if rows.stop < shape[0]:
        edges.append(np.stack([np.full_like(c, h - 1), c], axis=1))
    if cols.start > 0:
        edges.append(np.stack([r, np.zeros_like(r)], axis=1))
    if cols.stop < shape[1]:
        edges.append(np.stack([r, np.full_like(r, w - 1)], axis=1))
    return np.concatenate(edges)


def observable_unknown(
    grid: OccupancyGrid, roi: BoolArray | None, range_m: float, roi_box: Box | None = None
) -> BoolArray:
    """The open unknown cells inside ``roi`` within ``range_m`` of a frontier cell (a free
    cell beside unknown, anywhere in the map): the unknown a robot at the frontiers can
    uncover now, which is what a region's workload counts (see
    :mod:`rgx.algo.region_graph`). ``roi_box`` as for :func:`open_unknown`."""
    return _full(grid.shape, _observable_window(grid, roi, range_m, roi_box))


def count_observable_unknown(
    grid: OccupancyGrid, roi: BoolArray | None, range_m: float, roi_box: Box | None = None
) -> int:
    """The number of cells of :func:`observable_unknown`, counted in its window (a client
    asks for its ROI's with every progress report)."""
    found = _observable_window(grid, roi, range_m, roi_box)
    return 0 if found is None else int(np.count_nonzero(found[1]))


def _observable_window(
    grid: OccupancyGrid, roi: BoolArray | None, range_m: float, roi_box: Box | None
) -> Windowed:
    # Only frontier cells within range of a target cell matter, and they lie in the
    # target's bounding box grown by the range: the distances are taken in that window
    # (the same cells, the same answer; a small ROI costs a small window).
    pad = math.ceil(range_m / grid.resolution) + 2
    if roi is None:
        target = open_unknown_cells(grid.unknown, grid.free)
        box = bounding_box(target)
        if box is None:
            return None
        target_at = (slice(0, grid.shape[0]), slice(0, grid.shape[1]))
        window = _window(grid.shape, box, pad)
        frontier = _frontier_in(grid, window)[1]
    else:
        roi_box = bounding_box(roi) if roi_box is None else roi_box
        if roi_box is None:
            return None
        # A region reaches deep into the unknown, and only its part near the known space
        # can be seen from a frontier: the ROI's cells farther than the range from every
        # frontier cell near the ROI are left out before anything is labelled.
        near_roi = _frontier_in(grid, _window(grid.shape, roi_box, pad))
        fr = bounding_box(near_roi[1])
        if fr is None:
            return None
        r, c = near_roi[0][0].start, near_roi[0][1].start
        reach = _window(grid.shape, (fr[0] + r, fr[1] + r, fr[2] + c, fr[3] + c), pad)
        asked = (
            max(roi_box[0], reach[0].start),
            min(roi_box[1], reach[0].stop),
            max(roi_box[2], reach[1].start),
            min(roi_box[3], reach[1].stop),
        )
        if asked[0] >= asked[1] or asked[2] >= asked[3]:
            return None
        found = _open_window(grid, roi, asked)
        if found is None:
            return None
        target_at, target = found
        inner = bounding_box(target)
        if inner is None:
            return None
        r, c = target_at[0].start, target_at[1].start
        box = (inner[0] + r, inner[1] + r, inner[2] + c, inner[3] + c)
        window = _window(grid.shape, box, pad)
        frontier = _in_window(near_roi, window)  # the window lies in the ROI's box + pad
    target_w = _in_window((target_at, target), window)
    return window, target_w & near_mask(frontier, range_m, grid.resolution)


def _frontier_in(
    grid: OccupancyGrid, window: tuple[slice, slice]
) -> tuple[tuple[slice, slice], BoolArray]:
    """The frontier cells of ``window``, told from the window and a cell more on each
    side."""
    outer = tuple(
        slice(max(0, w.start - 1), min(n, w.stop + 1))
        for w, n in zip(window, grid.shape, strict=True)
    )
    cells = grid.data[outer]
    inner_at = tuple(
        slice(w.start - o.start, w.stop - o.start) for w, o in zip(window, outer, strict=True)
    )
    return window, frontier_mask(cells == FREE, cells == UNKNOWN)[inner_at]


def _in_window(found: Windowed, window: tuple[slice, slice]) -> BoolArray:
    """The cells of the windowed mask ``found`` that lie in ``window``, as its mask."""
    out = np.zeros((window[0].stop - window[0].start, window[1].stop - window[1].start), bool)
    if found is None:
        return out
    at, mask = found
    lo = [max(w.start, t.start) for w, t in zip(window, at, strict=True)]
    hi = [min(w.stop, t.stop) for w, t in zip(window, at, strict=True)]
    if lo[0] < hi[0] and lo[1] < hi[1]:
        out[
            lo[0] - window[0].start : hi[0] - window[0].start,
            lo[1] - window[1].start : hi[1] - window[1].start,
        ] = mask[
            lo[0] - at[0].start : hi[0] - at[0].start, lo[1] - at[1].start : hi[1] - at[1].start
        ]
    return out


def partition_unknown(
    grid: OccupancyGrid, frontiers: Sequence[Frontier], roi: BoolArray | None = None
) -> npt.NDArray[np.int32]:
    """Label each open unknown cell inside ``roi`` (see :func:`open_unknown`) with the
    position (in ``frontiers``) of the frontier whose nearest cell is closest to it
    (Euclidean); every other cell gets ``NO_REGION``. With no frontier, nothing is labelled.

    Ties between equally distant frontiers go to one of them, deterministically.
    """
    return partition_with_depth(grid, frontiers, roi)[0]


def partition_with_depth(
    grid: OccupancyGrid, frontiers: Sequence[Frontier], roi: BoolArray | None = None
) -> tuple[npt.NDArray[np.int32], FloatArray]:
    """:func:`partition_unknown`, and for every labelled cell its distance (metres) to the
    nearest frontier cell, which is a cell of its region's frontier; inf at every other
    cell.

    The distances are taken in the bounding box of the frontier cells and the open unknown
    cells inside ``roi``, which holds every labelled cell and every cell it can be nearest
    to: a client's ROI costs a transform of about its size, not of the whole map.
    """
    labels = np.full(grid.shape, NO_REGION, dtype=np.int32)
    depth = np.full(grid.shape, np.inf)
    if not frontiers:
        return labels, depth
    cells = np.concatenate([f.cells for f in frontiers])
    if cells.shape[0] == 0:
        return labels, depth
    found: Windowed
    if roi is None:
        found = ((slice(0, grid.shape[0]), slice(0, grid.shape[1])), open_unknown(grid))
    else:
        found = _open_window(grid, roi, None)
    r0, r1 = int(cells[:, 0].min()), int(cells[:, 0].max()) + 1
    c0, c1 = int(cells[:, 1].min()), int(cells[:, 1].max()) + 1
    box = None if found is None else bounding_box(found[1])
    if box is not None and found is not None:
        at = found[0]
        r0, r1 = min(r0, box[0] + at[0].start), max(r1, box[1] + at[0].start)
        c0, c1 = min(c0, box[2] + at[1].start), max(c1, box[3] + at[1].start)
    window = (slice(r0, r1), slice(c0, c1))
    owner = np.full((r1 - r0, c1 - c0), NO_REGION, dtype=np.int32)
    for i, f in enumerate(frontiers):
        owner[f.cells[:, 0] - r0, f.cells[:, 1] - c0] = i
    near_r, near_c = ndimage.distance_transform_edt(
        owner == NO_REGION, return_distances=False, return_indices=True
    )
    # The label of each cell's nearest frontier cell, and the distance to it by the same
    # float operations as distance_transform_edt's (the offsets, squared and summed).
    label_nearest(
        (near_r, near_c),
        _in_window(found, window),
        owner,
        grid.resolution,
        labels[window],
        depth[window],
    )
    return labels, depth
