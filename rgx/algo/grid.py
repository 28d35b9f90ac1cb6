"""Occupancy grid: a numpy array of cell states with its geometry.

Conventions (used everywhere in rgx):

* ``data[row, col]`` with ``row`` growing with world *y* and ``col`` with world *x*
  (row 0 is the lowest y; map files store the top row first and are flipped on I/O).
* Cell states follow ROS ``nav_msgs/OccupancyGrid``: ``FREE = 0``, ``OCCUPIED = 100``,
  ``UNKNOWN = -1``, stored as ``int8``. No other values are allowed.
* ``resolution`` is metres per cell; ``origin`` is the world pose (x [m], y [m], yaw [rad])
  of the lower-left corner of cell (0, 0), as in map_server.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Final

import numpy as np
import numpy.typing as npt

from rgx.algo.kernels import valid_cells

FREE: Final = np.int8(0)
OCCUPIED: Final = np.int8(100)
UNKNOWN: Final = np.int8(-1)
assert UNKNOWN < FREE < OCCUPIED, "merging grids takes the larger state"

CellArray = npt.NDArray[np.int8]
BoolArray = npt.NDArray[np.bool_]
FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]


class GridError(ValueError):
    """An occupancy grid was built from inconsistent values."""


@dataclass(frozen=True, eq=False)
class OccupancyGrid:
    """A 2D occupancy grid.

    Attributes:
        data: ``int8`` array of shape (rows, cols) holding FREE, OCCUPIED or UNKNOWN.
        resolution: cell side length in metres (> 0).
        origin: world pose (x [m], y [m], yaw [rad]) of the lower-left corner of cell (0, 0).
    """

    data: CellArray
    resolution: float
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    _cos: float = field(init=False, repr=False)
    _sin: float = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not isinstance(self.data, np.ndarray) or self.data.ndim != 2:
            raise GridError("grid data must be a 2D numpy array")
        if self.data.dtype != np.int8:
            raise GridError(f"grid data must be int8, got {self.data.dtype}")
        if self.data.shape[0] == 0 or self.data.shape[1] == 0:
            raise GridError(f"grid must have at least one cell, got shape {self.data.shape}")
        if not (math.isfinite(self.resolution) and self.resolution > 0):
            raise GridError(
                f"resolution must be a positive number of metres, got {self.resolution}"
            )
        if len(self.origin) != 3 or not all(math.isfinite(v) for v in self.origin):
            raise GridError(f"origin must be three finite numbers (x, y, yaw), got {self.origin}")
        if not valid_cells(self.data):
            bad = ~((self.data == FREE) | (self.data == OCCUPIED) | (self.data == UNKNOWN))
            values = np.unique(self.data[bad])[:5].tolist()
            raise GridError(f"grid holds values other than 0, 100 and -1: {values}")
        object.__setattr__(self, "origin", tuple(float(v) for v in self.origin))
        object.__setattr__(self, "_cos", math.cos(self.origin[2]))
        object.__setattr__(self, "_sin", math.sin(self.origin[2]))

    # -- construction -----------------------------------------------------------------
    @classmethod
    def unknown_like(cls, other: OccupancyGrid) -> OccupancyGrid:
        """An all-unknown grid with the geometry of ``other``."""
        return cls(np.full_like(other.data, UNKNOWN), other.resolution, other.origin)

    def with_data(self, data: CellArray) -> OccupancyGrid:
        """A grid with the same geometry and new cell states."""
        return OccupancyGrid(data, self.resolution, self.origin)

    def same_geometry(self, other: OccupancyGrid) -> bool:
        """Same shape, resolution and origin (cells of both are the same places)."""
        return (
            self.shape == other.shape
            and self.resolution == other.resolution
            and self.origin == other.origin
        )

    def merged_with(self, other: OccupancyGrid) -> OccupancyGrid:
        """This map with what ``other`` knows added: a cell unknown here takes ``other``'s
        state, and a cell occupied in ``other`` is occupied. GridError if the geometries
        differ."""
        if not self.same_geometry(other):
            raise GridError("cannot merge grids of different shape, resolution or origin")
        # That rule is the larger state of the two, as UNKNOWN < FREE < OCCUPIED: one pass.
        return self.with_valid_data(np.maximum(self.data, other.data))

    def with_valid_data(self, data: CellArray) -> OccupancyGrid:
        """:meth:`with_data` for ``int8`` cells that the caller knows to be valid states:
        made from valid grids' cells by an operation that keeps every cell valid (the
        maximum of two, a choice between them), or checked already (the tiles of a map
        message). The check of every cell is skipped: on a 4 M-cell map it was a sixth
        of a 16-robot benchmark run, and the simulator's copies of its robots' maps a
        twentieth. Data from outside (a file, a message) goes through :meth:`with_data`."""
        out = object.__new__(OccupancyGrid)
        for name, value in (
            ("data", data),
            ("resolution", self.resolution),
            ("origin", self.origin),
            ("_cos", self._cos),
            ("_sin", self._sin),
        ):
            object.__setattr__(out, name, value)
        return out

    # -- geometry ---------------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int]:
        """(rows, cols)."""
        return (int(self.data.shape[0]), int(self.data.shape[1]))

    @property
    def width_m(self) -> float:
        return float(self.data.shape[1] * self.resolution)

    @property
    def height_m(self) -> float:
        return float(self.data.shape[0] * self.resolution)

    @property
    def cell_area_m2(self) -> float:
        return self.resolution * self.resolution

    def world_to_cell(self, xy: npt.ArrayLike) -> IntArray:
        """World points (..., 2) [m] to integer cells (..., 2) as (row, col).

        Cells outside the grid are returned as they are; see :meth:`in_bounds`.
        """
        p = np.asarray(xy, dtype=np.float64)
        inv = 1.0 / self.resolution
        if self.origin[2] == 0.0:
            out = np.empty(p.shape, dtype=np.intp)
            out[..., 0] = np.floor((p[..., 1] - self.origin[1]) * inv)
            out[..., 1] = np.floor((p[..., 0] - self.origin[0]) * inv)
            return out
        dx = p[..., 0] - self.origin[0]
        dy = p[..., 1] - self.origin[1]
        lx = self._cos * dx + self._sin * dy
        ly = -self._sin * dx + self._cos * dy
        col = np.floor(lx * inv).astype(np.intp)
        row = np.floor(ly * inv).astype(np.intp)
        return np.stack([row, col], axis=-1)

    def cell_to_world(self, rc: npt.ArrayLike) -> FloatArray:
        """Cells (..., 2) as (row, col) to the world coordinates (..., 2) [m] of their centres."""
        c = np.asarray(rc, dtype=np.float64)
        lx = (c[..., 1] + 0.5) * self.resolution
        ly = (c[..., 0] + 0.5) * self.resolution
        x = self.origin[0] + self._cos * lx - self._sin * ly
        y = self.origin[1] + self._sin * lx + self._cos * ly
        return np.stack([x, y], axis=-1)

    def world_to_continuous(self, xy: npt.ArrayLike) -> FloatArray:
        """World points (..., 2) [m] to continuous cell coordinates (..., 2) as (row, col);
        cell (r, c) spans [r, r + 1) x [c, c + 1)."""
        p = np.asarray(xy, dtype=np.float64)
        inv = 1.0 / self.resolution
        dx = p[..., 0] - self.origin[0]
        dy = p[..., 1] - self.origin[1]
        if self.origin[2] == 0.0:
            return np.stack([dy * inv, dx * inv], axis=-1)
        lx = self._cos * dx + self._sin * dy
        ly = -self._sin * dx + self._cos * dy
        return np.stack([ly * inv, lx * inv], axis=-1)

    def segment_cells(
        self, a_xy: npt.ArrayLike, b_xy: npt.ArrayLike, spacing_cells: float = 0.5
    ) -> tuple[IntArray, BoolArray]:
        """Cells crossed by segments ``a[i] -> b[i]`` (world metres), sampled every
        ``spacing_cells`` cells, ends included.

        The samples of a segment depend only on the segment (not on its direction nor on
        the other segments of the batch), so a check gives the same answer every time.
        Returns (flat cell indices (m, k), inside (m, k)); outside samples carry a clipped
        index and ``inside`` False. Rows are padded by repeating the far end.
        """
        a = self.world_to_continuous(np.asarray(a_xy, dtype=np.float64).reshape(-1, 2))
        b = self.world_to_continuous(np.asarray(b_xy, dtype=np.float64).reshape(-1, 2))
        m = a.shape[0]
        if m == 0:
            return np.zeros((0, 2), dtype=np.intp), np.zeros((0, 2), dtype=bool)
        swap = (a[:, 0] > b[:, 0]) | ((a[:, 0] == b[:, 0]) & (a[:, 1] > b[:, 1]))
        start = np.where(swap[:, None], b, a)
        d = np.where(swap[:, None], a, b) - start
        length = np.sqrt((d * d).sum(axis=1))
        unit = d / np.maximum(length, 1e-12)[:, None]
        k = max(2, math.ceil(float(length.max()) / spacing_cells) + 1)
        along = np.minimum(np.arange(k) * spacing_cells, length[:, None])
        rows_n, cols_n = self.shape
        r = np.floor(start[:, 0:1] + unit[:, 0:1] * along).astype(np.intp)
        c = np.floor(start[:, 1:2] + unit[:, 1:2] * along).astype(np.intp)
        inside = (r >= 0) & (r < rows_n) & (c >= 0) & (c < cols_n)
        np.clip(r, 0, rows_n - 1, out=r)
        np.clip(c, 0, cols_n - 1, out=c)
        return r * cols_n + c, inside

    def in_bounds(self, rc: npt.ArrayLike) -> BoolArray:
        """Whether cells (..., 2) as (row, col) lie inside the grid."""
        c = np.asarray(rc)
        rows, cols = self.shape
        return (c[..., 0] >= 0) & (c[..., 0] < rows) & (c[..., 1] >= 0) & (c[..., 1] < cols)

    # -- states -----------------------------------------------------------------------
    @property
    def free(self) -> BoolArray:
        return np.asarray(self.data == FREE, dtype=bool)

    @property
    def occupied(self) -> BoolArray:
        return np.asarray(self.data == OCCUPIED, dtype=bool)

    @property
    def unknown(self) -> BoolArray:
        return np.asarray(self.data == UNKNOWN, dtype=bool)

    @property
    def area_m2(self) -> float:
        """The whole grid's area, square metres."""
        return self.shape[0] * self.shape[1] * self.cell_area_m2

    def known_area_m2(self) -> float:
        """Area of cells that are free or occupied, in square metres."""
        return float(np.count_nonzero(~self.unknown)) * self.cell_area_m2


def mostly_within(inner: BoolArray, outer: BoolArray, share: float = 0.5) -> bool:
    """Whether at least ``share`` of the cells of ``inner`` lie in ``outer`` (False for an
    empty ``inner`` or masks of different shapes)."""
    if inner.shape != outer.shape:
        return False
    cells = int(np.count_nonzero(inner))
    return cells > 0 and int(np.count_nonzero(inner & outer)) >= share * cells


def merge_grids(grids: Iterable[OccupancyGrid | None]) -> OccupancyGrid | None:
    """What the grids know together (see :meth:`OccupancyGrid.merged_with`), in the geometry
    of the first; None entries and grids of another geometry are left out; None if none."""
    merged: OccupancyGrid | None = None
    for g in grids:
        if g is None:
            continue
        if merged is None:
            merged = g
        elif g.same_geometry(merged):
            merged = merged.merged_with(g)
    return merged


def grid_from_strings(rows: list[str], resolution: float = 1.0) -> OccupancyGrid:
    """Build a grid from text, for tests and examples.

    ``.`` is free, ``#`` occupied and ``?`` unknown. The *first* string is the *top* row
    (largest y), as a reader sees it.
    """
    table = {".": FREE, "#": OCCUPIED, "?": UNKNOWN}
    if not rows or len({len(r) for r in rows}) != 1:
        raise GridError("rows must be non-empty strings of equal length")
    try:
        data = np.array([[table[ch] for ch in r] for r in reversed(rows)], dtype=np.int8)
    except KeyError as exc:
        raise GridError(f"unknown cell character {exc.args[0]!r}; use '.', '#' or '?'") from None
    return OccupancyGrid(data, resolution)
