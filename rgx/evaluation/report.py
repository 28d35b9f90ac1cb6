"""From benchmark records to files: ``runs.json``/``runs.csv``, ``summary.md`` and plots.

Pure functions of :class:`~rgx.evaluation.records.RunRecord` lists (no simulation here), so
a report can be made again from a results folder (:func:`read_runs`) without rerunning.

Conventions of the summary (also stated in ``summary.md``):

* Runs are grouped by (map, team size, compute-time mode); within a group, by method.
* A run *succeeded* when ``outcome == "complete"``. AET, ADT, AOR and AET / lower bound are
  averaged over the successful runs only; the number of successes is always shown next to
  them ("k/n") and a group with a failure is flagged, so a failure is never averaged away.
* Spread is the sample standard deviation (``ddof=1``) over those runs, 0 for a single run.
* AET / lower bound is the mean of the per-run ratios.
* Planning latency uses every run that planned (failed ones too: their plans were real):
  "median" is the median over runs of each run's median latency, "max" the largest
  latency of any plan of any run.
* Ratios are baseline / rgx of the means: > 1 means rgx is lower, i.e. faster (AET),
  drives less (ADT) or overlaps less (AOR).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import statistics
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from rgx.algo.baselines import Method
from rgx.algo.grid import FloatArray
from rgx.evaluation.records import (
    ACTIVITIES,
    BASELINES,
    COMPUTE_TIMES,
    ComputeTime,
    RunRecord,
)
from rgx.fileio import atomic_write

Metric = Literal["aet", "adt", "aor"]
METRICS: tuple[Metric, ...] = ("aet", "adt", "aor")

METHOD_COLOURS: dict[str, str] = {
    "rgx": "#d62728",
    "ctr": "#1f77b4",
    "mtsp": "#2ca02c",
    "gre": "#ff7f0e",
}
"""One fixed colour per method in every plot (rgx: red)."""
_OTHER_COLOUR = "#7f7f7f"

_METRIC_LABELS: dict[Metric, tuple[str, str]] = {
    "aet": ("AET [s]", "exploration time (AET)"),
    "adt": ("ADT [m]", "mean distance driven per robot (ADT)"),
    "aor": ("AOR [-]", "area overlap ratio (AOR = sum of robot areas / union)"),
}
_DPI = 100


class ReportError(ValueError):
    """A results folder could not be read (or a report could not be made from it)."""


# -- runs.json / runs.csv ----------------------------------------------------------------


def write_runs(records: Sequence[RunRecord], folder: str | os.PathLike[str]) -> list[Path]:
    """Write ``runs.json`` (every field, one run a line) and ``runs.csv`` (scalars) atomically.

    The CSV header is the union of the rows' keys, in the order they are first seen; an
    empty cell stands for None.
    """
    out = Path(folder)
    lines = [json.dumps(r.to_json(), separators=(",", ":")) for r in records]
    text = "[\n" + ",\n".join(lines) + "\n]\n" if lines else "[]\n"
    paths = [atomic_write(out / "runs.json", text.encode())]
    rows = [r.csv_row() for r in records]
    header: dict[str, None] = {}
    for row in rows:
        header.update(dict.fromkeys(row))
    buf = io.StringIO(newline="")
    writer = csv.DictWriter(buf, fieldnames=list(header), lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    paths.append(atomic_write(out / "runs.csv", buf.getvalue().encode()))
    return paths


def read_runs(folder: str | os.PathLike[str]) -> list[RunRecord]:
    """The runs of ``folder/runs.json``; :class:`ReportError` naming the file if it is
    missing or does not hold a list of runs."""
    path = Path(folder) / "runs.json"
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise ReportError(f"{path}: no such file (not a results folder?)") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ReportError(f"{path}: cannot read runs: {exc}") from exc
    if not isinstance(data, list):
        raise ReportError(f"{path}: expected a JSON list of runs, got {type(data).__name__}")
    records = []
    for i, item in enumerate(data):
        try:
            if not isinstance(item, dict):
                raise TypeError(f"expected an object, got {type(item).__name__}")
            records.append(RunRecord.from_json(item))
        except (TypeError, ValueError, KeyError) as exc:
            raise ReportError(f"{path}: run {i} is not a valid run record: {exc}") from exc
    return records


def read_jsonl(folder: str | os.PathLike[str]) -> list[RunRecord]:
    """The runs of ``folder/runs.jsonl`` (one JSON record a line, appended as runs finish).
    A last line cut short (the benchmark was killed mid-write) is left out; any other bad
    line is a :class:`ReportError` naming the file and the line."""
    path = Path(folder) / "runs.jsonl"
    try:
        lines = path.read_text().splitlines()
    except FileNotFoundError:
        raise ReportError(f"{path}: no such file (not a results folder?)") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ReportError(f"{path}: cannot read runs: {exc}") from exc
    records = []
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            records.append(RunRecord.from_json(json.loads(line)))
        except json.JSONDecodeError:
            if i == len(lines) - 1:
                break  # cut short by a kill
            raise ReportError(f"{path}: line {i + 1} is not JSON") from None
        except (TypeError, ValueError, KeyError) as exc:
            raise ReportError(f"{path}: line {i + 1} is not a valid run record: {exc}") from exc
    return records


# -- summary -------------------------------------------------------------------------------


@dataclass(frozen=True)
class Stat:
    """Mean and sample standard deviation (0 for one value) of ``n`` values."""

    mean: float
    std: float
    n: int

    @classmethod
    def of(cls, values: Iterable[float]) -> Stat | None:
        vals = [float(v) for v in values]
        if not vals:
            return None
        std = statistics.stdev(vals) if len(vals) > 1 else 0.0
        return cls(statistics.fmean(vals), std, len(vals))


@dataclass(frozen=True)
class FailedRun:
    method: Method
    seed: int
    outcome: str
    reason: str
    coverage: float


@dataclass(frozen=True)
class MethodSummary:
    """One method's runs in one group. Metric stats are over successful runs only."""

    method: Method
    runs: int
    successes: int
    aet: Stat | None
    adt: Stat | None
    aor: Stat | None
    aet_over_lb: Stat | None
    aet_over_fk: Stat | None
    """AET / the full-knowledge reference's AET, per run (successful runs)."""
    center_plan_median_ms: float | None
    """Median over runs of each run's median center planning latency."""
    center_plan_max_ms: float | None
    """Largest center planning latency of any run."""
    client_plan_median_ms: float | None
    client_plan_max_ms: float | None
    aet_capped: Stat | None = None
    """AET over every run, a failed one counted at its time cap (issue 13's rule for its
    targets)."""

    @property
    def all_succeeded(self) -> bool:
        return self.successes == self.runs

    @property
    def succeeded(self) -> str:
        """``"k/n"``."""
        return f"{self.successes}/{self.runs}"

    def metric(self, name: Metric) -> Stat | None:
        stat: Stat | None = getattr(self, name)
        return stat


@dataclass(frozen=True)
class Group:
    """All runs of one (map, team size, compute-time mode), summarised per method.

    ``methods`` holds only methods that have runs here, rgx first, then the baselines in
    :data:`~rgx.evaluation.records.BASELINES` order.
    """

    map: str
    robots: int
    compute_time: ComputeTime
    methods: dict[Method, MethodSummary]
    failed: tuple[FailedRun, ...] = field(default=())

    @property
    def flagged(self) -> bool:
        """True if any run of any method here did not succeed."""
        return bool(self.failed)

    def ratio(self, baseline: Method, metric: Metric = "aet") -> float | None:
        """Baseline mean / rgx mean of ``metric`` (> 1: rgx is lower); None without
        successful runs of both (or a zero rgx mean)."""
        ours = self.methods.get("rgx")
        theirs = self.methods.get(baseline)
        a = ours.metric(metric) if ours is not None else None
        b = theirs.metric(metric) if theirs is not None else None
        if a is None or b is None or a.mean == 0:
            return None
        return b.mean / a.mean


_METHOD_ORDER: tuple[Method, ...] = ("rgx", *BASELINES)


def _method_order(method: str) -> int:
    return _METHOD_ORDER.index(method) if method in _METHOD_ORDER else len(_METHOD_ORDER)


def _compute_order(mode: str) -> int:
    return COMPUTE_TIMES.index(mode) if mode in COMPUTE_TIMES else len(COMPUTE_TIMES)


def _summarise_method(method: Method, runs: Sequence[RunRecord]) -> MethodSummary:
    ok = [r for r in runs if r.outcome == "complete" and r.aet_s is not None]
    center = [r.center_latency for r in runs if r.center_latency and r.center_latency.count > 0]
    client = [r.client_latency for r in runs if r.client_latency and r.client_latency.count > 0]
    return MethodSummary(
        method=method,
        runs=len(runs),
        successes=len(ok),
        aet=Stat.of(r.aet_s for r in ok if r.aet_s is not None),
        adt=Stat.of(r.adt_m for r in ok),
        aor=Stat.of(r.aor for r in ok if r.aor is not None),
        aet_over_lb=Stat.of(
            v for r in ok if (v := r.aet_over_lower_bound) is not None and math.isfinite(v)
        ),
        aet_over_fk=Stat.of(
            v for r in ok if (v := r.aet_over_reference) is not None and math.isfinite(v)
        ),
        center_plan_median_ms=statistics.median(x.median_ms for x in center) if center else None,
        center_plan_max_ms=max(x.max_ms for x in center) if center else None,
        client_plan_median_ms=statistics.median(x.median_ms for x in client) if client else None,
        client_plan_max_ms=max(x.max_ms for x in client) if client else None,
        aet_capped=Stat.of(
            r.aet_s if r.outcome == "complete" and r.aet_s is not None else r.time_cap_s
            for r in runs
        ),
    )


def summarise(records: Iterable[RunRecord]) -> list[Group]:
    """Group the runs by (map, team size, compute-time mode) and summarise each method.

    Groups come sorted by compute-time mode (measured first), map name, team size.
    """
    buckets: dict[tuple[str, int, ComputeTime], dict[Method, list[RunRecord]]] = {}
    for r in records:
        buckets.setdefault((r.map, r.robots, r.compute_time), {}).setdefault(r.method, []).append(r)
    groups = []
    for key in sorted(buckets, key=lambda k: (_compute_order(k[2]), k[0], k[1])):
        by_method = buckets[key]
        methods = sorted(by_method, key=_method_order)
        failed = tuple(
            FailedRun(r.method, r.seed, r.outcome, r.reason, r.coverage)
            for m in methods
            for r in sorted(by_method[m], key=lambda r: r.seed)
            if not (r.outcome == "complete" and r.aet_s is not None)
        )
        groups.append(
            Group(
                map=key[0],
                robots=key[1],
                compute_time=key[2],
                methods={m: _summarise_method(m, by_method[m]) for m in methods},
                failed=failed,
            )
        )
    return groups


# -- headline --------------------------------------------------------------------------------


@dataclass(frozen=True)
class MapVerdict:
    map: str
    best_baseline: Method
    ratio: float
    """rgx mean AET / best baseline's mean AET on this map (< 1: rgx faster)."""
    rgx_fastest: bool
    """rgx's mean AET is below every baseline's that has a successful run."""
    some_failed: bool
    """Some run of rgx or of the best baseline on this map did not succeed."""
    against: dict[Method, float] = field(default_factory=dict)
    """rgx mean AET / each baseline's mean AET on this map (baselines with a success)."""


@dataclass(frozen=True)
class Headline:
    """rgx against the best baseline, for one team size and compute-time mode."""

    robots: int
    compute_time: ComputeTime
    maps: tuple[MapVerdict, ...]
    left_out: tuple[str, ...]
    """Maps without a successful rgx run or without any successful baseline run."""
    spread: float | None = None
    """The runs' spread over seeds: the root mean square, over every method and map with
    two or more successes, of AET's coefficient of variation (about the standard
    deviation of log AET)."""
    seeds: int = 0
    """The median number of successful runs of a method on a map."""
    capped: tuple[float, ...] = ()
    """Per map (every map with rgx and a baseline, left-out ones too), rgx / best baseline
    with every run counted, a failed one at its time cap (the best baseline by that mean):
    issue 13's rule for its targets."""

    def against_each(self) -> dict[Method, float]:
        """Geometric mean over the maps of rgx AET / each baseline's AET (over the maps
        where that baseline succeeded), the paper's comparison: against each baseline,
        not the best of them on each map."""
        out: dict[Method, float] = {}
        for m in BASELINES:
            logs = [math.log(v.against[m]) for v in self.maps if m in v.against]
            if logs:
                out[m] = math.exp(statistics.fmean(logs))
        return out

    def behind(self) -> list[MapVerdict]:
        """The maps where rgx is slower than the best baseline, the farthest behind first."""
        return sorted((v for v in self.maps if v.ratio > 1), key=lambda v: -v.ratio)

    def tie_ratio(self) -> float | None:
        """What the geometric mean of rgx / best baseline would be, in expectation, if
        every method were equally fast on every map: the best of several noisy means is
        biased low. With spread s (of log AET) and n seeds, each mean's noise is s/sqrt(n),
        and the least of b such means lies E[min of b standard normals] x s/sqrt(n) below
        their common value (0.846 for b = 3). None without a spread."""
        if self.spread is None or self.seeds < 1 or not self.maps:
            return None
        rivals = round(statistics.fmean(len(v.against) for v in self.maps))
        return math.exp(_expected_max_normal(rivals) * self.spread / math.sqrt(self.seeds))

    def details(self) -> list[str]:
        """Sub-lines of :meth:`line`: rgx against each baseline, the maps where it is
        behind, and the bias of the best-of-baselines statistic."""
        out = []
        each = self.against_each()
        if each:
            out.append(
                "rgx AET / each baseline's (geometric mean over the maps): "
                + ", ".join(f"{m} {r:.3f}" for m, r in each.items())
            )
        behind = self.behind()
        out.append(
            "rgx behind the best baseline on: "
            + (", ".join(f"{v.map} ({v.ratio:.2f}, {v.best_baseline})" for v in behind) or "none")
        )
        if self.capped and (any(v.some_failed for v in self.maps) or self.left_out):
            ratio = math.exp(statistics.fmean(math.log(c) for c in self.capped))
            n = len(self.capped)
            out.append(
                f"with every run counted, a failed one at the time cap: {ratio:.3f} x best "
                f"baseline (over {n} {_plural(n, 'map')})"
            )
        tie = self.tie_ratio()
        if tie is not None and self.spread is not None:
            out.append(
                f"four equally fast methods would show {tie:.3f} x best baseline here: "
                f"the best of noisy means is biased low (spread of AET over seeds "
                f"{self.spread:.3f}, {self.seeds} seeds)"
            )
        return out

    @property
    def geomean_ratio(self) -> float | None:
        """Geometric mean over :attr:`maps` of rgx AET / best baseline AET."""
        if not self.maps:
            return None
        return math.exp(statistics.fmean(math.log(v.ratio) for v in self.maps))

    @property
    def rgx_fastest(self) -> int:
        return sum(v.rgx_fastest for v in self.maps)

    def line(self) -> str:
        head = f"{self.robots} robots, compute {self.compute_time}: "
        n = len(self.maps)
        ratio = self.geomean_ratio
        if ratio is None:
            body = "no map where both rgx and a baseline succeeded"
        else:
            body = (
                f"rgx AET = {ratio:.2f} x best baseline (geometric mean over {n} "
                f"{_plural(n, 'map')}; rgx fastest on {self.rgx_fastest}/{n})"
            )
        notes = []
        if self.left_out:
            k = len(self.left_out)
            notes.append(
                f"{k} {_plural(k, 'map')} left out for lack of successes: "
                + ", ".join(self.left_out)
            )
        failed = sum(v.some_failed for v in self.maps)
        if failed:
            notes.append(
                f"runs failed on {failed} counted {_plural(failed, 'map')} "
                "(means over successes only)"
            )
        return head + body + "".join(f"; {x}" for x in notes)


def _plural(n: int, word: str) -> str:
    return word if n == 1 else word + "s"


def _capped_ratio(g: Group) -> float | None:
    """rgx / best baseline of ``g`` with failed runs at the time cap (see MapVerdict)."""
    ours = g.methods.get("rgx")
    rivals = [s.aet_capped.mean for m, s in g.methods.items() if m in BASELINES and s.aet_capped]
    if ours is None or ours.aet_capped is None or not rivals or min(rivals) <= 0:
        return None
    return ours.aet_capped.mean / min(rivals)


def _expected_max_normal(b: int) -> float:
    """E[max of ``b`` independent standard normal values] (0 for one; 0.5642 for two,
    0.8463 for three), by quadrature of ``x b phi(x) Phi(x)^(b - 1)``."""
    if b <= 1:
        return 0.0
    from scipy import integrate, stats

    value, _ = integrate.quad(
        lambda x: x * b * stats.norm.pdf(x) * stats.norm.cdf(x) ** (b - 1), -12.0, 12.0
    )
    return float(value)


def _spread(groups: Sequence[Group]) -> tuple[float | None, int]:
    """(spread, seeds) of :class:`Headline` over ``groups``."""
    cvs = [
        s.aet.std / s.aet.mean
        for g in groups
        for s in g.methods.values()
        if s.aet is not None and s.aet.n >= 2 and s.aet.mean > 0
    ]
    counts = [s.aet.n for g in groups for s in g.methods.values() if s.aet is not None]
    if not cvs:
        return None, 0
    return math.sqrt(statistics.fmean(c * c for c in cvs)), int(statistics.median(counts))


def headlines(groups: Sequence[Group]) -> list[Headline]:
    """One :class:`Headline` per (team size, compute-time mode); see :meth:`Headline.line`.

    Per map, the best baseline is the one with the lowest mean AET over its successful
    runs; a map counts only if rgx and at least one baseline have a successful run there.
    """
    keys = sorted(
        {(g.robots, g.compute_time) for g in groups}, key=lambda k: (_compute_order(k[1]), k[0])
    )
    out = []
    for robots, mode in keys:
        verdicts = []
        left_out = []
        for g in sorted(
            (g for g in groups if (g.robots, g.compute_time) == (robots, mode)), key=lambda g: g.map
        ):
            ours = g.methods.get("rgx")
            rgx_aet = ours.aet if ours else None
            rivals = [
                (s.aet.mean, m)
                for m, s in g.methods.items()
                if m in BASELINES and s.aet is not None
            ]
            if ours is None or rgx_aet is None or not rivals or rgx_aet.mean <= 0:
                left_out.append(g.map)
                continue
            best_aet, best = min(rivals)
            if best_aet <= 0:
                left_out.append(g.map)
                continue
            verdicts.append(
                MapVerdict(
                    map=g.map,
                    best_baseline=best,
                    ratio=rgx_aet.mean / best_aet,
                    rgx_fastest=rgx_aet.mean < best_aet,
                    some_failed=not (ours.all_succeeded and g.methods[best].all_succeeded),
                    against={m: rgx_aet.mean / a for a, m in rivals if a > 0},
                )
            )
        mine = [g for g in groups if (g.robots, g.compute_time) == (robots, mode)]
        spread, seeds = _spread([g for g in mine if g.map not in left_out])
        capped = tuple(c for g in mine if (c := _capped_ratio(g)) is not None)
        out.append(Headline(robots, mode, tuple(verdicts), tuple(left_out), spread, seeds, capped))
    return out


# -- summary.md ------------------------------------------------------------------------------


def _fmt(x: float | None, digits: int) -> str:
    return "—" if x is None else f"{x:.{digits}f}"


def _pm(stat: Stat | None, digits: int) -> str:
    return "—" if stat is None else f"{stat.mean:.{digits}f} ± {stat.std:.{digits}f}"


def _ms(median: float | None, worst: float | None) -> str:
    if median is None or worst is None:
        return "—"
    return f"{median:.1f} / {worst:.1f}"


def table_row(group: Group, method: Method) -> str:
    """The Markdown table row of ``method`` in ``group``'s table."""
    s = group.methods[method]
    name = "**rgx** (ours)" if method == "rgx" else method
    ok = s.succeeded if s.all_succeeded else f"**{s.succeeded}** ⚠"
    if method == "rgx":
        ratios = ["—"] * len(METRICS)
    else:
        ratios = [_fmt(group.ratio(method, m), 2) for m in METRICS]
    cells = [
        name,
        ok,
        _pm(s.aet, 1),
        _fmt(s.aet_over_fk.mean if s.aet_over_fk else None, 2),
        _fmt(s.aet_over_lb.mean if s.aet_over_lb else None, 2),
        _pm(s.adt, 1),
        _pm(s.aor, 2),
        _ms(s.center_plan_median_ms, s.center_plan_max_ms),
        *ratios,
    ]
    return "| " + " | ".join(cells) + " |"


_TABLE_HEAD = (
    "| method | succeeded | AET [s] | AET / FK | AET / LB | ADT [m] | AOR | center plan [ms] "
    "median / max | AET ratio | ADT ratio | AOR ratio |\n"
    "|---|---|---|---|---|---|---|---|---|---|---|"
)


def _cost_line(
    n_runs: int,
    n_ok: int,
    wall_time_s: float | None,
    run_time_s: float | None,
    records: Sequence[RunRecord],
) -> str:
    """The summary's line on what the sweep cost and how many runs succeeded."""
    if wall_time_s is not None:
        line = f"Wall-clock cost: {wall_time_s:.1f} s ({wall_time_s / 60:.1f} min). "
    else:
        line = "Wall-clock cost: not recorded (report made again from the runs). "
    if run_time_s is not None:
        line += (
            f"Sum of the runs' own wall times: {run_time_s:.0f} worker-seconds "
            f"({run_time_s / 3600:.2f} h of one core). "
        )
    line += f"Runs: {n_runs}, {n_ok} succeeded"
    line += f", **{n_runs - n_ok} failed** (see below each table)." if n_ok < n_runs else "."
    return line + _retried_note(records)


def summary_markdown(
    groups: Sequence[Group],
    *,
    command: str,
    wall_time_s: float | None,
    run_time_s: float | None = None,
    records: Sequence[RunRecord] = (),
) -> str:
    """The benchmark summary as Markdown: header, one table per group, the headline, then
    the speed of the runs (from ``records``, when given).

    ``wall_time_s``: this invocation's wall time; ``run_time_s``: the sum of every run's
    own wall time (the whole benchmark's cost in worker-seconds, also when it was run in
    parts with ``--resume``)."""
    n_runs = sum(s.runs for g in groups for s in g.methods.values())
    n_ok = sum(s.successes for g in groups for s in g.methods.values())
    parts = [
        "# rgx benchmark summary",
        "",
        "Command:",
        "",
        "```sh",
        command,
        "```",
        "",
        _cost_line(n_runs, n_ok, wall_time_s, run_time_s, records),
        "",
        "Means ± sample standard deviations are over the *successful* runs only (column "
        "*succeeded*; ⚠ marks a method with a failed run). AET: simulated seconds until the "
        "coverage goal; AET / FK: mean of per-run AET / the AET of the full-knowledge "
        "reference (a planner given the map: a cover of viewpoints and a minimum-makespan "
        "route, driven in the same simulator); AET / LB: mean of per-run AET / lower "
        "bound; ADT: mean distance per "
        "robot; AOR: sum of per-robot explored areas / their union. Center plan: median over "
        "runs of each run's median latency / largest latency of any plan (all runs). "
        "Ratios are baseline / rgx: > 1 means rgx is lower (faster, shorter, less overlap).",
    ]
    for mode in sorted({g.compute_time for g in groups}, key=_compute_order):
        parts += ["", f"## Compute time {mode}"]
        for g in (g for g in groups if g.compute_time == mode):
            parts += ["", f"### {g.map}, {g.robots} robots, compute {mode}", "", _TABLE_HEAD]
            parts += [table_row(g, m) for m in g.methods]
            if g.failed:
                parts += ["", "Failed runs:", ""]
                parts += [
                    f"- {f.method} seed {f.seed}: {f.outcome} at coverage "
                    f"{100 * f.coverage:.1f}%" + (f" ({f.reason})" if f.reason else "")
                    for f in g.failed
                ]
    parts += [
        "",
        "## Headline",
        "",
        "rgx mean AET / the best baseline's mean AET (best = lowest mean AET on that map), "
        "geometric mean over the maps where rgx and at least one baseline succeeded.",
        "",
    ]
    heads = headlines(groups)
    for h in heads:
        parts.append(f"- {h.line()}")
        parts += [f"  - {x}" for x in h.details()]
    if not heads:
        parts.append("No runs.")
    if records:
        parts += ["", *reference_section(records)]
        parts += ["", *diagnostics_section(records)]
        parts += ["", *speed_section(records, wall_time_s)]
    return "\n".join(parts) + "\n"


def reference_section(records: Sequence[RunRecord]) -> list[str]:
    """Median AET / full-knowledge AET per method, team size and mode (all maps)."""
    out = [
        "## Against the full-knowledge reference",
        "",
        "Median over the successful runs of AET / the AET of a planner given the map (a "
        "greedy cover of 1 m lattice viewpoints and a minimum-makespan route, driven in "
        "the same simulator). It is a good plan, not a bound: a method that senses more "
        "along its way can come close to it or beat it on a map.",
        "",
        "| method | robots | compute | runs | median AET / FK | min | max |",
        "|---|---|---|---|---|---|---|",
    ]
    keys = sorted(
        {(r.method, r.robots, r.compute_time) for r in records},
        key=lambda k: (_compute_order(k[2]), k[1], _method_order(k[0])),
    )
    for method, robots, mode in keys:
        mine = [
            r for r in records if (r.method, r.robots, r.compute_time) == (method, robots, mode)
        ]
        v = [x for r in mine if (x := r.aet_over_reference) is not None]
        cells = f"{statistics.median(v):.2f} | {min(v):.2f} | {max(v):.2f}" if v else "- | - | -"
        out.append(f"| {method} | {robots} | {mode} | {len(mine)} | {cells} |")
    return out


def diagnostics_section(records: Sequence[RunRecord]) -> list[str]:
    """Where the robots' time went, per method, team size and compute mode (all maps and
    seeds together): the waste a better method removes, visible without a debugger."""
    out = [
        "## Diagnostics",
        "",
        "Robot time by activity, as shares of all robot-seconds of the runs (standing: no "
        "navigation goal; guiding: on a center's guide path; exploring: on a goal of its "
        "own planner, or the center's for the centralized methods). Dry: the share of the "
        "driving robot-seconds in which a robot showed the team less new area than its own "
        "footprint. Re-routes: goals "
        "pre-empted before they ended, and the distance driven on them, per run (median). "
        "Triggers: the center's replanning triggers, summed over the runs. Dropped: "
        "frontiers without a viewpoint per center plan, by reason. Barren: goals "
        "reached without showing a cell of their region, per run (median). Assignments (rgx): "
        "a robot's work on one region across plans; those worked through to the end "
        "against those that other work cut short, summed over the runs, and for the "
        "finished ones the distance driven from the assignment's first subtask over the "
        "cost the center predicted in it (median; above 1 the plan underestimated the "
        "work). Per assignment: region subtasks sent over assignments (above 1: plans "
        "handed robots the same work again).",
        "",
        "| method | robots | compute | runs | standing | guiding | exploring | dry | re-routes | "
        "abandoned [m] | barren | triggers | dropped per plan | assignments finished / cut | "
        "driven / predicted | per assignment |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    keys = sorted(
        {(r.method, r.robots, r.compute_time) for r in records if r.robot_s},
        key=lambda k: (_method_order(k[0]), k[1], _compute_order(k[2])),
    )
    for method, robots, mode in keys:
        mine = [
            r
            for r in records
            if (r.method, r.robots, r.compute_time) == (method, robots, mode) and r.robot_s
        ]
        total = sum(sum(r.robot_s.values()) for r in mine) or 1.0
        shares = " | ".join(
            f"{100 * sum(r.robot_s.get(a, 0.0) for r in mine) / total:.0f}%" for a in ACTIVITIES
        )
        driving = sum(r.robot_s.get("guiding", 0.0) + r.robot_s.get("exploring", 0.0) for r in mine)
        dry = f"{100 * sum(r.dry_s for r in mine) / driving:.0f}%" if driving > 0 else "-"
        reroutes = statistics.median(r.reroutes for r in mine)
        abandoned = statistics.median(r.abandoned_m for r in mine)
        barren = statistics.median(r.barren_goals for r in mine)
        triggers: Counter[str] = Counter()
        dropped: Counter[str] = Counter()
        for r in mine:
            triggers.update(r.plans_by_trigger)
            dropped.update(r.frontiers_dropped)
        plans = sum(r.center_plans for r in mine) or 1
        trig = ", ".join(f"{k} {v}" for k, v in triggers.most_common()) or "-"
        drop = ", ".join(f"{k.lower()} {v / plans:.1f}" for k, v in dropped.most_common()) or "-"
        ratios = [x for r in mine for x in r.assignment_cost_ratios]
        cut = sum(r.assignments_cut for r in mine)
        finished = f"{len(ratios)} / {cut}" if ratios or cut else "-"
        ratio = f"{statistics.median(ratios):.2f}" if ratios else "-"
        assignments = sum(r.assignments for r in mine)
        sent = sum(r.subtasks_sent for r in mine)
        per = f"{sent / assignments:.2f}" if assignments else "-"
        out.append(
            f"| {method} | {robots} | {mode} | {len(mine)} | {shares} | {dry} | {reroutes:.0f} | "
            f"{abandoned:.0f} | {barren:.0f} | {trig} | {drop} | {finished} | {ratio} | {per} |"
        )
    if not keys:
        out.append("| - | - | - | 0 | - | - | - | - | - | - | - | - | - | - | - | - |")
    return out


def _retried_note(records: Sequence[RunRecord]) -> str:
    retried = [r for r in records if r.retries > 0]
    if not retried:
        return ""
    again = sum(r.retries for r in retried)
    return (
        f" {len(retried)} {_plural(len(retried), 'run')} retried after a worker died "
        f"({again} {_plural(again, 'restart')}; a run is a function of its spec, so its record is "
        "the same)."
    )


def sim_speed(record: RunRecord) -> float | None:
    """Simulated seconds per wall-clock second of one run (None for a run that did not
    run: a failed worker's record has no wall time)."""
    if record.wall_time_s <= 0 or record.sim_time_s <= 0:
        return None
    return record.sim_time_s / record.wall_time_s


def speed_section(records: Sequence[RunRecord], wall_time_s: float | None) -> list[str]:
    """The speed of the runs: per method and compute-time mode, simulated seconds per
    wall-clock second of each run (median, range); the sweep's wall time."""
    run_time_s = sum(r.wall_time_s for r in records)
    if wall_time_s is not None and wall_time_s > 0:
        sweep = (
            f"Sweep wall time: {wall_time_s:.1f} s for {len(records)} "
            f"{_plural(len(records), 'run')} "
            f"({run_time_s:.1f} s of runs: {run_time_s / wall_time_s:.2f} runs at a time on "
            "average)."
        )
    else:
        sweep = "Sweep wall time: not recorded (report made again from the runs)."
    out = [
        "## Speed",
        "",
        sweep,
        "",
        "Simulated seconds per wall-clock second of each run (sim time / the run's own wall "
        "time; it depends on the machine and its load, not only on the method).",
        "",
        "| method | compute | runs | median | min | max | sim time [s] | run wall time [s] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    keys = sorted(
        {(r.method, r.compute_time) for r in records},
        key=lambda k: (_method_order(k[0]), _compute_order(k[1])),
    )
    for method, mode in keys:
        mine = [r for r in records if r.method == method and r.compute_time == mode]
        speeds = [v for r in mine if (v := sim_speed(r)) is not None]
        if speeds:
            cells = f"{statistics.median(speeds):.1f} | {min(speeds):.1f} | {max(speeds):.1f}"
        else:
            cells = "- | - | -"
        out.append(
            f"| {method} | {mode} | {len(mine)} | {cells} | "
            f"{sum(r.sim_time_s for r in mine):.0f} | {sum(r.wall_time_s for r in mine):.1f} |"
        )
    return out


# -- plots -----------------------------------------------------------------------------------


def _colour(method: str) -> str:
    return METHOD_COLOURS.get(method, _OTHER_COLOUR)


def _save(fig: Figure, path: Path) -> Path:
    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=_DPI)
    return atomic_write(path, buf.getvalue())


def _axes_grid(fig: Figure, rows: int, cols: int) -> list[list[Axes]]:
    axs = fig.subplots(rows, cols, squeeze=False)
    return [[axs[i, j] for j in range(cols)] for i in range(rows)]


def _bar_figure(groups: Sequence[Group], metric: Metric, compute_time: ComputeTime) -> Figure:
    mine = [g for g in groups if g.compute_time == compute_time]
    if not mine:
        raise ReportError(f"no runs with compute time {compute_time!r} to plot")
    maps = sorted({g.map for g in mine})
    methods = sorted({m for g in mine for m in g.methods}, key=_method_order)
    cols = min(4, len(maps))
    rows = math.ceil(len(maps) / cols)
    fig = Figure(figsize=(4.2 * cols, 3.2 * rows + 0.9), layout="constrained")
    grid = _axes_grid(fig, rows, cols)
    unit, title = _METRIC_LABELS[metric]
    width = 0.8 / len(methods)
    for k, name in enumerate(maps):
        ax = grid[k // cols][k % cols]
        here = {g.robots: g for g in mine if g.map == name}
        sizes = sorted(here)
        for j, m in enumerate(methods):
            for i, n in enumerate(sizes):
                s = here[n].methods.get(m)
                if s is None:
                    continue
                x = i + (j - (len(methods) - 1) / 2) * width
                stat = s.metric(metric)
                if stat is None:  # no successful run: a cross on the axis
                    ax.plot([x], [0], marker="x", color=_colour(m), ms=8, mew=2, clip_on=False)
                    continue
                ax.bar(
                    x,
                    stat.mean,
                    width,
                    yerr=stat.std,
                    color=_colour(m),
                    edgecolor="black" if not s.all_succeeded else _colour(m),
                    hatch="//" if not s.all_succeeded else None,
                    capsize=3,
                    error_kw={"elinewidth": 1},
                )
        ax.set_xticks(range(len(sizes)), [str(n) for n in sizes])
        ax.set_xlabel("team size [robots]")
        ax.set_ylabel(unit)
        ax.set_title(name)
        ax.set_ylim(bottom=0)
        ax.grid(axis="y", alpha=0.3)
    for k in range(len(maps), rows * cols):
        grid[k // cols][k % cols].set_axis_off()
    handles: list[Any] = [Patch(facecolor=_colour(m), label=m) for m in methods]
    handles += [
        Patch(facecolor="white", edgecolor="black", hatch="//", label="some runs failed"),
        Line2D([], [], color="black", marker="x", ls="", ms=8, mew=2, label="no run succeeded"),
    ]
    fig.legend(handles=handles, loc="outside lower center", ncols=len(handles), frameon=False)
    fig.suptitle(
        f"{title}, compute time {compute_time}: mean ± std over successful runs", fontsize=12
    )
    return fig


def plot_bars(
    groups: Sequence[Group], folder: str | os.PathLike[str], compute_time: ComputeTime
) -> list[Path]:
    """Bars per method and team size, a panel per map, error bars = std (paper Fig. 12):
    ``bars_aet_<mode>.png``, ``bars_adt_<mode>.png`` and ``bars_aor_<mode>.png`` in
    ``folder``. A hatched bar had failed runs; a cross means no run succeeded."""
    out = Path(folder)
    return [
        _save(_bar_figure(groups, metric, compute_time), out / f"bars_{metric}_{compute_time}.png")
        for metric in METRICS
    ]


def resample_curve(curve: Sequence[tuple[float, float]], times: FloatArray) -> FloatArray:
    """``curve`` (t, share) at ``times``, linear in between, holding the first value before
    it starts and the last one after it ends."""
    t = np.asarray([p[0] for p in curve], dtype=np.float64)
    s = np.asarray([p[1] for p in curve], dtype=np.float64)
    out: FloatArray = np.interp(times, t, s)
    return out


def plot_curves(
    records: Sequence[RunRecord], folder: str | os.PathLike[str], compute_time: ComputeTime
) -> Path:
    """Explored share of the observable area over simulated time (paper Fig. 13) as
    ``curves_<mode>.png`` in ``folder``: a panel per (map, team size), a line per method
    (mean over its runs, each held at its last value after it ends), band = min..max."""
    mine = [r for r in records if r.compute_time == compute_time and r.curve]
    if not mine:
        raise ReportError(f"no runs with compute time {compute_time!r} and a curve to plot")
    maps = sorted({r.map for r in mine})
    sizes = sorted({r.robots for r in mine})
    methods = sorted({r.method for r in mine}, key=_method_order)
    rows, cols = len(maps), len(sizes)
    fig = Figure(figsize=(4.2 * cols, 3.0 * rows + 0.9), layout="constrained")
    grid = _axes_grid(fig, rows, cols)
    for i, name in enumerate(maps):
        for j, n in enumerate(sizes):
            ax = grid[i][j]
            panel = [r for r in mine if r.map == name and r.robots == n]
            if not panel:
                ax.set_axis_off()
                continue
            t_end = max(r.curve[-1][0] for r in panel)
            times = np.linspace(0.0, max(t_end, 1.0), 400)
            for m in methods:
                runs = [r for r in panel if r.method == m]
                if not runs:
                    continue
                ys = 100.0 * np.stack([resample_curve(r.curve, times) for r in runs])
                ok = sum(r.outcome == "complete" for r in runs)
                ax.plot(times, ys.mean(axis=0), color=_colour(m), lw=1.6)
                ax.fill_between(
                    times, ys.min(axis=0), ys.max(axis=0), color=_colour(m), alpha=0.2, lw=0
                )
                if ok < len(runs):
                    ax.plot(
                        [times[-1]],
                        [ys.mean(axis=0)[-1]],
                        marker="x",
                        color=_colour(m),
                        ms=7,
                        mew=2,
                        clip_on=False,
                    )
            goal = 100.0 * panel[0].coverage_goal
            ax.axhline(goal, color="black", ls="--", lw=0.8)
            ax.set_xlim(0, times[-1])
            ax.set_ylim(0, 102)
            ax.set_title(f"{name}, {n} robots")
            ax.set_xlabel("simulated time [s]")
            ax.set_ylabel("explored [% of observable]")
            ax.grid(alpha=0.3)
    handles: list[Any] = [Line2D([], [], color=_colour(m), lw=2, label=m) for m in methods]
    handles += [
        Patch(facecolor="grey", alpha=0.3, label="min..max over runs"),
        Line2D([], [], color="black", ls="--", lw=0.8, label="coverage goal"),
        Line2D([], [], color="black", marker="x", ls="", ms=7, mew=2, label="some runs failed"),
    ]
    fig.legend(handles=handles, loc="outside lower center", ncols=len(handles), frameon=False)
    fig.suptitle(
        f"Explored share vs time, compute time {compute_time}: mean over runs", fontsize=12
    )
    return _save(fig, Path(folder) / f"curves_{compute_time}.png")


# -- everything ------------------------------------------------------------------------------


def write_report(
    records: Sequence[RunRecord],
    folder: str | os.PathLike[str],
    *,
    command: str,
    wall_time_s: float | None,
) -> list[Path]:
    """Write runs.json/csv, summary.md and the plots of every compute-time mode present;
    return the paths written."""
    out = Path(folder)
    paths = write_runs(records, out)
    groups = summarise(records)
    run_time_s = sum(r.wall_time_s for r in records)
    md = summary_markdown(
        groups, command=command, wall_time_s=wall_time_s, run_time_s=run_time_s, records=records
    )
    paths.append(atomic_write(out / "summary.md", md.encode()))
    for mode in COMPUTE_TIMES:
        if any(g.compute_time == mode for g in groups):
            paths += plot_bars(groups, out, mode)
        if any(r.compute_time == mode and r.curve for r in records):
            paths.append(plot_curves(records, out, mode))
    return paths
