"""Chapter 4 through the real batch loop: TRPO and Q-Prop learn InvertedPendulum-v5, a killed run
resumes bitwise, the command line's errors, and the grids and presets against the thesis."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from common import runs
from common.config import ConfigError
from papers.qprop_ipg import experiments, hparams, loop
from papers.qprop_ipg.hparams import ipg_config
from verify import margins, pins

REPO = Path(__file__).resolve().parents[1]
PENDULUM = "InvertedPendulum-v5"
SMALL = margins.QPROP_SMALL


def _run(method, d, iters, seed=0, resume=False, **kw):
    cfg = ipg_config(PENDULUM, method, **{**SMALL, **kw})
    lcfg = loop.BatchLoopConfig(total_steps=cfg.batch_size * iters, eval_every_iterations=2, eval_episodes=2,
                                checkpoint_every_iterations=2, progress_every_s=0.0)
    loop.run_ipg(PENDULUM, cfg, lcfg, d, seed, {"budget": "test"}, resume=resume)
    return runs.read_metrics(d / "metrics.csv")


@pytest.mark.portable
@pytest.mark.parametrize("method", list(margins.QPROP_FLOORS))
def test_learns_inverted_pendulum(method, tmp_path):
    """20 policy iterations of 1,000 steps: the stochastic policy's average return (reward 1 per upright
    step) rises from the random level (~4) past a floor, on the mean over margins.QPROP_SEEDS; the floor
    and the seeds are set from 5 seeds under this CPU's code and under SSE4.2 code (verify/margins.py,
    verify/results/learning_margins.csv: one Q-Prop run of ten stayed at the random level)."""
    stats = []
    for seed in margins.QPROP_SEEDS[method]:
        m, s = margins.run_case(method, seed, tmp_path / f"{method}-{seed}")
        stats.append(s)
        assert stats[-1]["first"] < 10.0, m["train_return"]
        assert np.all(m["kl"] <= 0.01 + 1e-6)  # every accepted step inside the trust region (delta = 0.01)
    assert np.mean([s["last2_mean"] for s in stats]) > margins.QPROP_FLOORS[method], stats


@pytest.mark.parametrize("method", ["qprop-rand"])
def test_resume_is_bitwise(method, tmp_path):
    """A run killed after its iteration-2 checkpoint and resumed equals an uninterrupted one
    (policy, critic, replay, baseline, key, exploration and env generators are all checkpointed)."""
    kw = {"batch_size": 500, "critic_updates_ratio": 0.2}
    full, part = tmp_path / "full", tmp_path / "part"
    a = _run(method, full, 4, seed=3, **kw)
    _run(method, part, 4, seed=3, **kw)
    ckpts = runs.list_checkpoints(part / "checkpoints")
    assert len(ckpts) == 2  # iterations 2 and 4 (whole episodes: env steps are not round)
    for f in part.joinpath("checkpoints").glob(ckpts[-1].stem + ".*"):
        f.unlink()
    runs.write_status(part, "running")
    b = _run(method, part, 4, seed=3, resume=True, **kw)
    for k in ("train_return", "eval_return", "critic_loss", "surr_before", "kl", "signal_std"):
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    pins.assert_same_checkpoint(full, part)


def _cli(*args):
    return subprocess.run([sys.executable, "papers/qprop_ipg/train.py", *args], cwd=REPO, capture_output=True,
                          text=True, timeout=300)


def test_cli_errors_name_the_allowed_values():
    r = _cli("--method", "q-prop")
    assert r.returncode == 2 and "unknown chapter-4 method 'q-prop'" in r.stderr and "qprop-pi" in r.stderr
    r = _cli("--task", "HalfCheetah-v1")
    assert r.returncode == 2 and "HalfCheetah-v5" in r.stderr
    r = _cli("--budget", "huge")
    assert r.returncode == 2 and "smoke" in r.stderr


def test_cli_smoke_run(tmp_path):
    r = _cli("--budget", "smoke", "--method", "ipg_cv_nu0.2-pi", "--runs-root", str(tmp_path))
    assert r.returncode == 0, r.stderr[-2000:]
    d = tmp_path / "qprop_ipg" / "single" / "HalfCheetah-v5" / "ipg_cv_nu0.2-pi" / "seed0"
    cfg = runs.read_json(d / "config.json")
    assert cfg["ipg"]["nu"] == 0.2 and cfg["ipg"]["cv"] == "reparam" and cfg["ipg"]["step_size"] == 0.1
    assert (d / "curve.png").exists() and runs.read_status(d)["state"] == "done"


def test_config_errors():
    with pytest.raises(ConfigError, match="needs cv='taylor'"):
        hparams.IPGConfig(eta="conservative")
    with pytest.raises(ConfigError, match="only nu = 1"):
        hparams.IPGConfig(nu=0.5, exploration="ou")
    with pytest.raises(ConfigError, match=r"nu.*\[0.0, 1.0\]"):
        hparams.IPGConfig(nu=1.5)
    with pytest.raises(ConfigError, match="unknown chapter-4 method"):
        ipg_config("HalfCheetah-v5", "ddpg-pi")


def test_presets_are_table_4_1_and_a_4_1():
    """Table 4.1 / 4.2 rows and A.4.1's per-domain values."""
    t = ipg_config("HalfCheetah-v5", "trpo-pi")
    assert (t.nu, t.cv, t.uses_critic) == (0.0, "none", False)
    q = ipg_config("HalfCheetah-v5", "qprop-pi")
    assert (q.nu, q.cv, q.eta, q.beta) == (0.0, "taylor", "conservative", "pi")
    a = ipg_config("HalfCheetah-v5", "ipg_nu1-rand")
    assert (a.nu, a.beta, a.n_beta) == (1.0, "rand", 5000)
    assert (t.step_size, t.critic_lr, t.gae_lambda, t.batch_size) == (0.1, 1e-4, 0.97, 5000)
    assert ipg_config("Walker2d-v5", "qprop-pi").critic_lr == 1e-3
    assert ipg_config("Ant-v5", "qprop-pi").step_size == 0.01
    assert ipg_config("Humanoid-v5", "qprop-pi").batch_size == 10_000
    assert q.critic_batch == 64 and q.critic_tau == 0.001 and q.replay_capacity == 1_000_000 and q.critic_steps == 5000
    f = ipg_config("HalfCheetah-v5", "ipg_beta_last30000")
    assert (f.nu, f.cv, f.beta, f.n_beta) == (0.0, "taylor", "last", 30_000)


def test_grids_match_the_thesis():
    t = experiments.EXPERIMENTS["table_4_2"]
    paper = t.cells("paper")
    assert {c.task for c in paper} == set(experiments.TASKS)
    assert len({c.method for c in paper}) == 9 and "trpo-rand" not in {c.method for c in paper}  # TRPO: N.A.
    assert {c.seed for c in paper} == {0, 1, 2}  # 4.4: three seeds
    assert t.paper_numbers[("HalfCheetah-v5", "ipg_nu1-rand")]["max_average_return"] == 4767
    assert t.paper_numbers[("Humanoid-v5", "ipg_cv_nu0.2-pi")]["max_average_return"] == 1651
    assert t.paper_numbers[("Walker2d-v5", "trpo-pi")]["max_average_return"] == 1487
    assert len(t.paper_numbers) == 36
    assert t.metric.budget == 10_000_000  # "the first 10000 episodes" of 1,000 steps
    local = t.cells("local")
    assert {c.method for c in local} == set(experiments.LOCAL_TABLE_METHODS) and len(local) == 45 + 15  # 9 x 5 seeds
    assert {c.method for c in local if c.task == "Ant-v5"} == {"trpo-pi", "qprop-pi", "ipg_nu0.2-pi"}  # + 3 x 5 on Ant
    assert all(c.overrides_dict["loop.total_steps"] == 500_000 for c in local)
    b = experiments.EXPERIMENTS["fig_4_1b"]
    assert "ddpg" in {c.method for c in b.cells("paper")}
    ddpg_local = [c for c in b.cells("local") if c.method == "ddpg"]  # cut to 100k steps (RESULTS.md)
    assert len(ddpg_local) == 5 and all(c.overrides_dict["loop.total_steps"] == 100_000 for c in ddpg_local)
    assert all(c.overrides_dict["loop.total_steps"] == 500_000 for c in b.cells("local") if c.method != "ddpg")
    assert experiments.single_run_overrides("local", "ddpg")["loop.total_steps"] == 100_000
