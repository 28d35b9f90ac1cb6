"""A whole team over a bus that loses, repeats and reorders messages still completes.

Every node publishes through :class:`LossyBus`: a share of its messages is dropped, some
are delivered twice, and some late (after newer ones). Lost subtasks and goals are sent
again, stale messages are ignored, and maps are whole maps, so a lost one is made good by
the next."""

from __future__ import annotations

import asyncio
import logging
import random
from dataclasses import dataclass, field

import numpy as np
import pytest

from rgx.algo.bounds import observable_mask
from rgx.center import CenterCore, CenterSettings, run_center
from rgx.client import ClientCore, ClientSettings, run_client
from rgx.maps import builtin_map
from rgx.protocol import CenterStatus, Keys, decode
from rgx.sim_world import SimSettings, WorldSim, run_sim
from rgx.transport.bus import Answer, InMemoryBus, InMemoryHub, QueuePolicy, Sample, Subscription

from .helpers import start_when_up

pytestmark = pytest.mark.slow


@dataclass(eq=False)
class LossyBus:
    """An :class:`InMemoryBus` whose published messages are lost, repeated or delayed."""

    inner: InMemoryBus
    rng: random.Random
    loss: float = 0.2
    repeat: float = 0.1
    late: float = 0.2
    late_s: float = 0.3
    counts: dict[str, int] = field(default_factory=lambda: {"lost": 0, "repeated": 0, "late": 0})

    def publish(self, key: str, payload: bytes) -> None:
        if key == Keys.CMD:  # the test's own start and stop commands
            self.inner.publish(key, payload)
            return
        u = self.rng.random()
        if u < self.loss:
            self.counts["lost"] += 1
            return
        if u < self.loss + self.late:
            self.counts["late"] += 1
            delay = self.rng.uniform(0.05, self.late_s)
            asyncio.get_running_loop().call_later(delay, self.inner.publish, key, payload)
            return
        self.inner.publish(key, payload)
        if self.rng.random() < self.repeat:
            self.counts["repeated"] += 1
            self.inner.publish(key, payload)

    def subscribe(
        self, key_expr: str, *, policy: QueuePolicy = "fifo", depth: int = 64
    ) -> Subscription:
        return self.inner.subscribe(key_expr, policy=policy, depth=depth)

    def declare_liveliness(self, key: str) -> None:
        self.inner.declare_liveliness(key)

    def declare_queryable(self, key_expr: str, answer: Answer) -> None:
        self.inner.declare_queryable(key_expr, answer)

    async def query(self, key: str, *, timeout_s: float = 2.0) -> list[Sample]:
        if self.rng.random() < self.loss:  # the question or its answer is lost
            self.counts["lost"] += 1
            return []
        return await self.inner.query(key, timeout_s=timeout_s)

    def watch_liveliness(self, key_expr: str, *, depth: int = 256) -> Subscription:
        return self.inner.watch_liveliness(key_expr, depth=depth)

    async def aclose(self) -> None:
        await self.inner.aclose()


@pytest.mark.asyncio
async def test_a_team_on_a_lossy_reordering_bus_completes_the_map(caplog):
    caplog.set_level(logging.INFO)
    m = builtin_map("empty")
    robots = ["r1", "r2"]
    starts = dict(zip(robots, m.start_poses, strict=False))
    sim_settings = SimSettings(time_scale=20.0)
    sim = WorldSim(m.grid, starts, sim_settings)
    hub = InMemoryHub()
    rng = random.Random(0)
    center = CenterCore(CenterSettings(solver_time_limit_ms=50), robots)
    clients = [ClientCore(ClientSettings(robot=r, solver_time_limit_ms=20)) for r in robots]
    buses = [LossyBus(hub.bus(), rng) for _ in range(2 + len(robots))]
    stop = asyncio.Event()
    control = hub.bus()
    status = control.subscribe(Keys.STATUS, policy="latest", depth=1)
    final: CenterStatus | None = None
    async with asyncio.timeout(150):
        async with asyncio.TaskGroup() as tg:
            tg.create_task(run_sim(buses[0], sim, sim_settings, stop=stop))
            tg.create_task(run_center(buses[1], center, stop=stop))
            for bus, client in zip(buses[2:], clients, strict=True):
                tg.create_task(run_client(bus, client, stop=stop))
            await start_when_up(control, robots)
            async for s in status:
                final = decode(s.payload, CenterStatus)
                if final.state == "complete":
                    break
            stop.set()
    assert final is not None and final.state == "complete", final
    lost = sum(b.counts["lost"] for b in buses)
    late = sum(b.counts["late"] for b in buses)
    assert lost > 100 and late > 100, [b.counts for b in buses]
    # Complete means complete: the merged map holds the observable area.
    obs = observable_mask(m.grid, np.array([p[:2] for p in starts.values()]), 6.0, 0.3)
    assert center.merged is not None
    known = np.count_nonzero(~center.merged.unknown & obs) / np.count_nonzero(obs)
    assert known >= 0.99, known
    # The losses were made good by sending again, not by luck.
    resent = [r.getMessage() for r in caplog.records if "sent again" in r.getMessage()]
    assert any("subtask" in r for r in resent) or any("goal" in r for r in resent), resent
    for b in [*buses, control]:
        await b.aclose()
