"""The large built-in worlds: 200 m x 200 m at 0.1 m/cell (2000 x 2000 cells).

``warehouse``
    A distribution centre: a dock hall along the south wall (pillars, pallet stacks), dock
    doors into a rack hall of four zones (rack rows east-west in two, north-south in two,
    3 m aisles, cross aisles, an 8 m main aisle each way, a closed cold store) and an office
    wing along the north wall (two rows of rooms on a corridor, a canteen with tables).
``hospital``
    A hospital campus: nine buildings outdoors, each with rooms on both sides of a corridor
    and entrances at both corridor ends and in the middle, a hall with pillars, a car park
    and rows of trees along the paths.

Both are generated in code and the same every time. Their start area is 32 poses (yaw 0)
1.0 m apart in a 4 x 8 block near the lower-left corner, x = 1.55..8.55 m,
y = 1.55..4.55 m, row by row (a team of k takes the first k), each at least 0.8 m from any
obstacle. Their free space is one 4-connected region, and every room can be reached by a
robot of 0.3 m radius (the generators check both).
"""

from __future__ import annotations

from typing import Final

import numpy as np

from rgx.maps.draw import Drawing, check_rooms

__all__ = ["LARGE_COLS", "LARGE_MAPS", "LARGE_ROWS", "LARGE_START_CELLS", "large_map"]

LARGE_MAPS: Final[tuple[str, ...]] = ("warehouse", "hospital")
LARGE_COLS: Final = 2000
LARGE_ROWS: Final = 2000
LARGE_START_CELLS: Final[tuple[tuple[int, int], ...]] = tuple(
    (r, c) for r in (15, 25, 35, 45) for c in (15, 25, 35, 45, 55, 65, 75, 85)
)
"""(row, col) of the 32 start poses, row by row."""

_RADIUS_M: Final = 0.3
_START_BLOCK: Final = (0.0, 0.0, 12.0, 8.0)  # kept clear of obstacles [m]


def large_map(name: str) -> np.ndarray:
    """The occupancy (True = obstacle) of a large built-in map."""
    d = Drawing(LARGE_ROWS, LARGE_COLS)
    if name == "warehouse":
        _warehouse(d)
    elif name == "hospital":
        _hospital(d)
    else:
        raise ValueError(f"not a large built-in map: {name!r}")
    occ = d.finish()
    check_rooms(name, occ, d.rooms, LARGE_START_CELLS[0], _RADIUS_M)
    return occ


# -- warehouse ---------------------------------------------------------------------------


def _warehouse(d: Drawing) -> None:
    # Dock hall (y < 24): pillars on a 15 m grid, pallet stacks by the dock wall.
    for x in np.arange(22.0, 190.0, 15.0):
        for y in (8.0, 16.0):
            d.fill(x, y, x + 0.6, y + 0.6)
    for x in np.arange(30.0, 186.0, 12.0):
        d.fill(x, 1.5, x + 1.2, 2.7)
        d.fill(x + 2.0, 1.5, x + 3.2, 2.7)
    # The dock wall at y = 24, a 6 m dock door every 20 m.
    d.fill(0.0, 24.0, 200.0, 24.2)
    for x in np.arange(7.0, 200.0, 20.0):
        d.opening(x, 24.0, x + 6.0, 24.2)
    # Rack hall: four zones around 8 m main aisles (x 96..104, y 92..100).
    _racks(d, (4.0, 28.0, 94.0, 90.0), along="x")
    _racks(d, (106.0, 28.0, 196.0, 90.0), along="y")
    _racks(d, (4.0, 102.0, 94.0, 158.0), along="y")
    _racks(d, (106.0, 124.0, 196.0, 158.0), along="x")
    cold = (110.0, 102.0, 150.0, 120.0)  # a cold store with one door
    d.box(*cold)
    d.door("W", cold, w=2.4)
    d.rooms.append((130.0, 111.0))
    # Office wing (y > 162): the wall with three openings, rooms on a corridor, a canteen.
    d.fill(0.0, 162.0, 200.0, 162.2)
    for x in (40.0, 98.0, 160.0):
        d.opening(x, 162.0, x + 4.0, 162.2)
    d.room_row((4.0, 165.0, 100.0, 176.0), 16, "x", "N")
    d.room_row((4.0, 178.4, 100.0, 190.0), 16, "x", "S")
    for x in np.arange(110.0, 190.0, 6.0):  # canteen tables
        for y in (170.0, 178.0, 186.0):
            d.fill(x, y, x + 2.0, y + 1.0)


def _racks(d: Drawing, zone: tuple[float, float, float, float], along: str) -> None:
    """Double racks 1.2 m deep at a 4.2 m pitch (3 m aisles), in segments of at most
    20 m with 4 m cross aisles between them, filling ``zone``."""
    x0, y0, x1, y1 = zone
    depth, pitch, seg, cross = 1.2, 4.2, 20.0, 4.0
    lo, hi = (x0, x1) if along == "x" else (y0, y1)
    a0, a1 = (y0, y1) if along == "x" else (x0, x1)
    spans = []
    s = lo
    while s + 6.0 <= hi:
        e = min(s + seg, hi)
        spans.append((s, e))
        s = e + cross
    for a in np.arange(a0 + 3.0, a1 - depth, pitch):
        for s, e in spans:
            if along == "x":
                d.fill(s, a, e, a + depth)
            else:
                d.fill(a, s, a + depth, e)


# -- hospital ----------------------------------------------------------------------------


def _hospital(d: Drawing) -> None:
    wings = [
        (20.0, 20.0, 70.0, "x"),
        (110.0, 20.0, 70.0, "x"),
        (20.0, 50.0, 60.0, "y"),
        (70.0, 50.0, 64.0, "y"),
        (118.0, 50.0, 64.0, "y"),
        (165.0, 50.0, 60.0, "y"),
        (30.0, 140.0, 56.0, "x"),
        (120.0, 145.0, 60.0, "x"),
        (20.0, 172.0, 48.0, "x"),
    ]
    for x, y, length, along in wings:
        _wing(d, x, y, length, along)
    hall = (88.0, 160.0, 114.0, 190.0)  # a hall with pillars and three entrances
    d.box(*hall)
    d.door("S", hall, w=3.0)
    d.door("W", hall, w=2.0)
    d.door("E", hall, w=2.0)
    for px in (94.0, 101.0, 108.0):
        for py in (168.0, 175.0, 182.0):
            d.fill(px, py, px + 0.6, py + 0.6)
    d.rooms.append((101.0, 171.5))
    for x in np.arange(92.0, 112.0, 3.0):  # car park: two rows of cars
        for y in (100.0, 112.0):
            d.fill(x, y, x + 1.8, y + 4.5)
    for x in np.arange(14.0, 196.0, 8.0):  # trees along the paths
        for y in (42.0, 130.0):
            if not 86.0 <= x <= 116.0 or y != 130.0:
                d.disc(x, y, 0.4)
    for y in np.arange(46.0, 138.0, 8.0):  # and between the east wings
        d.disc(150.0, y, 0.4)


def _wing(d: Drawing, x: float, y: float, length: float, along: str) -> None:
    """A building of rooms (5 m deep, about 4 m wide, a 1.2 m door each) on both sides of a
    2.4 m corridor ``length`` m long ``along`` x or y from its corner (x, y); 1.6 m
    entrances at both corridor ends, and a lobby half way along with a 2 m door outside and
    one onto the corridor."""
    depth, corridor = 5.0, 2.4
    n = max(1, round(length / 4.0))
    if along == "x":
        south = (x, y, x + length, y + depth)
        north = (x, y + depth + corridor, x + length, y + 2 * depth + corridor)
        d.room_row(south, n, "x", "N", no_door=(n // 2,))
        d.room_row(north, n, "x", "S")
        c0, c1 = y + depth, y + depth + corridor
        for ex in (x, x + length - 0.2):
            d.fill(ex, c0, ex + 0.2, c1)
            d.opening(ex, c0 + 0.4, ex + 0.2, c1 - 0.4)
        mid = x + length * (n // 2 + 0.5) / n  # the middle south room is a lobby
        d.opening(mid - 1.0, y, mid + 1.0, y + 0.2)
        d.opening(mid - 1.0, c0 - 0.2, mid + 1.0, c0)
    else:
        west = (x, y, x + depth, y + length)
        east = (x + depth + corridor, y, x + 2 * depth + corridor, y + length)
        d.room_row(west, n, "y", "E", no_door=(n // 2,))
        d.room_row(east, n, "y", "W")
        c0, c1 = x + depth, x + depth + corridor
        for ey in (y, y + length - 0.2):
            d.fill(c0, ey, c1, ey + 0.2)
            d.opening(c0 + 0.4, ey, c1 - 0.4, ey + 0.2)
        mid = y + length * (n // 2 + 0.5) / n  # the middle west room is a lobby
        d.opening(x, mid - 1.0, x + 0.2, mid + 1.0)
        d.opening(c0 - 0.2, mid - 1.0, c0, mid + 1.0)
