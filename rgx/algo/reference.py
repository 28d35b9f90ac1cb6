"""A planner that is given the whole map: the benchmark's tight yardstick.

Exploration is judged against two limits. The lower bound (:mod:`rgx.algo.bounds`) is
physical and loose in buildings. This one is a plan a team could drive if it knew the map
in advance. It is a good plan, not a bound: a method that senses more along its way can
come close to it, or beat it on a map.

1. *Cover.* Candidate viewpoints lie on a 1 m lattice of the space a robot can reach (as
   :func:`rgx.algo.bounds.observable_mask` scans it). Each candidate sees the observable
   cells its scan reaches. Viewpoints are chosen greedily (most newly seen cells first,
   with lazy re-evaluation) until the chosen scans, with the robots' scans at their
   starts, hold ``coverage_goal`` of the observable cells.
2. *Route.* A minimum-makespan open vehicle routing problem over the chosen viewpoints
   (OR-Tools, the same back end as the RegionGraph's VRP), with distances along the
   traversable cells.

:mod:`rgx.evaluation.reference` drives the routes in the simulator, with the same sensor
and motion as every method, so the robots also see along the way and finish earlier than
the cover alone predicts.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.sparse.csgraph import dijkstra

from rgx.algo.geodesic import geodesic_distance, grid_graph
from rgx.algo.grid import BoolArray, FloatArray, OccupancyGrid
from rgx.algo.routing import RoutingProblem, solve_open_vrp
from rgx.algo.sensor import scan_window
from rgx.algo.traversable import traversable_mask

LATTICE_M = 1.0
"""Spacing of the candidate viewpoints (the observable mask's own lattice)."""
ROUTE_SOLUTIONS = 1000
"""The routing search's budget in solutions (a count, not a time, so that the reference
is the same on any machine). The RegionGraph's 50 gave routes up to 1.9 times longer in
time (grid, 4 robots: 113 s against 60 s with 1000; campus: 176 s against 100 s): a
yardstick must not be that loose. It costs seconds to a minute per map and team size."""


@dataclass(frozen=True, eq=False)
class ReferenceTour:
    """The full-knowledge plan: per robot, the viewpoints it visits in order.

    Attributes:
        routes_xy: per robot, (m, 2) viewpoints in visiting order, world metres.
        viewpoints: how many viewpoints the cover chose.
        covered: share of the observable cells the chosen scans (and the starts') see.
        makespan_m: the longest route's travel, metres.
    """

    routes_xy: tuple[FloatArray, ...]
    viewpoints: int
    covered: float
    makespan_m: float
    routes_cells: tuple[tuple[npt.NDArray[np.intp], ...], ...]
    """Per robot and viewpoint, the observable cells (flat indices) its scan sees."""


def greedy_cover(
    sets: list[npt.NDArray[np.intp]], covered: BoolArray, goal_cells: int
) -> list[int]:
    """Indices of ``sets`` (flat cell indices) chosen greedily, most new cells first,
    until ``covered`` (updated in place) holds ``goal_cells`` cells or nothing adds more.

    Lazy: a set's gain only shrinks as cells get covered, so a stale gain at the top of
    the heap is re-evaluated and pushed back, and a fresh one at the top is the best.
    Ties between first gains go to the lower index; a re-evaluated set that still ties
    with the next one is taken at once.
    """
    heap = [(-int(np.count_nonzero(~covered[s])), i) for i, s in enumerate(sets)]
    heapq.heapify(heap)
    chosen: list[int] = []
    have = int(np.count_nonzero(covered))
    while heap and have < goal_cells:
        neg, i = heapq.heappop(heap)
        gain = int(np.count_nonzero(~covered[sets[i]]))
        if gain == 0:
            continue
        if gain < -neg and heap and -heap[0][0] > gain:
            heapq.heappush(heap, (-gain, i))
            continue
        chosen.append(i)
        covered[sets[i]] = True
        have += gain
    return chosen


def full_knowledge_tour(
    truth: OccupancyGrid,
    starts_xy: npt.ArrayLike,
    observable: BoolArray,
    *,
    sensor_range_m: float,
    robot_radius_m: float,
    coverage_goal: float,
    solution_limit: int = ROUTE_SOLUTIONS,
) -> ReferenceTour:
    """The full-knowledge cover and routes (see the module docstring); deterministic."""
    starts = np.asarray(starts_xy, dtype=np.float64).reshape(-1, 2)
    k = starts.shape[0]
    flat_obs = observable.ravel()
    n_obs = int(np.count_nonzero(flat_obs))
    cols = truth.shape[1]

    def seen(xy: FloatArray) -> npt.NDArray[np.intp]:
        (rs, cs), mask = scan_window(truth, xy, sensor_range_m)
        r, c = np.nonzero(mask)
        cells = (r + rs.start) * cols + (c + cs.start)
        return np.asarray(cells[flat_obs[cells]], dtype=np.intp)

    covered = np.zeros(flat_obs.size, dtype=bool)
    for xy in starts:
        covered[seen(xy)] = True
    trav = traversable_mask(truth, robot_radius_m)
    start_rc = truth.world_to_cell(starts)
    # Candidates and travel keep the robot radius from walls, as the observable mask's
    # lattice does; the start cells join in even when a start stands closer to a wall.
    passable = trav.copy()
    passable[start_rc[:, 0], start_rc[:, 1]] = True
    reach = np.isfinite(geodesic_distance(passable, start_rc))
    step = max(1, round(LATTICE_M / truth.resolution))
    lattice = np.zeros(truth.shape, dtype=bool)
    lattice[::step, ::step] = True
    cand_rc = np.argwhere(lattice & reach)
    cand_xy = truth.cell_to_world(cand_rc)
    sets = [seen(xy) for xy in cand_xy]
    goal = int(np.ceil(coverage_goal * n_obs))
    chosen = greedy_cover(sets, covered, goal)
    vp_rc = cand_rc[chosen]
    vp_xy = cand_xy[chosen]
    m = len(chosen)
    if m == 0:
        empty = tuple(np.zeros((0, 2)) for _ in range(k))
        return ReferenceTour(empty, 0, 1.0, 0.0, tuple(() for _ in range(k)))
    # Travel along the passable cells: one Dijkstra per start and per viewpoint.
    graph = grid_graph(passable)
    src = np.concatenate([start_rc, vp_rc])
    flat_src = src[:, 0] * cols + src[:, 1]
    dist = np.empty((k + m, k + m))
    chunk = max(1, min(64, 20_000_000 // flat_obs.size))  # rows of at most ~160 MB
    for lo in range(0, k + m, chunk):
        d = dijkstra(graph, directed=True, indices=flat_src[lo : lo + chunk])
        dist[lo : lo + chunk] = d[:, flat_src] * truth.resolution
    problem = RoutingProblem(dist[k:, k:], dist[:k, k:], np.zeros(m), 0.0)
    routes = solve_open_vrp(
        problem, objective="makespan", time_limit_s=float("inf"), solution_limit=solution_limit
    )
    return ReferenceTour(
        routes_xy=tuple(vp_xy[list(seq)] for seq in routes.sequences),
        viewpoints=m,
        covered=float(np.count_nonzero(covered)) / max(1, n_obs),
        makespan_m=routes.makespan_m,
        routes_cells=tuple(tuple(sets[chosen[j]] for j in seq) for seq in routes.sequences),
    )
