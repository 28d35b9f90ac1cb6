"""The rogue publisher: every payload is invalid for its key, for the reason its kind says,
and the runner reaches its rates on an in-memory bus."""

from __future__ import annotations

import asyncio
import json
import math
import random
import re

import msgpack
import numpy as np
import pytest

from rgx import protocol
from rgx.protocol import Command, Keys, ProtocolError, decode
from rgx.tools.rogue import (
    _MAX_BATCH_S,
    KINDS,
    OVERSIZED_EVERY_S,
    ROGUE_KEYS,
    _Stream,
    garbage,
    make_garbage,
    message_type,
    pick_kind,
    rogue_keys,
    run_rogue,
)
from rgx.transport.bus import InMemoryBus, Sample, Subscription

TEAM = ["r1", "r2", "robot_7"]
KEYS = rogue_keys(TEAM)

WHY: dict[str, str] = {
    "random_bytes": r"not msgpack|expected a map|type tag",
    "empty": r"^not msgpack",
    "wrong_shape": r"^expected a map|^type tag|^protocol version None",
    "wrong_type": r"^type tag '\w+' is not",
    "foreign_robot": r"^(relayed_for|origin_robot|via): Extra inputs",
    "wrong_version": r"^protocol version .* is not 1$",
    "bad_values": r"^\w+(\.\w+)*: (?!Extra inputs|Field required)",
    "truncated": r"^not msgpack",
    "oversized": r"^payload of \d+ bytes exceeds",
    "bad_grid": (
        r"^roi(\.\w+)?: |^message: Value error, (grid of|tile data)"
        r"|^type tag 'map_tiles' is not"
    ),
    "unknown_robot": r"^(robot|source): ",
}
"""Why each kind must be refused (the start of its ProtocolError problem)."""


def refusal(payload: bytes, key: str) -> str:
    """The problem decode() finds in ``payload`` as the message ``key`` carries; the test
    fails if it decodes."""
    try:
        decode(payload, message_type(key))
    except ProtocolError as exc:
        return exc.problem
    raise AssertionError(f"a valid message on {key}: {payload[:120]!r}")


def test_the_keys_are_every_data_key_of_the_protocol_table() -> None:
    """The key table in protocol's docstring is the reference: same keys, same types."""
    table = re.findall(r"^``([\w/<>]+)``\s+:class:`(\w+)`", protocol.__doc__ or "", re.M)
    expected = {
        key.replace("<robot>", "{robot}"): getattr(protocol, name)
        for key, name in table
        if not key.startswith("alive/")
    }
    assert len(expected) == len(ROGUE_KEYS) == 11
    assert set(ROGUE_KEYS) == set(expected)
    for template, kind in expected.items():
        assert message_type(template.format(robot="r2")) is kind
    assert set(KEYS) == {
        Keys.CLOCK,
        Keys.CMD,
        Keys.STATUS,
        Keys.log("center"),
        Keys.MAPS_GLOBAL,
        *(
            f(r)
            for r in TEAM
            for f in (
                Keys.maps,
                Keys.pose,
                Keys.nav_goal,
                Keys.nav_result,
                Keys.subtask,
                Keys.progress,
            )
        ),
    }
    assert len(KEYS) == len(set(KEYS)) == 5 + 6 * len(TEAM)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("key", KEYS)
def test_every_kind_is_invalid_on_every_key_for_its_own_reason(key: str, kind: str) -> None:
    rng = random.Random(f"{key} {kind}")
    for _ in range(2 if kind == "oversized" else 40):
        state = rng.getstate()
        payload = make_garbage(rng, key, kind, TEAM, checked=False)
        problem = refusal(payload, key)
        assert re.search(WHY[kind], problem), (kind, key, problem)
        rng.setstate(state)  # the self-check in make_garbage never has to step in
        assert make_garbage(rng, key, kind, TEAM) == payload


def test_garbage_is_never_valid_and_mixes_every_kind() -> None:
    rng = random.Random(7)
    seen: set[str] = set()
    for _ in range(150):
        for key in KEYS:
            refusal(garbage(rng, key, TEAM), key)
        seen.add(pick_kind(rng))
    assert seen >= set(KINDS) - {"oversized"}
    assert "oversized" not in {pick_kind(rng, oversized=False) for _ in range(5000)}


def test_the_command_key_never_carries_a_command() -> None:
    """Not just refused as a Command by decode: no payload on ``cmd`` holds a start, stop or
    replan that a lax reader could act on."""
    rng = random.Random(3)
    for _ in range(3000):
        payload = garbage(rng, Keys.CMD, TEAM)
        with pytest.raises(ProtocolError):
            decode(payload, Command)


def test_foreign_and_unknown_robots_are_about_other_robots() -> None:
    rng = random.Random(5)
    for _ in range(50):
        body = msgpack.unpackb(make_garbage(rng, "pose/r1", "foreign_robot", TEAM), raw=False)
        assert body["robot"] in ("r2", "robot_7")
        body = msgpack.unpackb(make_garbage(rng, "pose/r1", "unknown_robot"), raw=False)
        assert not protocol.valid_robot_id(body["robot"])


def test_bad_keys_and_robots_are_refused() -> None:
    with pytest.raises(ValueError, match="not a key"):
        message_type("alive/center")
    with pytest.raises(ValueError, match="robot ids"):
        rogue_keys(["r1", "r1"])
    with pytest.raises(ValueError, match="robot ids"):
        rogue_keys(["global"])
    with pytest.raises(ValueError, match="robot ids"):
        rogue_keys([])


# -- the runner ----------------------------------------------------------------------------


def drain(sub: Subscription) -> list[Sample]:
    out = []
    while (s := sub.get_nowait()) is not None:
        out.append(s)
    return out


async def settle() -> None:
    for _ in range(5):
        await asyncio.sleep(0)


def test_a_stream_keeps_its_rate_and_skips_what_a_stall_missed() -> None:
    # The schedule alone, on a timeline of its own: how fast the runner really sends
    # depends on the machine and its load, and is `rgx rogue`'s report, not a test's.
    stream = _Stream(800.0, start=10.0)
    for now in np.arange(10.0, 11.0, 0.002):
        stream.sent += stream.due(float(now))
    assert stream.sent == pytest.approx(800, abs=2)
    assert stream.next_at() == pytest.approx(10.0 + (stream.sent + 1) / 800)
    cap = math.ceil(800 * _MAX_BATCH_S)
    assert stream.due(16.0) == cap  # after a 5 s stall: a quarter second's worth, no burst
    assert _Stream(0.0, 0.0).due(5.0) == 0 and _Stream(0.0, 0.0).next_at() == math.inf


@pytest.mark.asyncio
async def test_the_runner_goes_round_robin_and_never_outruns_its_rates() -> None:
    bus = InMemoryBus()
    everything = bus.subscribe("**", policy="fifo", depth=1 << 20)
    stop = asyncio.Event()
    stats = await run_rogue(
        bus,
        TEAM,
        hz=800.0,
        flood_key="pose/r1",
        flood_hz=1500.0,
        seed=1,
        stop=stop,
        duration_s=1.0,
    )
    await settle()
    got = drain(everything)
    assert stats.elapsed_s >= 1.0
    assert stats.sent == len(got) == sum(stats.keys.values())
    # Upper bounds only: a loaded machine sends less, never more.
    assert 0 < stats.sent - stats.flood_sent <= 800 * stats.elapsed_s + 1
    assert 0 < stats.flood_sent <= 1500 * stats.elapsed_s + 1
    others = [n for k, n in stats.keys.items() if k != "pose/r1"]
    assert max(others) - min(others) <= 1  # round robin
    assert stats.keys["pose/r1"] - stats.flood_sent in (min(others), max(others))
    assert stats.bytes_sent == sum(len(s.payload) for s in got)
    assert set(stats.kinds) == set(KINDS) and all(stats.kinds[k] for k in KINDS if k != "oversized")
    assert stats.kinds["oversized"] <= 1  # at most one per OVERSIZED_EVERY_S
    for s in got:
        if len(s.payload) < 1024:  # (the 17 MB ones are refused by their size alone)
            refusal(s.payload, s.key)
    summary = json.loads(json.dumps(stats.summary()))
    assert summary["sent"] == stats.sent and summary["flood"] == {
        "key": "pose/r1",
        "sent": stats.flood_sent,
    }
    await bus.aclose()


@pytest.mark.asyncio
async def test_the_runner_floods_faster_than_a_subscriber_drains() -> None:
    # How fast it goes depends on the machine and its load (the rate is a benchmark's
    # business, not a test's): here only that it outruns a subscriber that does not read.
    bus = InMemoryBus()
    everything = bus.subscribe("**", policy="latest", depth=16)
    stats = await run_rogue(
        bus, ["r1", "r2"], hz=20_000.0, seed=2, stop=asyncio.Event(), duration_s=1.0
    )
    print(f"rogue rate on an InMemoryBus: {stats.sent / stats.elapsed_s:.0f} messages/s")
    assert stats.sent > 16, stats.summary()
    assert stats.kinds["oversized"] <= 1 + int(stats.elapsed_s / OVERSIZED_EVERY_S)
    await settle()
    assert everything.dropped > 0  # they did go out
    await bus.aclose()


@pytest.mark.asyncio
async def test_the_runner_stops_on_its_event_and_checks_its_options() -> None:
    bus = InMemoryBus()
    stop = asyncio.Event()
    task = asyncio.create_task(run_rogue(bus, TEAM, hz=500.0, stop=stop))
    await asyncio.sleep(0.3)
    stop.set()
    async with asyncio.timeout(1.0):
        stats = await task
    assert 0 < stats.sent <= 500 * stats.elapsed_s + 1
    assert (await run_rogue(bus, TEAM, hz=500.0, stop=asyncio.Event(), duration_s=0.0)).sent == 0
    for kwargs, problem in [
        ({"hz": -1.0}, "hz"),
        ({"hz": float("nan")}, "hz"),
        ({"hz": 1.0, "flood_hz": 5.0}, "flood_key"),
        ({"hz": 1.0, "flood_key": "pose/r9", "flood_hz": 5.0}, "not one of"),
        ({"hz": 1.0, "flood_key": "alive/sim", "flood_hz": 5.0}, "not one of"),
        ({"hz": 1.0, "duration_s": -1.0}, "duration_s"),
    ]:
        with pytest.raises(ValueError, match=problem):
            await run_rogue(bus, TEAM, stop=stop, **kwargs)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="robot ids"):
        await run_rogue(bus, ["R1"], hz=1.0, stop=stop)
    await bus.aclose()
