"""``rgx bench`` and ``rgx bench-report``: the benchmark sweep and its report."""

from __future__ import annotations

import os
import signal
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

if TYPE_CHECKING:
    from rgx.evaluation.bench import BenchOptions

from rgx.cli.common import (
    StartOpt,
    StartsFileOpt,
    app,
    fail,
    given_starts,
    load_truth,
)
from rgx.maps import MAX_ROBOTS, Pose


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
    start: StartOpt = None,
    starts_file: StartsFileOpt = None,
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
    solver_stall: Annotated[
        int,
        typer.Option(
            help="rgx's routing search ends once this many solutions in a row found no "
            "better one, with no solution budget (the baselines keep --solver-solutions); "
            "0: rgx stops at --solver-solutions too."
        ),
    ] = 20,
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

    from rgx.evaluation.bench import BenchError, run_bench

    opts = _bench_options(
        methods, maps, robots, trials, first_seed, compute_time, workers, scheduler, out,
        time_cap_s, coverage, solver_solutions, solver_stall, pictures, reference, resume,
        record, given_starts(start, starts_file),
    )  # fmt: skip
    folder, total = opts.out, len(opts.specs())
    command = "rgx bench " + shlex.join(sys.argv[2:]) if len(sys.argv) > 1 else "rgx bench"
    bar, on_done = _progress(progress, total)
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


def _bench_options(
    methods: str, maps: str, robots: str, trials: int, first_seed: int, compute_time: str,
    workers: int, scheduler: str | None, out: Path | None, time_cap_s: float, coverage: float,
    solver_solutions: int, solver_stall: int, pictures: bool, reference: bool, resume: bool,
    record: bool, starts: tuple[Pose, ...] = (),
) -> BenchOptions:  # fmt: skip
    """The sweep ``rgx bench``'s options ask for, or a one-line error."""
    import time

    from rgx.evaluation.bench import BenchError, BenchOptions, expand_maps
    from rgx.evaluation.records import COMPUTE_TIMES, METHODS
    from rgx.evaluation.simrun import RunSpec

    chosen = _csv("--methods", methods, METHODS)
    modes = _csv("--compute-time", compute_time.replace("both", "measured,ignored"), COMPUTE_TIMES)
    sizes = _ints("--robots", robots, 1, MAX_ROBOTS)
    if not 0.0 < coverage <= 1.0:
        fail(f"--coverage must be in (0, 1], got {coverage}")
    if not time_cap_s > 0:
        fail(f"--time-cap-s must be positive, got {time_cap_s}")
    if solver_solutions < 0:
        fail(f"--solver-solutions must be >= 0, got {solver_solutions}")
    if solver_stall < 0:
        fail(f"--solver-stall must be >= 0, got {solver_stall}")
    try:
        names = expand_maps(_csv("--maps", maps))
    except BenchError as exc:
        fail(str(exc))
    if starts and len(names) != 1:
        fail("--start and --starts place robots on one map: give exactly one with --maps")
    for name in names:  # a team that does not fit fails here, before any run
        load_truth(name, robots=max(sizes), given=starts)
    folder = out or Path("results") / time.strftime("bench-%Y%m%d-%H%M%S")
    if resume and out is None:
        fail("--resume needs --out: the folder of the benchmark to continue")
    if folder.exists() and not resume:
        fail(f"results folder {folder} exists; choose another --out (or --resume)")
    return BenchOptions(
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
            solver_stall_solutions=solver_stall or None,
            reference=reference,
            starts=starts,
        ),
        pictures=pictures,
        resume=resume,
        record=record,
        scheduler=scheduler,
    )


def _progress(progress: bool, total: int) -> tuple[Any, Callable[[object, int, int], None]]:
    """A rich progress bar on a terminal (started; the caller stops it), a line a run
    elsewhere, nothing without ``progress``; and the callback that feeds it."""
    import sys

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

    return bar, on_done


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
