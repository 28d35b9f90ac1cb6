"""What can be explored at all, and how fast at best: the yardsticks of the benchmark.

:func:`observable_mask` is the part of a ground-truth map that a robot can ever see, so
that "complete" means the same for every method. :func:`exploration_lower_bound` is a
time no team of that size, from those starts, at that speed, can beat, so that every
exploration time can be stated as a ratio to the physical limit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.ndimage import minimum_filter

from rgx.algo.geodesic import geodesic_distance
from rgx.algo.grid import BoolArray, OccupancyGrid
from rgx.algo.sensor import partially_explored

OCTILE_STRETCH = 1.0 / math.cos(math.pi / 8)
"""Upper limit of (shortest 8-connected grid path) / (Euclidean length) between two cells:
1 / cos(22.5 deg) = 1.082, reached at 22.5 degrees."""


def observable_mask(
    truth: OccupancyGrid, starts_xy: npt.ArrayLike, sensor_range_m: float, robot_radius_m: float
) -> BoolArray:
    """Cells (free or occupied) the sensor sees from some point a robot of this radius can
    reach from the starts (scans from a 1 m lattice of the reachable space)."""
    seen = partially_explored(
        truth, starts_xy, 1.0, range_m=sensor_range_m, robot_radius_m=robot_radius_m
    )
    return np.asarray(~seen.unknown, dtype=bool)


@dataclass(frozen=True)
class LowerBound:
    """Two limits on the time to see every observable cell; ``time_s`` is the larger.

    Attributes:
        reach_s: the farthest observable cell must come within sensor range of some robot:
            (geodesic distance from the nearest start, less the sensor range) / speed.
        sweep_s: a robot moving a distance L sees at most pi r^2 + 2 r L of new area, so
            k robots need (A / k - pi r^2) / (2 r v) to see an area A.
        observable_m2: A, the observable area.
    """

    reach_s: float
    sweep_s: float
    observable_m2: float

    @property
    def time_s(self) -> float:
        return max(self.reach_s, self.sweep_s, 0.0)


def exploration_lower_bound(
    truth: OccupancyGrid,
    starts_xy: npt.ArrayLike,
    observable: BoolArray,
    *,
    sensor_range_m: float,
    speed_mps: float,
) -> LowerBound:
    """A lower bound on the exploration time of ``len(starts_xy)`` robots.

    Valid for any strategy: a cell o is seen from a robot position c only along a clear
    line of sight of length <= r, so the free-space path from the nearest start to o is no
    longer than the robot's own path to c plus r. Grid distances are shrunk by
    :data:`OCTILE_STRETCH` and the sensor range grown by a cell diagonal, so that
    discretisation can only loosen the bound, never break it.
    """
    if speed_mps <= 0 or sensor_range_m <= 0:
        raise ValueError("speed and sensor range must be positive")
    starts = np.asarray(starts_xy, dtype=np.float64).reshape(-1, 2)
    k = starts.shape[0]
    if k == 0:
        raise ValueError("at least one start is needed")
    res = truth.resolution
    area = float(observable.sum()) * truth.cell_area_m2
    if not observable.any():
        return LowerBound(0.0, 0.0, 0.0)
    start_rc = truth.world_to_cell(starts)
    # Distance through cells that are not walls; a wall cell is seen across its nearest
    # open neighbour (a beam stops at the wall, so it never passes through one).
    open_ = np.asarray(~truth.occupied, dtype=bool)
    dist = geodesic_distance(open_, start_rc) * res
    dist = np.where(open_, dist, minimum_filter(dist, size=3, mode="constant", cval=np.inf))
    far = float(np.max(np.where(observable & np.isfinite(dist), dist, 0.0)))
    r = sensor_range_m + math.sqrt(2.0) * res
    reach = (far / OCTILE_STRETCH - r) / speed_mps
    sweep = (area / k - math.pi * r * r) / (2.0 * r * speed_mps)
    return LowerBound(max(0.0, reach), max(0.0, sweep), area)
