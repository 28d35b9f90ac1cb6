"""The full-knowledge reference, driven: how soon a team that knew the map would be done.

:func:`rgx.algo.reference.full_knowledge_tour` plans a cover of viewpoints and a
minimum-makespan route from the ground truth. :func:`reference_time_s` drives it in the
same :class:`~rgx.sim_world.WorldSim` as every benchmark run (same speed, sensor, scan
rule and navigation; navigation is given the ground truth, as the planner was), steps of
``step_s``, and returns the first simulated second at which the robots' own maps hold the
coverage goal of the observable cells, as a run's AET is measured. AET / this is the
benchmark's tight yardstick (a good plan, not a bound).
"""

from __future__ import annotations

import numpy as np

from rgx.algo.grid import BoolArray, OccupancyGrid
from rgx.algo.reference import full_knowledge_tour
from rgx.protocol import NavGoal
from rgx.sim_world import SimSettings, WorldSim


def reference_time_s(
    truth: OccupancyGrid,
    starts: dict[str, tuple[float, float, float]],
    observable: BoolArray,
    *,
    sensor_range_m: float,
    robot_radius_m: float,
    speed_mps: float,
    coverage_goal: float,
    step_s: float = 0.25,
    time_cap_s: float = 3600.0,
) -> float | None:
    """The full-knowledge team's exploration time (simulated seconds), or None when it
    does not reach the goal by ``time_cap_s`` (a cover that misses it, a route that fails)."""
    robots = list(starts)
    xy = np.array([starts[r][:2] for r in robots], dtype=np.float64)
    tour = full_knowledge_tour(
        truth,
        xy,
        observable,
        sensor_range_m=sensor_range_m,
        robot_radius_m=robot_radius_m,
        coverage_goal=coverage_goal,
    )
    sim = WorldSim(
        truth,
        starts,
        SimSettings(
            speed_mps=speed_mps, sensor_range_m=sensor_range_m, robot_radius_m=robot_radius_m
        ),
    )
    sim.share_map(truth)
    n_obs = max(1, int(np.count_nonzero(observable)))
    todo = {
        r: list(zip(route, cells, strict=True))
        for r, route, cells in zip(robots, tour.routes_xy, tour.routes_cells, strict=True)
    }
    goal_id = dict.fromkeys(robots, 0)
    t = 0.0

    def coverage() -> float:
        union = np.logical_or.reduce([~sim.known(r).unknown for r in robots])
        return int(np.count_nonzero(union & observable)) / n_obs

    def send(robot: str) -> None:
        # A viewpoint whose cells the team has all seen on the way is skipped: the
        # planner knows the map, so it knows that nothing is left to see there.
        union = np.logical_or.reduce([~sim.known(r).unknown for r in robots]).ravel()
        while todo[robot]:
            target, cells = todo[robot].pop(0)
            if union[cells].all():
                continue
            goal_id[robot] += 1
            goal = NavGoal(robot=robot, goal_id=goal_id[robot], t=t, path=[tuple(target)])
            if sim.handle_goal(goal, t).decision == "accepted":
                return

    for r in robots:
        send(r)
    next_sample = 0.0
    while t < time_cap_s:
        # Coverage is sampled once per simulated second, as a run's is.
        if t + 1e-9 >= next_sample:
            next_sample += 1.0
            if coverage() >= coverage_goal:
                return t
            if all(sim.current_goal(r) < 0 and not todo[r] for r in robots):
                return None  # every route driven, and the goal not reached
        t += step_s
        for res in sim.step(t, step_s):
            if res.status != "cancelled":
                send(res.robot)
    return None
