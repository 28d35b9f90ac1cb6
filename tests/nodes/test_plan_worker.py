"""The plan worker starts with its node and has run a plan before the first real one."""

from __future__ import annotations

import pickle
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from rgx.algo.rrg import RRG
from rgx.node.planjob import (
    KeptGraph,
    make_executor,
    pack_cells,
    pack_mask,
    run_plan,
    run_plan_keeping_graph,
    unpack_cells,
    unpack_mask,
    warm_up_request,
)


def test_the_warm_up_plan_uses_every_stage_and_gives_each_robot_a_region():
    out = run_plan(warm_up_request())
    assert out.regions >= 2
    assert all(part.regions >= 1 for part in out.parts)
    # Each part lists its route's viewpoints in order, the first the first region's.
    for part in out.parts:
        assert part.route_viewpoints_xy.shape == (part.regions, 2)
        assert part.first_viewpoint_xy is not None
        assert np.array_equal(part.route_viewpoints_xy[0], part.first_viewpoint_xy)
    for stage in ("rrg", "frontiers", "viewpoints", "partition", "distances", "routing"):
        assert out.stages_ms[stage] > 0


def test_the_warm_up_plan_routes_with_the_centers_search():
    # So that the compiled descent's machine code is loaded (or compiled, seconds the
    # first time on a machine) before the center's first plan, which every robot awaits.
    from rgx.center import CenterSettings

    assert warm_up_request().settings.route_search == CenterSettings().route_search


def test_a_cold_worker_starts_with_the_first_job():
    executor = make_executor()
    try:
        assert len(executor._processes) == 0  # type: ignore[attr-defined]
    finally:
        executor.shutdown(wait=True)


def test_a_warm_worker_starts_and_plans_before_any_job_is_sent(caplog):
    with caplog.at_level("DEBUG", logger="rgx.planjob"):
        executor = make_executor(warm=True)
        try:
            # No job from us yet: the pool already spawned its worker for the warm-up plan.
            processes = executor._processes  # type: ignore[attr-defined]
            assert len(processes) == 1
            # One worker takes its jobs in order: once ours is done, so is the warm-up.
            request = warm_up_request()
            out = executor.submit(run_plan, request).result(timeout=120)
            assert out.plan_id == request.plan_id
            assert np.isfinite(out.makespan_m)
            assert not executor._pending_work_items  # type: ignore[attr-defined]
        finally:
            executor.shutdown(wait=True)
    assert "plan worker ready" in caplog.text
    assert "warm-up plan failed" not in caplog.text


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    density=st.sampled_from([0.0, 0.001, 0.05, 1.0]),
    dtype=st.sampled_from(["int16", "int64", "int8"]),
)
def test_masks_and_owner_cells_pack_to_their_box_and_back(seed, density, dtype):
    rng = np.random.default_rng(seed)
    shape = (int(rng.integers(1, 60)), int(rng.integers(1, 60)))
    mask = rng.random(shape) < density
    assert np.array_equal(unpack_mask(pack_mask(mask)), mask)
    owner = np.where(mask, rng.integers(0, 40, shape), -1).astype(dtype)
    if dtype != "int8" and owner.size > 3:
        owner.flat[2] = 300 if mask.flat[2] else -1  # a value int8 cannot hold
    back = unpack_cells(pack_cells(owner, -1), -1)
    assert back.dtype == owner.dtype
    assert np.array_equal(back, owner)


def test_a_plan_crosses_to_a_worker_and_back_unchanged():
    request = warm_up_request()
    roi = np.zeros(request.grid.shape, dtype=bool)
    roi[40:80, 30:60] = True
    owner = np.full(request.grid.shape, -1, dtype=np.int16)
    owner[40:80, 60:90] = 1
    request = replace(request, roi=None, owner=owner)
    out = run_plan(request)
    again = pickle.loads(pickle.dumps(replace(request, roi=roi, rrg=out.rrg)))
    assert np.array_equal(again.roi, roi)
    assert np.array_equal(again.owner, owner) and again.owner.dtype == owner.dtype
    assert np.array_equal(again.rrg.traversable, out.rrg.traversable)
    assert np.array_equal(again.rrg.nodes, out.rrg.nodes)
    back = pickle.loads(pickle.dumps(out))
    for part, other in zip(out.parts, back.parts, strict=True):
        assert np.array_equal(part.roi, other.roi)
        assert np.array_equal(part.first_region, other.first_region)
        assert part.regions == other.regions
    # The graph that crossed twice plans as the one that stayed.
    follow = replace(request, plan_id=2, seed=5)
    crossed = pickle.loads(pickle.dumps(out.rrg))
    here = run_plan(replace(follow, rrg=out.rrg))
    there = run_plan(replace(follow, rrg=crossed))
    assert np.array_equal(here.rrg.nodes, there.rrg.nodes)
    assert [p.regions for p in here.parts] == [p.regions for p in there.parts]


def test_a_plan_says_whether_it_assigned_greedily():
    request = warm_up_request()
    for assignment, greedy in (("greedy", True), ("routes", False)):
        settings = replace(request.settings, assignment=assignment)
        out = run_plan(replace(request, settings=settings))
        assert out.greedy == greedy
        assert pickle.loads(pickle.dumps(out)).greedy == greedy
        if greedy:
            assert all(p.regions <= 1 for p in out.parts)


def test_a_worker_keeps_the_graph_between_plans_and_a_new_one_grows_its_own():
    first = warm_up_request()
    requests = [replace(first, plan_id=i, seed=i) for i in (1, 2, 3)]
    # In the node's process, with the graph carried along.
    here, rrg = [], None
    for request in requests:
        out = run_plan(replace(request, rrg=rrg))
        rrg = out.rrg
        here.append([(p.regions, p.cost_m) for p in out.parts])
    executor = make_executor()
    try:
        there, kept = [], None
        for request in requests:
            out = executor.submit(run_plan_keeping_graph, replace(request, rrg=kept)).result()
            assert isinstance(out.rrg, KeptGraph)
            kept = out.rrg
            there.append([(p.regions, p.cost_m) for p in out.parts])
        assert there == here
        # A token the worker does not hold: it plans with a graph of its own, as on the
        # first plan.
        lost = executor.submit(
            run_plan_keeping_graph, replace(requests[0], rrg=KeptGraph(12345))
        ).result()
        assert [(p.regions, p.cost_m) for p in lost.parts] == here[0]
    finally:
        executor.shutdown(wait=True)
    # The node's own run_plan has no kept graph: a token means a fresh one.
    alone = run_plan(replace(requests[0], rrg=KeptGraph(1)))
    assert isinstance(alone.rrg, RRG)
    assert [(p.regions, p.cost_m) for p in alone.parts] == here[0]


_EXIT_DURING_A_PLAN = """
import os, sys, time
from rgx.node.planjob import plan_worker

with plan_worker() as executor:
    job = executor.submit(time.sleep, 120)  # a plan that would outlast the node
    while not job.running():
        time.sleep(0.05)
    print(next(iter(executor._processes)), flush=True)
"""


def test_a_node_that_stops_during_a_plan_exits_without_waiting_for_it() -> None:
    # Without ending the worker, the interpreter joins it at exit: 120 s here, and in
    # live teams every node outlived the supervisor's grace after its stop command.
    proc = subprocess.run(
        [sys.executable, "-c", _EXIT_DURING_A_PLAN], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    worker = int(proc.stdout.split()[-1])
    assert (
        not Path(f"/proc/{worker}").exists()
        or "Z" in Path(f"/proc/{worker}/stat").read_text().split()[2]
    )
