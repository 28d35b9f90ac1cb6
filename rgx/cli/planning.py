"""``rgx plan``, ``rgx bench-plan``, ``rgx maps``, ``rgx precompile`` and ``rgx
export-map``: one plan, the planner benchmark, the maps and the kernels.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from rgx.cli.common import (
    CENTER_ASSIGNMENT,
    CENTER_SEARCH,
    AssignOpt,
    LimitOpt,
    MapOpt,
    ObjectiveOpt,
    ObjOpt,
    RadiusOpt,
    SearchOptT,
    SensorOpt,
    StallOpt,
    app,
    build_settings,
    fail,
    load_truth,
)
from rgx.fileio import atomic_write
from rgx.maps import BUILTIN_MAPS, MAX_ROBOTS, SMALL_MAPS, save_map
from rgx.maps.mapserver import start_pose_comment


@app.command("plan")
def plan_cmd(
    map_name: MapOpt = "campus",
    robots: Annotated[
        int, typer.Option("--robots", "-n", min=1, max=MAX_ROBOTS, help="Team size.")
    ] = 4,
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
    stall_solutions: StallOpt = 20,
    objective: ObjOpt = ObjectiveOpt.makespan,
    route_search: SearchOptT = CENTER_SEARCH,
    assignment: AssignOpt = CENTER_ASSIGNMENT,
    as_json: Annotated[bool, typer.Option("--json", help="Print the summary as JSON.")] = False,
) -> None:
    """Plan once on a partly explored map and draw the plan (regions, RRG, routes)."""
    from rgx.algo.planner import plan
    from rgx.algo.sensor import partially_explored
    from rgx.recording.render import render_plan, save_png

    settings = build_settings(
        sensor_range_m,
        robot_radius_m,
        time_limit_ms,
        objective,
        stall_solutions,
        route_search,
        assignment,
    )
    truth, starts = load_truth(map_name, robots=robots, robot_radius_m=robot_radius_m)
    xy = starts[:, :2]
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
        typer.Option(
            "--map", "-m", help="Maps to time (repeatable); default: the four small built-in ones."
        ),
    ] = None,
    shared_maps: Annotated[
        Path | None,
        typer.Option(help="A folder of map_server YAML files: the largest one is added."),
    ] = None,
    repeats: Annotated[int, typer.Option(min=1, help="Plans per case (medians are reported).")] = 5,
    team_sizes: Annotated[str, typer.Option(help="Comma-separated team sizes.")] = "1,2,4,8",
    time_limit_ms: LimitOpt = 50.0,
    stall_solutions: StallOpt = 20,
    objective: ObjOpt = ObjectiveOpt.makespan,
    route_search: SearchOptT = CENTER_SEARCH,
    assignment: AssignOpt = CENTER_ASSIGNMENT,
    out: Annotated[Path | None, typer.Option(help="Write the full results as JSON here.")] = None,
) -> None:
    """Time plan() per stage on half-explored maps; print Markdown tables."""
    from rgx.evaluation.bench_plan import markdown as to_markdown
    from rgx.evaluation.bench_plan import run

    settings = build_settings(
        6.0, 0.3, time_limit_ms, objective, stall_solutions, route_search, assignment
    )
    try:
        sizes = tuple(int(v) for v in team_sizes.split(","))
    except ValueError:
        fail(f"--team-sizes must be integers separated by commas, got {team_sizes!r}")
    if any(not 1 <= s <= MAX_ROBOTS for s in sizes):
        fail(f"--team-sizes must be in [1, {MAX_ROBOTS}], got {team_sizes!r}")
    names = list(maps) if maps else list(SMALL_MAPS)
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
        grid, starts = load_truth(name, robots=max(sizes))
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
            f"{name:10s} {grid.width_m:.0f} m x {grid.height_m:.0f} m at {grid.resolution} m/cell, "
            f"free {grid.free.sum() * grid.cell_area_m2:.0f} m2, {starts.shape[0]} start poses"
        )


@app.command("precompile")
def precompile_cmd(
    force: Annotated[
        bool,
        typer.Option(
            help="Run the warm-up episodes even when the kernels look cached (they compile "
            "whatever is missing)."
        ),
    ] = False,
) -> None:
    """Compile rgx's kernels into numba's cache, once per install (rgx team does it first)."""
    from rgx.evaluation.precompile import main

    main(force)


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
