"""What the chapter-5 learners need to know about a task: the network input layout, the task
reward r_c in JAX, and how a rollout picks the goal it conditions on (Eqs. 5.8 / 5.9, B.1.6).

Network input. Every chapter-5 method of this folder sees one flat vector per step,

    x = [ s (obs_dim) | g (goal_dim) | t (1) ]

``s`` the task's state (``obs["observation"]``), ``g`` the episode's desired goal and ``t`` the
step index within the episode (0 .. H-1), added by the :class:`StepIndex` wrapper. TDM needs
``t`` twice: for the rollout's tau schedule (rlkit v0.1.2 rlkit/torch/tdm/tdm.py: tau starts at
max_tau, counts down by one per step and wraps after 0) and, in the replay, to find the end of a
transition's episode when it relabels goals with future states (B.1.1). The dense DDPG baseline keeps the plain
``[s | g]`` input (``common.loop.flat_obs``).

r_c in JAX (:func:`task_reward`): the same function as each task's ``compute_reward``
(``common/tasks/ch5.py``), vectorized over leading axes, for the planners: TDM's Eq. 5.8 scores
the outcome f(s, a, g, tau) predicts; the model-based baseline scores predicted states.
``verify/test_tdm.py`` checks it against ``compute_reward`` on random goals.
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np

from common import tasks
from common.config import ConfigError

PLANNERS = ("task_goal", "reacher_free", "pusher_stages")

# B.1.6: "For the simulated and pushing tasks, we use (5.8) and for the other tasks we use (5.9)".
# The two pushers (the authors' ``pusher2d`` and our earlier point-hand ``pusher2d_point``) share the 10-D
# observation, the goal layout (hand xy, puck xy) and B.1.6's reward.
PUSHERS = ("pusher2d", "pusher2d_point")
_EQ_5_8 = {"reacher7dof": "reacher_free", **{p: "pusher_stages" for p in PUSHERS}}


@dataclass(frozen=True)
class Layout:
    """Static shapes of a task's network input ``[s | g | t]`` and its goal map phi(s) = s[goal_indices]."""

    task: str
    obs_dim: int
    act_dim: int
    goal_indices: tuple[int, ...]
    goal_weights: tuple[float, ...]
    horizon: int

    @property
    def goal_dim(self) -> int:
        return len(self.goal_indices)

    @property
    def in_dim(self) -> int:
        return self.obs_dim + self.goal_dim + 1

    def split(self, x: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        """``(s, g, t)`` of inputs ``x`` (leading axes kept; ``t`` without its last axis)."""
        o, g = self.obs_dim, self.goal_dim
        return x[..., :o], x[..., o:o + g], x[..., o + g]

    def join(self, s: jax.Array, g: jax.Array, t: jax.Array) -> jax.Array:
        return jnp.concatenate([s, g, t[..., None].astype(s.dtype)], axis=-1)

    def phi(self, s: jax.Array) -> jax.Array:
        """The goal components of states ``s`` (5.3.1: the components the task reward uses)."""
        return s[..., jnp.asarray(self.goal_indices)]


def layout(task: str) -> Layout:
    """The :class:`Layout` of a registered chapter-5 task (unknown or non-goal task: clear error)."""
    spec = tasks.spec(task)
    if not spec.goal_conditioned:
        raise ConfigError(f"task {task!r} has no goal; chapter-5 methods need one of {tasks.names(5)}")
    return Layout(task, spec.obs_dim, spec.act_dim, tuple(spec.goal_indices), tuple(spec.goal_weights), spec.horizon)


class StepIndex(gym.ObservationWrapper):
    """Adds ``obs["t"]``, the number of steps taken since the last reset (0 at reset)."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.observation_space = gym.spaces.Dict(
            {**env.observation_space.spaces, "t": gym.spaces.Box(0, np.inf, (1,), np.float32)})
        self._t = 0

    def reset(self, **kwargs):
        self._t = 0
        return super().reset(**kwargs)

    def step(self, action):
        self._t += 1
        return super().step(action)

    def observation(self, obs):
        return {**obs, "t": np.array([self._t], np.float32)}


def eval_key(t: jax.Array) -> jax.Array:
    """The PRNG key of a stochastic action choice during evaluation (Eq. 5.8's candidates, the
    model-based baseline's random sequences): evaluation does not thread the agent state, so the key
    is PRNGKey(0) folded with the episode step ``t``, different per step, the same across episodes."""
    return jax.random.fold_in(jax.random.PRNGKey(0), t.astype(jnp.int32))


def make_env(task: str, seed: int) -> gym.Env:
    return StepIndex(tasks.make(task, seed=seed))


def flat_obs_t(obs: dict) -> np.ndarray:
    """The network input ``[s | g | t]`` of one observation of a :class:`StepIndex`-wrapped task."""
    return np.concatenate([obs["observation"], obs["desired_goal"], obs["t"]]).astype(np.float32)


# ----------------------------------------------------------------------------- task rewards r_c


def _euclid(a, b):
    return jnp.sqrt(jnp.sum((a - b) ** 2, axis=-1))


def task_reward(task: str):
    """``r_c(achieved_goal, desired_goal)`` of ``task`` in JAX: ``compute_reward`` of common/tasks/ch5.py."""
    if task == "reacher7dof":  # B.1.6: negative Euclidean tip-to-target distance
        return lambda ag, dg: -_euclid(ag[..., 14:17], dg[..., 14:17])
    if task in PUSHERS:  # B.1.6: -||hand - puck||, + 2 - ||puck - target|| once within 0.1
        def pusher(ag, dg):
            reach = _euclid(ag[..., 0:2], ag[..., 2:4])
            return -reach + jnp.where(reach < 0.1, 2.0 - _euclid(ag[..., 2:4], dg[..., 2:4]), 0.0)
        return pusher
    if task in ("cheetah_vel", "ant_pos", "ant_posvel"):  # B.1.6: weighted L1
        w = jnp.asarray(tasks.spec(task).goal_weights, jnp.float32)
        return lambda ag, dg: -jnp.sum(w.reshape((1,) * (jnp.ndim(ag) - 1) + (-1,)) * jnp.abs(ag - dg), axis=-1)
    raise ConfigError(f"no chapter-5 task reward for {task!r}; known: {tasks.names(5)}")


def task_distance(task: str):
    """``d(achieved_goal, desired_goal)`` of ``task`` in JAX: ``task_distance`` of common/tasks/ch5.py
    (Fig. 5.2's "distance to the goal": tip-to-target, puck-to-target, else the weighted L1)."""
    if task == "reacher7dof":
        return lambda ag, dg: _euclid(ag[..., 14:17], dg[..., 14:17])
    if task in PUSHERS:
        return lambda ag, dg: _euclid(ag[..., 2:4], dg[..., 2:4])
    if task in ("cheetah_vel", "ant_pos", "ant_posvel"):
        r = task_reward(task)
        return lambda ag, dg: -r(ag, dg)
    raise ConfigError(f"no chapter-5 task distance for {task!r}; known: {tasks.names(5)}")


# ----------------------------------------------------------------------------- rollout goals


@dataclass(frozen=True)
class Planner:
    """How a rollout step chooses the goal the TDM's policy conditions on.

    * ``task_goal``: Eq. 5.9, the episode's goal as it is (cheetah, ants).
    * ``reacher_free``: Eq. 5.8 with the components the reward fixes held (B.1.6 "7-DoF reacher"):
      the tip xyz at the target, the free components (joint angles and velocities) from
      ``n_candidates`` samples, each scored by r_c of the outcome f predicts; the best is used.
      Angles are sampled within the joint limits ``lo .. hi``, velocities ``0`` (the task's own
      goal distribution has zero velocities; the thesis does not give the sampling box).
    * ``pusher_stages``: Eq. 5.8 reduced to B.1.6's two stages (no search): hand goal = the
      puck's current position; puck goal = its current position until the hand is within 0.1 of
      it, then the target.
    """

    kind: str
    n_candidates: int = 0
    lo: tuple[float, ...] = ()
    hi: tuple[float, ...] = ()

    def __post_init__(self):
        if self.kind not in PLANNERS:
            raise ConfigError(f"planner kind {self.kind!r}; known: {PLANNERS}")


def planner(task: str, extraction: str, n_candidates: int) -> Planner:
    """The planner of ``task`` for ``extraction`` in {"auto" (B.1.6's choice), "eq_5_9", "eq_5_8"}."""
    if extraction not in ("auto", "eq_5_8", "eq_5_9"):
        raise ConfigError(f"extraction {extraction!r}; known: auto, eq_5_8, eq_5_9")
    kind = "task_goal" if extraction == "eq_5_9" else _EQ_5_8.get(task, "task_goal")
    if extraction == "eq_5_8" and task not in _EQ_5_8:
        raise ConfigError(f"extraction eq_5_8 is defined for {sorted(_EQ_5_8)} (B.1.6), not {task!r}")
    if kind != "reacher_free":
        return Planner(kind)
    env = tasks.make(task, seed=0)
    lo, hi = np.asarray(env.unwrapped.model.jnt_range, np.float64).T
    env.close()
    return Planner(kind, n_candidates, tuple(lo) + (0.0,) * 7, tuple(hi) + (0.0,) * 7)


def pusher_goal(s: jax.Array, target: jax.Array, near: float = 0.1) -> jax.Array:
    """B.1.6's pusher goal ``[hand goal xy, puck goal xy]`` from the state and the target xy."""
    hand, puck = s[..., 6:8], s[..., 8:10]
    reached = jnp.linalg.norm(hand - puck, axis=-1, keepdims=True) < near
    return jnp.concatenate([puck, jnp.where(reached, target, puck)], axis=-1)
