"""Planner parameters: one validated, immutable settings object with units in the names."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

Objective = Literal["makespan", "sum", "latency"]
SolverName = Literal["ortools", "held-karp"]
RouteStart = Literal["parallel", "cheaper", "warm"]
"""How the OR-Tools routing search starts (see :class:`rgx.algo.routing.OrToolsSolver`)."""
Assignment = Literal["routes", "greedy", "auto"]
"""How a plan gives robots regions (see ``PlannerSettings.assignment``)."""
RouteSearch = Literal["guided", "descent", "compiled"]
"""How the OR-Tools routing search improves its first solution (see
:class:`rgx.algo.routing.OrToolsSolver`)."""


class SettingsError(ValueError):
    """A planner parameter is out of range."""


@dataclass(frozen=True)
class PlannerSettings:
    """Every parameter of the RegionGraph planner (and of the baselines that share it).

    Distances are metres, times seconds, areas square metres; counts are plain integers.
    """

    sensor_range_m: float = 6.0
    """Range sensor radius r; frontier clusters are no wider than this."""
    robot_radius_m: float = 0.3
    """Clearance every RRG node and edge keeps from occupied cells."""
    min_frontier_cells: int = 4
    """Frontier clusters with fewer cells are ignored (sensor noise, slivers)."""
    min_split_width_m: float = 1.5
    """With fewer viewpoints than robots, frontier clusters are halved in width (r/2,
    r/4, ...) down to this width, so that every robot can get a region."""
    viewpoint_samples: int = 30
    """N: random candidate viewpoints drawn within r of each frontier cluster."""
    fov_threshold: float = 0.2
    """t_fov: least share of a frontier's cells a viewpoint must see (0..1, exclusive)."""
    viewpoint_score: Literal["fov", "gain"] = "fov"
    """How a frontier's viewpoint is chosen among the candidates that see more than t_fov
    of it: 'fov', the one that sees most of the frontier; 'gain', the one that would see
    the most unknown area (through unknown as if free). The closer one wins a tie.
    Left at 'fov' for every method: on tuning seeds 0-4 of 10 maps (AET paired against
    'fov', 2 / 4 robots) 'gain' gave rgx 0.970 / 0.981 and the baselines 0.94-0.96 /
    0.99-1.00, so it helps them as much; and with 1 robot on the cluttered intel_lab
    (seed 1) rgx needed 896 s instead of 611 s: among clutter a scan through unknown as if
    free overrates every spot."""
    fov_probe_cells: int = 16
    """Frontier cells sampled (evenly) per cluster to estimate FOV(p, f)."""
    barren_radius_m: float = 1.0
    """No viewpoint within this distance of one that a robot reached without seeing a cell
    of its region: from so near, clutter hides the same space again (1 m is a little over
    three robot radii, well under the 6 m sensor range)."""
    rrg_step_m: float = 1.5
    """RRG steering distance: how far a new node goes from its nearest node."""
    rrg_connect_radius_m: float = 3.0
    """RRG nodes closer than this are joined when the segment is collision free."""
    rrg_min_spacing_m: float = 0.75
    """A new RRG node must be at least this far from every existing node."""
    rrg_batch: int = 64
    """Random samples drawn per RRG growth round."""
    rrg_max_rounds: int = 200
    """Upper bound on growth rounds per map update."""
    travel_per_area_prior_m_per_m2: float = 1.0 / 12.0
    """Workload ratio used until the team has explored enough to measure it (metres of
    travel per square metre explored; 1 / (2 r) sweeps a band as wide as the sensor)."""
    min_explored_area_for_ratio_m2: float = 50.0
    """Below this explored area the prior ratio is used instead of the measured one."""
    count_end_workloads: bool = True
    """Charge w/2 on a route's first and last arcs so that a route's cost is its travel
    plus the whole workload of its regions. False gives DESIGN.md's literal d* costs,
    where the two end regions of a route count half."""
    idle_robot_cost_m: float = 30.0
    """Objective charge for each robot the plan leaves without a region (metres), so that
    among plans with the same makespan the one that keeps robots busy wins. 0 disables."""
    fill_empty_robots: bool = True
    """After routing, a robot the solution leaves empty takes the nearest region that is no
    other robot's next goal (:func:`rgx.algo.routing.fill_empty_routes`)."""
    switch_cost_m: float = 0.0
    """rgx: what changing a working robot's target costs in the center's routing (metres
    on its first arc, see :func:`rgx.algo.routing.switch_penalty`); 0: nothing."""
    objective: Objective = "makespan"
    """'makespan': minimise the longest route (then the total); 'sum': the total;
    'latency': the total plus the mean time at which the map's area becomes known (the
    regions' arrival times weighted by their workloads, over the whole map's; see
    :func:`rgx.algo.routing.latency_cost`): the large regions first, the more so the more
    of the map is unknown. For missions that want a map soon. On tuning seeds 0-1 of 10
    maps, against the makespan (rgx, every plan, paired): AET 0.996 at 2 robots and
    0.997 at 4, half the building known 5% sooner at both; with the makespan in place of
    the total, AET 1.042 and 1.030."""
    assignment: Assignment = "routes"
    """How the plan gives robots regions: "routes", the RegionGraph's open VRP (a sequence
    of regions per robot, by ``objective``); "greedy", one region per robot by the GRE
    baseline's coordinated greedy utility (:func:`rgx.algo.routing.greedy_assign`: the
    region's whole unknown area less ``greedy_distance_weight_m2_per_m`` per metre of
    travel, spread by ``greedy_spread_radius_m``), which the robot's client then explores
    locally; "auto", "greedy" for a plan of at least ``greedy_from_robots`` robots or on a
    map of at least ``greedy_from_area_m2_per_robot`` per robot, and "routes" otherwise.
    rgx's center sets it (``CenterSettings.assignment``); a client's one-robot plan keeps
    "routes"."""
    greedy_from_robots: int = 8
    """With ``assignment="auto"``: the number of robots in a plan from which it assigns
    greedily (see ``CenterSettings.assignment`` for the measurements behind it)."""
    greedy_from_area_m2_per_robot: float | None = 3600.0
    """With ``assignment="auto"``: the map's area per robot of the plan (the whole grid,
    square metres) from which it assigns greedily whatever the team's size; None: the
    team's size alone decides. See ``CenterSettings.assignment`` for why and for the
    measurements behind it."""
    solver: SolverName = "ortools"
    """Routing back end (see rgx.algo.routing.SOLVERS): "ortools", or "held-karp" (exact
    for one robot and up to 13 regions, a client's local route; OR-Tools otherwise). Left
    at "ortools": with held-karp one rgx run (campus, 2 robots) took 0.79 of the CPU time
    and simulated 281 s instead of 261 s; being another search, it changed 23 of 40
    tuning runs, rgx AET 1.022 at 2 robots and 1.025 at 4 (95% intervals 0.995-1.050 and
    0.986-1.066): faster, and no better."""
    route_start: RouteStart = "parallel"
    """How the OR-Tools routing search starts (:class:`rgx.algo.routing.OrToolsSolver`):
    "parallel", from parallel cheapest insertion; "cheaper", from the cheaper of that and
    local cheapest cost insertion, which spreads a large team's regions over its robots;
    "warm", from the last plan's routes carried over to this plan's regions, the regions
    left inserted where they cost least (:func:`rgx.algo.planner.match_route_hint`,
    :func:`rgx.algo.routing.complete_routes`; "parallel" when there is no last plan).
    rgx's center sets it (``CenterSettings.route_start``); the baselines keep "parallel"."""
    route_search: RouteSearch = "guided"
    """How the OR-Tools routing search improves its first solution
    (:class:`rgx.algo.routing.OrToolsSolver`): "guided", guided local search, which
    escapes local optima until a limit ends it; "descent", greedy descent, which ends at
    the first local optimum; "compiled", rgx's own compiled descent on the same objective
    from two first solutions (:mod:`rgx.algo.descent`; milliseconds where OR-Tools'
    descent takes seconds on a 16-robot plan; it ends at its local optimum, without a
    clock).
    rgx's center sets it (``CenterSettings.route_search``); the baselines keep "guided"."""
    solver_time_limit_s: float = 0.05
    """Wall-clock budget of the routing solver per plan. ``math.inf`` (only together with
    ``solver_solution_limit``): no wall-clock limit at all, so that the plan is a pure
    function of its inputs on any machine and under any load (the benchmark's "ignored"
    mode)."""
    solver_solution_limit: int | None = None
    """Stop the OR-Tools search after this many solutions (reproducible tests); None = time."""
    solver_stall_solutions: int | None = None
    """rgx: also stop the OR-Tools search once this many solutions in a row found no better
    one (:class:`rgx.algo.routing.OrToolsSolver`): a budget that follows the problem, not
    the clock. None: no such stop. The baselines do not use it."""
    greedy_distance_weight_m2_per_m: float = 12.0
    """GRE baseline (:func:`rgx.algo.baselines.plan_greedy`): beta in the utility
    U(robot, p) = gain(p) - beta * travel(robot, p), square metres of gain per metre of
    travel. The default is the sensor diameter 2 r (r = 6 m): a moving robot sweeps a band
    2 r wide, so one metre of travel is worth about 2 r square metres of newly seen area
    (the same figure as the workload prior 1 / (2 r)). It does not follow sensor_range_m."""
    greedy_spread_radius_m: float = 6.0
    """GRE baseline: once a viewpoint is assigned, the gain of every viewpoint within this
    (Euclidean) distance of it is scaled by distance / radius, so robots spread out.
    Default: the sensor range r (what one scan from there would also see)."""
    greedy_cluster_share: bool = False
    """One region per robot (``assignment``): a region's gain also counts its share of the
    unknown it touches (the connected group of touching regions it belongs to, over one
    more than the robots already sent into that group; see
    :func:`rgx.algo.routing.greedy_assign`). A region's own area says nothing of a hall
    cut into many regions, or of a speck: late in a run robots far from all that is left
    otherwise take the nearest speck. While the unknown is one group (early in a run)
    the plan is the one without it. Off: see the README ("Routes, or one region per
    robot") for what it was measured to do; ``bench/variants.py --variant cshare``
    turns it on for rgx's plans only."""

    def assigns_greedily(self, n_robots: int, map_area_m2: float) -> bool:
        """Whether a plan of ``n_robots`` robots on a map (grid) of ``map_area_m2`` gives
        each robot one region greedily (see ``assignment``)."""
        if self.assignment == "auto":
            per_robot = self.greedy_from_area_m2_per_robot
            return n_robots >= self.greedy_from_robots or (
                per_robot is not None and n_robots > 0 and map_area_m2 >= per_robot * n_robots
            )
        return self.assignment == "greedy"

    def __post_init__(self) -> None:
        positive = (
            "sensor_range_m",
            "rrg_step_m",
            "rrg_connect_radius_m",
            "rrg_min_spacing_m",
            "travel_per_area_prior_m_per_m2",
            "min_split_width_m",
            "greedy_distance_weight_m2_per_m",
            "greedy_spread_radius_m",
            "barren_radius_m",
        )
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise SettingsError(f"{name} must be a positive finite number, got {value!r}")
        limit = self.solver_time_limit_s
        if not (isinstance(limit, int | float) and limit > 0 and not math.isnan(limit)):
            raise SettingsError(f"solver_time_limit_s must be a positive number, got {limit!r}")
        stall = self.solver_stall_solutions
        if stall is not None and (not isinstance(stall, int) or stall < 1):
            raise SettingsError(f"solver_stall_solutions must be >= 1 or None, got {stall!r}")
        if math.isinf(limit) and self.solver_solution_limit is None and stall is None:
            raise SettingsError(
                "solver_time_limit_s may be infinite only with a solver_solution_limit "
                "or solver_stall_solutions"
            )
        if not (math.isfinite(self.idle_robot_cost_m) and self.idle_robot_cost_m >= 0):
            raise SettingsError(f"idle_robot_cost_m must be >= 0, got {self.idle_robot_cost_m!r}")
        if not (math.isfinite(self.robot_radius_m) and self.robot_radius_m >= 0):
            raise SettingsError(f"robot_radius_m must be >= 0, got {self.robot_radius_m!r}")
        if not 0.0 < self.fov_threshold < 1.0:
            raise SettingsError(f"fov_threshold must be in (0, 1), got {self.fov_threshold!r}")
        if self.min_explored_area_for_ratio_m2 < 0:
            raise SettingsError("min_explored_area_for_ratio_m2 must be >= 0")
        for name in ("min_frontier_cells", "viewpoint_samples", "fov_probe_cells", "rrg_batch"):
            if getattr(self, name) < 1:
                raise SettingsError(f"{name} must be >= 1, got {getattr(self, name)!r}")
        if self.rrg_max_rounds < 0:
            raise SettingsError("rrg_max_rounds must be >= 0")
        if self.rrg_connect_radius_m < self.rrg_step_m:
            raise SettingsError("rrg_connect_radius_m must be >= rrg_step_m")
        if self.objective not in ("makespan", "sum", "latency"):
            raise SettingsError(
                f"objective must be 'makespan', 'sum' or 'latency', got {self.objective!r}"
            )
        if self.viewpoint_score not in ("fov", "gain"):
            raise SettingsError(
                f"viewpoint_score must be 'fov' or 'gain', got {self.viewpoint_score!r}"
            )
        if self.route_start not in ("parallel", "cheaper", "warm"):
            raise SettingsError(
                f"route_start must be 'parallel', 'cheaper' or 'warm', got {self.route_start!r}"
            )
        if self.assignment not in ("routes", "greedy", "auto"):
            raise SettingsError(
                f"assignment must be 'routes', 'greedy' or 'auto', got {self.assignment!r}"
            )
        per_robot = self.greedy_from_area_m2_per_robot
        if per_robot is not None and not (math.isfinite(per_robot) and per_robot > 0):
            raise SettingsError(
                "greedy_from_area_m2_per_robot must be a positive number or None, "
                f"got {per_robot!r}"
            )
        if self.greedy_from_robots < 1:
            raise SettingsError(f"greedy_from_robots must be >= 1, got {self.greedy_from_robots}")
        if self.route_search not in ("guided", "descent", "compiled"):
            raise SettingsError(
                f"route_search must be 'guided', 'descent' or 'compiled', got {self.route_search!r}"
            )
        if self.solver not in ("ortools", "held-karp"):
            raise SettingsError(f"solver must be 'ortools' or 'held-karp', got {self.solver!r}")
        if self.solver_solution_limit is not None and self.solver_solution_limit < 1:
            raise SettingsError("solver_solution_limit must be >= 1 or None")
