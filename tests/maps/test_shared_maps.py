"""The third-party maps in ../shared/maps (next to the repository) load and round-trip."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rgx.maps import clearance_m, load_map, reachable_free, resolve_map, save_map
from rgx.maps.mapserver import start_pose_comment

SHARED_MAPS = Path(__file__).resolve().parents[2].parent / "shared" / "maps"
YAML_FILES = sorted(SHARED_MAPS.glob("*.yaml")) if SHARED_MAPS.is_dir() else []

pytestmark = [
    pytest.mark.shared_maps,
    pytest.mark.skipif(not SHARED_MAPS.is_dir(), reason=f"{SHARED_MAPS} not found"),
]


@pytest.fixture(scope="module")
def catalogue() -> dict[str, dict[str, Any]]:
    entries = json.loads((SHARED_MAPS / "maps.json").read_text())
    return {entry["name"]: entry for entry in entries}


@pytest.mark.parametrize("yaml_path", YAML_FILES, ids=[p.stem for p in YAML_FILES])
def test_shared_map_loads_and_round_trips(
    yaml_path: Path, catalogue: dict[str, dict[str, Any]], tmp_path: Path
) -> None:
    entry = catalogue[yaml_path.stem]
    mf = load_map(yaml_path)
    grid = mf.grid
    cols, rows = entry["cells"]
    assert grid.shape == (rows, cols)
    assert grid.resolution == pytest.approx(entry["width_m"] / cols)
    assert grid.resolution == pytest.approx(entry["height_m"] / rows)
    assert grid.free.sum() * grid.cell_area_m2 == pytest.approx(entry["free_m2"], abs=0.1)

    assert len(mf.start_poses) == 1
    start = mf.start_poses[0]
    assert list(start) == pytest.approx(entry["start"])
    rc = tuple(grid.world_to_cell(start[:2]))
    assert bool(grid.in_bounds(rc))
    assert grid.free[rc]
    assert clearance_m(grid)[rc] >= 1.0

    copy = save_map(
        grid, tmp_path / yaml_path.name, comments=[start_pose_comment(p) for p in mf.start_poses]
    )
    back = load_map(copy)
    np.testing.assert_array_equal(back.grid.data, grid.data)
    assert (back.grid.resolution, back.grid.origin) == (grid.resolution, grid.origin)
    assert back.start_poses == mf.start_poses


@pytest.mark.parametrize("yaml_path", YAML_FILES, ids=[p.stem for p in YAML_FILES])
def test_shared_map_resolves_to_eight_connected_starts(yaml_path: Path) -> None:
    grid, poses = resolve_map(yaml_path)
    assert len(poses) == 8
    assert poses[0] == load_map(yaml_path).start_poses[0]
    region = reachable_free(grid, poses[:1])
    assert region.sum() == grid.free.sum()  # README: one connected free region
    clear = clearance_m(grid)
    xy = np.array([p[:2] for p in poses])
    for pose in poses:
        rc = tuple(grid.world_to_cell(pose[:2]))
        assert region[rc]
        assert clear[rc] >= 0.5
    gaps = np.linalg.norm(xy[:, None] - xy[None, :], axis=-1) + np.eye(len(poses)) * 9
    assert gaps.min() >= 1.0 - 1e-9
