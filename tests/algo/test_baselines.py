import itertools

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rgx.algo.baselines import (
    PLANNER_METHODS,
    plan_greedy,
    plan_method,
    plan_mtsp,
    voronoi_owner,
)
from rgx.algo.grid import OCCUPIED, OccupancyGrid
from rgx.algo.planner import STAGES, plan, plan_basis
from rgx.algo.routing import greedy_assign
from rgx.algo.sensor import partially_explored
from rgx.algo.settings import PlannerSettings, SettingsError
from rgx.maps.builtin import resolve_map

from .helpers import check_guide_path, rooms

FAST = PlannerSettings(solver_solution_limit=20)
EXAMPLES = settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def corridor() -> OccupancyGrid:
    """20 m x 8 m: known free for x in [6, 14) m; unknown beyond, on the left over the full
    height (two regions of 22 m2), on the right behind a 3 m opening (one of 16.8 m2)."""
    d = np.full((80, 200), -1, np.int8)
    d[:, 60:140] = 0
    d[:2, :] = d[-2:, :] = d[:, :2] = d[:, -2:] = OCCUPIED
    d[:25, 140:] = d[55:, 140:] = OCCUPIED
    d[25:55, 140:142] = 0
    return OccupancyGrid(d, 0.1)


def random_case(seed: int, k: int, fraction: float) -> tuple[OccupancyGrid, np.ndarray]:
    starts = np.array([[0.6 + 0.5 * i, 0.6] for i in range(k)])
    return partially_explored(rooms(seed), starts, fraction), starts


def region_distance(p) -> np.ndarray:
    """(k, n) robot -> region viewpoint RRG distance, from the plan's own arrays."""
    return p.robot_distance_m[:, [r.label for r in p.graph.regions]]


def check_common(p, grid):
    """The output contract every planner behind the seam keeps."""
    k = p.robots_xy.shape[0]
    assert len(p.assignments) == k
    assert set(p.timings_s) == set(STAGES)
    seen = [r for a in p.assignments for r in a.regions]
    assert len(seen) == len(set(seen)), "a region in two sequences"
    d = region_distance(p)
    assert p.routes.unassigned == tuple(np.flatnonzero(~np.isfinite(d).any(axis=0)))
    assert not set(seen) & set(p.routes.unassigned)
    for a in p.assignments:
        assert a.regions == p.routes.sequences[a.robot]
        labels = [p.graph.regions[r].label for r in a.regions]
        assert (a.roi == np.isin(p.labels, labels)).all()
        assert a.cost_m == pytest.approx(p.problem.route_cost(a.robot, list(a.regions)))
        path = check_guide_path(p, a, grid)
        if path is None:
            continue
        length = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
        assert length == pytest.approx(d[a.robot, a.regions[0]], abs=1e-3)
    # Travel only: the first arc costs the RRG distance, the route end nothing.
    assert np.array_equal(p.problem.start_cost_m, d)
    assert not p.problem.end_cost_m.any()


def check_mtsp(p):
    """Voronoi cells by RRG distance, except the empty-cell rule; every region covered."""
    d = region_distance(p)
    k, n = d.shape
    owner = np.full(n, -1)
    reach = np.isfinite(d).any(axis=0)
    owner[reach] = np.argmin(d[:, reach], axis=0)
    seqs = [list(s) for s in p.routes.sequences]
    visited = sorted(r for s in seqs for r in s)
    assert visited == sorted(np.flatnonzero(reach).tolist())
    empty = [v for v in range(k) if not (owner == v).any()]
    for v in range(k):
        if v in empty:
            continue
        for r in seqs[v]:
            assert d[v, r] <= d[:, r].min(), f"region {r} is nearer to another robot"
    # The empty-cell rule: in robot order, the nearest region no other route starts with.
    for v in empty:
        others = {seqs[u][0] for u in range(k) if u != v and seqs[u]}
        free = [r for r in np.flatnonzero(np.isfinite(d[v])) if r not in others]
        if not free:
            assert seqs[v] == []
            continue
        assert len(seqs[v]) == 1
        assert d[v, seqs[v][0]] == pytest.approx(min(d[v, r] for r in free))


# -- MTSP ------------------------------------------------------------------------------


@EXAMPLES
@given(st.integers(0, 10_000), st.integers(1, 4), st.floats(0.15, 0.8))
def test_mtsp_properties_on_random_maps(seed, k, fraction):
    grid, starts = random_case(seed, k, fraction)
    p = plan_mtsp(grid, starts, rng=np.random.default_rng(seed), settings=FAST)
    check_common(p, grid)
    check_mtsp(p)


def test_mtsp_on_the_grid_map_splits_by_voronoi_cells():
    truth, poses = resolve_map("grid")
    starts = np.array([pose[:2] for pose in (poses[0], poses[3], poses[4])])
    known = partially_explored(truth, starts, 0.3)
    p = plan_mtsp(known, starts, rng=np.random.default_rng(0), settings=FAST)
    assert p.graph.size >= 4
    check_common(p, known)
    check_mtsp(p)
    longest = max(p.routes.sequences, key=len)
    assert len(longest) >= 2, "some robot visits several viewpoints"


def test_mtsp_route_is_an_open_tsp_path():
    # One robot: it visits every region; no reordering of its route is shorter.
    grid = corridor()
    p = plan_mtsp(grid, [[10.0, 4.0]], rng=np.random.default_rng(0), settings=FAST)
    (seq,) = p.routes.sequences
    assert sorted(seq) == list(range(p.graph.size)) and len(seq) == 3
    best = min(p.problem.route_cost(0, list(q)) for q in itertools.permutations(seq))
    assert p.routes.costs_m[0] == pytest.approx(best)


def test_mtsp_robot_with_an_empty_cell_takes_the_nearest_free_viewpoint():
    # Two robots at the same place: every tie goes to robot 0, so robot 1's cell is empty.
    grid = corridor()
    starts = [[10.0, 4.0], [10.0, 4.0]]
    p = plan_mtsp(grid, starts, rng=np.random.default_rng(0), settings=FAST)
    check_common(p, grid)
    check_mtsp(p)
    zero, one = p.routes.sequences
    assert len(one) == 1 and one[0] not in zero
    assert sorted(zero + one) == list(range(p.graph.size))


def test_voronoi_owner_ties_and_unreachable():
    inf = np.inf
    d = np.array([[1.0, 2.0, inf, 3.0], [1.0, 1.0, inf, inf]])
    assert voronoi_owner(d).tolist() == [0, 1, -1, 0]
    assert voronoi_owner(np.zeros((2, 0))).shape == (0,)


# -- GRE -------------------------------------------------------------------------------


@EXAMPLES
@given(st.integers(0, 10_000), st.integers(1, 4), st.floats(0.15, 0.8))
def test_greedy_properties_on_random_maps(seed, k, fraction):
    grid, starts = random_case(seed, k, fraction)
    p = plan_greedy(grid, starts, rng=np.random.default_rng(seed), settings=FAST)
    check_common(p, grid)
    assert all(len(s) <= 1 for s in p.routes.sequences)
    d = region_distance(p)
    reachable = int(np.isfinite(d).any(axis=0).sum())
    attached = int(np.isfinite(d).any(axis=1).sum())
    assigned = sum(len(s) for s in p.routes.sequences)
    assert assigned == min(reachable, attached)
    # The first pick is the best (robot, point) pair of all.
    if assigned:
        area = np.array([r.area_m2 for r in p.graph.regions])
        utility = area[None, :] - FAST.greedy_distance_weight_m2_per_m * d
        picked = [utility[v, s[0]] for v, s in enumerate(p.routes.sequences) if s]
        assert max(picked) == pytest.approx(utility.max())


@EXAMPLES
@given(st.integers(0, 10_000), st.floats(0.15, 0.8), st.floats(0.0, 30.0))
def test_greedy_single_robot_picks_the_max_utility_point(seed, fraction, beta):
    grid, starts = random_case(seed, 1, fraction)
    s = PlannerSettings(solver_solution_limit=20, greedy_distance_weight_m2_per_m=beta + 1e-3)
    p = plan_greedy(grid, starts, rng=np.random.default_rng(seed), settings=s)
    if p.complete:
        assert p.routes.sequences == ((),)
        return
    # Brute force from the plan's own distances and areas.
    utility = [
        r.area_m2 - s.greedy_distance_weight_m2_per_m * p.robot_distance_m[0, r.label]
        for r in p.graph.regions
    ]
    ((goal,),) = p.routes.sequences
    assert utility[goal] == pytest.approx(max(utility))


def test_greedy_spreads_two_robots_over_far_apart_frontiers():
    # Left: two big regions side by side; right: one smaller region, far from both.
    # Robots side by side in the middle. Gain weighs more than travel here (beta = 1).
    grid = corridor()
    starts = [[10.0, 3.5], [10.0, 4.5]]

    def sides(radius_m: float, seed: int) -> list[bool]:
        s = PlannerSettings(greedy_distance_weight_m2_per_m=1.0, greedy_spread_radius_m=radius_m)
        p = plan_greedy(grid, starts, rng=np.random.default_rng(seed), settings=s)
        assert p.graph.size == 3
        check_common(p, grid)
        return [p.graph.regions[q[0]].viewpoint_xy[0] > 10.0 for q in p.routes.sequences]

    for seed in range(3):
        assert sorted(sides(10.0, seed)) == [False, True], "one robot per side"
        assert sides(1e-3, seed) == [False, False], "without spreading both go left"


def test_greedy_assign_spreading_and_reachability():
    inf = np.inf
    gain = np.array([10.0, 10.0, 4.0])
    d = np.array([[1.0, 1.0, 1.0], [1.0, 1.0, 1.0]])
    # Co-located points: once one is taken, the other's gain is 0, whatever the radius.
    same = np.array([[0.0, 0.0], [0.0, 0.0], [20.0, 0.0]])
    for radius in (5.0, 1e-9):
        assert greedy_assign(
            gain, d, same, distance_weight_m2_per_m=1.0, spread_radius_m=radius
        ) == [0, 2]
    # 0.5 m apart: 10 * 0.5 / 5 = 1 < 4 within the radius; untouched outside it.
    near = np.array([[0.0, 0.0], [0.0, 0.5], [20.0, 0.0]])
    assert greedy_assign(gain, d, near, distance_weight_m2_per_m=1.0, spread_radius_m=5.0) == [0, 2]
    assert greedy_assign(gain, d, near, distance_weight_m2_per_m=1.0, spread_radius_m=0.4) == [0, 1]
    # Unreachable pairs are never chosen; a robot that reaches nothing gets nothing.
    d2 = np.array([[inf, inf, 5.0], [inf, inf, inf]])
    assert greedy_assign(gain, d2, near, distance_weight_m2_per_m=1.0, spread_radius_m=5.0) == [
        2,
        None,
    ]


@settings(max_examples=60, deadline=None)
@given(
    st.integers(1, 5),
    st.integers(0, 6),
    st.integers(0, 2**32 - 1),
)
def test_greedy_assign_without_cost_or_spreading_takes_the_largest_gains(k, n, seed):
    rng = np.random.default_rng(seed)
    gain = rng.permutation(n).astype(float) + 1.0  # distinct
    d = rng.uniform(0.0, 10.0, (k, n))
    xy = rng.uniform(0.0, 10.0, (n, 2))
    goals = greedy_assign(gain, d, xy, distance_weight_m2_per_m=0.0, spread_radius_m=1e-9)
    chosen = [g for g in goals if g is not None]
    assert len(chosen) == len(set(chosen)) == min(k, n)
    assert sorted(gain[chosen]) == sorted(gain)[n - min(k, n) :]
    # Assigned in robot order of best gain: robot 0 (first in ties) gets the top one.
    if n:
        assert goals[0] == int(np.argmax(gain))


def test_greedy_assign_with_clusters_sees_the_work_a_region_leads_to():
    # A speck of 2 m2 at 2 m, and a hall of three touching 20 m2 regions at 14-16 m. By
    # area alone the speck wins (2 - 2 * 2 > 20 - 2 * 14); with the hall's share (60 m2)
    # the hall does.
    gain = np.array([2.0, 20.0, 20.0, 20.0])
    xy = np.array([[2.0, 0.0], [14.0, 0.0], [15.0, 3.0], [16.0, -3.0]])
    d = np.array([[2.0, 14.0, 15.0, 16.0]])
    kw = {"distance_weight_m2_per_m": 2.0, "spread_radius_m": 0.5}
    assert greedy_assign(gain, d, xy, **kw) == [0]
    assert greedy_assign(gain, d, xy, cluster=np.array([0, 1, 1, 1]), **kw) == [1]
    # The share is split among the robots sent in: the second robot's is 60 / 2 = 30 and
    # the third's 20, and the hall still beats the speck (2 + 2 - 4). A speck of 40 m2
    # alone (40 + 40 - 4) beats the hall's first region (20 + 60 - 28) and goes first.
    d3 = np.tile(d, (3, 1))
    assert greedy_assign(gain, d3, xy, cluster=np.array([0, 1, 1, 1]), **kw) == [1, 2, 3]
    gain2 = np.array([40.0, 20.0, 20.0, 20.0])
    got = greedy_assign(gain2, d3, xy, cluster=np.array([0, 1, 1, 1]), **kw)
    assert got[0] == 0 and sorted(got[1:]) == [1, 2]


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 5), st.integers(0, 7), st.integers(0, 2**32 - 1))
def test_greedy_assign_with_one_cluster_is_greedy_assign_without(k, n, seed):
    rng = np.random.default_rng(seed)
    gain = rng.permutation(n).astype(float) * 3.0 + 1.0  # distinct, no near ties
    d = np.round(rng.uniform(0.0, 10.0, (k, n)), 1)
    d[rng.random((k, n)) < 0.2] = np.inf
    xy = rng.uniform(0.0, 10.0, (n, 2))
    kw = {"distance_weight_m2_per_m": 1.0, "spread_radius_m": 3.0}
    one = np.zeros(n, dtype=np.intp)
    assert greedy_assign(gain, d, xy, cluster=one, **kw) == greedy_assign(gain, d, xy, **kw)


# -- dispatch and settings -------------------------------------------------------------


def test_baselines_share_the_front_half_with_plan():
    grid, starts = random_case(5, 3, 0.4)
    ref = plan(grid, starts, rng=np.random.default_rng(3), settings=FAST)
    for f in (plan_mtsp, plan_greedy):
        p = f(grid, starts, rng=np.random.default_rng(3), settings=FAST)
        assert np.array_equal(p.labels, ref.labels)
        assert np.array_equal(p.robot_distance_m, ref.robot_distance_m)
        if f is plan_greedy:  # one region per robot: no travel between viewpoints
            off = ~np.eye(len(ref.viewpoint_distance_m), dtype=bool)
            assert np.isnan(p.viewpoint_distance_m[off]).all()
        else:
            assert np.array_equal(p.viewpoint_distance_m, ref.viewpoint_distance_m)
        assert [r.label for r in p.graph.regions] == [r.label for r in ref.graph.regions]


def test_plan_method_dispatch():
    assert PLANNER_METHODS == ("rgx", "ctr", "mtsp", "gre")
    grid = corridor()
    starts = [[10.0, 4.0]]

    def run(method):
        return plan_method(method, grid, starts, rng=np.random.default_rng(0), settings=FAST)

    ref = plan(grid, starts, rng=np.random.default_rng(0), settings=FAST)
    workloads = ref.graph.workload_m
    assert workloads.min() > 0
    for method in ("rgx", "ctr"):
        p = run(method)
        assert p.routes.sequences == ref.routes.sequences
        # RGX routes charge workloads on top of travel; the baselines do not.
        assert not np.array_equal(p.problem.start_cost_m, region_distance(p))
    mtsp, gre = run("mtsp"), run("gre")
    assert sorted(mtsp.routes.sequences[0]) == [0, 1, 2]
    assert len(gre.routes.sequences[0]) == 1 and gre.routes.solver == "greedy"
    with pytest.raises(ValueError, match="rgx, ctr, mtsp, gre"):
        run("tsp")


def test_baseline_settings_are_validated():
    s = PlannerSettings()
    assert s.greedy_distance_weight_m2_per_m == pytest.approx(2 * s.sensor_range_m)
    assert s.greedy_spread_radius_m == pytest.approx(s.sensor_range_m)
    for name in ("greedy_distance_weight_m2_per_m", "greedy_spread_radius_m"):
        for bad in (0.0, -1.0, float("inf"), float("nan")):
            with pytest.raises(SettingsError, match=name):
                PlannerSettings(**{name: bad})


def test_nothing_left_means_complete_for_every_method():
    truth = rooms(1)
    for method in PLANNER_METHODS:
        p = plan_method(method, truth, [[1.0, 1.0]], rng=np.random.default_rng(0), settings=FAST)
        assert p.complete and p.assignments[0].regions == ()


@EXAMPLES
@given(seed=st.integers(0, 10_000), k=st.integers(1, 3))
def test_viewpoints_a_robot_reaches_are_linked_through_it(seed: int, k: int) -> None:
    """A robot may drive back through where it stands, so two viewpoints it reaches are
    never further apart than its distances to them added (never infinite)."""
    grid = rooms(seed)
    known = partially_explored(grid, [[1.0, 1.0]], 0.4)
    rng = np.random.default_rng(seed)
    free = np.argwhere(known.free & (np.arange(known.shape[1])[None, :] < 40))
    robots = known.cell_to_world(free[rng.choice(len(free), k, replace=False)])
    basis = plan_basis(known, robots, rng=rng, settings=FAST)
    d, vp = basis.robot_distance_m, basis.viewpoint_distance_m
    for v in range(k):
        ok = np.flatnonzero(np.isfinite(d[v]))
        bound = d[v, ok][:, None] + d[v, ok][None, :]
        assert (vp[np.ix_(ok, ok)] <= bound + 1e-9).all()
