"""The Foxglove channels of a run: their topics, the robots' colours, and the map,
region and outline messages (see :mod:`rgx.recording` for the table of channels).
"""

from __future__ import annotations

import logging
import math
import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np
import numpy.typing as npt
from foxglove.messages import (
    Color,
    Grid,
    KeyValuePair,
    LogLevel,
    PackedElementField,
    PackedElementFieldNumericType,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    Timestamp,
    TriangleListPrimitive,
    Vector2,
    Vector3,
)

from rgx.algo.grid import BoolArray, OccupancyGrid
from rgx.protocol import Pose as PoseMsg
from rgx.protocol import (
    Subtask,
    tile_grid_shape,
)
from rgx.recording.render import FREE_RGB, OCCUPIED_RGB, ROBOT_RGB, UNKNOWN_RGB
from rgx.transport.tiles import changed_tiles as bus_changed_tiles

log = logging.getLogger("rgx.record")


FRAME: Final = "map"


TOPIC_MAP: Final = "/map"


TOPIC_MAP_TILES: Final = "/map/tiles"


TOPIC_REGIONS: Final = "/regions"


TOPIC_REGION_TILES: Final = "/regions/tiles"


TILE_CELLS: Final = 64


"""The side of a tile, in cells: 6.4 m at 0.1 m. Small enough that a robot's sensor
changes a few tiles a second, large enough that a tile's rectangles and its own header
stay a few kilobytes."""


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
    return _grid_message(grid, _MAP_LUT[cell_states(grid)], _MAP_FIELDS, t_s)


def regions_grid_message(
    grid: OccupancyGrid, rois: dict[str, BoolArray], order: Sequence[str], t_s: float
) -> Grid:
    """Each robot's ROI in its colour (half transparent), transparent elsewhere (every
    robot of ``rois`` is in ``order``, as the recorder's are)."""
    cells = region_table(order)[region_values(grid.shape, rois, order)]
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


# -- tiles ------------------------------------------------------------------------------------
#
# The map and the regions also travel as tiles: a scene entity per TILE_CELLS x TILE_CELLS
# tile, id "<prefix><row>-<col>", drawn as rectangles of cells of the same value (one
# triangle list per value), and sent only when the tile changed. Bytes then grow with what
# changed, not with the map. An entity replaces the last one of its id, so the scene keeps
# the whole picture; a viewer that joins late gets every tile once.

MAP_TILE_PREFIX: Final = "map-tile-"


REGION_TILE_PREFIX: Final = "region-tile-"


MAP_BASE_ID: Final = "map-base"


TILE_Z: Final = {MAP_TILE_PREFIX: 0.01, REGION_TILE_PREFIX: 0.02}


"""Height of each kind of tile: the map's tiles over its keyframe grid (at 0), the regions
over the map; the base (unknown everywhere) under them all."""


def cell_states(grid: OccupancyGrid) -> npt.NDArray[np.uint8]:
    """Each cell's state as a value for :func:`tile_entities`: 0 unknown, 1 free, 2
    occupied (the rows of the map's colour table)."""
    state = np.zeros(grid.shape, dtype=np.uint8)
    state[grid.data == 0] = 1
    state[grid.data == 100] = 2
    return state


MAP_COLOURS: Final = {
    0: (*UNKNOWN_RGB, 1.0),
    1: (*FREE_RGB, 1.0),
    2: (*OCCUPIED_RGB, 1.0),
}


"""A map tile's colour per cell state (every state is drawn)."""


def region_values(
    shape: tuple[int, int], rois: dict[str, BoolArray], order: Sequence[str]
) -> npt.NDArray[np.uint8]:
    """Each cell's robot, as its index in ``order`` + 1 (0 for none), the later robot's
    where ROIs overlap, like :func:`regions_grid_message`."""
    values = np.zeros(shape, dtype=np.uint8)
    for robot, mask in rois.items():
        if mask.shape == shape:
            values[mask] = min(list(order).index(robot) + 1 if robot in order else 255, 255)
    return values


REGION_ALPHA: Final = 110


"""Opacity of a region's colour (of 255): half transparent, the map shows through."""


def region_table(order: Sequence[str]) -> npt.NDArray[np.uint8]:
    """The regions' cells by value of :func:`region_values`: (256, 5) rows of red, green,
    blue, alpha and the value itself; row 0 (nobody's) all zero."""
    table = np.zeros((256, 5), dtype=np.uint8)
    for i, robot in enumerate(order[:255]):
        table[i + 1] = (*robot_colour(robot, order), REGION_ALPHA, i + 1)
    return table


def region_colours(order: Sequence[str]) -> dict[int, tuple[int, int, int, float]]:
    """A region tile's colour per value: the robot's, half transparent (0 is not drawn)."""
    return {i + 1: (*robot_colour(r, order), REGION_ALPHA / 255) for i, r in enumerate(order)}


def changed_tiles(
    new: npt.NDArray[np.uint8], old: npt.NDArray[np.uint8] | None, cells: int = TILE_CELLS
) -> list[tuple[int, int]]:
    """(row, column) of every tile where ``new`` differs from ``old`` (None: from all
    zeros, the unknown map or no regions): the bus's tile comparison
    (:func:`rgx.transport.tiles.changed_tiles`)."""
    before = np.zeros_like(new) if old is None or old.shape != new.shape else old
    rows, cols = new.shape
    columns = tile_grid_shape(rows, cols, cells)[1]
    return [divmod(int(i), columns) for i in bus_changed_tiles(before, new, cells)]


def rectangles(block: npt.NDArray[np.uint8]) -> dict[int, list[tuple[int, int, int, int]]]:
    """The cells of ``block`` as rectangles (row0, col0, row1, col1), ends excluded, per
    value: runs along each row, a run continued by the same run on the next row."""
    out: dict[int, list[tuple[int, int, int, int]]] = {}
    open_: dict[tuple[int, int, int], int] = {}  # (col0, col1, value) -> row0
    rows, cols = block.shape
    for r in range(rows + 1):
        runs: set[tuple[int, int, int]] = set()
        if r < rows:
            line = block[r]
            starts = np.flatnonzero(np.diff(line.astype(np.int16), prepend=-1) != 0)
            ends = np.append(starts[1:], cols)
            runs = {(int(a), int(b), int(line[a])) for a, b in zip(starts, ends, strict=True)}
        for key in [k for k in open_ if k not in runs]:
            c0, c1, v = key
            out.setdefault(v, []).append((open_.pop(key), c0, r, c1))
        for key in runs:
            open_.setdefault(key, r)
    return out


def tile_entities(
    values: npt.NDArray[np.uint8],
    grid: OccupancyGrid,
    tiles: Sequence[tuple[int, int]],
    colours: dict[int, tuple[int, int, int, float]],
    prefix: str,
    t_s: float,
    cells: int = TILE_CELLS,
) -> list[SceneEntity]:
    """One scene entity per tile of ``values`` (rows, cols) on ``grid``: a triangle list
    per value in ``colours`` (values without a colour are not drawn), posed at the tile's
    corner, its rectangles in metres from there. The metadata carries the corner, the
    tile's shape and the value of each triangle list, for readers
    (:func:`tile_from_entity`)."""
    res = grid.resolution
    ox, oy, yaw = grid.origin
    c, s = math.cos(yaw), math.sin(yaw)
    z = TILE_Z.get(prefix, 0.0)
    out = []
    for ti, tj in tiles:
        r0, c0 = ti * cells, tj * cells
        block = values[r0 : r0 + cells, c0 : c0 + cells]
        lx, ly = c0 * res, r0 * res
        x, y = ox + c * lx - s * ly, oy + s * lx + c * ly
        pose = Pose(position=Vector3(x=x, y=y, z=z), orientation=_yaw_quaternion(yaw))
        triangles = []
        drawn = []
        for v, rects in sorted(rectangles(block).items()):
            if v not in colours:
                continue
            box = np.asarray(rects, dtype=np.float64) * res  # y0, x0, y1, x1
            corners = np.stack(
                (box[:, [1, 0]], box[:, [3, 0]], box[:, [3, 2]], box[:, [1, 2]]), axis=1
            ).reshape(-1, 2)
            base = np.arange(len(rects), dtype=np.int64)[:, None] * 4
            tri = (base + np.array([0, 1, 2, 0, 2, 3])).reshape(-1)
            triangles.append(
                TriangleListPrimitive(
                    pose=pose,
                    points=[Point3(x=float(px), y=float(py), z=0.0) for px, py in corners],
                    color=_colour(colours[v][:3], colours[v][3]),
                    indices=tri.tolist(),
                )
            )
            drawn.append(str(v))
        out.append(
            SceneEntity(
                timestamp=_stamp(t_s),
                frame_id=FRAME,
                id=f"{prefix}{ti}-{tj}",
                triangles=triangles,
                metadata=[
                    KeyValuePair(key="corner", value=f"{x!r},{y!r},{yaw!r}"),
                    KeyValuePair(key="shape", value=f"{block.shape[0]},{block.shape[1]}"),
                    KeyValuePair(key="values", value=",".join(drawn)),
                ],
            )
        )
    return out


def map_base_entity(grid: OccupancyGrid, t_s: float) -> SceneEntity:
    """The whole map as one unknown rectangle under the tiles, for the tiles not yet sent."""
    rows, cols = grid.shape
    w, h = cols * grid.resolution, rows * grid.resolution
    ox, oy, yaw = grid.origin
    pose = Pose(position=Vector3(x=ox, y=oy, z=-0.01), orientation=_yaw_quaternion(yaw))
    return SceneEntity(
        timestamp=_stamp(t_s),
        frame_id=FRAME,
        id=MAP_BASE_ID,
        triangles=[
            TriangleListPrimitive(
                pose=pose,
                points=[Point3(x=x, y=y, z=0.0) for x, y in [(0, 0), (w, 0), (w, h), (0, h)]],
                color=_colour(UNKNOWN_RGB),
                indices=[0, 1, 2, 0, 2, 3],
            )
        ],
    )


@dataclass(frozen=True)
class DecodedTile:
    """A tile entity read back: its corner in the world and its values (rows, cols), -1
    where no triangle lies (a value that is not drawn)."""

    x: float
    y: float
    yaw: float
    values: npt.NDArray[np.int16]

    def first_cell(self, origin: tuple[float, float, float], resolution: float) -> tuple[int, int]:
        """(row, column) of the tile's first cell in the grid with ``origin`` and
        ``resolution`` (the tile's corner, rounded to the nearest cell corner)."""
        ox, oy, yaw = origin
        c, s = math.cos(yaw), math.sin(yaw)
        dx, dy = self.x - ox, self.y - oy
        return round((-s * dx + c * dy) / resolution), round((c * dx + s * dy) / resolution)

    def paste(self, into: npt.NDArray[Any], at: tuple[int, int], fill: int = -1) -> None:
        """Write the tile's values into ``into`` (rows, cols) from cell ``at``, cropped to
        it; its undrawn cells (-1) take ``fill``."""
        r0, c0 = at
        rows, cols = into.shape[:2]
        h, w = self.values.shape
        a0, b0 = max(0, r0), max(0, c0)
        a1, b1 = min(rows, r0 + h), min(cols, c0 + w)
        if a0 < a1 and b0 < b1:
            part = self.values[a0 - r0 : a1 - r0, b0 - c0 : b1 - c0]
            into[a0:a1, b0:b1] = np.where(part < 0, fill, part)


def tile_from_entity(entity: Any, resolution: float) -> DecodedTile | None:
    """A tile of :func:`tile_entities` back from its entity, as a reader decodes it (the
    protobuf ``foxglove.SceneEntity`` of :class:`~rgx.recording.reader.RecordingReader`);
    None for another entity or one whose metadata does not describe a tile."""
    meta = {kv.key: kv.value for kv in entity.metadata}
    try:
        x, y, yaw = (float(v) for v in meta["corner"].split(","))
        rows, cols = (int(v) for v in meta["shape"].split(","))
        values = [int(v) for v in meta["values"].split(",") if v]
    except (KeyError, ValueError):
        return None
    if not (0 < rows <= 4096 and 0 < cols <= 4096) or len(values) != len(entity.triangles):
        return None
    out = np.full((rows, cols), -1, dtype=np.int16)
    for v, prim in zip(values, entity.triangles, strict=True):
        pts = np.array([(p.x, p.y) for p in prim.points], dtype=np.float64)
        if len(pts) % 4:
            return None
        cell = np.rint(pts.reshape(-1, 4, 2) / resolution).astype(np.int64)
        for (x0, y0), _, (x1, y1), _ in cell:
            out[max(0, y0) : max(0, y1), max(0, x0) : max(0, x1)] = v
    return DecodedTile(x, y, yaw, out)
