"""Batch norm in NAF: train and eval modes agree once the running statistics have converged; each
named option does what it claims (``bn_layers = "hidden"``: one batch norm fewer, V's train-mode batch mean no
longer pinned; ``bn_target_mode = "train"`` / ``"joint"``: the target against a numpy computation with batch
statistics; ``mix_minibatches``: the stated real rows per minibatch, through the compiled update); the
diagnostics by hand, bitwise neutral on the learning, and logged by both loops."""

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from common import runs
from common.config import ConfigError, replace
from common.loop import LoopConfig, metric_zeros
from common.nets import BN_EPS
from common.replay import replay_add_batch, replay_init
from papers.naf_icml16.hparams import NAFConfig
from papers.naf_icml16.mb_loop import MBCarry, make_mb_step_fns, mix_minibatches, real_rows_per_minibatch
from papers.naf_icml16.naf import NAF
from verify.test_naf import _batch, _f32, _init, _jitter, _random_stats

tmap = jax.tree_util.tree_map
leaves = jax.tree_util.tree_leaves


def _agent(obs_dim=4, act_dim=2, **kw):
    return NAF(NAFConfig(**{"hidden": (16, 16), "batch_norm": True, **kw}), obs_dim, act_dim)


def _state(agent, seed=0):
    """Online and target parameters far from the init (scales and offsets too), running statistics far from (0, 1)."""
    st = _init(agent, seed)
    return st._replace(params=_jitter(st.params, seed + 1, 0.3), target=_jitter(st.params, seed + 2, 0.3),
                       stats=_random_stats(st.stats, seed + 3), target_stats=_random_stats(st.stats, seed + 4))


def _np_net(net, x, stats=None):
    """float64 MLP (ReLU hidden, linear output) with batch norm on the inputs of its first len(bn) layers: the
    batch's mean and biased variance if ``stats`` is None (train mode), else the running ones (eval mode)."""
    h = np.asarray(x, np.float64)
    for i, layer in enumerate(net["layers"]):
        if i < len(net["bn"]):
            m, v = (h.mean(0), h.var(0)) if stats is None else (np.asarray(stats[i]["mean"], np.float64),
                                                                 np.asarray(stats[i]["var"], np.float64))
            h = (h - m) / np.sqrt(v + BN_EPS) * np.asarray(net["bn"][i]["scale"]) + np.asarray(net["bn"][i]["offset"])
        h = h @ np.asarray(layer["w"], np.float64) + np.asarray(layer["b"], np.float64)
        if i < len(net["layers"]) - 1:
            h = np.maximum(h, 0.0)
    return h


def _np_bn_inputs(net, x):
    """The inputs of the batch norms of ``net`` in train mode (float64), as :func:`_np_net` computes them."""
    h, out = np.asarray(x, np.float64), []
    for i, layer in enumerate(net["layers"][:len(net["bn"])]):
        out.append(h)
        h = (h - h.mean(0)) / np.sqrt(h.var(0) + BN_EPS) * np.asarray(net["bn"][i]["scale"]) + np.asarray(net["bn"][i]["offset"])
        h = np.maximum(h @ np.asarray(layer["w"], np.float64) + np.asarray(layer["b"], np.float64), 0.0)
    return out


# ---------------------------------------------------------------------------------------- (i) modes converge
@pytest.mark.parametrize("variant", [{}, {"bn_layers": "hidden"}, {"shared_torso": True}], ids=["all", "hidden", "shared"])
def test_train_and_eval_modes_agree_once_running_statistics_converge(variant):
    """The same batch in train mode 300 times (bn_decay 0.9: 0.9^300 ~ 2e-14 of the initial statistics left): the
    running statistics are then that batch's, layer by layer, and eval mode gives train mode's V, mu and L."""
    agent = _agent(obs_dim=5, act_dim=3, bn_decay=0.9, **variant)
    st = _state(agent)
    obs = _f32(1.5 * np.random.default_rng(7).standard_normal((32, 5)) + 0.7)

    @jax.jit
    def run(params, stats):
        eval0 = agent.outputs(params, stats, obs)[:3]
        stats = jax.lax.fori_loop(0, 300, lambda _, s: agent.outputs(params, s, obs, train=True)[3], stats)
        return eval0, agent.outputs(params, stats, obs, train=True)[:3], agent.outputs(params, stats, obs)[:3]

    eval0, train, evaled = run(st.params, st.stats)
    for name, a, b, c in zip(("V", "mu", "L"), eval0, train, evaled, strict=True):
        np.testing.assert_allclose(np.asarray(c), np.asarray(b), atol=1e-4, rtol=1e-4, err_msg=name)
        assert np.max(np.abs(np.asarray(a) - np.asarray(b))) > 1e-2, name  # before: the modes differed


# ---------------------------------------------------------------------------------------- (ii) bn_layers
def test_bn_layers_hidden_one_fewer_batch_norm_and_v_level_not_pinned():
    """"all" normalizes the output layer's input, so in train mode mean_batch V = b_out + w_out . offset for every
    batch; "hidden" has one batch norm fewer per network (the output layer's input), computes the numpy forward
    with batch norm on the state input and the first hidden layer only, and its V's batch mean moves with the batch."""
    full, hidden, rllab = _agent(), _agent(bn_layers="hidden"), _agent(bn_layers="rllab")
    assert all(full.bn_count(n) == 3 and hidden.bn_count(n) == 2 for n in ("v", "mu", "l"))
    # rllab++'s NAFMLPQFunction: no batch norm on V's and L's output-layer inputs, one on mu's
    assert {n: rllab.bn_count(n) for n in ("v", "l", "mu")} == {"v": 2, "l": 2, "mu": 3}
    ref = jax.eval_shape(rllab.init, jax.random.PRNGKey(0))
    assert {n: len(ref.params[n]["bn"]) for n in ("v", "l", "mu")} == {"v": 2, "l": 2, "mu": 3}
    diag = _agent(bn_layers="rllab", bn_diagnostics=True)
    _, m = jax.jit(diag.update)(_state(diag), _batch(16, 4, 2, seed=1))
    assert set(m) == set(diag.metric_names) and "bn_logvar_mu2" in m and "bn_logvar_v2" not in m
    for agent in (full, hidden):
        ref = jax.eval_shape(agent.init, jax.random.PRNGKey(0))
        for name in ("v", "mu", "l"):
            assert len(ref.params[name]["bn"]) == len(ref.stats[name]) == agent.bn_count(name)
            assert [b["scale"].shape for b in ref.params[name]["bn"]] == [(4,), (16,), (16,)][:agent.bn_count(name)]
    rng = np.random.default_rng(3)
    # differently shaped batches (the input batch norm removes a mere shift and scale): normal and cubed normal
    x1, x2 = rng.standard_normal((64, 4)), rng.standard_normal((64, 4)) ** 3
    means = {}
    for label, agent in (("all", full), ("hidden", hidden)):
        st = _state(agent)
        v = jax.jit(lambda p, s, x, a=agent: a.value(p, s, x, train=True))
        vs = [np.asarray(v(st.params, st.stats, _f32(x)), np.float64) for x in (x1, x2)]
        for x, vx in zip((x1, x2), vs, strict=True):
            np.testing.assert_allclose(vx, _np_net(st.params["v"], x)[:, 0], rtol=1e-4, atol=1e-5)
        means[label] = [float(vx.mean()) for vx in vs]
        out, bn = st.params["v"]["layers"][-1], st.params["v"]["bn"][-1]
        means[label + "_pinned"] = float(np.asarray(out["b"])[0] + np.asarray(out["w"])[:, 0] @ np.asarray(bn["offset"]))
    assert means["all"] == pytest.approx([means["all_pinned"]] * 2, abs=1e-5)
    assert abs(means["hidden"][0] - means["hidden"][1]) > 0.05, means


# ---------------------------------------------------------------------------------------- (ii) bn_target_mode
@pytest.mark.parametrize("mode", ["train", "joint"])
def test_bn_target_mode_by_hand(mode):
    """The target y = r + gamma (1 - term) V'(s') with V' the target network normalized with batch statistics: of
    the s' rows ("train") or of [s; s'] ("joint"), target_stats unused; "joint"'s online forward normalizes over
    [s; s'] too (the loss's V on the s rows, running statistics moved towards the 2B rows' statistics)."""
    gamma, decay = 0.9, 0.9
    agent = _agent(gamma=gamma, bn_decay=decay, bn_target_mode=mode)
    evaluator = _agent(gamma=gamma, bn_decay=decay, bn_target_mode="eval")
    st = _state(agent)
    b = _batch(16, 4, 2, seed=5)
    b["next_obs"] = _f32(0.5 * np.asarray(b["next_obs"]) + 0.8)  # s' rows distributed unlike s rows
    ty = jax.jit(agent.target_value)
    y = np.asarray(ty(st.target, st.target_stats, b), np.float64)
    s, s2 = np.asarray(b["obs"], np.float64), np.asarray(b["next_obs"], np.float64)
    rows = s2 if mode == "train" else np.concatenate([s, s2])
    v_next = _np_net(st.target["v"], rows)[-16:, 0]
    r, term = np.asarray(b["reward"], np.float64), np.asarray(b["terminated"], np.float64)
    np.testing.assert_allclose(y, r + gamma * (1 - term) * v_next, rtol=1e-5, atol=1e-5)
    other = np.asarray(ty(st.target, _random_stats(st.target_stats, 99), b))
    assert np.array_equal(other, y.astype(np.float32))  # running statistics not read
    y_eval = np.asarray(jax.jit(evaluator.target_value)(st.target, st.target_stats, b))
    assert np.max(np.abs(y_eval - y)) > 1e-2  # the option changes the target
    # the loss's online forward
    _, (q, v, _, new_stats) = jax.jit(agent.loss)(st.params, st.stats, _f32(y), b)
    assert q.shape == v.shape == (16,)
    online_rows = s if mode == "train" else np.concatenate([s, s2])
    np.testing.assert_allclose(np.asarray(v), _np_net(st.params["v"], online_rows)[:16, 0], rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(np.asarray(new_stats["v"][0]["mean"]),
                               decay * np.asarray(st.stats["v"][0]["mean"]) + (1 - decay) * online_rows.mean(0), rtol=1e-5, atol=1e-6)


def test_bn_options_need_batch_norm_and_known_values():
    for kw in ({"bn_layers": "hidden"}, {"bn_layers": "rllab"}, {"bn_target_mode": "eval"}, {"bn_target_mode": "joint"}):
        with pytest.raises(ConfigError, match=list(kw)[0]):
            NAFConfig(**kw)
        NAFConfig(batch_norm=True, **kw)
    with pytest.raises(ConfigError, match="bn_target_mode"):
        NAFConfig(batch_norm=True, bn_target_mode="batch")
    with pytest.raises(ConfigError, match="bn_layers"):
        NAFConfig(batch_norm=True, bn_layers="none")
    with pytest.raises(ConfigError, match="shared_torso"):
        NAFConfig(batch_norm=True, bn_layers="rllab", shared_torso=True)
    c = NAFConfig()
    assert (c.bn_layers, c.bn_target_mode, c.bn_diagnostics) == ("all", "train", False)  # the defaults
    assert NAF(c, 4, 2).metric_names == ("loss", "q_mean", "v_mean", "log_l_diag_max")


# ---------------------------------------------------------------------------------------- diagnostics
def test_bn_diagnostics_by_hand_and_neutral():
    """bn_target_gap, bn_mode_gap and one layer's log variance ratio and mean shift against numpy; the metrics are
    exactly metric_names; with the diagnostics on, 5 scanned updates leave a state bitwise equal to without."""
    agent, plain = _agent(bn_diagnostics=True, bn_target_mode="eval"), _agent(bn_target_mode="eval")
    st = _state(agent)
    b = _batch(16, 4, 2, seed=5)
    _, m = jax.jit(agent.update)(st, b)
    _, m_train = jax.jit(_agent(bn_diagnostics=True).update)(st, b)  # the default target mode, "train"
    assert set(m) == set(agent.metric_names) and len(agent.metric_names) == 4 + 2 + 4 * 3 + 2 * 3
    s, s2 = np.asarray(b["obs"], np.float64), np.asarray(b["next_obs"], np.float64)
    v_tgt_eval = _np_net(st.target["v"], s2, st.target_stats["v"])[:, 0]
    v_tgt_train = _np_net(st.target["v"], s2)[:, 0]
    v_online_train = _np_net(st.params["v"], s2)[:, 0]
    assert float(m["bn_target_gap"]) == pytest.approx(v_tgt_eval.mean() - v_online_train.mean(), abs=1e-5)
    assert float(m["bn_mode_gap"]) == pytest.approx(v_tgt_eval.mean() - v_tgt_train.mean(), abs=1e-5)
    assert float(m_train["bn_target_gap"]) == pytest.approx(v_tgt_train.mean() - v_online_train.mean(), abs=1e-5)
    assert float(m_train["bn_mode_gap"]) == pytest.approx(float(m["bn_mode_gap"]), abs=1e-6)
    rs = {k: np.asarray(st.stats["mu"][0][k], np.float64) for k in ("mean", "var")}
    assert float(m["bn_logvar_mu0"]) == pytest.approx(np.mean(np.log((s.var(0) + BN_EPS) / (rs["var"] + BN_EPS))), abs=1e-5)
    ts = {k: np.asarray(st.target_stats["v"][0][k], np.float64) for k in ("mean", "var")}
    assert float(m["bn_shift_v_tgt0"]) == pytest.approx(np.mean(np.abs(s2.mean(0) - ts["mean"]) / np.sqrt(ts["var"] + BN_EPS)), rel=1e-4)
    # deeper layers: the batch statistics are read back from the running statistics' update (float32: ~1e-5 relative)
    for net, rows, stats, label in ((st.params["v"], s, st.stats["v"], "v"), (st.target["v"], s2, st.target_stats["v"], "v_tgt")):
        for i, h in enumerate(_np_bn_inputs(net, rows)):
            rm, rv = (np.asarray(stats[i][k], np.float64) for k in ("mean", "var"))
            assert float(m[f"bn_logvar_{label}{i}"]) == pytest.approx(np.mean(np.log((h.var(0) + BN_EPS) / (rv + BN_EPS))), abs=1e-3)
            assert float(m[f"bn_shift_{label}{i}"]) == pytest.approx(np.mean(np.abs(h.mean(0) - rm) / np.sqrt(rv + BN_EPS)), rel=1e-3)
    assert all(np.isfinite(float(v)) for v in m.values())

    batches = tmap(lambda *x: jnp.stack(x), *[_batch(16, 4, 2, seed=k) for k in range(5)])
    scan = lambda a: jax.jit(lambda s, bs: jax.lax.scan(a.update, s, bs)[0])  # noqa: E731
    for x, y in zip(leaves(scan(agent)(st, batches)), leaves(scan(plain)(st, batches)), strict=True):
        assert np.array_equal(np.asarray(x), np.asarray(y))


# ---------------------------------------------------------------------------------------- (ii) mix_minibatches
def test_real_rows_per_minibatch():
    per = real_rows_per_minibatch(5, 50, 64)  # I = 5, l = 10, m = 64
    assert len(per) == 55 and per.sum() == 320 and sorted(set(per)) == [5, 6] and (per == 6).sum() == 45
    per = real_rows_per_minibatch(5, 25, 64)  # l = 5: 320 real rows over 30 minibatches
    assert per.sum() == 320 and set(per) <= {10, 11}
    assert list(real_rows_per_minibatch(2, 2, 4)) == [2, 2, 2, 2]


def test_mix_minibatches_keeps_rows_and_counts():
    n_fict, n_real, m = 50, 5, 64
    ids = np.arange((n_fict + n_real) * m)
    fict = {"id": jnp.asarray(ids[:n_fict * m].reshape(n_fict, m)), "x": jnp.ones((n_fict, m, 3))}
    real = {"id": jnp.asarray(ids[n_fict * m:].reshape(n_real, m)), "x": jnp.zeros((n_real, m, 3))}
    out = mix_minibatches(fict, real)
    assert out["id"].shape == (55, m) and out["x"].shape == (55, m, 3)
    real_rows = np.asarray(out["id"]) >= n_fict * m
    np.testing.assert_array_equal(real_rows.sum(1), real_rows_per_minibatch(n_real, n_fict, m))
    np.testing.assert_array_equal(np.asarray(out["x"])[..., 0], (~real_rows).astype(np.float32))  # fields move together
    np.testing.assert_array_equal(np.sort(np.asarray(out["id"]).ravel()), ids)  # the same rows, each once


@dataclass(frozen=True)
class _CountingAgent:
    """Records, per minibatch of the scan, how many of its rows came from R_f (reward 1) rather than R (reward 0)."""

    batch_size: int = 8
    updates_per_step: int = 2
    health_metrics = ("loss",)

    def sample(self, replay, key):
        from common.replay import replay_sample

        return replay_sample(replay, key, self.batch_size)

    def update(self, state, batch):
        counts, i = state
        return (counts.at[i].set(jnp.sum(batch["reward"])), i + 1), {"loss": jnp.zeros(())}


@pytest.mark.parametrize("mix", [False, True])
def test_mb_update_mixes_minibatches(mix):
    """The compiled update of Algorithm 2 (I = 2, l = 3, m = 8): unmixed, 6 imagined then 2 real minibatches;
    mixed, 8 minibatches with 2 real rows each (16 real rows over 8)."""
    agent = _CountingAgent()
    fns = make_mb_step_fns(agent, 1, ("loss",), mix)
    spec = {"obs": ((1,), jnp.float32), "reward": ((), jnp.float32)}
    buf = lambda r: replay_add_batch(replay_init(spec, 32), {"obs": jnp.zeros((32, 1)), "reward": jnp.full((32,), r)},  # noqa: E731
                                     jnp.ones(32))
    carry = MBCarry((jnp.zeros(8), jnp.zeros((), jnp.int32)), buf(0.0), buf(1.0), jax.random.PRNGKey(0), jnp.array(True),
                    metric_zeros(("loss",)), metric_zeros(("loss",)))
    carry, _ = fns.update(carry, 2, 6)
    fict_rows = np.asarray(carry.agent[0])
    expect = 8 - real_rows_per_minibatch(2, 6, 8) if mix else np.array([8] * 6 + [0] * 2)
    np.testing.assert_array_equal(fict_rows, expect)
    assert fict_rows.sum() == 6 * 8  # as many imagined rows either way


# ---------------------------------------------------------------------------------------- the loops log them
def _loop(**kw):
    return replace(LoopConfig(), {"progress_every_s": 0.0, "eval_episodes": 1, **kw})


def test_naf_loop_logs_bn_diagnostics_and_learns_the_same(tmp_path):
    """Algorithm 1's loop (cartpole, 100 steps x I = 5 updates): every diagnostic is a finite metrics.csv column,
    and the run's checkpoint and shared columns are bitwise those of the same run without them."""
    from papers.naf_icml16.experiments import run_one

    cfg = _loop(total_steps=300, learning_starts=200, eval_every=300, checkpoint_every=300)
    over = {"batch_norm": True, "hidden": (16, 16)}
    run_one("cartpole", 0, "naf", {**over, "bn_diagnostics": True}, cfg, tmp_path / "diag", False, {})
    run_one("cartpole", 0, "naf", over, cfg, tmp_path / "plain", False, {})
    md, mp = runs.read_metrics(tmp_path / "diag" / "metrics.csv"), runs.read_metrics(tmp_path / "plain" / "metrics.csv")
    names = NAF(NAFConfig(**over, bn_diagnostics=True), 5, 1).metric_names
    assert set(names) - set(mp) == set(names[4:]) and set(names) <= set(md)
    assert all(np.all(np.isfinite(md[k])) for k in names)
    for k in mp:
        if k != "wall_time":
            np.testing.assert_array_equal(md[k], mp[k], err_msg=k)
    fd, _ = runs.latest_checkpoint(tmp_path / "diag" / "checkpoints")
    fp, _ = runs.latest_checkpoint(tmp_path / "plain" / "checkpoints")
    agent_keys = [k for k in fp if k.startswith("agent/")]
    assert agent_keys and all(np.array_equal(fd[k], fp[k]) for k in agent_keys)


def test_mb_loop_logs_bn_diagnostics_with_mixed_minibatches(tmp_path):
    """Algorithm 2 (true model, l = 2) on the reacher with mix_minibatches and the diagnostics: imagination starts
    after the first 5-episode window, the fictional updates run, every diagnostic is logged and finite."""
    from papers.naf_icml16.mb_loop import run_mb

    cfg = _loop(total_steps=700, learning_starts=200, eval_every=700, checkpoint_every=700)
    row = run_mb("reacher", 0, "imr", "true", {"hidden": (16, 16), "bn_diagnostics": True},
                 {"rollout_length": 2, "mix_minibatches": True}, cfg, tmp_path / "run", False, {})
    m = runs.read_metrics(tmp_path / "run" / "metrics.csv")
    assert int(row["fictional_updates"]) > 0 and runs.read_json(tmp_path / "run" / "config.json")["mb"]["mix_minibatches"]
    names = NAF(NAFConfig(batch_norm=True, hidden=(16, 16), bn_diagnostics=True), 5, 1).metric_names
    assert all(np.all(np.isfinite(m[k])) for k in names)


def test_diagnose_picks_first_sign_change_and_last_rows(tmp_path):
    from papers.naf_icml16 import diagnose

    d = tmp_path / "run"
    d.mkdir()
    (d / "metrics.csv").write_text("env_steps,episodes,q_mean,bn_target_gap,bn_logvar_v2\n"
                                   "1000,10,,,\n2000,20,-0.5,0.01,-0.1\n3000,30,-0.1,0.02,-0.2\n"
                                   "4000,40,0.3,0.05,-0.4\n5000,50,-0.2,0.04,-0.3\n")
    rows = diagnose.summary_rows(d)
    assert [(r["at"], r["env_steps"]) for r in rows] == [("first", 2000), ("before_sign", 3000), ("sign", 4000),
                                                          ("last", 5000)]
    assert rows[2]["bn_target_gap"] == 0.05 and rows[2]["q_mean"] == 0.3
    out = tmp_path / "s.csv"
    assert diagnose.main([str(d), "--out", str(out)]) == 0
    lines = out.read_text().splitlines()
    assert lines[0] == "run,at,env_steps,episodes,q_mean,bn_logvar_v2,bn_target_gap" and len(lines) == 5
    assert lines[3].endswith(",sign,4000,40,0.3,-0.4,0.05")
    assert diagnose.main([str(tmp_path / "none")]) == 2


def test_diagnose_by_method_counts_diverged_seeds_and_skips_unfinished_runs(tmp_path):
    from common import runs
    from papers.naf_icml16 import diagnose

    def run(method, seed, q, e, state="done"):
        d = tmp_path / method / f"seed{seed}"
        d.mkdir(parents=True)
        lines = [f"{1000 * (i + 1)},{10 * (i + 1)},{qi},{ei},{0.1 * qi}" for i, (qi, ei) in enumerate(zip(q, e, strict=True))]
        (d / "metrics.csv").write_text("env_steps,episodes,q_mean,eval_return,bn_target_gap\n" + "\n".join(lines) + "\n")
        runs.write_status(d, state, "")
        runs.atomic_write_text(d / "config.json", runs.json_text({"agent": {"updates_per_step": 5},
                                                                  "loop": {"learning_starts": 1000}}))
        return d

    dirs = [run("naf", 0, [-0.5, 0.5, 40.0, 900.0], [-1, -0.5, -2, -3]),  # diverged at 3,000 steps: 2,000 x I = 5
            run("naf", 1, [-0.5, -0.4, 2.0, 3.0], [-1, -0.6, -0.7, -0.9]),  # at 3,000 steps too
            run("fix", 0, [-0.5, -0.4, -0.3, -0.3], [-1, -0.5, -0.4, -0.45]),
            run("fix", 1, [-0.5, 0.2, -0.3, -0.2], [-1, -0.6, -0.5, -0.5]),  # 0.2 > 0 is not a divergence (<= 1)
            run("fix", 2, [99.0, 99.0, 99.0, 99.0], [0, 0, 0, 0], state="running")]  # left out: not finished
    rows = {r["method"]: r for r in diagnose.by_method(dirs)}
    assert (rows["naf"]["seeds"], rows["naf"]["diverged"], rows["naf"]["diverged_at_updates_median"]) == (2, 2, 10_000)
    assert (rows["fix"]["seeds"], rows["fix"]["diverged"]) == (2, 0) and rows["fix"]["q_max_median"] == pytest.approx(-0.05)
    assert rows["fix"]["best_mean"] == -0.45 and rows["fix"]["final_mean"] == -0.475  # last of 4 evaluations
    assert rows["naf"]["target_gap_late_median"] == pytest.approx((47 + 0.25) / 2)  # mean |gap| of the 2nd half
