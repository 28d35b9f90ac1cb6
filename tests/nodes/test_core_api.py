"""The one core API (rgx.node.serving.NodeCore): ``handle`` with the node's own checks,
state tables that refuse moves they do not hold, ``next_deadline``, and the generic
runner that serves a core without polling."""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest

from rgx.center import TRANSITIONS as CENTER_TRANSITIONS
from rgx.center import CenterCore, CenterSettings
from rgx.client import TRANSITIONS as CLIENT_TRANSITIONS
from rgx.client import ClientCore, ClientSettings
from rgx.node.planjob import PlanOutcome, PlanRequest
from rgx.node.serving import Input, Liveliness, serve_core
from rgx.node.states import StateError, next_state
from rgx.protocol import (
    GLOBAL,
    Clock,
    Command,
    DropCounter,
    Keys,
    NavGoal,
    Progress,
    encode,
)
from rgx.transport.bus import InMemoryHub

from .helpers import map_msg, open_room, pose, progress


def test_a_state_table_refuses_a_move_it_does_not_hold():
    assert next_state(CENTER_TRANSITIONS, "waiting", "start") == "exploring"
    with pytest.raises(StateError, match="'complete' is not allowed in state 'waiting'"):
        next_state(CENTER_TRANSITIONS, "waiting", "complete")
    with pytest.raises(StateError):
        next_state(CENTER_TRANSITIONS, "complete", "start")
    assert next_state(CLIENT_TRANSITIONS, "done", "autonomous") == "exploring"
    with pytest.raises(StateError):
        next_state(CLIENT_TRANSITIONS, "exploring", "autonomous")
    with pytest.raises(StateError):
        next_state(CLIENT_TRANSITIONS, "idle", "target known")


def test_every_state_change_of_a_core_goes_through_its_table():
    core = CenterCore(CenterSettings(), ["r1"])
    core.handle(Keys.CMD, Command(kind="start"), 0.0)
    assert core.state == "exploring"
    core.state = "complete"
    core.handle(Keys.CMD, Command(kind="start"), 1.0)  # ignored once complete
    assert core.state == "complete"
    core.handle(Keys.CMD, Command(kind="stop"), 2.0)
    assert core.state == "stopped" and core.finished


def test_the_center_handles_only_what_its_team_sends():
    core = CenterCore(CenterSettings(), ["r1", "r2"])
    room = open_room()
    core.handle(Keys.maps("r1"), map_msg("r1", room), 0.0)
    assert core.merged is not None
    core.handle(Keys.maps("r9"), map_msg("r9", room), 0.0)  # not a team robot
    core.handle(Keys.MAPS_GLOBAL, map_msg(GLOBAL, room), 0.0)  # our own, back: no count
    core.handle(Keys.pose("r1"), pose("r1", 1.0, 1.0), 0.0)
    core.handle(Keys.pose("r2"), pose("r2", 1e6, 1.0), 0.0)  # off the map
    core.handle(Keys.progress("r7"), progress("r7", 0, 1), 0.0)
    core.handle(Keys.nav_goal("r1"), NavGoal(robot="r1", goal_id=1, t=0.0, path=[(1.0, 1.0)]), 0.0)
    assert core.views["r1"].pose is not None and core.views["r2"].pose is None
    assert core.drops.counts == {
        "maps: not a team robot's key": 1,
        "pose: pose outside the map": 1,
        "progress: not a team robot's key": 1,
        "nav: not an input of the center": 1,
    }
    out = core.handle(Keys.alive("client", "r2"), Liveliness(alive=False), 0.5)
    assert [k for k, _ in out] == [Keys.STATUS]  # who takes part, at once
    assert core.handle(Keys.alive("client", "r5"), Liveliness(alive=True), 0.5) == []
    assert core.drops.counts["alive: liveliness token of a robot not in the team"] == 1


def test_the_client_handles_its_inputs_and_stops_on_command():
    core = ClientCore(ClientSettings(robot="r1"))
    core.handle(Keys.MAPS_GLOBAL, map_msg(GLOBAL, open_room()), 0.0)
    core.handle(Keys.pose("r1"), pose("r1", 1e6, 1.0), 0.0)  # off the map
    assert core.pose is None
    core.handle(Keys.pose("r1"), pose("r1", 1.0, 1.0), 0.0)
    assert core.pose is not None
    goal = NavGoal(robot="r2", goal_id=1, t=0.0, path=[(2.0, 1.0), (3.0, 1.5)])
    core.handle(Keys.nav_goal("r2"), goal, 0.0)
    assert core.others_goals["r2"].tolist() == [3.0, 1.5]
    core.handle(Keys.progress("r1"), progress("r1", 0, 1), 0.0)  # not a client's input
    assert core.drops.counts == {
        "pose: pose outside the map": 1,
        "progress: not an input of client r1": 1,
    }
    core.handle(Keys.CMD, Command(kind="start"), 0.0)
    assert core.started and not core.finished
    core.handle(Keys.CMD, Command(kind="stop"), 0.0)
    assert core.finished


def test_a_client_without_its_center_asks_for_a_tick_at_once():
    core = ClientCore(ClientSettings(robot="r1", autonomous_retry_s=5.0))
    core.handle(Keys.MAPS_GLOBAL, map_msg(GLOBAL, open_room()), 0.0)
    core.handle(Keys.pose("r1"), pose("r1", 1.0, 1.0), 0.0)
    assert core.next_deadline() == pytest.approx(0.0, abs=1e-6)  # its first report
    core.tick(0.0)
    assert core.next_deadline() > 0.0
    core.track_center()  # the center's token is gone...
    core.handle(Keys.CMD, Command(kind="start"), 0.1)  # ...after the start
    assert core.next_deadline() == -math.inf
    out = core.tick(0.1)
    assert core.autonomous and core.state == "exploring"
    assert any(isinstance(m, Progress) for _, m in out)


class _Ticker:
    """A core that wants a tick every 1 simulated second and counts its calls."""

    def __init__(self) -> None:
        self.drops = DropCounter()
        self.ticks: list[float] = []
        self.handled: list[str] = []
        self._next = 1.0
        self.finished = False
        self.looks = 0
        """Calls of next_deadline: one per turn of the runner's loop."""
        self.looked = asyncio.Event()

    def handle(self, key, msg, now):
        self.handled.append(key)
        if isinstance(msg, Command) and msg.kind == "stop":
            self.finished = True
        return []

    def next_deadline(self) -> float:
        self.looks += 1
        self.looked.set()
        return self._next

    def tick(self, now: float):
        self.ticks.append(now)
        self._next = now + 1.0
        return []

    def plan_request(self, now: float) -> PlanRequest | None:
        return None

    def on_plan_done(self, outcome: PlanOutcome, now: float):
        return []

    def on_plan_failed(self, plan_id: int, error: str, now: float) -> None:
        pass


@pytest.mark.asyncio
async def test_the_runner_ticks_on_the_deadline_and_never_polls():
    hub = InMemoryHub()
    node_bus, test_bus = hub.bus(), hub.bus()
    core = _Ticker()
    stop = asyncio.Event()
    task = asyncio.create_task(
        serve_core(
            core,  # type: ignore[arg-type]
            node_bus,
            inputs=(Input(Keys.CMD),),
            stop=stop,
            executor=None,
            plan_fn=lambda r: None,  # type: ignore[arg-type,return-value]
        )
    )
    await asyncio.sleep(0.3)  # no input at all: one look at the start, then nothing
    assert core.ticks == [] and core.handled == [] and core.looks == 1

    async def clock(t: float) -> None:
        core.looked.clear()
        test_bus.publish(Keys.CLOCK, encode(Clock(t=t, speed=1.0)))
        async with asyncio.timeout(10):
            await core.looked.wait()  # the loop has taken it

    for t in (0.5, 1.0, 1.5, 2.2, 2.4, 3.3):
        await clock(t)
    assert core.ticks == [1.0, 2.2, 3.3]  # only once the deadline had come
    test_bus.publish(Keys.CMD, b"garbage")
    test_bus.publish(Keys.CMD, encode(Command(kind="stop")))
    async with asyncio.timeout(5):
        await task  # the core finished: the runner ends by itself
    assert core.handled == [Keys.CMD] and core.drops.total == 1


@pytest.mark.asyncio
async def test_an_input_open_only_while_the_core_wants_it_takes_nothing_before_then_whole_maps():
    # A live client received every teammate's map (30 messages a second with 16 robots)
    # though it reads them only without a center: such an input subscribes only while
    # the core wants it, and a map then comes whole, from its sender's snapshot.
    from rgx.protocol import MapUpdate
    from rgx.transport.maplink import MapLink

    hub = InMemoryHub()
    node_bus, sender_bus, test_bus = hub.bus(), hub.bus(), hub.bus()
    core = _Ticker()
    core.wants_maps = False
    maps: list[MapUpdate] = []
    got_map = asyncio.Event()

    def handle(key, msg, now):
        if isinstance(msg, MapUpdate):
            maps.append(msg)
            got_map.set()
        elif isinstance(msg, Command) and msg.kind == "replan":
            core.wants_maps = True  # stands for: the center is gone
        return _Ticker.handle(core, key, msg, now)

    core.handle = handle
    stop = asyncio.Event()
    task = asyncio.create_task(
        serve_core(
            core,  # type: ignore[arg-type]
            node_bus,
            inputs=(Input(Keys.CMD), Input(Keys.MAPS_ALL, open_while=lambda: core.wants_maps)),
            stop=stop,
            executor=None,
            plan_fn=lambda r: None,  # type: ignore[arg-type,return-value]
        )
    )
    sender = MapLink(sender_bus, DropCounter(), lambda key, update: None)
    room = open_room()

    def send(seq: int, free_rows: int) -> None:
        data = room.data.copy()
        data[:free_rows][data[:free_rows] == -1] = 0
        grid = room.with_data(data)
        out = sender.outgoing(map_msg("r2", grid, seq=seq))
        sender_bus.publish(Keys.maps("r2"), encode(out))

    async def until(cond) -> None:
        async with asyncio.timeout(10):
            while not cond():  # noqa: ASYNC110 (the bus's own state, no event to wait on)
                await asyncio.sleep(0.01)

    await asyncio.sleep(0.05)
    for seq in range(1, 4):
        send(seq, 2 * seq)
    await asyncio.sleep(0.1)
    assert maps == [] and not any(e == Keys.MAPS_ALL for e, _ in node_bus._subs), "not taken"
    test_bus.publish(Keys.CMD, encode(Command(kind="replan")))
    await until(lambda: any(e == Keys.MAPS_ALL for e, _ in node_bus._subs))
    send(4, 10)  # the first map it sees shows the gap: it asks for the whole map
    async with asyncio.timeout(10):
        await got_map.wait()
    latest = maps[-1].grid.to_grid()
    want = room.data.copy()
    want[:10][want[:10] == -1] = 0
    np.testing.assert_array_equal(latest.data, want)
    core.wants_maps = False
    test_bus.publish(Keys.CMD, encode(Command(kind="stop")))
    async with asyncio.timeout(5):
        await task
    assert not any(e == Keys.MAPS_ALL for e, _ in node_bus._subs), "closed at the end"
    await sender.aclose()
