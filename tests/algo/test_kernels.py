"""The compiled kernels against the numpy expressions they replace (exact equality)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import ndimage

from rgx.algo.grid import OccupancyGrid
from rgx.algo.kernels import (
    boxes_touch_cells,
    fov_counts,
    near_mask,
    open_unknown_cells,
    segments_clear,
    unknown_in_view,
    unknown_reaches_free,
    valid_cells,
    within_distance,
)


def _random_grid(rng: np.random.Generator, shape: tuple[int, int], yaw: float) -> OccupancyGrid:
    data = rng.choice(np.array([0, 100, -1], dtype=np.int8), size=shape, p=[0.7, 0.1, 0.2])
    return OccupancyGrid(data, 0.1, (-1.3, 2.7, yaw))


def _reference_clear(
    grid: OccupancyGrid, mask: np.ndarray, a: np.ndarray, b: np.ndarray, target: np.ndarray | None
) -> np.ndarray:
    flat, inside = grid.segment_cells(a, b)
    ok = inside & mask.ravel()[flat]
    if target is not None:
        ok |= flat == target[:, None]
    return np.asarray(ok.all(axis=1))


@pytest.mark.parametrize("yaw", [0.0, 0.4])
def test_segments_clear_matches_the_sampled_cells(yaw: float) -> None:
    rng = np.random.default_rng(7)
    grid = _random_grid(rng, (60, 80), yaw)
    mask = grid.free | (rng.random(grid.shape) < 0.5)
    # Short and long segments, some leaving the map, some of zero length, some on cell
    # borders (integer and half-integer coordinates stress the floors).
    a = rng.uniform(-3.0, 10.0, (4000, 2))
    b = a + rng.normal(0.0, 1.5, (4000, 2))
    b[:200] = a[:200]
    a[200:400] = np.round(a[200:400] * 10) / 10
    b[200:400] = np.round(b[200:400] * 20) / 20
    got = segments_clear(grid.world_to_continuous(a), grid.world_to_continuous(b), mask)
    assert np.array_equal(got, _reference_clear(grid, mask, a, b, None))
    assert got.any() and not got.all()
    # Lines of sight: the target cell is exempt, also as a clipped outside sample.
    cells = np.stack(
        [rng.integers(0, grid.shape[0], 4000), rng.integers(0, grid.shape[1], 4000)], axis=1
    )
    cells[:50, 0] = 0
    target = cells[:, 0] * grid.shape[1] + cells[:, 1]
    bw = grid.cell_to_world(cells)
    got = segments_clear(
        grid.world_to_continuous(a), grid.world_to_continuous(bw), mask, exempt_flat=target
    )
    assert np.array_equal(got, _reference_clear(grid, mask, a, bw, target))


def test_fov_counts_matches_counting_pairs() -> None:
    rng = np.random.default_rng(3)
    grid = _random_grid(rng, (70, 70), 0.0)
    free = grid.free
    pts = rng.uniform(0.0, 6.0, (40, 2)) + np.array([-1.3, 2.7])
    probes = np.stack([rng.integers(0, 70, 25), rng.integers(0, 70, 25)], axis=1)
    probe_xy = grid.cell_to_world(probes)
    flat = probes[:, 0] * 70 + probes[:, 1]
    got = fov_counts(
        grid.world_to_continuous(pts), pts, grid.world_to_continuous(probe_xy), probe_xy, flat,
        free, 3.0,
    )  # fmt: skip
    a = np.repeat(pts, 25, axis=0)
    b = np.tile(probes, (40, 1))
    in_range = np.linalg.norm(grid.cell_to_world(b) - a, axis=1) <= 3.0
    seen = np.zeros(a.shape[0], dtype=bool)
    bw = grid.cell_to_world(b[in_range])
    seen[in_range] = _reference_clear(
        grid, free, a[in_range], bw, (b[:, 0] * 70 + b[:, 1])[in_range]
    )
    assert np.array_equal(got, seen.reshape(40, 25).sum(axis=1))
    assert got.any()


@pytest.mark.parametrize(
    ("radius", "resolution"),
    [(0.3, 0.1), (0.75, 0.1), (0.25, 0.05), (0.0, 1.0), (2.55, 0.1), (8.0, 0.1)],
)
def test_distance_masks_match_the_distance_transform(radius: float, resolution: float) -> None:
    rng = np.random.default_rng(11)
    mask = rng.random((90, 110)) < 0.03
    mask[40:60, 30:70] = True  # a block: its inside is not stamped, only its boundary
    reference = ~(ndimage.distance_transform_edt(~mask) * resolution > radius)
    assert np.array_equal(near_mask(mask, radius, resolution), reference)
    cells = np.argwhere(mask)
    assert np.array_equal(within_distance(cells, mask.shape, radius, resolution), reference)
    assert not within_distance(
        np.zeros((0, 2), dtype=np.intp), mask.shape, radius, resolution
    ).any()


@pytest.mark.parametrize("cells", [[(2, 3)], [(0, 0), (89, 109)], [(45, 108), (47, 109), (88, 1)]])
def test_a_few_discs_near_the_edges_match_the_distance_transform(cells: list) -> None:
    """Only the rows and columns the discs touch are swept: a disc cut by an edge, and
    discs far apart, come out as the transform has them."""
    mask = np.zeros((90, 110), dtype=bool)
    for r, c in cells:
        mask[r, c] = True
    for radius in (0.35, 1.2):
        reference = ~(ndimage.distance_transform_edt(~mask) * 0.1 > radius)
        got = within_distance(np.argwhere(mask), mask.shape, radius, 0.1)
        assert np.array_equal(got, reference)


def test_valid_cells() -> None:
    data = np.array([[0, 100], [-1, 0]], dtype=np.int8)
    assert valid_cells(data)
    data[1, 1] = 5
    assert not valid_cells(data)
    assert not valid_cells(np.array([[-2]], dtype=np.int8))


def test_a_segment_whose_box_misses_the_mask_has_no_sample_on_it() -> None:
    rng = np.random.default_rng(5)
    grid = _random_grid(rng, (60, 80), 0.0)
    mask = rng.random(grid.shape) < 0.002
    a = rng.uniform(-2.0, 9.0, (5000, 2))
    b = a + rng.normal(0.0, 1.0, (5000, 2))
    touch = boxes_touch_cells(
        grid.world_to_continuous(a), grid.world_to_continuous(b), np.argwhere(mask), mask.shape
    )
    flat, inside = grid.segment_cells(a, b)
    hit = (inside & mask.ravel()[flat]).any(axis=1)
    assert not (hit & ~touch).any()
    assert touch.any() and not touch.all()


@pytest.mark.parametrize("seed", range(6))
def test_boxes_touch_cells_is_the_box_count_anywhere_in_the_map(seed) -> None:
    """Boxes beyond the cells' blocks, or beyond the map, count as the whole map would."""
    rng = np.random.default_rng(seed)
    rows, cols = 70, 90
    mask = np.zeros((rows, cols), dtype=bool)
    r0, c0 = rng.integers(0, rows - 10), rng.integers(0, cols - 10)
    patch = mask[r0 : r0 + rng.integers(1, 10), c0 : c0 + rng.integers(1, 10)]
    patch[...] = rng.random(patch.shape) < 0.3
    a = rng.uniform(-5.0, 95.0, (3000, 2))
    b = a + rng.normal(0.0, 4.0, (3000, 2))
    got = boxes_touch_cells(a, b, np.argwhere(mask), mask.shape)
    want = np.zeros(a.shape[0], dtype=bool)
    for i in range(a.shape[0]):
        lo = np.floor(np.minimum(a[i], b[i])).astype(int) - 1
        hi = np.floor(np.maximum(a[i], b[i])).astype(int) + 2
        lo, hi = np.clip(lo, 0, (rows, cols)), np.clip(hi, 0, (rows, cols))
        want[i] = bool(mask[lo[0] : hi[0], lo[1] : hi[1]].any())
    assert np.array_equal(got, want)
    assert got.any() or not mask.any()


def test_open_unknown_cells_matches_labelling() -> None:
    rng = np.random.default_rng(9)
    for _ in range(20):
        unknown = rng.random((50, 70)) < rng.uniform(0.3, 0.8)
        free = ~unknown & (rng.random((50, 70)) < 0.3)
        labels, n = ndimage.label(unknown, structure=ndimage.generate_binary_structure(2, 1))
        beside = np.zeros_like(free)
        beside[1:, :] |= free[:-1, :]
        beside[:-1, :] |= free[1:, :]
        beside[:, 1:] |= free[:, :-1]
        beside[:, :-1] |= free[:, 1:]
        touching = np.zeros(n + 1, dtype=bool)
        touching[labels[unknown & beside]] = True
        touching[0] = False
        assert np.array_equal(open_unknown_cells(unknown, free), touching[labels])


def test_unknown_reaches_free_answers_as_open_unknown_cells_at_each_seed() -> None:
    rng = np.random.default_rng(11)
    answers = set()
    for _ in range(30):
        unknown = rng.random((40, 60)) < rng.uniform(0.4, 0.8)
        free = ~unknown & (rng.random((40, 60)) < rng.uniform(0.0, 0.1))
        cells = np.argwhere(unknown)
        seeds = cells[rng.integers(0, cells.shape[0], 25)]
        want = open_unknown_cells(unknown, free)[seeds[:, 0], seeds[:, 1]]
        data = np.where(unknown, -1, np.where(free, 0, 100)).astype(np.int8)
        assert np.array_equal(unknown_reaches_free(data, seeds), want)
        answers |= set(want.tolist())
    assert answers == {False, True}, "both open and closed components were asked about"
    assert unknown_reaches_free(data, np.zeros((0, 2), dtype=np.intp)).shape == (0,)


def test_a_beam_sample_outside_its_window_is_an_error_not_a_stray_write() -> None:
    from rgx.algo.kernels import beam_walk

    blocking = np.zeros((5, 5), dtype=bool)
    off = np.array([[0.0, 1.0, 2.0, 3.0]])
    seen = beam_walk(blocking, (2.0, 2.0), (off * 0.0, off * 0.0), (0, 0))
    assert seen.sum() == 1 and seen[2, 2]
    with pytest.raises(IndexError):
        beam_walk(blocking, (2.0, 2.0), (off, off * 0.0), (0, 0))


def test_unknown_in_view_estimates_the_area_a_scan_would_show() -> None:
    unknown = np.full((200, 200), -1, dtype=np.int8)
    centre = np.array([[100.5, 100.5]])
    # All unknown: the whole disc, about pi r^2 cells, at any beam count.
    for beams in (32, 95, 400):
        (area,) = unknown_in_view(centre, unknown, 60.0, beams)
        assert area == pytest.approx(np.pi * 60**2, rel=0.03)
    # A wall 10 cells east: the half-plane beyond it is hidden, the rest is seen.
    walled = unknown.copy()
    walled[:, 111] = 100
    (area,) = unknown_in_view(centre, walled, 60.0, 400)
    hidden = 60**2 * np.arccos(10 / 60) - 10 * np.sqrt(60**2 - 10**2)  # the circular segment
    assert area == pytest.approx(np.pi * 60**2 - hidden, rel=0.03)
    # Known free cells are not counted; the grid's edge stops a beam.
    free = np.zeros((200, 200), dtype=np.int8)
    assert unknown_in_view(centre, free, 60.0, 95)[0] == 0.0
    (corner,) = unknown_in_view(np.array([[0.5, 0.5]]), unknown, 60.0, 400)
    assert corner == pytest.approx(np.pi * 60**2 / 4, rel=0.05), "a quarter disc in the grid"
    assert unknown_in_view(np.zeros((0, 2)), unknown, 60.0, 95).shape == (0,)


def test_unknown_in_view_counts_only_the_masked_cells() -> None:
    unknown = np.full((200, 200), -1, dtype=np.int8)
    west = np.zeros((200, 200), dtype=bool)
    west[:, :100] = True
    centre = np.array([[100.5, 100.0]])
    (left,) = unknown_in_view(centre, unknown, 60.0, 400, west)
    (right,) = unknown_in_view(centre, unknown, 60.0, 400, ~west)
    (both,) = unknown_in_view(centre, unknown, 60.0, 400)
    assert left == pytest.approx(np.pi * 60**2 / 2, rel=0.03)
    assert right == pytest.approx(left, rel=0.03)
    assert both == pytest.approx(left + right)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_label_nearest_is_the_feature_transforms_labels_and_distances(seed: int) -> None:
    from rgx.algo.kernels import label_nearest

    rng = np.random.default_rng(seed)
    owner = np.full((37, 53), -1, dtype=np.int32)
    cells = rng.integers(0, owner.size, size=12)
    owner.flat[cells] = np.arange(12, dtype=np.int32)
    inside = rng.random(owner.shape) < 0.6
    near_r, near_c = ndimage.distance_transform_edt(
        owner == -1, return_distances=False, return_indices=True
    )
    # Written into views of larger arrays, as the partition writes into a window.
    labels = np.full((40, 60), -1, dtype=np.int32)
    depth = np.full((40, 60), np.inf)
    label_nearest((near_r, near_c), inside, owner, 0.05, labels[2:39, 3:56], depth[2:39, 3:56])
    want_labels = np.full(owner.shape, -1, dtype=np.int32)
    want_labels[inside] = owner[near_r[inside], near_c[inside]]
    distance = ndimage.distance_transform_edt(owner == -1) * 0.05
    want_depth = np.where(inside, distance, np.inf)
    assert np.array_equal(labels[2:39, 3:56], want_labels)
    assert np.array_equal(depth[2:39, 3:56], want_depth)
    assert (labels[:2] == -1).all() and np.isinf(depth[:, :3]).all()  # nothing outside


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(0, 400),
    extent=st.floats(0.5, 60.0),
    cell=st.floats(0.2, 4.0),
    k=st.sampled_from([1, 4, 8]),
)
def test_a_bucket_grid_answers_as_a_kd_tree(seed, n, extent, cell, k) -> None:
    """Nearest-k (with and without a bound) and within-radius queries, near the points
    and far outside them, against ``cKDTree`` over the same points, exactly."""
    from scipy.spatial import cKDTree

    from rgx.algo.kernels import BucketGrid

    rng = np.random.default_rng(seed)
    points = rng.uniform(0, extent, (n, 2))
    grid = BucketGrid(points, cell)
    probe = rng.uniform(-20, extent + 20, (40, 2))
    probe[:5] = points[:5] if n >= 5 else probe[:5]
    if n:
        tree = cKDTree(points)
        for bound in (np.inf, 2.0, 0.7):
            want_d, want_i = tree.query(probe, k=k, distance_upper_bound=bound)
            got_d, got_i = grid.query(probe, k, bound)
            assert np.array_equal(got_d, np.reshape(want_d, (40, k)))
            assert np.array_equal(got_i, np.reshape(want_i, (40, k)))
        want = [sorted(found) for found in tree.query_ball_point(probe, 3.0)]
    else:
        got_d, got_i = grid.query(probe, k)
        assert np.isinf(got_d).all() and (got_i == 0).all()
        want = [[] for _ in range(40)]
    rows, idx = grid.within(probe, 3.0)
    assert [idx[rows == r].tolist() for r in range(40)] == want


def test_a_bucket_grid_breaks_ties_in_distance_by_index() -> None:
    """Equal distances go to the lower index, in every bucket layout (a k-d tree's order
    among ties depends on its shape)."""
    from rgx.algo.kernels import BucketGrid

    points = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0], [5.0, 5.0], [1.0, 0.0]])
    for cell in (0.3, 1.0, 7.0):
        d, i = BucketGrid(points, cell).query(np.zeros((1, 2)), 6)
        assert i.tolist() == [[0, 1, 2, 3, 5, 4]]
        assert d[0, :5].tolist() == [1.0] * 5


def _check_paths(graph, sources, targets, got, pred) -> None:
    """The predecessors lead from each reached target back to its source along a path of
    the target's distance."""
    for i, s in enumerate(sources):
        for t in targets[np.isfinite(got[i])]:
            path, node = [int(t)], int(t)
            while node != s:
                node = int(pred[i, node])
                assert node >= 0
                path.append(node)
                assert len(path) <= graph.shape[0], "the predecessors make a cycle"
            length = 0.0
            for a, b in zip(path[::-1][:-1], path[::-1][1:], strict=True):
                length += graph[a, b]
            assert length == got[i, list(targets).index(t)]


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), tie_weights=st.booleans())
def test_shortest_paths_to_targets_answer_as_scipys_dijkstra(seed, tie_weights):
    from scipy import sparse
    from scipy.sparse.csgraph import dijkstra

    from rgx.algo.kernels import shortest_paths_to_targets

    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 120))
    arcs = int(rng.integers(0, 4 * n))
    src, dst = rng.integers(0, n, arcs), rng.integers(0, n, arcs)
    # Equal weights make equally short paths, where the predecessor may differ.
    w = rng.integers(1, 4, arcs).astype(float) if tie_weights else rng.uniform(0.01, 5, arcs)
    graph = sparse.coo_matrix((w, (src, dst)), shape=(n, n)).tocsr()
    sources = rng.choice(n, size=int(rng.integers(1, min(n, 8) + 1)), replace=False)
    targets = rng.choice(n, size=int(rng.integers(0, n + 1)), replace=False)
    got, pred = shortest_paths_to_targets(graph.indptr, graph.indices, graph.data, sources, targets)
    dist, want_pred = dijkstra(graph, directed=True, indices=sources, return_predecessors=True)
    assert np.array_equal(got, dist[:, targets])
    _check_paths(graph, sources, targets, got, pred)
    if not tie_weights:
        # The same paths as scipy's, but for ties.
        assert np.array_equal(pred[:, targets], want_pred[:, targets])
    # Predecessors kept for only the first sources: the same rows, the same distances.
    first = int(rng.integers(0, sources.shape[0] + 1))
    got_some, pred_some = shortest_paths_to_targets(
        graph.indptr, graph.indices, graph.data, sources, targets, paths_from=first
    )
    assert np.array_equal(got_some, got)
    assert np.array_equal(pred_some, pred[:first])
    # Renumbered by place (any cells, ties among them included): the same answer.
    cells = rng.integers(0, int(rng.integers(1, 40)), (n, 2))
    got_placed, pred_placed = shortest_paths_to_targets(
        graph.indptr, graph.indices, graph.data, sources, targets, cells_rc=cells
    )
    assert np.array_equal(got_placed, got)
    if not tie_weights:
        assert np.array_equal(pred_placed[:, targets], pred[:, targets])
    _check_paths(graph, sources, targets, got_placed, pred_placed)
    with pytest.raises(ValueError, match="distinct"):
        shortest_paths_to_targets(graph.indptr, graph.indices, graph.data, sources, [0, 0])
    with pytest.raises(ValueError, match="cells"):
        shortest_paths_to_targets(
            graph.indptr, graph.indices, graph.data, sources, targets, cells_rc=cells[:-1]
        )
    with pytest.raises(ValueError, match="paths_from"):
        shortest_paths_to_targets(
            graph.indptr, graph.indices, graph.data, sources, targets, paths_from=len(sources) + 1
        )


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), reach=st.integers(0, 12))
def test_cells_near_finds_every_other_cell_within_reach(seed, reach):
    from rgx.algo.kernels import cells_near

    rng = np.random.default_rng(seed)
    cells = rng.integers(-5, 60, (int(rng.integers(0, 40)), 2))
    others = rng.integers(0, 50, (int(rng.integers(0, 30)), 2))
    want = np.zeros(cells.shape[0], dtype=bool)
    for i, (r, c) in enumerate(cells):
        want[i] = bool(
            ((np.abs(others[:, 0] - r) <= reach) & (np.abs(others[:, 1] - c) <= reach)).any()
        )
    assert np.array_equal(cells_near(cells, others, reach), want)


def test_morton_order_walks_the_quadrants_in_z_order() -> None:
    from rgx.algo.kernels import morton_order

    # A 4 x 4 block of cells, listed row by row: the Z curve visits 2 x 2 blocks in turn.
    cells = np.array([(r, c) for r in range(4) for c in range(4)])
    order = morton_order(cells)
    assert [tuple(cells[i]) for i in order[:4]] == [(0, 0), (0, 1), (1, 0), (1, 1)]
    assert [tuple(cells[i]) for i in order[4:8]] == [(0, 2), (0, 3), (1, 2), (1, 3)]
    assert sorted(order.tolist()) == list(range(16))
    # Large coordinates (a map of 100,000 cells a side) and ties keep a stable order.
    far = np.array([[100_000, 3], [0, 0], [100_000, 3], [99_999, 99_999]])
    assert morton_order(far).tolist() == [1, 0, 2, 3]
    with pytest.raises(ValueError, match="non-negative"):
        morton_order(np.array([[0, -1]]))


def _grid_graph_from_edges(passable: np.ndarray):
    """The 8-connected grid graph assembled from its edges with numpy (the form the
    compiled pass replaced): the reference."""
    import math

    from scipy import sparse

    rows, cols = passable.shape
    idx = np.arange(rows * cols).reshape(rows, cols)
    src, dst, val = [], [], []
    for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
        r0, r1 = max(0, -dr), rows - max(0, dr)
        c0, c1 = max(0, -dc), cols - max(0, dc)
        ok = passable[r0:r1, c0:c1] & passable[r0 + dr : r1 + dr, c0 + dc : c1 + dc]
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


@settings(max_examples=80, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    rows=st.integers(1, 30),
    cols=st.integers(1, 30),
    share=st.floats(0.0, 1.0),
)
def test_the_compiled_grid_graph_is_the_matrix_assembled_from_its_edges(seed, rows, cols, share):
    """The same CSR arrays, entry for entry, so a search over it (scipy's Dijkstra, whose
    ties follow the rows' order) gives the same answers."""
    from scipy.sparse.csgraph import dijkstra

    from rgx.algo.geodesic import grid_graph

    rng = np.random.default_rng(seed)
    passable = rng.random((rows, cols)) < share
    got, want = grid_graph(passable), _grid_graph_from_edges(passable)
    assert got.shape == want.shape and got.has_sorted_indices == want.has_sorted_indices
    for name in ("indptr", "indices", "data"):
        assert np.array_equal(getattr(got, name), getattr(want, name)), name
        assert getattr(got, name).dtype == getattr(want, name).dtype, name
    free = np.flatnonzero(passable.ravel())
    if free.size:
        sources = rng.choice(free, size=min(3, free.size), replace=False)
        a = dijkstra(got, indices=sources, min_only=True, return_predecessors=True)
        b = dijkstra(want, indices=sources, min_only=True, return_predecessors=True)
        for x, y in zip(a, b, strict=True):
            assert np.array_equal(x, y)
