"""common.sweep on a real two-node Ray cluster (one machine, loopback only) that loses a node mid-sweep.

A head node and a worker node (one CPU each, both bound to 127.0.0.1) are started with
``ray.cluster_utils.Cluster`` under a temp dir of their own (``RAY_TMPDIR``: the cluster's address file
does not go to ``/tmp/ray``, where another test's ``ray.init()`` would find and join it). A sweep driver
(``common.sweep.main`` with ``--backend ray --address <head>``, in a subprocess as from the CLI) runs a
small grid of checkpointing cells; while one cell runs on the worker node, that node is removed. Ray retries
the lost task on the head node, where it continues from the cell's last checkpoint. Every cell must end
``done`` once, with exactly the files (metrics rows, checkpoints, result) the process backend writes.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from common import runs, sweep
from common.sweep import Cell, Experiment, Grid, Metric

REPO = Path(__file__).resolve().parents[1]
STEPS = 6  # steps of a cell, one checkpoint each
STEP_S = 0.5  # seconds a step takes: a cell runs ~3 s, long enough to be caught mid-run
COLUMNS = ["env_steps", "value", "norm"]


def cluster_run(cell: Cell, budget: str, run_dir: Path, resume: bool) -> None:
    """A cell that computes a small deterministic state over :data:`STEPS` steps, logging a metrics row and
    saving a checkpoint (with the rows so far) after each; a resumed attempt continues from the newest
    checkpoint (rows logged after it are dropped, as the training loops do). ``attempts.txt`` (not part of
    the compared outputs) records, per attempt, the Ray node that ran it ("process" off Ray) and ``resume``."""
    node = "process"
    if "ray" in sys.modules:  # a Ray task (the process backend never imports ray)
        import ray

        node = ray.get_runtime_context().get_node_id()
    with open(run_dir / "attempts.txt", "a", encoding="utf-8") as f:
        f.write(f"{node} resume={resume}\n")
    runs.atomic_write_json(run_dir / "config.json", {"seed": cell.seed, **cell.overrides_dict})
    log = runs.MetricsLog(run_dir / "metrics.csv", COLUMNS, tensorboard=False, wandb=False)
    x, step = np.linspace(-1.0, 1.0, 5) + cell.seed, 0
    saved = runs.latest_checkpoint(run_dir / "checkpoints") if resume else None
    if saved is not None:
        arrays, info = saved
        x, step = arrays["x"], int(info["step"])
        log.resume(info["metrics_rows"], step)
    runs.write_status(run_dir, "running")
    while step < STEPS:
        time.sleep(STEP_S)
        x = np.tanh(1.7 * x[::-1] + 0.1 * step) + np.sin(x) / 3.0
        step += 1
        log.append({"env_steps": step, "value": float(x.sum()), "norm": float(np.linalg.norm(x))})
        runs.save_checkpoint(run_dir / "checkpoints", step, {"x": x}, {"step": step}, metrics=log)
    runs.atomic_write_bytes(run_dir / "result.bin", x.tobytes())
    runs.write_status(run_dir, "done", "finished")


def make_experiment(seeds: tuple[int, ...] = (0, 1, 2, 3, 4)) -> Experiment:
    g = Grid(tasks=("point",), methods=("ckpt",), seeds=seeds, overrides={"total_env_steps": STEPS})
    return Experiment(name="cluster", paper="testpaper", run_fn=f"{__name__}:cluster_run", grids={"smoke": g},
                      metric=Metric("max_average_return", source="Table 4.2"), description="a cluster test grid")


_DRIVER = """
import sys
from common import sweep
from verify.test_sweep_cluster import make_experiment
sys.exit(sweep.main(["cluster", "--budget", "smoke", "--runs-root", sys.argv[1], "--backend", "ray",
                     "--address", sys.argv[2], "--workers", "2"], experiments={"cluster": make_experiment()}))
"""


def _outputs(run_dir: Path) -> dict[str, object]:
    """What a cell leaves that must not depend on the backend, its node or a retry: metrics, config, the result,
    and each checkpoint's name, arrays (bytes) and info (the metrics rows it holds). (``.npz`` files and
    manifests hold write times, ``meta``/``status`` timestamps; ``attempts.txt`` differs by design.)"""
    out: dict[str, object] = {name: (run_dir / name).read_bytes() for name in ("metrics.csv", "config.json",
                                                                                "result.bin")}
    for man in runs.list_checkpoints(run_dir / "checkpoints"):
        arrays, info = runs.load_checkpoint(man)
        out[man.name] = ({k: (v.dtype.str, v.shape, v.tobytes()) for k, v in arrays.items()}, info)
    out["state"] = runs.read_status(run_dir)["state"]
    return out


def _descendants(root: int) -> set[int]:
    children: dict[int, list[int]] = {}
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                ppid = int((p / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(p.name))
    seen, todo = set(), [root]
    while todo:
        pid = todo.pop()
        if pid not in seen:
            seen.add(pid)
            todo += children.get(pid, [])
    return seen


def _listening(pids: set[int]) -> list[tuple[int, str]]:
    """The TCP sockets in LISTEN state that processes ``pids`` hold: (pid, local address in /proc/net hex)."""
    inodes: dict[str, int] = {}
    for pid in pids:
        try:
            for fd in Path(f"/proc/{pid}/fd").iterdir():
                try:
                    link = os.readlink(fd)
                except OSError:
                    continue
                if link.startswith("socket:["):
                    inodes[link[8:-1]] = pid
        except OSError:
            continue
    found = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            f = line.split()
            if f[3] == "0A" and f[9] in inodes:  # 0A: LISTEN
                found.append((inodes[f[9]], f[1]))
    return found


_LOOPBACK_HEX = ("0100007F:", "00000000000000000000000001000000:", "0000000000000000FFFF00000100007F:")


def test_a_sweep_on_a_two_node_ray_cluster_survives_losing_a_node(tmp_path, monkeypatch):
    """5 cells, 2 in flight on the "ray" backend of a head + worker cluster; the worker node is removed while a cell
    runs on it (after its first checkpoint). Every cell ends done exactly once (one ``done`` line each, STEPS
    metrics rows, nothing lost or repeated), the lost cell's retry ran on the head and resumed, each cell's
    outputs equal the process backend's bitwise, and nothing of the cluster listens off the loopback address."""
    pytest.importorskip("ray", reason="ray is an optional extra (requirements/test.txt); not installed")
    from ray.cluster_utils import Cluster

    exp = make_experiment()
    cells = exp.cells("smoke")

    # the reference: the process backend
    ref_root = tmp_path / "process"
    assert sweep.main(["cluster", "--budget", "smoke", "--runs-root", str(ref_root), "--workers", "2"],
                      experiments={"cluster": exp}) == 0
    ref = {c.label: _outputs(c.run_dir(ref_root)) for c in cells}

    ray_tmp = tempfile.mkdtemp(prefix="rc", dir="/tmp")  # short: Ray's socket paths live under it
    for k, v in {"RAY_TMPDIR": ray_tmp, "RAY_USAGE_STATS_ENABLED": "0", "RAY_AUTH_MODE": "disabled",
                 "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}.items():
        monkeypatch.setenv(k, v)
    root = tmp_path / "ray"
    cluster = driver = None
    try:
        node_args = {"node_ip_address": sweep.LOOPBACK, "num_cpus": 1, "include_dashboard": False,
                     "object_store_memory": 80 * 1024 * 1024}
        cluster = Cluster(initialize_head=True, head_node_args=node_args)
        head_id = cluster.head_node.node_id
        worker = cluster.add_node(**{k: v for k, v in node_args.items() if k != "include_dashboard"})
        worker_id = worker.node_id
        cluster.wait_for_nodes()
        address = cluster.address
        assert address.startswith(sweep.LOOPBACK + ":"), address
        env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
        driver = subprocess.Popen([sys.executable, "-c", _DRIVER, str(root), address], cwd=REPO, env=env,
                                  stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)

        # wait until a cell runs on the worker node and has checkpointed, with at least half its steps to go
        victim, t0 = None, time.monotonic()
        while victim is None:
            assert driver.poll() is None, f"the sweep ended before a cell was seen mid-run on the worker node:\n" \
                                          f"{driver.stdout.read()}"
            assert time.monotonic() - t0 < 60, "no cell was seen mid-run on the worker node within 60 s"
            for c in cells:
                d = c.run_dir(root)
                first = (d / "attempts.txt").read_text().split()[:1] if (d / "attempts.txt").exists() else []
                ckpts = runs.list_checkpoints(d / "checkpoints")
                if first == [worker_id] and ckpts and int(ckpts[-1].stem.removeprefix("ckpt_")) <= STEPS // 2:
                    victim = c
                    break
            time.sleep(0.05)
        # everything of the cluster (GCS, raylets, agents, workers) and the driver is up now: what do they listen on?
        ours = _descendants(os.getpid())
        listening = _listening(ours)
        assert listening, "found no listening socket of the cluster's processes (is /proc readable?)"
        off_loopback = [(pid, a) for pid, a in listening if not a.startswith(_LOOPBACK_HEX)]
        assert not off_loopback, f"cluster processes listening off the loopback address (pid, /proc/net addr): " \
                                 f"{off_loopback}"
        cluster.remove_node(worker)  # the cell on it dies with it

        out, _ = driver.communicate(timeout=75)
        assert driver.returncode == 0, out
        nodes = cluster.global_state.node_table()
        assert {n["NodeID"] for n in nodes} == {head_id, worker_id}
        assert {n["NodeManagerAddress"] for n in nodes} == {sweep.LOOPBACK}, nodes
        assert [n["Alive"] for n in nodes if n["NodeID"] == worker_id] == [False]
    finally:
        if driver is not None and driver.poll() is None:
            driver.kill()
            driver.wait()
        if cluster is not None:
            cluster.shutdown()
        shutil.rmtree(ray_tmp, ignore_errors=True)

    assert "summary: 0 skipped (already done), 5 done, 0 not done, of 5 cells" in out, out
    for c in cells:
        d = c.run_dir(root)
        attempts = (d / "attempts.txt").read_text().splitlines()
        done_lines = [line for line in out.splitlines() if f" {c.label} in " in line]
        assert len(done_lines) == 1 and "] done " in done_lines[0], (c.label, done_lines)
        if c == victim:  # killed on the worker node, retried on the head, continued from its checkpoint
            assert attempts == [f"{worker_id} resume=False", f"{head_id} resume=True"], attempts
        else:
            assert len(attempts) == 1 and attempts[0].endswith("resume=False"), (c.label, attempts)
        rows = runs.read_metrics(d / "metrics.csv")["env_steps"]
        assert list(rows) == list(range(1, STEPS + 1)), (c.label, rows)
        assert _outputs(d) == ref[c.label], c.label
