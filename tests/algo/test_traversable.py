"""The incremental traversable space gives the masks of the whole-grid computation."""

import pickle

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import ndimage

from rgx.algo.grid import FREE, OCCUPIED, UNKNOWN, OccupancyGrid
from rgx.algo.kernels import boxes_touch_cells, within_distance
from rgx.algo.rrg import RRG, RRGParams
from rgx.algo.traversable import TraversableMask, TraversableSpace, traversable_mask

RES = 0.1


def random_grid(rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
    """Free space with walls, blobs of obstacles and unknown patches."""
    d = np.full(shape, FREE, dtype=np.int8)
    for _ in range(rng.integers(0, 8)):
        r, c = rng.integers(0, shape[0]), rng.integers(0, shape[1])
        if rng.random() < 0.5:
            d[r, max(0, c - 20) : c + 20] = OCCUPIED
        else:
            d[max(0, r - 20) : r + 20, c] = OCCUPIED
    for _ in range(rng.integers(0, 30)):
        r, c = rng.integers(0, shape[0]), rng.integers(0, shape[1])
        d[r : r + rng.integers(1, 4), c : c + rng.integers(1, 4)] = OCCUPIED
    for _ in range(rng.integers(0, 5)):
        r, c = rng.integers(0, shape[0]), rng.integers(0, shape[1])
        d[r : r + rng.integers(2, 30), c : c + rng.integers(2, 30)] = UNKNOWN
    return d


def change(rng: np.random.Generator, d: np.ndarray) -> np.ndarray:
    """A few patches set to any state: seen, blocked, or (as a bad merge would) unseen."""
    d = d.copy()
    for _ in range(rng.integers(0, 6)):
        r, c = rng.integers(0, d.shape[0]), rng.integers(0, d.shape[1])
        h, w = rng.integers(1, 25), rng.integers(1, 25)
        d[r : r + h, c : c + w] = rng.choice([FREE, OCCUPIED, UNKNOWN], p=[0.6, 0.25, 0.15])
    return d


def whole_grid_candidates(trav: np.ndarray, nodes_rc: np.ndarray, spacing: float) -> np.ndarray:
    """The traversable cells 8-connected to a node's cell, less the nodes' discs."""
    labels, n = ndimage.label(trav, structure=np.ones((3, 3), dtype=bool))
    keep = np.zeros(n + 1, dtype=bool)
    keep[labels[nodes_rc[:, 0], nodes_rc[:, 1]]] = True
    keep[0] = False
    return keep[labels] & ~within_distance(nodes_rc, trav.shape, spacing, RES)


def box_holds_a_cell(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Whether each segment's box of cells, widened by a cell and clipped to the map,
    holds a ``mask`` cell (one box at a time)."""
    want = np.zeros(a.shape[0], dtype=bool)
    for i in range(a.shape[0]):
        lo = np.floor(np.minimum(a[i], b[i])).astype(int) - 1
        hi = np.floor(np.maximum(a[i], b[i])).astype(int) + 2
        lo, hi = np.clip(lo, 0, mask.shape), np.clip(hi, 0, mask.shape)
        want[i] = bool(mask[lo[0] : hi[0], lo[1] : hi[1]].any())
    return want


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    tile=st.sampled_from([5, 8, 16, 64]),
    radius=st.sampled_from([0.0, 0.15, 0.3, 0.45]),
)
def test_the_space_carried_along_gives_the_whole_grid_masks(seed, tile, radius):
    rng = np.random.default_rng(seed)
    shape = (int(rng.integers(20, 90)), int(rng.integers(20, 90)))
    spacing = 0.75
    data = random_grid(rng, shape)
    space = TraversableSpace(radius, spacing, tile=tile)
    nodes = np.zeros((0, 2), dtype=np.intp)
    previous = None
    for step in range(6):
        grid = OccupancyGrid(data, RES)
        trav, lost = space.update(grid) if step else space.update(grid, None, nodes)
        expected = traversable_mask(grid, radius)
        assert np.array_equal(trav, expected)
        want_lost = np.zeros(shape, bool) if previous is None else previous & ~expected
        got_lost = np.zeros(shape, bool)
        got_lost[lost[:, 0], lost[:, 1]] = True
        assert np.array_equal(got_lost, want_lost)
        previous = expected
        # Nodes come and go as in the RRG: the pruned are the untraversable ones.
        gone = ~trav[nodes[:, 0], nodes[:, 1]] if nodes.shape[0] else np.zeros(0, bool)
        space.cover(nodes[gone], -1)
        nodes = nodes[~gone]
        free_cells = np.argwhere(trav)
        if free_cells.shape[0]:
            new = free_cells[rng.integers(0, free_cells.shape[0], size=rng.integers(0, 6))]
            space.cover(new, +1)
            nodes = np.concatenate([nodes, new])
        got = space.candidates(nodes)
        assert np.array_equal(got, whole_grid_candidates(trav, nodes, spacing))
        got[:] = False  # the caller's copy: the space's own mask is not touched
        assert np.array_equal(space.candidates(nodes), whole_grid_candidates(trav, nodes, spacing))
        data = change(rng, data)


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    tile=st.sampled_from([5, 16, 64]),
    radius=st.sampled_from([0.0, 0.3, 0.45]),
)
def test_the_mask_alone_carried_along_is_the_whole_grid_mask(seed, tile, radius):
    rng = np.random.default_rng(seed)
    shape = (int(rng.integers(20, 90)), int(rng.integers(20, 90)))
    data = random_grid(rng, shape)
    kept = TraversableMask(radius, tile=tile)
    held: list[tuple[np.ndarray, np.ndarray]] = []
    for _ in range(6):
        grid = OccupancyGrid(data, RES)
        mask = kept.update(grid)
        expected = traversable_mask(grid, radius)
        assert np.array_equal(mask, expected)
        held.append((mask, expected))
        data = change(rng, data)
    # A mask handed out earlier is never changed by a later update.
    for mask, expected in held:
        assert np.array_equal(mask, expected)


def test_a_component_joined_across_many_tiles_is_reached_from_one_seed():
    # A corridor that winds through every tile of its rows: one seed reaches all of it.
    d = np.full((40, 120), OCCUPIED, np.int8)
    d[5, 2:118] = FREE
    d[5:35, 117] = FREE
    d[34, 2:118] = FREE
    grid = OccupancyGrid(d, RES)
    space = TraversableSpace(0.0, 0.05, tile=7)
    space.update(grid, None, np.zeros((0, 2), np.intp))
    got = space.candidates(np.array([[5, 2]]))
    assert np.array_equal(got, grid.free)
    d[20, 117] = OCCUPIED  # cut the corridor: the far half is no longer reached
    _, lost = space.update(OccupancyGrid(d.copy(), RES))
    assert lost.tolist() == [[20, 117]]
    got = space.candidates(np.array([[5, 2]]))
    assert got[5, 2:118].all() and got[5:20, 117].all()
    assert not got[21:35, 117].any() and not got[34].any()


def test_the_space_refuses_another_geometry():
    space = TraversableSpace(0.3, 0.75)
    space.update(OccupancyGrid(np.zeros((10, 10), np.int8), RES))
    with pytest.raises(ValueError, match="one map geometry"):
        space.update(OccupancyGrid(np.zeros((10, 11), np.int8), RES))
    with pytest.raises(RuntimeError, match="update"):
        TraversableSpace(0.3, 0.75).candidates(np.zeros((0, 2), np.intp))
    kept = TraversableMask(0.3)
    kept.update(OccupancyGrid(np.zeros((10, 10), np.int8), RES))
    with pytest.raises(ValueError, match="one map geometry"):
        kept.update(OccupancyGrid(np.zeros((10, 10), np.int8), 2 * RES))
    with pytest.raises(ValueError, match="at least 2"):
        TraversableMask(0.3, tile=1)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_boxes_touch_cells_answers_as_the_mask_does(seed):
    rng = np.random.default_rng(seed)
    shape = (int(rng.integers(1, 80)), int(rng.integers(1, 80)))
    mask = rng.random(shape) < rng.choice([0.0, 0.002, 0.02, 0.2])
    a = rng.uniform(-3, shape[0] + 3, (50, 2)) * [1, shape[1] / shape[0]]
    b = a + rng.uniform(-12, 12, (50, 2))
    got = boxes_touch_cells(a, b, np.argwhere(mask), shape)
    assert np.array_equal(got, box_holds_a_cell(a, b, mask))


def grow_through(rrg: RRG, grids: list[np.ndarray], fresh_space: bool) -> RRG:
    rng = np.random.default_rng(7)
    for d in grids:
        if fresh_space:
            rrg = pickle.loads(pickle.dumps(rrg))  # as a plan worker gets it: no masks kept
        rrg.update(OccupancyGrid(d, RES), np.array([[1.0, 1.0], [6.0, 4.0]]), rng)
    return rrg


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_a_graph_grown_with_kept_masks_equals_one_rebuilt_every_update(seed):
    rng = np.random.default_rng(seed)
    data = random_grid(rng, (70, 90))
    data[:, :] = np.where(rng.random(data.shape) < 0.5, UNKNOWN, data)  # half unseen
    grids = [data]
    for _ in range(4):
        grids.append(change(rng, grids[-1]))
    params = RRGParams(batch=16, max_rounds=30)
    kept = grow_through(RRG(params), grids, fresh_space=False)
    rebuilt = grow_through(RRG(params), grids, fresh_space=True)
    assert np.array_equal(kept.nodes, rebuilt.nodes)
    assert np.array_equal(kept.edges, rebuilt.edges)
    assert np.array_equal(kept.traversable, rebuilt.traversable)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_the_prune_keeps_exactly_the_old_edges_still_clear(seed):
    from rgx.algo.rrg import segments_free

    rng = np.random.default_rng(seed)
    data = random_grid(rng, (60, 80))
    rrg = RRG(RRGParams(batch=32, max_rounds=40))
    grid = OccupancyGrid(data, RES)
    rrg.update(grid, np.array([[1.0, 1.0], [5.0, 3.0], [7.0, 5.0]]), np.random.default_rng(1))
    nodes, edges = rrg.nodes.copy(), rrg.edges.copy()
    after = OccupancyGrid(change(rng, data), RES)
    assert rrg._space is not None
    trav, lost = rrg._space.update(after)
    if not (rrg.n_nodes and lost.shape[0]):
        return
    rrg._prune(after, trav, lost)
    rc = after.world_to_cell(nodes)
    kept = trav[rc[:, 0], rc[:, 1]]
    both = kept[edges[:, 0]] & kept[edges[:, 1]]
    clear = np.zeros(edges.shape[0], dtype=bool)
    clear[both] = segments_free(after, trav, nodes[edges[both, 0]], nodes[edges[both, 1]])
    remap = np.cumsum(kept) - 1
    assert np.array_equal(rrg.edges, remap[edges[clear]])
    assert np.array_equal(rrg.nodes, nodes[kept])
