"""Maps on the wire as tiles: what a sender sends, what a receiver rebuilds, and when it
must ask for the whole map.

The cores (simulator, center, clients, recorder) deal in whole maps
(:class:`~rgx.protocol.MapUpdate`). On the bus a map is :class:`~rgx.protocol.MapTiles`:
the tiles that changed since the sender's previous message. :class:`MapWire` sits between
the two, at the edge of a process:

- outgoing, a :class:`TileSender` per map turns each whole map into the tiles that changed,
  and keeps the latest of every tile for a snapshot;
- incoming, a :class:`TileReceiver` per map applies tiles (a tile only when its version is
  newer than the one held, so order does not matter), notices a missed ``seq`` or a sender
  that started again, and says when it needs a snapshot; a map reaches the core only while
  the receiver holds every update up to its latest ``seq``.

Bytes on the bus then grow with what the robots newly see, not with the map's size; a node
that joins late or missed a message asks for a snapshot (a Zenoh query on the map's key,
answered by the sender's queryable: :meth:`MapWire.snapshot`). Pure: no bus, no clock.
"""

from __future__ import annotations

import secrets
import sys
from dataclasses import dataclass, field
from typing import Final

import numpy as np

from rgx.algo.grid import UNKNOWN, OccupancyGrid
from rgx.protocol import (
    MAP_TILE_CELLS,
    GridPayload,
    MapTiles,
    MapUpdate,
    Message,
    tile_grid_shape,
)

__all__ = ["MapWire", "TileReceiver", "TileSender", "changed_tiles"]

MAX_MISSING: Final = 4096
"""Missed ``seq`` numbers a receiver remembers one by one; beyond it, only that it needs a
snapshot."""


def changed_tiles(before: np.ndarray, after: np.ndarray, tile: int) -> np.ndarray:
    """Row-major indices of the tiles whose cells differ between two grids of one shape."""
    rows, cols = after.shape
    tr, tc = tile_grid_shape(rows, cols, tile)
    word = 8 if cols % 8 == 0 and tile % 8 == 0 else 1  # compare 8 cells at once if it fits
    a = np.ascontiguousarray(before)
    b = np.ascontiguousarray(after)
    if word == 8:
        a, b = a.view(np.uint64), b.view(np.uint64)
    diff = a != b
    padded = np.zeros((tr * tile, tc * tile // word), dtype=np.bool_)
    padded[:rows, : diff.shape[1]] = diff
    per_tile = padded.reshape(tr, tile, tc, tile // word).any(axis=(1, 3))
    return np.flatnonzero(per_tile)


def _geometry(grid: OccupancyGrid, tile: int) -> tuple[object, ...]:
    rows, cols = grid.shape
    return (rows, cols, grid.resolution, grid.origin, tile)


class TileSender:
    """The tiles of one map (one ``source``) as it changes.

    Every :meth:`update` is one message, ``seq`` one higher, holding the tiles that differ
    from the previous map (none, if nothing changed: it still tells receivers that they
    missed nothing). A new shape or geometry starts again from an unknown map.
    """

    def __init__(self, source: str, *, tile: int = MAP_TILE_CELLS, epoch: int | None = None):
        self.source = source
        self.tile = tile
        self.epoch = secrets.randbits(62) if epoch is None else epoch
        self.seq = 0
        self.t = 0.0
        """The time of the latest map."""
        self._grid: OccupancyGrid | None = None
        self._geometry: tuple[object, ...] | None = None
        self._versions: np.ndarray = np.zeros(0, dtype=np.int64)

    def update(self, grid: OccupancyGrid, t: float, *, level: int = 1) -> MapTiles:
        """The message for the map ``grid`` (which must not be modified afterwards)."""
        geometry = _geometry(grid, self.tile)
        if geometry != self._geometry or self._grid is None:
            self._geometry = geometry
            tr, tc = tile_grid_shape(*grid.shape, self.tile)
            self._versions = np.zeros(tr * tc, dtype=np.int64)
            before = np.full(grid.shape, UNKNOWN, dtype=np.int8)
        else:
            before = self._grid.data
        if before is grid.data:  # the same map again (a sender's cached one): no change
            changed = np.zeros(0, dtype=np.int64)
        else:
            changed = changed_tiles(before, grid.data, self.tile)
        self.seq += 1
        self._versions[changed] = self.seq
        self._grid, self.t = grid, t
        return MapTiles.of(
            grid, changed.tolist(), [self.seq] * len(changed), source=self.source,
            epoch=self.epoch, seq=self.seq, t=t, tile=self.tile, level=level,
        )  # fmt: skip

    def snapshot(self, t: float | None = None, *, level: int = 1) -> MapTiles | None:
        """Every tile that ever changed, with its version, stamped ``t`` (default: the
        latest map's time); None before the first update."""
        if self._grid is None:
            return None
        t = self.t if t is None else t
        held = np.flatnonzero(self._versions)
        return MapTiles.of(
            self._grid, held.tolist(), self._versions[held].tolist(), source=self.source,
            epoch=self.epoch, seq=self.seq, t=t, full=True, tile=self.tile, level=level,
        )  # fmt: skip


@dataclass
class TileReceiver:
    """One map rebuilt from its tiles.

    ``complete`` while every ``seq`` up to the latest seen has been applied (or covered by
    a snapshot); ``needs_snapshot`` otherwise, or before anything arrived.
    """

    epoch: int | None = None
    geometry: tuple[object, ...] | None = None
    cells: np.ndarray | None = None
    versions: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    seen: int = 0
    """The highest ``seq`` applied."""
    missing: set[int] = field(default_factory=set)
    missing_below: int = 0
    """Every ``seq`` below this that was not applied is missing too (a receiver that
    joined late, or lost count)."""
    t: float = 0.0
    blank: OccupancyGrid | None = None
    """An all-unknown grid of the stream's geometry (checked once, when it starts)."""
    lent: bool = False
    """Whether a grid was handed out since :attr:`cells` was last copied (see
    :meth:`grid`); whether it still shares them is told by :meth:`_shared`."""

    @property
    def complete(self) -> bool:
        return self.cells is not None and not self.missing and self.missing_below <= 1

    @property
    def needs_snapshot(self) -> bool:
        return not self.complete

    def apply(self, msg: MapTiles) -> bool:
        """Apply ``msg``; True if the map changed."""
        if msg.epoch != self.epoch or msg.geometry != self.geometry or self.cells is None:
            if not msg.full and msg.seq <= self.seen and msg.epoch == self.epoch:
                return False  # an old message of a stream given up (a new geometry)
            self._restart(msg)
        if msg.full:
            self.missing = {s for s in self.missing if s > msg.seq}
            if msg.seq >= self.missing_below - 1:
                self.missing_below = 0
        elif msg.seq > self.seen:
            self.missing.update(range(self.seen + 1, msg.seq))
            if len(self.missing) > MAX_MISSING:
                self.missing_below = max(self.missing_below, msg.seq)
                self.missing = set()
        else:
            self.missing.discard(msg.seq)
        if msg.seq >= self.seen:
            self.t = msg.t
        self.seen = max(self.seen, msg.seq)
        assert self.cells is not None
        changed = False
        rows, cols = self.cells.shape
        tc = tile_grid_shape(rows, cols, msg.tile)[1]
        for index, version, cells in msg.tiles():
            if version > self.versions[index]:
                if self.lent and self._shared():
                    # A grid handed out still holds these cells: they become its own.
                    self.cells = self.cells.copy()
                self.lent = False
                r, c = divmod(index, tc)
                window = self.cells[
                    r * msg.tile : r * msg.tile + cells.shape[0],
                    c * msg.tile : c * msg.tile + cells.shape[1],
                ]
                changed |= not np.array_equal(window, cells)
                window[...] = cells
                self.versions[index] = version
        return changed

    def grid(self) -> OccupancyGrid | None:
        """The map as held (None before the first message), read-only: the receiver
        copies its cells before it next changes them (copy on write), so a grid handed out
        never changes, and a map that did not change costs no copy. Its cells are not
        checked again: every tile's were when its message was decoded
        (:class:`~rgx.protocol.MapTiles`). On a 4 M-cell map, that check and a copy per
        message were most of a client's time in a 16-robot team. Once every grid handed
        out (and every array made from its cells) is gone, the cells are written in place:
        a copy of a 4 M-cell map for each message, from each teammate, was a sixth of a
        live client's time and a tenth of the center's in a 16-robot team."""
        if self.cells is None or self.blank is None:
            return None
        view = self.cells.view()
        view.flags.writeable = False
        self.lent = True
        return self.blank.with_valid_data(view)

    def _shared(self) -> bool:
        """Whether anything but this receiver refers to :attr:`cells`. Every array that
        shares a NumPy array's memory (a view, a slice, an array over its buffer) holds a
        reference to it (its ``base``, or the buffer's exporter), so beyond this
        attribute's and the call's own references there is one only while some array may
        still read these cells (CPython's reference counts)."""
        return sys.getrefcount(self.cells) > 2

    def _restart(self, msg: MapTiles) -> None:
        self.epoch = msg.epoch
        self.geometry = msg.geometry
        self.cells = np.full((msg.rows, msg.cols), UNKNOWN, dtype=np.int8)
        self.lent = False
        self.blank = OccupancyGrid(self.cells.copy(), msg.resolution, msg.origin)
        tr, tc = tile_grid_shape(msg.rows, msg.cols, msg.tile)
        self.versions = np.zeros(tr * tc, dtype=np.int64)
        self.seen = 0
        self.missing = set()
        # A stream's first message is seq 1; one met later leaves everything before missing.
        self.missing_below = 0 if msg.full or msg.seq == 1 else msg.seq


@dataclass
class MapWire:
    """The tiles of every map a process sends and receives.

    ``outgoing`` turns a :class:`MapUpdate` into the :class:`MapTiles` to publish (other
    messages pass unchanged); ``incoming`` turns a :class:`MapTiles` from the bus into the
    whole :class:`MapUpdate` a core takes, or None while the map is incomplete (then
    :meth:`wanted` names it); ``snapshot`` answers a query for a map this process sends.
    """

    level: int = 1
    senders: dict[str, TileSender] = field(default_factory=dict)
    receivers: dict[str, TileReceiver] = field(default_factory=dict)

    def outgoing(self, msg: Message) -> Message:
        if not isinstance(msg, MapUpdate):
            return msg
        sender = self.senders.get(msg.source)
        if sender is None:
            sender = self.senders[msg.source] = TileSender(msg.source)
        return sender.update(msg.grid.to_grid(), msg.t, level=self.level)

    def snapshot(self, source: str, t: float | None = None) -> MapTiles | None:
        sender = self.senders.get(source)
        return sender.snapshot(t, level=self.level) if sender is not None else None

    def incoming(self, msg: MapTiles) -> MapUpdate | None:
        receiver = self.receivers.setdefault(msg.source, TileReceiver())
        receiver.apply(msg)
        if not receiver.complete:
            return None
        grid = receiver.grid()
        assert grid is not None
        return MapUpdate(
            source=msg.source, seq=receiver.seen, t=receiver.t, grid=GridPayload.wrap(grid)
        )

    def wanted(self) -> list[str]:
        """The maps received in part, whose snapshot to ask for."""
        return sorted(s for s, r in self.receivers.items() if r.needs_snapshot)
