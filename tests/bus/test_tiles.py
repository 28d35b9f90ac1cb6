"""Maps as tiles: what a sender sends, what a receiver rebuilds, and when it asks again."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rgx.algo.grid import FREE, OCCUPIED, UNKNOWN, OccupancyGrid
from rgx.protocol import (
    GridPayload,
    MapTiles,
    MapUpdate,
    ProtocolError,
    decode,
    encode,
)
from rgx.transport.tiles import MapWire, TileReceiver, TileSender, changed_tiles


def _maps(rng: np.random.Generator, shape: tuple[int, int], steps: int) -> list[OccupancyGrid]:
    """A map being explored: each step reveals a random rectangle (and may redraw cells)."""
    cells = np.full(shape, UNKNOWN, dtype=np.int8)
    out = []
    for _ in range(steps):
        r0, c0 = int(rng.integers(0, shape[0])), int(rng.integers(0, shape[1]))
        h, w = int(rng.integers(1, 40)), int(rng.integers(1, 40))
        cells[r0 : r0 + h, c0 : c0 + w] = rng.choice([FREE, OCCUPIED], size=(1, 1))
        out.append(OccupancyGrid(cells.copy(), 0.1, (1.0, -2.0, 0.0)))
    return out


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    rows=st.integers(1, 150),
    cols=st.integers(1, 150),
    steps=st.integers(1, 12),
    data=st.data(),
)
def test_tile_updates_in_any_order_with_losses_converge_after_a_snapshot(
    seed, rows, cols, steps, data
) -> None:
    rng = np.random.default_rng(seed)
    maps = _maps(rng, (rows, cols), steps)
    sender = TileSender("r1", tile=32)
    wire = [encode(sender.update(g, float(i))) for i, g in enumerate(maps)]
    kept = data.draw(st.lists(st.sampled_from(range(len(wire))), unique=True), label="kept")
    order = data.draw(st.permutations(kept), label="order")
    receiver = TileReceiver()
    for i in order:
        receiver.apply(decode(wire[i], MapTiles))
    if receiver.complete:  # it may say so only when it holds the sender's map
        held = receiver.grid()
        assert held is not None
        np.testing.assert_array_equal(held.data, maps[receiver.seen - 1].data)
    if sorted(kept) != list(range(len(wire))) and max(kept, default=-1) == len(wire) - 1:
        assert receiver.needs_snapshot  # it noticed the loss
    snap = sender.snapshot(99.0)
    assert snap is not None
    receiver.apply(decode(encode(snap), MapTiles))
    assert receiver.complete
    held = receiver.grid()
    assert held is not None
    np.testing.assert_array_equal(held.data, maps[-1].data)
    assert (held.resolution, held.origin) == (0.1, (1.0, -2.0, 0.0))


def test_a_restarted_sender_is_a_new_stream() -> None:
    rng = np.random.default_rng(3)
    maps = _maps(rng, (70, 90), 6)
    first, second = TileSender("r1", epoch=1), TileSender("r1", epoch=2)
    receiver = TileReceiver()
    for g in maps[:4]:
        receiver.apply(first.update(g, 0.0))
    assert receiver.complete
    receiver.apply(second.update(maps[5], 1.0))  # seq 1 of the new stream: whole
    assert receiver.complete and receiver.epoch == 2
    np.testing.assert_array_equal(receiver.grid().data, maps[5].data)


def test_a_late_joiner_waits_for_the_snapshot() -> None:
    maps = _maps(np.random.default_rng(4), (64, 64), 5)
    sender, wire = TileSender("global"), MapWire()
    for g in maps[:4]:
        sender.update(g, 0.0)
    assert wire.incoming(sender.update(maps[4], 1.0)) is None
    assert wire.wanted() == ["global"]
    snap = sender.snapshot(1.0)
    assert snap is not None
    got = wire.incoming(snap)
    assert isinstance(got, MapUpdate) and wire.wanted() == []
    np.testing.assert_array_equal(got.grid.to_grid().data, maps[4].data)


def test_unchanged_maps_cost_a_header_and_changes_cost_their_tiles() -> None:
    cells = np.full((2000, 2000), UNKNOWN, dtype=np.int8)
    sender = TileSender("r1")
    assert len(sender.update(OccupancyGrid(cells.copy(), 0.1), 0.0).tiles()) == 0
    cells[1000:1100, 1000:1100] = FREE  # 10 m x 10 m newly seen
    msg = sender.update(OccupancyGrid(cells.copy(), 0.1), 0.5)
    assert len(msg.tiles()) == 9  # 3 x 3 tiles of 64 cells
    whole = len(GridPayload.from_grid(OccupancyGrid(cells, 0.1)).data)
    assert len(encode(msg)) < whole / 3
    again = sender.update(OccupancyGrid(cells.copy(), 0.1), 1.0)
    assert len(again.tiles()) == 0 and len(encode(again)) < 200


def test_changed_tiles_finds_edge_tiles() -> None:
    a = np.full((301, 503), UNKNOWN, dtype=np.int8)
    b = a.copy()
    b[300, 502] = FREE
    b[0, 0] = OCCUPIED
    assert changed_tiles(a, b, 64).tolist() == [0, 39]
    assert changed_tiles(a, b, 10).tolist() == [0, 30 * 51 + 50]


@pytest.mark.parametrize(
    ("change", "problem"),
    [
        ({"indices": b"\x01\x00\x00"}, "uint32"),
        (
            {
                "indices": np.array([5, 2], "<u4").tobytes(),
                "versions": np.array([1, 1], "<u4").tobytes(),
            },
            "increase",
        ),
        ({"versions": np.array([9], "<u4").tobytes()}, "versions"),
        ({"data": b"not zlib"}, "zlib"),
        ({"rows": 6000, "cols": 6000}, "too large"),
    ],
)
def test_bad_tile_messages_are_refused(change, problem) -> None:
    grid = OccupancyGrid(np.zeros((100, 100), dtype=np.int8), 0.1)
    good = MapTiles.of(grid, [0], [1], source="r1", epoch=1, seq=1, t=0.0)
    body = good.model_dump() | change
    bad = encode(MapTiles.model_construct(**body))
    with pytest.raises(ProtocolError, match=problem):
        decode(bad, MapTiles)


def test_tile_cells_must_be_occupancy_values() -> None:
    grid = OccupancyGrid(np.zeros((10, 10), dtype=np.int8), 0.1)
    good = MapTiles.of(grid, [0], [1], source="r1", epoch=1, seq=1, t=0.0, tile=8)
    import zlib

    body = good.model_dump() | {"data": zlib.compress(b"\x07" * 64)}
    with pytest.raises(ProtocolError, match="-1"):
        decode(encode(MapTiles.model_construct(**body)), MapTiles)


def _a_first_map() -> tuple[TileSender, TileReceiver, OccupancyGrid, np.ndarray]:
    """A sender and a receiver that took its first map (a free corner), the map's blank
    grid and the cells sent."""
    sender, receiver = TileSender("r1"), TileReceiver()
    grid = OccupancyGrid(np.full((100, 130), UNKNOWN, np.int8), 0.1)
    data = grid.data.copy()
    data[:10, :10] = FREE
    receiver.apply(sender.update(grid.with_data(data.copy()), 1.0))
    return sender, receiver, grid, data


def test_a_map_handed_out_never_changes_and_an_unchanged_map_is_not_copied() -> None:
    sender, receiver, grid, data = _a_first_map()
    first = receiver.grid()
    assert first is not None and not first.data.flags.writeable
    receiver.apply(sender.update(grid.with_data(data.copy()), 2.0))  # nothing changed
    same = receiver.grid()
    assert same is not None and np.shares_memory(same.data, first.data), "no copy"
    data[50:60, 100:120] = OCCUPIED
    receiver.apply(sender.update(grid.with_data(data.copy()), 3.0))
    later = receiver.grid()
    assert later is not None
    np.testing.assert_array_equal(later.data, data)
    assert (first.data[50:60, 100:120] == UNKNOWN).all(), "the earlier grid kept its cells"
    assert not np.shares_memory(later.data, first.data)


def test_a_map_whose_grids_are_all_gone_is_written_in_place_and_a_kept_slice_is_not() -> None:
    # A copy of the whole map for every message, from every teammate, was a sixth of a
    # live client's time in a 16-robot team: a grid nobody holds any more needs none.
    sender, receiver, grid, data = _a_first_map()
    handed = receiver.grid()
    assert handed is not None
    address = handed.data.__array_interface__["data"][0]
    del handed  # nobody holds the grid any more
    data[20:30, 20:30] = OCCUPIED
    receiver.apply(sender.update(grid.with_data(data.copy()), 2.0))
    later = receiver.grid()
    assert later is not None
    np.testing.assert_array_equal(later.data, data)
    assert later.data.__array_interface__["data"][0] == address, "written in place"
    kept = later.data[20:30, 20:30]  # only a slice of the cells is held
    del later
    data[20:30, 20:30] = FREE
    receiver.apply(sender.update(grid.with_data(data.copy()), 3.0))
    assert (kept == OCCUPIED).all(), "a slice held keeps its cells"
    newest = receiver.grid()
    assert newest is not None
    np.testing.assert_array_equal(newest.data, data)
    view = memoryview(newest.data)  # an array over its buffer holds them too
    held = np.asarray(view)
    del newest, view
    data[0:5, 0:5] = OCCUPIED
    receiver.apply(sender.update(grid.with_data(data.copy()), 4.0))
    assert (held[0:5, 0:5] == FREE).all()
