"""Shared builders for node tests (imported by the test modules of this folder)."""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np

from rgx.algo.grid import OccupancyGrid
from rgx.algo.rrg import RRG, RRGParams
from rgx.node.planjob import PlanOutcome, PlanRequest, RobotPart
from rgx.protocol import (
    MAP_TILE_CELLS,
    Command,
    GridPayload,
    Keys,
    MapTiles,
    MapUpdate,
    MaskPayload,
    Pose,
    Progress,
    Subtask,
    encode,
    tile_grid_shape,
)
from rgx.transport.bus import Bus


def open_room(rows: int = 40, cols: int = 60, resolution: float = 0.1) -> OccupancyGrid:
    d = np.full((rows, cols), -1, np.int8)
    d[: rows // 2, :] = 0
    d[0, :] = d[:, 0] = d[:, -1] = 100
    return OccupancyGrid(d, resolution)


def map_msg(source: str, grid: OccupancyGrid, seq: int = 1, t: float = 0.0) -> MapUpdate:
    """A whole map, as a core takes it."""
    return MapUpdate(source=source, seq=seq, t=t, grid=GridPayload.from_grid(grid))


_EPOCHS = itertools.count(1)


def map_tiles(source: str, grid: OccupancyGrid, t: float = 0.0) -> MapTiles:
    """A whole map as it travels on a bus: the snapshot of a new stream, complete on its
    own (every call starts a new stream, so each one replaces the map held)."""
    tr, tc = tile_grid_shape(*grid.shape, MAP_TILE_CELLS)
    n = tr * tc
    return MapTiles.of(
        grid, list(range(n)), [1] * n, source=source, epoch=next(_EPOCHS), seq=1, t=t, full=True
    )


def pose(
    robot: str, x: float = 1.0, y: float = 1.0, seq: int = 1, t: float = 0.0, odo: float = 0.0
) -> Pose:
    return Pose(robot=robot, seq=seq, t=t, x=x, y=y, yaw=0.0, odometry_m=odo)


def progress(
    robot: str,
    subtask_id: int,
    seq: int,
    state: str = "exploring",
    explored: float = 0.0,
    remaining: float = 0.0,
    expected: float = 10.0,
    t: float = 0.0,
) -> Progress:
    return Progress(
        robot=robot,
        seq=seq,
        t=t,
        subtask_id=subtask_id,
        state=state,  # type: ignore[arg-type]
        explored_workload_m=explored,
        remaining_workload_m=remaining,
        expected_workload_m=expected,
    )


def fake_outcome(request: PlanRequest, regions_per_robot: list[int]) -> PlanOutcome:
    shape = request.grid.shape
    parts = []
    for i, n in enumerate(regions_per_robot):
        roi = np.zeros(shape, dtype=bool)
        if n:
            roi[-5:, i * 5 : i * 5 + 5] = True
        xy = request.robots_xy[i]
        path = np.array([xy, xy + np.array([0.5, 0.0])]) if n else np.zeros((0, 2))
        parts.append(RobotPart(n, roi, path, 10.0 * n, roi, path[-1] if n else None))
    return PlanOutcome(
        plan_id=request.plan_id,
        parts=tuple(parts),
        regions=sum(regions_per_robot),
        unassigned=0,
        makespan_m=10.0 * max(regions_per_robot, default=0),
        travel_per_area_m_per_m2=0.1,
        rrg=RRG(RRGParams()),
        compute_s=0.001,
        stages_ms={},
        greedy=request.settings.assigns_greedily(len(parts), request.grid.area_m2),
    )


async def start_when_up(control: Bus, robots: Sequence[str]) -> None:
    """Wait for the simulator's, the center's and every client's liveliness token (each
    node declares it once its subscriptions exist), then send the start command."""
    live = control.watch_liveliness(Keys.ALIVE_ALL)
    needed = {Keys.alive("sim"), Keys.alive("center")}
    needed |= {Keys.alive("client", r) for r in robots}
    seen: set[str] = set()
    async for ev in live:
        seen.add(ev.key)
        if needed <= seen:
            break
    live.close()
    control.publish(Keys.CMD, encode(Command(kind="start", issued_by="test")))


def region_subtask(
    sid: int, regions: int = 2, guide: Sequence[tuple[float, float]] = ((1.0, 1.0), (2.0, 1.0))
) -> Subtask:
    """A region subtask for r1 on :func:`open_room`: the ROI is its lower 15 rows."""
    roi = np.zeros((40, 60), bool)
    roi[25:, :] = True
    return Subtask(
        robot="r1",
        subtask_id=sid,
        plan_id=1,
        t=0.0,
        roi=MaskPayload.from_mask(roi),
        guide_path=list(guide),
        expected_workload_m=12.0,
        regions=regions,
    )
