"""The cores' fault handling, without a network: robots that vanish and come back, lost
and repeated subtasks, a restarted center, clients left without a center."""

from __future__ import annotations

import numpy as np

from rgx.center import CenterCore, CenterSettings
from rgx.client import ClientCore, ClientSettings
from rgx.protocol import (
    GLOBAL,
    CenterStatus,
    Command,
    Keys,
    NavGoal,
    Progress,
    Subtask,
)

from . import helpers
from .helpers import fake_outcome, map_msg, open_room, pose, progress

ROBOTS = ["r1", "r2", "r3"]


def live_center(**kw: object) -> CenterCore:
    core = CenterCore(CenterSettings(min_replan_interval_s=0.0, **kw), ROBOTS)  # type: ignore[arg-type]
    core.track_liveliness()
    for i, r in enumerate(ROBOTS):
        core.on_robot_alive(r, True, 0.0)
        core.on_map(map_msg(r, open_room()), 0.0)
        core.on_pose(pose(r, 1.0 + i, 1.0), 0.0)
    return core


def plan(core: CenterCore, now: float, regions: int = 1) -> list[Subtask]:
    req = core.plan_request(now)
    assert req is not None
    n = req.robots_xy.shape[0]
    out = core.on_plan_done(fake_outcome(req, [regions] * n), now)
    return [m for _, m in out if isinstance(m, Subtask)]


def status(core: CenterCore, now: float) -> CenterStatus:
    _, msg = core.status_message(now)
    assert isinstance(msg, CenterStatus)
    return msg


def test_a_lost_robot_is_planned_without_and_a_rejoined_one_with():
    core = live_center()
    core.on_command(Command(kind="start"), 0.0)
    assert [s.robot for s in plan(core, 0.0)] == ROBOTS
    core.on_robot_alive("r2", False, 5.0)
    assert status(core, 5.0).robots == ["r1", "r3"]
    assert core.pending == ["r2 lost"]
    req = core.plan_request(5.0)
    assert req is not None and req.robots_xy.tolist() == [[1.0, 1.0], [3.0, 1.0]]
    out = core.on_plan_done(fake_outcome(req, [1, 1]), 5.0)
    assert [m.robot for _, m in out if isinstance(m, Subtask)] == ["r1", "r3"]
    core.on_robot_alive("r2", True, 9.0)
    assert core.pending == ["r2 rejoined"]
    assert [s.robot for s in plan(core, 9.0)] == ROBOTS
    assert core.membership_changes == [
        (0.0, "r1", True), (0.0, "r2", True), (0.0, "r3", True),
        (5.0, "r2", False), (9.0, "r2", True),
    ]  # fmt: skip


def test_no_robot_left_means_no_plan_and_a_loss_during_a_plan_sends_it_nothing():
    core = live_center()
    core.on_command(Command(kind="start"), 0.0)
    req = core.plan_request(0.0)
    assert req is not None
    core.on_robot_alive("r3", False, 0.5)  # lost while the plan runs
    out = core.on_plan_done(fake_outcome(req, [1, 1, 1]), 1.0)
    assert [m.robot for _, m in out if isinstance(m, Subtask)] == ["r1", "r2"]
    assert core.pending == ["r3 lost"], "and a plan without it follows"
    for r in ("r1", "r2"):
        core.on_robot_alive(r, False, 2.0)
    assert core.plan_request(2.0) is None


def test_an_unacknowledged_subtask_is_sent_again_until_a_report_carries_it():
    core = live_center(subtask_resend_s=3.0)
    core.on_command(Command(kind="start"), 0.0)
    subs = {s.robot: s for s in plan(core, 0.0)}
    core.on_progress(progress("r1", subs["r1"].subtask_id, seq=1, t=1.0), 1.0)
    core.on_progress(progress("r3", subs["r3"].subtask_id, seq=1, t=1.0), 1.0)
    assert [m for _, m in core.tick(2.9) if isinstance(m, Subtask)] == []
    again = [(k, m) for k, m in core.tick(3.0) if isinstance(m, Subtask)]
    assert again == [(Keys.subtask("r2"), subs["r2"])], "the same subtask, same id"
    assert [m for _, m in core.tick(4.0) if isinstance(m, Subtask)] == [], "not at every tick"
    core.on_progress(progress("r2", subs["r2"].subtask_id, seq=1, t=5.0), 5.0)
    assert [m for _, m in core.tick(9.0) if isinstance(m, Subtask)] == []


def test_a_repeated_subtask_is_harmless_to_the_client():
    client = ClientCore(ClientSettings(robot="r1"))
    client.on_map(map_msg(GLOBAL, open_room()), 0.0)
    client.on_pose(pose("r1"), 0.0)
    core = live_center()
    core.on_command(Command(kind="start"), 0.0)
    first = plan(core, 0.0)[0]
    assert client.on_subtask(first, 0.0)
    goal = client.goal
    assert client.on_subtask(first, 3.0) == [] and client.goal is goal


def test_a_restarted_center_takes_over_above_the_robots_subtask_ids():
    core = CenterCore(CenterSettings(min_replan_interval_s=0.0), ROBOTS)
    core.track_liveliness()
    for i, r in enumerate(ROBOTS):
        core.on_robot_alive(r, True, 100.0)
        core.on_pose(pose(r, 1.0 + i, 1.0, t=100.0), 100.0)
    assert core.state == "waiting"
    core.on_progress(progress("r2", 41, seq=7, state="exploring", t=100.0), 100.0)
    assert core.state == "exploring" and core.taking_over
    assert core.pending == ["taking over a running exploration"]
    core.on_map(map_msg("r1", open_room(), seq=50), 100.0)
    core.on_map(map_msg("r2", open_room(), seq=50), 100.0)
    assert core.plan_request(100.0) is None, "waits for every robot's map"
    core.on_map(map_msg("r3", open_room(), seq=50), 100.1)
    subs = plan(core, 100.1)
    assert min(s.subtask_id for s in subs) == 42


def test_a_restarted_center_takes_over_from_robots_exploring_alone_without_a_subtask():
    # Seen in a live team under load: the center came back after both clients had ended
    # their last subtask and gone autonomous; they report subtask -1, so the center waited
    # for a start command that had been sent long before, and the team timed out.
    core = CenterCore(CenterSettings(min_replan_interval_s=0.0), ROBOTS)
    core.track_liveliness()
    core.on_robot_alive("r1", True, 50.0)
    alone = progress("r1", -1, seq=3, state="done", t=50.0).model_copy(update={"autonomous": True})
    core.on_progress(alone, 50.0)
    assert core.state == "exploring" and core.taking_over
    waiting = CenterCore(CenterSettings(), ROBOTS)
    waiting.on_progress(progress("r1", -1, seq=3, state="idle", t=50.0), 50.0)
    assert waiting.state == "waiting", "a robot that never started is no exploration"


def test_a_reordered_older_map_is_not_merged():
    core = CenterCore(CenterSettings(), ["r1"])
    room = open_room()
    newer = room.with_data(np.where(room.data == -1, 0, room.data).astype(np.int8))
    older = room.data.copy()
    free_cell = tuple(np.argwhere(newer.data == 0)[0])
    older[free_cell] = 100  # what a merge of it would bring
    core.on_map(map_msg("r1", newer, seq=5), 0.0)
    core.on_map(map_msg("r1", room.with_data(older), seq=4), 0.0)
    assert core.merged is not None
    np.testing.assert_array_equal(core.merged.data, newer.data)


# -- clients without a center ---------------------------------------------------------------


def region_subtask(sid: int, regions: int = 1) -> Subtask:
    """A subtask whose one-point guide path means: plan inside the ROI at once."""
    return helpers.region_subtask(sid, regions, guide=((1.0, 1.0),))


def lone_client() -> ClientCore:
    core = ClientCore(ClientSettings(robot="r1", sensor_range_m=1.0, autonomous_retry_s=10.0))
    core.track_center()
    core.on_center_alive(True, 0.0)
    core.on_map(map_msg("r1", open_room()), 0.0)
    core.on_pose(pose("r1", 1.0, 1.0), 0.0)
    return core


def progress_of(out: list[tuple[str, object]]) -> Progress:
    (msg,) = [m for _, m in out if isinstance(m, Progress)]
    return msg


def test_a_client_never_explores_alone_before_the_exploration_starts():
    core = lone_client()
    core.on_center_alive(False, 1.0)
    core.tick(2.0)
    assert not core.autonomous and core.state == "idle"
    core.on_start(3.0)
    assert progress_of(core.tick(3.0)).autonomous
    assert core.state == "exploring"


def test_a_client_that_missed_the_start_explores_alone_once_another_robot_drives():
    """The start command lost and the center gone before any subtask came: another
    robot's navigation goal shows the exploration under way (a CI run waited for ever)."""
    core = lone_client()
    core.on_center_alive(False, 1.0)
    core.tick(2.0)
    assert not core.autonomous
    core.on_other_goal(NavGoal(robot="r2", goal_id=1, t=2.5, path=[(9.0, 9.0)]), 2.5)
    assert progress_of(core.tick(3.0)).autonomous
    assert core.state == "exploring"


def test_a_client_finishes_its_subtask_then_explores_the_whole_map_away_from_the_others():
    core = lone_client()
    core.on_subtask(region_subtask(5), 0.0)
    req = core.plan_request(0.0)
    assert req is not None
    core.on_plan_done(fake_outcome(req, [1]), 0.1)
    core.on_center_alive(False, 1.0)
    core.tick(1.0)
    assert not core.autonomous, "the current subtask is finished first"
    req = core.plan_request(1.0)
    assert req is None, "driving to its goal"
    core.need_plan = True
    req = core.plan_request(2.0)
    assert req is not None
    out = core.on_plan_done(fake_outcome(req, [0]), 2.0)
    assert core.state == "done" and not progress_of(out).autonomous
    other = NavGoal(robot="r2", goal_id=1, t=2.0, path=[(0.5, 0.5), (3.05, 1.05)])
    core.on_other_goal(other, 2.0)
    core.on_other_goal(NavGoal(robot="r1", goal_id=9, t=2.0, path=[(5.0, 1.0)]), 2.0)
    assert list(core.others_goals) == ["r2"], "its own goals are not the others'"
    assert progress_of(core.tick(2.5)).autonomous
    req = core.plan_request(2.5)
    assert req is not None and req.roi is not None
    # The whole 40 x 60 map, minus a 1 m (10-cell) disc around r2's goal (row 10, col 30).
    assert req.roi.shape == (40, 60)
    assert not req.roi[10, 30] and not req.roi[10, 39] and req.roi[10, 41] and req.roi[39, 0]
    assert 60 * 40 - req.roi.sum() == np.count_nonzero(
        (np.arange(40)[:, None] + 0.5 - 10.5) ** 2 + (np.arange(60)[None, :] + 0.5 - 30.5) ** 2
        <= 100
    )
    # Nothing away from the others: the whole map; nothing at all: done, and again later.
    assert core.on_plan_done(fake_outcome(req, [0]), 3.0) == []
    req = core.plan_request(3.0)
    assert req is not None and req.roi is not None and req.roi.all()
    out = core.on_plan_done(fake_outcome(req, [0]), 3.5)
    assert core.state == "done" and progress_of(out).autonomous
    core.tick(13.0)
    assert core.state == "done"
    core.tick(13.6)
    assert core.state == "exploring" and core.plan_request(13.6) is not None


def test_without_a_center_a_client_merges_every_robots_map_and_a_new_subtask_ends_that():
    core = lone_client()
    core.on_subtask(region_subtask(5, regions=0), 0.0)
    room = open_room()
    seen = room.data.copy()
    seen[30:, :] = 0
    core.on_map(map_msg("r2", room.with_data(seen)), 0.5)
    assert core.view is not None and core.view.unknown[35, 5], "ignored with a center up"
    core.on_center_alive(False, 1.0)
    core.tick(1.0)
    assert core.autonomous
    # A teammate's map is not kept while a center merges them (holding it would cost the
    # wire a copy of the map per message): the next one, half a second on, is merged.
    core.on_map(map_msg("r2", room.with_data(seen)), 1.5)
    assert not core.view.unknown[35, 5]
    core.on_center_alive(True, 5.0)
    assert core.autonomous, "until the new center sends work"
    out = core.on_subtask(region_subtask(60), 6.0)
    assert not core.autonomous and not progress_of(out).autonomous
    assert core.view.unknown[35, 5]


# -- lost and late navigation messages --------------------------------------------------------


def test_a_late_older_goal_is_ignored_by_the_simulator_and_a_restarted_clients_is_not():
    from rgx.maps import resolve_map
    from rgx.sim_world import SimSettings, WorldSim

    truth, poses = resolve_map("empty")
    sim = WorldSim(truth, {"r1": poses[0]}, SimSettings())
    newer = NavGoal(robot="r1", goal_id=7, t=5.0, path=[(6.5, 2.0)])
    older = NavGoal(robot="r1", goal_id=6, t=4.0, path=[(1.5, 5.0)])
    assert sim.handle_goal(newer, 5.0).decision == "accepted"
    assert sim.handle_goal(older, 5.1).decision == "stale"
    assert sim.current_goal("r1") == 7
    assert sim.handle_goal(newer, 5.2).decision == "accepted", "sent again: taken"
    restarted = NavGoal(robot="r1", goal_id=1, t=9.0, path=[(1.5, 5.0)])
    assert sim.handle_goal(restarted, 9.0).decision == "accepted"
    assert sim.current_goal("r1") == 1


def test_a_goal_the_robot_does_not_take_up_is_sent_again():
    core = ClientCore(ClientSettings(robot="r1", goal_resend_s=3.0))
    core.on_map(map_msg(GLOBAL, open_room()), 0.0)
    core.on_pose(pose("r1", seq=1, t=0.0), 0.0)
    sub = region_subtask(5)
    sub = sub.model_copy(update={"guide_path": [(1.0, 1.0), (2.0, 1.0)]})
    (goal,) = [m for _, m in core.on_subtask(sub, 0.0) if isinstance(m, NavGoal)]

    def resent(now: float) -> list[NavGoal]:
        return [m for _, m in core.tick(now) if isinstance(m, NavGoal)]

    core.on_pose(pose("r1", seq=2, t=2.0), 2.0)
    assert resent(2.0) == []
    core.on_pose(pose("r1", seq=3, t=3.0), 3.0)  # goal_id -1: the robot never got it
    assert resent(3.0) == [goal], "the same message, so a repeat is harmless"
    assert resent(4.0) == [], "then not before another resend_s"
    taken = pose("r1", seq=4, t=7.0).model_copy(update={"goal_id": goal.goal_id})
    core.on_pose(taken, 7.0)
    assert resent(10.0) == []


def test_a_goal_just_reached_is_not_sent_again_before_its_result_comes():
    """The robot's pose and the goal's result come on two keys: a pose without the goal
    (it was reached) may be handled a moment before the result. A goal driven for longer
    than goal_resend_s is not sent again for that; one whose result never comes is, once
    goal_resend_s have passed since the last pose that showed it."""
    core = ClientCore(ClientSettings(robot="r1", goal_resend_s=3.0))
    core.on_map(map_msg(GLOBAL, open_room()), 0.0)
    core.on_pose(pose("r1", seq=1, t=0.0), 0.0)
    sub = region_subtask(5).model_copy(update={"guide_path": [(1.0, 1.0), (2.0, 1.0)]})
    (goal,) = [m for _, m in core.on_subtask(sub, 0.0) if isinstance(m, NavGoal)]

    def resent(now: float) -> list[NavGoal]:
        if now < core.next_deadline():
            return []  # as the runner ticks: only once the deadline has come
        return [m for _, m in core.tick(now) if isinstance(m, NavGoal)]

    for seq in range(2, 12):  # driving it for 10 s
        driving = pose("r1", seq=seq, t=float(seq - 1)).model_copy(update={"goal_id": goal.goal_id})
        core.on_pose(driving, float(seq - 1))
        assert resent(float(seq - 1)) == []
    core.on_pose(pose("r1", seq=12, t=11.0), 11.0)  # reached: no goal in the pose...
    assert resent(11.0) == []  # ...and its result is on the way
    assert resent(12.0) == []
    assert resent(13.5) == [goal], "3 s after the last pose that showed it: result lost"
