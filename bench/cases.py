"""The cases a benchmark script runs: maps x team sizes x methods, one seed, plan time
ignored. Shared by the scripts in ``bench/`` that run :class:`~rgx.evaluation.simrun.TeamRun`
in their own process (``python bench/NAME.py``; this file sits beside them)."""

from __future__ import annotations

import argparse
from collections.abc import Iterator
from typing import Any


def add_case_options(
    ap: argparse.ArgumentParser,
    *,
    maps: str = "empty,grid,random,campus",
    robots: str = "1,2,4",
    methods: str = "rgx,ctr,mtsp,gre",
) -> None:
    """--maps, --robots, --methods (comma-separated) and --seed, with these defaults."""
    ap.add_argument("--maps", default=maps)
    ap.add_argument("--robots", default=robots)
    ap.add_argument("--methods", default=methods)
    ap.add_argument("--seed", type=int, default=0)


def cases(args: argparse.Namespace, **spec: Any) -> Iterator[tuple[Any, Any]]:
    """(RunSpec, Arena) for every map, team size and method of ``args``, in that order,
    plan time ignored; ``spec`` sets other RunSpec fields. The arena of a map and team
    size is built once, before its first method's run."""
    from rgx.evaluation.bench import expand_maps
    from rgx.evaluation.simrun import RunSpec, make_arena

    for name in expand_maps(args.maps.split(",")):
        for k in (int(v) for v in args.robots.split(",")):
            arena = None
            for method in args.methods.split(","):
                run = RunSpec(
                    method=method,
                    map_name=name,
                    robots=k,
                    seed=args.seed,
                    compute_time="ignored",
                    **spec,
                )
                arena = arena or make_arena(run)
                yield run, arena
