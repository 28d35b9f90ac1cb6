"""The built-in simulation environments, generated in code, and map resolution.

The four environments of the paper (:data:`SMALL_MAPS`) are below; the two large worlds of
200 m x 200 m, ``warehouse`` and ``hospital``, are in :mod:`rgx.maps.large`. Every small
map is 50 m x 30 m at 0.1 m/cell (500 columns x 300 rows), origin (0, 0, 0),
closed by 0.2 m outer walls, and holds only FREE and OCCUPIED cells (it is ground truth):

``empty``
    The outer walls only.
``grid``
    A regular 6 x 4 array of 4.0 m x 3.0 m blocks with corridors about 3.5 m wide.
``random``
    Scattered rectangles (compact and wall-like) and discs drawn from
    ``numpy.random.default_rng(seed)``; every obstacle leaves at least 1.1 m of free space to
    walls, other obstacles and the start area, so any gap lets a 0.3 m radius robot through.
``campus``
    Five buildings (a corridor block, a U-shaped building around a courtyard, a lab wing with
    a two-room suite, a hall with pillars and an office, a pavilion) with rooms, 1.2 m
    doorways and entrances, paths between them and trees along a path.

Connectivity convention: a map's free space is *one* connected region, the 4-connected free
cells reachable from its start poses. The generators guarantee that the whole free space of
a built-in map is that region (they check it with :func:`scipy.ndimage.label`; ``random``
drops any obstacle that would disconnect it) and that every room of ``campus`` can be
reached by a 0.3 m radius robot. For maps loaded from files, :func:`reachable_free` gives
that region; free cells outside it are not part of the environment.

All small maps share the default start area: 8 poses (yaw 0) 1.0 m apart in a 2 x 4 block near the
lower-left corner, x = 1.55..4.55 m, y = 1.55..2.55 m, each at least 0.8 m from any obstacle.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass
from pathlib import Path
from typing import Final

import numpy as np
import numpy.typing as npt
from scipy import ndimage

from rgx.algo.grid import FREE, OCCUPIED, OccupancyGrid
from rgx.maps.draw import (
    FOUR,
    RESOLUTION,
    WALL,
    Drawing,
    cells,
    centres,
    check_rooms,
    clearance_cells,
    index_range,
    walls,
)
from rgx.maps.large import LARGE_MAPS, LARGE_START_CELLS, large_map
from rgx.maps.mapserver import MapFormatError, Pose, load_map

__all__ = [
    "BUILTIN_MAPS",
    "DEFAULT_SEED",
    "MAP_COLS",
    "MAP_RESOLUTION",
    "MAP_ROWS",
    "SMALL_MAPS",
    "BuiltinMap",
    "UnknownMapError",
    "builtin_map",
    "clearance_m",
    "default_start_poses",
    "given_map",
    "reachable_free",
    "resolve_map",
]

SMALL_MAPS: Final[tuple[str, ...]] = ("empty", "grid", "random", "campus")
"""The paper's four 50 m x 30 m environments (the default benchmark maps)."""
BUILTIN_MAPS: Final[tuple[str, ...]] = (*SMALL_MAPS, *LARGE_MAPS)
"""Names accepted by :func:`builtin_map`: the small maps and the 200 m x 200 m ones
(:mod:`rgx.maps.large`)."""

DEFAULT_SEED: Final = 20240611
"""Seed of the ``random`` map when none is given."""

MAP_RESOLUTION: Final = RESOLUTION
"""Cell size of the built-in maps [m]."""
MAP_COLS: Final = 500
"""Width of the built-in maps [cells] (50 m)."""
MAP_ROWS: Final = 300
"""Height of the built-in maps [cells] (30 m)."""

START_POSE_COUNT: Final = 8
"""Number of poses in a default start area (robots per run at most)."""
START_CLEARANCE_M: Final = 0.8
"""Minimum distance [m] from a built-in start pose to the nearest obstacle."""
ROBOT_RADIUS_M: Final = 0.3
"""Robot radius [m] the built-in maps are designed for."""

_START_COLS: Final = (15, 25, 35, 45)  # cell centres x = 1.55 .. 4.55 m
_START_ROWS: Final = (15, 25)  # cell centres y = 1.55, 2.55 m

_BoolArray = npt.NDArray[np.bool_]
_FloatArray = npt.NDArray[np.float64]


class UnknownMapError(ValueError):
    """A map name is neither a built-in map nor a map file.

    Attributes:
        name: the name that was asked for.
        valid: the built-in map names.
    """

    def __init__(self, name: str) -> None:
        self.name = name
        self.valid = BUILTIN_MAPS
        super().__init__(
            f"unknown map {name!r}: built-in maps are {', '.join(BUILTIN_MAPS)}; "
            "otherwise give the path of a map_server .yaml file"
        )

    def __reduce__(self) -> tuple[type[UnknownMapError], tuple[str]]:
        return (type(self), (self.name,))


@dataclass(frozen=True, eq=False)
class BuiltinMap:
    """A generated ground-truth map.

    Attributes:
        name: one of :data:`BUILTIN_MAPS`.
        grid: cells of 0.1 m (500 x 300, or 2000 x 2000 for the large maps), origin
            (0, 0, 0); only FREE and OCCUPIED.
        start_poses: the start area's poses (x [m], y [m], yaw [rad]): 8 on the small
            maps, 32 on the large ones.
        seed: the seed the map was generated from (``random`` only, else ``None``).
    """

    name: str
    grid: OccupancyGrid
    start_poses: tuple[Pose, ...]
    seed: int | None = None


def builtin_map(name: str, seed: int | None = None) -> BuiltinMap:
    """Generate a built-in map; the same arguments always give the same map.

    Args:
        name: one of :data:`BUILTIN_MAPS`.
        seed: seed of the ``random`` map (default :data:`DEFAULT_SEED`); ignored by the others.

    Raises:
        UnknownMapError: ``name`` is not a built-in map.
    """
    if name not in BUILTIN_MAPS:
        raise UnknownMapError(name)
    used_seed: int | None = None
    if name == "empty":
        occ = walls(MAP_ROWS, MAP_COLS)
    elif name == "grid":
        occ = _grid_map()
    elif name == "random":
        used_seed = DEFAULT_SEED if seed is None else int(seed)
        occ = _random_map(used_seed)
    elif name == "campus":
        occ = _campus_map()
    else:
        occ = large_map(name)
    data = np.where(occ, OCCUPIED, FREE).astype(np.int8)
    grid = OccupancyGrid(data, MAP_RESOLUTION, (0.0, 0.0, 0.0))
    starts = list(LARGE_START_CELLS) if name in LARGE_MAPS else _start_cells()
    _check_connected(name, ~occ, starts)
    poses = tuple(_pose(grid, rc) for rc in starts)
    return BuiltinMap(name, grid, poses, used_seed)


# -- map resolution --------------------------------------------------------------------


_GIVEN: ContextVar[dict[str, tuple[OccupancyGrid, tuple[Pose, ...]]] | None] = ContextVar(
    "rgx_given_maps", default=None
)


@contextmanager
def given_map(name: str, grid: OccupancyGrid, poses: tuple[Pose, ...]) -> Iterator[None]:
    """Within the block (this thread or task only), :func:`resolve_map` of ``name`` returns
    ``(grid, poses)`` without reading or generating anything: a benchmark worker on another
    machine gets the map the client loaded, not the file (which it may not have)."""
    given = dict(_GIVEN.get() or {})
    given[name] = (grid, poses)
    token = _GIVEN.set(given)
    try:
        yield
    finally:
        _GIVEN.reset(token)


def resolve_map(
    name_or_path: str | os.PathLike[str], *, seed: int | None = None
) -> tuple[OccupancyGrid, tuple[Pose, ...]]:
    """A ground-truth grid and start poses from a built-in name or a map_server YAML path.

    For a YAML file, the start poses in its comments come first; when it has fewer than 8,
    the rest are chosen with :func:`default_start_poses` (around the first given pose, or
    around the free cell of maximum clearance when it gives none).

    Args:
        name_or_path: a name from :data:`BUILTIN_MAPS`, or the path of a YAML file.
        seed: seed of the ``random`` built-in map.

    Returns:
        (grid, start poses (x [m], y [m], yaw [rad])); 8 poses unless the map has no room.

    Raises:
        UnknownMapError: a string that is neither a built-in name nor an existing file.
        MapFormatError: the file is broken, or its start poses are not on connected free cells.

    Inside :func:`given_map` for this name, the given map is returned instead.
    """
    given = _GIVEN.get()
    if given is not None and os.fspath(name_or_path) in given:
        return given[os.fspath(name_or_path)]
    if isinstance(name_or_path, str) and name_or_path in BUILTIN_MAPS:
        bm = builtin_map(name_or_path, seed)
        return bm.grid, bm.start_poses
    path = Path(name_or_path)
    if (
        isinstance(name_or_path, str)
        and path.suffix.lower() not in (".yaml", ".yml")
        and not path.exists()
    ):
        raise UnknownMapError(name_or_path)
    mf = load_map(path)
    grid = mf.grid
    if mf.start_poses:
        cells = [_pose_cell(grid, p) for p in mf.start_poses]
        for pose, rc in zip(mf.start_poses, cells, strict=True):
            if rc is None:
                raise MapFormatError(path, f"start pose {list(pose)} is not on a free cell")
        labels, _ = ndimage.label(grid.free, structure=FOUR)
        if len({int(labels[rc]) for rc in cells if rc is not None}) != 1:
            raise MapFormatError(path, "start poses lie in different connected free regions")
    poses = default_start_poses(grid, START_POSE_COUNT, given=mf.start_poses)
    return grid, poses


def clearance_m(grid: OccupancyGrid) -> _FloatArray:
    """Distance [m] from each free cell's centre to the nearest non-free cell's centre.

    Occupied and unknown cells count as obstacles, and so does everything outside the grid.
    Non-free cells have clearance 0.
    """
    padded = np.pad(grid.free, 1, constant_values=False)
    dist = ndimage.distance_transform_edt(padded)[1:-1, 1:-1]
    return np.asarray(dist, dtype=np.float64) * grid.resolution


def reachable_free(grid: OccupancyGrid, start_poses: Iterable[Sequence[float]]) -> _BoolArray:
    """The free cells 4-connected to the cells of ``start_poses`` ((x [m], y [m], ...)).

    Raises:
        ValueError: a pose lies outside the grid or on a cell that is not free.
    """
    free = grid.free
    labels, _ = ndimage.label(free, structure=FOUR)
    keep: set[int] = set()
    for pose in start_poses:
        rc = _pose_cell(grid, pose)
        if rc is None:
            raise ValueError(f"start pose {list(pose)} is not on a free cell")
        keep.add(int(labels[rc]))
    return np.isin(labels, sorted(keep)) & free


def default_start_poses(
    grid: OccupancyGrid,
    count: int = START_POSE_COUNT,
    *,
    given: Sequence[Pose] = (),
    min_clearance_m: float = 0.5,
    spacing_m: float = 1.0,
) -> tuple[Pose, ...]:
    """A deterministic start area of ``count`` poses.

    The first pose is ``given[0]`` or, without given poses, the centre of the free cell of
    maximum clearance in the largest 4-connected free region (first in row-major order on
    ties). The given poses are kept; the others are the free cells with at least
    ``min_clearance_m`` clearance nearest to the first pose (in the same region, and in the
    same region of cells with that clearance when the first pose has it), at least
    ``spacing_m`` from every pose already chosen. Fewer than ``count`` poses are returned
    only when the region has no room for more.

    Args:
        grid: the map.
        count: number of poses wanted.
        given: poses (x [m], y [m], yaw [rad]) to keep, in order.
        min_clearance_m: clearance [m] of the added poses.
        spacing_m: minimum distance [m] between poses.

    Raises:
        ValueError: the grid has no free cell, or the first given pose is not on one.
    """
    free = grid.free
    if not free.any():
        raise ValueError("the grid has no free cell for a start pose")
    clear = clearance_m(grid)
    labels, _ = ndimage.label(free, structure=FOUR)
    poses: list[Pose] = [(float(p[0]), float(p[1]), float(p[2])) for p in given]
    if poses:
        first = _pose_cell(grid, poses[0])
        if first is None:
            raise ValueError(f"start pose {list(poses[0])} is not on a free cell")
    else:
        sizes = np.bincount(labels.ravel())
        sizes[0] = 0
        region0 = labels == int(np.argmax(sizes))
        flat = int(np.argmax(np.where(region0, clear, -1.0)))
        first = (flat // free.shape[1], flat % free.shape[1])
        poses.append(_pose(grid, first))
    if len(poses) >= count:
        return tuple(poses[:count])

    cand = (labels == labels[first]) & (clear >= min_clearance_m)
    if cand[first]:
        sub, _ = ndimage.label(cand, structure=FOUR)
        cand = sub == sub[first]
    rc = np.argwhere(cand)
    d2 = (rc[:, 0] - first[0]) ** 2 + (rc[:, 1] - first[1]) ** 2
    order = np.lexsort((rc[:, 1], rc[:, 0], d2))
    chosen = [np.array(p[:2], dtype=np.float64) for p in poses]
    min_d2 = spacing_m * spacing_m - 1e-9
    for i in order:
        cell = (int(rc[i, 0]), int(rc[i, 1]))
        xy = np.asarray(grid.cell_to_world(cell), dtype=np.float64)
        if all(float(np.sum((xy - c) ** 2)) >= min_d2 for c in chosen):
            chosen.append(xy)
            poses.append(_pose(grid, cell))
            if len(poses) >= count:
                break
    return tuple(poses)


# -- helpers ---------------------------------------------------------------------------


def _pose(grid: OccupancyGrid, rc: tuple[int, int]) -> Pose:
    x, y = grid.cell_to_world(rc).tolist()
    return (round(float(x), 6), round(float(y), 6), 0.0)


def _pose_cell(grid: OccupancyGrid, pose: Sequence[float]) -> tuple[int, int] | None:
    """The (row, col) of a pose's cell, or ``None`` when it is outside or not free."""
    rc = grid.world_to_cell((float(pose[0]), float(pose[1])))
    if not bool(grid.in_bounds(rc)):
        return None
    cell = (int(rc[0]), int(rc[1]))
    return cell if bool(grid.free[cell]) else None


def _start_cells() -> list[tuple[int, int]]:
    return [(r, c) for r in _START_ROWS for c in _START_COLS]


def _check_connected(name: str, free: _BoolArray, starts: list[tuple[int, int]]) -> None:
    labels, count = ndimage.label(free, structure=FOUR)
    if count != 1 or any(labels[rc] != 1 for rc in starts):
        raise RuntimeError(f"built-in map {name!r}: free space is not one connected region")
    clear = clearance_cells(free) * MAP_RESOLUTION
    if any(clear[rc] < START_CLEARANCE_M for rc in starts):
        raise RuntimeError(f"built-in map {name!r}: a start pose is too close to an obstacle")


# -- grid --------------------------------------------------------------------------------


def _grid_map() -> _BoolArray:
    occ = walls(MAP_ROWS, MAP_COLS)
    block_w, block_h = cells(4.0), cells(3.0)
    nx, ny = 6, 4
    inner_w = MAP_COLS - 2 * WALL
    inner_h = MAP_ROWS - 2 * WALL
    gap_x = (inner_w - nx * block_w) / (nx + 1)  # 36.6 cells = 3.66 m
    gap_y = (inner_h - ny * block_h) / (ny + 1)  # 35.2 cells = 3.52 m
    for i in range(nx):
        c0 = WALL + round(gap_x * (i + 1) + block_w * i)
        for j in range(ny):
            r0 = WALL + round(gap_y * (j + 1) + block_h * j)
            occ[r0 : r0 + block_h, c0 : c0 + block_w] = True
    return occ


# -- random ------------------------------------------------------------------------------


def _random_map(seed: int) -> _BoolArray:
    rng = np.random.default_rng(seed)
    occ = walls(MAP_ROWS, MAP_COLS)
    gap = 1.2  # minimum distance [m] between obstacle cell centres
    xs = centres(MAP_COLS)
    ys = centres(MAP_ROWS)
    # start area plus 1 m margin: obstacles keep `gap` away from it as from any obstacle
    keep_clear = np.zeros_like(occ)
    keep_clear[: _START_ROWS[-1] + 11, : _START_COLS[-1] + 11] = True
    target, placed, attempts = 70, 0, 0
    while placed < target and attempts < 4000:
        attempts += 1
        cx = rng.uniform(0.2, 49.8)
        cy = rng.uniform(0.2, 29.8)
        kind = rng.random()
        is_disc = False
        if kind < 0.45:  # compact rectangle
            hw, hh = rng.uniform(0.25, 2.0), rng.uniform(0.25, 2.0)
        elif kind < 0.65:  # wall-like rectangle
            length, width = rng.uniform(3.0, 8.0), rng.uniform(0.3, 0.6)
            hw, hh = (length / 2, width / 2) if rng.random() < 0.5 else (width / 2, length / 2)
        else:  # disc
            hw = hh = rng.uniform(0.3, 1.8)
            is_disc = True
        reach = max(hw, hh) + gap
        c0, c1 = index_range(cx - reach, cx + reach, MAP_COLS)
        r0, r1 = index_range(cy - reach, cy + reach, MAP_ROWS)
        if c0 >= c1 or r0 >= r1:
            continue
        dx = xs[c0:c1][None, :] - cx
        dy = ys[r0:r1][:, None] - cy
        dist = _disc_distance(dx, dy, hw) if is_disc else _rect_distance(dx, dy, hw, hh)
        body = dist <= 0.0
        zone = dist < gap
        window = (slice(r0, r1), slice(c0, c1))
        if not body.any() or (occ[window] | keep_clear[window])[zone].any():
            continue
        occ[window] |= body
        _, count = ndimage.label(~occ, structure=FOUR)
        if count != 1:  # cannot happen with the gap rule; kept as the guarantee
            occ[window] &= ~body
            continue
        placed += 1
    return occ


def _rect_distance(dx: _FloatArray, dy: _FloatArray, hw: float, hh: float) -> _FloatArray:
    ox = np.maximum(np.abs(dx) - hw, 0.0)
    oy = np.maximum(np.abs(dy) - hh, 0.0)
    inside = (np.abs(dx) <= hw) & (np.abs(dy) <= hh)
    return np.where(inside, -1.0, np.hypot(ox, oy))


def _disc_distance(dx: _FloatArray, dy: _FloatArray, r: float) -> _FloatArray:
    return np.asarray(np.hypot(dx, dy) - r, dtype=np.float64)


# -- campus ------------------------------------------------------------------------------


def _campus_map() -> _BoolArray:
    c = Drawing(MAP_ROWS, MAP_COLS)

    # A: teaching block, rooms either side of an east-west corridor (y 5.4 .. 7.4 m)
    c.room_row((9.0, 1.5, 31.0, 5.4), 5, "x", "N")
    c.room_row((9.0, 7.4, 31.0, 11.0), 4, "x", "S")
    for x in (9.0, 30.8):  # corridor end walls with 1.4 m entrances
        c.fill(x, 5.4, x + 0.2, 7.4)
        c.opening(x, 5.7, x + 0.2, 7.1)

    # B: U-shaped building around a courtyard (x 7 .. 15, y 14 .. 23.5) open to the south;
    # the top rooms of the side wings open into the north wing
    west = c.room_row((2.0, 14.0, 7.0, 28.5), 3, "y", "E")
    c.room_row((6.8, 23.5, 15.2, 28.5), 2, "x", "S")
    east = c.room_row((15.0, 14.0, 20.0, 28.5), 3, "y", "W")
    c.door("S", west[0], w=1.4)  # outside doors
    c.door("E", east[1], w=1.4)
    c.disc(11.0, 18.0, 1.0)  # fountain

    # C: lab wing, rooms either side of a north-south corridor (x 41.6 .. 43.6 m);
    # a two-room suite: the second east room opens only into the third
    c.room_row((36.0, 2.0, 41.6, 27.0), 5, "y", "E")
    lab_east = c.room_row((43.6, 2.0, 48.5, 27.0), 5, "y", "W", no_door=(1,))
    x0, _, _, y1 = lab_east[1]
    c.opening(x0 + 1.8, y1 - 0.1, x0 + 3.0, y1 + 0.1)
    for y in (2.0, 26.8):  # corridor end walls with 1.4 m entrances
        c.fill(41.6, y, 43.6, y + 0.2)
        c.opening(41.9, y, 43.3, y + 0.2)

    # D: hall with four pillars, an office in its north-east corner, two entrances
    hall = (23.0, 17.0, 33.0, 27.5)
    c.box(*hall)
    c.door("S", hall, w=2.0)
    c.door("W", hall, w=1.6)
    for px in (25.0, 27.5):
        for py in (19.5, 22.5):
            c.fill(px, py, px + 0.6, py + 0.6)
    c.fill(29.5, 23.8, 33.0, 24.0)
    c.fill(29.5, 23.8, 29.7, 27.5)
    c.opening(29.5, 25.0, 29.7, 26.2)
    c.rooms += [(26.3, 21.3), (31.3, 25.7)]

    # E: a small pavilion between the teaching block and the lab wing
    pavilion = (32.7, 3.0, 34.9, 8.0)
    c.box(*pavilion)
    c.door("W", pavilion)
    c.rooms.append((33.8, 5.5))

    # trees along the path between the teaching block and the hall
    for x in (22.5, 25.5, 28.5, 31.5, 34.0):
        c.disc(x, 14.0, 0.4)

    occ = c.finish()
    check_rooms("campus", occ, c.rooms, (_START_ROWS[0], _START_COLS[0]), ROBOT_RADIUS_M)
    return occ
