import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rgx.algo.grid import OCCUPIED, OccupancyGrid
from rgx.algo.partition import NO_REGION, open_unknown
from rgx.algo.planner import STAGES, label_masks, plan, rrg_params
from rgx.algo.rrg import RRG, RRGUpdate
from rgx.algo.sensor import partially_explored
from rgx.algo.settings import PlannerSettings, SettingsError
from rgx.algo.traversable import traversable_mask
from rgx.algo.viewpoints import DropReason

from .helpers import add_pocket, check_guide_path, rooms

FAST = PlannerSettings(solver_solution_limit=20)


def check_plan(p, grid):
    k = p.robots_xy.shape[0]
    n = p.graph.size
    # Every region in exactly one robot's sequence (all robots reach everything here).
    visited = sorted(r for a in p.assignments for r in a.regions)
    assert visited == list(range(n))
    assert len(p.assignments) == k
    # Every open unknown cell belongs to exactly one region, and ROIs are disjoint.
    labelled = p.labels != NO_REGION
    if n:
        assert (labelled == open_unknown(grid)).all()
    cover = sum(a.roi.astype(int) for a in p.assignments)
    assert (cover == labelled.astype(int)).all()
    # No viewpoint in an obstacle, nor closer to one than the robot radius.
    for vp in p.viewpoints.viewpoints:
        rc = grid.world_to_cell(vp.xy)
        assert p.rrg.traversable[rc[0], rc[1]]
    # Guide paths: from the robot to its first viewpoint, through free cells only.
    for a in p.assignments:
        assert a.cost_m == pytest.approx(p.problem.route_cost(a.robot, list(a.regions)))
        check_guide_path(p, a, grid)
    assert set(p.timings_s) == set(STAGES)


def test_plan_on_a_half_explored_map():
    truth = rooms(0)
    starts = np.array([[0.6, 0.6], [1.2, 0.6], [0.6, 1.2]])
    known = partially_explored(truth, starts, 0.4)
    p = plan(known, starts, rng=np.random.default_rng(0), settings=FAST)
    assert p.graph.size >= 2
    check_plan(p, known)


def test_a_fully_known_map_has_nothing_left():
    truth = rooms(1)
    p = plan(truth, [[1.0, 1.0]], rng=np.random.default_rng(0), settings=FAST)
    assert p.complete and p.assignments[0].regions == ()


def test_same_seed_same_plan():
    truth = rooms(2)
    known = partially_explored(truth, [[1.0, 1.0]], 0.5)
    a = plan(known, [[1.0, 1.0], [1.5, 1.0]], rng=np.random.default_rng(9), settings=FAST)
    b = plan(known, [[1.0, 1.0], [1.5, 1.0]], rng=np.random.default_rng(9), settings=FAST)
    assert a.routes.sequences == b.routes.sequences
    assert np.array_equal(a.labels, b.labels)


def test_incremental_rrg_is_reused_and_the_roi_limits_the_plan():
    truth = rooms(3)
    starts = [[1.0, 1.0]]
    rng = np.random.default_rng(1)
    early = partially_explored(truth, starts, 0.3)
    later = partially_explored(truth, starts, 0.6)
    first = plan(early, starts, rng=rng, settings=FAST)
    second = plan(later, starts, rng=rng, settings=FAST, rrg=first.rrg)
    assert second.rrg is first.rrg and second.rrg_update.nodes_added > 0
    roi = np.zeros(truth.shape, dtype=bool)
    roi[:, 60:] = True
    local = plan(later, starts, rng=rng, settings=FAST, roi=roi, rrg=first.rrg)
    assert (local.labels[:, :60] == NO_REGION).all()


def test_bad_arguments():
    g = rooms(4)
    with pytest.raises(ValueError, match="at least one robot"):
        plan(g, np.zeros((0, 2)), rng=np.random.default_rng(0))
    with pytest.raises(ValueError, match="roi shape"):
        plan(g, [[1, 1]], rng=np.random.default_rng(0), roi=np.ones((3, 3), bool))
    with pytest.raises(SettingsError, match="fov_threshold"):
        PlannerSettings(fov_threshold=1.5)
    with pytest.raises(SettingsError, match="sensor_range_m"):
        PlannerSettings(sensor_range_m=-1)
    with pytest.raises(SettingsError, match="viewpoint_score"):
        PlannerSettings(viewpoint_score="beyond")  # type: ignore[arg-type]


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 10_000), st.integers(1, 4), st.floats(0.15, 0.8))
def test_plan_properties_on_random_maps(seed, k, fraction):
    truth = rooms(seed)
    starts = np.array([[0.6 + 0.5 * i, 0.6] for i in range(k)])
    known = partially_explored(truth, starts, fraction)
    p = plan(known, starts, rng=np.random.default_rng(seed), settings=FAST)
    check_plan(p, known)


def test_frontiers_are_split_finer_when_there_are_more_robots_than_regions():
    # A 12 m x 8 m room known up to x = 4 m: one straight 8 m frontier.
    d = np.full((80, 120), -1, np.int8)
    d[:, :40] = 0
    d[:2, :] = d[-2:, :] = d[:, :2] = d[:, -2:] = OCCUPIED
    g = OccupancyGrid(d, 0.1)
    one = plan(g, [[1.0, 4.0]], rng=np.random.default_rng(0), settings=FAST)
    starts = [[1.0, 1.5 + i] for i in range(4)]
    four = plan(g, starts, rng=np.random.default_rng(0), settings=FAST)
    assert one.graph.size == 2, "8 m of frontier at r = 6 m: two clusters"
    assert four.graph.size >= 4
    assert all(f.width_m <= 6.0 / 2 for f in four.frontiers)
    check_plan(four, g)


def test_a_robot_inside_the_clearance_zone_is_still_planned_for():
    # A room known up to x = 6 m; the robot stands 0.2 m from clutter, in a pocket whose
    # exit turns sideways, where no RRG node can be joined to it by a straight segment.
    d = np.full((80, 120), -1, np.int8)
    d[:, :60] = 0
    d[:2, :] = d[-2:, :] = d[:, :2] = d[:, -2:] = OCCUPIED
    r, c = 40, 30
    add_pocket(d, r, c)
    g = OccupancyGrid(d, 0.1)
    robot = g.cell_to_world(np.array([r, c]))
    # The graph was grown before the clutter was seen (as on intel_lab, seed 1).
    before = d.copy()
    before[r - 4 : r + 3, c - 2 : c + 3] = 0
    first = plan(OccupancyGrid(before, 0.1), robot[None, :], rng=np.random.default_rng(0))
    p = plan(g, robot[None, :], rng=np.random.default_rng(0), settings=FAST, rrg=first.rrg)
    assert not p.rrg.connections(robot[None, :], g.free)[0][0].size, "no straight link"
    assert p.robot_attached[0]
    assert p.graph.size > 0 and not p.complete
    assert p.assignments[0].regions, "the robot gets the work"
    # Its guide path leaves the pocket along free cells (no hop through the clutter).
    check_plan(p, g)


class _FrozenRRG(RRG):
    """A graph that no longer grows (its update only takes the new map): an incremental
    graph whose growth missed part of the free space."""

    def update(self, grid, roots_xy, rng):
        self._grid = grid
        self.traversable = traversable_mask(grid, self.params.robot_radius_m)
        return RRGUpdate(0, 0, 0, 0)


def _two_rooms(door_open: bool) -> OccupancyGrid:
    # A 4 x 22 m corridor: a left room up to x = 4 m, a wall with a 1 m door, and a
    # right room known up to x = 18 m (unknown beyond: the frontier), or shut and unknown.
    d = np.zeros((40, 220), np.int8)
    d[:, 180:] = -1
    d[:2, :] = d[-2:, :] = d[:, :2] = d[:, -2:] = OCCUPIED
    d[:, 40] = OCCUPIED
    if door_open:
        d[15:25, 40] = 0
    else:
        d[2:-2, 41:-2] = -1
    return OccupancyGrid(d, 0.1)


def test_a_graph_that_reaches_no_frontier_is_grown_afresh_before_the_plan_ends_it():
    left, right = np.array([[2.0, 2.0]]), np.array([[15.0, 2.0]])
    old = RRG(rrg_params(FAST))
    old.update(_two_rooms(door_open=False), left, np.random.default_rng(0))
    assert old.nodes[:, 0].max() < 4.0, "the graph covers the left room only"
    frozen = _FrozenRRG(old.params, old.nodes.copy(), old.edges.copy(), old.lengths.copy())
    g = _two_rooms(door_open=True)
    # A client's plan (with an ROI) keeps its graph: it cannot end the exploration, and
    # its "done" asks the center, which plans over the whole map.
    local = plan(g, right, rng=np.random.default_rng(1), settings=FAST, rrg=frozen, roi=g.unknown)
    assert local.complete and local.rrg is frozen
    assert set(local.viewpoints.dropped.values()) == {DropReason.NOT_CONNECTED}
    # The center's plan would declare the exploration complete: it grows a graph afresh.
    p = plan(g, right, rng=np.random.default_rng(1), settings=FAST, rrg=frozen)
    assert not p.complete and p.assignments[0].regions
    assert p.rrg is not frozen and p.rrg.nodes[:, 0].max() > 12.0
    check_plan(p, g)


def test_touching_regions_across_a_wall_get_their_real_distance():
    # Two rooms, each known near its door on a corridor (y < 1 m); their unknown halves
    # touch along the wall at x = 6 m, which nobody has seen yet.
    d = np.full((80, 120), -1, np.int8)
    d[:10, :] = 0
    d[:2, :] = d[:, :2] = d[:, -2:] = OCCUPIED
    d[10, :] = OCCUPIED
    d[10, 20:30] = d[10, 90:100] = 0  # the doors
    d[10:20, 20:30] = d[10:20, 90:100] = 0  # just inside each
    assert (d[11:, 60] == -1).all(), "the wall between the rooms is unseen"
    g = OccupancyGrid(d, 0.1)
    p = plan(g, [[1.0, 0.5]], rng=np.random.default_rng(0), settings=FAST)
    regions = p.graph.regions
    left = [i for i, r in enumerate(regions) if r.viewpoint_xy[0] < 4.0 and r.viewpoint_xy[1] > 1.0]
    right = [
        i for i, r in enumerate(regions) if r.viewpoint_xy[0] > 8.0 and r.viewpoint_xy[1] > 1.0
    ]
    pairs = [(i, j) for i in left for j in right if p.graph.touching[i, j]]
    assert pairs, "the rooms' regions touch in the unknown"
    for i, j in pairs:
        gap = np.linalg.norm(regions[i].viewpoint_xy - regions[j].viewpoint_xy)
        assert p.graph.distance_m[i, j] >= gap > 5.0


def test_unknown_beyond_the_sensor_range_of_a_frontier_adds_no_workload():
    # A room known up to x = 3 m, then 9 m of unknown: a robot at the frontier sees 6 m
    # of it; the rest is the work of the frontiers that will appear there.
    d = np.full((40, 120), -1, np.int8)
    d[:, :30] = 0
    d[:2, :] = d[-2:, :] = d[:, :2] = d[:, -2:] = OCCUPIED
    g = OccupancyGrid(d, 0.1)
    p = plan(g, [[1.0, 2.0]], rng=np.random.default_rng(0), settings=FAST)
    unknown_cells = sum(r.cells for r in p.graph.regions)
    seen_m2 = sum(r.observable_m2 for r in p.graph.regions)
    assert unknown_cells * g.cell_area_m2 == pytest.approx(3.6 * 8.8, rel=0.02)
    # 6 m of the 8.8 m of unknown beyond the frontier, over the room's 3.6 m width.
    assert seen_m2 == pytest.approx(6.0 * 3.6, rel=0.1)
    ratio = p.graph.travel_per_area_m_per_m2
    assert p.graph.workload_m.sum() == pytest.approx(ratio * seen_m2)


@pytest.mark.parametrize("seed", [0, 1])
def test_no_robot_is_left_empty_while_it_could_take_a_region(seed):
    # Four robots side by side; with these seeds the makespan solution leaves one empty.
    truth = rooms(seed)
    starts = np.array([[0.6, 0.6], [0.9, 0.6], [0.6, 0.9], [0.9, 0.9]])
    known = partially_explored(truth, starts, 0.3)
    p = plan(known, starts, rng=np.random.default_rng(seed), settings=FAST)
    reachable = np.isfinite(p.problem.start_cost_m)
    assert reachable.all(axis=0).sum() >= 4, "enough regions for everyone"
    assert all(a.regions for a in p.assignments)
    check_plan(p, known)
    off = plan(
        known,
        starts,
        rng=np.random.default_rng(seed),
        settings=PlannerSettings(solver_solution_limit=20, fill_empty_robots=False),
    )
    assert any(not a.regions for a in off.assignments), "the routing alone leaves one empty"


def _three_robots_in_rooms(seed):
    """A rooms map 30% explored from three starts, and greedy planner settings."""
    starts = np.array([[0.6, 0.6], [1.2, 0.6], [0.6, 1.2]])
    known = partially_explored(rooms(seed), starts, 0.3)
    return known, starts, PlannerSettings(solver_solution_limit=20, assignment="greedy")


@pytest.mark.parametrize("seed", [0, 3])
def test_a_greedy_assignment_gives_each_robot_its_best_region_as_gre_would(seed):
    from rgx.algo.baselines import plan_greedy

    known, starts, greedy = _three_robots_in_rooms(seed)
    p = plan(known, starts, rng=np.random.default_rng(seed), settings=greedy)
    gre = plan_greedy(known, starts, rng=np.random.default_rng(seed), settings=FAST)
    assert p.graph.size > len(starts), "more regions than robots: the greedy choice matters"
    # The same basis (same seed), and the same goals as the GRE baseline's.
    assert [a.regions for a in p.assignments] == [a.regions for a in gre.assignments]
    firsts = [a.regions for a in p.assignments]
    assert all(len(q) == 1 for q in firsts) and len({q[0] for q in firsts}) == len(firsts)
    for a in p.assignments:
        (j,) = a.regions
        assert (a.roi == (p.labels == p.graph.regions[j].label)).all()
        assert a.cost_m == pytest.approx(p.problem.route_cost(a.robot, [j]))
        check_guide_path(p, a, known)
    routed = plan(known, starts, rng=np.random.default_rng(seed), settings=FAST)
    assert sorted(r for a in routed.assignments for r in a.regions) == list(range(p.graph.size))
    # "auto" assigns greedily from greedy_from_robots robots in the plan, routes below.
    for from_robots, want in ((3, p), (4, routed)):
        auto = PlannerSettings(
            solver_solution_limit=20, assignment="auto", greedy_from_robots=from_robots
        )
        got = plan(known, starts, rng=np.random.default_rng(seed), settings=auto)
        assert [a.regions for a in got.assignments] == [a.regions for a in want.assignments]
    # ... and on a map of at least greedy_from_area_m2_per_robot per robot, at any size.
    area = known.area_m2
    for per_robot, want in ((area / 3 * 0.99, p), (area / 3 * 1.01, routed), (None, routed)):
        auto = PlannerSettings(
            solver_solution_limit=20, assignment="auto", greedy_from_area_m2_per_robot=per_robot
        )
        assert auto.assigns_greedily(3, area) == (want is p)
        got = plan(known, starts, rng=np.random.default_rng(seed), settings=auto)
        assert [a.regions for a in got.assignments] == [a.regions for a in want.assignments]
    assert not PlannerSettings(assignment="routes").assigns_greedily(100, 1e9)
    assert PlannerSettings(assignment="greedy").assigns_greedily(1, 1.0)
    for bad in (0.0, -1.0, math.inf, math.nan):
        with pytest.raises(SettingsError, match="greedy_from_area_m2_per_robot"):
            PlannerSettings(assignment="auto", greedy_from_area_m2_per_robot=bad)
    with pytest.raises(SettingsError, match="assignment"):
        PlannerSettings(assignment="auction")  # type: ignore[arg-type]
    with pytest.raises(SettingsError, match="greedy_from_robots"):
        PlannerSettings(assignment="auto", greedy_from_robots=0)


def test_a_greedy_plan_with_cluster_shares_groups_touching_regions():
    from dataclasses import replace

    from scipy import ndimage

    from rgx.algo.planner import touching_groups

    seed = 3
    starts = np.array([[0.6, 0.6], [1.2, 0.6], [0.6, 1.2]])
    known = partially_explored(rooms(seed), starts, 0.7)
    greedy = PlannerSettings(solver_solution_limit=20, assignment="greedy")
    p = plan(known, starts, rng=np.random.default_rng(seed), settings=greedy)
    ids = touching_groups(p.graph)
    assert np.unique(ids).size >= 2, "the unknown is in more than one body"
    # A group is a connected body of unknown: regions whose cells share a 4-connected
    # component of the labelled cells are in one group (a region may span several), and
    # regions in different groups share none.
    blobs, _ = ndimage.label(p.labels >= 0)
    of = [set(np.unique(blobs[p.labels == r.label]).tolist()) for r in p.graph.regions]
    group = list(range(len(of)))
    changed = True
    while changed:  # the smallest index over chains of regions that share a blob
        changed = False
        for i in range(len(of)):
            for j in range(len(of)):
                if of[i] & of[j] and group[j] > group[i]:
                    group[j] = group[i]
                    changed = True
    for i in range(len(of)):
        for j in range(len(of)):
            assert (ids[i] == ids[j]) == (group[i] == group[j])
    shared = plan(
        known, starts, rng=np.random.default_rng(seed),
        settings=replace(greedy, greedy_cluster_share=True),
    )  # fmt: skip
    firsts = [a.regions for a in shared.assignments]
    assert all(len(q) == 1 for q in firsts) and len({q[0] for q in firsts}) == len(firsts)
    for a in shared.assignments:
        check_guide_path(shared, a, known)


@pytest.mark.parametrize("seed", [0, 3])
def test_one_region_per_robot_skips_the_viewpoint_pairs_and_plans_the_same(seed):
    from rgx.algo.planner import greedy_routes, plan_basis
    from rgx.algo.routing import build_routing_problem, solve_open_vrp

    known, starts, greedy = _three_robots_in_rooms(seed)
    full, lean = (
        plan_basis(known, starts, rng=np.random.default_rng(seed), settings=greedy,
                   viewpoint_pairs=pairs)
        for pairs in (True, False)
    )  # fmt: skip
    m = len(full.viewpoints.viewpoints)
    assert m > len(starts) and np.isfinite(full.viewpoint_distance_m).all()
    # The robots' searches are the same searches: distances and paths bit for bit.
    np.testing.assert_array_equal(lean.robot_distance_m, full.robot_distance_m)
    np.testing.assert_array_equal(lean.predecessors, full.predecessors)
    np.testing.assert_array_equal(lean.labels, full.labels)
    assert lean.graph.workload_m.tolist() == full.graph.workload_m.tolist()
    # The pairs are unknown, not made up: NaN off the diagonal, in the graph too.
    off = ~np.eye(m, dtype=bool)
    assert np.isnan(lean.viewpoint_distance_m[off]).all()
    assert (np.diag(lean.viewpoint_distance_m) == 0).all()
    n = lean.graph.size
    assert np.isnan(lean.graph.distance_m[~np.eye(n, dtype=bool)]).all()
    routes = []
    for basis in (full, lean):
        problem = build_routing_problem(basis.graph, basis.region_robot_distance_m)
        routes.append(greedy_routes(basis, problem, greedy))
    assert routes[0].sequences == routes[1].sequences
    assert routes[0].costs_m == routes[1].costs_m
    # plan() makes a greedy plan without them, and a route over them is refused.
    p = plan(known, starts, rng=np.random.default_rng(seed), settings=greedy)
    assert np.isnan(p.viewpoint_distance_m[off]).all()
    assert [a.regions for a in p.assignments] == list(routes[0].sequences)
    with pytest.raises(ValueError, match="NaN"):
        solve_open_vrp(p.problem)
    # A routed plan (fewer robots than greedy_from_robots) still has every pair.
    auto = PlannerSettings(solver_solution_limit=20, assignment="auto", greedy_from_robots=4)
    routed = plan(known, starts, rng=np.random.default_rng(seed), settings=auto)
    np.testing.assert_array_equal(routed.viewpoint_distance_m, full.viewpoint_distance_m)


def test_a_working_robot_keeps_its_target_under_a_switch_cost_and_costs_stay_true():
    truth = rooms(0)
    starts = np.array([[0.6, 0.6], [1.2, 0.6], [0.6, 1.2]])
    known = partially_explored(truth, starts, 0.4)
    free = plan(known, starts, rng=np.random.default_rng(3), settings=FAST)
    firsts = [a.regions[0] for a in free.assignments if a.regions]
    assert len(firsts) >= 2
    # Give every robot, as "its work", the region the free plan gives the next robot.
    owner = np.full(known.shape, -1, dtype=np.int16)
    k = len(starts)
    for v, a in enumerate(free.assignments):
        if a.regions:
            owner[free.labels == free.graph.regions[a.regions[0]].label] = (v + 1) % k

    def own_first(pl, v):
        a = pl.assignments[v]
        first = pl.labels == pl.graph.regions[a.regions[0]].label
        return (owner[first] == v).mean() >= 0.5

    assert not any(own_first(free, v) for v, a in enumerate(free.assignments) if a.regions)
    strong = PlannerSettings(**{**FAST.__dict__, "switch_cost_m": 1000.0})
    p = plan(known, starts, rng=np.random.default_rng(3), settings=strong, owner=owner)
    assert np.array_equal(p.labels, free.labels), "the same basis"
    for v, a in enumerate(p.assignments):
        if a.regions and (owner == v).any():
            assert own_first(p, v), f"robot {v} keeps its work"
        # The charge steers the routing; a route's cost is what the robot will drive.
        assert a.cost_m == pytest.approx(p.problem.route_cost(v, list(a.regions)))
    check_plan(p, known)


def test_a_latency_plan_covers_every_region_and_weighs_them_against_the_whole_map():
    truth = rooms(0)
    starts = np.array([[0.6, 0.6], [1.2, 0.6]])
    known = partially_explored(truth, starts, 0.4)
    settings = PlannerSettings(solver_solution_limit=20, objective="latency")
    p = plan(known, starts, rng=np.random.default_rng(0), settings=settings)
    check_plan(p, known)
    observable = sum(r.observable_m2 for r in p.graph.regions)
    ratio = p.graph.travel_per_area_m_per_m2
    assert p.problem.weight_total == pytest.approx(ratio * (known.known_area_m2() + observable))
    assert p.problem.weight.sum() < p.problem.weight_total
    # The other objectives leave the map's worth unset.
    assert (
        plan(known, starts, rng=np.random.default_rng(0), settings=FAST).problem.weight_total
        is None
    )


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 6))
def test_label_masks_are_the_cells_of_each_group(seed, n_groups):
    rng = np.random.default_rng(seed)
    labels = rng.integers(-1, 9, size=(int(rng.integers(1, 12)), int(rng.integers(1, 12))))
    labels[rng.random(labels.shape) < 0.4] = NO_REGION  # unlabelled margins and holes
    labels = labels.astype(np.int32)
    order = rng.permutation(12)  # labels 9-11 are in groups but on no cell
    groups = [order[g::n_groups] for g in range(n_groups)]
    groups[0] = groups[0][:0]  # an empty group: an idle robot
    masks = label_masks(labels, groups)
    assert len(masks) == n_groups
    for mask, group in zip(masks, groups, strict=True):
        assert mask.shape == labels.shape
        assert (mask == np.isin(labels, group)).all()


def test_a_warm_plan_starts_from_the_last_plans_routes_carried_to_its_regions():
    from rgx.algo.planner import match_route_hint, plan_basis

    truth = rooms(0)
    starts = np.array([[0.6, 0.6], [1.2, 0.6], [0.6, 1.2]])
    known = partially_explored(truth, starts, 0.3)
    warm = PlannerSettings(solver_solution_limit=20, route_start="warm")
    first = plan(known, starts, rng=np.random.default_rng(0), settings=warm)
    assert first.graph.size >= 3
    regions = first.graph.regions
    hint = [np.array([regions[j].viewpoint_xy for j in a.regions]) for a in first.assignments]
    # On the same map the old viewpoints are the regions' own: the same routes come back.
    basis = plan_basis(known, starts, rng=np.random.default_rng(0), settings=warm)
    assert match_route_hint(basis, hint, 6.0) == first.routes.sequences
    # An old viewpoint matches the nearest region within the radius, the closest pairs
    # first and each region once; one beyond every region's reach, or with no robot, drops
    # out (a radius well under the regions' spacing, on this small map).
    xy = np.array([r.viewpoint_xy for r in regions])
    gap = np.linalg.norm(xy[:, None] - xy[None], axis=2)[~np.eye(len(xy), dtype=bool)].min()
    radius = min(0.5, gap / 3)
    moved = [
        xy[[1]] + radius / 2,
        np.vstack([xy[1] + radius / 4, [500.0, 500.0]]),
        xy[[0]],
        xy[[2]],
    ]
    assert match_route_hint(basis, moved, radius) == ((), (1,), (0,))
    # The plan with a hint covers every region, as any plan does.
    again = plan(known, starts, rng=np.random.default_rng(0), settings=warm, route_hint_xy=moved)
    assert sorted(j for q in again.routes.sequences for j in q) == list(range(again.graph.size))
    check_plan(again, known)
