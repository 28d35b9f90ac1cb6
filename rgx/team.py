"""``rgx team``: a whole local team, every node its own OS process, on a loopback router.

The team process starts a Zenoh router, the world simulator, the center and one client
per robot (``python -m rgx ...``), waits for every node's liveliness token, sends the
start command, shows progress, and stops everything when the center announces that the
exploration is complete (or on Ctrl-C, a time limit, or the router or simulator dying). It
then writes a results folder: the final merged map (map_server format), trajectories,
metrics and a picture. Nothing is left running: children get SIGTERM, then SIGKILL.

A center or client that dies does not end the run: the rest of the team is built to carry
on (see :mod:`rgx.center` and :mod:`rgx.client`), and the run completes when the center
says so or, with no center up, when every client left reports that it found nothing more
to explore on its own. ``faults`` injects failures on a schedule (``kill:client-r2@60``:
SIGKILL at 60 simulated seconds; ``stop:client-r2@60+30``: SIGSTOP, SIGCONT 30 s later;
``restart:center@60+10``: SIGKILL, start again 10 s later) and the metrics record when the
team noticed. The results are checkpointed while the team runs (every
``checkpoint_s``), into a ``<folder>.partial-*`` folder renamed to the results folder at
the end, so even a killed team process leaves what was explored.

May import: rgx.recording, rgx.transport, rgx.maps, rgx.protocol, rgx.algo, rgx.fileio.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import os
import re
import shutil
import signal
import socket
import sys
import tempfile
import time
from collections import defaultdict
from collections.abc import Coroutine
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from rgx.algo.baselines import Method
from rgx.algo.bounds import observable_mask
from rgx.algo.grid import OccupancyGrid, merge_grids
from rgx.maps import resolve_map, save_map
from rgx.transport.bus import Sample, Subscription, ZenohBus, ZenohConfig

if TYPE_CHECKING:
    from rgx.recording.live import RecordSession
    from rgx.transport.secure import SecureSetup
from rgx.protocol import (
    GLOBAL,
    CenterStatus,
    Clock,
    Command,
    DropCounter,
    Keys,
    MapUpdate,
    Message,
    Pose,
    Progress,
    encode,
)

log = logging.getLogger("rgx.team")

COVERAGE_MARKS = (0.9, 0.95, 0.99)
"""Shares of the observable area whose first times the metrics report."""


FaultAction = Literal["kill", "stop", "restart"]


@dataclass(frozen=True)
class Fault:
    """A failure to inject: ``action`` on the process ``target`` (``center`` or
    ``client-rN``) at ``at_s`` simulated seconds after the start; ``for_s``: how long a
    stopped process stays stopped, or a killed one dead before its restart."""

    action: FaultAction
    target: str
    at_s: float
    for_s: float | None = None

    @classmethod
    def parse(cls, text: str) -> Fault:
        """``ACTION:TARGET@T[+D]``, e.g. ``kill:client-r2@60`` or ``restart:center@60+10``;
        ValueError (one line) if malformed."""
        form = "ACTION:TARGET@T[+D], e.g. 'kill:client-r2@60' or 'restart:center@60+10'"
        m = re.fullmatch(r"(kill|stop|restart):([a-z][a-z0-9_-]*)@([0-9.]+)(?:\+([0-9.]+))?", text)
        if m is None:
            raise ValueError(f"fault {text!r} must look like {form}")
        action, target, at, dur = m.groups()
        if re.fullmatch(r"r[0-9]+", target):
            target = f"client-{target}"
        if target != "center" and not re.fullmatch(r"client-[a-z][a-z0-9_]*", target):
            raise ValueError(f"fault {text!r}: the target must be 'center' or 'client-rN'")
        try:
            at_s, for_s = float(at), (float(dur) if dur is not None else None)
        except ValueError:
            raise ValueError(f"fault {text!r} must look like {form}") from None
        if action == "restart" and for_s is None:
            for_s = 0.0
        if action == "kill" and for_s is not None:
            raise ValueError(f"fault {text!r}: a kill has no duration (use restart:...)")
        return cls(action, target, at_s, for_s)  # type: ignore[arg-type]

    def __str__(self) -> str:
        tail = f"+{self.for_s:g}" if self.for_s is not None else ""
        return f"{self.action}:{self.target}@{self.at_s:g}{tail}"


@dataclass(frozen=True)
class TeamOptions:
    """How to run a local team."""

    map_name: str = "campus"
    robots: int = 4
    time_scale: float = 10.0
    """Simulated seconds per real second."""
    seed: int = 0
    out: Path | None = None
    """Results folder (must not exist); default results/<map>-<k>r-<time>."""
    timeout_s: float = 900.0
    """Real seconds before the run is abandoned (results are still written)."""
    max_sim_s: float = 7200.0
    """Simulated seconds before the run counts as not finished."""
    sensor_range_m: float = 6.0
    robot_radius_m: float = 0.3
    speed_mps: float = 1.0
    progress: bool = True
    router: str | None = None
    """Endpoint of the team's router (default: a free TCP port on 127.0.0.1)."""
    python: str = sys.executable
    log_level: str = "INFO"
    method: Method = "rgx"
    """The center's framework: rgx or a centralized baseline (see ``rgx center``)."""
    faults: tuple[Fault, ...] = ()
    checkpoint_s: float = 10.0
    """Real seconds between two checkpoints of the results."""
    secure: bool = False
    """Run on TLS with client certificates, passwords and the router's access rules
    (throwaway credentials, see :mod:`rgx.transport.secure`); deleted at the end."""
    record: Path | None = None
    """Write the run as an MCAP file here (see :mod:`rgx.recording`); must not exist. A file
    directly in the results folder (``out/run.mcap``) is written with the results."""
    live: tuple[str, int] | None = None
    """Serve the run live over the Foxglove WebSocket protocol on (host, port)."""


@dataclass
class RobotTrack:
    trajectory: list[tuple[float, float, float]] = field(default_factory=list)
    odometry_m: float = 0.0
    state: str = "-"
    plans: int = 0
    plan_ms: list[float] = field(default_factory=list)
    local_map: OccupancyGrid | None = None
    autonomous: bool = False
    state_since: float | None = None
    state_time_s: dict[str, float] = field(default_factory=lambda: defaultdict(float))
    """Simulated seconds spent in each client state (from progress reports)."""


@dataclass
class KeyStats:
    messages: int = 0
    bytes: int = 0


@dataclass
class Monitor:
    """What the team process observes on the bus (pure bookkeeping, fed samples)."""

    robots: list[str]
    observable: np.ndarray
    """Cells a robot could see from somewhere reachable (see :func:`observable`)."""
    truth: OccupancyGrid
    started_real: float
    tracks: dict[str, RobotTrack] = field(default_factory=dict)
    keys: dict[str, KeyStats] = field(default_factory=lambda: defaultdict(KeyStats))
    center: CenterStatus | None = None
    global_map: OccupancyGrid | None = None
    sim_t: float = 0.0
    start_t: float | None = None
    complete_t: float | None = None
    explored: list[tuple[float, float, float]] = field(default_factory=list)
    """(simulated s, known observable m2, share of the observable area)."""
    center_plan_ms: list[float] = field(default_factory=list)
    first_motion_real_s: float | None = None
    drops: DropCounter = field(default_factory=lambda: DropCounter(log))
    events: list[dict[str, object]] = field(default_factory=list)
    """Faults injected and what the team noticed (real and simulated times)."""

    def __post_init__(self) -> None:
        self.tracks = {r: RobotTrack() for r in self.robots}
        self.observable_cells = int(self.observable.sum())

    def feed(self, s: Sample) -> Message | None:
        """Take in one sample; the message it decoded to, if it decoded one."""
        kind = _key_kind(s.key)
        st = self.keys[kind]
        st.messages += 1
        st.bytes += len(s.payload)
        msg = self.drops.any_sample(s.key, s.payload)
        if isinstance(msg, Clock):
            self.sim_t = max(self.sim_t, msg.t)
        elif isinstance(msg, CenterStatus):
            self._status(msg)
        elif isinstance(msg, Pose):
            self._pose(msg)
        elif isinstance(msg, Progress):
            self._progress(msg)
        elif isinstance(msg, MapUpdate):
            self._map(msg)
        return msg

    def _status(self, msg: CenterStatus | None) -> None:
        if msg is None:
            return
        prev = self.center
        if msg.plans > 0 and (prev is None or msg.plans > prev.plans):
            self.center_plan_ms.append(msg.last_plan_ms)
        if msg.state == "exploring" and self.start_t is None:
            self.start_t = msg.t
        if msg.state == "complete" and self.complete_t is None:
            self.complete_t = msg.t
        self.center = msg

    def _pose(self, msg: Pose | None) -> None:
        if msg is None or msg.robot not in self.tracks:
            return
        tr = self.tracks[msg.robot]
        if (
            not tr.trajectory
            or math.hypot(msg.x - tr.trajectory[-1][1], msg.y - tr.trajectory[-1][2]) >= 0.1
        ):
            tr.trajectory.append((msg.t, msg.x, msg.y))
        tr.odometry_m = msg.odometry_m
        if msg.odometry_m > 0 and self.first_motion_real_s is None:
            self.first_motion_real_s = time.monotonic() - self.started_real

    def _progress(self, msg: Progress | None) -> None:
        if msg is None or msg.robot not in self.tracks:
            return
        tr = self.tracks[msg.robot]
        if tr.state_since is not None and msg.t >= tr.state_since and self.complete_t is None:
            tr.state_time_s[tr.state] += msg.t - tr.state_since
        tr.state_since = msg.t
        tr.state = msg.state
        tr.autonomous = msg.autonomous
        if msg.plans > tr.plans:
            tr.plans = msg.plans
            tr.plan_ms.append(msg.last_plan_ms)

    def _map(self, msg: MapUpdate | None) -> None:
        if msg is None:
            return
        grid = msg.grid.to_grid()
        if not grid.same_geometry(self.truth):
            return
        if msg.source == GLOBAL:
            self.global_map = grid
        elif msg.source in self.tracks:
            self.tracks[msg.source].local_map = grid
        else:
            return
        # What the team knows: the merged map and every robot's own (there may be no center).
        known = self.team_known()
        cells = int(np.count_nonzero(known & self.observable))
        share = cells / max(1, self.observable_cells)
        if not self.explored or share > self.explored[-1][2]:
            self.explored.append((msg.t, cells * grid.cell_area_m2, share))

    def team_known(self) -> np.ndarray:
        """Cells known in the merged map or in any robot's own map."""
        return np.asarray(~self.team_map().unknown)

    def team_map(self) -> OccupancyGrid:
        """The merged map, with every robot's own map merged in (cells known anywhere)."""
        maps = [self.global_map, *(tr.local_map for tr in self.tracks.values())]
        merged = merge_grids([OccupancyGrid.unknown_like(self.truth), *maps])
        assert merged is not None
        return merged

    def explored_alone(self, alive: set[str]) -> bool:
        """No center, and every client that is up explores alone and found nothing left."""
        up = [r for r in self.robots if Keys.alive("client", r) in alive]
        return (
            Keys.alive("center") not in alive
            and bool(up)
            and all(
                self.tracks[r].autonomous and self.tracks[r].state in ("done", "failed") for r in up
            )
        )

    @property
    def elapsed(self) -> float:
        """Simulated seconds since the exploration started; 0 before it starts.

        A start at exactly t = 0 is a start: ``start_t or ...`` would read it as none."""
        return 0.0 if self.start_t is None else self.sim_t - self.start_t

    def time_to_share(self, share: float) -> float | None:
        """Simulated seconds from the start until the team map first held ``share`` of the
        observable area (the benchmark's AET at that coverage goal), or None."""
        for t, _, s in self.explored:
            if s >= share:
                return t - (self.start_t or 0.0)
        return None

    @property
    def explored_share(self) -> float:
        return self.explored[-1][2] if self.explored else 0.0

    def metrics(self) -> dict[str, object]:
        union = None
        per_robot = {}
        for r, tr in self.tracks.items():
            if tr.local_map is None:
                continue
            known = ~tr.local_map.unknown
            per_robot[r] = int(known.sum())
            union = known if union is None else union | known
        aor = (
            (sum(per_robot.values()) / int(union.sum()))
            if union is not None and union.any()
            else None
        )
        duration = (
            self.complete_t - self.start_t
            if self.complete_t is not None and self.start_t is not None
            else None
        )
        res = self.truth.cell_area_m2
        return {
            "complete": self.complete_t is not None,
            "exploration_time_s": duration,
            "started_at_s": self.start_t,
            "explored_share_of_observable": self.explored_share,
            "observable_area_m2": self.observable_cells * res,
            "distance_m": {r: tr.odometry_m for r, tr in self.tracks.items()},
            "mean_distance_m": float(np.mean([tr.odometry_m for tr in self.tracks.values()])),
            "overlap_ratio": aor,
            "explored_m2_by_robot": {r: n * res for r, n in per_robot.items()},
            "state_time_s": {r: dict(tr.state_time_s) for r, tr in self.tracks.items()},
            "center_plans": len(self.center_plan_ms),
            "center_plan_ms": _summary(self.center_plan_ms),
            "client_plan_ms": _summary([v for tr in self.tracks.values() for v in tr.plan_ms]),
            "first_motion_after_s": self.first_motion_real_s,
            "time_to_coverage_s": {
                f"{share:.2f}": self.time_to_share(share) for share in COVERAGE_MARKS
            },
            "explored_over_time": [
                {"t_s": t - (self.start_t or 0.0), "area_m2": a, "share": s}
                for t, a, s in self.explored
            ],
            "messages": {k: asdict(v) for k, v in sorted(self.keys.items())},
            "dropped_messages": dict(self.drops.counts),
            "faults": list(self.events),
        }


def _summary(values: list[float]) -> dict[str, float] | None:
    if not values:
        return None
    v = np.asarray(values)
    return {
        "count": len(values),
        "median": float(np.median(v)),
        "p95": float(np.percentile(v, 95)),
        "max": float(v.max()),
    }


def _cpu_times() -> tuple[float, float]:
    """CPU seconds (user + system) of this process, and of its finished children."""
    import resource

    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time(), children.ru_utime + children.ru_stime


def _key_kind(key: str) -> str:
    parts = key.split("/")
    if parts[0] == "nav" and len(parts) > 1:
        return f"nav/{parts[1]}"
    if parts[0] == "maps" and len(parts) > 1 and parts[1] == GLOBAL:
        return "maps/global"
    return parts[0]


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


@dataclass
class TeamReport:
    folder: Path
    metrics: dict[str, object]
    outcome: str


async def run_team(opts: TeamOptions) -> TeamReport:
    """Run the team to completion (or abandonment) and write the results folder."""
    truth, poses = resolve_map(opts.map_name, seed=opts.seed)
    if opts.robots > len(poses):
        raise ValueError(f"the map has start poses for {len(poses)} robots, not {opts.robots}")
    robots = [f"r{i + 1}" for i in range(opts.robots)]
    for fault in opts.faults:
        if fault.target != "center" and fault.target.removeprefix("client-") not in robots:
            raise ValueError(f"fault {fault}: no such process in a team of {robots}")
    starts = np.asarray(poses, dtype=np.float64)[: opts.robots]
    stamp = time.strftime("%Y%m%d-%H%M%S")
    final = opts.out or Path("results") / f"{Path(opts.map_name).stem}-{opts.robots}r-{stamp}"
    if final.exists():
        raise FileExistsError(f"results folder {final} exists; choose another --out")
    # A recording named inside the results folder is written there (with the results).
    in_results = opts.record is not None and opts.record.parent.resolve() == final.resolve()
    if opts.record is not None and not in_results:
        if opts.record.exists():
            raise FileExistsError(f"recording {opts.record} exists; choose another --record")
        if not opts.record.parent.is_dir():
            raise ValueError(f"folder {opts.record.parent} of --record does not exist")
    final.parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=f"{final.name}.partial-", dir=final.parent))
    record_to = work / opts.record.name if in_results and opts.record else opts.record
    logs = work / "logs"
    logs.mkdir()
    obs = observable_mask(truth, starts[:, :2], opts.sensor_range_m, opts.robot_radius_m)
    started = time.monotonic()
    monitor = Monitor(robots, obs, truth, started)
    session = None
    if record_to is not None or opts.live is not None:
        from rgx.recording.live import RecordSession

        try:
            info = {"map": opts.map_name, "method": opts.method, "seed": str(opts.seed),
                    "speed": str(opts.time_scale), "mode": "team"}  # fmt: skip
            session = RecordSession(
                record=record_to, live=opts.live, robots=robots, observable=obs, metadata=info
            )
        except BaseException:
            shutil.rmtree(work, ignore_errors=True)
            raise
        if session.live is not None:
            print(session.live.banner(), file=sys.stderr, flush=True)
    team = _Team(opts, robots, logs, monitor, work, truth, started, session)
    outcome = "failed to start"
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, team.interrupted.set)
    try:
        outcome = await team.run()
    except Exception as exc:  # a bug here must not lose what was explored
        log.exception("the team supervisor failed")
        outcome = f"supervisor failed: {type(exc).__name__}: {exc}"
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)
        await team.shutdown()
        metrics = team.final_metrics(outcome)
        if session is not None:
            try:
                recording = session.close()
                if in_results and opts.record is not None:
                    recording["path"] = str(final / opts.record.name)
                metrics["recording"] = recording
            except Exception as exc:
                log.exception("the recording could not be completed")
                metrics["recording"] = {"error": f"{type(exc).__name__}: {exc}"}
        _write_results(work, monitor, metrics, truth)
        os.replace(work, final)
    return TeamReport(final, metrics, outcome)


class _Team:
    """The supervisor of one local team: launches, watches, injects faults, checkpoints."""

    def __init__(
        self,
        opts: TeamOptions,
        robots: list[str],
        logs: Path,
        monitor: Monitor,
        work: Path,
        truth: OccupancyGrid,
        started: float,
        session: RecordSession | None = None,
    ) -> None:
        self.opts = opts
        self.recorder = session.recorder if session is not None else None
        self._cpu0 = _cpu_times()
        self.robots = robots
        self.logs = logs
        self.monitor = monitor
        self.work = work
        self.truth = truth
        self.started = started
        self.endpoint = opts.router or f"tcp/127.0.0.1:{free_port()}"
        self.children: list[Child] = []
        self.args: dict[str, list[str]] = {}
        self.retired: list[Child] = []
        """Processes killed on purpose (faults), kept for their exit codes."""
        self.interrupted = asyncio.Event()
        self.bus: ZenohBus | None = None
        self.alive: set[str] = set()
        self.pending = sorted(opts.faults, key=lambda f: f.at_s)
        self.timers: list[tuple[float, str, str]] = []
        """(simulated s, action, target): SIGCONTs and restarts to come."""
        self.watch: list[dict[str, object]] = []
        """Injected faults whose detection is awaited."""
        self.reported_dead: set[str] = set()
        self.secure: SecureSetup | None = None
        self.creds: Path | None = None

    def _identity_config(self, name: str) -> list[str]:
        """``--zenoh-config`` of process ``name`` (its identity) on a secure team."""
        if self.secure is None:
            return []
        if name == "router":
            return ["--zenoh-config", str(self.secure.router_config)]
        identity = name.removeprefix("client-")
        return ["--zenoh-config", str(self.secure.config_for(identity))]

    def _node_args(self) -> list[tuple[str, list[str]]]:
        opts = self.opts
        # Every node gets the same sensor and robot model, the endpoint and the log level.
        shared = [
            "--sensor-range-m", str(opts.sensor_range_m),
            "--robot-radius-m", str(opts.robot_radius_m),
            "--seed", str(opts.seed),
            "--connect", self.endpoint,
            "--log-level", opts.log_level,
        ]  # fmt: skip
        launch = [
            ("sim", ["sim", "--map", opts.map_name, "--robots", str(opts.robots),
                     "--speed", str(opts.time_scale), "--speed-mps", str(opts.speed_mps)]),
            ("center", ["center", "--robots", ",".join(self.robots), "--method", opts.method]),
            *((f"client-{r}", ["client", "--robot", r]) for r in self.robots),
        ]  # fmt: skip
        return [(name, [*args, *shared, *self._identity_config(name)]) for name, args in launch]

    async def run(self) -> str:
        opts = self.opts
        team_config: str | None = None
        if opts.secure:
            from rgx.transport.secure import make_secure_setup

            # Outside the results folder: the secrets must not end up among the results.
            self.creds = Path(tempfile.mkdtemp(prefix="rgx-secure-"))
            host, _, port = self.endpoint.partition("/")[2].rpartition(":")
            self.secure = make_secure_setup(self.creds / "creds", self.robots, int(port), host)
            self.endpoint = self.secure.endpoint
            team_config = str(self.secure.config_for("team"))
        router_args = ["router", "--listen", self.endpoint, *self._identity_config("router")]
        self.children.append(await spawn("router", router_args, self.logs, opts.python))
        self.bus = await ZenohBus.open(
            ZenohConfig(mode="client", connect=(self.endpoint,), config_file=team_config)
        )
        live = self.bus.watch_liveliness(Keys.ALIVE_ALL)
        everything = self.bus.subscribe("**", policy="fifo", depth=1 << 14)
        for name, args in self._node_args():
            self.args[name] = args
            self.children.append(await spawn(name, args, self.logs, opts.python))
        needed = {
            Keys.alive("sim"),
            Keys.alive("center"),
            *(Keys.alive("client", r) for r in self.robots),
        }
        display = _Display(opts.progress, self.monitor)
        try:
            return await self._supervise(live, everything, needed, display)
        finally:
            display.close()

    async def _supervise(
        self, live: Subscription, everything: Subscription, needed: set[str], display: _Display
    ) -> str:
        """Watch the team until one of its tasks names the outcome: a process that exits,
        the liveliness reader, the sample pump (completion, faults on simulated time), the
        checkpoint timer, the wall-clock limit or an interrupt. A bug in any of them ends
        the team with that bug (the caller saves what was explored)."""
        self._outcome: asyncio.Future[str] = asyncio.get_running_loop().create_future()
        deadline = self.started + self.opts.timeout_s
        try:
            async with asyncio.TaskGroup() as tg:
                self._group = tg
                self._running: list[asyncio.Task[None]] = []
                for c in self.children:
                    self._watch_child(c)
                self._task(self._read_liveliness(live, needed), "liveliness")
                self._task(self._pump(everything, display), "samples")
                self._task(self._checkpoints(), "checkpoints")
                self._task(self._end_after(deadline - time.monotonic()), "limit")
                self._task(self._end_on_interrupt(), "interrupt")
                outcome = await self._outcome
                for task in self._running:
                    task.cancel()
        except ExceptionGroup as group:
            raise group.exceptions[0] from group
        return outcome

    def _task(self, work: Coroutine[Any, Any, None], name: str) -> None:
        """One of the supervisor's tasks (cancelled once the outcome is known)."""
        self._running.append(self._group.create_task(work, name=f"team-{name}"))

    def _end(self, outcome: str) -> None:
        """The team's outcome: the first named wins."""
        if not self._outcome.done():
            self._outcome.set_result(outcome)

    def _watch_child(self, c: Child) -> None:
        self._task(self._child_exit(c), f"child-{c.name}")

    async def _child_exit(self, c: Child) -> None:
        code = await c.proc.wait()
        if c.name in ("router", "sim"):
            self._end(f"process exited early: {c.name}")
        elif c.name not in self.reported_dead:  # a fault's kill is no news
            self.reported_dead.add(c.name)
            log.warning("%s exited (%s); the team goes on", c.name, code)
            self._event("exited", c.name, code=code)

    async def _end_after(self, seconds: float) -> None:
        await asyncio.sleep(max(0.0, seconds))
        self._end("timeout")

    async def _end_on_interrupt(self) -> None:
        await self.interrupted.wait()
        self._end("interrupted")

    async def _checkpoints(self) -> None:
        while True:
            await asyncio.sleep(self.opts.checkpoint_s)
            self.checkpoint()

    async def _read_liveliness(self, live: Subscription, needed: set[str]) -> None:
        """Track the tokens; once every node is up, send the start command (again every
        second until the center has started: a command sent before its subscription is
        known to the router is lost)."""
        starting = False
        async for ev in live:
            self._liveliness(ev.key, ev.payload == b"1")
            if not starting and needed <= self.alive:
                starting = True
                self._task(self._start(), "start")

    async def _start(self) -> None:
        assert self.bus is not None
        monitor = self.monitor
        while monitor.start_t is None and (
            monitor.center is None or monitor.center.state == "waiting"
        ):
            self.bus.publish(Keys.CMD, encode(Command(kind="start", issued_by="team")))
            await asyncio.sleep(1.0)

    async def _pump(self, everything: Subscription, display: _Display) -> None:
        """Every sample into the monitor and the recorder; after each batch, the display,
        the faults due on simulated time, and whether the team is done."""
        monitor = self.monitor
        async for first in everything:
            s: Sample | None = first
            while s is not None:
                msg = monitor.feed(s)
                if self.recorder is not None:
                    self.recorder.feed_sample(s, msg)
                if s.key == Keys.STATUS:
                    self._status_seen()
                s = everything.get_nowait()
            if self.recorder is not None:
                self.recorder.advance(monitor.sim_t)
            display.update()
            started = monitor.start_t is not None
            if started:
                await self._faults(monitor.elapsed)
            if monitor.center is not None and monitor.center.state == "complete":
                self._end("complete")
            elif started and monitor.explored_alone(self.alive):
                if monitor.complete_t is None:
                    monitor.complete_t = monitor.sim_t
                log.info("no center, and every client found nothing left: complete")
                self._end("complete")
            elif started and monitor.elapsed > self.opts.max_sim_s:
                self._end("simulated time limit")

    # -- faults ---------------------------------------------------------------------------
    def _child(self, name: str) -> Child | None:
        return next((c for c in self.children if c.name == name), None)

    def _event(self, what: str, target: str, **extra: object) -> dict[str, object]:
        m = self.monitor
        ev: dict[str, object] = {
            "event": what,
            "target": target,
            "real_s": round(time.monotonic() - self.started, 3),
            "sim_s": round(m.elapsed, 2),
            **extra,
        }
        m.events.append(ev)
        if self.recorder is not None:
            detail = " ".join(f"{k}={v}" for k, v in extra.items())
            self.recorder.event(m.sim_t, f"{what} {target} {detail}".strip(), level="warning")
        return ev

    def _signal(self, c: Child, sig: signal.Signals) -> None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(c.proc.pid, sig)

    async def _faults(self, t: float) -> None:
        while self.pending and self.pending[0].at_s <= t:
            f = self.pending.pop(0)
            c = self._child(f.target)
            if c is None or c.proc.returncode is not None:
                self._event("skipped", f.target, fault=str(f), why="not running")
                continue
            sig = signal.SIGSTOP if f.action == "stop" else signal.SIGKILL
            self._signal(c, sig)
            log.warning("fault %s injected at t=%.1f", f, t)
            ev = self._event(f.action, f.target, fault=str(f))
            if f.action != "stop":
                self.reported_dead.add(c.name)  # on purpose: no warning for it
            self.watch.append(ev)
            if f.for_s is not None:
                follow = "cont" if f.action == "stop" else "start"
                self.timers.append((f.at_s + f.for_s, follow, f.target))
        for item in sorted(self.timers):
            at, action, target = item
            if at > t:
                continue
            self.timers.remove(item)
            c = self._child(target)
            if action == "cont" and c is not None:
                self._signal(c, signal.SIGCONT)
                self._event("resumed", target)
            elif action == "start":
                if c is not None:
                    with contextlib.suppress(TimeoutError):
                        async with asyncio.timeout(3.0):
                            await c.proc.wait()
                    self.children.remove(c)
                    c.name = f"{c.name}#{len(self.retired) + 1}"
                    self.retired.append(c)
                    self.reported_dead.add(c.name)
                n = len(self.retired)
                child = await spawn(target, self.args[target], self.logs, self.opts.python, run=n)
                self.children.append(child)
                self._watch_child(child)
                self._event("restarted", target)

    def _token(self, target: str) -> str:
        if target == "center":
            return Keys.alive("center")
        return Keys.alive("client", target.removeprefix("client-"))

    def _liveliness(self, key: str, alive: bool) -> None:
        if alive:
            self.alive.add(key)
        else:
            self.alive.discard(key)
        if self.recorder is not None:
            self.recorder.event(self.monitor.sim_t, f"{key} {'up' if alive else 'gone'}")
        now = time.monotonic() - self.started
        for ev in self.watch:
            if self._token(str(ev["target"])) != key:
                continue
            if not alive and "token_gone_after_s" not in ev:
                ev["token_gone_after_s"] = round(now - float(ev["real_s"]), 3)  # type: ignore[arg-type]
            elif alive and "token_back_after_s" not in ev:
                ev["token_back_after_s"] = round(now - float(ev["real_s"]), 3)  # type: ignore[arg-type]

    def _status_seen(self) -> None:
        """The center's status lists who takes part: when did it drop a failed robot?"""
        status = self.monitor.center
        if status is None:
            return
        now = time.monotonic() - self.started
        for ev in self.watch:
            target = str(ev["target"])
            if target == "center" or "center_noticed_after_s" in ev:
                continue
            if target.removeprefix("client-") not in status.robots:
                ev["center_noticed_after_s"] = round(now - float(ev["real_s"]), 3)  # type: ignore[arg-type]

    # -- the end --------------------------------------------------------------------------
    async def shutdown(self) -> None:
        if self.bus is not None:
            with contextlib.suppress(Exception):
                self.bus.publish(Keys.CMD, encode(Command(kind="stop", issued_by="team")))
        for c in self.children:
            if c.proc.returncode is None:
                self._signal(c, signal.SIGCONT)  # a stopped process cannot stop itself
        await stop_children([c for c in self.children if c.name != "router"])
        if self.bus is not None:
            await self.bus.aclose()
        await stop_children([c for c in self.children if c.name == "router"], grace_s=0.0)
        if self.creds is not None:
            shutil.rmtree(self.creds, ignore_errors=True)

    def final_metrics(self, outcome: str) -> dict[str, object]:
        opts = self.opts
        metrics = self.monitor.metrics()
        metrics["wall_time_s"] = time.monotonic() - self.started
        now = _cpu_times()
        metrics["cpu_s"] = {
            "team": round(now[0] - self._cpu0[0], 3),
            "nodes": round(now[1] - self._cpu0[1], 3),
        }
        metrics.update(
            {
                "outcome": outcome,
                "map": opts.map_name,
                "robots": opts.robots,
                "method": opts.method,
                "time_scale": opts.time_scale,
                "seed": opts.seed,
                "fault_plan": [str(f) for f in opts.faults],
                "exit_codes": {c.name: c.proc.returncode for c in self.children + self.retired},
            }
        )
        return metrics

    def checkpoint(self) -> None:
        """The results so far, into the work folder (atomically, file by file)."""
        try:
            _write_results(self.work, self.monitor, self.final_metrics("running"), self.truth)
        except Exception:
            log.exception("checkpoint failed")


class _Display:
    """A rich progress bar on a terminal; a log line every 5 s otherwise."""

    def __init__(self, enabled: bool, monitor: Monitor) -> None:
        self.monitor = monitor
        self.enabled = enabled
        self._last = 0.0
        self._bar = None
        if enabled and sys.stderr.isatty():
            from rich.progress import BarColumn, Progress, TextColumn

            self._bar = Progress(
                TextColumn("explored"),
                BarColumn(),
                TextColumn("{task.percentage:>5.1f}%"),
                TextColumn("{task.fields[info]}"),
                transient=False,
            )
            self._task = self._bar.add_task("explored", total=100.0, info="")
            self._bar.start()

    def _info(self) -> str:
        m = self.monitor
        t = m.elapsed
        states = " ".join(f"{r}:{tr.state}" for r, tr in m.tracks.items())
        return f"t={t:6.0f} s  {states}"

    def update(self) -> None:
        if not self.enabled:
            return
        share = 100 * self.monitor.explored_share
        if self._bar is not None:
            self._bar.update(self._task, completed=share, info=self._info())
        elif time.monotonic() - self._last > 5.0:
            self._last = time.monotonic()
            print(f"explored {share:5.1f}%  {self._info()}", file=sys.stderr, flush=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.stop()


def _write_results(
    folder: Path, monitor: Monitor, metrics: dict[str, object], truth: OccupancyGrid
) -> None:
    from PIL import ImageDraw

    from rgx.fileio import atomic_write
    from rgx.recording.render import ROBOT_RGB, map_image, save_png

    grid = monitor.team_map()
    save_map(grid, folder / "map.yaml")
    trajectories = {r: tr.trajectory for r, tr in monitor.tracks.items()}
    atomic_write(folder / "trajectories.json", json.dumps(trajectories).encode())
    atomic_write(folder / "metrics.json", json.dumps(metrics, indent=1, default=str).encode())
    scale = 2
    img = map_image(grid, scale=scale)
    draw = ImageDraw.Draw(img)
    for i, traj in enumerate(trajectories.values()):
        if len(traj) < 2:
            continue
        xy = np.asarray([(x, y) for _, x, y in traj])
        rc = grid.world_to_continuous(xy)
        pts = [(float(c * scale), float((grid.shape[0] - row) * scale)) for row, c in rc]
        draw.line(pts, fill=ROBOT_RGB[i % len(ROBOT_RGB)], width=2)
    save_png(img, folder / "final.png")
