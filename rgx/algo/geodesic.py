"""Shortest-path distances over grid cells."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from scipy import sparse
from scipy.sparse.csgraph import dijkstra

from rgx.algo.grid import BoolArray, FloatArray
from rgx.algo.kernels import grid_csr


def grid_graph(passable: BoolArray) -> sparse.csr_matrix:
    """8-connected graph of the ``passable`` cells (flat indices), edge lengths in cells.

    A diagonal move needs both cells beside it passable, so paths never cut a wall corner.
    Built by a compiled pass in scipy's canonical form (sorted rows, the same matrix as
    one assembled from its edges): the numpy assembly cost 0.25 s on a 4M-cell map, and
    an RRG split by a prune bridges its parts over this graph at every update.
    """
    indptr, indices, data = grid_csr(passable)
    n = passable.size
    return sparse.csr_matrix((data, indices, indptr), shape=(n, n))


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
