"""``python -m common.sweep EXPERIMENT --budget B --plan``: each cell's env steps (its method's resolved loop config),
its estimated worker-hours from a table of measured rates, the totals and the wall time on N workers; nothing runs.
A (paper, task, method) the table has no rate for says "no measured rate" and is left out of the hours."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path

import pytest

from common import sweep
from common.loop import LoopConfig
from common.methods import Method
from common.sweep import Experiment, Grid, Metric

REPO = Path(__file__).resolve().parents[1]


def _method(name: str) -> Method:
    return Method(name, lambda *a: {}, lambda task: {"loop": LoopConfig(total_steps=1_000)})


def _experiment() -> Experiment:
    # fast: 7,200 env steps (the grid's), slow: 3,600 (its method's override wins), odd: the method's preset 1,000
    grid = Grid(("point", "arm"), ("fast", "slow", "odd"), (0, 1), overrides={"loop.total_steps": 7_200},
                method_overrides={"slow": {"loop.total_steps": 3_600}, "odd": {"loop.total_steps": 1_000}},
                exclude=(("arm", "odd"),))
    methods = {m: _method(m) for m in ("fast", "slow", "odd")}
    return Experiment("toyplan", "testpaper", "test_sweep:dispatch_run", {"smoke": grid}, Metric("final_distance"),
                      methods=methods)


def _table(tmp_path: Path) -> Path:
    path = tmp_path / "throughput.csv"
    rows = [("testpaper", "point", "fast", "2.0"),  # 7,200 / 2 = 3,600 s = 1 h
            ("testpaper", "arm", "fast", "4.0"),  # 0.5 h
            ("testpaper", "point", "sl*", "0.5"),  # a family pattern: 3,600 / 0.5 = 2 h
            ("otherpaper", "arm", "slow", "9.0")]  # another paper's: not used
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["paper", "task", "method", "env_steps_per_s", "runs", "sharing", "machine", "date", "source"])
        w.writerows([(*r, "1", "two runs on two cores", "a test VM", "2026-01-01", "made up for the test") for r in rows])
    return path


def test_plan_prints_each_cell_its_hours_and_the_totals_on_n_workers(tmp_path, capsys):
    exp = _experiment()
    assert sweep.main(["toyplan", "--budget", "smoke", "--plan", "--workers", "2", "--throughput", str(_table(tmp_path)),
                       "--runs-root", str(tmp_path / "runs")], experiments={"toyplan": exp}) == 0
    out = capsys.readouterr().out
    rows = {tuple(line.split()[:3]): line.split()[3:] for line in out.splitlines()
            if line.split()[:1] in (["point"], ["arm"])}
    assert rows == {
        ("point", "fast", "0"): ["7,200", "2.0", "1.00"], ("point", "fast", "1"): ["7,200", "2.0", "1.00"],
        ("point", "slow", "0"): ["3,600", "0.5", "2.00"], ("point", "slow", "1"): ["3,600", "0.5", "2.00"],
        ("point", "odd", "0"): ["1,000", "no", "measured", "rate"], ("point", "odd", "1"): ["1,000", "no", "measured", "rate"],
        ("arm", "fast", "0"): ["7,200", "4.0", "0.50"], ("arm", "fast", "1"): ["7,200", "4.0", "0.50"],
        ("arm", "slow", "0"): ["3,600", "no", "measured", "rate"], ("arm", "slow", "1"): ["3,600", "no", "measured", "rate"],
    }
    assert "total: 10 cells, 45,200 env steps" in out
    # 1 + 1 + 2 + 2 + 0.5 + 0.5 = 7 worker-hours; on 2 workers, longest first: {2, 1, 0.5} and {2, 1, 0.5}
    assert "measured: 6 cells, 7.0 worker-hours; on 2 workers: 3.5 h wall time" in out
    assert "no measured rate: 4 cells (2 task/method pairs), not in the hours: arm/slow, point/odd" in out
    assert "made up for the test" in out and "9.0" not in out
    assert not (tmp_path / "runs").exists()  # nothing ran, nothing was written
    assert sweep.main(["toyplan", "--budget", "smoke", "--plan", "--workers", "1", "--methods", "fast",
                       "--throughput", str(_table(tmp_path))], experiments={"toyplan": exp}) == 0
    out = capsys.readouterr().out
    assert "4 cells" in out and "measured: 4 cells, 3.0 worker-hours; on 1 worker: 3.0 h wall time" in out


def test_plan_resolves_a_cells_steps_without_a_method_table_from_the_grid(tmp_path):
    exp = Experiment("bare", "testpaper", "test_sweep:dispatch_run",
                     {"smoke": Grid(("point",), ("fast", "nosteps"), (0,), method_overrides={
                         "fast": {"loop.total_steps": 7_200}})}, Metric("final_distance"))
    fast, nosteps = exp.cells("smoke")
    assert sweep.cell_env_steps(exp, fast) == 7_200 and sweep.cell_env_steps(exp, nosteps) is None
    lines = sweep.compute_plan(exp, "smoke", exp.cells("smoke"), 3, sweep.load_throughput(_table(tmp_path)))
    assert "total: 2 cells, 7,200 env steps (1 cells' unknown)" in lines
    assert any(line.startswith("measured: 1 cells, 1.0 worker-hours; on 3 workers: 1.0 h") for line in lines)


@pytest.mark.parametrize("argv, message", [
    (["nope", "--budget", "smoke", "--plan"], "error: unknown experiment 'nope'; known experiments: toyplan"),
    (["toyplan", "--budget", "huge", "--plan"], "error: unknown budget 'huge'; budgets are smoke, local, paper"),
    (["toyplan", "--budget", "paper", "--plan"], "error: experiment 'toyplan' defines no 'paper' budget; it has smoke"),
    (["toyplan", "--budget", "smoke", "--plan", "--throughput", "/nonexistent/t.csv"],
     "error: cannot read the throughput table /nonexistent/t.csv: No such file or directory"),
])
def test_plan_of_an_unknown_experiment_or_budget_is_one_line(capsys, argv, message):
    assert sweep.main(argv, experiments={"toyplan": _experiment()}) == 2
    captured = capsys.readouterr()
    assert captured.err.strip() == message and captured.out == ""


def test_the_committed_throughput_table_is_sourced_and_plans_a_real_grid():
    """Every row of common/results/throughput.csv names its machine, date and source; ``--plan`` of Fig. 5.2's paper
    grid uses its chapter-5 rates (and says where it has none) without running anything."""
    rows = sweep.load_throughput()
    assert rows and all(r["machine"] and r["date"] and r["source"] and r["sharing"] for r in rows)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    p = subprocess.run([sys.executable, "-m", "common.sweep", "fig_5_2", "--budget", "paper", "--plan", "--workers", "2"],
                       check=False, cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert "total: 75 cells, 37,500,000 env steps" in p.stdout
    assert "reacher7dof      tdm" in p.stdout and "no measured rate: 45 cells" in p.stdout
