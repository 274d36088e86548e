"""HER and DDPG-sparse, the goal-conditioned baselines of Fig. 5.2 (thesis 5.5, B.1.2-B.1.3;
Andrychowicz et al. 2017), on the shared DDPG.

Both learn Q(s, g, a) and pi(s, g) (the goal concatenated to the observation, B.1.3) from the
sparse reward ``r = -1[d(phi(s'), g) > eps]`` with ``d`` the task's distance (the reacher's
tip-to-target, the pusher's puck-to-target, the weighted L1 of cheetah and the ants), polyak
0.95 (B.1.3) and the penalty ``action_l2 * mean(preactivation^2)`` on the policy's pre-tanh
output (B.1.2-B.1.3, "as in Andrychowicz et al. (2017)"). HER relabels 80% of the sampled goals
with a future state of the same episode (rlkit v0.1.2's "k = 4", rlkit/torch/tdm/her_replay_buffer.py;
the machinery is TDM's :func:`papers.tdm_iclr18.tdm.future_goal_index`); DDPG-sparse keeps every rollout goal.
Everything else is DDPG (preset ch5): :class:`HER` passes DDPG's critic loss and its own actor loss
to :func:`common.ddpg.update_step`, and acts with :func:`common.ddpg.act`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp

from common import ddpg
from common.config import ConfigError, hp, replace, validate
from common.ddpg import ACTIVATIONS, DDPGConfig, DDPGState, ddpg_config
from common.loop import LoopConfig, run
from common.nets import mlp_apply
from common.replay import capacity
from papers.tdm_iclr18 import goals
from papers.tdm_iclr18.goals import Layout, task_distance
from papers.tdm_iclr18.tdm import future_goal_index

METRIC_NAMES = ("critic_loss", "actor_loss", "q_mean")
METHODS = ("her", "ddpg_sparse")


@dataclass(frozen=True)
class HERConfig:
    """What HER / DDPG-sparse add to DDPG (preset ch5)."""

    future_fraction: float = hp(0.8, lo=0.0, hi=1.0)  # rlkit v0.1.2 HER: 80% future goals, 20% rollout goals; 0 = DDPG-sparse
    success_eps: float = hp(0.05, lo=0.0, lo_open=True)  # ours (thesis silent): HER's Fetch threshold 0.05 on the task distance
    action_l2: float = hp(1.0, lo=0.0)  # B.1.2: tuned in {0, 0.01, 1}; 1 is Andrychowicz et al.'s value

    def __post_init__(self):
        validate(self)


def her_configs(method: str, her: dict | None = None, ddpg: dict | None = None) -> tuple[HERConfig, object]:
    """``(HERConfig, DDPGConfig)`` of ``method`` ("her" or "ddpg_sparse") with field overrides."""
    if method not in METHODS:
        raise ConfigError(f"unknown goal-conditioned baseline {method!r}; known: {list(METHODS)}")
    base = {"future_fraction": 0.0} if method == "ddpg_sparse" else {}
    hcfg = replace(HERConfig(), {**base, **(her or {})})
    # B.1.3: "polyak averaging coefficient of ... 0.95 for HER and DDPG-Sparse" (preset ch5 has 0.999)
    return hcfg, ddpg_config("ch5", **{"tau": 0.05, **(ddpg or {})})


@dataclass(frozen=True)
class HER:
    """DDPG on ``[s | g]`` with sparse rewards and (HER) future-goal relabelling, an agent of :mod:`common.loop`.
    ``obs_dim`` is the network input ``obs_dim + goal_dim``; the loop's rows are ``[s | g | t]`` (:mod:`goals`)."""

    cfg: DDPGConfig
    obs_dim: int
    act_dim: int
    her: HERConfig = HERConfig()
    lay: Layout | None = None

    health_metrics = ddpg.HEALTH_METRICS

    def __post_init__(self):
        if self.lay is None or self.obs_dim != self.lay.obs_dim + self.lay.goal_dim:
            raise ConfigError("HER needs the task's Layout and obs_dim = layout.obs_dim + layout.goal_dim")
        if self.cfg.batch_norm:  # actor_loss's pre-tanh penalty runs the actor without it: refuse, not ignore
            raise ConfigError("HER: DDPGConfig.batch_norm = True is not supported (B.1.3's HER has none)")

    def init(self, key: jax.Array) -> DDPGState:
        return ddpg.init_state(key, self.cfg, self.obs_dim, self.act_dim)

    def policy(self, actor, obs) -> jax.Array:
        """pi(s, g) (DDPG's policy network on ``[s | g]``)."""
        return ddpg.policy(self.cfg, actor, obs)

    def sample(self, replay, key):
        """A minibatch on ``[s | g]`` with the sparse reward, ``future_fraction`` of its goals future states."""
        lay, c = self.lay, self.her
        B = self.cfg.batch_size
        kidx, kgoal, kmix = jax.random.split(key, 3)
        idx = jax.random.randint(kidx, (B,), 0, jnp.maximum(replay.size, 1))
        d = replay.data
        s, g_roll, t = lay.split(d["obs"][idx])
        s2 = d["next_obs"][idx, :lay.obs_dim]
        g = g_roll
        if c.future_fraction > 0:
            j = future_goal_index(kgoal, idx, t, lay.horizon, replay.ptr, capacity(replay))
            future = jax.random.uniform(kmix, (B, 1)) < c.future_fraction
            g = jnp.where(future, lay.phi(d["next_obs"][j, :lay.obs_dim]), g_roll)
        reward = -(task_distance(lay.task)(lay.phi(s2), g) > c.success_eps).astype(jnp.float32)
        return {"obs": jnp.concatenate([s, g], -1), "action": d["action"][idx], "reward": reward,
                "next_obs": jnp.concatenate([s2, g], -1), "terminated": d["terminated"][idx]}

    def actor_loss(self, actor, critic, batch, actor_stats=(), critic_stats=()):
        """DDPG's -mean Q(s, g, pi(s, g)) plus ``action_l2`` times the mean squared pre-tanh output."""
        pre = mlp_apply(actor, batch["obs"], activation=ACTIVATIONS[self.cfg.actor_activation])
        q = ddpg.q(self.cfg, critic, batch["obs"], jnp.tanh(pre))
        return -jnp.mean(q) + self.her.action_l2 * jnp.mean(pre ** 2), actor_stats

    def update(self, state: DDPGState, batch: dict) -> tuple[DDPGState, dict]:
        """DDPG's update step with DDPG's critic loss (Eq. 2.28-2.29) and the penalized actor loss above."""
        return ddpg.update_step(self.cfg, state, batch, critic_loss=partial(ddpg.critic_loss, self.cfg),
                                actor_loss=self.actor_loss)

    def episode_start(self, state: DDPGState) -> DDPGState:
        return ddpg.episode_start(state)

    def act(self, state: DDPGState, obs: jax.Array, explore: bool) -> tuple[DDPGState, jax.Array]:
        return ddpg.act(self.cfg, state, obs[..., :-1], explore)  # drop t: the policy sees [s | g]

    def update_flops(self) -> int:
        return ddpg.update_flops(self.cfg, self.obs_dim, self.act_dim)


def run_her(task: str, seed: int, method: str, her: dict, ddpg: dict, loop_cfg: LoopConfig, run_dir, resume: bool,
            record: dict, meta: dict | None = None) -> dict:
    """One HER / DDPG-sparse run of ``task`` into ``run_dir`` (resumable); returns the last metrics row."""
    hcfg, dcfg = her_configs(method, her, ddpg)
    lay = goals.layout(task)
    agent = HER(dcfg, lay.obs_dim + lay.goal_dim, lay.act_dim, her=hcfg, lay=lay)
    rec = {**record, "task": task, "method": method, "her": hcfg, "agent": dcfg}
    return run(agent, lambda s: goals.make_env(task, s), loop_cfg, run_dir, seed, rec, METRIC_NAMES,
               resume=resume, obs_fn=goals.flat_obs_t, name=f"{task}/{method}/seed{seed}", meta=meta)
