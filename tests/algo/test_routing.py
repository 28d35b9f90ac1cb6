import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rgx.algo.kernels import open_path_held_karp
from rgx.algo.region_graph import RegionGraph
from rgx.algo.routing import (
    NO_WALL_CLOCK_S,
    OrToolsSolver,
    RoutingProblem,
    build_routing_problem,
    complete_routes,
    fill_empty_routes,
    insertion_arcs,
    kept_hint,
    latency_cost,
    make_solver,
    makespan_lower_bound,
    search_parameters,
    solve_open_vrp,
    switch_penalty,
)


def graph_from_points(points, workload, touching=None):
    p = np.asarray(points, dtype=float)
    n = p.shape[0]
    dist = np.linalg.norm(p[:, None] - p[None], axis=2)
    touch = np.zeros((n, n), bool) if touching is None else touching
    dist[touch] = 0.0
    return RegionGraph((), np.asarray(workload, float), dist, touch, 1.0)


def robot_dist(robots, points):
    return np.linalg.norm(
        np.asarray(robots, float)[:, None] - np.asarray(points, float)[None], axis=2
    )


def fake_graph_size(graph, n):
    # RegionGraph.size counts regions; these tests build graphs without Region records.
    object.__setattr__(graph, "regions", tuple(range(n)))
    return graph


def problem(points, robots, workload, **kw):
    g = fake_graph_size(graph_from_points(points, workload), len(points))
    return build_routing_problem(g, robot_dist(robots, points), **kw)


def test_costs_follow_the_design():
    pts = [[0, 0], [3, 4]]
    p = problem(pts, [[0, 0]], [2.0, 4.0], count_end_workloads=False)
    # d* = (w_i + w_j) / 2 + d_ij
    assert p.region_cost_m[0, 1] == pytest.approx(3.0 + 5.0)
    assert p.start_cost_m[0].tolist() == pytest.approx([0.0, 5.0])
    assert p.end_cost_m.tolist() == [0.0, 0.0]
    q = problem(pts, [[0, 0]], [2.0, 4.0], count_end_workloads=True)
    assert q.start_cost_m[0].tolist() == pytest.approx([1.0, 7.0])
    assert q.end_cost_m.tolist() == [1.0, 2.0]
    # With the end workloads, a route costs its travel plus all its workload.
    assert q.route_cost(0, [0, 1]) == pytest.approx(5.0 + 6.0)


def test_single_robot_is_an_open_tsp_along_a_line():
    pts = [[5, 0], [1, 0], [3, 0], [2, 0], [4, 0]]
    r = solve_open_vrp(problem(pts, [[0, 0]], [0.0] * 5), solution_limit=50)
    assert [pts[i][0] for i in r.sequences[0]] == [1, 2, 3, 4, 5]
    assert r.costs_m[0] == pytest.approx(5.0)


def test_makespan_splits_work_that_the_sum_gives_to_one_robot():
    # Two robots at the same spot, regions on a line: the total is smallest when one robot
    # takes everything; the exploration time is smallest when they split.
    pts = [[i, 0.0] for i in range(1, 9)] + [[-i, 0.0] for i in range(1, 3)]
    robots = [[0, 0], [0, 0]]
    w = [1.0] * len(pts)
    by_sum = solve_open_vrp(problem(pts, robots, w), objective="sum", solution_limit=200)
    by_span = solve_open_vrp(problem(pts, robots, w), objective="makespan", solution_limit=200)
    assert by_span.makespan_m < by_sum.makespan_m
    assert all(by_span.sequences), "no robot is left idle"


def test_regions_no_robot_reaches_are_reported_not_assigned():
    p = problem([[1, 0], [2, 0], [3, 0]], [[0, 0], [5, 5]], [0.0] * 3)
    start = p.start_cost_m.copy()
    start[:, 2] = np.inf
    start[1, 0] = np.inf
    q = RoutingProblem(p.region_cost_m, start, p.end_cost_m)
    r = solve_open_vrp(q, solution_limit=50)
    assert r.unassigned == (2,)
    assert 0 not in r.sequences[1], "robot 2 cannot reach region 0"
    assert sorted(i for s in r.sequences for i in s) == [0, 1]


def test_trivial_instances():
    empty = problem(np.zeros((0, 2)), [[0, 0]], [])
    assert solve_open_vrp(empty).sequences == ((),)
    one = problem([[4, 0]], [[0, 0], [3, 0]], [1.0])
    assert solve_open_vrp(one).sequences == ((), (0,))
    with pytest.raises(ValueError, match="at least one robot"):
        solve_open_vrp(problem([[1, 1]], np.zeros((0, 2)), [1.0]))
    with pytest.raises(ValueError, match="unknown routing solver"):
        make_solver("concorde")


@settings(max_examples=25, deadline=None)
@given(
    st.integers(0, 2**32 - 1),
    st.integers(2, 14),
    st.integers(1, 4),
    st.sampled_from(["makespan", "sum", "latency"]),
    st.booleans(),
)
def test_every_region_in_exactly_one_sequence_and_costs_add_up(seed, n, k, objective, ends):
    rng = np.random.default_rng(seed)
    pts = rng.uniform(0, 30, (n, 2))
    robots = rng.uniform(0, 30, (k, 2))
    w = rng.uniform(0, 10, n)
    touch = rng.random((n, n)) < 0.15
    touch = (touch | touch.T) & ~np.eye(n, dtype=bool)
    g = fake_graph_size(graph_from_points(pts, w, touch), n)
    p = build_routing_problem(g, robot_dist(robots, pts), count_end_workloads=ends)
    r = solve_open_vrp(p, objective=objective, solver=OrToolsSolver(), solution_limit=30)
    assert sorted(i for s in r.sequences for i in s) == list(range(n))
    assert len(r.sequences) == k
    for v, seq in enumerate(r.sequences):
        expected = 0.0
        if seq:
            expected = p.start_cost_m[v, seq[0]] + p.end_cost_m[seq[-1]]
            expected += sum(
                (w[a] + w[b]) / 2 + g.distance_m[a, b] for a, b in itertools.pairwise(seq)
            )
        assert r.costs_m[v] == pytest.approx(expected)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 10), st.integers(1, 3))
def test_the_makespan_lower_bound_is_below_every_solution(seed, n, k):
    rng = np.random.default_rng(seed)
    pts = rng.uniform(0, 20, (n, 2))
    g = fake_graph_size(graph_from_points(pts, rng.uniform(0, 5, n)), n)
    p = build_routing_problem(g, robot_dist(rng.uniform(0, 20, (k, 2)), pts))
    bound = makespan_lower_bound(p)
    r = solve_open_vrp(p, objective="makespan", solution_limit=30)
    assert 0 < bound <= r.makespan_m + 1e-9
    # Any other assignment too: everything on robot 0 in index order.
    assert bound <= p.route_cost(0, list(range(n))) + 1e-9


def test_a_time_limit_too_short_for_a_first_solution_still_gives_a_route():
    """On a starved CPU the time limit can run out before cheapest insertion has built a
    first solution; the solver must then take that first solution rather than fail."""
    rng = np.random.default_rng(3)
    n, k = 400, 6
    pts = rng.uniform(0, 100, (n, 2))
    p = problem(pts, rng.uniform(0, 100, (k, 2)), rng.uniform(0, 5, n))
    solver = OrToolsSolver()
    # 1 ms: far less than building a first solution for 400 regions and 6 robots takes.
    seqs = solver.solve(p, objective="makespan", time_limit_s=1e-6, solution_limit=None)
    assert sorted(i for s in seqs for i in s) == list(range(n))


def test_without_a_time_limit_nothing_in_the_search_depends_on_the_wall_clock():
    """The benchmark's ignored mode (no time limit, a solution budget): OR-Tools' own
    100 ms limit on each large-neighbourhood sub-search is lifted too, so a loaded
    machine cannot cut one short; with a time limit the live defaults stay."""
    timed = search_parameters(0.05, None)
    assert timed.time_limit.ToMilliseconds() == 50
    assert timed.lns_time_limit.ToMilliseconds() == 100
    pure = search_parameters(math.inf, 50)
    assert pure.solution_limit == 50
    assert not pure.HasField("time_limit")
    assert pure.lns_time_limit.ToSeconds() >= NO_WALL_CLOCK_S


def test_an_empty_robot_takes_the_nearest_region_that_is_nobodys_next_goal():
    inf = np.inf
    start = np.array(
        [
            [1.0, 2.0, 3.0, 9.0],  # robot 0: all four regions
            [8.0, 1.5, 7.0, inf],  # robot 1: empty in the solution
            [9.0, 9.0, 9.0, inf],  # robot 2: empty too; can reach 0-2 only
        ]
    )
    seqs = fill_empty_routes([(0, 1, 2, 3), (), ()], start)
    # Robot 1's nearest is region 1 (not robot 0's next goal): it leaves robot 0's route.
    # Robot 2 can reach regions 0 and 2 only besides 1; 0 is robot 0's goal, 1 robot 1's.
    assert seqs == [[0, 3], [1], [2]]
    # Nothing to take: every region it can reach is somebody's next goal.
    assert fill_empty_routes([(0,), (1,), ()], start[:, :2]) == [[0], [1], []]
    assert fill_empty_routes([(0, 1), (2,)], start[:2, :3]) == [[0, 1], [2]], "none empty"


def test_a_working_robot_pays_to_be_given_a_first_region_not_mostly_its_own():
    # Three regions (labels 4, 7, 9); robot 0 works on a subtask holding region 4 and a
    # quarter of region 7, robot 1 on the rest of 7; robot 2 has no subtask.
    labels = np.array([[4, 4, 7, 7], [4, 4, 7, 7], [-1, -1, 9, 9]])
    owner = np.array([[0, 0, 0, 1], [0, 0, 1, 1], [-1, -1, -1, -1]])
    pen = switch_penalty(labels, np.array([4, 7, 9]), owner, 3, 5.0)
    assert pen.tolist() == [[0, 5, 5], [5, 0, 5], [0, 0, 0]]
    # Exactly half is still its own.
    half = np.array([[0, 0, 0, 0], [0, 0, 1, 1], [-1, -1, -1, -1]])
    assert switch_penalty(labels, np.array([4, 7, 9]), half, 2, 5.0)[0, 1] == 0
    assert not switch_penalty(labels, np.array([4, 7, 9]), owner, 3, 0.0).any()
    with pytest.raises(ValueError, match="shape"):
        switch_penalty(labels, np.array([4, 7, 9]), owner[:2], 3, 5.0)


def test_the_switch_charge_keeps_a_target_unless_a_change_saves_more():
    # Two robots on a line, two regions: the cheapest plan swaps their targets (robot 0
    # is nearer region 1 by a little); with robot 0 working on region 0 and robot 1 on
    # region 1, a 4 m charge on changing keeps both.
    pts = [[0.0, 0.0], [10.0, 0.0]]
    robots = [[6.0, 0.0], [4.5, 0.0]]
    p = problem(pts, robots, [1.0, 1.0])
    free = solve_open_vrp(p, objective="makespan", solution_limit=50, time_limit_s=10)
    assert free.sequences == ((1,), (0,))
    own = np.array([[0, 1]])
    pen = switch_penalty(np.array([[0, 1]]), np.array([0, 1]), own, 2, 4.0)
    charged = RoutingProblem(p.region_cost_m, p.start_cost_m + pen, p.end_cost_m, 0.0)
    kept = solve_open_vrp(charged, objective="makespan", solution_limit=50, time_limit_s=10)
    assert kept.sequences == ((0,), (1,))


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(1, 7))
def test_held_karp_finds_the_cheapest_open_path(seed, n):
    rng = np.random.default_rng(seed)
    start, region, end = rng.random(n) * 10, rng.random((n, n)) * 10, rng.random(n)
    np.fill_diagonal(region, 0.0)
    order, cost = open_path_held_karp(start, region, end)
    p = RoutingProblem(region, start[None, :], end, 0.0)
    assert sorted(order.tolist()) == list(range(n))
    assert p.route_cost(0, order.tolist()) == pytest.approx(cost)
    best = min(p.route_cost(0, list(q)) for q in itertools.permutations(range(n)))
    assert cost == pytest.approx(best)


def test_the_held_karp_back_end_is_exact_for_one_robot_and_ortools_otherwise():
    pts = [[0, 0], [1, 0], [2, 0], [3, 0], [10, 0]]
    one = problem(pts, [[4.0, 0.0]], [0.0] * 5)
    hk = make_solver("held-karp")
    assert hk.name == "held-karp"
    routes = solve_open_vrp(one, solver=hk, solution_limit=10, time_limit_s=10)
    assert routes.sequences == ((3, 2, 1, 0, 4),) or routes.sequences == ((4, 3, 2, 1, 0),)
    assert routes.costs_m[0] == pytest.approx(min(4 + 10, 1 + 3 + 10))
    # Two robots, or more regions than the table holds: OR-Tools' answer, unchanged.
    two = problem(pts, [[4.0, 0.0], [9.0, 0.0]], [0.0] * 5)
    ort = OrToolsSolver()
    for p in (two, problem([[float(i), 0.0] for i in range(15)], [[0.0, 0.0]], [0.0] * 15)):
        a = solve_open_vrp(p, solver=hk, solution_limit=20, time_limit_s=10).sequences
        assert a == solve_open_vrp(p, solver=ort, solution_limit=20, time_limit_s=10).sequences
    # No finite route (a region that cannot be left for another): OR-Tools decides.
    cut = RoutingProblem(np.array([[0.0, np.inf], [np.inf, 0.0]]), np.ones((1, 2)), np.zeros(2))
    assert hk.solve(cut, objective="makespan", time_limit_s=1.0, solution_limit=5) == (
        ort.solve(cut, objective="makespan", time_limit_s=1.0, solution_limit=5)
    )
    with pytest.raises(ValueError, match="at most"):
        open_path_held_karp(np.zeros(14), np.zeros((14, 14)), np.zeros(14))


def test_latency_goes_first_where_the_work_is_when_the_detour_is_small():
    # The robot at 0 between a light region 1 m east and a heavy one 2 m west: the
    # shortest route takes the light one first; 'latency' starts on the heavy one, for
    # 1 m more driven.
    p = problem([[1.0, 0.0], [-2.0, 0.0]], [[0.0, 0.0]], [0.1, 10.0])
    short = solve_open_vrp(p, objective="sum", solution_limit=50, time_limit_s=10)
    early = solve_open_vrp(p, objective="latency", solution_limit=50, time_limit_s=10)
    assert short.sequences == ((0, 1),)
    assert early.sequences == ((1, 0),)
    assert early.costs_m[0] == pytest.approx(short.costs_m[0] + 1.0)
    assert latency_cost(p, early.sequences) < latency_cost(p, short.sequences)
    # A heavy region far behind is not worth the detour: the total still counts.
    far = problem([[1.0, 0.0], [2.0, 0.0], [-30.0, 0.0]], [[0.0, 0.0]], [0.1, 0.1, 3.0])
    route = solve_open_vrp(far, objective="latency", solution_limit=50, time_limit_s=10)
    assert route.sequences == ((0, 1, 2),)


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(2, 6))
def test_latency_finds_the_best_route_of_one_robot_on_small_problems(seed, n):
    rng = np.random.default_rng(seed)
    pts = rng.uniform(0, 20, (n, 2))
    p = problem(pts, rng.uniform(0, 20, (1, 2)), rng.uniform(0, 10, n))
    r = solve_open_vrp(p, objective="latency", solution_limit=200, time_limit_s=10)
    best = min(latency_cost(p, [list(q)]) for q in itertools.permutations(range(n)))
    # Integer centimetres and rounded weights: within a few centimetres of the optimum.
    assert latency_cost(p, r.sequences) == pytest.approx(best, abs=0.05 * n)


def test_latency_weighs_regions_alike_without_weights_and_held_karp_defers_to_ortools():
    p = problem([[1.0, 0.0], [-2.0, 0.0]], [[0.0, 0.0]], [0.1, 10.0])
    plain = RoutingProblem(p.region_cost_m, p.start_cost_m, p.end_cost_m)
    assert latency_cost(plain, [[0, 1]]) == pytest.approx(
        plain.route_cost(0, [0, 1])
        + (plain.start_cost_m[0, 0] + plain.route_cost(0, [0, 1]) - plain.end_cost_m[1]) / 2
    )
    hk = solve_open_vrp(p, objective="latency", solver=make_solver("held-karp"), solution_limit=50)
    assert hk.sequences == ((1, 0),)


def test_the_latency_term_fades_as_the_map_fills_in():
    # The same two regions as above; the map's worth around them grows (more of it known):
    # the mean arrival time over the whole map moves less, and the shortest route wins.
    p = problem([[1.0, 0.0], [-2.0, 0.0]], [[0.0, 0.0]], [0.1, 10.0])
    routes = {}
    for total in (None, 10.1, 50.0, 10_000.0):
        q = RoutingProblem(
            p.region_cost_m, p.start_cost_m, p.end_cost_m, weight=p.weight, weight_total=total
        )
        routes[total] = solve_open_vrp(q, objective="latency", solution_limit=50).sequences
        if total is not None:
            # the mean arrival over the map is the regions' shares of it times their arrivals
            arrivals = {0: q.start_cost_m[0, 0], 1: q.start_cost_m[0, 0] + q.region_cost_m[0, 1]}
            mean = sum(q.weight[j] / max(total, q.weight.sum()) * t for j, t in arrivals.items())
            assert latency_cost(q, [[0, 1]]) == pytest.approx(q.route_cost(0, [0, 1]) + mean)
    assert routes[None] == routes[10.1] == ((1, 0),), "all of the map's worth is here"
    assert routes[10_000.0] == ((0, 1),), "almost all is known: the shortest route"


def spread_team_problem(seed, k=16, n=50):
    """A large team at one end of a 200 m site, regions all over it."""
    rng = np.random.default_rng(seed)
    pts = rng.uniform(0, 200, (n, 2))
    return problem(pts, rng.uniform(0, 20, (k, 2)), rng.uniform(5, 30, n), idle_cost_m=30.0)


@pytest.mark.parametrize("seed", [0, 1])
def test_a_large_team_starts_its_routes_from_the_cheaper_first_solution(seed):
    # Parallel cheapest insertion weighs arcs only and piles the regions onto a few
    # robots; the search from it leaves the longest route 2-4 times the one from cost
    # insertion, on the same budget.
    p = spread_team_problem(seed)
    makespan = {}
    for start in ("parallel", "cheaper"):
        solver = OrToolsSolver(start=start)
        seqs = solver.solve(p, objective="makespan", time_limit_s=math.inf, solution_limit=50)
        assert sorted(i for s in seqs for i in s) == list(range(p.n_regions))
        makespan[start] = max(p.route_cost(v, s) for v, s in enumerate(seqs))
    assert makespan["cheaper"] < 0.6 * makespan["parallel"]


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(2, 14), st.integers(1, 5))
def test_the_cheaper_start_gives_every_region_once_to_a_robot_that_can_reach_it(seed, n, k):
    rng = np.random.default_rng(seed)
    pts = rng.uniform(0, 60, (n, 2))
    p = problem(pts, rng.uniform(0, 60, (k, 2)), rng.uniform(0, 10, n), idle_cost_m=30.0)
    start = p.start_cost_m.copy()
    start[rng.random(start.shape) < 0.3] = np.inf
    start[0, :] = np.where(np.isfinite(start).any(axis=0), start[0, :], 1.0)
    p = RoutingProblem(p.region_cost_m, start, p.end_cost_m, p.idle_cost_m)
    r = solve_open_vrp(p, solver=OrToolsSolver(start="cheaper"), solution_limit=20)
    assert sorted(i for s in r.sequences for i in s) == list(range(n))
    for v, seq in enumerate(r.sequences):
        assert all(np.isfinite(p.start_cost_m[v, j]) for j in seq)
    # A wall-clock budget too short for both first solutions still gives a route.
    seqs = OrToolsSolver(start="cheaper").solve(
        p, objective="makespan", time_limit_s=1e-6, solution_limit=None
    )
    assert sorted(i for s in seqs for i in s) == list(range(n))


def test_the_cheaper_start_is_the_parallel_search_when_parallel_insertion_is_cheaper():
    # One robot, regions on a line: both first solutions sweep the line, parallel
    # insertion's is no dearer, and the search is the "parallel" one, route for route.
    pts = [[float(x), 0.0] for x in range(0, 40, 4)]
    p = problem(pts, [[0.0, 0.0]], [1.0] * len(pts))
    kw = {"objective": "makespan", "time_limit_s": math.inf, "solution_limit": 30}
    assert OrToolsSolver(start="cheaper")._cost_insertion_start(p, "makespan", math.inf) is None
    assert OrToolsSolver(start="cheaper").solve(p, **kw) == OrToolsSolver().solve(p, **kw)
    with pytest.raises(ValueError, match="start"):
        OrToolsSolver(start="sideways")  # type: ignore[arg-type]


def _trajectory(p, solutions):
    """The objective of each solution of rgx's search on ``p``, without a wall clock."""
    solver = OrToolsSolver()
    routing, _ = solver._model(p, "makespan")
    costs = []
    routing.AddAtSolutionCallback(lambda: costs.append(routing.CostVar().Value()))
    routing.SolveWithParameters(search_parameters(math.inf, solutions))
    return costs


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("stall", [5, 20])
def test_a_stalled_search_stops_where_its_solutions_stopped_improving(seed, stall):
    # The search has no wall clock, so it is the same search cut short: the same routes
    # as the plain search stopped after the solution at which `stall` in a row had found
    # nothing better.
    p = spread_team_problem(seed, k=4, n=12)
    costs = _trajectory(p, 400)
    best, since, stop = math.inf, 0, None
    for i, c in enumerate(costs):
        best, since = (c, 0) if c < best else (best, since + 1)
        if since >= stall:
            stop = i + 1
            break
    assert stop is not None and stop < len(costs), "the search went on improving"
    solver = OrToolsSolver(stall_solutions=stall)
    routing, _ = solver._model(p, "makespan")
    solver._stop_when_stalled(routing)
    seen = []
    routing.AddAtSolutionCallback(lambda: seen.append(1))
    routing.SolveWithParameters(search_parameters(math.inf, None))
    assert len(seen) == stop
    kw = {"objective": "makespan", "time_limit_s": math.inf}
    got = solver.solve(p, solution_limit=None, **kw)
    assert got == OrToolsSolver().solve(p, solution_limit=stop, **kw)
    assert got != OrToolsSolver().solve(p, solution_limit=1, **kw), "the search improved"


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_descent_ends_at_its_first_local_optimum_with_no_limit(seed):
    # No clock, no solution budget, and a stall count far beyond the search: greedy
    # descent ends on its own, no worse than where it started, with every region routed.
    p = spread_team_problem(seed, k=4, n=12)
    kw = {"objective": "makespan", "time_limit_s": math.inf}
    solver = OrToolsSolver(stall_solutions=10**6, search="descent")
    routing, _ = solver._model(p, "makespan")
    costs: list[int] = []
    routing.AddAtSolutionCallback(lambda: costs.append(routing.CostVar().Value()))
    params = search_parameters(math.inf, 10**9, "descent")
    assert routing.SolveWithParameters(params) is not None
    assert 1 < len(costs) < 10**4
    assert costs[-1] == min(costs) and costs[-1] < costs[0], "the descent improved"
    got = solver.solve(p, solution_limit=None, **kw)
    assert sorted(i for q in got for i in q) == list(range(12))
    guided = OrToolsSolver().solve(p, solution_limit=len(costs) + 200, **kw)
    assert (
        max(p.route_cost(v, q) for v, q in enumerate(guided))
        <= max(p.route_cost(v, q) for v, q in enumerate(got)) + 1e-9
    ), "guided local search goes on from the descent's optimum"
    with pytest.raises(ValueError, match="search"):
        OrToolsSolver(search="sideways")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="search"):
        search_parameters(0.05, None, "sideways")  # type: ignore[arg-type]


def test_a_stall_budget_is_a_positive_count_and_lets_a_search_run_without_a_clock():
    with pytest.raises(ValueError, match="stall"):
        OrToolsSolver(stall_solutions=0)
    from rgx.algo.settings import PlannerSettings, SettingsError

    with pytest.raises(SettingsError, match="stall"):
        PlannerSettings(solver_stall_solutions=0)
    with pytest.raises(SettingsError, match="infinite"):
        PlannerSettings(solver_time_limit_s=math.inf)
    with pytest.raises(SettingsError, match="route_search"):
        PlannerSettings(route_search="sideways")  # type: ignore[arg-type]
    s = PlannerSettings(solver_time_limit_s=math.inf, solver_stall_solutions=10)
    r = solve_open_vrp(
        spread_team_problem(3, k=4, n=10),
        solver=make_solver(s.solver, s.route_start, s.solver_stall_solutions, s.route_search),
        time_limit_s=s.solver_time_limit_s,
        solution_limit=s.solver_solution_limit,
    )
    assert sorted(i for q in r.sequences for i in q) == list(range(10))


def test_a_completed_hint_keeps_its_order_and_inserts_the_rest_where_it_costs_least():
    # Regions on a line, robot 0 at the left end and robot 1 at the right end.
    pts = [[float(x), 0.0] for x in (0, 10, 20, 30, 40, 50)]
    p = problem(pts, [[0.0, 0.0], [50.0, 0.0]], [0.0] * 6, count_end_workloads=False)
    # The hint repeats region 1, names a region that does not exist, and leaves out 2 and
    # 4: robot 0 keeps (0, 1), robot 1 keeps (5, 3).
    routes = complete_routes(p, ((0, 1, 1, 99), (5, 3)), span_coefficient=100)
    assert sorted(j for q in routes for j in q) == list(range(6))
    assert [j for j in routes[0] if j in (0, 1)] == [0, 1]
    assert [j for j in routes[1] if j in (3, 5)] == [5, 3]
    # 4 lies between 5 and 3 on robot 1's way; 2 is 10 m past 1 and past 3 either way,
    # and the routes are 10 m (robot 0) and 20 m (robot 1) long: 2 goes to robot 0.
    assert routes == [[0, 1, 2], [5, 4, 3]]
    # A robot beyond the hint starts empty; a region only one robot can reach is its.
    start = p.start_cost_m.copy()
    start[0, 3] = np.inf
    q = RoutingProblem(p.region_cost_m, start, p.end_cost_m)
    routes = complete_routes(q, ((3, 0),), span_coefficient=100)
    assert 3 in routes[1] and sorted(j for r in routes for j in r) == list(range(6))


def _numpy_complete_routes(problem, hint, span_coefficient):
    """The numpy form of :func:`complete_routes` that the compiled insertion replaced: the
    reference it must match exactly."""
    n = problem.n_regions
    reach = problem.reachable
    routes, missing = kept_hint(problem, hint)
    arc = insertion_arcs(problem)
    slot_from, slot_to, slot_robot = [], [], []
    for v, q in enumerate(routes):
        stops = [n + v, *q, n]
        slot_from += stops[:-1]
        slot_to += stops[1:]
        slot_robot += [v] * (len(stops) - 1)
    a, b, owner = np.array(slot_from), np.array(slot_to), np.array(slot_robot)
    cost = np.array([problem.route_cost(v, q) for v, q in enumerate(routes)])
    for j in missing.tolist():
        delta = arc[a, j] + arc[j, b] - arc[a, b]
        delta[np.isnan(delta)] = np.inf
        top = np.argmax(cost)
        others = np.where(owner == top, np.delete(cost, top).max(initial=0.0), cost[top])
        grown = span_coefficient * np.maximum(others, cost[owner] + delta) + delta
        grown[~reach[owner, j]] = np.inf
        place = int(np.argmin(grown))
        v = int(owner[place])
        position = place - int(np.flatnonzero(owner == v)[0])
        routes[v].insert(position, j)
        cost[v] += delta[place]
        a = np.insert(a, place + 1, j)
        b = np.insert(b, place, j)
        owner = np.insert(owner, place, v)
    return routes


@settings(max_examples=60, deadline=None)
@given(
    st.integers(0, 2**32 - 1),
    st.integers(1, 40),
    st.integers(1, 9),
    st.sampled_from([0.0, 1.0, 100.0]),
    st.booleans(),
)
def test_the_compiled_insertion_is_the_numpy_insertion(seed, n, k, coef, ties):
    rng = np.random.default_rng(seed)
    if ties:  # regions and robots on a small lattice: many equal costs
        pts = rng.integers(0, 4, (n, 2)).astype(float)
        robots = rng.integers(0, 4, (k, 2)).astype(float)
        work = rng.integers(0, 3, n).astype(float)
    else:
        pts, robots, work = (
            rng.uniform(0, 60, (n, 2)),
            rng.uniform(0, 60, (k, 2)),
            rng.uniform(0, 9, n),
        )
    p = problem(pts, robots, work)
    start = p.start_cost_m.copy()
    start[rng.random(start.shape) < 0.25] = np.inf  # regions some robots cannot reach
    region = p.region_cost_m.copy()
    region[rng.random(region.shape) < 0.1] = np.inf  # forbidden arcs
    np.fill_diagonal(region, 0.0)
    q = RoutingProblem(region, start, p.end_cost_m)
    hint = tuple(
        tuple(int(j) for j in rng.integers(-1, n + 1, size=rng.integers(0, n + 1)))
        for _ in range(rng.integers(0, k + 1))
    )
    with np.errstate(invalid="ignore"):  # inf - inf: a forbidden arc replaced by another
        reference = _numpy_complete_routes(q, hint, coef)
    assert complete_routes(q, hint, coef) == reference


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(2, 14), st.integers(1, 5))
def test_a_warm_search_gives_every_region_once_and_never_worse_than_its_hint(seed, n, k):
    rng = np.random.default_rng(seed)
    pts = rng.uniform(0, 60, (n, 2))
    p = problem(pts, rng.uniform(0, 60, (k, 2)), rng.uniform(0, 10, n))
    start = p.start_cost_m.copy()
    start[rng.random(start.shape) < 0.3] = np.inf
    start[0, :] = np.where(np.isfinite(start).any(axis=0), start[0, :], 1.0)
    hint = tuple(
        tuple(int(j) for j in rng.integers(-1, n + 1, size=rng.integers(0, n + 1)))
        for _ in range(rng.integers(0, k + 2))
    )
    p = RoutingProblem(p.region_cost_m, start, p.end_cost_m, hint=hint)
    first = complete_routes(p, hint, span_coefficient=100)

    def objective(seqs):
        costs = [p.route_cost(v, q) for v, q in enumerate(seqs)]
        return 100 * max(costs) + sum(costs)

    solver = OrToolsSolver(start="warm", stall_solutions=20, search="descent")
    seqs = solver.solve(p, objective="makespan", time_limit_s=math.inf, solution_limit=None)
    for routes in (first, seqs):
        assert sorted(i for q in routes for i in q) == list(range(n))
        for v, q in enumerate(routes):
            assert all(np.isfinite(p.start_cost_m[v, j]) for j in q)
    # Descent from the completed hint only improves it (to within the centimetre rounding).
    assert objective(seqs) <= objective(first) + 0.01 * 101 * n
    # solve_open_vrp carries the hint into its sub-problem of reachable regions.
    r = solve_open_vrp(p, solver=solver, time_limit_s=math.inf)
    assert sorted(i for q in r.sequences for i in q) == list(range(n))
    # A clock too short for any search still gives routes: the completed hint at least.
    seqs = solver.solve(p, objective="makespan", time_limit_s=1e-6, solution_limit=None)
    assert sorted(i for q in seqs for i in q) == list(range(n))


def test_a_warm_start_without_a_hint_is_the_parallel_search():
    p = spread_team_problem(0)
    kw = {"objective": "makespan", "time_limit_s": math.inf, "solution_limit": 30}
    assert OrToolsSolver(start="warm").solve(p, **kw) == OrToolsSolver().solve(p, **kw)
