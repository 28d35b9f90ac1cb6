import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from rgx.algo.frontiers import cluster_frontiers, detect_frontier_cells
from rgx.algo.grid import OccupancyGrid, grid_from_strings
from rgx.algo.partition import (
    NO_REGION,
    observable_unknown,
    open_unknown,
    partition_unknown,
    partition_with_depth,
)


def picture(labels):
    return ["".join("-" if v == NO_REGION else str(v) for v in row) for row in labels[::-1]]


def test_unknown_cells_go_to_the_nearest_frontier():
    g = grid_from_strings(
        [
            "????????",
            "????????",
            "..####..",
        ]
    )
    frontiers = cluster_frontiers(g, detect_frontier_cells(g), max_width_m=1.5)
    assert [f.cells.tolist() for f in frontiers] == [[[0, 0], [0, 1]], [[0, 6], [0, 7]]]
    labels = partition_unknown(g, frontiers)
    assert picture(labels) == [
        "00001111",
        "00001111",
        "--------",
    ]


def test_sealed_pockets_belong_to_no_region():
    g = grid_from_strings(
        [
            "??????",
            "......",
            ".###..",
            ".#?#..",
            ".###..",
        ]
    )
    assert not open_unknown(g)[1, 2], "the cell inside the block cannot be uncovered"
    frontiers = cluster_frontiers(g, detect_frontier_cells(g), max_width_m=10)
    labels = partition_unknown(g, frontiers)
    assert picture(labels) == ["000000", "------", "------", "------", "------"]


def test_roi_restricts_the_partition():
    g = grid_from_strings(["????", "...."])
    roi = np.zeros(g.shape, dtype=bool)
    roi[1, :2] = True
    frontiers = cluster_frontiers(g, detect_frontier_cells(g, roi), max_width_m=10)
    labels = partition_unknown(g, frontiers, roi)
    assert picture(labels) == ["00--", "----"]


def test_no_frontier_no_region():
    g = grid_from_strings(["??", ".."])
    assert (partition_unknown(g, []) == NO_REGION).all()


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.booleans())
def test_every_open_unknown_cell_is_in_exactly_one_region_of_its_nearest_frontier(seed, with_roi):
    rng = np.random.default_rng(seed)
    data = rng.choice(np.array([0, 100, -1], np.int8), size=(25, 35), p=[0.5, 0.15, 0.35])
    g = OccupancyGrid(data, 0.1)
    roi = rng.random(g.shape) < 0.7 if with_roi else None
    frontiers = cluster_frontiers(g, detect_frontier_cells(g, roi), max_width_m=0.8)
    labels = partition_unknown(g, frontiers, roi)
    target = open_unknown(g, roi)
    if not frontiers:
        assert (labels == NO_REGION).all()
        return
    # Exactly the open unknown cells in the ROI are labelled, each with one valid label.
    assert ((labels != NO_REGION) == target).all()
    assert labels.max() < len(frontiers)
    # The label's frontier is (one of) the nearest.
    cells = np.argwhere(target)
    dist = np.stack(
        [np.min(np.linalg.norm(cells[:, None] - f.cells[None], axis=2), axis=1) for f in frontiers]
    )
    own = dist[labels[cells[:, 0], cells[:, 1]], np.arange(cells.shape[0])]
    assert np.allclose(own, dist.min(axis=0))


def test_observable_unknown_is_the_open_unknown_within_range_of_a_frontier():
    d = np.full((10, 100), -1, np.int8)
    d[:, :10] = 0  # known free up to x = 1 m; the frontier cells are column 9
    g = OccupancyGrid(d, 0.1)
    seen = observable_unknown(g, None, 2.0)
    assert seen[:, 10:30].all() and not seen[:, 30:].any()
    roi = np.zeros(g.shape, bool)
    roi[:, 20:] = True  # an ROI that starts 1 m beyond the frontier still has some
    assert (observable_unknown(g, roi, 2.0) == (seen & roi)).all()
    assert observable_unknown(g, roi, 2.0)[:, 20:30].all()


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), range_m=st.sampled_from([0.35, 1.0, 2.5]))
def test_observable_unknown_in_a_small_roi_is_the_whole_maps_answer_cut_to_it(seed, range_m):
    """The distances are taken only around the ROI's unknown cells: the answer must be
    the one over the whole map, cut to the ROI, with frontiers outside the ROI counted."""
    from scipy import ndimage

    rng = np.random.default_rng(seed)
    d = np.full((60, 80), -1, np.int8)
    for _ in range(3):  # known rooms in the unknown, a few walls
        r, c = rng.integers(0, 50), rng.integers(0, 70)
        d[r : r + rng.integers(3, 25), c : c + rng.integers(3, 25)] = 0
    d[rng.random(d.shape) < 0.03] = 100
    g = OccupancyGrid(d, 0.1)
    roi = np.zeros(g.shape, bool)
    r, c = rng.integers(0, 60), rng.integers(0, 80)
    roi[r : r + rng.integers(1, 20), c : c + rng.integers(1, 20)] = True
    frontier = detect_frontier_cells(g)
    near = ~(ndimage.distance_transform_edt(~frontier) * 0.1 > range_m)
    assert (observable_unknown(g, roi, range_m) == (open_unknown(g, roi) & near)).all()


def _whole_map_partition(grid, frontiers, roi):
    """The partition with the distance transform over the whole map (the plain form)."""
    from scipy import ndimage

    owner = np.full(grid.shape, NO_REGION, dtype=np.int32)
    for i, f in enumerate(frontiers):
        owner[f.cells[:, 0], f.cells[:, 1]] = i
    dist, (near_r, near_c) = ndimage.distance_transform_edt(owner == NO_REGION, return_indices=True)
    target = open_unknown(grid, roi)
    labels = np.full(grid.shape, NO_REGION, dtype=np.int32)
    labels[target] = owner[near_r[target], near_c[target]]
    return labels, dist * grid.resolution


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10_000), with_roi=st.booleans())
def test_the_partition_in_the_frontiers_box_is_the_whole_maps_partition(seed, with_roi):
    """The transform runs in the box of the frontiers and the ROI's unknown cells: every
    label, and the depth of every labelled cell, must be those of the whole map's
    transform, ties between equally near frontiers included."""
    rng = np.random.default_rng(seed)
    d = np.full((60, 80), -1, np.int8)
    for _ in range(4):
        r, c = rng.integers(0, 55), rng.integers(0, 75)
        d[r : r + rng.integers(2, 20), c : c + rng.integers(2, 20)] = 0
    d[rng.random(d.shape) < 0.03] = 100
    g = OccupancyGrid(d, 0.1)
    roi = None
    if with_roi:
        roi = np.zeros(g.shape, bool)
        r, c = rng.integers(0, 50), rng.integers(0, 70)
        roi[r : r + rng.integers(5, 40), c : c + rng.integers(5, 40)] = True
    frontiers = cluster_frontiers(g, detect_frontier_cells(g, roi), 1.0, 1)
    labels, depth = partition_with_depth(g, frontiers, roi)
    ref_labels, ref_depth = _whole_map_partition(g, frontiers, roi)
    assert (labels == ref_labels).all()
    inside = labels >= 0
    assert (depth[inside] == ref_depth[inside]).all()
    assert np.isinf(depth[~inside]).all()


@settings(max_examples=120, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    unknown_share=st.floats(0.05, 0.95),
    roi_kind=st.sampled_from(["box", "cells", "edge", "all"]),
)
def test_an_roi_decides_in_its_window_as_the_whole_map_would(seed, unknown_share, roi_kind):
    """open_unknown and observable_unknown with an ROI look at a window around it; the
    answer is the whole map's, also when components leave the window or the map."""
    from scipy import ndimage

    from rgx.algo.kernels import bounding_box, near_mask, open_unknown_cells
    from rgx.algo.partition import count_observable_unknown, observable_unknown, open_unknown

    rng = np.random.default_rng(seed)
    shape = (int(rng.integers(8, 60)), int(rng.integers(8, 60)))
    # Blobs of unknown and walls, so that components are large and cross any window.
    unknown = ndimage.uniform_filter(rng.random(shape), 5) < np.quantile(
        ndimage.uniform_filter(rng.random(shape), 5), unknown_share
    )
    data = np.where(unknown, -1, 0).astype(np.int8)
    data[rng.random(shape) < 0.15] = 100
    data[:, int(rng.integers(0, shape[1]))] = 100  # a wall that may seal a side
    grid = OccupancyGrid(data, 0.1)
    roi = np.zeros(shape, dtype=bool)
    if roi_kind == "box":
        r0, c0 = rng.integers(0, shape[0]), rng.integers(0, shape[1])
        roi[r0 : r0 + rng.integers(1, 15), c0 : c0 + rng.integers(1, 15)] = True
    elif roi_kind == "cells":
        roi = rng.random(shape) < 0.05
    elif roi_kind == "edge":
        roi[:, :3] = True
    else:
        roi[:] = True
    whole = open_unknown_cells(grid.unknown, grid.free)
    assert np.array_equal(open_unknown(grid, roi), whole & roi)
    # A box given for the ROI (its own, or any larger one) changes nothing.
    box = bounding_box(roi)
    wider = None if box is None else (0, box[1], max(0, box[2] - 3), shape[1])
    for roi_box in (box, wider):
        if roi_box is not None:
            assert np.array_equal(open_unknown(grid, roi, roi_box), whole & roi)
    # A smaller box asks only the ROI's cells in it.
    part = (int(rng.integers(0, shape[0])), shape[0], 0, int(rng.integers(1, shape[1] + 1)))
    in_part = np.zeros(shape, dtype=bool)
    in_part[part[0] : part[1], part[2] : part[3]] = True
    assert np.array_equal(open_unknown(grid, roi, part), whole & roi & in_part)
    frontier = detect_frontier_cells(grid)
    for range_m in (0.3, 1.0):
        want = whole & roi & near_mask(frontier, range_m, grid.resolution)
        assert np.array_equal(observable_unknown(grid, roi, range_m), want)
        assert count_observable_unknown(grid, roi, range_m) == int(want.sum())
        if wider is not None:
            assert count_observable_unknown(grid, roi, range_m, wider) == int(want.sum())
        want_all = whole & near_mask(frontier, range_m, grid.resolution)
        assert np.array_equal(observable_unknown(grid, None, range_m), want_all)
        assert count_observable_unknown(grid, None, range_m) == int(want_all.sum())


def test_a_component_that_leaves_the_window_is_followed_to_free_space_or_its_end():
    """Two unknown corridors start in a small ROI and leave its window through walls: one
    ends at free space (open), the other at a wall (closed, nobody's work)."""
    data = np.full((20, 40), 100, dtype=np.int8)
    data[2:18, 30:38] = 0  # free space far from the ROI
    data[5, 2:30] = -1  # reaches the free space at column 30
    data[12, 2:29] = -1  # sealed by the wall at column 29
    grid = OccupancyGrid(data, 0.1)
    roi = np.zeros(data.shape, dtype=bool)
    roi[4:14, 2:6] = True
    got = open_unknown(grid, roi)
    assert got[5, 2:6].all(), "the corridor that leads to free space can be uncovered"
    assert not got[12].any(), "the sealed corridor cannot"
    assert np.array_equal(got, open_unknown(grid) & roi)
