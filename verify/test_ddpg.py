"""common.ddpg and common.nets: init ranges, soft update, the TD target by hand, torch gradient
equivalence (with and without batch norm), scan-of-updates == loop-of-updates, presets, and batch
norm's placement, running statistics and eval-mode acting."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import torch

from common.config import ConfigError
from common.ddpg import DDPG, PRESETS, DDPGConfig, ddpg_config, optimizers
from common.nets import mlp_apply, mlp_init, soft_update
from verify import torch_ref

tmap = jax.tree_util.tree_map
leaves = jax.tree_util.tree_leaves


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
    _, (q, _) = agent.critic_loss(st.critic, st.actor_target, st.critic_target, b)
    q_next = agent.q(st.critic_target, b["next_obs"], agent.policy(st.actor_target, b["next_obs"]))
    y = np.where(np.asarray(b["terminated"]) == 1, 2.0 * np.asarray(b["reward"]),
                 2.0 * np.asarray(b["reward"]) + 0.9 * np.asarray(q_next))  # truncated rows still bootstrap
    loss, _ = agent.critic_loss(st.critic, st.actor_target, st.critic_target, b)
    assert float(loss) == pytest.approx(float(np.mean((np.asarray(q) - y) ** 2)), rel=1e-5)
    # the target uses the *target* networks: changing the online actor must not move the loss
    st2 = st._replace(actor=jax.tree_util.tree_map(lambda x: x + 1.0, st.actor))
    loss2, _ = agent.critic_loss(st2.critic, st2.actor_target, st2.critic_target, b)
    assert float(loss2) == float(loss)


def _f32(x):
    return jnp.asarray(np.asarray(x, np.float32))


def _random_bn(st, seed):
    """``st`` with random batch-norm scales, offsets and running statistics (init's are 1, 0, 0, 1)."""
    rng = np.random.default_rng(seed)

    def net(layers):
        return [{**layer, "bn": {"scale": _f32(rng.uniform(0.5, 1.5, layer["bn"]["scale"].shape)),
                                 "offset": _f32(rng.normal(0.0, 0.3, layer["bn"]["offset"].shape))}}
                if "bn" in layer else layer for layer in layers]

    def stats(ss):
        return [{"mean": _f32(rng.normal(0.0, 0.5, s["mean"].shape)), "var": _f32(rng.uniform(0.5, 2.0, s["var"].shape))}
                for s in ss]

    return st._replace(actor=net(st.actor), critic=net(st.critic), actor_target=net(st.actor_target),
                       critic_target=net(st.critic_target), actor_stats=stats(st.actor_stats),
                       critic_stats=stats(st.critic_stats), actor_target_stats=stats(st.actor_target_stats),
                       critic_target_stats=stats(st.critic_target_stats))


@pytest.mark.parametrize("action_layer, batch_norm", [(0, False), (1, False), (0, True), (1, True), (2, True)])
def test_losses_and_gradients_match_torch(action_layer, batch_norm):
    """Losses, gradients and (batch norm) running statistics against torch. With batch norm, placed as
    in the DDPG paper (supp. 7): every layer input of mu; Q's state input and hidden activations up
    to the action's layer. Train mode for Q(s, a) in the critic loss and mu(s) in the actor loss;
    eval mode (running statistics) for mu', Q' and for Q in the actor loss."""
    decay, B = 0.9, 16
    agent = DDPG(ddpg_config("ddpg_paper", critic_action_layer=action_layer, actor_hidden=(32, 16),
                             critic_hidden=(24, 12), gamma=0.95, batch_norm=batch_norm, bn_decay=decay), 5, 3)
    st = agent.init(jax.random.PRNGKey(1))
    st = st._replace(actor_target=tmap(lambda x: 0.9 * x, st.actor), critic_target=tmap(lambda x: 1.1 * x, st.critic))
    if batch_norm:
        st = _random_bn(st, 3)
    b = _batch(B, 5, 3, key=2)
    (closs, (_, new_cstats)), cg = jax.jit(jax.value_and_grad(agent.critic_loss, has_aux=True))(
        st.critic, st.actor_target, st.critic_target, b, st.critic_stats, st.actor_target_stats, st.critic_target_stats)
    (aloss, new_astats), ag = jax.jit(jax.value_and_grad(agent.actor_loss, has_aux=True))(
        st.actor, st.critic, b, st.actor_stats, st.critic_stats)

    T = lambda tree: tmap(lambda x: torch.tensor(np.asarray(x), dtype=torch.float64, requires_grad=True), tree)  # noqa: E731
    S = lambda tree: tmap(lambda x: torch.tensor(np.asarray(x), dtype=torch.float64), tree)  # noqa: E731
    tb = {k: torch.tensor(np.asarray(v), dtype=torch.float64) for k, v in b.items()}
    critic, actor, at, ct = T(st.critic), T(st.actor), T(st.actor_target), T(st.critic_target)
    # running statistics, one torch copy per use: training-mode batch norm updates its copy in place
    cstats, astats, cstats_eval = S(st.critic_stats), S(st.actor_stats), S(st.critic_stats)
    atstats, ctstats = S(st.actor_target_stats), S(st.critic_target_stats)
    n_actor_bn = len(agent.cfg.actor_hidden) + 1 if batch_norm else 0  # every layer's input
    n_critic_bn = action_layer + 1 if batch_norm else 0  # the layers up to (and at) the action's, state part

    def pi(p, o, s, train):
        return torch_ref.mlp(p, o, out_act=torch.tanh, n_bn=n_actor_bn, stats=s, train=train, decay=decay)

    def qf(p, o, a, s, train):
        return torch_ref.mlp(p, o, extra=a, extra_at=action_layer, n_bn=n_critic_bn, stats=s, train=train, decay=decay)[..., 0]

    with torch.no_grad():  # targets in eval mode
        y = tb["reward"] + 0.95 * (1 - tb["terminated"]) * qf(ct, tb["next_obs"], pi(at, tb["next_obs"], atstats, False),
                                                                ctstats, False)
    tl = torch.mean((qf(critic, tb["obs"], tb["action"], cstats, True) - y) ** 2)
    tl.backward()
    critic_grads = [t.grad.clone() for t in leaves(critic)]
    ta = -torch.mean(qf(critic, tb["obs"], pi(actor, tb["obs"], astats, True), cstats_eval, False))
    ta.backward()
    assert float(closs) == pytest.approx(tl.item(), rel=1e-4)
    assert float(aloss) == pytest.approx(ta.item(), rel=1e-4)
    assert len(leaves(cg)) == len(critic_grads) == 6 + 2 * n_critic_bn  # w, b per layer (+ scale, offset per BN)
    for g, t in zip(leaves(cg), critic_grads, strict=True):
        np.testing.assert_allclose(np.asarray(g), t.numpy(), rtol=2e-3, atol=1e-6 * max(1.0, np.max(np.abs(t.numpy()))))
    for g, t in zip(leaves(ag), leaves(actor), strict=True):
        np.testing.assert_allclose(np.asarray(g), t.grad.numpy(), rtol=2e-3, atol=1e-6 * max(1.0, np.max(np.abs(t.grad.numpy()))))
    # running statistics: the critic loss moves the critic's, the actor loss the actor's (eval-mode Q: not the critic's)
    assert len(new_cstats) == n_critic_bn and len(new_astats) == n_actor_bn
    torch_ref.assert_running_stats_match(new_cstats, cstats, st.critic_stats, decay, B)
    torch_ref.assert_running_stats_match(new_astats, astats, st.actor_stats, decay, B)
    for t, o in zip(leaves(cstats_eval) + leaves(atstats) + leaves(ctstats),
                    leaves(st.critic_stats) + leaves(st.actor_target_stats) + leaves(st.critic_target_stats), strict=True):
        np.testing.assert_array_equal(t.numpy(), np.asarray(o, np.float64))  # eval mode left these alone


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


def test_target_every_hard_copy_and_polyak_per_k_updates():
    """target_every = k: the targets stay put for k - 1 updates and move (tau 1: become the online nets) after the
    k-th; tau < 1 with k > 1 is one Polyak step per k updates."""
    small = {"actor_hidden": (8,), "critic_hidden": (8,), "batch_size": 8}
    batches = [_batch(8, 4, 2, key=20 + i) for i in range(6)]
    hard = DDPG(ddpg_config("ch5", **small, tau=1.0, target_every=3), 4, 2)
    st0 = hard.init(jax.random.PRNGKey(1))
    st, upd = st0, jax.jit(hard.update)
    for i, b in enumerate(batches):
        st, _ = upd(st, b)
        same_as_online = all(np.array_equal(np.asarray(t), np.asarray(o)) for t, o in zip(
            leaves((st.actor_target, st.critic_target)), leaves((st.actor, st.critic)), strict=True))
        same_as_init = all(np.array_equal(np.asarray(t), np.asarray(o)) for t, o in zip(
            leaves((st.actor_target, st.critic_target)), leaves((st0.actor_target, st0.critic_target)), strict=True))
        assert same_as_online == (i in (2, 5)), i  # copied after the 3rd and 6th update
        assert same_as_init == (i < 2), i
    # Polyak once per env step of 2 updates: after 2 updates target = tau * online_2 + (1 - tau) * target_0
    soft = DDPG(ddpg_config("ch5", **small, tau=0.1, target_every=0, updates_per_step=2), 4, 2)  # 0: per env step
    st0 = soft.init(jax.random.PRNGKey(1))
    st1, _ = soft.update(st0, batches[0])
    st2, _ = soft.update(st1, batches[1])
    for t0, t1 in zip(leaves(st0.critic_target), leaves(st1.critic_target), strict=True):
        np.testing.assert_array_equal(np.asarray(t0), np.asarray(t1))
    for t, o, t0 in zip(leaves(st2.critic_target), leaves(st2.critic), leaves(st0.critic_target), strict=True):
        np.testing.assert_allclose(np.asarray(t), 0.1 * np.asarray(o) + 0.9 * np.asarray(t0), rtol=1e-6, atol=1e-7)


def test_actor_first_steps_against_the_old_critic():
    """actor_first: the actor's gradient is that of -Q under the critic before this update's critic step."""
    cfg = {"actor_hidden": (8,), "critic_hidden": (8,), "batch_size": 8}
    b = _batch(8, 4, 2, key=5)
    first, after = (DDPG(ddpg_config("ch5", **cfg, actor_first=f), 4, 2) for f in (True, False))
    st0 = first.init(jax.random.PRNGKey(2))
    s_first, _ = first.update(st0, b)
    s_after, _ = after.update(st0, b)
    for a, c in zip(leaves(s_first.critic), leaves(s_after.critic), strict=True):  # the critic step is the same
        np.testing.assert_array_equal(np.asarray(a), np.asarray(c))
    aopt, _ = optimizers(first.cfg)
    g = jax.grad(lambda actor: first.actor_loss(actor, st0.critic, b)[0])(st0.actor)
    upd, _ = aopt.update(g, st0.actor_opt, st0.actor)
    for a, e in zip(leaves(s_first.actor), leaves(jax.tree_util.tree_map(lambda p, u: p + u, st0.actor, upd)),
                    strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(e), rtol=1e-6, atol=1e-7)
    assert any(not np.allclose(np.asarray(a), np.asarray(c)) for a, c in zip(leaves(s_first.actor),
                                                                           leaves(s_after.actor), strict=True))


@pytest.mark.parametrize("batch_norm", [False, True])
def test_weight_decay_only_on_weights(batch_norm):
    agent = DDPG(ddpg_config("ddpg_paper", critic_lr=1e-9, actor_hidden=(8,), critic_hidden=(8, 8), batch_norm=batch_norm), 2, 1)
    st = agent.init(jax.random.PRNGKey(0))
    _, copt = optimizers(agent.cfg)
    zero = jax.tree_util.tree_map(jnp.zeros_like, st.critic)
    upd, _ = copt.update(zero, copt.init(st.critic), st.critic)
    # with zero loss gradient only the L2 term acts: weights move, biases (and batch-norm scales, offsets) do not
    assert all(float(jnp.max(jnp.abs(layer["b"]))) == 0 for layer in upd)
    assert all(float(jnp.max(jnp.abs(layer["w"]))) > 0 for layer in upd)
    assert sum("bn" in layer for layer in upd) == (2 if batch_norm else 0)
    assert all(float(jnp.max(jnp.abs(x))) == 0 for layer in upd if "bn" in layer for x in leaves(layer["bn"]))


def test_presets_build_and_differ_only_where_cited():
    for name in PRESETS:
        ddpg_config(name)
    c5 = ddpg_config("ch5")
    assert c5.actor_hidden == (300, 300) and c5.batch_size == 128 and c5.tau == 1e-3  # B.1.3
    c3 = ddpg_config("ch3")
    assert c3.actor_hidden == (200, 200) and c3.updates_per_step == 5  # thesis 3.3
    assert c3.critic_weight_decay == 0.0  # the author's rllab++ DDPG (rlbayes/rllabplusplus)
    assert ddpg_config("cleanrl").final_init is None


def test_policy_output_in_action_box():
    agent = DDPG(ddpg_config("ch5"), 3, 2)
    st = agent.init(jax.random.PRNGKey(0))
    st = st._replace(actor=jax.tree_util.tree_map(lambda x: 100 * x, st.actor))
    a = mlp_apply(st.actor, jnp.ones((4, 3)) * 10, out_activation=jnp.tanh)
    assert float(jnp.max(jnp.abs(a))) <= 1.0
    _, a2 = agent.act(st, jnp.ones(3) * 10, True)
    assert float(jnp.max(jnp.abs(a2))) <= 1.0


# ---------------------------------------------------------------------------------------- batch norm
def test_batch_norm_off_by_default_and_placement():
    assert DDPGConfig().batch_norm is False and all(not ddpg_config(p).batch_norm for p in PRESETS)
    assert DDPGConfig().bn_decay == 0.99
    with pytest.raises(ConfigError, match=r"DDPGConfig\.bn_decay"):
        DDPGConfig(bn_decay=0.0)
    # off: the plain MLPs, no running statistics (the state's arrays are those of DDPG without the option)
    st = jax.eval_shape(DDPG(ddpg_config("ch3"), 7, 2).init, jax.random.PRNGKey(0))
    assert not any("bn" in layer for layer in st.actor + st.critic + st.actor_target + st.critic_target)
    assert st.actor_stats == st.critic_stats == st.actor_target_stats == st.critic_target_stats == []
    # on (supp. 7): the state input and every hidden activation of mu; Q's up to the action's layer
    for action_layer in (0, 1, 2):
        agent = DDPG(ddpg_config("ch3", batch_norm=True, actor_hidden=(30, 20), critic_hidden=(40, 10),
                                 critic_action_layer=action_layer), 7, 2)
        st = jax.eval_shape(agent.init, jax.random.PRNGKey(0))
        assert [layer["bn"]["scale"].shape[0] for layer in st.actor] == [7, 30, 20]
        assert [layer["bn"]["offset"].shape[0] for layer in st.critic if "bn" in layer] == [7, 40, 10][:action_layer + 1]
        assert ["bn" in layer for layer in st.critic] == [i <= action_layer for i in range(3)]
        for net, stats in ((st.actor, st.actor_stats), (st.critic, st.critic_stats),
                           (st.actor_target, st.actor_target_stats), (st.critic_target, st.critic_target_stats)):
            assert [s["mean"].shape for s in stats] == [layer["bn"]["scale"].shape for layer in net if "bn" in layer]
            assert [s["var"].shape for s in stats] == [s["mean"].shape for s in stats]


def test_batch_norm_update_running_stats_and_targets():
    """One update: the critic's running stats are the critic loss's, the actor's the actor loss's (with the
    new critic); by hand for the first (state-input) batch norm; target stats Polyak-averaged; scales trained."""
    tau, decay = 0.1, 0.99
    agent = DDPG(ddpg_config("ch3", actor_hidden=(16, 16), critic_hidden=(16, 16), batch_size=16, batch_norm=True,
                             tau=tau, actor_lr=1e-2, critic_lr=1e-2), 4, 2)
    st = _random_bn(agent.init(jax.random.PRNGKey(0)), 1)
    b = _batch(16, 4, 2, key=5)
    new, m = jax.jit(agent.update)(st, b)
    assert all(np.isfinite(float(m[k])) for k in ("critic_loss", "actor_loss", "q_mean"))
    _, (_, cstats) = jax.jit(agent.critic_loss)(st.critic, st.actor_target, st.critic_target, b, st.critic_stats,
                                                  st.actor_target_stats, st.critic_target_stats)
    _, astats = jax.jit(agent.actor_loss)(st.actor, new.critic, b, st.actor_stats, cstats)
    for a, c in zip(leaves((new.critic_stats, new.actor_stats)), leaves((cstats, astats)), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(c), rtol=1e-6, atol=1e-7)
    obs = np.asarray(b["obs"], np.float64)
    for stats, old in ((new.critic_stats, st.critic_stats), (new.actor_stats, st.actor_stats)):
        np.testing.assert_allclose(stats[0]["mean"], decay * np.asarray(old[0]["mean"]) + (1 - decay) * obs.mean(0), rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(stats[0]["var"], decay * np.asarray(old[0]["var"]) + (1 - decay) * obs.var(0), rtol=1e-5, atol=1e-6)
    for t_new, s_new, t_old in zip(leaves((new.actor_target_stats, new.critic_target_stats, new.actor_target, new.critic_target)),
                                   leaves((new.actor_stats, new.critic_stats, new.actor, new.critic)),
                                   leaves((st.actor_target_stats, st.critic_target_stats, st.actor_target, st.critic_target)),
                                   strict=True):
        np.testing.assert_allclose(np.asarray(t_new), tau * np.asarray(s_new) + (1 - tau) * np.asarray(t_old), rtol=1e-5, atol=1e-6)
    for net_new, net_old in ((new.actor, st.actor), (new.critic, st.critic)):
        for ln, lo in zip(net_new, net_old, strict=True):
            if "bn" in lo:
                assert np.max(np.abs(np.asarray(ln["bn"]["scale"]) - np.asarray(lo["bn"]["scale"]))) > 0


def test_batch_norm_acting_uses_running_stats():
    """act (explore off) is mu in eval mode: works on a single observation, equals the formula with the
    running statistics, does not depend on the rest of a batch, and leaves the statistics alone."""
    agent = DDPG(ddpg_config("ch3", actor_hidden=(8, 6), critic_hidden=(8, 8), batch_norm=True), 3, 2)
    st = _random_bn(agent.init(jax.random.PRNGKey(0)), 2)
    obs = np.array([0.3, -1.2, 2.0], np.float32)
    st2, a = jax.jit(agent.act, static_argnums=2)(st, _f32(obs), False)
    h = obs.astype(np.float64)
    for i, layer in enumerate(st.actor):
        s, bn = st.actor_stats[i], layer["bn"]
        h = (h - np.asarray(s["mean"])) / np.sqrt(np.asarray(s["var"]) + 1e-5) * np.asarray(bn["scale"]) + np.asarray(bn["offset"])
        h = h @ np.asarray(layer["w"], np.float64) + np.asarray(layer["b"])
        h = np.maximum(h, 0.0) if i < len(st.actor) - 1 else np.tanh(h)
    assert a.shape == (2,)
    np.testing.assert_allclose(np.asarray(a), h, rtol=1e-5, atol=1e-6)
    assert all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(leaves(st2.actor_stats), leaves(st.actor_stats), strict=True))
    batch = np.stack([obs, obs + 1.0, -obs, obs * 3.0])
    np.testing.assert_allclose(np.asarray(jax.jit(agent.policy)(st.actor, _f32(batch), st.actor_stats))[0], np.asarray(a),
                               rtol=1e-6, atol=1e-7)
    _, a_explore = jax.jit(agent.act, static_argnums=2)(st, _f32(obs), True)
    assert a_explore.shape == (2,) and float(jnp.max(jnp.abs(a_explore))) <= 1.0
