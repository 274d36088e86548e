"""The model-based baseline of chapter 5 (thesis 5.5, B.1.4; Nagabandi et al. 2017, as the thesis uses it).

A dynamics model predicts the normalized state difference (B.1.4):

    Delta_hat(s, a) = MLP([(s - mu_s) / sd_s, (a - mu_a) / sd_a])            (2x300 ReLU, linear output)
    s'_hat          = s + sd_d * Delta_hat(s, a) + mu_d
    L               = mean (Delta_hat(s, a) - (s' - s - mu_d) / sd_d)^2      (MSE over batch and dimensions)

with per-dimension means and standard deviations of the states, actions and state differences of
the first ``norm_rollouts`` random-action rollouts ("Twenty rollouts were performed to compute the
(per-dimension) mean and standard deviation ..."). The loop runs those rollouts: :func:`run_mb`
sets ``random_steps = learning_starts >= norm_rollouts * H``, so the replay's first
``N = norm_rollouts * H`` rows are exactly them. :meth:`ModelBased.sample` computes the statistics
from those rows (static slice) and :meth:`ModelBased.update` stores them in the agent state at the
first update and keeps them fixed afterwards (ours: B.1.4 computes them once; a replay that wraps
around past its capacity would otherwise change them).

Acting is MPC by random shooting (B.1.4: "we simulated 512 random action sequences of length 15
through the learned dynamics model and chose the first action of the sequence with the highest
reward"): :func:`random_shooting` with the learned model, each sequence scored by the sum over its
steps of the task reward r_c(phi(s_hat_k), g) of each predicted next state
(:func:`papers.tdm_iclr18.goals.task_reward`). The random sequences are the only exploration.

Inputs follow :mod:`papers.tdm_iclr18.goals`: replay rows and observations are ``[s | g | t]``;
the model sees only ``s`` and ``a``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

from common.config import ConfigError, hp, replace, validate
from common.loop import LoopConfig, run
from common.nets import mlp_apply, mlp_flops, mlp_init
from common.replay import replay_sample
from papers.tdm_iclr18 import goals
from papers.tdm_iclr18.goals import Layout, eval_key, task_reward

# ours (B.1.4 silent): a dimension whose std over the normalization rollouts is below STD_FLOOR is
# not scaled (std := 1). Flooring at 1e-6 instead breaks pusher2d: random actions never move the puck
# (its 2 delta dimensions are exactly 0 over 20 rollouts), so a later push of 0.01 becomes a
# normalized target of 1e4 and the loss jumps to ~1e5 (measured); rlkit's std + 1e-8 has the same problem.
STD_FLOOR = 1e-6
METRIC_NAMES = ("model_loss",)


@dataclass(frozen=True)
class MBConfig:
    """Model-based baseline hyperparameters (thesis B.1.4; Nagabandi et al. 2017 where the thesis is silent)."""

    hidden: tuple[int, ...] = hp((300, 300), lo=1)  # B.1.4: "ReLU activation, no output activation, ... 300 and 300"
    lr: float = hp(1e-3, lo=0.0, hi=1.0, lo_open=True)  # ours (B.1.4 silent), Adam; Nagabandi et al. 2017 use 1e-3
    batch_size: int = hp(128, lo=1)  # B.1.4: "we sample a minibatch of size 128"
    updates_per_step: int = hp(1, lo=1)  # B.1.4: "After each state is observed ... perform one step of gradient descent"
    n_sequences: int = hp(512, lo=1)  # B.1.4: "we simulated 512 random action sequences"
    plan_horizon: int = hp(15, lo=1)  # B.1.4: "... of length 15"
    norm_rollouts: int = hp(20, lo=1)  # B.1.4: "Twenty rollouts were performed to compute the (per-dimension) mean and std"

    def __post_init__(self):
        validate(self)


def mb_config(**overrides) -> MBConfig:
    """The B.1.4 config with ``overrides`` applied (unknown field: clear error)."""
    return replace(MBConfig(), overrides) if overrides else MBConfig()


class MBState(NamedTuple):
    model: list  # mlp_init layers [{"w", "b"}]: [s_norm | a_norm] -> normalized state difference
    opt: optax.OptState
    stats: dict  # {"s_mean", "s_std", "a_mean", "a_std", "d_mean", "d_std"}, per dimension
    key: jax.Array  # the random-shooting key while exploring
    step: jax.Array  # gradient steps taken (int32)


def _row(v: jax.Array, x: jax.Array) -> jax.Array:
    """``v`` (per-dimension) shaped to broadcast against ``x`` (explicit rank: rank promotion raises in tests)."""
    return v.reshape((1,) * (x.ndim - 1) + (-1,))


def norm_stats(s: jax.Array, a: jax.Array, s_next: jax.Array) -> dict:
    """Per-dimension means and standard deviations (population; 1 where below :data:`STD_FLOOR`) of
    states, actions and state differences ``s_next - s`` over the rows of ``s, a, s_next``."""
    def ms(x):
        sd = jnp.std(x, axis=0)
        return jnp.mean(x, axis=0), jnp.where(sd < STD_FLOOR, 1.0, sd)

    (sm, ss), (am, as_), (dm, ds) = ms(s), ms(a), ms(s_next - s)
    return {"s_mean": sm, "s_std": ss, "a_mean": am, "a_std": as_, "d_mean": dm, "d_std": ds}


def random_shooting(model_fn: Callable[[jax.Array, jax.Array], jax.Array],
                    reward_fn: Callable[[jax.Array], jax.Array], s: jax.Array, key: jax.Array,
                    n_sequences: int, horizon: int, act_dim: int) -> tuple[jax.Array, jax.Array, jax.Array]:
    """MPC by random shooting from state ``s`` (B.1.4).

    Samples ``n_sequences`` action sequences uniform in [-1, 1]^(horizon x act_dim), rolls
    ``model_fn(s, a) -> s_next`` (batched over a leading axis) forward through each, scores each by
    ``sum_k reward_fn(s_hat_k)`` over its predicted next states ``s_hat_1 .. s_hat_horizon``, and
    returns ``(first action of the best sequence, all sequences (n, horizon, act_dim), scores (n,))``.
    """
    acts = jax.random.uniform(key, (n_sequences, horizon, act_dim), jnp.float32, -1.0, 1.0)

    def step(carry, a):
        s_k, ret = carry
        s_next = model_fn(s_k, a)
        return (s_next, ret + reward_fn(s_next)), None

    s0 = jnp.broadcast_to(s, (n_sequences, s.shape[-1]))
    (_, scores), _ = jax.lax.scan(step, (s0, jnp.zeros((n_sequences,), jnp.float32)), jnp.swapaxes(acts, 0, 1))
    return acts[jnp.argmax(scores), 0], acts, scores


@dataclass(frozen=True)
class ModelBased:
    """Model-based baseline agent for :func:`common.loop.run`: pure functions over :class:`MBState`."""

    cfg: MBConfig
    lay: Layout

    health_metrics = ("model_loss",)

    @property
    def n_stats(self) -> int:
        """N: the replay rows of the random-action rollouts the statistics come from."""
        return self.cfg.norm_rollouts * self.lay.horizon

    def _opt(self):
        return optax.adam(self.cfg.lr)

    def init(self, key: jax.Array) -> MBState:
        lay = self.lay
        km, kp = jax.random.split(key)
        # ours: the fan-in rule on every layer, the last included (B.1.4 gives no initialization)
        model = mlp_init(km, lay.obs_dim + lay.act_dim, self.cfg.hidden, lay.obs_dim, final_init=None)
        o, a = lay.obs_dim, lay.act_dim
        stats = {"s_mean": jnp.zeros((o,)), "s_std": jnp.ones((o,)), "a_mean": jnp.zeros((a,)),
                 "a_std": jnp.ones((a,)), "d_mean": jnp.zeros((o,)), "d_std": jnp.ones((o,))}
        return MBState(model, self._opt().init(model), stats, kp, jnp.zeros((), jnp.int32))

    # ------------------------------------------------------------------ model
    def delta_norm(self, model, stats, s, a) -> jax.Array:
        """The network's output: the predicted normalized state difference."""
        x = jnp.concatenate([(s - _row(stats["s_mean"], s)) / _row(stats["s_std"], s),
                             (a - _row(stats["a_mean"], a)) / _row(stats["a_std"], a)], axis=-1)
        return mlp_apply(model, x)

    def predict(self, model, stats, s, a) -> jax.Array:
        """Predicted next state ``s + sd_d * Delta_hat + mu_d`` (batched over leading axes)."""
        d = self.delta_norm(model, stats, s, a)
        return s + d * _row(stats["d_std"], d) + _row(stats["d_mean"], d)

    def model_loss(self, model, stats, batch) -> jax.Array:
        s, s2 = batch["s"], batch["s_next"]
        target = (s2 - s - _row(stats["d_mean"], s)) / _row(stats["d_std"], s)
        return jnp.mean((self.delta_norm(model, stats, s, batch["action"]) - target) ** 2)

    # ------------------------------------------------------------------ acting
    def episode_start(self, state: MBState) -> MBState:
        return state

    def plan(self, model, stats, x, key) -> jax.Array:
        """The random-shooting action for one input ``x = [s | g | t]``."""
        lay = self.lay
        s, g, _ = lay.split(x)
        r_c = task_reward(lay.task)
        n = self.cfg.n_sequences

        def reward_fn(s_next):
            return r_c(lay.phi(s_next), jnp.broadcast_to(g, (n, g.shape[-1])))

        a, _, _ = random_shooting(lambda s_, a_: self.predict(model, stats, s_, a_), reward_fn, s, key, n,
                                  self.cfg.plan_horizon, lay.act_dim)
        return a

    def act(self, state: MBState, obs: jax.Array, explore: bool) -> tuple[MBState, jax.Array]:
        """MPC action; while exploring the sequences come from the state's key, otherwise (evaluation,
        which does not thread the state) from a fixed key folded with the step index t."""
        if explore:
            key, sub = jax.random.split(state.key)
            state = state._replace(key=key)
        else:
            sub = eval_key(self.lay.split(obs)[2])
        return state, self.plan(state.model, state.stats, obs, sub)

    # ------------------------------------------------------------------ learning
    def sample(self, replay, key) -> dict:
        """A uniform minibatch ``(s, a, s')`` and the statistics of the replay's first N rows."""
        lay, n = self.lay, self.n_stats
        b = replay_sample(replay, key, self.cfg.batch_size)
        d = replay.data
        stats = norm_stats(d["obs"][:n, :lay.obs_dim], d["action"][:n], d["next_obs"][:n, :lay.obs_dim])
        return {"s": b["obs"][:, :lay.obs_dim], "action": b["action"], "s_next": b["next_obs"][:, :lay.obs_dim],
                "stats": stats}

    def update(self, state: MBState, batch: dict) -> tuple[MBState, dict]:
        """One Adam step on the MSE of the normalized state difference. The batch's statistics are
        taken at the first update and kept afterwards."""
        first = state.step == 0
        stats = jax.tree_util.tree_map(lambda new, old: jnp.where(first, new, old), batch["stats"], state.stats)
        loss, grad = jax.value_and_grad(self.model_loss)(state.model, stats, batch)
        upd, opt = self._opt().update(grad, state.opt, state.model)
        model = optax.apply_updates(state.model, upd)
        return MBState(model, opt, stats, state.key, state.step + 1), {"model_loss": loss}

    def update_flops(self) -> int:
        """Matmul FLOPs of one update: the model's forward + backward (3F) on the minibatch."""
        lay = self.lay
        return 3 * mlp_flops(lay.obs_dim + lay.act_dim, self.cfg.hidden, lay.obs_dim, self.cfg.batch_size)


def run_mb(task: str, seed: int, overrides: dict, loop_cfg: LoopConfig, run_dir: str | Path, resume: bool,
           record: dict, meta: dict | None = None) -> dict:
    """One model-based run of ``task`` into ``run_dir`` (resumable); returns the last metrics row.

    The first ``max(loop learning_starts, norm_rollouts * H)`` steps are uniform-random actions and
    updates start right after them (``random_steps = learning_starts``), so the normalization
    statistics come from ``norm_rollouts`` random rollouts (B.1.4)."""
    cfg = mb_config(**overrides)
    lay = goals.layout(task)
    agent = ModelBased(cfg, lay)
    n = agent.n_stats
    if loop_cfg.replay_capacity < n:
        raise ConfigError(f"replay_capacity = {loop_cfg.replay_capacity} is below the {n} rows of the "
                         f"{cfg.norm_rollouts} normalization rollouts")
    start = max(loop_cfg.learning_starts, n)
    loop_cfg = dataclasses.replace(loop_cfg, learning_starts=start, random_steps=start)
    return run(agent, lambda s: goals.make_env(task, s), loop_cfg, run_dir, seed,
               {**record, "task": task, "method": "model_based", "agent": cfg}, METRIC_NAMES, resume=resume,
               obs_fn=goals.flat_obs_t, name=f"{task}/model_based/seed{seed}", meta=meta)
