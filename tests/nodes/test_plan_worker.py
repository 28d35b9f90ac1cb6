"""The plan worker starts with its node and has run a plan before the first real one."""

from __future__ import annotations

import numpy as np

from rgx.node.planjob import make_executor, run_plan, warm_up_request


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
