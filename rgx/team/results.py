"""A team's results folder: the merged map, trajectories, metrics and a picture,
written atomically file by file (also as a checkpoint while the team runs).
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np

from rgx.algo.grid import OccupancyGrid
from rgx.maps import save_map
from rgx.team.monitor import (
    Monitor,
)

log = logging.getLogger("rgx.team")


def write_results(
    folder: Path, monitor: Monitor, metrics: dict[str, object], truth: OccupancyGrid
) -> None:
    from PIL import ImageDraw

    from rgx.fileio import atomic_write
    from rgx.recording.render import ROBOT_RGB, map_image, save_png

    grid = monitor.team_map()
    save_map(grid, folder / "map.yaml")
    trajectories = {r: tr.trajectory for r, tr in monitor.tracks.items()}
    atomic_write(folder / "trajectories.json", json.dumps(trajectories).encode())
    atomic_write(folder / "metrics.json", json.dumps(metrics, indent=1, default=str).encode())
    scale = 2
    img = map_image(grid, scale=scale)
    draw = ImageDraw.Draw(img)
    for i, traj in enumerate(trajectories.values()):
        if len(traj) < 2:
            continue
        xy = np.asarray([(x, y) for _, x, y in traj])
        rc = grid.world_to_continuous(xy)
        pts = [(float(c * scale), float((grid.shape[0] - row) * scale)) for row, c in rc]
        draw.line(pts, fill=ROBOT_RGB[i % len(ROBOT_RGB)], width=2)
    save_png(img, folder / "final.png")
