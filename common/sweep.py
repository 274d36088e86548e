"""Named experiment grids and the sweep runner: ``python -m common.sweep``.

This module plans a sweep (which cells of a grid are done, to resume or new), runs the unfinished
cells on a backend, reports progress and holds the CLI. The experiment model (:class:`Experiment`,
:class:`Grid`, :class:`Cell`, :class:`Metric`, entry-point discovery) is :mod:`common.grid`; running one
cell in a worker is :mod:`common.cells`; the worker processes and Ray are :mod:`common.backends`. Their
public names are importable from here too (``from common.sweep import Cell, Experiment``).

Running::

    python -m common.sweep <experiment> --budget local --workers 2
    python -m common.sweep <experiment> --budget paper --backend ray --address HOST:6379
    python -m common.sweep --list
    python -m common.sweep <experiment> --budget smoke --dry-run
    python -m common.sweep <experiment> --budget paper --plan --workers 8   # env steps, worker-hours; runs nothing
    python -m common.sweep <experiment> --budget local --methods ddpg,her --tasks pusher2d --seeds 3,4

Every cell runs in ``<runs-root>/<paper>/<experiment>/<task>/<method>/seed<k>/``. A cell whose
``status.json`` says ``done`` is skipped; any other cell runs, with ``resume=True`` when its
folder already holds a run (a checkpoint to continue from, or the config.json of a run that died
before its first checkpoint; :func:`resume_flag`), decided when the cell starts: a cell whose worker
was killed and that runs again (a retried Ray task) continues its first attempt. A cell that raises
is recorded (``status.json`` ``failed`` with the error, ``error.txt`` with the traceback) and the
other cells go on; the exit status is 1 when any cell ends other than ``done``, 2 for a user error
(unknown experiment or budget).

Threads: each worker process (and each Ray task) gets ``XLA_FLAGS=--xla_cpu_multi_thread_eigen=false
intra_op_parallelism_threads=N`` and ``OMP/MKL/OPENBLAS_NUM_THREADS=N`` with
``N = max(1, cpu_count // workers)`` (1 per Ray task, which asks for one CPU), set before the
cell's code imports JAX, so that W workers do not oversubscribe the cores. The thread count is
part of what makes a resumed run bitwise equal to an uninterrupted one: resume with the same
``--workers`` on the same machine (``meta.json`` records the ``XLA_FLAGS`` a run saw).

States: ``done`` cells are skipped; ``running`` (killed), ``failed`` and ``diverged`` cells run
again, resumed from their newest checkpoint when they have one and started over in their folder
(same config) when they have none. A run folder that ``meta.json`` says was made for another budget
stops the sweep before anything runs (budgets share the folder layout; give each its own ``--runs-root``).

Each cell's stdout and stderr (file descriptors 1 and 2, so C-level output too) go to
``<run_dir>/sweep.log`` unless ``--show-output`` is given; the terminal shows only the sweep's
own progress lines.

``--plan`` prints each cell's env steps (``loop.total_steps`` of its method's loop config as the cell resolves it),
its worker-hours at the rate measured for its (paper, task, method) in :data:`THROUGHPUT_CSV`, the totals and the
wall time on ``--workers`` workers (default: the CPU count); a cell with no measured rate says so and is left out
of the hours.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import os
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

from common import runs
from common.backends import LOOPBACK, check_reachable, init_ray, run_processes, run_ray
from common.cells import (
    CellJob,
    CellOutcome,
    die_with_parent,
    done_status,
    has_checkpoint,
    resolve_run_fn,
    resume_flag,
    run_cell,
    thread_env,
)
from common.cells import init_worker as _init_worker  # noqa: F401 - the pool initializer's name in older sweeps
from common.grid import (
    BUDGETS,
    DEFAULT_RUNS_ROOT,
    ENTRY_POINT_GROUP,
    METRICS,
    Cell,
    Experiment,
    FrozenMap,
    Grid,
    Metric,
    Overrides,
    SweepError,
    discover_experiments,
    freeze_overrides,
    get_experiment,
)
from common.text import hms

__all__ = [  # defined in common.grid, common.cells and common.backends; importable from here as before
    "BUDGETS", "DEFAULT_RUNS_ROOT", "ENTRY_POINT_GROUP", "LOOPBACK", "METRICS", "Cell", "CellJob", "CellOutcome",
    "Experiment", "FrozenMap", "Grid", "Metric", "Overrides", "SweepError", "SweepResult", "die_with_parent",
    "discover_experiments", "freeze_overrides", "get_experiment", "has_checkpoint", "init_ray", "main", "plan",
    "resolve_run_fn", "resume_flag", "run_cell", "run_sweep", "select", "thread_env",
]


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
    """Each cell of ``budget`` with its state on disk: ``done``, ``resume`` (a checkpoint), or ``new``.

    What a cell that is not done passes as ``resume`` is decided again when it starts
    (:func:`common.cells.run_cell`, from :func:`resume_flag`), so a cell run a second time continues
    what its first attempt left.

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
        out.append((cell, "done" if done_status(d) is not None else "resume" if has_checkpoint(d) else "new"))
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
            check_reachable(address)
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
    jobs = [CellJob(c, budget, experiment.run_fn, str(c.run_dir(runs_root)), threads, capture_output, tuple(sys.path))
            for c, _ in todo]
    progress = _Progress(len(jobs), n_workers, log)
    if backend == "process":
        outcomes = run_processes(jobs, n_workers, progress)
    else:
        outcomes = run_ray(jobs, n_workers, address, progress)
    return SweepResult(skipped, outcomes)


class _Progress:
    """The sweep's progress line after each cell: its state and time, the counts so far and an ETA (h:mm:ss)."""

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
            eta = f", eta {hms(left)}"
        detail = "" if o.state == "done" else f": {o.message}"
        self.log(f"[{time.strftime('%H:%M:%S')}] {o.state:<8} {o.cell.label} in {hms(o.seconds)}{detail} "
                 f"| done {self.done}, failed {self.failed}, remaining {remaining}{eta}")




# ----------------------------------------------------------------------------- compute plan

THROUGHPUT_CSV = Path(__file__).resolve().parent / "results" / "throughput.csv"
"""Measured env steps per second of one run, per (paper, task, method): ``paper,task,method,env_steps_per_s,runs,
sharing,machine,date,source``. A ``method`` may be a shell-style pattern (``tdm_tau*``) for a method family."""


def load_throughput(path: str | os.PathLike = THROUGHPUT_CSV) -> list[dict[str, str]]:
    """The rows of a throughput table (:data:`THROUGHPUT_CSV`); a missing or malformed one is a :class:`SweepError`."""
    import csv

    try:
        with open(path, newline="", encoding="utf-8") as f:
            rows = list(csv.DictReader(f))
    except OSError as e:
        raise SweepError(f"cannot read the throughput table {path}: {e.strerror or e}") from e
    need = {"paper", "task", "method", "env_steps_per_s"}
    for i, r in enumerate(rows, 2):
        if not need <= set(r):
            raise SweepError(f"{path}: the columns must include {sorted(need)}")
        try:
            if not float(r["env_steps_per_s"]) > 0:
                raise ValueError
        except (TypeError, ValueError):
            raise SweepError(f"{path} line {i}: env_steps_per_s {r['env_steps_per_s']!r} is not a positive number") from None
    return rows


def measured_rate(rows: Sequence[Mapping[str, str]], cell: Cell) -> Mapping[str, str] | None:
    """The throughput row of ``cell``'s paper, task and method (an exact method name first, then a pattern), else None."""
    import fnmatch

    mine = [r for r in rows if r["paper"] == cell.paper and r["task"] == cell.task]
    return next((r for r in mine if r["method"] == cell.method), None) or next(
        (r for r in mine if fnmatch.fnmatchcase(cell.method, r["method"])), None)


def cell_env_steps(experiment: Experiment, cell: Cell) -> int | None:
    """The env steps a cell runs: ``loop.total_steps`` of its method's loop config as the cell resolves it (presets,
    then the grid's overrides), or the grid's ``loop.total_steps`` where the experiment has no method table; None
    where neither says."""
    over = cell.overrides_dict
    method = experiment.methods.get(cell.method) if experiment.methods else None
    if method is None:
        steps = over.get("loop.total_steps")
        return int(steps) if steps is not None else None
    from common.methods import group_overrides

    try:
        loop = method.resolve(cell.task, group_overrides(over)).get("loop")
    except ValueError as e:  # ConfigError: the cell would fail the same way when run
        raise SweepError(f"{cell.label}: {e}") from e
    steps = getattr(loop, "total_steps", None)
    return int(steps) if steps is not None else None


def _makespan(hours: Sequence[float], workers: int) -> float:
    """Wall hours of ``hours`` jobs on ``workers`` workers, longest first onto the least loaded worker."""
    load = [0.0] * max(1, workers)
    for h in sorted(hours, reverse=True):
        load[load.index(min(load))] += h
    return max(load)


def compute_plan(experiment: Experiment, budget: str, cells: Sequence[Cell], workers: int,
                 rows: Sequence[Mapping[str, str]], table: str | os.PathLike = THROUGHPUT_CSV) -> list[str]:
    """The lines of ``--plan``: each cell's env steps, measured rate and worker-hours, the totals, and the wall time on
    ``workers`` workers; a cell whose (paper, task, method) has no row in the throughput table says so and is left out
    of the hours (never guessed)."""
    lines = [f"compute plan: {experiment.name}, budget {budget}, {len(cells)} cells; env steps/s of one run from "
             f"{_shown(table)}", ""]
    head = f"{'task':<16} {'method':<20} {'seed':>4} {'env steps':>12} {'env steps/s':>16} {'worker-hours':>13}"
    lines += [head, "-" * len(head)]
    hours: list[float] = []
    unmeasured, unknown_steps, total_steps = [], 0, 0
    used: dict[tuple[str, str, str], Mapping[str, str]] = {}
    for c in cells:
        steps = cell_env_steps(experiment, c)
        row = measured_rate(rows, c)
        steps_s = f"{steps:,}" if steps is not None else "unknown"
        total_steps += steps or 0
        unknown_steps += steps is None
        if row is None:
            unmeasured.append(c)
            rate_s, hours_s = "no measured rate", ""
        else:
            used[(row["paper"], row["task"], row["method"])] = row
            rate = float(row["env_steps_per_s"])
            rate_s = f"{rate:,.1f}"
            if steps is None:
                hours_s = "unknown"
            else:
                hours.append(steps / rate / 3600)
                hours_s = f"{hours[-1]:,.2f}"
        lines.append(f"{c.task:<16} {c.method:<20} {c.seed:>4} {steps_s:>12} {rate_s:>16} {hours_s:>13}".rstrip())
    lines.append("")
    steps_total = f"{total_steps:,} env steps" + (f" ({unknown_steps} cells' unknown)" if unknown_steps else "")
    lines.append(f"total: {len(cells)} cells, {steps_total}")
    n_meas = len(hours)
    if n_meas:
        lines.append(f"measured: {n_meas} cells, {sum(hours):,.1f} worker-hours; on {workers} worker"
                     f"{'s' if workers != 1 else ''}: {_makespan(hours, workers):,.1f} h wall time (longest cell first "
                     f"onto the least loaded worker; {sum(hours) / workers:,.1f} h if the cells divided evenly)")
    else:
        lines.append("measured: no cell has a measured rate; no hours can be given")
    if unmeasured:
        pairs = sorted({(c.task, c.method) for c in unmeasured})
        lines.append(f"no measured rate: {len(unmeasured)} cells ({len(pairs)} task/method pairs), not in the hours: "
                     + ", ".join(f"{t}/{m}" for t, m in pairs))
    if used:
        lines.append("rates used: " + ", ".join(f"{t}/{m} {float(r['env_steps_per_s']):,.1f}"
                                                for (_, t, m), r in sorted(used.items())))
        lines.append("measured by (a rate from shorter runs is extrapolated linearly to this budget's env steps; one "
                     "worker is one run, sharing its machine as it did when measured):")
        for src in sorted({tuple(r.get(k) or "" for k in ("source", "sharing", "machine", "date")) for r in used.values()}):
            lines.append("  " + "; ".join(x for x in src if x))
    return lines


def _shown(path: str | os.PathLike) -> str:
    try:
        return str(Path(path).resolve().relative_to(Path(__file__).resolve().parents[1]))
    except ValueError:
        return str(path)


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
    p.add_argument("--budget", default=None, metavar="{" + ",".join(BUDGETS) + "}",
                   help="which grid to run (required unless --list); an unknown one is a one-line error")
    p.add_argument("--workers", type=int, default=None,
                   help="parallel worker processes (default: CPU count) or, with ray, most tasks in flight")
    p.add_argument("--runs-root", default=DEFAULT_RUNS_ROOT, help="root of the run folders (default: runs)")
    p.add_argument("--backend", choices=("process", "ray"), default="process")
    p.add_argument("--address", default=None, help="Ray cluster address (ray backend; default: a local instance)")
    p.add_argument("--list", action="store_true", help="list the known experiments and exit")
    p.add_argument("--dry-run", action="store_true", help="print each cell's state and what would run; run nothing")
    p.add_argument("--plan", action="store_true",
                   help="print each cell's env steps and estimated worker-hours, the totals and the wall time on "
                        "--workers workers, from the measured rates of --throughput; run nothing")
    p.add_argument("--throughput", default=str(THROUGHPUT_CSV),
                   help="the table of measured env steps/s that --plan reads (default: common/results/throughput.csv)")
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
        if args.plan:
            if args.workers is not None and args.workers < 1:
                raise SweepError(f"--workers must be >= 1, got {args.workers}")
            exp.grid(args.budget)
            rows = load_throughput(args.throughput)
            cells = [c for c, _ in select([(c, "") for c in exp.cells(args.budget)], **only)]
            print("\n".join(compute_plan(exp, args.budget, cells, args.workers or os.cpu_count() or 1, rows,
                                         args.throughput)))
            return 0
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
    except OSError as e:  # a run folder or file the sweep itself could not write (a full disk, no permission)
        where = f"cannot write {e.filename}: {e.strerror}" if e.filename else str(e)
        print(f"error: {where}", file=sys.stderr)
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
    # common.sweep, and what it defines (SweepResult, ...) must be the objects isinstance checks see
    # and the ones pickled to the workers (the grid's classes live in common.grid, imported by both).
    from common.sweep import main as _main

    sys.exit(_main())

