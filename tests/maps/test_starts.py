"""Start poses for a team of any size: the map's, the user's, and spread new ones."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest

from rgx.algo.grid import OccupancyGrid, grid_from_strings
from rgx.maps import (
    MAX_ROBOTS,
    StartPoseError,
    builtin_map,
    clearance_m,
    parse_pose,
    reachable_free,
    read_starts,
    resolve_map,
    team_start_poses,
)


def _corridor(width_cells: int, length_cells: int = 60) -> OccupancyGrid:
    """A closed corridor at 0.1 m/cell: ``width_cells`` free cells wide."""
    wall = "#" * (length_cells + 2)
    inner = "#" + "." * length_cells + "#"
    return grid_from_strings([wall, *[inner] * width_cells, wall], resolution=0.1)


def _check_team(grid: OccupancyGrid, poses, radius: float = 0.3) -> None:
    clear = clearance_m(grid)
    region = reachable_free(grid, poses[:1])
    for p in poses:
        rc = tuple(grid.world_to_cell(p[:2]).tolist())
        assert grid.free[rc] and region[rc]
        assert clear[rc] >= radius
    for i, a in enumerate(poses):
        for b in poses[i + 1 :]:
            assert math.dist(a[:2], b[:2]) >= 2 * radius


@pytest.mark.parametrize("name", ["warehouse", "hospital"])
def test_the_large_maps_start_32_robots_in_their_start_area(name: str) -> None:
    bm = builtin_map(name)
    poses = team_start_poses(bm.grid, bm.start_poses, MAX_ROBOTS)
    assert poses == bm.start_poses and len(poses) == 32
    _check_team(bm.grid, poses)


def test_a_larger_team_keeps_the_map_poses_first_and_spreads_the_rest() -> None:
    grid, poses = resolve_map("campus")
    for n in (1, 4, 8):
        assert team_start_poses(grid, poses, n) == poses[:n]
    team = team_start_poses(grid, poses, 32)
    assert len(team) == 32 and team[:8] == poses
    assert team_start_poses(grid, poses, 20) == team[:20]  # prefix-stable
    _check_team(grid, team)
    # where the start area has room, the added poses keep the built-in 1 m spacing
    xy = np.array([p[:2] for p in team])
    gaps = [math.dist(a, b) for i, a in enumerate(xy) for b in xy[i + 1 :]]
    assert min(gaps) >= 1.0 - 1e-9


def test_a_cramped_start_area_packs_robots_at_their_size() -> None:
    grid = _corridor(width_cells=9)  # 0.9 m wide: no cell is 0.5 m from the walls
    poses = team_start_poses(grid, [(0.55, 0.55, 0.0)], 6)
    assert len(poses) == 6
    _check_team(grid, poses)
    assert min(math.dist(a[:2], b[:2]) for a, b in itertools.pairwise(poses)) < 1.0


def test_no_room_is_a_clear_error() -> None:
    grid = _corridor(width_cells=9, length_cells=20)  # 2 m: three robots of 0.3 m at most
    with pytest.raises(StartPoseError, match=r"room for 3 robots of radius 0.3 m, not 4"):
        team_start_poses(grid, [(0.35, 0.55, 0.0)], 4)
    with pytest.raises(StartPoseError, match="1 to 32 robots"):
        team_start_poses(grid, [(0.35, 0.55, 0.0)], 33)


def test_given_poses_replace_the_map_poses() -> None:
    grid, poses = resolve_map("campus")
    given = [(20.0, 13.0, 1.0), (21.0, 13.0, 0.0)]
    team = team_start_poses(grid, poses, 4, given=given)
    assert team[:2] == ((20.0, 13.0, 1.0), (21.0, 13.0, 0.0))
    assert not set(team) & set(poses)
    _check_team(grid, team)


@pytest.mark.parametrize(
    ("given", "message"),
    [
        ([(-5.0, 1.0, 0.0)], "outside the map"),
        ([(0.05, 0.05, 0.0)], "not on a free cell"),
        ([(0.35, 1.55, 0.0)], "does not fit there"),
        ([(1.55, 1.55, 0.0), (1.85, 1.55, 0.0)], "overlap"),
    ],
)
def test_bad_given_poses_are_clear_errors(given, message: str) -> None:
    grid, poses = resolve_map("campus")
    with pytest.raises(StartPoseError, match=message):
        team_start_poses(grid, poses, len(given), given=given)


def test_a_given_pose_cut_off_from_the_first_is_an_error() -> None:
    grid = grid_from_strings(
        ["#############", "#.....#.....#", "#.....#.....#", "#.....#.....#", "#############"]
    )
    with pytest.raises(StartPoseError, match="not in the free region of start pose 1"):
        team_start_poses(grid, [], 2, given=[(2.5, 2.5, 0.0), (9.5, 2.5, 0.0)], robot_radius_m=0.3)


def test_starts_files_and_poses_parse_with_line_numbers(tmp_path: Path) -> None:
    f = tmp_path / "starts.txt"
    f.write_text("# x, y, yaw\n1.5, 2.5\n\n3 4 0.5  # second robot\n")
    assert read_starts(f) == ((1.5, 2.5, 0.0), (3.0, 4.0, 0.5))
    assert parse_pose("1,2,3") == (1.0, 2.0, 3.0)
    f.write_text("1,2\n1,2,3,4\n")
    with pytest.raises(StartPoseError, match="line 2"):
        read_starts(f)
    f.write_text("# nothing\n")
    with pytest.raises(StartPoseError, match="no pose"):
        read_starts(f)
    with pytest.raises(StartPoseError, match="cannot read"):
        read_starts(tmp_path / "missing.txt")
    for bad in ("1", "a,b", "1,nan"):
        with pytest.raises(StartPoseError):
            parse_pose(bad)
