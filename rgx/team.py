"""``rgx team``: a whole local team, every node its own OS process, on a loopback router.

The team process starts a Zenoh router, the world simulator, the center and one client
per robot (``python -m rgx ...``), waits for every node's liveliness token, sends the
start command, shows progress, and stops everything when the center announces that the
exploration is complete (or on Ctrl-C, a time limit, or a node dying). It then writes a
results folder: the final merged map (map_server format), trajectories, metrics and a
picture. Nothing is left running: children get SIGTERM, then SIGKILL.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import os
import signal
import socket
import sys
import tempfile
import time
from collections import defaultdict
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from rgx.algo.baselines import Method
from rgx.algo.bounds import observable_mask
from rgx.algo.grid import OccupancyGrid
from rgx.bus import Sample, Subscription, ZenohBus, ZenohConfig
from rgx.maps import resolve_map, save_map
from rgx.protocol import (
    GLOBAL,
    CenterStatus,
    Clock,
    Command,
    DropCounter,
    Keys,
    MapUpdate,
    Pose,
    Progress,
    encode,
    robot_of,
)

log = logging.getLogger("rgx.team")

COVERAGE_MARKS = (0.9, 0.95, 0.99)
"""Shares of the observable area whose first times the metrics report."""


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


@dataclass
class RobotTrack:
    trajectory: list[tuple[float, float, float]] = field(default_factory=list)
    odometry_m: float = 0.0
    state: str = "-"
    plans: int = 0
    plan_ms: list[float] = field(default_factory=list)
    local_map: OccupancyGrid | None = None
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

    def __post_init__(self) -> None:
        self.tracks = {r: RobotTrack() for r in self.robots}
        self.observable_cells = int(self.observable.sum())

    def feed(self, s: Sample) -> None:
        kind = _key_kind(s.key)
        st = self.keys[kind]
        st.messages += 1
        st.bytes += len(s.payload)
        if s.key == Keys.CLOCK:
            c = self.drops.parse(s.key, s.payload, Clock)
            if c is not None:
                self.sim_t = max(self.sim_t, c.t)
        elif s.key == Keys.STATUS:
            self._status(self.drops.parse(s.key, s.payload, CenterStatus))
        elif s.key.startswith("pose/"):
            self._pose(self.drops.parse(s.key, s.payload, Pose))
        elif s.key.startswith("progress/"):
            self._progress(self.drops.parse(s.key, s.payload, Progress))
        elif s.key.startswith("maps/"):
            self._map(s.key, self.drops.parse(s.key, s.payload, MapUpdate))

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
        if msg.plans > tr.plans:
            tr.plans = msg.plans
            tr.plan_ms.append(msg.last_plan_ms)

    def _map(self, key: str, msg: MapUpdate | None) -> None:
        if msg is None:
            return
        grid = msg.grid.to_grid()
        if grid.shape != self.truth.shape:
            return
        if msg.source == GLOBAL:
            self.global_map = grid
            known = int(np.count_nonzero(~grid.unknown & self.observable))
            area = known * grid.cell_area_m2
            self.explored.append((msg.t, area, known / max(1, self.observable_cells)))
        elif msg.source in self.tracks and robot_of(key) == msg.source:
            self.tracks[msg.source].local_map = grid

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


async def spawn(name: str, args: list[str], logs: Path, python: str) -> Child:
    path = logs / f"{name}.log"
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
    starts = np.asarray(poses, dtype=np.float64)[: opts.robots]
    stamp = time.strftime("%Y%m%d-%H%M%S")
    final = opts.out or Path("results") / f"{Path(opts.map_name).stem}-{opts.robots}r-{stamp}"
    if final.exists():
        raise FileExistsError(f"results folder {final} exists; choose another --out")
    final.parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=f".{final.name}.", dir=final.parent))
    logs = work / "logs"
    logs.mkdir()
    obs = observable_mask(truth, starts[:, :2], opts.sensor_range_m, opts.robot_radius_m)
    started = time.monotonic()
    monitor = Monitor(robots, obs, truth, started)

    endpoint = opts.router or f"tcp/127.0.0.1:{free_port()}"
    connect = ["--connect", endpoint]
    children: list[Child] = []
    outcome = "running"
    interrupted = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, interrupted.set)
    bus: ZenohBus | None = None
    try:
        children.append(await spawn("router", ["router", "--listen", endpoint], logs, opts.python))
        bus = await ZenohBus.open(ZenohConfig(mode="client", connect=(endpoint,)))
        live = bus.watch_liveliness(Keys.ALIVE_ALL)
        everything = bus.subscribe("**", policy="fifo", depth=1 << 14)
        # Every node gets the same sensor and robot model, the endpoint and the log level.
        shared = [
            "--sensor-range-m", str(opts.sensor_range_m),
            "--robot-radius-m", str(opts.robot_radius_m),
            "--seed", str(opts.seed),
            *connect,
            "--log-level", opts.log_level,
        ]  # fmt: skip
        launch = [
            ("sim", ["sim", "--map", opts.map_name, "--robots", str(opts.robots),
                     "--speed", str(opts.time_scale), "--speed-mps", str(opts.speed_mps)]),
            ("center", ["center", "--robots", ",".join(robots), "--method", opts.method]),
            *((f"client-{r}", ["client", "--robot", r]) for r in robots),
        ]  # fmt: skip
        for name, args in launch:
            children.append(await spawn(name, [*args, *shared], logs, opts.python))
        needed = {
            Keys.alive("sim"),
            Keys.alive("center"),
            *(Keys.alive("client", r) for r in robots),
        }
        outcome = await _supervise(
            opts, bus, live, everything, needed, monitor, children, interrupted, started
        )
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)
        if bus is not None:
            with contextlib.suppress(Exception):
                bus.publish(Keys.CMD, encode(Command(kind="stop", issued_by="team")))
        nodes = [c for c in children if c.name != "router"]
        await stop_children(nodes)
        if bus is not None:
            await bus.aclose()
        await stop_children([c for c in children if c.name == "router"], grace_s=0.0)
    metrics = monitor.metrics()
    metrics["wall_time_s"] = time.monotonic() - started
    metrics.update(
        {
            "outcome": outcome,
            "map": opts.map_name,
            "robots": opts.robots,
            "method": opts.method,
            "time_scale": opts.time_scale,
            "seed": opts.seed,
            "exit_codes": {c.name: c.proc.returncode for c in children},
        }
    )
    _write_results(work, monitor, metrics, truth)
    os.replace(work, final)
    return TeamReport(final, metrics, outcome)


async def _supervise(
    opts: TeamOptions,
    bus: ZenohBus,
    live: Subscription,
    everything: Subscription,
    needed: set[str],
    monitor: Monitor,
    children: list[Child],
    interrupted: asyncio.Event,
    started: float,
) -> str:
    alive: set[str] = set()
    deadline = started + opts.timeout_s
    display = _Display(opts.progress, monitor)
    start_sent = 0.0
    try:
        while True:
            if interrupted.is_set():
                return "interrupted"
            if time.monotonic() > deadline:
                return "timeout"
            dead = [c.name for c in children if c.proc.returncode is not None]
            if dead:
                return f"process exited early: {', '.join(dead)}"
            while (ev := live.get_nowait()) is not None:
                (alive.add if ev.payload == b"1" else alive.discard)(ev.key)
            waiting = monitor.center is None or monitor.center.state == "waiting"
            if needed <= alive and waiting and time.monotonic() - start_sent > 1.0:
                bus.publish(Keys.CMD, encode(Command(kind="start", issued_by="team")))
                start_sent = time.monotonic()
            s = await everything.get(wait_s=0.1)
            while s is not None:
                monitor.feed(s)
                s = everything.get_nowait()
            display.update()
            if monitor.center is not None and monitor.center.state == "complete":
                return "complete"
            if monitor.start_t is not None and monitor.sim_t - monitor.start_t > opts.max_sim_s:
                return "simulated time limit"
    finally:
        display.close()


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
        t = m.sim_t - (m.start_t or m.sim_t)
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
    from rgx.render import ROBOT_RGB, map_image, save_png

    grid = monitor.global_map or OccupancyGrid.unknown_like(truth)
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
