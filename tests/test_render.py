import numpy as np
from PIL import Image

from rgx.algo.grid import OCCUPIED, OccupancyGrid
from rgx.algo.planner import plan
from rgx.algo.sensor import partially_explored
from rgx.algo.settings import PlannerSettings
from rgx.recording.render import (
    FREE_RGB,
    ROBOT_RGB,
    UNKNOWN_RGB,
    distinct_colours,
    map_image,
    render_plan,
    save_png,
)


def small_map():
    d = np.zeros((60, 100), np.int8)
    d[0, :] = d[-1, :] = d[:, 0] = d[:, -1] = OCCUPIED
    d[20:40, 50] = OCCUPIED
    return OccupancyGrid(d, 0.1)


def test_map_image_is_north_up_and_scaled():
    g = small_map()
    d = g.data.copy()
    d[-10:, -10:] = -1  # unknown in the top-right corner (largest x and y)
    img = map_image(g.with_data(d), scale=3)
    assert img.size == (300, 180)
    assert img.getpixel((295, 5)) == UNKNOWN_RGB
    assert img.getpixel((150, 170)) == FREE_RGB


def test_plan_picture_shows_robots_regions_and_paths(tmp_path):
    truth = small_map()
    starts = np.array([[1.0, 1.0], [1.0, 4.0]])
    known = partially_explored(truth, starts, 0.35, range_m=3.0)
    p = plan(
        known,
        starts,
        rng=np.random.default_rng(0),
        settings=PlannerSettings(solver_solution_limit=10),
    )
    assert p.graph.size >= 1
    path = save_png(render_plan(known, p, scale=4), tmp_path / "sub" / "plan.png")
    img = Image.open(path).convert("RGB")
    assert img.size == (400, 240)
    pixels = {tuple(int(v) for v in px) for px in np.asarray(img).reshape(-1, 3)}
    assert ROBOT_RGB[0] in pixels and ROBOT_RGB[1] in pixels
    assert not list(tmp_path.glob("sub/.plan.png*")), "no temporary file left behind"


def test_distinct_colours_are_distinct():
    c = distinct_colours(30)
    assert len({tuple(v) for v in c}) == 30
