"""The ``rgx`` command line: builds the configuration once and runs one job.

May import: any part of rgx.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
from enum import StrEnum
from pathlib import Path
from typing import Annotated, NoReturn

import numpy as np
import typer

from rgx.algo.grid import OccupancyGrid
from rgx.algo.settings import PlannerSettings, SettingsError
from rgx.fileio import atomic_write
from rgx.maps import BUILTIN_MAPS, MapFormatError, UnknownMapError, resolve_map, save_map
from rgx.maps.mapserver import start_pose_comment
from rgx.transport.bus import Bus, ZenohConfig

app = typer.Typer(
    name="rgx",
    help="RegionGraph multi-robot exploration.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def main(argv: list[str] | None = None) -> None:
    """The ``rgx`` script: ``app``, with a bad option or argument reported in one line
    (``rgx team: error: Invalid value for '--robots' ...``) and exit status 2, rather
    than typer's boxed usage screen."""
    # typer >= 0.16 vendors click (typer._click); the usage error is BadParameter's base.
    usage_error: type[Exception] = typer.BadParameter.__mro__[1]
    try:
        code = app(args=argv, standalone_mode=False)
    except usage_error as exc:
        ctx = getattr(exc, "ctx", None)
        if type(exc).__name__ == "NoArgsIsHelpError" and ctx is not None:
            typer.echo(ctx.get_help())  # plain "rgx": the help, as typer would show it
            raise SystemExit(2) from None
        where = ctx.command_path if ctx is not None else "rgx"
        message = " ".join(str(exc.format_message()).split())  # type: ignore[attr-defined]
        typer.echo(f"{where}: error: {message} (see {where} --help)", err=True)
        raise SystemExit(2) from None
    except typer.Abort:
        typer.echo("aborted", err=True)
        raise SystemExit(130) from None
    raise SystemExit(code if isinstance(code, int) else 0)


class ObjectiveOpt(StrEnum):
    makespan = "makespan"
    sum = "sum"
    latency = "latency"


class MethodOpt(StrEnum):
    """rgx: the hierarchy; the others are the centralized baselines."""

    rgx = "rgx"
    ctr = "ctr"
    mtsp = "mtsp"
    gre = "gre"


MethodArg = Annotated[
    MethodOpt,
    typer.Option(
        help="Planning framework: rgx (hierarchical) or a centralized baseline: ctr "
        "(RegionGraph without the hierarchy), mtsp (Voronoi + TSP), gre (greedy)."
    ),
]


def fail(message: str) -> NoReturn:
    """Print a one-line error and exit with status 2 (bad input), no traceback."""
    typer.echo(f"rgx: error: {message}", err=True)
    raise typer.Exit(2)


def load_truth(map_name: str, seed: int | None = None) -> tuple[OccupancyGrid, np.ndarray]:
    """Ground truth and start poses (k, 3), or a clean exit on a bad name or file."""
    try:
        grid, poses = resolve_map(map_name, seed=seed)
    except (UnknownMapError, MapFormatError) as exc:
        fail(str(exc))
    return grid, np.asarray(poses, dtype=np.float64).reshape(-1, 3)


def build_settings(
    sensor_range_m: float, robot_radius_m: float, time_limit_ms: float, objective: ObjectiveOpt
) -> PlannerSettings:
    try:
        return PlannerSettings(
            sensor_range_m=sensor_range_m,
            robot_radius_m=robot_radius_m,
            solver_time_limit_s=time_limit_ms / 1000.0,
            objective=objective.value,
        )
    except SettingsError as exc:
        fail(str(exc))


MapOpt = Annotated[
    str,
    typer.Option(
        "--map", "-m", help=f"Built-in map ({', '.join(BUILTIN_MAPS)}) or a map_server YAML file."
    ),
]
SensorOpt = Annotated[float, typer.Option(help="Sensor range, metres.")]
RadiusOpt = Annotated[float, typer.Option(help="Robot radius, metres.")]
LimitOpt = Annotated[float, typer.Option(help="Routing solver time limit, milliseconds.")]
ObjOpt = Annotated[ObjectiveOpt, typer.Option(help="Routing objective.")]


@app.command("plan")
def plan_cmd(
    map_name: MapOpt = "campus",
    robots: Annotated[int, typer.Option("--robots", "-n", min=1, max=64, help="Team size.")] = 4,
    explored: Annotated[
        float, typer.Option(min=0.0, max=1.0, help="Share of the free space already explored.")
    ] = 0.5,
    seed: Annotated[int, typer.Option(help="Seed of every random choice.")] = 0,
    out: Annotated[Path, typer.Option("--out", "-o", help="Where to write the PNG.")] = Path(
        "plan.png"
    ),
    sensor_range_m: SensorOpt = 6.0,
    robot_radius_m: RadiusOpt = 0.3,
    time_limit_ms: LimitOpt = 50.0,
    objective: ObjOpt = ObjectiveOpt.makespan,
    as_json: Annotated[bool, typer.Option("--json", help="Print the summary as JSON.")] = False,
) -> None:
    """Plan once on a partly explored map and draw the plan (regions, RRG, routes)."""
    from rgx.algo.planner import plan
    from rgx.algo.sensor import partially_explored
    from rgx.recording.render import render_plan, save_png

    settings = build_settings(sensor_range_m, robot_radius_m, time_limit_ms, objective)
    truth, starts = load_truth(map_name)
    if robots > starts.shape[0]:
        fail(f"the map has start poses for {starts.shape[0]} robots, not {robots}")
    xy = starts[:robots, :2]
    known = partially_explored(
        truth, xy, explored, range_m=settings.sensor_range_m, robot_radius_m=settings.robot_radius_m
    )
    result = plan(known, xy, rng=np.random.default_rng(seed), settings=settings)
    try:
        save_png(render_plan(known, result), out)
    except OSError as exc:
        fail(f"cannot write {out}: {exc.strerror or exc}")
    summary = {
        "map": map_name,
        "robots": robots,
        "explored": explored,
        "frontiers": len(result.frontiers),
        "regions": result.graph.size,
        "dropped_frontiers": len(result.viewpoints.dropped),
        "rrg_nodes": result.rrg.n_nodes,
        "routes": [list(s) for s in result.routes.sequences],
        "route_costs_m": [round(c, 2) for c in result.routes.costs_m],
        "makespan_m": round(result.routes.makespan_m, 2),
        "plan_ms": {k: round(v * 1000, 2) for k, v in result.timings_s.items()},
        "picture": str(out),
    }
    if as_json:
        typer.echo(json.dumps(summary, indent=2))
        return
    typer.echo(
        f"{map_name}: {robots} robots, {explored:.0%} explored -> "
        f"{summary['frontiers']} frontiers, "
        f"{summary['regions']} regions, makespan {summary['makespan_m']} m, "
        f"plan {result.total_time_s * 1000:.0f} ms"
    )
    for v, (seq, cost) in enumerate(
        zip(result.routes.sequences, result.routes.costs_m, strict=True)
    ):
        typer.echo(f"  r{v + 1}: regions {list(seq)} ({cost:.1f} m)")
    typer.echo(f"picture: {out}")


@app.command("bench-plan")
def bench_plan_cmd(
    maps: Annotated[
        list[str] | None,
        typer.Option("--map", "-m", help="Maps to time (repeatable); default: the built-in four."),
    ] = None,
    shared_maps: Annotated[
        Path | None,
        typer.Option(help="A folder of map_server YAML files: the largest one is added."),
    ] = None,
    repeats: Annotated[int, typer.Option(min=1, help="Plans per case (medians are reported).")] = 5,
    team_sizes: Annotated[str, typer.Option(help="Comma-separated team sizes.")] = "1,2,4,8",
    time_limit_ms: LimitOpt = 50.0,
    objective: ObjOpt = ObjectiveOpt.makespan,
    out: Annotated[Path | None, typer.Option(help="Write the full results as JSON here.")] = None,
) -> None:
    """Time plan() per stage on half-explored maps; print Markdown tables."""
    from rgx.evaluation.bench_plan import markdown as to_markdown
    from rgx.evaluation.bench_plan import run

    settings = build_settings(6.0, 0.3, time_limit_ms, objective)
    try:
        sizes = tuple(int(v) for v in team_sizes.split(","))
    except ValueError:
        fail(f"--team-sizes must be integers separated by commas, got {team_sizes!r}")
    if any(s < 1 for s in sizes):
        fail("--team-sizes must be positive")
    names = list(maps) if maps else list(BUILTIN_MAPS)
    if shared_maps is not None:
        if not shared_maps.is_dir():
            fail(f"--shared-maps {shared_maps} is not a folder")
        yamls = sorted(shared_maps.glob("*.yaml"))
        if not yamls:
            fail(f"no .yaml map in {shared_maps}")
        sized = []
        for y in yamls:
            grid, _ = load_truth(str(y))
            sized.append((grid.shape[0] * grid.shape[1], str(y)))
        names.append(max(sized)[1])
    cases = []
    for name in names:
        grid, starts = load_truth(name)
        cases.append((Path(name).stem if name.endswith((".yaml", ".yml")) else name, grid, starts))
    quality = [("campus", 4), ("campus", 8)]
    if shared_maps is not None:
        quality.append((cases[-1][0], 8))
    result = run(
        cases,
        settings=settings,
        repeats=repeats,
        team_sizes=sizes,
        quality_cases=quality,
        progress=lambda msg: typer.echo(f"... {msg}", err=True),
    )
    typer.echo(to_markdown(result))
    if out is not None:
        try:
            atomic_write(out, json.dumps(result, indent=1).encode())
        except OSError as exc:
            fail(f"cannot write {out}: {exc.strerror or exc}")
        typer.echo(f"results: {out}", err=True)


@app.command("maps")
def maps_cmd() -> None:
    """List the built-in maps."""

    for name in BUILTIN_MAPS:
        grid, starts = load_truth(name)
        typer.echo(
            f"{name:8s} {grid.width_m:.0f} m x {grid.height_m:.0f} m at {grid.resolution} m/cell, "
            f"free {grid.free.sum() * grid.cell_area_m2:.0f} m2, {starts.shape[0]} start poses"
        )


@app.command("export-map")
def export_map_cmd(
    name: Annotated[str, typer.Argument(help="Built-in map name or map_server YAML.")],
    yaml_path: Annotated[Path, typer.Argument(help="Output YAML path (the PGM goes beside it).")],
) -> None:
    """Write a map in ROS map_server format (YAML + PGM), start poses as comments."""

    grid, starts = load_truth(name)
    poses = [tuple(float(v) for v in p) for p in starts]
    try:
        path = save_map(grid, yaml_path, comments=[start_pose_comment(p) for p in poses])
    except OSError as exc:
        fail(f"cannot write {yaml_path}: {exc.strerror or exc}")
    typer.echo(f"wrote {path}")


# -- the distributed team ----------------------------------------------------------------

ConnectOpt = Annotated[
    list[str] | None,
    typer.Option(
        "--connect", "-e", help="Zenoh endpoint to connect to (repeatable), e.g. tcp/10.0.0.2:7447."
    ),
]
ListenOpt = Annotated[
    list[str] | None,
    typer.Option("--listen", "-l", help="Zenoh endpoint to listen on (repeatable)."),
]
ZenohFileOpt = Annotated[
    Path | None,
    typer.Option("--zenoh-config", help="A Zenoh JSON5 configuration file (see deploy/)."),
]
LogOpt = Annotated[str, typer.Option(help="Log level: DEBUG, INFO, WARNING, ERROR.")]
ParentOpt = Annotated[
    int | None,
    typer.Option(help="Stop when the process with this PID is no longer the parent (rgx team)."),
]


def zenoh_config(
    connect: list[str] | None,
    listen: list[str] | None,
    config_file: Path | None,
    *,
    mode: str = "client",
) -> ZenohConfig:
    """The bus configuration from the command line, or a clean exit on a bad value."""
    if config_file is not None and not config_file.is_file():
        fail(f"--zenoh-config {config_file} is not a file")
    try:
        cfg = ZenohConfig(
            mode=mode,  # type: ignore[arg-type]
            connect=tuple(connect or ()),
            listen=tuple(listen or ()),
            config_file=str(config_file) if config_file else None,
        )
        if config_file is not None:
            cfg.to_zenoh()  # a file Zenoh cannot parse fails here, not once the node runs
    except ValueError as exc:
        fail(" ".join(str(exc).split()))  # Zenoh's parse errors span several lines
    return cfg


def parse_robots(value: str) -> list[str]:
    from rgx.protocol import valid_robot_id

    names = [v.strip() for v in value.split(",") if v.strip()]
    bad = [n for n in names if not valid_robot_id(n)]
    if not names or bad or len(set(names)) != len(names):
        fail(
            f"--robots must be distinct robot ids (a lower-case letter, then letters, digits "
            f"or '_'; not 'global') separated by commas, got {value!r}"
        )
    return names


@app.command("router")
def router_cmd(
    listen: ListenOpt = None,
    config_file: ZenohFileOpt = None,
    exit_with_parent: ParentOpt = None,
    log_level: LogOpt = "INFO",
) -> None:
    """Run a Zenoh router (a Python session in router mode; no external binary)."""
    import asyncio
    import signal

    from rgx.node.process import setup_logging, watch_parent
    from rgx.transport.bus import serve_router

    setup_logging("router", log_level)
    # The default endpoint applies only without a config file (whose endpoints then count).
    default = ["tcp/127.0.0.1:7447"] if config_file is None else None
    cfg = zenoh_config(None, listen or default, config_file, mode="router")

    async def main() -> None:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        if exit_with_parent is None:
            await serve_router(cfg, stop)
            return
        async with asyncio.TaskGroup() as tg:
            tg.create_task(watch_parent(exit_with_parent, stop))
            tg.create_task(serve_router(cfg, stop))

    from rgx.transport.bus import ZenohOpenError

    problem = None
    try:
        asyncio.run(main())
    except* ZenohOpenError as group:  # e.g. an address it cannot listen on
        problem = " ".join(str(group.exceptions[0]).split())
    if problem is not None:
        fail(problem)
    # The session is closed. Leave without the interpreter's finalization: a Zenoh thread
    # that calls into Python during it is ended by a forced unwind, which aborts the process
    # ("FATAL: exception not rethrown", exit -6; seen twice in 60 team shutdowns, after a
    # client had been SIGSTOPped or restarted).
    import logging
    import os
    import sys

    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


@app.command("sim")
def sim_cmd(
    map_name: MapOpt = "campus",
    robots: Annotated[
        int, typer.Option("--robots", "-n", min=1, max=64, help="Team size (r1..rN).")
    ] = 4,
    speed: Annotated[float, typer.Option(help="Simulated seconds per real second.")] = 1.0,
    speed_mps: Annotated[float, typer.Option(help="Robot speed, m/s.")] = 1.0,
    sensor_range_m: SensorOpt = 6.0,
    robot_radius_m: RadiusOpt = 0.3,
    seed: Annotated[int, typer.Option(help="Seed of the 'random' map.")] = 0,
    start: Annotated[
        list[str] | None,
        typer.Option(
            help="Start pose 'x,y[,yaw]' in metres/radians, once per robot (r1, r2, ...); "
            "default: the map's start area, --robots of them."
        ),
    ] = None,
    connect: ConnectOpt = None,
    listen: ListenOpt = None,
    config_file: ZenohFileOpt = None,
    exit_with_parent: ParentOpt = None,
    log_level: LogOpt = "INFO",
) -> None:
    """Run the world simulator: ground truth, robots, range sensors and navigation."""
    from pydantic import ValidationError

    from rgx.node.process import run_node, setup_logging
    from rgx.sim_world import SimSettings, WorldSim, run_sim

    setup_logging("sim", log_level)
    try:
        settings = SimSettings(
            speed_mps=speed_mps,
            sensor_range_m=sensor_range_m,
            robot_radius_m=robot_radius_m,
            time_scale=speed,
        )
    except ValidationError as exc:
        fail(_first_error(exc))
    truth, starts = load_truth(map_name, seed=seed)
    if start:
        starts = np.array([_parse_pose(v) for v in start])
        robots = len(start)
    if robots > starts.shape[0]:
        fail(f"the map has start poses for {starts.shape[0]} robots, not {robots}")
    try:
        sim = WorldSim(truth, {f"r{i + 1}": tuple(starts[i]) for i in range(robots)}, settings)
    except ValueError as exc:
        fail(str(exc))
    cfg = zenoh_config(connect, listen, config_file)

    async def body(bus: Bus, stop: asyncio.Event) -> None:
        await run_sim(bus, sim, settings, stop=stop)

    raise typer.Exit(run_node(cfg, body, name="sim", parent_pid=exit_with_parent))


@app.command("center")
def center_cmd(
    robots: Annotated[
        str, typer.Option(help="The team's robot ids, comma-separated.")
    ] = "r1,r2,r3,r4",
    sensor_range_m: SensorOpt = 6.0,
    robot_radius_m: RadiusOpt = 0.3,
    time_limit_ms: LimitOpt = 50.0,
    objective: ObjOpt = ObjectiveOpt.makespan,
    abnormal_threshold_m: Annotated[
        float, typer.Option(help="Replan when a subtask runs this many metres over.")
    ] = 20.0,
    seed: Annotated[int, typer.Option(help="Seed of the planner.")] = 0,
    method: MethodArg = MethodOpt.rgx,
    connect: ConnectOpt = None,
    listen: ListenOpt = None,
    config_file: ZenohFileOpt = None,
    exit_with_parent: ParentOpt = None,
    log_level: LogOpt = "INFO",
) -> None:
    """Run the center: merge maps, plan over the whole map, send subtasks."""
    from pydantic import ValidationError

    from rgx.center import CenterCore, CenterSettings, run_center
    from rgx.node.planjob import make_executor
    from rgx.node.process import run_node, setup_logging

    setup_logging("center", log_level)
    names = parse_robots(robots)
    try:
        settings = CenterSettings(
            sensor_range_m=sensor_range_m,
            robot_radius_m=robot_radius_m,
            solver_time_limit_ms=time_limit_ms,
            objective=objective.value,
            abnormal_threshold_m=abnormal_threshold_m,
            seed=seed,
            method=method.value,
        )
        settings.planner()
    except (ValidationError, SettingsError) as exc:
        fail(_first_error(exc))
    cfg = zenoh_config(connect, listen, config_file)

    async def body(bus: Bus, stop: asyncio.Event) -> None:
        executor = make_executor()
        try:
            await run_center(bus, CenterCore(settings, names), stop=stop, executor=executor)
        finally:
            executor.shutdown(wait=False, cancel_futures=True)

    raise typer.Exit(run_node(cfg, body, name="center", parent_pid=exit_with_parent))


@app.command("client")
def client_cmd(
    robot: Annotated[str, typer.Option(help="This client's robot id.")] = "r1",
    sensor_range_m: SensorOpt = 6.0,
    robot_radius_m: RadiusOpt = 0.3,
    time_limit_ms: LimitOpt = 20.0,
    seed: Annotated[int, typer.Option(help="Seed of the planner.")] = 0,
    connect: ConnectOpt = None,
    listen: ListenOpt = None,
    config_file: ZenohFileOpt = None,
    exit_with_parent: ParentOpt = None,
    log_level: LogOpt = "INFO",
) -> None:
    """Run the client of one robot: follow subtasks, plan locally, drive the robot."""
    from pydantic import ValidationError

    from rgx.client import ClientCore, ClientSettings, run_client
    from rgx.node.planjob import make_executor
    from rgx.node.process import run_node, setup_logging

    setup_logging(f"client-{robot}", log_level)
    parse_robots(robot)
    try:
        settings = ClientSettings(
            robot=robot,
            sensor_range_m=sensor_range_m,
            robot_radius_m=robot_radius_m,
            solver_time_limit_ms=time_limit_ms,
            seed=seed,
        )
        settings.planner()
    except (ValidationError, SettingsError) as exc:
        fail(_first_error(exc))
    cfg = zenoh_config(connect, listen, config_file)

    async def body(bus: Bus, stop: asyncio.Event) -> None:
        executor = make_executor()
        try:
            await run_client(bus, ClientCore(settings), stop=stop, executor=executor)
        finally:
            executor.shutdown(wait=False, cancel_futures=True)

    raise typer.Exit(run_node(cfg, body, name=f"client-{robot}", parent_pid=exit_with_parent))


@app.command("replan")
def replan_cmd(
    connect: ConnectOpt = None,
    config_file: ZenohFileOpt = None,
) -> None:
    """Ask a running center to plan again now."""
    _send_command("replan", connect, config_file)


@app.command("stop")
def stop_cmd(
    connect: ConnectOpt = None,
    config_file: ZenohFileOpt = None,
) -> None:
    """Stop a running team (center, clients and simulator)."""
    _send_command("stop", connect, config_file)


def _send_command(kind: str, connect: list[str] | None, config_file: Path | None) -> None:
    from rgx.protocol import Command, Keys, encode
    from rgx.transport.bus import ZenohBus

    # The local default router only when neither an endpoint nor a configuration file (which
    # may name its own, such as a secure team's TLS endpoint) is given.
    default = ["tcp/127.0.0.1:7447"] if config_file is None else []
    cfg = zenoh_config(connect or default, None, config_file)

    async def main() -> None:
        bus = await ZenohBus.open(cfg)
        try:
            # A put before the session has met the router is lost: send a few times.
            for _ in range(5):
                bus.publish(Keys.CMD, encode(Command(kind=kind, issued_by="cli")))
                await asyncio.sleep(0.2)
        finally:
            await bus.aclose()

    from rgx.transport.bus import ZenohOpenError

    try:
        asyncio.run(main())
    except ZenohOpenError as exc:  # no router answered
        fail(" ".join(str(exc).split()))
    typer.echo(f"sent {kind}")


RecordOpt = Annotated[
    Path | None,
    typer.Option(
        help="Record the run as an MCAP file (Foxglove channels: map, regions, robots, "
        "paths, goals, subtasks, the center's log); must not exist. OUT/NAME.mcap is "
        "written into the results folder."
    ),
]
LiveHostOpt = Annotated[str, typer.Option(help="Address the live view listens on.")]
LivePortOpt = Annotated[
    int, typer.Option(min=0, max=65535, help="Port of the live view (0: any free port).")
]


def _check_record_path(record: Path | None, out: Path | None = None) -> None:
    """A new .mcap file in an existing folder, or directly in the results folder ``out``."""
    if record is None:
        return
    if record.suffix != ".mcap":
        fail(f"--record must name a .mcap file, got {record}")
    if out is not None and record.parent.resolve() == out.resolve():
        return  # written with the results (the folder does not exist yet)
    if record.exists():
        fail(f"recording {record} exists; choose another --record")
    if not record.parent.is_dir():
        fail(f"folder {record.parent} of --record does not exist")


@app.command("view")
def view_cmd(
    connect: ConnectOpt = None,
    config_file: ZenohFileOpt = None,
    host: LiveHostOpt = "127.0.0.1",
    port: LivePortOpt = 8765,
    record: RecordOpt = None,
    map_name: Annotated[
        str | None,
        typer.Option(
            "--map",
            help="The team's map (name or YAML), to show the explored share of its "
            "observable area; the robots' starts are taken from it.",
        ),
    ] = None,
    robots: Annotated[
        int, typer.Option("--robots", "-n", min=1, max=64, help="Team size, with --map.")
    ] = 4,
    sensor_range_m: Annotated[float, typer.Option(help="Sensor range, with --map.")] = 6.0,
) -> None:
    """Watch a running team in Foxglove: serve its channels over WebSocket (and record)."""
    import signal

    from rgx.recording.record import RecordSession, run_view
    from rgx.transport.bus import ZenohBus, ZenohOpenError

    _check_record_path(record)
    default = ["tcp/127.0.0.1:7447"] if config_file is None else []
    cfg = zenoh_config(connect or default, None, config_file)
    observable = None
    if map_name is not None:
        from rgx.algo.bounds import observable_mask

        truth, starts = load_truth(map_name)
        observable = observable_mask(truth, np.asarray(starts)[:robots, :2], sensor_range_m, 0.3)

    async def main() -> dict[str, object]:
        bus = await ZenohBus.open(cfg)
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        session = RecordSession(record=record, live=(host, port), observable=observable)
        try:
            assert session.live is not None
            typer.echo(session.live.banner(), err=True)
            await run_view(bus, session.recorder, stop)
        finally:
            summary = session.close()
            await bus.aclose()
        return summary

    try:
        summary = asyncio.run(main())
    except ZenohOpenError as exc:
        fail(" ".join(str(exc).split()))
    except OSError as exc:
        fail(str(exc))
    if record is not None:
        typer.echo(f"recorded {sum(summary.get('messages', {}).values())} messages in {record}")  # type: ignore[attr-defined]


@app.command("render")
def render_cmd(
    recording: Annotated[
        Path,
        typer.Argument(help="An MCAP recording, or a folder holding one (e.g. a results folder)."),
    ],
    out: Annotated[
        Path, typer.Option("--out", "-o", help="The animation: .gif, or .mp4 (needs rgx[video]).")
    ],
    fps: Annotated[float, typer.Option(min=1.0, max=60.0, help="Frames per second.")] = 10.0,
    speedup: Annotated[
        float, typer.Option(min=0.1, help="Simulated seconds per second of animation.")
    ] = 20.0,
    scale: Annotated[
        int | None, typer.Option(min=1, max=16, help="Pixels per cell (default: ~600 px wide).")
    ] = None,
    max_frames: Annotated[int, typer.Option(min=1, help="At most this many frames.")] = 3000,
) -> None:
    """Animate a recorded run: map, regions, robots, trajectories, time and explored share."""
    from rgx.recording.record import find_recording
    from rgx.recording.video import render_recording

    if out.suffix.lower() not in (".gif", ".mp4"):
        fail(f"--out must end in .gif or .mp4, got {out}")
    if not out.parent.is_dir():
        fail(f"folder {out.parent} of --out does not exist")
    try:
        path = find_recording(recording)
        stats = render_recording(
            path, out, fps=fps, speedup=speedup, scale=scale, max_frames=max_frames
        )
    except (ValueError, FileNotFoundError, RuntimeError) as exc:
        fail(str(exc))
    typer.echo(
        f"wrote {stats.path}: {stats.frames} frames, {stats.width}x{stats.height}, "
        f"{stats.sim_span_s:.0f} simulated s, in {stats.seconds:.1f} s"
    )


@app.command("export-ros")
def export_ros_cmd(
    recording: Annotated[
        Path,
        typer.Argument(help="An MCAP recording, or a folder holding one (e.g. a results folder)."),
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="The rosbag2 folder (must not exist).")],
) -> None:
    """Export a recorded run as a ROS 2 bag: /map, /<robot>/pose and /<robot>/path."""
    from rgx.recording.record import find_recording
    from rgx.recording.rosbag import export_rosbag

    try:
        stats = export_rosbag(find_recording(recording), out)
    except (ValueError, FileNotFoundError, FileExistsError) as exc:
        fail(str(exc))
    counts = ", ".join(f"{t} {n}" for t, n in sorted(stats.messages.items()))
    typer.echo(f"wrote {stats.path}: {counts}")


@app.command("team")
def team_cmd(
    map_name: MapOpt = "campus",
    robots: Annotated[int, typer.Option("--robots", "-n", min=1, max=8, help="Team size.")] = 4,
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
        typer.Option(min=0.1, help="Real seconds between checkpoints of the results."),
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
    load_truth(map_name, seed=seed)  # a bad map fails here, before any process starts
    if router is not None:
        zenoh_config(None, [router], None, mode="router")  # a bad endpoint fails here too
        if secure and not router.startswith("tls/"):
            fail(f"--secure needs a tls/host:port --router, not {router!r}")
    _check_record_path(record, out)
    opts = TeamOptions(
        map_name=map_name,
        robots=robots,
        time_scale=speed,
        seed=seed,
        out=out,
        timeout_s=timeout_s,
        progress=progress,
        log_level=log_level,
        router=router,
        method=method.value,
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


def _parse_pose(text: str) -> tuple[float, float, float]:
    import math

    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        fail(f"--start {text!r}: expected 'x,y' or 'x,y,yaw' (numbers)")
    if len(values) not in (2, 3) or not all(math.isfinite(v) for v in values):
        fail(f"--start {text!r}: expected 'x,y' or 'x,y,yaw' (finite numbers)")
    return (values[0], values[1], values[2] if len(values) == 3 else 0.0)


def _first_error(exc: Exception) -> str:
    from pydantic import ValidationError

    if isinstance(exc, ValidationError):
        e = exc.errors()[0]
        where = ".".join(str(p) for p in e.get("loc", ()))
        return f"{where}: {e.get('msg', 'invalid')}"
    return str(exc)


def _csv(option: str, value: str, allowed: tuple[str, ...] | None = None) -> list[str]:
    items = [v.strip() for v in value.split(",") if v.strip()]
    if not items:
        fail(f"{option} needs at least one value")
    if allowed is not None:
        bad = [v for v in items if v not in allowed]
        if bad:
            fail(f"{option}: unknown {', '.join(bad)} (choose from {', '.join(allowed)})")
    return list(dict.fromkeys(items))


def _ints(option: str, value: str, low: int, high: int) -> list[int]:
    try:
        out = [int(v) for v in _csv(option, value)]
    except ValueError:
        fail(f"{option} must be integers separated by commas, got {value!r}")
    if any(not low <= v <= high for v in out):
        fail(f"{option} values must be in [{low}, {high}], got {value!r}")
    return out


@app.command("bench")
def bench_cmd(
    methods: Annotated[
        str, typer.Option(help="Methods, comma-separated: rgx (ours), ctr, mtsp, gre.")
    ] = "rgx,ctr,mtsp,gre",
    maps: Annotated[
        str,
        typer.Option(
            "--maps",
            "-m",
            help="Comma-separated built-in names, map_server YAML files or folders of them.",
        ),
    ] = "empty,grid,random,campus",
    robots: Annotated[str, typer.Option("--robots", "-n", help="Team sizes, comma-separated.")] = (
        "1,2,4"
    ),
    trials: Annotated[
        int, typer.Option(min=1, max=1000, help="Seeds per case: first-seed onwards.")
    ] = 5,
    first_seed: Annotated[
        int,
        typer.Option(
            min=0,
            help="The first seed (tune on some seeds, report on fresh ones: --first-seed 5).",
        ),
    ] = 0,
    compute_time: Annotated[
        str,
        typer.Option(
            help="measured (plan time is charged to the simulated clock), ignored, or both "
            "(comma-separated)."
        ),
    ] = "measured",
    workers: Annotated[
        int,
        typer.Option(
            min=1,
            max=256,
            help="Worker processes of the local dask cluster (default: one per core).",
        ),
    ] = max(1, os.cpu_count() or 1),
    scheduler: Annotated[
        str | None,
        typer.Option(
            help="Run on an existing dask cluster instead (tcp://HOST:8786; its workers need "
            "rgx, not the map files). --workers is then ignored."
        ),
    ] = None,
    out: Annotated[
        Path | None, typer.Option("--out", "-o", help="Results folder (must not exist).")
    ] = None,
    time_cap_s: Annotated[
        float, typer.Option(help="Simulated seconds before a run counts as failed.")
    ] = 3600.0,
    coverage: Annotated[
        float, typer.Option(help="Share of the observable area that counts as explored.")
    ] = 0.99,
    solver_solutions: Annotated[
        int,
        typer.Option(
            help="Routing search budget in solutions (reproducible); 0: the live team's time "
            "limits (50 ms center, 20 ms client)."
        ),
    ] = 50,
    pictures: Annotated[bool, typer.Option(help="Overlap pictures for the first seed.")] = True,
    reference: Annotated[
        bool,
        typer.Option(
            help="Build the full-knowledge reference once per map and team size (AET / FK "
            "in the report; seconds to a minute each)."
        ),
    ] = True,
    resume: Annotated[
        bool,
        typer.Option(
            help="Continue the interrupted benchmark in --out (same options): keep its "
            "finished runs, run the rest."
        ),
    ] = False,
    record: Annotated[
        bool,
        typer.Option(
            help="Record every run as an MCAP file in recordings/ (about 1 MB per run on "
            "the built-in maps; see rgx render)."
        ),
    ] = False,
    progress: Annotated[bool, typer.Option(help="Show a progress bar on stderr.")] = True,
) -> None:
    """Compare rgx with the baselines in the simulated-clock benchmark; write a report."""
    import shlex
    import sys
    import time

    from rgx.evaluation.bench import BenchError, BenchOptions, expand_maps, run_bench
    from rgx.evaluation.records import COMPUTE_TIMES, METHODS
    from rgx.evaluation.simrun import RunSpec

    chosen = _csv("--methods", methods, METHODS)
    modes = _csv("--compute-time", compute_time.replace("both", "measured,ignored"), COMPUTE_TIMES)
    sizes = _ints("--robots", robots, 1, 64)
    if not 0.0 < coverage <= 1.0:
        fail(f"--coverage must be in (0, 1], got {coverage}")
    if not time_cap_s > 0:
        fail(f"--time-cap-s must be positive, got {time_cap_s}")
    if solver_solutions < 0:
        fail(f"--solver-solutions must be >= 0, got {solver_solutions}")
    try:
        names = expand_maps(_csv("--maps", maps))
    except BenchError as exc:
        fail(str(exc))
    for name in names:
        _, starts = load_truth(name)
        if max(sizes) > len(starts):
            fail(f"{name} has start poses for {len(starts)} robots, not {max(sizes)}")
    folder = out or Path("results") / time.strftime("bench-%Y%m%d-%H%M%S")
    if resume and out is None:
        fail("--resume needs --out: the folder of the benchmark to continue")
    if folder.exists() and not resume:
        fail(f"results folder {folder} exists; choose another --out (or --resume)")
    opts = BenchOptions(
        methods=tuple(chosen),  # type: ignore[arg-type]
        maps=tuple(names),
        robots=tuple(sizes),
        seeds=tuple(range(first_seed, first_seed + trials)),
        compute_times=tuple(modes),  # type: ignore[arg-type]
        out=folder,
        workers=workers,
        base=RunSpec(
            time_cap_s=time_cap_s,
            coverage_goal=coverage,
            solver_solutions=solver_solutions or None,
            reference=reference,
        ),
        pictures=pictures,
        resume=resume,
        record=record,
        scheduler=scheduler,
    )
    total = len(opts.specs())
    command = "rgx bench " + shlex.join(sys.argv[2:]) if len(sys.argv) > 1 else "rgx bench"
    bar = None
    if progress and sys.stderr.isatty():
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        bar = Progress(
            TextColumn("bench"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
            TimeRemainingColumn(), TextColumn("{task.fields[last]}"),
        )  # fmt: skip
        task = bar.add_task("bench", total=total, last="")
        bar.start()

    def on_done(rec: object, n: int, of: int) -> None:
        from rgx.evaluation.records import RunRecord

        assert isinstance(rec, RunRecord)
        aet = f"{rec.aet_s:.0f} s" if rec.aet_s is not None else rec.outcome
        line = f"{rec.method} {rec.map} {rec.robots}r s{rec.seed} {rec.compute_time}: {aet}"
        if bar is not None:
            bar.update(task, completed=n, last=line)
        elif progress:
            typer.echo(f"[{n}/{of}] {line}", err=True)

    where = f"the dask cluster at {scheduler}" if scheduler else f"{workers} local workers"
    typer.echo(f"{total} runs on {where}; results in {folder}", err=True)
    # SIGINT (Ctrl-C, kill -INT) stops the runs and writes the report, as every other rgx
    # command stops on it, also when the shell started the benchmark in the background,
    # where a non-interactive shell's children inherit SIGINT ignored.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        result = run_bench(opts, command=command, on_done=on_done)
    except BenchError as exc:
        fail(str(exc))
    finally:
        if bar is not None:
            bar.stop()
    failed = sum(r.outcome != "complete" for r in result.records)
    retried = f", {result.retried} retried after a worker died" if result.retried else ""
    typer.echo(
        f"{len(result.records)}/{total} runs in {result.wall_time_s:.0f} s "
        f"({failed} did not complete{retried}); summary: {folder / 'summary.md'}"
    )
    if result.interrupted:
        raise typer.Exit(130)


@app.command("bench-report")
def bench_report_cmd(
    folder: Annotated[Path, typer.Argument(help="A results folder of rgx bench.")],
) -> None:
    """Write a benchmark's report again from its runs.jsonl (for example after Ctrl-C)."""
    from rgx.evaluation.report import ReportError, read_jsonl, write_report

    try:
        records = read_jsonl(folder)
    except ReportError as exc:
        fail(str(exc))
    if not records:
        fail(f"{folder / 'runs.jsonl'} holds no runs")
    command = f"rgx bench-report {folder} (from {len(records)} runs in runs.jsonl)"
    write_report(records, folder, command=command, wall_time_s=None)
    typer.echo(f"{len(records)} runs; summary: {folder / 'summary.md'}")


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

    from rgx.node.process import run_node, setup_logging
    from rgx.tools.rogue import RogueStats, rogue_keys, run_rogue

    setup_logging("rogue", log_level)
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
    cfg = zenoh_config(connect, listen, config_file)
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

    status = run_node(cfg, body, name="rogue", parent_pid=exit_with_parent)
    if sent:
        typer.echo(json.dumps(sent[0].summary()))
    raise typer.Exit(status)
