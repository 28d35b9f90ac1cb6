"""The asyncio skeleton shared by the planning nodes (center and clients).

A node is a pure core plus readers: coroutines that turn bus samples into core calls.
:func:`serve_core` runs the readers and a ticker in one task group; the ticker asks the
core for periodic messages and for a plan, runs each plan through the executor (a worker
process in production, so the loop keeps receiving), and publishes what comes back.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import logging
from collections.abc import Callable, Coroutine, Iterable, Iterator, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass
from typing import Any, Protocol

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from rgx.algo.settings import Objective, PlannerSettings
from rgx.node.planjob import PlanOutcome, PlanRequest
from rgx.protocol import (
    MAX_LOG_CHARS,
    Clock,
    DropCounter,
    LogLine,
    Message,
    ProtocolError,
    encode,
)
from rgx.transport.bus import Bus, Subscription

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
    objective: Objective = "makespan"
    seed: int = 0

    def planner(self) -> PlannerSettings:
        """The planner's own settings (validated there: raises SettingsError)."""
        return PlannerSettings(
            sensor_range_m=self.sensor_range_m,
            robot_radius_m=self.robot_radius_m,
            solver_time_limit_s=self.solver_time_limit_ms / 1000.0,
            solver_solution_limit=self.solver_solution_limit,
            objective=self.objective,
        )


@dataclass
class SimClock:
    """The latest simulated time seen on the bus; it never goes back."""

    t: float = 0.0

    async def follow(self, sub: Subscription, drops: DropCounter) -> None:
        async for s in sub:
            msg = drops.parse(s.key, s.payload, Clock)
            if msg is not None:
                self.t = max(self.t, msg.t)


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


class PlanningCore(Protocol):
    def tick(self, now: float) -> list[Out]: ...

    def plan_request(self, now: float) -> PlanRequest | None: ...

    def on_plan_done(self, outcome: PlanOutcome, now: float) -> list[Out]: ...

    def on_plan_failed(self, plan_id: int, error: str, now: float) -> None: ...


def deliver_plan(core: PlanningCore, outcome: PlanOutcome, now: float) -> list[Out]:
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


def publish_all(bus: Bus, out: Iterable[Out]) -> None:
    for key, msg in out:
        bus.publish(key, encode(msg))


async def serve_core(
    core: PlanningCore,
    bus: Bus,
    *,
    readers: Sequence[Callable[[], Coroutine[Any, Any, None]]],
    subscriptions: Sequence[Subscription],
    now: Callable[[], float],
    stop: asyncio.Event,
    executor: Executor | None,
    plan_fn: PlanFn,
    tick_s: float,
) -> None:
    """Run ``readers`` and the ticker until ``stop`` is set; close every subscription."""
    loop = asyncio.get_running_loop()

    async def plan_once(request: PlanRequest) -> None:
        try:
            outcome = await loop.run_in_executor(executor, plan_fn, request)
        except Exception as exc:  # a failed plan must never take the node down
            core.on_plan_failed(request.plan_id, f"{type(exc).__name__}: {exc}", now())
            return
        publish_all(bus, deliver_plan(core, outcome, now()))

    async def ticker(tg: asyncio.TaskGroup) -> None:
        while not stop.is_set():
            publish_all(bus, core.tick(now()))
            request = core.plan_request(now())
            if request is not None:
                tg.create_task(plan_once(request))
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(tick_s):
                    await stop.wait()

    try:
        async with asyncio.TaskGroup() as tg:
            tasks = [tg.create_task(r()) for r in readers]
            tg.create_task(ticker(tg))
            await stop.wait()
            for sub in subscriptions:
                sub.close()
            for t in tasks:
                t.cancel()
    finally:
        for sub in subscriptions:
            sub.close()
