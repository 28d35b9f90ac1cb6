from dataclasses import replace

import numpy as np
import pytest
from pydantic import ValidationError

from rgx.center import CenterCore, CenterSettings
from rgx.protocol import Command, Keys, Subtask

from .helpers import fake_outcome, map_msg, open_room, pose, progress

ROBOTS = ["r1", "r2"]


def ready_core(**kw) -> CenterCore:
    core = CenterCore(CenterSettings(min_replan_interval_s=0.0, **kw), ROBOTS)
    core.on_map(map_msg("r1", open_room()), 0.0)
    core.on_map(map_msg("r2", open_room()), 0.0)
    core.on_pose(pose("r1", 1.0, 1.0), 0.0)
    core.on_pose(pose("r2", 2.0, 1.0), 0.0)
    return core


def plan_round(core: CenterCore, now: float, regions=(2, 1)) -> list[Subtask]:
    req = core.plan_request(now)
    assert req is not None
    out = core.on_plan_done(fake_outcome(req, list(regions)), now)
    return [m for _, m in out if isinstance(m, Subtask)]


def test_no_plan_before_start_then_one_plan_on_start():
    core = ready_core()
    assert core.plan_request(0.0) is None
    core.on_command(Command(kind="start"), 0.0)
    subs = plan_round(core, 0.0)
    assert [s.robot for s in subs] == ROBOTS
    assert [s.subtask_id for s in subs] == [1, 2]
    assert core.plan_request(1.0) is None, "no trigger, no plan"
    assert [reason for _, reason in core.triggers] == ["start"]


def test_waits_for_a_map_and_every_robot_pose():
    core = CenterCore(CenterSettings(min_replan_interval_s=0.0), ROBOTS)
    core.on_command(Command(kind="start"), 0.0)
    assert core.plan_request(0.0) is None
    core.on_map(map_msg("r1", open_room()), 0.0)
    core.on_pose(pose("r1"), 0.0)
    assert core.plan_request(0.0) is None, "r2 has no pose yet"
    core.on_pose(pose("r2"), 0.0)
    assert core.plan_request(0.5) is None, "the first plan waits for r2's map"
    core.on_map(map_msg("r2", open_room()), 1.0)
    assert core.plan_request(1.0) is not None


def test_the_first_plan_waits_for_every_robots_map_only_so_long(caplog):
    core = CenterCore(CenterSettings(min_replan_interval_s=0.0, map_wait_s=4.0), ROBOTS)
    core.on_command(Command(kind="start"), 0.0)
    core.on_map(map_msg("r1", open_room()), 0.0)
    core.on_pose(pose("r1"), 0.0)
    core.on_pose(pose("r2"), 0.0)
    assert core.plan_request(1.0) is None  # waiting for r2's map since t = 1
    assert core.plan_request(4.9) is None
    with caplog.at_level("WARNING", logger="rgx.center"):
        req = core.plan_request(5.0)
    assert req is not None, "r2's map never came: plan with r1's"
    assert "without a map from r2" in caplog.text
    # Later plans never wait for maps.
    core.on_plan_done(fake_outcome(req, [1, 1]), 5.0)
    core.on_command(Command(kind="replan", issued_by="test"), 6.0)
    assert core.plan_request(6.0) is not None


def test_done_or_failed_current_subtask_triggers_a_replan_old_ones_do_not():
    core = ready_core()
    core.on_command(Command(kind="start"), 0.0)
    subs = plan_round(core, 0.0)
    core.on_progress(progress("r1", subs[0].subtask_id - 1, seq=1, state="done"), 1.0)
    assert core.plan_request(1.0) is None, "a report on an old subtask"
    core.on_progress(progress("r1", subs[0].subtask_id, seq=2, state="exploring"), 1.0)
    assert core.plan_request(1.0) is None, "normal progress"
    core.on_progress(progress("r1", subs[0].subtask_id, seq=3, state="done"), 2.0)
    core.on_progress(progress("r1", subs[0].subtask_id, seq=3, state="done"), 2.0)  # repeated
    core.on_progress(progress("r1", subs[0].subtask_id, seq=4, state="done"), 2.5)  # re-sent
    assert core.plan_request(2.0) is not None
    assert sum("done" in r for _, r in core.triggers) == 1


def test_abnormal_progress_triggers_once_per_subtask():
    core = ready_core(abnormal_threshold_m=5.0)
    core.on_command(Command(kind="start"), 0.0)
    subs = plan_round(core, 0.0)
    sid = subs[1].subtask_id
    # explored + remaining - expected = 3 + 4 - 10 < 5: normal
    core.on_progress(progress("r2", sid, 1, explored=3.0, remaining=4.0, expected=10.0), 1.0)
    assert core.plan_request(1.0) is None
    # 9 + 6 - 10 = 5 >= 5: abnormal, built on purpose
    core.on_progress(progress("r2", sid, 2, explored=9.0, remaining=6.0, expected=10.0), 2.0)
    core.on_progress(progress("r2", sid, 3, explored=12.0, remaining=6.0, expected=10.0), 2.5)
    assert [r for _, r in core.triggers if "abnormal" in r] == [
        "r2 abnormal progress (+5.0 m over 10.0 m expected)"
    ]
    assert core.plan_request(3.0) is not None


def test_a_greedy_plans_regions_say_so_and_are_not_judged_for_abnormal_progress():
    # One region per robot (the greedy assignment): the end of any robot's region brings
    # the next plan; running over the estimate does not, unless asked for.
    over = {"explored": 9.0, "remaining": 6.0, "expected": 10.0}  # +5 m: the threshold
    for watched in (False, True):
        core = ready_core(
            abnormal_threshold_m=5.0, assignment="greedy", abnormal_when_greedy=watched
        )
        core.on_command(Command(kind="start"), 0.0)
        subs = plan_round(core, 0.0)
        assert all(s.greedy for s in subs), "the clients are told the plan was greedy"
        sid = subs[1].subtask_id
        core.on_progress(progress("r2", sid, 1, **over), 1.0)
        abnormal = [r for _, r in core.triggers if "abnormal" in r]
        assert len(abnormal) == int(watched)
        assert (core.plan_request(1.0) is not None) == watched
        if not watched:
            core.on_progress(progress("r2", sid, 2, state="done"), 2.0)
            assert core.plan_request(2.0) is not None, "the region's end triggers a plan"
    # A routed plan's subtasks are judged, as before.
    routed = ready_core(abnormal_threshold_m=5.0, assignment="routes")
    routed.on_command(Command(kind="start"), 0.0)
    subs = plan_round(routed, 0.0)
    assert not any(s.greedy for s in subs)
    sid = subs[1].subtask_id
    routed.on_progress(progress("r2", sid, 1, **over), 1.0)
    assert routed.plan_request(1.0) is not None


def test_the_auto_assignment_is_greedy_on_a_large_map_whatever_the_team_size():
    # Two robots: routes on a 6 x 4 m room, greedy on a 100 x 100 m site (5,000 m2 per
    # robot, over PlannerSettings.greedy_from_area_m2_per_robot).
    for grid, greedy in ((open_room(), False), (open_room(200, 200, 0.5), True)):
        core = CenterCore(CenterSettings(min_replan_interval_s=0.0), ROBOTS)
        for robot in ROBOTS:
            core.on_map(map_msg(robot, grid), 0.0)
        core.on_pose(pose("r1", 1.0, 1.0), 0.0)
        core.on_pose(pose("r2", 2.0, 1.0), 0.0)
        core.on_command(Command(kind="start"), 0.0)
        subs = plan_round(core, 0.0)
        assert [s.greedy for s in subs] == [greedy, greedy]
        assert core.plan_request(0.0) is None
        assert core.settings.planner().assigns_greedily(2, grid.area_m2) == greedy


def test_abnormal_progress_with_a_share_is_judged_against_the_expected_workload():
    # With abnormal_share, a long subtask must run over by that share of its estimate too:
    # 20 m over 200 m expected is within the estimate's error; 20 m over 30 m is not.
    core = ready_core(abnormal_threshold_m=20.0, abnormal_share=0.5)
    core.on_command(Command(kind="start"), 0.0)
    subs = plan_round(core, 0.0)
    r1, r2 = subs[0].subtask_id, subs[1].subtask_id
    core.on_progress(progress("r1", r1, 1, explored=120.0, remaining=100.0, expected=200.0), 1.0)
    assert not any("abnormal" in r for _, r in core.triggers), "+20 m < 0.5 * 200 m"
    core.on_progress(progress("r1", r1, 2, explored=200.0, remaining=100.0, expected=200.0), 2.0)
    core.on_progress(progress("r2", r2, 3, explored=30.0, remaining=20.0, expected=30.0), 2.0)
    assert [r for _, r in core.triggers if "abnormal" in r] == [
        "r1 abnormal progress (+100.0 m over 200.0 m expected)",
        "r2 abnormal progress (+20.0 m over 30.0 m expected)",  # the floor: 20 m > 15 m
    ]
    # Without a share, the fixed threshold alone: +20 m over 200 m is abnormal.
    fixed = ready_core(abnormal_threshold_m=20.0)
    fixed.on_command(Command(kind="start"), 0.0)
    sid = plan_round(fixed, 0.0)[0].subtask_id
    fixed.on_progress(progress("r1", sid, 1, explored=120.0, remaining=100.0, expected=200.0), 1.0)
    assert sum("abnormal" in r for _, r in fixed.triggers) == 1


def _replan(core: CenterCore, now: float, regions=(2, 1), shift: int = 0) -> list[Subtask]:
    """A replan command and its plan; ``shift`` moves r2's regions that many columns to the
    left (0: the same first regions as before)."""
    core.on_command(Command(kind="replan", issued_by="test"), now)
    req = core.plan_request(now)
    assert req is not None
    outcome = fake_outcome(req, list(regions))
    if shift:
        part = outcome.parts[1]
        moved = np.roll(part.roi, -shift, axis=1)
        parts = (outcome.parts[0], replace(part, roi=moved, first_region=moved))
        outcome = replace(outcome, parts=parts)
    return [m for _, m in core.on_plan_done(outcome, now) if isinstance(m, Subtask)]


def test_abnormal_progress_spans_the_re_issues_of_one_assignment():
    # A robot that drives on without clearing its region: every plan hands it the same
    # region again, and each subtask alone stays under the threshold.
    core = ready_core(abnormal_threshold_m=5.0)
    core.on_command(Command(kind="start"), 0.0)
    sid = plan_round(core, 0.0)[1].subtask_id
    core.on_progress(progress("r2", sid, 1, explored=6.0, remaining=8.0, expected=10.0), 1.0)
    assert not any("abnormal" in r for _, r in core.triggers), "+4 m: normal"
    again = _replan(core, 1.0)
    assert again[1].assignment_id == core.views["r2"].assignment_id
    assert -1 < again[0].assignment_id != again[1].assignment_id
    assert core.continued == 2, "both robots were handed their regions again"
    core.on_progress(progress("r2", again[1].subtask_id, 2, explored=3.0, remaining=8.0), 2.0)
    assert [r for _, r in core.triggers if "abnormal" in r] == [
        "r2 abnormal progress (+5.0 m over 10.0 m expected)"
    ]
    # The plan it causes is the new judgment: the next subtask starts from zero again.
    third = _replan(core, 3.0)
    core.on_progress(progress("r2", third[1].subtask_id, 3, explored=3.0, remaining=8.0), 4.0)
    assert sum("abnormal" in r for _, r in core.triggers) == 1
    # Off, each subtask is judged alone, and the same robot never reaches the threshold.
    alone = ready_core(abnormal_threshold_m=5.0, progress_over_assignment=False)
    alone.on_command(Command(kind="start"), 0.0)
    sid = plan_round(alone, 0.0)[1].subtask_id
    alone.on_progress(progress("r2", sid, 1, explored=6.0, remaining=8.0), 1.0)
    again = _replan(alone, 1.0)
    alone.on_progress(progress("r2", again[1].subtask_id, 2, explored=3.0, remaining=8.0), 2.0)
    assert not any("abnormal" in r for _, r in alone.triggers)


def test_work_on_another_region_is_a_new_assignment_and_starts_from_zero():
    core = ready_core(abnormal_threshold_m=5.0)
    core.on_command(Command(kind="start"), 0.0)
    first = plan_round(core, 0.0)
    core.on_progress(progress("r2", first[1].subtask_id, 1, explored=6.0, remaining=8.0), 1.0)
    moved = _replan(core, 1.0, shift=5)  # r2's first region now lies beside its old one
    assert moved[1].assignment_id not in (first[1].assignment_id, -1)
    assert moved[0].assignment_id == first[0].assignment_id, "r1 keeps its region"
    core.on_progress(progress("r2", moved[1].subtask_id, 2, explored=3.0, remaining=8.0), 2.0)
    assert not any("abnormal" in r for _, r in core.triggers), "+1 m on the new work"


def test_a_plan_made_stale_by_the_work_done_since_is_made_again():
    # open_room: the lower half (11.6 m2 of open unknown, all within the sensor range of
    # the frontier) is the plan's work; half of it known again asks for a new plan.
    def grown(rows: int, seq: int):
        grid = open_room()
        grid.data[20 : 20 + rows, 1:-1] = 0
        return map_msg("r1", grid, seq=seq)

    core = ready_core(replan_work_share=0.5)
    core.on_command(Command(kind="start"), 0.0)
    plan_round(core, 0.0)
    core.on_map(grown(5, seq=2), 1.0)  # 2.9 m2: a quarter
    core.tick(1.0)
    assert core.plan_request(1.0) is None
    core.on_map(grown(10, seq=3), 2.0)  # 5.8 m2: half
    core.tick(2.0)
    assert [r for _, r in core.triggers][-1] == "6 m2 known since the last plan"
    assert core.trigger_counts["stale"] == 1 and core.plan_request(2.0) is not None
    for kw in ({}, {"method": "ctr"}):  # off by default, and for the centralized methods
        other = ready_core(**kw, **({"replan_work_share": 0.5} if kw else {}))
        other.on_command(Command(kind="start"), 0.0)
        plan_round(other, 0.0)
        other.on_map(grown(10, seq=3), 2.0)
        other.tick(2.0)
        assert other.trigger_counts["stale"] == 0


def test_triggers_during_a_plan_are_merged_into_one_plan_after_it():
    core = ready_core()
    core.on_command(Command(kind="start"), 0.0)
    req = core.plan_request(0.0)
    assert req is not None
    core.on_command(Command(kind="replan", issued_by="test"), 0.5)
    core.on_command(Command(kind="replan", issued_by="test"), 0.6)
    assert core.plan_request(0.7) is None, "one plan at a time"
    subs = [
        m for _, m in core.on_plan_done(fake_outcome(req, [1, 1]), 1.0) if isinstance(m, Subtask)
    ]
    assert len(subs) == 2
    second = core.plan_request(1.0)
    assert second is not None and second.plan_id == 2
    assert core.plan_request(1.0) is None


def test_a_stale_plan_result_is_ignored_and_min_interval_is_respected():
    core = CenterCore(CenterSettings(min_replan_interval_s=5.0), ROBOTS)
    core.on_map(map_msg("r1", open_room()), 0.0)
    core.on_map(map_msg("r2", open_room()), 0.0)
    core.on_pose(pose("r1"), 0.0)
    core.on_pose(pose("r2"), 0.0)
    core.on_command(Command(kind="start"), 0.0)
    req = core.plan_request(0.0)
    assert req is not None
    stale = fake_outcome(req, [1, 1])
    object.__setattr__(stale, "plan_id", 99)
    assert core.on_plan_done(stale, 0.1) == []
    core.on_plan_done(fake_outcome(req, [1, 1]), 0.2)
    core.on_command(Command(kind="replan"), 1.0)
    assert core.plan_request(1.0) is None, "within the minimum interval"
    assert core.plan_request(5.0) is not None


def test_completion_is_announced_and_final():
    core = ready_core()
    core.on_command(Command(kind="start"), 0.0)
    req = core.plan_request(0.0)
    out = core.on_plan_done(fake_outcome(req, [0, 0]), 3.0)
    assert core.state == "complete"
    assert out and out[0][0] == Keys.STATUS and out[0][1].state == "complete"
    core.on_command(Command(kind="replan"), 4.0)
    assert core.plan_request(4.0) is None


def test_unknown_robots_and_foreign_geometry_are_ignored():
    core = ready_core()
    core.on_pose(pose("r9"), 0.0)
    assert "r9" not in core.views
    other = open_room(10, 10)
    core.on_map(map_msg("r2", other), 0.0)
    assert core.merged is not None and core.merged.shape == (40, 60)


def test_merged_map_and_periodic_output():
    core = ready_core()
    out = core.tick(0.0)
    keys = [k for k, _ in out]
    assert Keys.MAPS_GLOBAL in keys and Keys.STATUS in keys
    assert core.tick(0.1) == [], "rates are per simulated second"


@pytest.mark.parametrize("kind", ["stop"])
def test_stop_command(kind):
    core = ready_core()
    core.on_command(Command(kind="start"), 0.0)
    core.on_command(Command(kind=kind), 0.0)
    assert core.state == "stopped" and core.plan_request(0.0) is None


def test_an_idle_robot_asks_for_a_plan_every_idle_replan_s():
    core = ready_core(idle_replan_s=10.0)
    core.on_command(Command(kind="start"), 0.0)
    subs = plan_round(core, 0.0, regions=(2, 0))
    idle = next(s for s in subs if s.regions == 0)
    core.on_progress(progress(idle.robot, idle.subtask_id, seq=1, state="idle"), 5.0)
    assert core.plan_request(5.0) is None, "not within idle_replan_s of the plan"
    core.on_progress(progress(idle.robot, idle.subtask_id, seq=2, state="idle"), 10.5)
    assert core.plan_request(10.5) is not None
    assert [r for _, r in core.triggers][-1] == f"{idle.robot} idle"


@pytest.mark.parametrize("method", ["ctr", "mtsp", "gre"])
def test_centralized_methods_send_goals_and_replan_at_once_when_a_goal_is_reached(method):
    core = CenterCore(CenterSettings(method=method), ROBOTS)
    core.on_map(map_msg("r1", open_room()), 0.0)
    core.on_map(map_msg("r2", open_room()), 0.0)
    core.on_pose(pose("r1", 1.0, 1.0), 0.0)
    core.on_pose(pose("r2", 2.0, 1.0), 0.0)
    core.on_command(Command(kind="start"), 0.0)
    req = core.plan_request(0.0)
    assert req is not None and req.method == method
    out = core.on_plan_done(fake_outcome(req, [3, 0]), 0.0)
    subs = [m for _, m in out if isinstance(m, Subtask)]
    assert [s.mode for s in subs] == ["goal", "goal"]
    assert [s.regions for s in subs] == [1, 0], "a goal is one region"
    # Huge excess is no trigger for a goal; its end is, without the 1 s interval.
    core.on_progress(progress("r1", subs[0].subtask_id, seq=1, explored=99.0), 0.1)
    assert core.plan_request(0.1) is None
    core.on_progress(progress("r1", subs[0].subtask_id, seq=2, state="done"), 0.2)
    assert core.plan_request(0.2) is not None


def test_rgx_sends_region_subtasks_and_keeps_its_replan_interval():
    core = CenterCore(CenterSettings(), ROBOTS)
    assert core.settings.replan_interval_s == 1.0
    assert CenterSettings(method="gre").replan_interval_s == 0.0
    assert CenterSettings(method="gre", min_replan_interval_s=2.0).replan_interval_s == 2.0
    core = ready_core()
    core.on_command(Command(kind="start"), 0.0)
    assert {s.mode for s in plan_round(core, 0.0)} == {"region"}


def test_a_plan_the_protocol_rejects_is_retried_not_fatal():
    from dataclasses import replace

    from rgx.node.serving import deliver_plan

    core = ready_core()
    core.on_command(Command(kind="start"), 0.0)
    req = core.plan_request(0.0)
    assert req is not None
    bad = fake_outcome(req, [1, 1])
    bad = replace(bad, parts=(replace(bad.parts[0], cost_m=float("inf")), bad.parts[1]))
    assert deliver_plan(core, bad, 0.5) == []  # a Subtask cannot carry an infinite cost
    retry = core.plan_request(1.0)
    assert retry is not None and retry.plan_id == req.plan_id + 1
    assert any("retry" in r for r in core._in_flight_reasons)


def test_a_bug_in_the_core_is_raised_not_retried_as_a_failed_plan(monkeypatch):
    from rgx.node.serving import deliver_plan

    core = ready_core()
    core.on_command(Command(kind="start"), 0.0)
    req = core.plan_request(0.0)
    assert req is not None

    def broken(outcome, now):
        raise KeyError("a bug")

    monkeypatch.setattr(core, "on_plan_done", broken)
    with pytest.raises(KeyError):
        deliver_plan(core, fake_outcome(req, [1, 1]), 0.5)


def test_the_periodic_replan_fires_only_after_a_quiet_period_and_is_counted():
    core = ready_core(periodic_replan_s=6.0)
    core.on_command(Command(kind="start"), 0.0)
    plan_round(core, 0.0)
    core.tick(5.9)
    assert core.plan_request(5.9) is None, "not yet"
    core.tick(6.0)
    assert plan_round(core, 6.0), "six quiet seconds: plan again"
    assert core.trigger_counts == {"start": 1, "periodic": 1}
    # Another trigger resets the clock: the period runs from the last plan.
    core.on_command(Command(kind="replan", issued_by="test"), 8.0)
    plan_round(core, 8.0)
    core.tick(13.0)
    assert core.plan_request(13.0) is None
    core.tick(14.0)
    assert core.plan_request(14.0) is not None
    assert core.trigger_counts["periodic"] == 2 and core.trigger_counts["command"] == 1
    # The centralized baselines replan at every goal already: no periodic trigger.
    ctr = ready_core(periodic_replan_s=6.0, method="ctr")
    ctr.on_command(Command(kind="start"), 0.0)
    plan_round(ctr, 0.0)
    ctr.tick(60.0)
    assert ctr.plan_request(60.0) is None


def test_an_unchanged_assignment_is_not_re_issued():
    core = ready_core(keep_assignments=True)
    core.on_command(Command(kind="start"), 0.0)
    first = plan_round(core, 0.0, regions=(2, 1))
    # r1 reports work on its subtask; r2 has not taken its subtask up yet.
    core.on_progress(progress("r1", first[0].subtask_id, seq=1, state="exploring"), 1.0)
    core.on_command(Command(kind="replan", issued_by="test"), 1.0)
    again = plan_round(core, 1.0, regions=(2, 1))  # the same first regions
    assert [s.robot for s in again] == ["r2"], "r1 keeps its work; r2 gets its subtask again"
    assert core.views["r1"].subtask is not None
    assert core.views["r1"].subtask.subtask_id == first[0].subtask_id
    assert core.kept == 1
    # Work elsewhere, or a robot that has finished, is sent its new subtask.
    core.on_progress(progress("r1", first[0].subtask_id, seq=2, state="done"), 2.0)
    assert [s.robot for s in plan_round(core, 2.0, regions=(2, 1))] == ["r1", "r2"]
    # Off by default: every plan re-issues every subtask.
    plain = ready_core()
    plain.on_command(Command(kind="start"), 0.0)
    subs = plan_round(plain, 0.0)
    plain.on_progress(progress("r1", subs[0].subtask_id, seq=1, state="exploring"), 1.0)
    plain.on_command(Command(kind="replan", issued_by="test"), 1.0)
    assert len(plan_round(plain, 1.0)) == 2


def test_every_robots_barren_goals_go_to_every_plan():
    core = ready_core()
    core.on_command(Command(kind="start"), 0.0)
    subs = plan_round(core, 0.0)
    report = progress("r1", subs[0].subtask_id, seq=2, state="done")
    core.on_progress(report.model_copy(update={"barren": [(1.5, 3.0)]}), 1.0)
    req = core.plan_request(1.0)
    assert req is not None and req.avoid_xy is not None
    assert req.avoid_xy.tolist() == [[1.5, 3.0]] and req.roi is None
    # A later report without barren goals keeps what the robot said.
    core.on_plan_done(fake_outcome(req, [1, 1]), 1.0)
    core.on_progress(progress("r2", subs[1].subtask_id + 2, seq=3, state="done"), 2.0)
    core.on_progress(progress("r1", subs[0].subtask_id + 2, seq=3, state="done"), 2.0)
    req = core.plan_request(2.0)
    assert req is not None and req.avoid_xy is not None and req.avoid_xy.tolist() == [[1.5, 3.0]]


def test_a_plan_knows_which_robot_works_on_which_cells_for_the_switch_cost():
    core = ready_core(switch_cost_m=6.0)
    core.on_command(Command(kind="start"), 0.0)
    first = plan_round(core, 0.0, regions=(2, 1))
    req = core.plan_request(0.0)
    assert req is None, "no trigger pending"
    # r1 works on its subtask; r2 has not taken its subtask up: only r1 owns cells.
    core.on_progress(progress("r1", first[0].subtask_id, seq=1, state="exploring"), 1.0)
    core.on_command(Command(kind="replan", issued_by="test"), 1.0)
    req = core.plan_request(1.0)
    assert req is not None and req.owner is not None
    assert req.settings.switch_cost_m == 6.0
    roi = first[0].roi.to_mask()
    assert (req.owner[roi] == 0).all() and (req.owner[~roi] == -1).all()
    # A finished robot owns nothing; without a switch cost nothing is sent.
    core.on_plan_done(fake_outcome(req, [2, 1]), 1.0)
    sub = core.views["r1"].subtask
    core.on_progress(progress("r1", sub.subtask_id, seq=2, state="done"), 2.0)
    req = core.plan_request(2.0)
    assert req is not None and req.owner is None
    plain = ready_core()
    plain.on_command(Command(kind="start"), 0.0)
    subs = plan_round(plain, 0.0)
    plain.on_progress(progress("r1", subs[0].subtask_id, seq=1, state="exploring"), 1.0)
    plain.on_command(Command(kind="replan", issued_by="test"), 1.0)
    assert plain.plan_request(1.0).owner is None


def test_the_workload_ratio_counts_each_robots_own_area_when_asked():
    for mode in ("team", "own"):
        core = CenterCore(CenterSettings(min_replan_interval_s=0.0, ratio_area=mode), ROBOTS)
        room = open_room()  # 20 known rows and the side walls: 1,240 cells, 12.4 m^2
        core.on_map(map_msg("r1", room), 0.0)
        core.on_map(map_msg("r2", room), 0.0)  # the same space, seen by both
        core.on_pose(pose("r1", 1.0, 1.0, odo=30.0), 0.0)
        core.on_pose(pose("r2", 2.0, 1.0, odo=18.0), 0.0)
        core.on_command(Command(kind="start"), 0.0)
        req = core.plan_request(0.0)
        assert req is not None and req.stats is not None
        assert req.stats.distance_travelled_m == 48.0
        expected = 12.4 if mode == "team" else 24.8
        assert req.stats.explored_area_m2 == pytest.approx(expected)


@pytest.mark.parametrize(
    ("field", "rgx_default", "other", "baselines", "bad"),
    [
        ("route_start", "parallel", "cheaper", "parallel", "sideways"),
        ("route_start", "parallel", "warm", "parallel", "sideways"),
        ("route_search", "compiled", "guided", "guided", "sideways"),
        ("route_search", "compiled", "descent", "guided", "sideways"),
        ("assignment", "auto", "greedy", "routes", "auction"),
        ("assignment", "auto", "routes", "routes", "auction"),
    ],
)
def test_a_center_routing_setting_reaches_rgx_plans_and_never_a_baselines(
    field, rgx_default, other, baselines, bad
):
    core = ready_core(**{field: other})
    core.on_command(Command(kind="start"), 0.0)
    req = core.plan_request(0.0)
    assert req is not None and getattr(req.settings, field) == other
    assert getattr(ready_core().settings.planner(), field) == rgx_default
    for method in ("ctr", "mtsp", "gre"):
        for value in (rgx_default, other):
            settings = CenterSettings(method=method, **{field: value})
            assert getattr(settings.planner(), field) == baselines
    with pytest.raises(ValidationError):
        CenterSettings(**{field: bad})


@pytest.mark.parametrize("start", ["warm", "parallel"])
def test_a_warm_center_hands_each_robots_last_route_to_the_next_plan(start):
    core = ready_core(route_start=start)
    core.on_command(Command(kind="start"), 0.0)
    req = core.plan_request(0.0)
    assert req is not None and req.route_hint_xy is None  # no last plan yet
    outcome = fake_outcome(req, [2, 0])
    route = np.array([[3.0, 1.0], [4.0, 2.0]])
    outcome = replace(outcome, parts=(replace(outcome.parts[0], route_viewpoints_xy=route),
                                      outcome.parts[1]))  # fmt: skip
    core.on_plan_done(outcome, 0.0)
    core._retry("test")
    again = core.plan_request(1.0)
    assert again is not None
    if start == "parallel":
        assert again.route_hint_xy is None
        return
    assert again.route_hint_xy is not None and len(again.route_hint_xy) == 2
    assert np.array_equal(again.route_hint_xy[0], route)
    assert again.route_hint_xy[1].shape == (0, 2)  # r2 had no region
    # A robot lost and back starts afresh: no route of a plan it left is handed on.
    second = fake_outcome(again, [1, 1])
    second = replace(second, parts=(replace(second.parts[0], route_viewpoints_xy=route[:1]),
                                    second.parts[1]))  # fmt: skip
    core.on_plan_done(second, 1.0)
    core.on_robot_alive("r1", False, 2.0)
    core.on_robot_alive("r1", True, 3.0)
    third = core.plan_request(4.0)
    assert third is not None and third.route_hint_xy is not None
    assert all(q.shape == (0, 2) for q in third.route_hint_xy)


def test_regions_no_robot_reaches_end_the_exploration_only_with_every_robot_on_the_graph():
    # Unreachable regions end the exploration (space seen through a gap nobody fits
    # through); but when a robot could not be placed on the graph, that proves nothing,
    # and the center plans again instead.
    core = ready_core()
    core.on_command(Command(kind="start"), 0.0)
    req = core.plan_request(0.0)
    off_graph = replace(fake_outcome(req, [0, 0]), unassigned=5, unattached=1)
    assert core.on_plan_done(off_graph, 3.0) == []
    assert core.state == "exploring" and core.trigger_counts["retry"] == 1
    again = core.plan_request(5.0)
    assert again is not None
    core.on_plan_done(replace(fake_outcome(again, [0, 0]), unassigned=5), 6.0)
    assert core.state == "complete" and "5 unreachable regions" in core.reason
