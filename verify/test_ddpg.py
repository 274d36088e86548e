"""common.ddpg and common.nets: init ranges, soft update, the TD target by hand, torch gradient
equivalence, scan-of-updates == loop-of-updates, presets."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import torch

from common.ddpg import DDPG, PRESETS, ddpg_config
from common.nets import mlp_apply, mlp_init, soft_update


def test_init_ranges_follow_ddpg_paper():
    p = mlp_init(jax.random.PRNGKey(0), 10, (400, 300), 2, final_init=3e-3, extra_dim=4, extra_at=1)
    assert p[0]["w"].shape == (10, 400) and p[1]["w"].shape == (404, 300) and p[2]["w"].shape == (300, 2)
    assert float(jnp.max(jnp.abs(p[0]["w"]))) <= 1 / np.sqrt(10)
    assert float(jnp.max(jnp.abs(p[1]["w"]))) <= 1 / np.sqrt(404)
    assert float(jnp.max(jnp.abs(p[2]["w"]))) <= 3e-3
    assert float(jnp.max(jnp.abs(p[1]["w"]))) > 0.9 / np.sqrt(404)  # uniform over the whole range


def test_soft_update_by_hand():
    t = {"w": jnp.array([0.0, 10.0])}
    o = {"w": jnp.array([1.0, 0.0])}
    np.testing.assert_allclose(soft_update(t, o, 0.001)["w"], [0.001, 9.99], rtol=1e-6)
    np.testing.assert_allclose(soft_update(t, o, 1.0)["w"], [1.0, 0.0])


def _batch(n, obs_dim, act_dim, key=0):
    k = jax.random.split(jax.random.PRNGKey(key), 4)
    return {"obs": jax.random.normal(k[0], (n, obs_dim)), "action": jax.random.uniform(k[1], (n, act_dim), minval=-1),
            "reward": jax.random.normal(k[2], (n,)), "next_obs": jax.random.normal(k[3], (n, obs_dim)),
            "terminated": jnp.array([0.0, 1.0, 0.0, 1.0] * (n // 4)), "truncated": jnp.array([1.0, 0.0, 0.0, 1.0] * (n // 4))}


def test_td_target_masks_terminals_not_truncations():
    agent = DDPG(ddpg_config("ch5", gamma=0.9, reward_scale=2.0), 3, 2)
    st = agent.init(jax.random.PRNGKey(0))
    b = _batch(8, 3, 2)
    _, q = agent.critic_loss(st.critic, st.actor_target, st.critic_target, b)
    q_next = agent.q(st.critic_target, b["next_obs"], agent.policy(st.actor_target, b["next_obs"]))
    y = np.where(np.asarray(b["terminated"]) == 1, 2.0 * np.asarray(b["reward"]),
                 2.0 * np.asarray(b["reward"]) + 0.9 * np.asarray(q_next))  # truncated rows still bootstrap
    loss, _ = agent.critic_loss(st.critic, st.actor_target, st.critic_target, b)
    assert float(loss) == pytest.approx(float(np.mean((np.asarray(q) - y) ** 2)), rel=1e-5)
    # the target uses the *target* networks: changing the online actor must not move the loss
    st2 = st._replace(actor=jax.tree_util.tree_map(lambda x: x + 1.0, st.actor))
    loss2, _ = agent.critic_loss(st2.critic, st2.actor_target, st2.critic_target, b)
    assert float(loss2) == float(loss)


def _torch_mlp(params, x, extra, extra_at, act, out_act=None):
    h = x
    for i, layer in enumerate(params):
        if i == extra_at:
            h = torch.cat([h, extra], -1)
        h = h @ layer["w"] + layer["b"]
        if i < len(params) - 1:
            h = act(h)
    return out_act(h) if out_act else h


@pytest.mark.parametrize("action_layer", [0, 1])
def test_losses_and_gradients_match_torch(action_layer):
    agent = DDPG(ddpg_config("ddpg_paper", critic_action_layer=action_layer, actor_hidden=(32, 16),
                             critic_hidden=(24, 12), gamma=0.95), 5, 3)
    st = agent.init(jax.random.PRNGKey(1))
    st = st._replace(actor_target=jax.tree_util.tree_map(lambda x: 0.9 * x, st.actor),
                     critic_target=jax.tree_util.tree_map(lambda x: 1.1 * x, st.critic))
    b = _batch(16, 5, 3, key=2)
    (closs, _), cg = jax.value_and_grad(agent.critic_loss, has_aux=True)(st.critic, st.actor_target, st.critic_target, b)
    aloss, ag = jax.value_and_grad(agent.actor_loss)(st.actor, st.critic, b)

    T = lambda tree: jax.tree_util.tree_map(lambda x: torch.tensor(np.asarray(x), dtype=torch.float64, requires_grad=True), tree)  # noqa: E731
    tb = {k: torch.tensor(np.asarray(v), dtype=torch.float64) for k, v in b.items()}
    critic, actor, at, ct = T(st.critic), T(st.actor), T(st.actor_target), T(st.critic_target)
    pi = lambda p, o: _torch_mlp(p, o, None, -1, torch.relu, torch.tanh)  # noqa: E731
    qf = lambda p, o, a: _torch_mlp(p, o, a, action_layer, torch.relu)[..., 0]  # noqa: E731
    with torch.no_grad():
        y = tb["reward"] + 0.95 * (1 - tb["terminated"]) * qf(ct, tb["next_obs"], pi(at, tb["next_obs"]))
    tl = torch.mean((qf(critic, tb["obs"], tb["action"]) - y) ** 2)
    tl.backward()
    critic_grads = [t.grad.clone() for t in jax.tree_util.tree_leaves(critic)]
    ta = -torch.mean(qf(critic, tb["obs"], pi(actor, tb["obs"])))
    ta.backward()
    assert float(closs) == pytest.approx(tl.item(), rel=1e-4)
    assert float(aloss) == pytest.approx(ta.item(), rel=1e-4)
    for g, t in zip(jax.tree_util.tree_leaves(cg), critic_grads, strict=True):
        np.testing.assert_allclose(np.asarray(g), t.numpy(), rtol=2e-3, atol=1e-6)
    for g, t in zip(jax.tree_util.tree_leaves(ag), jax.tree_util.tree_leaves(actor), strict=True):
        np.testing.assert_allclose(np.asarray(g), t.grad.numpy(), rtol=2e-3, atol=1e-6)


@pytest.mark.parametrize("policy_delay", [1, 2])
def test_scan_of_updates_equals_python_loop(policy_delay):
    agent = DDPG(ddpg_config("ch5", actor_hidden=(16, 16), critic_hidden=(16, 16), batch_size=8,
                             policy_delay=policy_delay, tau=0.05), 4, 2)
    st0 = agent.init(jax.random.PRNGKey(3))
    batches = [_batch(8, 4, 2, key=10 + i) for i in range(5)]
    st = st0
    upd = jax.jit(agent.update)
    for b in batches:
        st, _ = upd(st, b)
    stacked = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *batches)
    st_scan, ms = jax.jit(lambda s, bs: jax.lax.scan(agent.update, s, bs))(st0, stacked)
    for a, c in zip(jax.tree_util.tree_leaves(st), jax.tree_util.tree_leaves(st_scan), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(c), rtol=1e-5, atol=1e-7)
    # with a policy delay of 2 the actor moves only on even steps
    n_actor = int(np.sum(np.isfinite(np.asarray(ms["actor_loss"]))))
    assert n_actor == (5 if policy_delay == 1 else 3)
    assert int(st_scan.step) == 5


def test_weight_decay_only_on_weights():
    agent = DDPG(ddpg_config("ddpg_paper", critic_lr=1e-9, actor_hidden=(8,), critic_hidden=(8, 8)), 2, 1)
    st = agent.init(jax.random.PRNGKey(0))
    _, copt = agent._opts()
    zero = jax.tree_util.tree_map(jnp.zeros_like, st.critic)
    upd, _ = copt.update(zero, copt.init(st.critic), st.critic)
    # with zero loss gradient only the L2 term acts: weights move, biases do not
    assert all(float(jnp.max(jnp.abs(layer["b"]))) == 0 for layer in upd)
    assert all(float(jnp.max(jnp.abs(layer["w"]))) > 0 for layer in upd)


def test_presets_build_and_differ_only_where_cited():
    for name in PRESETS:
        ddpg_config(name)
    c5 = ddpg_config("ch5")
    assert c5.actor_hidden == (300, 300) and c5.batch_size == 128 and c5.tau == 1e-3  # B.1.3
    c3 = ddpg_config("ch3")
    assert c3.actor_hidden == (200, 200) and c3.updates_per_step == 5  # thesis 3.3
    assert c3.critic_weight_decay == 0.0  # rllab++ (REFERENCE.md)
    assert ddpg_config("cleanrl").final_init is None


def test_policy_output_in_action_box():
    agent = DDPG(ddpg_config("ch5"), 3, 2)
    st = agent.init(jax.random.PRNGKey(0))
    st = st._replace(actor=jax.tree_util.tree_map(lambda x: 100 * x, st.actor))
    a = mlp_apply(st.actor, jnp.ones((4, 3)) * 10, out_activation=jnp.tanh)
    assert float(jnp.max(jnp.abs(a))) <= 1.0
    _, a2 = agent.act(st, jnp.ones(3) * 10, True)
    assert float(jnp.max(jnp.abs(a2))) <= 1.0
