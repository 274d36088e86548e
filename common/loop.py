"""The off-policy interaction loop shared by every off-policy method of the three chapters.

    act -> env.step -> store -> I gradient steps (one compiled call) -> evaluate -> log -> checkpoint

An *agent* is any object with the methods of :class:`Agent` (DDPG, NAF, TDM ...): pure
functions over its own state pytree. The loop owns everything else: the environment, the
device-resident replay ring, the PRNG key for minibatch sampling, evaluation, metrics,
checkpoints, resume and the NaN guard.

Performance: within an episode one compiled call per env step
stores the transition, runs the I updates as a ``lax.scan`` with minibatch sampling inside, and
computes the next action; the carry (agent state + replay) is donated so the buffer is updated
in place. At episode boundaries the store/update and the first action of the next episode are
separate calls, so a checkpoint can sit between them.

Checkpoints are taken at the first episode boundary after every ``checkpoint_every`` steps,
before the next reset: they then hold all state needed to continue bitwise (agent, optimizer,
replay, sampling key, noise, the env's ``np_random`` state, counters, pending log values).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, NamedTuple, Protocol

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np

from common import runs
from common.config import ConfigError, hp, validate
from common.lifecycle import Checkpoint, DivergedError, Lifecycle, RunExistsError, open_run  # noqa: F401 (re-exported)
from common.replay import Replay, replay_add, replay_from_host, replay_init, replay_to_host, transition_spec

BASE_COLUMNS = ("env_steps", "episodes", "wall_time", "train_return", "eval_return", "eval_return_std")


@dataclass(frozen=True)
class LoopConfig:
    """Interaction-loop settings shared by the off-policy methods."""

    total_steps: int = hp(1_000_000, lo=1)  # env steps of the run (budgets override this)
    replay_capacity: int = hp(1_000_000, lo=1)  # DDPG paper supp. 7 and thesis B.1.3: 1e6 transitions
    learning_starts: int = hp(10_000, lo=0)  # updates start once this many transitions are stored (rllab++ NAF "min pool 10,000")
    random_steps: int = hp(0, lo=0)  # uniform-random actions for the first steps (0: policy + noise from the start, DDPG paper)
    eval_every: int = hp(5_000, lo=1)  # env steps between evaluations (ours: the thesis gives no protocol)
    eval_episodes: int = hp(10, lo=1)  # test episodes per evaluation (ours); deterministic, as the DDPG paper tests without noise
    checkpoint_every: int = hp(50_000, lo=1)  # env steps between checkpoints (taken at the next episode boundary)
    update_every: int = hp(1, lo=1)  # speed option, off (=1) by default: every k steps run the k*I updates of k steps at once
    progress_every_s: float = hp(30.0, lo=0.0)  # seconds between progress lines (0: none)

    def __post_init__(self):
        validate(self)


class AgentConfig(Protocol):
    batch_size: int  # minibatch rows of one update
    updates_per_step: int  # I: updates per env step


class Agent(Protocol):
    cfg: AgentConfig  # the learner's config: the loop reads the minibatch size and I from it
    health_metrics: tuple[str, ...]  # update metrics computed on every update; non-finite = diverged

    def init(self, key: jax.Array) -> Any: ...
    def episode_start(self, state: Any) -> Any: ...
    def act(self, state: Any, obs: jax.Array, explore: bool) -> tuple[Any, jax.Array]: ...
    def sample(self, replay: Replay, key: jax.Array) -> dict: ...
    def update(self, state: Any, batch: dict) -> tuple[Any, dict]: ...


class Carry(NamedTuple):
    """Everything on the device that changes during training (donated to each compiled call)."""

    agent: Any
    replay: Replay
    key: jax.Array
    healthy: jax.Array  # False once any agent state entry became non-finite
    msum: dict  # sums of update metrics since the last log row (finite values only)
    mcount: dict  # how many finite values went into msum


def scan_batches(agent: Agent, metric_names: tuple[str, ...], carry, batches):
    """``agent.update`` over the stacked minibatches ``batches`` in one ``lax.scan``; adds the metrics to
    ``carry.msum`` / ``mcount`` and folds the NaN guard into ``carry.healthy``. ``carry`` is any NamedTuple
    with ``agent, healthy, msum, mcount`` (:class:`Carry`, the async trainer's, Algorithm 2's)."""
    st, ms = jax.lax.scan(agent.update, carry.agent, batches)
    msum = {k: carry.msum[k] + jnp.nansum(ms[k]) for k in metric_names}
    mcount = {k: carry.mcount[k] + jnp.sum(jnp.isfinite(ms[k])) for k in metric_names}
    # NaN guard on the losses an agent always computes (a non-finite parameter reaches them
    # within an update or two); the whole state is checked before each checkpoint is written.
    # Checking the whole state here on every call cost 15% of the ch5 loop (make bench).
    healthy = carry.healthy & jnp.all(jnp.stack([jnp.all(jnp.isfinite(ms[k])) for k in agent.health_metrics]))
    return carry._replace(agent=st, healthy=healthy, msum=msum, mcount=mcount)


def scan_updates(agent: Agent, metric_names: tuple[str, ...], carry, replay: Replay, n_updates: int):
    """:func:`scan_batches` over ``n_updates`` minibatches sampled from ``replay`` with ``carry.key``."""
    key, sub = jax.random.split(carry.key)
    batches = jax.vmap(lambda k: agent.sample(replay, k))(jax.random.split(sub, n_updates))
    return scan_batches(agent, metric_names, carry._replace(key=key), batches)


def explore_action(agent: Agent, carry, obs: jax.Array, random: bool, act_dim: int):
    """An exploring step's action: uniform in [-1, 1]^act_dim while ``random`` (the loop's ``random_steps``), else
    the agent's noisy action; returns ``(carry with the agent state and key advanced, action)``. Traced inside a
    compiled call (this loop's and Algorithm 2's)."""
    st, key = carry.agent, carry.key
    if random:
        key, sub = jax.random.split(key)
        a = jax.random.uniform(sub, (act_dim,), jnp.float32, -1.0, 1.0)
    else:
        st, a = agent.act(st, obs, True)
    return carry._replace(agent=st, key=key), a


def make_step_fns(agent: Agent, act_dim: int, metric_names: tuple[str, ...]):
    """The compiled calls of the loop; ``n_updates`` and ``random`` are static (few variants).

    Insertion into the replay ring is its own call: compiled together with the minibatch
    gathers, XLA rewrites gather(insert(buffer)) to read the pre-insertion buffer and then copies
    whole buffer fields on every call (measured: ~25 ms per step at capacity 1e6). Apart, the
    donated buffer is updated in place (~0.05 ms).
    """

    def store(replay: Replay, tr: dict) -> Replay:
        return replay_add(replay, tr)

    def update(carry: Carry, replay: Replay, n_updates: int) -> Carry:
        if n_updates == 0:
            return carry
        return scan_updates(agent, metric_names, carry, replay, n_updates)._replace(replay=None)

    def act(carry: Carry, obs: jax.Array, random: bool, new_episode: bool) -> tuple[Carry, jax.Array]:
        if new_episode:
            carry = carry._replace(agent=agent.episode_start(carry.agent))
        return explore_action(agent, carry, obs, random, act_dim)

    def update_act(carry, replay, obs, n_updates, random):
        carry, a = act(update(carry, replay, n_updates), obs, random, False)
        return carry, a, carry.healthy

    def update_only(carry, replay, n_updates):
        carry = update(carry, replay, n_updates)
        return carry, carry.healthy

    # The update calls get the replay as a separate, read-only argument and do not return it
    # (returning an undonated input would copy it). The rest of the carry is donated.
    store_j = jax.jit(store, donate_argnums=0)
    upd_act_j = jax.jit(update_act, static_argnames=("n_updates", "random"), donate_argnums=0)
    upd_j = jax.jit(update_only, static_argnames=("n_updates",), donate_argnums=0)
    act_j = jax.jit(act, static_argnames=("random", "new_episode"), donate_argnums=0)

    def fused(carry, tr, obs, n_updates, random):
        replay = store_j(carry.replay, tr)
        carry, a, healthy = upd_act_j(carry._replace(replay=None), replay, obs, n_updates=n_updates, random=random)
        return carry._replace(replay=replay), a, healthy

    def boundary(carry, tr, n_updates):
        replay = store_j(carry.replay, tr)
        carry, healthy = upd_j(carry._replace(replay=None), replay, n_updates=n_updates)
        return carry._replace(replay=replay), healthy

    def first_act(carry, obs, random, new_episode):
        replay = carry.replay
        carry, a = act_j(carry._replace(replay=None), obs, random=random, new_episode=new_episode)
        return carry._replace(replay=replay), a

    return fused, boundary, first_act, jax.jit(lambda st, obs: agent.act(st, obs, False)[1])


def action_map(space: gym.spaces.Box) -> Callable[[np.ndarray], np.ndarray]:
    """The map from the agents' actions in [-1, 1] to the env's bounded Box (affine, per dimension)."""
    lo, hi = np.asarray(space.low, np.float64), np.asarray(space.high, np.float64)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise ConfigError(f"the task's action space {space} is unbounded; the loop needs a bounded Box")
    return lambda a: (lo + (np.asarray(a, np.float64) + 1.0) * 0.5 * (hi - lo)).astype(space.dtype)


def flat_obs(obs) -> np.ndarray:
    """The network input: the observation, with the desired goal concatenated for goal tasks
    (thesis B.1.3: "For the goal-conditioned value functions, the goal was concatenated to the
    observation")."""
    if isinstance(obs, dict):
        return np.concatenate([obs["observation"], obs["desired_goal"]]).astype(np.float32)
    return np.asarray(obs, np.float32)


def evaluate(env: gym.Env, greedy: Callable, agent_state, episodes: int, seed: int,
             to_env: Callable, obs_fn: Callable) -> tuple[np.ndarray, np.ndarray | None]:
    """Returns of ``episodes`` deterministic episodes (episode ``i`` resets with seed ``seed + i``)
    and, for goal tasks, the final distance to the goal (``info["task_distance"]`` of the last step,
    thesis Fig. 5.2's metric); ``None`` for tasks without one."""
    rets, dists = [], []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        ret, done, info = 0.0, False, {}
        while not done:
            a = np.asarray(greedy(agent_state, obs_fn(obs)))
            obs, r, term, trunc, info = env.step(to_env(a))
            ret += float(r)
            done = term or trunc
        rets.append(ret)
        if "task_distance" in info:
            dists.append(info["task_distance"])
    return np.asarray(rets), (np.asarray(dists) if dists else None)


@runs.exclusive
def run(agent: Agent, make_env: Callable[[int], gym.Env], cfg: LoopConfig, run_dir: str | Path, seed: int,
        record: dict, metric_names: tuple[str, ...], resume: bool = False,
        obs_fn: Callable[[Any], np.ndarray] = flat_obs,
        name: str = "", meta: dict | None = None) -> dict:
    """Train ``agent`` on ``make_env(seed)`` into ``run_dir``; returns the last metrics row.

    ``record`` (the resolved config) goes to ``config.json``; a resumed run must have the same one.
    ``meta`` (e.g. the command line) goes to ``meta.json`` beside versions, git state and machine.
    """
    env = make_env(seed)  # (its spaces give the columns; the evaluation env is built once the run is to train)
    if not isinstance(env.action_space, gym.spaces.Box):
        raise ConfigError(f"the loop needs a Box action space, the task has {env.action_space}")
    goal_task = isinstance(env.observation_space, gym.spaces.Dict)  # goal tasks also log the final distance
    life = Lifecycle.open(run_dir, {**record, "loop": asdict(cfg), "seed": seed},
                          [*BASE_COLUMNS, *(("eval_final_distance",) if goal_task else ()), *metric_names],
                          resume=resume, total=cfg.total_steps, meta=meta, name=name,
                          progress_every_s=cfg.progress_every_s)
    if life.finished is not None:
        env.close()
        return life.finished
    eval_env = make_env(seed + 1_000_003)
    to_env = action_map(env.action_space)
    obs, _ = env.reset(seed=seed)
    obs_dim = int(np.prod(obs_fn(obs).shape))
    act_dim = int(np.prod(env.action_space.shape))
    spec = transition_spec(obs_dim, act_dim)
    fused, boundary, act, greedy = make_step_fns(agent, act_dim, metric_names)
    carry = Carry(agent.init(jax.random.PRNGKey(seed)), replay_init(spec, cfg.replay_capacity),
                  jax.random.PRNGKey(seed + 1), jnp.array(True), metric_zeros(metric_names), metric_zeros(metric_names))
    host = {"env_steps": 0, "episodes": 0, "pending_returns": [], "wall_time": 0.0,
            "next_eval": cfg.eval_every, "next_ckpt": cfg.checkpoint_every, "eval_index": 0}
    ckpt = life.restore()
    if ckpt is not None:
        carry = _restore(carry, ckpt)
        host = ckpt.host
        env.reset(seed=seed)
        env.unwrapped.np_random.bit_generator.state = ckpt.info["env_rng"]
        obs, _ = env.reset()

    life.start_clock(host["wall_time"], host["env_steps"])
    ep_return = 0.0
    n_upd = agent.cfg.updates_per_step * cfg.update_every

    def phase(t):  # (n_updates after storing transition t, random action for step t+1)
        upd = n_upd if (t >= cfg.learning_starts and t % cfg.update_every == 0) else 0
        return upd, t < cfg.random_steps

    def check(healthy, a):
        if not bool(healthy) or not np.all(np.isfinite(a)):
            life.diverged(f"non-finite values at env step {host['env_steps']} ("
                          f"{'agent state' if not bool(healthy) else 'action'}); last logged losses: "
                          f"{ {k: life.rows[-1].get(k) for k in metric_names} if life.rows else 'none'}. "
                          f"The last good checkpoint in {life.ckpt_dir} is kept.")

    def save():
        c = jax.device_get(carry._replace(replay=None))  # the replay's filled rows only, below
        arrays = {**runs.flatten_tree(c.agent, "agent/"),
                  **{f"replay/{k}": v for k, v in replay_to_host(carry.replay).items()},
                  "loop/key": np.asarray(c.key), "loop/healthy": np.asarray(c.healthy),
                  **runs.flatten_tree(c.msum, "loop/msum/"), **runs.flatten_tree(c.mcount, "loop/mcount/")}
        life.save(host["env_steps"], arrays, host, {"env_rng": env.unwrapped.np_random.bit_generator.state},
                  finite=c.agent)

    carry, a = act(carry, obs_fn(obs), random=host["env_steps"] < cfg.random_steps, new_episode=True)
    a = np.asarray(a)
    while host["env_steps"] < cfg.total_steps:
        next_obs, r, term, trunc, _ = env.step(to_env(a))
        host["env_steps"] += 1
        t = host["env_steps"]
        ep_return += float(r)
        tr = {"obs": obs_fn(obs), "action": a, "reward": np.float32(r), "next_obs": obs_fn(next_obs),
              "terminated": np.float32(term), "truncated": np.float32(trunc)}
        upd, rnd = phase(t)
        done = term or trunc
        if not done:
            carry, a, healthy = fused(carry, tr, obs_fn(next_obs), n_updates=upd, random=rnd)
            a, healthy = jax.device_get((a, healthy))
            check(healthy, a)
            obs = next_obs
        else:
            carry, healthy = boundary(carry, tr, n_updates=upd)
            check(jax.device_get(healthy), np.zeros(1))
            host["episodes"] += 1
            host["pending_returns"].append(ep_return)
            ep_return = 0.0
        if t >= host["next_eval"] or t == cfg.total_steps:
            carry = log_row(carry, life, host, greedy, eval_env, to_env, obs_fn, cfg, seed, metric_names)
        if done:
            if checkpoint_due(host, t, cfg.checkpoint_every):
                save()
            if t < cfg.total_steps:
                obs, _ = env.reset()
                carry, a = act(carry, obs_fn(obs), random=t < cfg.random_steps, new_episode=True)
                a = np.asarray(a)
        life.progress(t)
    if not life.saved_at(host["env_steps"]):
        save()  # the final state (unless the last boundary just saved it)
    return life.finish()


def log_row(carry, life: Lifecycle, host: dict, greedy, eval_env, to_env, obs_fn, cfg, seed: int, metric_names,
            extra: dict | None = None, say: str = ""):
    """Test the greedy policy (``cfg.eval_episodes`` episodes, the reset seeds of evaluation ``host["eval_index"]``),
    append the metrics row (returns, the update metrics' means since the last row, and ``extra``), say it, and
    return the carry with the metric sums reset. Shared by this loop and chapter 3's Algorithm 2."""
    rets, dists = evaluate(eval_env, greedy, carry.agent, cfg.eval_episodes, seed + 7919 * (host["eval_index"] + 1),
                           to_env, obs_fn)
    msum, mcount = jax.device_get((carry.msum, carry.mcount))
    pend = host["pending_returns"]
    life.append({"env_steps": host["env_steps"], "episodes": host["episodes"],
                 "wall_time": round(life.elapsed(), 3),
                 "train_return": float(np.mean(pend)) if pend else None,
                 "eval_return": float(np.mean(rets)), "eval_return_std": float(np.std(rets)),
                 **({"eval_final_distance": float(np.mean(dists))}
                    if dists is not None and "eval_final_distance" in life.log.columns else {}),
                 **metric_means(msum, mcount, metric_names), **(extra or {})})
    host["pending_returns"] = []
    host["eval_index"] += 1
    host["next_eval"] = (host["env_steps"] // cfg.eval_every + 1) * cfg.eval_every
    row = life.rows[-1]
    life.say(f"step {host['env_steps']}: eval return {row['eval_return']} (train return {row['train_return'] or '-'}{say})")
    return carry._replace(msum=metric_zeros(metric_names), mcount=metric_zeros(metric_names))


def checkpoint_due(host: dict, t: int, every: int) -> bool:
    """Whether the episode boundary at env step ``t`` saves a checkpoint: the first boundary at or past
    ``host["next_ckpt"]``, which then moves to the next multiple of ``every`` after ``t``. Shared by this loop
    and chapter 3's Algorithm 2."""
    if t < host["next_ckpt"]:
        return False
    host["next_ckpt"] = (t // every + 1) * every
    return True


def metric_zeros(names) -> dict:
    """Zero sums / counts of the update metrics ``names`` (separate buffers: the carry is donated)."""
    return {k: jnp.zeros((), jnp.float32) for k in names}


def metric_means(msum: dict, mcount: dict, names) -> dict:
    """The metrics row's update-metric means since the last row (``None`` where no finite value came)."""
    return {k: (float(msum[k] / mcount[k]) if mcount[k] > 0 else None) for k in names}


def _restore(template: Carry, ckpt: Checkpoint) -> Carry:
    return Carry(ckpt.tree("agent/", template.agent), replay_from_host(template.replay, ckpt.sub("replay/")),
                 ckpt.array("loop/key"), ckpt.array("loop/healthy"),
                 {k: jnp.asarray(v) for k, v in ckpt.sub("loop/msum/").items()},
                 {k: jnp.asarray(v) for k, v in ckpt.sub("loop/mcount/").items()})
