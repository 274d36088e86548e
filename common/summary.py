"""Run folders read from disk and summarized per (task, method): the numbers a report shows."""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from common import runs
from common.grid import DEFAULT_RUNS_ROOT, Experiment
from common.metrics import (
    ReportError,
    align_curves,
    best_and_episodes_to_within,
    final_distance,
    final_performance,
    max_average_return,
    normalized_auc,
)
from common.stats import bootstrap_ci, sample_std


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


MERGE_HOW = {"recorded": "recorded",
             "recovered": "recovered from the source's summary (`recover_seeds`)",
             "kept": "not recorded; the source's summary of the cell kept as it is (a curve metric)",
             "curves": "recomputed from the source's recorded curves (a curve metric)"}
"""How a merged cell's per-seed values came (the merged markdown's last column)."""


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
    seeds run with different code defaults must not be averaged silently (a default may change between runs)."""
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


