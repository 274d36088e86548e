"""Test-session settings: strict numerics and a fixed XLA thread count (set before jax loads), and how
`pytest -n N` (pytest-xdist, `make verify`) shares the machine between its worker processes."""

import inspect
import os
import re
import threading

import pytest

# Reproducible numerics whatever the core count: XLA's YNNPACK dot fusions split work by thread
# count (a 2-core and a 1-core run then differ), so they are turned off for the tests; subprocesses
# inherit it. (The older --xla_cpu_multi_thread_eigen / intra_op_parallelism_threads flags have no
# effect on jax 0.10.2's CPU backend.) The size of XLA's thread pool still matters to some results (see
# _worker_pools_on_one_core): a test's results are those of the machine's core count.
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_experimental_ynn_fusion_type=")
# The portability pass of `make verify` (VERIFY_ISA=SSE4_2): XLA emits code for an older instruction
# set, as on another CPU model, so a pin or learning margin that holds on one CPU only fails here.
if os.environ.get("VERIFY_ISA") and "--xla_cpu_max_isa" not in os.environ["XLA_FLAGS"]:
    os.environ["XLA_FLAGS"] += f" --xla_cpu_max_isa={os.environ['VERIFY_ISA']}"
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
os.environ.setdefault("RAY_AUTH_MODE", "disabled")
os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # a local Ray instance on 127.0.0.1 (common.sweep.init_ray)

import jax  # noqa: E402

jax.config.update("jax_numpy_rank_promotion", "raise")  # a silent broadcast between mismatched shapes is an error


def _worker_pools_on_one_core() -> int | None:
    """Under ``pytest -n N`` (N > 1): put this worker's XLA thread pool on a core of its own (worker k: the k-th
    core the process may run on, modulo their number), so that two workers' pools do not share both cores;
    returns the core, None when not such a worker.

    XLA sizes its CPU thread pool from the cores the process may run on when its backend starts, and the size
    changes results (NAF's first updates round differently with one thread than with two), so the backend is
    started here on all the cores, as in a plain run, and only then are its threads (all threads but this one)
    moved onto the worker's core. This thread and what it starts later (compiler threads, the processes a test
    starts: sweeps, CLIs, Ray) keep every core, so a subprocess sizes its pool as it would in a plain run."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    if not worker or int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")) < 2 or not hasattr(os, "sched_setaffinity"):
        return None
    cores = sorted(os.sched_getaffinity(0))
    core = cores[int(re.sub(r"\D", "", worker) or 0) % len(cores)]
    jax.devices()  # starts the CPU backend and its thread pool
    me = threading.get_native_id()
    for tid in os.listdir("/proc/self/task"):
        if int(tid) != me:
            try:
                os.sched_setaffinity(int(tid), {core})
            except OSError:  # a thread that ended meanwhile
                pass
    return core


WORKER_CORE = _worker_pools_on_one_core()

# --------------------------------------------------------------------------- scheduling under pytest-xdist
# `make verify` runs `pytest -n 2 --dist loadgroup --no-loadscope-reorder`: xdist hands each worker the next
# unit of the queue when it is free; a unit is one test, or all the tests of one `xdist_group` mark (run
# together, in order, on one worker). Marked here, in each worker's collection:
# - "ray": the tests that start a local Ray instance (their source names the "ray" backend or imports ray): one
#   per machine at a time (a second `ray.init()` may join the first one's cluster, which then goes away under it);
# - "<module>": every other test, by its module, except the `portable` ones: a module's tests share what one
#   process computes once (compiled functions, module-scoped fixtures, functools caches), which two workers
#   would both compute (a fifth more CPU time with tests spread one by one);
# - the `portable` tests (each a self-contained run of a real training loop) stay single units.
# The queue: the portable learning tests first (no pinned regression: minutes each), then the other portable
# tests, then the groups, most tests first, so that the two workers end together rather than one of them on a
# last long unit.
_RAY = re.compile(r"^\s*import ray\b|[\"']ray[\"']", re.M)


def _source(obj) -> str:
    try:
        return inspect.getsource(obj)
    except (OSError, TypeError):
        return ""


def _group(item) -> str | None:
    if item.get_closest_marker("portable"):
        return None
    function, module = getattr(item, "function", None), getattr(item, "module", None)
    if function is not None and _RAY.search(_source(function)):
        return "ray"
    return module.__name__ if module is not None else None


def pytest_collection_modifyitems(config, items):
    if not os.environ.get("PYTEST_XDIST_WORKER"):  # (xdist's workers collect; a plain run keeps its order)
        return
    groups = {id(item): _group(item) for item in items}
    sizes: dict[str | None, int] = {}
    for g in groups.values():
        sizes[g] = sizes.get(g, 0) + 1
    for item in items:
        if groups[id(item)] is not None:
            item.add_marker(pytest.mark.xdist_group(groups[id(item)]))

    def rank(item):
        g = groups[id(item)]
        if g is None:  # portable
            return (0 if "num_regression" not in getattr(item, "fixturenames", ()) else 1, 0)
        return (2, -sizes[g])

    items.sort(key=rank)  # stable: collection order within a rank
