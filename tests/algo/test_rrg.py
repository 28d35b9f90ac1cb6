import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.sparse.csgraph import connected_components

from rgx.algo.grid import OCCUPIED, OccupancyGrid
from rgx.algo.rrg import RRG, RRGParams, segments_free
from rgx.algo.traversable import traversable_mask

from .helpers import add_pocket


def walled(rows=60, cols=100, res=0.1):
    d = np.zeros((rows, cols), np.int8)
    d[0, :] = d[-1, :] = d[:, 0] = d[:, -1] = OCCUPIED
    return d


def check_graph(rrg: RRG, grid: OccupancyGrid) -> None:
    trav = traversable_mask(grid, rrg.params.robot_radius_m)
    rc = grid.world_to_cell(rrg.nodes)
    assert trav[rc[:, 0], rc[:, 1]].all(), "every node is traversable"
    a, b = rrg.nodes[rrg.edges[:, 0]], rrg.nodes[rrg.edges[:, 1]]
    assert segments_free(grid, trav, a, b).all(), "every edge is collision free"
    assert np.allclose(rrg.lengths, np.linalg.norm(a - b, axis=1))
    assert (np.linalg.norm(a - b, axis=1) <= rrg.params.connect_radius_m + 1e-9).all()


def test_traversable_keeps_the_robot_radius_from_obstacles():
    g = OccupancyGrid(walled(10, 10), 0.1)
    trav = traversable_mask(g, 0.25)
    # Wall cells at 0 and 9: cell centres must be more than 0.25 m (2.5 cells) away.
    assert trav[5].tolist() == [False] * 3 + [True] * 4 + [False] * 3


def test_segment_check_sees_a_thin_wall():
    d = walled()
    d[:, 50] = OCCUPIED
    g = OccupancyGrid(d, 0.1)
    mask = g.free
    ok = segments_free(
        g, mask, np.array([[2.0, 3.0], [2.0, 3.0]]), np.array([[8.0, 3.0], [4.0, 3.0]])
    )
    assert ok.tolist() == [False, True]


def test_growth_covers_the_reachable_room_only():
    d = walled()
    d[:, 50] = OCCUPIED  # a wall splits the map; the robot is on the left
    g = OccupancyGrid(d, 0.1)
    rrg = RRG(RRGParams(robot_radius_m=0.2))
    rrg.update(g, np.array([[2.0, 3.0]]), np.random.default_rng(1))
    check_graph(rrg, g)
    assert rrg.n_nodes > 10
    assert (rrg.nodes[:, 0] < 5.0).all(), "nothing beyond the wall"
    # Coverage: every traversable cell on the left is within step of a node.
    trav = traversable_mask(g, 0.2)
    cells = np.argwhere(trav[:, :50])
    xy = g.cell_to_world(cells)
    nearest = np.min(np.linalg.norm(xy[:, None] - rrg.nodes[None], axis=2), axis=1)
    assert nearest.max() < 1.5


def test_update_grows_into_new_space_and_keeps_old_nodes():
    d = walled()
    d[:, 50] = OCCUPIED
    g1 = OccupancyGrid(d, 0.1)
    rng = np.random.default_rng(2)
    rrg = RRG(RRGParams(robot_radius_m=0.2))
    rrg.update(g1, np.array([[2.0, 3.0]]), rng)
    before = rrg.nodes.copy()
    d2 = d.copy()
    d2[20:40, 50] = 0  # a door opens
    g2 = OccupancyGrid(d2, 0.1)
    upd = rrg.update(g2, np.array([[2.0, 3.0]]), rng)
    check_graph(rrg, g2)
    assert upd.nodes_pruned == 0 and upd.nodes_added > 0
    assert np.array_equal(rrg.nodes[: before.shape[0]], before)
    assert (rrg.nodes[:, 0] > 6.0).any(), "the graph reached the other room"


def test_update_prunes_what_becomes_blocked():
    g1 = OccupancyGrid(walled(), 0.1)
    rng = np.random.default_rng(3)
    rrg = RRG(RRGParams(robot_radius_m=0.2))
    rrg.update(g1, np.array([[2.0, 3.0]]), rng)
    d2 = walled()
    d2[:, 45:55] = OCCUPIED  # an obstacle appears across the middle
    g2 = OccupancyGrid(d2, 0.1)
    upd = rrg.update(g2, np.array([[2.0, 3.0]]), rng)
    assert upd.nodes_pruned > 0 and upd.edges_pruned > 0
    check_graph(rrg, g2)


def test_adjacency_with_outgoing_only_extra_nodes():
    g = OccupancyGrid(walled(), 0.1)
    rrg = RRG(RRGParams(robot_radius_m=0.2))
    rrg.update(g, np.array([[2.0, 3.0]]), np.random.default_rng(4))
    links = rrg.connections(np.array([[5.0, 3.0]]), g.free)
    assert links[0][0].size > 0
    adj = rrg.adjacency(links, outgoing_only=[True])
    me = rrg.n_nodes
    assert adj[me].nnz == links[0][0].size
    assert adj[:, me].nnz == 0


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_growth_from_one_root_gives_one_connected_collision_free_graph(seed):
    rng = np.random.default_rng(seed)
    d = walled(80, 120)
    for _ in range(rng.integers(3, 12)):
        r, c = rng.integers(2, 70), rng.integers(15, 110)
        d[r : r + rng.integers(2, 20), c : c + rng.integers(2, 20)] = OCCUPIED
    g = OccupancyGrid(d, 0.1)
    rrg = RRG(RRGParams(robot_radius_m=0.2))
    rrg.update(g, np.array([[0.6, 0.6]]), rng)
    check_graph(rrg, g)
    n_components, _ = connected_components(rrg.adjacency(), directed=False)
    assert n_components == 1


def two_rooms_and_a_narrow_door():
    """Two rooms joined by a 0.4 m door: free, but narrower than a 0.3 m radius allows."""
    d = walled()
    d[:, 50] = OCCUPIED
    d[28:32, 50] = 0
    return OccupancyGrid(d, 0.1)


def test_a_split_graph_is_bridged_along_free_cells():
    g = two_rooms_and_a_narrow_door()
    rrg = RRG(RRGParams(robot_radius_m=0.3))
    # One robot in each room: the rooms' graphs share no edge (no traversable door).
    rrg.update(g, np.array([[2.0, 3.0], [8.0, 3.0]]), np.random.default_rng(5))
    check_graph(rrg, g)
    parts, _ = connected_components(rrg.adjacency(bridged=False), directed=False)
    assert parts == 2
    assert rrg.bridges.shape[0] > 0
    joined, _ = connected_components(rrg.adjacency(), directed=False)
    assert joined == 1
    # A bridge is as long as the free-cell path between its nodes: no shorter than the
    # straight line, and each one ends in the largest part (here: either room).
    a, b = rrg.nodes[rrg.bridges[:, 0]], rrg.nodes[rrg.bridges[:, 1]]
    assert (rrg.bridge_lengths >= np.linalg.norm(a - b, axis=1) - 0.15).all()
    assert ((a[:, 0] < 5.0) != (b[:, 0] < 5.0)).all(), "bridges cross the door"


def two_rooms_and_a_long_narrow_corridor():
    """Rooms 5 m wide at both ends of a 30 m map, joined only by a 20 m corridor 0.4 m
    wide: free, but too narrow for a 0.3 m radius."""
    d = walled(60, 300)
    d[:, 50:250] = OCCUPIED
    d[28:32, 50:250] = 0
    return OccupancyGrid(d, 0.1)


@pytest.mark.parametrize(
    ("make", "long"),
    [(two_rooms_and_a_narrow_door, False), (two_rooms_and_a_long_narrow_corridor, True)],
)
def test_bridges_found_in_a_window_are_the_whole_grids(monkeypatch, make, long):
    import rgx.algo.rrg as rrg_module

    g = make()
    x1 = g.shape[1] * 0.1 - 2.0
    found = {}
    default = rrg_module._BRIDGE_WINDOW_M
    for window_m in (0.0, default, 1e6):  # none, the default, all
        monkeypatch.setattr(rrg_module, "_BRIDGE_WINDOW_M", window_m)
        rrg = RRG(RRGParams(robot_radius_m=0.3))
        rrg.update(g, np.array([[2.0, 3.0], [x1, 3.0]]), np.random.default_rng(5))
        found[window_m] = (rrg.bridges, rrg.bridge_lengths)
    (b0, l0), (b1, l1), (b2, l2) = found.values()
    assert b0.shape[0] > 0
    assert np.array_equal(b0, b1) and np.array_equal(b1, b2)
    assert np.array_equal(l0, l1) and np.array_equal(l1, l2)
    # The corridor's bridges are longer than the window, found on the whole grid.
    assert (l1.min() > default) == long


def test_a_connected_graph_has_no_bridges():
    g = OccupancyGrid(walled(), 0.1)
    rrg = RRG(RRGParams(robot_radius_m=0.2))
    rrg.update(g, np.array([[2.0, 3.0], [8.0, 3.0]]), np.random.default_rng(6))
    assert rrg.bridges.shape == (0, 2)


def test_a_robot_no_segment_joins_is_joined_along_free_cells():
    g = OccupancyGrid(walled(), 0.1)
    rrg = RRG(RRGParams(robot_radius_m=0.2))
    rrg.update(g, np.array([[2.0, 3.0]]), np.random.default_rng(7))
    d = walled()
    # A pocket around (5.05, 3.05) m open at the top, whose exit turns sideways: no
    # straight line leaves it.
    r, c = 30, 50
    add_pocket(d, r, c)
    g2 = OccupancyGrid(d, 0.1)
    robot = g2.cell_to_world(np.array([r, c]))
    rrg.update(g2, np.empty((0, 2)), np.random.default_rng(7))
    assert rrg.connections(robot[None, :], g2.free)[0][0].size == 0
    nodes, lengths = rrg.grid_connections(robot, g2.free)
    assert nodes.size > 0
    straight = np.linalg.norm(rrg.nodes[nodes] - robot, axis=1)
    assert (lengths >= straight - 1e-9).all()
    assert (np.diff(lengths) >= 0).all(), "nearest first"


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    batches=st.lists(st.integers(1, 700), min_size=1, max_size=6),
    k=st.integers(1, 6),
)
def test_the_node_index_answers_as_one_tree_over_every_node(seed, batches, k):
    from scipy.spatial import cKDTree

    from rgx.algo.rrg import NodeIndex

    rng = np.random.default_rng(seed)
    points = rng.uniform(0, 30, (batches[0], 2))
    index = NodeIndex(points)
    for n in batches[1:]:
        points = np.concatenate([points, rng.uniform(0, 30, (n, 2))])
        index.extend(points)
    assert index.size == points.shape[0]
    probe = rng.uniform(-2, 32, (50, 2))
    one = cKDTree(points)
    for bound in (np.inf, 2.0):
        want_d, want_i = one.query(probe, k=k, distance_upper_bound=bound)
        got_d, got_i = index.query(probe, k=k, distance_upper_bound=bound)
        assert np.array_equal(got_d, np.reshape(want_d, (50, k)))
        assert np.array_equal(got_i, np.reshape(want_i, (50, k)))
    rows, idx = index.pairs_within(probe, 3.0)
    want = [sorted(found) for found in one.query_ball_point(probe, 3.0)]
    got = [idx[rows == r].tolist() for r in range(50)]
    assert got == want


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), density=st.floats(0.0, 1.0))
def test_the_cell_pool_draws_by_rank_and_forgets_removed_cells(seed, density):
    from rgx.algo.rrg import _CellPool

    rng = np.random.default_rng(seed)
    mask = rng.random((23, 31)) < density
    reference = mask.copy()
    pool = _CellPool(mask)
    for _ in range(5):
        flat = np.flatnonzero(reference)
        assert pool.size == flat.size
        if flat.size == 0:
            break
        ranks = rng.integers(0, flat.size, size=20)
        assert np.array_equal(pool.nth(ranks), flat[ranks])
        gone = rng.integers(0, mask.size, size=40)  # repeats, and cells already gone
        pool.discard(gone)
        reference.flat[gone] = False
    assert np.array_equal(mask, reference)
