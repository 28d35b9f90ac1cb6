"""Tune the method: benchmark-mode runs of a settings variant, for paired comparisons.

    python bench/variants.py --variant base --methods rgx,ctr,mtsp,gre --seeds 0,1 \
        --robots 2,4 --out results/tune-base.jsonl
    python bench/variants.py --variant lr3 --methods rgx --seeds 0,1 --out results/tune-lr3.jsonl
    python bench/variants.py --compare results/tune-base.jsonl results/tune-lr3.jsonl

A variant overrides settings of rgx only (the baselines keep theirs; with ``--shared`` its
planner settings go to every method, for a change to the shared basis): planner settings
(``rgx.algo.settings.PlannerSettings``; "planner" for every plan, "local" for the
clients' plans only), client settings (``rgx.client.ClientSettings``) or center settings
(``rgx.center.CenterSettings``); see :data:`VARIANTS`. Runs are plan
time ignored (a pure function of the seed), two at a time (``--procs``), appended to the
JSON-lines file as they finish (an interrupted sweep is continued by running it again).

``--compare BASE OTHER...`` prints, for each OTHER, rgx's AET against BASE's rgx run for
run (paired geometric mean per team size, a failed run counted at the time cap) and, when
BASE holds baseline runs, rgx against the best baseline of each map, team size and seed.
Tune on some seeds; report on fresh ones (``rgx bench --first-seed``).
"""

from __future__ import annotations

import argparse
import collections
import json
import math
import time
from dataclasses import replace
from multiprocessing import Pool
from pathlib import Path
from typing import Any

DEFAULT_MAPS = "empty,grid,random,campus," + ",".join(
    f"../shared/maps/{m}.yaml"
    for m in (
        "hotel_L1",
        "hotel_L2",
        "depot",
        "battle_royale",
        "stage_cave",
        "random_obstacles_15_crop",
    )
)
VARIANTS: dict[str, dict[str, dict[str, Any]]] = {
    "base": {},
    "cshare": {"planner": {"greedy_cluster_share": True}},
    "sum": {"planner": {"objective": "sum"}},
    "nofill": {"planner": {"fill_empty_robots": False}},
    "noguide": {"client": {"follow_guide_path": False}},
    "endguide": {"client": {"end_guide_when_known": True}},
    "nobarren": {"client": {"skip_barren_goals": False}},
    "nolr": {"client": {"local_replan_s": None}},
    "lr3": {"client": {"local_replan_s": 3.0}},
    "lr05": {"client": {"local_replan_s": 0.5}},
    "per6": {"center": {"periodic_replan_s": 6.0}},
    "keep6": {"center": {"periodic_replan_s": 6.0, "keep_assignments": True}},
    "keep": {"center": {"keep_assignments": True}},
    "sw6": {"center": {"switch_cost_m": 6.0}},
    "sw12": {"center": {"switch_cost_m": 12.0}},
    "sw6keep": {"center": {"switch_cost_m": 6.0, "keep_assignments": True}},
    "own": {"center": {"ratio_area": "own"}},
    "hk": {"planner": {"solver": "held-karp"}},
    "lat": {"client": {"objective": "latency"}},
    "latall": {"planner": {"objective": "latency"}},
    "latc": {"center": {"objective": "latency"}},
    "latlocal": {"local": {"objective": "latency"}},
    "gain": {"planner": {"viewpoint_score": "gain"}},
    "unseen": {"client": {"end_unseeable_goals": True}},
    "gainlocal": {"local": {"viewpoint_score": "gain"}},
    "noassign": {"center": {"progress_over_assignment": False}},
    "stale25": {"center": {"replan_work_share": 0.25}},
    "stale50": {"center": {"replan_work_share": 0.5}},
    "stale25keep": {"center": {"replan_work_share": 0.25, "keep_assignments": True}},
    "cheaper": {"center": {"route_start": "cheaper"}},
    "warm": {"center": {"route_start": "warm"}},
    "compiled": {"center": {"route_search": "compiled"}},
    "descent": {"center": {"route_search": "descent"}},
    "ab50": {"center": {"abnormal_share": 0.5}},
    "ab100": {"center": {"abnormal_share": 1.0}},
    "guided": {"center": {"route_search": "guided"}},
    "greedyc": {"center": {"assignment": "greedy"}},
    "auto": {"center": {"assignment": "auto"}},
    "routes": {"center": {"assignment": "routes"}},
    "mri0": {"center": {"min_replan_interval_s": 0.0}},
    # Session 26's two greedy-plan options, one at a time and both.
    "noabg": {"center": {"abnormal_when_greedy": False}},
    "endg": {"client": {"end_greedy_guide_when_known": True}},
    "s26": {
        "center": {"abnormal_when_greedy": False},
        "client": {"end_greedy_guide_when_known": True},
    },
    "stall20": {"planner": {"solver_stall_solutions": 20, "solver_solution_limit": None}},
    "nostall": {"center": {"solver_stall_solutions": None, "solver_solution_limit": 50}},
}
TIME_CAP_S = 3600.0
_FIELDS = (
    "method", "robots", "seed", "outcome", "aet_s", "adt_m", "aor", "coverage", "sim_time_s",
    "wall_time_s", "robot_s", "plans_by_trigger", "reroutes", "abandoned_m",
    "frontiers_dropped", "reason", "lower_bound_s", "barren_goals", "subtasks_cut",
    "subtask_cost_ratios", "curve", "observable_m2", "dry_s", "subtasks_sent", "assignments",
    "assignments_cut", "assignment_cost_ratios",
)  # fmt: skip


def run_case(case: tuple[str, str, int, int, str, bool, float]) -> dict[str, Any]:
    method, map_name, robots, seed, variant, shared, time_cap_s = case
    import rgx.evaluation.simrun as simrun
    from rgx.center import CenterSettings
    from rgx.client import ClientSettings
    from rgx.node.planjob import PlanOutcome, PlanRequest, run_plan

    over = VARIANTS[variant] if method == "rgx" else {}
    if shared and method != "rgx":
        over = {"planner": VARIANTS[variant].get("planner", {})}
    planner, client, center, local = (
        over.get(k, {}) for k in ("planner", "client", "center", "local")
    )
    simrun.ClientSettings = (  # type: ignore[misc]
        (lambda **kw: ClientSettings(**{**kw, **client})) if client else ClientSettings
    )
    simrun.CenterSettings = (  # type: ignore[misc]
        (lambda **kw: CenterSettings(**{**kw, **center})) if center else CenterSettings
    )

    def plan_fn(request: PlanRequest) -> PlanOutcome:
        if planner:
            request = replace(request, settings=replace(request.settings, **planner))
        if local and request.roi is not None:  # a client's plan (the center's has none)
            request = replace(request, settings=replace(request.settings, **local))
        return run_plan(request)

    spec = simrun.RunSpec(
        method=method,  # type: ignore[arg-type]
        map_name=map_name,
        robots=robots,
        seed=seed,
        compute_time="ignored",
        reference=False,
        time_cap_s=time_cap_s,
    )
    record = simrun.TeamRun(spec, simrun.make_arena(spec), plan_fn=plan_fn).run().record
    out = {k: getattr(record, k) for k in _FIELDS}
    out["map"] = Path(map_name).stem if map_name.endswith(".yaml") else map_name
    out["variant"] = variant
    out["shared"] = shared
    return out


def _aet(d: dict[str, Any]) -> float:
    return float(d["aet_s"]) if d["aet_s"] is not None else TIME_CAP_S


def _best(rows: list[dict[str, Any]]) -> dict[tuple[str, int, int], float]:
    """The best baseline's AET per map, team size and seed."""
    best: dict[tuple[str, int, int], float] = {}
    for d in rows:
        if d["method"] != "rgx":
            key = (d["map"], d["robots"], d["seed"])
            best[key] = min(best.get(key, math.inf), _aet(d))
    return best


def compare(base_path: Path, others: list[Path]) -> None:
    rows = [json.loads(line) for line in base_path.open()]
    base = {(d["method"], d["map"], d["robots"], d["seed"]): _aet(d) for d in rows}
    for path in others:
        mine = [json.loads(line) for line in path.open()]
        # A shared-basis variant holds its own baselines: rgx is judged against those.
        best = _best(mine) or _best(rows)
        paired: dict[int, list[float]] = collections.defaultdict(list)
        against: dict[int, list[float]] = collections.defaultdict(list)
        others_paired: dict[str, list[float]] = collections.defaultdict(list)
        for d in mine:
            key = (d["map"], d["robots"], d["seed"])
            own = (d["method"], *key)
            if d["method"] != "rgx":
                if own in base:
                    others_paired[f"{d['method']} {d['robots']}r"].append(
                        math.log(_aet(d) / base[own])
                    )
                continue
            if own in base:
                paired[d["robots"]].append(math.log(_aet(d) / base[own]))
            if key in best:
                against[d["robots"]].append(math.log(_aet(d) / best[key]))

        def gm(logs: dict[int, list[float]]) -> str:
            return ", ".join(
                f"{k} robots {math.exp(sum(v) / len(v)):.3f} (n={len(v)})"
                for k, v in sorted(logs.items())
            )

        print(f"{path}: rgx / base rgx: {gm(paired) or '-'}; rgx / best baseline: "
              f"{gm(against) or '-'}")  # fmt: skip
        if others_paired:
            print("  baselines / base: " + ", ".join(
                f"{k} {math.exp(sum(v) / len(v)):.3f} (n={len(v)})"
                for k, v in sorted(others_paired.items())
            ))  # fmt: skip


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--variant", choices=sorted(VARIANTS), default="base")
    ap.add_argument("--methods", default="rgx")
    ap.add_argument("--maps", default=DEFAULT_MAPS)
    ap.add_argument("--robots", default="2,4")
    ap.add_argument("--seeds", default="0,1")
    ap.add_argument("--procs", type=int, default=2)
    ap.add_argument("--out", type=Path)
    ap.add_argument(
        "--shared",
        action="store_true",
        help="the variant's planner settings are the shared basis: every method gets them",
    )
    ap.add_argument(
        "--time-cap-s",
        type=float,
        default=TIME_CAP_S,
        help="end each run at this simulated time; its record's curve and coverage say how "
        f"far it got (--compare counts an unfinished run at {TIME_CAP_S:g} s)",
    )
    ap.add_argument("--compare", nargs="+", type=Path, metavar="FILE")
    args = ap.parse_args()
    if args.compare:
        compare(args.compare[0], args.compare[1:])
        return 0
    if args.out is None:
        ap.error("--out is needed to run a variant")
    maps = args.maps.split(",")
    cases = [
        (m, mp, int(k), int(s), args.variant, args.shared, args.time_cap_s)
        for s in args.seeds.split(",")
        for mp in maps
        for k in args.robots.split(",")
        for m in args.methods.split(",")
    ]
    done = set()
    if args.out.exists():
        for line in args.out.open():
            d = json.loads(line)
            done.add((d["method"], d["map"], d["robots"], d["seed"]))
    todo = [
        c for c in cases if (c[0], Path(c[1]).stem if c[1].endswith(".yaml") else c[1],
                             c[2], c[3]) not in done
    ]  # fmt: skip
    t0 = time.perf_counter()
    with Pool(args.procs, maxtasksperchild=4) as pool, args.out.open("a") as f:
        for d in pool.imap_unordered(run_case, todo):
            f.write(json.dumps(d) + "\n")
            f.flush()
    print(f"{len(todo)} runs in {time.perf_counter() - t0:.0f} s -> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
