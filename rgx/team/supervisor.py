"""The supervisor of one local team (:func:`run_team`): launches the router and the
nodes, watches them in one task group, injects the faults, checkpoints, and ends with one
outcome.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import shutil
import signal
import sys
import tempfile
import time
from collections.abc import Coroutine
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final

import numpy as np

from rgx.algo.bounds import observable_mask
from rgx.algo.grid import OccupancyGrid
from rgx.maps import resolve_map, team_start_poses
from rgx.transport.bus import Sample, Subscription, ZenohBus, ZenohConfig
from rgx.transport.maplink import MapLink

if TYPE_CHECKING:
    from rgx.recording.live import RecordSession
    from rgx.transport.secure import SecureSetup
from rgx.protocol import (
    Command,
    Keys,
    MapTiles,
    MapUpdate,
    encode,
)
from rgx.team.display import (
    Display,
)
from rgx.team.launch import (
    Child,
    free_port,
    precompile_kernels,
    process_group_cpu,
    spawn,
    stop_children,
)
from rgx.team.monitor import (
    Monitor,
)
from rgx.team.options import (
    TeamOptions,
)
from rgx.team.results import (
    write_results,
)

log = logging.getLogger("rgx.team")

PUMP_BATCH: Final = 256
"""Samples the supervisor takes in before it lets its other tasks run."""
CHECKPOINT_DUTY: Final = 20.0
"""A checkpoint waits at least this many times the CPU that the last one took."""


def checkpoint_wait_s(every_s: float, took_cpu_s: float) -> float:
    """Real seconds to the next checkpoint, after one that took ``took_cpu_s`` of CPU:
    ``every_s`` (``--checkpoint-s``), or longer, so that checkpoints take at most a
    twentieth of the supervisor's core. On a 200 x 200 m map the picture (16 M pixels)
    took about 3 s of CPU: every 10 s, a third of the supervisor's time, on the cores
    that the team plans on."""
    return max(every_s, CHECKPOINT_DUTY * max(0.0, took_cpu_s))


def _cpu_times() -> tuple[float, float]:
    """CPU seconds (user + system) of this process, and of its finished children."""
    import resource

    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time(), children.ru_utime + children.ru_stime


@dataclass
class TeamReport:
    folder: Path
    metrics: dict[str, object]
    outcome: str


async def run_team(opts: TeamOptions) -> TeamReport:
    """Run the team to completion (or abandonment) and write the results folder."""
    truth, poses = resolve_map(opts.map_name, seed=opts.seed)
    poses = team_start_poses(
        truth, poses, opts.robots, given=opts.starts, robot_radius_m=opts.robot_radius_m
    )
    robots = [f"r{i + 1}" for i in range(opts.robots)]
    for fault in opts.faults:
        if fault.target != "center" and fault.target.removeprefix("client-") not in robots:
            raise ValueError(f"fault {fault}: no such process in a team of {robots}")
    starts = np.asarray(poses, dtype=np.float64)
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
    team = _Team(opts, robots, starts, logs, monitor, work, truth, started, session)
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
        write_results(work, monitor, metrics, truth)
        os.replace(work, final)
    return TeamReport(final, metrics, outcome)


class _Team:
    """The supervisor of one local team: launches, watches, injects faults, checkpoints."""

    def __init__(
        self,
        opts: TeamOptions,
        robots: list[str],
        starts: np.ndarray,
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
        self.starts = starts
        """(robots, 3) start poses, r1 first: the simulator is given them one by one."""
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
        self._node_cpu: dict[tuple[str, int], float] = {}
        """The latest CPU seconds seen of each (node, process) (see :meth:`_sample_cpu`)."""
        self.interrupted = asyncio.Event()
        self.bus: ZenohBus | None = None
        self.maps: MapLink | None = None
        """The maps' tiles, rebuilt for the monitor and the recorder."""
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
        poses = ["--start=" + ",".join(repr(float(v)) for v in p) for p in self.starts]
        launch = [
            ("sim", ["sim", "--map", opts.map_name, *poses,
                     "--speed", str(opts.time_scale), "--speed-mps", str(opts.speed_mps)]),
            ("center", ["center", "--robots", ",".join(self.robots), "--method", opts.method,
                        "--route-search", opts.route_search, "--route-start", opts.route_start,
                        "--assignment", opts.assignment]),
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
        # The kernels compile (on a fresh install) while the router starts and the bus opens.
        compiling = asyncio.create_task(precompile_kernels(self.logs, opts.python))
        try:
            router_args = ["router", "--listen", self.endpoint, *self._identity_config("router")]
            self.children.append(await spawn("router", router_args, self.logs, opts.python))
            self.bus = await ZenohBus.open(
                ZenohConfig(mode="client", connect=(self.endpoint,), config_file=team_config)
            )
            self.maps = MapLink(self.bus, self.monitor.drops, self._take_map)
            live = self.bus.watch_liveliness(Keys.ALIVE_ALL)
            everything = self.bus.subscribe("**", policy="fifo", depth=1 << 14)
            if not await self._precompiled(compiling):
                return "interrupted"
        finally:
            compiling.cancel()  # nothing when it is done; else its process is killed
        for name, args in self._node_args():
            self.args[name] = args
            self.children.append(await spawn(name, args, self.logs, opts.python))
        needed = {
            Keys.alive("sim"),
            Keys.alive("center"),
            *(Keys.alive("client", r) for r in self.robots),
        }
        display = Display(opts.progress, self.monitor)
        try:
            return await self._supervise(live, everything, needed, display)
        finally:
            display.close()

    async def _precompiled(self, compiling: asyncio.Task[None]) -> bool:
        """Wait for :func:`precompile_kernels`, or for an interrupt (then False)."""
        interrupt = asyncio.create_task(self.interrupted.wait())
        try:
            await asyncio.wait((compiling, interrupt), return_when=asyncio.FIRST_COMPLETED)
        finally:
            interrupt.cancel()
        if compiling.done() and not compiling.cancelled() and compiling.exception() is not None:
            error = compiling.exception()
            log.warning("precompiling the kernels could not start (%s); each node compiles "
                        "what it uses", error)  # fmt: skip
        return not self.interrupted.is_set()

    async def _supervise(
        self, live: Subscription, everything: Subscription, needed: set[str], display: Display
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
                self._task(self._sample_cpu(), "cpu")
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

    async def _sample_cpu(self, period_s: float = 2.0) -> None:
        """Each node's CPU time, with whatever it started (its plan worker): its process
        group's, sampled every ``period_s`` (what a process spent after its last sample
        is not counted)."""
        while True:
            self._note_cpu()
            await asyncio.sleep(period_s)

    def _note_cpu(self) -> None:
        nodes = {c.proc.pid: c.name for c in self.children + self.retired}
        for pid, (group, cpu) in process_group_cpu(set(nodes)).items():
            self._node_cpu[(nodes[group], pid)] = cpu

    def node_cpu_s(self) -> dict[str, float]:
        """CPU seconds of each node so far (see :meth:`_sample_cpu`)."""
        out: dict[str, float] = {}
        for (name, _), cpu in self._node_cpu.items():
            out[name] = out.get(name, 0.0) + cpu
        return {k: round(v, 2) for k, v in sorted(out.items())}

    async def _checkpoints(self) -> None:
        wait = self.opts.checkpoint_s
        while True:
            await asyncio.sleep(wait)
            took = time.thread_time()
            self.checkpoint()
            wait = checkpoint_wait_s(self.opts.checkpoint_s, time.thread_time() - took)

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

    async def _pump(self, everything: Subscription, display: Display) -> None:
        """Every sample into the monitor and the recorder; after each batch, the display,
        the faults due on simulated time, and whether the team is done."""
        monitor, maps = self.monitor, self.maps
        assert maps is not None  # made with the bus, before the pump starts
        async for first in everything:
            s: Sample | None = first
            taken = 0
            while s is not None:
                msg = monitor.feed(s)
                if isinstance(msg, MapTiles):
                    update = maps.receive(s.key, msg)
                    if update is not None:
                        self._take_map(s.key, update)
                elif self.recorder is not None:
                    self.recorder.feed_sample(s, msg)
                if s.key == Keys.STATUS:
                    self._status_seen()
                taken += 1
                # A large team's samples can come as fast as they are taken: let the other
                # tasks (the time limit, Ctrl-C, faults) run between batches.
                s = everything.get_nowait() if taken % PUMP_BATCH else None
            monitor.note_explored()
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
            if taken >= PUMP_BATCH:
                await asyncio.sleep(0)  # taking a sample that is queued already never waits

    def _take_map(self, key: str, update: MapUpdate) -> None:
        """A whole map (rebuilt from its tiles) for the monitor and the recorder."""
        self.monitor.take_map(update)
        if self.recorder is not None:
            self.recorder.feed(key, update)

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
        if self.maps is not None:
            await self.maps.aclose()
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
        if outcome != "running":
            self._note_cpu()
        metrics["cpu_s"] = {
            "team": round(now[0] - self._cpu0[0], 3),
            "nodes": round(now[1] - self._cpu0[1], 3),
            "by_node": self.node_cpu_s(),
        }
        metrics.update(
            {
                "outcome": outcome,
                "map": opts.map_name,
                "robots": opts.robots,
                "method": opts.method,
                "route_search": opts.route_search,
                "route_start": opts.route_start,
                "assignment": opts.assignment,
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
            write_results(self.work, self.monitor, self.final_metrics("running"), self.truth)
        except Exception:
            log.exception("checkpoint failed")
