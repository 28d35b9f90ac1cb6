"""Running one node as a process: Zenoh session, signals, logging, clean exit."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import signal
import sys
from collections.abc import Awaitable, Callable

from rgx.transport.bus import Bus, ZenohBus, ZenohConfig, ZenohOpenError

log = logging.getLogger("rgx.runtime")

NodeBody = Callable[[Bus, asyncio.Event], Awaitable[None]]


def setup_logging(name: str, level: str = "INFO") -> None:
    """One log line per event on stderr: time, node, level, message."""
    logging.basicConfig(
        stream=sys.stderr,
        level=getattr(logging, level.upper(), logging.INFO),
        format=f"%(asctime)s {name} %(levelname)s %(name)s: %(message)s",
    )


async def watch_parent(parent_pid: int, stop: asyncio.Event, period_s: float = 0.5) -> None:
    """Set ``stop`` once this process is no longer the child of ``parent_pid`` (the parent
    died, even by SIGKILL, and the process was re-parented): no orphaned nodes."""
    while not stop.is_set():
        if os.getppid() != parent_pid:
            log.warning("parent process %d is gone; stopping", parent_pid)
            stop.set()
            return
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(period_s):
                await stop.wait()


async def serve(
    cfg: ZenohConfig, body: NodeBody, *, name: str, parent_pid: int | None = None
) -> int:
    """Open the bus, run ``body`` until it returns or SIGINT/SIGTERM (or, with
    ``parent_pid``, until that parent process is gone), close the bus.

    Returns the process exit status: 0 on a clean stop, 1 if the body failed, 2 if no
    session could be opened (no router answered, or a bad configuration).
    """
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    status = 0
    try:
        bus = await ZenohBus.open(cfg)
    except (ZenohOpenError, ValueError) as exc:
        log.error("%s: cannot open the Zenoh session: %s", name, exc)
        return 2

    async def run_body() -> None:
        try:
            log.info("%s up", name)
            await body(bus, stop)
        finally:
            stop.set()  # the parent's watch ends with the body

    try:
        async with asyncio.TaskGroup() as tg:
            if parent_pid is not None:
                tg.create_task(watch_parent(parent_pid, stop), name=f"{name}-parent")
            tg.create_task(run_body(), name=f"{name}-body")
    except* Exception as group:
        log.error("%s failed", name, exc_info=group.exceptions[0])
        status = 1
    finally:
        await bus.aclose()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)
        log.info("%s down", name)
    return status


def run_node(cfg: ZenohConfig, body: NodeBody, *, name: str, parent_pid: int | None = None) -> int:
    """Serve the node (:func:`serve`); its exit status.

    A node that a supervisor started (``parent_pid``) then ends at once, with that status,
    once its log is flushed: its bus is closed and its plan worker ended, so nothing is
    left to do but the interpreter's teardown. That teardown (the final garbage collection
    over a heap of maps and graphs, and the modules') took more than the 5 s that ``rgx
    team`` grants after its stop command when 18 nodes ended at once on two cores, and
    every node then ended on SIGTERM, its exit status lost.
    """
    status = asyncio.run(serve(cfg, body, name=name, parent_pid=parent_pid))
    if parent_pid is not None:
        logging.shutdown()
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(status)
    return status
