"""Viewpoint sampling: one place per frontier cluster from which a robot sees it.

For each frontier f, up to N candidate points are drawn at random among the traversable
cells within the sensor radius r of f's centroid (so every candidate is accessible: free
and clear of obstacles by the robot radius). A candidate's field-of-view score FOV(p, f)
is the share of f's probe cells that lie within r of p and in its line of sight (rays
cross known free cells only). Candidates with FOV > t_fov that can be joined to the RRG
compete; the highest FOV wins (the closer one on a tie; or, with the score 'gain', the one
that would see the most unknown area) and becomes f's viewpoint, joined to the RRG by its
collision-free links. Viewpoints are not stored in the RRG itself (the
planner adds them to each plan's graph), so repeated plans do not grow it without bound.
A frontier without a viewpoint is dropped, with the reason recorded.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from typing import Literal

import numpy as np

from rgx.algo.frontiers import Frontier
from rgx.algo.grid import BoolArray, FloatArray, IntArray, OccupancyGrid
from rgx.algo.kernels import disc_cell_centres, fov_counts, segments_clear, unknown_in_view
from rgx.algo.rrg import RRG


class DropReason(Enum):
    NO_ACCESSIBLE_SAMPLE = "no accessible cell within the sensor radius"
    LOW_FOV = "no sample sees more than t_fov of the frontier"
    NOT_CONNECTED = "no good sample can be joined to the RRG"
    BARREN = "every accessible sample is near a viewpoint that showed nothing"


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
    a_rc = grid.world_to_continuous(a)
    b_rc = grid.world_to_continuous(grid.cell_to_world(b_cells))
    target = b_cells[:, 0] * grid.shape[1] + b_cells[:, 1]
    return segments_clear(a_rc, b_rc, transparent, exempt_flat=target)


def fov_scores(
    grid: OccupancyGrid, points_xy: FloatArray, probes: IntArray, sensor_range_m: float
) -> FloatArray:
    """FOV(p, f) for each point: the share of ``probes`` cells within range and in sight."""
    return fov_scores_through(grid, grid.free, points_xy, probes, sensor_range_m)


def fov_scores_through(
    grid: OccupancyGrid,
    transparent: BoolArray,
    points_xy: FloatArray,
    probes: IntArray,
    sensor_range_m: float,
) -> FloatArray:
    """:func:`fov_scores` with rays that cross only ``transparent`` cells (``grid.free``
    there; given here so that a caller scoring many frontiers computes it once)."""
    pts = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
    m, q = pts.shape[0], probes.shape[0]
    if m == 0 or q == 0:
        return np.zeros(m)
    probe_xy = grid.cell_to_world(probes)
    seen = fov_counts(
        grid.world_to_continuous(pts),
        pts,
        grid.world_to_continuous(probe_xy),
        probe_xy,
        probes[:, 0] * grid.shape[1] + probes[:, 1],
        transparent,
        sensor_range_m,
    )
    # The share of probes seen, as the mean of a boolean row would give it.
    return np.asarray(seen / float(q), dtype=np.float64)


def view_gain_m2(
    grid: OccupancyGrid,
    points_xy: FloatArray,
    sensor_range_m: float,
    mask: BoolArray | None = None,
) -> FloatArray:
    """For each point, the unknown area (square metres) a scan from there would show if
    the unknown were free space (:func:`rgx.algo.kernels.unknown_in_view`): what lies
    beyond the frontier, seen through the gaps that the known walls leave. With ``mask``,
    only the unknown cells inside it count."""
    pts = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
    range_cells = sensor_range_m / grid.resolution
    # Beams no further apart than 4 cells at full range.
    beams = max(16, math.ceil(2 * math.pi * range_cells / 4))
    cells = unknown_in_view(grid.world_to_continuous(pts), grid.data, range_cells, beams, mask)
    return cells * grid.cell_area_m2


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
    avoid_xy: FloatArray | None = None,
    avoid_radius_m: float = 1.0,
    score: Literal["fov", "gain"] = "fov",
) -> ViewpointSelection:
    """Choose a viewpoint per frontier (``rrg`` is read, not changed). No candidate lies
    within ``avoid_radius_m`` of a point of ``avoid_xy`` (viewpoints a robot reached
    without seeing anything of their region: the next one looks from elsewhere).

    ``score`` ranks the candidates that see more than ``fov_threshold`` of the frontier:
    'fov', by the share of it they see; 'gain', by the unknown area they would see
    (:func:`view_gain_m2`). The closer one to the frontier's centroid wins a tie."""
    assert rrg.traversable is not None, "update() the RRG with this grid first"
    trav = rrg.traversable
    free = grid.free
    geometry = (
        grid.resolution,
        grid.origin[0],
        grid.origin[1],
        math.cos(grid.origin[2]),
        math.sin(grid.origin[2]),
    )
    r_cells = math.ceil(sensor_range_m / grid.resolution)
    rows, cols = grid.shape
    viewpoints: list[Viewpoint] = []
    dropped: dict[int, DropReason] = {}
    all_candidates: list[FloatArray] = []
    for f in frontiers:
        c = grid.world_to_cell(f.centroid_xy)
        r0, r1 = max(0, c[0] - r_cells), min(rows, c[0] + r_cells + 1)
        c0, c1 = max(0, c[1] - r_cells), min(cols, c[1] + r_cells + 1)
        # Traversable cell centres within r of the centroid, in row-major order.
        cand_xy = disc_cell_centres(trav, (r0, r1, c0, c1), geometry, f.centroid_xy, sensor_range_m)
        if cand_xy.shape[0] == 0:
            dropped[f.index] = DropReason.NO_ACCESSIBLE_SAMPLE
            continue
        if avoid_xy is not None and avoid_xy.shape[0]:
            gap = np.linalg.norm(cand_xy[:, None, :] - avoid_xy[None, :, :], axis=2)
            cand_xy = cand_xy[~(gap <= avoid_radius_m).any(axis=1)]
            if cand_xy.shape[0] == 0:
                dropped[f.index] = DropReason.BARREN
                continue
        pick = rng.choice(cand_xy.shape[0], size=min(samples, cand_xy.shape[0]), replace=False)
        cand_xy = cand_xy[np.sort(pick)]
        all_candidates.append(cand_xy)
        fov = fov_scores_through(grid, free, cand_xy, _probe_cells(f, probe_cells), sensor_range_m)
        good = np.flatnonzero(fov > fov_threshold)
        if good.size == 0:
            dropped[f.index] = DropReason.LOW_FOV
            continue
        order = _ranked(grid, cand_xy, good, fov, f.centroid_xy, score, sensor_range_m)
        found = _first_connected(rrg, cand_xy[order], trav)
        if found is None:
            dropped[f.index] = DropReason.NOT_CONNECTED
            continue
        winner, (nodes, lengths) = found
        i = int(order[winner])
        viewpoints.append(
            Viewpoint(
                frontier=f.index,
                xy=cand_xy[i],
                fov=float(fov[i]),
                links=nodes,
                link_lengths_m=lengths,
                candidates=int(pick.size),
            )
        )
    cand = np.concatenate(all_candidates) if all_candidates else np.zeros((0, 2))
    return ViewpointSelection(tuple(viewpoints), dropped, cand)


def _ranked(
    grid: OccupancyGrid,
    cand_xy: FloatArray,
    good: IntArray,
    fov: FloatArray,
    centroid_xy: FloatArray,
    score: Literal["fov", "gain"],
    sensor_range_m: float,
) -> IntArray:
    """The ``good`` candidates, best first by ``score`` (see :func:`select_viewpoints`);
    the closer one to the frontier's centroid wins a tie."""
    dist = np.linalg.norm(cand_xy[good] - centroid_xy, axis=1)
    if score == "gain":
        gain = view_gain_m2(grid, cand_xy[good], sensor_range_m)
        return good[np.lexsort((dist, -gain))]
    return good[np.lexsort((dist, -fov[good]))]


def _first_connected(
    rrg: RRG, points_xy: FloatArray, mask: BoolArray
) -> tuple[int, tuple[IntArray, FloatArray]] | None:
    """The first of ``points_xy`` that can be joined to the RRG, with its links.

    Each point's links do not depend on the other points, so the points are tried in
    growing batches (the first one alone, usually the winner) rather than all at once.
    """
    start, batch = 0, 1
    n = points_xy.shape[0]
    while start < n:
        links = rrg.connections(points_xy[start : start + batch], mask)
        for k, link in enumerate(links):
            if link[0].size:
                return start + k, link
        start += batch
        batch *= 4
    return None
