"""Center, client and simulator wired through the in-memory bus, in one process."""

from __future__ import annotations

import asyncio
import threading
import time

import numpy as np
import pytest

from rgx.center import CenterCore, CenterSettings, run_center
from rgx.client import ClientCore, ClientSettings, run_client
from rgx.maps import builtin_map
from rgx.node.planjob import PlanOutcome, PlanRequest, run_plan
from rgx.protocol import Command, Keys, Pose, decode, encode
from rgx.sim_world import SimSettings, WorldSim, run_sim
from rgx.transport.bus import InMemoryHub

from .helpers import start_when_up


@pytest.mark.asyncio
async def test_the_client_keeps_moving_while_the_center_replans_slowly():
    m = builtin_map("empty")
    starts = {"r1": m.start_poses[0]}
    sim_settings = SimSettings(time_scale=20.0)
    sim = WorldSim(m.grid, starts, sim_settings)
    hub = InMemoryHub()
    center = CenterCore(CenterSettings(min_replan_interval_s=0.0, solver_time_limit_ms=10), ["r1"])
    client = ClientCore(ClientSettings(robot="r1", solver_time_limit_ms=10))
    in_slow_plan: dict[str, float] = {}
    loop = asyncio.get_running_loop()
    slow_done = asyncio.Event()
    replan_sent = threading.Event()

    def center_plan(req: PlanRequest) -> PlanOutcome:
        out = run_plan(req)
        if replan_sent.is_set():  # the replan asked for below (and any later) is slow
            in_slow_plan["start_odo"] = sim.odometry("r1")
            time.sleep(2.0)
            in_slow_plan["end_odo"] = sim.odometry("r1")
            loop.call_soon_threadsafe(slow_done.set)
        return out

    stop = asyncio.Event()
    buses = [hub.bus() for _ in range(4)]
    async with asyncio.timeout(60):
        async with asyncio.TaskGroup() as tg:
            tg.create_task(run_sim(buses[0], sim, sim_settings, stop=stop))
            tg.create_task(run_center(buses[1], center, stop=stop, plan_fn=center_plan))
            tg.create_task(run_client(buses[2], client, stop=stop))
            control = buses[3]
            poses = control.subscribe(Keys.pose("r1"), policy="latest", depth=1)
            # Start once all three are up; ask for a replan once the robot has driven a metre.
            await start_when_up(control, ["r1"])
            async for sample in poses:
                if decode(sample.payload, Pose).odometry_m >= 1.0:
                    break
            replan_sent.set()
            control.publish(Keys.CMD, encode(Command(kind="replan", issued_by="test")))
            await slow_done.wait()
            stop.set()
            poses.close()
    assert in_slow_plan["end_odo"] - in_slow_plan["start_odo"] > 1.0, in_slow_plan
    assert any("replan requested" in r for _, r in center.triggers)
    for b in buses:
        await b.aclose()
    assert np.isfinite(sim.odometry("r1"))
