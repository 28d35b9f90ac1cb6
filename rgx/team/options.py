"""What a team run is asked to do: :class:`TeamOptions`, and the faults to inject
(:class:`Fault`, ``kill:client-r2@60``, ``stop:...@T+D``, ``restart:...@T+D``).
"""

from __future__ import annotations

import logging
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from rgx.algo.baselines import Method
from rgx.algo.settings import Assignment, RouteSearch, RouteStart

log = logging.getLogger("rgx.team")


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
    starts: tuple[tuple[float, float, float], ...] = ()
    """Given start poses of r1, r2, ...; empty: the map's start area (robots beyond the
    given ones start near the first, see :func:`rgx.maps.team_start_poses`)."""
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
    route_search: RouteSearch = "compiled"
    """rgx's center: how its routing search improves the first solution (``rgx center
    --route-search``; the baselines keep theirs)."""
    route_start: RouteStart = "parallel"
    """rgx's center: where its routing search starts (``rgx center --route-start``)."""
    assignment: Assignment = "auto"
    """rgx's center: routes of regions, one region per robot, or auto (greedy from 8
    robots in a plan; ``rgx center --assignment``; the baselines always route)."""
    faults: tuple[Fault, ...] = ()
    checkpoint_s: float = 10.0
    """Real seconds between two checkpoints of the results, at least: a checkpoint also
    waits 20 times the CPU that the last one took (a large map's picture takes seconds),
    so that it never takes more than a twentieth of the supervisor's core."""
    secure: bool = False
    """Run on TLS with client certificates, passwords and the router's access rules
    (throwaway credentials, see :mod:`rgx.transport.secure`); deleted at the end."""
    record: Path | None = None
    """Write the run as an MCAP file here (see :mod:`rgx.recording`); must not exist. A file
    directly in the results folder (``out/run.mcap``) is written with the results."""
    live: tuple[str, int] | None = None
    """Serve the run live over the Foxglove WebSocket protocol on (host, port)."""
