"""The batch loop of chapter 4: collect whole episodes with pi_theta, then one Algorithm 3 iteration.

    collect >= batch_size steps (whole episodes, numpy policy on the host)  ->  store in R
    ->  fit Q_w (one compiled scan)  ->  baseline + GAE (host, float64)  ->  TRPO step (one compiled call)
    ->  test episodes every ``eval_every_iterations``  ->  log  ->  checkpoint every ``checkpoint_every_iterations``

The run folder is the shared one (common.runs: config.json, meta.json, metrics.csv, checkpoints);
checkpoints sit between iterations and hold everything needed to continue bitwise: policy, critic
and its optimizer, the filled replay rows, the baseline weights, the PRNG key, the exploration
generator's and the env's ``np_random`` states, and the counters.

The x axis of every loop is ``env_steps``; the thesis's curves count "episodes" of 1,000 transitions (A.4.1),
i.e. env steps / 1,000. The ``episodes`` column counts whole episodes collected (as in the off-policy loops),
``iterations`` the policy iterations.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from common import runs, tasks
from common.config import hp, validate
from common.lifecycle import Lifecycle
from common.loop import action_map, evaluate, flat_obs
from common.replay import Replay, replay_from_host, replay_init, replay_to_host, transition_spec
from papers.qprop_ipg import ipg, trpo
from papers.qprop_ipg.hparams import IPGConfig

COLUMNS = ("env_steps", "episodes", "iterations", "wall_time", "train_return", "eval_return",
           "eval_return_std")
METRICS = ("critic_loss", "surr_before", "surr_after", "kl", "backtracks", "accepted", "signal_std", "abar_std",
           "eta_mean", "policy_std", "entropy", "lr_grad_norm", "critic_grad_norm", "grad_cos", "sample_s", "critic_s",
           "policy_s")


@dataclass(frozen=True)
class BatchLoopConfig:
    """Budget and logging of a chapter-4 run."""

    total_steps: int = hp(10_000_000, lo=1)  # Table 4.2: "the first 10000 episodes" of 1,000 transitions
    eval_every_iterations: int = hp(5, lo=1)  # policy iterations between test evaluations (ours: the thesis gives no protocol)
    eval_episodes: int = hp(3, lo=1)  # deterministic test episodes (mean action) per evaluation (ours)
    checkpoint_every_iterations: int = hp(10, lo=1)  # policy iterations between checkpoints
    progress_every_s: float = hp(30.0, lo=0.0)  # seconds between progress lines (0: none)

    def __post_init__(self):
        validate(self)


class State(NamedTuple):
    """Everything on the device that one iteration changes (replay apart: it is donated on its own)."""

    policy: dict
    critic: ipg.CriticState
    key: jax.Array


def np_params(policy: dict) -> tuple[list[tuple[np.ndarray, np.ndarray]], np.ndarray]:
    """The policy's mean-network layers ``[(w, b)]`` and ``log_std`` as numpy arrays (for :func:`np_mean`)."""
    p = jax.device_get(policy)
    return [(np.asarray(layer["w"]), np.asarray(layer["b"])) for layer in p["mean"]], np.asarray(p["log_std"])


def np_mean(layers: list[tuple[np.ndarray, np.ndarray]], obs: np.ndarray) -> np.ndarray:
    """mu_theta(s) in numpy for acting (the same network as :func:`trpo.policy_mean`)."""
    h = np.asarray(obs, np.float32)
    for i, (w, b) in enumerate(layers):
        h = h @ w + b
        if i < len(layers) - 1:
            h = np.tanh(h)
    return h


def collect(env, to_env, layers, log_std: np.ndarray, cfg: IPGConfig, rng: np.random.Generator) -> list[dict]:
    """Whole episodes until at least ``batch_size`` steps (rllab's batch sampler): actions
    a ~ N(mu(s), diag(exp(log_std)^2)), or mu(s) + OU noise for ``exploration="ou"``; the env gets
    a rescaled to its bounds and clips it, the batch keeps a itself (its likelihood is pi's)."""
    paths, n = [], 0
    std = np.exp(log_std).astype(np.float32)
    while n < cfg.batch_size:
        obs, _ = env.reset()
        rows = {k: [] for k in ("obs", "action", "reward", "next_obs", "terminated")}
        ou = np.zeros_like(std)
        done = False
        while not done:
            o = flat_obs(obs)
            mu = np_mean(layers, o)
            eps = rng.standard_normal(mu.shape).astype(np.float32)
            if cfg.exploration == "ou":  # common.noise's OU step, unit time step
                ou = ou - cfg.ou_theta * ou + cfg.ou_sigma * eps
                a = mu + ou
            else:
                a = mu + std * eps
            obs, r, term, trunc, _ = env.step(to_env(a))
            for k, v in (("obs", o), ("action", a), ("reward", r), ("next_obs", flat_obs(obs)), ("terminated", term)):
                rows[k].append(v)
            done = term or trunc
        path = {k: np.asarray(v, np.float32) for k, v in rows.items()}
        path["t"] = np.arange(len(path["reward"]))
        paths.append(path)
        n += len(path["reward"])
    return paths


def pad_batch(paths: list[dict], size: int, adv: np.ndarray | None = None) -> dict:
    """The paths as fixed-size arrays (``size`` rows, ``mask`` 1 on the real ones), so one compiled
    update serves every batch length."""
    n = sum(len(p["reward"]) for p in paths)
    out = {}
    for k in ("obs", "action", "reward", "next_obs", "terminated"):
        x = np.concatenate([p[k] for p in paths])
        out[k] = np.zeros((size, *x.shape[1:]), np.float32)
        out[k][:n] = x
    out["truncated"] = np.zeros(size, np.float32)
    out["mask"] = (np.arange(size) < n).astype(np.float32)
    out["adv"] = np.zeros(size, np.float32)
    if adv is not None:
        out["adv"][:n] = adv
    return out


def make_fns(cfg: IPGConfig):
    """The compiled calls of one iteration (``cfg`` is static)."""

    def fit(state: State, replay: Replay):
        key, sub = jax.random.split(state.key)
        critic, loss = ipg.fit_critic(state.critic, state.policy, replay, sub, cfg, cfg.critic_steps)
        return state._replace(critic=critic, key=key), loss

    def update(state: State, cv_critic, replay: Replay, batch: dict, ready):
        key, sub = jax.random.split(state.key)
        policy, m = ipg.policy_update(cfg, state.policy, state.critic.params, cv_critic, replay, batch, sub, ready)
        return state._replace(policy=policy, key=key), m

    return (jax.jit(ipg.store, donate_argnums=0), jax.jit(fit, donate_argnums=0), jax.jit(update))


@runs.exclusive
def run_ipg(task: str, cfg: IPGConfig, loop: BatchLoopConfig, run_dir: str | Path, seed: int, record: dict,
            resume: bool = False, name: str = "", meta: dict | None = None) -> dict:
    """Train the IPG-family member ``cfg`` on ``task`` into ``run_dir``; returns the last metrics row."""
    life = Lifecycle.open(run_dir, {**record, "task": task, "ipg": asdict(cfg), "loop": asdict(loop), "seed": seed},
                          [*COLUMNS, *METRICS], resume=resume, total=loop.total_steps, meta=meta, name=name,
                          progress_every_s=loop.progress_every_s)
    if life.finished is not None:
        return life.finished
    env, eval_env = tasks.make(task, seed=seed), tasks.make(task, seed=seed + 1_000_003)
    to_env = action_map(env.action_space)
    obs_dim = flat_obs(env.reset(seed=seed)[0]).shape[0]
    act_dim = int(np.prod(env.action_space.shape))
    pad = cfg.batch_size + env.unwrapped.horizon - 1  # whole episodes: at most one horizon past batch_size
    kp, kc, key = jax.random.split(jax.random.PRNGKey(seed), 3)
    state = State(trpo.policy_init(kp, obs_dim, act_dim, cfg.policy_hidden, cfg.init_std),
                  ipg.critic_init(kc, obs_dim, act_dim, cfg), key)
    replay = replay_init(transition_spec(obs_dim, act_dim), cfg.replay_capacity if cfg.uses_critic else 1)
    w = np.zeros(2 * obs_dim + 4)
    rng = np.random.default_rng(seed + 17)
    host: dict[str, Any] = {"env_steps": 0, "iterations": 0, "paths": 0, "wall_time": 0.0, "pending_returns": [],
                            "pending": {k: [] for k in METRICS}}
    ckpt = life.restore()
    if ckpt is not None:
        st = ckpt.tree("state/", state._replace(key=None))
        state = State(st.policy, st.critic, ckpt.array("key"))
        replay = replay_from_host(replay, ckpt.sub("replay/"))
        w = ckpt.arrays["baseline_w"]
        rng.bit_generator.state = ckpt.info["rng"]
        env.unwrapped.np_random.bit_generator.state = ckpt.info["env_rng"]
        host = ckpt.host
        host["pending"] = {k: host["pending"].get(k, []) for k in METRICS}  # a checkpoint from before a metric existed
    store_j, fit_j, update_j = make_fns(cfg)
    life.start_clock(host["wall_time"], host["env_steps"])

    def save():
        arrays = {**runs.flatten_tree(jax.device_get(state._replace(key=None)), "state/"),
                  **{f"replay/{k}": v for k, v in replay_to_host(replay).items()},
                  "key": np.asarray(state.key), "baseline_w": np.asarray(w)}
        life.save(host["env_steps"], arrays, host,
                  {"rng": rng.bit_generator.state, "env_rng": env.unwrapped.np_random.bit_generator.state})

    while host["env_steps"] < loop.total_steps:
        ts = time.perf_counter()
        layers, log_std = np_params(state.policy)
        paths = collect(env, to_env, layers, log_std, cfg, rng)
        n = sum(len(p["reward"]) for p in paths)
        tc = time.perf_counter()
        pre_fit, closs = None, np.nan  # closs stays NaN while no critic is fitted (TRPO, R below its minimum)
        if cfg.uses_critic:
            replay = store_j(replay, pad_batch(paths, pad))
            if cfg.cv_before_fit:  # rllab++'s order (rllab/sampler/base.py): A_bar from the critic before this fit
                pre_fit = jax.tree_util.tree_map(jnp.copy, state.critic.params)
        ready = cfg.uses_critic and int(replay.size) >= cfg.critic_min_pool
        if ready:
            state, closs = fit_j(state, replay)
            closs = float(closs)
        cv_critic = state.critic.params if pre_fit is None else pre_fit
        tp = time.perf_counter()
        adv, w = ipg.advantages(paths, w, cfg)
        state, m = update_j(state, cv_critic, replay, pad_batch(paths, pad, adv), jnp.asarray(ready))
        m = {k: float(v) for k, v in jax.device_get(m).items()}
        te = time.perf_counter()
        m.update(critic_loss=closs, sample_s=tc - ts, critic_s=tp - tc, policy_s=te - tp)
        if not all(np.isfinite(v) for k, v in m.items() if k != "critic_loss") or (ready and not np.isfinite(closs)):
            life.diverged(f"non-finite values at iteration {host['iterations'] + 1} ({m}); "
                          f"the last good checkpoint in {life.ckpt_dir} is kept")
        host["env_steps"] += n
        host["iterations"] += 1
        host["paths"] += len(paths)
        host["pending_returns"] += [float(p["reward"].sum()) for p in paths]
        for k in METRICS:
            host["pending"][k].append(m[k])
        last = host["env_steps"] >= loop.total_steps
        if host["iterations"] % loop.eval_every_iterations == 0 or last:
            params = np_params(state.policy)[0]
            rets, _ = evaluate(eval_env, lambda p, o: np_mean(p, o), params, loop.eval_episodes,
                               seed + 7919 * host["iterations"], to_env, flat_obs)
            life.append({"env_steps": host["env_steps"], "episodes": host["paths"], "iterations": host["iterations"],
                         "wall_time": round(life.elapsed(), 3),
                         "train_return": float(np.mean(host["pending_returns"])),
                         "eval_return": float(np.mean(rets)), "eval_return_std": float(np.std(rets)),
                         **{k: (float(np.nanmean(v)) if np.any(np.isfinite(v)) else None)
                            for k, v in host["pending"].items()}})
            host["pending_returns"], host["pending"] = [], {k: [] for k in METRICS}
        if host["iterations"] % loop.checkpoint_every_iterations == 0 or last:
            save()
        row = life.rows[-1] if life.rows else {}
        life.progress(host["env_steps"], force=last,
                      extra=f"; iteration {host['iterations']}: train return "
                      f"{np.mean([p['reward'].sum() for p in paths]):.1f}, last eval {row.get('eval_return', '-')}, "
                      f"kl {m['kl']:.4f}, {te - ts:.1f} s/iteration (sample {m['sample_s']:.1f}, critic "
                      f"{m['critic_s']:.1f}, policy {m['policy_s']:.1f})")
    return life.finish()
