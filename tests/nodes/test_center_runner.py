"""The center's runner on the in-memory bus: triggers in, subtasks out, garbage dropped."""

from __future__ import annotations

import asyncio
from collections.abc import Callable

import pytest

from rgx.center import CenterCore, CenterSettings, run_center
from rgx.node.planjob import PlanOutcome, PlanRequest
from rgx.protocol import Command, Keys, Subtask, decode, encode
from rgx.transport.bus import InMemoryHub, Subscription

from .helpers import fake_outcome, map_tiles, open_room, pose, progress


async def next_subtasks(sub: Subscription, n: int) -> list[Subtask]:
    out = []
    async with asyncio.timeout(10):
        while len(out) < n:
            s = await sub.get()
            assert s is not None
            out.append(decode(s.payload, Subtask))
    return out


@pytest.mark.asyncio
async def test_center_runner_replans_on_each_trigger_only():
    hub = InMemoryHub()
    center_bus, test_bus = hub.bus(), hub.bus()
    core = CenterCore(
        CenterSettings(min_replan_interval_s=0.0, abnormal_threshold_m=5.0), ["r1", "r2"]
    )
    plans: list[int] = []

    def plan_fn(req: PlanRequest) -> PlanOutcome:
        plans.append(req.plan_id)
        return fake_outcome(req, [1, 1])

    drops = core.drops
    stop = asyncio.Event()
    subtasks = test_bus.subscribe(Keys.SUBTASK_ALL, policy="fifo", depth=64)
    live = test_bus.watch_liveliness(Keys.alive("center"))
    async with asyncio.TaskGroup() as tg:
        tg.create_task(run_center(center_bus, core, stop=stop, plan_fn=plan_fn))
        async with asyncio.timeout(5):
            assert (await live.get()) is not None  # the center's token: its subscriptions exist
        for robot in ("r1", "r2"):  # the clients are up: both robots take part
            test_bus.declare_liveliness(Keys.alive("client", robot))
        pub = test_bus.publish
        pub(Keys.maps("r1"), encode(map_tiles("r1", open_room())))
        pub(Keys.maps("r2"), encode(map_tiles("r2", open_room())))
        pub(Keys.pose("r1"), encode(pose("r1", 1.0, 1.0)))
        pub(Keys.pose("r2"), encode(pose("r2", 2.0, 1.0)))
        pub(Keys.CMD, encode(Command(kind="start", issued_by="test")))
        first = await next_subtasks(subtasks, 2)
        assert {s.robot for s in first} == {"r1", "r2"} and plans == [1]
        # Garbage and stale reports: nothing happens (but the garbage is counted).
        pub(Keys.progress("r1"), b"\x93\x01\x02")
        pub(Keys.progress("r1"), encode(progress("r2", first[0].subtask_id, seq=1, state="done")))
        pub(Keys.progress("r1"), encode(progress("r1", 0, seq=2, state="done")))
        # Abnormal progress on r2's current subtask: one replan.
        sid = next(s.subtask_id for s in first if s.robot == "r2")
        pub(
            Keys.progress("r2"),
            encode(progress("r2", sid, seq=3, explored=9, remaining=7, expected=10)),
        )
        second = await next_subtasks(subtasks, 2)
        assert plans == [1, 2]
        assert min(s.subtask_id for s in second) > max(s.subtask_id for s in first)
        stop.set()
    assert drops.total >= 2  # the bad bytes and the key/robot mismatch are both dropped
    assert [r for _, r in core.triggers] == [
        "start",
        "r2 abnormal progress (+6.0 m over 10.0 m expected)",
    ]
    await center_bus.aclose()
    await test_bus.aclose()


async def until(condition: Callable[[], bool], within_s: float = 5.0) -> None:
    """Poll ``condition`` (the core is fed on the loop) until it holds."""
    async with asyncio.timeout(within_s):
        while not condition():  # noqa: ASYNC110 (the core has no event to wait on)
            await asyncio.sleep(0.01)


@pytest.mark.asyncio
async def test_poses_off_the_map_are_dropped():
    hub = InMemoryHub()
    center_bus, test_bus = hub.bus(), hub.bus()
    core = CenterCore(CenterSettings(), ["r1"])
    drops = core.drops
    stop = asyncio.Event()
    live = test_bus.watch_liveliness(Keys.alive("center"))
    async with asyncio.TaskGroup() as tg:
        tg.create_task(run_center(center_bus, core, stop=stop))
        async with asyncio.timeout(5):
            assert (await live.get()) is not None
        test_bus.publish(Keys.maps("r1"), encode(map_tiles("r1", open_room())))
        await until(lambda: core.merged is not None)
        for x in (1e300, -0.5, 6.0):  # the room is 6 m x 4 m from the origin
            test_bus.publish(Keys.pose("r1"), encode(pose("r1", x, 1.0)))
        test_bus.publish(Keys.pose("r1"), encode(pose("r1", 5.5, 3.5, seq=9)))
        await until(lambda: core.views["r1"].pose is not None)
        stop.set()
    assert drops.counts == {"pose: pose outside the map": 3}
    assert core.views["r1"].pose is not None and core.views["r1"].pose.x == 5.5
    await center_bus.aclose()
    await test_bus.aclose()
