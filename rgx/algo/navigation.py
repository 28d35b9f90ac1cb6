"""Navigation on a known map: the paths the simulated robots drive.

A path is planned on the robot's *known* map only: over known cells that keep the robot
radius from every known obstacle (or over any known free cell when no such path exists),
with Dijkstra on an 8-connected grid graph restricted to a window around the start and
the goal, and the cell path is shortened into straight segments. A goal off the reachable
known free space moves to the nearest such cell within :data:`GOAL_SNAP_M`.

May import: rgx.algo.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Final, Literal

import numpy as np
import numpy.typing as npt
from scipy import ndimage
from scipy.sparse.csgraph import dijkstra

from rgx.algo.geodesic import grid_graph
from rgx.algo.grid import BoolArray, FloatArray, OccupancyGrid
from rgx.algo.rrg import segments_free
from rgx.algo.traversable import traversable_mask

LabelArray = npt.NDArray[np.integer[Any]]
"""Component labels from :func:`scipy.ndimage.label`."""


GOAL_SNAP_M: Final = 1.0
"""A goal off the reachable known free space moves to the nearest such cell this close [m]."""


_MIN_WINDOW_MARGIN_CELLS: Final = 30
"""Least margin [cells] of the planning window around the start and the goal."""


_SHORTCUT_LOOKAHEAD: Final = 160
"""Cell-path points tried ahead of each waypoint when shortening a path."""


_SHORTCUT_EXACT_TRIES: Final = 16


_CORNER_EPS: Final = 1e-9


class NoPathError(ValueError):
    """Navigation found no path on the robot's known map."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


PlanMask = Literal["clearance", "free"]


@dataclass(frozen=True)
class PlannedPath:
    """A path on a known map, with the numbers that explain it.

    Attributes:
        waypoints: (n, 2) world points [m], the start first; n >= 2.
        length_m: length of the polyline [m].
        snapped_m: how far the goal was moved onto reachable known free space [m].
        mask: ``clearance`` if the path keeps the robot radius from known obstacles,
            ``free`` if it only stays on known free cells.
        window_cells: cells of the last search window (0 when no search was needed).
    """

    waypoints: FloatArray
    length_m: float
    snapped_m: float
    mask: PlanMask
    window_cells: int


def crossed_cells(
    a_rc: tuple[float, float], b_rc: tuple[float, float]
) -> Iterator[tuple[int, int]]:
    """Every cell (row, col) a straight segment crosses, in continuous cell coordinates
    (cell (r, c) spans [r, r + 1) x [c, c + 1)).

    Exact (a grid traversal, not sampling). Where the segment passes through a cell corner
    both cells beside the corner are included, so a path never slips diagonally between
    two cells that touch at a corner. Cells may repeat; both end cells are included.
    """
    ar, ac = a_rc
    br, bc = b_rc
    r, c = math.floor(ar), math.floor(ac)
    er, ec = math.floor(br), math.floor(bc)
    yield r, c
    dr, dc = br - ar, bc - ac
    step_r = 1 if dr > 0 else -1
    step_c = 1 if dc > 0 else -1
    if dr != 0.0:
        t_r = ((r + 1 - ar) if dr > 0 else (ar - r)) / abs(dr)
        d_r = 1.0 / abs(dr)
    else:
        t_r = d_r = math.inf
    if dc != 0.0:
        t_c = ((c + 1 - ac) if dc > 0 else (ac - c)) / abs(dc)
        d_c = 1.0 / abs(dc)
    else:
        t_c = d_c = math.inf
    guard = abs(er - r) + abs(ec - c) + 2
    while (r, c) != (er, ec) and guard > 0:
        guard -= 1
        t = min(t_r, t_c)
        if t > 1.0 + _CORNER_EPS:
            break
        if abs(t_r - t_c) <= _CORNER_EPS:
            yield r + step_r, c
            yield r, c + step_c
            r += step_r
            c += step_c
            t_r += d_r
            t_c += d_c
            guard -= 1
        elif t_r < t_c:
            r += step_r
            t_r += d_r
        else:
            c += step_c
            t_c += d_c
        yield r, c
    yield er, ec


def segment_clear(
    grid: OccupancyGrid, passable: BoolArray, a_xy: Sequence[float], b_xy: Sequence[float]
) -> bool:
    """Whether every cell the segment ``a -> b`` (world metres) crosses is inside the grid
    and ``passable`` (exact; see :func:`crossed_cells`)."""
    ends = grid.world_to_continuous(np.array([a_xy, b_xy], dtype=np.float64))
    rows, cols = passable.shape
    for r, c in crossed_cells((ends[0, 0], ends[0, 1]), (ends[1, 0], ends[1, 1])):
        if not (0 <= r < rows and 0 <= c < cols) or not passable[r, c]:
            return False
    return True


def polyline_length(points: FloatArray) -> float:
    """Length of a polyline (n, 2) [m]."""
    if points.shape[0] < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())


def cell_of(grid: OccupancyGrid, xy: Sequence[float]) -> tuple[int, int] | None:
    """The cell (row, col) holding the world point ``xy``, or None off the grid."""
    rc = grid.world_to_cell(np.asarray(xy, dtype=np.float64))
    if not grid.in_bounds(rc):
        return None
    return int(rc[0]), int(rc[1])


def plan_path(
    known: OccupancyGrid,
    start_xy: Sequence[float],
    goal_xy: Sequence[float],
    robot_radius_m: float,
    *,
    traversable: BoolArray | None = None,
) -> PlannedPath:
    """The simulator's own path from ``start_xy`` to ``goal_xy`` (world metres) on ``known``.

    First over cells that keep ``robot_radius_m`` from known obstacles, then (if the start
    is too close to a wall, or no such path exists) over any known free cell. A goal that
    is off the reachable cells of the mask moves to the nearest reachable cell within
    :data:`GOAL_SNAP_M`. ``traversable`` may pass a precomputed clearance mask.

    Raises:
        NoPathError: no path on either mask.
    """
    start = cell_of(known, start_xy)
    if start is None:
        raise NoPathError("the robot is outside the map")
    masks: list[tuple[PlanMask, BoolArray]] = []
    if robot_radius_m > 0.0:
        trav = traversable if traversable is not None else traversable_mask(known, robot_radius_m)
        masks.append(("clearance", trav))
    masks.append(("free", known.free))
    reason = ""
    for name, mask in masks:
        if not mask[start]:
            reason = "the robot's cell is not known free"
            continue
        labels, _ = ndimage.label(mask)
        target, snapped = _goal_cell(known, labels, labels[start], goal_xy)
        if target is None:
            reason = f"no reachable known free cell within {GOAL_SNAP_M:g} m of the goal"
            continue
        cells, window = _cell_path(mask, start, target)
        # Cell centres, but the exact start and (unless it moved) goal: each lies in its
        # end cell, so the first and last segments stay inside cells the search allowed.
        points = known.cell_to_world(np.array(cells, dtype=np.intp))
        end = np.asarray(goal_xy, dtype=np.float64) if snapped == 0.0 else points[-1].copy()
        if len(cells) == 1:
            points = np.vstack([points, end[None, :]])
        else:
            points[-1] = end
        points[0] = start_xy
        waypoints = _shortcut(known, mask, points)
        return PlannedPath(waypoints, polyline_length(waypoints), snapped, name, window)
    raise NoPathError(reason)


def _goal_cell(
    grid: OccupancyGrid, labels: LabelArray, label: int, goal_xy: Sequence[float]
) -> tuple[tuple[int, int] | None, float]:
    """The goal's cell if it is in component ``label``, else the nearest such cell within
    :data:`GOAL_SNAP_M` (by distance from the goal point to the cell centre)."""
    cell = cell_of(grid, goal_xy)
    if cell is not None and labels[cell] == label:
        return cell, 0.0
    reach = math.ceil(GOAL_SNAP_M / grid.resolution) + 1
    g = grid.world_to_cell(np.asarray(goal_xy, dtype=np.float64))
    rows, cols = labels.shape
    r0, r1 = max(0, int(g[0]) - reach), min(rows, int(g[0]) + reach + 1)
    c0, c1 = max(0, int(g[1]) - reach), min(cols, int(g[1]) + reach + 1)
    if r0 >= r1 or c0 >= c1:
        return None, 0.0
    rr, cc = np.nonzero(labels[r0:r1, c0:c1] == label)
    if rr.size == 0:
        return None, 0.0
    cand = np.stack([rr + r0, cc + c0], axis=1)
    d = np.linalg.norm(grid.cell_to_world(cand) - np.asarray(goal_xy, dtype=np.float64), axis=1)
    best = int(np.argmin(d))
    if d[best] > GOAL_SNAP_M:
        return None, 0.0
    return (int(cand[best, 0]), int(cand[best, 1])), float(d[best])


def _cell_path(
    mask: BoolArray, start: tuple[int, int], target: tuple[int, int]
) -> tuple[list[tuple[int, int]], int]:
    """Shortest 8-connected cell path (no corner cutting) inside ``mask``, start and target
    in one component. Searches a window around both, doubling its margin until it holds a
    path. Returns (cells from start to target, cells in the last window)."""
    if start == target:
        return [start], 0
    rows, cols = mask.shape
    span = max(abs(start[0] - target[0]), abs(start[1] - target[1]))
    margin = max(_MIN_WINDOW_MARGIN_CELLS, span // 4)
    while True:
        r0 = max(0, min(start[0], target[0]) - margin)
        r1 = min(rows, max(start[0], target[0]) + margin + 1)
        c0 = max(0, min(start[1], target[1]) - margin)
        c1 = min(cols, max(start[1], target[1]) + margin + 1)
        width = c1 - c0
        graph = grid_graph(mask[r0:r1, c0:c1])
        s = (start[0] - r0) * width + (start[1] - c0)
        t = (target[0] - r0) * width + (target[1] - c0)
        dist, pred = dijkstra(graph, directed=True, indices=s, return_predecessors=True)
        if math.isfinite(dist[t]):
            flat = [t]
            while flat[-1] != s:
                flat.append(int(pred[flat[-1]]))
            flat.reverse()
            cells = [(r0 + i // width, c0 + i % width) for i in flat]
            return cells, (r1 - r0) * width
        if r0 == 0 and c0 == 0 and r1 == rows and c1 == cols:
            # Cannot happen for cells of one 4-connected component; be explicit anyway.
            raise NoPathError("no path between cells of one component")
        margin *= 2


def _shortcut(grid: OccupancyGrid, mask: BoolArray, points: FloatArray) -> FloatArray:
    """Greedy line-of-sight shortening: from each kept point jump to the farthest point
    (at most :data:`_SHORTCUT_LOOKAHEAD` ahead) whose segment is clear in ``mask``.

    Consecutive points of a grid path are always joinable, so the result is a valid path.
    """
    n = points.shape[0]
    keep = [0]
    i = 0
    while i < n - 1:
        js = np.arange(i + 1, min(n, i + 1 + _SHORTCUT_LOOKAHEAD))
        ok = segments_free(grid, mask, np.repeat(points[i : i + 1], js.size, axis=0), points[js])
        chosen = i + 1
        for tries, j in enumerate(js[ok][::-1]):
            if j == i + 1 or tries >= _SHORTCUT_EXACT_TRIES:
                break
            if segment_clear(grid, mask, points[i], points[j]):
                chosen = int(j)
                break
        keep.append(chosen)
        i = chosen
    return np.asarray(points[keep], dtype=np.float64)


def path_clear(grid: OccupancyGrid, mask: BoolArray, points: FloatArray) -> bool:
    """Whether the polyline ``points`` (at least two) stays on ``mask`` cells throughout."""
    if points.shape[0] < 2:
        return False
    if not segments_free(grid, mask, points[:-1], points[1:]).all():
        return False
    return all(segment_clear(grid, mask, points[k], points[k + 1]) for k in range(len(points) - 1))
