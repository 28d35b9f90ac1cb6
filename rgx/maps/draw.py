"""Drawing ground-truth maps in metres on a 0.1 m grid (the built-in maps' generators).

Occupancy is a boolean array, True for an obstacle, row 0 at y = 0. Rectangles are
[x0, x1) x [y0, y1) in metres. The helpers are pure and deterministic.
"""

from __future__ import annotations

import math
from typing import Final

import numpy as np
import numpy.typing as npt
from scipy import ndimage

__all__ = ["FOUR", "RESOLUTION", "WALL", "Drawing", "cells", "centres", "clearance_cells"]

RESOLUTION: Final = 0.1
"""Cell size of every built-in map [m]."""
WALL: Final = 2
"""Outer and building wall thickness [cells] = 0.2 m."""
FOUR: Final = ndimage.generate_binary_structure(2, 1)

BoolArray = npt.NDArray[np.bool_]
FloatArray = npt.NDArray[np.float64]


def cells(metres: float) -> int:
    """A length [m] in cells."""
    return round(metres / RESOLUTION)


def centres(n: int) -> FloatArray:
    """Cell-centre coordinates [m] along one axis."""
    return (np.arange(n, dtype=np.float64) + 0.5) * RESOLUTION


def index_range(lo: float, hi: float, n: int) -> tuple[int, int]:
    """The cells [first, last) of an axis of ``n`` cells that [lo, hi] metres touches."""
    return max(0, math.floor(lo / RESOLUTION)), min(n, math.ceil(hi / RESOLUTION) + 1)


def clearance_cells(free: BoolArray) -> FloatArray:
    """Distance [cells] from each free cell to the nearest obstacle or the map's edge."""
    padded = np.pad(free, 1, constant_values=False)
    return np.asarray(ndimage.distance_transform_edt(padded)[1:-1, 1:-1], dtype=np.float64)


def walls(rows: int, cols: int) -> BoolArray:
    """An empty map of ``rows`` x ``cols`` cells closed by 0.2 m outer walls."""
    occ = np.zeros((rows, cols), dtype=np.bool_)
    occ[:WALL, :] = True
    occ[-WALL:, :] = True
    occ[:, :WALL] = True
    occ[:, -WALL:] = True
    return occ


class Drawing:
    """A map being drawn: walls at once; openings (doors) are collected and cut by
    :meth:`finish`, so a wall drawn later never closes an earlier door. ``rooms`` collects
    room centres [m] for :meth:`check_rooms`."""

    def __init__(self, rows: int, cols: int) -> None:
        self.occ = walls(rows, cols)
        self.openings: list[tuple[float, float, float, float]] = []
        self.rooms: list[tuple[float, float]] = []

    def fill(self, x0: float, y0: float, x1: float, y1: float) -> None:
        self.occ[cells(y0) : cells(y1), cells(x0) : cells(x1)] = True

    def opening(self, x0: float, y0: float, x1: float, y1: float) -> None:
        self.openings.append((x0, y0, x1, y1))

    def box(self, x0: float, y0: float, x1: float, y1: float, t: float = 0.2) -> None:
        """Walls of thickness ``t`` [m] just inside the rectangle."""
        self.fill(x0, y0, x1, y0 + t)
        self.fill(x0, y1 - t, x1, y1)
        self.fill(x0, y0, x0 + t, y1)
        self.fill(x1 - t, y0, x1, y1)

    def door(self, side: str, room: tuple[float, float, float, float], w: float = 1.2) -> None:
        """A ``w`` [m] gap in the middle of the ``side`` wall (N, S, E, W) of ``room``."""
        x0, y0, x1, y1 = room
        t = 0.2
        mx, my = (x0 + x1) / 2, (y0 + y1) / 2
        if side == "S":
            self.opening(mx - w / 2, y0, mx + w / 2, y0 + t)
        elif side == "N":
            self.opening(mx - w / 2, y1 - t, mx + w / 2, y1)
        elif side == "W":
            self.opening(x0, my - w / 2, x0 + t, my + w / 2)
        else:
            self.opening(x1 - t, my - w / 2, x1, my + w / 2)

    def room_row(
        self,
        box: tuple[float, float, float, float],
        n: int,
        along: str,
        doors: str,
        *,
        no_door: tuple[int, ...] = (),
    ) -> list[tuple[float, float, float, float]]:
        """``n`` equal rooms side by side ``along`` x or y in ``box``, each with a 1.2 m door
        in its ``doors`` wall (except the rooms listed in ``no_door``)."""
        x0, y0, x1, y1 = box
        self.box(x0, y0, x1, y1)
        rooms = []
        for i in range(n):
            if along == "x":
                a, b = x0 + (x1 - x0) * i / n, x0 + (x1 - x0) * (i + 1) / n
                room = (a, y0, b, y1)
                if i > 0:
                    self.fill(a - 0.1, y0, a + 0.1, y1)
            else:
                a, b = y0 + (y1 - y0) * i / n, y0 + (y1 - y0) * (i + 1) / n
                room = (x0, a, x1, b)
                if i > 0:
                    self.fill(x0, a - 0.1, x1, a + 0.1)
            rooms.append(room)
            if i not in no_door:
                self.door(doors, room)
            self.rooms.append(((room[0] + room[2]) / 2, (room[1] + room[3]) / 2))
        return rooms

    def disc(self, cx: float, cy: float, r: float) -> None:
        rows, cols = self.occ.shape
        c0, c1 = index_range(cx - r, cx + r, cols)
        r0, r1 = index_range(cy - r, cy + r, rows)
        xs = centres(cols)[c0:c1]
        ys = centres(rows)[r0:r1]
        self.occ[r0:r1, c0:c1] |= (xs[None, :] - cx) ** 2 + (ys[:, None] - cy) ** 2 <= r * r

    def finish(self) -> BoolArray:
        for x0, y0, x1, y1 in self.openings:
            self.occ[cells(y0) : cells(y1), cells(x0) : cells(x1)] = False
        return self.occ


def check_rooms(
    name: str,
    occ: BoolArray,
    rooms: list[tuple[float, float]],
    start: tuple[int, int],
    radius_m: float,
) -> None:
    """Every room centre [m] is reachable from the ``start`` cell by a robot of
    ``radius_m`` (with 0.05 m to spare); RuntimeError names the first that is not."""
    cspace = clearance_cells(~occ) * RESOLUTION >= radius_m + 0.05
    labels, _ = ndimage.label(cspace, structure=FOUR)
    first = labels[start]
    for x, y in rooms:
        rc = (int(y / RESOLUTION), int(x / RESOLUTION))
        if first == 0 or labels[rc] != first:
            raise RuntimeError(f"{name}: the room at ({x:.1f}, {y:.1f}) m is not reachable")
