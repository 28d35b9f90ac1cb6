"""The transport seam: a small asynchronous publish/subscribe interface.

Two implementations: :class:`InMemoryBus` (tests, benchmarks, one process) and
:class:`ZenohBus` (the only code in rgx that imports zenoh). Both deliver each subscriber's
samples through its own bounded queue on the event loop; a callback never blocks and never
runs user code on a foreign thread.

Queue policies: ``"latest"`` keeps only the newest ``depth`` samples (state topics: maps,
poses, progress), ``"fifo"`` keeps the oldest and drops new samples when full (commands,
goals, results, subtasks), counting what it drops.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import re
import threading
from collections import deque
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any, Final, Literal, Protocol

if TYPE_CHECKING:  # zenoh itself is imported lazily, where a session is opened
    import zenoh

log = logging.getLogger("rgx.bus")

QueuePolicy = Literal["latest", "fifo"]


@dataclass(frozen=True)
class Sample:
    """One received message: its key expression and raw payload."""

    key: str
    payload: bytes


@dataclass(frozen=True)
class LivelinessEvent:
    """A liveliness token appeared (``alive``) or disappeared."""

    key: str
    alive: bool


class Subscription:
    """An async iterator of samples fed from any thread through the event loop."""

    def __init__(
        self,
        loop: asyncio.AbstractEventLoop,
        policy: QueuePolicy,
        depth: int,
        on_close: Callable[[], None] = lambda: None,
    ) -> None:
        if depth < 1:
            raise ValueError("queue depth must be >= 1")
        self._loop = loop
        self._policy = policy
        self._items: deque[Sample] = deque()
        self._depth = depth
        self._ready = asyncio.Event()
        self._closed = False
        self._on_close = on_close
        self.dropped = 0

    # Called on the event loop thread only (see deliver_threadsafe).
    def _deliver(self, sample: Sample) -> None:
        if self._closed:
            return
        if len(self._items) >= self._depth:
            self.dropped += 1
            if self._policy == "fifo":
                return
            self._items.popleft()
        self._items.append(sample)
        self._ready.set()

    def deliver_threadsafe(self, sample: Sample) -> None:
        """Hand a sample to the loop from any thread (a Zenoh callback); never blocks."""
        with contextlib.suppress(RuntimeError):  # the loop is closed: the process is ending
            self._loop.call_soon_threadsafe(self._deliver, sample)

    @property
    def pending(self) -> int:
        """Samples received and not yet taken."""
        return len(self._items)

    def get_nowait(self) -> Sample | None:
        if not self._items:
            self._ready.clear()
            return None
        return self._items.popleft()

    async def get(self, wait_s: float | None = None) -> Sample | None:
        """The next sample, or None after ``wait_s`` seconds or once closed."""
        while not self._items:
            if self._closed:
                return None
            self._ready.clear()
            try:
                async with asyncio.timeout(wait_s):
                    await self._ready.wait()
            except TimeoutError:
                return None
        return self._items.popleft()

    def __aiter__(self) -> AsyncIterator[Sample]:
        return self._iterate()

    async def _iterate(self) -> AsyncIterator[Sample]:
        while True:
            s = await self.get()
            if s is None:
                return
            yield s

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """End the iteration (queued samples are still returned first); idempotent."""
        if not self._closed:
            self._closed = True
            self._ready.set()
            self._on_close()


class Bus(Protocol):
    """What a node needs from the transport."""

    def publish(self, key: str, payload: bytes) -> None:
        """Send without blocking the event loop (may drop under congestion)."""

    def subscribe(
        self, key_expr: str, *, policy: QueuePolicy = "fifo", depth: int = 64
    ) -> Subscription:
        """Samples on keys matching ``key_expr`` (``*`` one chunk, ``**`` any chunks)."""

    def declare_liveliness(self, key: str) -> None:
        """Hold a liveliness token on ``key`` until the bus closes."""

    def watch_liveliness(self, key_expr: str, *, depth: int = 256) -> Subscription:
        """Liveliness changes matching ``key_expr``: samples whose payload is b"1" (alive)
        or b"0" (gone); tokens alive at the time of the call are reported first."""

    def declare_queryable(self, key_expr: str, answer: Answer) -> None:
        """Answer queries on keys matching ``key_expr`` until the bus closes: ``answer(key)``
        runs on the event loop and gives the reply's payload, or None for no reply."""

    async def query(self, key: str, *, timeout_s: float = 2.0) -> list[Sample]:
        """The replies of every queryable matching ``key`` (none if there is none),
        within ``timeout_s``."""

    async def aclose(self) -> None:
        """Undeclare everything and close the session."""


Answer = Callable[[str], bytes | None]
"""A queryable's answer to a query on a key: the reply's payload, or None for none."""


def key_matches(key_expr: str, key: str) -> bool:
    """Zenoh-style matching: ``*`` is exactly one chunk, ``**`` zero or more chunks."""
    pat = key_expr.split("/")
    parts = key.split("/")

    def match(i: int, j: int) -> bool:
        if i == len(pat):
            return j == len(parts)
        if pat[i] == "**":
            return any(match(i + 1, jj) for jj in range(j, len(parts) + 1))
        if j == len(parts):
            return False
        if pat[i] in ("*", parts[j]):
            return match(i + 1, j + 1)
        return False

    return match(0, 0)


@dataclass(eq=False)
class InMemoryBus:
    """All subscribers of one process share this object; publishing delivers on the loop.

    ``hub`` lets several InMemoryBus objects (one per simulated node) see each other, as
    processes on one Zenoh router do; liveliness tokens vanish when their bus closes.
    """

    hub: InMemoryHub = field(default_factory=lambda: InMemoryHub())
    _subs: list[tuple[str, Subscription]] = field(default_factory=list)
    _live_subs: list[tuple[str, Subscription]] = field(default_factory=list)
    _tokens: list[str] = field(default_factory=list)
    _queryables: list[tuple[str, Answer]] = field(default_factory=list)
    closed: bool = False

    def __post_init__(self) -> None:
        self.hub.buses.append(self)

    def publish(self, key: str, payload: bytes) -> None:
        if self.closed:
            return
        sample = Sample(key, bytes(payload))
        for bus in self.hub.buses:
            for expr, sub in bus._subs:
                if key_matches(expr, key):
                    sub.deliver_threadsafe(sample)

    def subscribe(
        self, key_expr: str, *, policy: QueuePolicy = "fifo", depth: int = 64
    ) -> Subscription:
        loop = asyncio.get_running_loop()
        entry: list[tuple[str, Subscription]] = []
        sub = Subscription(loop, policy, depth, on_close=lambda: self._forget(self._subs, entry))
        if self.closed:  # as on a closed Zenoh bus: an iteration that ends at once
            sub.close()
            return sub
        entry.append((key_expr, sub))
        self._subs.append(entry[0])
        return sub

    def declare_queryable(self, key_expr: str, answer: Answer) -> None:
        if not self.closed:
            self._queryables.append((key_expr, answer))

    async def query(self, key: str, *, timeout_s: float = 2.0) -> list[Sample]:
        if self.closed:
            return []
        await asyncio.sleep(0)  # a reply comes later, as over a network
        out = []
        for bus in list(self.hub.buses):
            for expr, answer in list(bus._queryables):
                if key_matches(expr, key) or key_matches(key, expr):
                    try:
                        payload = answer(key)
                    except Exception:  # as a Zenoh queryable that fails: no reply
                        log.exception("queryable %s failed", expr)
                        continue
                    if payload is not None:
                        out.append(Sample(key, bytes(payload)))
        return out

    def declare_liveliness(self, key: str) -> None:
        if self.closed:  # a token must not outlive its bus
            return
        self._tokens.append(key)
        self.hub.liveliness(key, alive=True)

    def watch_liveliness(self, key_expr: str, *, depth: int = 256) -> Subscription:
        loop = asyncio.get_running_loop()
        entry: list[tuple[str, Subscription]] = []
        sub = Subscription(
            loop, "fifo", depth, on_close=lambda: self._forget(self._live_subs, entry)
        )
        if self.closed:
            sub.close()
            return sub
        entry.append((key_expr, sub))
        self._live_subs.append(entry[0])
        for bus in self.hub.buses:
            for token in bus._tokens:
                if key_matches(key_expr, token):
                    sub.deliver_threadsafe(Sample(token, b"1"))
        return sub

    @staticmethod
    def _forget(
        registry: list[tuple[str, Subscription]], entry: list[tuple[str, Subscription]]
    ) -> None:
        with contextlib.suppress(ValueError, IndexError):  # not registered (bus closed)
            registry.remove(entry[0])

    async def aclose(self) -> None:
        if self.closed:
            return
        self.closed = True
        for _, sub in list(self._subs) + list(self._live_subs):
            sub.close()
        self._queryables.clear()
        tokens, self._tokens = self._tokens, []
        for token in tokens:
            self.hub.liveliness(token, alive=False)
        with contextlib.suppress(ValueError):
            self.hub.buses.remove(self)


@dataclass(eq=False)
class InMemoryHub:
    """The shared medium of several :class:`InMemoryBus` objects (a router, in effect)."""

    buses: list[InMemoryBus] = field(default_factory=list)

    def bus(self) -> InMemoryBus:
        return InMemoryBus(hub=self)

    def liveliness(self, key: str, *, alive: bool) -> None:
        for bus in self.buses:
            for expr, sub in bus._live_subs:
                if key_matches(expr, key):
                    sub.deliver_threadsafe(Sample(key, b"1" if alive else b"0"))


# -- Zenoh ---------------------------------------------------------------------------------

ZenohMode = Literal["client", "peer", "router"]

CLOSE_TIMEOUT_S: Final = 3.0
"""How long :meth:`ZenohBus.aclose` waits for the session to close before abandoning it."""

_PROTO = re.compile(r"[a-z][a-z0-9+.-]*")
_IP_PROTOS = frozenset({"tcp", "udp", "tls", "quic", "ws"})
_PORT = re.compile(r".+:[0-9]{1,5}")
_KE_SPECIAL = frozenset("*$?#")


def _check_endpoint(endpoint: str, what: str) -> None:
    """Raise ValueError unless ``endpoint`` looks like ``proto/address`` (``tcp/host:7447``)."""
    example = "e.g. 'tcp/192.168.1.10:7447' or 'unixsock-stream//tmp/rgx.sock'"
    proto, sep, address = endpoint.partition("/")
    if not sep or not _PROTO.fullmatch(proto) or not address:
        raise ValueError(f"{what} endpoint {endpoint!r} must look like 'proto/address', {example}")
    locator = re.split(r"[#?]", address, maxsplit=1)[0]
    if proto in _IP_PROTOS and not _PORT.fullmatch(locator):
        raise ValueError(f"{what} endpoint {endpoint!r} needs a port ('{proto}/host:port')")


@dataclass(frozen=True)
class ZenohConfig:
    """How a process joins the Zenoh network; validated on construction (ValueError).

    ``config_file`` (a JSON5 Zenoh configuration: TLS, authentication, access control...) is
    loaded first, then the fields below are written over it: ``mode``, ``lease_ms``,
    ``multicast_scouting``, ``tx_queue_batches`` and (clients) ``connect_timeout_ms`` always;
    ``connect``, ``listen`` and ``namespace`` only when set; the retry schedule and a router's
    zero scouting delay only where the file leaves them unset.
    """

    mode: ZenohMode = "client"
    connect: tuple[str, ...] = ()
    """Endpoints to connect to, ``proto/address`` (``tcp/192.168.1.10:7447``)."""
    listen: tuple[str, ...] = ()
    """Endpoints to listen on (a router: ``tcp/0.0.0.0:7447``); ignored in client mode."""
    namespace: str | None = None
    """Zenoh's ``namespace``: prefixed to every key this session sends and stripped from every
    key it receives, so the code keeps using ``pose/r1``."""
    lease_ms: int = 1000
    """``transport/link/tx/lease``, milliseconds: a hung peer's tokens vanish after about this."""
    config_file: str | None = None
    multicast_scouting: bool = False
    connect_timeout_ms: int = 10000
    """How long a client's ``open`` waits for a router, milliseconds (-1: forever)."""
    retry_init_ms: int = 250
    """First wait between connection attempts, milliseconds (doubles up to ``retry_max_ms``)."""
    retry_max_ms: int = 2000
    tx_queue_batches: int = 16
    """``transport/link/tx/queue/size/data``: batches (64 KiB each) queued per link before
    congestion control DROP discards messages (at most 16). With Zenoh's default of 2, a
    burst of small messages published just after a 300 kB one lost about 50 of them in 10 of
    24 runs; with 16, none in 24."""

    def __post_init__(self) -> None:
        if self.mode not in ("client", "peer", "router"):
            raise ValueError(f"mode must be 'client', 'peer' or 'router', not {self.mode!r}")
        for name in ("connect", "listen"):
            value = getattr(self, name)
            if isinstance(value, str) or not isinstance(value, tuple | list):
                raise ValueError(f"{name} must be a tuple of endpoints, not {value!r}")
            object.__setattr__(self, name, tuple(value))  # a list (from a CLI) is fine too
            for endpoint in value:
                if not isinstance(endpoint, str):
                    raise ValueError(f"{name} endpoint {endpoint!r} is not a string")
                _check_endpoint(endpoint, name)
        ns = self.namespace
        if ns is not None and (
            not ns or ns.startswith("/") or ns.endswith("/") or "//" in ns or _KE_SPECIAL & set(ns)
        ):
            raise ValueError(
                f"namespace {ns!r} must be a non-empty key without wildcards or empty chunks"
            )
        if self.lease_ms < 100:
            raise ValueError(f"lease_ms must be >= 100 ms, not {self.lease_ms}")
        if self.connect_timeout_ms < -1:
            raise ValueError(f"connect_timeout_ms must be >= -1, not {self.connect_timeout_ms}")
        if not 1 <= self.tx_queue_batches <= 16:  # Zenoh panics on more (RBLEN = 16)
            raise ValueError(f"tx_queue_batches must be in 1..16, not {self.tx_queue_batches}")
        if not 1 <= self.retry_init_ms <= self.retry_max_ms:
            raise ValueError("retry periods must satisfy 1 <= retry_init_ms <= retry_max_ms")

    def to_zenoh(self) -> zenoh.Config:
        """The ``zenoh.Config`` of this configuration (reads ``config_file`` if set)."""
        import zenoh

        try:
            conf = zenoh.Config.from_file(self.config_file) if self.config_file else zenoh.Config()
        except zenoh.ZError as exc:
            raise ValueError(f"Zenoh config file {self.config_file}: {exc}") from None

        def put(key: str, value: object) -> None:
            conf.insert_json5(key, json.dumps(value))

        put("mode", self.mode)
        if self.connect:
            put("connect/endpoints", list(self.connect))
        if self.listen and self.mode != "client":  # a client never listens
            put("listen/endpoints", list(self.listen))
        if self.namespace is not None:
            put("namespace", self.namespace)
        put("transport/link/tx/lease", self.lease_ms)
        put("scouting/multicast/enabled", self.multicast_scouting)
        put("transport/link/tx/queue/size/data", self.tx_queue_batches)
        if self.mode == "client":
            # Without a timeout a client fails open() at once when no router is up yet.
            put("connect/timeout_ms", self.connect_timeout_ms)
        unset = ("null", None)
        quiet = self.mode == "router" and not self.multicast_scouting
        if quiet and conf.get_json("scouting/delay") in unset:
            # open() otherwise waits 500 ms for scouting replies that cannot come.
            put("scouting/delay", 0)
        if conf.get_json("connect/retry") in unset:
            put(
                "connect/retry",
                {
                    "period_init_ms": self.retry_init_ms,
                    "period_max_ms": self.retry_max_ms,
                    "period_increase_factor": 2,
                },
            )
        return conf


class ZenohOpenError(ConnectionError):
    """The Zenoh session could not be opened (no router within the timeout, bad config...)."""


class ZenohBus:
    """The :class:`Bus` over one Zenoh session. Open with ``await ZenohBus.open(cfg)``.

    Every Zenoh callback does one thing: hand the sample to the event loop. Publishers are
    declared once per key with congestion control DROP, so ``publish`` never blocks the loop
    (a congested or disconnected link drops the message instead).
    """

    def __init__(self, session: zenoh.Session, loop: asyncio.AbstractEventLoop) -> None:
        """Wrap an open session; use :meth:`open` instead."""
        self._session = session
        self._loop = loop
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._subs: dict[Subscription, Any] = {}
        self._tokens: list[zenoh.LivelinessToken] = []
        self._queryables: list[zenoh.Queryable[Any]] = []
        self._closed = False
        self._close_done = asyncio.Event()

    @classmethod
    async def open(cls, cfg: ZenohConfig) -> ZenohBus:
        """Open a session in a worker thread (a client waits up to ``connect_timeout_ms`` for
        its router); :class:`ZenohOpenError` if it cannot."""
        import zenoh

        loop = asyncio.get_running_loop()
        conf = cfg.to_zenoh()
        lock = threading.Lock()
        state: dict[str, Any] = {"abandoned": False, "session": None}

        def open_session() -> zenoh.Session:
            session = zenoh.open(conf)
            with lock:
                if state["abandoned"]:  # the caller was cancelled meanwhile: do not leak it
                    _close_session(session)
                else:
                    state["session"] = session
            return session

        try:
            session = await asyncio.to_thread(open_session)
        except asyncio.CancelledError:
            with lock:
                state["abandoned"] = True
                leaked = state["session"]
            if leaked is not None:
                _close_in_background(leaked)
            raise
        except zenoh.ZError as exc:
            where = ", ".join(cfg.connect) or "no connect endpoints"
            raise ZenohOpenError(
                f"cannot open a Zenoh {cfg.mode} session ({where}): {exc}"
            ) from None
        return cls(session, loop)

    async def __aenter__(self) -> ZenohBus:
        return self

    async def __aexit__(self, *exc_info: object) -> None:
        await self.aclose()

    @property
    def closed(self) -> bool:
        return self._closed

    def publish(self, key: str, payload: bytes) -> None:
        """Send ``payload`` on ``key``; dropped if the bus is closed or the link congested.
        ValueError if ``key`` is not a valid key (e.g. holds wildcards or empty chunks)."""
        if self._closed:
            return
        import zenoh

        publisher = self._publishers.get(key)
        if publisher is None:
            try:
                publisher = self._session.declare_publisher(
                    key, congestion_control=zenoh.CongestionControl.DROP
                )
            except zenoh.ZError as exc:
                raise ValueError(f"cannot publish on {key!r}: {exc}") from None
            self._publishers[key] = publisher
        try:
            publisher.put(payload)
        except zenoh.ZError as exc:  # the session is closing: the message is lost
            log.debug("put on %s failed: %s", key, exc)

    def subscribe(
        self, key_expr: str, *, policy: QueuePolicy = "fifo", depth: int = 64
    ) -> Subscription:
        sub = self._new_subscription(policy, depth)
        if sub.closed:
            return sub

        def on_sample(zs: zenoh.Sample) -> None:
            with contextlib.suppress(Exception):  # a Zenoh callback must never raise
                sub.deliver_threadsafe(Sample(str(zs.key_expr), bytes(zs.payload)))

        self._declare(sub, key_expr, lambda: self._session.declare_subscriber(key_expr, on_sample))
        return sub

    def declare_liveliness(self, key: str) -> None:
        if self._closed:
            return
        import zenoh

        try:
            self._tokens.append(self._session.liveliness().declare_token(key))
        except zenoh.ZError as exc:
            raise ValueError(f"cannot declare a liveliness token on {key!r}: {exc}") from None

    def declare_queryable(self, key_expr: str, answer: Answer) -> None:
        if self._closed:
            return
        import zenoh

        loop = self._loop

        def reply(query: zenoh.Query) -> None:  # on the loop
            try:
                key = str(query.key_expr)
                payload = answer(key)
                if payload is not None:
                    query.reply(key, payload)
            except Exception:  # a bad answer must not stop the node
                log.exception("queryable %s failed", key_expr)
            finally:
                with contextlib.suppress(Exception):
                    query.drop()  # type: ignore[no-untyped-call]  # final: the querier stops waiting

        def on_query(query: zenoh.Query) -> None:
            try:
                loop.call_soon_threadsafe(reply, query)
            except RuntimeError:  # the loop is closed
                with contextlib.suppress(Exception):
                    query.drop()  # type: ignore[no-untyped-call]

        try:
            self._queryables.append(self._session.declare_queryable(key_expr, on_query))
        except zenoh.ZError as exc:
            raise ValueError(f"cannot declare a queryable on {key_expr!r}: {exc}") from None

    async def query(self, key: str, *, timeout_s: float = 2.0) -> list[Sample]:
        if self._closed:
            return []
        import zenoh

        session = self._session

        def ask() -> list[Sample]:
            out = []
            try:
                for reply in session.get(key, timeout=timeout_s):
                    ok = reply.ok
                    if ok is not None:
                        out.append(Sample(str(ok.key_expr), bytes(ok.payload)))
            except zenoh.ZError as exc:  # closing, or a bad key
                log.debug("query on %s failed: %s", key, exc)
            return out

        return await asyncio.to_thread(ask)

    def watch_liveliness(self, key_expr: str, *, depth: int = 256) -> Subscription:
        import zenoh

        sub = self._new_subscription("fifo", depth)
        if sub.closed:
            return sub
        put_kind = zenoh.SampleKind.PUT

        def on_change(zs: zenoh.Sample) -> None:
            with contextlib.suppress(Exception):  # a Zenoh callback must never raise
                alive = b"1" if zs.kind == put_kind else b"0"
                sub.deliver_threadsafe(Sample(str(zs.key_expr), alive))

        self._declare(
            sub,
            key_expr,
            lambda: self._session.liveliness().declare_subscriber(
                key_expr, on_change, history=True
            ),
        )
        return sub

    def _new_subscription(self, policy: QueuePolicy, depth: int) -> Subscription:
        """A subscription that undeclares its Zenoh subscriber when closed; already closed
        if the bus is."""
        sub = Subscription(self._loop, policy, depth, on_close=lambda: self._undeclare(sub))
        if self._closed:
            sub.close()
        return sub

    def _declare(self, sub: Subscription, key_expr: str, declare: Callable[[], Any]) -> None:
        import zenoh

        try:
            self._subs[sub] = declare()
        except zenoh.ZError as exc:
            raise ValueError(f"cannot subscribe to {key_expr!r}: {exc}") from None

    def _undeclare(self, sub: Subscription) -> None:
        """The user closed ``sub``: stop its Zenoh subscriber (about 0.1 ms)."""
        handle = self._subs.pop(sub, None)
        if handle is not None:
            with contextlib.suppress(Exception):
                handle.undeclare()

    async def aclose(self) -> None:
        """Close every subscription, undeclare everything and close the session in a thread;
        returns within about :data:`CLOSE_TIMEOUT_S` seconds even if Zenoh hangs."""
        if self._closed:
            await self._close_done.wait()
            return
        self._closed = True
        try:
            handles: list[Any] = list(self._subs.values())
            subs = list(self._subs)
            self._subs.clear()
            for sub in subs:
                sub.close()  # its handle is no longer registered: nothing undeclared here
            handles += self._tokens + self._queryables + list(self._publishers.values())
            self._tokens.clear()
            self._queryables.clear()
            self._publishers.clear()
            session = self._session

            def teardown() -> None:
                for handle in handles:
                    with contextlib.suppress(Exception):
                        handle.undeclare()
                _close_session(session)

            try:
                async with asyncio.timeout(CLOSE_TIMEOUT_S):
                    await _run_in_daemon_thread(self._loop, teardown)
            except TimeoutError:
                log.warning("Zenoh session did not close within %.0f s; abandoned", CLOSE_TIMEOUT_S)
            except Exception as exc:
                log.warning("closing the Zenoh session failed: %s", exc)
        finally:
            self._close_done.set()


def _close_session(session: Any) -> None:
    session.close()  # (untyped in zenoh's stubs)


def _close_in_background(session: zenoh.Session) -> None:
    threading.Thread(
        target=_close_session, args=(session,), name="rgx-zenoh-close", daemon=True
    ).start()


async def _run_in_daemon_thread(loop: asyncio.AbstractEventLoop, fn: Callable[[], None]) -> None:
    """Run ``fn`` in a daemon thread: unlike the default executor (which ``asyncio.run`` joins
    at exit), an ``fn`` that never returns cannot keep the process alive."""
    done: asyncio.Future[None] = loop.create_future()

    def settle(exc: BaseException | None) -> None:
        if done.done():
            return
        if exc is None:
            done.set_result(None)
        else:
            done.set_exception(exc)

    def work() -> None:
        error: BaseException | None = None
        try:
            fn()
        except BaseException as exc:
            error = exc
        with contextlib.suppress(RuntimeError):  # the loop is closed
            loop.call_soon_threadsafe(settle, error)

    threading.Thread(target=work, name="rgx-zenoh-close", daemon=True).start()
    await done


async def serve_router(
    cfg: ZenohConfig, stop: asyncio.Event, *, ready: asyncio.Event | None = None
) -> None:
    """Run a Zenoh router (``cfg`` with mode "router", listening on ``cfg.listen``) holding
    the liveliness token ``alive/router`` until ``stop`` is set; ``ready`` is set once it
    listens."""
    router_cfg = replace(cfg, mode="router")
    async with await ZenohBus.open(router_cfg) as bus:
        bus.declare_liveliness("alive/router")
        log.info("Zenoh router listening on %s", ", ".join(cfg.listen) or "the default endpoint")
        if ready is not None:
            ready.set()
        await stop.wait()
