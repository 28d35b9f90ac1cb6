"""Where in a run the methods differ: the time to each share of the coverage goal, and
the exploration time split into overlap and area per metre.

    python bench/phases.py RESULTS/runs.jsonl [MORE.jsonl ...]
    python bench/phases.py --base BASE.jsonl VARIANT.jsonl   # rgx, paired run for run

Reads the records of ``rgx bench`` (``runs.jsonl``) or of ``bench/variants.py`` (which
keep the explored-share curve), and prints per method and team size, as geometric means
over the runs that completed:

- the simulated time at which the explored share first reached 50, 80, 90, 95 and 98%
  of the observable area, and the AET (the coverage goal);
- AOR, the overlap (the robots' own known areas summed, over the team's);
- the area each robot came to know per metre it drove, ``A * AOR / (k * ADT)``, with A
  the area known at the end, k the robots and ADT the mean distance a robot drove ("-"
  when a record does not keep the observable area).

The robots drive all the time, so the exploration time goes as AOR over the area per
metre: a method is faster only by overlapping less or by seeing more per metre.

With ``--base``, it prints instead rgx's times to the same shares against BASE's rgx run
of the same map, team size and seed (paired geometric mean per team size): which phase
of the exploration a variant changed.
"""

from __future__ import annotations

import argparse
import collections
import json
import math
from pathlib import Path
from typing import Any

SHARES = (0.5, 0.8, 0.9, 0.95, 0.98)


def time_to(curve: list[list[float]], share: float, aet: float) -> float:
    """The first sample time at which the explored share reached ``share`` (AET if the
    curve never shows it)."""
    for t, explored in curve:
        if explored >= share:
            return max(float(t), 1e-9)
    return aet


def gmean(values: list[float]) -> float:
    return math.exp(sum(math.log(v) for v in values) / len(values))


def summarise(rows: list[dict[str, Any]]) -> list[str]:
    groups: dict[tuple[int, str], list[dict[str, Any]]] = collections.defaultdict(list)
    for d in rows:
        if d.get("outcome") == "complete" and d.get("aet_s") and d.get("curve"):
            groups[(int(d["robots"]), str(d["method"]))].append(d)

    head = " | ".join(f"to {round(100 * s)}% [s]" for s in SHARES)
    out = [
        f"| robots | method | runs | {head} | AET [s] | AOR | own area per metre [m2/m] |",
        "|---|---|---|" + "---|" * len(SHARES) + "---|---|---|",
    ]
    for (k, method), ds in sorted(groups.items()):
        times = [gmean([time_to(d["curve"], s, d["aet_s"]) for d in ds]) for s in SHARES]
        aet = gmean([d["aet_s"] for d in ds])
        aor = gmean([d["aor"] for d in ds])
        rate = "-"
        if all(d.get("observable_m2") for d in ds):
            known = [d["observable_m2"] * d["coverage"] for d in ds]
            per_m = [a * d["aor"] / (k * d["adt_m"]) for a, d in zip(known, ds, strict=True)]
            rate = f"{gmean(per_m):.2f}"
        cells = " | ".join(f"{t:.1f}" for t in times)
        out.append(f"| {k} | {method} | {len(ds)} | {cells} | {aet:.1f} | {aor:.3f} | {rate} |")
    return out


def paired(base: list[dict[str, Any]], rows: list[dict[str, Any]]) -> list[str]:
    def key(d: dict[str, Any]) -> tuple[str, int, int]:
        return (str(d["map"]), int(d["robots"]), int(d["seed"]))

    def ok(d: dict[str, Any]) -> bool:
        return d["method"] == "rgx" and d.get("outcome") == "complete" and bool(d.get("curve"))

    before = {key(d): d for d in base if ok(d)}
    ratios: dict[int, list[list[float]]] = collections.defaultdict(list)
    for d in rows:
        b = before.get(key(d))
        if b is None or not ok(d):
            continue
        ratios[int(d["robots"])].append(
            [
                time_to(d["curve"], s, d["aet_s"]) / time_to(b["curve"], s, b["aet_s"])
                for s in SHARES
            ]
            + [d["aet_s"] / b["aet_s"]]
        )
    head = " | ".join(f"to {round(100 * s)}%" for s in SHARES)
    out = [f"| robots | pairs | {head} | AET |", "|---|---|" + "---|" * (len(SHARES) + 1)]
    for k, rs in sorted(ratios.items()):
        means = [gmean([r[i] for r in rs]) for i in range(len(SHARES) + 1)]
        out.append(f"| {k} | {len(rs)} | " + " | ".join(f"{m:.3f}" for m in means) + " |")
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", type=Path, help="runs.jsonl files")
    parser.add_argument("--base", type=Path, help="compare rgx with this file's, run for run")
    args = parser.parse_args()
    rows = [json.loads(line) for path in args.runs for line in path.open() if line.strip()]
    if args.base is not None:
        base = [json.loads(line) for line in args.base.open() if line.strip()]
        print("\n".join(paired(base, rows)))
        return
    missing = [d for d in rows if not d.get("curve")]
    if missing:
        raise SystemExit(
            f"{len(missing)} of {len(rows)} records have no curve (made before "
            "bench/variants.py kept it); run them again"
        )
    print("\n".join(summarise(rows)))


if __name__ == "__main__":
    main()
