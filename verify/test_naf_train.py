"""NAF training on a real chapter-3 task: it learns, NAF-P runs through the loop, its first updates are
pinned across CPU models, a short run is deterministic, and the chapter's command line reports bad input clearly."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from common import runs, tasks
from papers.naf_icml16.experiments import run_one
from verify import margins, pins

REPO = Path(__file__).resolve().parents[1]
TASK = "cartpole"  # Table 3.1 swing-up, 100-step episodes; random agent -2.15 (Table 3.2: -2.1)


_loop = margins.naf_loop


@pytest.mark.portable
def test_naf_gets_better(tmp_path):
    """35,000 updates (7,000 env steps at I = 5): the best of the last three evaluations beats the untrained
    first one by a margin every one of 5 seeds cleared under this CPU's code and under SSE4.2 code
    (verify/results/learning_margins.csv); one final evaluation of one seed is not robust."""
    m, s = margins.run_case("naf", 0, tmp_path / "run")
    assert margins.naf_holds(s), (s, m["eval_return"])
    assert np.all(np.isfinite(m["loss"])) and np.all(np.isfinite(m["log_l_diag_max"]))


@pytest.mark.portable
def test_naf_first_updates_regression(tmp_path, num_regression):
    """NAF's first 40 updates through the real loop, pinned at a tolerance that holds across instruction
    sets (verify/pins.py)."""
    pins.FIRST_UPDATES["naf"](tmp_path / "run")
    pins.check_first_updates(num_regression, tmp_path / "run")


def test_naf_short_run_is_deterministic_on_this_machine(tmp_path):
    cfg = _loop(total_steps=1500, eval_every=500, eval_episodes=1, checkpoint_every=500)
    pins.assert_deterministic(lambda d: run_one(TASK, 0, "naf", {}, cfg, d, False, {}), tmp_path)


def test_naf_p_runs_through_the_loop(tmp_path):
    """NAF-P with the precision noise on from step 300: finite losses, the run completes."""
    d = tmp_path / "run"
    row = run_one(TASK, 0, "naf_p", {"precision_start": 300, "hidden": (32, 32)},
                  _loop(total_steps=800, learning_starts=200, eval_every=400, eval_episodes=1), d, False, {})
    assert int(row["env_steps"]) == 800
    assert np.all(np.isfinite(runs.read_metrics(d / "metrics.csv")["loss"]))
    assert runs.read_json(d / "config.json")["agent"]["precision_noise"] is True


@pytest.mark.parametrize("args, needle", [
    (["--method", "nafx"], "unknown chapter-3 method 'nafx'; known: ['ddpg', "),
    (["--task", "HalfCheetah-v5"], "unknown chapter-3 task 'HalfCheetah-v5'"),
    (["--experiment", "table_9"], "unknown experiment 'table_9'"),
    (["--method", "imr-gp"], "'imr-true', 'imr-true-bn0'"),  # the typed table's names, no grammar
    (["--method", "imr-tvlg", "--task", "reacher", "--ddpg.tau", "0.1"], "--ddpg.tau does not apply to method 'imr-tvlg'"),
    (["--task", "reacher_single", "--method", "naf"], "is for the Algorithm 2 methods"),
])
def test_train_cli_bad_input(tmp_path, args, needle):
    r = subprocess.run([sys.executable, "papers/naf_icml16/train.py", "--runs-root", str(tmp_path), *args],
                       cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    assert needle in r.stderr


def test_experiment_grids_match_the_thesis():
    from papers.naf_icml16.experiments import EXPERIMENTS, TABLE_3_2_NUMBERS, loop_overrides

    assert len(TABLE_3_2_NUMBERS) == 20  # Table 3.2: ten domains x (DDPG, NAF)
    assert TABLE_3_2_NUMBERS[("peg", "naf")] == {"best_return": -0.438, "episodes_to_within": 130}
    assert TABLE_3_2_NUMBERS[("cheetah", "ddpg")] == {"best_return": 8.23, "episodes_to_within": 1590}
    local = EXPERIMENTS["table_3_2"].cells("local")
    assert {(c.task, c.method) for c in local} == {(t, m) for t in ("cartpole", "reacher", "peg") for m in ("ddpg", "naf")}
    assert len(local) == 30  # 3 tasks x 2 methods x 5 seeds
    steps = {c.task: c.overrides_dict["loop.total_steps"] for c in local}
    assert steps == {"cartpole": 20_000, "reacher": 30_000, "peg": 20_000}
    paper = EXPERIMENTS["table_3_2"].cells("paper")
    assert all(c.overrides_dict["loop.total_steps"] == 3000 * tasks.spec(c.task).horizon for c in paper)
    assert loop_overrides("paper", "cheetah")["loop.eval_every"] == 10 * tasks.spec("cheetah").horizon
    sweep = EXPERIMENTS["sweep_3_3_1"].grids["local"]
    assert len(sweep.methods) == 18 + 18  # NAF and DDPG at all 18 points (batch norm on and off)
    ddpg_bn = [c for c in EXPERIMENTS["sweep_3_3_1"].cells("local") if c.method.startswith("ddpg-bn1")]
    assert len(ddpg_bn) == 9 and all(EXPERIMENTS["sweep_3_3_1"].methods[c.method].configs(c.task)["ddpg"].batch_norm
                                     for c in ddpg_bn)
    naf_p = [c for c in EXPERIMENTS["fig_3_3"].cells("local") if c.method == "naf_p"]
    assert naf_p and all(c.overrides_dict["loop.total_steps"] == 70_000 for c in naf_p)  # past the 50,000 switch


def test_stability_table_final_and_worst_late(tmp_path):
    from papers.naf_icml16.experiments import EXPERIMENTS
    from papers.naf_icml16.stability import table
    from verify.test_report import rows_from, write_run

    exp = EXPERIMENTS["table_3_2"]
    curves = {0: [-2.0, -1.0, -0.5, -0.9, -0.6, -0.7, -0.4], 1: [-2.0, -1.5, -1.0, -0.8, -3.0, -0.9, -0.6]}
    for seed, ret in curves.items():
        write_run(tmp_path, exp, "peg", "naf", seed, rows_from(ret))
    write_run(tmp_path, exp, "peg", "ddpg", 0, rows_from([-1.0, -2.0]), state="running")  # not done: left out
    out = table("table_3_2", "local", str(tmp_path))
    row = [line for line in out.splitlines() if line.startswith("| peg | naf |")]
    # final: mean(-0.4, -0.6) = -0.5, sample std 0.141; worst of the last 5: mean(-0.9, -3.0) = -1.95
    assert row == ["| peg | naf | 2 | -0.5 ± 0.141 [-0.6, -0.4] | -1.95 ± 1.48 [-3, -0.9] |"], out
    assert "ddpg" not in out


def test_train_cli_runs_algorithm_2_on_the_single_target_reacher(tmp_path):
    """``--method imr-tvlg-gmm --task reacher_single``: Algorithm 2 with fitted TVLG imagination under the GMM
    prior (the prior's last real episodes are checkpointed), NAF with batch norm."""
    r = subprocess.run([sys.executable, "papers/naf_icml16/train.py", "--runs-root", str(tmp_path), "--task",
                        "reacher_single", "--method", "imr-tvlg-gmm", "--budget", "smoke", "--mb.rollout-length", "3"],
                       cwd=REPO, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    d = tmp_path / "naf_icml16" / "single" / "reacher_single" / "imr-tvlg-gmm" / "seed0"
    cfg = runs.read_json(d / "config.json")
    assert cfg["task"] == "reacher" and cfg["task_kwargs"] == {"single_target": True}
    assert cfg["mb"]["model"] == "tvlg" and cfg["mb"]["rollout_length"] == 3 and cfg["agent"]["batch_norm"] is True
    assert cfg["mb"]["tvlg"]["prior"] == "gmm"
    m = runs.read_metrics(d / "metrics.csv")
    assert m["fictional_updates"][-1] > 0 and (d / "curve.png").exists()
    arrays, info = runs.latest_checkpoint(d / "checkpoints")  # step 600: 6 episodes, one refit after 5
    assert info["windows"]["H"] == 6 and arrays["mb/H/0005/states"].shape == (101, arrays["mb/B/0000/states"].shape[1])


def test_algorithm_2_and_async_grids():
    from common.config import ConfigError
    from papers.naf_icml16.async_naf import workers_of
    from papers.naf_icml16.experiments import ALGORITHM_2, EXPERIMENTS, METHODS, TABLE_3_3_NUMBERS, base_task

    def alg2(name, task="reacher_single"):  # (record's label, model, the fields that differ from the label's presets)
        c = ALGORITHM_2[name].configs(task)
        return c["mb"].model, c["mb"].imagination_off_episode, c["mb"].tvlg.prior, c["naf"].batch_norm

    assert alg2("naf") == alg2("naf_mb-true") == ("true", None, "none", True)
    assert ALGORITHM_2["naf"].configs("reacher_single")["mb"].rollout_length == 0  # NAF alone: no imagination
    assert alg2("imr_ilqg_0.5-tvlg") == ("tvlg", None, "none", True)
    assert ALGORITHM_2["imr_ilqg_0.5-tvlg"].configs("reacher")["mb"].ilqg_fraction == 0.5
    assert alg2("imr-tvlg-off20") == ("tvlg", 20, "none", True)
    assert alg2("naf-bn0") == ("true", None, "none", False)
    assert alg2("imr-tvlg-gmm-bn0") == ("tvlg", None, "gmm", False)
    assert ALGORITHM_2["naf-bnjoint"].configs("reacher")["naf"].bn_target_mode == "joint"
    assert ALGORITHM_2["imr-true-mix"].configs("reacher")["mb"].mix_minibatches
    # typed methods, no name grammar: a name that is not in the table is an error naming the known ones
    for bad in ("imr-true-gmm", "naf-gmm", "imr-true-bn2", "imr-gp", "naf-off20"):
        assert bad not in ALGORITHM_2 and bad not in METHODS
    from common.methods import lookup
    with pytest.raises(ConfigError, match="unknown chapter-3 method 'imr-gp'; known: .*'imr-tvlg'"):
        lookup(METHODS, "imr-gp", "chapter-3")
    with pytest.raises(ConfigError, match="runs on"):
        METHODS["naf"].configs("reacher_single")  # Algorithm 1 runs on the ten Table 3.1 domains
    # every grid's method is in its experiment's table (common.sweep.Experiment checks it when built)
    assert all(set(g.methods) <= set(e.methods) for e in EXPERIMENTS.values() if e.methods for g in e.grids.values())
    assert base_task("reacher_single") == ("reacher", {"single_target": True}) and base_task("peg") == ("peg", {})
    # Table 3.3: 3 domains x 5 columns; ImR,1 on reacher: -0.548 after 90 episodes
    assert len(TABLE_3_3_NUMBERS) == 15
    assert TABLE_3_3_NUMBERS[("reacher", "imr_ilqg_1-true")] == {"best_return": -0.548, "episodes_to_within": 90}
    assert TABLE_3_3_NUMBERS[("canada2d", "imr_ilqg_0.5-true")] == {"best_return": -5.88, "episodes_to_within": 140}
    paper = EXPERIMENTS["table_3_3"].cells("paper")
    assert {c.task for c in paper} == {"reacher", "canada2d", "cheetah"} and len(paper) == 75
    assert all(c.overrides_dict.get("mb.ilqg_replan_every") == 10 for c in paper if "ilqg" in c.method)  # MPC
    local = EXPERIMENTS["fig_3_4"].cells("local")
    eps = {c.method: c.overrides_dict["loop.total_steps"] // 100 for c in local}
    assert eps == {"naf": 200, "imr-true": 60, "imr-tvlg": 60, "imr-tvlg-off20": 60, "naf-bn0": 200,
                   "imr-true-bn0": 60, "imr-tvlg-bn0": 60, "imr-nn-bn0": 60, "ilqg_0.5-true-bn0": 100,
                   "imr_ilqg_0.5-true-bn0": 60, "imr-tvlg-gmm-bn0": 60, "imr-tvlg-gmm": 60, "imr-tvlg-pool20": 60,
                   "imr-tvlg-l5": 60, "imr-tvlg-gmm-l5": 60, "imr-tvlg-pool20-l5": 60} and len(local) == 80  # 16 x 5
    # the three TVLG fits at l = 10 and l = 5, batch norm on (its target mode fixed)
    fits = {m: EXPERIMENTS["fig_3_4"].methods[m].configs("reacher_single")["mb"] for m in eps if m.startswith("imr-tvlg")}
    assert {m: (f.rollout_length, f.tvlg.prior, f.tvlg.pool_episodes) for m, f in fits.items() if "bn0" not in m
            and "off20" not in m} == {"imr-tvlg": (10, "none", 0), "imr-tvlg-gmm": (10, "gmm", 0),
                                      "imr-tvlg-pool20": (10, "none", 20), "imr-tvlg-l5": (5, "none", 0),
                                      "imr-tvlg-gmm-l5": (5, "gmm", 0), "imr-tvlg-pool20-l5": (5, "none", 20)}
    f34 = EXPERIMENTS["fig_3_4"].cells("paper")
    assert ("gripper_single", "imr-tvlg") in {(c.task, c.method) for c in f34}
    assert ("gripper_single", "ilqg_0.5-true") not in {(c.task, c.method) for c in f34}
    f37 = EXPERIMENTS["fig_3_7"].cells("local")
    assert sorted({workers_of(c.method) for c in f37}) == [1, 2, 4] and len(f37) == 30  # (3 async + 3 sync) x 5 seeds
    assert all(c.overrides_dict["async.time_scale"] == 1.0 for c in f37)  # the robots' 20 Hz / 100 Hz
    with pytest.raises(ConfigError, match="unknown asynchronous NAF method 'w0'; known: \\['w1', 'w1-ray', 'w1-sync', 'w2'"):
        workers_of("w0")
