"""``rgx rogue``: invalid messages on every key of a running team."""

from __future__ import annotations

import asyncio
import json
from typing import Annotated

import typer

from rgx.cli.common import (
    ConnectOpt,
    ListenOpt,
    LogOpt,
    NodeOptions,
    ParentOpt,
    ZenohFileOpt,
    app,
    fail,
    parse_robots,
)
from rgx.transport.bus import Bus


@app.command("rogue")
def rogue_cmd(
    robots: Annotated[
        str, typer.Option(help="The team's robot ids, comma-separated.")
    ] = "r1,r2,r3,r4",
    hz: Annotated[
        float, typer.Option(help="Garbage messages per second, every key in turn.")
    ] = 200.0,
    flood_key: Annotated[
        str | None, typer.Option(help="A key to flood as well, e.g. pose/r1.")
    ] = None,
    flood_hz: Annotated[float, typer.Option(help="Messages per second on --flood-key.")] = 0.0,
    duration_s: Annotated[
        float | None, typer.Option(help="Stop after this many seconds (default: at Ctrl-C).")
    ] = None,
    seed: Annotated[int, typer.Option(help="Seed of the garbage.")] = 0,
    connect: ConnectOpt = None,
    listen: ListenOpt = None,
    config_file: ZenohFileOpt = None,
    exit_with_parent: ParentOpt = None,
    log_level: LogOpt = "INFO",
) -> None:
    """Publish garbage on every key of a running team, to test that it copes (never a valid
    message, never a command); print what was sent as one JSON line."""
    import math

    from rgx.tools.rogue import RogueStats, rogue_keys, run_rogue

    node = NodeOptions(connect, listen, config_file, exit_with_parent, log_level)
    node.setup("rogue")
    names = parse_robots(robots)
    keys = rogue_keys(names)
    for option, rate in (("--hz", hz), ("--flood-hz", flood_hz)):
        if not (math.isfinite(rate) and rate >= 0):
            fail(f"{option} must be a finite rate >= 0, got {rate}")
    if duration_s is not None and not (math.isfinite(duration_s) and duration_s >= 0):
        fail(f"--duration-s must be a finite number >= 0, got {duration_s}")
    if flood_key is not None and flood_key not in keys:
        fail(f"--flood-key {flood_key!r} is not a key of this team ({', '.join(keys)})")
    if flood_hz > 0 and flood_key is None:
        fail("--flood-hz needs --flood-key")
    if hz == 0 and flood_hz == 0:
        fail("nothing to send: --hz and --flood-hz are both 0")
    sent: list[RogueStats] = []

    async def body(bus: Bus, stop: asyncio.Event) -> None:
        stats = await run_rogue(
            bus,
            names,
            hz=hz,
            flood_key=flood_key,
            flood_hz=flood_hz,
            seed=seed,
            stop=stop,
            duration_s=duration_s,
        )
        sent.append(stats)

    status = node.run("rogue", body)
    if sent:
        typer.echo(json.dumps(sent[0].summary()))
    raise typer.Exit(status)
