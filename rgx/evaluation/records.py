"""What one benchmark run produces: its key, its metrics and its curves (plain data).

A :class:`RunRecord` is written to ``runs.json`` (every field) and ``runs.csv`` (the
scalar fields, one row a run); the report reads them back, so a summary can be made again
from a results folder without rerunning anything.
"""

from __future__ import annotations

import statistics
from dataclasses import asdict, dataclass, field, fields
from typing import Any, Literal

from rgx.algo.baselines import PLANNER_METHODS as METHODS
from rgx.algo.baselines import Method

__all__ = [
    "ACTIVITIES",
    "BASELINES",
    "COMPUTE_TIMES",
    "METHODS",
    "ComputeTime",
    "Latency",
    "Method",
    "Outcome",
    "RunRecord",
]

BASELINES: tuple[Method, ...] = ("ctr", "mtsp", "gre")
ComputeTime = Literal["measured", "ignored"]
COMPUTE_TIMES: tuple[ComputeTime, ...] = ("measured", "ignored")
Outcome = Literal["complete", "time cap", "stopped early", "error"]
ACTIVITIES = ("standing", "guiding", "exploring")
"""What a robot does at each moment of a run (see ``RunRecord.robot_s``)."""


@dataclass(frozen=True)
class Latency:
    """Planning latency over a run's plans, milliseconds."""

    count: int
    median_ms: float
    p95_ms: float
    max_ms: float


@dataclass(frozen=True)
class RunRecord:
    """One run: method x map x team size x seed x compute-time mode.

    Times are simulated seconds from the start command; distances metres; areas m2.
    ``aet_s`` is None unless the run succeeded (``outcome == "complete"``): the known share
    of the observable area reached ``coverage_goal`` before ``time_cap_s``.
    """

    method: Method
    map: str
    robots: int
    seed: int
    compute_time: ComputeTime
    outcome: Outcome
    aet_s: float | None
    """Exploration time: first simulated second at which coverage >= coverage_goal."""
    adt_m: float
    """Mean distance driven per robot, at completion (or at the end of the run)."""
    aor: float | None
    """Sum of per-robot explored areas / area of their union, at the same moment."""
    coverage: float
    """Known share of the observable area at the end of the run (0..1)."""
    coverage_goal: float
    observable_m2: float
    lower_bound_s: float
    """No team of this size from these starts can reach coverage 1 sooner (see metrics)."""
    time_cap_s: float
    sim_time_s: float
    wall_time_s: float
    center_plans: int
    client_plans: int
    center_latency: Latency | None
    client_latency: Latency | None
    reason: str = ""
    """Why the run ended as it did (the center's reason, the error, the cap)."""
    curve: list[tuple[float, float]] = field(default_factory=list)
    """(t [s], known share of the observable area), one sample per simulated second."""
    retries: int = 0
    """How many times the run was started again because its worker died under it (the
    run itself is the same: a run is a function of its spec)."""
    robot_s: dict[str, float] = field(default_factory=dict)
    """Robot-seconds (summed over the team) by activity until the run ended: "standing"
    (no navigation goal), "guiding" (driving a center's guide path) and "exploring"
    (driving to a goal of its own planner, or, for the centralized methods, the center's)."""
    plans_by_trigger: dict[str, int] = field(default_factory=dict)
    """How often each kind of replanning trigger fired at the center (see
    :data:`rgx.center.TriggerKind`)."""
    reroutes: int = 0
    """Navigation goals pre-empted by a newer goal before they ended."""
    abandoned_m: float = 0.0
    """Distance driven (all robots) on goals that were pre-empted."""
    frontiers_dropped: dict[str, int] = field(default_factory=dict)
    """Frontiers without a viewpoint in the center's plans, by reason, summed over plans."""
    barren_goals: int = 0
    """Goals reached without showing a cell of their region (no later viewpoint is chosen
    near one; see ``rgx.client.ClientSettings.skip_barren_goals``)."""
    subtasks_cut: int = 0
    """rgx: region subtasks that a newer subtask replaced before the robot reported them
    done."""
    subtask_cost_ratios: list[float] = field(default_factory=list)
    """rgx: for each region subtask the robot worked through (reported done before another
    came), the distance it drove from the subtask's arrival to its end over the cost the
    center predicted for it (``Subtask.expected_workload_m``, travel plus workloads).
    Above 1: the plan underestimated the work."""
    subtasks_sent: int = 0
    """rgx: region subtasks with work that the center sent."""
    assignments: int = 0
    """rgx: the assignments among them (a robot's work on one region across plans,
    ``Subtask.assignment_id``): subtasks sent over assignments is how often a plan handed a
    robot the same work again."""
    assignments_cut: int = 0
    """rgx: assignments that a subtask of another assignment replaced before the robot
    reported the work done."""
    assignment_cost_ratios: list[float] = field(default_factory=list)
    """rgx: for each assignment the robot worked through (reported its last subtask done),
    the distance it drove from the assignment's first subtask to the end over the cost the
    center predicted in that first subtask: predicted against actual over the life of an
    assignment, across the plans that handed the same work out again."""
    dry_s: float = 0.0
    """Robot-seconds (summed over the team) spent driving without showing the team
    anything: judged once a simulated second, a robot that moved and whose map gained
    less new observable area (not yet in the team's union at the previous second) than
    its own footprint (pi x robot radius squared) drove that second dry. Transit through
    known space, a detour into a room already seen through its door, a teammate's area
    driven again: the waste that AOR and the distance alone do not show."""
    reference_s: float | None = None
    """AET of the full-knowledge reference on this map, team and starts (a cover of
    viewpoints and a minimum-makespan route, driven in the same simulator); None when it
    was not built."""

    @property
    def aet_over_reference(self) -> float | None:
        if self.aet_s is None or not self.reference_s:
            return None
        return self.aet_s / self.reference_s

    @property
    def aet_over_lower_bound(self) -> float | None:
        if self.aet_s is None or self.lower_bound_s <= 0:
            return None
        return self.aet_s / self.lower_bound_s

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> RunRecord:
        data = dict(data)
        for name in ("center_latency", "client_latency"):
            if data.get(name) is not None:
                data[name] = Latency(**data[name])
        data["curve"] = [(float(t), float(s)) for t, s in data.get("curve", [])]
        return cls(**data)

    def csv_row(self) -> dict[str, Any]:
        """The scalar fields, flattened (latencies as ``center_median_ms`` etc., robot time
        as ``standing_s`` etc.)."""
        row: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in ("curve", "plans_by_trigger", "frontiers_dropped"):
                continue
            if f.name in ("subtask_cost_ratios", "assignment_cost_ratios"):
                unit = f.name.split("_")[0]
                row[f"{unit}s_finished"] = len(value)
                row[f"{unit}_cost_ratio_median"] = statistics.median(value) if value else None
                continue
            if f.name == "robot_s":
                for activity in ACTIVITIES:
                    row[f"{activity}_s"] = value.get(activity, 0.0)
                continue
            if f.name in ("center_latency", "client_latency"):
                prefix = f.name.split("_")[0]
                for part in ("median_ms", "p95_ms", "max_ms"):
                    row[f"{prefix}_{part}"] = getattr(value, part) if value else None
                continue
            row[f.name] = value
        row["aet_over_lower_bound"] = self.aet_over_lower_bound
        row["aet_over_reference"] = self.aet_over_reference
        return row
