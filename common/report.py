"""Aggregate an experiment's seeds and write our numbers beside the thesis's (DESIGN.md "Numbers, not adjectives").

``python -m common.report <experiment> [--runs-root runs] [--budget B] [--out DIR]`` reads every
run folder ``<runs-root>/<paper>/<experiment>/<task>/<method>/seed<k>/`` whose ``status.json``
says ``done``, computes the experiment's :class:`common.sweep.Metric` per seed or on the
seed-averaged curve, and writes

- ``<out>/<experiment>.md``: a markdown table, our numbers (mean +- std over seeds and a 95%
  bootstrap confidence interval) beside the paper's, headed with the command that made the
  runs, the budget, the seeds and the machine;
- ``<out>/<experiment>.csv``: the same summary, one row per (task, method, quantity);
- ``<out>/<experiment>.png``: learning curves, x = environment steps, y = the metric's column,
  the seed mean with a 95% bootstrap confidence band;
- ``<out>/<experiment>_seeds.csv``: one row per run (task, method, seed) with the per-run metrics
  (:data:`SEED_COLUMNS`: final performance, normalized area under the evaluation curve, the
  thesis's own measure), which the claims ledger (:mod:`common.claims`) reads;
- ``<out>/<experiment>_curves.csv``: each run's evaluation curve (env steps, episodes, the
  metric's column), so that later measures (steps to a threshold) need no rerun.

``python -m common.report <experiment> --merge FOLDER [FOLDER ...] --out DIR`` writes the same
files from committed tables instead of run folders: the seeds of one budget run in several
sessions (a top-up of seeds 3-4 beside a 3-seed table), see :func:`merge_tables`.

The metric functions are pure and take numpy arrays; each docstring cites where the thesis
defines it. Statistics over seeds: ``std`` is the sample standard deviation (``ddof=1``; NaN
for one seed); confidence intervals are percentile bootstrap intervals over seeds with
:data:`N_RESAMPLES` resamples from a fixed generator seed (:data:`BOOTSTRAP_SEED`), so a
report is reproducible bit for bit. The per-run metrics table of the markdown shows the seed mean
with a BCa interval (:func:`common.stats.mean_interval`) and warns when a cell has fewer than
:data:`common.stats.MIN_SEEDS` seeds.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import io
import json
import math
import os
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from common import runs, stats
from common.sweep import DEFAULT_RUNS_ROOT, Experiment, SweepError, get_experiment

N_RESAMPLES = 10_000
BOOTSTRAP_SEED = 0
CONFIDENCE = 0.95


class ReportError(Exception):
    """A user error (no runs, mixed budgets, a missing column): the CLI prints it and exits 2."""


# ----------------------------------------------------------------------------- metric functions


def best_and_episodes_to_within(episodes: np.ndarray, returns: np.ndarray,
                                within: float = 0.05) -> tuple[float, float]:
    """Best test reward and the episodes needed to get within ``within`` of it (Table 3.2).

    Thesis Table 3.2 (Sec. 3.3.1, also Table 3.3): "Best test rewards of DDPG and NAF policies,
    and the episodes it requires to reach within 5% of the best value". Rewards there are
    mostly negative (costs), so "within 5%" is measured relative to the magnitude of the best:
    the first evaluation ``i`` with ``|returns[i] - best| <= within * |best|``; since no value
    exceeds the best this is ``returns[i] >= best - within * |best|`` (best = -0.5: reach
    -0.525; best = 8.0: reach 7.6). A best of exactly 0 needs the best itself.

    Args:
      episodes: training episodes completed at each evaluation, shape ``[T]``.
      returns: test (evaluation) reward at each evaluation, shape ``[T]``; NaN = not measured.
    Returns:
      ``(best, episodes[i])``; ``(nan, nan)`` for a curve with no measured value.
    """
    episodes, returns = np.asarray(episodes, float), np.asarray(returns, float)
    if episodes.shape != returns.shape or episodes.ndim != 1:
        raise ValueError(f"episodes {episodes.shape} and returns {returns.shape} must be equal 1-D shapes")
    ok = ~np.isnan(returns)
    if not ok.any():
        return math.nan, math.nan
    best = float(np.max(returns[ok]))
    close = ok & (np.abs(np.where(ok, returns, best) - best) <= within * abs(best))
    return best, float(episodes[int(np.argmax(close))])


def max_average_return(returns: np.ndarray) -> tuple[float, int]:
    """Maximum over evaluations of the seed-averaged test reward (Table 4.2).

    Thesis Table 4.2 (Sec. 4.4.3): "We compare the maximum of average test rewards in the first
    10000 episodes": average the seeds' curves at each evaluation, then take the maximum of that
    curve. The budget ("first 10000 episodes") is applied by the caller, which cuts each seed's
    curve before aligning (see :func:`align_curves`).

    Args:
      returns: aligned curves, shape ``[seeds, T]`` (no NaN).
    Returns:
      ``(max of the mean curve, index of that evaluation)``.
    """
    returns = np.asarray(returns, float)
    if returns.ndim != 2 or returns.shape[0] < 1 or returns.shape[1] < 1:
        raise ValueError(f"returns must be [seeds >= 1, T >= 1], got {returns.shape}")
    mean = returns.mean(axis=0)
    i = int(np.argmax(mean))
    return float(mean[i]), i


def final_distance(distances: np.ndarray) -> float:
    """The last evaluation's distance to the goal of one seed (Fig. 5.2).

    Thesis Fig. 5.2 (Sec. 5.5.1): "All plots show the final distance to the goal versus 1000
    environment steps ... mean across 3 random seeds, and the shaded region show one standard
    deviation". "Final" is the distance at the end of each evaluation episode (column
    ``eval_final_distance``); the number we tabulate is that curve's last measured value,
    averaged over seeds by the caller.

    Args:
      distances: ``eval_final_distance`` per evaluation, shape ``[T]``; NaN = not measured.
    """
    d = np.asarray(distances, float)
    if d.ndim != 1:
        raise ValueError(f"distances must be 1-D, got {d.shape}")
    d = d[~np.isnan(d)]
    return float(d[-1]) if d.size else math.nan


FINAL_FRACTION = 0.1
"""Final performance averages the evaluations in this last fraction of a run (issue 15)."""


def _measured(steps: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    steps, values = np.asarray(steps, float), np.asarray(values, float)
    if steps.shape != values.shape or steps.ndim != 1:
        raise ValueError(f"steps {steps.shape} and values {values.shape} must be equal 1-D shapes")
    ok = ~(np.isnan(steps) | np.isnan(values))
    return steps[ok], values[ok]


def final_performance(steps: np.ndarray, values: np.ndarray, fraction: float = FINAL_FRACTION) -> float:
    """Mean of the evaluations in the last ``fraction`` of the run (issue 15's final performance).

    The run is taken to span env steps ``0 .. steps[-1]`` (its last measured evaluation); the
    evaluations at ``steps >= (1 - fraction) * steps[-1]`` are averaged, so at least the last
    one is. Unlike the best evaluation (Table 3.2) or the peak of the mean curve (Table 4.2) this
    is not biased upward by evaluation noise (Agarwal et al. 2021 report final scores too).

    Args:
      steps: env steps of each evaluation, shape ``[T]``.
      values: the evaluation's measure (test reward, final distance), shape ``[T]``; NaN = not measured.
    """
    if not 0 < fraction <= 1:
        raise ValueError(f"fraction must be in (0, 1], got {fraction}")
    x, y = _measured(steps, values)
    if not x.size:
        return math.nan
    return float(y[x >= (1.0 - fraction) * x[-1]].mean())


def normalized_auc(steps: np.ndarray, values: np.ndarray) -> float:
    """Area under the evaluation curve divided by its length in env steps (sample efficiency).

    The trapezoid area between the first and the last measured evaluation, over
    ``steps[-1] - steps[0]``: the curve's average height, in the measure's own units, so runs of
    different lengths compare; a single evaluation gives its value.
    """
    x, y = _measured(steps, values)
    if not x.size:
        return math.nan
    if x.size == 1 or x[-1] == x[0]:
        return float(y[-1])
    return float(np.sum((y[1:] + y[:-1]) * np.diff(x)) / 2.0 / (x[-1] - x[0]))


def steps_to_threshold(steps: np.ndarray, values: np.ndarray, threshold: float, higher_is_better: bool = True) -> float:
    """Env steps of the first evaluation at or past ``threshold`` (``>=``, or ``<=`` for a distance); NaN if never."""
    x, y = _measured(steps, values)
    hit = y >= threshold if higher_is_better else y <= threshold
    return float(x[int(np.argmax(hit))]) if hit.any() else math.nan


# ----------------------------------------------------------------------------- statistics over seeds


def bootstrap_means(x: np.ndarray, n_resamples: int = N_RESAMPLES, seed: int = BOOTSTRAP_SEED) -> np.ndarray:
    """Means of ``n_resamples`` resamples (with replacement) of the rows of ``x``.

    ``x`` has shape ``[n, ...]`` (one row per seed); the result has shape ``[n_resamples, ...]``.
    Each resample is drawn as multinomial counts of the ``n`` rows, which is the same
    distribution as drawing ``n`` row indices with replacement.
    """
    x = np.asarray(x, float)
    n = x.shape[0]
    if n < 1:
        raise ValueError("bootstrap needs at least one sample")
    counts = np.random.default_rng(seed).multinomial(n, np.full(n, 1.0 / n), size=n_resamples)
    return np.tensordot(counts / n, x, axes=(1, 0))


def bootstrap_ci(x: np.ndarray, statistic: Callable[[np.ndarray], np.ndarray] | None = None, *,
                 n_resamples: int = N_RESAMPLES, confidence: float = CONFIDENCE,
                 seed: int = BOOTSTRAP_SEED) -> tuple[Any, Any]:
    """Percentile bootstrap confidence interval over the rows (seeds) of ``x``.

    ``statistic`` maps the resampled seed means, shape ``[n_resamples, ...]``, to the statistic
    per resample (default: the means themselves, i.e. the CI of the mean, pointwise for a
    ``[seeds, T]`` curve array). Returns ``(low, high)`` (floats, or arrays for curves). With one
    seed the interval collapses to the value; NaN rows are dropped.
    """
    x = np.asarray(x, float)
    x = x[~np.isnan(x).reshape(x.shape[0], -1).any(axis=1)] if x.size else x
    if x.shape[0] == 0:
        return math.nan, math.nan
    stats = bootstrap_means(x, n_resamples, seed)
    if statistic is not None:
        stats = statistic(stats)
    alpha = (1.0 - confidence) / 2.0
    lo, hi = np.quantile(stats, [alpha, 1.0 - alpha], axis=0)
    return (float(lo), float(hi)) if np.ndim(lo) == 0 else (lo, hi)


def sample_std(x: np.ndarray) -> float:
    """Standard deviation over seeds with ``ddof=1``; NaN for fewer than two seeds."""
    x = np.asarray(x, float)
    x = x[~np.isnan(x)]
    return float(np.std(x, ddof=1)) if x.size > 1 else math.nan


def align_curves(xs: Sequence[np.ndarray], ys: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Put the seeds' curves on one x grid: returns ``(x [T], Y [seeds, T])``.

    Unmeasured (NaN) points are dropped first. When the seeds were evaluated at the same
    steps, the grid is the steps every seed has (a longer seed is cut to the shortest);
    otherwise each curve is linearly interpolated onto the densest seed's steps inside the
    range all seeds cover. Raises :class:`ReportError` if the seeds share no range.
    """
    clean = []
    for x, y in zip(xs, ys, strict=True):
        x, y = np.asarray(x, float), np.asarray(y, float)
        ok = ~(np.isnan(x) | np.isnan(y))
        x, y = x[ok], y[ok]
        order = np.argsort(x, kind="stable")
        x, y = x[order], y[order]
        keep = np.append(x[1:] != x[:-1], True)  # a repeated x keeps its last value
        clean.append((x[keep], y[keep]))
    if not clean or any(c[0].size == 0 for c in clean):
        raise ReportError("a seed has no measured points to align")
    common = clean[0][0]
    for x, _ in clean[1:]:
        common = np.intersect1d(common, x)
    if common.size >= max(1, min(c[0].size for c in clean) // 2):
        return common, np.stack([y[np.searchsorted(x, common)] for x, y in clean])
    lo, hi = max(c[0][0] for c in clean), min(c[0][-1] for c in clean)
    if lo > hi:
        raise ReportError(f"the seeds' curves share no x range (from {lo} to {hi})")
    dense = max(clean, key=lambda c: c[0].size)[0]
    grid = dense[(dense >= lo) & (dense <= hi)]
    return grid, np.stack([np.interp(grid, x, y) for x, y in clean])


# ----------------------------------------------------------------------------- loading runs


@dataclasses.dataclass(frozen=True)
class RunRecord:
    """One run folder as read from disk."""

    task: str
    method: str
    seed: int
    run_dir: Path
    status: Mapping[str, Any] | None
    meta: Mapping[str, Any]
    metrics: Mapping[str, np.ndarray]
    config: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    @property
    def state(self) -> str:
        """``status.json`` state, or ``missing``."""
        return str((self.status or {}).get("state", "missing"))

    @property
    def budget(self) -> str | None:
        """``meta.json`` budget, if recorded."""
        b = self.meta.get("budget")
        return str(b) if b is not None else None


def _read_json_or_empty(path: Path) -> dict:
    try:
        obj = runs.read_json(path)
    except (OSError, ValueError):
        return {}
    return obj if isinstance(obj, dict) else {}


def load_runs(experiment: Experiment, runs_root: str | os.PathLike = DEFAULT_RUNS_ROOT) -> list[RunRecord]:
    """Every ``<task>/<method>/seed<k>`` folder of ``experiment`` under ``runs_root`` (any state)."""
    base = Path(runs_root) / experiment.paper / experiment.name
    out = []
    for d in sorted(base.glob("*/*/seed*")):
        if not d.is_dir() or not d.name[4:].isdigit():
            continue
        status_path, metrics_path = d / "status.json", d / "metrics.csv"
        status = _read_json_or_empty(status_path) if status_path.exists() else None
        try:
            metrics = runs.read_metrics(metrics_path) if metrics_path.exists() else {}
        except (OSError, ValueError, KeyError):
            metrics = {}
        out.append(RunRecord(d.parent.parent.name, d.parent.name, int(d.name[4:]), d, status,
                             _read_json_or_empty(d / "meta.json"), metrics, _read_json_or_empty(d / "config.json")))
    return out


# ----------------------------------------------------------------------------- summary


@dataclasses.dataclass(frozen=True)
class Quantity:
    """One reported number of one (task, method): ours over seeds, and the paper's."""

    task: str
    method: str
    quantity: str
    seeds: tuple[int, ...]
    value: float
    """The thesis's statistic: the seed mean, or for Table 4.2 the max of the mean curve."""
    std: float
    """Sample std over seeds of the per-seed values (Table 4.2: at the mean curve's argmax)."""
    ci_low: float
    ci_high: float
    paper: float

    @property
    def n_seeds(self) -> int:
        """How many seeds entered the numbers."""
        return len(self.seeds)


@dataclasses.dataclass(frozen=True)
class Merged:
    """Where the numbers of a report merged from committed tables come from (:func:`merge_tables`)."""

    command: str
    sources: tuple[str, ...]
    cells: Mapping[tuple[str, str], tuple[tuple[str, tuple[int, ...], str], ...]]
    """(task, method) -> ``(source folder, seeds, how)`` per source that holds the cell; ``how`` a key of
    :data:`MERGE_HOW`: "recorded" per-seed rows, "recovered" from the source's summary, or the summary
    "kept" as it is (a curve metric, no per-seed rows)."""
    machines: tuple[str, ...]
    commits: tuple[str, ...]


@dataclasses.dataclass(frozen=True)
class Summary:
    """Everything a report shows for one experiment and budget."""

    experiment: Experiment
    budget: str | None
    runs_root: str
    rows: tuple[tuple[str, str], ...]
    quantities: tuple[Quantity, ...]
    curves: Mapping[tuple[str, str], tuple[np.ndarray, np.ndarray]]
    """(task, method) -> aligned ``(env_steps [T], Y [seeds, T])`` of the metric column."""
    used: tuple[RunRecord, ...]
    notes: tuple[str, ...]
    per_seed: tuple[Mapping[str, Any], ...] = ()
    """One row per run that entered the numbers: :data:`SEED_COLUMNS`."""
    evals: Mapping[tuple[str, str, int], Mapping[str, np.ndarray]] = dataclasses.field(default_factory=dict)
    """(task, method, seed) -> the run's cut ``env_steps``, ``episodes`` and metric column."""
    merged: Merged | None = None
    """Set for a report merged from committed tables (:func:`merge_tables`) instead of run folders."""


def _cut(run: RunRecord, column: str, budget: float | None, budget_column: str) -> dict[str, np.ndarray]:
    m = run.metrics
    need = {"env_steps", "episodes", column} | ({budget_column} if budget is not None else set())
    missing = sorted(need - set(m))
    if missing:
        raise ReportError(f"{run.run_dir}/metrics.csv has no column(s) {missing}")
    keep = np.ones_like(m["env_steps"], bool) if budget is None else m[budget_column] <= budget
    return {k: v[keep] for k, v in m.items()}


def _flat(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, Mapping):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


CONFIG_KEYS_PER_SEED = ("seed",)
"""config.json keys that differ between the seeds of one cell by design."""


def config_differences(group: Sequence[RunRecord], limit: int = 4) -> str | None:
    """None if the runs of one (task, method) recorded the same ``config.json`` apart from the seed; else which
    keys differ and how (a key absent from a run's config, e.g. a field added after it ran, counts as differing):
    seeds run with different code defaults must not be averaged silently (issue 17: a default changed)."""
    flats = {r.seed: _flat(r.config) for r in group if r.config}
    if len(flats) < 2:
        return None
    keys = sorted({k for f in flats.values() for k in f} - set(CONFIG_KEYS_PER_SEED))
    diff = [k for k in keys
            if len({json.dumps(f[k], sort_keys=True, default=str) if k in f else "<absent>" for f in flats.values()}) > 1]
    if not diff:
        return None
    parts = []
    for k in diff[:limit]:
        vals = ", ".join(f"seed{sd} {f[k]!r}" if k in f else f"seed{sd} absent" for sd, f in sorted(flats.items()))
        parts.append(f"{k} ({vals})")
    more = f" and {len(diff) - limit} more" if len(diff) > limit else ""
    return "the seeds ran different configurations: " + "; ".join(parts) + more


def summarize(experiment: Experiment, records: Sequence[RunRecord], budget: str | None = None,
              runs_root: str = DEFAULT_RUNS_ROOT) -> Summary:
    """Compute the experiment's metric for every (task, method) from ``records``.

    Only ``done`` runs enter the numbers; the others, and runs of another budget, become notes.
    ``budget=None`` takes the one budget recorded in the runs' ``meta.json`` (an error if
    several are found). Rows are the budget's grid cells in grid order, then any other
    (task, method) found on disk.
    """
    found = sorted({r.budget for r in records if r.budget is not None})
    if budget is None:
        if len(found) > 1:
            raise ReportError(f"the runs hold several budgets ({', '.join(found)}); choose one with --budget")
        budget = found[0] if found else None
    notes: list[str] = []
    other = [r for r in records if r.budget is not None and r.budget != budget]
    if other:
        notes.append(f"{len(other)} run(s) of other budgets ignored")
    records = [r for r in records if r.budget is None or r.budget == budget]
    not_done = [r for r in records if r.state != "done"]
    for r in not_done:
        notes.append(f"not included: {r.task}/{r.method}/seed{r.seed} is {r.state}"
                     + (f" ({(r.status or {}).get('message')})" if (r.status or {}).get("message") else ""))
    done = [r for r in records if r.state == "done"]

    rows: list[tuple[str, str]] = []
    if budget in experiment.grids:
        g = experiment.grids[budget]
        rows = [(t, m) for t in g.tasks for m in g.methods if (t, m) not in g.exclude]
    rows += sorted({(r.task, r.method) for r in done} - set(rows))

    metric = experiment.metric
    quantities: list[Quantity] = []
    curves: dict[tuple[str, str], tuple[np.ndarray, np.ndarray]] = {}
    used: list[RunRecord] = []
    per_seed: list[dict[str, Any]] = []
    evals: dict[tuple[str, str, int], dict[str, np.ndarray]] = {}
    for task, method in rows:
        group = sorted((r for r in done if (r.task, r.method) == (task, method)), key=lambda r: r.seed)
        paper = experiment.paper_numbers.get((task, method), {})
        cut = []
        for r in group:
            try:
                c = _cut(r, metric.column, metric.budget, metric.budget_column)
            except ReportError as e:
                notes.append(f"not included: {task}/{method}/seed{r.seed}: {e}")
                continue
            if np.isnan(c[metric.column]).all():
                notes.append(f"not included: {task}/{method}/seed{r.seed} has no measured {metric.column}")
                continue
            cut.append((r, c))
        used += [r for r, _ in cut]
        differs = config_differences([r for r, _ in cut])
        if differs:
            notes.append(f"{task}/{method}: {differs}")
        seeds = tuple(r.seed for r, _ in cut)
        if cut:
            curves[(task, method)] = align_curves([c["env_steps"] for _, c in cut], [c[metric.column] for _, c in cut])
        for q, value, std, (lo, hi) in _metric_values(metric.kind, metric.within, cut, metric.column,
                                                      curves.get((task, method))):
            quantities.append(Quantity(task, method, q, seeds, value, std, lo, hi, paper.get(q, math.nan)))
        per_seed += _seed_rows(experiment, budget, task, method, cut, curves.get((task, method)))
        for r, c in cut:
            evals[(task, method, r.seed)] = {k: c[k] for k in ("env_steps", "episodes", metric.column)}
    return Summary(experiment, budget, str(runs_root), tuple(rows), tuple(quantities), curves, tuple(used),
                   tuple(notes), tuple(per_seed), evals)


def _eval_episodes(config: Any) -> int | None:
    """The ``eval_episodes`` recorded anywhere in a run's config.json (first found), if any."""
    if isinstance(config, Mapping):
        v = config.get("eval_episodes")
        if isinstance(v, int | float) and not isinstance(v, bool):
            return int(v)
        for x in config.values():
            found = _eval_episodes(x)
            if found is not None:
                return found
    return None


def _seed_rows(experiment: Experiment, budget: str | None, task: str, method: str,
               cut: list[tuple[RunRecord, dict[str, np.ndarray]]],
               curve: tuple[np.ndarray, np.ndarray] | None) -> list[dict[str, Any]]:
    """The per-run metrics of one (task, method): :data:`SEED_COLUMNS`."""
    m = experiment.metric
    col = m.column
    peak = max_average_return(curve[1])[1] if (m.kind == "max_average_return" and curve is not None) else None
    out = []
    for k, (r, c) in enumerate(cut):
        x, y = c["env_steps"], c[col]
        row: dict[str, Any] = {
            "experiment": experiment.name, "budget": budget or "", "task": task, "method": method, "seed": r.seed,
            "env_steps": float(np.nanmax(x)) if x.size else math.nan,
            "episodes": float(np.nanmax(c["episodes"])) if c["episodes"].size else math.nan,
            "evaluations": int(np.sum(~np.isnan(y))), "eval_episodes": _eval_episodes(r.config),
            "final": final_performance(x, y), "auc": normalized_auc(x, y)}
        if m.kind == "best_and_episodes_to_within":
            row["best_return"], row["episodes_to_within"] = best_and_episodes_to_within(c["episodes"], y, m.within)
        elif m.kind == "max_average_return":
            row["max_average_return"] = float(curve[1][k, peak]) if peak is not None else math.nan
        elif m.kind == "final_distance":
            row["final_distance"] = final_distance(y)
        out.append(row)
    return out


def _metric_values(kind: str, within: float, cut: list[tuple[RunRecord, dict[str, np.ndarray]]], column: str,
                   curve: tuple[np.ndarray, np.ndarray] | None) -> list[tuple[str, float, float, tuple]]:
    nan_row = (math.nan, math.nan, (math.nan, math.nan))
    if kind == "best_and_episodes_to_within":
        if not cut:
            return [("best_return", *nan_row), ("episodes_to_within", *nan_row)]
        per_seed = np.array([best_and_episodes_to_within(c["episodes"], c[column], within) for _, c in cut])
        return [(q, float(per_seed[:, j].mean()), sample_std(per_seed[:, j]), bootstrap_ci(per_seed[:, j]))
                for j, q in enumerate(("best_return", "episodes_to_within"))]
    if kind == "max_average_return":
        if curve is None:
            return [("max_average_return", *nan_row)]
        _, y = curve
        value, i = max_average_return(y)
        return [("max_average_return", value, sample_std(y[:, i]),
                 bootstrap_ci(y, lambda means: means.max(axis=1)))]
    if kind == "final_distance":
        if not cut:
            return [("final_distance", *nan_row)]
        per_seed = np.array([final_distance(c[column]) for _, c in cut])
        return [("final_distance", float(per_seed.mean()), sample_std(per_seed), bootstrap_ci(per_seed))]
    raise ReportError(f"metric kind {kind!r} is not implemented")


def recover_seeds(n: int, mean: float, std: float, low: float, high: float, tol: float = 1e-6) -> tuple[float, ...] | None:
    """The per-seed values behind a common.report summary row of ``n <= 3`` seeds, or None.

    The summary's interval is a percentile bootstrap over seeds (10,000 resamples, 2.5% and 97.5%
    quantiles of the resampled means). With ``n <= 3`` seeds a resample of ``n`` copies of the
    smallest seed has probability ``n^-n >= 1/27 > 2.5%``, so the lower bound is the smallest
    seed's value and the upper bound the largest's; the mean gives the third. The recovered
    values are accepted only if their sample std reproduces the summary's (relative ``tol``,
    absolute for rounded tables).
    """
    if n == 1:
        vals: tuple[float, ...] = (mean,)
    elif n == 2:
        vals = (low, high)
        if abs((low + high) / 2 - mean) > tol * max(1.0, abs(mean)):
            return None
    elif n == 3:
        vals = (low, 3 * mean - low - high, high)
        if not low - tol * max(1.0, abs(low)) <= vals[1] <= high + tol * max(1.0, abs(high)):
            return None
    else:
        return None
    if n > 1 and abs(float(np.std(vals, ddof=1)) - std) > tol * max(1.0, abs(std)):
        return None
    return vals


# ----------------------------------------------------------------------------- writing


METRIC_TEXT = {
    "best_and_episodes_to_within": "best test reward per seed, and the training episodes of the first "
                                   "evaluation within {within:.0%} of it (abs(r - best) <= {within} abs(best)); "
                                   "as thesis Table 3.2",
    "max_average_return": "maximum over evaluations of the seed-averaged test reward{budget}; as thesis Table 4.2",
    "final_distance": "last evaluation's final distance to the goal per seed{budget}; as thesis Fig. 5.2",
}
QUANTITY_TEXT = {"best_return": "best test reward", "episodes_to_within": "episodes to within {within:.0%}",
                 "max_average_return": "max average test reward", "final_distance": "final distance"}


def fmt(x: float) -> str:
    """A number for a table: 3 significant digits, whole numbers from 1000 up, '—' for NaN."""
    if x is None or not np.isfinite(x):
        return "—"
    if abs(x) >= 1000:
        return f"{x:.0f}"
    return f"{x:.3g}"


def _md(text: str) -> str:
    """Text safe inside a markdown table row or list item (no pipes, no line breaks)."""
    return " ".join(str(text).split()).replace("|", "\\|")


def _ours(q: Quantity) -> str:
    if q.n_seeds == 0:
        return "not run"
    s = fmt(q.value)
    if q.n_seeds > 1:
        s += f" ± {fmt(q.std)} [{fmt(q.ci_low)}, {fmt(q.ci_high)}]"
    return s


def _machines(records: Sequence[RunRecord]) -> list[str]:
    seen: list[str] = []
    for r in records:
        m = r.meta.get("machine")
        if isinstance(m, Mapping):
            parts = [str(m[k]) for k in ("host", "platform", "processor") if m.get(k)]
            if m.get("cpus"):
                parts.append(f"{m['cpus']} CPUs")
            if m.get("xla_flags"):
                parts.append(f"XLA_FLAGS=`{m['xla_flags']}`")
            text = ", ".join(parts)
        else:
            text = str(m) if m else ""
        if text and text not in seen:
            seen.append(text)
    return seen


def _commands(s: Summary) -> list[str]:
    recorded = []
    for r in s.used:
        c = r.meta.get("command") or r.meta.get("argv") or r.config.get("command")
        c = " ".join(map(str, c)) if isinstance(c, list | tuple) else c
        if c and c not in recorded and not str(c).startswith(f"python -m common.sweep {s.experiment.name} "):
            recorded.append(str(c))
    root = "" if s.runs_root == DEFAULT_RUNS_ROOT else f" --runs-root {s.runs_root}"
    sweep = f"python -m common.sweep {s.experiment.name} --budget {s.budget or '<budget>'}{root}"
    return [sweep, *recorded[:3]] + ([f"... and {len(recorded) - 3} more"] if len(recorded) > 3 else [])


def _commits(records: Sequence[RunRecord]) -> list[str]:
    seen = []
    for r in records:
        g = r.meta.get("git")
        if isinstance(g, Mapping) and g.get("commit"):
            text = str(g["commit"])[:12] + (" (dirty)" if g.get("dirty") else "")
            if text not in seen:
                seen.append(text)
    return seen


def to_markdown(s: Summary) -> str:
    """The report: a header (commands, budget, seeds, machine) and the table, ours beside the paper's."""
    e, m = s.experiment, s.experiment.metric
    budget_text = f", {m.budget_column} <= {m.budget:g}" if m.budget is not None else ""
    metric_text = METRIC_TEXT[m.kind].format(within=m.within, budget=budget_text)
    seeds = sorted({r.seed for r in s.used} | {k for q in s.quantities for k in q.seeds})
    per_cell = sorted({q.n_seeds for q in s.quantities if q.n_seeds})
    root = "" if s.runs_root == DEFAULT_RUNS_ROOT else f" --runs-root {s.runs_root}"
    lines = [f"# {e.name}" + (f": {e.description}" if e.description else ""), ""]
    if s.merged is None:
        lines += [f"Generated by `python -m common.report {e.name}{root}"
                  + (f" --budget {s.budget}" if s.budget else "") + "` from the runs of:", ""]
        lines += [f"    {c}" for c in _commands(s)]
    else:
        lines += [f"Merged by `{s.merged.command}` from the committed tables of runs made in several sessions "
                  "(their run folders are gone; each source's own report names the commands). Per cell:", "",
                  "| task | method | source | seeds | per-seed values |", "|---|---|---|---|---|"]
        for (task, method), parts in s.merged.cells.items():
            for src, ks, how in parts:
                lines.append(f"| {task} | {method} | `{src}` | {' '.join(map(str, ks))} | {MERGE_HOW[how]} |")
    machines = _machines(s.used) if s.merged is None else list(s.merged.machines)
    commit_list = _commits(s.used) if s.merged is None else list(s.merged.commits)
    lines += ["", "| | |", "|---|---|",
              f"| paper | `{e.paper}` |",
              f"| paper numbers | {_md(m.source) or 'not given'} |",
              f"| metric | {metric_text} (column `{m.column}`) |",
              f"| budget | {s.budget or 'not recorded'} |",
              f"| seeds | {', '.join(map(str, seeds)) or 'none'} ("
              + ("/".join(map(str, per_cell)) or "0") + " per cell) |",
              f"| machine | {_md('; '.join(machines)) or 'not recorded'} |",
              f"| commit | {', '.join(commit_list) or 'not recorded'} |",
              "", ("Ours: mean ± sample std over seeds [95% percentile bootstrap CI over seeds, "
                   f"{N_RESAMPLES:,} resamples, generator seed {BOOTSTRAP_SEED}]; one seed shows its value "
                   "alone. Paper: the thesis's number; — where it gives none."), ""]
    lines += seeds_warning([q.n_seeds for q in s.quantities])
    header = ["task", "method", "seeds"]
    for q in m.quantities:
        name = QUANTITY_TEXT[q].format(within=m.within)
        header += [f"{name} (ours)", f"{name} (paper)"]
    lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    by_key = {(q.task, q.method, q.quantity): q for q in s.quantities}
    for task, method in s.rows:
        qs = [by_key[(task, method, q)] for q in m.quantities]
        cells = [task, method, str(qs[0].n_seeds)]
        for q in qs:
            cells += [_ours(q), fmt(q.paper)]
        lines.append("| " + " | ".join(cells) + " |")
    lines += per_run_markdown(s)
    extra = sorted(set(e.paper_numbers) - set(s.rows))
    if extra:
        lines += ["", f"The thesis also reports {len(extra)} (task, method) pair(s) outside this budget's grid: "
                  + ", ".join(f"{t}/{mm}" for t, mm in extra) + "."]
    if s.notes:
        lines += ["", "Notes:", ""] + [f"- {_md(n)}" for n in s.notes]
    lines += ["", f"Learning curves: `{e.name}.png`; numbers as CSV: `{e.name}.csv`.", ""]
    return "\n".join(lines)


def seeds_warning(counts: Sequence[int]) -> list[str]:
    """The warning every table built from fewer than :data:`common.stats.MIN_SEEDS` seeds carries (issue 15)."""
    few = sorted({n for n in counts if 0 < n < stats.MIN_SEEDS})
    if not few:
        return []
    return [f"**Warning: built from fewer than {stats.MIN_SEEDS} seeds** (n = {'/'.join(map(str, few))} in some "
            "cells): intervals over so few seeds are wide and cover the truth less often than 95%.", ""]


def per_run_markdown(s: Summary) -> list[str]:
    """Per-run metrics (issue 15): seed mean [95% BCa interval over seeds] of each :data:`SEED_COLUMNS` measure."""
    m = s.experiment.metric
    names = [("final", f"final {m.column} (last {FINAL_FRACTION:.0%})"), ("auc", f"{m.column} AUC / steps"),
             *((q, QUANTITY_TEXT[q].format(within=m.within)) for q in m.quantities)]
    by_cell: dict[tuple[str, str], list[Mapping[str, Any]]] = {}
    for row in s.per_seed:
        by_cell.setdefault((row["task"], row["method"]), []).append(row)
    if not by_cell:
        return []
    lines = ["", "Per-run metrics: seed mean [95% BCa interval over seeds] (`common.stats.mean_interval`; "
             f"`{s.experiment.name}_seeds.csv` has every seed); final = mean of the evaluations in the last "
             f"{FINAL_FRACTION:.0%} of the run, AUC = area under the evaluation curve over its length in env steps.",
             ""]
    lines += seeds_warning([len(v) for v in by_cell.values()])
    header = ["task", "method", "seeds", "test episodes per evaluation"] + [n for _, n in names]
    lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for (task, method), rows in by_cell.items():
        episodes = sorted({r["eval_episodes"] for r in rows if r.get("eval_episodes") is not None})
        cells = [task, method, str(len(rows)), "/".join(map(str, episodes)) or "not recorded"]
        for key, _ in names:
            vals = [v for v in (float(r.get(key, math.nan)) for r in rows) if np.isfinite(v)]
            if not vals:
                cells.append("—")
                continue
            p, lo, hi, _how = stats.mean_interval(vals)
            cells.append(fmt(p) + (f" [{fmt(lo)}, {fmt(hi)}]" if np.isfinite(lo) and len(vals) > 1 else "")
                         + (f" (n = {len(vals)})" if len(vals) < len(rows) else ""))
        lines.append("| " + " | ".join(cells) + " |")
    if any(r.get("eval_episodes") is not None and r["eval_episodes"] < 10 for r in s.per_seed):
        lines += ["", "Some evaluations average fewer than 10 test episodes (10 or more are what a verdict should rest on)."]
    return lines


CSV_COLUMNS = ("experiment", "budget", "task", "method", "quantity", "n_seeds", "seeds", "value", "std",
               "ci_low", "ci_high", "paper")


def to_csv(s: Summary) -> str:
    """The summary as CSV, one row per (task, method, quantity); empty cells are NaN."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_COLUMNS)
    for q in s.quantities:
        nums = [q.value, q.std, q.ci_low, q.ci_high, q.paper]
        w.writerow([s.experiment.name, s.budget or "", q.task, q.method, q.quantity, q.n_seeds,
                    " ".join(map(str, q.seeds))] + ["" if not np.isfinite(v) else repr(float(v)) for v in nums])
    return buf.getvalue()


SEED_COLUMNS = ("experiment", "budget", "task", "method", "seed", "env_steps", "episodes", "evaluations",
                "eval_episodes", "final", "auc", "best_return", "episodes_to_within", "max_average_return",
                "final_distance")
"""Columns of ``<experiment>_seeds.csv``. ``final``: :func:`final_performance` of the metric's
column; ``auc``: :func:`normalized_auc`; then the thesis's own measure per seed (the columns of
other metric kinds stay empty): ``best_return`` / ``episodes_to_within`` (Table 3.2),
``max_average_return`` (Table 4.2: the seed's value at the evaluation where the seed-mean curve
peaks, so the seeds' mean is the table's number), ``final_distance`` (Fig. 5.2)."""

CURVE_COLUMNS = ("budget", "task", "method", "seed", "env_steps", "episodes", "value")


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float | np.floating):
        return repr(float(v)) if np.isfinite(v) else ""
    return str(v)


def to_seeds_csv(s: Summary) -> str:
    """The per-run metrics, one row per (task, method, seed): :data:`SEED_COLUMNS`; empty cells are NaN."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(SEED_COLUMNS)
    for row in s.per_seed:
        w.writerow([_cell(row.get(c)) for c in SEED_COLUMNS])
    return buf.getvalue()


def to_curves_csv(s: Summary) -> str:
    """Each run's evaluation curve (the metric's column as ``value``), one row per measured evaluation."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CURVE_COLUMNS)
    col = s.experiment.metric.column
    for (task, method, seed), c in s.evals.items():
        for x, e, y in zip(c["env_steps"], c["episodes"], c[col], strict=True):
            if np.isfinite(y):
                w.writerow([s.budget or "", task, method, seed, _cell(float(x)), _cell(float(e)), _cell(float(y))])
    return buf.getvalue()


SHARED_LEGEND_AFTER = 8
"""A plot with more methods than this draws one legend under its panels instead of one in each panel."""
LEGEND_COLUMNS = 4


def plot_curves(s: Summary, path: str | os.PathLike) -> None:
    """One panel per task, one line per method: seed mean and pointwise 95% bootstrap CI band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = list(dict.fromkeys(t for t, _ in s.rows))
    methods = list(dict.fromkeys(m for _, m in s.rows))
    ncols = min(3, max(1, len(tasks)))
    nrows = math.ceil(len(tasks) / ncols) if tasks else 1
    # one color per method that has a curve (the same in every panel); the rows without one (not run, merged
    # summaries) take none, so more than 10 rows do not repeat a color among the curves drawn
    drawn = [m for m in methods if any((t, m) in s.curves for t in tasks)]
    # more methods than SHARED_LEGEND_AFTER: one legend under the panels (a panel's own would cover its curves)
    shared = len(drawn) > SHARED_LEGEND_AFTER
    legend_rows = math.ceil(len(drawn) / LEGEND_COLUMNS) if shared else 0
    legend_h = 0.25 * legend_rows + 0.2 if shared else 0.0  # inches
    height = 3.6 * nrows + legend_h
    fig, axes = plt.subplots(nrows, ncols, figsize=(4.8 * ncols, height), squeeze=False)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    if len(drawn) > len(colors):
        colors = [plt.get_cmap("tab20")(i) for i in range(20)]
    column = s.experiment.metric.column
    for ax, task in zip(axes.flat, tasks, strict=False):
        for k, method in enumerate(drawn):
            if (task, method) not in s.curves:
                continue
            x, y = s.curves[(task, method)]
            color = colors[k % len(colors)]
            ax.plot(x, y.mean(axis=0), color=color, label=f"{method} (n={y.shape[0]})")
            if y.shape[0] > 1:
                lo, hi = bootstrap_ci(y)
                ax.fill_between(x, lo, hi, color=color, alpha=0.25, linewidth=0)
        ax.set_title(task)
        ax.set_xlabel("environment steps")
        ax.set_ylabel(column)
        ax.grid(alpha=0.3)
        if ax.lines and not shared:
            ax.legend(fontsize="small")
        elif not ax.lines:
            ax.text(0.5, 0.5, "no finished runs", ha="center", va="center", transform=ax.transAxes)
    for ax in list(axes.flat)[len(tasks):]:
        ax.set_visible(False)
    merged = "\nmerged tables: the curves of the runs that kept them (n)" if s.merged is not None else ""
    fig.suptitle(f"{s.experiment.name} ({s.budget or 'budget not recorded'})\nseed mean, 95% bootstrap CI band{merged}",
                 fontsize="medium")
    if shared:
        from matplotlib.lines import Line2D

        handles = [Line2D([], [], color=colors[k % len(colors)]) for k in range(len(drawn))]
        fig.legend(handles, drawn, loc="lower center", ncol=LEGEND_COLUMNS, fontsize="small", frameon=False)
    fig.tight_layout(rect=(0.0, legend_h / height, 1.0, 1.0))
    runs.save_png(fig, path, dpi=110)
    plt.close(fig)


@dataclasses.dataclass(frozen=True)
class ReportFiles:
    """Paths written by :func:`write_report`."""

    markdown: Path
    csv: Path
    png: Path
    seeds_csv: Path | None = None
    curves_csv: Path | None = None


def write_report(experiment: Experiment, runs_root: str | os.PathLike = DEFAULT_RUNS_ROOT,
                 out_dir: str | os.PathLike | None = None, budget: str | None = None) -> ReportFiles:
    """Load, summarize and write ``<out>/<name>.md``, ``.csv`` and ``.png``; returns the paths.

    ``out_dir`` defaults to ``papers/<paper>/results`` when ``papers/<paper>`` exists (relative
    to the working directory), else ``<runs_root>/<paper>/<name>/report``.
    """
    records = load_runs(experiment, runs_root)
    if not records:
        raise ReportError(f"no run folders under {Path(runs_root) / experiment.paper / experiment.name}; "
                          f"run `python -m common.sweep {experiment.name} --budget <budget>` first")
    s = summarize(experiment, records, budget, str(runs_root))
    if not s.used:
        raise ReportError(f"no finished runs of {experiment.name!r} to report:\n  " + "\n  ".join(s.notes))
    if out_dir is None:
        paper_dir = Path("papers") / experiment.paper
        out_dir = paper_dir / "results" if paper_dir.is_dir() else Path(runs_root) / experiment.paper / \
            experiment.name / "report"
    return write_files(s, out_dir)


def write_files(s: Summary, out_dir: str | os.PathLike) -> ReportFiles:
    """Write ``s`` as ``<out>/<name>.md``, ``.csv``, ``.png``, ``_seeds.csv`` and ``_curves.csv``; returns the paths."""
    out, name = Path(out_dir), s.experiment.name
    files = ReportFiles(out / f"{name}.md", out / f"{name}.csv", out / f"{name}.png",
                        out / f"{name}_seeds.csv", out / f"{name}_curves.csv")
    runs.atomic_write_text(files.markdown, to_markdown(s))
    runs.atomic_write_text(files.csv, to_csv(s))
    runs.atomic_write_text(files.seeds_csv, to_seeds_csv(s))
    runs.atomic_write_text(files.curves_csv, to_curves_csv(s))
    plot_curves(s, files.png)
    return files


# ----------------------------------------------------------------------------- merging committed tables

MERGEABLE = {"final_distance": ("final_distance",),
             "best_and_episodes_to_within": ("best_return", "episodes_to_within")}
"""Metric kinds whose quantities are means of per-seed values, so tables of disjoint seeds merge
exactly. Table 4.2's ``max_average_return`` is taken on the seed-averaged curve and does not: its
tables merge cell by cell, each cell whole from one source (its summary kept as it is)."""


MERGE_HOW = {"recorded": "recorded",
             "recovered": "recovered from the source's summary (`recover_seeds`)",
             "kept": "not recorded; the source's summary of the cell kept as it is (a curve metric)"}
"""How a merged cell's per-seed values came (the merged markdown's last column)."""


def _read_rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _num(v: str | None) -> float:
    return float(v) if v not in (None, "") else math.nan


def _md_lines(path: Path, key: str) -> list[str]:
    """The values of the ``| key | ... |`` row of a report's header, split on '; ' (machines) or ', ' (commits)."""
    if not path.exists():
        return []
    for line in path.read_text().splitlines():
        if line.startswith(f"| {key} | "):
            text = line[len(f"| {key} | "):].rstrip(" |")
            sep = "; " if key == "machine" else ", "
            return [t for t in text.split(sep) if t and t != "not recorded"]
    return []


def _typed_seed_row(r: Mapping[str, str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for c, v in r.items():
        if c in ("experiment", "budget", "task", "method"):
            out[c] = v
        elif c in ("seed", "evaluations", "eval_episodes"):
            out[c] = int(float(v)) if v not in (None, "") else None
        else:
            out[c] = _num(v)
    return out


def merge_tables(experiment: Experiment, sources: Sequence[str | os.PathLike], out_dir: str | os.PathLike,
                 command: str | None = None, tasks: Sequence[str] | None = None) -> ReportFiles:
    """One report from the committed tables of runs made in several sessions, whose run folders are gone.

    Each source folder holds ``<name>.csv`` (and, where written, ``<name>_seeds.csv`` and
    ``<name>_curves.csv``) of one budget. The merged cell of a (task, method) takes the union of
    its seeds over the sources; a seed in two sources is an error, not a silent pick. A source's
    cell with per-seed rows contributes them; one without (a table from before the per-seed CSV)
    contributes the values :func:`recover_seeds` recovers exactly from its summary (3 seeds or
    fewer; else an error), written with an empty ``seed`` since which seed had which value is not
    recorded. The merged summary is recomputed from the per-seed values with the same statistics as
    :func:`summarize` (mean, sample std, percentile bootstrap CI), the curves are the union of the
    recorded curves (the plot's ``n`` says how many), and the markdown names every source, its
    seeds, and the machines and commits the sources' reports record. A metric taken on the
    seed-averaged curve (Table 4.2's) cannot combine seeds of different sources: each of its cells
    must come whole from one source, whose summary it keeps as it is. ``tasks``, where given, keeps only those
    tasks' cells of the sources (a source may hold cells of a task the merged table leaves out).
    """
    m = experiment.metric
    keep = (lambda task: task in tasks) if tasks else (lambda task: True)
    whole = m.kind not in MERGEABLE  # a curve metric: each cell comes whole from one source
    names, qnames = experiment.name, MERGEABLE.get(m.kind, (m.kind,))
    kept: dict[tuple[str, str], dict[str, dict[str, str]]] = {}  # whole cells: their source's summary rows
    budgets: set[str] = set()
    per_seed: dict[tuple[str, str], list[dict[str, Any]]] = {}
    seeds_of: dict[tuple[str, str], dict[int, str]] = {}
    cells: dict[tuple[str, str], list[tuple[str, tuple[int, ...], bool]]] = {}
    evals: dict[tuple[str, str, int], dict[str, list[float]]] = {}
    machines: list[str] = []
    commits: list[str] = []
    for src in map(Path, sources):
        summary_csv = src / f"{names}.csv"
        if not summary_csv.exists():
            raise ReportError(f"{summary_csv} not found: a source folder holds the tables that "
                              f"`python -m common.report {names} --out <folder>` writes")
        summary = _read_rows(summary_csv)
        seeds_csv, curves_csv = src / f"{names}_seeds.csv", src / f"{names}_curves.csv"
        seed_rows = _read_rows(seeds_csv) if seeds_csv.exists() else []
        budgets |= {r["budget"] for r in summary}
        given: dict[tuple[str, str], dict[int, dict[str, str]]] = {}
        for r in seed_rows:
            given.setdefault((r["task"], r["method"]), {})[int(r["seed"])] = r
        by_cell: dict[tuple[str, str], dict[str, dict[str, str]]] = {}
        for r in summary:
            if int(r["n_seeds"] or 0) > 0:
                by_cell.setdefault((r["task"], r["method"]), {})[r["quantity"]] = r
        for cell, qs in by_cell.items():
            if not keep(cell[0]):
                continue
            missing = [q for q in qnames if q not in qs]
            if missing:
                raise ReportError(f"{summary_csv}: {cell[0]}/{cell[1]} has no {', '.join(missing)} row")
            seeds = tuple(int(x) for x in qs[qnames[0]]["seeds"].split())
            if whole:
                if cell in kept:
                    raise ReportError(f"{cell[0]}/{cell[1]} is in both {cells[cell][0][0]} and {src}: metric {m.kind!r} "
                                      "is computed on the seed-averaged curve, so a cell's seeds cannot be combined "
                                      "across sources; rerun the report from the run folders of all its seeds")
                kept[cell] = qs
            for k in seeds:
                if k in seeds_of.get(cell, {}):
                    raise ReportError(f"{cell[0]}/{cell[1]} seed {k} is in both {seeds_of[cell][k]} and {src}: "
                                      "drop it from one source")
                seeds_of.setdefault(cell, {})[k] = str(src)
            rows = given.get(cell, {})
            if whole and not rows:  # its summary is kept as it is; no per-seed values to recover
                new = []
            elif rows:
                if set(rows) != set(seeds):
                    raise ReportError(f"{src}: {cell[0]}/{cell[1]} summarizes seeds {list(seeds)} but "
                                      f"{seeds_csv.name} holds seeds {sorted(rows)}")
                new = [{c: rows[k].get(c, "") for c in SEED_COLUMNS} for k in seeds]
            else:
                new = [{"experiment": names, "budget": qs[qnames[0]]["budget"], "task": cell[0], "method": cell[1],
                        "seed": ""} for _ in seeds]
                for q in qnames:
                    r = qs[q]
                    vals = recover_seeds(len(seeds), _num(r["value"]), 0.0 if len(seeds) == 1 else _num(r["std"]),
                                         _num(r["ci_low"]), _num(r["ci_high"]))
                    if vals is None:
                        raise ReportError(f"{summary_csv}: {cell[0]}/{cell[1]} ({len(seeds)} seeds) has no per-seed "
                                          f"rows in {seeds_csv.name}, and only summaries of 3 seeds or fewer can be "
                                          "recovered exactly")
                    for row, v in zip(new, vals, strict=True):
                        row[q] = repr(float(v))
            per_seed.setdefault(cell, []).extend(new)
            cells.setdefault(cell, []).append((str(src), seeds, "recorded" if rows else "kept" if whole else "recovered"))
        if curves_csv.exists():
            for r in _read_rows(curves_csv):
                if not keep(r["task"]):
                    continue
                c = evals.setdefault((r["task"], r["method"], int(r["seed"])),
                                     {"env_steps": [], "episodes": [], m.column: []})
                c["env_steps"].append(_num(r["env_steps"]))
                c["episodes"].append(_num(r["episodes"]))
                c[m.column].append(_num(r["value"]))
        machines += [x for x in _md_lines(src / f"{names}.md", "machine") if x not in machines]
        commits += [x for x in _md_lines(src / f"{names}.md", "commit") if x not in commits]
    budgets.discard("")
    if len(budgets) > 1:
        raise ReportError(f"the sources hold several budgets ({', '.join(sorted(budgets))}); merge one at a time")
    budget = budgets.pop() if budgets else None
    rows_order: list[tuple[str, str]] = []
    if budget in experiment.grids:
        g = experiment.grids[budget]
        rows_order = [(t, mm) for t in g.tasks for mm in g.methods if (t, mm) not in g.exclude]
    rows_order += sorted(set(per_seed) - set(rows_order))
    quantities, curves, seed_out = [], {}, []
    for cell in rows_order:
        rows = per_seed.get(cell, [])
        seeds = tuple(sorted(seeds_of.get(cell, {})))
        paper = experiment.paper_numbers.get(cell, {})
        for q in qnames:
            x = np.array([_num(r.get(q)) for r in rows])
            if cell in kept:  # a curve metric: the source's own summary of the cell
                r = kept[cell][q]
                quantities.append(Quantity(*cell, q, seeds, _num(r["value"]), _num(r["std"]), _num(r["ci_low"]),
                                           _num(r["ci_high"]), paper.get(q, math.nan)))
            elif x.size:
                quantities.append(Quantity(*cell, q, seeds, float(np.nanmean(x)), sample_std(x), *bootstrap_ci(x),
                                           paper.get(q, math.nan)))
            else:
                quantities.append(Quantity(*cell, q, (), math.nan, math.nan, math.nan, math.nan,
                                           paper.get(q, math.nan)))
        seed_out += sorted(rows, key=lambda r: (r["seed"] == "", int(r["seed"]) if r["seed"] != "" else 0))
        mine = sorted(k for k in evals if k[:2] == cell)
        if mine:
            curves[cell] = align_curves([np.array(evals[k]["env_steps"]) for k in mine],
                                        [np.array(evals[k][m.column]) for k in mine])
    cmd = command or (f"python -m common.report {names} --merge " + " ".join(map(str, sources))
                      + (f" --tasks {','.join(tasks)}" if tasks else "") + f" --out {out_dir}")
    merged = Merged(cmd, tuple(map(str, sources)), {c: tuple(v) for c, v in cells.items()}, tuple(machines),
                    tuple(commits))
    s = Summary(experiment, budget, "", tuple(rows_order), tuple(quantities), curves, (), (),
                tuple(_typed_seed_row(r) for r in seed_out),
                {k: {c: np.array(v) for c, v in evals[k].items()} for k in evals}, merged)
    return write_files(s, out_dir)


def main(argv: Sequence[str] | None = None, experiments: Mapping[str, Experiment] | None = None) -> int:
    """CLI entry point; returns 0, or 2 for a user error. ``experiments`` replaces entry-point discovery."""
    p = argparse.ArgumentParser(prog="python -m common.report", description=__doc__.split("\n\n")[0])
    p.add_argument("experiment", help="experiment name (python -m common.sweep --list shows them)")
    p.add_argument("--runs-root", default=DEFAULT_RUNS_ROOT, help="root of the run folders (default: runs)")
    p.add_argument("--budget", default=None, help="which budget's runs (default: the one found in meta.json)")
    p.add_argument("--out", default=None, help="output folder (default: papers/<paper>/results)")
    p.add_argument("--merge", nargs="+", metavar="FOLDER", default=None,
                   help="instead of reading runs, merge the committed tables in these folders (seeds of "
                        "one budget run in several sessions) into --out")
    p.add_argument("--tasks", default=None, help="with --merge: comma-separated, merge only these tasks' cells")
    args = p.parse_args(argv)
    try:
        exp = get_experiment(args.experiment, experiments)
        if args.merge:
            if args.out is None:
                raise ReportError("--merge needs --out (the folder the merged tables are written to)")
            files = merge_tables(exp, args.merge, args.out,
                                 tasks=[t for t in args.tasks.split(",") if t] if args.tasks else None)
        else:
            if args.tasks:
                raise ReportError("--tasks goes with --merge")
            files = write_report(exp, args.runs_root, args.out, args.budget)
    except (ReportError, SweepError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # --out names a file, or a folder that cannot be written
        where = f"{e.filename}: " if e.filename else ""
        print(f"error: cannot write the report: {where}{e.strerror or e}; --out must be a writable folder",
              file=sys.stderr)
        return 2
    print(f"wrote {files.markdown}, {files.csv}, {files.png}, {files.seeds_csv}, {files.curves_csv}")
    return 0


if __name__ == "__main__":
    # Run the imported module's main, not this __main__ copy: the experiments' modules import
    # common.report, and its classes (Experiment, Cell, ...) must be the ones isinstance checks see
    # and the ones pickled to the workers.
    from common.report import main as _main

    sys.exit(_main())
