"""papers.tdm_iclr18.tdm and goals: future-goal relabelling against a naive walk through the replay ring
(wrapped ring, episode in progress, uniform offsets), the vector reward and the tasks' distances, the JAX
task rewards against compute_reward, the TD target of Eq. 5.5 (tau = 0 ignores Q'), losses and gradients
against an independent float64 torch version, the rollout tau schedule, the Eq. 5.8 / B.1.6 planners, and
two learning checks: tau = 0 behaves as a one-step model (linear system, 7-DoF reacher) and the tau-step
outcome and greedy policy of a 1-D integrator.

Random data comes from numpy and agent methods run jitted (every eager jax op compiles on its own, which
costs seconds on a busy CPU).
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
import scipy.stats
import torch

from common import tasks
from common.config import ConfigError
from common.ddpg import DDPGState, ddpg_config
from common.nets import mlp_apply
from common.replay import replay_add, replay_init, transition_spec
from papers.tdm_iclr18 import goals
from papers.tdm_iclr18.experiments import make_tdm
from papers.tdm_iclr18.hparams import TDMConfig
from papers.tdm_iclr18.tdm import TDM, future_goal_index
from verify import torch_ref

CH5 = ("reacher7dof", "pusher2d", "cheetah_vel", "ant_pos", "ant_posvel")


def _f32(x):
    return jnp.asarray(np.asarray(x, np.float32))


def _agent(lay, tdm=None, **ddpg):
    dcfg = ddpg_config("ch5", **{"actor_hidden": (64, 64), "critic_hidden": (64, 64), **ddpg})
    return TDM(dcfg, lay.in_dim, lay.act_dim, tdm=TDMConfig(**(tdm or {})), lay=lay, plan=goals.Planner("task_goal"))


# ------------------------------------------------------------------------ replay and network helpers
_add = jax.jit(replay_add)  # one compile per buffer shape; rows are written one call each, as the loop does


def _replay(lay, s, s2, a, t, g, cap):
    """A ring of ``cap`` rows after writing rows ``[s | g | t] -> [s2 | g | t + 1]`` in order with replay_add;
    truncated on step H - 1 (a last episode with fewer rows is still being collected)."""
    n = len(s)
    t = np.asarray(t, np.float32).reshape(n, 1)
    items = {"obs": np.concatenate([s, g, t], 1), "next_obs": np.concatenate([s2, g, t + 1], 1), "action": a,
             "reward": np.zeros(n), "terminated": np.zeros(n), "truncated": (t[:, 0] == lay.horizon - 1)}
    items = {k: np.asarray(v, np.float32) for k, v in items.items()}
    rb = replay_init(transition_spec(lay.in_dim, lay.act_dim), cap)
    for i in range(n):
        rb = _add(rb, {k: v[i] for k, v in items.items()})
    return rb


def _episode_rows(states, actions, goal):
    """Rows of episodes ``states`` (E, L + 1, obs_dim), ``actions`` (E, L, act_dim), rollout goals (E, goal_dim)."""
    E, L = actions.shape[:2]
    return (states[:, :-1].reshape(E * L, -1), states[:, 1:].reshape(E * L, -1), actions.reshape(E * L, -1),
            np.tile(np.arange(L), E), np.repeat(goal, L, 0))


def _naive_kmax(rb, idx):
    """The largest offset k such that row idx + k (mod capacity) is in idx's episode: walk forward through the
    ring until a truncated row or the newest row ptr - 1."""
    trunc = np.asarray(rb.data["truncated"])
    cap = len(trunc)
    newest, j, k = (int(rb.ptr) - 1) % cap, idx, 0
    while trunc[j] != 1 and j != newest:
        j, k = (j + 1) % cap, k + 1
    return k


def _params(rng, in_dim, hidden, out_dim, extra_dim=0, extra_at=0, out_scale=1.0, final_init=None):
    """MLP parameters like mlp_init's tree, every layer fan-in uniform, the last one times ``out_scale`` (outputs
    O(1) and varied, not ~0 as with the DDPG init's final layer) or, with ``final_init``, U(+-final_init) (the
    DDPG init)."""
    sizes, layers = [in_dim, *hidden, out_dim], []
    for i in range(len(sizes) - 1):
        fan = sizes[i] + (extra_dim if i == extra_at else 0)
        lim = 1.0 / np.sqrt(fan)
        if i == len(sizes) - 2:
            lim = final_init if final_init is not None else out_scale * lim
        layers.append({"w": _f32(rng.uniform(-lim, lim, (fan, sizes[i + 1]))), "b": _f32(rng.uniform(-lim, lim, sizes[i + 1]))})
    return layers


def _state(agent, seed):
    """A DDPGState like agent.init's, built in numpy (agent.init's random draws cost seconds to compile on a busy
    CPU): DDPG init ranges, Adam moments and counts zero (optax's init), no batch norm; tree, shapes and dtypes
    checked against jax.eval_shape(agent.init)."""
    ref = jax.eval_shape(agent.init, jax.random.PRNGKey(seed))
    rng, c = np.random.default_rng(seed), agent.cfg
    actor = _params(rng, agent.obs_dim, c.actor_hidden, agent.act_dim, final_init=c.final_init)
    critic = _params(rng, agent.obs_dim, c.critic_hidden, agent.critic_out_dim, agent.act_dim, c.critic_action_layer,
                     final_init=c.final_init)
    zeros = lambda t: jax.tree_util.tree_map(lambda x: jnp.asarray(np.zeros(x.shape, x.dtype)), t)  # noqa: E731
    copy = lambda t: jax.tree_util.tree_map(lambda x: jnp.asarray(np.asarray(x)), t)  # noqa: E731
    st = DDPGState(actor, critic, copy(actor), copy(critic), [], [], [], [], zeros(ref.actor_opt), zeros(ref.critic_opt),
                   zeros(ref.noise), zeros(ref.step))
    assert jax.tree_util.tree_structure(st) == jax.tree_util.tree_structure(ref)
    for a, b in zip(jax.tree_util.tree_leaves(st), jax.tree_util.tree_leaves(ref), strict=True):
        assert (a.shape, a.dtype) == (b.shape, b.dtype)
    return st


def _np_mlp(params, x, extra=None, extra_at=0, tanh_out=False, activation="relu"):
    """float64 numpy MLP (ReLU or softplus hidden layers; the extra input concatenated at layer ``extra_at``)."""
    h = np.asarray(x, np.float64)
    for i, layer in enumerate(params):
        if extra is not None and i == extra_at:
            h = np.concatenate([h, np.asarray(extra, np.float64)], -1)
        h = h @ np.asarray(layer["w"], np.float64) + np.asarray(layer["b"], np.float64)
        if i < len(params) - 1:
            h = np.maximum(h, 0.0) if activation == "relu" else np.logaddexp(h, 0.0)
    return np.tanh(h) if tanh_out else h


def _random_nets(agent, seed, out_scale=1.0):
    rng, c = np.random.default_rng(seed), agent.cfg
    gd = agent.lay.goal_dim
    actor = _params(rng, agent.obs_dim, c.actor_hidden, agent.act_dim)
    critic = _params(rng, agent.obs_dim, c.critic_hidden, gd, agent.act_dim, c.critic_action_layer, out_scale)
    return actor, critic


# ------------------------------------------------------------------------ 1. relabelling
H1, CAP1 = 7, 23
LAY1 = goals.Layout("synthetic", obs_dim=2, act_dim=1, goal_indices=(1,), goal_weights=(2.0,), horizon=H1)
# Both rings have capacity 23 (one compile of each jitted function serves both). "unwrapped": 18 rows. "wrapped":
# 39 rows, so the ring overwrote 16: the oldest episode lost its start, one episode wraps round the ring end.
# Both end with an episode still being collected (4 rows).
RINGS = {"unwrapped": (H1, H1, 4), "wrapped": (H1,) * 5 + (4,)}


@functools.lru_cache
def _id_replay(ring):
    """Episodes of RINGS[ring] rows written in order; row n (write order) has s = [noise, n], s' = [noise, n + 0.5]
    (a goal phi(s'_j) = n_j + 0.5 names its row), action n / 100 and the rollout goal 100 + its episode."""
    lengths = RINGS[ring]
    rng = np.random.default_rng(0)
    n = sum(lengths)
    ids = np.arange(n, dtype=np.float64)
    s = np.stack([rng.standard_normal(n), ids], 1)
    s2 = np.stack([rng.standard_normal(n), ids + 0.5], 1)
    t = np.concatenate([np.arange(L) for L in lengths])
    g = np.concatenate([np.full((L, 1), 100.0 + e) for e, L in enumerate(lengths)])
    return _replay(LAY1, s, s2, ids[:, None] / 100.0, t, g, CAP1), n


@functools.lru_cache
def _relabel_fn(agent):
    return jax.jit(agent.relabel)


_future = jax.jit(future_goal_index, static_argnums=(3, 5))


@pytest.mark.parametrize("ring", list(RINGS))
def test_future_goal_index_matches_naive_walk_and_is_uniform(ring):
    """Every valid row, 1400 draws each: j lies in [idx, end of idx's episode] of the naive walk, and the offsets
    j - idx are uniform over that range (pooled chi-square; each offset's count within 5 binomial sigmas)."""
    rb, n = _id_replay(ring)
    cap, size, ptr = CAP1, int(rb.size), int(rb.ptr)
    assert (size, ptr) == ((cap, n % cap) if cap < n else (n, n))
    R = 1400
    idx = np.repeat(np.arange(cap), R)  # all rows (same shapes for both rings); rows >= size are not checked
    t = np.asarray(rb.data["obs"])[idx, -1]
    j = np.asarray(_future(jax.random.PRNGKey(3), jnp.asarray(idx, jnp.int32), _f32(t), H1, rb.ptr, cap))
    off = ((j - idx) % cap).reshape(cap, R)[:size]
    kmax = np.array([_naive_kmax(rb, i) for i in range(size)])
    assert np.all(off <= kmax[:, None]) and np.all(off >= 0)
    newest = (ptr - 1) % cap
    assert kmax.max() == H1 - 1 and kmax[newest] == 0  # a full episode; the newest row
    assert kmax[(ptr - 2) % cap] == 1 and kmax[(ptr - 4) % cap] == 3  # the episode in progress ends at ptr - 1
    chi, dof = 0.0, 0
    for i in range(size):
        counts = np.bincount(off[i], minlength=kmax[i] + 1)
        p = 1.0 / (kmax[i] + 1)
        assert np.all(np.abs(counts - R * p) <= 5 * np.sqrt(R * p * (1 - p)) + 1e-9), (i, counts)
        if kmax[i] > 0:
            chi += scipy.stats.chisquare(counts).statistic
            dof += kmax[i]
    assert scipy.stats.chi2.sf(chi, dof) > 1e-3  # fixed key, deterministic; the uniform null passes with margin


@pytest.mark.parametrize("ring", list(RINGS))
def test_relabel_goals_rewards_and_taus(ring):
    """TDM.relabel: each sampled row idx keeps its s, action and s'; its goal is phi(next_obs[j]) for a row j of
    idx's episode at or after idx (the naive walk), every offset of the range is used; tau uniform in
    0..max_tau; next tau = max(tau - 1, 0); reward = -reward_scale * w * |phi(s') - g| (the same float32 ops)."""
    rb, n = _id_replay(ring)
    agent = _agent(LAY1, {"max_tau": 3, "reward_scale": 3.0}, batch_size=4096)
    b = {k: np.asarray(v) for k, v in _relabel_fn(agent)(rb, jax.random.PRNGKey(7)).items()}
    assert b["obs"].shape == (4096, LAY1.in_dim) and b["reward"].shape == (4096, 1)
    nid = b["obs"][:, 1].astype(int)  # the sampled rows' write numbers
    idx = nid % CAP1
    assert nid.min() == n - int(rb.size) and nid.max() == n - 1  # valid (not overwritten) rows, all of them
    data = {k: np.asarray(v) for k, v in rb.data.items()}
    np.testing.assert_array_equal(b["obs"][:, :2], data["obs"][idx, :2])
    np.testing.assert_array_equal(b["action"], data["action"][idx])
    np.testing.assert_array_equal(b["next_obs"][:, :2], data["next_obs"][idx, :2])
    g = b["obs"][:, 2]
    np.testing.assert_array_equal(b["next_obs"][:, 2], g)
    jid = g - 0.5  # phi(next_obs[j]) = n_j + 0.5
    assert np.all(jid == np.round(jid))  # a goal is some row's phi(s')
    kmax = np.array([_naive_kmax(rb, i) if i < int(rb.size) else -1 for i in range(CAP1)])
    off = jid.astype(int) - nid
    assert np.all(off >= 0) and np.all(off <= kmax[idx])
    assert set(off[kmax[idx] == H1 - 1]) == set(range(H1))
    tau = b["obs"][:, -1]
    np.testing.assert_array_equal(b["next_obs"][:, -1], np.maximum(tau - 1, 0))
    np.testing.assert_array_equal(b["tau0"], (tau == 0).astype(np.float32))
    counts = np.bincount(tau.astype(int))
    assert len(counts) == 4 and scipy.stats.chisquare(counts).pvalue > 1e-3
    s2 = b["next_obs"][:, 1]
    np.testing.assert_array_equal(b["reward"][:, 0], np.float32(-3.0) * np.float32(2.0) * np.abs(s2 - g))


def test_relabel_buffer_and_rollout_goals():
    """relabel="buffer" with rollout_goal_fraction 0.5: about half the rows keep their rollout goal (binomial,
    4096 draws: 5 sigma = 0.04), the others take phi(s'_j) with j from all valid rows, not only idx's episode."""
    rb, n = _id_replay("wrapped")
    agent = _agent(LAY1, {"max_tau": 3, "relabel": "buffer", "rollout_goal_fraction": 0.5}, batch_size=4096)
    obs = np.asarray(_relabel_fn(agent)(rb, jax.random.PRNGKey(1))["obs"])
    kept = obs[:, 2] == np.asarray(rb.data["obs"])[obs[:, 1].astype(int) % CAP1, 2]
    assert np.all(kept | (obs[:, 2] < 100))  # either the row's rollout goal (>= 100) or some phi(s'_j)
    assert abs(np.mean(kept) - 0.5) < 0.04
    jid, nid = obs[~kept, 2] - 0.5, obs[~kept, 1]
    assert jid.min() == n - CAP1 and jid.max() == n - 1 and np.mean(jid < nid) > 0.3


def test_relabel_reward_is_the_tasks_goal_distance():
    """ant_posvel at its preset (reward scale 1000, weights 0.1, 0.1, 0.9, 0.9): sum_j r_j / reward_scale =
    -goal_distance(phi(s'), g) of the task (common/tasks/base.py, TDM's weighted L1), to float32 precision."""
    agent = make_tdm("ant_posvel", {}, {"actor_hidden": (8,), "critic_hidden": (8,), "batch_size": 512})
    lay, rng = agent.lay, np.random.default_rng(3)
    E, H = 3, lay.horizon
    states = rng.standard_normal((E, H + 1, lay.obs_dim))
    rows = _episode_rows(states, rng.uniform(-1, 1, (E, H, lay.act_dim)), rng.standard_normal((E, lay.goal_dim)))
    b = _relabel_fn(agent)(_replay(lay, *rows, cap=E * H), jax.random.PRNGKey(0))
    env = tasks.make("ant_posvel", seed=0)
    s2 = np.asarray(b["next_obs"])[:, :lay.obs_dim]
    g = np.asarray(b["obs"])[:, lay.obs_dim:lay.obs_dim + lay.goal_dim]
    want = -env.unwrapped.goal_distance(s2[:, list(lay.goal_indices)], g)
    got = np.asarray(b["reward"], np.float64).sum(-1) / agent.tdm.reward_scale
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)  # float32 products and sums of O(1) terms
    assert np.mean(np.abs(want)) > 0.1  # not all zero-offset goals


# ------------------------------------------------------------------------ 2. task rewards
@pytest.mark.parametrize("task", CH5)
def test_task_reward_equals_compute_reward(task):
    """goals.task_reward(task) = compute_reward(achieved, desired, {}) of common/tasks/ch5.py on 512 random goal
    pairs, to 1e-5 (float32 vs float64 on values of a few units). The pusher's half of the batch has the hand
    within 0.1 of the puck (the bonus branch), none within 1e-3 of the 0.1 edge (float32 could flip it)."""
    env = tasks.make(task, seed=0).unwrapped
    lay, rng, n = goals.layout(task), np.random.default_rng(4), 512
    ag, dg = rng.uniform(-2, 2, (n, lay.goal_dim)), rng.uniform(-2, 2, (n, lay.goal_dim))
    if task == "pusher2d":
        d = np.where(np.arange(n)[:, None] < n // 2, rng.uniform(0.0, 0.099, (n, 1)), rng.uniform(0.101, 1.0, (n, 1)))
        ang = rng.uniform(0, 2 * np.pi, (n, 1))
        ag[:, 0:2] = ag[:, 2:4] + d * np.concatenate([np.cos(ang), np.sin(ang)], 1)
    ag, dg = ag.astype(np.float32).astype(np.float64), dg.astype(np.float32).astype(np.float64)
    want = env.compute_reward(ag, dg, {})
    got = np.asarray(jax.jit(goals.task_reward(task))(_f32(ag), _f32(dg)))
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-5)
    if task == "pusher2d":
        assert np.mean(want[: n // 2]) > np.mean(want[n // 2:]) + 0.3  # the bonus branch is exercised


# ------------------------------------------------------------------------ 3. TD target
LAY3 = goals.Layout("synthetic", obs_dim=3, act_dim=2, goal_indices=(0, 2), goal_weights=(1.0, 0.5), horizon=10)


def _batch(lay, n, seed, tau=None):
    """A random minibatch like relabel's: x = [s | g | tau], x' = [s' | g | max(tau - 1, 0)], reward (n, goal_dim)."""
    rng = np.random.default_rng(seed)
    tau = rng.integers(0, 4, n) if tau is None else np.asarray(tau)
    g = rng.standard_normal((n, lay.goal_dim))
    x = np.concatenate([rng.standard_normal((n, lay.obs_dim)), g, tau[:, None]], 1)
    x2 = np.concatenate([rng.standard_normal((n, lay.obs_dim)), g, np.maximum(tau - 1, 0)[:, None]], 1)
    return {"obs": _f32(x), "action": _f32(rng.uniform(-1, 1, (n, lay.act_dim))), "next_obs": _f32(x2),
            "reward": _f32(-np.abs(rng.standard_normal((n, lay.goal_dim)))), "tau0": _f32(tau == 0)}


def test_td_target_at_tau_zero_ignores_the_target_networks():
    """Eq. 5.5: y = r where tau = 0, whatever Q' and pi' are (perturbing both leaves those rows bitwise
    unchanged); where tau > 0, y = Q'_j(s', pi'(s', g, tau - 1)) (float64 numpy forward pass, to 1e-5), which
    the perturbation moves."""
    agent = _agent(LAY3, {"max_tau": 3}, actor_hidden=(16, 16), critic_hidden=(16, 16))
    actor, critic = _random_nets(agent, 0)
    rng = np.random.default_rng(1)
    actor2, critic2 = (jax.tree_util.tree_map(lambda x: _f32(np.asarray(x) + 0.3 * rng.standard_normal(x.shape)), n)
                       for n in (actor, critic))  # random perturbations of the target networks
    target = jax.jit(agent.td_target)
    b = _batch(LAY3, 64, 0, tau=np.arange(64) % 4)
    y, y2 = np.asarray(target(critic, actor, b)), np.asarray(target(critic2, actor2, b))
    t0 = np.asarray(b["tau0"]) == 1
    np.testing.assert_array_equal(y[t0], np.asarray(b["reward"])[t0])
    np.testing.assert_array_equal(y2[t0], y[t0])
    x2 = np.asarray(b["next_obs"])
    for c, a, yy in ((critic, actor, y), (critic2, actor2, y2)):
        f = _np_mlp(c, x2, _np_mlp(a, x2, tanh_out=True), agent.cfg.critic_action_layer)
        np.testing.assert_allclose(yy[~t0], -np.abs(f - x2[:, 3:5])[~t0], rtol=1e-5, atol=1e-5)
    assert np.min(np.abs(y2[~t0] - y[~t0])) > 1e-4
    # all rows tau = 0: the whole target is the reward, and the loss does not move with the target networks
    b0 = _batch(LAY3, 64, 1, tau=np.zeros(64, int))
    np.testing.assert_array_equal(np.asarray(target(critic2, actor2, b0)), np.asarray(b0["reward"]))
    loss = jax.jit(lambda *a: agent.critic_loss(*a)[0])
    assert float(loss(critic, actor, critic, b0)) == float(loss(critic, actor2, critic2, b0))


def test_critic_loss_vector_and_scalar_by_hand():
    """vectorized: mean_m sum_j (Q_j - y_j)^2; scalar: mean_m (sum_j Q_j - sum_j y_j)^2 (numpy, float64, to 1e-5
    relative); the two differ on the same batch."""
    b = _batch(LAY3, 64, 2)
    x, x2 = np.asarray(b["obs"], np.float64), np.asarray(b["next_obs"], np.float64)
    t0 = np.asarray(b["tau0"], np.float64)[:, None]
    losses = {}
    for vec in (True, False):
        agent = _agent(LAY3, {"max_tau": 3, "vectorized": vec}, actor_hidden=(16, 16), critic_hidden=(16, 16))
        critic, (actor_t, critic_t) = _random_nets(agent, 2)[1], _random_nets(agent, 3)
        losses[vec] = float(jax.jit(lambda *a, ag=agent: ag.critic_loss(*a)[0])(critic, actor_t, critic_t, b))
        q = -np.abs(_np_mlp(critic, x, np.asarray(b["action"])) - x[:, 3:5])
        q2 = -np.abs(_np_mlp(critic_t, x2, _np_mlp(actor_t, x2, tanh_out=True)) - x2[:, 3:5])
        y = t0 * np.asarray(b["reward"], np.float64) + (1 - t0) * q2
        want = np.mean(np.sum((q - y) ** 2, -1)) if vec else np.mean((q.sum(-1) - y.sum(-1)) ** 2)
        assert losses[vec] == pytest.approx(want, rel=1e-5)
    assert abs(losses[True] - losses[False]) > 0.05 * losses[True]


# ------------------------------------------------------------------------ 4. gradients vs torch
def _torch_params(params):
    return [{k: torch.tensor(np.asarray(v), dtype=torch.float64, requires_grad=True) for k, v in layer.items()} for layer in params]


def _torch_losses(lay, cfg, tcfg, actor, critic, actor_t, critic_t, batch):
    """The tdm.py docstring's equations in torch, float64: Q_j(x, a) = -|f_j(x, a) - g_j| with g the goal part of
    x = [s | g | tau]; y_j = r_j 1[tau = 0] + Q'_j(x', pi'(x')) 1[tau != 0] (tau read from x); critic loss
    mean_m sum_j l(Q_j - y_j) (vectorized) or mean_m l(sum_j Q_j - sum_j y_j), l(e) = e^2 or 2 huber_1(e)
    (= e^2 for |e| <= 1); actor loss -mean_m sum_j Q_j(x, pi(x))."""
    T = {k: torch.tensor(np.asarray(v), dtype=torch.float64) for k, v in batch.items()}
    o, gd = lay.obs_dim, lay.goal_dim
    x, x2 = T["obs"], T["next_obs"]
    at = cfg.critic_action_layer

    def Q(c, xx, a):
        return -torch.abs(torch_ref.mlp(c, xx, extra=a, extra_at=at) - xx[:, o:o + gd])

    is0 = (x[:, -1] == 0).double()[:, None]
    with torch.no_grad():
        y = is0 * T["reward"] + (1 - is0) * Q(critic_t, x2, torch_ref.mlp(actor_t, x2, out_act=torch.tanh))
    q = Q(critic, x, T["action"])
    err = q - y if tcfg.vectorized else (q.sum(-1) - y.sum(-1))[:, None]
    if tcfg.loss == "mse":
        per = err ** 2
    else:
        per = 2 * torch.nn.functional.huber_loss(err, torch.zeros_like(err), delta=1.0, reduction="none")
    closs = per.sum(-1).mean()
    frozen_critic = [{k: v.detach() for k, v in layer.items()} for layer in critic]
    aloss = -Q(frozen_critic, x, torch_ref.mlp(actor, x, out_act=torch.tanh)).sum(-1).mean()
    return closs, aloss, err.detach().numpy()


def _assert_grads(jg, tparams, what):
    """float32 JAX vs float64 torch: each leaf to 1e-4 of the largest gradient entry of the network (float32
    forward/backward through 2 layers: ~1e-6 relative; the margin covers sums of 64 rows and cancellations)."""
    tg = [{k: v.grad.numpy() for k, v in layer.items()} for layer in tparams]
    scale = max(np.max(np.abs(layer[k])) for layer in tg for k in layer)
    assert scale > 1e-3, what
    for lj, lt in zip(jg, tg, strict=True):
        for k in ("w", "b"):
            np.testing.assert_allclose(np.asarray(lj[k]), lt[k], rtol=1e-4, atol=1e-4 * scale, err_msg=what)


@pytest.mark.parametrize("variant", [{"vectorized": True, "loss": "mse"}, {"vectorized": False, "loss": "mse"},
                                     {"vectorized": True, "loss": "huber"}, {"vectorized": False, "loss": "huber"}],
                         ids=["vector_mse", "scalar_mse", "vector_huber", "scalar_huber"])
def test_losses_and_gradients_match_torch(variant):
    """Critic loss and its gradient (and, once, the actor loss and its gradient) for random networks far from
    their init and a random batch with errors on both sides of the Huber edge."""
    agent = _agent(LAY3, {"max_tau": 3, **variant}, actor_hidden=(16, 16), critic_hidden=(16, 16))
    actor, critic = _random_nets(agent, 5, out_scale=2.0)
    actor_t, critic_t = _random_nets(agent, 6, out_scale=2.0)
    b = _batch(LAY3, 64, 5)
    b["reward"] = b["reward"] * 3.0
    tp = {k: _torch_params(v) for k, v in {"a": actor, "c": critic, "at": actor_t, "ct": critic_t}.items()}
    tcl, tal, err = _torch_losses(LAY3, agent.cfg, agent.tdm, tp["a"], tp["c"], tp["at"], tp["ct"], b)
    (tcl + tal).backward()  # the actor loss sees the critic detached: each loss reaches only its own network
    assert all(v.grad is None for layer in tp["ct"] + tp["at"] for v in layer.values())
    assert 0.1 < np.mean(np.abs(err) > 1) < 0.9  # both Huber branches (and large errors for mse)
    (cl, _), cg = jax.jit(jax.value_and_grad(agent.critic_loss, has_aux=True))(critic, actor_t, critic_t, b)
    assert float(cl) == pytest.approx(tcl.item(), rel=1e-5)
    _assert_grads(cg, tp["c"], "critic")
    if variant == {"vectorized": True, "loss": "mse"}:  # the actor loss does not depend on the critic loss's options
        (al, _), ag = jax.jit(jax.value_and_grad(agent.actor_loss, has_aux=True))(actor, critic, b)
        assert float(al) == pytest.approx(tal.item(), rel=1e-5)
        _assert_grads(ag, tp["a"], "actor")


def test_tdm_refuses_batch_norm():
    """TDM's networks have no batch norm (B.1.3): the option fails at construction, named, instead of being ignored."""
    with pytest.raises(ConfigError, match=r"TDM: DDPGConfig\.batch_norm = True is not supported"):
        _agent(LAY3, {"max_tau": 3}, batch_norm=True)


# ------------------------------------------------------------------------ 5. rollout tau
def test_rollout_tau_counts_down_and_wraps():
    agent = _agent(LAY3, {"max_tau": 3})
    np.testing.assert_array_equal(np.asarray(agent.rollout_tau(jnp.arange(10.0))), [3, 2, 1, 0, 3, 2, 1, 0, 3, 2])
    np.testing.assert_array_equal(np.asarray(_agent(LAY3, {"max_tau": 0}).rollout_tau(jnp.arange(4.0))), [0, 0, 0, 0])


def test_tau_input_scaled_is_tau_over_max_tau_at_both_networks():
    """tau_input "scaled": Q and pi of x = [s | g | tau] are the raw networks' outputs at [s | g | tau / max_tau]."""
    raw, scaled = _agent(LAY3, {"max_tau": 4}), _agent(LAY3, {"max_tau": 4, "tau_input": "scaled"})
    st = raw.init(jax.random.PRNGKey(0))
    x = jnp.asarray(np.random.default_rng(0).normal(size=(5, LAY3.in_dim)), jnp.float32).at[:, -1].set(3.0)
    xs = x.at[:, -1].set(0.75)
    a = scaled.policy(st.actor, x)
    np.testing.assert_allclose(np.asarray(a), np.asarray(raw.policy(st.actor, xs)), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(scaled.q_vec(st.critic, x, a)), np.asarray(raw.q_vec(st.critic, xs, a)),
                               rtol=1e-6)
    assert not np.allclose(np.asarray(scaled.policy(st.actor, x)), np.asarray(raw.policy(st.actor, x)))


def test_rollout_tau_remaining_horizon_ends_at_zero():
    """tau_schedule "remaining" (Algorithm 4 line 4, MPC(.., T - t)): min(max_tau, H - 1 - t), tau 0 at the last step."""
    agent = _agent(LAY3, {"max_tau": 3, "tau_schedule": "remaining"})  # horizon 10
    np.testing.assert_array_equal(np.asarray(agent.rollout_tau(jnp.arange(10.0))), [3, 3, 3, 3, 3, 3, 3, 2, 1, 0])


# ------------------------------------------------------------------------ 6. planners
def test_reacher_planner_picks_the_best_candidate():
    """Eq. 5.8 with the tip held (B.1.6), 3 inputs: the free components are lo + (hi - lo) U from the key (lo, hi:
    the joint limits, then 7 zero velocities); the candidate kept is the one whose predicted tip f[14:17] is
    nearest the target, by brute force in float64 numpy over the same 50 candidates; its tip is the target, its
    angles within the limits, velocities 0; the action is pi at that candidate (to 1e-4: float32 vs float64).
    act(explore=False) is choose with the key folded with t."""
    agent = make_tdm("reacher7dof", {"goal_candidates": 50, "extraction": "eq_5_8"},
                     {"actor_hidden": (32, 32), "critic_hidden": (32, 32)})  # the preset is Eq. 5.9
    assert agent.plan == goals.planner("reacher7dof", "eq_5_8", 50)
    p = agent.plan
    assert p.kind == "reacher_free" and p.n_candidates == 50
    lo, hi = np.asarray(p.lo), np.asarray(p.hi)
    env = tasks.make("reacher7dof", seed=0).unwrapped
    np.testing.assert_allclose(np.stack([lo[:7], hi[:7]], 1), env.model.jnt_range, rtol=1e-6)
    np.testing.assert_array_equal(np.concatenate([lo[7:], hi[7:]]), 0.0)
    actor, critic = _random_nets(agent, 7, out_scale=3.0)
    state = DDPGState(*([None] * 12))._replace(actor=actor, critic=critic)

    @jax.jit
    @jax.vmap
    def probe(x, seed):
        key = jax.random.PRNGKey(seed)
        goal, a = agent.choose(actor, critic, x, key)
        a_fold = agent.choose(actor, critic, x, jax.random.fold_in(jax.random.PRNGKey(0), x[-1].astype(jnp.int32)))[1]
        return goal, a, jax.random.uniform(key, (50, 14)), agent.act(state, x, False)[1], a_fold

    rng = np.random.default_rng(8)
    X = np.concatenate([rng.standard_normal((3, 34)), [[3.0], [4.0], [12.0]]], 1).astype(np.float32)
    goal, a, u, a_eval, a_fold = (np.asarray(v, np.float64) for v in probe(_f32(X), jnp.arange(3)))
    for i, x in enumerate(X):
        tip = x[17 + 14:17 + 17]  # the target: the tip part of the episode's goal
        cand = np.concatenate([lo + (hi - lo) * u[i], np.broadcast_to(tip, (50, 3))], 1)
        tau = agent.tdm.max_tau - x[-1] % (agent.tdm.max_tau + 1)
        xs = np.concatenate([np.broadcast_to(x[:17], (50, 17)), cand, np.full((50, 1), tau)], 1)
        acts = _np_mlp(actor, xs, tanh_out=True)
        f = _np_mlp(critic, xs, acts, activation=agent.cfg.critic_activation)  # softplus in the default configuration
        dist = np.linalg.norm(f[:, 14:17] - tip, axis=-1)
        best, second = np.argsort(dist)[:2]
        assert dist[second] - dist[best] > 1e-3 * dist[best]  # no near tie: float32 and float64 agree on the argmin
        np.testing.assert_allclose(goal[i], cand[best], rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(a[i], acts[best], rtol=1e-4, atol=1e-5)
        np.testing.assert_array_equal(goal[i, 14:17], tip)
        assert np.all(goal[i, :7] >= lo[:7]) and np.all(goal[i, :7] <= hi[:7]) and np.all(goal[i, 7:14] == 0)
    np.testing.assert_allclose(a_eval, a_fold, rtol=1e-6, atol=1e-6)
    assert np.max(np.abs(a_eval - a)) > 1e-3  # a different key, other candidates


def test_pusher_stages_goal():
    """B.1.6: hand goal = puck; puck goal = puck until the hand is within 0.1 of it, then the target. choose acts
    with pi on that goal (the episode's hand goal is ignored)."""
    target = np.array([0.7, -0.4])
    s = np.zeros((4, 10))
    s[:, 8:10] = [0.2, 0.3]
    s[:, 6:8] = s[:, 8:10] + np.array([[0.5, 0.0], [0.0, 0.11], [0.09, 0.0], [0.0, 0.0]])
    agent = make_tdm("pusher2d", {}, {"actor_hidden": (16, 16), "critic_hidden": (16, 16)})
    assert agent.plan.kind == "pusher_stages"
    actor, critic = _random_nets(agent, 9)
    X = np.concatenate([s, np.full((4, 2), 9.0), np.broadcast_to(target, (4, 2)), np.full((4, 1), 2.0)], 1)

    @jax.jit
    def probe(s, x):
        return goals.pusher_goal(s, _f32(target)), jax.vmap(lambda xi: agent.choose(actor, critic, xi, jax.random.PRNGKey(0)))(x)

    g, (goal, a) = probe(_f32(s), _f32(X))
    g, goal = np.asarray(g), np.asarray(goal)
    puck = s[:, 8:10].astype(np.float32)
    np.testing.assert_array_equal(g[:, 0:2], puck)
    np.testing.assert_array_equal(g[:2, 2:4], puck[:2])
    np.testing.assert_array_equal(g[2:, 2:4], np.broadcast_to(target.astype(np.float32), (2, 2)))
    np.testing.assert_array_equal(goal, g)
    xg = np.concatenate([s, g, np.full((4, 1), agent.tdm.max_tau - 2.0)], 1)
    np.testing.assert_allclose(np.asarray(a), _np_mlp(actor, xg, tanh_out=True), rtol=1e-4, atol=1e-5)


# ------------------------------------------------------------------------ training helpers
def _train(agent, rb, n_updates, seed):
    """``n_updates`` of agent.update on agent.sample batches from a fresh state, in one jitted lax.scan."""
    @jax.jit
    def run(st, rb, key):
        def body(st, k):
            st, m = agent.update(st, agent.sample(rb, k))
            return st, m["critic_loss"]
        return jax.lax.scan(body, st, jax.random.split(key, n_updates))
    st, losses = run(_state(agent, seed), rb, jax.random.PRNGKey(seed))
    assert np.all(np.isfinite(np.asarray(losses)))
    return st


def _regression(s, a, s2, agent, n_updates, seed):
    """A one-step model s' = m(s, a) (MSE) with the TDM critic's hidden sizes, init, optimizer (Adam, critic lr),
    batch size and number of steps."""
    c = agent.cfg
    opt = optax.adam(c.critic_lr)
    S, A, S2 = _f32(s), _f32(a), _f32(s2)
    p0 = _params(np.random.default_rng(seed), s.shape[1], c.critic_hidden, s2.shape[1], a.shape[1], 0, final_init=c.final_init)

    @jax.jit
    def run(p, key):
        def body(carry, k):
            p, o = carry
            i = jax.random.randint(k, (c.batch_size,), 0, len(s))
            loss, gr = jax.value_and_grad(lambda p: jnp.mean(jnp.sum((mlp_apply(p, S[i], extra=A[i]) - S2[i]) ** 2, -1)))(p)
            u, o = opt.update(gr, o, p)
            return (optax.apply_updates(p, u), o), loss
        return jax.lax.scan(body, (p, opt.init(p)), jax.random.split(key, n_updates))[0][0]
    return run(p0, jax.random.PRNGKey(seed))


# ------------------------------------------------------------------------ 7. tau = 0 is a model
def test_tau_zero_learns_a_one_step_model_linear():
    """max_tau = 0 on s' = A s + B a (A: 0.9 x a rotation, 2-D state, 1-D action in [-1, 1], 100 episodes of 20
    steps, goals relabelled by the agent; 3000 updates). The loss pins f only up to its reflection 2g - s' about g;
    the learned f(s, a, g, 0) is the g-independent solution s'. For goals drawn from the data's states its mean
    |error| is within 2x that of a plain regression model with the same size, init, optimizer, batch and steps
    (measured over 4 seeds: 1.0-1.3x); for far goals (N(0, (2 std)^2), mostly outside the relabelled goals'
    range) within 4x (measured 1.8-2.3x); both below 2% of std(s') (measured <= 1.1%). Q(s, a, s', 0) ~ 0: its
    mean |Q| is below 2% of that at the data goals (measured 0.3%)."""
    rng = np.random.default_rng(0)
    th = 0.5
    A = 0.9 * np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    B = np.array([[0.5], [0.2]])
    E, H = 100, 20
    acts = rng.uniform(-1, 1, (E, H, 1))
    states = np.zeros((E, H + 1, 2))
    states[:, 0] = rng.standard_normal((E, 2))
    for t in range(H):
        states[:, t + 1] = states[:, t] @ A.T + acts[:, t] @ B.T
    lay = goals.Layout("synthetic", 2, 1, (0, 1), (1.0, 1.0), H)
    rows = _episode_rows(states, acts, rng.standard_normal((E, 2)))
    rb = _replay(lay, *rows, cap=E * H)
    agent = _agent(lay, {"max_tau": 0, "reward_scale": 1.0})
    U = 3000
    st = _train(agent, rb, U, 0)
    reg = _regression(rows[0], rows[2], rows[1], agent, U, 1)
    M = 2000
    s = (rng.standard_normal((M, 2)) * rows[0].std(0)).astype(np.float32)
    a = rng.uniform(-1, 1, (M, 1)).astype(np.float32)
    s2 = s @ A.T + a @ B.T
    fj, qj = jax.jit(agent.f), jax.jit(agent.q)
    zero = np.zeros((M, 1), np.float32)
    reg_err = np.mean(np.abs(np.asarray(jax.jit(lambda p, x, u: mlp_apply(p, x, extra=u))(reg, _f32(s), _f32(a))) - s2))
    g_data = rows[1][rng.integers(0, len(rows[1]), M)]
    g_far = 2 * rng.standard_normal((M, 2)) * rows[1].std(0)
    errs = {}
    for name, g in (("data", g_data), ("far", g_far)):
        f = np.asarray(fj(st.critic, _f32(np.concatenate([s, g, zero], 1)), _f32(a)))
        errs[name] = np.mean(np.abs(f - s2))
    sd = s2.std()
    print(f"tau0 linear: tdm err {errs}, regression {reg_err:.4g}, std(s') {sd:.3g}")
    assert errs["data"] < 2 * reg_err and errs["far"] < 4 * reg_err
    assert max(errs["far"], reg_err) < 0.02 * sd
    q_self = np.abs(np.asarray(qj(st.critic, _f32(np.concatenate([s, s2, zero], 1)), _f32(a))))
    q_rand = np.abs(np.asarray(qj(st.critic, _f32(np.concatenate([s, g_data, zero], 1)), _f32(a))))
    print(f"tau0 linear: mean |Q(s, a, s', 0)| / mean |Q(s, a, g, 0)| = {np.mean(q_self) / np.mean(q_rand):.3g}")
    assert np.mean(q_self) < 0.02 * np.mean(q_rand)


def test_tau_zero_learns_a_one_step_model_reacher():
    """The same on the 7-DoF reacher (17-D state and goal, 7-D action): 20 random-action episodes (2000
    transitions; 2 more held out), max_tau 0, reward_scale 1 (with the preset's 100, f would learn
    g + 100 (s' - g), not s'), 3000 updates of 64x64 networks. Both models are still underfit at this budget
    (errors ~16% of the mean std of s'), so the check is relative: f(s, a, g, 0) on held-out transitions, goals =
    random states of the data, has an error within 1.5x of the regression model's (measured over 3 seeds:
    0.88-0.93x), both below 30% of the mean std of s' (measured 15-18%), and |Q(s, a, s', 0)| below 25% of
    |Q| at the random goals (measured 13%)."""
    env = goals.make_env("reacher7dof", 0)
    rng = np.random.default_rng(1)
    rows = {k: [] for k in ("s", "s2", "a", "t", "g")}
    for ep in range(22):
        obs, _ = env.reset(seed=ep)
        for _ in range(200):
            a = rng.uniform(-1, 1, 7).astype(np.float32)
            nxt, _, term, trunc, _ = env.step(a)
            for k, v in (("s", obs["observation"]), ("s2", nxt["observation"]), ("a", a), ("t", obs["t"][0]),
                         ("g", obs["desired_goal"])):
                rows[k].append(v)
            obs = nxt
            if term or trunc:
                break
    env.close()
    R = {k: np.asarray(v, np.float64) for k, v in rows.items()}
    lay = goals.layout("reacher7dof")
    assert len(R["s"]) == 22 * lay.horizon and R["t"].max() == lay.horizon - 1
    n_train = 20 * lay.horizon
    tr = {k: v[:n_train] for k, v in R.items()}
    rb = _replay(lay, tr["s"], tr["s2"], tr["a"], tr["t"], tr["g"], cap=n_train)
    agent = make_tdm("reacher7dof", {"max_tau": 0, "reward_scale": 1.0}, {"actor_hidden": (64, 64), "critic_hidden": (64, 64)})
    U = 3000
    st = _train(agent, rb, U, 0)
    reg = _regression(tr["s"], tr["a"], tr["s2"], agent, U, 1)
    s, a, s2 = R["s"][n_train:], R["a"][n_train:], R["s2"][n_train:]
    g = tr["s2"][rng.integers(0, n_train, len(s))]
    zero = np.zeros((len(s), 1))
    f = np.asarray(jax.jit(agent.f)(st.critic, _f32(np.concatenate([s, g, zero], 1)), _f32(a)))
    err = np.mean(np.abs(f - s2))
    reg_err = np.mean(np.abs(np.asarray(jax.jit(lambda p, x, u: mlp_apply(p, x, extra=u))(reg, _f32(s), _f32(a))) - s2))
    sd = np.mean(s2.std(0))
    print(f"tau0 reacher: tdm err {err:.4g}, regression {reg_err:.4g}, mean std(s') {sd:.4g}")
    assert err < 1.5 * reg_err and max(err, reg_err) < 0.3 * sd
    qj = jax.jit(agent.q)
    q_self = np.abs(np.asarray(qj(st.critic, _f32(np.concatenate([s, s2, zero], 1)), _f32(a))))
    q_rand = np.abs(np.asarray(qj(st.critic, _f32(np.concatenate([s, g, zero], 1)), _f32(a))))
    assert np.mean(q_self) < 0.25 * np.mean(q_rand)


# ------------------------------------------------------------------------ 8. tau-step outcome (TDM learns)
def test_tdm_learns_the_tau_step_outcome_of_an_integrator():
    """s' = s + c a (c = 0.1, a in [-1, 1], H = 20, max_tau 3, 100 random-action episodes): after a then tau
    greedy steps the best reachable outcome is s1 + clip(g - s1, -c tau, c tau), s1 = s + c a. After 6000
    updates (target networks' Polyak rate 0.01 instead of 0.001 and actor lr 1e-3, so three levels of
    bootstrapping settle in a test's budget) f(s, a, g, tau) matches it for tau = 0..3: mean |error| < 0.3 c
    (measured over 4 seeds: at most 0.15 c). The greedy policy pi(s, g, tau) on the rollout tau schedule
    (3, 2, 1, 0) ends 4 steps from |g - s| <= 3c closer to g than random actions, by far (measured: 0.005 vs
    0.17; asserted < 0.5x random and < 0.2 c)."""
    c, H, E = 0.1, 20, 100
    rng = np.random.default_rng(0)
    acts = rng.uniform(-1, 1, (E, H, 1))
    states = rng.uniform(-1, 1, (E, 1, 1)) + c * np.concatenate([np.zeros((E, 1, 1)), np.cumsum(acts, 1)], 1)
    lay = goals.Layout("synthetic", 1, 1, (0,), (1.0,), H)
    rb = _replay(lay, *_episode_rows(states, acts, rng.uniform(-1, 1, (E, 1))), cap=E * H)
    agent = _agent(lay, {"max_tau": 3, "reward_scale": 1.0, "vectorized": True}, tau=0.01, actor_lr=1e-3)
    st = _train(agent, rb, 6000, 0)
    M = 3000
    s = rng.uniform(-0.8, 0.8, (M, 1))
    a = rng.uniform(-1, 1, (M, 1))
    g = s + rng.uniform(-0.5, 0.5, (M, 1))
    fj = jax.jit(agent.f)
    errs = []
    for tau in range(4):
        f = np.asarray(fj(st.critic, _f32(np.concatenate([s, g, np.full((M, 1), tau)], 1)), _f32(a)))
        s1 = s + c * a
        errs.append(np.mean(np.abs(f - (s1 + np.clip(g - s1, -c * tau, c * tau)))))
    print("tau-step outcome mean |error| / c per tau:", np.round(np.array(errs) / c, 3))
    assert max(errs) < 0.3 * c
    K = 2000
    s0 = rng.uniform(-0.8, 0.8, (K, 1))
    g = s0 + rng.uniform(-3 * c, 3 * c, (K, 1))
    pol = jax.jit(lambda x: agent.policy(st.actor, x))
    sp, sr = s0.copy(), s0.copy()
    for t in range(4):
        tau = np.asarray(agent.rollout_tau(jnp.asarray(float(t))))
        sp = sp + c * np.asarray(pol(_f32(np.concatenate([sp, g, np.full((K, 1), tau)], 1))), np.float64)
        sr = sr + c * rng.uniform(-1, 1, (K, 1))
    d_pol, d_rand = np.mean(np.abs(sp - g)), np.mean(np.abs(sr - g))
    print(f"greedy policy final distance {d_pol:.4g}, random {d_rand:.4g}")
    assert d_pol < 0.5 * d_rand and d_pol < 0.2 * c
