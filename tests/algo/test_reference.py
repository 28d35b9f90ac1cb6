import numpy as np
import pytest

from rgx.algo.bounds import observable_mask
from rgx.algo.grid import OCCUPIED, OccupancyGrid
from rgx.algo.reference import full_knowledge_tour, greedy_cover


def test_greedy_cover_takes_the_largest_new_sets_until_the_goal():
    sets = [np.array([0, 1, 2, 3]), np.array([3, 4]), np.array([4, 5, 6]), np.array([0, 6])]
    covered = np.zeros(8, dtype=bool)
    assert greedy_cover(sets, covered, goal_cells=7) == [0, 2]
    assert covered[:7].all() and not covered[7]
    # Already covered cells count towards the goal; nothing is added past it.
    covered = np.zeros(8, dtype=bool)
    covered[[0, 1, 2, 3]] = True
    assert greedy_cover(sets, covered, goal_cells=6) == [2]
    # A goal out of reach stops when no set adds anything.
    covered = np.zeros(8, dtype=bool)
    assert greedy_cover(sets, covered, goal_cells=8) == [0, 2]


def corridor_and_rooms() -> OccupancyGrid:
    """A 20 m corridor with three 4 m rooms off it (0.1 m cells)."""
    d = np.full((80, 200), OCCUPIED, np.int8)
    d[5:15, 5:195] = 0  # the corridor
    for c in (20, 90, 160):
        d[15:75, c : c + 40] = 0
        d[15, c : c + 40] = OCCUPIED
        d[15, c + 15 : c + 25] = 0  # its door
    return OccupancyGrid(d, 0.1)


@pytest.mark.parametrize("robots", [1, 2])
def test_the_tour_covers_the_goal_and_every_viewpoint_is_visited_once(robots):
    g = corridor_and_rooms()
    starts = np.array([[1.0, 1.0], [1.5, 1.0]])[:robots]
    obs = observable_mask(g, starts, 6.0, 0.3)
    tour = full_knowledge_tour(
        g, starts, obs, sensor_range_m=6.0, robot_radius_m=0.3, coverage_goal=0.99
    )
    assert tour.covered >= 0.99
    assert len(tour.routes_xy) == robots
    assert sum(r.shape[0] for r in tour.routes_xy) == tour.viewpoints >= 3, "a room each"
    # Every viewpoint is in free space, and the routes use all the robots.
    for route in tour.routes_xy:
        rc = g.world_to_cell(route)
        assert g.free[rc[:, 0], rc[:, 1]].all()
    assert all(r.shape[0] > 0 for r in tour.routes_xy)
    one = full_knowledge_tour(
        g, starts[:1], obs, sensor_range_m=6.0, robot_radius_m=0.3, coverage_goal=0.99
    )
    assert tour.makespan_m <= one.makespan_m
