"""Run a sweep in this one plain process (no dask, no pool), for comparisons.

    python bench/plain_runs.py --maps empty,grid,random,campus --robots 1,2,4 \
        --methods rgx,ctr,mtsp,gre --out /tmp/plain
    python bench/compare_runs.py --rates /tmp/plain results/bench-w1

writes ``runs.jsonl`` as ``rgx bench`` does (plan time ignored, seed 0 unless given), one
run after the other. Against a ``rgx bench --workers 1`` folder of the same sweep,
``compare_runs.py`` checks that the records are the same and compares each run's own wall
time: whether a run inside a dask worker is slower than in a plain process.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from cases import add_case_options, cases


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    add_case_options(ap)
    ap.add_argument("--out", type=Path, required=True, help="results folder (must not exist)")
    args = ap.parse_args()

    from rgx.evaluation.simrun import TeamRun

    args.out.mkdir(parents=True)
    t0 = time.perf_counter()
    with (args.out / "runs.jsonl").open("w") as f:
        for spec, arena in cases(args):
            record = TeamRun(spec, arena).run().record
            f.write(json.dumps(record.to_json(), separators=(",", ":")) + "\n")
            f.flush()
    print(f"{args.out}: sweep in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
