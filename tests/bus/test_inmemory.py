"""The in-memory bus: key matching, queue policies, liveliness, closing."""

from __future__ import annotations

import asyncio

import pytest

from rgx.transport.bus import InMemoryHub, Sample, Subscription, key_matches

TIMEOUT_S = 2.0


async def drain(sub: Subscription) -> list[Sample]:
    """Every sample already delivered (after letting pending deliveries run)."""
    await asyncio.sleep(0)  # deliveries are scheduled with call_soon: let them run
    out: list[Sample] = []
    while (s := sub.get_nowait()) is not None:
        out.append(s)
    return out


@pytest.mark.parametrize(
    ("expr", "key", "expected"),
    [
        ("pose/r1", "pose/r1", True),
        ("pose/r1", "pose/r2", False),
        ("pose/*", "pose/r1", True),
        ("pose/*", "pose", False),
        ("pose/*", "pose/r1/x", False),
        ("*/r1", "pose/r1", True),
        ("maps/**", "maps", True),
        ("maps/**", "maps/global", True),
        ("maps/**", "maps/a/b/c", True),
        ("**", "anything/at/all", True),
        ("a/**/z", "a/z", True),
        ("a/**/z", "a/b/c/z", True),
        ("a/**/z", "a/b/c/y", False),
        ("alive/*/x", "alive/client/x", True),
        ("alive/*/x", "alive/x", False),
        ("nav/goal/*", "nav/result/r1", False),
    ],
)
def test_key_matching(expr: str, key: str, expected: bool) -> None:
    assert key_matches(expr, key) is expected


@pytest.mark.asyncio
async def test_publish_reaches_matching_subscribers_only() -> None:
    async with asyncio.timeout(TIMEOUT_S):
        hub = InMemoryHub()
        a, b = hub.bus(), hub.bus()
        exact = b.subscribe("pose/r1")
        one = b.subscribe("pose/*")
        many = a.subscribe("**")
        other = b.subscribe("maps/*")
        a.publish("pose/r1", b"\x00\x01")
        a.publish("pose/r2/extra", b"x")
        assert await exact.get() == Sample("pose/r1", b"\x00\x01")
        assert [s.key for s in await drain(one)] == ["pose/r1"]  # not pose/r2/extra
        assert [s.key for s in await drain(many)] == ["pose/r1", "pose/r2/extra"]
        assert await drain(other) == []
        await a.aclose()
        await b.aclose()


@pytest.mark.asyncio
async def test_latest_policy_keeps_the_newest_and_counts_drops() -> None:
    async with asyncio.timeout(TIMEOUT_S):
        bus = InMemoryHub().bus()
        sub = bus.subscribe("pose/*", policy="latest", depth=2)
        for i in range(10):
            bus.publish("pose/r1", bytes([i]))
        assert [s.payload for s in await drain(sub)] == [b"\x08", b"\x09"]
        assert sub.dropped == 8
        await bus.aclose()


@pytest.mark.asyncio
async def test_fifo_policy_keeps_the_oldest_and_counts_drops() -> None:
    async with asyncio.timeout(TIMEOUT_S):
        bus = InMemoryHub().bus()
        sub = bus.subscribe("cmd", policy="fifo", depth=3)
        for i in range(10):
            bus.publish("cmd", bytes([i]))
        assert [s.payload for s in await drain(sub)] == [b"\x00", b"\x01", b"\x02"]
        assert sub.dropped == 7
        bus.publish("cmd", b"\x0a")  # room again: accepted
        assert [s.payload for s in await drain(sub)] == [b"\x0a"]
        assert sub.dropped == 7
        await bus.aclose()


@pytest.mark.asyncio
async def test_depth_must_be_positive() -> None:
    bus = InMemoryHub().bus()
    with pytest.raises(ValueError, match="depth"):
        bus.subscribe("x", depth=0)
    await bus.aclose()


@pytest.mark.asyncio
async def test_liveliness_appears_and_vanishes_on_aclose() -> None:
    async with asyncio.timeout(TIMEOUT_S):
        hub = InMemoryHub()
        watcher, node = hub.bus(), hub.bus()
        changes = watcher.watch_liveliness("alive/**")
        node.declare_liveliness("alive/client/r1")
        assert await changes.get() == Sample("alive/client/r1", b"1")
        await node.aclose()
        assert await changes.get() == Sample("alive/client/r1", b"0")
        await watcher.aclose()


@pytest.mark.asyncio
async def test_tokens_alive_before_the_watch_are_reported() -> None:
    async with asyncio.timeout(TIMEOUT_S):
        hub = InMemoryHub()
        center, sim = hub.bus(), hub.bus()
        center.declare_liveliness("alive/center")
        sim.declare_liveliness("alive/sim")
        sim.declare_liveliness("other/thing")
        watcher = hub.bus()
        changes = watcher.watch_liveliness("alive/*")
        assert sorted(s.key for s in await drain(changes)) == ["alive/center", "alive/sim"]
        for bus in (center, sim, watcher):
            await bus.aclose()


@pytest.mark.asyncio
async def test_closed_subscription_ends_iteration_after_queued_samples() -> None:
    async with asyncio.timeout(TIMEOUT_S):
        bus = InMemoryHub().bus()
        sub = bus.subscribe("cmd")
        bus.publish("cmd", b"a")
        bus.publish("cmd", b"b")
        await asyncio.sleep(0)
        sub.close()
        sub.close()  # idempotent
        assert sub.closed
        assert [s.payload async for s in sub] == [b"a", b"b"]
        bus.publish("cmd", b"c")  # no longer subscribed
        assert await sub.get() is None
        await bus.aclose()


@pytest.mark.asyncio
async def test_a_waiting_iterator_ends_when_the_bus_closes() -> None:
    async with asyncio.timeout(TIMEOUT_S):
        bus = InMemoryHub().bus()
        sub = bus.subscribe("cmd")
        started = asyncio.Event()

        async def consume() -> list[Sample]:
            started.set()
            return [s async for s in sub]

        async with asyncio.TaskGroup() as tg:
            task = tg.create_task(consume())
            await started.wait()
            await bus.aclose()
        assert task.result() == []


@pytest.mark.asyncio
async def test_get_with_a_wait_returns_none_when_nothing_comes() -> None:
    async with asyncio.timeout(TIMEOUT_S):
        bus = InMemoryHub().bus()
        sub = bus.subscribe("cmd")
        assert await sub.get(0.01) is None
        assert sub.get_nowait() is None
        await bus.aclose()


@pytest.mark.asyncio
async def test_a_closed_bus_is_inert() -> None:
    async with asyncio.timeout(TIMEOUT_S):
        hub = InMemoryHub()
        bus, watcher = hub.bus(), hub.bus()
        changes = watcher.watch_liveliness("alive/**")
        await bus.aclose()
        await bus.aclose()  # idempotent
        late = bus.subscribe("cmd")
        assert late.closed
        assert await late.get() is None
        bus.declare_liveliness("alive/ghost")  # ignored: no token outlives its bus
        bus.publish("cmd", b"x")  # dropped
        assert await drain(changes) == []
        assert bus.watch_liveliness("alive/**").closed
        await watcher.aclose()


@pytest.mark.asyncio
async def test_queries_reach_the_queryables_of_every_bus_on_the_hub() -> None:
    hub = InMemoryHub()
    a, b = hub.bus(), hub.bus()
    a.declare_queryable("maps/*", lambda key: key.encode() if key != "maps/r9" else None)
    assert [(s.key, s.payload) for s in await b.query("maps/r1")] == [("maps/r1", b"maps/r1")]
    assert await b.query("maps/r9") == []
    assert await b.query("pose/r1") == []
    await a.aclose()
    assert await b.query("maps/r1") == []
