"""How far the center sends each robot: its first region against the nearest region.

    python bench/first_regions.py campus grid ../shared/maps/hotel_L2.yaml

For rgx (4 robots by default, seeds 0 and 1, plan time ignored): in every center plan,
for every robot with work, whether its first region is the region whose viewpoint is
nearest to it (RRG distance); if not, who has that nearest region, and how many metres
farther the first one lies. A probe of the planner's choices, not a benchmark figure.
"""

from __future__ import annotations

import argparse
import collections
import statistics
from typing import Any

import numpy as np


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("maps", nargs="+", help="built-in names or map_server YAML files")
    ap.add_argument("--robots", type=int, default=4)
    ap.add_argument("--seeds", default="0,1")
    args = ap.parse_args()

    import rgx.node.planjob as planjob
    from rgx.evaluation.simrun import RunSpec, TeamRun, make_arena

    counts: collections.Counter[str] = collections.Counter()
    farther_m: list[float] = []
    plan_method = planjob.plan_method

    def probe(method: str, grid: Any, robots_xy: Any, **kw: Any) -> Any:
        p = plan_method(method, grid, robots_xy, **kw)
        if kw.get("roi") is not None or len(p.assignments) < 2:
            return p  # a client's local plan
        distance = p.robot_distance_m  # (k, n): robot -> region viewpoint
        firsts = {a.regions[0] for a in p.assignments if a.regions}
        for v, a in enumerate(p.assignments):
            if not a.regions:
                continue
            first, nearest = a.regions[0], int(np.argmin(distance[v]))
            counts["robots with work"] += 1
            if first == nearest:
                counts["first = nearest"] += 1
                continue
            farther_m.append(float(distance[v, first] - distance[v, nearest]))
            if nearest in firsts:
                counts["nearest is a teammate's first"] += 1
            elif nearest in a.regions:
                counts["nearest later in its own route"] += 1
            else:
                counts["nearest in a teammate's route"] += 1
        return p

    planjob.plan_method = probe  # run_plan looks it up at call time
    for name in args.maps:
        for seed in (int(s) for s in args.seeds.split(",")):
            spec = RunSpec(
                method="rgx",
                map_name=name,
                robots=args.robots,
                seed=seed,
                compute_time="ignored",
                reference=False,
            )
            TeamRun(spec, make_arena(spec)).run()
    for key, value in counts.items():
        print(f"{key}: {value}")
    if len(farther_m) >= 2:
        q = statistics.quantiles(farther_m, n=4)
        print(
            f"first region farther than the nearest by: median {statistics.median(farther_m):.1f} m"
            f" (quartiles {q[0]:.1f}-{q[2]:.1f} m, {len(farther_m)} robots)"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
