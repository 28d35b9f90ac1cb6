"""Running one node as a process: Zenoh session, signals, logging, clean exit."""

from __future__ import annotations

import asyncio
import logging
import signal
import sys
from collections.abc import Awaitable, Callable

from rgx.bus import Bus, ZenohBus, ZenohConfig, ZenohOpenError

log = logging.getLogger("rgx.runtime")

NodeBody = Callable[[Bus, asyncio.Event], Awaitable[None]]


def setup_logging(name: str, level: str = "INFO") -> None:
    """One log line per event on stderr: time, node, level, message."""
    logging.basicConfig(
        stream=sys.stderr,
        level=getattr(logging, level.upper(), logging.INFO),
        format=f"%(asctime)s {name} %(levelname)s %(name)s: %(message)s",
    )


async def serve(cfg: ZenohConfig, body: NodeBody, *, name: str) -> int:
    """Open the bus, run ``body`` until it returns or SIGINT/SIGTERM, close the bus.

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
    try:
        log.info("%s up", name)
        await body(bus, stop)
    except Exception:
        log.exception("%s failed", name)
        status = 1
    finally:
        await bus.aclose()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)
        log.info("%s down", name)
    return status


def run_node(cfg: ZenohConfig, body: NodeBody, *, name: str) -> int:
    return asyncio.run(serve(cfg, body, name=name))
