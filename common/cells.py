"""Running one sweep cell in the current process: what a worker process or a Ray task executes.

:func:`run_cell` takes a :class:`CellJob` (picklable, no reference to the Experiment), holds the
cell's run-folder lock, decides whether to resume from what the folder holds (:func:`resume_flag`),
calls the experiment's ``run_fn`` with the cell's output sent to ``sweep.log``, and returns a
:class:`CellOutcome`; a cell's error is recorded in its folder, never raised. The helpers a worker
needs before any cell runs are here too: :func:`thread_env` (the XLA/BLAS thread limits) and
:func:`die_with_parent`. :mod:`common.backends` runs jobs in worker processes or on Ray.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import importlib
import os
import signal
import sys
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

from common import runs
from common.grid import Cell, SweepError


@dataclasses.dataclass(frozen=True)
class CellJob:
    """What a worker needs to run one cell (picklable, no reference to the Experiment).

    It carries no ``resume``: :func:`run_cell` decides that from the folder when the cell runs, so a job
    run again after its worker died continues the run its earlier attempt left."""

    cell: Cell
    budget: str
    run_fn: str
    run_dir: str
    threads: int
    capture_output: bool
    sys_path: tuple[str, ...] = ()


@dataclasses.dataclass(frozen=True)
class CellOutcome:
    """How one cell ended: ``state`` is ``done``, ``failed`` or ``diverged``; ``resumed``: whether ``run_fn``
    was called with ``resume=True`` (False where the cell did not get that far)."""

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


def done_status(run_dir: str | os.PathLike) -> dict | None:
    """The cell's ``status.json`` if it says ``done`` (a sweep skips the cell), else ``None``; a damaged one is
    not done (the cell's own run reports it and leaves the folder alone)."""
    try:
        status = runs.read_status(run_dir) if Path(run_dir).exists() else None
    except runs.RunFileError:
        return None
    return status if status is not None and status.get("state") == "done" else None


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

    Holds the run folder's lock for the whole cell (:func:`common.runs.acquire`): a folder another
    process is writing is reported and left alone. With the lock held it decides what to do from the
    folder, as a rerun of the sweep would: a cell already ``done`` is not run again, any other runs with
    ``resume=`` :func:`resume_flag`. Deciding here rather than when the job was built is what lets a job
    that runs a second time (a Ray task retried after its worker was killed, a cell rerun alone after
    its pool broke) continue the run its killed attempt left instead of being refused for it.

    The run function writes ``running`` once its config check passed. If ``run_fn`` raises, writes
    ``failed`` with ``"<Type>: <message>"`` and the traceback to ``error.txt``, except for a refusal
    (:class:`common.runs.RunError`: a config that differs, a damaged file), which leaves the folder as it
    was. If it returns, its own final status (``done`` or ``diverged``) is kept; a status still
    ``running`` (or absent) becomes ``done``, since ``run_fn`` raises on failure by contract.
    """
    os.environ.update(thread_env(job.threads))
    for p in job.sys_path:
        if p not in sys.path:
            sys.path.append(p)
    run_dir = Path(job.run_dir)
    try:
        runs.acquire(run_dir)
    except runs.RunError as e:
        return CellOutcome(job.cell, "failed", str(e), 0.0, False)
    try:
        if (done := done_status(run_dir)) is not None:  # e.g. a retried task whose first attempt had finished
            return CellOutcome(job.cell, "done", str(done.get("message", "")), 0.0, False)
        return _run_cell_locked(job, run_dir, resume_flag(run_dir))
    finally:
        runs.release(run_dir)


def _run_cell_locked(job: CellJob, run_dir: Path, resume: bool) -> CellOutcome:
    t0 = time.monotonic()
    with _redirect_output(run_dir / "sweep.log" if job.capture_output else None):
        try:
            fn = resolve_run_fn(job.run_fn)
            fn(job.cell, job.budget, run_dir, resume)
        except runs.RunError as e:  # refused: the folder is left as it is
            print(f"error: {e}", file=sys.stderr, flush=True)
            return CellOutcome(job.cell, "failed", f"{type(e).__name__}: {e}", time.monotonic() - t0, resume)
        except (Exception, SystemExit) as e:  # noqa: BLE001 - a cell's error must never stop the sweep
            message = _record_failure(run_dir, job.cell, e)
            return CellOutcome(job.cell, "failed", message, time.monotonic() - t0, resume)
        except KeyboardInterrupt as e:  # recorded, then the sweep stops
            _record_failure(run_dir, job.cell, e)
            raise
    status = runs.read_status(run_dir) or {}
    state = status.get("state")
    if state not in ("done", "diverged", "failed"):
        runs.write_status(run_dir, "done", "run_fn returned")
        state, status = "done", {"message": "run_fn returned"}
    return CellOutcome(job.cell, state, str(status.get("message", "")), time.monotonic() - t0, resume)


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


def init_worker(threads: int, parent: int | None = None) -> None:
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
