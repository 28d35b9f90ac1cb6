"""Shortest-path distances over grid cells."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from scipy import sparse
from scipy.sparse.csgraph import dijkstra

from rgx.algo.grid import BoolArray, FloatArray


def grid_graph(passable: BoolArray) -> sparse.csr_matrix:
    """8-connected graph of the ``passable`` cells (flat indices), edge lengths in cells.

    A diagonal move needs both cells beside it passable, so paths never cut a wall corner.
    """
    rows, cols = passable.shape
    idx = np.arange(rows * cols).reshape(rows, cols)
    src: list[npt.NDArray[np.intp]] = []
    dst: list[npt.NDArray[np.intp]] = []
    val: list[FloatArray] = []
    for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
        r0, r1 = max(0, -dr), rows - max(0, dr)
        c0, c1 = max(0, -dc), cols - max(0, dc)
        a = passable[r0:r1, c0:c1]
        b = passable[r0 + dr : r1 + dr, c0 + dc : c1 + dc]
        ok = a & b
        if dr and dc:
            ok &= passable[r0 + dr : r1 + dr, c0:c1] & passable[r0:r1, c0 + dc : c1 + dc]
        ia = idx[r0:r1, c0:c1][ok]
        ib = idx[r0 + dr : r1 + dr, c0 + dc : c1 + dc][ok]
        w = math.sqrt(2.0) if dr and dc else 1.0
        src += [ia, ib]
        dst += [ib, ia]
        val += [np.full(ia.size, w), np.full(ia.size, w)]
    n = rows * cols
    return sparse.csr_matrix(
        (np.concatenate(val), (np.concatenate(src), np.concatenate(dst))), shape=(n, n)
    )


def geodesic_distance(passable: BoolArray, sources_rc: npt.ArrayLike) -> FloatArray:
    """Distance in cells from the nearest source to every cell through ``passable`` cells
    (inf where unreachable). Sources outside the grid or not passable are ignored."""
    src = np.asarray(sources_rc, dtype=np.intp).reshape(-1, 2)
    rows, cols = passable.shape
    ok = (src[:, 0] >= 0) & (src[:, 0] < rows) & (src[:, 1] >= 0) & (src[:, 1] < cols)
    src = src[ok]
    src = src[passable[src[:, 0], src[:, 1]]]
    if src.shape[0] == 0:
        return np.full(passable.shape, np.inf)
    flat = np.unique(src[:, 0] * cols + src[:, 1])
    d = dijkstra(grid_graph(passable), directed=True, indices=flat, min_only=True)
    return np.asarray(d, dtype=np.float64).reshape(rows, cols)


def free_path(
    passable: BoolArray, start_rc: npt.ArrayLike, goal_rc: npt.ArrayLike
) -> npt.NDArray[np.intp] | None:
    """The cells (m, 2) of a shortest 8-connected path from ``start_rc`` to ``goal_rc``
    through ``passable`` cells, both ends included; None when there is none."""
    a = np.asarray(start_rc, dtype=np.intp).reshape(2)
    b = np.asarray(goal_rc, dtype=np.intp).reshape(2)
    rows, cols = passable.shape
    for r, c in (a, b):
        if not (0 <= r < rows and 0 <= c < cols and passable[r, c]):
            return None
    source, target = int(a[0] * cols + a[1]), int(b[0] * cols + b[1])
    _, pred = dijkstra(
        grid_graph(passable), directed=True, indices=source, return_predecessors=True
    )
    chain = [target]
    while chain[-1] != source:
        prev = int(pred[chain[-1]])
        if prev < 0:
            return None
        chain.append(prev)
    flat = np.array(chain[::-1], dtype=np.intp)
    return np.stack([flat // cols, flat % cols], axis=1)
