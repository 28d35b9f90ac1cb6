"""Frontier detection and clustering.

A *frontier cell* is a free cell with an unknown 4-neighbour inside the region of interest.
Frontier cells are grouped 8-connected and split so that no cluster is wider (largest
distance between two of its cell centres) than the sensor radius.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.spatial import ConvexHull, QhullError
from scipy.spatial.distance import pdist

from rgx.algo.grid import BoolArray, FloatArray, IntArray, OccupancyGrid
from rgx.algo.kernels import bounding_box

_EIGHT = np.ones((3, 3), dtype=bool)


@dataclass(frozen=True, eq=False)
class Frontier:
    """A cluster of frontier cells.

    Attributes:
        index: position in the list returned by :func:`cluster_frontiers`.
        cells: (n, 2) cells as (row, col).
        centroid_xy: mean of the cell centres, world metres.
        width_m: largest distance between two cell centres, metres (<= the cluster limit).
    """

    index: int
    cells: IntArray
    centroid_xy: FloatArray
    width_m: float

    @property
    def size(self) -> int:
        return int(self.cells.shape[0])


def detect_frontier_cells(grid: OccupancyGrid, roi: BoolArray | None = None) -> BoolArray:
    """Mask of free cells that have an unknown 4-neighbour inside ``roi`` (None: everywhere)."""
    unknown = grid.unknown if roi is None else grid.unknown & roi
    return frontier_mask(grid.free, unknown)


def frontier_mask(free: BoolArray, unknown: BoolArray) -> BoolArray:
    """Mask of ``free`` cells with an ``unknown`` 4-neighbour (the two masks of a grid,
    or of the same window of one)."""
    near = np.zeros_like(unknown)
    near[1:, :] |= unknown[:-1, :]
    near[:-1, :] |= unknown[1:, :]
    near[:, 1:] |= unknown[:, :-1]
    near[:, :-1] |= unknown[:, 1:]
    return np.asarray(free & near, dtype=bool)


def _diameter(points: FloatArray) -> float:
    """Largest distance between two of ``points`` (n, 2), exactly."""
    if points.shape[0] < 2:
        return 0.0
    if points.shape[0] > 400:
        try:
            hull = ConvexHull(points)
            return float(pdist(points[hull.vertices]).max())
        except QhullError:
            # Degenerate (collinear) points: the extremes along each axis hold the diameter.
            idx = np.unique(np.concatenate([points.argmin(axis=0), points.argmax(axis=0)]))
            return float(pdist(points[idx]).max())
    return float(pdist(points).max())


def _split(cells: IntArray, resolution: float, max_width_m: float) -> list[tuple[IntArray, float]]:
    """Split a set of cells into 8-connected pieces no wider than ``max_width_m``, each
    with its width (:func:`_diameter` of its cell centres)."""
    pts = cells.astype(np.float64) * resolution
    width = _diameter(pts)
    if width <= max_width_m:
        return [(cells, width)]
    centred = pts - pts.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    proj = centred @ vt[0]
    extent = float(proj.max() - proj.min())
    k = max(2, math.ceil(extent / max_width_m))
    bins = np.minimum(((proj - proj.min()) / (extent / k)).astype(np.intp), k - 1)
    out: list[tuple[IntArray, float]] = []
    for b in range(k):
        piece = cells[bins == b]
        if piece.shape[0] == 0:
            continue
        for part in _connected_parts(piece):
            if part.shape[0] == cells.shape[0]:  # no progress: fall back to a hard cut
                half = np.argsort(proj)[: cells.shape[0] // 2]
                mask = np.zeros(cells.shape[0], dtype=bool)
                mask[half] = True
                out.extend(_split(cells[mask], resolution, max_width_m))
                out.extend(_split(cells[~mask], resolution, max_width_m))
                return out
            out.extend(_split(part, resolution, max_width_m))
    return out


def _connected_parts(cells: IntArray) -> list[IntArray]:
    lo = cells.min(axis=0)
    local = cells - lo
    canvas = np.zeros(tuple(local.max(axis=0) + 1), dtype=bool)
    canvas[local[:, 0], local[:, 1]] = True
    labels, n = ndimage.label(canvas, structure=_EIGHT)
    if n == 1:
        return [cells]
    lab = labels[local[:, 0], local[:, 1]]
    return [cells[lab == i] for i in range(1, n + 1)]


def cluster_frontiers(
    grid: OccupancyGrid,
    frontier_mask: BoolArray,
    max_width_m: float,
    min_cells: int = 1,
) -> list[Frontier]:
    """Group frontier cells into clusters no wider than ``max_width_m`` metres.

    Clusters smaller than ``min_cells`` cells are dropped. The order is deterministic
    (by the first cell of each cluster in row-major order).
    """
    # Labelled in the cells' bounding box: on a large map a client's frontier is a small
    # part of it. Labels count in row-major order of first cells, in the box as in the
    # map, so the clusters and their order are the same.
    box = bounding_box(frontier_mask)
    if box is None:
        return []
    r0, r1, c0, c1 = box
    labels, n = ndimage.label(frontier_mask[r0:r1, c0:c1], structure=_EIGHT)
    if n == 0:
        return []
    rows, cols = np.nonzero(labels)
    lab = labels[rows, cols]
    rows, cols = rows + r0, cols + c0
    order = np.argsort(lab, kind="stable")
    rows, cols, lab = rows[order], cols[order], lab[order]
    bounds = np.searchsorted(lab, np.arange(1, n + 2))
    pieces: list[tuple[IntArray, float]] = []
    for i in range(n):
        cells = np.stack([rows[bounds[i] : bounds[i + 1]], cols[bounds[i] : bounds[i + 1]]], axis=1)
        if cells.shape[0] < min_cells:
            continue
        pieces.extend(
            p for p in _split(cells, grid.resolution, max_width_m) if p[0].shape[0] >= min_cells
        )
    pieces.sort(key=lambda p: (int(p[0][0, 0]), int(p[0][0, 1])))
    out = []
    for i, (cells, width) in enumerate(pieces):
        xy = grid.cell_to_world(cells)
        out.append(Frontier(index=i, cells=cells, centroid_xy=xy.mean(axis=0), width_m=width))
    return out
