"""Starting and stopping the team's processes: ``python -m rgx ...`` in a session of
its own, logging to a file, and an end that never hangs (SIGTERM, then SIGKILL).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import signal
import socket
from dataclasses import dataclass
from pathlib import Path

log = logging.getLogger("rgx.team")


def process_group_cpu(groups: set[int]) -> dict[int, tuple[int, float]]:
    """(process group, CPU seconds: user + system) of every live process whose group is
    one of ``groups``, by pid, read from /proc; {} where there is no /proc. A node is
    started in a session of its own, so its group holds it and what it started (its plan
    worker)."""
    ticks = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
    out: dict[int, tuple[int, float]] = {}
    try:
        entries = os.listdir("/proc")
    except OSError:
        return out
    for entry in entries:
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat", "rb") as f:
                stat = f.read()
        except OSError:  # gone meanwhile
            continue
        fields = stat[stat.rfind(b")") + 2 :].split()
        try:
            group, utime, stime = int(fields[2]), int(fields[11]), int(fields[12])
        except (IndexError, ValueError):
            continue
        if group in groups:
            out[int(entry)] = (group, (utime + stime) / ticks)
    return out


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Child:
    name: str
    proc: asyncio.subprocess.Process
    log_path: Path


async def spawn(name: str, args: list[str], logs: Path, python: str, run: int = 0) -> Child:
    """Start ``python -m rgx ARGS`` in its own session, logging to ``logs/NAME.log``
    (``NAME.RUN.log`` for a restart)."""
    path = logs / (f"{name}.{run}.log" if run else f"{name}.log")
    fh = path.open("wb")
    try:
        proc = await asyncio.create_subprocess_exec(
            python,
            "-m",
            "rgx",
            *args,
            "--exit-with-parent",
            str(os.getpid()),
            stdin=asyncio.subprocess.DEVNULL,
            stdout=fh,
            stderr=fh,
            start_new_session=True,
        )
    finally:
        fh.close()
    return Child(name, proc, path)


async def stop_children(children: list[Child], grace_s: float = 5.0) -> None:
    """Wait up to ``grace_s`` for each child, then SIGTERM, then SIGKILL. Never hangs."""

    async def finish(c: Child) -> None:
        for sig, wait_s in ((None, grace_s), (signal.SIGTERM, 3.0), (signal.SIGKILL, 3.0)):
            if c.proc.returncode is not None:
                return
            if sig is not None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(c.proc.pid, sig)
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(wait_s):
                    await c.proc.wait()

    await asyncio.gather(*(finish(c) for c in children))


async def precompile_kernels(logs: Path, python: str) -> None:
    """Run ``python -m rgx.evaluation.precompile`` (what ``rgx precompile`` does) and wait
    for it: on a fresh install it compiles the kernels once (about 30 s of one core),
    instead of every node compiling them at once when it first needs them. What it did
    goes to ``logs/precompile.log``; its stderr is the team's, so a user waiting on a
    first run is told why. A failure is logged and otherwise ignored: the nodes then
    compile what they use, as they would anyway."""
    path = logs / "precompile.log"
    with path.open("wb") as fh:
        proc = await asyncio.create_subprocess_exec(
            python, "-m", "rgx.evaluation.precompile", stdin=asyncio.subprocess.DEVNULL, stdout=fh,
        )  # fmt: skip
    try:
        code = await proc.wait()
    finally:
        if proc.returncode is None:  # cancelled (the team was interrupted): not left behind
            with contextlib.suppress(ProcessLookupError):
                proc.kill()
            await proc.wait()
    lines = path.read_text(errors="replace").strip().splitlines()
    if code != 0:
        log.warning(
            "precompiling the kernels failed (exit %d); each node compiles what it uses", code
        )
    elif lines:
        log.info("%s", lines[-1])
