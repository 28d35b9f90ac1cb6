"""Planner benchmark: time ``plan()`` per stage on half-explored maps.

Everything here is measured side by side in one run; figures are medians of repeated
plans on the same input. ``rgx bench-plan`` is the command line front end.
"""

from __future__ import annotations

import math
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace

import numpy as np

from rgx.algo.grid import OCCUPIED, UNKNOWN, OccupancyGrid
from rgx.algo.planner import STAGES, Plan, plan
from rgx.algo.routing import OrToolsSolver, makespan_lower_bound, solve_open_vrp
from rgx.algo.sensor import partially_explored
from rgx.algo.settings import Objective, PlannerSettings

TEAM_SIZES = (1, 2, 4, 8)


@dataclass(frozen=True)
class CaseResult:
    """Medians over repeats, milliseconds; ``mode`` is 'cold' (a new RRG) or 'warm'."""

    map: str
    cells: int
    robots: int
    mode: str
    repeats: int
    total_ms: float
    total_p95_ms: float
    stages_ms: dict[str, float]
    frontiers: int
    regions: int
    rrg_nodes: int
    makespan_m: float


def _median_stages(plans: Sequence[Plan]) -> dict[str, float]:
    return {s: 1000 * statistics.median(p.timings_s[s] for p in plans) for s in STAGES}


def _p95(values: Sequence[float]) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, math.ceil(0.95 * len(ordered)) - 1)]


def time_case(
    name: str,
    truth: OccupancyGrid,
    starts: np.ndarray,
    robots: int,
    *,
    settings: PlannerSettings,
    repeats: int,
    fraction: float = 0.5,
    seed: int = 0,
) -> list[CaseResult]:
    """Cold and warm plans for one map and team size on a map ``fraction`` explored.

    Warm plans reuse the RRG of a plan made when the map was 5 points less explored, as
    the center does between two plans.
    """
    xy = starts[:robots, :2]
    known = partially_explored(
        truth, xy, fraction, range_m=settings.sensor_range_m, robot_radius_m=settings.robot_radius_m
    )
    earlier = partially_explored(
        truth,
        xy,
        max(0.0, fraction - 0.05),
        range_m=settings.sensor_range_m,
        robot_radius_m=settings.robot_radius_m,
    )
    out = []
    for mode in ("cold", "warm"):
        plans = []
        for r in range(repeats):
            rng = np.random.default_rng(seed + r)
            rrg = None
            if mode == "warm":
                rrg = plan(earlier, xy, rng=rng, settings=settings).rrg
            plans.append(plan(known, xy, rng=rng, settings=settings, rrg=rrg))
        totals = [1000 * p.total_time_s for p in plans]
        last = plans[-1]
        out.append(
            CaseResult(
                map=name,
                cells=truth.shape[0] * truth.shape[1],
                robots=robots,
                mode=mode,
                repeats=repeats,
                total_ms=statistics.median(totals),
                total_p95_ms=_p95(totals),
                stages_ms=_median_stages(plans),
                frontiers=len(last.frontiers),
                regions=last.graph.size,
                rrg_nodes=last.rrg.n_nodes,
                makespan_m=statistics.median(p.routes.makespan_m for p in plans),
            )
        )
    return out


def resample(grid: OccupancyGrid, factor: float) -> OccupancyGrid:
    """The same map at ``factor`` times the cells per metre (2: half-size cells).

    Down-sampling keeps the most cautious state of each block: occupied, else unknown.
    """
    if factor >= 1:
        f = round(factor)
        data = grid.data.repeat(f, axis=0).repeat(f, axis=1)
        return OccupancyGrid(data, grid.resolution / f, grid.origin)
    f = round(1 / factor)
    rows, cols = grid.shape[0] // f, grid.shape[1] // f
    blocks = grid.data[: rows * f, : cols * f].reshape(rows, f, cols, f)
    occ = (blocks == OCCUPIED).any(axis=(1, 3))
    unk = (blocks == UNKNOWN).any(axis=(1, 3))
    data = np.where(occ, OCCUPIED, np.where(unk, UNKNOWN, 0)).astype(np.int8)
    return OccupancyGrid(data, grid.resolution * f, grid.origin)


@dataclass(frozen=True)
class ScalingResult:
    """Per-stage medians (ms) at several cell sizes of the same half-explored map."""

    map: str
    resolutions_m: tuple[float, ...]
    cells: tuple[int, ...]
    stages_ms: dict[str, tuple[float, ...]]
    exponents: dict[str, float]
    """Fitted exponent b in time ~ cells^b per stage (1 = linear)."""


def scaling(
    name: str, truth: OccupancyGrid, starts: np.ndarray, *, settings: PlannerSettings, repeats: int
) -> ScalingResult:
    """Cold plans with 4 robots on the map at cells 2x coarser, as is, and 2x finer."""
    xy = starts[:4, :2]
    base = partially_explored(
        truth, xy, 0.5, range_m=settings.sensor_range_m, robot_radius_m=settings.robot_radius_m
    )
    grids = [resample(base, 0.5), base, resample(base, 2.0)]
    # The robot radius and spacings are in metres: nothing else changes with the cell size.
    per_stage: dict[str, list[float]] = {s: [] for s in STAGES}
    for g in grids:
        plans = [
            plan(g, xy, rng=np.random.default_rng(r), settings=settings) for r in range(repeats)
        ]
        for s, v in _median_stages(plans).items():
            per_stage[s].append(v)
    cells = tuple(g.shape[0] * g.shape[1] for g in grids)
    logc = np.log(np.asarray(cells, dtype=float))
    exps = {}
    for s, vals in per_stage.items():
        y = np.log(np.maximum(np.asarray(vals), 1e-3))
        exps[s] = float(np.polyfit(logc, y, 1)[0])
    return ScalingResult(
        name,
        tuple(g.resolution for g in grids),
        cells,
        {s: tuple(v) for s, v in per_stage.items()},
        exps,
    )


@dataclass(frozen=True)
class SolverResult:
    """Routing quality against the time limit on one fixed problem."""

    map: str
    robots: int
    regions: int
    objective: str
    time_limit_ms: float
    makespan_m: float
    total_m: float
    gap_pct: float
    """Makespan (or total, for 'sum') above the best found by any run, percent."""
    lower_bound_gap_pct: float
    """Makespan above :func:`rgx.algo.routing.makespan_lower_bound`, percent."""


def solver_quality(
    name: str,
    truth: OccupancyGrid,
    starts: np.ndarray,
    *,
    settings: PlannerSettings,
    robots: int = 4,
    limits_ms: Sequence[float] = (10, 25, 50, 100, 250, 1000),
    reference_ms: float = 5000,
) -> list[SolverResult]:
    """Solve the routing problem of one plan with several time limits and both objectives.

    The plan is made with ``assignment="routes"`` whatever ``settings`` say: this times
    the routing search, which a greedy assignment does not run."""
    settings = replace(settings, assignment="routes")
    xy = starts[:robots, :2]
    known = partially_explored(
        truth, xy, 0.5, range_m=settings.sensor_range_m, robot_radius_m=settings.robot_radius_m
    )
    p = plan(known, xy, rng=np.random.default_rng(0), settings=settings)
    bound = makespan_lower_bound(p.problem)
    solver = OrToolsSolver()
    rows: list[SolverResult] = []
    objectives: tuple[Objective, ...] = ("makespan", "sum")
    for objective in objectives:
        runs = []
        for limit in (*limits_ms, reference_ms):
            r = solve_open_vrp(
                p.problem, objective=objective, solver=solver, time_limit_s=limit / 1000
            )
            runs.append((limit, r))
        key: Callable[[float, float], float] = (
            (lambda m, t: m) if objective == "makespan" else (lambda m, t: t)
        )
        best = min(key(r.makespan_m, r.total_m) for _, r in runs)
        rows.extend(
            SolverResult(
                map=name,
                robots=robots,
                regions=p.graph.size,
                objective=objective,
                time_limit_ms=limit,
                makespan_m=r.makespan_m,
                total_m=r.total_m,
                gap_pct=100 * (key(r.makespan_m, r.total_m) / best - 1) if best > 0 else 0.0,
                lower_bound_gap_pct=100 * (r.makespan_m / bound - 1) if bound > 0 else 0.0,
            )
            for limit, r in runs
        )
    return rows


def run(
    maps: Sequence[tuple[str, OccupancyGrid, np.ndarray]],
    *,
    settings: PlannerSettings,
    repeats: int,
    team_sizes: Sequence[int] = TEAM_SIZES,
    scaling_map: str | None = "campus",
    quality_cases: Sequence[tuple[str, int]] = (("campus", 4), ("campus", 8)),
    progress: Callable[[str], None] = lambda _msg: None,
) -> dict[str, object]:
    """The whole benchmark; returns a JSON-ready dict."""
    t0 = time.perf_counter()
    # Import OR-Tools and warm its code paths once so the first case is not charged for it.
    warm_name, warm_truth, warm_starts = maps[0]
    time_case(warm_name, warm_truth, warm_starts, 1, settings=settings, repeats=1)
    cases: list[CaseResult] = []
    for name, truth, starts in maps:
        for k in team_sizes:
            if k > starts.shape[0]:
                continue
            progress(f"{name}: {k} robot(s)")
            cases.extend(time_case(name, truth, starts, k, settings=settings, repeats=repeats))
    by_name = {name: (truth, starts) for name, truth, starts in maps}
    scale = None
    if scaling_map in by_name:
        progress(f"{scaling_map}: scaling with the cell count")
        truth, starts = by_name[scaling_map]
        scale = scaling(scaling_map, truth, starts, settings=settings, repeats=repeats)
    quality: list[SolverResult] = []
    for qname, qrobots in quality_cases:
        if qname not in by_name or qrobots > by_name[qname][1].shape[0]:
            continue
        progress(f"{qname}: routing quality against the time limit, {qrobots} robots")
        truth, starts = by_name[qname]
        quality += solver_quality(qname, truth, starts, settings=settings, robots=qrobots)
    return {
        "settings": asdict(settings),
        "repeats": repeats,
        "cases": [asdict(c) for c in cases],
        "scaling": asdict(scale) if scale else None,
        "solver_quality": [asdict(q) for q in quality],
        "elapsed_s": time.perf_counter() - t0,
    }


def markdown(result: dict[str, object]) -> str:
    """The benchmark as Markdown tables."""
    lines = []
    settings = result["settings"]
    assert isinstance(settings, dict)
    lines.append(
        f"Solver time limit {1000 * settings['solver_time_limit_s']:.0f} ms, objective "
        f"{settings['objective']}, {result['repeats']} repeats per case; medians in ms."
    )
    lines.append("")
    head = (
        "| map | cells | robots | mode | total | p95 | "
        + " | ".join(STAGES)
        + " | frontiers | regions | RRG nodes |"
    )
    lines.append(head)
    lines.append("|" + "---|" * (head.count("|") - 1))
    cases = result["cases"]
    assert isinstance(cases, list)
    for c in cases:
        st = " | ".join(f"{c['stages_ms'][s]:.1f}" for s in STAGES)
        lines.append(
            f"| {c['map']} | {c['cells']} | {c['robots']} | {c['mode']} | "
            f"**{c['total_ms']:.0f}** | {c['total_p95_ms']:.0f} | {st} | "
            f"{c['frontiers']} | {c['regions']} | {c['rrg_nodes']} |"
        )
    sc = result.get("scaling")
    if isinstance(sc, dict):
        lines += [
            "",
            f"Scaling on {sc['map']} (4 robots, cold), ms per stage at each cell count:",
            "",
        ]
        cells = sc["cells"]
        lines.append("| stage | " + " | ".join(f"{c} cells" for c in cells) + " | exponent |")
        lines.append("|" + "---|" * (len(cells) + 2))
        for s in STAGES:
            vals = " | ".join(f"{v:.1f}" for v in sc["stages_ms"][s])
            lines.append(f"| {s} | {vals} | {sc['exponents'][s]:.2f} |")
    q = result.get("solver_quality")
    if isinstance(q, list) and q:
        lines += [
            "",
            "Routing quality against the solver time limit (OR-Tools; gap: above the best "
            "of all runs of that objective; LB gap: makespan above a lower bound):",
            "",
            "| map | robots | regions | objective | limit ms | makespan m | total m | gap % "
            "| LB gap % |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        lines.extend(
            f"| {r['map']} | {r['robots']} | {r['regions']} | {r['objective']} | "
            f"{r['time_limit_ms']:.0f} | {r['makespan_m']:.1f} | {r['total_m']:.1f} | "
            f"{r['gap_pct']:.1f} | {r['lower_bound_gap_pct']:.1f} |"
            for r in q
        )
    lines += ["", f"Benchmark wall time {result['elapsed_s']:.0f} s."]
    return "\n".join(lines)
