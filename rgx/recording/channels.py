"""The Foxglove channels of a run: their topics, the robots' colours, and the map,
region and outline messages (see :mod:`rgx.recording` for the table of channels).
"""

from __future__ import annotations

import logging
import math
import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Final

import numpy as np
import numpy.typing as npt
from foxglove.messages import (
    Color,
    Grid,
    LogLevel,
    PackedElementField,
    PackedElementFieldNumericType,
    Point3,
    Pose,
    Quaternion,
    Timestamp,
    Vector2,
    Vector3,
)

from rgx.algo.grid import BoolArray, OccupancyGrid
from rgx.protocol import Pose as PoseMsg
from rgx.protocol import (
    Subtask,
)
from rgx.recording.render import FREE_RGB, OCCUPIED_RGB, ROBOT_RGB, UNKNOWN_RGB

log = logging.getLogger("rgx.record")


FRAME: Final = "map"


TOPIC_MAP: Final = "/map"


TOPIC_REGIONS: Final = "/regions"


TOPIC_SUBTASKS: Final = "/subtasks"


TOPIC_GOALS: Final = "/goals"


TOPIC_LOG: Final = "/log"


TOPIC_STATS: Final = "/stats"


METADATA_NAME: Final = "rgx"


"""The MCAP metadata record describing the run (robots in colour order, map, method...)."""


def pose_topic(robot: str) -> str:
    return f"/robots/{robot}/pose"


def path_topic(robot: str) -> str:
    return f"/robots/{robot}/path"


_STATS_SCHEMA: Final = {
    "type": "object",
    "properties": {
        "t_s": {"type": "number"},
        "known_m2": {"type": "number"},
        "explored_share": {"type": ["number", "null"]},
        "states": {"type": "object"},
    },
}


_LOG_LEVELS: Final = {
    "debug": LogLevel.Debug,
    "info": LogLevel.Info,
    "warning": LogLevel.Warning,
    "error": LogLevel.Error,
    "critical": LogLevel.Fatal,
}


def robot_colour(robot: str, order: Sequence[str] = ()) -> tuple[int, int, int]:
    """The robot's colour in every picture: ``rN`` takes palette entry N - 1, another name
    its position in ``order``."""
    m = re.fullmatch(r"r([0-9]+)", robot)
    if m is not None and int(m.group(1)) > 0:
        i = int(m.group(1)) - 1
    else:
        i = list(order).index(robot) if robot in order else len(order)
    return ROBOT_RGB[i % len(ROBOT_RGB)]


def ns(t_s: float) -> int:
    """Simulated seconds as integer nanoseconds (MCAP log time)."""
    return max(0, round(t_s * 1e9))


def _stamp(t_s: float) -> Timestamp:
    n = ns(t_s)
    return Timestamp(n // 1_000_000_000, n % 1_000_000_000)


def _yaw_quaternion(yaw: float) -> Quaternion:
    # The SDK's Quaternion defaults to w=0, which is no rotation at all: always set w.
    return Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2.0), w=math.cos(yaw / 2.0))


def _colour(rgb: tuple[int, int, int], a: float = 1.0) -> Color:
    return Color(r=rgb[0] / 255.0, g=rgb[1] / 255.0, b=rgb[2] / 255.0, a=a)


def _grid_pose(grid: OccupancyGrid) -> Pose:
    x, y, yaw = grid.origin
    return Pose(position=Vector3(x=x, y=y, z=0.0), orientation=_yaw_quaternion(yaw))


_MAP_LUT: Final = np.zeros((3, 5), dtype=np.uint8)


"""Row by cell state (unknown, free, occupied): red, green, blue, alpha, occupancy."""


_MAP_LUT[0] = (*UNKNOWN_RGB, 255, 255)  # occupancy 255: int8 -1


_MAP_LUT[1] = (*FREE_RGB, 255, 0)


_MAP_LUT[2] = (*OCCUPIED_RGB, 255, 100)


_MAP_FIELDS: Final = [
    PackedElementField(name=n, offset=i, type=PackedElementFieldNumericType.Uint8)
    for i, n in enumerate(("red", "green", "blue", "alpha"))
] + [PackedElementField(name="occupancy", offset=4, type=PackedElementFieldNumericType.Int8)]


_REGION_FIELDS: Final = [
    PackedElementField(name=n, offset=i, type=PackedElementFieldNumericType.Uint8)
    for i, n in enumerate(("red", "green", "blue", "alpha", "robot"))
]


def map_grid_message(grid: OccupancyGrid, t_s: float) -> Grid:
    """The map as a Foxglove Grid: colours for the 3D panel, and the occupancy itself."""
    state = np.zeros(grid.shape, dtype=np.intp)  # unknown
    state[grid.data == 0] = 1
    state[grid.data == 100] = 2
    return _grid_message(grid, _MAP_LUT[state], _MAP_FIELDS, t_s)


def regions_grid_message(
    grid: OccupancyGrid, rois: dict[str, BoolArray], order: Sequence[str], t_s: float
) -> Grid:
    """Each robot's ROI in its colour (half transparent), transparent elsewhere."""
    cells = np.zeros((*grid.shape, 5), dtype=np.uint8)
    for robot, mask in rois.items():
        if mask.shape != grid.shape:
            continue
        index = list(order).index(robot) + 1 if robot in order else 255
        cells[mask] = (*robot_colour(robot, order), 110, min(index, 255))
    return _grid_message(grid, cells, _REGION_FIELDS, t_s)


def _grid_message(
    grid: OccupancyGrid,
    cells: npt.NDArray[np.uint8],
    fields: list[PackedElementField],
    t_s: float,
) -> Grid:
    cols = grid.shape[1]
    stride = cells.shape[-1]
    return Grid(
        timestamp=_stamp(t_s),
        frame_id=FRAME,
        pose=_grid_pose(grid),
        column_count=cols,
        cell_size=Vector2(x=grid.resolution, y=grid.resolution),
        row_stride=cols * stride,
        cell_stride=stride,
        fields=fields,
        data=np.ascontiguousarray(cells).tobytes(),
    )


def outline_segments(mask: BoolArray, grid: OccupancyGrid) -> npt.NDArray[np.float64]:
    """The boundary of ``mask`` as line segments in world metres, shape (n, 2, 2): the cell
    edges between a cell inside and one outside (or the map's edge), with edges that
    continue each other joined into one segment."""
    m = np.pad(np.asarray(mask, dtype=bool), 1)
    segs: list[tuple[float, float, float, float]] = []
    # Horizontal edges: between rows i-1 and i of the padded mask (grid row boundary i-1).
    horizontal = m[1:, 1:-1] != m[:-1, 1:-1]  # (rows + 1, cols)
    for y, x0, x1 in _runs(horizontal):
        segs.append((x0, y, x1, y))
    vertical = (m[1:-1, 1:] != m[1:-1, :-1]).T  # (cols + 1, rows)
    for x, y0, y1 in _runs(vertical):
        segs.append((x, y0, x, y1))
    if not segs:
        return np.zeros((0, 2, 2))
    local = np.asarray(segs, dtype=np.float64).reshape(-1, 2, 2) * grid.resolution
    ox, oy, yaw = grid.origin
    c, s = math.cos(yaw), math.sin(yaw)
    world = np.empty_like(local)
    world[..., 0] = ox + c * local[..., 0] - s * local[..., 1]
    world[..., 1] = oy + s * local[..., 0] + c * local[..., 1]
    return world


def _runs(edges: BoolArray) -> Iterator[tuple[int, int, int]]:
    """(line, start, end) of every run of True along each line of ``edges``."""
    for line in np.flatnonzero(edges.any(axis=1)):
        row = np.concatenate(([False], edges[line], [False])).astype(np.int8)
        d = np.diff(row)
        for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=True):
            yield int(line), int(a), int(b)


def _points(xy: npt.ArrayLike, z: float = 0.05) -> list[Point3]:
    return [Point3(x=float(p[0]), y=float(p[1]), z=z) for p in np.asarray(xy).reshape(-1, 2)]


@dataclass
class _RobotView:
    pose: PoseMsg | None = None
    last_pose_t: float = -math.inf
    path: list[tuple[float, float, float, float]] = field(default_factory=list)
    """(t, x, y, yaw) samples at least :attr:`Recorder.path_spacing_m` apart."""
    path_dirty: bool = False
    next_path_t: float = 0.0
    local_map: OccupancyGrid | None = None
    roi: BoolArray | None = None
    subtask: Subtask | None = None
    state: str = "-"
