"""Task registry: ``make(name, seed)``, ``names()``, ``spec(name)``, ``register``.

Chapter modules register their tasks at import (``common/tasks/ch3.py``,
``ch4.py``, ``ch5.py``); ``common.tasks`` imports all of them. Also the two
measurement helpers every chapter shares: ``random_score`` (the
random-agent column of Table 3.2) and ``bench_steps`` (env
steps/s beside the raw ``mj_step`` rate, for ``make bench``).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import gymnasium
import mujoco
import numpy as np
from gymnasium.utils import seeding

from .base import TaskSpec

Factory = Callable[..., gymnasium.Env]

_REGISTRY: dict[str, tuple[TaskSpec, Factory]] = {}


class UnknownTaskError(ValueError):
    """Raised by ``make``/``spec`` for a name that is not registered."""


def register(spec: TaskSpec, factory: Factory) -> None:
    """Register ``factory(**kwargs) -> env`` under ``spec.name`` (names are unique)."""
    if not isinstance(spec, TaskSpec):
        raise TypeError(f"register: spec must be a TaskSpec, got {type(spec).__name__}")
    if spec.name in _REGISTRY:
        raise ValueError(f"task {spec.name!r} is already registered")
    _REGISTRY[spec.name] = (spec, factory)


def task(spec: TaskSpec) -> Callable[[Factory], Factory]:
    """Decorator form of ``register``: ``@task(TaskSpec(...))`` over a factory or class."""

    def decorate(factory: Factory) -> Factory:
        register(spec, factory)
        return factory

    return decorate


def names(chapter: int | None = None) -> list[str]:
    """Registered task names (of one chapter if given), in registration order."""
    return [n for n, (s, _) in _REGISTRY.items() if chapter is None or s.chapter == chapter]


def _entry(name: str) -> tuple[TaskSpec, Factory]:
    try:
        return _REGISTRY[name]
    except (KeyError, TypeError):
        raise UnknownTaskError(
            f"unknown task {name!r}; known tasks: {', '.join(names())}"
        ) from None


def spec(name: str) -> TaskSpec:
    """The ``TaskSpec`` of a registered task."""
    return _entry(name)[0]


def seed_env(env: gymnasium.Env, seed: int) -> None:
    """Seed ``np_random`` and the space samplers so the next ``reset()`` equals ``reset(seed=seed)``."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise TypeError(f"seed must be a non-negative int (never None), got {seed!r}")
    seed = int(seed)
    base = env.unwrapped
    base._np_random, base._np_random_seed = seeding.np_random(seed)
    env.action_space.seed(seed)
    env.observation_space.seed(seed)


def make(name: str, seed: int, **kwargs: Any) -> gymnasium.Env:
    """Build task ``name`` seeded with ``seed`` (required).

    ``kwargs`` are the task's named options (documented in its class, e.g.
    ``goal_half_width`` of ``ant_pos``); defaults are the thesis's values.
    The first ``reset()`` (seed None) after ``make`` equals ``reset(seed=seed)``.
    """
    task_spec, factory = _entry(name)
    if seed is None:
        raise TypeError(f"make({name!r}): seed is required (never None)")
    env = factory(**kwargs)
    _check_against_spec(env, task_spec)
    seed_env(env, seed)
    return env


def _check_against_spec(env: gymnasium.Env, task_spec: TaskSpec) -> None:
    obs_space = env.observation_space
    if task_spec.goal_conditioned:
        if not isinstance(obs_space, gymnasium.spaces.Dict):
            raise TypeError(f"{task_spec.name}: goal task needs a Dict observation space")
        obs_shape = obs_space["observation"].shape
        goal_shape = obs_space["desired_goal"].shape
        if goal_shape != (task_spec.goal_dim,):
            raise ValueError(f"{task_spec.name}: goal shape {goal_shape} != spec {task_spec.goal_dim}")
    else:
        obs_shape = obs_space.shape
    if obs_shape != (task_spec.obs_dim,) or env.action_space.shape != (task_spec.act_dim,):
        raise ValueError(
            f"{task_spec.name}: env has obs {obs_shape} / act {env.action_space.shape}, spec says "
            f"({task_spec.obs_dim},) / ({task_spec.act_dim},)"
        )
    horizon = getattr(env.unwrapped, "horizon", None)
    if horizon != task_spec.horizon:
        raise ValueError(f"{task_spec.name}: env horizon {horizon} != spec {task_spec.horizon}")


# ----------------------------------------------------------------------------
# Measurements shared by the README table and `make bench`
# ----------------------------------------------------------------------------


def random_score(name: str, episodes: int = 10, seed: int = 0, **kwargs: Any) -> dict[str, float]:
    """Undiscounted return of the uniform random policy over full episodes.

    Returns mean and standard deviation of the episode return, the mean
    episode length, the mean per-step reward and, for goal tasks, the mean
    final distance to the goal (``info["task_distance"]`` of the last step,
    the metric of Fig. 5.2). Actions come from
    ``action_space.sample()`` seeded by ``make``.
    """
    env = make(name, seed=seed, **kwargs)
    returns, lengths, final_distances = [], [], []
    for _ in range(episodes):
        env.reset()
        total, steps, done, info = 0.0, 0, False, {}
        while not done:
            _, reward, terminated, truncated, info = env.step(env.action_space.sample())
            total += reward
            steps += 1
            done = terminated or truncated
        returns.append(total)
        lengths.append(steps)
        if "task_distance" in info:
            final_distances.append(info["task_distance"])
    env.close()
    r = np.asarray(returns)
    out = {
        "return_mean": float(r.mean()),
        "return_std": float(r.std()),
        "length_mean": float(np.mean(lengths)),
        "reward_per_step": float(r.sum() / np.sum(lengths)),
    }
    if final_distances:  # goal tasks: Fig. 5.2's metric, the final distance to the goal
        out["final_goal_distance"] = float(np.mean(final_distances))
    return out


def bench_steps(name: str, seconds: float = 2.0, seed: int = 0) -> dict[str, float]:
    """Stepping speed of task ``name`` beside the raw ``mujoco.mj_step`` rate of its model.

    Half of ``seconds`` steps the environment with random actions (resetting
    at episode ends, resets included in the time), the other half calls
    ``mj_step`` on a fresh ``MjData`` of the same model with random controls.
    ``env_physics_per_s`` is ``env_steps_per_s * frame_skip``: its ratio to
    ``mj_step_per_s`` is the overhead of the Python task layer.
    """
    if seconds <= 0:
        raise ValueError(f"bench_steps: seconds={seconds}, must be > 0")
    env = make(name, seed=seed)
    base = env.unwrapped
    budget = seconds / 2.0
    rng = np.random.default_rng(seed)
    low, high = env.action_space.low, env.action_space.high
    actions = rng.uniform(low, high, size=(1024, *env.action_space.shape)).astype(np.float32)

    env.reset()
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < budget:
        for i in range(64):
            _, _, terminated, truncated, _ = env.step(actions[(steps + i) % len(actions)])
            if terminated or truncated:
                env.reset()
        steps += 64
    env_rate = steps / (time.perf_counter() - start)

    model = base.model
    data = mujoco.MjData(model)
    mujoco.mj_resetData(model, data)
    mujoco.mj_forward(model, data)
    ctrl = rng.uniform(model.actuator_ctrlrange[:, 0], model.actuator_ctrlrange[:, 1], size=(1024, model.nu))
    n, start = 0, time.perf_counter()
    while time.perf_counter() - start < budget:
        for i in range(64):
            data.ctrl[:] = ctrl[(n + i) % len(ctrl)]
            mujoco.mj_step(model, data)
        n += 64
        if not np.all(np.isfinite(data.qpos)) or (n % 4096 == 0):
            mujoco.mj_resetData(model, data)
    mj_rate = n / (time.perf_counter() - start)
    env.close()
    frame_skip = int(getattr(base, "frame_skip", 1))
    return {
        "env_steps_per_s": float(env_rate),
        "mj_step_per_s": float(mj_rate),
        "frame_skip": float(frame_skip),
        "env_physics_per_s": float(env_rate * frame_skip),
    }
