import math

import numpy as np

from rgx.algo.grid import OccupancyGrid, grid_from_strings
from rgx.algo.sensor import partially_explored, reveal, scan, scan_window

from .helpers import rooms


def test_scan_stops_at_the_first_wall():
    g = grid_from_strings(
        [
            "..........",
            "....#.....",
            "....#.....",
            "..........",
        ]
    )
    seen = scan(g, [1.5, 1.5], range_m=20.0)
    # The wall cells are seen; the cells right behind them (same rows) are not.
    assert seen[1, 4] and seen[2, 4]
    assert not seen[1, 6] and not seen[2, 6]
    assert seen[:, :4].all(), "everything on the robot's side of the wall is seen"


def test_scan_respects_the_range():
    g = OccupancyGrid(np.zeros((50, 50), np.int8), 0.1)
    seen = scan(g, [2.5, 2.5], range_m=1.0)
    rc = np.argwhere(seen)
    d = np.linalg.norm(g.cell_to_world(rc) - [2.5, 2.5], axis=1)
    assert d.max() <= 1.0 + 0.1
    assert seen.sum() > 0.8 * np.pi * 10 * 10


def test_reveal_and_partial_exploration():
    d = np.zeros((60, 100), np.int8)
    d[0, :] = d[-1, :] = d[:, 0] = d[:, -1] = 100
    truth = OccupancyGrid(d, 0.1)
    known = reveal(OccupancyGrid.unknown_like(truth), truth, scan(truth, [1.0, 1.0], 2.0))
    assert (known.data[known.data != -1] == truth.data[known.data != -1]).all()
    half = partially_explored(truth, [[1.0, 1.0]], 0.5, range_m=2.0)
    share = half.free.sum() / truth.free.sum()
    assert 0.5 <= share < 0.75
    assert half.data[5, 5] == 0 and half.data[50, 95] == -1


def _reference_scan(truth: OccupancyGrid, xy: list[float], range_m: float) -> np.ndarray:
    """The sensor model over the whole grid, sample by sample (the plain version)."""
    res = truth.resolution
    n_beams = max(8, math.ceil(2 * math.pi * range_m / res))
    steps = max(2, math.ceil(range_m / (0.5 * res)) + 1)
    ang = np.linspace(0.0, 2 * math.pi, n_beams, endpoint=False)
    dist = np.linspace(0.0, range_m, steps) / res
    inv = 1.0 / res
    rr = np.floor((xy[1] - truth.origin[1]) * inv + np.sin(ang)[:, None] * dist).astype(int)
    cc = np.floor((xy[0] - truth.origin[0]) * inv + np.cos(ang)[:, None] * dist).astype(int)
    rows, cols = truth.shape
    seen = np.zeros(truth.shape, dtype=bool)
    for beam_r, beam_c in zip(rr, cc, strict=True):
        for r, c in zip(beam_r, beam_c, strict=True):
            if not (0 <= r < rows and 0 <= c < cols):
                break
            seen[r, c] = True
            if truth.data[r, c] == 100:
                break
    return seen


def test_scan_matches_the_plain_model_near_edges_and_outside():
    rng = np.random.default_rng(3)
    d = np.where(rng.random((40, 60)) < 0.08, 100, 0).astype(np.int8)
    truth = OccupancyGrid(d, 0.1, (-1.0, 0.5, 0.0))
    # Inside, at the edges and corners, and off the grid (partly or wholly).
    for xy in ([2.0, 2.5], [-0.95, 0.55], [4.95, 4.45], [-1.5, 2.0], [3.0, 6.0], [20.0, 20.0]):
        seen = scan(truth, xy, 1.2)
        ref = _reference_scan(truth, xy, 1.2)
        assert (seen == ref).all(), xy
        window, part = scan_window(truth, xy, 1.2)
        assert part.shape == truth.data[window].shape
        assert part.sum() == seen.sum() and seen[window][part].all()


def test_the_beam_walk_sees_what_the_plain_model_sees_wherever_the_sensor_stands():
    """The scan walks each beam only up to its first wall; the cells it sees must be
    those of the plain model, sample by sample, at every position, range and resolution
    (the benchmark's results depend on every one of them)."""
    rng = np.random.default_rng(11)
    for res, range_m in ((0.1, 1.5), (0.05, 1.0), (0.2, 6.0)):
        d = np.where(rng.random((50, 70)) < 0.06, 100, 0).astype(np.int8)
        truth = OccupancyGrid(d, res, (0.3, -0.7, 0.0))
        for _ in range(25):
            xy = [0.3 + rng.uniform(-1, 71) * res, -0.7 + rng.uniform(-1, 51) * res]
            assert (scan(truth, xy, range_m) == _reference_scan(truth, xy, range_m)).all(), xy


def _explored_by_whole_map_scans(truth, starts, fraction, range_m=6.0, robot_radius_m=0.3):
    """partially_explored as first written: every scan a whole-map mask, the count of
    known free reachable cells taken again over the whole map after each scan."""
    from rgx.algo.geodesic import geodesic_distance
    from rgx.algo.grid import UNKNOWN
    from rgx.algo.navigation import traversable_mask

    starts = np.asarray(starts, dtype=np.float64).reshape(-1, 2)
    start_rc = truth.world_to_cell(starts)
    reachable = np.isfinite(geodesic_distance(truth.free, start_rc))
    target = fraction * float(reachable.sum())
    dist = geodesic_distance(traversable_mask(truth, robot_radius_m), start_rc)
    step = max(1, round(1.0 / truth.resolution))
    lattice = np.zeros(truth.shape, dtype=bool)
    lattice[::step, ::step] = True
    cand = np.argwhere(lattice & np.isfinite(dist))
    order = np.argsort(dist[cand[:, 0], cand[:, 1]], kind="stable")
    known = np.full(truth.shape, UNKNOWN, dtype=np.int8)
    seen_free = 0
    for xy in np.vstack([starts, truth.cell_to_world(cand[order])]):
        if seen_free >= target:
            break
        seen = scan(truth, xy, range_m)
        known[seen] = truth.data[seen]
        seen_free = int(np.count_nonzero((known == 0) & reachable))
    return known


def test_partial_exploration_counts_only_what_each_scan_adds() -> None:
    """The windowed scans and the running count give the map the whole-map ones gave."""
    for seed in range(3):
        truth = rooms(seed)
        starts = [[1.5, 1.5], [3.0, 2.0]]
        for fraction in (0.0, 0.2, 0.5, 1.0):
            got = partially_explored(truth, starts, fraction)
            want = _explored_by_whole_map_scans(truth, starts, fraction)
            np.testing.assert_array_equal(got.data, want)
