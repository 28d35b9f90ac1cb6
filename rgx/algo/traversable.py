"""The traversable space of a growing map, kept up to date where the map changed.

The RRG needs, at every update, four masks of the whole grid: the traversable cells
(known free and at least the robot radius from every occupied cell), the cells that
stopped being traversable, the traversable cells connected to a node, and the cells no
node covers. Computed afresh they cost four passes over the grid, whatever changed: on
the half-explored 200 x 200 m warehouse (4M cells), half of a 16-robot client's RRG
update (about 60 of 120 ms), while a step of the team changes a few thousand cells.
:class:`TraversableSpace` keeps them between updates and redoes only the tiles (square
blocks of :data:`TILE` cells) that a change can reach. Every mask it returns is the one
the whole-grid computation gives:

* traversable: :func:`traversable_mask`, redone in each changed tile widened by the
  clearance disc, from the occupied boundary cells around it;
* connected: each tile's 8-connected components are labelled alone and joined across
  the tile seams by a union-find, so a component that spans many tiles is found without a
  flood over its cells;
* covered: a count per cell of the node discs over it, raised when a node is added and
  lowered when one is pruned.

Nothing here depends on the order of updates: a space built afresh on a grid gives the
same masks as one carried along (the tests hold the two against each other).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from rgx.algo.grid import FREE, OCCUPIED, BoolArray, IntArray, OccupancyGrid
from rgx.algo.kernels import _JIT, _disc_half_widths, near_mask

TILE = 64
"""Tile side in cells. A tile is relabelled and its traversable cells redone as one unit:
64 cells (6.4 m at 0.1 m) is about what a range sensor adds in one step, and a 4M-cell map
has 1,000 tiles, few enough that the joins across their seams cost little."""


def traversable_mask(grid: OccupancyGrid, robot_radius_m: float) -> BoolArray:
    """Free cells whose centre is farther than ``robot_radius_m`` from every occupied cell."""
    occupied = grid.occupied
    if not occupied.any():
        return grid.free.copy()
    # The same cells as ``distance_transform_edt(~occupied) * resolution > radius``.
    return np.asarray(grid.free & ~near_mask(occupied, robot_radius_m, grid.resolution))


class TraversableMask:
    """:func:`traversable_mask` of one map geometry as the map changes, redone only in the
    tiles that changed (see the module's docstring): the same mask, at the cost of the
    change rather than of the map.

    The simulator keeps one per robot for its navigation: a goal planned on a 4M-cell
    map cost a pass of the clearance disc over the whole grid (a seventh of a 16-robot
    benchmark run), while the robot's map changed in a few tiles since its last goal.
    """

    def __init__(self, robot_radius_m: float, tile: int = TILE) -> None:
        if tile < 2:
            raise ValueError(f"tile must be at least 2 cells, got {tile}")
        self.robot_radius_m = robot_radius_m
        self.tile = tile
        self.mask: BoolArray | None = None
        """The mask of the last grid; replaced, never changed in place."""
        self._data: np.ndarray | None = None
        self._resolution = 0.0

    def update(self, grid: OccupancyGrid) -> BoolArray:
        """The traversable mask of ``grid`` (the caller must not change it). A grid of
        another shape or resolution than the first is refused."""
        self.redo(grid)
        assert self.mask is not None
        return self.mask

    def redo(self, grid: OccupancyGrid) -> tuple[IntArray, IntArray] | None:
        """Bring the mask to ``grid``. Returns None on the first call (the mask built
        afresh), else the tiles (t, 2) whose mask changed and the cells (n, 2) that were
        traversable before and are not now (possibly repeated)."""
        if self._data is None:
            self._data = grid.data.copy()
            self._resolution = grid.resolution
            self.mask = traversable_mask(grid, self.robot_radius_m)
            return None
        if grid.shape != self._data.shape or grid.resolution != self._resolution:
            raise ValueError(f"a {type(self).__name__} serves one map geometry")
        rows, cols = grid.shape
        tr, tc = -(-rows // self.tile), -(-cols // self.tile)
        changed = np.zeros((tr, tc), dtype=np.bool_)
        _changed_tiles(self._data, grid.data, self.tile, changed)
        old = self.mask
        assert old is not None
        if not changed.any():
            return np.zeros((0, 2), dtype=np.intp), np.zeros((0, 2), dtype=np.intp)
        half = _disc_half_widths(float(self.robot_radius_m), float(grid.resolution))
        new = old.copy()
        trav_changed = np.zeros((tr, tc), dtype=np.bool_)
        lost = np.empty((4096, 2), dtype=np.intp)
        n_lost = np.zeros(1, dtype=np.int64)
        tiles = _cells(changed)
        lost = _redo_traversable(
            grid.data, tiles, self.tile, half, old, new, trav_changed, lost, n_lost
        )
        self.mask = new
        return _cells(trav_changed), lost[: int(n_lost[0])].copy()


class TraversableSpace:
    """The incremental masks of one map geometry (see the module's docstring).

    Call :meth:`update` with each new grid, :meth:`cover` when nodes are added (+1) or
    removed (-1), and :meth:`candidates` for the cells growth may draw from.
    """

    def __init__(self, robot_radius_m: float, min_spacing_m: float, tile: int = TILE) -> None:
        self._mask = TraversableMask(robot_radius_m, tile)
        self.robot_radius_m = robot_radius_m
        self.min_spacing_m = min_spacing_m
        self.tile = tile
        self._resolution = 0.0
        self._labels = np.zeros((0, 0), dtype=np.int16)
        self._count = np.zeros((0, 0), dtype=np.int32)
        self._cover = np.zeros((0, 0), dtype=np.int16)
        self._cand = np.zeros((0, 0), dtype=bool)
        self._relabelled = np.zeros((0, 0), dtype=bool)
        self._covered_changed = np.zeros((0, 0), dtype=bool)
        self._prev_offsets = np.zeros((0, 0), dtype=np.int64)
        self._prev_reach = np.zeros(0, dtype=bool)

    @property
    def traversable(self) -> BoolArray | None:
        """The traversable mask of the last grid (None before the first)."""
        return self._mask.mask

    # -- the map ----------------------------------------------------------------------
    def update(
        self,
        grid: OccupancyGrid,
        previous: BoolArray | None = None,
        nodes_rc: IntArray | None = None,
    ) -> tuple[BoolArray, IntArray]:
        """Bring the space to ``grid``: returns the traversable mask and the (n, 2) cells
        that were traversable before and are not now (possibly repeated).

        The first call builds everything from ``grid``. Then ``previous`` is the
        traversable mask the lost cells are counted against (None: nothing is lost), and
        ``nodes_rc`` the cells of the nodes that already exist, for the cover counts.
        Later calls need neither. A grid of another shape or resolution is refused.
        """
        redone = self._mask.redo(grid)
        trav = self._mask.mask
        assert trav is not None
        if redone is None:
            return self._build(grid, trav, previous, nodes_rc)
        relabel, lost = redone
        if relabel.shape[0]:
            _label_tiles(trav, relabel, self.tile, self._labels, self._count)
            self._relabelled[relabel[:, 0], relabel[:, 1]] = True
        return trav, lost

    def _build(
        self,
        grid: OccupancyGrid,
        trav: BoolArray,
        previous: BoolArray | None,
        nodes_rc: IntArray | None,
    ) -> tuple[BoolArray, IntArray]:
        rows, cols = grid.shape
        tr, tc = -(-rows // self.tile), -(-cols // self.tile)
        self._resolution = grid.resolution
        self._labels = np.zeros((rows, cols), dtype=np.int16)
        self._count = np.zeros((tr, tc), dtype=np.int32)
        _label_tiles(
            trav,
            _cells(np.ones((tr, tc), dtype=bool)),
            self.tile,
            self._labels,
            self._count,
        )
        self._cover = np.zeros((rows, cols), dtype=np.int16)
        self._cand = np.zeros((rows, cols), dtype=bool)
        self._relabelled = np.ones((tr, tc), dtype=bool)
        self._covered_changed = np.zeros((tr, tc), dtype=bool)
        self._prev_offsets = np.zeros((tr, tc), dtype=np.int64)
        self._prev_reach = np.zeros(0, dtype=bool)
        if nodes_rc is not None:
            self.cover(nodes_rc, +1)
        if previous is None or previous.shape != trav.shape:
            return trav, np.zeros((0, 2), dtype=np.intp)
        return trav, _cells(previous & ~trav)

    # -- the nodes --------------------------------------------------------------------
    def cover(self, cells_rc: IntArray, sign: int) -> None:
        """Add (``sign`` +1) or remove (-1) the discs of ``min_spacing_m`` around nodes at
        ``cells_rc`` (n, 2); cells outside the grid are ignored."""
        if self.traversable is None:
            raise RuntimeError("update() the space before covering cells")
        cells = np.ascontiguousarray(np.asarray(cells_rc).reshape(-1, 2), dtype=np.intp)
        if cells.shape[0] == 0:
            return
        half = _disc_half_widths(float(self.min_spacing_m), float(self._resolution))
        _cover_discs(cells, half, sign, self.tile, self._cover, self._covered_changed)

    def candidates(self, seeds_rc: IntArray) -> BoolArray:
        """The traversable cells 8-connected to a traversable seed cell and covered by no
        node disc (the seeds' 8-connected components of the traversable mask, less
        ``within_distance(nodes, min_spacing)``, when the covered nodes are the seeds). A
        new array, the caller's to change."""
        if self.traversable is None:
            raise RuntimeError("update() the space before asking for candidates")
        seeds = np.ascontiguousarray(np.asarray(seeds_rc).reshape(-1, 2), dtype=np.intp)
        offsets = np.zeros(self._count.size + 1, dtype=np.int64)
        np.cumsum(self._count.ravel(), out=offsets[1:])
        parent = np.arange(int(offsets[-1]), dtype=np.int64)
        tile_offsets = offsets[:-1].reshape(self._count.shape)
        _join_seams(self._labels, tile_offsets, self.tile, parent)
        reach = _reached(self._labels, tile_offsets, self.tile, parent, seeds)
        redo = self._relabelled | self._covered_changed
        _reach_changed(self._count, tile_offsets, reach, self._prev_offsets, self._prev_reach, redo)
        _fill_candidates(
            self._labels,
            tile_offsets,
            reach,
            self._cover,
            _cells(redo),
            self.tile,
            self._cand,
        )
        self._prev_offsets = tile_offsets.copy()
        self._prev_reach = reach
        self._relabelled[:] = False
        self._covered_changed[:] = False
        return self._cand.copy()


def _cells(mask: BoolArray) -> IntArray:
    """(n, 2) the indices of ``mask``'s true entries, row-major and C-ordered whatever n.
    (``np.argwhere`` gives a Fortran-ordered array, except for one entry, which is both: a
    kernel would then be compiled, and cached, for each layout, and a run may meet the
    second one hours in.)"""
    return np.ascontiguousarray(np.argwhere(mask), dtype=np.intp)


# -- kernels ----------------------------------------------------------------------------
@njit(**_JIT)  # type: ignore[untyped-decorator]
def _changed_tiles(prev: np.ndarray, cur: np.ndarray, tile: int, out: BoolArray) -> None:
    """Flag the tiles where ``cur`` differs from ``prev``, and copy ``cur`` into ``prev``."""
    rows, cols = prev.shape
    for r in range(rows):
        tr = r // tile
        for c in range(cols):
            v = cur[r, c]
            if prev[r, c] != v:
                prev[r, c] = v
                out[tr, c // tile] = True


@njit(**_JIT)  # type: ignore[untyped-decorator]
def _redo_traversable(
    data: np.ndarray,
    tiles: IntArray,
    tile: int,
    half: IntArray,
    old: BoolArray,
    new: BoolArray,
    changed: BoolArray,
    lost: IntArray,
    n_lost: np.ndarray,
) -> IntArray:
    """Redo :func:`traversable_mask` in each of ``tiles`` widened by the disc's reach and
    one cell (a changed cell can make its neighbour an occupied boundary cell).

    A cell is near an obstacle when an occupied cell with a 4-neighbour in the grid that
    is not occupied lies within the disc (``near_mask``'s rule), so each window is
    stamped from the boundary cells within the disc's reach of it. Flags the tiles whose
    mask changed and lists the lost cells in ``lost`` (grown when full; returned)."""
    rows, cols = data.shape
    reach = (half.shape[0] - 1) // 2
    margin = reach + 1
    for t in range(tiles.shape[0]):
        w0 = max(0, tiles[t, 0] * tile - margin)
        w1 = min(rows, (tiles[t, 0] + 1) * tile + margin)
        v0 = max(0, tiles[t, 1] * tile - margin)
        v1 = min(cols, (tiles[t, 1] + 1) * tile + margin)
        near = np.zeros((w1 - w0, v1 - v0), dtype=np.bool_)
        for r in range(max(0, w0 - reach), min(rows, w1 + reach)):
            for c in range(max(0, v0 - reach), min(cols, v1 + reach)):
                if data[r, c] != OCCUPIED:
                    continue
                if not (
                    (r > 0 and data[r - 1, c] != OCCUPIED)
                    or (r + 1 < rows and data[r + 1, c] != OCCUPIED)
                    or (c > 0 and data[r, c - 1] != OCCUPIED)
                    or (c + 1 < cols and data[r, c + 1] != OCCUPIED)
                ):
                    continue
                for k in range(half.shape[0]):
                    w = half[k]
                    rr = r + k - reach
                    if w < 0 or rr < w0 or rr >= w1:
                        continue
                    for cc in range(max(v0, c - w), min(v1, c + w + 1)):
                        near[rr - w0, cc - v0] = True
        for r in range(w0, w1):
            for c in range(v0, v1):
                value = data[r, c] == FREE and not near[r - w0, c - v0]
                if value != new[r, c]:
                    new[r, c] = value
                if value != old[r, c]:
                    changed[r // tile, c // tile] = True
                    if old[r, c]:
                        if n_lost[0] == lost.shape[0]:
                            grown = np.empty((2 * lost.shape[0], 2), dtype=np.intp)
                            grown[: lost.shape[0]] = lost
                            lost = grown
                        lost[n_lost[0], 0] = r
                        lost[n_lost[0], 1] = c
                        n_lost[0] += 1
    return lost


@njit(**_JIT)  # type: ignore[untyped-decorator]
def _label_tiles(
    mask: BoolArray, tiles: IntArray, tile: int, labels: np.ndarray, count: np.ndarray
) -> None:
    """Label the 8-connected components of ``mask`` inside each of ``tiles`` alone,
    1, 2, ... in row-major order of their first cell (0: not in ``mask``)."""
    rows, cols = mask.shape
    stack = np.empty(tile * tile, dtype=np.intp)
    for t in range(tiles.shape[0]):
        r0 = tiles[t, 0] * tile
        c0 = tiles[t, 1] * tile
        r1 = min(rows, r0 + tile)
        c1 = min(cols, c0 + tile)
        for r in range(r0, r1):
            for c in range(c0, c1):
                labels[r, c] = 0
        n = 0
        for r in range(r0, r1):
            for c in range(c0, c1):
                if not mask[r, c] or labels[r, c] != 0:
                    continue
                n += 1
                labels[r, c] = n
                stack[0] = (r - r0) * tile + (c - c0)
                top = 1
                while top > 0:
                    top -= 1
                    lr = stack[top] // tile
                    lc = stack[top] - lr * tile
                    for dr in range(-1, 2):
                        rr = r0 + lr + dr
                        if rr < r0 or rr >= r1:
                            continue
                        for dc in range(-1, 2):
                            cc = c0 + lc + dc
                            if cc < c0 or cc >= c1 or not mask[rr, cc] or labels[rr, cc] != 0:
                                continue
                            labels[rr, cc] = n
                            stack[top] = (rr - r0) * tile + (cc - c0)
                            top += 1
        count[tiles[t, 0], tiles[t, 1]] = n


@njit(**_JIT)  # type: ignore[untyped-decorator]
def _root(parent: np.ndarray, i: int) -> int:
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


@njit(**_JIT)  # type: ignore[untyped-decorator]
def _join(parent: np.ndarray, a: int, b: int) -> None:
    ra = _root(parent, a)
    rb = _root(parent, b)
    if ra != rb:
        if ra < rb:
            parent[rb] = ra
        else:
            parent[ra] = rb


@njit(**_JIT)  # type: ignore[untyped-decorator]
def _join_seams(labels: np.ndarray, offsets: np.ndarray, tile: int, parent: np.ndarray) -> None:
    """Join the components of cells that are 8-neighbours across a tile seam."""
    rows, cols = labels.shape
    for c in range(tile - 1, cols - 1, tile):  # a seam between columns c and c + 1
        for r in range(rows):
            a = labels[r, c]
            if a == 0:
                continue
            ga = offsets[r // tile, c // tile] + a - 1
            for dr in range(-1, 2):
                rr = r + dr
                if rr < 0 or rr >= rows:
                    continue
                b = labels[rr, c + 1]
                if b != 0:
                    _join(parent, ga, offsets[rr // tile, (c + 1) // tile] + b - 1)
    for r in range(tile - 1, rows - 1, tile):  # a seam between rows r and r + 1
        for c in range(cols):
            a = labels[r, c]
            if a == 0:
                continue
            ga = offsets[r // tile, c // tile] + a - 1
            for dc in range(-1, 2):
                cc = c + dc
                if cc < 0 or cc >= cols:
                    continue
                b = labels[r + 1, cc]
                if b != 0:
                    _join(parent, ga, offsets[(r + 1) // tile, cc // tile] + b - 1)


@njit(**_JIT)  # type: ignore[untyped-decorator]
def _reached(
    labels: np.ndarray, offsets: np.ndarray, tile: int, parent: np.ndarray, seeds: IntArray
) -> BoolArray:
    """Per component of a tile (global index), whether its whole component holds a seed."""
    rows, cols = labels.shape
    root_hit = np.zeros(parent.shape[0], dtype=np.bool_)
    for i in range(seeds.shape[0]):
        r, c = seeds[i, 0], seeds[i, 1]
        if r < 0 or r >= rows or c < 0 or c >= cols or labels[r, c] == 0:
            continue
        root_hit[_root(parent, offsets[r // tile, c // tile] + labels[r, c] - 1)] = True
    out = np.empty(parent.shape[0], dtype=np.bool_)
    for g in range(parent.shape[0]):
        out[g] = root_hit[_root(parent, g)]
    return out


@njit(**_JIT)  # type: ignore[untyped-decorator]
def _reach_changed(
    count: np.ndarray,
    offsets: np.ndarray,
    reach: BoolArray,
    prev_offsets: np.ndarray,
    prev_reach: BoolArray,
    redo: BoolArray,
) -> None:
    """Flag in ``redo`` the tiles, not relabelled since the last call, where a component
    changed between reached and not reached (relabelled tiles are flagged already)."""
    tr, tc = count.shape
    for i in range(tr):
        for j in range(tc):
            if redo[i, j]:
                continue
            for k in range(count[i, j]):
                if reach[offsets[i, j] + k] != prev_reach[prev_offsets[i, j] + k]:
                    redo[i, j] = True
                    break


@njit(**_JIT)  # type: ignore[untyped-decorator]
def _fill_candidates(
    labels: np.ndarray,
    offsets: np.ndarray,
    reach: BoolArray,
    cover: np.ndarray,
    tiles: IntArray,
    tile: int,
    out: BoolArray,
) -> None:
    rows, cols = labels.shape
    for t in range(tiles.shape[0]):
        i, j = tiles[t, 0], tiles[t, 1]
        base = offsets[i, j] - 1
        for r in range(i * tile, min(rows, (i + 1) * tile)):
            for c in range(j * tile, min(cols, (j + 1) * tile)):
                a = labels[r, c]
                out[r, c] = a != 0 and reach[base + a] and cover[r, c] == 0


@njit(**_JIT)  # type: ignore[untyped-decorator]
def _cover_discs(
    cells: IntArray, half: IntArray, sign: int, tile: int, cover: np.ndarray, touched: BoolArray
) -> None:
    """Add ``sign`` over the disc of ``half`` around each cell (``within_distance``'s
    discs), flagging the tiles whose covered cells may have changed."""
    rows, cols = cover.shape
    reach = (half.shape[0] - 1) // 2
    for i in range(cells.shape[0]):
        r0, c0 = cells[i, 0], cells[i, 1]
        if r0 < 0 or r0 >= rows or c0 < 0 or c0 >= cols:
            continue
        for k in range(half.shape[0]):
            w = half[k]
            r = r0 + k - reach
            if w < 0 or r < 0 or r >= rows:
                continue
            lo = max(0, c0 - w)
            hi = min(cols, c0 + w + 1)
            for c in range(lo, hi):
                cover[r, c] += sign
            if lo < hi:
                for j in range(lo // tile, (hi - 1) // tile + 1):
                    touched[r // tile, j] = True
