"""A whole team on the in-memory bus finishes its exploration while a rogue node publishes
garbage on every key and floods one robot's pose key (see rgx.tools.rogue)."""

from __future__ import annotations

import asyncio
import logging
from collections import defaultdict

import numpy as np
import pytest

from rgx.algo.bounds import observable_mask
from rgx.algo.grid import OccupancyGrid
from rgx.center import CenterCore, CenterSettings, run_center
from rgx.client import ClientCore, ClientSettings, run_client
from rgx.maps import builtin_map
from rgx.protocol import CenterStatus, DropCounter, Keys, ProtocolError, decode
from rgx.sim_world import SimSettings, SimStats, WorldSim, run_sim
from rgx.tools.rogue import KINDS, RogueStats, run_rogue
from rgx.transport.bus import InMemoryHub

from .helpers import start_when_up

ROBOTS = ["r1", "r2"]
LOG_EVERY_S = 2.0
"""The drop counters' logging period in this test (10 s in production)."""
ROGUE_HZ = 300.0
FLOOD_KEY = Keys.pose("r1")
FLOOD_HZ = 1500.0


def small_room(grid: OccupancyGrid) -> OccupancyGrid:
    """The lower-left 25 m x 15 m of ``grid``, walled in (a quarter of the map: quicker)."""
    data = grid.data[:150, :250].copy()
    data[0, :] = data[-1, :] = data[:, 0] = data[:, -1] = 100
    return grid.with_data(data)


def dropped_kind(record: logging.LogRecord) -> str:
    """The DropCounter kind a "dropped message" log line is about."""
    key, problem = str(record.args[0]), str(record.args[1])  # type: ignore[index]
    return f"{key.split('/', 1)[0]}: {problem.split(':', 1)[0]}"[:200]


@pytest.mark.slow
@pytest.mark.asyncio
async def test_the_team_completes_its_exploration_under_a_garbage_flood(
    caplog: pytest.LogCaptureFixture,
) -> None:
    m = builtin_map("empty")
    truth = small_room(m.grid)
    starts = {r: m.start_poses[i] for i, r in enumerate(ROBOTS)}
    sim_settings = SimSettings(time_scale=20.0, max_step_s=1.0)
    sim = WorldSim(truth, starts, sim_settings)
    hub = InMemoryHub()
    center = CenterCore(CenterSettings(solver_time_limit_ms=10), ROBOTS)
    clients = {r: ClientCore(ClientSettings(robot=r, solver_time_limit_ms=10)) for r in ROBOTS}
    drops = {
        name: DropCounter(logging.getLogger(f"test.rogue.{name}"), log_every_s=LOG_EVERY_S)
        for name in ["center", *ROBOTS]
    }
    center.drops = drops["center"]
    for r, core in clients.items():
        core.drops = drops[r]
    stop, rogue_stop = asyncio.Event(), asyncio.Event()
    buses = [hub.bus() for _ in range(4 + len(ROBOTS))]  # sim, center, clients, control, rogue
    final: CenterStatus | None = None
    with caplog.at_level(logging.WARNING):
        async with asyncio.timeout(90):
            async with asyncio.TaskGroup() as tg:
                sim_task = tg.create_task(run_sim(buses[0], sim, sim_settings, stop=stop))
                tg.create_task(run_center(buses[1], center, stop=stop))
                for bus, core in zip(buses[2:], clients.values(), strict=False):
                    tg.create_task(run_client(bus, core, stop=stop))
                # The rogue starts first: the team must come up under the flood, too.
                rogue_task = tg.create_task(
                    run_rogue(
                        buses[-1],
                        ROBOTS,
                        hz=ROGUE_HZ,
                        flood_key=FLOOD_KEY,
                        flood_hz=FLOOD_HZ,
                        seed=11,
                        stop=rogue_stop,
                    )
                )
                control = buses[-2]
                statuses = control.subscribe(Keys.STATUS, policy="fifo", depth=1024)
                await start_when_up(control, ROBOTS)
                async for sample in statuses:  # garbage comes on this key too
                    try:
                        status = decode(sample.payload, CenterStatus)
                    except ProtocolError:
                        continue
                    if status.state == "complete":
                        final = status
                        break
                rogue_stop.set()
                stop.set()
                statuses.close()
    for b in buses:
        await b.aclose()
    sent: RogueStats = rogue_task.result()
    sim_stats: SimStats = sim_task.result()

    # The exploration is complete, and really so: the robots saw the observable area.
    assert final is not None and final.state == "complete"
    observable = observable_mask(
        truth, np.array([p[:2] for p in starts.values()]), 6.0, sim_settings.robot_radius_m
    )
    known = np.zeros(truth.shape, dtype=bool)
    for r in ROBOTS:
        known |= ~sim.known(r).unknown
    assert np.count_nonzero(known & observable) >= 0.95 * np.count_nonzero(observable)

    # The garbage went out, every kind of it, never faster than its rates (how fast it
    # went depends on the machine's load: `rgx rogue` reports it, this test does not)...
    assert sent.elapsed_s > 2.0
    assert 0 < sent.sent - sent.flood_sent <= ROGUE_HZ * sent.elapsed_s + 1
    assert 0 < sent.flood_sent <= FLOOD_HZ * sent.elapsed_s + 1
    assert all(sent.kinds[k] > 0 for k in KINDS if k != "oversized")
    # ... and reached every node, which refused it: on every key each node reads.
    prefixes = {
        "center": {"clock", "cmd", "maps", "pose", "progress"},
        "r1": {"clock", "cmd", "maps", "pose", "nav", "subtask"},
        "r2": {"clock", "cmd", "maps", "pose", "nav", "subtask"},
    }
    for name, counter in drops.items():
        assert {kind.split(":", 1)[0] for kind in counter.counts} >= prefixes[name], name
    flood_drops = sum(n for k, n in drops["center"].counts.items() if k.startswith("pose:"))
    assert flood_drops > 0.1 * sent.flood_sent
    assert {kind.split(":", 1)[0] for kind in sim_stats.dropped} >= {"cmd", "maps", "nav"}

    # One log line per kind per period, not one per message.
    times: dict[tuple[str, str], list[float]] = defaultdict(list)
    for rec in caplog.records:
        if rec.name.startswith("test.rogue.") and rec.getMessage().startswith("dropped"):
            times[(rec.name, dropped_kind(rec))].append(rec.created)
    assert len(times) >= 3 * 10
    for (name, kind), ts in times.items():
        gaps = np.diff(ts)
        assert (gaps >= LOG_EVERY_S - 0.01).all(), (name, kind, gaps)
    total_lines = sum(len(ts) for ts in times.values())
    total_drops = sum(c.total for c in drops.values())
    periods = 1 + sent.elapsed_s / LOG_EVERY_S
    assert total_lines <= sum(len(c.counts) for c in drops.values()) * periods
    assert total_lines < total_drops / 5
