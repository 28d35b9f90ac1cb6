"""ZenohBus over real Zenoh sessions: an in-process router and client sessions on a Unix
socket in a private temporary directory (so parallel runs never clash), plus processes that
are killed or frozen while holding a liveliness token."""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import os
import signal
import sys
import tempfile
import time
from collections.abc import AsyncIterator, Iterable, Iterator
from pathlib import Path

import pytest
import pytest_asyncio

from rgx.protocol import Keys, Pose, encode
from rgx.transport.bus import (
    Bus,
    Sample,
    Subscription,
    ZenohBus,
    ZenohConfig,
    ZenohOpenError,
    serve_router,
)

REPO = Path(__file__).resolve().parents[2]
PROBE = b"probe"
END = b"end"
SETUP_S = 10.0
TEST_S = 10.0
CLOSE_S = 5.0


@dataclasses.dataclass
class Net:
    endpoint: str
    router: ZenohBus
    a: ZenohBus
    b: ZenohBus

    def client(self, **overrides: object) -> ZenohConfig:
        return client_config(self.endpoint, **overrides)


def client_config(endpoint: str, **overrides: object) -> ZenohConfig:
    return dataclasses.replace(ZenohConfig(connect=(endpoint,)), **overrides)  # type: ignore[arg-type]


@pytest.fixture
def endpoint() -> Iterator[str]:
    # A short private directory: a Unix socket path must stay under about 100 characters.
    with tempfile.TemporaryDirectory(prefix="rgx-") as tmp:
        yield f"unixsock-stream/{tmp}/router.sock"


async def timed_close(bus: ZenohBus) -> float:
    t0 = time.monotonic()
    await bus.aclose()
    elapsed = time.monotonic() - t0
    assert elapsed < CLOSE_S, f"aclose took {elapsed:.1f} s"
    return elapsed


@pytest_asyncio.fixture
async def net(endpoint: str) -> AsyncIterator[Net]:
    async with asyncio.timeout(SETUP_S):
        router = await ZenohBus.open(ZenohConfig(mode="router", listen=(endpoint,)))
        a = await ZenohBus.open(client_config(endpoint))
        b = await ZenohBus.open(client_config(endpoint))
    try:
        yield Net(endpoint, router, a, b)
    finally:
        for bus in (a, b, router):
            await timed_close(bus)


async def until_connected(
    bus: ZenohBus, subs: Iterable[Subscription], key: str, tries: int = 200
) -> None:
    """Re-publish a probe on ``key`` until every subscription has received one (messages
    sent before a remote subscriber is known are lost). Bounded: fails after ``tries``."""
    pending = list(subs)
    for _ in range(tries):
        bus.publish(key, PROBE)
        pending = [sub for sub in pending if await sub.get(0.02) is None]
        if not pending:
            return
    raise AssertionError(f"{len(pending)} subscription(s) never received a probe on {key}")


async def receive_on(sub: Subscription, key: str, wait_s: float) -> Sample | None:
    """The next sample on exactly ``key`` within ``wait_s`` seconds (others are skipped)."""
    with contextlib.suppress(TimeoutError):
        async with asyncio.timeout(wait_s):
            while (sample := await sub.get()) is not None:
                if sample.key == key:
                    return sample
    return None


async def read_until_end(sub: Subscription) -> list[Sample]:
    """Samples up to the one whose payload is END, leaving out probes."""
    out: list[Sample] = []
    while True:
        sample = await sub.get()
        assert sample is not None, "subscription closed before END"
        if sample.payload == END:
            return out
        if sample.payload != PROBE:
            out.append(sample)


async def next_change(changes: Subscription, key: str) -> bytes:
    """The next liveliness change (b"1" or b"0") on exactly ``key``."""
    while True:
        sample = await changes.get()
        assert sample is not None, "liveliness watch closed"
        if sample.key == key:
            return sample.payload


# -- configuration -------------------------------------------------------------------------


def test_config_builds_the_zenoh_settings() -> None:
    cfg = ZenohConfig(connect=("tcp/10.0.0.5:7447",), namespace="team1", lease_ms=1500)
    conf = cfg.to_zenoh()
    assert conf.get_json("mode") == '"client"'
    assert conf.get_json("connect/endpoints") == '["tcp/10.0.0.5:7447"]'
    assert conf.get_json("connect/timeout_ms") == "10000"
    assert '"period_init_ms":250' in conf.get_json("connect/retry")
    assert conf.get_json("namespace") == '"team1"'
    assert conf.get_json("transport/link/tx/lease") == "1500"
    assert conf.get_json("scouting/multicast/enabled") == "false"
    router = ZenohConfig(mode="router", listen=["tcp/0.0.0.0:7447"]).to_zenoh()  # type: ignore[arg-type]
    assert router.get_json("listen/endpoints") == '["tcp/0.0.0.0:7447"]'


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"connect": ("localhost:7447",)}, "must look like 'proto/address'"),
        ({"connect": ("tcp/",)}, "must look like 'proto/address'"),
        ({"connect": ("TCP/host:1",)}, "must look like 'proto/address'"),
        ({"connect": ("tcp/host",)}, "needs a port"),
        ({"listen": ("udp/0.0.0.0",)}, "needs a port"),
        ({"connect": "tcp/host:7447"}, "must be a tuple of endpoints"),
        ({"mode": "broker"}, "mode must be"),
        ({"namespace": "team/*"}, "namespace"),
        ({"namespace": "/team"}, "namespace"),
        ({"namespace": ""}, "namespace"),
        ({"lease_ms": 0}, "lease_ms"),
        ({"connect_timeout_ms": -2}, "connect_timeout_ms"),
    ],
)
def test_config_refuses_bad_values_with_a_clear_message(
    fields: dict[str, object], message: str
) -> None:
    with pytest.raises(ValueError, match=message):
        ZenohConfig(**fields)  # type: ignore[arg-type]


def test_endpoints_with_metadata_and_unix_sockets_are_accepted() -> None:
    ZenohConfig(connect=("tcp/192.168.1.10:7447#iface=eth0", "unixsock-stream//tmp/r.sock"))
    ZenohConfig(connect=("tcp/[::1]:7447", "tls/router.example.org:7447", "quic/host:7447"))


def test_config_file_is_loaded_first_then_overridden(tmp_path: Path) -> None:
    path = tmp_path / "zenoh.json5"
    path.write_text(
        """{
          // a comment, as JSON5 allows
          mode: "peer",
          connect: { endpoints: ["tcp/10.1.1.1:7447"], retry: { period_init_ms: 5000 } },
          transport: { link: { tx: { lease: 5000 } } },
        }"""
    )
    kept = ZenohConfig(config_file=str(path)).to_zenoh()
    assert kept.get_json("connect/endpoints") == '["tcp/10.1.1.1:7447"]'
    assert '"period_init_ms":5000' in kept.get_json("connect/retry")
    assert kept.get_json("transport/link/tx/lease") == "1000"
    assert kept.get_json("mode") == '"client"'
    replaced = ZenohConfig(config_file=str(path), connect=("tcp/10.2.2.2:7447",)).to_zenoh()
    assert replaced.get_json("connect/endpoints") == '["tcp/10.2.2.2:7447"]'
    path.write_text("{ mode: ")
    with pytest.raises(ValueError, match=r"zenoh\.json5"):
        ZenohConfig(config_file=str(path)).to_zenoh()


@pytest.mark.parametrize(
    ("name", "mode", "key", "value"),
    [
        ("router.json5", "router", "listen/endpoints", '["tcp/0.0.0.0:7447"]'),
        ("client.json5", "client", "connect/endpoints", '["tcp/ROUTER_HOST:7447"]'),
    ],
)
def test_deploy_files_load(name: str, mode: str, key: str, value: str) -> None:
    conf = ZenohConfig(mode=mode, config_file=str(REPO / "deploy" / name)).to_zenoh()  # type: ignore[arg-type]
    assert conf.get_json(key) == value
    assert conf.get_json("transport/link/tx/lease") == "1000"
    assert conf.get_json("scouting/multicast/enabled") == "false"


# -- sessions ------------------------------------------------------------------------------


@pytest.mark.asyncio
async def test_bytes_round_trip(net: Net) -> None:
    async with asyncio.timeout(TEST_S):
        sub = net.b.subscribe("data/**", depth=512)
        await until_connected(net.a, [sub], "data/probe")
        payloads = [bytes([i]) * (i % 7) for i in range(256)] + [os.urandom(1_000_000)]
        for i, payload in enumerate(payloads):
            key = f"data/{i}"
            for _ in range(20):  # DROP may lose a message on a loaded machine: send again
                net.a.publish(key, payload)
                sample = await receive_on(sub, key, wait_s=0.5)
                if sample is not None:
                    break
            assert sample is not None, f"{key} never arrived"
            assert sample.payload == payload, key


@pytest.mark.asyncio
async def test_wildcards_select_keys_like_zenoh(net: Net) -> None:
    async with asyncio.timeout(TEST_S):
        everything = net.b.subscribe("robots/**")
        poses = net.b.subscribe("robots/*/pose")
        one = net.b.subscribe("robots/r1/pose")
        await until_connected(net.a, [everything, poses, one], "robots/r1/pose")
        for key in ("robots/r1/pose", "robots/r2/pose", "robots/r1/map/local", "robots", "x/r1"):
            net.a.publish(key, b"data")
        net.a.publish("robots/r1/pose", END)  # matches all three: ends each reading
        assert [s.key for s in await read_until_end(everything)] == [
            "robots/r1/pose",
            "robots/r2/pose",
            "robots/r1/map/local",
            "robots",
        ]
        assert [s.key for s in await read_until_end(poses)] == ["robots/r1/pose", "robots/r2/pose"]
        assert [s.key for s in await read_until_end(one)] == ["robots/r1/pose"]


@pytest.mark.asyncio
async def test_latest_policy_under_a_burst_keeps_newest_and_nothing_stalls(net: Net) -> None:
    async with asyncio.timeout(TEST_S):
        latest = net.b.subscribe("burst/x", policy="latest", depth=4)
        stuck = net.b.subscribe("burst/**", policy="fifo", depth=1)  # never drained
        await until_connected(net.a, [latest, stuck], "burst/x")
        n = 3000
        for i in range(n):  # synchronous: the loop delivers nothing meanwhile
            net.a.publish("burst/x", i.to_bytes(4, "big"))
        seen: list[int] = []

        async def collect_until_end() -> None:
            while (sample := await latest.get()) is not None and sample.payload != END:
                if sample.payload != PROBE:
                    seen.append(int.from_bytes(sample.payload, "big"))

        for _ in range(20):  # END may itself be dropped under congestion: re-send it
            net.a.publish("burst/x", END)
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(0.25):
                    await collect_until_end()
                break
        else:
            raise AssertionError("END never arrived after the burst")
        assert latest.dropped > 0
        assert seen == sorted(set(seen)), "latest samples are kept in order, without repeats"
        # How many the reader sees depends on how fast Zenoh delivers against how fast the
        # reader drains (1689 of 3000 on a loaded machine): only "not all" is a property.
        assert len(seen) < n
        assert stuck.dropped > n // 2
        # The undrained subscription stalls nothing: a fresh round trip still works.
        other = net.b.subscribe("after/burst")
        await until_connected(net.a, [other], "after/burst")


@pytest.mark.asyncio
async def test_garbage_is_delivered_raw(net: Net) -> None:
    async with asyncio.timeout(TEST_S):
        sub = net.b.subscribe(Keys.POSE_ALL)
        await until_connected(net.a, [sub], Keys.pose("r1"))
        pose = encode(Pose(robot="r1", seq=0, t=0.0, x=1.0, y=2.0, yaw=0.0, odometry_m=0.0))
        garbage = [b"\xc1", b"\xff\x00not msgpack", b"", os.urandom(64), pose]
        for payload in garbage:
            net.a.publish(Keys.pose("r1"), payload)
        net.a.publish(Keys.pose("r1"), END)
        assert [s.payload for s in await read_until_end(sub)] == garbage


@pytest.mark.asyncio
async def test_liveliness_tokens_are_seen_by_the_other_session_and_vanish(net: Net) -> None:
    async with asyncio.timeout(TEST_S):
        net.a.declare_liveliness("alive/center")
        changes = net.b.watch_liveliness("alive/**")
        assert await next_change(changes, "alive/center") == b"1"  # alive before the watch
        net.a.declare_liveliness("alive/client/r1")
        assert await next_change(changes, "alive/client/r1") == b"1"
        await timed_close(net.a)
        assert {await next_change(changes, k) for k in ("alive/center", "alive/client/r1")} == {
            b"0"
        }


@pytest.mark.asyncio
async def test_closing_a_subscription_ends_it_and_unsubscribes(net: Net) -> None:
    async with asyncio.timeout(TEST_S):
        sub = net.b.subscribe("cmd")
        await until_connected(net.a, [sub], "cmd")
        sub.close()
        assert [s async for s in sub if s.payload != PROBE] == []
        assert net.b._subs == {}  # the Zenoh subscriber was undeclared


@pytest.mark.asyncio
async def test_aclose_is_idempotent_and_a_closed_bus_is_inert(net: Net) -> None:
    async with asyncio.timeout(TEST_S):
        sub = net.a.subscribe("cmd")
        net.a.publish("other", b"x")
        net.a.declare_liveliness("alive/team")
        await asyncio.gather(timed_close(net.a), timed_close(net.a))
        assert net.a.closed and sub.closed
        assert await sub.get() is None
        net.a.publish("cmd", b"dropped")
        net.a.declare_liveliness("alive/ghost")
        assert net.a.subscribe("cmd").closed
        assert net.a.watch_liveliness("alive/**").closed


@pytest.mark.asyncio
async def test_bad_key_expressions_raise_value_error(net: Net) -> None:
    with pytest.raises(ValueError, match="a//b"):
        net.a.publish("a//b", b"")
    with pytest.raises(ValueError, match="pose/"):
        net.a.subscribe("pose/")
    with pytest.raises(ValueError, match="alive/"):
        net.a.watch_liveliness("alive/")
    with pytest.raises(ValueError, match="alive/"):
        net.a.declare_liveliness("alive/")
    assert net.a._subs == {}  # nothing half-declared


@pytest.mark.asyncio
async def test_namespaces_separate_teams_on_one_router(net: Net) -> None:
    async with asyncio.timeout(TEST_S):
        team1 = await ZenohBus.open(net.client(namespace="team1"))
        team2 = await ZenohBus.open(net.client(namespace="team2"))
        try:
            theirs = team2.subscribe("pose/*")
            await until_connected(team2, [theirs], "pose/r9")
            mine = team1.subscribe("pose/*")
            outside = net.b.subscribe("team1/pose/*")
            await until_connected(team1, [mine, outside], "pose/r1")
            # Sent until both have it: a single message can be lost under load (congestion
            # control DROP), and what is tested here is where messages go, not how many.
            seen: dict[Subscription, set[str]] = {mine: set(), outside: set()}
            for _ in range(200):
                team1.publish("pose/r1", b"data")
                for sub, keys in seen.items():
                    # Wait for a sample only where none has come yet; then take what is queued.
                    sample = sub.get_nowait() if keys else await sub.get(0.02)
                    while sample is not None:
                        keys.update([sample.key] if sample.payload == b"data" else [])
                        sample = sub.get_nowait()
                if all(seen.values()):
                    break
            assert seen == {mine: {"pose/r1"}, outside: {"team1/pose/r1"}}
            leaked = []  # team2 may still hold its own late probes, but nothing of team1's
            while (sample := theirs.get_nowait()) is not None:
                leaked += [sample] if sample.key != "pose/r9" else []
            assert leaked == []
        finally:
            await timed_close(team1)
            await timed_close(team2)


@pytest.mark.asyncio
async def test_client_waits_for_a_router_started_later(endpoint: str) -> None:
    async with asyncio.timeout(TEST_S), asyncio.TaskGroup() as tg:
        patient = tg.create_task(ZenohBus.open(client_config(endpoint)))
        with pytest.raises(ZenohOpenError, match=r"router\.sock"):
            await ZenohBus.open(client_config(endpoint, connect_timeout_ms=300))
        assert not patient.done()  # no router yet: still waiting
        router = await ZenohBus.open(ZenohConfig(mode="router", listen=(endpoint,)))
        client = await patient
        await timed_close(client)
        await timed_close(router)


@pytest.mark.asyncio
async def test_serve_router_holds_its_token_until_stopped(endpoint: str) -> None:
    async with asyncio.timeout(TEST_S):
        stop, ready = asyncio.Event(), asyncio.Event()
        async with asyncio.TaskGroup() as tg:
            tg.create_task(serve_router(ZenohConfig(listen=(endpoint,)), stop, ready=ready))
            await ready.wait()
            watcher = await ZenohBus.open(client_config(endpoint))
            changes = watcher.watch_liveliness("alive/**")
            assert await next_change(changes, "alive/router") == b"1"
            stop.set()
            assert await next_change(changes, "alive/router") == b"0"
        await timed_close(watcher)


# -- processes that die or hang ------------------------------------------------------------

CHILD = """
import asyncio, sys
from rgx.transport.bus import ZenohBus, ZenohConfig

async def main() -> None:
    bus = await ZenohBus.open(ZenohConfig(connect=(sys.argv[1],), lease_ms=1000))
    bus.declare_liveliness("alive/client/x")
    print("ready", flush=True)
    await asyncio.Event().wait()

asyncio.run(main())
"""


async def vanish_latency(net: Net, sig: signal.Signals) -> float:
    """Seconds from sending ``sig`` to a token-holding child until its token is gone."""
    key = "alive/client/x"
    changes = net.b.watch_liveliness("alive/client/*")
    proc = await asyncio.create_subprocess_exec(
        sys.executable,
        "-c",
        CHILD,
        net.endpoint,
        cwd=REPO,
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.PIPE,
    )
    try:
        assert proc.stdout is not None
        line = await proc.stdout.readline()
        assert line.strip() == b"ready", line
        assert await next_change(changes, key) == b"1"
        t0 = time.monotonic()
        proc.send_signal(sig)
        assert await next_change(changes, key) == b"0"
        return time.monotonic() - t0
    finally:
        if proc.returncode is None:
            proc.kill()  # also ends a stopped process
        _, err = await proc.communicate()
        assert b"Traceback" not in err, err.decode(errors="replace")


@pytest.mark.slow
@pytest.mark.processes
@pytest.mark.asyncio
async def test_killed_process_token_vanishes_within_3_s(net: Net) -> None:
    async with asyncio.timeout(SETUP_S):
        latency = await vanish_latency(net, signal.SIGKILL)
        print(f"SIGKILL: token gone after {latency * 1000:.1f} ms")
        assert latency < 3.0


@pytest.mark.slow
@pytest.mark.processes
@pytest.mark.asyncio
async def test_frozen_process_token_vanishes_at_lease_expiry(net: Net) -> None:
    async with asyncio.timeout(SETUP_S):
        latency = await vanish_latency(net, signal.SIGSTOP)
        print(f"SIGSTOP: token gone after {latency * 1000:.0f} ms (lease 1000 ms)")
        assert latency < 4.0


EXITING_CHILD = """
import asyncio, sys
from rgx.transport.bus import ZenohBus, ZenohConfig

async def main() -> None:
    try:  # an open abandoned while it waits for a router that never comes
        async with asyncio.timeout(0.2):
            await ZenohBus.open(ZenohConfig(connect=(sys.argv[2],), connect_timeout_ms=1000))
    except TimeoutError:
        pass
    bus = await ZenohBus.open(ZenohConfig(connect=(sys.argv[1],)))
    bus.subscribe("**")
    bus.watch_liveliness("alive/**")
    bus.declare_liveliness("alive/client/y")
    bus.publish("pose/y", b"x")
    await bus.aclose()
    print("closed", flush=True)

asyncio.run(main())
"""


@pytest.mark.slow
@pytest.mark.processes
@pytest.mark.asyncio
async def test_a_process_that_closes_its_bus_exits_promptly(net: Net) -> None:
    nobody = net.endpoint.replace("router.sock", "nobody.sock")
    proc = await asyncio.create_subprocess_exec(
        sys.executable,
        "-c",
        EXITING_CHILD,
        net.endpoint,
        nobody,
        cwd=REPO,
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.PIPE,
    )
    try:
        async with asyncio.timeout(CLOSE_S):
            out, err = await proc.communicate()
        assert proc.returncode == 0, err.decode(errors="replace")
        assert out == b"closed\n"
    finally:
        if proc.returncode is None:
            proc.kill()
            await proc.communicate()


@pytest.mark.asyncio
async def test_a_node_process_reports_how_its_body_ended(net: Net) -> None:
    from rgx.node.process import serve

    async def fails(bus: Bus, stop: asyncio.Event) -> None:
        raise RuntimeError("a bug in the node")

    async def waits(bus: Bus, stop: asyncio.Event) -> None:
        await stop.wait()

    async with asyncio.timeout(SETUP_S + 10):
        assert await serve(net.client(), fails, name="broken") == 1
        # Not our parent: the watch stops the body, which was waiting for the stop.
        assert await serve(net.client(), waits, name="orphan", parent_pid=os.getpid()) == 0
        ok = await serve(net.client(), lambda bus, stop: asyncio.sleep(0), name="ok")
        assert ok == 0


_TEARDOWN_PROBE = """
import atexit, logging, os, sys
from rgx.node.process import run_node, setup_logging
from rgx.transport.bus import ZenohConfig

setup_logging("probe")
# Stands for the interpreter's teardown, which took seconds in nodes of a 16-robot team.
atexit.register(lambda: print("teardown ran", file=sys.stderr, flush=True))


async def body(bus, stop):
    logging.getLogger("rgx.probe").info("last words")


sys.exit(run_node(ZenohConfig(mode="peer"), body, name="probe", parent_pid=PARENT))
"""


@pytest.mark.parametrize("supervised", [True, False])
def test_a_supervised_node_ends_with_its_status_and_log_but_without_the_teardown(
    supervised: bool,
) -> None:
    import subprocess

    code = _TEARDOWN_PROBE.replace("PARENT", "os.getppid()" if supervised else "None")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "last words" in done.stderr and "probe down" in done.stderr
    # Alone (a node on a robot) it ends as any program does; under a supervisor, at once.
    assert ("teardown ran" in done.stderr) is not supervised, done.stderr[-2000:]


async def replies_until(bus: ZenohBus, key: str, want: int, tries: int = 100) -> list[Sample]:
    """Query ``key`` until ``want`` replies come (a new queryable takes a moment to be
    known at the router). Bounded: returns the last answer after ``tries``."""
    replies: list[Sample] = []
    for _ in range(tries):
        replies = await bus.query(key, timeout_s=1.0)
        if len(replies) >= want:
            return replies
        await asyncio.sleep(0.02)
    return replies


@pytest.mark.asyncio
async def test_a_queryable_answers_on_the_loop_and_none_means_no_reply(net: Net) -> None:
    async with asyncio.timeout(TEST_S):
        loop = asyncio.get_running_loop()
        asked: list[str] = []

        def answer(key: str) -> bytes | None:
            assert asyncio.get_running_loop() is loop  # the node's state is safe to read
            asked.append(key)
            return None if key.endswith("/r9") else f"map of {key}".encode()

        net.a.declare_queryable("maps/*", answer)
        replies = await replies_until(net.b, "maps/r1", 1)
        assert [(s.key, s.payload) for s in replies] == [("maps/r1", b"map of maps/r1")]
        assert await net.b.query("maps/r9", timeout_s=1.0) == []  # asked, no reply
        assert "maps/r9" in asked
        assert await net.b.query("nothing/here", timeout_s=1.0) == []  # no queryable at all
        await timed_close(net.a)
        assert await net.b.query("maps/r1", timeout_s=1.0) == []


@pytest.mark.asyncio
async def test_a_late_receiver_asks_for_the_whole_map_and_a_lost_update_is_repaired(
    net: Net,
) -> None:
    """Maps as tiles over real Zenoh: a receiver that comes after the first updates asks
    the sender's queryable for the whole map; an update lost on the way (never published
    here) is noticed by its seq and repaired the same way."""
    import numpy as np

    from rgx.algo.grid import FREE, UNKNOWN, OccupancyGrid
    from rgx.protocol import DropCounter, GridPayload, MapTiles, MapUpdate, decode, encode
    from rgx.transport.maplink import MapLink

    def seen(upto: int) -> OccupancyGrid:
        cells = np.full((300, 500), UNKNOWN, dtype=np.int8)
        cells[:, : 40 * upto] = FREE
        return OccupancyGrid(cells, 0.1)

    sender = MapLink(net.a, DropCounter(), lambda key, m: None)
    delivered: list[MapUpdate] = []
    arrived = asyncio.Event()

    def deliver(key: str, m: MapUpdate) -> None:
        delivered.append(m)
        arrived.set()

    receiver = MapLink(net.b, DropCounter(), deliver)

    def send(i: int, *, publish: bool = True) -> None:
        update = MapUpdate(source="r1", seq=i, t=float(i), grid=GridPayload.wrap(seen(i)))
        payload = encode(sender.outgoing(update))
        if publish:
            net.a.publish("maps/r1", payload)

    async def next_tiles(sub: Subscription, i: int) -> Sample:
        """The sample of update ``i`` (sent at t = i): probes, and updates sent before the
        subscription that the router still delivers (seen on a loaded machine), are
        passed over."""
        while (s := await sub.get()) is not None:
            if s.payload != PROBE and decode(s.payload, MapTiles).t >= i:
                return s
        raise AssertionError("the subscription ended")

    async with asyncio.timeout(TEST_S):
        for i in range(1, 4):  # before the receiver listens
            send(i)
        sub = net.b.subscribe("maps/r1")
        await until_connected(net.a, [sub], "maps/r1")
        send(4)
        s = await next_tiles(sub, 4)
        assert receiver.receive(s.key, decode(s.payload, MapTiles)) is None  # came late
        await arrived.wait()
        arrived.clear()
        np.testing.assert_array_equal(delivered[-1].grid.to_grid().data, seen(4).data)
        send(5, publish=False)  # lost
        send(6)
        s = await next_tiles(sub, 6)
        assert receiver.receive(s.key, decode(s.payload, MapTiles)) is None  # a gap
        await arrived.wait()  # asked again a second after the first question
        np.testing.assert_array_equal(delivered[-1].grid.to_grid().data, seen(6).data)
        assert receiver.snapshots_asked == 2 and sender.snapshots_served == 2
    await receiver.aclose()
    await sender.aclose()
