"""The experiment grid model: named experiments as data, and their discovery through entry points.

An experiment is data: an :class:`Experiment` names a thesis table or figure, the chapter
function that runs one cell (``run_fn``), one :class:`Grid` of tasks x methods x seeds per
budget (``smoke``, ``local``, ``paper``), the paper's numbers and the :class:`Metric` that
:mod:`common.report` computes. Chapters publish their experiments through the Python entry
point group ``thesis_repro.experiments``; each entry point resolves to a
``dict[str, Experiment]`` (``common = "common.experiments:EXPERIMENTS"`` in pyproject.toml).

Every object here is immutable, hashable and picklable (a :class:`Cell` travels to the worker
processes and Ray tasks that run it). :mod:`common.sweep` runs the grids and re-exports these names.
"""

from __future__ import annotations

import dataclasses
import os
import re
from collections.abc import Iterable, Iterator, Mapping
from importlib import metadata as _md
from pathlib import Path
from types import MappingProxyType
from typing import Any

from common import runs
from common.config import seed_error

BUDGETS: tuple[str, ...] = ("smoke", "local", "paper")
"""The three budgets every experiment is sized for: seconds (CI), a local machine, the thesis's."""

ENTRY_POINT_GROUP = "thesis_repro.experiments"

METRICS: Mapping[str, tuple[str, ...]] = MappingProxyType({
    # Table 3.2: best test reward and the episodes needed to get within 5% of it.
    "best_and_episodes_to_within": ("best_return", "episodes_to_within"),
    # Table 4.2: maximum over the seed-averaged test-reward curve within a budget.
    "max_average_return": ("max_average_return",),
    # Fig. 5.2: the final distance to the goal.
    "final_distance": ("final_distance",),
})
"""Metric kinds :mod:`common.report` implements, each with the quantities it reports."""

DEFAULT_RUNS_ROOT = "runs"
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._+=-]*$")
_RUN_FN = re.compile(r"^[A-Za-z_][\w]*(\.[A-Za-z_][\w]*)*:[A-Za-z_][\w]*$")

Overrides = tuple[tuple[str, Any], ...]


class SweepError(Exception):
    """A user error (unknown experiment, budget, bad grid): the CLI prints it and exits 2."""


# ----------------------------------------------------------------------------- the model


class FrozenMap(Mapping):
    """An immutable, hashable, picklable mapping (``types.MappingProxyType`` is neither of the last two)."""

    __slots__ = ("_items",)

    def __init__(self, items: Mapping[Any, Any] | Iterable[tuple[Any, Any]] = ()):
        object.__setattr__(self, "_items", dict(items))

    def __getitem__(self, key: Any) -> Any:
        return self._items[key]

    def __iter__(self) -> Iterator[Any]:
        return iter(self._items)

    def __len__(self) -> int:
        return len(self._items)

    def __hash__(self) -> int:
        return hash(tuple(self._items.items()))

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Mapping) and dict(self._items) == dict(other)

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError("FrozenMap is immutable")

    def __reduce__(self) -> tuple:
        return (FrozenMap, (tuple(self._items.items()),))

    def __repr__(self) -> str:
        return f"FrozenMap({self._items!r})"


def freeze_overrides(overrides: Mapping[str, Any] | Iterable[tuple[str, Any]] | None) -> Overrides:
    """Overrides as a sorted tuple of ``(key, value)`` pairs (hashable, order-independent).

    Accepts a mapping or an iterable of pairs; lists inside values become tuples. A repeated
    key is an error (it would be ambiguous which value wins).
    """
    if overrides is None:
        return ()
    pairs = list(overrides.items()) if isinstance(overrides, Mapping) else list(overrides)
    out: dict[str, Any] = {}
    for pair in pairs:
        if not (isinstance(pair, tuple) and len(pair) == 2 and isinstance(pair[0], str)):
            raise SweepError(f"an override must be a (key: str, value) pair, got {pair!r}")
        key, value = pair
        if key in out:
            raise SweepError(f"override {key!r} is given twice ({out[key]!r} and {value!r})")
        out[key] = _freeze_value(value)
    return tuple(sorted(out.items()))


def _freeze_value(value: Any) -> Any:
    if isinstance(value, list | tuple):
        return tuple(_freeze_value(v) for v in value)
    if isinstance(value, Mapping):
        return freeze_overrides(value)
    try:
        hash(value)
    except TypeError as e:
        raise SweepError(f"override value {value!r} is not hashable") from e
    return value


def _check_name(kind: str, name: str) -> None:
    if not isinstance(name, str) or not _NAME.match(name):
        raise SweepError(f"{kind} name {name!r} must be non-empty and use only letters, digits and ._+=- "
                         "(it becomes a folder name)")


@dataclasses.dataclass(frozen=True)
class Cell:
    """One (task, method, seed) of an experiment, with the config overrides for that cell.

    ``overrides`` is a sorted tuple of ``(key, value)`` pairs: the grid's budget-wide overrides,
    then the task's, then the method's (later ones win). ``run_fn`` turns them into its config.
    """

    paper: str
    experiment: str
    task: str
    method: str
    seed: int
    overrides: Overrides = ()

    def __post_init__(self) -> None:
        for kind in ("paper", "experiment", "task", "method"):
            _check_name(kind, getattr(self, kind))
        if (why := seed_error(self.seed)) is not None:
            raise SweepError(why)
        object.__setattr__(self, "overrides", freeze_overrides(self.overrides))

    @property
    def overrides_dict(self) -> dict[str, Any]:
        """The overrides as a plain dict."""
        return dict(self.overrides)

    def run_dir(self, runs_root: str | os.PathLike = DEFAULT_RUNS_ROOT) -> Path:
        """``<runs_root>/<paper>/<experiment>/<task>/<method>/seed<k>``."""
        return runs.run_dir(runs_root, self.paper, self.experiment, self.task, self.method, self.seed)

    @property
    def label(self) -> str:
        """``paper/experiment/task/method/seed<k>`` for progress lines."""
        return f"{self.paper}/{self.experiment}/{self.task}/{self.method}/seed{self.seed}"


@dataclasses.dataclass(frozen=True)
class Grid:
    """The cells of one budget: ``tasks x methods x seeds`` minus ``exclude``, with overrides.

    ``overrides`` apply to every cell of this budget (e.g. ``{"loop.total_steps": 20_000}``);
    ``task_overrides`` / ``method_overrides`` map a task / method name to more overrides.
    Precedence: budget-wide < task < method. Mappings are accepted everywhere and stored as
    sorted ``(key, value)`` tuples, so a Grid is hashable and picklable.
    """

    tasks: tuple[str, ...]
    methods: tuple[str, ...]
    seeds: tuple[int, ...]
    overrides: Overrides = ()
    task_overrides: tuple[tuple[str, Overrides], ...] = ()
    method_overrides: tuple[tuple[str, Overrides], ...] = ()
    exclude: tuple[tuple[str, str], ...] = ()
    """(task, method) pairs that do not exist (e.g. an "N.A." entry of a table)."""

    def __post_init__(self) -> None:
        for f in ("tasks", "methods", "seeds"):
            v = tuple(getattr(self, f))
            if not v:
                raise SweepError(f"Grid.{f} is empty")
            if len(set(v)) != len(v):
                raise SweepError(f"Grid.{f} repeats a value: {v}")
            object.__setattr__(self, f, v)
        for t in self.tasks:
            _check_name("task", t)
        for m in self.methods:
            _check_name("method", m)
        object.__setattr__(self, "overrides", freeze_overrides(self.overrides))
        for f, known in (("task_overrides", self.tasks), ("method_overrides", self.methods)):
            raw = getattr(self, f)
            items = list(raw.items()) if isinstance(raw, Mapping) else list(raw)
            frozen = tuple((k, freeze_overrides(v)) for k, v in items)
            unknown = [k for k, _ in frozen if k not in known]
            if unknown:
                raise SweepError(f"Grid.{f} names {unknown}, which are not in the grid's {list(known)}")
            object.__setattr__(self, f, frozen)
        exclude = tuple(tuple(p) for p in self.exclude)
        for t, m in exclude:
            if t not in self.tasks or m not in self.methods:
                raise SweepError(f"Grid.exclude names ({t!r}, {m!r}), which is not a cell of the grid")
        object.__setattr__(self, "exclude", exclude)

    def cells(self, paper: str, experiment: str) -> list[Cell]:
        """All cells, task-major then method then seed."""
        task_ov, method_ov = dict(self.task_overrides), dict(self.method_overrides)
        out = []
        for t in self.tasks:
            for m in self.methods:
                if (t, m) in self.exclude:
                    continue
                merged = {**dict(self.overrides), **dict(task_ov.get(t, ())), **dict(method_ov.get(m, ()))}
                out += [Cell(paper, experiment, t, m, s, freeze_overrides(merged)) for s in self.seeds]
        return out


@dataclasses.dataclass(frozen=True)
class Metric:
    """What :mod:`common.report` computes from each cell's ``metrics.csv``.

    - ``kind``: one of :data:`METRICS` (``best_and_episodes_to_within`` = Table 3.2,
      ``max_average_return`` = Table 4.2, ``final_distance`` = Fig. 5.2).
    - ``column``: the metrics.csv column of the curve (``eval_return``, ``eval_final_distance``).
    - ``budget`` / ``budget_column``: keep only rows with ``budget_column <= budget``
      (Table 4.2: ``budget=10_000, budget_column="episodes"``); ``None`` keeps all.
    - ``within``: the fraction of Table 3.2's "within 5% of the best value".
    - ``source``: where the paper's numbers are, e.g. ``"Table 3.2"``.
    """

    kind: str
    column: str = "eval_return"
    budget: float | None = None
    budget_column: str = "env_steps"
    within: float = 0.05
    source: str = ""

    def __post_init__(self) -> None:
        if self.kind not in METRICS:
            raise SweepError(f"metric kind {self.kind!r} is not one of {list(METRICS)}")
        if self.budget is not None and not self.budget > 0:
            raise SweepError(f"metric budget must be > 0 or None, got {self.budget!r}")
        if not 0 <= self.within < 1:
            raise SweepError(f"metric within must be in [0, 1), got {self.within!r}")

    @property
    def quantities(self) -> tuple[str, ...]:
        """Names of the numbers this metric reports per (task, method)."""
        return METRICS[self.kind]


@dataclasses.dataclass(frozen=True)
class Experiment:
    """A thesis table or figure as a grid of cells per budget.

    - ``name``: unique across all entry points; also the ``<experiment>`` folder name.
    - ``paper``: the ``papers/<paper>`` folder name; the first folder level under the runs root.
    - ``run_fn``: ``"package.module:function"`` with signature
      ``run_fn(cell: Cell, budget: str, run_dir: pathlib.Path, resume: bool) -> None``; it writes
      the run folder (config, meta with ``budget``, metrics, status, checkpoints) and raises on failure.
    - ``grids``: budget name (a subset of :data:`BUDGETS`) -> :class:`Grid`.
    - ``paper_numbers``: ``{(task, method): {quantity: value}}`` from the thesis, quantities
      among ``metric.quantities``; cells the thesis reports but we do not run may appear.
    - ``methods``: the method table its cells look their method up in (``common.methods.Method`` by
      name; a chapter's ``METHODS`` or part of it): every grid's methods must be keys of it.
    """

    name: str
    paper: str
    run_fn: str
    grids: Mapping[str, Grid]
    metric: Metric
    description: str = ""
    paper_numbers: Mapping[tuple[str, str], Mapping[str, float]] = FrozenMap()
    methods: Mapping[str, Any] = FrozenMap()

    def __post_init__(self) -> None:
        _check_name("experiment", self.name)
        _check_name("paper", self.paper)
        if not isinstance(self.run_fn, str) or not _RUN_FN.match(self.run_fn):
            raise SweepError(f"experiment {self.name!r}: run_fn {self.run_fn!r} is not a "
                             "'package.module:function' string")
        grids = dict(self.grids)
        if not grids:
            raise SweepError(f"experiment {self.name!r} has no grids; give one per budget in {BUDGETS}")
        bad = [b for b in grids if b not in BUDGETS]
        if bad:
            raise SweepError(f"experiment {self.name!r}: budgets {bad} are not among {BUDGETS}")
        for b, g in grids.items():
            if not isinstance(g, Grid):
                raise SweepError(f"experiment {self.name!r}: grids[{b!r}] is a {type(g).__name__}, not a Grid")
        object.__setattr__(self, "grids", FrozenMap({b: grids[b] for b in BUDGETS if b in grids}))
        if self.methods:
            for b, g in self.grids.items():
                unknown = [m for m in g.methods if m not in self.methods]
                if unknown:
                    raise SweepError(f"experiment {self.name!r}: the {b} grid's methods {unknown} are not in its "
                                     f"method table; known: {sorted(self.methods)}")
        if not isinstance(self.metric, Metric):
            raise SweepError(f"experiment {self.name!r}: metric must be a Metric, got {self.metric!r}")
        numbers: dict[tuple[str, str], Mapping[str, float]] = {}
        for key, values in dict(self.paper_numbers).items():
            if not (isinstance(key, tuple) and len(key) == 2):
                raise SweepError(f"experiment {self.name!r}: paper_numbers key {key!r} is not (task, method)")
            unknown = set(values) - set(self.metric.quantities)
            if unknown:
                raise SweepError(f"experiment {self.name!r}: paper_numbers[{key!r}] has {sorted(unknown)}; "
                                 f"the metric {self.metric.kind!r} reports {list(self.metric.quantities)}")
            numbers[key] = FrozenMap({q: float(v) for q, v in values.items()})
        object.__setattr__(self, "paper_numbers", FrozenMap(numbers))

    def grid(self, budget: str) -> Grid:
        """The grid of ``budget``; a clear error if the budget is unknown or not defined here."""
        if budget not in BUDGETS:
            raise SweepError(f"unknown budget {budget!r}; budgets are {', '.join(BUDGETS)}")
        if budget not in self.grids:
            raise SweepError(f"experiment {self.name!r} defines no {budget!r} budget; "
                             f"it has {', '.join(self.grids)}")
        return self.grids[budget]

    def cells(self, budget: str) -> list[Cell]:
        """The cells of ``budget`` in a fixed order."""
        return self.grid(budget).cells(self.paper, self.name)


# ----------------------------------------------------------------------------- discovery


def discover_experiments(group: str = ENTRY_POINT_GROUP) -> dict[str, Experiment]:
    """Load every entry point of ``group`` and merge their ``dict[str, Experiment]``.

    Raises :class:`SweepError` if an entry point fails to load, is not a dict of Experiments,
    has a key that differs from its Experiment's name, or reuses a name another entry point
    already defines (the error names both entry points).
    """
    found: dict[str, Experiment] = {}
    source: dict[str, str] = {}
    for ep in sorted(_md.entry_points(group=group), key=lambda e: (e.name, e.value)):
        where = f"entry point {ep.name!r} ({ep.value}) of group {group!r}"
        try:
            obj = ep.load()
        except Exception as e:  # any import error is reported with its source
            raise SweepError(f"{where} failed to load: {type(e).__name__}: {e}") from e
        if not isinstance(obj, Mapping):
            raise SweepError(f"{where} is a {type(obj).__name__}, not a dict[str, Experiment]")
        for name, exp in obj.items():
            if not isinstance(exp, Experiment):
                raise SweepError(f"{where}: {name!r} is a {type(exp).__name__}, not an Experiment")
            if name != exp.name:
                raise SweepError(f"{where}: key {name!r} differs from the experiment's name {exp.name!r}")
            if name in found:
                raise SweepError(f"experiment {name!r} is defined twice: by {source[name]} and by {where}")
            found[name], source[name] = exp, where
    return found


def get_experiment(name: str, experiments: Mapping[str, Experiment] | None = None) -> Experiment:
    """The experiment called ``name`` (from ``experiments``, else the entry points).

    An unknown name raises :class:`SweepError` listing the known ones.
    """
    known = discover_experiments() if experiments is None else dict(experiments)
    if name not in known:
        listing = ", ".join(sorted(known)) if known else "none (no package registers the entry point group " \
            f"{ENTRY_POINT_GROUP!r}; is the project installed with `pip install -e .`?)"
        raise SweepError(f"unknown experiment {name!r}; known experiments: {listing}")
    return known[name]
