from dataclasses import replace

import numpy as np

from rgx.algo.grid import OccupancyGrid, merge_grids
from rgx.client import ClientCore, ClientSettings
from rgx.protocol import GLOBAL, Keys, MaskPayload, NavGoal, NavResult, Progress, Subtask

from .helpers import fake_outcome, map_msg, open_room, pose
from .helpers import region_subtask as subtask


def ready() -> ClientCore:
    core = ClientCore(ClientSettings(robot="r1"))
    core.on_map(map_msg(GLOBAL, open_room()), 0.0)
    core.on_pose(pose("r1", 1.0, 1.0, odo=3.0), 0.0)
    return core


def goals(out):
    return [m for _, m in out if isinstance(m, NavGoal)]


def on_a_local_goal() -> tuple[ClientCore, NavGoal]:
    """A client on a one-point guide path's subtask, driving to its first local goal."""
    core = ready()
    core.on_subtask(subtask(1, guide=((1.0, 1.0),)), 0.0)
    req = core.plan_request(0.0)
    (g,) = goals(core.on_plan_done(fake_outcome(req, [1]), 0.1))
    return core, g


def test_follows_the_guide_path_then_plans_locally():
    core = ready()
    out = core.on_subtask(subtask(5), 0.0)
    assert core.state == "guiding"
    (g,) = goals(out)
    assert g.path == [(1.0, 1.0), (2.0, 1.0)]
    assert core.plan_request(0.0) is None, "no local plan while guiding"
    core.on_nav_result(NavResult(robot="r1", goal_id=g.goal_id, t=1.0, status="reached"), 1.0)
    assert core.state == "exploring"
    req = core.plan_request(1.0)
    assert req is not None and req.roi is not None and req.roi.sum() == 15 * 60
    out = core.on_plan_done(fake_outcome(req, [1]), 1.2)
    (g2,) = goals(out)
    assert g2.goal_id == g.goal_id + 1


def test_the_guide_path_ends_once_its_target_is_known():
    # (settings, a greedy plan's subtask, whether the guide path ends early): a routed
    # plan's subtask with end_guide_when_known, a greedy plan's with either setting.
    cases = [
        ({"end_guide_when_known": True}, False, True),
        ({}, False, False),
        ({"end_greedy_guide_when_known": True}, False, False),
        ({}, True, False),
        ({"end_greedy_guide_when_known": True}, True, True),
        ({"end_guide_when_known": True}, True, True),
    ]
    for kw, greedy, end_early in cases:
        core = ClientCore(ClientSettings(robot="r1", **kw))
        core.on_map(map_msg(GLOBAL, open_room()), 0.0)
        core.on_pose(pose("r1", 1.0, 1.0), 0.0)
        (g,) = goals(core.on_subtask(subtask(5).model_copy(update={"greedy": greedy}), 0.0))
        grid = open_room()
        d = grid.data.copy()
        d[20:25, :] = 0  # unknown outside the ROI (rows 25-39) becomes known: no change
        core.on_map(map_msg("r1", grid.with_data(d), seq=2), 0.5)
        assert core.state == "guiding" and core.plan_request(0.5) is None
        d[25:37, :] = 0  # 80% of the ROI's unknown: not yet the 90% of the rule
        core.on_map(map_msg("r1", grid.with_data(d), seq=3), 1.0)
        assert core.state == "guiding"
        d[37:, :] = 0  # the whole target seen (by another robot, or from afar)
        core.on_map(map_msg("r1", grid.with_data(d), seq=4), 1.5)
        if not end_early:
            assert core.state == "guiding" and core.plan_request(1.5) is None
            continue
        assert core.state == "exploring"
        req = core.plan_request(1.5)
        assert req is not None, "plans locally instead of driving the guide path out"
        (g2,) = goals(core.on_plan_done(fake_outcome(req, [1]), 1.6))
        assert g2.goal_id == g.goal_id + 1  # the new goal pre-empts the guide path's
        late = NavResult(robot="r1", goal_id=g.goal_id, t=1.7, status="cancelled")
        assert core.on_nav_result(late, 1.7) == [] and core.goal.goal_id == g2.goal_id


def test_late_or_repeated_subtasks_change_nothing():
    core = ready()
    core.on_subtask(subtask(5), 0.0)
    current = core.goal
    assert core.on_subtask(subtask(5), 0.5) == []
    assert core.on_subtask(subtask(4), 0.6) == []
    assert core.goal is current and core.subtask.subtask_id == 5
    out = core.on_subtask(subtask(6), 0.7)
    assert goals(out) and core.subtask.subtask_id == 6


def test_results_for_old_goals_are_ignored_and_a_plan_for_an_old_subtask_is_redone():
    core = ready()
    assert goals(core.on_subtask(subtask(1, guide=((1.0, 1.0),)), 0.0)) == []
    assert core.state == "exploring"  # a one-point guide path: plan locally at once
    req = core.plan_request(0.0)
    core.on_subtask(subtask(2, guide=((1.0, 1.0),)), 0.1)
    assert core.on_plan_done(fake_outcome(req, [1]), 0.2) == []
    assert core.plan_request(0.3) is not None, "plans again for the new subtask"
    assert core.on_nav_result(NavResult(robot="r1", goal_id=77, t=1.0, status="reached"), 1.0) == []


def test_empty_roi_means_done_and_repeated_failures_mean_failed():
    core = ready()
    core.on_subtask(subtask(1, guide=((1.0, 1.0),)), 0.0)
    req = core.plan_request(0.0)
    out = core.on_plan_done(fake_outcome(req, [0]), 0.5)
    assert core.state == "done"
    assert isinstance(out[0][1], Progress) and out[0][1].state == "done"

    core = ready()
    core.on_subtask(subtask(1, guide=((1.0, 1.0),)), 0.0)
    for i in range(3):
        req = core.plan_request(float(i))
        (g,) = goals(core.on_plan_done(fake_outcome(req, [1]), float(i)))
        core.on_nav_result(
            NavResult(robot="r1", goal_id=g.goal_id, t=float(i), status="unreachable"), float(i)
        )
    assert core.state == "failed"


def test_replans_early_when_the_target_region_is_known():
    core = ready()
    core.on_subtask(subtask(1, guide=((1.0, 1.0),)), 0.0)
    req = core.plan_request(0.0)
    core.on_plan_done(fake_outcome(req, [1]), 0.1)
    assert core.plan_request(0.2) is None
    grid = open_room()
    d = grid.data.copy()
    d[:, :] = 0  # everything known now
    core.on_map(map_msg("r1", grid.with_data(d)), 0.3)
    assert core.plan_request(0.3) is not None


def test_progress_reports_workloads():
    core = ready()
    core.on_subtask(subtask(3), 0.0)
    core.on_pose(pose("r1", 2.0, 1.0, seq=2, odo=7.5), 1.0)
    ((key, msg),) = core.tick(2.0)
    assert key == Keys.progress("r1")
    assert msg.subtask_id == 3 and msg.explored_workload_m == 4.5
    assert msg.expected_workload_m == 12.0
    assert msg.remaining_workload_m > 0


def test_a_new_subtask_that_keeps_the_target_region_does_not_reroute():
    core = ready()
    core.on_subtask(subtask(1, guide=((1.0, 1.0),)), 0.0)
    req = core.plan_request(0.0)
    (g,) = goals(core.on_plan_done(fake_outcome(req, [1]), 0.1))  # heads for rows 35-39
    out = core.on_subtask(subtask(2), 1.0)  # the same ROI (rows 25-39), a new guide path
    assert goals(out) == [] and core.goal is not None and core.goal.goal_id == g.goal_id
    assert core.state == "exploring" and core.subtask.subtask_id == 2
    # A subtask elsewhere re-routes along its guide path.
    roi = np.zeros((40, 60), bool)
    roi[25:30, :] = True
    elsewhere = subtask(3).model_copy(update={"roi": MaskPayload.from_mask(roi)})
    (g3,) = goals(core.on_subtask(elsewhere, 2.0))
    assert core.state == "guiding" and g3.goal_id > g.goal_id


def goal_subtask(sid: int, guide=((1.0, 1.0), (2.0, 1.0)), regions: int = 1) -> Subtask:
    return subtask(sid, regions=regions, guide=guide).model_copy(update={"mode": "goal"})


def test_a_goal_subtask_is_driven_reported_done_and_never_planned_locally():
    core = ready()
    (g,) = goals(core.on_subtask(goal_subtask(3), 0.0))
    assert g.path == [(1.0, 1.0), (2.0, 1.0)]
    assert core.plan_request(0.0) is None
    cancelled = NavResult(robot="r1", goal_id=g.goal_id, t=0.5, status="cancelled")
    assert core.on_nav_result(cancelled, 0.5) == [] and core.state == "guiding"
    # A newer goal pre-empts; its reach ends the subtask at once.
    (g2,) = goals(core.on_subtask(goal_subtask(4, guide=((1.0, 1.0), (3.0, 1.0))), 1.0))
    out = core.on_nav_result(
        NavResult(robot="r1", goal_id=g2.goal_id, t=2.0, status="reached"), 2.0
    )
    (report,) = [m for _, m in out if isinstance(m, Progress)]
    assert report.state == "done" and report.subtask_id == 4
    assert core.plan_request(2.0) is None, "a goal subtask never plans locally"


def test_a_failed_goal_fails_the_goal_subtask_at_once():
    core = ready()
    (g,) = goals(core.on_subtask(goal_subtask(3), 0.0))
    out = core.on_nav_result(NavResult(robot="r1", goal_id=g.goal_id, t=1.0, status="blocked"), 1.0)
    assert [m.state for _, m in out if isinstance(m, Progress)] == ["failed"]


def test_a_goal_subtask_at_the_robot_is_done_without_a_goal():
    core = ready()
    out = core.on_subtask(goal_subtask(3, guide=((1.0, 1.0),)), 0.0)
    assert goals(out) == [] and core.state == "done"


def test_the_view_is_the_merge_of_the_global_and_own_maps():
    rng = np.random.default_rng(5)
    states = np.array([-1, 0, 100], dtype=np.int8)
    grids = [
        OccupancyGrid(states[rng.integers(0, 3, (20, 30))], 0.1, (1.0, 2.0, 0.0)) for _ in "ab"
    ]
    core = ClientCore(ClientSettings(robot="r1"))
    core.on_map(map_msg(GLOBAL, grids[0]), 0.0)
    core.on_map(map_msg("r1", grids[1]), 0.0)
    expected = merge_grids(grids)
    assert core.view is not None and expected is not None
    assert core.view.data.dtype == np.int8
    assert np.array_equal(core.view.data, expected.data)
    assert core.view.same_geometry(expected)


def test_the_periodic_local_replan_keeps_a_confirmed_goal_and_takes_a_new_target():
    from dataclasses import replace

    core = ClientCore(ClientSettings(robot="r1", local_replan_s=3.0))
    core.on_map(map_msg(GLOBAL, open_room()), 0.0)
    core.on_pose(pose("r1", 1.0, 1.0, odo=3.0), 0.0)
    core.on_subtask(subtask(1, guide=((1.0, 1.0),)), 0.0)
    req = core.plan_request(0.0)
    (g,) = goals(core.on_plan_done(fake_outcome(req, [1]), 0.1))
    core.tick(3.0)
    assert core.plan_request(3.0) is None, "three seconds since the goal was chosen"
    core.tick(3.1)
    req = core.plan_request(3.1)
    assert req is not None, "replan while driving"
    assert goals(core.on_plan_done(fake_outcome(req, [1]), 3.2)) == []
    assert core.goal is not None and core.goal.goal_id == g.goal_id, "same target: drive on"
    core.tick(6.1)
    assert core.plan_request(6.1) is None, "the confirmation restarted the period"
    core.tick(6.2)
    req = core.plan_request(6.2)
    assert req is not None
    outcome = fake_outcome(req, [1])
    other = np.zeros((40, 60), bool)
    other[30:35, 40:50] = True  # another region of the ROI
    part = replace(outcome.parts[0], first_region=other)
    (g2,) = goals(core.on_plan_done(replace(outcome, parts=(part,)), 6.3))
    assert g2.goal_id > g.goal_id and core.goal is not None and core.goal.goal_id == g2.goal_id
    # Without it, no plan while a goal is being driven.
    plain = ClientCore(ClientSettings(robot="r1", local_replan_s=None))
    plain.on_map(map_msg(GLOBAL, open_room()), 0.0)
    plain.on_pose(pose("r1", 1.0, 1.0, odo=3.0), 0.0)
    plain.on_subtask(subtask(1, guide=((1.0, 1.0),)), 0.0)
    req = plain.plan_request(0.0)
    goals(plain.on_plan_done(fake_outcome(req, [1]), 0.1))
    plain.tick(30.0)
    assert plain.plan_request(30.0) is None


def test_a_failed_goal_is_not_planned_again_within_its_subtask():
    core, g = on_a_local_goal()
    target = core.goal.region.copy()
    assert target.any()
    core.on_nav_result(NavResult(robot="r1", goal_id=g.goal_id, t=1.0, status="blocked"), 1.0)
    req = core.plan_request(1.0)
    assert req is not None and req.roi is not None
    assert not (req.roi & target).any(), "the failed goal's region is out of the next plan"
    assert req.roi.sum() == core.roi.sum() - target.sum()
    # A new subtask starts with a clean slate.
    core.on_subtask(subtask(2, guide=((1.0, 1.0),)), 2.0)
    core.on_plan_done(fake_outcome(req, [1]), 2.0)  # the plan for the old subtask: dropped
    req = core.plan_request(2.0)
    assert req is not None and (req.roi == core.roi).all()


def test_a_goal_that_shows_nothing_of_its_region_is_not_looked_from_again():
    core, g = on_a_local_goal()
    assert core.goal.region.any()
    core.on_nav_result(NavResult(robot="r1", goal_id=g.goal_id, t=1.0, status="reached"), 1.0)
    # A map from another source says nothing of the goal's yield; the robot's own does.
    core.on_map(map_msg(GLOBAL, open_room(), seq=2), 1.1)
    assert core.barren == 0
    core.on_map(map_msg("r1", open_room(), seq=2), 1.2)  # not a cell of the region seen
    assert core.barren_xy == [g.path[-1]]
    req = core.plan_request(1.2)
    assert req is not None and req.avoid_xy is not None
    assert req.avoid_xy.tolist() == [list(g.path[-1])]
    assert (req.roi == core.roi).all(), "the region stays: it is looked at from elsewhere"
    # The viewpoint stays avoided under the next subtask too, and the center hears of it.
    core.on_subtask(subtask(2, guide=((1.0, 1.0),)), 2.0)
    core.on_plan_done(fake_outcome(req, [1]), 2.0)  # the plan for the old subtask: dropped
    req = core.plan_request(2.0)
    assert req is not None and req.avoid_xy is not None and len(req.avoid_xy) == 1
    ((_, msg),) = core.tick(3.0)
    assert isinstance(msg, Progress) and msg.barren == [g.path[-1]]


def test_a_goal_that_shows_part_of_its_region_is_planned_again():
    core, g = on_a_local_goal()
    rows, cols = np.nonzero(core.goal.region)
    core.on_nav_result(NavResult(robot="r1", goal_id=g.goal_id, t=1.0, status="reached"), 1.0)
    grid = open_room()
    d = grid.data.copy()
    d[rows[0], cols[0]] = 0  # one cell of the region seen: it yielded something
    core.on_map(map_msg("r1", grid.with_data(d), seq=2), 1.2)
    assert core.barren == 0
    req = core.plan_request(1.2)
    assert req is not None and req.avoid_xy is None


def test_a_goal_subtask_whose_region_shows_nothing_is_reported_barren():
    core = ready()
    (g,) = goals(core.on_subtask(goal_subtask(1), 0.0))
    core.on_nav_result(NavResult(robot="r1", goal_id=g.goal_id, t=1.0, status="reached"), 1.0)
    assert core.state == "done"
    core.on_map(map_msg("r1", open_room(), seq=2), 1.2)  # nothing of the goal's ROI seen
    ((_, msg),) = core.tick(2.0)
    assert isinstance(msg, Progress) and msg.barren == [g.path[-1]], "the center learns"


def test_a_goal_whose_region_hides_behind_a_known_wall_is_planned_again():
    for on in (False, True):
        core = ClientCore(ClientSettings(robot="r1", end_unseeable_goals=on))
        core.on_map(map_msg(GLOBAL, open_room()), 0.0)
        core.on_pose(pose("r1", 1.0, 1.0), 0.0)
        core.on_subtask(subtask(1, guide=((1.0, 1.0),)), 0.0)
        req = core.plan_request(0.0)
        outcome = fake_outcome(req, [1])
        region = np.zeros((40, 60), dtype=bool)
        region[30:, 1:21] = True  # 2 m2 of unknown, 2-3 m from the target at (1.5, 1.0)
        part = replace(outcome.parts[0], first_region=region)
        (g,) = goals(core.on_plan_done(replace(outcome, parts=(part,)), 0.1))
        core.on_map(map_msg("r1", open_room()), 0.2)
        assert core.plan_request(0.2) is None, "the region is in view from the target"
        walled = open_room()
        d = walled.data.copy()
        d[25, :] = 100  # a wall seen between the target and the region (rows 35-39)
        core.on_map(map_msg("r1", walled.with_data(d), seq=2), 0.3)
        assert core.goal is not None and core.goal.goal_id == g.goal_id
        assert (core.plan_request(0.3) is not None) == on, "nothing more to see from there"
