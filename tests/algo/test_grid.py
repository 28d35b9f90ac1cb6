import numpy as np
import pytest

from rgx.algo.grid import (
    FREE,
    OCCUPIED,
    UNKNOWN,
    GridError,
    OccupancyGrid,
    grid_from_strings,
    merge_grids,
)


def test_strings_put_the_first_row_on_top():
    g = grid_from_strings(["#?", ".."], resolution=0.5)
    # Row 0 is the bottom (lowest y).
    assert g.data.tolist() == [[FREE, FREE], [OCCUPIED, UNKNOWN]]
    assert g.shape == (2, 2)
    assert g.width_m == 1.0 and g.height_m == 1.0


def test_world_cell_round_trip_with_offset_origin():
    g = OccupancyGrid(np.zeros((10, 20), np.int8), 0.1, (-1.0, 2.0, 0.0))
    assert g.world_to_cell([-1.0, 2.0]).tolist() == [0, 0]
    assert g.world_to_cell([-0.95, 2.25]).tolist() == [2, 0]
    assert g.world_to_cell([0.99, 2.99]).tolist() == [9, 19]
    centre = g.cell_to_world([3, 4])
    assert np.allclose(centre, [-1.0 + 0.45, 2.0 + 0.35])
    assert g.world_to_cell(centre).tolist() == [3, 4]
    assert g.in_bounds(g.world_to_cell([1.01, 2.0])).tolist() is False


def test_rotated_origin_round_trips():
    g = OccupancyGrid(np.zeros((10, 10), np.int8), 0.5, (1.0, 1.0, np.pi / 2))
    # Cell (row 0, col 2): 1.25 m along the grid's x axis, which points along world +y.
    assert np.allclose(g.cell_to_world([0, 2]), [1.0 - 0.25, 1.0 + 1.25])
    rc = np.array([[0, 2], [7, 3], [9, 9]])
    assert g.world_to_cell(g.cell_to_world(rc)).tolist() == rc.tolist()


@pytest.mark.parametrize(
    ("data", "res", "message"),
    [
        (np.zeros((2, 2), np.int16), 0.1, "int8"),
        (np.zeros((0, 2), np.int8), 0.1, "at least one cell"),
        (np.zeros(4, np.int8), 0.1, "2D"),
        (np.zeros((2, 2), np.int8), 0.0, "resolution"),
        (np.zeros((2, 2), np.int8), float("nan"), "resolution"),
        (np.full((2, 2), 5, np.int8), 0.1, "other than"),
    ],
)
def test_bad_grids_are_refused(data, res, message):
    with pytest.raises(GridError, match=message):
        OccupancyGrid(data, res)


def test_state_masks_and_known_area():
    g = grid_from_strings([".#?", "??."], resolution=0.5)
    assert g.free.sum() == 2 and g.occupied.sum() == 1 and g.unknown.sum() == 3
    assert g.known_area_m2() == pytest.approx(3 * 0.25)
    assert g.data.dtype == np.int8 and int(UNKNOWN) == -1


def test_merging_grids_keeps_what_any_knows_and_occupied_wins():
    a = OccupancyGrid(np.array([[0, -1, -1], [0, 0, -1]], np.int8), 1.0)
    b = OccupancyGrid(np.array([[100, 0, -1], [-1, -1, -1]], np.int8), 1.0)
    other = OccupancyGrid(np.zeros((2, 3), np.int8), 0.5)  # another geometry: left out
    merged = merge_grids([None, a, other, b])
    assert merged is not None
    np.testing.assert_array_equal(merged.data, [[100, 0, -1], [0, 0, -1]])
    assert merge_grids([None, None]) is None
    with pytest.raises(GridError, match="different"):
        a.merged_with(other)


def test_a_merged_grid_is_a_whole_grid_like_any_other():
    rng = np.random.default_rng(3)
    states = np.array([0, 100, -1], dtype=np.int8)
    a = OccupancyGrid(rng.choice(states, (30, 40)), 0.1, (1.0, -2.0, 0.3))
    b = a.with_data(rng.choice(states, (30, 40)))
    merged = a.merged_with(b)
    want = a.with_data(np.maximum(a.data, b.data))
    assert np.array_equal(merged.data, want.data)
    assert (merged.resolution, merged.origin) == (want.resolution, want.origin)
    assert np.array_equal(merged.cell_to_world([[3, 4]]), want.cell_to_world([[3, 4]]))
    assert np.array_equal(merged.world_to_cell([[2.0, -1.0]]), want.world_to_cell([[2.0, -1.0]]))


def test_a_grid_of_valid_cells_is_the_checked_grid_without_the_check():
    rng = np.random.default_rng(4)
    states = np.array([0, 100, -1], dtype=np.int8)
    a = OccupancyGrid(rng.choice(states, (20, 25)), 0.05, (-1.0, 2.0, -0.7))
    data = rng.choice(states, (20, 25))
    fast, checked = a.with_valid_data(data), a.with_data(data)
    assert fast.data is data
    assert (fast.resolution, fast.origin, fast.shape) == (
        checked.resolution,
        checked.origin,
        checked.shape,
    )
    xy = [[0.3, 2.4], [-0.9, 2.9]]
    assert np.array_equal(fast.world_to_cell(xy), checked.world_to_cell(xy))
    assert np.array_equal(fast.cell_to_world([[3, 4]]), checked.cell_to_world([[3, 4]]))
    # The check is what with_data is for: the same values from outside are refused there.
    with pytest.raises(GridError, match="values other than"):
        a.with_data(np.full((20, 25), 7, dtype=np.int8))
