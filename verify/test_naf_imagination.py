"""Algorithm 2 (thesis 3.2): imagination rollouts, the fitted models, iLQG exploration and the loop.

Equivalence checks (the true model reproduces env.step bitwise; the TVLG rollouts follow F_t [x; a] + f_t;
the reward of a predicted state is the task's own), schedule checks on a short run with an agent that counts
its minibatches by source (m * l fictional transitions per imagination event, I * l minibatches from R_f
and I from R per env step, nothing from R_f after the switch-off episode), the run folder and a bitwise
resume after a simulated kill, and the iLQG components (true-dynamics iLQG beats the policy's plan; the
TVLG KL step meets its trust region).
"""

from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from common import ilqg as L
from common import runs, tasks
from common.config import ConfigError, replace
from common.lifecycle import Checkpoint
from common.loop import LoopConfig, action_map
from common.tvlg import TVLGConfig
from papers.naf_icml16 import mb_loop
from papers.naf_icml16.imagination import (
    Episode,
    ILQGExplorer,
    TaskOracle,
    TrueModel,
    TVLGModel,
    imagine,
    policy_plan,
    sample_starts,
    tvlg_kl_controller,
)
from papers.naf_icml16.mb_loop import MBNAFConfig, mb_agent_config, mb_config, run_mb_naf
from papers.naf_icml16.naf import NAF


def _rollout(env, seed, actions):
    """Real episode prefix: reset(seed), then env.step through ``actions`` (task units)."""
    env.reset(seed=seed)
    states, obs, rewards = [env.get_state()], [], []
    for a in actions:
        o, r, *_ = env.step(a)
        states.append(env.get_state())
        obs.append(o)
        rewards.append(r)
    return np.stack(states), np.stack(obs), np.asarray(rewards)


class _Replay:
    """``policy(obs)`` replaying a fixed action sequence (one row per call)."""

    def __init__(self, actions):
        self.actions, self.k = actions, 0

    def __call__(self, obs):
        a = self.actions[self.k]
        self.k += 1
        return np.repeat(a[None], len(obs), 0)


def test_true_model_imagination_reproduces_env_step():
    """From the same simulator state and the same actions, an imagination rollout under the true model (on a
    separate environment instance, seeded differently) gives bitwise the same next states, observations and
    rewards as env.step on the real environment; the reward the fitted models use (TaskOracle.reward at a
    given next state) equals the step's reward; m = 5 rollouts of l = 6 steps fill all m * l slots."""
    env, model_env = tasks.make("reacher", seed=0), tasks.make("reacher", seed=99)
    to_env = action_map(env.action_space)
    rng = np.random.default_rng(0)
    acts = rng.uniform(-1.2, 1.2, (6, 3)).astype(np.float32)  # some outside the box: clipping must agree too
    states, obs, rewards = _rollout(env, 7, [to_env(a) for a in acts])
    oracle = TaskOracle(model_env)
    out = imagine(TrueModel(), oracle, _Replay(np.clip(acts, -1, 1)), states[:1], np.array([0]), 6, "none", 0.3, 0.15,
                  rng, to_env, lambda o: np.asarray(o, np.float32))
    assert out.mask.sum() == 6
    np.testing.assert_array_equal(out.next_states, states[1:])
    np.testing.assert_array_equal(out.states, states[:-1])
    np.testing.assert_array_equal(out.transitions["next_obs"], obs)
    np.testing.assert_array_equal(out.transitions["reward"], rewards.astype(np.float32))
    np.testing.assert_array_equal(out.transitions["truncated"], [0, 0, 0, 0, 0, 1])
    for k in range(6):  # the reward route of the fitted models, on the true transitions
        r, term, o = oracle.reward(states[k], to_env(acts[k]).astype(np.float64), states[k + 1])
        assert r == pytest.approx(rewards[k], rel=1e-12, abs=1e-15) and not term
        np.testing.assert_array_equal(o, obs[k])
    starts = np.repeat(states[:1], 5, 0)
    many = imagine(TrueModel(), oracle, lambda o: np.zeros((len(o), 3)), starts, np.zeros(5, int), 6, "ou", 0.3, 0.15,
                   rng, to_env, lambda o: np.asarray(o, np.float32))
    assert many.mask.shape == (30,) and many.mask.sum() == 30
    assert all(v.shape[0] == 30 for v in many.transitions.values())
    # OU noise N': the 5 rollouts differ from each other and stay in the action box
    assert np.unique(many.transitions["action"][:5].round(6), axis=0).shape[0] == 5
    assert np.abs(many.transitions["action"]).max() <= 1.0


def _window(task, n, seed=0, scale=0.5):
    """n real episodes with random actions (task units) as Episodes."""
    env = tasks.make(task, seed=seed)
    rng = np.random.default_rng(seed)
    T = env.horizon
    eps = []
    for i in range(n):
        acts = scale * rng.standard_normal((T, env.action_space.shape[0]))
        states, _, _ = _rollout(env, 100 + i, acts)
        eps.append(Episode(states, acts))
    return eps


def test_tvlg_imagination_follows_fitted_means():
    """TVLG fitted on 5 cartpole episodes (3.2.3): each imagined step's physical coordinates are exactly
    F_t [x; a] + f_t at the slot's stored time index, the rest of the state is the start's (control = the
    clipped action, time + dt), the observation and reward are the task's at the predicted state, steps
    chain, and a rollout that starts 2 steps before the horizon stops after 2 steps."""
    window = _window("cartpole", 5)
    env = tasks.make("cartpole", seed=3)
    oracle = TaskOracle(env)
    model = TVLGModel.fit(oracle, window, TVLGConfig())
    T = model.horizon
    assert T == 100 and model.dyn.F.shape == (100, 4, 5)
    rng = np.random.default_rng(1)
    starts, t0 = sample_starts(window, 50, rng)  # uniform over the window's (state, time index) pairs
    assert all(any(np.array_equal(s, e.states[t]) for e in window) for s, t in zip(starts, t0, strict=True))
    t0 = np.array([T - 2, 10, 30, 50, 70, 90])
    starts = np.stack([window[i % 5].states[t] for i, t in enumerate(t0)])
    W = 0.3 * rng.standard_normal((5, 1))
    to_env = action_map(env.action_space)
    out = imagine(model, oracle, lambda o: np.tanh(o @ W), starts, t0, 4, "ou", 0.3, 0.15, rng, to_env,
                  lambda o: np.asarray(o, np.float32))
    mask = out.mask.reshape(4, 6)
    assert mask[:, 0].tolist() == [1, 1, 0, 0] and mask[:, 1:].all()
    ok = out.mask > 0
    x, x1 = oracle.coords(out.states[ok]), oracle.coords(out.next_states[ok])
    z = np.concatenate([x, out.actions_env[ok]], 1)
    pred = np.einsum("mij,mj->mi", model.dyn.F[out.t[ok]], z) + model.dyn.f[out.t[ok]]
    np.testing.assert_allclose(x1, pred, rtol=0, atol=1e-12)
    keep = np.ones(env.state_size, bool)
    keep[oracle._ctrl] = keep[oracle._time] = False
    for s in oracle._slices:
        keep[s] = False
    np.testing.assert_array_equal(out.next_states[ok][:, keep], out.states[ok][:, keep])
    np.testing.assert_array_equal(out.next_states[ok][:, oracle._ctrl], np.clip(out.actions_env[ok], -1, 1))
    np.testing.assert_allclose(out.next_states[ok][:, oracle._time], out.states[ok][:, oracle._time] + env.dt, rtol=1e-12)
    for i in np.flatnonzero(ok)[:8]:
        r, _, o = oracle.reward(out.states[i], out.actions_env[i], out.next_states[i])
        assert out.transitions["reward"][i] == np.float32(r)
        np.testing.assert_array_equal(out.transitions["next_obs"][i], o)
    s_in, s_out = out.states.reshape(4, 6, -1), out.next_states.reshape(4, 6, -1)
    for k in range(1, 4):  # step k starts where step k - 1 ended
        np.testing.assert_array_equal(s_in[k][mask[k] > 0], s_out[k - 1][mask[k] > 0])
    assert out.transitions["truncated"].reshape(4, 6)[1, 0] == 1.0


def test_nn_model_fits_and_imagines_its_predictions():
    """The "-NN" model (Fig. 3.4b): 300 Adam steps on 4 random-action cartpole episodes cut its relative one-step
    error (1 = predicting no change) below 0.3 on them and below 0.7 (from ~1.15 untrained) on a held-out
    episode, and its imagined next coordinates are its predictions, written into the start states."""
    from common.replay import replay_add_batch, replay_init
    from papers.naf_icml16.imagination import NNDynamics, NNModel, one_step_error

    window = _window("cartpole", 5)
    oracle = TaskOracle(tasks.make("cartpole", seed=3))
    x = np.concatenate([oracle.coords(e.states[:-1]) for e in window[:4]])
    x1 = np.concatenate([oracle.coords(e.states[1:]) for e in window[:4]])
    a = np.concatenate([e.actions for e in window[:4]])
    f32 = jnp.float32
    data = replay_init({"x": ((4,), f32), "a": ((1,), f32), "x_next": ((4,), f32)}, 1000)
    data = replay_add_batch(data, {"x": x, "a": a, "x_next": x1}, np.ones(len(x)))
    nn = NNDynamics(4, 1, (32, 32), 1e-3, 64)
    st = nn.init(jax.random.PRNGKey(0))
    predict = jax.jit(nn.predict)

    def err(state, episodes):
        return one_step_error(lambda x, a, t: np.asarray(predict(state.params, state.norm, x, a), np.float64), oracle,
                              episodes)

    before = err(st, window[4:])
    st, loss = jax.jit(nn.fit, static_argnames=("steps",))(st, data, steps=300)
    after, train = err(st, window[4:]), err(st, window[:4])
    assert np.isfinite(loss) and before > 1.0 and after < 0.7 and train < 0.3, (before, after, train)
    model = NNModel(lambda x, a: np.asarray(predict(st.params, st.norm, x, a), np.float64))
    starts = np.stack([window[4].states[t] for t in (0, 20, 40)])
    out = imagine(model, oracle, lambda o: np.zeros((len(o), 1)), starts, np.array([0, 20, 40]), 2, "none", 0.3, 0.15,
                  np.random.default_rng(0), action_map(oracle.env.action_space), lambda o: np.asarray(o, np.float32))
    assert out.mask.sum() == 6
    pred = np.asarray(predict(st.params, st.norm, oracle.coords(out.states), out.actions_env), np.float64)
    np.testing.assert_allclose(oracle.coords(out.next_states), pred, rtol=1e-5, atol=1e-7)  # float32, batch-shape rounding


# ----------------------------------------------------------------------------------------------
# The loop, with an agent that counts its minibatches by source
# ----------------------------------------------------------------------------------------------


class CountState(NamedTuple):
    inner: Any
    n_real: jax.Array
    n_fict: jax.Array


@dataclass(frozen=True)
class CountingNAF:
    """NAF whose state counts the minibatches it was updated on, by buffer (R_f is told apart by capacity)."""

    naf: NAF
    fict_capacity: int
    health_metrics = NAF.health_metrics

    cfg = property(lambda self: self.naf.cfg)

    def init(self, key):
        return CountState(self.naf.init(key), jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32))

    def episode_start(self, st):
        return st._replace(inner=self.naf.episode_start(st.inner))

    def act(self, st, obs, explore):
        inner, a = self.naf.act(st.inner, obs, explore)
        return st._replace(inner=inner), a

    def sample(self, replay, key):
        return {**self.naf.sample(replay, key), "src": jnp.int32(replay.data["obs"].shape[0] == self.fict_capacity)}

    def update(self, st, batch):
        inner, metrics = self.naf.update(st.inner, batch)
        return CountState(inner, st.n_real + 1 - batch["src"], st.n_fict + batch["src"]), metrics


I_UPD, M, ELL, OFF = 5, 16, 3, 3  # I, m, l, switch-off episode (reacher: 100-step episodes)
_LOOP = dict(total_steps=400, learning_starts=100, eval_every=100, eval_episodes=1, checkpoint_every=200,
             progress_every_s=0.0, replay_capacity=5000)


def _agent():
    # batch norm off (3.3.2 runs have it on) only to save a third of the compile time: the loop does not
    # depend on it, and NAF's batch-norm path is checked in verify/test_naf.py
    cfg = mb_agent_config(hidden=(32, 32), batch_size=16, batch_norm=False)
    return CountingNAF(NAF(cfg, 15, 3), fict_capacity=4000)


def _run(d, resume=False):
    cfg = replace(MBNAFConfig(), dict(model="true", rollout_length=ELL, imagination_states=M, refit_episodes=1,
                                      imagination_off_episode=OFF, fictional_capacity=4000))
    agent = _agent()
    return run_mb_naf(agent, lambda s: tasks.make("reacher", seed=s), cfg, replace(LoopConfig(), _LOOP), d, 0,
                      {"task": "reacher", "method": "imr_true", "budget": "test", "agent": agent.naf.cfg}, resume=resume)


@pytest.fixture(scope="module")
def mb_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("mb") / "run"
    _run(d)
    return d


def _final(d):
    arrays, info = runs.latest_checkpoint(d / "checkpoints")
    return arrays, info


def test_fictional_buffer_gets_m_times_l_per_event(mb_run):
    """n = 1: B_old exists after episode 1 (step 100); events at the multiples of m = 16 from 112 to the
    switch-off at step 300 (12 events), each adding m * l = 48 true-model transitions to R_f."""
    m = runs.read_metrics(mb_run / "metrics.csv")
    assert m["env_steps"].tolist() == [100, 200, 300, 400]
    events = [len(range(112, s + 1, 16)) for s in (100, 200, 300, 300)]  # none after the switch-off
    assert m["fictional_size"].tolist() == [M * ELL * e for e in events] == [0, 288, 576, 576]
    arrays, _ = _final(mb_run)
    assert int(arrays["fict/size"]) == 576 and arrays["fict/data/obs"].shape == (576, 15)
    assert np.all(np.isfinite(arrays["fict/data/reward"])) and np.abs(arrays["fict/data/action"]).max() <= 1.0


def test_update_schedule_draws_il_fictional_and_i_real_minibatches(mb_run):
    """Counted inside the agent: I = 5 real minibatches per env step from step 100 (learning_starts) and
    I * l = 15 fictional ones per step from the first imagination event (step 112) to the switch-off step
    (300, the end of episode 3); the logged counters agree."""
    arrays, _ = _final(mb_run)
    n_real, n_fict = int(arrays["agent/n_real"]), int(arrays["agent/n_fict"])
    assert n_real == I_UPD * (400 - 100 + 1) == 1505
    assert n_fict == I_UPD * ELL * (300 - 112 + 1) == 2835
    m = runs.read_metrics(mb_run / "metrics.csv")
    assert m["real_updates"][-1] == n_real and m["fictional_updates"][-1] == n_fict
    assert m["fictional_updates"].tolist() == [0, I_UPD * ELL * (200 - 111), n_fict, n_fict]


def test_imagination_stops_after_switch_off_episode(mb_run):
    """After OFF = 3 episodes: imagination_on drops to 0, R_f stops growing and no more R_f minibatches."""
    m = runs.read_metrics(mb_run / "metrics.csv")
    assert m["imagination_on"].tolist() == [1, 1, 0, 0]
    assert m["fictional_size"][2] == m["fictional_size"][3] > 0
    assert m["fictional_updates"][2] == m["fictional_updates"][3] > 0
    assert m["real_updates"][3] - m["real_updates"][2] == I_UPD * 100


class _Killed(BaseException):  # like a kill: not an error the run records as "failed" (common.runs.hold)
    pass


def test_run_folder_and_bitwise_resume_after_kill(mb_run, tmp_path, monkeypatch):
    """The run folder holds config (agent, mb, loop, seed), meta, metrics, status done and checkpoints; a run
    killed right after its first checkpoint (step 200) resumes from it and ends bitwise identical to the
    uninterrupted run: metrics (all but wall time) and every array of the final checkpoint (parameters,
    optimizer, R, R_f, B_old, keys, the counters)."""
    cfg = runs.read_json(mb_run / "config.json")
    assert cfg["mb"]["model"] == "true" and cfg["agent"]["hidden"] == [32, 32] and cfg["loop"]["total_steps"] == 400
    assert runs.read_status(mb_run)["state"] == "done" and (mb_run / "meta.json").exists()
    d = tmp_path / "run"
    save = runs.save_checkpoint

    def save_then_die(*a, **kw):
        save(*a, **kw)
        raise _Killed

    monkeypatch.setattr(runs, "save_checkpoint", save_then_die)
    with pytest.raises(_Killed):
        _run(d)
    monkeypatch.setattr(runs, "save_checkpoint", save)
    assert runs.read_status(d)["state"] == "running"
    assert [runs.read_json(p)["step"] for p in runs.list_checkpoints(d / "checkpoints")] == [200]
    _run(d, resume=True)
    ma, mb = runs.read_metrics(mb_run / "metrics.csv"), runs.read_metrics(d / "metrics.csv")
    assert set(ma) == set(mb)
    for k in ma:
        if k != "wall_time":
            np.testing.assert_array_equal(ma[k], mb[k], err_msg=k)
    fa, ia = _final(mb_run)
    fb, ib = _final(d)
    assert set(fa) == set(fb) and any(k.startswith("mb/B_old/") for k in fa)
    for k in fa:
        np.testing.assert_array_equal(fa[k], fb[k], err_msg=k)
    assert ia["mb_rng"] == ib["mb_rng"]
    assert len(runs.read_json(d / "meta.json")["resumed"]) == 1


def test_checkpoint_keeps_the_episode_windows_and_the_prior_history(tmp_path):
    """B, B_old and the TVLG prior's history H survive a checkpoint round trip exactly (an old checkpoint
    without H restores an empty H), as do the fitted TVLG model."""
    rng = np.random.default_rng(0)
    ep = lambda: Episode(rng.standard_normal((4, 7)), rng.standard_normal((3, 2)))  # noqa: E731
    mb = {"B": [ep()], "B_old": [ep(), ep()], "H": [ep(), ep(), ep()],
          "tvlg": TVLGModel(L.LinearDynamics(rng.standard_normal((3, 2, 4)), rng.standard_normal((3, 2)),
                                                  rng.standard_normal((3, 2, 2)))), "kl": None}
    info = {"windows": {w: len(mb[w]) for w in mb_loop.WINDOWS}}
    runs.save_checkpoint(tmp_path, 1, mb_loop._windows_to_arrays(mb), info)
    arrays, info = runs.latest_checkpoint(tmp_path)
    back = mb_loop._restore_mb(Checkpoint(arrays, info))
    for w in mb_loop.WINDOWS:
        assert len(back[w]) == len(mb[w])
        for a, b in zip(mb[w], back[w], strict=True):
            np.testing.assert_array_equal(a.states, b.states)
            np.testing.assert_array_equal(a.actions, b.actions)
    np.testing.assert_array_equal(back["tvlg"].dyn.F, mb["tvlg"].dyn.F)
    assert mb_loop._restore_mb(Checkpoint(arrays, {"windows": {"B": 1, "B_old": 2}}))["H"] == []


# ----------------------------------------------------------------------------------------------
# iLQG exploration and the configuration
# ----------------------------------------------------------------------------------------------


def test_true_ilqg_explorer_beats_the_policy_plan():
    """True-dynamics iLQG from the cartpole's start state, warm-started from a (zero-action) policy's plan of 30
    steps: 2 iterations raise the true return of the plan; the executed controller is Eq. 2.10's Gaussian
    around it, scaled so the mean action variance is sigma^2, and its mean action at the start is the plan's."""
    env = tasks.make("cartpole", seed=0)
    env.reset(seed=0)
    s0 = env.get_state()
    model_env = tasks.make("cartpole", seed=1)
    system = L.task_dynamics(model_env, L.FiniteDiff())
    oracle = TaskOracle(model_env)
    plan = policy_plan(system, s0, lambda o: np.zeros(1), oracle.observe, 30)
    ex = ILQGExplorer(system, L.ILQGConfig(iterations=2), None, 0.3)
    ex.start(s0, plan)
    assert ex.last.returns[-1] > ex.last.returns[0], ex.last.returns
    cov = ex.ctrl.cov
    assert cov.shape == (30, 1, 1) and np.mean(cov[:, 0, 0]) == pytest.approx(0.09, rel=1e-9)
    mean0 = L.controller_action(ex.ctrl, 0, s0, system.difference)
    np.testing.assert_allclose(mean0, ex.last.trajectory.actions[0], atol=1e-9)
    a = ex.action(0, s0, np.random.default_rng(0))
    assert a.shape == (1,) and np.all(np.abs(a) <= 1)


def test_tvlg_kl_step_controller_meets_trust_region():
    """Algorithm 2's iLQG_OneStep on the fitted cartpole TVLG: the KL step from the window's action
    distribution lands on KL = eps = 0.2 T (within KLConfig.rel_tol) and raises the model's expected reward."""
    window = _window("cartpole", 5)
    oracle = TaskOracle(tasks.make("cartpole", seed=3))
    model = TVLGModel.fit(oracle, window, TVLGConfig())
    res = tvlg_kl_controller(oracle, model, window, 0.2, L.KLConfig(), 1e-4, 1e-6)
    T = model.horizon
    assert res.converged and abs(res.kl - 0.2 * T) <= L.KLConfig().rel_tol * 0.2 * T, res.kl
    from papers.naf_icml16.imagination import fit_action_distribution, model_reward_expansion

    x = np.stack([oracle.coords(e.states) for e in window])
    a = np.stack([e.actions for e in window])
    prev = fit_action_distribution(x, a, 1e-6)
    rew = model_reward_expansion(oracle, model, window[0].states, x[:, :T].mean(0), a.mean(0), 1e-4)
    d0 = x[:, 0] - x[:, 0].mean(0)
    base = L.expected_reward(rew, L.gaussian_marginals(model.dyn, prev, x[:, 0].mean(0), d0.T @ d0 / 5 + 1e-6 * np.eye(4)))
    assert res.expected_reward > base, (res.expected_reward, base)


def test_config_labels_and_errors():
    """The thesis's labels map to ilqg_fraction = 1 - p (Fig. 3.4 "iLQG-x", Table 3.3 "0.5"/"1"); presets
    give the gripper l = 5 and the switch-off at 130 (3.3.3); invalid combinations fail with the field."""
    assert mb_config("imr_ilqg_1", "reacher").ilqg_fraction == 1.0
    assert mb_config("ilqg_0.5", "reacher").rollout_length == 0
    g = mb_config("imr", "gripper", model="tvlg")
    assert (g.rollout_length, g.imagination_off_episode, g.refit_episodes) == (5, 130, 5)
    assert mb_agent_config().batch_norm is True and mb_agent_config().lr == 1e-3 and mb_agent_config().noise_sigma == 0.3
    with pytest.raises(ConfigError, match="ilqg_fraction > 0 needs model"):
        MBNAFConfig(model="nn", ilqg_fraction=0.5)
    with pytest.raises(ConfigError, match="MPC"):
        MBNAFConfig(model="tvlg", ilqg_replan_every=5)
    with pytest.raises(ConfigError, match="rollout_length"):
        MBNAFConfig(rollout_length=-1)
    with pytest.raises(ConfigError, match="unknown model-based NAF method"):
        mb_config("imr2", "reacher")
    assert mb_loop.MB_COLUMNS[0] == "fictional_size"


def test_pooled_tvlg_fit_takes_the_last_real_episodes_and_keeps_the_window_default():
    """TVLGConfig.pool_episodes (off by default): the fit's episodes are the refit window (the
    thesis's n = 5) unless pooled, then the last ``pool_episodes`` real episodes; the GMM prior keeps its own
    last ``prior_episodes``; a pool smaller than the window is refused; with n = 5 samples a time step the
    per-step [s; a] covariance has rank at most 4, with 20 pooled it is full rank."""
    from common.config import ConfigError
    from common.tvlg import TVLGConfig
    from papers.naf_icml16.mb_loop import MBNAFConfig, history_length, tvlg_fit_data

    history, window = list(range(30)), [25, 26, 27, 28, 29]
    assert tvlg_fit_data(window, history, TVLGConfig()) == (window, history[-20:])
    assert tvlg_fit_data(window, history, TVLGConfig(pool_episodes=20)) == (history[-20:], history[-20:])
    assert history_length(MBNAFConfig(model="tvlg")) == 0  # prior-free, unpooled: no history kept (as before)
    assert history_length(MBNAFConfig(model="tvlg", tvlg=TVLGConfig(prior="gmm"))) == 20
    assert history_length(MBNAFConfig(model="tvlg", tvlg=TVLGConfig(pool_episodes=30))) == 30
    assert history_length(MBNAFConfig(model="true", tvlg=TVLGConfig(pool_episodes=30))) == 0
    with pytest.raises(ConfigError, match="pool_episodes = 3 is below the refit window's n = 5"):
        MBNAFConfig(model="tvlg", tvlg=TVLGConfig(pool_episodes=3))
    # what pooling buys: on a linear system s' = A s + B a (6-D s, 3-D a, 9-D [s; a]), 5 episodes a time step leave the
    # fit's covariance of rank 4 and the action directions outside their span unfitted; 20 recover B
    from common.tvlg import fit_tvlg

    rng = np.random.default_rng(0)
    A, B = 0.9 * np.eye(6), rng.standard_normal((6, 3))

    def episodes(n, T=4):
        s = np.zeros((n, T + 1, 6))
        s[:, 0] = 0.1 * rng.standard_normal((n, 6))
        a = rng.standard_normal((n, T, 3))
        for t in range(T):
            s[:, t + 1] = s[:, t] @ A.T + a[:, t] @ B.T
        return s, a

    err = {n: np.abs(fit_tvlg(*episodes(n), TVLGConfig()).F[:, :, 6:] - B).max() for n in (5, 20)}
    assert err[20] < 1e-3 < 0.1 < err[5], err
