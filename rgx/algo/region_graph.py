"""The RegionGraph G = (V, E, w, d).

A vertex is a region s_i with its frontier f_i and viewpoint p_i. Its workload is

    w_i = (distance travelled by all robots / explored area) * area(s_i)     [metres]

where area(s_i) counts only the region's cells within the sensor range of its frontier:
the part a robot at the frontier can uncover. Deeper unknown (beyond a gap in an outer
wall, or a hall not yet entered) is the work of the frontiers that will appear there;
counting it now gave one region 24,679 unobservable cells of its 28,348 on intel_lab, and
its route set the makespan while other robots got nothing.

The edge weight d_ij is the travel distance between the two viewpoints along the RRG. The
paper sets d_ij = 0 when the regions touch; touching unknown cells say nothing about a
way between them (an unseen wall often separates them), and such pairs had viewpoints a
median 5-6 m apart along the RRG, up to 28 m, so rgx keeps the travel distance there too.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from rgx.algo.grid import BoolArray, FloatArray, IntArray
from rgx.algo.kernels import bounding_box


@dataclass(frozen=True)
class ExplorationStats:
    """What the team has done so far, for the workload ratio.

    Attributes:
        distance_travelled_m: sum over all robots of the distance driven, metres.
        explored_area_m2: known area (free or occupied), square metres.
    """

    distance_travelled_m: float = 0.0
    explored_area_m2: float = 0.0


@dataclass(frozen=True, eq=False)
class Region:
    """One vertex of the RegionGraph.

    Attributes:
        index: vertex index in the graph.
        label: value of the region's cells in the partition's label array.
        frontier: index of the frontier (in the clustered frontier list).
        viewpoint_xy: the frontier's viewpoint, world metres.
        cells: number of unknown cells in the region.
        area_m2: region area, square metres.
        workload_m: w_i, metres of travel expected to explore the region.
        observable_m2: the part of the area within the sensor range of the region's
            frontier, square metres (what the workload counts).
    """

    index: int
    label: int
    frontier: int
    viewpoint_xy: FloatArray
    cells: int
    area_m2: float
    workload_m: float
    observable_m2: float


@dataclass(frozen=True, eq=False)
class RegionGraph:
    """Vertices, workloads (metres), edge distances (metres) and region contacts."""

    regions: tuple[Region, ...]
    workload_m: FloatArray
    distance_m: FloatArray
    """(n, n) d_ij: viewpoint-to-viewpoint travel (inf if unreachable)."""
    touching: BoolArray
    """(n, n) whether two regions have 4-adjacent cells (for pictures; d is not 0 there)."""
    travel_per_area_m_per_m2: float

    @property
    def size(self) -> int:
        return len(self.regions)


def travel_per_area(
    stats: ExplorationStats, prior_m_per_m2: float, min_explored_area_m2: float
) -> float:
    """The ratio (distance travelled / explored area), or the prior while too little is known."""
    if stats.explored_area_m2 < max(min_explored_area_m2, 1e-9) or stats.distance_travelled_m <= 0:
        return prior_m_per_m2
    return stats.distance_travelled_m / stats.explored_area_m2


def touching_pairs(labels: npt.NDArray[np.int32], n: int) -> BoolArray:
    """(n, n) symmetric matrix: whether labels i and j have 4-adjacent cells (diagonal False)."""
    out = np.zeros((n, n), dtype=bool)
    for a, b in ((labels[1:, :], labels[:-1, :]), (labels[:, 1:], labels[:, :-1])):
        m = (a >= 0) & (b >= 0) & (a != b)
        if m.any():
            out[a[m], b[m]] = True
    return out | out.T


def build_region_graph(
    labels: npt.NDArray[np.int32],
    frontier_of_label: IntArray,
    viewpoint_xy: FloatArray,
    viewpoint_distance_m: FloatArray,
    cell_area_m2: float,
    ratio_m_per_m2: float,
    observable: BoolArray | None = None,
) -> RegionGraph:
    """Build the graph from a partition.

    Args:
        labels: partition, label ``l`` for the cells of viewpoint ``l``'s region, -1 elsewhere.
        frontier_of_label: frontier index of each label (one per viewpoint).
        viewpoint_xy: (L, 2) viewpoint positions, world metres.
        viewpoint_distance_m: (L, L) travel distances between viewpoints, metres (inf if none).
        cell_area_m2: area of one cell.
        ratio_m_per_m2: distance travelled per explored area (see :func:`travel_per_area`).
        observable: cells whose unknown counts in a region's area (None: all of them).

    Labels whose region is empty are left out; vertex ``i`` keeps its label in ``Region.label``.
    """
    n_labels = int(frontier_of_label.shape[0])
    # Everything below is decided in the bounding box of the labelled cells (on a large
    # map a client's partition covers a small part of it); outside it nothing counts.
    box = bounding_box(labels >= 0)
    if box is not None:
        window = (slice(box[0], box[1]), slice(box[2], box[3]))
        labels = labels[window]
        observable = None if observable is None else observable[window]
    counts = np.bincount(labels[labels >= 0].ravel(), minlength=n_labels)[:n_labels]
    if observable is None:
        seen = counts
    else:
        inside = (labels >= 0) & observable
        seen = np.bincount(labels[inside].ravel(), minlength=n_labels)[:n_labels]
    keep = np.flatnonzero(counts > 0)
    regions = tuple(
        Region(
            index=i,
            label=int(lab),
            frontier=int(frontier_of_label[lab]),
            viewpoint_xy=viewpoint_xy[lab],
            cells=int(counts[lab]),
            area_m2=float(counts[lab]) * cell_area_m2,
            workload_m=ratio_m_per_m2 * float(seen[lab]) * cell_area_m2,
            observable_m2=float(seen[lab]) * cell_area_m2,
        )
        for i, lab in enumerate(keep)
    )
    touch_all = touching_pairs(labels, n_labels)
    touching = touch_all[np.ix_(keep, keep)]
    distance = np.array(viewpoint_distance_m, dtype=np.float64)[np.ix_(keep, keep)]
    np.fill_diagonal(distance, 0.0)
    workload = np.array([r.workload_m for r in regions], dtype=np.float64)
    return RegionGraph(regions, workload, distance, touching, ratio_m_per_m2)
