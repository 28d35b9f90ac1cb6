"""Viewpoint sampling: one place per frontier cluster from which a robot sees it.

For each frontier f, up to N candidate points are drawn at random among the traversable
cells within the sensor radius r of f's centroid (so every candidate is accessible: free
and clear of obstacles by the robot radius). A candidate's field-of-view score FOV(p, f)
is the share of f's probe cells that lie within r of p and in its line of sight (rays
cross known free cells only). Candidates with FOV > t_fov that can be joined to the RRG
compete; the highest FOV wins (the closer one on a tie) and becomes f's viewpoint, joined
to the RRG by its collision-free links. Viewpoints are not stored in the RRG itself (the
planner adds them to each plan's graph), so repeated plans do not grow it without bound.
A frontier without a viewpoint is dropped, with the reason recorded.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numpy as np

from rgx.algo.frontiers import Frontier
from rgx.algo.grid import BoolArray, FloatArray, IntArray, OccupancyGrid
from rgx.algo.rrg import RRG


class DropReason(Enum):
    NO_ACCESSIBLE_SAMPLE = "no accessible cell within the sensor radius"
    LOW_FOV = "no sample sees more than t_fov of the frontier"
    NOT_CONNECTED = "no good sample can be joined to the RRG"


@dataclass(frozen=True, eq=False)
class Viewpoint:
    """The chosen viewpoint of one frontier.

    Attributes:
        frontier: index of the frontier (into the clustered frontier list).
        xy: position, world metres.
        fov: FOV(p, f), share of the frontier's probe cells seen (0..1).
        links: RRG nodes the viewpoint is joined to by collision-free segments.
        link_lengths_m: the lengths of those segments, metres.
        candidates: how many candidates were scored for this frontier.
    """

    frontier: int
    xy: FloatArray
    fov: float
    links: IntArray
    link_lengths_m: FloatArray
    candidates: int


@dataclass(frozen=True, eq=False)
class ViewpointSelection:
    viewpoints: tuple[Viewpoint, ...]
    dropped: dict[int, DropReason]
    candidate_xy: FloatArray
    """Every scored candidate (world metres), for pictures."""


def _probe_cells(frontier: Frontier, count: int) -> IntArray:
    n = frontier.size
    if n <= count:
        return frontier.cells
    return frontier.cells[np.linspace(0, n - 1, count).round().astype(np.intp)]


def line_of_sight(
    grid: OccupancyGrid, transparent: BoolArray, a_xy: FloatArray, b_cells: IntArray
) -> BoolArray:
    """For pairs (a[i] in world metres, b[i] a cell), whether the ray a -> b crosses only
    ``transparent`` cells (the target cell itself excluded). Sampled every half cell."""
    a = np.asarray(a_xy, dtype=np.float64).reshape(-1, 2)
    if a.shape[0] == 0:
        return np.zeros(0, dtype=bool)
    flat, inside = grid.segment_cells(a, grid.cell_to_world(b_cells))
    target = b_cells[:, 0] * grid.shape[1] + b_cells[:, 1]
    clear = (inside & transparent.ravel()[flat]) | (flat == target[:, None])
    return np.asarray(clear.all(axis=1))


def fov_scores(
    grid: OccupancyGrid, points_xy: FloatArray, probes: IntArray, sensor_range_m: float
) -> FloatArray:
    """FOV(p, f) for each point: the share of ``probes`` cells within range and in sight."""
    pts = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
    m, q = pts.shape[0], probes.shape[0]
    if m == 0 or q == 0:
        return np.zeros(m)
    a = np.repeat(pts, q, axis=0)
    b = np.tile(probes, (m, 1))
    in_range = np.linalg.norm(grid.cell_to_world(b) - a, axis=1) <= sensor_range_m
    seen = np.zeros(m * q, dtype=bool)
    if in_range.any():
        seen[in_range] = line_of_sight(grid, grid.free, a[in_range], b[in_range])
    return np.asarray(seen.reshape(m, q).mean(axis=1), dtype=np.float64)


def select_viewpoints(
    grid: OccupancyGrid,
    frontiers: list[Frontier],
    rrg: RRG,
    rng: np.random.Generator,
    *,
    sensor_range_m: float,
    samples: int,
    fov_threshold: float,
    probe_cells: int,
) -> ViewpointSelection:
    """Choose a viewpoint per frontier (``rrg`` is read, not changed)."""
    assert rrg.traversable is not None, "update() the RRG with this grid first"
    trav = rrg.traversable
    res = grid.resolution
    r_cells = math.ceil(sensor_range_m / res)
    rows, cols = grid.shape
    viewpoints: list[Viewpoint] = []
    dropped: dict[int, DropReason] = {}
    all_candidates: list[FloatArray] = []
    for f in frontiers:
        c = grid.world_to_cell(f.centroid_xy)
        r0, r1 = max(0, c[0] - r_cells), min(rows, c[0] + r_cells + 1)
        c0, c1 = max(0, c[1] - r_cells), min(cols, c[1] + r_cells + 1)
        win = trav[r0:r1, c0:c1]
        wr, wc = np.nonzero(win)
        if wr.size:
            cand_cells = np.stack([wr + r0, wc + c0], axis=1)
            cand_xy = grid.cell_to_world(cand_cells)
            close = np.linalg.norm(cand_xy - f.centroid_xy, axis=1) <= sensor_range_m
            cand_xy = cand_xy[close]
        else:
            cand_xy = np.zeros((0, 2))
        if cand_xy.shape[0] == 0:
            dropped[f.index] = DropReason.NO_ACCESSIBLE_SAMPLE
            continue
        pick = rng.choice(cand_xy.shape[0], size=min(samples, cand_xy.shape[0]), replace=False)
        cand_xy = cand_xy[np.sort(pick)]
        all_candidates.append(cand_xy)
        fov = fov_scores(grid, cand_xy, _probe_cells(f, probe_cells), sensor_range_m)
        good = np.flatnonzero(fov > fov_threshold)
        if good.size == 0:
            dropped[f.index] = DropReason.LOW_FOV
            continue
        dist = np.linalg.norm(cand_xy[good] - f.centroid_xy, axis=1)
        order = good[np.lexsort((dist, -fov[good]))]
        links = rrg.connections(cand_xy[order], trav)
        winner = next((k for k, (nodes, _) in enumerate(links) if nodes.size), None)
        if winner is None:
            dropped[f.index] = DropReason.NOT_CONNECTED
            continue
        i = int(order[winner])
        viewpoints.append(
            Viewpoint(
                frontier=f.index,
                xy=cand_xy[i],
                fov=float(fov[i]),
                links=links[winner][0],
                link_lengths_m=links[winner][1],
                candidates=int(pick.size),
            )
        )
    cand = np.concatenate(all_candidates) if all_candidates else np.zeros((0, 2))
    return ViewpointSelection(tuple(viewpoints), dropped, cand)
