"""WorldSim, the pure simulator core: motion, sensing and navigation without an event loop."""

import math
import typing

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from rgx.algo.grid import FREE, OCCUPIED, UNKNOWN, OccupancyGrid, grid_from_strings
from rgx.algo.navigation import NoPathError, crossed_cells, plan_path, segment_clear
from rgx.maps import resolve_map
from rgx.protocol import NavGoal, NavResult, NavStatus
from rgx.sim_world import SimSettings, WorldSim

STATUSES = set(typing.get_args(NavStatus))

# 20 x 12 cells of 0.25 m (5 m x 3 m): two rooms, a door of three cells in the middle wall.
DOOR = [
    "####################",
    "#........#.........#",
    "#........#.........#",
    "#........#.........#",
    "#..................#",
    "#..................#",
    "#..................#",
    "#........#.........#",
    "#........#.........#",
    "#........#.........#",
    "#........#.........#",
    "####################",
]
WALL_X = (2.5, 2.75)  # the middle wall's column, metres
DOOR_Y = (1.25, 2.0)  # the door's rows, metres

# A room sealed on all sides (9 x 9 free cells inside) in a larger room (0.25 m cells).
_BORDER = "#" * 31
_OPEN = "#" + "." * 29 + "#"
_ROOM_WALL = "#" + "." * 11 + "#" * 11 + "." * 7 + "#"
_ROOM = "#" + "." * 11 + "#" + "." * 9 + "#" + "." * 7 + "#"
SEALED = [_BORDER, *[_OPEN] * 3, _ROOM_WALL, *[_ROOM] * 9, _ROOM_WALL, *[_OPEN] * 3, _BORDER]
SEALED_CENTRE = (4.375, 2.375)  # 1.5 m from any cell outside the room


def goal(robot: str, goal_id: int, *path: tuple[float, float]) -> NavGoal:
    return NavGoal(robot=robot, goal_id=goal_id, t=0.0, path=list(path))


def run_until_result(
    sim: WorldSim, dt: float = 0.1, now: float = 0.0, limit_s: float = 300.0
) -> tuple[list[NavResult], float]:
    """Step until a NavResult appears (or ``limit_s`` simulated seconds pass)."""
    while now < limit_s:
        now += dt
        results = sim.step(now, dt)
        if results:
            return results, now
    raise AssertionError(f"no navigation result within {limit_s} s")


def on_free_truth(truth: OccupancyGrid, xy: tuple[float, float]) -> bool:
    rc = truth.world_to_cell(np.asarray(xy))
    return bool(truth.in_bounds(rc)) and truth.data[rc[0], rc[1]] != OCCUPIED


def known_is_truth_or_unknown(sim: WorldSim, robot: str) -> bool:
    k = sim.known(robot).data
    return bool(((k == UNKNOWN) | (k == sim.truth.data)).all())


# -- settings ----------------------------------------------------------------------------


def test_settings_are_validated_and_frozen():
    s = SimSettings()
    assert s.speed_mps == 1.0 and s.sensor_range_m == 6.0 and s.time_scale == 1.0
    with pytest.raises(ValidationError):
        SimSettings(time_scale=0.0)
    with pytest.raises(ValidationError):
        SimSettings(speed_mps=math.nan)
    with pytest.raises(ValidationError):
        SimSettings(speeed_mps=2.0)  # type: ignore[call-arg]
    with pytest.raises(ValidationError):
        s.speed_mps = 2.0  # type: ignore[misc]


def test_start_poses_are_checked():
    truth = grid_from_strings(DOOR, 0.25)
    with pytest.raises(ValueError, match="not on a free cell"):
        WorldSim(truth, {"r1": (0.1, 0.1, 0.0)}, SimSettings())
    with pytest.raises(ValueError, match="invalid robot id"):
        WorldSim(truth, {"R1": (0.6, 0.6, 0.0)}, SimSettings())


# -- motion ------------------------------------------------------------------------------


def test_a_goal_across_an_open_room_takes_distance_over_speed():
    truth, _ = resolve_map("empty")
    start, target = (2.0, 2.0, 0.0), (9.0, 6.0)
    sim = WorldSim(truth, {"r1": start}, SimSettings(speed_mps=2.0, sensor_range_m=10.0))
    out = sim.handle_goal(goal("r1", 1, target), 0.0)
    assert out.decision == "accepted" and out.path is not None
    assert out.route == "planned" and out.path.mask == "clearance"
    distance = math.dist(start[:2], target)
    assert out.path.length_m == pytest.approx(distance, abs=1e-9), "a straight line"
    results, t = run_until_result(sim, dt=0.1)
    assert [(r.goal_id, r.status) for r in results] == [(1, "reached")]
    assert t == pytest.approx(distance / 2.0, abs=0.1 + 1e-9)
    assert sim.odometry("r1") == pytest.approx(out.path.length_m)
    x, y, yaw = sim.position("r1")
    assert (x, y) == pytest.approx(target)
    assert yaw == pytest.approx(math.atan2(4.0, 7.0))
    assert sim.current_goal("r1") == -1
    traj = sim.trajectory("r1")
    assert traj[0] == (0.0, 2.0, 2.0)
    steps = np.diff(np.array([p[1:] for p in traj]), axis=0)
    assert (np.linalg.norm(steps, axis=1) >= 0.1 - 1e-9).all(), "samples are 0.1 m apart"


def test_several_waypoints_in_one_step_and_odometry_is_path_length():
    truth = grid_from_strings(DOOR, 0.25)
    sim = WorldSim(truth, {"r1": (0.6, 0.6, 0.0)}, SimSettings(speed_mps=1.0))
    path = [(0.6, 0.6), (1.0, 0.6), (1.0, 1.0), (0.6, 1.0), (0.6, 2.4)]
    out = sim.handle_goal(goal("r1", 3, *path), 0.0)
    assert out.route == "given"
    # One big step covers all the segments (2.6 m in 5 s at 1 m/s).
    results = sim.step(5.0, 5.0)
    assert [r.status for r in results] == ["reached"]
    assert sim.odometry("r1") == pytest.approx(0.4 + 0.4 + 0.4 + 1.4)


def test_a_goal_behind_a_wall_is_reached_through_the_door():
    truth = grid_from_strings(DOOR, 0.25)
    sim = WorldSim(truth, {"r1": (0.6, 0.6, 0.0)}, SimSettings(sensor_range_m=8.0))
    # Into the right room (visible through the door), back, then to a corner behind the wall.
    targets = [(4.4, 2.4), (0.6, 0.6), (4.4, 0.6)]
    now = 0.0
    for gid, target in enumerate(targets):
        out = sim.handle_goal(goal("r1", gid, target), now)
        assert out.decision == "accepted"
        results, now = run_until_result(sim, now=now)
        assert [(r.goal_id, r.status) for r in results] == [(gid, "reached")]
        assert sim.position("r1")[:2] == pytest.approx(target)
    assert out.path is not None and out.path.waypoints.shape[0] >= 3, "the last path bends"
    traj = np.array([p[1:] for p in sim.trajectory("r1")])
    assert all(on_free_truth(truth, (x, y)) for x, y in traj)
    in_wall = (traj[:, 0] >= WALL_X[0]) & (traj[:, 0] < WALL_X[1])
    assert in_wall.any()
    assert ((traj[in_wall, 1] >= DOOR_Y[0]) & (traj[in_wall, 1] < DOOR_Y[1])).all()


def test_a_narrow_gap_is_used_without_clearance_when_nothing_else_fits():
    # A one-cell (0.25 m) gap: too narrow for the 0.3 m radius, so the plan uses free cells.
    truth = grid_from_strings(
        [
            "############",
            "#....#.....#",
            "#....#.....#",
            "#..........#",
            "#....#.....#",
            "#....#.....#",
            "############",
        ],
        0.25,
    )
    sim = WorldSim(truth, {"r1": (0.6, 0.6, 0.0)}, SimSettings(sensor_range_m=8.0))
    out = sim.handle_goal(goal("r1", 1, (2.4, 1.1)), 0.0)
    assert out.decision == "accepted" and out.path is not None
    assert out.path.mask == "free"
    results, _ = run_until_result(sim)
    assert results[0].status == "reached"


def test_a_robot_next_to_a_wall_plans_on_free_cells():
    truth = grid_from_strings(DOOR, 0.25)
    # 0.15 m from the outer walls: closer than the robot radius.
    sim = WorldSim(truth, {"r1": (0.4, 0.4, 0.0)}, SimSettings(sensor_range_m=8.0))
    out = sim.handle_goal(goal("r1", 1, (2.0, 0.6)), 0.0)
    assert out.path is not None and out.path.mask == "free"
    results, _ = run_until_result(sim)
    assert results[0].status == "reached"


def test_a_goal_at_the_robot_is_reached_at_once():
    truth = grid_from_strings(DOOR, 0.25)
    sim = WorldSim(truth, {"r1": (0.6, 0.6, 0.0)}, SimSettings())
    out = sim.handle_goal(goal("r1", 1, (0.62, 0.6)), 0.0)
    assert out.path is not None
    assert out.path.waypoints.tolist() == [[0.6, 0.6], [0.62, 0.6]]
    assert [r.status for r in sim.step(0.0, 0.0)] == ["reached"]
    assert sim.position("r1")[:2] == (0.62, 0.6)
    assert sim.odometry("r1") == pytest.approx(0.02)


def test_a_given_path_through_a_wall_is_replaced_by_a_plan():
    truth = grid_from_strings(DOOR, 0.25)
    sim = WorldSim(truth, {"r1": (0.6, 0.6, 0.0)}, SimSettings(sensor_range_m=8.0))
    out = sim.handle_goal(goal("r1", 1, (0.6, 0.6), (4.4, 0.6), (4.4, 2.4)), 0.0)
    assert out.route == "planned"
    results, _ = run_until_result(sim)
    assert results[0].status == "reached"
    assert sim.position("r1")[:2] == pytest.approx((4.4, 2.4))


def test_a_given_path_that_starts_away_from_the_robot_is_joined():
    truth = grid_from_strings(DOOR, 0.25)
    sim = WorldSim(truth, {"r1": (0.6, 0.6, 0.0)}, SimSettings(sensor_range_m=8.0))
    # The path starts in the left room, away from the robot: a straight join is clear.
    out = sim.handle_goal(goal("r1", 1, (1.5, 1.6), (3.5, 1.6), (4.4, 2.4)), 0.0)
    assert out.route == "given" and out.path is not None
    assert out.path.waypoints[0].tolist() == [0.6, 0.6]
    results, _ = run_until_result(sim)
    assert results[0].status == "reached"


# -- unreachable goals, pre-emption, timeouts -------------------------------------------------


def test_goals_in_unknown_space_or_a_sealed_room_are_unreachable():
    truth = grid_from_strings(SEALED, 0.25)
    sim = WorldSim(truth, {"r1": (0.6, 0.6, 0.0)}, SimSettings(sensor_range_m=20.0))
    out = sim.handle_goal(goal("r1", 1, SEALED_CENTRE), 0.0)
    assert out.decision == "unreachable"
    assert [(r.goal_id, r.status) for r in out.results] == [(1, "unreachable")]
    assert "within 1 m" in out.results[0].detail
    assert sim.current_goal("r1") == -1
    # Far outside the map.
    out = sim.handle_goal(goal("r1", 2, (50.0, 50.0)), 0.0)
    assert out.decision == "unreachable"
    # Beyond the sensor range in a long corridor.
    corridor = grid_from_strings(["#" * 60, "#" + "." * 58 + "#", "#" * 60], 0.25)
    sim2 = WorldSim(corridor, {"r1": (0.4, 0.4, 0.0)}, SimSettings(sensor_range_m=3.0))
    out = sim2.handle_goal(goal("r1", 1, (14.5, 0.4)), 0.0)
    assert out.decision == "unreachable"


def test_a_goal_on_a_wall_moves_to_the_nearest_free_cell():
    truth = grid_from_strings(DOOR, 0.25)
    sim = WorldSim(truth, {"r1": (0.6, 0.6, 0.0)}, SimSettings(sensor_range_m=8.0))
    out = sim.handle_goal(goal("r1", 1, (2.6, 0.6)), 0.0)  # on the middle wall
    assert out.decision == "accepted" and out.path is not None
    assert 0.0 < out.path.snapped_m <= 1.0
    results, _ = run_until_result(sim)
    assert results[0].status == "reached" and "goal moved" in results[0].detail
    assert on_free_truth(truth, sim.position("r1")[:2])


def test_an_unknown_robot_is_reported_not_raised():
    truth = grid_from_strings(DOOR, 0.25)
    sim = WorldSim(truth, {"r1": (0.6, 0.6, 0.0)}, SimSettings())
    out = sim.handle_goal(goal("r9", 1, (1.0, 1.0)), 0.0)
    assert out.decision == "unknown_robot" and out.results == ()


def test_a_new_goal_cancels_the_old_one():
    truth, poses = resolve_map("empty")
    sim = WorldSim(truth, {"r1": poses[0]}, SimSettings())
    assert sim.handle_goal(goal("r1", 1, (6.5, 2.0)), 0.0).decision == "accepted"
    assert sim.step(1.0, 1.0) == []
    assert sim.current_goal("r1") == 1
    out = sim.handle_goal(goal("r1", 2, (1.5, 5.0)), 1.0)
    assert [(r.goal_id, r.status) for r in out.results] == [(1, "cancelled")]
    assert sim.current_goal("r1") == 2
    # The same id again replaces the goal quietly.
    again = sim.handle_goal(goal("r1", 2, (1.5, 5.0)), 1.0)
    assert again.decision == "accepted" and again.results == ()
    results, _ = run_until_result(sim, now=1.0)
    assert [(r.goal_id, r.status) for r in results] == [(2, "reached")]


def test_a_goal_that_takes_too_long_times_out():
    truth, poses = resolve_map("empty")
    s = SimSettings(nav_timeout_factor=1.0, nav_timeout_extra_s=0.0)
    sim = WorldSim(truth, {"r1": poses[0]}, s)
    out = sim.handle_goal(goal("r1", 7, (6.5, 2.0)), 0.0)
    assert out.path is not None
    # Time runs on (the caller's clock) while the robot hardly moves.
    results = sim.step(out.path.length_m + 1.0, 0.01)
    assert [(r.goal_id, r.status) for r in results] == [(7, "timeout")]
    assert sim.current_goal("r1") == -1


# -- sensing -------------------------------------------------------------------------------


def test_scanning_grows_the_known_map_but_never_sees_through_walls():
    truth = grid_from_strings(SEALED, 0.25)
    sim = WorldSim(truth, {"r1": (0.6, 0.6, 0.0)}, SimSettings(sensor_range_m=8.0))
    first = sim.known("r1")
    assert sim.known("r1") is first, "the same snapshot while the map does not change"
    assert not first.data.flags.writeable
    before = int((first.data != UNKNOWN).sum())
    version = sim.map_version("r1")
    now = 0.0
    for gid, target in enumerate([(7.0, 0.6), (7.0, 4.1), (0.6, 4.1)]):
        assert sim.handle_goal(goal("r1", gid, target), now).decision == "accepted"
        results, now = run_until_result(sim, now=now)
        assert results[0].status == "reached"
    known = sim.known("r1").data
    assert int((known != UNKNOWN).sum()) > before
    assert int((first.data != UNKNOWN).sum()) == before, "an old snapshot stays as it was"
    assert sim.map_version("r1") > version
    interior = np.zeros(truth.shape, dtype=bool)
    interior[5:14, 13:22] = True  # the sealed room's free cells (rows counted from the bottom)
    assert (truth.data[interior] == FREE).all()
    assert (known[interior] == UNKNOWN).all()
    assert (known[~interior] != UNKNOWN).all(), "everything outside the room has been seen"
    assert known_is_truth_or_unknown(sim, "r1")


def test_messages_describe_the_robot_and_its_map():
    truth = grid_from_strings(DOOR, 0.25)
    sim = WorldSim(truth, {"r1": (0.6, 0.6, 0.5)}, SimSettings())
    pose = sim.pose_message("r1", 3, 1.5)
    assert (pose.robot, pose.seq, pose.t, pose.x, pose.y, pose.yaw) == ("r1", 3, 1.5, 0.6, 0.6, 0.5)
    assert pose.goal_id == -1 and pose.odometry_m == 0.0
    m = sim.map_message("r1", 0, 1.5)
    assert m.source == "r1"
    assert np.array_equal(m.grid.to_grid().data, sim.known("r1").data)
    assert m.grid.data == b"", "held in process: the wire sends tiles"
    assert sim.map_message("r1", 1, 2.0).grid is m.grid, "unchanged: the same payload"


# -- geometry and planning -----------------------------------------------------------------


def test_crossed_cells_include_both_sides_of_a_corner():
    cells = set(crossed_cells((0.5, 0.5), (2.5, 2.5)))
    assert {(0, 0), (1, 1), (2, 2), (0, 1), (1, 0), (1, 2), (2, 1)} <= cells
    assert set(crossed_cells((0.5, 0.5), (0.5, 3.2))) == {(0, 0), (0, 1), (0, 2), (0, 3)}


coords = st.floats(min_value=-3.0, max_value=13.0, allow_nan=False)


@given(coords, coords, coords, coords)
def test_crossed_cells_contain_every_cell_on_the_segment(ar, ac, br, bc):
    cells = set(crossed_cells((ar, ac), (br, bc)))
    t = np.linspace(0.0, 1.0, 2001)
    pts = np.stack([(1 - t) * ar + t * br, (1 - t) * ac + t * bc], axis=1)
    pts[-1] = (br, bc)
    # Points within rounding error of a cell border may land on either side: skip them.
    near_border = (np.abs(pts - np.round(pts)) < 1e-9).any(axis=1)
    sampled = {(int(r), int(c)) for r, c in np.floor(pts[~near_border])}
    assert sampled <= cells
    # ... and nothing far off it: every cell is within one cell of the segment.
    assert (
        len(cells)
        <= 3 * (abs(math.floor(br) - math.floor(ar)) + abs(math.floor(bc) - math.floor(ac))) + 3
    )


def test_segment_clear_sees_a_diagonal_gap_between_touching_corners():
    g = grid_from_strings(["....", ".#..", "..#.", "...."], 1.0)
    free = g.free
    assert not segment_clear(g, free, (1.5, 1.5), (2.5, 2.5)), "no squeezing between corners"
    assert segment_clear(g, free, (0.5, 0.5), (3.5, 0.5))


def test_plans_search_beyond_the_first_window():
    # Start and goal 1 m apart on either side of a wall whose only gap is 16 m away.
    d = np.zeros((60, 200), np.int8)
    d[0, :] = d[-1, :] = d[:, 0] = d[:, -1] = OCCUPIED
    d[30, :190] = OCCUPIED
    known = OccupancyGrid(d, 0.1)
    p = plan_path(known, (2.0, 2.5), (2.0, 3.5), 0.3)
    assert p.mask == "clearance"
    assert p.length_m > 30.0
    assert p.window_cells == d.size, "the window grew to the whole map"
    trav_free = known.free
    pts = p.waypoints
    assert all(segment_clear(known, trav_free, pts[k], pts[k + 1]) for k in range(len(pts) - 1))
    with pytest.raises(NoPathError):
        plan_path(
            known.with_data(np.where(d == OCCUPIED, OCCUPIED, UNKNOWN).astype(np.int8)),
            (2.0, 2.5),
            (2.0, 3.5),
            0.3,
        )


# -- properties ------------------------------------------------------------------------------

block = st.tuples(st.integers(1, 27), st.integers(1, 37), st.integers(1, 6), st.integers(1, 6))
point = st.tuples(st.floats(-1.0, 11.0), st.floats(-1.0, 8.5))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(block, max_size=8), st.lists(point, min_size=1, max_size=4))
def test_random_goals_on_random_blocks(blocks, goals):
    d = np.zeros((30, 40), np.int8)  # 10 m x 7.5 m at 0.25 m
    d[0, :] = d[-1, :] = d[:, 0] = d[:, -1] = OCCUPIED
    for r, c, h, w in blocks:
        d[r : r + h, c : c + w] = OCCUPIED
    d[1:5, 1:5] = FREE  # the start area
    truth = OccupancyGrid(d, 0.25)
    sim = WorldSim(truth, {"r1": (0.6, 0.6, 0.0)}, SimSettings(sensor_range_m=4.0))
    now = 0.0
    for gid, target in enumerate(goals):
        out = sim.handle_goal(goal("r1", gid, target), now)
        event(out.decision)
        statuses = [r.status for r in out.results]
        if out.decision == "accepted":
            results, now = run_until_result(sim, dt=0.5, now=now, limit_s=now + 500.0)
            statuses += [r.status for r in results]
            assert results[0].status in ("reached", "timeout")
        assert set(statuses) <= STATUSES
        assert "blocked" not in statuses
        assert known_is_truth_or_unknown(sim, "r1")
    for _, x, y in sim.trajectory("r1"):
        assert on_free_truth(truth, (x, y))
    assert on_free_truth(truth, sim.position("r1")[:2])


def test_navigation_uses_the_shared_team_map_but_sensing_stays_own():
    corridor = grid_from_strings(["#" * 60, "#" + "." * 58 + "#", "#" * 60], 0.25)
    sim = WorldSim(
        corridor, {"r1": (0.4, 0.4, 0.0)}, SimSettings(sensor_range_m=3.0, robot_radius_m=0.0)
    )
    far = (14.5, 0.4)
    assert sim.handle_goal(goal("r1", 1, far), 0.0).decision == "unreachable"
    assert not sim.share_map(OccupancyGrid.unknown_like(grid_from_strings(["...", "..."], 0.25)))
    assert sim.share_map(corridor), "another robot knows the whole corridor"
    own_before = sim.known("r1").data.copy()
    assert sim.handle_goal(goal("r1", 2, far), 0.0).decision == "accepted"
    assert np.array_equal(sim.known("r1").data, own_before), "sharing does not change what r1 saw"
    assert sim.nav_map("r1").free.sum() == corridor.free.sum(), "navigation sees the team map"
    results, _ = run_until_result(sim)
    assert [(r.goal_id, r.status) for r in results] == [(2, "reached")]
    assert known_is_truth_or_unknown(sim, "r1")


def test_navigation_keeps_its_clearance_mask_up_to_date_with_the_map():
    """Goals planned one after another, as the shared map changes, take the paths that a
    plan made afresh on the map of the moment takes: the clearance mask kept between
    goals is never a stale one."""
    rows = ["#" * 40, *["#" + "." * 38 + "#"] * 18, "#" * 40]  # 10 m x 5 m at 0.25 m
    room = grid_from_strings(rows, 0.25)
    sim = WorldSim(room, {"r1": (1.0, 2.5, 0.0)}, SimSettings(sensor_range_m=1.0))
    blocked = room.data.copy()
    blocked[4:16, 18:22] = OCCUPIED  # a pillar across the straight line
    gid = 0
    lengths: list[float] = []
    for shared in (room.data, blocked, room.data, blocked):
        assert sim.share_map(room.with_data(shared.copy()))
        for target in ((9.0, 2.5), (1.0, 2.5)):
            gid += 1
            here = sim.position("r1")[:2]
            out = sim.handle_goal(goal("r1", gid, target), 0.0)
            assert out.decision == "accepted"
            fresh = plan_path(sim.nav_map("r1"), here, target, 0.3)
            assert np.allclose(sim.waypoints("r1"), fresh.waypoints)
            lengths.append(fresh.length_m)
            results, _ = run_until_result(sim)
            assert [r.status for r in results] == ["reached"]
    # Straight across the open room, around the pillar when the map shows it.
    open_m, around_m = lengths[0::4] + lengths[1::4], lengths[2::4] + lengths[3::4]
    assert max(open_m) < 8.1 < min(around_m)


def test_the_journal_gives_each_cell_a_robot_sees_once():
    truth = grid_from_strings(DOOR, 0.25)
    sim = WorldSim(truth, {"r1": (0.6, 0.6, 0.0)}, SimSettings(sensor_range_m=2.0), journal=True)
    taken = [sim.take_sensed("r1")]  # the start's scan
    assert sim.handle_goal(goal("r1", 1, (2.0, 1.5)), 0.0).decision == "accepted"
    now = 0.0
    for _ in range(40):
        now += 0.25
        sim.step(now, 0.25)
        taken.append(sim.take_sensed("r1"))
    cells = np.concatenate(taken)
    assert len(taken[0]) > 0 and sum(map(len, taken[1:])) > 0, "the start, then on the way"
    assert len(np.unique(cells)) == len(cells), "each cell once"
    seen = np.zeros(truth.data.size, dtype=bool)
    seen[cells] = True
    assert np.array_equal(seen, ~sim.known("r1").unknown.ravel()), "and every cell seen"
    assert len(sim.take_sensed("r1")) == 0, "nothing new since the last call"
    with pytest.raises(RuntimeError, match="journal"):
        WorldSim(truth, {"r1": (0.6, 0.6, 0.0)}, SimSettings()).take_sensed("r1")
