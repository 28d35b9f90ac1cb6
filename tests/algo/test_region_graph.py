import numpy as np
import pytest

from rgx.algo.region_graph import (
    ExplorationStats,
    build_region_graph,
    touching_pairs,
    travel_per_area,
)


def test_touching_pairs_by_shared_cell_sides():
    labels = np.array(
        [
            [0, 0, 1, -1],
            [2, -1, -1, 3],
        ],
        dtype=np.int32,
    )
    t = touching_pairs(labels, 4)
    assert t[0, 1] and t[1, 0] and t[0, 2]
    assert not t[1, 3] and not t[2, 3] and not t.diagonal().any()


def test_workload_and_edge_weights_as_in_the_design():
    labels = np.array([[0, 0, 1, -1, 2, 2, 2]], dtype=np.int32)
    dist = np.array([[0.0, 5.0, 9.0], [5.0, 0.0, 4.0], [9.0, 4.0, 0.0]])
    vp = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    g = build_region_graph(
        labels, np.array([7, 8, 9]), vp, dist, cell_area_m2=0.5, ratio_m_per_m2=0.2
    )
    assert [r.area_m2 for r in g.regions] == [1.0, 0.5, 1.5]
    assert g.workload_m.tolist() == pytest.approx([0.2, 0.1, 0.3])
    assert [r.frontier for r in g.regions] == [7, 8, 9]
    # 0 and 1 touch, but touching unknown is no way between them: the travel distance.
    assert g.touching[0, 1] and not g.touching[1, 2]
    assert g.distance_m[0, 1] == 5.0 and g.distance_m[1, 2] == 4.0 and g.distance_m[0, 2] == 9.0


def test_unobservable_cells_add_no_workload():
    labels = np.array([[0, 0, 0, 1, 1]], dtype=np.int32)
    observable = np.array([[True, False, False, True, True]])
    g = build_region_graph(
        labels, np.array([0, 1]), np.zeros((2, 2)), np.zeros((2, 2)), 1.0, 0.5, observable
    )
    assert [r.cells for r in g.regions] == [3, 2]
    assert [r.area_m2 for r in g.regions] == [3.0, 2.0]
    assert [r.observable_m2 for r in g.regions] == [1.0, 2.0]
    assert g.workload_m.tolist() == [0.5, 1.0]


def test_empty_regions_are_left_out_and_keep_their_label():
    labels = np.array([[0, 0, 2]], dtype=np.int32)
    g = build_region_graph(
        labels, np.array([0, 1, 2]), np.zeros((3, 2)), np.zeros((3, 3)), 1.0, 1.0
    )
    assert [(r.index, r.label) for r in g.regions] == [(0, 0), (1, 2)]


def test_travel_per_area_uses_the_prior_until_enough_is_explored():
    assert travel_per_area(ExplorationStats(0.0, 0.0), 0.1, 50.0) == 0.1
    assert travel_per_area(ExplorationStats(30.0, 40.0), 0.1, 50.0) == 0.1
    assert travel_per_area(ExplorationStats(30.0, 120.0), 0.1, 50.0) == 0.25


def test_the_graph_does_not_depend_on_the_unlabelled_cells_around_the_partition():
    rng = np.random.default_rng(3)
    labels = rng.integers(-1, 4, size=(6, 7)).astype(np.int32)
    observable = rng.random((6, 7)) < 0.7
    padded = np.full((11, 15), -1, dtype=np.int32)
    padded[2:8, 5:12] = labels
    observable_padded = np.zeros(padded.shape, dtype=bool)
    observable_padded[2:8, 5:12] = observable
    args = (np.arange(4), rng.random((4, 2)), rng.random((4, 4)), 0.25, 0.5)
    a = build_region_graph(labels, *args, observable=observable)
    b = build_region_graph(padded, *args, observable=observable_padded)

    def fields(g):
        return [(r.index, r.label, r.frontier, r.cells, r.area_m2, r.workload_m) for r in g.regions]

    assert fields(a) == fields(b) and len(a.regions) >= 3
    assert (a.touching == b.touching).all()
    assert (a.distance_m == b.distance_m).all()
    assert (a.workload_m == b.workload_m).all()
