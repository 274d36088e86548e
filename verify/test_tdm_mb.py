"""The chapter-5 model-based baseline (B.1.4): normalization statistics, model learning on a linear
system, random shooting with a perfect model, and a short run through the real off-policy loop."""

import jax
import jax.numpy as jnp
import numpy as np

from common import runs
from common.config import replace
from common.loop import LoopConfig
from common.replay import Replay, capacity, replay_init, transition_spec
from papers.tdm_iclr18 import goals
from papers.tdm_iclr18.mb import ModelBased, mb_config, norm_stats, random_shooting, run_mb

TASK = "reacher7dof"


def _linear_replay(lay, rows, seed=0, n_first=None, A=None):
    """A replay of ``rows`` transitions of s' = s + A a (inputs [s | g | t]); the rows after
    ``n_first`` come from a shifted state distribution (so a wrong slice changes the statistics)."""
    rng = np.random.default_rng(seed)
    o, ad = lay.obs_dim, lay.act_dim
    A = rng.normal(size=(ad, o)).astype(np.float32) if A is None else A
    s = rng.normal(size=(rows, o)).astype(np.float32) * rng.uniform(0.5, 2.0, o).astype(np.float32)
    if n_first is not None:
        s[n_first:] += 5.0
    a = rng.uniform(-1, 1, size=(rows, ad)).astype(np.float32)
    s2 = s + a @ A
    g = rng.normal(size=(rows, lay.goal_dim)).astype(np.float32)
    t = (np.arange(rows) % lay.horizon).astype(np.float32)
    rb = replay_init(transition_spec(lay.in_dim, ad), rows + 10)
    data = dict(rb.data)
    data["obs"] = data["obs"].at[:rows].set(np.concatenate([s, g, t[:, None]], 1))
    data["next_obs"] = data["next_obs"].at[:rows].set(np.concatenate([s2, g, t[:, None] + 1], 1))
    data["action"] = data["action"].at[:rows].set(a)
    return Replay(data, jnp.asarray(rows, jnp.int32), jnp.asarray(rows, jnp.int32)), (s, a, s2, A)


def test_statistics_are_those_of_the_first_rollouts():
    lay = goals.layout(TASK)
    agent = ModelBased(mb_config(norm_rollouts=2), lay)
    n = agent.n_stats
    assert n == 2 * lay.horizon
    rb, (s, a, s2, _) = _linear_replay(lay, n + 150, n_first=n)
    assert capacity(rb) > n + 150
    batch = jax.jit(agent.sample)(rb, jax.random.PRNGKey(0))
    st = batch["stats"]
    for name, x in (("s", s[:n]), ("a", a[:n]), ("d", s2[:n] - s[:n])):
        np.testing.assert_allclose(st[f"{name}_mean"], x.mean(0), rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(st[f"{name}_std"], x.std(0), rtol=1e-5, atol=1e-5)
    assert batch["s"].shape == (agent.cfg.batch_size, lay.obs_dim) and batch["s_next"].shape == batch["s"].shape
    # the update stores the statistics at the first step and keeps them afterwards
    state, _ = agent.update(agent.init(jax.random.PRNGKey(1)), batch)
    np.testing.assert_allclose(state.stats["d_std"], st["d_std"])
    other = {**batch, "stats": jax.tree_util.tree_map(lambda v: v + 1.0, st)}
    state2, _ = agent.update(state, other)
    np.testing.assert_allclose(state2.stats["s_mean"], st["s_mean"])
    # a constant dimension is not scaled (std 1), the others are
    s3 = jnp.stack([jnp.arange(4.0), jnp.zeros(4)], axis=1)
    z = norm_stats(s3, jnp.ones((4, 2)), s3 + 1.0)
    np.testing.assert_allclose(z["s_std"], [np.std(np.arange(4.0)), 1.0])
    np.testing.assert_allclose(z["a_std"], [1.0, 1.0])
    np.testing.assert_allclose(z["d_std"], [1.0, 1.0])


def test_model_learns_a_linear_system():
    lay = goals.layout(TASK)
    agent = ModelBased(mb_config(norm_rollouts=5), lay)
    rb, (_, _, _, A) = _linear_replay(lay, 2000, seed=1)

    @jax.jit
    def train(state, key):
        def body(st, k):
            return agent.update(st, agent.sample(rb, k))
        return jax.lax.scan(body, state, jax.random.split(key, 400))

    state, m = train(agent.init(jax.random.PRNGKey(0)), jax.random.PRNGKey(2))
    loss = np.asarray(m["model_loss"])
    assert np.all(np.isfinite(loss))
    # held-out transitions of the same system
    _, (s, a, s2, _) = _linear_replay(lay, 500, seed=3, A=A)
    pred = np.asarray(agent.predict(state.model, state.stats, jnp.asarray(s), jnp.asarray(a)))
    err = np.mean((pred - s2) ** 2, axis=0)
    var = np.var(s2 - s, axis=0)
    assert np.mean(err / var) < 0.05, (loss[:3], loss[-3:], np.mean(err / var))
    assert loss[-50:].mean() < 0.1 * loss[:10].mean()


def test_random_shooting_picks_the_best_sequence():
    # perfect model of a 1-D integrator s' = s + 0.5 a, reward -|s' - goal|
    goal, s0, n, h = 2.3, np.float32(-0.4), 64, 6
    model = lambda s, a: s + 0.5 * a  # noqa: E731
    reward = lambda s: -jnp.abs(s[..., 0] - goal)  # noqa: E731
    key = jax.random.PRNGKey(7)
    a0, acts, scores = jax.jit(lambda s, k: random_shooting(model, reward, s, k, n, h, 1))(jnp.array([s0]), key)
    acts = np.asarray(acts, np.float64)
    assert acts.shape == (n, h, 1) and np.all(np.abs(acts) <= 1.0)
    traj = s0 + 0.5 * np.cumsum(acts[:, :, 0], axis=1)  # s_1 .. s_h of every sequence
    brute = -np.abs(traj - goal).sum(axis=1)
    np.testing.assert_allclose(scores, brute, rtol=1e-5, atol=1e-5)
    best = int(np.argmax(brute))
    assert np.sort(brute)[-1] - np.sort(brute)[-2] > 1e-4  # a unique best
    np.testing.assert_allclose(a0, acts[best, 0], rtol=0, atol=1e-7)


def test_act_keys():
    # exploring advances the state's key; evaluation is deterministic given t and differs across t
    lay = goals.layout(TASK)
    agent = ModelBased(mb_config(n_sequences=64, plan_horizon=3), lay)
    st = agent.init(jax.random.PRNGKey(0))
    x = lay.join(jnp.zeros((lay.obs_dim,)), jnp.ones((lay.goal_dim,)), jnp.asarray(0.0))
    st2, a = jax.jit(lambda st, x: agent.act(st, x, True))(st, x)
    assert a.shape == (lay.act_dim,) and bool(jnp.all(jnp.abs(a) <= 1.0))
    assert not np.array_equal(np.asarray(st2.key), np.asarray(st.key))
    a_eval = jax.jit(lambda st, x: agent.act(st, x, False)[1])
    np.testing.assert_array_equal(a_eval(st, x), a_eval(st2, x))
    assert not np.array_equal(np.asarray(a_eval(st, x)), np.asarray(a_eval(st, x.at[-1].set(1.0))))


def test_short_run_through_the_loop(tmp_path):
    loop = replace(LoopConfig(), dict(total_steps=2000, learning_starts=0, eval_every=500, eval_episodes=2,
                                      checkpoint_every=1000, progress_every_s=0.0, replay_capacity=5000))
    d = tmp_path / "run"
    run_mb("pusher2d", 0, {"norm_rollouts": 2, "n_sequences": 32, "hidden": (64, 64)}, loop, d, False, {"budget": "test"})
    assert runs.read_status(d)["state"] == "done"
    cfg = runs.read_json(d / "config.json")
    assert cfg["loop"]["learning_starts"] == cfg["loop"]["random_steps"] == 2 * goals.layout("pusher2d").horizon
    assert cfg["method"] == "model_based"
    m = runs.read_metrics(d / "metrics.csv")
    loss = m["model_loss"]
    assert len(loss) == 4 and np.all(np.isfinite(loss)), loss
    assert loss[-1] < loss[0], loss
    assert np.all(np.isfinite(m["eval_final_distance"]))
