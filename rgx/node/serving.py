"""The shape of a planning node (center and clients) and the one runner that serves it.

A node is a pure core (:class:`NodeCore`: ``handle``, ``next_deadline``, ``tick``, plan
requests and outcomes) plus a list of :class:`Input` subscriptions. :func:`serve_core`
reads every input, decodes and checks each sample once (:meth:`DropCounter.any_sample`),
and is the core's only caller: one loop that hands the core one input at a time, ticks it
when its deadline has come, and runs the plans it asks for through the executor (a worker
process in production, so the loop keeps receiving). The benchmark drives the same cores
through the same ``handle`` on a simulated clock.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import logging
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass
from typing import Any, Protocol, Self

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from rgx.algo.settings import Objective, PlannerSettings
from rgx.node.planjob import PlanOutcome, PlanRequest
from rgx.protocol import (
    MAX_LOG_CHARS,
    Clock,
    DropCounter,
    Keys,
    LogLine,
    MapTiles,
    MapUpdate,
    Message,
    ProtocolError,
    encode,
    topic_of,
)
from rgx.transport.bus import Bus, QueuePolicy, Subscription
from rgx.transport.maplink import MapLink

log = logging.getLogger("rgx.node")

Out = tuple[str, Message]
PlanFn = Callable[[PlanRequest], PlanOutcome]


class NodePlanning(BaseModel):
    """The planner parameters a planning node takes from its command line (metres, ms)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    sensor_range_m: float = Field(6.0, gt=0)
    robot_radius_m: float = Field(0.3, ge=0)
    solver_time_limit_ms: float = Field(50.0, gt=0)
    solver_solution_limit: int | None = Field(None, ge=1)
    """Stop the routing search after this many solutions (deterministic; the benchmark)."""
    solver_stall_solutions: int | None = Field(None, ge=1)
    """rgx: the routing search also ends once this many solutions in a row found no better
    one (``PlannerSettings.solver_stall_solutions``; the baselines ignore it). None: only
    the time and solution limits end it. The center's default is 20 (see
    ``CenterSettings``); a client's local route keeps its limits."""
    objective: Objective = "makespan"
    seed: int = 0

    def checked(self) -> Self:
        """This, once the planner's own settings accept it (raises SettingsError)."""
        self.planner()
        return self

    def planner(self) -> PlannerSettings:
        """The planner's own settings (validated there: raises SettingsError)."""
        return PlannerSettings(
            sensor_range_m=self.sensor_range_m,
            robot_radius_m=self.robot_radius_m,
            solver_time_limit_s=self.solver_time_limit_ms / 1000.0,
            solver_solution_limit=self.solver_solution_limit,
            solver_stall_solutions=self.solver_stall_solutions,
            objective=self.objective,
        )


@dataclass
class SimClock:
    """The latest simulated time seen on the bus; it never goes back."""

    t: float = 0.0


class LogForwarder(logging.Handler):
    """Turns a node's log records into :class:`LogLine` messages for ``sink`` (the bus, or
    a recorder), so that recordings and live views show what the node decided and why.

    A record logged while one is being forwarded (the bus logging about itself) is not
    forwarded again; a failure to forward never reaches the code that logged.
    """

    def __init__(
        self,
        sink: Callable[[LogLine], None],
        node: str,
        now: Callable[[], float],
        level: int = logging.INFO,
    ) -> None:
        super().__init__(level)
        self.sink = sink
        self.node = node
        self.now = now
        self.seq = 0
        self._busy = False

    def emit(self, record: logging.LogRecord) -> None:
        if self._busy:
            return
        self._busy = True
        try:
            text = record.getMessage()
            if record.exc_info and record.exc_info[1] is not None:
                text += f" ({type(record.exc_info[1]).__name__}: {record.exc_info[1]})"
            line = LogLine(
                node=self.node,
                seq=self.seq,
                t=max(0.0, self.now()),
                level=_LEVELS.get(record.levelno, "info"),
                logger=record.name[:100],
                text=text[:MAX_LOG_CHARS],
            )
            self.seq += 1
            self.sink(line)
        except Exception:
            self.handleError(record)
        finally:
            self._busy = False


_LEVELS: dict[int, Any] = {
    logging.DEBUG: "debug",
    logging.INFO: "info",
    logging.WARNING: "warning",
    logging.ERROR: "error",
    logging.CRITICAL: "critical",
}


class _Relay(logging.Handler):
    """Hands records at or above ``threshold`` on to ``parent`` (propagation with a floor)."""

    def __init__(self, parent: logging.Logger, threshold: int) -> None:
        super().__init__(logging.NOTSET)
        self.parent = parent
        self.threshold = threshold

    def emit(self, record: logging.LogRecord) -> None:
        if record.levelno >= self.threshold:
            self.parent.handle(record)


@contextlib.contextmanager
def forward_logs(
    sink: Callable[[LogLine], None],
    node: str,
    now: Callable[[], float],
    loggers: Sequence[str],
    level: int = logging.INFO,
) -> Iterator[LogForwarder]:
    """Forward the records of ``loggers`` at ``level`` and up to ``sink`` while inside.

    A logger set to a higher level (a quiet benchmark worker) is opened to ``level`` for
    the sink only: what reaches the console is what reached it before.
    """
    handler = LogForwarder(sink, node, now, level)
    undo: list[Callable[[], None]] = []
    for name in loggers:
        lg = logging.getLogger(name)
        lg.addHandler(handler)
        undo.append(functools.partial(lg.removeHandler, handler))
        effective = lg.getEffectiveLevel()
        if effective > level and lg.parent is not None:
            relay = _Relay(lg.parent, effective)
            old_level, old_propagate = lg.level, lg.propagate
            lg.addHandler(relay)
            lg.setLevel(level)
            lg.propagate = False

            def restore(
                lg: logging.Logger = lg,
                relay: _Relay = relay,
                lv: int = old_level,
                prop: bool = old_propagate,
            ) -> None:
                lg.removeHandler(relay)
                lg.setLevel(lv)
                lg.propagate = prop

            undo.append(restore)
    try:
        yield handler
    finally:
        for fn in reversed(undo):
            fn()


def logs_on_bus(
    bus: Bus, node: str, now: Callable[[], float], loggers: Sequence[str]
) -> contextlib.AbstractContextManager[LogForwarder]:
    """Publish the records of ``loggers`` (INFO and up) on ``log/<node>`` while inside."""
    key = f"log/{node}"
    return forward_logs(lambda line: bus.publish(key, encode(line)), node, now, loggers)


@dataclass(frozen=True)
class Liveliness:
    """A liveliness token appeared (``alive``) or went: the event a core's
    :meth:`~NodeCore.handle` gets on the token's key."""

    alive: bool


Inbound = Message | Liveliness
"""What a core handles: a message off its key, or a liveliness change of a token."""


class NodeCore(Protocol):
    """The one shape of a planning node's decisions (the center's, a client's), driven by
    :func:`serve_core` live and by :class:`~rgx.evaluation.simrun.TeamRun` in the
    benchmark. No method does I/O; every one takes the simulated time ``now``.

    - :meth:`handle` takes one input with the key it came on and returns what to send
      at once. The input passed the wire checks (:meth:`DropCounter.sample`); ``handle``
      does the node's own (a robot of the team, a pose on the map) and counts what
      fails in ``drops``.
    - :meth:`next_deadline` is the earliest simulated time at which :meth:`tick` may have
      something to do; before it, ``tick`` sends nothing and changes nothing (tested).
      ``-inf`` asks for a tick at once.
    - :meth:`plan_request` is a plan to start now, if one is due; its outcome comes back
      through :func:`deliver_plan`, or :meth:`on_plan_failed`.
    - :attr:`finished`: the node's work is over (a stop command).
    """

    drops: DropCounter

    def handle(self, key: str, msg: Inbound, now: float) -> list[Out]: ...

    def next_deadline(self) -> float | None: ...

    def tick(self, now: float) -> list[Out]: ...

    def plan_request(self, now: float) -> PlanRequest | None: ...

    def on_plan_done(self, outcome: PlanOutcome, now: float) -> list[Out]: ...

    def on_plan_failed(self, plan_id: int, error: str, now: float) -> None: ...

    @property
    def finished(self) -> bool: ...


EARLY_S = 1e-9
"""Deadlines are given this much early: a tick before its time does nothing, and one
after it (``t + period`` rounded against ``now - t >= period``) would come late."""


def tick_if_due(core: NodeCore, now: float) -> list[Out]:
    """:meth:`NodeCore.tick` when its deadline has come, else nothing."""
    deadline = core.next_deadline()
    if deadline is None or now < deadline:
        return []
    return core.tick(now)


def deliver_plan(core: NodeCore, outcome: PlanOutcome, now: float) -> list[Out]:
    """Hand ``outcome`` to ``core``; a plan the core cannot turn into messages (a value the
    protocol rejects) counts as a failed plan, so the node plans again rather than dies.

    Anything else raised in the core is a bug, and is raised again: retrying it for ever
    as a "failed plan" would hide it."""
    try:
        return core.on_plan_done(outcome, now)
    except (ValidationError, ProtocolError) as exc:
        log.warning("plan %d could not be used: %s", outcome.plan_id, exc)
        core.on_plan_failed(outcome.plan_id, f"unusable plan: {type(exc).__name__}: {exc}", now)
        return []


@dataclass(frozen=True)
class Input:
    """A subscription of a node: samples on ``key_expr`` (or liveliness changes of the
    tokens it matches) go to its core."""

    key_expr: str
    policy: QueuePolicy = "fifo"
    depth: int = 64
    liveliness: bool = False
    skip: tuple[str, ...] = ()
    """Keys this input leaves to another one (a wildcard beside a key of its own)."""
    open_while: Callable[[], bool] | None = None
    """Subscribe only while this says so (asked after every input; None: always). Samples
    that the core would not read are then not taken off the bus at all: a live client
    received every teammate's map, 30 messages a second with 16 robots, that it reads only
    without a center. A map input opened later asks for each map's snapshot (its tiles
    show the gap), as a node that joins late does."""

    def open(self, bus: Bus) -> Subscription:
        if self.liveliness:
            return bus.watch_liveliness(self.key_expr, depth=self.depth)
        return bus.subscribe(self.key_expr, policy=self.policy, depth=self.depth)


async def serve_core(
    core: NodeCore,
    bus: Bus,
    *,
    inputs: Sequence[Input],
    stop: asyncio.Event,
    executor: Executor | None,
    plan_fn: PlanFn,
    clock: SimClock | None = None,
) -> None:
    """Serve ``core`` on ``bus`` until ``stop`` is set or the core has finished.

    One reader per input hands each sample, decoded and held to its key, to the core as
    it arrives (in arrival order: a handoff queue between readers and one loop made
    every input wait for a round of the others, and live, the robots' poses and goals
    came seconds of simulated time late); plans run through ``executor`` (a worker
    process in production, so the loop keeps receiving; None: a thread) and their
    outcomes go to the core as they come. Only tasks of this event loop call the core,
    one call at a time. It sends what the core returns; after each burst of inputs (the
    samples of one subscription that came together) and each plan's end, it ticks the
    core once its :meth:`~NodeCore.next_deadline` has come, and starts the plan the core
    asks for. Nothing polls: the node's time is the simulated clock,
    which moves only when a ``clock`` sample arrives, so every deadline falls due on an
    input. ``clock`` (one is made if not given) is the node's time, for its log lines.
    """
    await _Server(core, bus, executor, plan_fn, clock or SimClock(), stop).serve(inputs)


class _Server:
    """:func:`serve_core`'s readers and plan tasks, and what follows each input."""

    def __init__(
        self,
        core: NodeCore,
        bus: Bus,
        executor: Executor | None,
        plan_fn: PlanFn,
        clock: SimClock,
        stop: asyncio.Event,
    ) -> None:
        self.core, self.bus, self.executor, self.plan_fn = core, bus, executor, plan_fn
        self.clock, self.stop = clock, stop
        self.planning: set[asyncio.Task[None]] = set()
        self.tg: asyncio.TaskGroup | None = None
        self.maps = MapLink(bus, core.drops, self._snapshot)
        self._maps_due: dict[str, MapUpdate] = {}
        """Maps completed by the samples of the current burst: the core gets the latest
        of each once the burst is handled (one merge per burst, as before tiles)."""
        self._switched: list[tuple[Input, Subscription | None]] = []
        """The inputs with an ``open_while`` and their subscriptions now (None: closed)."""

    def _publish(self, out: Iterable[Out]) -> None:
        """Send what the core returned; a map goes out as its tiles."""
        for key, msg in out:
            self.bus.publish(key, encode(self.maps.outgoing(msg)))

    async def serve(self, inputs: Sequence[Input]) -> None:
        stop = self.stop
        subs = [(i, i.open(self.bus)) for i in inputs if i.open_while is None]
        self._switched = [(i, None) for i in inputs if i.open_while is not None]
        clocks = self.bus.subscribe(Keys.CLOCK, policy="latest", depth=1)
        try:
            async with asyncio.TaskGroup() as tg:
                self.tg = tg
                tasks = [tg.create_task(self._read(sub, i)) for i, sub in subs]
                tasks.append(tg.create_task(self._read_clock(clocks)))
                self._after()
                await stop.wait()
                for _, sub in self._switched:
                    if sub is not None:
                        sub.close()  # its reader ends
                for t in [*tasks, *self.planning]:  # a plan still running is not waited for
                    t.cancel()
        finally:
            switched = [sub for _, sub in self._switched if sub is not None]
            for sub in [*(sub for _, sub in subs), *switched, clocks]:
                sub.close()
            await self.maps.aclose()

    def _switch_inputs(self) -> None:
        """Open the inputs whose ``open_while`` now holds, close those whose no longer
        does (a closed subscription ends its reader)."""
        if self.tg is None:
            return
        for n, (spec, sub) in enumerate(self._switched):
            assert spec.open_while is not None
            wanted = spec.open_while()
            if wanted and sub is None:
                opened = spec.open(self.bus)
                self._switched[n] = (spec, opened)
                self.tg.create_task(self._read(opened, spec))
                log.debug("subscribed to %s", spec.key_expr)
            elif not wanted and sub is not None:
                self._switched[n] = (spec, None)
                sub.close()
                log.debug("unsubscribed from %s", spec.key_expr)

    async def _read(self, sub: Subscription, spec: Input) -> None:
        """Hand every sample to the core; what follows (:meth:`_after`) once the samples
        that came together are all handled: the simulator sends every robot's map at
        once, and the center's merged map should go out with all of them merged, not
        once with the first (that doubled the team's map traffic, and its CPU)."""
        async for s in sub:
            if s.key not in spec.skip and not self.stop.is_set():
                self._publish(self._handle(s.key, s.payload, spec.liveliness))
            if sub.pending == 0:
                due, self._maps_due = self._maps_due, {}
                for key, update in due.items():
                    self._publish(self.core.handle(key, update, self.clock.t))
                self._after()

    def _handle(self, key: str, payload: bytes, liveliness: bool) -> list[Out]:
        now, drops = self.clock.t, self.core.drops
        if liveliness:
            return self.core.handle(key, Liveliness(payload == b"1"), now)
        msg = drops.any_sample(key, payload)
        if isinstance(msg, MapTiles):
            update = self.maps.receive(key, msg)
            if update is not None:
                self._maps_due[key] = update
            return []
        if msg is not None:
            return self.core.handle(key, msg, now)
        if topic_of(key) is None:
            drops.drop(key, "wrong key: no message comes on this key")
        return []

    def _snapshot(self, key: str, update: MapUpdate) -> None:
        """A map completed by the snapshot its receiver asked for."""
        if not self.stop.is_set():
            self._publish(self.core.handle(key, update, self.clock.t))
            self._after()

    async def _read_clock(self, clocks: Subscription) -> None:
        async for s in clocks:
            msg = self.core.drops.sample(s.key, s.payload, Clock)
            if msg is not None and msg.t > self.clock.t:
                self.clock.t = msg.t
                self._after()  # time moved: a deadline may have come

    async def _plan(self, request: PlanRequest) -> None:
        loop = asyncio.get_running_loop()
        try:
            outcome = await loop.run_in_executor(self.executor, self.plan_fn, request)
        except Exception as exc:  # a failed plan must never take the node down
            self.core.on_plan_failed(request.plan_id, f"{type(exc).__name__}: {exc}", self.clock.t)
        else:
            self._publish(deliver_plan(self.core, outcome, self.clock.t))
        self._after()

    def _after(self) -> None:
        """Tick the core if due, start the plan it asks for, end when it has finished."""
        core, now = self.core, self.clock.t
        if self.stop.is_set():
            return
        self._publish(tick_if_due(core, now))
        request = core.plan_request(now)
        if request is not None and self.tg is not None:
            task = self.tg.create_task(self._plan(request))
            self.planning.add(task)
            task.add_done_callback(self.planning.discard)
        if core.finished:
            self.stop.set()
            return
        self._switch_inputs()
