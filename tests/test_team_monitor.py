"""The team's bus monitor: pure bookkeeping, fed samples by hand."""

from __future__ import annotations

import numpy as np

from rgx.algo.grid import FREE, UNKNOWN, OccupancyGrid
from rgx.protocol import CenterStatus, Clock, GridPayload, Keys, MapUpdate, Pose, encode
from rgx.team.display import Display
from rgx.team.monitor import Monitor
from rgx.transport.bus import Sample


def _monitor() -> Monitor:
    truth = OccupancyGrid(np.full((4, 4), FREE, dtype=np.int8), 0.5)
    return Monitor(robots=["r1"], observable=np.ones((4, 4), bool), truth=truth, started_real=0.0)


def _status(t: float) -> Sample:
    msg = CenterStatus(seq=0, t=t, state="exploring", plans=0, explored_area_m2=0.0, regions=0)
    return Sample(Keys.STATUS, encode(msg))


def _clock(t: float) -> Sample:
    return Sample(Keys.CLOCK, encode(Clock(t=t, speed=1.0)))


def test_a_start_at_exactly_zero_is_a_start():
    # `start_t or sim_t` read a start at t = 0 as no start: the progress line showed t=0
    # for the whole run and every fault's sim_s was 0.
    m = _monitor()
    assert m.elapsed == 0.0
    m.feed(_status(0.0))
    m.feed(_clock(12.5))
    assert m.start_t == 0.0
    assert m.elapsed == 12.5
    assert Display(False, m)._info().startswith("t=    12 s")


def test_elapsed_counts_from_a_later_start_and_is_zero_before_it():
    m = _monitor()
    m.feed(_clock(3.0))
    assert m.elapsed == 0.0
    m.feed(_status(3.0))
    m.feed(_clock(10.0))
    assert m.elapsed == 7.0


def test_the_explored_curve_counts_cells_known_in_any_map_once_per_batch():
    m = _monitor()
    m.robots.append("r2")
    m.tracks["r2"] = type(m.tracks["r1"])()

    def known(rows: slice, t: float, source: str) -> MapUpdate:
        cells = np.full((4, 4), UNKNOWN, dtype=np.int8)
        cells[rows] = FREE
        grid = OccupancyGrid(cells, 0.5)
        return MapUpdate(source=source, seq=1, t=t, grid=GridPayload.wrap(grid))

    m.note_explored()
    assert m.explored == []  # no map yet
    m.take_map(known(slice(0, 1), 1.0, "r1"))
    m.take_map(known(slice(1, 2), 2.0, "r2"))
    assert m.explored == []  # counted once per batch
    m.note_explored()
    assert m.explored == [(2.0, 8 * 0.25, 0.5)]  # two rows of four, 0.25 m2 a cell
    m.take_map(known(slice(0, 3), 3.0, "global"))
    m.take_map(known(slice(0, 1), 3.5, "r1"))  # r1's own map, no new cell
    m.note_explored()
    assert m.explored[-1] == (3.5, 12 * 0.25, 0.75)
    m.note_explored()  # nothing new: the curve stays
    assert len(m.explored) == 2


def test_first_motion_is_timed_from_the_launch_and_from_the_start():
    # The launch (every process starting) and the start (every node up, the center
    # exploring) are both reported, so that the wait for processes to come up and the
    # wait for the first plan can be told apart.
    now = [100.0]
    m = _monitor()
    m.started_real, m.clock = 100.0, lambda: now[0]
    now[0] = 118.0
    m.feed(_status(0.0))
    now[0] = 121.5
    pose = Pose(robot="r1", seq=1, t=2.0, x=1.0, y=1.0, yaw=0.0, odometry_m=0.2)
    m.feed(Sample(Keys.pose("r1"), encode(pose)))
    metrics = m.metrics()
    assert metrics["first_motion_by_robot_s"] == {"r1": 21.5}
    assert metrics["exploring_after_s"] == 18.0
    assert metrics["first_motion_after_start_by_robot_s"] == {"r1": 3.5}


def test_the_counted_union_of_the_maps_equals_their_union_when_maps_grow_and_forget():
    # The explored share is carried along cell by cell as maps change (the union of 17
    # 4 M-cell maps after every batch was a quarter of the supervisor's time); it must
    # stay the union's, also when a map forgets cells (a restarted node's new map).
    rng = np.random.default_rng(5)
    truth = OccupancyGrid(np.full((12, 15), FREE, dtype=np.int8), 0.5)
    observable = rng.random((12, 15)) < 0.7
    m = Monitor(robots=["r1", "r2", "r3"], observable=observable, truth=truth, started_real=0.0)
    cells = {s: np.full((12, 15), UNKNOWN, dtype=np.int8) for s in ("r1", "r2", "r3", "global")}
    for step in range(60):
        source = str(rng.choice(list(cells)))
        if rng.random() < 0.15:
            cells[source] = np.full((12, 15), UNKNOWN, dtype=np.int8)  # a fresh map
        seen = rng.random((12, 15)) < 0.1
        cells[source][seen] = rng.choice(np.array([0, 100], np.int8), size=int(seen.sum()))
        grid = OccupancyGrid(cells[source].copy(), 0.5)
        m.take_map(
            MapUpdate(source=source, seq=step + 1, t=float(step), grid=GridPayload.wrap(grid))
        )
        m.note_explored()
        union = np.logical_or.reduce([c != UNKNOWN for c in cells.values()])
        assert np.array_equal(m.team_known(), union)
        want = int(np.count_nonzero(union & observable))
        assert m._union_observable == want
        if m.explored:
            assert m.explored[-1][2] == max(s for _, _, s in m.explored)
