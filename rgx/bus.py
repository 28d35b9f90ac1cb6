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
import logging
from collections import deque
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from typing import Literal, Protocol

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

    def close(self) -> None:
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

    async def aclose(self) -> None:
        """Undeclare everything and close the session."""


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
        entry.append((key_expr, sub))
        self._subs.append(entry[0])
        return sub

    def declare_liveliness(self, key: str) -> None:
        self._tokens.append(key)
        self.hub.liveliness(key, alive=True)

    def watch_liveliness(self, key_expr: str, *, depth: int = 256) -> Subscription:
        loop = asyncio.get_running_loop()
        entry: list[tuple[str, Subscription]] = []
        sub = Subscription(
            loop, "fifo", depth, on_close=lambda: self._forget(self._live_subs, entry)
        )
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
        with contextlib.suppress(ValueError):
            registry.remove(entry[0])

    async def aclose(self) -> None:
        if self.closed:
            return
        self.closed = True
        for _, sub in list(self._subs) + list(self._live_subs):
            sub.close()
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
