"""Start poses for a team of any size: the map's own, the user's, or a spread of new ones.

A team's poses are, in order: the poses the user gives (``--start`` / ``--starts FILE``)
or else the map's start area (:func:`rgx.maps.resolve_map`), then, when the team is larger,
poses added around the first one by :func:`rgx.maps.default_start_poses`:

1. first at the spacing of the built-in start areas (1.0 m apart, 0.5 m from obstacles), so
   that a team of up to 8 robots on any map starts where it always did;
2. then, where the start area is cramped, as close as the robot's size allows: the robot's
   radius plus 0.1 m from obstacles and twice the radius plus 0.1 m apart (so no two robots
   and no robot and wall touch at the start).

The lists are prefix-stable (the first k poses for a team of n > k are the poses for a team
of k) except where the 1 m spacing wastes the room a larger team needs: then the added
poses are all packed at the second spacing. Only a free space with no room for the whole
team at the second spacing (as the greedy nearest-first choice finds it) is an error.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Final

from rgx.algo.grid import OccupancyGrid
from rgx.maps.builtin import clearance_m, default_start_poses, reachable_free
from rgx.maps.mapserver import Pose

__all__ = [
    "MAX_ROBOTS",
    "StartPoseError",
    "parse_pose",
    "read_starts",
    "team_start_poses",
]

MAX_ROBOTS: Final = 32
"""Largest team rgx runs (the large built-in maps have start poses for this many)."""

MARGIN_M: Final = 0.1
"""Free space [m] kept between robots, and between a robot and an obstacle, at the start."""


class StartPoseError(ValueError):
    """Start poses that cannot be used: malformed, off the free space, overlapping, or more
    robots than the free space around the start area holds (the message says which)."""


def parse_pose(text: str, *, where: str = "--start") -> Pose:
    """``'x,y'`` or ``'x,y,yaw'`` (metres, radians; spaces allowed) as a pose.

    Raises:
        StartPoseError: not two or three finite numbers.
    """
    parts = [p for p in text.replace(",", " ").split() if p]
    try:
        values = [float(v) for v in parts]
    except ValueError:
        raise StartPoseError(f"{where} {text!r}: expected 'x,y' or 'x,y,yaw' (numbers)") from None
    if len(values) not in (2, 3) or not all(math.isfinite(v) for v in values):
        raise StartPoseError(f"{where} {text!r}: expected 'x,y' or 'x,y,yaw' (finite numbers)")
    return (values[0], values[1], values[2] if len(values) == 3 else 0.0)


def read_starts(path: str | os.PathLike[str]) -> tuple[Pose, ...]:
    """Start poses from a text file: one ``x,y[,yaw]`` per line (r1 first), ``#`` comments
    and blank lines ignored.

    Raises:
        StartPoseError: the file cannot be read, holds no pose, or a line is not a pose.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else exc
        raise StartPoseError(f"--starts {p}: cannot read it ({reason})") from None
    poses = []
    for n, line in enumerate(text.splitlines(), start=1):
        body = line.split("#", 1)[0].strip()
        if body:
            poses.append(parse_pose(body, where=f"--starts {p}, line {n}:"))
    if not poses:
        raise StartPoseError(f"--starts {p}: no pose in the file (one 'x,y[,yaw]' per line)")
    return tuple(poses)


def team_start_poses(
    grid: OccupancyGrid,
    map_poses: Sequence[Pose],
    robots: int,
    *,
    given: Sequence[Pose] = (),
    robot_radius_m: float = 0.3,
) -> tuple[Pose, ...]:
    """The start poses of a team of ``robots`` (r1 first).

    Args:
        grid: the ground truth.
        map_poses: the map's start area (from :func:`rgx.maps.resolve_map`).
        robots: team size, 1 to :data:`MAX_ROBOTS`.
        given: the user's poses; they replace the map's and are checked: each on a free
            cell at least the robot's radius from any obstacle, all in one connected free
            region, no two closer than twice the radius.
        robot_radius_m: the robot's radius [m].

    Raises:
        StartPoseError: a bad team size or given pose, or no room for the team.
    """
    if not 1 <= robots <= MAX_ROBOTS:
        raise StartPoseError(f"a team has 1 to {MAX_ROBOTS} robots, not {robots}")
    if given:
        _check_given(grid, given, robot_radius_m)
        base: tuple[Pose, ...] = tuple(_as_pose(p) for p in given)
    else:
        base = tuple(_as_pose(p) for p in map_poses)
    if len(base) >= robots:
        return base[:robots]
    tight = {
        "min_clearance_m": robot_radius_m + MARGIN_M,
        "spacing_m": 2.0 * robot_radius_m + MARGIN_M,
    }
    poses = default_start_poses(grid, robots, given=base)
    if len(poses) < robots:
        poses = default_start_poses(grid, robots, given=poses, **tight)
    if len(poses) < robots:  # the 1 m spacing wasted room: pack tightly from the start
        poses = default_start_poses(grid, robots, given=base, **tight)
    if len(poses) < robots:
        raise StartPoseError(
            f"the free space around the start area has room for {len(poses)} robots of "
            f"radius {robot_radius_m:g} m, not {robots}; give the poses with --starts FILE "
            "or --start x,y[,yaw]"
        )
    return poses


def _as_pose(p: Sequence[float]) -> Pose:
    return (float(p[0]), float(p[1]), float(p[2]) if len(p) > 2 else 0.0)


def _check_given(grid: OccupancyGrid, given: Sequence[Pose], radius: float) -> None:
    clear = clearance_m(grid)
    for i, pose in enumerate(given):
        rc = grid.world_to_cell((float(pose[0]), float(pose[1])))
        name = f"start pose {i + 1} ({pose[0]:g}, {pose[1]:g})"
        if not bool(grid.in_bounds(rc)):
            raise StartPoseError(f"{name} is outside the map")
        cell = (int(rc[0]), int(rc[1]))
        if not bool(grid.free[cell]):
            raise StartPoseError(f"{name} is not on a free cell of the map")
        if float(clear[cell]) < radius:
            raise StartPoseError(
                f"{name} is {float(clear[cell]):.2f} m from an obstacle; a robot of radius "
                f"{radius:g} m does not fit there"
            )
    region = reachable_free(grid, given[:1])
    for i, pose in enumerate(given[1:], start=2):
        rc = grid.world_to_cell((float(pose[0]), float(pose[1])))
        if not bool(region[int(rc[0]), int(rc[1])]):
            raise StartPoseError(
                f"start pose {i} ({pose[0]:g}, {pose[1]:g}) is not in the free region of "
                "start pose 1: a robot there could never meet the team"
            )
    for i in range(len(given)):
        for j in range(i + 1, len(given)):
            d = math.dist(given[i][:2], given[j][:2])
            if d < 2.0 * radius:
                raise StartPoseError(
                    f"start poses {i + 1} and {j + 1} are {d:.2f} m apart; robots of radius "
                    f"{radius:g} m overlap"
                )
