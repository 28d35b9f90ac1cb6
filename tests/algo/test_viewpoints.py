import numpy as np
import pytest

from rgx.algo.frontiers import cluster_frontiers, detect_frontier_cells
from rgx.algo.grid import OccupancyGrid
from rgx.algo.rrg import RRG, RRGParams
from rgx.algo.viewpoints import (
    DropReason,
    _probe_cells,
    fov_scores,
    line_of_sight,
    select_viewpoints,
    view_gain_m2,
)


def corridor():
    """A 10 m x 3 m corridor at 0.1 m, known for x < 5 m, unknown beyond."""
    d = np.zeros((30, 100), np.int8)
    d[0, :] = d[-1, :] = d[:, 0] = 100
    d[:, 50:] = -1
    return OccupancyGrid(d, 0.1)


def test_line_of_sight_is_blocked_by_walls_and_unknown():
    g = corridor()
    d = g.data.copy()
    d[10:20, 20] = 100
    g = g.with_data(d)
    a = np.array([[1.0, 1.5], [1.0, 1.5], [3.0, 1.5]])
    b = np.array([[15, 30], [3, 30], [15, 49]])  # behind the wall; beside it; last free cell
    assert line_of_sight(g, g.free, a, b).tolist() == [False, True, True]
    beyond = np.array([[15, 60]])
    assert not line_of_sight(g, g.free, a[:1], beyond)[0]


def test_fov_counts_only_cells_in_range():
    g = corridor()
    probes = np.array([[5, 49], [15, 49], [25, 49]])
    assert fov_scores(g, np.array([[4.0, 1.5]]), probes, sensor_range_m=6.0)[0] == pytest.approx(
        1.0
    )
    assert fov_scores(g, np.array([[0.5, 1.5]]), probes, sensor_range_m=3.0)[0] == 0.0


def test_the_viewpoint_is_accessible_sees_the_frontier_and_joins_the_rrg():
    g = corridor()
    rrg = RRG(RRGParams(robot_radius_m=0.3))
    rng = np.random.default_rng(5)
    rrg.update(g, np.array([[1.0, 1.5]]), rng)
    frontiers = cluster_frontiers(g, detect_frontier_cells(g), max_width_m=6.0)
    assert len(frontiers) == 1
    sel = select_viewpoints(
        g, frontiers, rrg, rng, sensor_range_m=6.0, samples=30, fov_threshold=0.3, probe_cells=16
    )
    assert not sel.dropped and len(sel.viewpoints) == 1
    vp = sel.viewpoints[0]
    rc = g.world_to_cell(vp.xy)
    assert rrg.traversable[rc[0], rc[1]], "no viewpoint in or next to an obstacle"
    assert vp.fov > 0.3
    assert np.linalg.norm(vp.xy - frontiers[0].centroid_xy) <= 6.0
    assert vp.links.size > 0
    assert np.allclose(np.linalg.norm(rrg.nodes[vp.links] - vp.xy, axis=1), vp.link_lengths_m)


def test_frontiers_without_a_viewpoint_are_dropped_with_the_reason():
    # A frontier in a 0.4 m slot: nothing within range is clear of the walls by 0.3 m.
    d = np.full((40, 40), 100, np.int8)
    d[5:35, 18:22] = 0
    d[35:, 18:22] = -1
    g = OccupancyGrid(d, 0.1)
    rrg = RRG(RRGParams(robot_radius_m=0.3))
    rng = np.random.default_rng(0)
    rrg.update(g, np.array([[2.0, 1.0]]), rng)
    frontiers = cluster_frontiers(g, detect_frontier_cells(g), max_width_m=6.0)
    sel = select_viewpoints(
        g, frontiers, rrg, rng, sensor_range_m=6.0, samples=30, fov_threshold=0.3, probe_cells=16
    )
    assert sel.viewpoints == ()
    assert sel.dropped == {0: DropReason.NO_ACCESSIBLE_SAMPLE}


def test_no_viewpoint_near_one_that_showed_nothing():
    g = corridor()
    frontiers = cluster_frontiers(g, detect_frontier_cells(g), max_width_m=6.0)
    kw = {"sensor_range_m": 6.0, "samples": 30, "fov_threshold": 0.3, "probe_cells": 16}

    def chosen(avoid=None):
        rrg = RRG(RRGParams(robot_radius_m=0.3))
        rng = np.random.default_rng(5)
        rrg.update(g, np.array([[1.0, 1.5]]), rng)
        return select_viewpoints(g, frontiers, rrg, rng, avoid_xy=avoid, avoid_radius_m=1.0, **kw)

    first = chosen().viewpoints[0].xy
    again = chosen(np.array([first]))
    assert len(again.viewpoints) == 1
    assert np.linalg.norm(again.viewpoints[0].xy - first) > 1.0, "looks from elsewhere"
    # With every accessible cell within range near a barren viewpoint: dropped, and why.
    xs, ys = np.meshgrid(np.arange(0.0, 10.1, 0.5), np.arange(0.0, 3.1, 0.5))
    everywhere = np.stack([xs.ravel(), ys.ravel()], axis=1)
    none = chosen(everywhere)
    assert none.viewpoints == () and none.dropped == {0: DropReason.BARREN}


def test_the_gain_score_takes_the_candidate_that_would_see_the_most_unknown():
    # The corridor with a known pillar just beyond the frontier: from behind it little of
    # the unknown can be seen, from beside it a lot.
    g = corridor()
    d = g.data.copy()
    d[3:18, 52:55] = 100
    g = g.with_data(d)
    rrg = RRG(RRGParams(robot_radius_m=0.3))
    rrg.update(g, np.array([[1.0, 1.5]]), np.random.default_rng(5))
    frontiers = cluster_frontiers(g, detect_frontier_cells(g), max_width_m=6.0)
    picks = {}
    for score in ("fov", "gain"):
        picks[score] = select_viewpoints(
            g, frontiers, rrg, np.random.default_rng(9), sensor_range_m=6.0, samples=30,
            fov_threshold=0.3, probe_cells=16, score=score,
        )  # fmt: skip
    cand = picks["gain"].candidate_xy
    assert np.array_equal(cand, picks["fov"].candidate_xy), "the same random candidates"
    (f,) = [f for f in frontiers if f.index == picks["gain"].viewpoints[0].frontier]
    good = cand[fov_scores(g, cand, _probe_cells(f, 16), 6.0) > 0.3]
    gains = view_gain_m2(g, good, 6.0)
    chosen = view_gain_m2(g, picks["gain"].viewpoints[0].xy[None, :], 6.0)[0]
    assert chosen == pytest.approx(gains.max())
    by_fov = view_gain_m2(g, picks["fov"].viewpoints[0].xy[None, :], 6.0)[0]
    assert chosen > by_fov, "the frontier's best view is not the best view beyond it"
