import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from rgx.algo.frontiers import cluster_frontiers, detect_frontier_cells
from rgx.algo.grid import OccupancyGrid, grid_from_strings


def rows_of(mask):
    """A mask as strings, top row first, to compare with a literal picture."""
    return ["".join("F" if v else "." for v in row) for row in mask[::-1]]


def test_frontier_cells_are_free_cells_beside_unknown():
    g = grid_from_strings(
        [
            "?????",
            "..#..",
            ".....",
            "#####",
        ]
    )
    assert rows_of(detect_frontier_cells(g)) == [
        ".....",
        "FF.FF",
        ".....",
        ".....",
    ]


def test_diagonal_contact_is_not_a_frontier_and_roi_limits_the_unknown():
    g = grid_from_strings(
        [
            "?#??",
            "#...",
            "....",
        ]
    )
    # (top-left unknown touches the free cell below-right only diagonally)
    assert rows_of(detect_frontier_cells(g)) == ["....", "..FF", "...."]
    roi = np.zeros(g.shape, dtype=bool)
    roi[2, 3] = True  # only the top-right unknown cell counts
    assert rows_of(detect_frontier_cells(g, roi)) == ["....", "...F", "...."]


def test_a_long_frontier_is_split_into_pieces_no_wider_than_the_sensor():
    data = np.zeros((5, 200), np.int8)
    data[3:, :] = -1  # unknown above row 2: a straight frontier 20 m long (0.1 m cells)
    g = OccupancyGrid(data, 0.1)
    clusters = cluster_frontiers(g, detect_frontier_cells(g), max_width_m=6.0)
    assert len(clusters) == 4  # 19.9 m / 6 m -> 4 pieces
    assert all(c.width_m <= 6.0 for c in clusters)
    assert sum(c.size for c in clusters) == 200
    assert [c.index for c in clusters] == [0, 1, 2, 3]


def test_small_clusters_are_dropped():
    g = grid_from_strings(["??????", "......", "######", "..?...", "######"])
    clusters = cluster_frontiers(g, detect_frontier_cells(g), max_width_m=100, min_cells=2)
    assert [c.size for c in clusters] == [6]


@settings(max_examples=40, deadline=None)
@given(
    st.integers(0, 2**32 - 1),
    st.floats(0.3, 3.0),
)
def test_clusters_partition_the_frontier_and_respect_the_width(seed, width):
    rng = np.random.default_rng(seed)
    data = rng.choice(np.array([0, 100, -1], np.int8), size=(30, 40), p=[0.55, 0.15, 0.3])
    g = OccupancyGrid(data, 0.1)
    mask = detect_frontier_cells(g)
    clusters = cluster_frontiers(g, mask, max_width_m=width)
    seen = np.zeros(g.shape, dtype=int)
    for c in clusters:
        seen[c.cells[:, 0], c.cells[:, 1]] += 1
        pts = c.cells * 0.1
        d = np.linalg.norm(pts[:, None] - pts[None], axis=2)
        assert d.max() <= width + 1e-9
    assert (seen == mask.astype(int)).all()


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(0, 9), st.integers(0, 9))
def test_clusters_do_not_depend_on_the_map_beyond_the_frontier(seed, top, left):
    # The clusters are found in the frontier's bounding box: more map below and to the
    # right (walls: no frontier there) gives the same clusters, and the cells are the
    # map's own whatever the box's corner.
    rng = np.random.default_rng(seed)
    data = np.zeros((20 + top, 25 + left), np.int8)
    data[top:, left:] = rng.choice(
        np.array([0, 100, -1], np.int8), size=(20, 25), p=[0.55, 0.15, 0.3]
    )
    g = OccupancyGrid(data, 0.1)
    padded = np.full((data.shape[0] + 7, data.shape[1] + 5), 100, np.int8)
    padded[: data.shape[0], : data.shape[1]] = data
    big = OccupancyGrid(padded, 0.1)
    mask = detect_frontier_cells(g)
    big_mask = detect_frontier_cells(big)
    assert (big_mask[: data.shape[0], : data.shape[1]] == mask).all()
    assert big_mask.sum() == mask.sum()
    small = cluster_frontiers(g, mask, max_width_m=1.0, min_cells=1)
    large = cluster_frontiers(big, big_mask, max_width_m=1.0, min_cells=1)
    seen = np.zeros(big.shape, dtype=int)
    assert len(small) == len(large)
    for a, b in zip(small, large, strict=True):
        assert a.index == b.index and a.width_m == b.width_m
        assert (a.cells == b.cells).all()
        seen[b.cells[:, 0], b.cells[:, 1]] += 1
    assert (seen == big_mask.astype(int)).all()
