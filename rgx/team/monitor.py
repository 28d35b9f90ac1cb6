"""What the team process observes on the bus: :class:`Monitor`, pure bookkeeping fed
samples (positions, states, maps, the explored share, the center's plans).
"""

from __future__ import annotations

import logging
import math
import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np

from rgx.algo.grid import UNKNOWN, OccupancyGrid, merge_grids
from rgx.protocol import (
    GLOBAL,
    CenterStatus,
    Clock,
    DropCounter,
    Keys,
    MapUpdate,
    Message,
    Pose,
    Progress,
)
from rgx.transport.bus import Sample

log = logging.getLogger("rgx.team")


COVERAGE_MARKS = (0.9, 0.95, 0.99)
"""Shares of the observable area whose first times the metrics report."""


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
    first_motion_real_s: float | None = None
    """Real seconds from the team's start until the robot first moved."""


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
    exploring_real_s: float | None = None
    """Wall seconds from the launch until the center first reported exploring (the start:
    every node up, the start command taken)."""
    clock: Callable[[], float] = time.monotonic
    """The wall clock that ``started_real`` and the real times are read on."""
    drops: DropCounter = field(default_factory=lambda: DropCounter(log))
    events: list[dict[str, object]] = field(default_factory=list)
    """Faults injected and what the team noticed (real and simulated times)."""

    def __post_init__(self) -> None:
        self.tracks = {r: RobotTrack() for r in self.robots}
        self.observable_cells = int(self.observable.sum())
        self._known: dict[str, np.ndarray] = {}
        """The known cells of each map taken (the merged map and the robots' own)."""
        self._knowers = np.zeros(self.truth.shape, dtype=np.int16)
        """Per cell, how many of those maps know it (carried along by :meth:`take_map`)."""
        self._union_observable = 0
        """Observable cells that some map knows: the count of :meth:`team_known`'s."""
        self._maps_t: float | None = None
        """The latest time of the maps taken since :meth:`note_explored` (None: none)."""

    def feed(self, s: Sample) -> Message | None:
        """Take in one sample; the message it decoded to, if it decoded one."""
        kind = key_kind(s.key)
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
        return msg

    def _status(self, msg: CenterStatus | None) -> None:
        if msg is None:
            return
        prev = self.center
        if msg.plans > 0 and (prev is None or msg.plans > prev.plans):
            self.center_plan_ms.append(msg.last_plan_ms)
        if msg.state == "exploring" and self.start_t is None:
            self.start_t = msg.t
            self.exploring_real_s = self.clock() - self.started_real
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
        if msg.odometry_m > 0 and tr.first_motion_real_s is None:
            tr.first_motion_real_s = self.clock() - self.started_real
            if self.first_motion_real_s is None:
                self.first_motion_real_s = tr.first_motion_real_s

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

    def take_map(self, msg: MapUpdate) -> None:
        """A whole map, rebuilt from the tiles that :meth:`feed` decoded (by the caller's
        :class:`~rgx.transport.maplink.MapLink`)."""
        grid = msg.grid.to_grid()
        if not grid.same_geometry(self.truth):
            return
        if msg.source == GLOBAL:
            self.global_map = grid
        elif msg.source in self.tracks:
            self.tracks[msg.source].local_map = grid
        else:
            return
        self._count_known(msg.source, grid.data != UNKNOWN)
        self._maps_t = max(self._maps_t, msg.t) if self._maps_t is not None else msg.t

    def note_explored(self) -> None:
        """Add the explored share of the maps taken since the last call to the curve (once
        per batch of samples: with a large team on a large map, merging every map after
        each one would take longer than the maps take to come)."""
        if self._maps_t is None:
            return
        t, self._maps_t = self._maps_t, None
        cells = self._union_observable
        share = cells / max(1, self.observable_cells)
        if not self.explored or share > self.explored[-1][2]:
            self.explored.append((t, cells * self.truth.cell_area_m2, share))

    def _count_known(self, source: str, known: np.ndarray) -> None:
        """Take ``known``, the cells that ``source``'s map now knows, into the counts.

        Only the cells whose state changed are counted again (a map gains a few
        thousand cells a message): the union of every map, made after each batch of
        messages, was a quarter of the supervisor's time with 16 robots on a 4 M-cell
        map. A cell that a map forgets (a restarted node's new map) is taken out."""
        old = self._known.get(source)
        self._known[source] = known
        changed = np.flatnonzero(known if old is None else known != old)
        if changed.size == 0:
            return
        flat = self._knowers.reshape(-1)
        gained = known.reshape(-1)[changed]
        before = flat[changed]
        after = before + np.where(gained, 1, -1).astype(np.int16)
        flat[changed] = after
        seen = self.observable.reshape(-1)[changed]
        self._union_observable += int(np.count_nonzero(seen & (before == 0) & (after > 0)))
        self._union_observable -= int(np.count_nonzero(seen & (before > 0) & (after == 0)))

    def team_known(self) -> np.ndarray:
        """Cells known in the merged map or in any robot's own map (there may be no
        center)."""
        masks = list(self._known.values())
        if not masks:
            return np.zeros(self.truth.shape, dtype=np.bool_)
        return np.logical_or.reduce(masks) if len(masks) > 1 else masks[0].copy()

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
            "first_motion_by_robot_s": {r: tr.first_motion_real_s for r, tr in self.tracks.items()},
            "exploring_after_s": self.exploring_real_s,
            "first_motion_after_start_by_robot_s": {
                r: _since(tr.first_motion_real_s, self.exploring_real_s)
                for r, tr in self.tracks.items()
            },
            "time_to_coverage_s": {
                f"{share:.2f}": self.time_to_share(share) for share in COVERAGE_MARKS
            },
            "explored_over_time": [
                {"t_s": t - (self.start_t or 0.0), "area_m2": a, "share": s}
                for t, a, s in self.explored
            ],
            "messages": {k: asdict(v) for k, v in sorted(self.keys.items())},
            "sim_time_s": self.sim_t,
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


def key_kind(key: str) -> str:
    parts = key.split("/")
    if parts[0] == "nav" and len(parts) > 1:
        return f"nav/{parts[1]}"
    if parts[0] == "maps" and len(parts) > 1 and parts[1] == GLOBAL:
        return "maps/global"
    return parts[0]


def _since(t: float | None, start: float | None) -> float | None:
    """Wall seconds from the start to ``t`` (None when either is unknown)."""
    return None if t is None or start is None else round(t - start, 3)
