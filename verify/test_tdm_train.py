"""Chapter 5 through the real loop: first updates pinned per method and a deterministic short run
(TDM, the dense DDPG baseline, the model-based baseline, HER, DDPG-sparse), TDM's checkpoint/resume,
the command line's errors, and the grids against the thesis's settings."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from common import runs
from common.config import ConfigError, replace
from common.loop import LoopConfig
from papers.tdm_iclr18 import experiments, hparams
from papers.tdm_iclr18.experiments import run_one, split
from verify import margins, pins

REPO = Path(__file__).resolve().parents[1]
TASK = "reacher7dof"
SMALL = pins.TDM_SMALL


def _loop(**kw):
    base = dict(total_steps=600, learning_starts=200, eval_every=200, eval_episodes=2, checkpoint_every=200,
                progress_every_s=0.0)
    return replace(LoopConfig(), {**base, **kw})


@pytest.fixture(scope="module", params=["tdm", "ddpg", "model_based", "her", "ddpg_sparse"])
def short_run(request, tmp_path_factory):
    d = tmp_path_factory.mktemp(request.param) / "run"
    run_one(TASK, 0, request.param, SMALL, _loop(), d, False, {"budget": "test"})
    return request.param, d


@pytest.mark.portable
@pytest.mark.parametrize("method", ["tdm", "ddpg", "model_based", "her", "ddpg_sparse"])
def test_first_updates_regression(method, tmp_path, num_regression):
    """Each method's first 40 updates through the real loop, pinned at a tolerance that holds across
    instruction sets (verify/pins.py; 600-step curves differed between CPU models)."""
    d = tmp_path / "run"
    pins.FIRST_UPDATES[f"tdm_{method}"](d)
    num_regression.check(pins.pin_values(d), basename=f"test_first_updates_regression_{method}",
                         default_tolerance={"rtol": pins.PIN_RTOL, "atol": pins.PIN_ATOL})


@pytest.mark.portable
@pytest.mark.timeout(1800)  # 400-540 s on one core of the idle 2-core machine: past the default 600 s beside other work
def test_tdm_gets_better_on_the_reacher(tmp_path):
    """TDM learns the 7-DoF reacher through the real loop: the "rlkit" configuration's point (I = 25, Eq. 5.9,
    Huber, 25% rollout goals) with per-update Polyak targets, 3,000 env steps; the best of the last three final
    distances is below margins.TDM_CEIL and margins.TDM_GAIN below the first evaluation (before any update; random
    actions: 0.85). Margins: verify/results/learning_margins.csv (``python -m verify.margins --cases tdm``: 5 seeds x
    {native, SSE4.2}, 0.11-0.33 against the ceiling 0.5)."""
    d = tmp_path / "run"
    margins.tdm_run(0, d)
    m = runs.read_metrics(d / "metrics.csv")
    s = margins.tdm_stats(m)
    assert margins.tdm_holds(s), (s, m["eval_final_distance"])


def test_short_run_is_deterministic_on_this_machine(short_run, tmp_path):
    """Each method's 600-step run again in the same session: bitwise-equal metrics and checkpoints."""
    method, d = short_run
    run_one(TASK, 0, method, SMALL, _loop(), tmp_path / "again", False, {"budget": "test"})
    pins.assert_same_run(d, tmp_path / "again")


def test_short_run_records_what_ran(short_run):
    method, d = short_run
    cfg = runs.read_json(d / "config.json")
    assert cfg["method"] == method and cfg["task"] == TASK
    if method == "tdm":  # the default configuration's task point (AUTHORS_CODE.md: tau_max 15, no reward scale)
        point = hparams.task_point(TASK)
        assert cfg["tdm"]["max_tau"] == point["max_tau"] == 15 and cfg["tdm"]["reward_scale"] == point["reward_scale"]
        assert cfg["agent"]["gamma"] == 1.0 and cfg["agent"]["batch_size"] == 64  # Eq. 5.5; the ICLR runs' batch
    if method == "model_based":  # run_mb: the normalization rollouts are random-action steps
        assert cfg["loop"]["random_steps"] == cfg["loop"]["learning_starts"] == 2 * 100


def test_tdm_resume_is_bitwise(tmp_path):
    """A TDM run killed after its first checkpoint and resumed equals an uninterrupted one."""
    full, part = tmp_path / "full", tmp_path / "part"
    run_one(TASK, 1, "tdm", SMALL, _loop(total_steps=400), full, False, {})
    run_one(TASK, 1, "tdm", SMALL, _loop(total_steps=400), part, False, {})
    # Simulate a kill after the step-200 checkpoint: drop the later one and mark the run running
    # (the loop truncates metrics.csv to the checkpoint's step when it resumes).
    ckpts = runs.list_checkpoints(part / "checkpoints")
    assert [runs.read_json(c)["step"] for c in ckpts] == [200, 400]
    for f in part.joinpath("checkpoints").glob(ckpts[-1].stem + ".*"):
        f.unlink()
    runs.write_status(part, "running")
    run_one(TASK, 1, "tdm", SMALL, _loop(total_steps=400), part, True, {})
    a, b = runs.read_metrics(full / "metrics.csv"), runs.read_metrics(part / "metrics.csv")
    for k in ("eval_return", "eval_final_distance", "critic_loss", "q_mean"):
        np.testing.assert_array_equal(a[k], b[k])


def _cli(*args):
    return subprocess.run([sys.executable, "papers/tdm_iclr18/train.py", *args], cwd=REPO, capture_output=True,
                          text=True, timeout=300)


@pytest.mark.parametrize("args, needle", [
    (["--method", "her2"], "unknown chapter-5 method 'her2'; known: ['ddpg', 'ddpg_sparse', 'her', 'model_based', 'tdm', "),
    (["--task", "reacher"], "unknown chapter-5 task 'reacher'"),
    (["--budget", "huge"], "unknown budget 'huge'; known: ['smoke', 'local', 'paper']"),
    (["--tdm.max-tau", "100"], "max_tau = 100 must be in [0, H - 1 = 99]"),
    (["--tdm.relabel", "uniform"], "relabel"),
])
def test_train_cli_bad_input(tmp_path, args, needle):
    p = _cli("--runs-root", str(tmp_path), *args)
    assert p.returncode == 2, p.stderr
    assert needle in p.stderr, p.stderr


def test_train_cli_smoke_writes_run_folder_and_curve(tmp_path):
    p = _cli("--budget", "smoke", "--runs-root", str(tmp_path))
    assert p.returncode == 0, p.stderr
    d = tmp_path / "tdm_iclr18" / "single" / TASK / "tdm" / "seed0"
    assert (d / "curve.png").stat().st_size > 0 and "final distance to the goal" in p.stdout
    assert runs.read_status(d)["state"] == "done"


def test_overrides_are_checked():
    assert split({"algo": "tdm", "tdm.max_tau": 3, "loop.total_steps": 9})[1]["tdm"] == {"max_tau": 3}
    with pytest.raises(ConfigError, match="must be 'algo'"):
        split({"critic_lr": 1e-3})


def test_grids_follow_the_thesis():
    e = experiments.EXPERIMENTS
    paper = e["fig_5_2"].grids["paper"]
    assert set(paper.tasks) == set(experiments.TASKS) and len(paper.seeds) == 3  # Fig. 5.2: 5 tasks, 3 seeds
    m = e["fig_5_3b"].methods
    taus = {m[v].configs("pusher2d")["tdm"].max_tau for v in e["fig_5_3b"].grids["paper"].methods}
    assert taus == {1, 5, 15, 50}  # the authors' Fig. 5.3b (tau_sweep.py @7bc11b74)
    assert m["tdm_scalar"].changes == {"tdm": {"vectorized": False}} and "tdm_scalar" in e["fig_5_3a"].grids["paper"].methods
    i_values = {m[v].configs("ant_pos")["ddpg"].updates_per_step for v in e["fig_b_1"].grids["paper"].methods}
    assert {1, 5, 10} <= i_values  # B.1.2's I grid
    t, d = hparams.tdm_configs("ant_pos", configuration="rlkit")
    assert (t.max_tau, t.reward_scale, d.updates_per_step) == (49, 10.0, 5)  # rlkit ant_position.py
    assert d.tau == 1e-3 and d.actor_hidden == (300, 300) and d.critic_action_layer == 0  # B.1.3, rlkit
    # rlkit's configuration: B.1.3's polyak 0.999 once per env step, Huber, 25% rollout goals
    assert d.target_every == 0 and d.actor_first and (t.loss, t.rollout_goal_fraction) == ("huber", 0.25)
    # the thesis text: squared error, every sample relabelled, Eq. 5.8, per-update targets, batch 128, ReLU
    t, d = hparams.tdm_configs("reacher7dof", configuration="thesis")
    assert (t.loss, t.rollout_goal_fraction, t.extraction) == ("mse", 0.0, "auto")
    assert (d.target_every, d.batch_size, d.critic_activation) == (1, 128, "relu")
    # the authors' ICLR runs (AUTHORS_CODE.md): per-update soft targets, batch 64, softplus critic, no reward scale
    t, d = hparams.tdm_configs("reacher7dof", configuration="iclr2018")
    assert (t.max_tau, t.reward_scale, t.extraction, d.updates_per_step) == (15, 1.0, "eq_5_9", 25)
    assert (d.target_every, d.tau, d.batch_size, d.critic_activation) == (1, 1e-3, 64, "softplus")
    t, d = hparams.tdm_configs("pusher2d", configuration="iclr2018")
    assert (t.max_tau, t.reward_scale, d.updates_per_step) == (5, 1.0, 5)
    assert hparams.loop_fields("iclr2018") == {"replay_capacity": 200_000, "learning_starts": 64, "eval_episodes": 10}
    local = dict(dict(e["fig_5_2"].grids["local"].method_overrides)["tdm"])
    assert "ddpg.updates_per_step" not in local  # the local budget is the authors' reacher run: the preset's I = 25
    assert local["loop.learning_starts"] == 64 and local["loop.eval_episodes"] == 10  # the configuration's loop
    with pytest.raises(ConfigError, match="unknown TDM configuration 'iclr'"):
        hparams.tdm_configs("reacher7dof", configuration="iclr")


def test_each_configuration_runs_with_its_own_loop_fields():
    """A single run of a named configuration takes that configuration's loop fields, not the default's."""
    rl = experiments.single_run_overrides("local", "tdm_rlkit")
    assert rl["loop.learning_starts"] == 1_000 and rl["loop.eval_episodes"] == 5 and "loop.replay_capacity" not in rl
    ic = experiments.single_run_overrides("local", "tdm_iclr2018")
    assert ic == experiments.single_run_overrides("local", "tdm")  # the default is the ICLR configuration
    assert experiments.METHODS["tdm"].configs("pusher2d") == experiments.METHODS["tdm_iclr2018"].configs("pusher2d")


def test_evaluate_cli_reloads_a_tdm_checkpoint(short_run, capsys):
    """papers.tdm_iclr18.evaluate rebuilds the run's TDM from config.json + checkpoint and evaluates it
    under both extractions; a non-TDM run folder is refused with exit code 2."""
    from papers.tdm_iclr18 import evaluate

    method, d = short_run
    rc = evaluate.main([str(d), "--extraction", "eq_5_9", "eq_5_8", "--candidates", "16", "--episodes", "1"])
    out, err = capsys.readouterr()
    if method != "tdm":
        assert rc == 2 and "not a TDM run" in err
        return
    assert rc == 0, err
    assert "task_goal (eq_5_9" in out and "reacher_free (eq_5_8, 16 candidates)" in out and "final distance" in out


def test_diagnose_experiments_on_a_checkpoint(short_run, tmp_path, capsys):
    """papers.tdm_iclr18.diagnose on a TDM run folder: the shares of each goal-component group sum to 1, the
    active fractions are fractions for every tau, and the Eq. 5.8 ranking plays candidates out in the simulator
    (the oracle's candidate is never worse than the argmax or the average); rows go to the CSV."""
    from papers.tdm_iclr18 import diagnose

    method, d = short_run
    if method != "tdm":
        pytest.skip("TDM run folders only")
    share = dict(diagnose.reward_share(str(d), None, batches=2))
    for kind in ("reward_share", "td_error_share"):
        total = sum(v for k, v in share.items() if k.startswith(kind))
        assert total == pytest.approx(1.0, rel=1e-5)
    dead = dict(diagnose.dead_units(str(d), None, batches=1))
    max_tau = hparams.task_point(TASK)["max_tau"]
    assert len(dead) == (max_tau + 1) * 2 * 2 and all(0.0 <= v <= 1.0 for v in dead.values())
    r = dict(diagnose.rank(str(d), None, episodes=1, candidates=8, every=50))
    assert r["states"] == 2
    assert r["true_dist[best candidate]"] <= min(r["true_dist[argmax score]"], r["true_dist[mean candidate]"]) + 1e-9
    out = tmp_path / "diag.csv"
    assert diagnose.main(["reward-share", str(d), "--csv", str(out)]) == 0
    assert "reward_share[tip xyz]" in out.read_text() and "reward-share: mean_l1_reward" in capsys.readouterr().out
    assert diagnose.main(["rank", str(tmp_path / "missing")]) == 2


def test_threads_flag_sets_xla_threads_for_the_run_and_restores_them(monkeypatch, tmp_path):
    """``--threads 1`` (the demo's default) hands the run the sweep worker's thread settings (sweep.thread_env) and
    puts the caller's environment back afterwards; ``--threads 0`` leaves XLA_FLAGS alone; a negative count is refused."""
    from common import sweep
    from papers.tdm_iclr18 import train

    seen = []

    def fake_run_one(*a, **k):
        seen.append(train.os.environ.get("XLA_FLAGS", ""))
        return {"env_steps": 0}

    import dataclasses

    monkeypatch.setattr(train, "METHODS", {**train.METHODS, "tdm": dataclasses.replace(train.METHODS["tdm"], run=fake_run_one)})
    monkeypatch.setattr(train, "plot_distance", lambda *a, **k: None)
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_max_isa=SSE4_2")
    base = ["--runs-root", str(tmp_path), "--budget", "smoke"]
    assert train.main(base) == 0
    assert seen[-1] == sweep.thread_env(1)["XLA_FLAGS"] and "intra_op_parallelism_threads=1" in seen[-1]
    assert "--xla_cpu_max_isa=SSE4_2" in seen[-1]  # the caller's flags are kept
    assert train.os.environ["XLA_FLAGS"] == "--xla_cpu_max_isa=SSE4_2"  # restored
    assert train.main([*base, "--threads", "0"]) == 0
    assert seen[-1] == "--xla_cpu_max_isa=SSE4_2"
    assert train.main([*base, "--threads", "-1"]) == 2
