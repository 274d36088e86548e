"""common.sweep: grids as data, entry-point discovery, and sweeps on the process and Ray backends.

The grids are defined here with tiny real ``run_fn`` functions (they write run folders with the
common.runs helpers, or raise) and run through the real worker pools: 2 spawn-started
processes, and one local Ray instance (``ray.init(num_cpus=2)``).
"""

from __future__ import annotations

import json
import multiprocessing
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from common import grid, runs, sweep
from common.sweep import Cell, Experiment, Grid, Metric, SweepError

REPO = Path(__file__).resolve().parents[1]


# ----------------------------------------------------------------------------- run_fn of the test grids


def ok_run(cell: Cell, budget: str, run_dir: Path, resume: bool) -> None:
    """A real, tiny run: config, meta, a 3-row metrics.csv, a checkpoint, status done.

    It appends its resume flag to ``calls.txt`` so tests can see how often and how it ran.
    """
    with open(run_dir / "calls.txt", "a", encoding="utf-8") as f:
        f.write(f"resume={resume}\n")
    steps = cell.overrides_dict["total_env_steps"]
    runs.atomic_write_json(run_dir / "config.json", {"seed": cell.seed, **cell.overrides_dict})
    runs.write_meta(run_dir, budget=budget)
    log = runs.MetricsLog(run_dir / "metrics.csv", ["env_steps", "episodes", "wall_time", "train_return",
                                                    "eval_return", "eval_return_std"])
    for i in range(1, 4):
        log.append({"env_steps": i * steps // 3, "episodes": i, "wall_time": 0.01 * i, "train_return": None,
                    "eval_return": -1.0 / i - cell.seed, "eval_return_std": 0.0})
    # A resumed run keeps the checkpoint it has, as the loops do: a pool that broke may have killed
    # this cell between its checkpoint and its status, and the rerun must not try to overwrite it.
    if not (resume and runs.list_checkpoints(run_dir / "checkpoints")):
        runs.save_checkpoint(run_dir / "checkpoints", steps, {"x": [1.0]}, {"step": steps})
    runs.finish_meta(run_dir)
    runs.write_status(run_dir, "done", "finished")


def bad_run(cell: Cell, budget: str, run_dir: Path, resume: bool) -> None:
    """A run that fails after writing part of its folder."""
    runs.atomic_write_json(run_dir / "config.json", {"seed": cell.seed})
    raise ValueError(f"boom in {cell.method} seed {cell.seed}")


def loop_run(cell: Cell, budget: str, run_dir: Path, resume: bool) -> None:
    """Opens its folder as the training loops do (``common.lifecycle.open_run``: refuses a folder holding a run
    unless ``resume``, and a resumed run with another config), then finishes as :func:`ok_run`."""
    from common.lifecycle import open_run

    with open(run_dir / "calls.txt", "a", encoding="utf-8") as f:
        f.write(f"resume={resume}\n")
    open_run(run_dir, {"seed": cell.seed, **cell.overrides_dict}, resume, None)
    runs.MetricsLog(run_dir / "metrics.csv", ["env_steps", "episodes", "wall_time", "train_return", "eval_return",
                                              "eval_return_std"]).append(
        {"env_steps": 30, "episodes": 1, "wall_time": 0.1, "train_return": None, "eval_return": -1.0, "eval_return_std": 0.0})
    runs.write_status(run_dir, "done", "finished")


def once_run(cell: Cell, budget: str, run_dir: Path, resume: bool) -> None:
    """Opens its folder as the training loops do; its first attempt writes a checkpoint and then its process dies
    (``os._exit``, as under SIGKILL or the OOM killer: no exception, status.json stays "running"); a later
    attempt continues from that checkpoint and finishes."""
    from common.lifecycle import open_run

    first = not calls(run_dir)
    with open(run_dir / "calls.txt", "a", encoding="utf-8") as f:
        f.write(f"resume={resume}\n")
    open_run(run_dir, {"seed": cell.seed, **cell.overrides_dict}, resume, None)
    if first:
        runs.save_checkpoint(run_dir / "checkpoints", 10, {"x": [1.0]}, {"step": 10})
        os._exit(3)
    assert runs.latest_checkpoint(run_dir / "checkpoints")[1] == {"step": 10}  # what the first attempt left
    runs.write_status(run_dir, "done", "finished")


def dispatch_run(cell: Cell, budget: str, run_dir: Path, resume: bool) -> None:
    """``bad*`` methods raise, ``crash*`` kill their process, ``once*`` kill it on their first attempt only,
    ``loop*`` open their folder as the training loops do, the others succeed."""
    if cell.method.startswith("once"):
        return once_run(cell, budget, run_dir, resume)
    if cell.method.startswith("crash"):
        os._exit(3)  # like a segfault or the OOM killer: no exception, no status written
    if cell.method.startswith("sleep"):  # a long cell: says which process runs it, then works for a minute
        runs.atomic_write_text(run_dir / "pid", str(os.getpid()))
        time.sleep(60)
    if cell.method.startswith("loop"):
        return loop_run(cell, budget, run_dir, resume)
    if cell.method.startswith("jax"):  # a cell that computes with JAX (its backend running) and starts a subprocess
        import jax.numpy as jnp

        float(jnp.ones(3).sum())
        subprocess.run(["true"], check=True, preexec_fn=lambda: None)  # (a preexec_fn runs the at-fork hooks)
    (bad_run if cell.method.startswith("bad") else ok_run)(cell, budget, run_dir, resume)


RUN_FN = f"{__name__}:dispatch_run"


def make_experiment(name: str = "toy", methods: tuple[str, ...] = ("good", "bad"),
                    seeds: tuple[int, ...] = (0, 1)) -> Experiment:
    grid = Grid(tasks=("point",), methods=methods, seeds=seeds, overrides={"total_env_steps": 30},
                method_overrides={methods[0]: {"lr": 1e-3}})
    return Experiment(name=name, paper="testpaper", run_fn=RUN_FN,
                      grids={"smoke": grid, "local": Grid(("point",), methods, (0, 1, 2), {"total_env_steps": 90})},
                      metric=Metric("max_average_return", source="Table 4.2"), description="a test grid",
                      paper_numbers={("point", "good"): {"max_average_return": -0.5}})


EXPERIMENTS = {"toy_ep": make_experiment("toy_ep", methods=("good",), seeds=(0,))}
"""What an entry point of group thesis_repro.experiments resolves to (used by the CLI test)."""


def calls(run_dir: Path) -> list[str]:
    p = run_dir / "calls.txt"
    return p.read_text().split() if p.exists() else []


# ----------------------------------------------------------------------------- data


def test_grid_cells_and_override_precedence():
    g = Grid(tasks=("a", "b"), methods=("m1", "m2"), seeds=(0, 1), overrides={"lr": 1.0, "steps": 5},
             task_overrides={"b": {"lr": 2.0}}, method_overrides={"m2": {"lr": 3.0}}, exclude=(("a", "m2"),))
    cells = g.cells("p", "e")
    assert [(c.task, c.method, c.seed) for c in cells] == [
        ("a", "m1", 0), ("a", "m1", 1), ("b", "m1", 0), ("b", "m1", 1), ("b", "m2", 0), ("b", "m2", 1)]
    lr = {(c.task, c.method): c.overrides_dict["lr"] for c in cells}
    assert lr == {("a", "m1"): 1.0, ("b", "m1"): 2.0, ("b", "m2"): 3.0}  # budget < task < method
    assert cells[0].overrides == (("lr", 1.0), ("steps", 5))  # sorted pairs: hashable, order-free
    assert cells[0].run_dir("R") == Path("R/p/e/a/m1/seed0")
    assert hash(cells[0]) == hash(Cell("p", "e", "a", "m1", 0, {"steps": 5, "lr": 1.0}))


def test_select_a_subset_of_the_grid(tmp_path, capsys):
    """--methods / --tasks / --seeds restrict a sweep (and its dry run) to those cells; unknown names are errors."""
    exp = make_experiment()
    cells = sweep.plan(exp, "smoke", tmp_path)
    assert [c.method for c, _ in sweep.select(cells, methods=["bad"])] == ["bad", "bad"]
    assert sweep.select(cells, tasks=["point"]) == cells
    with pytest.raises(sweep.SweepError, match=r"unknown method\(s\) \['ugly'\] for this grid; known: \['bad', 'good'\]"):
        sweep.select(cells, methods=["ugly"])
    assert sweep.main(["toy", "--budget", "smoke", "--runs-root", str(tmp_path), "--dry-run", "--methods", "good"],
                      experiments={"toy": exp}) == 0
    out = capsys.readouterr().out
    assert "/good/seed0" in out and "/bad/" not in out and "2 cells" in out
    seeds = {c.seed for c, _ in cells}
    one = min(seeds)
    assert {c.seed for c, _ in sweep.select(cells, seeds=[one])} == {one}
    with pytest.raises(sweep.SweepError, match=r"unknown seed\(s\) \[99\]"):
        sweep.select(cells, seeds=[99])
    assert sweep.main(["toy", "--budget", "smoke", "--runs-root", str(tmp_path), "--dry-run", "--seeds", str(one)],
                      experiments={"toy": exp}) == 0
    out = capsys.readouterr().out
    assert f"/seed{one}" in out and all(f"/seed{k}" not in out for k in seeds - {one})
    with pytest.raises(SystemExit):
        sweep.main(["toy", "--budget", "smoke", "--runs-root", str(tmp_path), "--dry-run", "--seeds", "a"],
                   experiments={"toy": exp})


@pytest.mark.parametrize("build, match", [
    (lambda: Grid((), ("m",), (0,)), "tasks is empty"),
    (lambda: Grid(("a/b",), ("m",), (0,)), "folder name"),
    (lambda: Grid(("a",), ("m",), (0,), method_overrides={"x": {}}), "not in the grid"),
    (lambda: Experiment("e", "p", "no_colon", {"smoke": Grid(("a",), ("m",), (0,))}, Metric("final_distance")),
     "package.module:function"),
    (lambda: Experiment("e", "p", "m:f", {"huge": Grid(("a",), ("m",), (0,))}, Metric("final_distance")),
     "not among"),
    (lambda: Metric("best_ever"), "not one of"),
    (lambda: Experiment("e", "p", "m:f", {"smoke": Grid(("a",), ("m",), (0,))}, Metric("final_distance"),
                        paper_numbers={("a", "m"): {"best_return": 1.0}}), "reports"),
])
def test_bad_definitions_fail_at_construction(build, match):
    with pytest.raises(SweepError, match=match):
        build()


def test_unknown_budget_and_experiment_messages(capsys):
    exp = make_experiment()
    with pytest.raises(SweepError, match="no 'paper' budget; it has smoke, local"):
        exp.cells("paper")
    known = {"toy": exp, "other": make_experiment("other")}
    assert sweep.main(["nope", "--budget", "smoke"], experiments=known) == 2
    err = capsys.readouterr().err
    assert "unknown experiment 'nope'" in err and "known experiments: other, toy" in err
    assert "Traceback" not in err
    assert sweep.main(["--list"], experiments=known) == 0
    listing = capsys.readouterr().out
    assert "toy" in listing and "testpaper" in listing and "smoke: 4 cells, local: 6 cells" in listing


def test_cli_unknown_experiment_exits_2_without_traceback():
    p = subprocess.run([sys.executable, "-m", "common.sweep", "no_such_experiment", "--budget", "smoke"],
                       check=False, cwd=REPO, capture_output=True, text=True, timeout=60)
    assert p.returncode == 2, p.stderr
    assert "unknown experiment 'no_such_experiment'" in p.stderr and "known experiments:" in p.stderr
    assert "Traceback" not in p.stderr


def test_cli_runs_an_experiment_found_through_its_entry_point(tmp_path):
    """``python -m common.sweep`` end to end: a real entry point (a .dist-info on PYTHONPATH), spawn workers."""
    dist = tmp_path / "site" / "toy_chapter-0.0.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: toy-chapter\nVersion: 0.0\n")
    module = Path(__file__).stem
    (dist / "entry_points.txt").write_text(f"[{sweep.ENTRY_POINT_GROUP}]\ntoy = {module}:EXPERIMENTS\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path / "site"), str(Path(__file__).parent),
                                                        str(REPO), os.environ.get("PYTHONPATH", "")])}
    root = tmp_path / "runs"
    argv = ["toy_ep", "--budget", "smoke", "--workers", "2", "--runs-root", str(root)]
    p = subprocess.run([sys.executable, "-m", "common.sweep", *argv],
                       check=False, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "summary: 0 skipped (already done), 1 done, 0 not done, of 1 cells" in p.stdout
    (cell,) = EXPERIMENTS["toy_ep"].cells("smoke")
    assert runs.read_status(cell.run_dir(root))["state"] == "done"


def test_entry_point_discovery_and_name_clash(monkeypatch):
    class FakeEntryPoint:
        def __init__(self, name, value, obj):
            self.name, self.value, self.obj = name, value, obj

        def load(self):
            return self.obj

    a, b = make_experiment("alpha"), make_experiment("beta")
    eps = [FakeEntryPoint("ch3", "papers.naf:EXPERIMENTS", {"alpha": a}),
           FakeEntryPoint("ch4", "papers.qprop:EXPERIMENTS", {"beta": b})]
    monkeypatch.setattr(grid._md, "entry_points", lambda group: eps if group == sweep.ENTRY_POINT_GROUP else [])
    assert sweep.discover_experiments() == {"alpha": a, "beta": b}
    assert sweep.get_experiment("beta") is b
    eps.append(FakeEntryPoint("ch5", "papers.tdm:EXPERIMENTS", {"alpha": a}))
    with pytest.raises(SweepError, match=r"'alpha' is defined twice: by entry point 'ch3' \(papers.naf:"
                                         r"EXPERIMENTS\).* and by entry point 'ch5' \(papers.tdm:EXPERIMENTS\)"):
        sweep.discover_experiments()
    eps[-1] = FakeEntryPoint("ch5", "papers.tdm:EXPERIMENTS", {"gamma": a})
    with pytest.raises(SweepError, match="key 'gamma' differs from the experiment's name 'alpha'"):
        sweep.discover_experiments()


def test_thread_env_keeps_other_xla_flags(monkeypatch):
    monkeypatch.setenv("XLA_FLAGS", "--xla_dump_to=/tmp/x intra_op_parallelism_threads=8")
    env = sweep.thread_env(1)
    assert env["XLA_FLAGS"] == "--xla_dump_to=/tmp/x --xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
    assert env["OMP_NUM_THREADS"] == "1"


# ----------------------------------------------------------------------------- sweeps


def test_process_sweep_runs_unfinished_resumes_records_failures(tmp_path, capsys):
    """2 spawn workers: 4 cells (2 fail); a pre-existing checkpoint resumes; done cells are skipped later."""
    exp = make_experiment()
    root = tmp_path / "runs"
    todo_resume = exp.cells("smoke")[1]  # good/seed1: a killed earlier run left a checkpoint
    d_resume = todo_resume.run_dir(root)
    runs.save_checkpoint(d_resume / "checkpoints", 10, {"x": [0.0]}, {})
    runs.write_status(d_resume, "running", "killed")
    argv = ["toy", "--budget", "smoke", "--workers", "2", "--runs-root", str(root)]

    assert sweep.main([*argv, "--dry-run"], experiments={"toy": exp}) == 0
    out = capsys.readouterr().out
    assert "resume" in out and "4 cells: 0 done, 4 would run" in out

    assert sweep.main(argv, experiments={"toy": exp}) == 1  # a cell failed -> non-zero
    out = capsys.readouterr().out
    assert "done 2, failed 2, remaining 0" in out
    assert re.search(r"done +testpaper/toy/point/good/seed0 in \d+:\d\d:\d\d \| done \d, failed \d, remaining \d", out)
    assert "summary: 0 skipped (already done), 2 done, 2 not done, of 4 cells" in out
    good = [c for c in exp.cells("smoke") if c.method == "good"]
    bad = [c for c in exp.cells("smoke") if c.method == "bad"]
    for c in good:
        d = c.run_dir(root)
        assert runs.read_status(d)["state"] == "done"
        assert calls(d) == [f"resume={c == todo_resume}"]
        assert json.loads((d / "config.json").read_text())["lr"] == 1e-3  # the method override arrived
        assert runs.read_metrics(d / "metrics.csv")["eval_return"].shape == (3,)
        threads = max(1, (os.cpu_count() or 1) // 2)  # 2 workers share the cores
        assert f"intra_op_parallelism_threads={threads}" in runs.read_json(d / "meta.json")["machine"]["xla_flags"]
    for c in bad:
        d = c.run_dir(root)
        st = runs.read_status(d)
        assert st["state"] == "failed" and st["message"] == f"ValueError: boom in bad seed {c.seed}"
        err = (d / "error.txt").read_text()
        assert "Traceback (most recent call last)" in err and "in bad_run" in err
        assert "ValueError: boom" in (d / "sweep.log").read_text()  # the cell's stderr went to its log

    # second invocation: the done cells are skipped, the failed ones run (and fail) again
    assert sweep.main(argv, experiments={"toy": exp}) == 1
    out = capsys.readouterr().out
    assert "2 already done (skipped), 2 to run" in out
    assert all(len(calls(c.run_dir(root))) == 1 for c in good)

    # a grid whose cells are all done exits 0 without starting workers
    only_good = make_experiment(methods=("good",))
    assert sweep.main(argv, experiments={"toy": only_good}) == 0
    assert "2 already done (skipped), 0 to run" in capsys.readouterr().out


def test_process_sweep_survives_a_worker_that_dies(tmp_path, capsys):
    """A cell that kills its worker process is found (rerun alone) and recorded; its neighbour finishes."""
    exp = make_experiment(methods=("good", "crash"), seeds=(0,))
    root = tmp_path / "runs"
    assert sweep.main(["toy", "--budget", "smoke", "--workers", "2", "--runs-root", str(root)],
                      experiments={"toy": exp}) == 1
    good, crash = exp.cells("smoke")
    assert runs.read_status(good.run_dir(root))["state"] == "done"
    st = runs.read_status(crash.run_dir(root))
    assert st["state"] == "failed" and "the worker process died" in st["message"]
    assert "the worker process died" in (crash.run_dir(root) / "error.txt").read_text()
    assert "1 done, 1 not done, of 2 cells" in capsys.readouterr().out


_SWEEP = """
import sys
from common import sweep
from verify.test_sweep import make_experiment
exp = make_experiment(methods=("sleep_a", "sleep_b"), seeds=(0,))
sys.exit(sweep.main(["toy", "--budget", "smoke", "--workers", "2", "--runs-root", sys.argv[1], "--backend", sys.argv[2]],
                    experiments={"toy": exp}))
"""


def _alive(pid: int) -> bool:
    """Whether any thread of process ``pid`` is still running: a killed multi-threaded worker (a Ray worker has
    dozens of threads) shows its leader as a zombie while its other threads, which hold its open files, are
    still tearing down."""
    def running(stat: Path) -> bool:
        try:
            return stat.read_text().split(") ")[1][0] != "Z"
        except (OSError, IndexError):
            return False
    try:
        threads = list(Path(f"/proc/{pid}/task").iterdir())
    except OSError:
        return False
    return any(running(t / "stat") for t in threads)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="parent-death signal is Linux's prctl")
@pytest.mark.parametrize("backend", ["process", "ray"])
def test_killing_the_sweep_kills_its_workers(tmp_path, backend):
    """A sweep killed with SIGKILL used to leave its process workers running their cells (racing a rerun);
    they now get the kernel's parent-death signal. A local Ray instance ends its task workers when
    its driver dies (checked here too)."""
    root = tmp_path / "runs"
    main = subprocess.Popen([sys.executable, "-c", _SWEEP, str(root), backend], cwd=REPO,
                            env={**os.environ, "PYTHONPATH": str(REPO)}, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        _kill_and_check(main, root)
    finally:  # Ray's dashboard and runtime-env agents outlive their driver (not workers): end them here
        try:
            os.killpg(main.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def _kill_and_check(main: subprocess.Popen, root: Path) -> None:
    pid_files = [c.run_dir(root) / "pid" for c in make_experiment(methods=("sleep_a", "sleep_b"), seeds=(0,))
                 .cells("smoke")]
    t0 = time.time()
    while not all(p.exists() for p in pid_files) and time.time() - t0 < 120:
        assert main.poll() is None
        time.sleep(0.05)
    workers = [int(p.read_text()) for p in pid_files]
    assert all(_alive(w) for w in workers) and main.pid not in workers
    main.send_signal(signal.SIGKILL)
    main.wait()
    t0 = time.time()
    while any(_alive(w) for w in workers) and time.time() - t0 < 30:
        time.sleep(0.05)
    assert not any(_alive(w) for w in workers), "sweep workers outlived the sweep"
    for p in pid_files:  # and their cells can be run again: the dead workers' locks are free
        _hold_within(p.parent, 30.0)


def _hold_within(run_dir: Path, seconds: float) -> None:
    """Take and release ``run_dir``'s lock, waiting up to ``seconds`` for it (the kernel frees a killed worker's
    lock when its last thread has closed its files, which :func:`_alive` waits for; the wait is a margin for a
    loaded machine). A lock still held after ``seconds`` fails the test (RunLockedError)."""
    t0 = time.time()
    while True:
        try:
            with runs.hold(run_dir):
                return
        except runs.RunLockedError:
            if time.time() - t0 > seconds:
                raise
            time.sleep(0.1)


def test_a_run_killed_before_its_first_checkpoint_starts_over(tmp_path, capsys):
    """A folder holding a run that died before any checkpoint (config.json, status "running") is run again
    in place with ``resume=True`` (the loops' ``open_run`` would refuse it otherwise); a folder whose
    config differs from the cell's is still refused, and left as it was."""
    exp = make_experiment(methods=("loop",), seeds=(0, 1))
    root = tmp_path / "runs"
    killed, changed = (c.run_dir(root) for c in exp.cells("smoke"))
    for d, cfg in ((killed, {"seed": 0, "total_env_steps": 30, "lr": 1e-3}), (changed, {"seed": 1, "lr": 0.5})):
        runs.atomic_write_json(d / "config.json", cfg)
        runs.write_status(d, "running")
    assert sweep.main(["toy", "--budget", "smoke", "--workers", "1", "--runs-root", str(root)],
                      experiments={"toy": exp}) == 1
    assert runs.read_status(killed)["state"] == "done" and calls(killed) == ["resume=True"]
    assert runs.read_status(changed)["state"] == "running"  # refused: the folder is left exactly as it was
    assert not (changed / "error.txt").exists()
    assert runs.read_json(changed / "config.json") == {"seed": 1, "lr": 0.5}
    out = capsys.readouterr()
    assert "done 1, failed 1" in out.out and "different config" in out.out + out.err


def test_a_cell_run_again_after_its_worker_was_killed_continues_that_run(tmp_path, monkeypatch):
    """The same job run a second time after its first attempt's process died with a checkpoint written (what a
    Ray task retried after its worker was killed does) resumes that run: whether to resume is decided when the
    cell starts, from its folder, not when the job was built for a new folder (it used to be refused with
    RunExistsError, leaving "running")."""
    for k in sweep.thread_env(1):  # run_cell sets the thread limits in this process: undone after the test
        monkeypatch.delenv(k, raising=False)
    (cell,) = make_experiment(methods=("once",), seeds=(0,)).cells("smoke")
    d = cell.run_dir(tmp_path)
    job = sweep.CellJob(cell, "smoke", RUN_FN, str(d), threads=1, capture_output=False, sys_path=tuple(sys.path))
    first = multiprocessing.get_context("spawn").Process(target=sweep.run_cell, args=(job,))
    first.start()
    first.join(120)
    assert first.exitcode == 3 and calls(d) == ["resume=False"]  # (else the second attempt below would exit pytest)
    assert runs.read_status(d)["state"] == "running" and runs.lock_holder(d)["pid"] == first.pid
    o = sweep.run_cell(job)
    assert (o.state, o.resumed) == ("done", True), o.message
    assert calls(d) == ["resume=False", "resume=True"] and runs.read_status(d)["state"] == "done"
    again = sweep.run_cell(job)  # a third attempt (a retry of a task that had finished) finds it done, runs nothing
    assert again.state == "done" and calls(d) == ["resume=False", "resume=True"]


@pytest.mark.parametrize("backend", ["process", "ray"])
def test_a_sweep_cell_whose_worker_is_killed_mid_run_is_resumed_by_its_retry(tmp_path, monkeypatch, capsys, backend):
    """A worker killed after the cell's first checkpoint: the process backend reruns the cell alone, Ray retries
    the task (max_retries=1); either way the second attempt continues the run in the folder the first left."""
    if backend == "ray":
        pytest.importorskip("ray", reason="ray is an optional extra (requirements/test.txt); not installed")
        monkeypatch.setenv("RAY_USAGE_STATS_ENABLED", "0")
        monkeypatch.setenv("RAY_AUTH_MODE", "disabled")
    exp = make_experiment(methods=("once",), seeds=(0,))
    root = tmp_path / "runs"
    rc = sweep.main(["toy", "--budget", "smoke", "--backend", backend, "--workers", "1", "--runs-root", str(root)],
                    experiments={"toy": exp})
    out = capsys.readouterr().out
    (cell,) = exp.cells("smoke")
    d = cell.run_dir(root)
    assert rc == 0, out + (d / "sweep.log").read_text()
    assert calls(d) == ["resume=False", "resume=True"] and runs.read_status(d)["state"] == "done"
    assert "1 done, 0 not done, of 1 cells" in out


def test_runs_of_another_budget_are_refused(tmp_path):
    exp = make_experiment()
    d = exp.cells("local")[0].run_dir(tmp_path)
    runs.write_meta(d, budget="smoke")
    with pytest.raises(SweepError, match="another budget than 'local'"):
        sweep.plan(exp, "local", tmp_path)


def test_ray_backend_two_cell_grid(tmp_path, monkeypatch, capsys):
    """The same kind of grid as Ray tasks on a local instance: one cell done, one recorded failed."""
    pytest.importorskip("ray", reason="ray is an optional extra (requirements/test.txt); not installed")
    monkeypatch.setenv("RAY_USAGE_STATS_ENABLED", "0")
    monkeypatch.setenv("RAY_AUTH_MODE", "disabled")
    exp = make_experiment(seeds=(0,))
    root = tmp_path / "runs"
    rc = sweep.main(["toy", "--budget", "smoke", "--backend", "ray", "--workers", "2", "--runs-root", str(root)],
                    experiments={"toy": exp})
    out = capsys.readouterr().out
    assert rc == 1, out
    good, bad = exp.cells("smoke")
    assert runs.read_status(good.run_dir(root))["state"] == "done"
    assert calls(good.run_dir(root)) == ["resume=False"]
    assert runs.read_status(bad.run_dir(root))["state"] == "failed"
    assert "ValueError: boom" in (bad.run_dir(root) / "error.txt").read_text()
    assert "ray backend" in out and "1 done, 1 not done, of 2 cells" in out


def test_a_local_ray_instance_binds_to_the_loopback_address(monkeypatch):
    """The sweep's (and asynchronous NAF's) local Ray instance reports 127.0.0.1 as its node's and its GCS's address,
    not the machine's network address."""
    ray = pytest.importorskip("ray", reason="ray is an optional extra (requirements/test.txt); not installed")
    monkeypatch.setenv("RAY_USAGE_STATS_ENABLED", "0")
    monkeypatch.setenv("RAY_AUTH_MODE", "disabled")
    assert not ray.is_initialized()
    assert sweep.init_ray(None, num_cpus=1, log=lambda _: None)
    try:
        nodes = ray.nodes()
        assert [n["NodeManagerAddress"] for n in nodes] == [sweep.LOOPBACK]
        assert ray.get_runtime_context().gcs_address.startswith(sweep.LOOPBACK + ":")
        assert ray.util.get_node_ip_address() == sweep.LOOPBACK
    finally:
        ray.shutdown()


# ----------------------------------------------------------------------------- failing fast, quietly


def _closed_port() -> int:
    import socket

    with socket.socket() as s:  # a port the kernel just handed out and nothing listens on once it is closed
        s.bind((sweep.LOOPBACK, 0))
        return s.getsockname()[1]


_DRIVER = """
import sys
sys.path.insert(0, sys.argv[1])
import jax.numpy as jnp
float(jnp.ones(2).sum())  # the driver has JAX running, as after importing the chapters' experiments
import test_sweep as T
from common import sweep
exp = T.make_experiment(methods=tuple(sys.argv[3].split(",")), seeds=(0,))
sys.exit(sweep.main(["toy", "--budget", "smoke", "--runs-root", sys.argv[2], *sys.argv[4:]], experiments={"toy": exp}))
"""


def _driver(tmp_path, methods: str, *args: str, timeout: float = 240) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]),
           "RAY_USAGE_STATS_ENABLED": "0", "RAY_AUTH_MODE": "disabled", "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}
    return subprocess.run([sys.executable, "-W", "default", "-c", _DRIVER, str(Path(__file__).parent),
                           str(tmp_path / "runs"), methods, *args],
                          check=False, cwd=REPO, env=env, capture_output=True, text=True, timeout=timeout)


def test_an_unreachable_ray_address_fails_at_once_in_one_line(tmp_path):
    """--address at a closed port: one ``error:`` line within seconds, before Ray is imported (no Ray warnings), and
    no run folder written; ``ray.init`` itself would retry the address for minutes."""
    t0 = time.monotonic()
    p = _driver(tmp_path, "good", "--backend", "ray", "--address", f"{sweep.LOOPBACK}:{_closed_port()}", timeout=60)
    took = time.monotonic() - t0
    assert p.returncode == 2, p.stdout + p.stderr
    assert took < 10, took
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: no Ray cluster reachable at '127.0.0.1:"), p.stderr
    assert not (tmp_path / "runs").exists()


@pytest.mark.parametrize("backend", ["process", "ray"])
def test_no_fork_warning_from_a_sweep_whose_driver_and_cells_run_jax(tmp_path, backend):
    """JAX warns "os.fork() was called" when a process that has JAX running forks: a Ray backend's ``ray.init``
    (Ray starts its programs through a ``preexec_fn``, which runs the at-fork hooks) after the driver imported the
    experiments. Neither the sweep's stderr nor a cell's sweep.log has it, on either backend; a cell's own fork
    still warns in its log (the check sees the warning where there is one)."""
    if backend == "ray":
        pytest.importorskip("ray", reason="ray is an optional extra (requirements/test.txt); not installed")
    p = _driver(tmp_path, "good,jax", "--backend", backend, "--workers", "2")
    assert p.returncode == 0, p.stdout + p.stderr
    assert "os.fork() was called" not in p.stderr + p.stdout, p.stderr
    logs = {c.method: (c.run_dir(tmp_path / "runs") / "sweep.log").read_text()
            for c in make_experiment(methods=("good", "jax"), seeds=(0,)).cells("smoke")}
    assert "os.fork() was called" not in logs["good"], logs["good"]
    assert "os.fork() was called" in logs["jax"], logs["jax"]  # the cell's own preexec_fn fork, in its own log
