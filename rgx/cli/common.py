"""What every command shares: the typer app and ``main``, one-line errors, option
types, map loading, the Zenoh configuration from the command line, and
:class:`NodeOptions`, what every node command does with its bus options.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, NoReturn, TypeVar

import numpy as np
import typer

from rgx.algo.grid import OccupancyGrid
from rgx.algo.settings import PlannerSettings, SettingsError
from rgx.maps import (
    BUILTIN_MAPS,
    MapFormatError,
    Pose,
    StartPoseError,
    UnknownMapError,
    parse_pose,
    read_starts,
    resolve_map,
    team_start_poses,
)
from rgx.transport.bus import ZenohConfig

if TYPE_CHECKING:
    from rgx.node.process import NodeBody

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


class RouteStartChoice(StrEnum):
    parallel = "parallel"
    cheaper = "cheaper"
    warm = "warm"


class SearchOpt(StrEnum):
    guided = "guided"
    descent = "descent"
    compiled = "compiled"


class AssignmentOpt(StrEnum):
    routes = "routes"
    greedy = "greedy"
    auto = "auto"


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


def load_truth(
    map_name: str,
    seed: int | None = None,
    *,
    robots: int | None = None,
    given: Sequence[Pose] = (),
    robot_radius_m: float = 0.3,
) -> tuple[OccupancyGrid, np.ndarray]:
    """Ground truth and start poses (k, 3), or a clean exit on a bad name, file or pose.

    Without ``robots``: the map's start area. With it: the team's poses
    (:func:`rgx.maps.team_start_poses`, ``given`` first), exactly ``robots`` of them.
    """
    try:
        grid, poses = resolve_map(map_name, seed=seed)
        if robots is not None:
            poses = team_start_poses(
                grid, poses, robots, given=given, robot_radius_m=robot_radius_m
            )
    except (UnknownMapError, MapFormatError, StartPoseError) as exc:
        fail(str(exc))
    return grid, np.asarray(poses, dtype=np.float64).reshape(-1, 3)


StartOpt = Annotated[
    list[str] | None,
    typer.Option(
        "--start",
        help="Start pose 'x,y[,yaw]' (metres, radians) of r1, r2, ... (repeatable); robots "
        "beyond those given start near the first. Default: the map's start area.",
    ),
]


StartsFileOpt = Annotated[
    Path | None,
    typer.Option(
        "--starts", help="A file of start poses, one 'x,y[,yaw]' per line (r1 first; # comments)."
    ),
]


def given_starts(start: list[str] | None, starts_file: Path | None) -> tuple[Pose, ...]:
    """The poses of ``--start`` or ``--starts`` (not both), or a clean exit."""
    if start and starts_file is not None:
        fail("give start poses with --start or with --starts, not both")
    try:
        if starts_file is not None:
            return read_starts(starts_file)
        return tuple(parse_pose(v) for v in start or ())
    except StartPoseError as exc:
        fail(str(exc))


def build_settings(
    sensor_range_m: float,
    robot_radius_m: float,
    time_limit_ms: float,
    objective: ObjectiveOpt,
    stall_solutions: int = 0,
    route_search: SearchOpt = SearchOpt.guided,
    assignment: AssignmentOpt = AssignmentOpt.routes,
) -> PlannerSettings:
    if stall_solutions < 0:
        fail(f"--stall-solutions must be >= 0, got {stall_solutions}")
    try:
        return PlannerSettings(
            sensor_range_m=sensor_range_m,
            robot_radius_m=robot_radius_m,
            solver_time_limit_s=time_limit_ms / 1000.0,
            solver_stall_solutions=stall_solutions or None,
            objective=objective.value,
            route_search=route_search.value,
            assignment=assignment.value,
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


StallOpt = Annotated[
    int,
    typer.Option(
        help="The routing search also ends once this many solutions in a row found no "
        "better one, as rgx's center's does (0: only the time limit ends it)."
    ),
]


ObjOpt = Annotated[ObjectiveOpt, typer.Option(help="Routing objective.")]
CENTER_SEARCH = SearchOpt.compiled
"""The routing search of rgx's center unless told (``CenterSettings.route_search``; a
test holds the two equal, and the CLI does not import the center to start): also what
``rgx plan`` and ``rgx bench-plan`` use, so that what they draw and time is what a
center plans."""
CENTER_ASSIGNMENT = AssignmentOpt.auto
"""How rgx's center gives robots regions unless told (``CenterSettings.assignment``)."""
CENTER_START = RouteStartChoice.parallel
"""How rgx's center starts its routing search unless told (``CenterSettings.route_start``)."""

RouteStartOpt = Annotated[
    RouteStartChoice,
    typer.Option(
        "--route-start",
        help="Where the center's routing search starts: parallel cheapest insertion, the "
        "cheaper of that and cost insertion, or the last plan's routes (warm).",
    ),
]

AssignOpt = Annotated[
    AssignmentOpt,
    typer.Option(
        "--assignment",
        help="How the center gives robots regions: the RegionGraph's routes, one region "
        "per robot by GRE's greedy utility (the client explores it locally), or auto: "
        f"greedy for a plan of {PlannerSettings.greedy_from_robots} robots or more, or of "
        f"{PlannerSettings.greedy_from_area_m2_per_robot:.0f} m2 of map or more per robot, "
        "routes otherwise.",
    ),
]
SearchOptT = Annotated[
    SearchOpt,
    typer.Option(
        "--route-search",
        help="How the routing search improves its first solution: guided local search, "
        "greedy descent (ends at its first local optimum), or compiled (rgx's compiled "
        "descent on the same objective, milliseconds where descent takes seconds on large teams).",
    ),
]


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


def send_command(kind: str, connect: list[str] | None, config_file: Path | None) -> None:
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


def check_record_path(record: Path | None, out: Path | None = None) -> None:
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


def first_error(exc: Exception) -> str:
    from pydantic import ValidationError

    if isinstance(exc, ValidationError):
        e = exc.errors()[0]
        where = ".".join(str(p) for p in e.get("loc", ()))
        return f"{where}: {e.get('msg', 'invalid')}"
    return str(exc)


T = TypeVar("T")


def checked(build: Callable[[], T]) -> T:
    """``build()``, or a one-line error for settings it refuses (pydantic's or the
    planner's :class:`SettingsError`)."""
    from pydantic import ValidationError

    try:
        return build()
    except (ValidationError, SettingsError) as exc:
        fail(first_error(exc))


@dataclass(frozen=True)
class NodeOptions:
    """The options every bus node takes (``--connect``, ``--listen``, ``--zenoh-config``,
    ``--exit-with-parent``, ``--log-level``; typer declares them in each command's
    signature, with the shared types above) and what a node command does with them."""

    connect: list[str] | None
    listen: list[str] | None
    config_file: Path | None
    exit_with_parent: int | None
    log_level: str

    def setup(self, name: str) -> None:
        """Log as ``name`` at the chosen level."""
        from rgx.node.process import setup_logging

        setup_logging(name, self.log_level)

    def run(self, name: str, body: NodeBody) -> int:
        """Run ``body`` as the node ``name`` on the configured bus (a bad endpoint or file
        is a one-line error); the process's exit status."""
        from rgx.node.process import run_node

        cfg = zenoh_config(self.connect, self.listen, self.config_file)
        return run_node(cfg, body, name=name, parent_pid=self.exit_with_parent)
