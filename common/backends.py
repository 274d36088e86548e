"""Running a sweep's cell jobs in parallel: on a pool of spawn-started worker processes, or as Ray tasks.

Both backends take the jobs :mod:`common.sweep` built (:class:`common.cells.CellJob`), run each with
:func:`common.cells.run_cell` in a worker, hand every :class:`common.cells.CellOutcome` to the sweep's
progress reporter as it arrives, and record a cell whose worker died (``status.json`` ``failed``,
``error.txt``). Ray is imported only here, and only when its backend is used; :func:`init_ray` is
also how other parts of the project start a local Ray instance bound to the loopback address.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import multiprocessing
import os
import socket
import warnings
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any, Protocol

from common import runs
from common.cells import CellJob, CellOutcome, init_worker, run_cell
from common.grid import SweepError

LOOPBACK = "127.0.0.1"  # the address every local Ray instance the project starts binds to


class Progress(Protocol):
    """What the backends report to: ``log`` a line, ``report`` a cell's outcome."""

    log: Callable[[str], None]

    def report(self, outcome: CellOutcome) -> None: ...


def _crashed(job: CellJob, why: str) -> CellOutcome:
    """Record a cell whose worker died under it (or whose outcome never arrived) as ``failed``."""
    message = f"the worker process died: {why}"
    runs.atomic_write_text(Path(job.run_dir) / "error.txt", f"{job.cell.label}\n{message}\n")
    runs.write_status(job.run_dir, "failed", message)
    return CellOutcome(job.cell, "failed", message, 0.0, False)


# ----------------------------------------------------------------------------- worker processes


def run_processes(jobs: Sequence[CellJob], workers: int, progress: Progress) -> list[CellOutcome]:
    """Run ``jobs`` on a spawn-started ProcessPoolExecutor.

    If a worker process dies (killed for memory, a crash in C code), the pool breaks and every
    cell in flight with it. The cells that had started (their lock file still names the dead worker) are then run
    again one at a time, each alone in a fresh pool (resuming what their first attempt left, as
    :func:`common.cells.run_cell` decides), so that the cell that kills its worker is found and recorded
    ``failed`` while the others finish; the cells that had not started go back to a fresh parallel pool.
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
            for lost in _pool_pass([job], 1, outcomes, progress):
                o = _crashed(lost, "this cell ran alone in it (killed for memory? a crash in C code?)")
                outcomes.append(o)
                progress.report(o)
    return outcomes


def _pool_pass(jobs: Sequence[CellJob], workers: int, outcomes: list[CellOutcome],
               progress: Progress) -> list[CellJob]:
    """Run ``jobs`` on one pool, appending outcomes; return the jobs lost when the pool broke."""
    ctx = multiprocessing.get_context("spawn")
    broken: list[CellJob] = []
    pool = cf.ProcessPoolExecutor(min(workers, len(jobs)), mp_context=ctx, initializer=init_worker,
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


# ----------------------------------------------------------------------------- Ray


def check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """For a ``host:port`` (or ``ray://host:port``) address, fail fast if nothing listens there.

    ``ray.init`` itself keeps retrying an unreachable address for minutes.
    """
    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not port.isdigit() or not host:
        return  # "auto", "local" and the like: left to Ray
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s).close()
    except OSError as e:
        raise SweepError(f"no Ray cluster reachable at {address!r} ({e}); start one with `ray start --head` "
                         "and pass the address it prints, or leave out --address for a local instance") from e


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
        check_reachable(address)
    # A local instance gets a second try: Ray waits a fixed 30 s for its raylet, which a loaded
    # machine can miss ("The current node timed out during startup"); a cluster address does not.
    for attempt in range(1 if address else 2):
        try:
            with _ray_forks_quietly():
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


@contextlib.contextmanager
def _ray_forks_quietly() -> Iterator[None]:
    """A context without JAX's "os.fork() was called" warning, for ``ray.init``.

    Ray starts its processes (GCS, raylet, log monitor, and through them the workers) with ``subprocess`` and a
    ``preexec_fn``, which makes Python run its at-fork hooks; JAX's hook warns of a fork in a multithreaded process
    whenever the driver has initialized JAX (as importing the chapters' experiments does). Each of those children
    execs a Ray program at once, so none runs JAX in a forked copy of this process: the warning does not apply, as
    for the ffmpeg child of :mod:`common.video`. Ray's workers themselves are started fresh by the raylet."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", r"os\.fork\(\) was called", RuntimeWarning)
        yield


def _ray_entry(job: CellJob) -> CellOutcome:
    return run_cell(job)


def run_ray(jobs: Sequence[CellJob], max_in_flight: int, address: str | None, progress: Progress) -> list[CellOutcome]:
    """Run ``jobs`` as Ray tasks (one CPU each) on the cluster at ``address`` or a local instance.

    The cluster's nodes must see this checkout and the runs root at the same paths (e.g. a
    shared filesystem): tasks import ``run_fn`` and write run folders by absolute path.
    A task whose worker dies is retried once by Ray (the retry continues what the killed attempt
    left, :func:`common.cells.run_cell`), then recorded ``failed``.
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
