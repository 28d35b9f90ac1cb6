"""``rgx bench``: methods x maps x team sizes x seeds x compute-time modes, in parallel.

Every run is one :class:`~rgx.evaluation.simrun.TeamRun` in a worker process (spawned;
one per core by default). Each finished run is appended to ``runs.jsonl`` at once, so an
interrupted benchmark loses nothing that finished; the report (tables, charts, curves,
overlap pictures) is written from the runs at the end, also after Ctrl-C (which stops the
runs in progress at once). ``resume`` continues an interrupted benchmark in its folder:
the runs already in ``runs.jsonl`` are kept and only the missing ones (and those that
ended in an error) are run.
"""

from __future__ import annotations

import json
import logging
import multiprocessing
import os
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field, replace
from functools import lru_cache
from pathlib import Path

from rgx.evaluation.records import ComputeTime, Method, RunRecord
from rgx.evaluation.simrun import Arena, RunSpec, make_arena, run_once
from rgx.maps import BUILTIN_MAPS, resolve_map

log = logging.getLogger("rgx.bench")


class BenchError(ValueError):
    """A benchmark that cannot start: a bad map, folder or option (the message says)."""


def expand_maps(items: Sequence[str]) -> list[str]:
    """Built-in names, map_server YAML files and folders of them (every ``*.yaml`` inside,
    sorted), in the order given, each once. Every map is loaded here, so a broken file
    stops the benchmark before it starts."""
    out: list[str] = []
    for item in items:
        path = Path(item)
        if item in BUILTIN_MAPS:
            names = [item]
        elif path.is_dir():
            names = [str(p) for p in sorted(path.glob("*.yaml"))]
            if not names:
                raise BenchError(f"folder {item} has no map_server YAML files")
        else:
            names = [item]
        for name in names:
            try:
                resolve_map(name)
            except Exception as exc:  # MapFormatError, UnknownMapError: a clean message
                raise BenchError(str(exc)) from None
            if name not in out:
                out.append(name)
    return out


def map_label(name: str) -> str:
    """A map's short name in tables: the built-in name or the file's stem."""
    return name if name in BUILTIN_MAPS else Path(name).stem


@dataclass(frozen=True)
class BenchOptions:
    methods: tuple[Method, ...]
    maps: tuple[str, ...]
    robots: tuple[int, ...]
    seeds: tuple[int, ...]
    compute_times: tuple[ComputeTime, ...]
    out: Path
    workers: int = max(1, os.cpu_count() or 1)
    base: RunSpec = field(default_factory=RunSpec)
    """Everything else about a run (time cap, coverage goal, sensor, speed, budgets)."""
    pictures: bool = True
    """Overlap pictures for the first seed of every method, map, size and mode."""
    resume: bool = False
    """Continue the benchmark in ``out`` (it must hold a ``runs.jsonl``)."""
    record: bool = False
    """An MCAP recording of every run (see :mod:`rgx.record`), in ``out/recordings``."""

    def specs(self) -> list[RunSpec]:
        return [
            replace(
                self.base,
                method=m,
                map_name=mp,
                robots=k,
                seed=s,
                compute_time=ct,
            )
            # Seeds outermost: a benchmark stopped early has whole seeds for every case.
            for s in self.seeds
            for mp in self.maps
            for k in self.robots
            for ct in self.compute_times
            for m in self.methods
        ]


@lru_cache(maxsize=64)
def _arena(key: tuple[str, int, int, float, float, float]) -> Arena:
    name, robots, seed, sensor, radius, speed = key
    return make_arena(
        RunSpec(
            map_name=name, robots=robots, seed=seed, sensor_range_m=sensor,
            robot_radius_m=radius, speed_mps=speed,
        )
    )  # fmt: skip


def _arena_key(spec: RunSpec) -> tuple[str, int, int, float, float, float]:
    # Only the generated "random" map changes with the seed.
    seed = spec.seed if spec.map_name == "random" else 0
    return (
        spec.map_name, spec.robots, seed, spec.sensor_range_m, spec.robot_radius_m,
        spec.speed_mps,
    )  # fmt: skip


def run_key(method: str, map_name: str, robots: int, seed: int, compute_time: str) -> str:
    return f"{method}|{map_label(map_name)}|{robots}|{seed}|{compute_time}"


def _previous_runs(opts: BenchOptions) -> list[RunRecord]:
    """The finished runs of the benchmark to resume (errors are run again); runs.jsonl is
    rewritten without a line cut short by a kill, so appending to it is safe."""
    from rgx.evaluation.report import ReportError, read_jsonl

    if not (opts.out / "runs.jsonl").is_file():
        raise BenchError(f"cannot resume: {opts.out / 'runs.jsonl'} does not exist")
    try:
        records = [r for r in read_jsonl(opts.out) if r.outcome != "error"]
    except ReportError as exc:
        raise BenchError(f"cannot resume: {exc}") from None
    wanted = {run_key(s.method, s.map_name, s.robots, s.seed, s.compute_time) for s in opts.specs()}
    stray = [
        r for r in records
        if run_key(r.method, r.map, r.robots, r.seed, r.compute_time) not in wanted
    ]  # fmt: skip
    if stray:
        r = stray[0]
        raise BenchError(
            f"cannot resume: {opts.out} holds runs of another benchmark (e.g. {r.method} "
            f"{r.map} {r.robots}r seed {r.seed} {r.compute_time}); use the same options"
        )
    from rgx.fileio import atomic_write

    text = "".join(json.dumps(r.to_json()) + "\n" for r in records)
    atomic_write(opts.out / "runs.jsonl", text.encode())
    return records


def run_spec(spec: RunSpec, picture: Path | None, recording: Path | None = None) -> RunRecord:
    """One run, in a worker (picklable in, picklable out), with its overlap picture saved
    to ``picture`` and its MCAP recording to ``recording`` if given. Never raises for a bad
    run: :meth:`TeamRun.run` turns a failure into an "error" record."""
    from rgx.render import overlap_image, save_png

    arena = _arena(_arena_key(spec))
    result = run_once(spec, arena, record=recording)
    record = replace(result.record, map=map_label(spec.map_name))
    if picture is not None:
        title = (
            f"{record.method} {record.map} {record.robots} robots seed {record.seed} "
            f"({record.compute_time}): AOR {record.aor or 0:.2f}"
        )
        save_png(overlap_image(arena.truth, result.known_by_robot, title=title), picture)
    return record


def failed_record(spec: RunSpec, reason: str) -> RunRecord:
    """The record of a run that produced nothing (its worker died)."""
    log.error("%s: %s", spec.label, reason)
    return RunRecord(
        method=spec.method, map=map_label(spec.map_name), robots=spec.robots, seed=spec.seed,
        compute_time=spec.compute_time, outcome="error", aet_s=None, adt_m=0.0, aor=None,
        coverage=0.0, coverage_goal=spec.coverage_goal, observable_m2=0.0, lower_bound_s=0.0,
        time_cap_s=spec.time_cap_s, sim_time_s=0.0, wall_time_s=0.0, center_plans=0,
        client_plans=0, center_latency=None, client_latency=None, reason=reason,
    )  # fmt: skip


def _init_worker(parent_pid: int) -> None:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    threading.Thread(target=_exit_with_parent, args=(parent_pid,), daemon=True).start()


def _exit_with_parent(parent_pid: int, period_s: float = 0.5) -> None:
    """End this worker once its benchmark process is gone (killed, even by SIGKILL): a
    run nobody will read must not keep a core busy."""
    while os.getppid() == parent_pid:
        time.sleep(period_s)
    os._exit(1)


@dataclass
class BenchResult:
    records: list[RunRecord]
    folder: Path
    wall_time_s: float
    interrupted: bool
    paths: list[Path]


def run_bench(
    opts: BenchOptions,
    *,
    command: str,
    on_done: Callable[[RunRecord, int, int], None] | None = None,
) -> BenchResult:
    """Run every spec (``opts.workers`` processes) and write the results folder."""
    from rgx.evaluation.report import write_report

    specs = opts.specs()
    records: list[RunRecord] = []
    if opts.resume:
        records = _previous_runs(opts)
        finished = {run_key(r.method, r.map, r.robots, r.seed, r.compute_time) for r in records}
        specs = [
            s for s in specs
            if run_key(s.method, s.map_name, s.robots, s.seed, s.compute_time) not in finished
        ]  # fmt: skip
        log.warning("resuming %s: %d runs done, %d to go", opts.out, len(records), len(specs))
        (opts.out / "overlap").mkdir(exist_ok=True)
        if opts.record:
            (opts.out / "recordings").mkdir(exist_ok=True)
    else:
        if opts.out.exists():
            raise BenchError(f"results folder {opts.out} exists; choose another --out")
        opts.out.mkdir(parents=True)
        (opts.out / "overlap").mkdir()
        if opts.record:
            (opts.out / "recordings").mkdir()
    total = len(records) + len(specs)
    first_seed = opts.seeds[0]
    started = time.monotonic()
    interrupted = False
    ctx = multiprocessing.get_context("spawn")
    jsonl = (opts.out / "runs.jsonl").open("a", encoding="utf-8")
    pool = ProcessPoolExecutor(
        max_workers=opts.workers,
        mp_context=ctx,
        initializer=_init_worker,
        initargs=(os.getpid(),),
    )
    try:
        pending: dict[Future[RunRecord], RunSpec] = {}
        queue = list(reversed(specs))

        def submit() -> None:
            while queue and len(pending) < 2 * opts.workers:
                spec = queue.pop()
                picture = None
                if opts.pictures and spec.seed == first_seed:
                    name = (
                        f"{map_label(spec.map_name)}-{spec.robots}r-{spec.method}-"
                        f"{spec.compute_time}.png"
                    )
                    picture = opts.out / "overlap" / name
                recording = None
                if opts.record:
                    label = (
                        f"{map_label(spec.map_name)}-{spec.robots}r-{spec.method}-"
                        f"{spec.compute_time}-s{spec.seed}.mcap"
                    )
                    recording = opts.out / "recordings" / label
                pending[pool.submit(run_spec, spec, picture, recording)] = spec

        submit()
        while pending:
            # A timeout, so that a signal (Ctrl-C, SIGTERM) is handled promptly.
            done, _ = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
            for fut in done:
                spec = pending.pop(fut)
                try:
                    record = fut.result()
                except Exception as exc:  # the worker itself died
                    record = failed_record(spec, f"worker failed: {type(exc).__name__}: {exc}")
                records.append(record)
                jsonl.write(json.dumps(record.to_json()) + "\n")
                jsonl.flush()
                if on_done is not None:
                    on_done(record, len(records), total)
            submit()
    except KeyboardInterrupt:
        interrupted = True
        log.warning("interrupted: writing the report for the %d finished runs", len(records))
        # Runs in progress would otherwise finish first (minutes on a large map): the
        # executor's exit handler waits for them.
        for child in multiprocessing.active_children():
            child.terminate()
    finally:
        pool.shutdown(wait=not interrupted, cancel_futures=True)
        jsonl.close()
    wall = time.monotonic() - started
    note = command + (" (interrupted)" if interrupted else "")
    paths = write_report(records, opts.out, command=note, wall_time_s=wall)
    return BenchResult(records, opts.out, wall, interrupted, paths)
