"""run_sim over the in-memory bus: what it publishes, goals in, garbage dropped, stopping."""

import asyncio
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
import pytest

from rgx.algo.grid import grid_from_strings
from rgx.protocol import (
    Clock,
    Command,
    MapTiles,
    Message,
    NavGoal,
    NavResult,
    Pose,
    decode,
    encode,
)
from rgx.protocol import Keys as K
from rgx.sim_world import SimSettings, SimStats, WorldSim, run_sim
from rgx.transport.bus import InMemoryBus, InMemoryHub, Subscription
from rgx.transport.tiles import TileReceiver

M = TypeVar("M", bound=Message)

WAIT_S = 5.0
"""Longest any test waits for one message [real s]; a healthy run needs milliseconds."""

ROOM = [
    "####################",
    "#..................#",
    "#..................#",
    "#..................#",
    "#..................#",
    "#..................#",
    "#..................#",
    "#..................#",
    "####################",
]
START = (0.6, 0.6, 0.0)
TARGET = (4.4, 1.6)

FAST = SimSettings(
    sensor_range_m=8.0,
    time_scale=50.0,
    tick_hz=200.0,
    pose_hz=100.0,
    map_hz=50.0,
    clock_hz=100.0,
)


def room_sim(settings: SimSettings = FAST) -> WorldSim:
    return WorldSim(grid_from_strings(ROOM, 0.25), {"r1": START, "r2": (0.6, 1.6, 0.0)}, settings)


@dataclass
class Running:
    """A simulator running on ``hub``, with a bus of its own for the test."""

    bus: InMemoryBus
    stop: asyncio.Event
    task: asyncio.Task[SimStats]


@asynccontextmanager
async def running_sim(
    subscribe: Callable[[InMemoryBus], None] = lambda bus: None,
    settings: SimSettings = FAST,
    clock: Callable[[], float] | None = None,
) -> AsyncIterator[Running]:
    """Start run_sim in a task group; on exit stop it (if the test has not) and wait for it.

    ``subscribe`` runs before the simulator starts, so the test sees the first messages.
    """
    hub = InMemoryHub()
    mine, theirs = hub.bus(), hub.bus()
    subscribe(mine)
    alive = mine.watch_liveliness(K.alive("sim"))
    stop = asyncio.Event()
    kwargs = {} if clock is None else {"clock": clock}
    try:
        async with asyncio.timeout(WAIT_S * 4), asyncio.TaskGroup() as tg:
            task = tg.create_task(
                run_sim(theirs, room_sim(settings), settings, stop=stop, **kwargs)
            )
            try:
                # The sim's liveliness token means its subscriptions are in place.
                token = await alive.get(wait_s=WAIT_S)
                assert token is not None and token.payload == b"1", "the sim never came up"
                yield Running(mine, stop, task)
            finally:
                stop.set()
    finally:
        await mine.aclose()
        await theirs.aclose()


async def next_message(sub: Subscription, kind: type[M]) -> tuple[str, M]:
    sample = await sub.get(wait_s=WAIT_S)
    assert sample is not None, f"no {kind.__name__} within {WAIT_S} s"
    return sample.key, decode(sample.payload, kind)


async def wait_for_result(sub: Subscription) -> NavResult:
    return (await next_message(sub, NavResult))[1]


def only_this_task_left() -> bool:
    return asyncio.all_tasks() == {asyncio.current_task()}


@pytest.mark.asyncio
async def test_publishes_clock_poses_and_maps_from_the_start():
    subs: dict[str, Subscription] = {}

    def subscribe(bus: InMemoryBus) -> None:
        subs["clock"] = bus.subscribe(K.CLOCK, policy="fifo", depth=1000)
        subs["pose"] = bus.subscribe(K.POSE_ALL, policy="fifo", depth=1000)
        subs["maps"] = bus.subscribe(K.MAPS_ALL, policy="fifo", depth=1000)

    async with running_sim(subscribe) as sim:
        _, clock = await next_message(subs["clock"], Clock)
        assert clock.t == 0.0 and clock.speed == FAST.time_scale and clock.running
        poses = dict([await next_message(subs["pose"], Pose) for _ in range(2)])
        assert set(poses) == {K.pose("r1"), K.pose("r2")}
        r1 = poses[K.pose("r1")]
        assert (r1.robot, r1.x, r1.y, r1.seq, r1.goal_id) == ("r1", 0.6, 0.6, 0, -1)
        maps = dict([await next_message(subs["maps"], MapTiles) for _ in range(2)])
        m1 = maps[K.maps("r1")]
        assert m1.source == "r1" and m1.seq == 1 and not m1.full  # a stream's first tiles
        receiver = TileReceiver()
        receiver.apply(m1)
        grid = receiver.grid()
        assert receiver.complete and grid is not None
        assert grid.shape == (9, 20) and grid.free.sum() > 100, "the first scan is in it"
        # Time goes on: a later clock is ahead of the first.
        later = clock
        while later.t < 1.0:
            _, later = await next_message(subs["clock"], Clock)
    stats = sim.task.result()
    assert stats.stopped_by == "event"
    assert stats.ticks > 0 and stats.sim_time_s >= 1.0
    assert min(stats.published[k] for k in ("clock", "pose", "maps")) > 0
    assert stats.dropped == {}
    assert only_this_task_left()


@pytest.mark.asyncio
async def test_a_goal_on_the_bus_is_reached():
    subs: dict[str, Subscription] = {}

    def subscribe(bus: InMemoryBus) -> None:
        subs["result"] = bus.subscribe(K.NAV_RESULT_ALL, policy="fifo")
        subs["pose"] = bus.subscribe(K.pose("r1"), policy="latest", depth=1)

    async with running_sim(subscribe) as sim:
        goal = NavGoal(robot="r1", goal_id=4, t=0.0, path=[TARGET])
        sim.bus.publish(K.nav_goal("r1"), encode(goal))
        result = await wait_for_result(subs["result"])
        assert (result.robot, result.goal_id, result.status) == ("r1", 4, "reached")
        await subs["pose"].get(wait_s=WAIT_S)  # drop the pose that may predate the result
        _, pose = await next_message(subs["pose"], Pose)
        assert (pose.x, pose.y) == pytest.approx(TARGET)
        assert pose.odometry_m == pytest.approx(((4.4 - 0.6) ** 2 + 1.0) ** 0.5)
    stats = sim.task.result()
    assert stats.goals["accepted"] == 1 and stats.published["nav_result"] == 1
    assert stats.max_plan_ms > 0.0


@pytest.mark.asyncio
async def test_garbage_is_counted_and_the_sim_keeps_running():
    subs: dict[str, Subscription] = {}

    def subscribe(bus: InMemoryBus) -> None:
        subs["result"] = bus.subscribe(K.NAV_RESULT_ALL, policy="fifo")

    async with running_sim(subscribe) as sim:
        bus = sim.bus
        bus.publish(K.nav_goal("r1"), b"\x00\xffnot msgpack at all")
        bus.publish(K.nav_goal("r1"), encode(Clock(t=1.0, speed=1.0)))  # wrong type
        bus.publish(K.nav_goal("zz"), encode(NavGoal(robot="zz", goal_id=1, t=0.0, path=[TARGET])))
        bus.publish(K.nav_goal("r2"), encode(NavGoal(robot="r1", goal_id=2, t=0.0, path=[TARGET])))
        bus.publish(K.CMD, b"\x93\x01\x02")  # garbage command
        bus.publish(K.nav_goal("r2"), encode(NavGoal(robot="r2", goal_id=3, t=0.0, path=[TARGET])))
        result = await wait_for_result(subs["result"])
        assert (result.robot, result.goal_id, result.status) == ("r2", 3, "reached")
        assert not sim.task.done()
        bus.publish(K.CMD, encode(Command(kind="stop", issued_by="test")))
        async with asyncio.timeout(WAIT_S):
            stats = await sim.task
    assert stats.stopped_by == "command"
    assert sum(stats.dropped.values()) == 5
    assert stats.goals == {"accepted": 1, "unreachable": 0, "unknown_robot": 1, "stale": 0}
    assert only_this_task_left()


@pytest.mark.asyncio
async def test_an_unreachable_goal_is_reported_at_once():
    subs: dict[str, Subscription] = {}

    def subscribe(bus: InMemoryBus) -> None:
        subs["result"] = bus.subscribe(K.nav_result("r1"), policy="fifo")

    async with running_sim(subscribe) as sim:
        far = NavGoal(robot="r1", goal_id=9, t=0.0, path=[(40.0, 40.0)])
        sim.bus.publish(K.nav_goal("r1"), encode(far))
        result = await wait_for_result(subs["result"])
        assert (result.goal_id, result.status) == (9, "unreachable")


@pytest.mark.asyncio
async def test_simulated_time_follows_the_injected_clock_and_is_capped():
    ticks = 0.0

    def fake_clock() -> float:  # 10 real seconds pass between two ticks
        nonlocal ticks
        ticks += 10.0
        return ticks

    subs: dict[str, Subscription] = {}

    def subscribe(bus: InMemoryBus) -> None:
        subs["clock"] = bus.subscribe(K.CLOCK, policy="fifo", depth=1000)

    settings = FAST.model_copy(update={"time_scale": 2.0, "max_step_s": 0.25})
    async with running_sim(subscribe, settings, fake_clock) as sim:
        for _ in range(5):
            await next_message(subs["clock"], Clock)
    stats = sim.task.result()
    # Every tick was capped at max_step_s, however much (fake) real time passed.
    assert stats.sim_time_s == pytest.approx(0.25 * stats.ticks)
    last = None
    while (sample := subs["clock"].get_nowait()) is not None:
        last = decode(sample.payload, Clock)
    assert last is not None and not last.running, "the last clock says the sim stopped"
    assert last.t == pytest.approx(stats.sim_time_s)


@pytest.mark.asyncio
async def test_publishing_rates_follow_the_injected_clock():
    now = 0.0

    def fake_clock() -> float:  # 50 ms of real time per tick, whatever the loop does
        nonlocal now
        now += 0.05
        return now

    subs: dict[str, Subscription] = {}

    def subscribe(bus: InMemoryBus) -> None:
        subs["clock"] = bus.subscribe(K.CLOCK, policy="fifo", depth=1000)

    settings = SimSettings(
        time_scale=1.0, tick_hz=500.0, clock_hz=10.0, pose_hz=5.0, map_hz=2.0, sensor_range_m=4.0
    )
    async with running_sim(subscribe, settings, fake_clock) as sim:
        for _ in range(21):
            await next_message(subs["clock"], Clock)
    stats = sim.task.result()
    n = stats.ticks  # 0.05 s each
    assert stats.sim_time_s == pytest.approx(0.05 * n)
    robots = 2
    # Right at the start, then every 2, 4 and 10 ticks; the final "stopped" clock on top.
    assert stats.published["clock"] - 1 == pytest.approx(1 + n // 2, abs=1)
    assert stats.published["pose"] / robots == pytest.approx(1 + n // 4, abs=1)
    assert stats.published["maps"] / robots == pytest.approx(1 + n // 10, abs=1)


@pytest.mark.asyncio
async def test_a_late_node_gets_every_robots_whole_map_by_asking():
    """Nothing is sent again for a node that comes late (a restarted center): it asks the
    simulator's queryable for each map and gets every tile held (the map period here is
    0.01 Hz, i.e. no update within the test)."""
    subs: dict[str, Subscription] = {}

    def subscribe(bus: InMemoryBus) -> None:
        subs["maps"] = bus.subscribe(K.MAPS_ALL, policy="fifo", depth=1000)

    rare = FAST.model_copy(update={"map_hz": 0.01})
    async with running_sim(subscribe, settings=rare) as sim:
        first = dict([await next_message(subs["maps"], MapTiles) for _ in range(2)])
        assert set(first) == {K.maps("r1"), K.maps("r2")}, "the initial maps"
        sim.bus.declare_liveliness(K.alive("center"))
        assert await subs["maps"].get(wait_s=0.3) is None, "nothing is sent again"
        for robot in ("r1", "r2"):
            (reply,) = await sim.bus.query(K.maps(robot))
            snap = decode(reply.payload, MapTiles)
            assert snap.full and snap.source == robot and snap.seq == 1
            late, direct = TileReceiver(), TileReceiver()
            late.apply(snap)
            direct.apply(first[K.maps(robot)])
            assert late.complete
            np.testing.assert_array_equal(late.grid().data, direct.grid().data)
        assert await sim.bus.query(K.maps("r9")) == []
