"""Named experiment grids and the sweep runner (DESIGN.md layout: ``common/sweep.py``).

An experiment is data: an :class:`Experiment` names a thesis table or figure, the chapter
function that runs one cell (``run_fn``), one :class:`Grid` of tasks x methods x seeds per
budget (``smoke``, ``local``, ``paper``), the paper's numbers and the :class:`Metric` that
:mod:`common.report` computes. Chapters publish their experiments through the Python entry
point group ``thesis_repro.experiments``; each entry point resolves to a
``dict[str, Experiment]`` (``common = "common.experiments:EXPERIMENTS"`` in pyproject.toml).

Running::

    python -m common.sweep <experiment> --budget local --workers 2
    python -m common.sweep <experiment> --budget paper --backend ray --address HOST:6379
    python -m common.sweep --list
    python -m common.sweep <experiment> --budget smoke --dry-run
    python -m common.sweep <experiment> --budget local --methods ddpg,her --tasks pusher2d --seeds 3,4

Every cell runs in ``<runs-root>/<paper>/<experiment>/<task>/<method>/seed<k>/``. A cell whose
``status.json`` says ``done`` is skipped; any other cell runs, with ``resume=True`` when its
folder already holds a run (a checkpoint to continue from, or the config.json of a run that died
before its first checkpoint; :func:`resume_flag`). A cell that raises is recorded (``status.json`` ``failed``
with the error, ``error.txt`` with the traceback) and the other cells go on; the exit status
is 1 when any cell ends other than ``done``, 2 for a user error (unknown experiment or budget).

Threads: each worker process (and each Ray task) gets ``XLA_FLAGS=--xla_cpu_multi_thread_eigen=false
intra_op_parallelism_threads=N`` and ``OMP/MKL/OPENBLAS_NUM_THREADS=N`` with
``N = max(1, cpu_count // workers)`` (1 per Ray task, which asks for one CPU), set before the
cell's code imports JAX, so that W workers do not oversubscribe the cores. The thread count is
part of what makes a resumed run bitwise equal to an uninterrupted one: resume with the same
``--workers`` on the same machine (``meta.json`` records the ``XLA_FLAGS`` a run saw).

States: ``done`` cells are skipped; ``running`` (killed), ``failed`` and ``diverged`` cells run
again, resumed from their newest checkpoint when they have one and started over in their folder
(same config) when they have none. A run folder that
``meta.json`` says was made for another budget stops the sweep before anything runs (budgets
share the folder layout; give each its own ``--runs-root``).

Each cell's stdout and stderr (file descriptors 1 and 2, so C-level output too) go to
``<run_dir>/sweep.log`` unless ``--show-output`` is given; the terminal shows only the sweep's
own progress lines.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import dataclasses
import datetime as _dt
import importlib
import importlib.util
import multiprocessing
import os
import re
import signal
import sys
import time
import traceback
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from concurrent.futures.process import BrokenProcessPool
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


# ----------------------------------------------------------------------------- data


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


# ----------------------------------------------------------------------------- one cell


@dataclasses.dataclass(frozen=True)
class CellJob:
    """What a worker needs to run one cell (picklable, no reference to the Experiment)."""

    cell: Cell
    budget: str
    run_fn: str
    run_dir: str
    resume: bool
    threads: int
    capture_output: bool
    sys_path: tuple[str, ...] = ()


@dataclasses.dataclass(frozen=True)
class CellOutcome:
    """How one cell ended: ``state`` is ``done``, ``failed`` or ``diverged``."""

    cell: Cell
    state: str
    message: str
    seconds: float
    resumed: bool


def thread_env(threads: int) -> dict[str, str]:
    """Environment that limits XLA (CPU) and BLAS/OpenMP to ``threads`` threads.

    ``--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=N`` asks XLA's CPU backend
    to run each op on at most N threads; it must be set before JAX creates its backend. Measured
    with jax 0.10.2 (``make bench`` investigation), these two flags no longer change XLA's thread
    use; pinning each worker to its own core would (about +14% total throughput with 2 workers on
    2 cores) and is not done yet. Existing ``XLA_FLAGS`` are kept (later flags win, ours go last).
    """
    n = str(max(1, int(threads)))
    base = os.environ.get("XLA_FLAGS", "")
    kept = " ".join(f for f in base.split() if not f.startswith(("--xla_cpu_multi_thread_eigen",
                                                                 "intra_op_parallelism_threads")))
    xla = f"{kept} --xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads={n}".strip()
    return {"XLA_FLAGS": xla, "OMP_NUM_THREADS": n, "MKL_NUM_THREADS": n, "OPENBLAS_NUM_THREADS": n}


def has_checkpoint(run_dir: str | os.PathLike) -> bool:
    """Whether ``run_dir/checkpoints`` holds at least one checkpoint manifest."""
    return bool(runs.list_checkpoints(Path(run_dir) / "checkpoints"))


def resume_flag(run_dir: str | os.PathLike) -> bool:
    """The ``resume`` a cell's ``run_fn`` gets: True where the folder already holds a run (config.json), so
    that a run killed or failed before its first checkpoint starts over in place instead of being refused
    (``common.lifecycle.open_run`` still checks the config is the same, and a run with a checkpoint continues)."""
    return has_checkpoint(run_dir) or (Path(run_dir) / "config.json").exists()


def resolve_run_fn(spec: str) -> Callable[..., Any]:
    """Import ``"package.module:function"`` and return the function."""
    module, _, attr = spec.partition(":")
    mod = importlib.import_module(module)
    try:
        fn = getattr(mod, attr)
    except AttributeError as e:
        raise SweepError(f"run_fn {spec!r}: module {module!r} has no attribute {attr!r}") from e
    if not callable(fn):
        raise SweepError(f"run_fn {spec!r} is not callable")
    return fn


def run_cell(job: CellJob) -> CellOutcome:
    """Run one cell in this process and record how it ended; never raises for a cell's error.

    Holds the run folder's lock for the whole cell (:func:`common.runs.hold`): a folder another
    process is writing is reported and left alone. The run function writes ``running`` once its
    config check passed. If ``run_fn`` raises, writes ``failed`` with ``"<Type>: <message>"`` and
    the traceback to ``error.txt``, except for a refusal (:class:`common.runs.RunError`: a config
    that differs, a damaged file), which leaves the folder as it was. If it returns, its own final
    status (``done`` or ``diverged``) is kept; a status still ``running`` (or absent) becomes
    ``done``, since ``run_fn`` raises on failure by contract.
    """
    os.environ.update(thread_env(job.threads))
    for p in job.sys_path:
        if p not in sys.path:
            sys.path.append(p)
    run_dir = Path(job.run_dir)
    try:
        runs.acquire(run_dir)
    except runs.RunError as e:
        return CellOutcome(job.cell, "failed", str(e), 0.0, job.resume)
    try:
        return _run_cell_locked(job, run_dir)
    finally:
        runs.release(run_dir)


def _run_cell_locked(job: CellJob, run_dir: Path) -> CellOutcome:
    t0 = time.monotonic()
    with _redirect_output(run_dir / "sweep.log" if job.capture_output else None):
        try:
            fn = resolve_run_fn(job.run_fn)
            fn(job.cell, job.budget, run_dir, job.resume)
        except runs.RunError as e:  # refused: the folder is left as it is
            print(f"error: {e}", file=sys.stderr, flush=True)
            return CellOutcome(job.cell, "failed", f"{type(e).__name__}: {e}", time.monotonic() - t0, job.resume)
        except (Exception, SystemExit) as e:  # noqa: BLE001 - a cell's error must never stop the sweep
            message = _record_failure(run_dir, job.cell, e)
            return CellOutcome(job.cell, "failed", message, time.monotonic() - t0, job.resume)
        except KeyboardInterrupt as e:  # recorded, then the sweep stops
            _record_failure(run_dir, job.cell, e)
            raise
    status = runs.read_status(run_dir) or {}
    state = status.get("state")
    if state not in ("done", "diverged", "failed"):
        runs.write_status(run_dir, "done", "run_fn returned")
        state, status = "done", {"message": "run_fn returned"}
    return CellOutcome(job.cell, state, str(status.get("message", "")), time.monotonic() - t0, job.resume)


def _record_failure(run_dir: Path, cell: Cell, e: BaseException) -> str:
    """Write ``error.txt`` (message and traceback) and ``status.json`` ``failed``; return the message."""
    tb = traceback.format_exc()
    print(tb, file=sys.stderr, flush=True)
    message = f"{type(e).__name__}: {e}"
    runs.atomic_write_text(run_dir / "error.txt", f"{cell.label}\n{message}\n\n{tb}")
    runs.write_status(run_dir, "failed", message)
    return message


class _redirect_output:
    """Send file descriptors 1 and 2 to ``path`` (appending) for the duration; ``None`` = no-op."""

    def __init__(self, path: Path | None):
        self.path = path

    def __enter__(self) -> None:
        if self.path is None:
            return
        sys.stdout.flush()
        sys.stderr.flush()
        self.saved = (os.dup(1), os.dup(2))
        self.file = open(self.path, "a", encoding="utf-8")  # closed in __exit__
        stamp = _dt.datetime.now().isoformat(timespec="seconds")
        self.file.write(f"\n==== {stamp} common.sweep cell start (pid {os.getpid()}) ====\n")
        self.file.flush()
        os.dup2(self.file.fileno(), 1)
        os.dup2(self.file.fileno(), 2)

    def __exit__(self, *exc: object) -> None:
        if self.path is None:
            return
        sys.stdout.flush()
        sys.stderr.flush()
        os.dup2(self.saved[0], 1)
        os.dup2(self.saved[1], 2)
        for fd in self.saved:
            os.close(fd)
        self.file.close()


def _init_worker(threads: int, parent: int | None = None) -> None:
    """ProcessPoolExecutor initializer: die with the sweep, thread limits before any cell imports JAX."""
    if parent is not None:
        die_with_parent(parent)
    os.environ.update(thread_env(threads))


def die_with_parent(parent: int) -> None:
    """Have the kernel send this process SIGKILL when ``parent`` (the sweep) dies, however it dies.

    Linux's ``prctl(PR_SET_PDEATHSIG)``; where it is missing (not Linux) the worker keeps running
    and the run-folder lock still stops it racing a rerun. A parent already gone exits at once.
    """
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):
        return
    if os.getppid() != parent:  # the sweep died before the signal was armed
        os._exit(1)


# ----------------------------------------------------------------------------- the sweep


@dataclasses.dataclass
class SweepResult:
    """What a sweep did: cells skipped as already done, and the outcome of each cell it ran."""

    skipped: list[Cell]
    outcomes: list[CellOutcome]

    @property
    def failed(self) -> list[CellOutcome]:
        """Outcomes other than ``done``."""
        return [o for o in self.outcomes if o.state != "done"]

    @property
    def exit_code(self) -> int:
        """0 if every cell ran ended ``done``, else 1."""
        return 1 if self.failed else 0


def plan(experiment: Experiment, budget: str, runs_root: str | os.PathLike) -> list[tuple[Cell, str]]:
    """Each cell of ``budget`` with its state on disk: ``done``, ``resume``, or ``new``.

    Raises :class:`SweepError` if a cell's folder holds a run made for another budget
    (``meta.json`` ``budget``), since both budgets share the folder layout.
    """
    out, clashes = [], []
    for cell in experiment.cells(budget):
        d = cell.run_dir(runs_root)
        meta_path = d / "meta.json"
        if meta_path.exists():
            try:
                other = runs.read_json(meta_path).get("budget")
            except (OSError, ValueError, AttributeError):
                other = None
            if other is not None and other != budget:
                clashes.append(f"{d} ({other})")
        try:
            status = runs.read_status(d) if d.exists() else None
        except runs.RunFileError:  # damaged: the cell's own run reports it (and leaves the folder alone)
            status = None
        if status is not None and status.get("state") == "done":
            out.append((cell, "done"))
        else:
            out.append((cell, "resume" if has_checkpoint(d) else "new"))
    if clashes:
        shown = "\n  ".join(clashes[:5]) + ("\n  ..." if len(clashes) > 5 else "")
        raise SweepError(f"{len(clashes)} run folders under {runs_root} hold runs of another budget than "
                         f"{budget!r}:\n  {shown}\nuse another --runs-root (e.g. runs/{budget}) or move them away")
    return out


def select(cells: list[tuple[Cell, str]], methods: Sequence[str] | None = None,
           tasks: Sequence[str] | None = None, seeds: Sequence[int] | None = None) -> list[tuple[Cell, str]]:
    """The cells whose method is in ``methods``, task in ``tasks`` and seed in ``seeds`` (``None``: all); a name
    or seed the grid does not have is a :class:`SweepError` listing the grid's."""
    for what, names, have in (("method", methods, {c.method for c, _ in cells}),
                              ("task", tasks, {c.task for c, _ in cells}),
                              ("seed", seeds, {c.seed for c, _ in cells})):
        unknown = sorted(set(names or ()) - have)
        if unknown:
            raise SweepError(f"unknown {what}(s) {unknown} for this grid; known: {sorted(have)}")
    return [(c, s) for c, s in cells if (methods is None or c.method in methods) and (tasks is None or c.task in tasks)
            and (seeds is None or c.seed in seeds)]


def run_sweep(experiment: Experiment, budget: str, *, runs_root: str | os.PathLike = DEFAULT_RUNS_ROOT,
              workers: int | None = None, backend: str = "process", address: str | None = None,
              capture_output: bool = True, log: Callable[[str], None] | None = None,
              methods: Sequence[str] | None = None, tasks: Sequence[str] | None = None,
              seeds: Sequence[int] | None = None) -> SweepResult:
    """Run the unfinished cells of ``experiment`` at ``budget`` and return what happened.

    ``workers``: parallel processes (process backend; default ``os.cpu_count()``) or the most
    Ray tasks in flight (ray backend; default: all at once, Ray schedules them by CPU).
    ``methods`` / ``tasks`` / ``seeds``: run only those cells of the grid (:func:`select`).
    """
    log = log or (lambda s: print(s, flush=True))
    if backend not in ("process", "ray"):
        raise SweepError(f"unknown backend {backend!r}; use process or ray")
    if workers is not None and workers < 1:
        raise SweepError(f"--workers must be >= 1, got {workers}")
    module = experiment.run_fn.partition(":")[0]
    try:
        found = importlib.util.find_spec(module) is not None
    except ImportError:
        found = False
    if not found:
        raise SweepError(f"experiment {experiment.name!r}: run_fn module {module!r} cannot be found")
    if backend == "ray":
        if importlib.util.find_spec("ray") is None:
            raise SweepError("the ray backend needs Ray, an optional extra: pip install ray==2.60.0 "
                             "(the pin in requirements/test.txt)")
        if address:
            _check_reachable(address)
    runs_root = Path(runs_root).resolve()
    cells = select(plan(experiment, budget, runs_root), methods, tasks, seeds)
    skipped = [c for c, s in cells if s == "done"]
    todo = [(c, s) for c, s in cells if s != "done"]
    n_resume = sum(s == "resume" for _, s in todo)
    log(f"sweep {experiment.name} (budget {budget}, {backend} backend): {len(cells)} cells, "
        f"{len(skipped)} already done (skipped), {len(todo)} to run ({n_resume} resumed) under {runs_root}")
    if not todo:
        return SweepResult(skipped, [])
    if backend == "process":
        # threads follow the requested workers, not the cells left, so that a resumed cell gets
        # the thread count it started with (bitwise-equal resume needs it)
        requested = workers or os.cpu_count() or 1
        n_workers, threads = min(requested, len(todo)), max(1, (os.cpu_count() or 1) // requested)
    else:
        n_workers, threads = workers or len(todo), 1
    jobs = [CellJob(c, budget, experiment.run_fn, str(c.run_dir(runs_root)), resume_flag(c.run_dir(runs_root)), threads,
                    capture_output, tuple(sys.path)) for c, s in todo]
    progress = _Progress(len(jobs), n_workers, log)
    if backend == "process":
        outcomes = _run_processes(jobs, n_workers, progress)
    else:
        outcomes = _run_ray(jobs, n_workers, address, progress)
    return SweepResult(skipped, outcomes)


class _Progress:
    def __init__(self, total: int, workers: int, log: Callable[[str], None]):
        self.total, self.workers, self.log = total, workers, log
        self.done = self.failed = 0
        self.seconds: list[float] = []

    def report(self, o: CellOutcome) -> None:
        if o.state == "done":
            self.done += 1
        else:
            self.failed += 1
        self.seconds.append(o.seconds)
        remaining = self.total - self.done - self.failed
        eta = ""
        if remaining:
            left = sum(self.seconds) / len(self.seconds) * remaining / max(1, min(self.workers, remaining))
            eta = f", eta {_hms(left)}"
        detail = "" if o.state == "done" else f": {o.message}"
        self.log(f"[{time.strftime('%H:%M:%S')}] {o.state:<8} {o.cell.label} in {_hms(o.seconds)}{detail} "
                 f"| done {self.done}, failed {self.failed}, remaining {remaining}{eta}")


def _hms(s: float) -> str:
    s = round(s)
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60}:{s % 60:02d}"


def _crashed(job: CellJob, why: str) -> CellOutcome:
    message = f"the worker process died: {why}"
    runs.atomic_write_text(Path(job.run_dir) / "error.txt", f"{job.cell.label}\n{message}\n")
    runs.write_status(job.run_dir, "failed", message)
    return CellOutcome(job.cell, "failed", message, 0.0, job.resume)


def _run_processes(jobs: Sequence[CellJob], workers: int, progress: _Progress) -> list[CellOutcome]:
    """Run ``jobs`` on a spawn-started ProcessPoolExecutor.

    If a worker process dies (killed for memory, a crash in C code), the pool breaks and every
    cell in flight with it. The cells that had started (their lock file still names the dead worker) are then run
    again one at a time, each alone in a fresh pool, so that the cell that kills its worker is
    found and recorded ``failed`` while the others finish; the cells that had not started go
    back to a fresh parallel pool.
    """
    outcomes: list[CellOutcome] = []
    pending = list(jobs)
    while pending:
        broken = _pool_pass(pending, workers, outcomes, progress)
        # a cell whose worker died inside it left its lock file naming that worker (a clean end empties it)
        started = [j for j in broken if runs.lock_holder(j.run_dir) is not None]
        pending = [j for j in broken if j not in started]
        if broken:
            progress.log(f"a worker process died; running the {len(started)} cell(s) it took down one at a time, "
                         f"then {len(pending)} more in parallel")
        for job in started:
            for lost in _pool_pass([dataclasses.replace(job, resume=resume_flag(job.run_dir))], 1,
                                   outcomes, progress):
                o = _crashed(lost, "this cell ran alone in it (killed for memory? a crash in C code?)")
                outcomes.append(o)
                progress.report(o)
    return outcomes


def _pool_pass(jobs: Sequence[CellJob], workers: int, outcomes: list[CellOutcome],
               progress: _Progress) -> list[CellJob]:
    """Run ``jobs`` on one pool, appending outcomes; return the jobs lost when the pool broke."""
    ctx = multiprocessing.get_context("spawn")
    broken: list[CellJob] = []
    pool = cf.ProcessPoolExecutor(min(workers, len(jobs)), mp_context=ctx, initializer=_init_worker,
                                  initargs=(jobs[0].threads, os.getpid()))
    try:
        futures = {pool.submit(run_cell, j): j for j in jobs}
        for fut in cf.as_completed(futures):
            job = futures[fut]
            try:
                o = fut.result()
            except BrokenProcessPool:
                broken.append(job)
                continue
            except Exception as e:  # noqa: BLE001 - e.g. an outcome that failed to unpickle
                o = _crashed(job, f"{type(e).__name__}: {e}")
            outcomes.append(o)
            progress.report(o)
    except KeyboardInterrupt:
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
    return broken


def _check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """For a ``host:port`` (or ``ray://host:port``) address, fail fast if nothing listens there.

    ``ray.init`` itself keeps retrying an unreachable address for minutes.
    """
    import socket

    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not port.isdigit() or not host:
        return  # "auto", "local" and the like: left to Ray
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s).close()
    except OSError as e:
        raise SweepError(f"no Ray cluster reachable at {address!r} ({e}); start one with `ray start --head` "
                         "and pass the address it prints, or leave out --address for a local instance") from e


LOOPBACK = "127.0.0.1"  # the address every local Ray instance the project starts binds to


def init_ray(address: str | None, num_cpus: int, log: Callable[[str], None] = print) -> bool:
    """Connect to the Ray cluster at ``address`` (or ``RAY_ADDRESS``), or start a local instance with ``num_cpus`` CPUs
    bound to the loopback address (:data:`LOOPBACK`: nothing it serves is reachable from another machine), unless
    Ray is initialized already; returns whether this call started it (then the caller shuts it down).
    Errors are one :class:`SweepError` line naming where it tried."""
    address = address or os.environ.get("RAY_ADDRESS") or None  # (Ray's own variable for a cluster to join)
    # Ray gives a node on Linux the machine's network address, even when asked for 127.0.0.1; with this switch off
    # (read when ray is imported) it takes the loopback address, as it does on macOS and Windows. A local instance
    # whose node address is not the loopback one after all (ray imported before this was set) is refused below.
    os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    try:
        import ray
    except ImportError as e:
        raise SweepError(f"Ray is needed (pip install ray==2.60.0); import failed: {e}") from e
    if ray.is_initialized():
        return False
    if address:
        _check_reachable(address)
    # A local instance gets a second try: Ray waits a fixed 30 s for its raylet, which a loaded
    # machine can miss ("The current node timed out during startup"); a cluster address does not.
    for attempt in range(1 if address else 2):
        try:
            if address:
                ray.init(address=address)
            else:
                ray.init(num_cpus=num_cpus, include_dashboard=False, _node_ip_address=LOOPBACK)
                bound = ray.util.get_node_ip_address()
                if bound != LOOPBACK:
                    ray.shutdown()
                    raise SweepError(f"the local Ray instance bound to {bound}, not {LOOPBACK}: ray was imported before "
                                     "common.sweep.init_ray; set RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0 before importing it")
            return True
        except SweepError:
            raise
        except Exception as e:  # connection errors come in many types
            ray.shutdown()
            if address or attempt == 1:
                where = f"the Ray cluster at {address!r}" if address else "a local Ray instance"
                raise SweepError(f"could not start or reach {where}: {type(e).__name__}: {e}") from e
            log(f"local Ray instance did not start ({type(e).__name__}: {e}); trying once more")
    return True


def _ray_entry(job: CellJob) -> CellOutcome:
    return run_cell(job)


def _run_ray(jobs: Sequence[CellJob], max_in_flight: int, address: str | None,
             progress: _Progress) -> list[CellOutcome]:
    """Run ``jobs`` as Ray tasks (one CPU each) on the cluster at ``address`` or a local instance.

    The cluster's nodes must see this checkout and the runs root at the same paths (e.g. a
    shared filesystem): tasks import ``run_fn`` and write run folders by absolute path.
    A task whose worker dies is retried once by Ray, then recorded ``failed``.
    """
    started_here = init_ray(address, max(1, min(max_in_flight, os.cpu_count() or 1)), progress.log)
    import ray

    try:
        remote = ray.remote(num_cpus=1, max_retries=1)(_ray_entry)
        outcomes: list[CellOutcome] = []
        queue = list(jobs)
        in_flight: dict[Any, CellJob] = {}
        while queue or in_flight:
            while queue and len(in_flight) < max_in_flight:
                job = queue.pop(0)
                in_flight[remote.remote(job)] = job
            ready, _ = ray.wait(list(in_flight), num_returns=1)
            for ref in ready:
                job = in_flight.pop(ref)
                try:
                    o = ray.get(ref)
                except Exception as e:  # noqa: BLE001 - WorkerCrashedError, RayTaskError, ...
                    o = _crashed(job, f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}")
                outcomes.append(o)
                progress.report(o)
        return outcomes
    finally:
        if started_here:
            ray.shutdown()


# ----------------------------------------------------------------------------- CLI


def _describe(exp: Experiment) -> str:
    budgets = ", ".join(f"{b}: {len(exp.cells(b))} cells" for b in exp.grids)
    return f"{exp.name:<28} {exp.paper:<14} {exp.metric.source or exp.metric.kind:<12} {budgets}" + (
        f"\n{'':<29}{exp.description}" if exp.description else "")


def main(argv: Sequence[str] | None = None, experiments: Mapping[str, Experiment] | None = None) -> int:
    """CLI entry point; returns the exit status (0 ok, 1 a cell did not end done, 2 user error).

    ``experiments`` replaces entry-point discovery (tests define grids in the test file).
    """
    p = argparse.ArgumentParser(prog="python -m common.sweep", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("experiment", nargs="?", help="experiment name (see --list)")
    p.add_argument("--budget", choices=BUDGETS, default=None, help="which grid to run (required unless --list)")
    p.add_argument("--workers", type=int, default=None,
                   help="parallel worker processes (default: CPU count) or, with ray, most tasks in flight")
    p.add_argument("--runs-root", default=DEFAULT_RUNS_ROOT, help="root of the run folders (default: runs)")
    p.add_argument("--backend", choices=("process", "ray"), default="process")
    p.add_argument("--address", default=None, help="Ray cluster address (ray backend; default: a local instance)")
    p.add_argument("--list", action="store_true", help="list the known experiments and exit")
    p.add_argument("--dry-run", action="store_true", help="print each cell's state and what would run; run nothing")
    p.add_argument("--show-output", action="store_true", help="let cells print to the terminal, not sweep.log")
    p.add_argument("--methods", default=None, help="comma-separated: run only these methods of the grid")
    p.add_argument("--tasks", default=None, help="comma-separated: run only these tasks of the grid")
    p.add_argument("--seeds", default=None, help="comma-separated: run only these seeds of the grid (e.g. to add seeds)")
    args = p.parse_args(argv)
    only = {k: (v.split(",") if v else None) for k, v in (("methods", args.methods), ("tasks", args.tasks))}
    if args.seeds:
        try:
            only["seeds"] = [int(x) for x in args.seeds.split(",")]
        except ValueError:
            p.error(f"--seeds {args.seeds!r}: comma-separated whole numbers, e.g. 3,4")
    try:
        known = discover_experiments() if experiments is None else dict(experiments)
        if args.list:
            print("\n".join(_describe(e) for _, e in sorted(known.items())) or "no experiments registered")
            return 0
        if not args.experiment:
            raise SweepError("give an experiment name, or --list to see them")
        exp = get_experiment(args.experiment, known)
        if args.budget is None:
            raise SweepError(f"give --budget, one of {', '.join(exp.grids)}")
        if args.address and args.backend != "ray":
            raise SweepError("--address is for --backend ray")
        if args.dry_run:
            cells = select(plan(exp, args.budget, args.runs_root), **only)
            for cell, state in cells:
                print(f"{state:<7} {cell.run_dir(args.runs_root)}  {cell.overrides_dict or ''}")
            todo = sum(s != "done" for _, s in cells)
            print(f"{len(cells)} cells: {len(cells) - todo} done, {todo} would run")
            return 0
        result = run_sweep(exp, args.budget, runs_root=args.runs_root, workers=args.workers,
                           backend=args.backend, address=args.address, capture_output=not args.show_output, **only)
    except SweepError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted; run the same command again to resume the unfinished cells", file=sys.stderr)
        return 130
    n_done = sum(o.state == "done" for o in result.outcomes)
    print(f"summary: {len(result.skipped)} skipped (already done), {n_done} done, "
          f"{len(result.failed)} not done, of {len(result.skipped) + len(result.outcomes)} cells")
    for o in result.failed:
        print(f"  {o.state}: {o.cell.label}: {o.message} (see {o.cell.run_dir(Path(args.runs_root))}/error.txt)"
              if o.state == "failed" else f"  {o.state}: {o.cell.label}: {o.message}")
    return result.exit_code


if __name__ == "__main__":
    # Run the imported module's main, not this __main__ copy: the experiments' modules import
    # common.sweep, and its classes (Experiment, Cell, ...) must be the ones isinstance checks see
    # and the ones pickled to the workers.
    from common.sweep import main as _main

    sys.exit(_main())
