"""The claims ledger's verdicts: each claim's samples read from the committed result CSVs, its interval, its verdict.

:func:`sample` reads one method's numbers for a claim (per-seed values where they are committed, else
a summary); :func:`evaluate` turns a claim's samples into a :class:`Result`: the claim's quantity with
its 95% interval (:mod:`common.stats`) and :func:`verdict` against the thesis's side of the bound.

Table 4.2's measure (``max_average_return``, the maximum over evaluations of the seed-averaged test
reward) is a statistic of a cell's curves, not of per-seed numbers: where ``<experiment>_curves.csv``
holds the cell's curves, its interval re-picks the peak evaluation in every bootstrap resample
(:func:`common.stats.peak_interval`, :func:`common.stats.peak_difference_interval`); without curves it
falls back to the per-seed values at the full data's peak evaluation, and the interval text says so.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import re
from collections.abc import Mapping, Sequence
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from common import stats
from common.ledger import (
    COLUMN_HIGHER,
    METRICS,
    RECOVERABLE,
    ROOT,
    TWO_METHODS,
    Claim,
    ClaimsError,
    Ledger,
    Source,
)
from common.report import align_curves, fmt, recover_seeds


def verdict(low: float, high: float, region: tuple[float, float], strict: bool = True) -> str:
    """``consistent`` / ``inconsistent`` / ``undecided`` for an interval against the thesis's region.

    ``region = (lower, upper)`` is the set of values on the thesis's side (``-inf``/``inf`` for an
    open end); ``strict``: the region excludes its bounds (``a`` better than ``b`` needs a
    difference above 0, not at 0). Consistent: the whole interval inside; inconsistent: the whole
    interval outside, on one side; undecided otherwise, including an interval that is not finite.
    """
    lo_b, hi_b = region
    if not (math.isfinite(low) and math.isfinite(high)) or low > high:
        return "undecided"
    if strict:  # the other side includes the bound: "better" fails if the difference is at most 0
        inside, outside = low > lo_b and high < hi_b, high <= lo_b or low >= hi_b
    else:
        inside, outside = low >= lo_b and high <= hi_b, high < lo_b or low > hi_b
    return "consistent" if inside else "inconsistent" if outside else "undecided"



@dataclasses.dataclass(frozen=True)
class Sample:
    """One method's numbers for a claim: per-seed values, or only a summary, or why there are none."""

    values: tuple[float, ...] = ()
    mean: float = math.nan
    std: float = math.nan
    n: int = 0
    kind: str = ""
    """``seeds`` (per-seed CSV), ``curves`` (per-seed curves CSV), ``peak`` (Table 4.2's measure from the
    per-seed curves CSV: :attr:`curves` holds the aligned curves), ``recovered`` (from a summary of <= 3
    seeds), ``summary`` (mean, std, n only), ``lists`` (a seed_lists table), ``exact`` (not random)."""
    file: str = ""
    censored: int = 0
    """Seeds whose value is a bound: they never reached the threshold and stand at ``censored_at``."""
    missing: str = ""
    not_run: bool = False
    curves: np.ndarray | None = dataclasses.field(default=None, compare=False, repr=False)
    """``[seeds, T]``: the cell's aligned curves (kind ``peak``), for intervals that re-pick the peak."""

    @property
    def has_values(self) -> bool:
        """Per-seed values are known."""
        return bool(self.values)

    @property
    def has_curves(self) -> bool:
        """The aligned per-seed curves are known (Table 4.2's measure can re-pick its peak)."""
        return self.curves is not None


def _read_csv(path: Path) -> tuple[dict[str, str], ...]:
    st = path.stat()
    return _read_csv_at(path, st.st_mtime_ns, st.st_size)


@cache
def _read_csv_at(path: Path, mtime_ns: int, size: int) -> tuple[dict[str, str], ...]:
    with open(path, newline="", encoding="utf-8") as f:
        return tuple(csv.DictReader(f))


def _f(x: str) -> float:
    return float(x) if x not in ("", None, "nan") else math.nan


def _results_dir(ledger: Ledger) -> Path:
    return ledger.results


def _rel(p: Path) -> str:
    return str(p.relative_to(ROOT)) if p.is_relative_to(ROOT) else str(p)


def _threshold_sample(ledger: Ledger, claim: Claim, task: str, method: str) -> Sample:
    """Env steps of each seed's first evaluation at the claim's threshold, from ``<experiment>_curves.csv``.

    A seed that never reaches it is counted at its last evaluation's env steps (a lower bound:
    censored, see :func:`_censoring`).
    """
    from common.report import steps_to_threshold

    path = ledger.results / f"{claim.experiment}_curves.csv"
    if not path.exists():
        summary = ledger.results / f"{claim.experiment}.csv"
        if summary.exists():
            return Sample(missing=f"per-seed curves not committed ({_rel(path)}); rerun {command(ledger, claim)}")
        return Sample(missing=f"no committed results ({_rel(summary)})", not_run=True, file=_rel(summary))
    rows = [r for r in _read_csv(path) if (r["budget"], r["task"], r["method"]) == (claim.budget, task, method)]
    if not rows:
        return Sample(missing=f"{task}/{method} at budget {claim.budget} is not in {_rel(path)}", not_run=True,
                      file=_rel(path))
    higher = metric_column_higher(claim.experiment)
    vals, censored = [], 0
    for seed in sorted({int(r["seed"]) for r in rows}):
        mine = [r for r in rows if int(r["seed"]) == seed]
        x, y = np.array([_f(r["env_steps"]) for r in mine]), np.array([_f(r["value"]) for r in mine])
        hit = steps_to_threshold(x, y, claim.threshold, higher)
        if math.isnan(hit):
            hit, censored = float(np.nanmax(x)), censored + 1
        vals.append(hit)
    return Sample(tuple(vals), float(np.mean(vals)), _std(vals), len(vals), "curves", _rel(path), censored)


def _peak_sample(ledger: Ledger, claim: Claim, task: str, method: str) -> Sample | None:
    """Table 4.2's measure from ``<experiment>_curves.csv``: the cell's seeds' curves aligned as common.report does.

    common.report cuts each seed's curve to the experiment's metric budget (e.g. the first 10,000
    episodes) before it writes the curves CSV; the cut is applied again here (a no-op on such a file)
    and the seeds are aligned with :func:`common.report.align_curves` on their env steps. The
    per-seed values are each seed's value at the full data's peak evaluation (as the per-seed CSV
    holds them). None when the file or the cell's curves are not committed.
    """
    path = ledger.results / f"{claim.experiment}_curves.csv"
    if not path.exists():
        return None
    rows = [r for r in _read_csv(path) if (r["budget"], r["task"], r["method"]) == (claim.budget, task, method)]
    if not rows:
        return None
    metric = _experiments()[claim.experiment].metric if claim.experiment in _experiments() else None
    cut = (metric.budget, metric.budget_column) if metric is not None and metric.budget is not None else None
    xs, ys = [], []
    for seed in sorted({int(r["seed"]) for r in rows}):
        mine = [r for r in rows if int(r["seed"]) == seed
                and (cut is None or cut[1] not in r or _f(r[cut[1]]) <= cut[0])]
        if mine:
            xs.append(np.array([_f(r["env_steps"]) for r in mine]))
            ys.append(np.array([_f(r["value"]) for r in mine]))
    if not ys:
        return None
    _, y = align_curves(xs, ys)
    peak = int(np.argmax(y.mean(axis=0)))
    vals = tuple(float(v) for v in y[:, peak])
    return Sample(vals, float(np.mean(vals)), _std(vals), len(vals), "peak", _rel(path), curves=y)


def _report_sample(ledger: Ledger, claim: Claim, task: str, method: str) -> Sample:
    res = _results_dir(ledger)
    rel = _rel
    if claim.metric == "steps_to_threshold":
        return _threshold_sample(ledger, claim, task, method)
    if claim.metric == "max_average_return":
        peak = _peak_sample(ledger, claim, task, method)
        if peak is not None:
            return peak
    seeds_csv = res / f"{claim.experiment}_seeds.csv"
    if seeds_csv.exists():
        rows = [r for r in _read_csv(seeds_csv)
                if (r["budget"], r["task"], r["method"]) == (claim.budget, task, method) and r.get(claim.metric, "") != ""]
        if rows:
            vals = tuple(_f(r[claim.metric]) for r in rows)
            vals = tuple(v for v in vals if math.isfinite(v))
            if vals:
                return Sample(vals, float(np.mean(vals)), _std(vals), len(vals), "seeds", rel(seeds_csv))
    summary = res / f"{claim.experiment}.csv"
    if not summary.exists():
        return Sample(missing=f"no committed results ({rel(summary)})", not_run=True, file=rel(summary))
    rows = [r for r in _read_csv(summary) if (r["budget"], r["task"], r["method"]) == (claim.budget, task, method)]
    if not rows:
        return Sample(missing=f"{task}/{method} at budget {claim.budget} is not in {rel(summary)}", not_run=True,
                      file=rel(summary))
    row = next((r for r in rows if r["quantity"] == claim.metric), None)
    if row is None:
        return Sample(missing=f"per-seed results not committed ({rel(summary)} holds "
                      f"{', '.join(sorted({r['quantity'] for r in rows}))} only); rerun {command(ledger, claim)}")
    n = int(row["n_seeds"])
    if n == 0:
        return Sample(missing=f"{task}/{method} has no finished run in {rel(summary)}", not_run=True,
                      file=rel(summary))
    mean, std, lo, hi = (_f(row[k]) for k in ("value", "std", "ci_low", "ci_high"))
    if claim.metric in RECOVERABLE:
        vals = recover_seeds(n, mean, 0.0 if n == 1 else std, lo, hi)
        if vals is not None:
            return Sample(vals, mean, std, n, "recovered", rel(summary))
    return Sample((), mean, std, n, "summary", rel(summary))


def _std(vals: Sequence[float]) -> float:
    return float(np.std(vals, ddof=1)) if len(vals) > 1 else math.nan


def _rows(ledger: Ledger, src: Source) -> list[dict[str, str]]:
    path = _results_dir(ledger) / src.file
    if not path.exists():
        raise ClaimsError(f"{ledger.path}: source file {path} does not exist")
    out = []
    for r in _read_csv(path):
        if all(_same(r.get(k, ""), v) for k, v in src.where):
            out.append(r)
    return out


def _same(a: str, b: str) -> bool:
    try:
        return float(a) == float(b)
    except ValueError:
        return a == b


def _lists_sample(ledger: Ledger, claim: Claim, task: str, method: str) -> Sample:
    src = claim.source
    rel = f"{ledger.results.relative_to(ROOT)}/{src.file}" if ledger.results.is_relative_to(ROOT) else src.file
    rows = [r for r in _rows(ledger, src) if r[src.task_column] == task]
    if method == src.base:
        cells = {r[src.base_column] for r in rows}
        if len(cells) > 1:
            raise ClaimsError(f"{ledger.path} claim {claim.id}: the base's per-seed values differ between rows of {src.file}")
    else:
        cells = {r[src.column] for r in rows if r[src.method_column] == method}
    if not cells:
        return Sample(missing=f"{task}/{method} is not in {rel}", not_run=True, file=rel)
    raw = next(iter(cells)).split(";")
    censor = dict(claim.censored_at)
    vals, censored = [], 0
    for x in raw:
        if x.strip() == "-":
            if method not in censor:
                raise ClaimsError(f"{ledger.path} claim {claim.id}: {method} has seeds that never reached the "
                                  "threshold; give censored_at for it (the episodes its runs lasted)")
            vals.append(censor[method])
            censored += 1
        else:
            vals.append(float(x))
    return Sample(tuple(vals), float(np.mean(vals)), _std(vals), len(vals), "lists", rel, censored)


_TEXT = re.compile(r"^\s*(-?\d+(?:\.(\d+))?) \+- (\d+(?:\.\d+)?)(?: \[(-?\d+(?:\.\d+)?) (-?\d+(?:\.\d+)?)\])?\s*$")


def _text_sample(ledger: Ledger, claim: Claim, task: str, method: str) -> Sample:
    src = claim.source
    rel = f"{ledger.results.relative_to(ROOT)}/{src.file}" if ledger.results.is_relative_to(ROOT) else src.file
    key = dict(src.methods).get(method, method)
    rows = [r for r in _rows(ledger, src) if r[src.method_column] == key]
    if not rows:
        return Sample(missing=f"{method} is not in {rel}", not_run=True, file=rel)
    m = _TEXT.match(rows[0][src.column])
    if not m:
        raise ClaimsError(f"{ledger.path} claim {claim.id}: {src.column} of {method} is not 'mean +- std [low high]'")
    mean, std = float(m.group(1)), float(m.group(3))
    n = int(rows[0][src.count_column]) if src.count_column else 0
    if m.group(4) is not None and n:
        decimals = len(m.group(2) or "")
        vals = recover_seeds(n, mean, std, float(m.group(4)), float(m.group(5)), tol=3 * 10.0 ** -decimals)
        if vals is not None:
            return Sample(vals, mean, std, n, "recovered", rel)
    return Sample((), mean, std, n, "summary", rel)


def _exact_sample(ledger: Ledger, claim: Claim, method: str) -> Sample:
    src = claim.source
    rel = f"{ledger.results.relative_to(ROOT)}/{src.file}" if ledger.results.is_relative_to(ROOT) else src.file
    rows = [r for r in _rows(ledger, src) if r[src.method_column] == method and r[src.task_column] in claim.tasks]
    if {r[src.task_column] for r in rows} != set(claim.tasks):
        return Sample(missing=f"{method} on {', '.join(claim.tasks)} is not in {rel}", not_run=True, file=rel)
    worst = max(float(r[src.column]) for r in rows)
    count = sum(int(r[src.count_column]) for r in rows) if src.count_column else 0
    return Sample((worst,), worst, 0.0, count, "exact", rel)


def sample(ledger: Ledger, claim: Claim, task: str, method: str) -> Sample:
    """``method``'s numbers for ``claim`` on ``task`` from the committed files."""
    if claim.source is None:
        return _report_sample(ledger, claim, task, method)
    if claim.source.kind == "seed_lists":
        return _lists_sample(ledger, claim, task, method)
    if claim.source.kind == "summary_text":
        return _text_sample(ledger, claim, task, method)
    if claim.source.kind == "exact":
        return _exact_sample(ledger, claim, method)
    raise ClaimsError(f"{ledger.path} claim {claim.id}: source kind {claim.source.kind!r} is not one of "
                      "seed_lists, summary_text, exact")


def command(ledger: Ledger, claim: Claim) -> str:
    """The command(s) that make the claim's committed result."""
    if claim.command:
        return claim.command
    out = " --out common/results" if ledger.paper == "common" else ""
    return (f"python -m common.sweep {claim.experiment} --budget {claim.budget} && "
            f"python -m common.report {claim.experiment} --budget {claim.budget}{out}")


@cache
def _experiments() -> Mapping[str, Any]:
    from common.sweep import discover_experiments

    return discover_experiments()


def metric_column_higher(experiment: str) -> bool:
    """Whether a larger value of the experiment's metric column (test reward, distance) is better."""
    column = _experiments()[experiment].metric.column
    if column not in COLUMN_HIGHER:
        raise ClaimsError(f"experiment {experiment}: metric column {column!r} has no known orientation")
    return COLUMN_HIGHER[column]


def metric_higher(claim: Claim) -> bool:
    """Whether a larger value of the claim's metric is better."""
    info = METRICS[claim.metric]
    return info.higher_is_better if info.higher_is_better is not None else metric_column_higher(claim.experiment)


# ----------------------------------------------------------------------------- evaluating a claim


@dataclasses.dataclass(frozen=True)
class Result:
    """A claim's computed verdict and the numbers behind it."""

    claim: Claim
    verdict: str
    quantity: str = ""
    point: float = math.nan
    low: float = math.nan
    high: float = math.nan
    region: tuple[float, float] = (-math.inf, math.inf)
    interval: str = ""
    """How the interval was computed."""
    seeds: tuple[int, ...] = ()
    to_decide: float = math.nan
    reason: str = ""
    samples: tuple[tuple[str, str, Sample], ...] = ()
    """(task, method, sample) that entered the claim."""
    command: str = ""
    no_data: str = ""
    """Why no interval could be computed from what is committed (the verdict is then ``undecided``)."""


def _region_text(region: tuple[float, float], strict: bool) -> str:
    lo, hi = region
    if hi == math.inf:
        return f"{'>' if strict else '>='} {fmt(lo)}"
    if lo == -math.inf:
        return f"{'<' if strict else '<='} {fmt(hi)}"
    return f"in [{fmt(lo)}, {fmt(hi)}]"


def evaluate(ledger: Ledger, claim: Claim) -> Result:
    """Compute ``claim``'s verdict from the committed results (:func:`verdict`)."""
    cmd = command(ledger, claim)
    if claim.unmeasured:
        return Result(claim=claim, verdict="not run", command=cmd,
                      reason=f"not measurable from the committed results: {claim.unmeasured}")
    methods = [claim.a] + ([claim.b] if claim.direction in TWO_METHODS else [])
    got = tuple((t, m, sample(ledger, claim, t, m)) for t in claim.tasks for m in methods) \
        if not claim.is_exact else \
        tuple(("+".join(claim.tasks), m, sample(ledger, claim, claim.tasks[0], m)) for m in methods)
    base = dict(claim=claim, samples=got, command=cmd)
    not_run = [(t, m, s) for t, m, s in got if s.not_run]
    if not_run:
        cells = ", ".join(f"{t}/{m}" for t, m, _ in not_run)
        files = ", ".join(dict.fromkeys(s.file for _, _, s in not_run if s.file))
        return Result(verdict="not run", reason=f"no committed {claim.budget}-budget result for {cells}"
                      + (f" in {files}" if files else "") + f"; run {cmd}", **base)
    missing = [s for _, _, s in got if s.missing]
    if missing:
        return Result(verdict="undecided", reason="; ".join(dict.fromkeys(s.missing for s in missing)),
                      no_data="per-seed values not committed", **base)
    higher = metric_higher(claim)
    d = claim.direction
    strict = d in ("better", "p_improvement")
    if d == "p_improvement":
        return _p_improvement(claim, got, higher, base)
    a = got[0][2]
    b = got[1][2] if len(got) > 1 else None
    seeds = tuple(s.n for _, _, s in got)
    if d in ("better", "not_worse"):
        quantity = f"{claim.a} − {claim.b}"
        if claim.metric == "max_average_return" and a.has_curves and b.has_curves:
            point, lo, hi, how = stats.peak_difference_interval(a.curves, b.curves)
            how = f"{how} over seeds, each method's peak re-picked per resample"
        elif a.has_values and b.has_values:
            point, lo, hi, how = stats.difference_interval(a.values, b.values)
            how = f"{how} over seeds" + _fixed_peak(claim)
        else:
            point, lo, hi = stats.welch_difference_interval(a.mean, a.std, a.n, b.mean, b.std, b.n)
            how = "Welch t from mean, std, n (per-seed values not committed)"
        m = claim.margin * abs(b.mean)
        region = ((0.0 if d == "better" else -m), math.inf) if higher else (-math.inf, (0.0 if d == "better" else m))
    elif d in ("ratio_at_least", "ratio_at_most"):
        if not (a.has_values and b.has_values):
            return Result(verdict="undecided", reason=f"a ratio needs per-seed values; rerun {cmd}", seeds=seeds,
                          no_data="per-seed values not committed", **base)
        num, den = (b, a) if not higher else (a, b)
        quantity = f"{claim.b} / {claim.a}" if not higher else f"{claim.a} / {claim.b}"
        point, lo, hi, how = stats.ratio_interval(num.values, den.values)
        how = f"{how} over seeds" + _fixed_peak(claim)
        region = (claim.bound, math.inf) if d == "ratio_at_least" else (-math.inf, claim.bound)
    else:
        quantity = f"{claim.a}"
        if a.kind == "exact":
            point = lo = hi = a.mean
            how = "exact (computed, not sampled)"
        elif claim.metric == "max_average_return" and a.has_curves:
            point, lo, hi, how = stats.peak_interval(a.curves)
            how = f"{how} over seeds, the peak re-picked per resample"
        elif a.has_values:
            point, lo, hi, how = stats.mean_interval(a.values)
            how = f"{how} over seeds" + _fixed_peak(claim)
        else:
            point, lo, hi = stats.t_mean_interval(a.mean, a.std, a.n)
            how = "t from mean, std, n (per-seed values not committed)"
        if d == "within":
            region = claim.range
        else:
            region = (claim.bound, math.inf) if d == "at_least" else (-math.inf, claim.bound)
    v = verdict(lo, hi, region, strict)
    reason = ""
    if b is not None and (a.censored or b.censored):
        v, reason = _censoring(claim, v, a, b)
    to_decide = math.nan
    if v == "undecided" and a.kind != "exact":
        to_decide = stats.seeds_to_decide(point, lo, hi, min(seeds), region)
    return Result(verdict=v, quantity=quantity, point=point, low=lo, high=hi, region=region,
                  interval=how, seeds=seeds,
                  to_decide=to_decide, reason=reason, **base)


def _fixed_peak(claim: Claim) -> str:
    """The interval text's note where Table 4.2's measure could not re-pick its peak (no curves committed)."""
    if claim.metric != "max_average_return":
        return ""
    return " at the full data's peak evaluation (curves not committed: the peak is not re-picked per resample)"


def _censoring(claim: Claim, v: str, a: Sample, b: Sample) -> tuple[str, str]:
    """Keep only the verdicts that censored seeds cannot overturn.

    A censored seed never reached the threshold; it stands at its run's length, a lower bound of
    its true episodes. That overstates the censored method's speed: censoring in ``a`` makes
    ``a``'s advantage look larger than it is, in ``b`` smaller. A verdict the bias could have
    produced becomes ``undecided``.
    """
    a_favours = claim.direction != "ratio_at_most"  # consistent means "a's advantage is large"
    text = f"{a.censored} seed(s) of {claim.a} and {b.censored} of {claim.b} never reached the threshold " \
           "(counted at their runs' length)"
    doubtful = set()
    if a.censored:
        doubtful.add("consistent" if a_favours else "inconsistent")
    if b.censored:
        doubtful.add("inconsistent" if a_favours else "consistent")
    if v in doubtful:
        return "undecided", text + f": a {v} verdict is not safe"
    return v, text + ", which cannot overturn this verdict"


def _p_improvement(claim: Claim, got: tuple[tuple[str, str, Sample], ...], higher: bool, base: dict) -> Result:
    by = {(t, m): s for t, m, s in got}
    if not all(s.has_values for s in by.values()):
        return Result(verdict="undecided", reason=f"per-seed values needed on every task; rerun {base['command']}",
                      no_data="per-seed values not committed", **base)
    na = {len(by[(t, claim.a)].values) for t in claim.tasks}
    nb = {len(by[(t, claim.b)].values) for t in claim.tasks}
    if len(na) > 1 or len(nb) > 1:
        return Result(verdict="undecided", reason="unequal seed counts across tasks", no_data="unequal seed counts",
                      **base)
    sign = 1.0 if higher else -1.0
    xa = sign * np.array([by[(t, claim.a)].values for t in claim.tasks]).T
    xb = sign * np.array([by[(t, claim.b)].values for t in claim.tasks]).T
    point, lo, hi = stats.interval_estimate2(xa, xb, stats.probability_of_improvement)
    bound = 0.5 if claim.bound is None else claim.bound
    region = (bound, math.inf)
    v = verdict(lo, hi, region, strict=True)
    n = min(xa.shape[0], xb.shape[0])
    to_decide = stats.seeds_to_decide(point, lo, hi, n, region) if v == "undecided" else math.nan
    return Result(verdict=v, quantity=f"P({claim.a} > {claim.b})", point=point, low=lo, high=hi, region=region,
                  interval=f"stratified bootstrap over seeds, {len(claim.tasks)} tasks",
                  seeds=(xa.shape[0], xb.shape[0]), to_decide=to_decide, **base)
