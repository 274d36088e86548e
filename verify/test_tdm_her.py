"""HER and DDPG-sparse (papers/tdm_iclr18/her.py): the sparse reward is the task's success test on the
relabelled goal, HER relabels its 80% with future states of the same episode, DDPG-sparse none, and the
actor's pre-tanh penalty is DDPG's loss plus action_l2 * mean(pre^2)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from common.config import ConfigError
from common.ddpg import DDPG
from common.replay import replay_add, replay_init, transition_spec
from papers.tdm_iclr18 import goals
from papers.tdm_iclr18.her import HER, her_configs

TASK = "reacher7dof"


@pytest.fixture(scope="module")
def replay():
    """300 random-action steps (3 episodes) of the reacher in the loop's [s | g | t] rows."""
    lay = goals.layout(TASK)
    env = goals.make_env(TASK, 0)
    rb = replay_init(transition_spec(lay.in_dim, lay.act_dim), 1000)
    add = jax.jit(replay_add)
    rng = np.random.default_rng(0)
    o, _ = env.reset(seed=0)
    for _ in range(300):
        a = rng.uniform(-1, 1, lay.act_dim).astype(np.float32)
        o2, r, te, tr, _ = env.step(a)
        rb = add(rb, {"obs": goals.flat_obs_t(o), "action": a, "reward": np.float32(r),
                      "next_obs": goals.flat_obs_t(o2), "terminated": np.float32(te), "truncated": np.float32(tr)})
        o = env.reset()[0] if tr else o2
    return rb, env.unwrapped


def _agent(method, **her):
    lay = goals.layout(TASK)
    hcfg, dcfg = her_configs(method, her, {"batch_size": 4096, "actor_hidden": (32, 32), "critic_hidden": (32, 32)})
    return HER(dcfg, lay.obs_dim + lay.goal_dim, lay.act_dim, her=hcfg, lay=lay), lay


@pytest.mark.parametrize("method, future", [("her", 0.8), ("ddpg_sparse", 0.0)])
def test_sparse_reward_and_goal_relabelling(replay, method, future):
    rb, env = replay
    agent, lay = _agent(method, success_eps=0.3)
    b = jax.device_get(jax.jit(agent.sample)(rb, jax.random.PRNGKey(1)))
    s2, g = b["next_obs"][:, :lay.obs_dim], b["obs"][:, lay.obs_dim:]
    d = env.task_distance(s2[:, list(lay.goal_indices)], g)  # the task's own numpy distance
    np.testing.assert_array_equal(b["reward"], -(d > 0.3).astype(np.float32))
    assert 0.02 < -b["reward"].mean() < 0.98  # both outcomes occur, so the check above can fail
    gs = lay.obs_dim, lay.obs_dim + lay.goal_dim
    targets = {tuple(np.asarray(rb.data["obs"][i, gs[0]:gs[1]])) for i in (0, 100, 200)}  # the 3 episodes' goals
    kept = np.mean([tuple(row) in targets for row in g])
    assert abs((1 - kept) - future) < 0.03, (kept, future)  # 4096 samples: 5 sigma of a binomial ~ 0.03
    assert agent.cfg.tau == 0.05  # B.1.3: polyak 0.95


def test_pre_tanh_penalty(replay):
    rb, _ = replay
    her, lay = _agent("her", action_l2=0.5)
    base = DDPG(her.cfg, her.obs_dim, her.act_dim)
    st = her.init(jax.random.PRNGKey(0))
    batch = jax.jit(her.sample)(rb, jax.random.PRNGKey(2))
    from common.nets import mlp_apply

    pre = mlp_apply(st.actor, batch["obs"])
    got = her.actor_loss(st.actor, st.critic, batch)[0]
    want = base.actor_loss(st.actor, st.critic, batch)[0] + 0.5 * jnp.mean(pre ** 2)
    np.testing.assert_allclose(got, want, rtol=1e-6)
    assert float(jnp.mean(pre ** 2)) > 0


def test_her_acts_on_s_and_g_only():
    agent, lay = _agent("her")
    st = agent.init(jax.random.PRNGKey(0))
    x = jnp.arange(lay.in_dim, dtype=jnp.float32) / lay.in_dim
    a1 = agent.act(st, x, False)[1]
    a2 = agent.act(st, x.at[-1].set(77.0), False)[1]  # t changes nothing
    np.testing.assert_array_equal(a1, a2)
    np.testing.assert_array_equal(a1, agent.policy(st.actor, x[:-1]))
    with pytest.raises(ValueError, match="unknown goal-conditioned baseline"):
        her_configs("her2")


def test_her_refuses_batch_norm():
    """The pre-tanh penalty runs the actor without batch norm: the option fails at construction, named."""
    lay = goals.layout(TASK)
    hcfg, dcfg = her_configs("her", {}, {"batch_norm": True})
    with pytest.raises(ConfigError, match=r"HER: DDPGConfig\.batch_norm = True is not supported"):
        HER(dcfg, lay.obs_dim + lay.goal_dim, lay.act_dim, her=hcfg, lay=lay)
