"""``rgx team``: a whole local team, every node its own process."""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Annotated

import typer

from rgx.cli.common import (
    CENTER_ASSIGNMENT,
    CENTER_SEARCH,
    CENTER_START,
    AssignOpt,
    LiveHostOpt,
    LivePortOpt,
    LogOpt,
    MapOpt,
    MethodArg,
    MethodOpt,
    RecordOpt,
    RouteStartOpt,
    SearchOptT,
    StartOpt,
    StartsFileOpt,
    app,
    check_record_path,
    fail,
    given_starts,
    load_truth,
    zenoh_config,
)
from rgx.maps import MAX_ROBOTS


@app.command("team")
def team_cmd(
    map_name: MapOpt = "campus",
    robots: Annotated[
        int, typer.Option("--robots", "-n", min=1, max=MAX_ROBOTS, help="Team size.")
    ] = 4,
    start: StartOpt = None,
    starts_file: StartsFileOpt = None,
    speed: Annotated[float, typer.Option(help="Simulated seconds per real second.")] = 10.0,
    seed: Annotated[int, typer.Option(help="Seed of the planners and the 'random' map.")] = 0,
    out: Annotated[
        Path | None, typer.Option("--out", "-o", help="Results folder (must not exist).")
    ] = None,
    timeout_s: Annotated[float, typer.Option(help="Give up after this many real seconds.")] = 900.0,
    progress: Annotated[bool, typer.Option(help="Show live progress on stderr.")] = True,
    router: Annotated[
        str | None,
        typer.Option(help="Router endpoint to listen on (default: a free port on 127.0.0.1)."),
    ] = None,
    method: MethodArg = MethodOpt.rgx,
    route_search: SearchOptT = CENTER_SEARCH,
    route_start: RouteStartOpt = CENTER_START,
    assignment: AssignOpt = CENTER_ASSIGNMENT,
    fault: Annotated[
        list[str] | None,
        typer.Option(
            help="Inject a failure (repeatable): ACTION:TARGET@T[+D], ACTION kill, stop "
            "(SIGSTOP, SIGCONT after D) or restart (after D), TARGET center or rN, T and D "
            "simulated seconds from the start; e.g. kill:r2@60, restart:center@60+10."
        ),
    ] = None,
    checkpoint_s: Annotated[
        float,
        typer.Option(
            min=0.1,
            help="Real seconds between checkpoints of the results (at least 20 times the "
            "CPU the last one took).",
        ),
    ] = 10.0,
    secure: Annotated[
        bool,
        typer.Option(
            help="TLS links, client certificates, passwords and per-robot access rules at "
            "the router, with throwaway credentials (see deploy/README.md)."
        ),
    ] = False,
    record: RecordOpt = None,
    live: Annotated[
        bool,
        typer.Option(help="Serve the run live to Foxglove (WebSocket); prints the address."),
    ] = False,
    live_host: LiveHostOpt = "127.0.0.1",
    live_port: LivePortOpt = 8765,
    log_level: LogOpt = "INFO",
) -> None:
    """Run a whole local team (router, simulator, center, clients; one process each)."""
    from rgx.team import Fault, TeamOptions, run_team

    try:
        faults = tuple(Fault.parse(f) for f in fault or ())
    except ValueError as exc:
        fail(f"--fault: {exc}")

    if out is not None and out.exists():
        fail(f"results folder {out} exists; choose another --out")
    if not (0 < speed <= 1000):
        fail(f"--speed must be in (0, 1000], got {speed}")
    if not timeout_s > 0:
        fail(f"--timeout-s must be positive, got {timeout_s}")
    given = given_starts(start, starts_file)
    # A bad map or start pose fails here, before any process starts.
    load_truth(map_name, seed=seed, robots=robots, given=given)
    if router is not None:
        zenoh_config(None, [router], None, mode="router")  # a bad endpoint fails here too
        if secure and not router.startswith("tls/"):
            fail(f"--secure needs a tls/host:port --router, not {router!r}")
    check_record_path(record, out)
    opts = TeamOptions(
        map_name=map_name,
        robots=robots,
        starts=given,
        time_scale=speed,
        seed=seed,
        out=out,
        timeout_s=timeout_s,
        progress=progress,
        log_level=log_level,
        router=router,
        method=method.value,
        route_search=route_search.value,
        route_start=route_start.value,
        assignment=assignment.value,
        faults=faults,
        checkpoint_s=checkpoint_s,
        secure=secure,
        record=record,
        live=(live_host, live_port) if live else None,
    )
    try:
        report = asyncio.run(run_team(opts))
    except (ValueError, FileExistsError, OSError) as exc:
        fail(str(exc))
    m = report.metrics
    t = m.get("exploration_time_s")
    share = m.get("explored_share_of_observable")
    dist = m.get("mean_distance_m")
    typer.echo(
        f"{report.outcome}: explored "
        + (f"{100 * share:.1f}%" if isinstance(share, float) else "?")
        + " of the observable area"
        + (f" in {t:.0f} s" if isinstance(t, float) else "")
        + (f"; mean distance {dist:.0f} m" if isinstance(dist, float) else "")
        + f"; results in {report.folder}"
    )
    if report.outcome != "complete":
        raise typer.Exit(1)
