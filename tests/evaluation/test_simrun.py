"""The simulated-clock benchmark mode: real cores, real planner, a small map."""

from __future__ import annotations

from collections import Counter
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from rgx.algo.grid import OccupancyGrid
from rgx.center import CenterCore
from rgx.client import ClientCore
from rgx.evaluation.bench_plan import resample
from rgx.evaluation.simrun import RunSpec, TeamRun, make_arena, run_once
from rgx.maps import given_map, resolve_map, save_map
from rgx.maps.mapserver import start_pose_comment
from rgx.node.planjob import PlanOutcome, PlanRequest, run_plan
from rgx.node.serving import NodeCore
from rgx.protocol import Message


@pytest.fixture(scope="module")
def rooms(tmp_path_factory: pytest.TempPathFactory) -> str:
    """Two 6 x 5 m rooms joined by a 1.2 m door: explored in well under a minute."""
    d = np.full((52, 122), 100, np.int8)
    d[1:-1, 1:60] = 0
    d[1:-1, 62:-1] = 0
    d[20:32, 60:62] = 0  # the door
    folder = tmp_path_factory.mktemp("maps")
    path = folder / "rooms.yaml"
    comments = [start_pose_comment((1.0, 2.5, 0.0)), start_pose_comment((1.6, 2.5, 0.0))]
    save_map(OccupancyGrid(d, 0.1), path, comments=comments)
    return str(path)


@pytest.mark.parametrize("method", ["rgx", "ctr", "mtsp", "gre"])
def test_every_method_explores_two_rooms(rooms: str, method: str) -> None:
    spec = RunSpec(method=method, map_name=rooms, robots=2, compute_time="ignored")
    run = TeamRun(spec, make_arena(spec))
    rec = run.run().record
    assert run.drops.total == 0, (
        f"a core sent a message on a key that may not carry it: {run.drops.counts}"
    )
    assert rec.outcome == "complete", rec.reason
    assert rec.aet_s is not None and rec.coverage >= 0.99
    assert rec.lower_bound_s <= rec.aet_s, "nothing beats the lower bound"
    assert rec.adt_m > 0 and rec.aor is not None and 1.0 <= rec.aor <= 2.0
    assert rec.center_plans >= 1
    assert (rec.client_plans > 0) == (method == "rgx"), "only rgx clients plan locally"
    shares = [s for _, s in rec.curve]
    assert shares == sorted(shares), "known area never shrinks"
    assert rec.curve[-1][0] == pytest.approx(rec.aet_s)


def test_dry_driving_is_counted_only_while_a_robot_shows_nothing_new(rooms: str) -> None:
    spec = RunSpec(method="gre", map_name=rooms, robots=2, compute_time="ignored")
    run = TeamRun(spec, make_arena(spec))
    run._sample()  # the team's map at t = 0
    run.t = 1.0
    assert run._sample() >= 0 and run.dry_s == 0.0, "nobody moved: standing, not dry"
    # r1 drives a second, through what the team knew at the last sample: dry.
    run.sim._robots["r1"].odometry_m += 1.0
    run.t = 2.0
    run._sample()
    assert run.dry_s == pytest.approx(1.0)
    # r2 drives a second and its map gains a strip of the far room: not dry.
    r2 = run.sim._robots["r2"]
    r2.odometry_m += 1.0
    fresh = run.arena.observable & np.logical_and.reduce([~k for k in run._known()])
    cells = np.argwhere(fresh)[:200]
    assert len(cells) == 200, "the far room is still unknown at the start"
    r2.known[cells[:, 0], cells[:, 1]] = 0  # seen, as the simulator's scan records it
    assert r2.sensed is not None
    r2.sensed.append(np.ravel_multi_index((cells[:, 0], cells[:, 1]), r2.known.shape))
    r2.snapshot = None
    run.t = 3.0
    share = run._sample()
    assert run.dry_s == pytest.approx(1.0), "2 m2 new in a second is more than a footprint"
    assert share == pytest.approx(run.coverage()), "the carried union is every map's union"
    rec = run_once(spec).record
    driving = rec.robot_s["guiding"] + rec.robot_s["exploring"]
    assert 0.0 <= rec.dry_s <= driving


def test_the_coverage_carried_by_first_seen_cells_is_the_union_of_every_map(rooms: str) -> None:
    """Each coverage sample counts only the cells the robots saw first since the last one;
    all along a run it equals the union of every robot's whole map."""
    spec = RunSpec(method="rgx", map_name=rooms, robots=3, compute_time="ignored", seed=1)
    run = TeamRun(spec, make_arena(spec))
    sample = run._sample
    shares: list[float] = []

    def checked_sample() -> float:
        share = sample()
        union = np.logical_or.reduce(run._known())
        assert np.array_equal(run._union, union.ravel())
        assert share == int(np.count_nonzero(union & run.arena.observable)) / union_cells
        shares.append(share)
        return share

    union_cells = int(run.arena.observable.sum())
    run._sample = checked_sample  # type: ignore[method-assign]
    rec = run.run().record
    assert rec.outcome == "complete", rec.reason
    assert len(shares) >= 5 and shares == [share for _, share in rec.curve]


def test_compute_time_ignored_is_reproducible_from_the_seed(rooms: str) -> None:
    spec = RunSpec(map_name=rooms, robots=2, compute_time="ignored", seed=3)
    a, b = run_once(spec).record, run_once(spec).record
    timing = {"wall_time_s": 0.0, "center_latency": None, "client_latency": None}
    assert replace(a, **timing) == replace(b, **timing), "only the timing may differ"
    c = run_once(replace(spec, seed=4)).record
    assert (c.aet_s, c.adt_m) != (a.aet_s, a.adt_m), "another seed, another run"


def slow_planner(seconds: float):
    def plan_fn(request: PlanRequest) -> PlanOutcome:
        out = run_plan(request)
        return replace(out, compute_s=seconds)

    return plan_fn


@pytest.mark.parametrize("method", ["rgx", "gre"])
def test_measured_compute_time_is_charged_to_the_simulated_clock(rooms: str, method: str) -> None:
    spec = RunSpec(method=method, map_name=rooms, robots=1, seed=1)
    arena = make_arena(spec)
    fast = TeamRun(spec, arena, plan_fn=slow_planner(0.0)).run().record
    slow = TeamRun(spec, arena, plan_fn=slow_planner(2.0)).run().record
    ignored = (
        TeamRun(replace(spec, compute_time="ignored"), arena, plan_fn=slow_planner(2.0))
        .run()
        .record
    )
    assert fast.aet_s is not None and slow.aet_s is not None
    # Every plan stalls a lone robot; 2 s a plan adds at least 2 s per plan it waited for.
    assert slow.aet_s >= fast.aet_s + 2.0 * 0.5 * (slow.center_plans + slow.client_plans) - 1
    # Ignored: as if every plan took no time, whatever it reports.
    assert (ignored.aet_s, ignored.adt_m, ignored.curve) == (fast.aet_s, fast.adt_m, fast.curve)
    assert slow.center_latency is not None and slow.center_latency.median_ms == 2000.0


def test_a_failing_planner_makes_an_error_record_not_a_crash(rooms: str) -> None:
    def broken(request: PlanRequest) -> PlanOutcome:
        raise RuntimeError("solver exploded")

    spec = RunSpec(map_name=rooms, robots=2)
    rec = TeamRun(spec, make_arena(spec), plan_fn=broken).run().record
    assert rec.outcome == "error" and "solver exploded" in rec.reason and rec.aet_s is None


def test_a_time_cap_is_a_failure_with_its_coverage(rooms: str) -> None:
    rec = run_once(RunSpec(map_name=rooms, robots=1, time_cap_s=5.0)).record
    assert rec.outcome == "time cap" and rec.aet_s is None
    assert 0.0 < rec.coverage < 0.99 and rec.sim_time_s == pytest.approx(5.0, abs=0.3)


def test_spec_validation(rooms: str) -> None:
    with pytest.raises(ValueError, match="robot"):
        RunSpec(robots=0)
    with pytest.raises(ValueError, match="coverage_goal"):
        RunSpec(coverage_goal=1.5)
    with pytest.raises(ValueError, match="1 to 32 robots"):
        make_arena(RunSpec(map_name=rooms, robots=33))
    with pytest.raises(ValueError, match="not on a free cell"):
        make_arena(RunSpec(map_name=rooms, robots=2, starts=((6.05, 0.5, 0.0),)))
    assert Path(rooms).exists()


def test_goals_that_fail_at_once_do_not_stop_the_clock(rooms: str) -> None:
    """Ignored compute time and goals that fail at once: at most one plan per core per
    simulated instant, so the clock moves on (an endless replan at t=0 before)."""
    calls = 0

    def unreachable(request: PlanRequest) -> PlanOutcome:
        nonlocal calls
        calls += 1
        if calls > 10_000:
            raise RuntimeError("the clock is stuck")
        out = run_plan(request)
        parts = []
        for p in out.parts:
            if p.regions:
                far = np.array([[request.robots_xy[0][0], request.robots_xy[0][1]], [99.0, 99.0]])
                p = replace(p, guide_path_xy=far)
            parts.append(p)
        return replace(out, parts=tuple(parts))

    spec = RunSpec(method="gre", map_name=rooms, robots=2, compute_time="ignored", time_cap_s=5)
    rec = TeamRun(spec, make_arena(spec), plan_fn=unreachable).run().record
    assert rec.outcome == "time cap", rec.reason
    assert 5 <= rec.center_plans <= 5 / spec.step_s + 2


@pytest.mark.parametrize("method", ["rgx", "gre"])
def test_region_subtasks_are_counted_finished_or_cut(rooms: str, method: str) -> None:
    from rgx.protocol import Subtask

    sent: list[Subtask] = []
    # Seed 2: both robots' ROIs run out, so both report their subtask done.
    spec = RunSpec(method=method, map_name=rooms, robots=2, compute_time="ignored", seed=2)

    def watch(key: str, msg: object) -> None:
        if isinstance(msg, Subtask):
            sent.append(msg)

    rec = TeamRun(spec, make_arena(spec), observer=watch).run().record
    assert rec.outcome == "complete", rec.reason
    region = [m for m in sent if m.mode == "region" and m.regions > 0]
    if method != "rgx":
        assert sent and not region, "the centralized methods send goals"
        assert rec.subtasks_cut == 0 and rec.subtask_cost_ratios == []
        assert rec.subtasks_sent == rec.assignments == 0
        assert {m.assignment_id for m in sent} == {-1}, "a goal has no assignment"
        return
    # Assignments: every region subtask has one; a re-issue of a robot's work keeps it.
    assert rec.subtasks_sent == len(region)
    assert rec.assignments == len({(m.robot, m.assignment_id) for m in region})
    assert all(m.assignment_id >= 1 for m in region)
    finished = len(rec.subtask_cost_ratios)
    # Every region subtask ends finished, cut, or still open at the end (one a robot).
    assert len(region) - spec.robots <= finished + rec.subtasks_cut <= len(sent)
    assert finished == 2 and all(0 < x < 5 for x in rec.subtask_cost_ratios)


def test_an_assignment_spans_its_re_issues_and_ends_done_or_cut(rooms: str) -> None:
    from rgx.protocol import Keys, MaskPayload, Progress, Subtask

    spec = RunSpec(map_name=rooms, robots=2, compute_time="ignored")
    run = TeamRun(spec, make_arena(spec))
    robot = run.robots[0]
    roi = MaskPayload.from_mask(np.ones(run.arena.truth.shape, dtype=bool))

    def subtask(sid: int, assignment: int, expected: float = 10.0) -> Subtask:
        return Subtask(robot=robot, subtask_id=sid, plan_id=sid, t=0.0, roi=roi,
                       guide_path=[], expected_workload_m=expected, regions=1,
                       assignment_id=assignment)  # fmt: skip

    def done(sid: int, seq: int) -> Progress:
        return Progress(robot=robot, seq=seq, t=0.0, subtask_id=sid, state="done",
                        explored_workload_m=0.0, remaining_workload_m=0.0,
                        expected_workload_m=10.0)  # fmt: skip

    odometry = {robot: 0.0}
    run.sim.odometry = odometry.__getitem__  # type: ignore[method-assign]
    run._deliver(Keys.subtask(robot), subtask(1, assignment=1))
    run._deliver(Keys.subtask(robot), subtask(2, assignment=1, expected=4.0))  # the same work again
    assert run.assignments_cut == 0 and run.subtasks_cut == 1
    run._deliver(Keys.progress(robot), done(1, 1))  # a report on the replaced subtask: nothing
    assert run.assignment_cost_ratios == []
    run._deliver(Keys.subtask(robot), subtask(3, assignment=2))  # other work: assignment 1 was cut
    assert run.assignments_cut == 1
    odometry[robot] = 3.0
    run._deliver(Keys.subtask(robot), subtask(4, assignment=2, expected=2.0))
    odometry[robot] = 8.0
    run._deliver(Keys.progress(robot), done(4, 2))
    assert run.assignment_cost_ratios == [0.8], "8 m driven since its first subtask, of 10 m"
    assert run.subtask_cost_ratios == [2.5], "and 5 m of its last subtask's 2 m"


def test_a_subtask_replaced_before_it_is_done_counts_as_cut(rooms: str) -> None:
    from rgx.protocol import Keys, MaskPayload, Progress, Subtask

    spec = RunSpec(map_name=rooms, robots=2, compute_time="ignored")
    run = TeamRun(spec, make_arena(spec))
    robot = run.robots[0]
    roi = MaskPayload.from_mask(np.ones(run.arena.truth.shape, dtype=bool))

    def subtask(sid: int) -> Subtask:
        return Subtask(robot=robot, subtask_id=sid, plan_id=sid, t=0.0, roi=roi,
                       guide_path=[], expected_workload_m=10.0, regions=1)  # fmt: skip

    def done(sid: int, seq: int) -> Progress:
        return Progress(robot=robot, seq=seq, t=0.0, subtask_id=sid, state="done",
                        explored_workload_m=0.0, remaining_workload_m=0.0,
                        expected_workload_m=10.0)  # fmt: skip

    run._deliver(Keys.subtask(robot), subtask(1))
    run._deliver(Keys.subtask(robot), subtask(2))  # replaces 1 before it was done
    run._deliver(Keys.subtask(robot), subtask(2))  # a repeat changes nothing
    run._deliver(Keys.progress(robot), done(1, 1))  # a report on the old one: nothing
    assert run.subtasks_cut == 1 and run.subtask_cost_ratios == []
    run._deliver(Keys.progress(robot), done(2, 2))
    run._deliver(Keys.progress(robot), done(2, 3))  # done reports repeat: counted once
    assert run.subtask_cost_ratios == [0.0], "it drove nothing of its predicted 10 m"


def _center_state(core: CenterCore) -> tuple[object, ...]:
    return (
        list(core.pending),
        dict(core.trigger_counts),
        core._next_status_t,
        core._next_map_t,
        core._map_dirty,
        core._stale_checked,
        tuple(v.sent_t for v in core.views.values()),
    )


def _client_state(core: ClientCore) -> tuple[object, ...]:
    g = core.goal
    return (
        core.state,
        core.need_plan,
        core._periodic,
        core.autonomous,
        core._idle_since,
        core._next_progress_t,
        core.progress_seq,
        None if g is None else (g.goal_id, g.sent_t, g.checked_t),
    )


@pytest.mark.parametrize("method", ["rgx", "ctr"])
def test_a_tick_before_the_cores_deadline_does_nothing(
    rooms: str, method: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The live runner ticks a core only once its ``next_deadline`` has come, and the
    benchmark the same way: here every core is ticked at every step instead, and each
    tick before the deadline must send nothing and change nothing. The run must then
    give the same record as one ticked by deadline. rgx runs with its periodic and stale
    replans on, so that their deadlines are tested too."""
    import rgx.evaluation.simrun as simrun

    def settings(run: TeamRun) -> TeamRun:
        run.center.settings = run.center.settings.model_copy(
            update={"periodic_replan_s": 4.0, "replan_work_share": 0.25}
        )
        return run

    spec = RunSpec(method=method, map_name=rooms, robots=2, compute_time="ignored")
    arena = make_arena(spec)
    gated = settings(TeamRun(spec, arena)).run().record
    early = Counter[str]()

    def every_step(core: NodeCore, now: float) -> list[tuple[str, Message]]:
        deadline = core.next_deadline()
        state = _center_state if isinstance(core, CenterCore) else _client_state
        before = state(core)  # type: ignore[arg-type]
        out = core.tick(now)
        if deadline is not None and now < deadline:
            early[type(core).__name__] += 1
            assert out == [], f"{type(core).__name__} sent {out} at {now} before {deadline}"
            assert state(core) == before, f"{type(core).__name__} changed at {now}"  # type: ignore[arg-type]
        return out

    monkeypatch.setattr(simrun, "tick_if_due", every_step)
    ticked = settings(TeamRun(spec, arena)).run().record
    assert early["CenterCore"] >= 5 and early["ClientCore"] >= 5, early  # the check ran
    assert ticked.outcome == gated.outcome == "complete"
    assert (ticked.aet_s, ticked.adt_m, ticked.curve) == (gated.aet_s, gated.adt_m, gated.curve)
    assert ticked.plans_by_trigger == gated.plans_by_trigger
    if method == "rgx":
        assert {"periodic", "stale"} & set(gated.plans_by_trigger)


def test_given_start_poses_place_the_team(rooms: str) -> None:
    arena = make_arena(RunSpec(map_name=rooms, robots=3, starts=((8.0, 2.5, 1.0),)))
    assert list(arena.starts) == ["r1", "r2", "r3"]
    assert arena.starts["r1"] == (8.0, 2.5, 1.0)
    assert all(x > 6.2 for x, _, _ in arena.starts.values())  # beside r1, in its room


@pytest.mark.parametrize("method", ["rgx", "ctr", "mtsp", "gre"])
def test_rgx_s_center_routes_until_its_search_stalls_and_the_others_keep_their_budget(
    rooms: str, method: str
) -> None:
    spec = RunSpec(method=method, map_name=rooms, robots=2, compute_time="ignored")
    run = TeamRun(spec, make_arena(spec))
    center = run.center.settings.planner()
    if method == "rgx":
        assert (center.solver_stall_solutions, center.solver_solution_limit) == (20, None)
    else:
        assert (center.solver_stall_solutions, center.solver_solution_limit) == (None, 50)
    for client in (c.settings.planner() for c in run.clients.values()):
        assert (client.solver_stall_solutions, client.solver_solution_limit) == (None, 50)
    old = RunSpec(method=method, map_name=rooms, robots=2, solver_stall_solutions=None)
    s = TeamRun(old, make_arena(old)).center.settings.planner()
    assert (s.solver_stall_solutions, s.solver_solution_limit) == (None, 50)


@pytest.mark.slow
def test_a_fleet_of_16_explores_a_large_map_to_the_goal_in_the_benchmark_mode() -> None:
    """16 robots explore the 200 x 200 m warehouse until the team knows the coverage goal.

    The map is the built-in warehouse at 0.2 m cells (its 0.1 m cells max-pooled by 2:
    1M cells, 3 m aisles and 2.4 m doors still open to a 0.3 m robot). At 0.1 m a whole
    run takes about 6 minutes of one core, the benchmark's business (``rgx bench --maps
    warehouse --robots 16``); this one takes about 2.5. The team is placed, the center plans
    for all of them, every robot drives and adds to the map, and the run ends complete,
    plan time ignored (a function of the seed, whatever the machine's load).
    """
    truth, poses = resolve_map("warehouse")
    coarse = resample(truth, 0.5)
    assert coarse.shape == (1000, 1000) and coarse.resolution == pytest.approx(0.2)
    with given_map("warehouse", coarse, poses):
        spec = RunSpec(
            method="rgx", map_name="warehouse", robots=16, seed=0, compute_time="ignored"
        )
        result = TeamRun(spec, make_arena(spec), plan_fn=run_plan).run()
    rec = result.record
    assert rec.outcome == "complete", rec.reason
    assert rec.aet_s is not None and rec.lower_bound_s < rec.aet_s < spec.time_cap_s
    assert rec.coverage >= spec.coverage_goal
    assert rec.center_plans >= 16 and rec.subtasks_sent >= 16
    for robot, path in result.trajectories.items():
        xy = np.asarray([p[1:3] for p in path], dtype=float)
        assert np.linalg.norm(np.diff(xy, axis=0), axis=1).sum() > 20.0, robot
    curve = [share for _, share in rec.curve]
    assert curve == sorted(curve) and curve[0] < 0.1 and curve[-1] >= spec.coverage_goal
    # Each robot's own sensing (not the team's merged map) covers more than its start.
    start_disc_cells = np.pi * 6.0**2 / 0.2**2
    assert all(k.sum() > 4 * start_disc_cells for k in result.known_by_robot)
