"""``rgx bench``: methods x maps x team sizes x seeds x compute-time modes, in parallel.

Every run is one :class:`~rgx.evaluation.simrun.TeamRun` in a dask task: on a
``LocalCluster`` of single-threaded worker processes (one per core by default) or on a
cluster of your own (``scheduler``: ``dask scheduler`` plus ``dask worker --nthreads 1``
on other machines). The client loads every map and sends it with the runs (a
:class:`MapData` task per map, an arena task per map and team size), so the workers need
rgx but not the map files; pictures and recordings come back as bytes and the client
writes them. Each finished run is appended to ``runs.jsonl`` at once, so an interrupted
benchmark loses nothing that finished; the report (tables, charts, curves, overlap
pictures) is written from the runs at the end, also after Ctrl-C (which drops the pending
runs; on a LocalCluster it stops the runs in progress at once). A worker that dies costs
only its runs in flight: the scheduler starts them again on another worker, and the
record counts the retry. ``resume`` continues an interrupted benchmark in its folder: the
runs already in ``runs.jsonl`` are kept and only the missing ones (and those that ended
in an error) are run.
"""

from __future__ import annotations

import io
import json
import logging
import os
import tempfile
import threading
import time
import uuid
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from distributed import Client, Future, as_completed

from rgx.algo.grid import OccupancyGrid
from rgx.evaluation.precompile import precompile
from rgx.evaluation.records import ComputeTime, Method, RunRecord
from rgx.evaluation.simrun import Arena, RunSpec, make_arena, run_once
from rgx.maps import BUILTIN_MAPS, Pose, given_map, resolve_map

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
    """An MCAP recording of every run (see :mod:`rgx.recording`), in ``out/recordings``."""
    scheduler: str | None = None
    """A dask scheduler's address (``tcp://host:8786``) to run on; None: a LocalCluster
    of ``workers`` processes."""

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


@dataclass(frozen=True)
class MapData:
    """A map as the client loaded it (the truth grid and the start poses): what a worker
    gets instead of the map's file, which a worker on another machine does not have."""

    name: str
    grid: OccupancyGrid
    poses: tuple[Pose, ...]


def load_map_data(name: str, seed: int) -> MapData:
    """``name`` loaded on this machine (``seed``: only the "random" map depends on it)."""
    grid, poses = resolve_map(name, seed=seed)
    return MapData(name, grid, tuple(poses))


def _map_seed(spec: RunSpec) -> int:
    # Only the generated "random" map changes with the seed.
    return spec.seed if spec.map_name == "random" else 0


def _arena_key(spec: RunSpec) -> tuple[object, ...]:
    return (
        spec.map_name, spec.robots, _map_seed(spec), spec.starts, spec.sensor_range_m,
        spec.robot_radius_m, spec.speed_mps,
    )  # fmt: skip


def build_arena(data: MapData, spec: RunSpec) -> Arena:
    """The arena of ``spec`` on the given map (a dask task): :func:`make_arena` itself,
    with :func:`resolve_map` answering from ``data`` instead of reading a file."""
    with given_map(data.name, data.grid, data.poses):
        return make_arena(spec)


def _identity(data: MapData) -> MapData:
    return data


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


@dataclass(frozen=True)
class RunOutput:
    """What a run sends back from its worker: the record, and the overlap picture (PNG)
    and the recording (MCAP) as bytes for the client to write into its results folder
    (a worker on another machine cannot write there)."""

    record: RunRecord
    picture: bytes | None = None
    recording: bytes | None = None
    attempt: str = ""
    """This attempt's id, as announced on the start topic (retries are counted from it)."""


def run_spec(
    spec: RunSpec,
    arena: Arena,
    *,
    picture: bool = False,
    recording: bool = False,
    start_topic: str | None = None,
) -> RunOutput:
    """One run, in a worker (a dask task; picklable in, picklable out). Never raises for a
    bad run: :meth:`TeamRun.run` turns a failure into an "error" record. ``start_topic``:
    announce the start on this dask event topic, so the client can count a run started
    again after its worker died."""
    from rgx.recording.render import overlap_image

    attempt = uuid.uuid4().hex
    # On a fresh install the kernels compile here, before the run, not inside its first
    # plans: with measured compute time a run would otherwise be charged 20 s or more of
    # compiling (on a warm cache this reads numba's index files: milliseconds).
    done = precompile()
    if done.cold:
        log.info("worker %d: %s", os.getpid(), done.describe())
    if start_topic is not None:
        from distributed import get_worker

        get_worker().log_event(start_topic, {"run": _spec_key(spec), "attempt": attempt})
    mcap: bytes | None = None
    if recording:
        with tempfile.TemporaryDirectory(prefix="rgx-bench-") as tmp:
            path = Path(tmp) / "run.mcap"
            result = run_once(spec, arena, record=path)
            mcap = path.read_bytes()
    else:
        result = run_once(spec, arena)
    record = replace(result.record, map=map_label(spec.map_name))
    png: bytes | None = None
    if picture:
        title = (
            f"{record.method} {record.map} {record.robots} robots seed {record.seed} "
            f"({record.compute_time}): AOR {record.aor or 0:.2f}"
        )
        buf = io.BytesIO()
        overlap_image(arena.truth, result.known_by_robot, title=title).save(buf, format="PNG")
        png = buf.getvalue()
    return RunOutput(record, png, mcap, attempt)


def _spec_key(spec: RunSpec) -> str:
    return run_key(spec.method, spec.map_name, spec.robots, spec.seed, spec.compute_time)


def failed_record(spec: RunSpec, reason: str) -> RunRecord:
    """The record of a run that produced nothing (its workers kept dying under it)."""
    log.error("%s: %s", spec.label, reason)
    return RunRecord(
        method=spec.method, map=map_label(spec.map_name), robots=spec.robots, seed=spec.seed,
        compute_time=spec.compute_time, outcome="error", aet_s=None, adt_m=0.0, aor=None,
        coverage=0.0, coverage_goal=spec.coverage_goal, observable_m2=0.0, lower_bound_s=0.0,
        time_cap_s=spec.time_cap_s, sim_time_s=0.0, wall_time_s=0.0, center_plans=0,
        client_plans=0, center_latency=None, client_latency=None, reason=reason,
    )  # fmt: skip


@dataclass
class BenchResult:
    records: list[RunRecord]
    folder: Path
    wall_time_s: float
    interrupted: bool
    paths: list[Path]

    @property
    def retried(self) -> int:
        """Runs started again because a worker died under them."""
        return sum(r.retries > 0 for r in self.records)


CONNECT_TIMEOUT_S = 5.0
ALLOWED_FAILURES = 3
"""A run whose workers died under it this many times ends as an "error" record instead of
killing worker after worker (dask's ``distributed.scheduler.allowed-failures``; on a
cluster of your own it is the scheduler's setting, default 3 too)."""


def _file_names(spec: RunSpec) -> tuple[str, str]:
    base = f"{map_label(spec.map_name)}-{spec.robots}r-{spec.method}-{spec.compute_time}"
    return f"{base}.png", f"{base}-s{spec.seed}.mcap"


@contextmanager
def _dask_client(opts: BenchOptions) -> Iterator[Client]:
    """A client of the cluster at ``opts.scheduler``, or of a new LocalCluster of
    ``opts.workers`` single-threaded worker processes (closed at the end)."""
    import dask.config
    from distributed import Client, LocalCluster

    if opts.scheduler is not None:
        try:
            client = Client(opts.scheduler, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
        except (OSError, TimeoutError, ValueError) as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise BenchError(f"no dask scheduler answers at {opts.scheduler} ({first})") from None
        try:
            if not client.nthreads():
                log.warning("the dask cluster at %s has no workers yet: runs wait", opts.scheduler)
            yield client
        finally:
            client.close(timeout=CONNECT_TIMEOUT_S)
        return
    with dask.config.set(
        {
            "distributed.scheduler.allowed-failures": ALLOWED_FAILURES,
            # The nanny would start each worker with MALLOC_TRIM_THRESHOLD_=65536: glibc
            # then gives memory back to the system at every free, and a run, which
            # allocates and frees grids all the time, spends its time in page faults
            # (twice the wall time of a run on a loaded machine). Unset: glibc's default,
            # as a run's own process always had.
            "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
            # The statistical profiler samples every thread's stack every 10 ms, for a
            # dashboard nobody looks at here: a run's time it would take.
            "distributed.worker.profile.enabled": False,
        }
    ):
        cluster = LocalCluster(
            n_workers=opts.workers,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,  # no dashboard; its HTTP server (health) on any port:
            scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
            host="127.0.0.1",
            memory_limit=0,  # as a run's own process always had: no memory cap
            silence_logs=logging.ERROR,
        )
    client = Client(cluster, set_as_default=False)
    try:
        yield client
    finally:
        client.close(timeout=CONNECT_TIMEOUT_S)
        cluster.close(timeout=CONNECT_TIMEOUT_S)


def run_bench(
    opts: BenchOptions,
    *,
    command: str,
    on_done: Callable[[RunRecord, int, int], None] | None = None,
) -> BenchResult:
    """Run every spec on dask (a LocalCluster, or the cluster at ``opts.scheduler``) and
    write the results folder."""
    from rgx.evaluation.report import write_report

    specs = opts.specs()
    records: list[RunRecord] = []
    if opts.resume:
        records = _previous_runs(opts)
        finished = {run_key(r.method, r.map, r.robots, r.seed, r.compute_time) for r in records}
        specs = [s for s in specs if _spec_key(s) not in finished]
        log.warning("resuming %s: %d runs done, %d to go", opts.out, len(records), len(specs))
    elif opts.out.exists():
        raise BenchError(f"results folder {opts.out} exists; choose another --out")
    # Connect before making the folder: a scheduler that does not answer leaves nothing.
    started = time.monotonic()
    interrupted = False
    with _dask_client(opts) as client:
        if not opts.resume:
            opts.out.mkdir(parents=True)
        (opts.out / "overlap").mkdir(exist_ok=True)
        if opts.record:
            (opts.out / "recordings").mkdir(exist_ok=True)
        total = len(records) + len(specs)
        jsonl = (opts.out / "runs.jsonl").open("a", encoding="utf-8")
        futures: dict[Future[RunOutput], RunSpec] = {}
        starts = _Starts(client)
        try:
            _submit(client, opts, specs, futures, starts.topic)
            for fut in as_completed(list(futures), loop=client.loop):
                spec = futures.pop(fut)
                record = _finish(fut, spec, opts, starts)
                fut.release()
                records.append(record)
                jsonl.write(json.dumps(record.to_json()) + "\n")
                jsonl.flush()
                if on_done is not None:
                    on_done(record, len(records), total)
        except KeyboardInterrupt:
            interrupted = True
            log.warning("interrupted: writing the report for the %d finished runs", len(records))
            # Pending runs are dropped; on a LocalCluster closing it stops the runs in
            # progress at once (on a cluster of your own they finish, unread).
            client.cancel(list(futures), force=True)
        finally:
            starts.close()
            jsonl.close()
    wall = time.monotonic() - started
    note = command + (" (interrupted)" if interrupted else "")
    paths = write_report(records, opts.out, command=note, wall_time_s=wall)
    return BenchResult(records, opts.out, wall, interrupted, paths)


def _submit(
    client: Client,
    opts: BenchOptions,
    specs: Sequence[RunSpec],
    futures: dict[Future[RunOutput], RunSpec],
    topic: str,
) -> None:
    """Submit every run, after one task per map (carrying the map loaded here) and one
    arena task per map and team size (built once on the cluster, fetched by the workers
    that need it). Both are ordinary tasks, not scattered data: a worker that dies with
    them loses nothing, the scheduler computes them again."""
    first_seed = opts.seeds[0]
    maps: dict[tuple[str, int], Future[MapData]] = {}
    arenas: dict[tuple[object, ...], Future[Arena]] = {}
    for spec in specs:
        mkey = (spec.map_name, _map_seed(spec))
        if mkey not in maps:
            data = load_map_data(spec.map_name, _map_seed(spec))
            maps[mkey] = client.submit(
                _identity, data, pure=False, key=f"rgx-map-{uuid.uuid4().hex}"
            )
        akey = _arena_key(spec)
        if akey not in arenas:
            arenas[akey] = client.submit(
                build_arena, maps[mkey], replace(spec, seed=_map_seed(spec)),
                pure=False, key=f"rgx-arena-{uuid.uuid4().hex}",
            )  # fmt: skip
        fut = client.submit(
            run_spec, spec, arenas[akey],
            picture=opts.pictures and spec.seed == first_seed, recording=opts.record,
            start_topic=topic, pure=False, key=f"rgx-run-{uuid.uuid4().hex}",
        )  # fmt: skip
        futures[fut] = spec


class _Starts:
    """Every run's attempts, from the start events its tasks announce (a run whose worker
    died under it starts again elsewhere: two attempts, one retry)."""

    def __init__(self, client: Client) -> None:
        self.client = client
        self.topic = f"rgx-bench-start-{uuid.uuid4().hex}"
        self._lock = threading.Lock()
        self._attempts: dict[str, set[str]] = {}
        client.subscribe_topic(self.topic, self._on_event)

    def _on_event(self, event: tuple[float, Any]) -> None:
        msg = event[1]
        with self._lock:
            self._attempts.setdefault(str(msg["run"]), set()).add(str(msg["attempt"]))

    def retries(self, run: str, attempt: str | None) -> int:
        """Attempts of ``run`` beyond one (``attempt``: the one that finished, which may
        finish before its start event arrives)."""
        with self._lock:
            seen = set(self._attempts.get(run, ()))
        if attempt is not None:
            seen.add(attempt)
        return max(0, len(seen) - 1)

    def close(self) -> None:
        with suppress(Exception):  # the cluster may be gone already (Ctrl-C)
            self.client.unsubscribe_topic(self.topic)


def _finish(
    fut: Future[RunOutput], spec: RunSpec, opts: BenchOptions, starts: _Starts
) -> RunRecord:
    """A finished task's record, with its retries; its picture and recording written to
    the results folder."""
    from rgx.fileio import atomic_write

    key = _spec_key(spec)
    try:
        out: RunOutput = fut.result()
    except Exception as exc:  # KilledWorker: its workers kept dying under it
        record = failed_record(spec, f"worker failed: {type(exc).__name__}: {exc}")
        return replace(record, retries=starts.retries(key, None))
    picture, recording = _file_names(spec)
    if out.picture is not None:
        atomic_write(opts.out / "overlap" / picture, out.picture)
    if out.recording is not None:
        atomic_write(opts.out / "recordings" / recording, out.recording)
    record = replace(out.record, retries=starts.retries(key, out.attempt))
    if record.retries:
        log.warning("%s: started again after its worker died (%d)", spec.label, record.retries)
    return record
