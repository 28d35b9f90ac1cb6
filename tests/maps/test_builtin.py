"""The built-in simulation maps, start areas and map resolution."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage

from rgx.algo.grid import FREE, OCCUPIED, grid_from_strings
from rgx.maps import (
    BUILTIN_MAPS,
    DEFAULT_SEED,
    SMALL_MAPS,
    BuiltinMap,
    MapFormatError,
    UnknownMapError,
    builtin_map,
    clearance_m,
    default_start_poses,
    load_map,
    reachable_free,
    resolve_map,
    save_map,
    start_pose_comment,
)

FOUR = ndimage.generate_binary_structure(2, 1)


@pytest.fixture(scope="module")
def maps() -> dict[str, BuiltinMap]:
    return {name: builtin_map(name) for name in BUILTIN_MAPS}


def cells(bm: BuiltinMap) -> list[tuple[int, int]]:
    return [tuple(bm.grid.world_to_cell(p[:2]).tolist()) for p in bm.start_poses]


LARGE = ("warehouse", "hospital")


def test_names() -> None:
    assert SMALL_MAPS == ("empty", "grid", "random", "campus")
    assert (*SMALL_MAPS, *LARGE) == BUILTIN_MAPS


@pytest.mark.parametrize("name", BUILTIN_MAPS)
def test_geometry_and_cell_states(maps: dict[str, BuiltinMap], name: str) -> None:
    bm = maps[name]
    assert bm.name == name
    grid = bm.grid
    size_m = (200.0, 200.0) if name in LARGE else (50.0, 30.0)
    assert grid.shape == (round(size_m[1] * 10), round(size_m[0] * 10))
    assert grid.resolution == 0.1
    assert grid.origin == (0.0, 0.0, 0.0)
    assert (grid.width_m, grid.height_m) == pytest.approx(size_m)
    assert set(np.unique(grid.data).tolist()) == {int(FREE), int(OCCUPIED)}
    # 0.2 m outer walls
    occ = grid.occupied
    assert occ[:2].all() and occ[-2:].all() and occ[:, :2].all() and occ[:, -2:].all()


@pytest.mark.parametrize("name", BUILTIN_MAPS)
def test_start_area(maps: dict[str, BuiltinMap], name: str) -> None:
    bm = maps[name]
    cols, rows = (8, 4) if name in LARGE else (4, 2)
    assert len(bm.start_poses) == cols * rows
    xy = np.array([p[:2] for p in bm.start_poses])
    assert all(p[2] == 0.0 for p in bm.start_poses)
    # a compact block with 1 m spacing near the lower-left corner, row by row
    assert sorted(set(np.round(xy[:, 0], 6))) == pytest.approx([1.55 + i for i in range(cols)])
    assert sorted(set(np.round(xy[:, 1], 6))) == pytest.approx([1.55 + i for i in range(rows)])
    np.testing.assert_allclose(xy[:4], [(1.55 + i, 1.55) for i in range(4)])
    clear = clearance_m(bm.grid)
    for rc in cells(bm):
        assert bm.grid.free[rc]
        assert clear[rc] >= 0.8


@pytest.mark.parametrize("name", BUILTIN_MAPS)
def test_free_space_is_one_region_holding_the_starts(
    maps: dict[str, BuiltinMap], name: str
) -> None:
    bm = maps[name]
    labels, count = ndimage.label(bm.grid.free, structure=FOUR)
    assert count == 1
    assert all(labels[rc] == 1 for rc in cells(bm))
    assert reachable_free(bm.grid, bm.start_poses).sum() == bm.grid.free.sum()


@pytest.mark.parametrize("name", BUILTIN_MAPS)
def test_a_robot_can_reach_every_open_area(maps: dict[str, BuiltinMap], name: str) -> None:
    # cells a 0.3 m robot (plus 5 cm) can stand on form one region: no room is cut off
    cspace = clearance_m(maps[name].grid) >= 0.35
    labels, count = ndimage.label(cspace, structure=FOUR)
    assert count == 1
    assert all(labels[rc] == 1 for rc in cells(maps[name]))


@pytest.mark.parametrize("name", BUILTIN_MAPS)
def test_deterministic(maps: dict[str, BuiltinMap], name: str) -> None:
    again = builtin_map(name)
    np.testing.assert_array_equal(again.grid.data, maps[name].grid.data)
    assert again.start_poses == maps[name].start_poses


@pytest.mark.parametrize("name", BUILTIN_MAPS)
def test_round_trip(maps: dict[str, BuiltinMap], name: str, tmp_path: Path) -> None:
    bm = maps[name]
    comments = [f"built-in map {name}"] + [start_pose_comment(p) for p in bm.start_poses]
    mf = load_map(save_map(bm.grid, tmp_path / f"{name}.yaml", comments=comments))
    np.testing.assert_array_equal(mf.grid.data, bm.grid.data)
    assert (mf.grid.resolution, mf.grid.origin) == (bm.grid.resolution, bm.grid.origin)
    assert mf.start_poses == bm.start_poses


def test_empty_has_only_walls(maps: dict[str, BuiltinMap]) -> None:
    occ = maps["empty"].grid.occupied
    assert not occ[2:-2, 2:-2].any()


def test_grid_is_a_regular_array_of_blocks(maps: dict[str, BuiltinMap]) -> None:
    occ = maps["grid"].grid.occupied.copy()
    occ[:2] = occ[-2:] = False
    occ[:, :2] = occ[:, -2:] = False
    labels, count = ndimage.label(occ)
    assert count == 24
    boxes = ndimage.find_objects(labels)
    sizes = {(b[0].stop - b[0].start, b[1].stop - b[1].start) for b in boxes}
    assert sizes == {(30, 40)}  # 3.0 m x 4.0 m
    # corridors between blocks (and between blocks and walls) are 3 .. 4 m wide
    cols = sorted({b[1].start for b in boxes})
    rows = sorted({b[0].start for b in boxes})
    col_gaps = np.diff([2, *[c + 40 for c in cols]]) - 40
    row_gaps = np.diff([2, *[r + 30 for r in rows]]) - 30
    assert all(30 <= g <= 40 for g in [*col_gaps, *row_gaps])


def test_random_depends_on_seed_only(maps: dict[str, BuiltinMap]) -> None:
    default = maps["random"]
    assert default.seed == DEFAULT_SEED
    same = builtin_map("random", DEFAULT_SEED)
    np.testing.assert_array_equal(same.grid.data, default.grid.data)
    other = builtin_map("random", seed=1)
    assert other.seed == 1
    assert not np.array_equal(other.grid.data, default.grid.data)
    for bm in (default, other):
        fraction = bm.grid.occupied.mean()
        assert 0.08 < fraction < 0.3
        _, count = ndimage.label(bm.grid.free, structure=FOUR)
        assert count == 1
    assert maps["grid"].seed is None


def test_random_has_rectangles_and_discs(maps: dict[str, BuiltinMap]) -> None:
    occ = maps["random"].grid.occupied[2:-2, 2:-2]
    labels, count = ndimage.label(occ)
    assert count >= 40
    fill = []
    for i, box in enumerate(ndimage.find_objects(labels), start=1):
        fill.append((labels[box] == i).mean())
    fill_arr = np.array(fill)
    assert (fill_arr == 1.0).sum() >= 10  # axis-aligned rectangles fill their box
    assert ((fill_arr > 0.7) & (fill_arr < 0.85)).sum() >= 10  # discs fill about pi / 4


def test_campus_has_buildings_with_rooms(maps: dict[str, BuiltinMap]) -> None:
    free = maps["campus"].grid.free
    # closing the doorways (gaps up to 2 m) splits the free space into many rooms
    closed = ndimage.binary_erosion(free, structure=np.ones((3, 3)), iterations=10)
    _, rooms = ndimage.label(closed, structure=FOUR)
    assert rooms >= 25


def test_unknown_map_name() -> None:
    with pytest.raises(UnknownMapError) as info:
        builtin_map("maze")
    err = info.value
    assert isinstance(err, ValueError)
    assert not isinstance(err, KeyError)
    assert "'maze'" in str(err)
    assert all(name in str(err) for name in BUILTIN_MAPS)


# -- resolve_map ---------------------------------------------------------------------------


def test_resolve_builtin_name(maps: dict[str, BuiltinMap]) -> None:
    grid, poses = resolve_map("campus")
    np.testing.assert_array_equal(grid.data, maps["campus"].grid.data)
    assert poses == maps["campus"].start_poses
    grid, _ = resolve_map("random", seed=1)
    np.testing.assert_array_equal(grid.data, builtin_map("random", 1).grid.data)


def test_resolve_unknown_name() -> None:
    with pytest.raises(UnknownMapError, match="campus"):
        resolve_map("no-such-map")


def test_resolve_missing_yaml(tmp_path: Path) -> None:
    with pytest.raises(MapFormatError, match=r"gone\.yaml"):
        resolve_map(str(tmp_path / "gone.yaml"))


def check_start_area(poses: tuple[tuple[float, float, float], ...], grid_path: Path) -> None:
    grid = load_map(grid_path).grid
    clear = clearance_m(grid)
    region = reachable_free(grid, poses[:1])
    for x, y, _ in poses:
        rc = tuple(grid.world_to_cell((x, y)).tolist())
        assert region[rc]
        assert clear[rc] >= 0.5
    xy = np.array([p[:2] for p in poses])
    gaps = np.linalg.norm(xy[:, None] - xy[None, :], axis=-1) + np.eye(len(poses)) * 99
    assert gaps.min() >= 1.0 - 1e-9


def test_resolve_yaml_without_start_poses(maps: dict[str, BuiltinMap], tmp_path: Path) -> None:
    path = save_map(maps["grid"].grid, tmp_path / "g.yaml")
    grid, poses = resolve_map(path)
    assert len(poses) == 8
    clear = clearance_m(grid)
    first = tuple(grid.world_to_cell(poses[0][:2]).tolist())
    assert clear[first] == clear.max()
    check_start_area(poses, path)
    assert resolve_map(str(path))[1] == poses  # deterministic, str or Path


def test_resolve_yaml_completes_given_start_poses(
    maps: dict[str, BuiltinMap], tmp_path: Path
) -> None:
    given = (10.05, 20.05, 0.5)
    path = save_map(maps["empty"].grid, tmp_path / "e.yaml", comments=[start_pose_comment(given)])
    _, poses = resolve_map(path)
    assert poses[0] == given
    assert len(poses) == 8
    check_start_area(poses, path)
    assert all(np.hypot(x - 10.05, y - 20.05) < 2.5 for x, y, _ in poses)


def test_resolve_rejects_start_pose_off_free_space(tmp_path: Path) -> None:
    grid = grid_from_strings(["#####", "#...#", "#####"], resolution=1.0)
    path = save_map(grid, tmp_path / "w.yaml", comments=[start_pose_comment((0.5, 0.5, 0.0))])
    with pytest.raises(MapFormatError, match=r"w\.yaml.*not on a free cell"):
        resolve_map(path)
    path = save_map(grid, tmp_path / "o.yaml", comments=[start_pose_comment((9.5, 1.5, 0.0))])
    with pytest.raises(MapFormatError, match="not on a free cell"):
        resolve_map(path)


def test_resolve_rejects_start_poses_in_separate_regions(tmp_path: Path) -> None:
    grid = grid_from_strings(["#######", "#..#..#", "#######"], resolution=1.0)
    comments = [start_pose_comment((1.5, 1.5, 0.0)), start_pose_comment((4.5, 1.5, 0.0))]
    path = save_map(grid, tmp_path / "two.yaml", comments=comments)
    with pytest.raises(MapFormatError, match="different connected"):
        resolve_map(path)


def test_reachable_free_keeps_the_starts_region() -> None:
    grid = grid_from_strings(["#######", "#..#..#", "#######"], resolution=1.0)
    region = reachable_free(grid, [(1.5, 1.5, 0.0)])
    assert region.sum() == 2
    assert region[1, 1] and region[1, 2] and not region[1, 4]
    with pytest.raises(ValueError, match="not on a free cell"):
        reachable_free(grid, [(3.5, 1.5, 0.0)])


def test_default_start_poses_on_a_small_map() -> None:
    # a 2.2 m x 2.2 m room at 0.1 m/cell: cells with 0.5 m clearance fill a 1.2 m square,
    # room for 4 poses 1 m apart at most
    rows = ["#" * 24] + ["#" + "." * 22 + "#"] * 22 + ["#" * 24]
    grid = grid_from_strings(rows, resolution=0.1)
    poses = default_start_poses(grid)
    assert 1 <= len(poses) <= 4
    assert default_start_poses(grid) == poses
    with pytest.raises(ValueError, match="no free cell"):
        default_start_poses(grid_from_strings(["##", "#?"]))


def test_clearance_treats_outside_and_unknown_as_obstacles() -> None:
    grid = grid_from_strings(["...", "..?", "###"], resolution=0.5)
    clear = clearance_m(grid)
    # row 2 (top): free cells next to the grid edge have clearance 1 cell
    assert clear[2].tolist() == [0.5, 0.5, 0.5]
    assert clear[1].tolist() == [0.5, 0.5, 0.0]
    assert clear[0].tolist() == [0.0, 0.0, 0.0]
