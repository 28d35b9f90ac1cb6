"""An incremental rapidly-exploring random graph (RRG) over traversable space.

Traversable cells are known free cells at least the robot radius away from every occupied
cell. The graph is rooted at the robots: each growth round draws random target cells in
the traversable space that is connected to a root and not yet covered by a node, steers
from the nearest node towards each target by at most one step, and keeps the new point
when the segment is collision free and the point is not too close to an existing node.
Every new node is then joined to all nodes within the connection radius by collision-free
edges (the "graph" in RRG). When the map grows, :meth:`RRG.update` prunes what became
blocked and grows into the new space; nodes and edges that stay valid are kept.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage, sparse
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial import cKDTree

from rgx.algo.geodesic import geodesic_distance, grid_graph
from rgx.algo.grid import BoolArray, FloatArray, IntArray, OccupancyGrid
from rgx.algo.kernels import (
    BucketGrid,
    boxes_touch_cells,
    cells_near,
    drop_later_of_pairs,
    pool_discard,
    pool_nth,
    segments_clear,
)
from rgx.algo.traversable import TraversableSpace

_BRIDGE_WINDOW_M = 8.0
"""How far beyond a smaller part of a split graph its bridges are first looked for
(:meth:`RRG._bridge`). A cut is mended within a metre or two (every bridge of a
16-robot warehouse run was 1.5 m), and a bridge the window does not hold is searched for
on the whole grid: the figure changes the time a split graph costs, never its bridges."""

_STEER_TRIES = 4
"""Nearest nodes tried, in order, when steering towards a random target."""


class NodeIndex:
    """Nearest-node queries over a growing set of points, answered as by one k-d tree.

    A growth round adds a few dozen nodes to thousands and asks about a few hundred
    points. Rebuilding one k-d tree over all of them every round made the tree most of a
    large map's plan (0.5 s of 1.3 s for 19,000 nodes over 230 rounds), and a tree's
    queries cost about 0.1 ms each before they look at a point. Here the points sit in
    square buckets of ``cell`` metres (:class:`~rgx.algo.kernels.BucketGrid`), rebuilt in
    one pass when points are added, and the queries are compiled loops over the nearby
    buckets. The answers are those of a single ``cKDTree`` over all the points: the same
    distances, compared the same way (ties in distance, which random points do not make,
    go to the lower index).
    """

    def __init__(self, points: FloatArray, cell: float = 1.5) -> None:
        self._cell = cell
        self._grid = BucketGrid(points, cell)

    @property
    def size(self) -> int:
        return self._grid.size

    def extend(self, points: FloatArray) -> None:
        """Index ``points``, whose first :attr:`size` rows are the points indexed so far."""
        if points.shape[0] != self.size:
            self._grid = BucketGrid(points, self._cell)

    def query(
        self, points: FloatArray, k: int = 1, distance_upper_bound: float = np.inf
    ) -> tuple[FloatArray, IntArray]:
        """(m, k) distances and indices of the ``k`` nearest points, nearest first;
        missing neighbours (fewer points, or not closer than the bound) get inf and
        :attr:`size`."""
        return self._grid.query(points, k, distance_upper_bound)

    def pairs_within(self, points: FloatArray, radius: float) -> tuple[IntArray, IntArray]:
        """Every (point, indexed point) pair at most ``radius`` apart, as the row in
        ``points`` and the index, ordered by row and then index."""
        return self._grid.within(points, radius)


def segments_free(grid: OccupancyGrid, mask: BoolArray, a: FloatArray, b: FloatArray) -> BoolArray:
    """For segments ``a[i] -> b[i]`` (world metres), whether every cell they cross is in ``mask``.

    Points are sampled every half cell along each segment, ends included.
    """
    a_rc = grid.world_to_continuous(np.asarray(a, dtype=np.float64).reshape(-1, 2))
    b_rc = grid.world_to_continuous(np.asarray(b, dtype=np.float64).reshape(-1, 2))
    return segments_clear(a_rc, b_rc, mask)


@dataclass(frozen=True)
class RRGParams:
    """Growth parameters (metres); see :class:`rgx.algo.settings.PlannerSettings`."""

    step_m: float = 1.5
    connect_radius_m: float = 3.0
    min_spacing_m: float = 0.75
    robot_radius_m: float = 0.3
    batch: int = 64
    max_rounds: int = 200


@dataclass(frozen=True)
class RRGUpdate:
    """What one :meth:`RRG.update` did."""

    nodes_added: int
    nodes_pruned: int
    edges_pruned: int
    rounds: int


@dataclass(eq=False)
class RRG:
    """The graph: node positions (world metres) and undirected edges with their lengths.

    The object is the explicit state of an incremental computation: the caller keeps it
    between plans and calls :meth:`update` with each new map.
    """

    params: RRGParams
    nodes: FloatArray = field(default_factory=lambda: np.zeros((0, 2)))
    edges: IntArray = field(default_factory=lambda: np.zeros((0, 2), dtype=np.intp))
    lengths: FloatArray = field(default_factory=lambda: np.zeros(0))
    bridges: IntArray = field(default_factory=lambda: np.zeros((0, 2), dtype=np.intp))
    """Node pairs joined along free cells where no chain of edges joins them (see
    :meth:`_bridge`); made anew by every update."""
    bridge_lengths: FloatArray = field(default_factory=lambda: np.zeros(0))
    traversable: BoolArray | None = None
    _grid: OccupancyGrid | None = None
    _index: NodeIndex | None = field(default=None, repr=False)
    _space: TraversableSpace | None = field(default=None, repr=False)
    """The masks kept between updates (see :mod:`rgx.algo.traversable`). Not pickled: a
    graph sent to a plan worker rebuilds them from its grid, to the same masks."""

    _geometry: tuple[tuple[int, int], float, tuple[float, float, float]] | None = field(
        default=None, repr=False
    )
    """The grid's shape, resolution and origin at the last update."""

    def __getstate__(self) -> dict[str, object]:
        # A graph crosses to a plan worker and back with every plan: it travels without
        # what the next update rebuilds (the masks, the node index, the last grid), and
        # with the traversable mask as bits (a large map's 4 MB as 0.5 MB).
        state = dict(self.__dict__)
        state["_space"] = state["_index"] = state["_grid"] = None
        if self.traversable is not None:
            state["traversable"] = (self.traversable.shape, np.packbits(self.traversable))
        return state

    def __setstate__(self, state: dict[str, object]) -> None:
        trav = state["traversable"]
        if isinstance(trav, tuple):
            shape, bits = trav
            n = int(shape[0]) * int(shape[1])
            state["traversable"] = np.unpackbits(bits, count=n).reshape(shape).astype(bool)
        self.__dict__.update(state)

    def index(self) -> NodeIndex:
        """The nearest-node index of the nodes, brought up to date when nodes were added."""
        if self._index is None:
            self._index = NodeIndex(self.nodes, self.params.connect_radius_m / 2)
        else:
            self._index.extend(self.nodes)
        return self._index

    @property
    def n_nodes(self) -> int:
        return int(self.nodes.shape[0])

    @property
    def n_edges(self) -> int:
        return int(self.edges.shape[0])

    # -- maintenance ------------------------------------------------------------------
    def update(
        self, grid: OccupancyGrid, roots_xy: FloatArray, rng: np.random.Generator
    ) -> RRGUpdate:
        """Adapt the graph to ``grid``: prune blocked nodes and edges, add roots, grow."""
        geometry = (grid.shape, grid.resolution, grid.origin)
        if self._geometry is not None and self._geometry != geometry:
            # A different geometry invalidates every cell lookup: start again.
            self.nodes = np.zeros((0, 2))
            self._index = None
            self.edges = np.zeros((0, 2), dtype=np.intp)
            self.lengths = np.zeros(0)
            self.traversable = None
            self._space = None
        if self._space is None:
            self._space = TraversableSpace(self.params.robot_radius_m, self.params.min_spacing_m)
            rc = grid.world_to_cell(self.nodes)
            nodes_rc = rc[grid.in_bounds(rc)]
            trav, lost = self._space.update(grid, self.traversable, nodes_rc)
        else:
            trav, lost = self._space.update(grid)
        self._grid = grid
        self._geometry = geometry
        self.traversable = trav
        pruned_nodes = pruned_edges = 0
        if self.n_nodes and lost.shape[0]:
            pruned_nodes, pruned_edges = self._prune(grid, trav, lost)
        self._add_roots(grid, trav, np.asarray(roots_xy, dtype=np.float64).reshape(-1, 2))
        added, rounds = self._grow(grid, trav, rng)
        self._bridge(grid)
        return RRGUpdate(added, pruned_nodes, pruned_edges, rounds)

    def _bridge(self, grid: OccupancyGrid) -> None:
        """Join every part of a split graph to its largest part along known free cells.

        Pruning can cut the graph where a newly seen obstacle narrows a passage, and
        growth does not always mend it: the space on both sides is already covered by
        nodes, and a narrow bend defeats straight edges. Travel between the parts is still
        possible (navigation falls back to free cells the same way), so each node of a
        smaller part gets a bridge to the nearest node of the largest part, as long as the
        shortest path over free cells. Without bridges, every region beyond the cut gets an
        infinite distance and a plan can find nothing reachable while space is left.
        """
        self.bridges = np.zeros((0, 2), dtype=np.intp)
        self.bridge_lengths = np.zeros(0)
        if self.n_nodes < 2:
            return
        n_parts, part = connected_components(self.adjacency(bridged=False), directed=False)
        if n_parts == 1:
            return
        main = int(np.argmax(np.bincount(part)))
        rc = grid.world_to_cell(self.nodes)
        inb = grid.in_bounds(rc)
        cols = grid.shape[1]
        flat = np.where(inb, rc[:, 0] * cols + rc[:, 1], -1)
        free = grid.free.ravel()
        sources = np.flatnonzero((part == main) & inb)
        sources = sources[free[flat[sources]]]
        if sources.size == 0:
            return
        # The first main node in each source cell stands for the cell.
        cells, first = np.unique(flat[sources], return_index=True)
        node_of_cell = dict(zip(cells.tolist(), sources[first].tolist(), strict=True))
        others = np.flatnonzero((part != main) & inb)
        if others.size == 0:
            return
        d = np.full(others.size, np.inf)
        origin = np.full(others.size, -1, dtype=np.intp)
        # A cut is mended within a few cells: search first in a window around each
        # smaller part (a large map's whole grid is 4M cells, and a bridge is a metre or
        # two), then on the whole grid for what the windows could not settle.
        margin = math.ceil(_BRIDGE_WINDOW_M / grid.resolution)
        for p in np.unique(part[others]).tolist():
            members = np.flatnonzero(part[others] == p)
            _window_search(grid, rc[others[members]], cells, margin, d, origin, members)
        left = np.flatnonzero(~np.isfinite(d))
        if left.size:
            _window_search(grid, rc[others[left]], cells, None, d, origin, left)
        ok = np.isfinite(d)
        others, d = others[ok], d[ok]
        if others.size == 0:
            return
        ends = np.array([node_of_cell[int(c)] for c in origin[ok]], dtype=np.intp)
        self.bridges = np.stack([ends, others], axis=1)
        self.bridge_lengths = np.maximum(d * grid.resolution, 1e-6)

    def _prune(self, grid: OccupancyGrid, trav: BoolArray, lost: IntArray) -> tuple[int, int]:
        """Drop the nodes and edges that ``trav`` no longer holds; ``lost``: the (n, 2)
        cells that were traversable at the previous update and are not now.

        Every edge was clear in the previous traversable space (it was checked against
        it, or against a smaller one when no cell was lost), so only an edge that may
        cross a lost cell (one lies in its bounding box) needs its cells checked again.
        """
        rc = grid.world_to_cell(self.nodes)
        keep = grid.in_bounds(rc)
        keep[keep] = trav[rc[keep, 0], rc[keep, 1]]
        remap = np.full(self.n_nodes, -1, dtype=np.intp)
        remap[keep] = np.arange(int(keep.sum()))
        e = remap[self.edges]
        ok: BoolArray = np.asarray((e >= 0).all(axis=1))
        # A lost cell in an edge's box (widened by a cell) lies within the edge's length
        # and two cells of both its ends' cells: only edges between nodes that near a
        # lost cell need their boxes looked at (a few hundred of a large map's 70,000).
        reach = math.ceil(self.params.connect_radius_m / grid.resolution) + 3
        near = cells_near(rc, lost, reach)
        maybe = np.flatnonzero(ok & near[self.edges[:, 0]] & near[self.edges[:, 1]])
        a_rc = grid.world_to_continuous(self.nodes[self.edges[maybe, 0]])
        b_rc = grid.world_to_continuous(self.nodes[self.edges[maybe, 1]])
        near_lost = boxes_touch_cells(a_rc, b_rc, lost, grid.shape)
        check = maybe[near_lost]
        ok[check] = segments_clear(a_rc[near_lost], b_rc[near_lost], trav)
        n_pruned = int((~keep).sum())
        assert self._space is not None
        self._space.cover(rc[~keep], -1)
        e_pruned = int((~ok).sum())
        self.nodes = self.nodes[keep]
        self._index = None
        self.edges = e[ok]
        self.lengths = self.lengths[ok]
        return n_pruned, e_pruned

    def _add_roots(self, grid: OccupancyGrid, trav: BoolArray, roots: FloatArray) -> None:
        """Make sure each root has a node near it (snapped into traversable space)."""
        if roots.shape[0] == 0 or not trav.any():
            return
        nearest: tuple[IntArray, IntArray] | None = None
        for xy in roots:
            rc = grid.world_to_cell(xy)
            if not grid.in_bounds(rc):
                continue
            if trav[rc[0], rc[1]]:
                p = xy
            else:
                if nearest is None:
                    _, nearest = ndimage.distance_transform_edt(~trav, return_indices=True)
                near_r, near_c = nearest
                snapped = np.array([near_r[rc[0], rc[1]], near_c[rc[0], rc[1]]])
                if np.hypot(*(snapped - rc)) * grid.resolution > self.params.connect_radius_m:
                    continue
                p = grid.cell_to_world(snapped)
            if self.n_nodes:
                d = np.linalg.norm(self.nodes - p, axis=1)
                if d.min() < self.params.min_spacing_m:
                    continue
            self._append(grid, trav, p[None, :])

    def _append(self, grid: OccupancyGrid, trav: BoolArray, new: FloatArray) -> IntArray:
        """Add nodes and connect them to every node within the connection radius.

        The edge to the node a new node was steered from passes the same check again (a
        segment's samples do not depend on its direction), so the graph stays connected.
        """
        first = self.n_nodes
        self.nodes = np.concatenate([self.nodes, new])
        assert self._space is not None
        self._space.cover(grid.world_to_cell(new), +1)
        idx = np.arange(first, self.n_nodes)
        row, j = self.index().pairs_within(new, self.params.connect_radius_m)
        if row.size:
            i = idx[row]
            keep = j < i  # each pair once; old nodes all have smaller indices
            e = np.stack([j[keep], i[keep]], axis=1)
            ok = segments_free(grid, trav, self.nodes[e[:, 0]], self.nodes[e[:, 1]])
            e = e[ok]
            self.edges = np.concatenate([self.edges, e])
            self.lengths = np.concatenate(
                [self.lengths, np.linalg.norm(self.nodes[e[:, 0]] - self.nodes[e[:, 1]], axis=1)]
            )
        return idx

    def _grow(
        self, grid: OccupancyGrid, trav: BoolArray, rng: np.random.Generator
    ) -> tuple[int, int]:
        if self.n_nodes == 0:
            return 0, 0
        p = self.params
        res = grid.resolution
        # Only space connected to the graph can be reached by steering.
        rc = grid.world_to_cell(self.nodes)
        inb = grid.in_bounds(rc)
        # Cells farther than min_spacing from every node (centre to centre) among them.
        assert self._space is not None
        candidates = self._space.candidates(rc[inb])
        added = 0
        stale = 0
        rounds = 0
        r_cells = math.ceil(p.min_spacing_m / res)
        # Cell offsets of a disc of radius min_spacing, to mark covered space.
        off_r, off_c = np.mgrid[-r_cells : r_cells + 1, -r_cells : r_cells + 1]
        in_disc = off_r**2 + off_c**2 <= r_cells * r_cells
        disk_r, disk_c = off_r[in_disc][None, :], off_c[in_disc][None, :]
        pool = _CellPool(candidates)
        for rounds in range(1, p.max_rounds + 1):  # noqa: B007
            if pool.size == 0:
                break
            # Draw with replacement (a choice without replacement permutes all of them).
            pick = np.unique(pool.nth(rng.integers(0, pool.size, size=p.batch)))
            cells = np.stack(np.unravel_index(pick, grid.shape), axis=1)
            targets = grid.cell_to_world(cells) + rng.uniform(-0.5, 0.5, (pick.size, 2)) * res
            tree = self.index()
            # Steer from the nearest of a few nodes that has a free segment (a plain RRT
            # steers from the nearest only, which stalls at narrow doors).
            kk = min(_STEER_TRIES, self.n_nodes)
            dist, nearest = tree.query(targets, k=kk)
            dist = dist.reshape(pick.size, kk)
            nearest = nearest.reshape(pick.size, kk)
            near = self.nodes[nearest]  # (b, kk, 2)
            scale = np.minimum(1.0, p.step_m / np.maximum(dist, 1e-9))
            new = near + (targets[:, None, :] - near) * scale[..., None]
            flat_new = new.reshape(-1, 2)
            new_rc = grid.world_to_cell(flat_new)
            ok = grid.in_bounds(new_rc)
            ok[ok] = trav[new_rc[ok, 0], new_rc[ok, 1]]
            d_new, _ = tree.query(flat_new)
            ok &= d_new[:, 0] >= p.min_spacing_m
            ok[ok] = segments_free(grid, trav, near.reshape(-1, 2)[ok], flat_new[ok])
            ok = ok.reshape(pick.size, kk)
            first = ok.argmax(axis=1)
            any_ok = ok.any(axis=1)
            # A target next to its nearest node that no near node can reach is dead space.
            blocked = ~any_ok & (dist[:, 0] <= p.step_m)
            pool.discard(pick[blocked])
            new = new[np.arange(pick.size), first][any_ok]
            keep = _thin(new, p.min_spacing_m)
            chosen = new[keep]
            if chosen.shape[0] == 0:
                stale += 1
                if stale >= 3:
                    break
                continue
            stale = 0
            self._append(grid, trav, chosen)
            added += chosen.shape[0]
            centre = grid.world_to_cell(chosen)
            rr = centre[:, 0:1] + disk_r
            cc = centre[:, 1:2] + disk_c
            inside = (rr >= 0) & (rr < grid.shape[0]) & (cc >= 0) & (cc < grid.shape[1])
            pool.discard(rr[inside] * grid.shape[1] + cc[inside])
        return added, rounds

    # -- queries ----------------------------------------------------------------------
    def connections(
        self, points_xy: FloatArray, mask: BoolArray, k: int = 8, radius_m: float | None = None
    ) -> list[tuple[IntArray, FloatArray]]:
        """For each point, the nodes it can be joined to by a segment inside ``mask``.

        Up to ``k`` nearest nodes within ``radius_m`` (default: the connection radius) are
        tried. Returns per point (node indices, segment lengths in metres).
        """
        assert self._grid is not None, "update() the graph before querying it"
        pts = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
        if self.n_nodes == 0 or pts.shape[0] == 0:
            return [(np.zeros(0, dtype=np.intp), np.zeros(0)) for _ in range(pts.shape[0])]
        radius = self.params.connect_radius_m if radius_m is None else radius_m
        tree = self.index()
        kk = min(k, self.n_nodes)
        dist, idx = tree.query(pts, k=kk, distance_upper_bound=radius)
        dist = dist.reshape(pts.shape[0], kk)
        idx = idx.reshape(pts.shape[0], kk)
        valid = np.isfinite(dist)
        pi, ci = np.nonzero(valid)
        ok = np.zeros(valid.shape, dtype=bool)
        if pi.size:
            ok[pi, ci] = segments_free(self._grid, mask, pts[pi], self.nodes[idx[pi, ci]])
        return [(idx[i][ok[i]], dist[i][ok[i]]) for i in range(pts.shape[0])]

    def grid_connections(
        self, point_xy: FloatArray, mask: BoolArray, k: int = 8, radius_m: float | None = None
    ) -> tuple[IntArray, FloatArray]:
        """The nodes within ``radius_m`` (default: twice the connection radius) that a path
        through ``mask`` cells joins to ``point_xy``, nearest first by that path, with the
        path lengths (metres); up to ``k`` of them.

        The fallback of :meth:`connections` for a point no straight segment joins to the
        graph: a robot that navigation drove into the clearance zone, between clutter,
        still has a way out along free cells, and a plan must start from where it is.
        """
        assert self._grid is not None, "update() the graph before querying it"
        grid = self._grid
        none = (np.zeros(0, dtype=np.intp), np.zeros(0))
        radius = 2.0 * self.params.connect_radius_m if radius_m is None else radius_m
        rc = grid.world_to_cell(np.asarray(point_xy, dtype=np.float64))
        if self.n_nodes == 0 or not grid.in_bounds(rc) or not mask[rc[0], rc[1]]:
            return none
        reach = math.ceil(radius / grid.resolution)
        rows, cols = grid.shape
        r0, r1 = max(0, int(rc[0]) - reach), min(rows, int(rc[0]) + reach + 1)
        c0, c1 = max(0, int(rc[1]) - reach), min(cols, int(rc[1]) + reach + 1)
        dist = geodesic_distance(mask[r0:r1, c0:c1], [[int(rc[0]) - r0, int(rc[1]) - c0]])
        node_rc = grid.world_to_cell(self.nodes)
        inside = (
            (node_rc[:, 0] >= r0)
            & (node_rc[:, 0] < r1)
            & (node_rc[:, 1] >= c0)
            & (node_rc[:, 1] < c1)
        )
        idx = np.flatnonzero(inside)
        d = dist[node_rc[idx, 0] - r0, node_rc[idx, 1] - c0] * grid.resolution
        ok = np.isfinite(d) & (d <= radius)
        idx, d = idx[ok], d[ok]
        order = np.lexsort((idx, d))[:k]
        return idx[order], d[order]

    def adjacency(
        self,
        extra: Sequence[tuple[IntArray, FloatArray]] = (),
        outgoing_only: Sequence[bool] | None = None,
        *,
        bridged: bool = True,
    ) -> sparse.csr_matrix:
        """Sparse adjacency (edge lengths in metres) of the graph plus extra nodes.

        Extra node ``i`` gets index ``n_nodes + i`` and edges to the given graph nodes,
        in both directions unless ``outgoing_only[i]``. Graph edges (and, with
        ``bridged``, the bridges) go both ways.
        """
        n = self.n_nodes + len(extra)
        flags = list(outgoing_only) if outgoing_only is not None else [False] * len(extra)
        edges, edge_m = self.edges, self.lengths
        if bridged and self.bridges.shape[0]:
            edges = np.concatenate([edges, self.bridges])
            edge_m = np.concatenate([edge_m, self.bridge_lengths])
        src = [edges[:, 0], edges[:, 1]]
        dst = [edges[:, 1], edges[:, 0]]
        val = [edge_m, edge_m]
        for i, ((nodes, lengths), out_only) in enumerate(zip(extra, flags, strict=True)):
            me = np.full(nodes.shape[0], self.n_nodes + i, dtype=np.intp)
            src.append(me)
            dst.append(nodes)
            val.append(lengths)
            if not out_only:
                src.append(nodes)
                dst.append(me)
                val.append(lengths)
        # Zero-length arcs would vanish from a sparse matrix: give them a micrometre.
        v = np.maximum(np.concatenate(val), 1e-6)
        m = sparse.coo_matrix((v, (np.concatenate(src), np.concatenate(dst))), shape=(n, n))
        return m.tocsr()


class _CellPool:
    """The True cells of a mask, drawn by rank (the i-th in row-major order) as
    ``np.flatnonzero(mask)[i]``, and removed, at a cost that does not grow with the map.

    Growth draws a batch of cells per round from the cells not yet covered, and a large
    map has millions of them: listing them anew every round cost more than the round.
    A count per row finds a rank's row, and only that row is listed.
    """

    def __init__(self, mask: BoolArray) -> None:
        self._mask = np.ascontiguousarray(mask)
        self._row_count = np.count_nonzero(mask, axis=1).astype(np.int64)
        self.size = int(self._row_count.sum())

    def nth(self, ranks: IntArray) -> IntArray:
        """Flat indices of the cells of the given ranks (each < :attr:`size`)."""
        return pool_nth(self._mask, self._row_count, ranks)

    def discard(self, flat: IntArray) -> None:
        """Remove the cells of the flat indices ``flat`` (present or not, repeated or not)."""
        self.size -= pool_discard(self._mask, self._row_count, flat)


def _thin(points: FloatArray, spacing: float) -> BoolArray:
    """Mask of a greedy subset of ``points`` (in order) with pairwise distances >= ``spacing``."""
    keep = np.ones(points.shape[0], dtype=bool)
    if points.shape[0] <= 1:
        return keep
    pairs = cKDTree(points).query_pairs(spacing, output_type="ndarray")
    if pairs.shape[0] == 0:
        return keep
    pairs = pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]
    return drop_later_of_pairs(pairs, points.shape[0])


def _window_search(
    grid: OccupancyGrid,
    targets_rc: IntArray,
    sources: IntArray,
    margin: int | None,
    d: FloatArray,
    origin: IntArray,
    at: IntArray,
) -> None:
    """The free-cell distance (cells) from the nearest of ``sources`` (sorted flat cells)
    to each cell of ``targets_rc``, and that source, searched in a window ``margin`` cells
    beyond the targets' box (None: the whole grid); written to ``d[at]`` and
    ``origin[at]`` where it is exact.

    A path that leaves the window is longer than ``margin`` (it must step beyond the
    margin), so a distance found within ``margin`` is the distance on the whole grid;
    the others are left as they were (inf)."""
    rows, cols = grid.shape
    # The whole grid is a window whose every distance is exact.
    exact_within = math.inf if margin is None else margin
    if margin is None:
        margin = max(rows, cols)
    r0 = max(0, int(targets_rc[:, 0].min()) - margin)
    r1 = min(rows, int(targets_rc[:, 0].max()) + 1 + margin)
    c0 = max(0, int(targets_rc[:, 1].min()) - margin)
    c1 = min(cols, int(targets_rc[:, 1].max()) + 1 + margin)
    sr, sc = np.divmod(sources, cols)
    inside = (sr >= r0) & (sr < r1) & (sc >= c0) & (sc < c1)
    if not inside.any():
        return
    width = c1 - c0
    local = (sr[inside] - r0) * width + (sc[inside] - c0)
    dist, _, found = dijkstra(
        grid_graph(grid.free[r0:r1, c0:c1]),
        directed=True,
        indices=local,
        min_only=True,
        return_predecessors=True,
    )
    target = (targets_rc[:, 0] - r0) * width + (targets_rc[:, 1] - c0)
    got = dist[target]
    exact = np.isfinite(got) & (got <= exact_within)
    if not exact.any():
        return
    fr, fc = np.divmod(found[target[exact]], width)
    d[at[exact]] = got[exact]
    origin[at[exact]] = (fr + r0) * cols + (fc + c0)
