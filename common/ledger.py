"""The claims ledger's schema: a chapter's ``claims.toml`` read into :class:`Ledger` and checked.

A ``[[claim]]`` table states a direction on a metric of an experiment (see :mod:`common.claims` for
the directions and verdicts); a ``[[check]]`` table names the tests that check a claim instead of
runs; an ``[[aggregate]]`` table asks for across-task aggregates of one experiment. :func:`load_ledger`
rejects unknown keys, metrics and directions with a :class:`ClaimsError` that names the key.
"""

from __future__ import annotations

import dataclasses
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
VERDICTS = ("consistent", "inconsistent", "undecided", "not run")
DIRECTIONS = ("better", "not_worse", "ratio_at_least", "ratio_at_most", "at_least", "at_most", "within",
              "p_improvement")
TWO_METHODS = ("better", "not_worse", "ratio_at_least", "ratio_at_most", "p_improvement")

class ClaimsError(Exception):
    """A malformed ledger (unknown key, metric, direction) or a missing marker: the CLI prints it and exits 2."""


@dataclasses.dataclass(frozen=True)
class MetricInfo:
    """A metric a claim may name."""

    text: str
    higher_is_better: bool | None
    """None: from the experiment's metric column (:data:`COLUMN_HIGHER`)."""
    report: bool = True
    """A column of common.report's per-seed CSV (and, for the thesis's measures, of its summary)."""


METRICS: Mapping[str, MetricInfo] = {
    "best_return": MetricInfo("best test reward", True),
    "episodes_to_within": MetricInfo("episodes to within 5% of the best", False),
    "max_average_return": MetricInfo("max of the seed-averaged test reward", True),
    "final_distance": MetricInfo("final distance to the goal", False),
    "final": MetricInfo("final performance (mean of the last 10% of evaluations)", None),
    "auc": MetricInfo("area under the evaluation curve / its length", None),
    "episodes_to_threshold": MetricInfo("episodes to a fraction of the baseline's improvement", False, report=False),
    "steps_to_threshold": MetricInfo("env steps to the claim's threshold", False),
    "mean_return": MetricInfo("mean test return over part of the run", True, report=False),
    "bound_ratio": MetricInfo("gap / bound, worst instance", False, report=False),
}
COLUMN_HIGHER = {"eval_return": True, "eval_final_distance": False}
SUMMARY_QUANTITIES = ("best_return", "episodes_to_within", "max_average_return", "final_distance")
"""The per-seed measures common.report's summary CSV holds (as mean, std, percentile bounds)."""
RECOVERABLE = ("best_return", "episodes_to_within", "final_distance")
"""Summary quantities whose percentile interval is over per-seed values (Table 4.2's is over the max of a mean curve)."""


@dataclasses.dataclass(frozen=True)
class Source:
    """A committed table other than common.report's, and how to read a method's values from it."""

    kind: str  # seed_lists | summary_text | exact
    file: str
    where: tuple[tuple[str, str], ...] = ()
    task_column: str = "task"
    method_column: str = "method"
    column: str = ""
    base: str = ""
    base_column: str = ""
    methods: tuple[tuple[str, str], ...] = ()
    count_column: str = ""


@dataclasses.dataclass(frozen=True)
class Claim:
    """One claim of a chapter (a ``[[claim]]`` table of its claims.toml)."""

    id: str
    section: str
    thesis: str
    experiment: str
    tasks: tuple[str, ...]
    metric: str
    direction: str
    a: str
    b: str = ""
    budget: str = "local"
    bound: float | None = None
    range: tuple[float, float] | None = None
    margin: float = 0.0
    before: str = ""
    note: str = ""
    command: str = ""
    source: Source | None = None
    censored_at: tuple[tuple[str, float], ...] = ()
    threshold: float | None = None
    """For ``steps_to_threshold``: the value of the experiment's metric column to reach."""
    unmeasured: str = ""
    """Why no committed result can measure this part of the thesis's claim: the row is reported
    ``not run`` with this reason (``metric``, ``direction`` and ``a`` may then be left out)."""

    @property
    def is_exact(self) -> bool:
        """A computed, non-random quantity (an ``exact`` source): decided by computation, not by runs."""
        return self.source is not None and self.source.kind == "exact"


@dataclasses.dataclass(frozen=True)
class Check:
    """A claim checked by tests rather than by runs (a ``[[check]]`` table)."""

    id: str
    section: str
    thesis: str
    tests: tuple[str, ...]
    before: str = ""


@dataclasses.dataclass(frozen=True)
class Aggregate:
    """Across-task aggregates of one experiment's metric (an ``[[aggregate]]`` table)."""

    experiment: str
    metric: str
    methods: tuple[str, ...]
    tasks: tuple[str, ...]
    low: tuple[float, ...]
    high: tuple[float, ...]
    normalization: str
    budget: str = "local"
    profile: str = ""


@dataclasses.dataclass(frozen=True)
class Ledger:
    """One claims.toml."""

    path: Path
    paper: str
    chapter: str
    title: str
    claims_md: Path | None
    claims: tuple[Claim, ...]
    checks: tuple[Check, ...]
    aggregates: tuple[Aggregate, ...]

    @property
    def results(self) -> Path:
        """The folder of the committed result CSVs."""
        return self.path.parent / "results"


def _take(table: Mapping[str, Any], cls: type, where: str, convert: Mapping[str, Any] | None = None) -> Any:
    fields = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(table) - fields)
    if unknown:
        raise ClaimsError(f"{where}: unknown key(s) {unknown}; known: {sorted(fields)}")
    kw = dict(table)
    for k, fn in (convert or {}).items():
        if k in kw:
            kw[k] = fn(kw[k])
    try:
        return cls(**kw)
    except TypeError as e:
        raise ClaimsError(f"{where}: {e}") from None


def _source(d: Mapping[str, Any]) -> Source:
    return _take(d, Source, "source", {"where": lambda w: tuple(sorted((k, str(v)) for k, v in w.items())),
                                       "methods": lambda m: tuple(sorted((k, str(v)) for k, v in m.items()))})


def load_ledger(path: str | Path) -> Ledger:
    """Read and check one claims.toml."""
    path = Path(path).resolve()
    with open(path, "rb") as f:
        data = tomllib.load(f)
    top = {"paper", "chapter", "title", "claims_md", "claim", "check", "aggregate"}
    unknown = sorted(set(data) - top)
    if unknown:
        raise ClaimsError(f"{path}: unknown top-level key(s) {unknown}")
    claims = tuple(_take(_unmeasured_defaults(c), Claim, f"{path} claim {c.get('id', '?')}", {
        "tasks": tuple, "range": lambda r: (float(r[0]), float(r[1])), "source": _source,
        "censored_at": lambda d: tuple(sorted((k, float(v)) for k, v in d.items()))}) for c in data.get("claim", ()))
    checks = tuple(_take(c, Check, f"{path} check {c.get('id', '?')}", {"tests": tuple}) for c in data.get("check", ()))
    aggs = tuple(_take(a, Aggregate, f"{path} aggregate", {"methods": tuple, "tasks": tuple, "low": tuple, "high": tuple})
                 for a in data.get("aggregate", ()))
    md = data.get("claims_md")
    ledger = Ledger(path, data.get("paper", ""), str(data.get("chapter", "")), data.get("title", ""),
                    path.parent / md if md else None, claims, checks, aggs)
    _validate(ledger)
    return ledger


def _unmeasured_defaults(table: Mapping[str, Any]) -> dict[str, Any]:
    """An ``unmeasured`` claim needs no metric, direction or method: fill them with empty strings."""
    if not table.get("unmeasured"):
        return dict(table)
    return {"metric": "", "direction": "", "a": "", **table}


def _validate(ledger: Ledger) -> None:
    ids = [c.id for c in ledger.claims] + [c.id for c in ledger.checks]
    dup = sorted({i for i in ids if ids.count(i) > 1})
    if dup:
        raise ClaimsError(f"{ledger.path}: repeated claim id(s) {dup}")
    for c in ledger.claims:
        where = f"{ledger.path} claim {c.id}"
        if c.unmeasured:
            if c.source is not None or c.metric or c.direction:
                raise ClaimsError(f"{where}: an unmeasured claim names no metric, direction or source")
            if not c.tasks:
                raise ClaimsError(f"{where}: give the task the unmeasured part is about")
            continue
        if c.metric not in METRICS:
            raise ClaimsError(f"{where}: metric {c.metric!r} is not one of {list(METRICS)}")
        if c.direction not in DIRECTIONS:
            raise ClaimsError(f"{where}: direction {c.direction!r} is not one of {list(DIRECTIONS)}")
        if c.direction in TWO_METHODS and not c.b:
            raise ClaimsError(f"{where}: direction {c.direction!r} compares two methods; give b")
        if c.direction in ("ratio_at_least", "ratio_at_most", "at_least", "at_most") and c.bound is None:
            raise ClaimsError(f"{where}: direction {c.direction!r} needs bound")
        if c.direction == "within" and c.range is None:
            raise ClaimsError(f"{where}: direction 'within' needs range = [low, high]")
        if not c.tasks or (c.direction != "p_improvement" and len(c.tasks) != 1 and not c.is_exact):
            raise ClaimsError(f"{where}: give one task (several only for p_improvement and exact sources)")
        if METRICS[c.metric].report and c.source is not None:
            raise ClaimsError(f"{where}: metric {c.metric!r} is common.report's; a source table names its own metric")
        if not METRICS[c.metric].report and c.source is None:
            raise ClaimsError(f"{where}: metric {c.metric!r} is read from a source table; give source")
        if c.source is not None and not c.command:
            raise ClaimsError(f"{where}: a claim with a source table gives the command that writes it")
        if (c.metric == "steps_to_threshold") != (c.threshold is not None):
            raise ClaimsError(f"{where}: threshold goes with metric 'steps_to_threshold' (and only with it)")


def ledger_paths(root: Path = ROOT) -> list[Path]:
    """``common/claims.toml`` then ``papers/*/claims.toml`` (sorted)."""
    return [p for p in [root / "common" / "claims.toml", *sorted((root / "papers").glob("*/claims.toml"))] if p.exists()]
