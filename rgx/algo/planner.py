"""The RegionGraph planner: one entry point, :func:`plan`, from a map to robot subtasks."""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import TypedDict, Unpack

import numpy as np
import numpy.typing as npt
from scipy.sparse import csr_array
from scipy.sparse.csgraph import connected_components

from rgx.algo.frontiers import Frontier, cluster_frontiers, detect_frontier_cells
from rgx.algo.geodesic import free_path
from rgx.algo.grid import BoolArray, FloatArray, IntArray, OccupancyGrid
from rgx.algo.kernels import bounding_box, shortest_paths_to_targets
from rgx.algo.partition import partition_with_depth
from rgx.algo.region_graph import (
    ExplorationStats,
    RegionGraph,
    build_region_graph,
    travel_per_area,
)
from rgx.algo.routing import (
    Routes,
    RoutingProblem,
    RoutingSolver,
    build_routing_problem,
    fill_empty_routes,
    greedy_assign,
    make_solver,
    solve_open_vrp,
    switch_penalty,
    unreachable_regions,
)
from rgx.algo.rrg import RRG, RRGParams, RRGUpdate, segments_free
from rgx.algo.settings import PlannerSettings
from rgx.algo.viewpoints import DropReason, Viewpoint, ViewpointSelection, select_viewpoints

STAGES = ("rrg", "frontiers", "viewpoints", "partition", "distances", "graph", "routing", "paths")


def rrg_params(settings: PlannerSettings) -> RRGParams:
    return RRGParams(
        step_m=settings.rrg_step_m,
        connect_radius_m=settings.rrg_connect_radius_m,
        min_spacing_m=settings.rrg_min_spacing_m,
        robot_radius_m=settings.robot_radius_m,
        batch=settings.rrg_batch,
        max_rounds=settings.rrg_max_rounds,
    )


@dataclass(frozen=True, eq=False)
class RobotAssignment:
    """One robot's part of a plan (its subtask).

    Attributes:
        robot: robot index (position in the ``robots_xy`` given to :func:`plan`).
        regions: region indices (into ``Plan.graph.regions``) in visiting order.
        roi: mask of the cells of those regions (the subtask's ROI).
        guide_path_xy: (m, 2) path along the RRG from the robot to the first region's
            viewpoint, world metres; empty when the robot has no region.
        cost_m: route cost (travel + workload), metres.
    """

    robot: int
    regions: tuple[int, ...]
    roi: BoolArray
    guide_path_xy: FloatArray
    cost_m: float


@dataclass(frozen=True, eq=False)
class Plan:
    """A plan and everything that explains it (for tests and pictures).

    ``viewpoint_distance_m[i, j]`` is the RRG travel distance between the viewpoints of
    ``viewpoints.viewpoints[i]`` and ``[j]``; ``robot_distance_m[v, i]`` from robot v to
    viewpoint i. ``labels`` is the partition, by viewpoint position. A plan that gives
    one region per robot (``settings.assigns_greedily``) computes no travel between
    viewpoints: ``viewpoint_distance_m``, ``graph.distance_m`` and the problem's
    region-to-region costs are then NaN off the diagonal.
    """

    robots_xy: FloatArray
    frontiers: tuple[Frontier, ...]
    viewpoints: ViewpointSelection
    labels: npt.NDArray[np.int32]
    graph: RegionGraph
    problem: RoutingProblem
    routes: Routes
    assignments: tuple[RobotAssignment, ...]
    robot_attached: BoolArray
    viewpoint_distance_m: FloatArray
    robot_distance_m: FloatArray
    rrg: RRG
    rrg_update: RRGUpdate
    timings_s: dict[str, float] = field(default_factory=dict)

    @property
    def total_time_s(self) -> float:
        return sum(self.timings_s.values())

    @property
    def complete(self) -> bool:
        """True when there is nothing left to explore: no region survived."""
        return self.graph.size == 0


@dataclass(frozen=True, eq=False)
class PlanBasis:
    """The shared front half of a plan: everything before the assignment.

    :func:`plan` and the baselines in :mod:`rgx.algo.baselines` start from the same basis
    (RRG, frontiers, viewpoints, partition, RRG travel distances, RegionGraph), so that
    only the assignment of regions to robots differs between them.

    ``robot_distance_m`` (k, L) and ``viewpoint_distance_m`` (L, L) are indexed by
    viewpoint (label); ``region_labels[i]`` is the label of region ``graph.regions[i]``.
    ``viewpoint_distance_m`` is NaN off the diagonal in a basis made without the pairs
    (``plan_basis(viewpoint_pairs=False)``, for one region per robot).
    ``timings_s`` holds the front-half stages of :data:`STAGES`.
    """

    robots_xy: FloatArray
    frontiers: tuple[Frontier, ...]
    viewpoints: ViewpointSelection
    labels: npt.NDArray[np.int32]
    graph: RegionGraph
    region_labels: IntArray
    robot_attached: BoolArray
    viewpoint_distance_m: FloatArray
    robot_distance_m: FloatArray
    rrg: RRG
    rrg_update: RRGUpdate
    timings_s: dict[str, float]
    predecessors: npt.NDArray[np.int32]
    """Dijkstra predecessor rows, one per robot (the first ``n_robots`` of ``sources``),
    valid on the shortest paths to the viewpoints."""
    sources: IntArray
    """Node index of each source (robot v: ``sources[v]``; viewpoint l: ``sources[k + l]``)."""
    node_xy: FloatArray
    """World position of every node of the distance graph (RRG nodes, robots, viewpoints)."""
    grid: OccupancyGrid
    """The map the basis was made on."""

    @property
    def n_robots(self) -> int:
        return int(self.robots_xy.shape[0])

    @property
    def region_robot_distance_m(self) -> FloatArray:
        """(k, n) RRG travel distance from each robot to each region's viewpoint."""
        return self.robot_distance_m[:, self.region_labels]

    @property
    def region_viewpoint_distance_m(self) -> FloatArray:
        """(n, n) RRG travel distance between region viewpoints (touching regions not 0)."""
        return self.viewpoint_distance_m[np.ix_(self.region_labels, self.region_labels)]

    def guide_path(self, robot: int, region: int) -> FloatArray:
        """(m, 2) RRG shortest path from ``robot`` to the viewpoint of region ``region``."""
        label = int(self.region_labels[region])
        path = _walk(
            self.predecessors[robot],
            int(self.sources[robot]),
            int(self.sources[self.n_robots + label]),
            self.node_xy,
        )
        return _along_free_cells(self.grid, path)


class Inputs(TypedDict, total=False):
    """The planner seam's optional inputs, shared by :func:`plan`, :func:`plan_basis` and
    the baselines (:mod:`rgx.algo.baselines`); see :func:`plan` for each."""

    settings: PlannerSettings | None
    roi: BoolArray | None
    rrg: RRG | None
    stats: ExplorationStats | None
    avoid_xy: npt.ArrayLike | None


def plan_basis(
    grid: OccupancyGrid,
    robots_xy: npt.ArrayLike,
    *,
    rng: np.random.Generator,
    viewpoint_pairs: bool = True,
    **inputs: Unpack[Inputs],
) -> PlanBasis:
    """The front half of :func:`plan` (same arguments): stages 'rrg' to 'graph'.

    ``viewpoint_pairs=False`` leaves out the travel distances between viewpoints (one
    search per viewpoint, most of the stage 'distances' on a large map): an assignment of
    one region per robot needs only the robots' distances. ``viewpoint_distance_m`` and
    the RegionGraph's ``distance_m`` are then NaN off the diagonal, and no route of more
    than one region can be solved on them (:func:`rgx.algo.routing.solve_open_vrp`
    refuses). Everything else is the same as with the pairs.
    """
    s = inputs.get("settings") or PlannerSettings()
    stats = inputs.get("stats") or ExplorationStats()
    roi, rrg, avoid_xy = inputs.get("roi"), inputs.get("rrg"), inputs.get("avoid_xy")
    robots = np.asarray(robots_xy, dtype=np.float64).reshape(-1, 2)
    if robots.shape[0] == 0:
        raise ValueError("plan() needs at least one robot")
    if roi is not None and roi.shape != grid.shape:
        raise ValueError(f"roi shape {roi.shape} differs from the grid's {grid.shape}")
    timings: dict[str, float] = {}
    clock = time.perf_counter

    t = clock()
    graph_rrg = rrg if rrg is not None else RRG(rrg_params(s))
    update = graph_rrg.update(grid, robots, rng)
    timings["rrg"] = clock() - t

    frontier_cells = detect_frontier_cells(grid, roi)
    avoid = None if avoid_xy is None else np.asarray(avoid_xy, np.float64).reshape(-1, 2)
    timings["frontiers"] = timings["viewpoints"] = 0.0

    def select(graph_rrg: RRG) -> tuple[list[Frontier], ViewpointSelection]:
        return _select(grid, frontier_cells, graph_rrg, rng, s, avoid, robots.shape[0], timings)

    frontiers, selection = select(graph_rrg)
    if _graph_misses_everything(selection) and rrg is not None and roi is None:
        # The plan would declare the exploration complete, but the graph may have missed
        # space (see _graph_misses_everything): grow one afresh first. Only a whole-map
        # plan (the center's) ends the exploration, so only it does this.
        t = clock()
        graph_rrg = RRG(rrg_params(s))
        update = graph_rrg.update(grid, robots, rng)
        timings["rrg"] += clock() - t
        frontiers, selection = select(graph_rrg)

    t = clock()
    vps = selection.viewpoints
    labels, depth_m = partition_with_depth(grid, [frontiers[v.frontier] for v in vps], roi)
    timings["partition"] = clock() - t

    t = clock()
    vp_xy = np.stack([v.xy for v in vps]) if vps else np.zeros((0, 2))
    node_xy = np.vstack([graph_rrg.nodes, robots, vp_xy])
    attached, robot_distance, vp_distance, pred, sources = _distances(
        graph_rrg, grid, robots, vps, node_xy, pairs=viewpoint_pairs
    )
    timings["distances"] = clock() - t

    t = clock()
    region_graph = _region_graph(labels, depth_m, vps, vp_xy, vp_distance, grid, stats, s)
    timings["graph"] = clock() - t

    return PlanBasis(
        robots_xy=robots,
        frontiers=tuple(frontiers),
        viewpoints=selection,
        labels=labels,
        graph=region_graph,
        region_labels=np.array([r.label for r in region_graph.regions], dtype=np.intp),
        robot_attached=attached,
        viewpoint_distance_m=vp_distance,
        robot_distance_m=robot_distance,
        rrg=graph_rrg,
        rrg_update=update,
        timings_s=timings,
        predecessors=pred,
        sources=sources,
        node_xy=node_xy,
        grid=grid,
    )


def _route(
    basis: PlanBasis,
    grid: OccupancyGrid,
    s: PlannerSettings,
    solver: RoutingSolver | None,
    owner: IntArray | None,
    route_hint_xy: Sequence[npt.ArrayLike] | None = None,
) -> tuple[RoutingProblem, Routes]:
    """The routing problem of ``basis`` and its solution, with the costs as the robots
    will drive them (see :func:`plan`)."""
    problem = build_routing_problem(
        basis.graph,
        basis.region_robot_distance_m,
        count_end_workloads=s.count_end_workloads,
        idle_cost_m=s.idle_robot_cost_m,
    )
    if s.objective == "latency":
        # The mean arrival time is taken over the whole map: the known part and the
        # regions' observable part, in workload metres (see RoutingProblem.weight_total).
        graph = basis.graph
        observable = sum(r.observable_m2 for r in graph.regions)
        known = grid.known_area_m2()
        problem = replace(
            problem, weight_total=graph.travel_per_area_m_per_m2 * (known + observable)
        )
    if s.assigns_greedily(basis.n_robots, grid.area_m2):
        return problem, greedy_routes(basis, problem, s)
    solved = problem
    if owner is not None and s.switch_cost_m > 0:
        penalty = switch_penalty(
            basis.labels, basis.region_labels, owner, basis.n_robots, s.switch_cost_m
        )
        solved = replace(problem, start_cost_m=problem.start_cost_m + penalty)
    if s.route_start == "warm" and route_hint_xy is not None:
        hint = match_route_hint(basis, route_hint_xy, s.sensor_range_m)
        solved = replace(solved, hint=hint)
    routes = solve_open_vrp(
        solved,
        objective=s.objective,
        solver=solver
        or make_solver(s.solver, s.route_start, s.solver_stall_solutions, s.route_search),
        time_limit_s=s.solver_time_limit_s,
        solution_limit=s.solver_solution_limit,
    )
    seqs: list[list[int]] = [list(q) for q in routes.sequences]
    filled = s.fill_empty_robots and any(not q for q in seqs)
    if filled:
        seqs = fill_empty_routes(seqs, problem.start_cost_m)
    if filled or solved is not problem:
        # Costs as the robots will drive them: without the switch charge.
        routes = replace(
            routes,
            sequences=tuple(tuple(q) for q in seqs),
            costs_m=tuple(problem.route_cost(v, q) for v, q in enumerate(seqs)),
        )
    return problem, routes


def match_route_hint(
    basis: PlanBasis, route_hint_xy: Sequence[npt.ArrayLike], radius_m: float
) -> tuple[tuple[int, ...], ...]:
    """The last plan's routes (per robot, its regions' viewpoints in order) as routes of
    this plan's regions: each old viewpoint goes to the nearest region viewpoint within
    ``radius_m`` (straight line), the closest pairs first and each region to one old
    viewpoint at most. An old region that is gone (explored, or moved farther) drops out.

    The radius is the sensor range: a viewpoint that close to the old one sees much of
    the same frontier, so it stands for the same work."""
    graph = basis.graph
    xy = np.array([r.viewpoint_xy for r in graph.regions], dtype=np.float64).reshape(-1, 2)
    old = [np.asarray(q, dtype=np.float64).reshape(-1, 2) for q in route_hint_xy]
    old = old[: basis.n_robots]
    points = np.concatenate([np.zeros((0, 2)), *old])
    robot = np.repeat(np.arange(len(old)), [q.shape[0] for q in old])
    place = np.concatenate([np.zeros(0, dtype=np.intp), *(np.arange(q.shape[0]) for q in old)])
    d = np.hypot(points[:, None, 0] - xy[None, :, 0], points[:, None, 1] - xy[None, :, 1])
    i, j = np.nonzero(d <= radius_m)
    order = np.lexsort((j, place[i], robot[i], d[i, j]))  # the closest pairs first
    used_old = np.zeros(points.shape[0], dtype=bool)
    used_region = np.zeros(xy.shape[0], dtype=bool)
    picked: list[list[tuple[int, int]]] = [[] for _ in range(basis.n_robots)]
    for a, b in zip(i[order].tolist(), j[order].tolist(), strict=True):
        if used_old[a] or used_region[b]:
            continue
        used_old[a] = used_region[b] = True
        picked[int(robot[a])].append((int(place[a]), b))
    return tuple(tuple(j for _, j in sorted(q)) for q in picked)


def greedy_routes(basis: PlanBasis, problem: RoutingProblem, s: PlannerSettings) -> Routes:
    """One region per robot by the coordinated greedy utility
    (:func:`rgx.algo.routing.greedy_assign`, with ``s.greedy_distance_weight_m2_per_m`` and
    ``s.greedy_spread_radius_m``), with each route's cost in ``problem``: the GRE
    baseline's assignment, and rgx's with ``assignment="greedy"``. A region's gain is its
    whole unknown area, i.e. the area of the subtask the robot is sent to, not a one-scan
    estimate; robots left over (more robots than reachable regions) get no region."""
    t = time.perf_counter()
    graph = basis.graph
    goals = greedy_assign(
        np.array([r.area_m2 for r in graph.regions], dtype=np.float64),
        basis.region_robot_distance_m,
        np.array([r.viewpoint_xy for r in graph.regions], dtype=np.float64).reshape(-1, 2),
        distance_weight_m2_per_m=s.greedy_distance_weight_m2_per_m,
        spread_radius_m=s.greedy_spread_radius_m,
        cluster=touching_groups(graph) if s.greedy_cluster_share else None,
    )
    seqs = tuple(() if g is None else (g,) for g in goals)
    return Routes(
        sequences=seqs,
        costs_m=tuple(problem.route_cost(v, q) for v, q in enumerate(seqs)),
        unassigned=unreachable_regions(problem),
        solver="greedy",
        objective="sum",
        solve_time_s=time.perf_counter() - t,
    )


def touching_groups(graph: RegionGraph) -> IntArray:
    """Per region of ``graph``, the id of its group: the regions connected through
    touching ones (``RegionGraph.touching``), one body of unknown."""
    if graph.size == 0:
        return np.zeros(0, dtype=np.intp)
    _, ids = connected_components(csr_array(graph.touching), directed=False)
    return np.asarray(ids, dtype=np.intp)


def _region_graph(
    labels: npt.NDArray[np.int32],
    depth_m: FloatArray,
    vps: Sequence[Viewpoint],
    vp_xy: FloatArray,
    vp_distance: FloatArray,
    grid: OccupancyGrid,
    stats: ExplorationStats,
    s: PlannerSettings,
) -> RegionGraph:
    """The RegionGraph of a partition: workloads from the observable part of each region
    (cells within the sensor range of their frontier), at the travel-per-area ratio."""
    ratio = travel_per_area(
        stats, s.travel_per_area_prior_m_per_m2, s.min_explored_area_for_ratio_m2
    )
    return build_region_graph(
        labels,
        np.array([v.frontier for v in vps], dtype=np.intp),
        vp_xy,
        vp_distance,
        grid.cell_area_m2,
        ratio,
        observable=depth_m <= s.sensor_range_m,
    )


def _select(
    grid: OccupancyGrid,
    frontier_cells: BoolArray,
    graph_rrg: RRG,
    rng: np.random.Generator,
    s: PlannerSettings,
    avoid: FloatArray | None,
    n_robots: int,
    timings: dict[str, float],
) -> tuple[list[Frontier], ViewpointSelection]:
    """Frontiers no wider than r and their viewpoints; while there are fewer viewpoints than
    robots (early on, when little is known), the clusters are split finer so that no robot
    is idle. Adds the stages' times to ``timings``."""
    clock = time.perf_counter
    width = s.sensor_range_m
    while True:
        t = clock()
        frontiers = cluster_frontiers(grid, frontier_cells, width, s.min_frontier_cells)
        timings["frontiers"] += clock() - t
        t = clock()
        selection = select_viewpoints(
            grid,
            frontiers,
            graph_rrg,
            rng,
            sensor_range_m=s.sensor_range_m,
            samples=s.viewpoint_samples,
            fov_threshold=s.fov_threshold,
            probe_cells=s.fov_probe_cells,
            avoid_xy=avoid,
            avoid_radius_m=s.barren_radius_m,
            score=s.viewpoint_score,
        )
        timings["viewpoints"] += clock() - t
        enough = len(selection.viewpoints) >= n_robots
        if enough or width / 2 < s.min_split_width_m or len(frontiers) == 0:
            return frontiers, selection
        width /= 2


def _distances(
    graph_rrg: RRG,
    grid: OccupancyGrid,
    robots: FloatArray,
    vps: Sequence[Viewpoint],
    node_xy: FloatArray,
    *,
    pairs: bool = True,
) -> tuple[BoolArray, FloatArray, FloatArray, npt.NDArray[np.int32], IntArray]:
    """Graph distances from each robot to each viewpoint and between viewpoints, with the
    robots that could be attached to the graph, the robots' Dijkstra predecessors and the
    sources (robots, then viewpoints). ``node_xy``: the graph's nodes, the robots and the
    viewpoints, in the order of the search's nodes (``PlanBasis.node_xy``). Without
    ``pairs`` no search starts at a viewpoint, and the distances between viewpoints are
    NaN off the diagonal (each search is on its own, so the robots' are the same)."""
    k, m = robots.shape[0], len(vps)
    robot_links = graph_rrg.connections(robots, grid.free)
    for v, (nodes, _) in enumerate(robot_links):
        if nodes.size == 0:
            # No straight segment out (a robot between clutter): along free cells instead.
            robot_links[v] = graph_rrg.grid_connections(robots[v], grid.free)
    attached = np.array([nodes.size > 0 for nodes, _ in robot_links], dtype=bool)
    extra = robot_links + [(v.links, v.link_lengths_m) for v in vps]
    # Robots only leave their position: no shortest path runs through another robot.
    adjacency = graph_rrg.adjacency(extra, outgoing_only=[True] * k + [False] * m)
    sources = graph_rrg.n_nodes + np.arange(k + m)
    # Only the distances to viewpoints are used, and the paths to them: each search stops
    # when every viewpoint is settled (a client's, near its robot, after a small part of
    # the graph). No path leads to a robot (its links only leave it).
    # The search runs on the nodes renumbered by place (see shortest_paths_to_targets).
    to_viewpoints, pred = shortest_paths_to_targets(
        adjacency.indptr,
        adjacency.indices,
        adjacency.data,
        sources if pairs else sources[:k],
        sources[k:],
        paths_from=k,
        cells_rc=np.maximum(grid.world_to_cell(node_xy), 0),
    )
    robot_distance = to_viewpoints[:k]
    if not pairs:
        unknown = np.full((m, m), np.nan)
        np.fill_diagonal(unknown, 0.0)
        return attached, robot_distance, unknown, pred, sources
    # Shortest paths never pass through a robot's position (so none runs through another
    # robot), but a robot may drive back through where it stands: a robot that joins two
    # parts of the graph otherwise leaves viewpoints on either side "unreachable" from
    # each other, and a route that must link them gets an infinite cost.
    via_robot = (robot_distance[:, :, None] + robot_distance[:, None, :]).min(
        axis=0, initial=np.inf
    )
    vp_distance = np.minimum(to_viewpoints[k:], via_robot)
    return attached, robot_distance, vp_distance, pred, sources


def _graph_misses_everything(selection: ViewpointSelection) -> bool:
    """Whether no frontier got a viewpoint and some were dropped because no good sample
    could be joined to the graph.

    An incremental graph can miss space that pruning cut off or its growth never reached:
    on the cluttered intel_lab and sri_kwing, 9 of 60 baseline runs stopped so at
    98.1-99.0%, where a graph grown afresh on the same map reached 5 regions."""
    return not selection.viewpoints and any(
        reason is DropReason.NOT_CONNECTED for reason in selection.dropped.values()
    )


def assemble_plan(
    basis: PlanBasis,
    problem: RoutingProblem,
    routes: Routes,
    timings_s: dict[str, float],
) -> Plan:
    """The plan of ``routes`` on ``basis``: per robot, its regions' cells (the ROI), the
    guide path to its first region and its cost (``routes.costs_m``); stage 'paths'.

    ``timings_s`` are the stages so far (the basis's plus 'routing').
    """
    t = time.perf_counter()
    masks = label_masks(basis.labels, [basis.region_labels[list(seq)] for seq in routes.sequences])
    assignments = []
    for v, seq in enumerate(routes.sequences):
        path = basis.guide_path(v, seq[0]) if seq else np.zeros((0, 2))
        assignments.append(RobotAssignment(v, seq, masks[v], path, routes.costs_m[v]))
    timings = dict(timings_s)
    timings["paths"] = time.perf_counter() - t
    return Plan(
        robots_xy=basis.robots_xy,
        frontiers=basis.frontiers,
        viewpoints=basis.viewpoints,
        labels=basis.labels,
        graph=basis.graph,
        problem=problem,
        routes=routes,
        assignments=tuple(assignments),
        robot_attached=basis.robot_attached,
        viewpoint_distance_m=basis.viewpoint_distance_m,
        robot_distance_m=basis.robot_distance_m,
        rrg=basis.rrg,
        rrg_update=basis.rrg_update,
        timings_s=timings,
    )


def label_masks(labels: npt.NDArray[np.int32], groups: Sequence[npt.ArrayLike]) -> list[BoolArray]:
    """Per group of labels (no label in two groups), the mask of the cells that carry one
    of them: ``np.isin(labels, group)`` for each, from one lookup in the bounding box of
    the labelled cells (a large map's 16 robots cost one pass, not 16)."""
    out = [np.zeros(labels.shape, dtype=bool) for _ in groups]
    box = bounding_box(labels >= 0)
    if box is None:
        return out
    window = (slice(box[0], box[1]), slice(box[2], box[3]))
    inside = labels[window]
    # Indexed by label; the last entry stands for NO_REGION (-1). Small integers keep the
    # per-group comparisons cheap on a large map.
    kind = np.int8 if len(groups) < 127 else np.int32
    group_of = np.full(int(inside.max()) + 2, -1, dtype=kind)
    for g, members in enumerate(groups):
        members = np.asarray(members, dtype=np.intp)
        group_of[members[(members >= 0) & (members < group_of.size - 1)]] = g
    which = group_of[inside]
    for g, mask in enumerate(out):
        np.equal(which, g, out=mask[window])
    return out


def plan(
    grid: OccupancyGrid,
    robots_xy: npt.ArrayLike,
    *,
    rng: np.random.Generator,
    solver: RoutingSolver | None = None,
    owner: IntArray | None = None,
    route_hint_xy: Sequence[npt.ArrayLike] | None = None,
    **inputs: Unpack[Inputs],
) -> Plan:
    """Plan the exploration of the unknown cells of ``grid`` inside ``roi``.

    Args:
        grid: the (merged) map.
        robots_xy: (k, 2) robot positions, world metres.
        rng: the only source of randomness (RRG growth, viewpoint samples).
        settings: planner parameters (defaults: :class:`PlannerSettings`).
        roi: region of interest mask (None: the whole map).
        rrg: the graph from the previous plan on the same map geometry, to grow
            incrementally; it is updated in place and returned in ``Plan.rrg``.
        stats: distance travelled and area explored so far, for the workload ratio.
        solver: routing back end (default: the one named in ``settings``).
        avoid_xy: (m, 2) viewpoints that showed nothing (world metres): no viewpoint is
            chosen within ``settings.barren_radius_m`` of one.
        owner: each cell's robot (row of ``robots_xy``) in the subtasks being worked on,
            -1 for nobody's: a robot at work pays ``settings.switch_cost_m`` to be given
            a first region that is not mostly its own (see
            :func:`rgx.algo.routing.switch_penalty`).
        route_hint_xy: per robot, the viewpoints of the regions of its route in the last
            plan, in order: with ``settings.route_start == "warm"`` the routing search
            starts from those routes (see :func:`match_route_hint`).
    """
    s = inputs.get("settings") or PlannerSettings()
    k = np.asarray(robots_xy, dtype=np.float64).reshape(-1, 2).shape[0]
    basis = plan_basis(
        grid,
        robots_xy,
        rng=rng,
        viewpoint_pairs=not s.assigns_greedily(k, grid.area_m2),
        **(inputs | {"settings": s}),
    )
    timings = dict(basis.timings_s)

    t = time.perf_counter()
    problem, routes = _route(basis, grid, s, solver, owner, route_hint_xy)
    timings["routing"] = time.perf_counter() - t

    return assemble_plan(basis, problem, routes, timings)


def _walk(pred: npt.NDArray[np.int32], source: int, target: int, coords: FloatArray) -> FloatArray:
    """The shortest path source -> target from a predecessor row, as world points."""
    chain = [target]
    while chain[-1] != source:
        prev = int(pred[chain[-1]])
        if prev < 0:
            raise AssertionError("guide path target is not reachable from its robot")
        chain.append(prev)
    return coords[chain[::-1]]


def _along_free_cells(grid: OccupancyGrid, path: FloatArray) -> FloatArray:
    """``path`` with every hop that is no straight free segment (a robot's link along free
    cells, an RRG bridge) replaced by the free cells of a shortest path between its ends."""
    if path.shape[0] < 2:
        return path
    straight = segments_free(grid, grid.free, path[:-1], path[1:])
    if straight.all():
        return path
    out = [path[:1]]
    for i in np.arange(path.shape[0] - 1):
        if not straight[i]:
            cells = free_path(
                grid.free, grid.world_to_cell(path[i]), grid.world_to_cell(path[i + 1])
            )
            if cells is not None and cells.shape[0] > 2:
                out.append(grid.cell_to_world(cells[1:-1]))
        out.append(path[i + 1 : i + 2])
    return np.vstack(out)
