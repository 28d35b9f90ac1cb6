"""The compiled descent (rgx.algo.descent): every move it makes improves the model's
objective, it stops only where no move of its kinds improves it, and it keeps every
region on one route of a robot allowed to take it."""

import itertools
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rgx.algo.descent import CHUNK_MOVES, descend, objective_cm
from rgx.algo.routing import OrToolsSolver, RoutingProblem, solve_open_vrp


def instance(seed: int, n: int, k: int, *, symmetric: bool, restricted: bool, idle: int = 0):
    """Integer costs over n regions, k starts and one end, as rgx's model lays them out,
    and a first solution that respects ``allowed``."""
    rng = np.random.default_rng(seed)
    pts = rng.uniform(0, 100, size=(n + k, 2))
    d = np.rint(np.linalg.norm(pts[:, None] - pts[None], axis=2) * 100).astype(np.int64)
    if not symmetric:
        d = d + rng.integers(0, 500, size=d.shape)
    size = n + k + 1
    end = n + k
    transit = np.zeros((size, size), dtype=np.int64)
    transit[: n + k, :n] = d[:, :n]
    transit[:n, end] = rng.integers(0, 300, size=n)  # half workloads on the last arc
    np.fill_diagonal(transit, 0)
    arc = transit.copy()
    arc[n:end, end] = idle
    allowed = np.ones((k, n), dtype=bool)
    if restricted:
        allowed = rng.random((k, n)) < 0.7
        allowed[rng.integers(0, k, size=n), np.arange(n)] = True
    first: list[list[int]] = [[] for _ in range(k)]
    for j in rng.permutation(n):
        v = int(rng.choice(np.flatnonzero(allowed[:, j])))
        first[v].append(int(j))
    return arc, transit, allowed, first


def valid(routes, allowed):
    n = allowed.shape[1]
    flat = [j for q in routes for j in q]
    assert sorted(flat) == list(range(n))
    for v, q in enumerate(routes):
        assert all(allowed[v, j] for j in q)


def neighbours(routes):
    """Every relocation of one region and every exchange of two (brute force)."""
    k = len(routes)
    for v in range(k):
        for i in range(len(routes[v])):
            for u in range(k):
                for p in range(len(routes[u]) + (0 if u == v else 1)):
                    r = [list(q) for q in routes]
                    x = r[v].pop(i)
                    r[u].insert(p, x)
                    yield r
    places = [(v, i) for v in range(k) for i in range(len(routes[v]))]
    for (v, i), (u, j) in itertools.combinations(places, 2):
        r = [list(q) for q in routes]
        r[v][i], r[u][j] = r[u][j], r[v][i]
        yield r


cases = st.tuples(
    st.integers(0, 10**6),
    st.integers(1, 12),
    st.integers(1, 5),
    st.booleans(),
    st.booleans(),
    st.sampled_from([0, 100, 3000]),
    st.sampled_from([0, 1, 100]),
)


@settings(max_examples=60, deadline=None)
@given(cases)
def test_each_move_improves_and_the_end_is_a_local_optimum(case):
    seed, n, k, symmetric, restricted, idle, coef = case
    arc, transit, allowed, routes = instance(
        seed, n, k, symmetric=symmetric, restricted=restricted, idle=idle
    )
    cost = objective_cm(arc, transit, routes, coef)
    while True:  # one move at a time: each must lower the true objective
        routes, made = descend(arc, transit, allowed, routes, coef, max_moves=1)
        valid(routes, allowed)
        if made == 0:
            break
        now = objective_cm(arc, transit, routes, coef)
        assert now < cost
        cost = now
    for other in neighbours(routes):
        if all(allowed[v, j] for v, q in enumerate(other) for j in q):
            assert objective_cm(arc, transit, other, coef) >= cost


def test_a_deadline_that_does_not_bind_changes_nothing_and_one_that_does_stops_it():
    arc, transit, allowed, first = instance(7, 60, 6, symmetric=True, restricted=True, idle=3000)
    whole, moves = descend(arc, transit, allowed, first, 100)
    assert moves > CHUNK_MOVES  # so that the deadline's chunks are several
    far = time.perf_counter() + 3600.0
    assert descend(arc, transit, allowed, first, 100, deadline=far) == (whole, moves)
    assert descend(arc, transit, allowed, first, 100) == (whole, moves)  # repeatable
    cut, made = descend(arc, transit, allowed, first, 100, deadline=time.perf_counter())
    assert made == CHUNK_MOVES
    valid(cut, allowed)
    start = objective_cm(arc, transit, first, 100)
    assert objective_cm(arc, transit, whole, 100) < objective_cm(arc, transit, cut, 100) < start


def test_bad_routes_are_refused():
    arc, transit, allowed, first = instance(1, 6, 2, symmetric=True, restricted=False)
    with pytest.raises(ValueError, match="one route per robot"):
        descend(arc, transit, allowed, first[:1], 100)
    with pytest.raises(ValueError, match="repeated"):
        descend(arc, transit, allowed, [[0, 0], list(range(1, 6))], 100)
    with pytest.raises(ValueError, match="must be"):
        descend(arc[:-1, :-1], transit, allowed, first, 100)
    allowed[0, 0] = False
    with pytest.raises(ValueError, match="not allowed"):
        descend(arc, transit, allowed, [[0], list(range(1, 6))], 100)


def problem(seed: int, n: int, k: int) -> RoutingProblem:
    rng = np.random.default_rng(seed)
    pts = rng.uniform(0, 60, size=(n, 2))
    robots = rng.uniform(0, 60, size=(k, 2))
    region = np.linalg.norm(pts[:, None] - pts[None], axis=2)
    start = np.linalg.norm(robots[:, None] - pts[None], axis=2)
    start[0, : n // 3] = np.inf  # robot 0 cannot reach some regions
    return RoutingProblem(region, start, rng.uniform(0, 5, size=n), idle_cost_m=30.0)


@pytest.mark.parametrize("start", ["parallel", "cheaper", "warm"])
@pytest.mark.parametrize("limit", [1e-6, 0.05, float("inf")])
def test_the_compiled_search_gives_valid_routes_no_worse_than_its_start(start, limit):
    pr = problem(3, 30, 5)
    pr = RoutingProblem(
        pr.region_cost_m, pr.start_cost_m, pr.end_cost_m, pr.idle_cost_m, hint=((2, 1), (0,))
    )
    solver = OrToolsSolver(start=start, stall_solutions=20, search="compiled")
    routes = solve_open_vrp(pr, solver=solver, time_limit_s=limit)
    seen = sorted(j for q in routes.sequences for j in q)
    assert seen == list(range(30))
    assert all(pr.reachable[v, j] for v, q in enumerate(routes.sequences) for j in q)
    if limit < 0.001:
        return  # the guard bound: valid routes are all there is to check
    transit, arc = solver._matrices(pr, "makespan")
    first = solver._first_routes(pr, "makespan", limit)
    assert objective_cm(arc, transit, routes.sequences, 100) <= objective_cm(
        arc, transit, first, 100
    )


def test_latency_falls_back_to_or_tools_descent():
    pr = problem(5, 12, 3)
    w = RoutingProblem(
        pr.region_cost_m, pr.start_cost_m, pr.end_cost_m, weight=np.ones(12), weight_total=20.0
    )
    a = solve_open_vrp(
        w,
        objective="latency",
        solver=OrToolsSolver(search="compiled"),
        time_limit_s=float("inf"),
        solution_limit=30,
    )
    b = solve_open_vrp(
        w,
        objective="latency",
        solver=OrToolsSolver(search="descent"),
        time_limit_s=float("inf"),
        solution_limit=30,
    )
    assert a.sequences == b.sequences
