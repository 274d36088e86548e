"""Temporal Difference Models (Pong, Gu et al. ICLR 2018; thesis chapter 5, Algorithm 4) on the shared DDPG.

The TDM is a goal- and horizon-conditioned Q-function parameterized through a goal-space
prediction f (B.1.5):

    Q(s, a, g, tau) = -|| f(s, a, g, tau) - g ||_1 = sum_j Q_j,   Q_j = -| f_j(s, a, g, tau) - g_j |

learned with the recursion of Eq. 5.5 (no discount; the reward counts only at tau = 0, where the
episode is treated as terminal, and tau - 1 is used in the bootstrap otherwise):

    y_j = r_j(s', g) 1[tau = 0] + Q'_j(s', pi'(s', g, tau - 1), g, tau - 1) 1[tau != 0]
    r_j(s', g) = -reward_scale * w_j * | phi_j(s') - g_j |                      (5.3.1, B.1.3: L1)

Vectorized supervision (default, 5.3.1 / B.1.5) regresses each Q_j on y_j, loss
mean_m sum_j (Q_j - y_j)^2; the scalar ablation regresses Q on sum_j y_j. The policy
pi(s, g, tau) (tanh output) maximizes sum_j Q_j (DDPG's actor step). tau is a raw scalar input of
Q and pi (rlkit v0.1.2 rlkit/torch/tdm/networks.py; AUTHORS_CODE.md, "tau input"). Everything
else is DDPG's (``common/ddpg.py``): :class:`TDM` passes its own critic parameterization and
losses to DDPG's :func:`~common.ddpg.update_step` (Algorithm 4 line 12), and has its own minibatch
sampler (line 9: every sampled transition gets a new goal and a new tau) and action choice (line 4:
Eq. 5.8 or 5.9, then DDPG's exploration noise).

Inputs are the layout of :mod:`papers.tdm_iclr18.goals`: replay rows hold ``[s | g | t]``; the
sampler rewrites them into network inputs ``[s | g' | tau]`` and ``[s' | g' | tau - 1]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp

from common import ddpg
from common.config import ConfigError
from common.ddpg import DDPGConfig, DDPGState
from common.nets import mlp_apply
from common.replay import capacity
from papers.tdm_iclr18.goals import Layout, Planner, eval_key, pusher_goal, task_reward
from papers.tdm_iclr18.hparams import TDMConfig


def future_goal_index(key: jax.Array, idx: jax.Array, t: jax.Array, horizon: int, ptr: jax.Array,
                      cap: int) -> jax.Array:
    """Replay rows ``j`` uniform in ``[idx, end of idx's episode]`` (B.1.1 strategy 1; rlkit's
    "index uniform in [i, end of path]"): goal phi(next_obs[j]) = s_{t+k}, k >= 1, a future state.

    The episode of row ``idx`` (its step ``t``) ends ``horizon - 1 - t`` rows later; an episode
    still being collected ends at the newest row ``ptr - 1``. Rows are contiguous modulo ``cap``.
    """
    left = horizon - 1 - t.astype(jnp.int32)
    newer = (ptr - 1 - idx) % cap
    kmax = jnp.maximum(jnp.minimum(left, newer), 0)
    k = jnp.floor(jax.random.uniform(key, idx.shape) * (kmax + 1).astype(jnp.float32)).astype(jnp.int32)
    return (idx + jnp.minimum(k, kmax)) % cap


@dataclass(frozen=True)
class TDM:
    """TDM agent (of :mod:`common.loop`). ``cfg`` is the DDPG base learner's config, ``tdm`` what TDM adds,
    ``lay`` the task's input layout and ``plan`` its rollout-goal rule (Eq. 5.8 / 5.9)."""

    cfg: DDPGConfig
    obs_dim: int
    act_dim: int
    tdm: TDMConfig = TDMConfig()
    lay: Layout | None = None
    plan: Planner = Planner("task_goal")

    health_metrics = ddpg.HEALTH_METRICS

    def __post_init__(self):
        if self.lay is None:
            raise ConfigError("TDM needs the task's Layout (papers.tdm_iclr18.goals.layout(task))")
        if self.obs_dim != self.lay.in_dim:
            raise ConfigError(f"TDM: obs_dim {self.obs_dim} != the layout's [s | g | t] size {self.lay.in_dim}")
        if self.cfg.batch_norm:  # the networks below have no batch norm: refuse rather than ignore the option
            raise ConfigError("TDM: DDPGConfig.batch_norm = True is not supported (the thesis's TDM has none, B.1.3)")
        if self.tdm.max_tau > self.lay.horizon - 1:
            raise ConfigError(f"TDM: max_tau = {self.tdm.max_tau} must be in [0, H - 1 = {self.lay.horizon - 1}]")

    @property
    def critic_out_dim(self) -> int:
        return self.lay.goal_dim

    def init(self, key: jax.Array) -> DDPGState:
        """DDPG's state with a critic of goal_dim outputs (f)."""
        return ddpg.init_state(key, self.cfg, self.obs_dim, self.act_dim, self.critic_out_dim)

    # ------------------------------------------------------------------ networks
    def q_vec(self, critic, x, action) -> jax.Array:
        """``Q_j(s, a, g, tau) = -|f_j - g_j|`` for inputs ``x = [s | g | tau]`` (B.1.5), shape (..., goal_dim)."""
        f = self.f(critic, x, action)
        return -jnp.abs(f - self.lay.split(x)[1])

    def q(self, critic, x, action) -> jax.Array:
        """``Q = sum_j Q_j`` (B.1.5)."""
        return jnp.sum(self.q_vec(critic, x, action), axis=-1)

    def f(self, critic, x, action) -> jax.Array:
        """The goal-conditioned model f(s, a, g, tau) (the critic network's raw output)."""
        return mlp_apply(critic, self.net_input(x), extra=action, extra_at=self.cfg.critic_action_layer,
                         activation=ddpg.ACTIVATIONS[self.cfg.critic_activation])

    def policy(self, actor, x) -> jax.Array:
        """pi(s, g, tau) in [-1, 1]^act_dim: DDPG's policy network on ``x = [s | g | tau]``."""
        return ddpg.policy(self.cfg, actor, self.net_input(x))

    def net_input(self, x) -> jax.Array:
        """What the networks see of ``x = [s | g | tau]``: as it is, or with tau / max_tau (``tau_input``)."""
        if self.tdm.tau_input == "raw":
            return x
        return x.at[..., -1].multiply(1.0 / max(self.tdm.max_tau, 1))

    # ------------------------------------------------------------------ sampling (Algorithm 4 lines 8-9)
    def relabel(self, replay, key) -> dict:
        """A minibatch with new goals and horizons (B.1.1) and the vector reward r(s', g')."""
        lay, c = self.lay, self.tdm
        B = self.cfg.batch_size
        kidx, kgoal, kroll, ktau = jax.random.split(key, 4)
        idx = jax.random.randint(kidx, (B,), 0, jnp.maximum(replay.size, 1))
        d = replay.data
        obs, nxt = d["obs"][idx], d["next_obs"][idx]
        s, g_roll, t = lay.split(obs)
        s2 = nxt[:, :lay.obs_dim]
        if c.relabel == "future":
            j = future_goal_index(kgoal, idx, t, lay.horizon, replay.ptr, capacity(replay))
        else:  # "buffer": B.1.1 strategy 2, a state from anywhere in the replay
            j = jax.random.randint(kgoal, (B,), 0, jnp.maximum(replay.size, 1))
        g = lay.phi(d["next_obs"][j, :lay.obs_dim])
        if c.rollout_goal_fraction > 0:
            keep = jax.random.uniform(kroll, (B, 1)) < c.rollout_goal_fraction
            g = jnp.where(keep, g_roll, g)
        tau = jax.random.randint(ktau, (B,), 0, c.max_tau + 1)
        w = jnp.asarray(lay.goal_weights, jnp.float32)[None, :]
        return {"obs": lay.join(s, g, tau), "action": d["action"][idx],
                "next_obs": lay.join(s2, g, jnp.maximum(tau - 1, 0)),
                "reward": -c.reward_scale * w * jnp.abs(lay.phi(s2) - g),
                "tau0": (tau == 0).astype(jnp.float32)}

    def sample(self, replay, key):
        return self.relabel(replay, key)

    # ------------------------------------------------------------------ losses
    def td_target(self, critic_target, actor_target, batch) -> jax.Array:
        """Eq. 5.5 / Algorithm 4 line 10 per goal component (shape (B, goal_dim)); Q' is not evaluated
        into the target where tau = 0 (it is multiplied by 0 there)."""
        next_a = self.policy(actor_target, batch["next_obs"])
        q_next = self.q_vec(critic_target, batch["next_obs"], next_a)
        tau0 = batch["tau0"][:, None]
        return tau0 * batch["reward"] + (1.0 - tau0) * q_next

    def critic_loss(self, critic, actor_target, critic_target, batch, critic_stats=(), actor_target_stats=(),
                    critic_target_stats=()):
        """Algorithm 4 line 11: vectorized ``mean_m sum_j l(Q_j - y_j)``, scalar ``mean_m l(sum_j Q_j - sum_j y_j)``,
        l the squared error or 2 x Huber; returns ``(loss, (Q(s, a), critic_stats))`` as
        :func:`common.ddpg.critic_loss` (no batch norm: the statistics pass through)."""
        y = jax.lax.stop_gradient(self.td_target(critic_target, actor_target, batch))
        qv = self.q_vec(critic, batch["obs"], batch["action"])
        err = qv - y if self.tdm.vectorized else (jnp.sum(qv, -1) - jnp.sum(y, -1))[:, None]
        per = err ** 2 if self.tdm.loss == "mse" else _huber(err)
        return jnp.mean(jnp.sum(per, axis=-1)), (jnp.sum(qv, -1), critic_stats)

    def actor_loss(self, actor, critic, batch, actor_stats=(), critic_stats=()):
        """DDPG's actor step on the TDM: ``-mean_m sum_j Q_j(s, pi(s, g, tau), g, tau)``."""
        a = self.policy(actor, batch["obs"])
        return -jnp.mean(jnp.sum(self.q_vec(critic, batch["obs"], a), axis=-1)), actor_stats

    def update(self, state: DDPGState, batch: dict) -> tuple[DDPGState, dict]:
        """Algorithm 4 line 12: DDPG's update step (Adam steps, Polyak targets) on the two losses above."""
        return ddpg.update_step(self.cfg, state, batch, critic_loss=self.critic_loss, actor_loss=self.actor_loss)

    # ------------------------------------------------------------------ acting (Algorithm 4 lines 4-5)
    def rollout_tau(self, t: jax.Array) -> jax.Array:
        """tau at episode step ``t``: ``cycle`` max_tau, max_tau - 1, ..., 0, max_tau, ... (rlkit v0.1.2 rlkit/torch/tdm/tdm.py);
        ``remaining`` min(max_tau, H - 1 - t) (Algorithm 4 line 4: the horizon left, 0 at the last step)."""
        t = t.astype(jnp.int32)
        if self.tdm.tau_schedule == "remaining":
            return jnp.clip(self.lay.horizon - 1 - t, 0, self.tdm.max_tau).astype(jnp.float32)
        m = self.tdm.max_tau + 1
        return (self.tdm.max_tau - jnp.mod(t, m)).astype(jnp.float32)

    def candidates(self, s, g, tau, key) -> tuple[jax.Array, jax.Array]:
        """Eq. 5.8's candidate goals at ``(s, g, tau)`` with the tip fixed at the target (B.1.6) and their inputs:
        ``(cand, xs)``, ``cand = [lo + (hi - lo) U | g's fixed part]`` with U from ``key``, ``xs = [s | cand | tau]``."""
        lay, p = self.lay, self.plan
        lo, hi = jnp.asarray(p.lo, jnp.float32), jnp.asarray(p.hi, jnp.float32)
        free = lo[None, :] + (hi - lo)[None, :] * jax.random.uniform(key, (p.n_candidates, lo.shape[0]))
        cand = jnp.concatenate([free, jnp.broadcast_to(g[lo.shape[0]:], (p.n_candidates, lay.goal_dim - lo.shape[0]))],
                               axis=-1)
        return cand, lay.join(jnp.broadcast_to(s, (cand.shape[0], s.shape[0])), cand, jnp.full((cand.shape[0],), tau))

    def score(self, actor, critic, xs, g) -> tuple[jax.Array, jax.Array]:
        """``(a, r_c)`` of candidate inputs ``xs``: pi's action toward each candidate and the task reward of the outcome
        f predicts for it against the episode's goal ``g`` (Eq. 5.8's objective)."""
        a = self.policy(actor, xs)
        return a, task_reward(self.lay.task)(self.f(critic, xs, a), jnp.broadcast_to(g, (xs.shape[0], g.shape[0])))

    def choose(self, actor, critic, x, key) -> tuple[jax.Array, jax.Array]:
        """``(goal, action)`` of one input ``x = [s | g | t]`` by Eq. 5.9 or Eq. 5.8 (the planner)."""
        lay, p = self.lay, self.plan
        s, g, t = lay.split(x)
        tau = self.rollout_tau(t)
        if p.kind == "pusher_stages":
            g = pusher_goal(s, g[2:4])
        if p.kind != "reacher_free":
            return g, self.policy(actor, lay.join(s, g, tau))
        # Eq. 5.8: act toward each candidate with pi, score r_c of the outcome f predicts, keep the best.
        cand, xs = self.candidates(s, g, tau, key)
        a, score = self.score(actor, critic, xs, g)
        best = jnp.argmax(score)
        return cand[best], a[best]

    def act(self, state: DDPGState, obs: jax.Array, explore: bool) -> tuple[DDPGState, jax.Array]:
        """Eq. 5.8 / 5.9 action for ``obs = [s | g | t]``, plus OU noise (clipped to the box) if ``explore``.

        The candidates of Eq. 5.8 are drawn from the noise stream's key while exploring, and from a
        key folded with ``t`` when not (evaluation does not thread the state)."""
        if explore:
            k, sub = jax.random.split(state.noise.key)
            state = state._replace(noise=state.noise._replace(key=k))
        else:
            sub = eval_key(self.lay.split(obs)[2])
        _, a = self.choose(state.actor, state.critic, obs, sub)
        return ddpg.add_noise(self.cfg, state, a) if explore else (state, a)

    def episode_start(self, state: DDPGState) -> DDPGState:
        return ddpg.episode_start(state)

    def update_flops(self) -> int:
        """Matmul FLOPs of one update (DDPG's; the critic has goal_dim outputs)."""
        return ddpg.update_flops(self.cfg, self.obs_dim, self.act_dim, self.critic_out_dim)


def _huber(err: jax.Array, delta: float = 1.0) -> jax.Array:
    """Huber loss (rlkit's HuberLoss, delta 1), scaled by 2 so it equals err^2 for |err| <= delta."""
    a = jnp.abs(err)
    return 2.0 * jnp.where(a <= delta, 0.5 * err ** 2, delta * (a - 0.5 * delta))
