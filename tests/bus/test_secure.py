"""A secure team (rgx.transport.secure) over real Zenoh sessions on loopback TLS: the right
identities exchange messages on their own keys; a robot's forged messages, subscriptions and
tokens are dropped at the router; sessions without valid credentials cannot open at all.

Every negative check has a positive control: a legitimate message on the same key reaches
the same subscriber, and the forger's own later message on an allowed key arrives (so the
forged one, sent before it on the same link, would have arrived by then) before the test
listens :data:`QUIET_S` more seconds for anything forged.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import socket
import stat
import time
from collections.abc import AsyncIterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import pytest
import pytest_asyncio

from rgx.transport.bus import (
    Sample,
    Subscription,
    ZenohBus,
    ZenohConfig,
    ZenohOpenError,
    serve_router,
)
from rgx.transport.secure import (
    ROBOT_GRANT,
    ROLE_GRANTS,
    SecureSetup,
    access_control,
    make_secure_setup,
    permissions,
)

REPO = Path(__file__).resolve().parents[2]
ROBOTS = ("r1", "r2")
CONNECT_MS = 1500
QUIET_S = 1.0
"""How long a forged message is waited for once the forger's control message has arrived."""
SETUP_S = 10.0
TEST_S = 15.0
GENUINE, FORGED, CONTROL = b"genuine", b"forged", b"control"


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def config(setup: SecureSetup, identity: str, **fields: Any) -> ZenohConfig:
    return ZenohConfig(
        connect=(setup.endpoint,),
        config_file=str(setup.config_for(identity)),
        connect_timeout_ms=CONNECT_MS,
        **fields,
    )


def load(path: Path) -> dict[str, Any]:
    """A generated configuration: ``//`` header lines, then JSON."""
    text = "".join(line for line in path.read_text().splitlines(True) if not line.startswith("//"))
    conf: dict[str, Any] = json.loads(text)
    return conf


@pytest.fixture
def setup(tmp_path: Path) -> SecureSetup:
    return make_secure_setup(tmp_path / "secure", ROBOTS, port=free_port())


@pytest_asyncio.fixture
async def router(setup: SecureSetup) -> AsyncIterator[None]:
    stop, ready = asyncio.Event(), asyncio.Event()
    cfg = ZenohConfig(mode="router", listen=(setup.endpoint,), config_file=str(setup.router_config))
    task = asyncio.create_task(serve_router(cfg, stop, ready=ready))
    try:
        waiting = asyncio.create_task(ready.wait())
        await asyncio.wait({task, waiting}, timeout=SETUP_S, return_when=asyncio.FIRST_COMPLETED)
        waiting.cancel()
        if task.done():
            task.result()  # the router failed: raise its error
        assert ready.is_set(), "the router did not start"
        yield
    finally:
        stop.set()
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(task, SETUP_S)


@pytest_asyncio.fixture
async def team(setup: SecureSetup, router: None) -> AsyncIterator[dict[str, ZenohBus]]:
    """One open session per identity (sim, center, team, r1, r2)."""
    buses: dict[str, ZenohBus] = {}
    try:
        async with asyncio.timeout(SETUP_S):
            for who in setup.identities:
                buses[who] = await ZenohBus.open(config(setup, who))
        yield buses
    finally:
        for bus in buses.values():
            await bus.aclose()


async def next_on(sub: Subscription, key: str, payload: bytes, wait_s: float) -> bool:
    """Whether ``payload`` arrives on exactly ``key`` within ``wait_s`` (others skipped)."""
    with contextlib.suppress(TimeoutError):
        async with asyncio.timeout(wait_s):
            while (s := await sub.get()) is not None:
                if s.key == key and s.payload == payload:
                    return True
    return False


async def delivered(bus: ZenohBus, key: str, *subs: Subscription, tries: int = 100) -> None:
    """Publish GENUINE on ``key`` until every one of ``subs`` has received it (a message sent
    before a subscription has reached the router is lost). Fails after ``tries``."""
    pending = list(subs)
    for _ in range(tries):
        bus.publish(key, GENUINE)
        pending = [s for s in pending if not await next_on(s, key, GENUINE, 0.03)]
        if not pending:
            return
    raise AssertionError(f"{len(pending)} subscription(s) never received {key}")


async def record_until_control(
    bus: ZenohBus, key: str, subs: Sequence[Subscription], watcher: Subscription
) -> list[Sample]:
    """Publish CONTROL on ``key`` until ``watcher`` receives it, then listen QUIET_S more
    seconds: every sample that reached ``subs`` (``watcher`` among them) meanwhile."""
    seen: list[Sample] = []

    async def drain(wait_s: float) -> None:
        for sub in subs:
            first = await sub.get(wait_s if sub is watcher else 0)
            while first is not None:
                seen.append(first)
                first = sub.get_nowait()

    for _ in range(100):
        bus.publish(key, CONTROL)
        await drain(0.03)
        if any(s.key == key and s.payload == CONTROL for s in seen):
            break
    else:
        raise AssertionError(f"the control message on {key} never arrived")
    deadline = time.monotonic() + QUIET_S
    while (left := deadline - time.monotonic()) > 0:
        await drain(min(left, 0.1))
    return seen


async def tokens_seen(watch: Subscription, expected: set[str], wait_s: float) -> set[str]:
    """The tokens alive once ``expected`` are all alive (or after ``wait_s``)."""
    alive: set[str] = set()
    with contextlib.suppress(TimeoutError):
        async with asyncio.timeout(wait_s):
            while not expected <= alive:
                s = await watch.get()
                assert s is not None
                (alive.add if s.payload == b"1" else alive.discard)(s.key)
    return alive


# -- the generated files -------------------------------------------------------------------


def test_files_compose_with_zenoh_config_and_secrets_are_private(setup: SecureSetup) -> None:
    assert setup.endpoint.startswith("tls/127.0.0.1:")
    assert setup.identities == ("sim", "center", "team", *ROBOTS)
    for who in setup.identities:
        conf = config(setup, who).to_zenoh()  # rgx writes its settings over the file
        assert conf.get_json("mode") == '"client"'
        assert conf.get_json("connect/endpoints") == json.dumps([setup.endpoint])
        assert conf.get_json("transport/link/protocols") == '["tls"]'
        assert conf.get_json("transport/link/tls/enable_mtls") == "true"
        assert conf.get_json("transport/link/tls/root_ca_certificate") == json.dumps(
            str(setup.ca_certificate)
        )
        assert conf.get_json("transport/auth/usrpwd/user") == json.dumps(who)
    router_cfg = ZenohConfig(
        mode="router", listen=(setup.endpoint,), config_file=str(setup.router_config)
    )
    conf = router_cfg.to_zenoh()
    assert conf.get_json("listen/endpoints") == json.dumps([setup.endpoint])
    assert conf.get_json("transport/link/tls/enable_mtls") == "true"
    assert json.loads(conf.get_json("access_control/enabled")) is True
    assert json.loads(conf.get_json("access_control/default_permission")) == "deny"

    private = [setup.folder / "users.txt", setup.folder / "router-key.pem"]
    private += [setup.config_for(who) for who in setup.identities]
    private += [setup.folder / f"{who}-key.pem" for who in setup.identities]
    for path in private:
        assert stat.S_IMODE(path.stat().st_mode) & 0o077 == 0, path
    passwords = [load(setup.config_for(w))["transport"]["auth"]["usrpwd"] for w in ROBOTS]
    assert passwords[0]["password"] != passwords[1]["password"]
    with pytest.raises(KeyError):
        setup.config_for("r3")


@pytest.mark.parametrize(
    "robots", [["sim"], ["r1", "r1"], ["global"], ["R1"], ["team"], ["router"]]
)
def test_bad_robot_ids_are_refused(tmp_path: Path, robots: list[str]) -> None:
    with pytest.raises(ValueError, match="robot ids"):
        make_secure_setup(tmp_path / "s", robots, port=7447)


def test_a_folder_in_use_is_refused(tmp_path: Path) -> None:
    (tmp_path / "old.txt").write_text("x")
    with pytest.raises(FileExistsError):
        make_secure_setup(tmp_path, ROBOTS, port=7447)


def test_the_rule_table_becomes_the_routers_access_rules() -> None:
    table = permissions(["r7"])
    assert table["r7"].put == (
        "progress/r7",
        "nav/goal/r7",
        "pose/r7",
        "maps/r7",
        "nav/result/r7",
    )
    assert table["r7"] == ROBOT_GRANT.for_robot("r7")
    assert {k: table[k] for k in ROLE_GRANTS} == dict(ROLE_GRANTS)
    acl = access_control(table)
    rules = {r["id"]: r for r in acl["rules"]}
    assert rules["r7: put"]["key_exprs"] == list(table["r7"].put)
    assert rules["sim: deny put"] == {
        "id": "sim: deny put",
        "permission": "deny",
        "flows": ["ingress"],
        "messages": ["put"],
        "key_exprs": ["maps/global"],
    }
    assert {s["id"] for s in acl["subjects"]} == {"sim", "center", "team", "r7"}


def test_the_grants_let_exactly_the_topic_tables_publishers_publish() -> None:
    """The router's grants and the wire's topic table (rgx.protocol.TOPICS) say the same
    of who publishes what: every key a grant lets an identity publish on is a topic that
    lists the identity's role, and every role a topic lists may publish on it."""
    from rgx.protocol import TOPICS, topic_of

    table = permissions(["r7"])
    role = {name: ("robot" if name == "r7" else name) for name in table}
    granted: set[tuple[str, str]] = set()
    for name, grant in table.items():
        for key in grant.put:
            concrete = key.replace("*", "r7")
            topic = topic_of(concrete)
            assert topic is not None, f"{name} may publish on {key}, which carries nothing"
            assert role[name] in topic.publishers, f"{name} may publish on {key}"
            granted.add((topic.key, role[name]))
    for topic in TOPICS:
        for publisher in topic.publishers:
            assert (topic.key, publisher) in granted, f"{publisher} cannot publish {topic.key}"
    center_only = set(ROLE_GRANTS["sim"].deny_put)
    assert center_only == {"maps/global"}  # the one key of maps/* that the sim may not put
    # Who answers for a map (its whole picture) is who sends it: the same table.
    for name, grant in table.items():
        assert set(grant.serve) <= {k for k in grant.put if k.startswith("maps/")}, name
        assert set(grant.ask) <= set(grant.subscribe) | {"maps/*"}, name


def test_deploy_secure_examples_load_and_match_the_rule_table() -> None:
    import zenoh

    folder = REPO / "deploy" / "secure"
    for name in ("router.json5", "client-r1.json5", "center.json5"):
        zenoh.Config.from_file(str(folder / name))  # raises if Zenoh refuses the file
    router = zenoh.Config.from_file(str(folder / "router.json5"))
    generated = {"access_control": access_control(permissions(ROBOTS))}
    expected = zenoh.Config.from_json5(json.dumps(generated))
    assert router.get_json("access_control") == expected.get_json("access_control")


# -- a team on a secure router -------------------------------------------------------------


@pytest.mark.asyncio
async def test_every_identity_reaches_its_readers_on_its_own_keys(
    team: dict[str, ZenohBus],
) -> None:
    sim, center, r1, monitor = team["sim"], team["center"], team["r1"], team["team"]
    async with asyncio.timeout(TEST_S):
        everything = monitor.subscribe("**", depth=4096)
        r1_reads = {k: r1.subscribe(k) for k in ("subtask/r1", "maps/*", "pose/*", "cmd")}
        r1_reads |= {k: r1.subscribe(k) for k in ("nav/result/r1", "clock")}
        sim_reads = {k: sim.subscribe(k) for k in ("nav/goal/*", "cmd", "maps/global")}
        center_reads = {k: center.subscribe(k) for k in ("maps/*", "pose/*", "progress/*", "cmd")}
        # What each one publishes, and who must receive it.
        await delivered(sim, "clock", r1_reads["clock"], everything)
        await delivered(sim, "pose/r2", r1_reads["pose/*"], center_reads["pose/*"], everything)
        await delivered(sim, "maps/r2", r1_reads["maps/*"], center_reads["maps/*"], everything)
        await delivered(sim, "nav/result/r1", r1_reads["nav/result/r1"], everything)
        await delivered(center, "subtask/r1", r1_reads["subtask/r1"], everything)
        await delivered(center, "maps/global", r1_reads["maps/*"], sim_reads["maps/global"])
        await delivered(center, "status/center", everything)
        await delivered(r1, "progress/r1", center_reads["progress/*"], everything)
        await delivered(r1, "nav/goal/r1", sim_reads["nav/goal/*"], everything)
        await delivered(r1, "pose/r1", center_reads["pose/*"], everything)  # a real robot's
        await delivered(r1, "maps/r1", center_reads["maps/*"], everything)
        await delivered(
            monitor, "cmd", r1_reads["cmd"], sim_reads["cmd"], center_reads["cmd"], everything
        )

        tokens = {"alive/sim", "alive/center", "alive/team", "alive/client/r1", "alive/router"}
        live = monitor.watch_liveliness("alive/**")
        for who, key in [("sim", "alive/sim"), ("center", "alive/center"), ("team", "alive/team")]:
            team[who].declare_liveliness(key)
        r1.declare_liveliness("alive/client/r1")
        assert await tokens_seen(live, tokens, 5.0) == tokens
        # A watch that starts once they are all alive is told about them (history).
        assert await tokens_seen(team["r2"].watch_liveliness("alive/**"), tokens, 5.0) == tokens


@pytest.mark.asyncio
async def test_a_robot_cannot_publish_for_another_robot_or_for_the_center(
    team: dict[str, ZenohBus],
) -> None:
    sim, center, r1, monitor = team["sim"], team["center"], team["r1"], team["team"]
    forged_keys = ["pose/r2", "subtask/r1", "subtask/r2", "status/center", "clock", "cmd"]
    async with asyncio.timeout(TEST_S):
        everything = monitor.subscribe("**", depth=4096)
        commands = center.subscribe("cmd")
        live = monitor.watch_liveliness("alive/**")
        # Controls: these keys do reach the monitor from their legitimate publishers.
        await delivered(sim, "pose/r2", everything)
        await delivered(sim, "clock", everything)
        for key in ("subtask/r1", "subtask/r2", "status/center"):
            await delivered(center, key, everything)
        await delivered(monitor, "cmd", commands)

        for key in forged_keys:
            r1.publish(key, FORGED)
        for key in ("alive/center", "alive/sim", "alive/client/r2", "alive/team"):
            r1.declare_liveliness(key)  # forged tokens
        r1.declare_liveliness("alive/client/r1")  # its own, after them on the same link
        seen = await record_until_control(r1, "progress/r1", [everything, commands], everything)
        assert [s.key for s in seen if s.payload == FORGED] == []
        assert await tokens_seen(live, {"alive/client/r1"}, 5.0) == {
            "alive/client/r1",
            "alive/router",
        }


@pytest.mark.asyncio
async def test_only_the_center_publishes_the_global_map(team: dict[str, ZenohBus]) -> None:
    sim, center, r1, monitor = team["sim"], team["center"], team["r1"], team["team"]
    async with asyncio.timeout(TEST_S):
        everything = monitor.subscribe("**", depth=4096)
        await delivered(center, "maps/global", everything)  # the center can
        r1.publish("maps/global", FORGED)
        sim.publish("maps/global", FORGED)  # the sim's maps/* allow does not cover it
        seen = await record_until_control(r1, "progress/r1", [everything], everything)
        seen += await record_until_control(sim, "maps/r1", [everything], everything)
        assert [s.key for s in seen if s.payload == FORGED] == []
        assert any(s.key == "maps/r1" and s.payload == CONTROL for s in seen)  # sim: maps/*


@pytest.mark.asyncio
async def test_only_a_maps_sender_answers_for_it(team: dict[str, ZenohBus]) -> None:
    """The queryables that answer with a whole map: the sim for the robots' maps, the
    center for the merged map; a robot for its own map only, and nobody else. The askers
    hold no queryable of their own (a session's query reaches its own queryables without
    the router)."""
    sim, center, r1, monitor = team["sim"], team["center"], team["r1"], team["team"]

    async def answers(asker: ZenohBus, key: str, want: int) -> list[bytes]:
        got: list[bytes] = []
        for _ in range(100):  # a new queryable takes a moment to be known
            got = [s.payload for s in await asker.query(key, timeout_s=1.0)]
            if len(got) >= want:
                break
            await asyncio.sleep(0.02)
        return got

    async with asyncio.timeout(TEST_S):
        for key in ("maps/r3", "maps/global"):  # forged answers: refused at the router
            r1.declare_queryable(key, lambda key: FORGED)
        sim.declare_queryable("maps/global", lambda key: FORGED)
        sim.declare_queryable("maps/r2", lambda key: b"sim " + key.encode())  # the control
        assert await answers(monitor, "maps/r2", 1) == [b"sim maps/r2"]
        # The forged queryables were declared before the control, on the same links.
        assert await monitor.query("maps/r3", timeout_s=1.0) == []
        assert await monitor.query("maps/global", timeout_s=1.0) == []
        center.declare_queryable("maps/global", lambda key: b"center " + key.encode())
        r1.declare_queryable("maps/r1", lambda key: b"r1 " + key.encode())
        assert await answers(monitor, "maps/global", 1) == [b"center maps/global"]
        assert await answers(center, "maps/r1", 1) == [b"r1 maps/r1"]
        assert await answers(center, "maps/r2", 1) == [b"sim maps/r2"]


@pytest.mark.asyncio
async def test_a_robot_cannot_subscribe_to_another_robots_keys(
    team: dict[str, ZenohBus],
) -> None:
    center, r1, r2 = team["center"], team["r1"], team["r2"]
    async with asyncio.timeout(TEST_S):
        spying = [r1.subscribe(k) for k in ("subtask/r2", "subtask/*", "progress/*", "**")]
        own = r1.subscribe("subtask/r1")  # declared after the others, on the same link
        await delivered(center, "subtask/r2", r2.subscribe("subtask/r2"))
        await delivered(center, "subtask/r1", own)  # after subtask/r2, on the same link
        await delivered(r2, "progress/r2", center.subscribe("progress/*"))
        await asyncio.sleep(QUIET_S)
    # A refused subscription is never registered at the router; the session itself still
    # hands it what an accepted one (subtask/r1) brings in, which r1 may read anyway.
    assert {s.key for s in drain(spying)} <= {"subtask/r1"}


@pytest.mark.asyncio
async def test_one_identitys_certificate_with_anothers_password_grants_nothing(
    setup: SecureSetup, team: dict[str, ZenohBus], tmp_path: Path
) -> None:
    # r1's certificate and r2's user and password: both valid, so the session opens, but
    # no subject at the router is (username r2 AND common name r1).
    conf = load(setup.config_for("r1"))
    conf["transport"]["auth"] = load(setup.config_for("r2"))["transport"]["auth"]
    path = tmp_path / "mixed.json5"
    path.write_text(json.dumps(conf))
    r2, monitor = team["r2"], team["team"]
    async with asyncio.timeout(TEST_S):
        mixed = await ZenohBus.open(
            ZenohConfig(
                connect=(setup.endpoint,), config_file=str(path), connect_timeout_ms=CONNECT_MS
            )
        )
        try:
            everything = monitor.subscribe("**", depth=4096)
            live = monitor.watch_liveliness("alive/**")
            stolen = mixed.subscribe("subtask/r2")
            await delivered(r2, "progress/r2", everything)  # the key arrives from r2 itself
            await delivered(team["center"], "subtask/r2", r2.subscribe("subtask/r2"))
            for key in ("progress/r2", "pose/r2", "progress/r1"):
                mixed.publish(key, FORGED)
            mixed.declare_liveliness("alive/center")
            # No control can come from this session (it may send nothing): the legitimate
            # r2 publishes after it, and the monitor listens QUIET_S more.
            seen = await record_until_control(r2, "progress/r2", [everything], everything)
            assert [s.key for s in seen if s.payload == FORGED] == []
            assert drain([stolen]) == []
            assert {(s.key, s.payload) for s in drain([live])} == {("alive/router", b"1")}
        finally:
            await mixed.aclose()


def drain(subs: Sequence[Subscription]) -> list[Sample]:
    """Every sample already queued in ``subs``."""
    out: list[Sample] = []
    for sub in subs:
        while (s := sub.get_nowait()) is not None:
            out.append(s)
    return out


# -- sessions that must not open -----------------------------------------------------------


@pytest.mark.asyncio
async def test_sessions_without_valid_credentials_cannot_open(
    setup: SecureSetup, router: None, tmp_path: Path
) -> None:
    other = make_secure_setup(tmp_path / "other", ROBOTS, port=free_port())
    good = load(setup.config_for("r1"))
    tls, auth = good["transport"]["link"]["tls"], good["transport"]["auth"]["usrpwd"]

    def variant(name: str, tls_: dict[str, Any], auth_: dict[str, Any] | None) -> ZenohConfig:
        conf = json.loads(json.dumps(good))
        conf["transport"]["link"]["tls"] = tls_
        if auth_ is None:
            del conf["transport"]["auth"]
        else:
            conf["transport"]["auth"]["usrpwd"] = auth_
        path = tmp_path / f"{name}.json5"
        path.write_text(json.dumps(conf))
        return ZenohConfig(
            connect=(setup.endpoint,), config_file=str(path), connect_timeout_ms=CONNECT_MS
        )

    no_cert = {"root_ca_certificate": tls["root_ca_certificate"]}
    foreign = {
        **tls,
        "connect_certificate": str(other.folder / "r1.pem"),
        "connect_private_key": str(other.folder / "r1-key.pem"),
    }
    cases = {
        "no password": variant("nopw", tls, None),
        "wrong password": variant("wrongpw", tls, {**auth, "password": "guess"}),
        "another identity's password": variant(
            "r2pw",
            tls,
            {
                **auth,
                "password": load(setup.config_for("r2"))["transport"]["auth"]["usrpwd"]["password"],
            },
        ),
        "no client certificate": variant("nocert", no_cert, auth),
        "a certificate from another CA": variant("foreign", foreign, auth),
        "does not trust the CA": variant(
            "untrusting", {**tls, "root_ca_certificate": str(other.ca_certificate)}, auth
        ),
        "plain TCP": ZenohConfig(
            connect=(setup.endpoint.replace("tls/", "tcp/"),), connect_timeout_ms=CONNECT_MS
        ),
    }

    async def attempt(cfg: ZenohConfig) -> tuple[bool, float]:
        t0 = time.monotonic()
        try:
            bus = await ZenohBus.open(cfg)
        except ZenohOpenError:
            return False, time.monotonic() - t0
        await bus.aclose()
        return True, time.monotonic() - t0

    # Every refused open holds a worker thread for CONNECT_MS: enough threads for all at once.
    asyncio.get_running_loop().set_default_executor(ThreadPoolExecutor(len(cases) + 1))
    async with asyncio.timeout(TEST_S):
        opened, _ = await attempt(config(setup, "r1"))
        assert opened, "the control: r1's own configuration opens"
        results = await asyncio.gather(*(attempt(cfg) for cfg in cases.values()))
    assert {name: ok for name, (ok, _) in zip(cases, results, strict=True)} == dict.fromkeys(
        cases, False
    )
    slowest = max(elapsed for _, elapsed in results)
    assert slowest < CONNECT_MS / 1000 + 2.5, f"a refused open took {slowest:.1f} s"


@pytest.mark.asyncio
async def test_the_secure_router_refuses_to_listen_on_plain_tcp(setup: SecureSetup) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cfg = ZenohConfig(mode="router", listen=(endpoint,), config_file=str(setup.router_config))
    async with asyncio.timeout(TEST_S):
        with pytest.raises(ZenohOpenError, match="Unsupported protocol"):
            await serve_router(cfg, asyncio.Event())


@pytest.mark.asyncio
async def test_rgx_stop_reaches_a_secure_team_with_only_its_config_file(
    setup: SecureSetup, team: dict[str, ZenohBus]
) -> None:
    """The team identity's file names the TLS endpoint: no --connect is needed (a default
    plain-TCP endpoint must not replace it), and the center hears the command."""
    import sys

    commands = team["center"].subscribe("cmd", policy="fifo", depth=16)
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "rgx", "stop", "--zenoh-config", str(setup.config_for("team")),
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE,
    )  # fmt: skip
    out, err = await asyncio.wait_for(proc.communicate(), 60)
    assert proc.returncode == 0, err.decode()[-2000:]
    assert out.decode().strip() == "sent stop"
    sample = await commands.get(wait_s=5.0)
    assert sample is not None and sample.key == "cmd"
