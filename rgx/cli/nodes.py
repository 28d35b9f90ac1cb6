"""``rgx router``, ``rgx sim``, ``rgx center``, ``rgx client``: one process each; and
``rgx replan`` and ``rgx stop``, commands to a running team.
"""

from __future__ import annotations

import asyncio
import os
import signal
from typing import Annotated

import typer

from rgx.cli.common import (
    CENTER_ASSIGNMENT,
    CENTER_SEARCH,
    CENTER_START,
    AssignOpt,
    ConnectOpt,
    LimitOpt,
    ListenOpt,
    LogOpt,
    MapOpt,
    MethodArg,
    MethodOpt,
    NodeOptions,
    ObjectiveOpt,
    ObjOpt,
    ParentOpt,
    RadiusOpt,
    RouteStartOpt,
    SearchOptT,
    SensorOpt,
    ZenohFileOpt,
    app,
    checked,
    fail,
    given_starts,
    load_truth,
    parse_robots,
    send_command,
    zenoh_config,
)
from rgx.maps import MAX_ROBOTS
from rgx.transport.bus import Bus


@app.command("router")
def router_cmd(
    listen: ListenOpt = None,
    config_file: ZenohFileOpt = None,
    exit_with_parent: ParentOpt = None,
    log_level: LogOpt = "INFO",
) -> None:
    """Run a Zenoh router (a Python session in router mode; no external binary)."""
    import asyncio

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
    import sys

    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


@app.command("sim")
def sim_cmd(
    map_name: MapOpt = "campus",
    robots: Annotated[
        int, typer.Option("--robots", "-n", min=1, max=MAX_ROBOTS, help="Team size (r1..rN).")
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
    from rgx.sim_world import SimSettings, WorldSim, run_sim

    node = NodeOptions(connect, listen, config_file, exit_with_parent, log_level)
    node.setup("sim")
    settings = checked(
        lambda: SimSettings(
            speed_mps=speed_mps,
            sensor_range_m=sensor_range_m,
            robot_radius_m=robot_radius_m,
            time_scale=speed,
        )
    )
    given = given_starts(start, None)
    truth, starts = load_truth(
        map_name,
        seed=seed,
        robots=len(given) or robots,
        given=given,
        robot_radius_m=robot_radius_m,
    )
    robots = starts.shape[0]
    try:
        sim = WorldSim(truth, {f"r{i + 1}": tuple(starts[i]) for i in range(robots)}, settings)
    except ValueError as exc:
        fail(str(exc))

    async def body(bus: Bus, stop: asyncio.Event) -> None:
        await run_sim(bus, sim, settings, stop=stop)

    raise typer.Exit(node.run("sim", body))


@app.command("center")
def center_cmd(
    robots: Annotated[
        str, typer.Option(help="The team's robot ids, comma-separated.")
    ] = "r1,r2,r3,r4",
    sensor_range_m: SensorOpt = 6.0,
    robot_radius_m: RadiusOpt = 0.3,
    time_limit_ms: LimitOpt = 50.0,
    objective: ObjOpt = ObjectiveOpt.makespan,
    route_search: SearchOptT = CENTER_SEARCH,
    route_start: RouteStartOpt = CENTER_START,
    assignment: AssignOpt = CENTER_ASSIGNMENT,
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
    from rgx.center import CenterCore, CenterSettings, run_center
    from rgx.node.planjob import plan_worker, run_plan_keeping_graph

    node = NodeOptions(connect, listen, config_file, exit_with_parent, log_level)
    node.setup("center")
    names = parse_robots(robots)
    settings = checked(
        lambda: CenterSettings(
            sensor_range_m=sensor_range_m,
            robot_radius_m=robot_radius_m,
            solver_time_limit_ms=time_limit_ms,
            objective=objective.value,
            route_search=route_search.value,
            route_start=route_start.value,
            assignment=assignment.value,
            abnormal_threshold_m=abnormal_threshold_m,
            seed=seed,
            method=method.value,
        ).checked()
    )

    async def body(bus: Bus, stop: asyncio.Event) -> None:
        with plan_worker(warm=True) as executor:
            await run_center(
                bus,
                CenterCore(settings, names),
                stop=stop,
                executor=executor,
                plan_fn=run_plan_keeping_graph,
            )

    raise typer.Exit(node.run("center", body))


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
    from rgx.client import ClientCore, ClientSettings, run_client
    from rgx.node.planjob import plan_worker, run_plan_keeping_graph

    node = NodeOptions(connect, listen, config_file, exit_with_parent, log_level)
    node.setup(f"client-{robot}")
    parse_robots(robot)
    settings = checked(
        lambda: ClientSettings(
            robot=robot,
            sensor_range_m=sensor_range_m,
            robot_radius_m=robot_radius_m,
            solver_time_limit_ms=time_limit_ms,
            seed=seed,
        ).checked()
    )

    async def body(bus: Bus, stop: asyncio.Event) -> None:
        with plan_worker() as executor:
            await run_client(
                bus,
                ClientCore(settings),
                stop=stop,
                executor=executor,
                plan_fn=run_plan_keeping_graph,
            )

    raise typer.Exit(node.run(f"client-{robot}", body))


@app.command("replan")
def replan_cmd(
    connect: ConnectOpt = None,
    config_file: ZenohFileOpt = None,
) -> None:
    """Ask a running center to plan again now."""
    send_command("replan", connect, config_file)


@app.command("stop")
def stop_cmd(
    connect: ConnectOpt = None,
    config_file: ZenohFileOpt = None,
) -> None:
    """Stop a running team (center, clients and simulator)."""
    send_command("stop", connect, config_file)
