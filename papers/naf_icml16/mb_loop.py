"""Algorithm 2 (thesis 3.2): NAF with imagination rollouts and optional iLQG exploration -- the training loop.

Per episode: the real rollout is run by the policy ``mu(s) + N`` or, with probability ``ilqg_fraction``
(Algorithm 2's ``1 - p``: Fig. 3.4's "iLQG-x" and Table 3.3's "0.5" / "1" are this fraction), by the iLQG
controller (true model: iLQG or MPC from the episode's state; TVLG: the KL-step controller of the last
window). Per env step: store the transition in ``R`` and in the window ``B``; every ``m`` env steps, once a
model and ``B_old`` exist, imagine ``l`` steps from ``m`` states of ``B_old`` and store them in ``R_f``;
then run ``I * l`` NAF updates on minibatches from ``R_f`` and ``I`` from ``R`` (one compiled call: the
fictional ones first, then the real ones; the thesis gives no order; ``mix_minibatches``: the same rows in
``I (l + 1)`` mixed minibatches, each about 1/(l + 1) real). Every ``n`` episodes: refit the model
(TVLG on ``B``; NN on all real data), take the KL step (TVLG with iLQG mixing), and ``B_old <- B``,
``B <- {}``. After ``imagination_off_episode`` episodes imagination stops, and with it the ``R_f``
updates (3.3.3: "we switch off the imagination rollouts after 130 episodes").

Choices the thesis leaves open (each cited at its field of :class:`MBNAFConfig`): ``m`` is NAF's minibatch
size (Algorithm 2 uses one ``m`` for the minibatch, the imagination interval and the number of start
states); ``R_f`` has the real replay's capacity; imagination (and the ``R_f`` updates) waits for both a
model and a full ``B_old`` -- also with the true model, so that every model sees the same start-state
distribution; ``R_f`` updates start with the real ones (``LoopConfig.learning_starts``); ``N'`` is OU
noise of the agent's sigma and theta restarted per rollout; an iLQG episode's actions are samples of the
linear-Gaussian controller (Eq. 2.10 / the KL step) with no extra noise.

Cost of iLQG exploration (``make bench`` section 8, idle 2-core VM): one expansion's reward part
(``common.ilqg.task_dynamics``: central differences of the task's reward of the transition, chained with
the ``mjd_transitionFD`` Jacobians) costs ~4 ms per time step on cartpole, ~14 ms on reacher and ~0.2 s
on gripper, so one iLQG plan of 10 iterations over a 100-step reacher episode takes ~15 s (the
episode's 500 NAF updates well under a second); MPC multiplies this by the replans (``T / k``, each over
``mpc_horizon`` steps). Differencing whole simulator steps instead (``fd.task_reward = "simulate"``) costs
2.9-7.7x that on these tasks (a plan ~44 s). The TVLG KL step expands the model-step reward once per window, differencing
whole model steps (~2 s on reacher, ~60 s on gripper). So iLQG mixing is an option (``ilqg_fraction = 0``
by default).

Run folders follow ``common.loop.run``: config.json (agent, mb, loop, seed), metrics.csv (the loop's columns
plus :data:`MB_COLUMNS`), checkpoints at episode boundaries holding everything needed to continue bitwise
(agent, R, R_f, the NN model and its data, B, B_old, the TVLG prior's episodes, the fitted TVLG and KL
controller, PRNG keys, the host generator and the env's ``np_random``), resume.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, NamedTuple

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np

from common import ilqg as L
from common import runs, tasks
from common.config import ConfigError, hp, replace, validate
from common.lifecycle import Checkpoint, Lifecycle
from common.loop import BASE_COLUMNS, LoopConfig, action_map, checkpoint_due, explore_action, flat_obs, log_row, metric_zeros, scan_batches
from common.noise import KINDS
from common.replay import replay_add, replay_add_batch, replay_from_host, replay_init, replay_to_host, transition_spec
from common.tvlg import TVLGConfig
from papers.naf_icml16 import hparams
from papers.naf_icml16.imagination import (
    MODELS,
    Episode,
    ILQGExplorer,
    NNDynamics,
    NNModel,
    TaskOracle,
    TrueModel,
    TVLGModel,
    imagine,
    one_step_error,
    policy_plan,
    sample_starts,
    tvlg_kl_controller,
)
from papers.naf_icml16.naf import NAF

METRIC_NAMES = ("loss", "q_mean", "v_mean", "log_l_diag_max")  # = experiments.METRIC_NAMES (NAF's update metrics)
WINDOWS = ("B", "B_old", "H")  # the episode lists a checkpoint keeps
MB_COLUMNS = ("fictional_size", "real_updates", "fictional_updates", "imagination_on", "ilqg_episodes", "model_error")


@dataclass(frozen=True)
class MBNAFConfig:
    """Algorithm 2's settings. NAF's own (3.3.2: batch norm on, lr 1e-3, noise 0.3) are the agent's
    :class:`NAFConfig` with :data:`MB_NAF_OVERRIDES`; the loop's (steps, replay, evaluation) ``LoopConfig``."""

    # Algorithm 2 / 3.2.3: iteratively refitted TVLG; "true": 3.3.2's true dynamics; "nn": Fig. 3.4b "-NN".
    model: str = hp("tvlg", choices=MODELS)
    # l; Fig. 3.4 and Table 3.3: 10 on reacher and canada2d (5 on gripper and cheetah: TASK_PRESETS); 0: no imagination.
    rollout_length: int = hp(10, lo=0)
    # m: every m env steps, l-step rollouts from m states of B_old; None: NAF's minibatch size (Algorithm 2 names both m).
    imagination_states: int | None = hp(None, lo=1)
    refit_episodes: int = hp(5, lo=1)  # n; 3.2.3: "Every n episodes, we refit ... We use n = 5"; |B| = |B_old| = nT
    imagination_off_episode: int | None = hp(None, lo=0)  # 3.3.3: off "after 130 episodes" on gripper; None: never
    fictional_capacity: int | None = hp(None, lo=1)  # |R_f|; thesis silent; None: the loop's replay_capacity
    # N'; thesis silent; ours: OU (the kind of 3.1.1) with the agent's sigma and theta, restarted per rollout.
    imagination_noise: str = hp("ou", choices=KINDS)
    # 1 - p of Algorithm 2: the fraction of iLQG episodes (Fig. 3.4 "iLQG-x", Table 3.3 "0.5" and "1"); 0: off.
    ilqg_fraction: float = hp(0.0, lo=0.0, hi=1.0)
    ilqg: L.ILQGConfig = hp(L.ILQGConfig(iterations=10))  # true-model iLQG per plan; ours: 10 iterations (cost)
    # None: one iLQG plan per episode (2.2.1); k: MPC replanning every k steps (3.3.2 "iLQG with replanning"; k not given).
    ilqg_replan_every: int | None = hp(None, lo=1)
    mpc_horizon: int = hp(20, lo=1)  # MPC plan length in env steps; thesis silent, ours
    ilqg_c: float | None = hp(None, lo=0.0, lo_open=True)  # Eq. 2.10's c; None: mean action variance = noise_sigma^2 (ours)
    fd: L.FiniteDiff = hp(L.FiniteDiff())  # finite-difference steps of the reward expansions (common.ilqg)
    kl_eps_per_step: float = hp(0.2, lo=0.0, lo_open=True)  # TVLG KL step eps = this * T; GPS code's kl_step 0.2 (per step: ours)
    kl: L.KLConfig = hp(L.KLConfig())  # dual search of the KL step (common.ilqg)
    tvlg: TVLGConfig = hp(TVLGConfig())  # 3.2.3 fit (ridge: GPS code)
    # "-NN" model, thesis silent: the chapter's 2x200 ReLU (3.3); Nagabandi et al. 2018 used 2x500.
    nn_hidden: tuple[int, ...] = hp((200, 200), lo=1)
    nn_lr: float = hp(1e-3, lo=0.0, hi=1.0, lo_open=True)  # Nagabandi et al. 2018: Adam 1e-3
    nn_batch: int = hp(512, lo=1)  # Nagabandi et al. 2018: minibatch 512
    nn_fit_steps: int = hp(1000, lo=1)  # Adam steps per refit (every n episodes, on all real data); ours
    # Algorithm 2 reads "a random minibatch of m transitions I l times from R_f and I times from R": each minibatch
    # purely imagined or purely real (default), so batch norm's running statistics are ~l/(l+1) from imagined
    # data. True (ours): the same sampled rows re-partitioned (mix_minibatches) so every minibatch holds
    # the step's real:imagined proportion (1:l); same number of updates, same rows in total.
    mix_minibatches: bool = False

    def __post_init__(self):
        validate(self)
        if self.ilqg_fraction > 0 and self.model == "nn":
            raise ConfigError("MBNAFConfig.ilqg_fraction > 0 needs model 'true' or 'tvlg': the thesis plans with the true "
                              "dynamics (3.3.2) or the fitted TVLG (3.2.3), not with the NN model")
        if self.ilqg_replan_every is not None and self.model != "true":
            raise ConfigError(f"MBNAFConfig.ilqg_replan_every (MPC) needs model 'true', got {self.model!r}")
        if self.ilqg_replan_every is not None and self.ilqg_replan_every > self.mpc_horizon:
            raise ConfigError(f"MBNAFConfig.ilqg_replan_every = {self.ilqg_replan_every} exceeds mpc_horizon = {self.mpc_horizon}")
        if 0 < self.tvlg.pool_episodes < self.refit_episodes:
            raise ConfigError(f"TVLGConfig.pool_episodes = {self.tvlg.pool_episodes} is below the refit window's "
                              f"n = {self.refit_episodes}: a pooled fit takes at least the window (0: the window alone)")


def history_length(cfg: MBNAFConfig) -> int:
    """How many of the last real episodes the loop keeps (``H``): the GMM prior's and the pooled fit's (0: none)."""
    if cfg.model != "tvlg":
        return 0
    return max(cfg.tvlg.prior_episodes if cfg.tvlg.prior != "none" else 0, cfg.tvlg.pool_episodes)


def tvlg_fit_data(window: list, history: list, cfg: TVLGConfig) -> tuple[list, list]:
    """``(the episodes the TVLG is fitted to, the episodes its GMM prior is fitted to)``: the refit window, or with
    ``pool_episodes`` the last that many real episodes (the window among them); the prior's last ``prior_episodes``."""
    return (history[-cfg.pool_episodes:] if cfg.pool_episodes else window), history[-cfg.prior_episodes:]


# 3.3.2: "the hyper-parameters were fixed (batch normalization is on, learning rate is 1e-3, and exploration
# size is 0.3)"; lr 1e-3 and noise_sigma 0.3 are NAFConfig's defaults already.
MB_NAF_OVERRIDES: dict[str, Any] = {"batch_norm": True}

# The thesis's labels (Fig. 3.4, Table 3.3) as MBNAFConfig overrides; the model is chosen separately.
MB_METHODS: dict[str, dict] = {
    "naf_mb": {"rollout_length": 0},  # Table 3.3 "-": NAF alone, with the model-based hyperparameters
    "ilqg_0.5": {"rollout_length": 0, "ilqg_fraction": 0.5},  # Fig. 3.4a "iLQG-0.5", Table 3.3 "0.5"
    "imr": {},  # "ImR"
    "imr_ilqg_0.5": {"ilqg_fraction": 0.5},  # Fig. 3.4a "ImR,iLQG-0.5", Table 3.3 "ImR,0.5"
    "imr_ilqg_1": {"ilqg_fraction": 1.0},  # Table 3.3 "ImR,1"
}
TASK_PRESETS: dict[str, dict] = {
    "gripper": {"rollout_length": 5, "imagination_off_episode": 130},  # Fig. 3.4: l = 5 on the gripper; 3.3.3: off after 130
    "cheetah": {"rollout_length": 5},  # Table 3.3: "l = 5 for cheetah"
}


def mb_config(method: str, task: str, **overrides) -> MBNAFConfig:
    """MBNAFConfig of a thesis label (:data:`MB_METHODS`) on ``task`` (:data:`TASK_PRESETS`) plus overrides."""
    if method not in MB_METHODS:
        raise ConfigError(f"unknown model-based NAF method {method!r}; known: {list(MB_METHODS)}")
    return replace(MBNAFConfig(), {**TASK_PRESETS.get(task, {}), **MB_METHODS[method], **overrides})


def mb_agent_config(**overrides) -> hparams.NAFConfig:
    """NAF's config for the model-based runs (3.3.2), plus overrides."""
    return hparams.naf_config("naf", **{**MB_NAF_OVERRIDES, **overrides})


# ----------------------------------------------------------------------------------------------
# Compiled calls
# ----------------------------------------------------------------------------------------------


class MBCarry(NamedTuple):
    """Device state of the loop (the two buffers travel separately into the update call)."""

    agent: Any
    replay: Any  # R
    fict: Any  # R_f
    key: jax.Array
    healthy: jax.Array
    msum: dict
    mcount: dict


class StepFns(NamedTuple):
    store: Callable  # (replay, transition) -> replay            (donated)
    add_batch: Callable  # (replay, items, mask) -> replay        (donated)
    update: Callable  # (carry, n_real, n_fict) -> (carry, healthy)
    start: Callable  # carry -> carry (the agent's episode_start)
    act: Callable  # (carry, obs, random) -> (carry, action)
    greedy: Callable  # (agent state, obs [batch]) -> mu


def real_rows_per_minibatch(n_real: int, n_fict: int, m: int) -> np.ndarray:
    """Real rows in each of the ``n_real + n_fict`` mixed minibatches of ``m`` rows (``mix_minibatches``).

    The ``R = n_real m`` real rows spread as evenly as whole rows allow: minibatch ``k`` holds
    ``floor((k + 1) R / N) - floor(k R / N)`` of them (``N = n_real + n_fict``), so each holds ``floor(R / N)`` or
    one more, in total ``R``; the rest of its ``m`` rows are imagined. I = 5, l = 10, m = 64: 55 minibatches, 10
    with 5 real rows and 45 with 6 (320 real, 3,200 imagined, as the 5 real and 50 imagined minibatches had).
    """
    n, r = n_real + n_fict, n_real * m
    k = np.arange(n + 1)
    return np.diff(k * r // n)


def mix_minibatches(fict_batches: dict, real_batches: dict) -> dict:
    """Re-partition stacked minibatches ``[n_fict, m, ...]`` (imagined) and ``[n_real, m, ...]`` (real) into
    ``n_fict + n_real`` mixed minibatches of ``m`` rows, each with :func:`real_rows_per_minibatch`'s real rows
    (imagined rows first, then real). The rows are the same ones: drawn uniformly with replacement
    (``replay_sample``), a re-partition is a sample of the mixed minibatches with the same distribution."""
    n_fict, m = jax.tree_util.tree_leaves(fict_batches)[0].shape[:2]
    n_real = jax.tree_util.tree_leaves(real_batches)[0].shape[0]
    per = real_rows_per_minibatch(n_real, n_fict, m)
    r0, f0 = np.concatenate([[0], np.cumsum(per)]), np.concatenate([[0], np.cumsum(m - per)])
    f_total = n_fict * m  # flat rows: imagined [0, f_total), real [f_total, f_total + n_real m)
    idx = np.stack([np.concatenate([np.arange(f0[k], f0[k + 1]), f_total + np.arange(r0[k], r0[k + 1])])
                    for k in range(n_fict + n_real)])
    flat = jax.tree_util.tree_map(lambda f, r: jnp.concatenate([f.reshape((-1, *f.shape[2:])),
                                                                r.reshape((-1, *r.shape[2:]))]), fict_batches, real_batches)
    return jax.tree_util.tree_map(lambda x: x[idx], flat)


@functools.lru_cache(maxsize=8)
def make_mb_step_fns(agent, act_dim: int, metric_names: tuple[str, ...], mix: bool = False) -> StepFns:
    """The loop's compiled calls (cached per agent, so a second run in the same process reuses them).

    ``update`` samples ``n_fict`` minibatches from ``R_f`` and ``n_real`` from ``R`` with
    ``agent.sample`` and runs ``agent.update`` over all of them in one ``lax.scan`` (fictional first;
    ``mix``: the same rows re-partitioned into mixed minibatches, :func:`mix_minibatches`).
    As in ``common.loop``, the buffers are separate read-only arguments and the rest of the carry is
    donated; insertion is its own donated call.
    """

    def update(carry: MBCarry, replay, fict, n_real: int, n_fict: int):
        key, kf, kr = jax.random.split(carry.key, 3)
        parts = []
        if n_fict:
            parts.append(jax.vmap(lambda k: agent.sample(fict, k))(jax.random.split(kf, n_fict)))
        if n_real:
            parts.append(jax.vmap(lambda k: agent.sample(replay, k))(jax.random.split(kr, n_real)))
        if len(parts) == 1:
            batches = parts[0]
        elif mix:
            batches = mix_minibatches(*parts)
        else:
            batches = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b]), *parts)
        out = scan_batches(agent, metric_names, carry._replace(key=key), batches)
        return out, out.healthy

    def act(carry: MBCarry, obs, random: bool):
        return explore_action(agent, carry, obs, random, act_dim)

    store_j = jax.jit(replay_add, donate_argnums=0)
    batch_j = jax.jit(replay_add_batch, donate_argnums=0)
    upd_j = jax.jit(update, static_argnames=("n_real", "n_fict"), donate_argnums=0)
    act_j = jax.jit(act, static_argnames=("random",), donate_argnums=0)
    start_j = jax.jit(lambda c: c._replace(agent=agent.episode_start(c.agent)), donate_argnums=0)

    def strip(fn):  # call ``fn`` on the carry without its buffers, put them back afterwards
        def call(carry, *args, **kw):
            out = fn(carry._replace(replay=None, fict=None), *args, **kw)
            c, rest = (out, ()) if isinstance(out, MBCarry) else (out[0], out[1:])
            c = c._replace(replay=carry.replay, fict=carry.fict)
            return (c, *rest) if rest else c
        return call

    def update_call(carry, n_real, n_fict):
        if n_real == 0 and n_fict == 0:
            return carry, carry.healthy
        c, healthy = upd_j(carry._replace(replay=None, fict=None), carry.replay, carry.fict, n_real=n_real, n_fict=n_fict)
        return c._replace(replay=carry.replay, fict=carry.fict), healthy

    return StepFns(store_j, batch_j, update_call, strip(start_j), strip(act_j),
                   jax.jit(lambda st, obs: agent.act(st, obs, False)[1]))


def _inverse_action_map(space: gym.spaces.Box) -> Callable[[np.ndarray], np.ndarray]:
    """Task units -> the agent's [-1, 1] (inverse of ``common.loop.action_map``), clipped to the box."""
    lo, hi = np.asarray(space.low, np.float64), np.asarray(space.high, np.float64)
    return lambda a: np.clip(2.0 * (np.asarray(a, np.float64) - lo) / (hi - lo) - 1.0, -1.0, 1.0).astype(np.float32)


def _batch_policy(greedy, agent_state, obs: np.ndarray) -> np.ndarray:
    return np.asarray(greedy(agent_state, obs))


# ----------------------------------------------------------------------------------------------
# The loop
# ----------------------------------------------------------------------------------------------


@runs.exclusive
def run_mb_naf(agent: NAF, make_env: Callable[[int], gym.Env], cfg: MBNAFConfig, loop: LoopConfig,
               run_dir: str | Path, seed: int, record: Mapping[str, Any], metric_names: tuple[str, ...] = METRIC_NAMES,
               resume: bool = False, obs_fn: Callable[[Any], np.ndarray] = flat_obs, name: str = "",
               meta: dict | None = None) -> dict:
    """Train ``agent`` (NAF's ``init/act/sample/update``) with Algorithm 2 on ``make_env(seed)`` into
    ``run_dir``; returns the last metrics row. ``make_env`` must give a ``common.tasks`` MujocoTask; it is
    called for the training, evaluation and model environments (seeds ``seed``, ``seed + 1_000_003``,
    ``seed + 2_000_003``). ``record`` goes to config.json with ``mb``, ``loop`` and ``seed``."""
    life = Lifecycle.open(run_dir, {**record, "mb": asdict(cfg), "loop": asdict(loop), "seed": seed},
                          [*BASE_COLUMNS, *metric_names, *MB_COLUMNS], resume=resume, total=loop.total_steps,
                          meta=meta, name=name, progress_every_s=loop.progress_every_s)
    if life.finished is not None:
        return life.finished
    env, eval_env, model_env = make_env(seed), make_env(seed + 1_000_003), make_env(seed + 2_000_003)
    if not isinstance(env.action_space, gym.spaces.Box):
        raise ConfigError(f"the loop needs a Box action space, the task has {env.action_space}")
    oracle = TaskOracle(model_env)
    to_env, from_env = action_map(env.action_space), _inverse_action_map(env.action_space)
    obs, _ = env.reset(seed=seed)
    obs_dim, act_dim = int(np.prod(obs_fn(obs).shape)), int(np.prod(env.action_space.shape))
    m = cfg.imagination_states or agent.cfg.batch_size
    length = cfg.rollout_length
    n_upd = agent.cfg.updates_per_step * loop.update_every
    sigma, theta = agent.cfg.noise_sigma, agent.cfg.noise_theta
    fns = make_mb_step_fns(agent, act_dim, tuple(metric_names), cfg.mix_minibatches)
    spec = transition_spec(obs_dim, act_dim)
    carry = MBCarry(agent.init(jax.random.PRNGKey(seed)), replay_init(spec, loop.replay_capacity),
                    replay_init(spec, (cfg.fictional_capacity or loop.replay_capacity) if length > 0 else 1),
                    jax.random.PRNGKey(seed + 1), jnp.array(True), metric_zeros(metric_names), metric_zeros(metric_names))
    nn = nn_state = rmodel = nn_fit = nn_predict = None
    if cfg.model == "nn":
        nn = NNDynamics(oracle.dim, act_dim, cfg.nn_hidden, cfg.nn_lr, cfg.nn_batch)
        nn_state = nn.init(jax.random.PRNGKey(seed + 3))
        f32 = jnp.float32
        rmodel = replay_init({"x": ((oracle.dim,), f32), "a": ((act_dim,), f32), "x_next": ((oracle.dim,), f32)},
                             loop.replay_capacity)
        nn_fit = jax.jit(nn.fit, static_argnames=("steps",))
        nn_predict = jax.jit(nn.predict)
    explorer = None
    if cfg.model == "true" and cfg.ilqg_fraction > 0:
        explorer = ILQGExplorer(L.task_dynamics(model_env, cfg.fd), cfg.ilqg, cfg.ilqg_c, sigma, cfg.ilqg_replan_every)
    rng = np.random.default_rng(seed + 2)

    host = {"env_steps": 0, "episodes": 0, "pending_returns": [], "wall_time": 0.0, "next_eval": loop.eval_every,
            "next_ckpt": loop.checkpoint_every, "eval_index": 0, "fict_size": 0, "real_updates": 0,
            "fictional_updates": 0, "ilqg_episodes": 0, "model_error": None, "nn_fitted": False}
    mb = {"B": [], "B_old": [], "H": [], "tvlg": None, "kl": None}  # H: the TVLG prior's last real episodes
    ckpt = life.restore()
    if ckpt is not None:
        carry, nn_state, rmodel = _restore(carry, nn_state, rmodel, ckpt)
        mb = _restore_mb(ckpt)
        host = ckpt.host
        rng.bit_generator.state = ckpt.info["mb_rng"]
        env.reset(seed=seed)
        env.unwrapped.np_random.bit_generator.state = ckpt.info["env_rng"]
        obs, _ = env.reset()
    life.start_clock(host["wall_time"], host["env_steps"])
    greedy_env = lambda o: to_env(np.asarray(fns.greedy(carry.agent, obs_fn(o))))  # noqa: E731  (reads carry at call time)

    def model_now():
        if cfg.model == "true":
            return TrueModel()
        if cfg.model == "tvlg":
            return mb["tvlg"]
        if not host["nn_fitted"]:
            return None
        return NNModel(lambda x, a: np.asarray(nn_predict(nn_state.params, nn_state.norm, x, a), np.float64))

    def imagination_on() -> bool:
        off = cfg.imagination_off_episode
        return length > 0 and (off is None or host["episodes"] < off)

    def begin_episode():
        """Reset the agent's noise; pick mu or the iLQG controller (Algorithm 2, probabilities p, 1 - p)."""
        nonlocal carry
        carry = fns.start(carry)
        ctrl = None
        if cfg.ilqg_fraction > 0 and rng.random() < cfg.ilqg_fraction:
            s0 = env.get_state()
            if explorer is not None:
                steps = cfg.mpc_horizon if cfg.ilqg_replan_every is not None else env.horizon
                explorer.start(s0, policy_plan(explorer.system, s0, greedy_env, oracle.observe, steps))
                ctrl = ("true", explorer)
            elif mb["kl"] is not None:
                ctrl = ("tvlg", mb["kl"])
        if ctrl is not None:
            host["ilqg_episodes"] += 1
        return ctrl, Episode([env.get_state()], [])

    def next_action(ctrl, t_ep: int, obs_now):
        nonlocal carry
        if ctrl is None:
            carry, a = fns.act(carry, obs_fn(obs_now), random=host["env_steps"] < loop.random_steps)
            return np.asarray(a)
        kind, c = ctrl
        s = env.get_state()
        if kind == "true":
            a_env = c.action(t_ep, s, rng)
        else:
            a_env = np.clip(L.controller_sample(c, t_ep, oracle.coords(s), rng), oracle.low, oracle.high)
        return from_env(a_env)

    def check(healthy, a):
        if not bool(healthy) or not np.all(np.isfinite(a)):
            life.diverged(f"non-finite values at env step {host['env_steps']} "
                          f"({'agent state' if not bool(healthy) else 'action'}). The last good checkpoint in "
                          f"{life.ckpt_dir} is kept.")

    def save():
        c = jax.device_get(carry._replace(replay=None, fict=None))
        arrays = {**runs.flatten_tree(c.agent, "agent/"),
                  **{f"replay/{k}": v for k, v in replay_to_host(carry.replay).items()},
                  **{f"fict/{k}": v for k, v in replay_to_host(carry.fict).items()},
                  "loop/key": np.asarray(c.key), "loop/healthy": np.asarray(c.healthy),
                  **runs.flatten_tree(c.msum, "loop/msum/"), **runs.flatten_tree(c.mcount, "loop/mcount/"),
                  **_windows_to_arrays(mb)}
        if nn_state is not None:
            arrays.update(runs.flatten_tree(jax.device_get(nn_state), "nn/"))
            arrays.update({f"rmodel/{k}": v for k, v in replay_to_host(rmodel).items()})
        life.save(host["env_steps"], arrays, host, {"env_rng": env.unwrapped.np_random.bit_generator.state,
                                                    "mb_rng": rng.bit_generator.state,
                                                    "windows": {w: len(mb[w]) for w in WINDOWS}}, finite=c.agent)

    def end_window():
        """Every n episodes (Algorithm 2 "if B_f is full"): refit the model, the KL step, B_old <- B."""
        nonlocal nn_state
        window = mb["B"]
        if cfg.model == "tvlg":
            if mb["tvlg"] is not None:
                host["model_error"] = one_step_error(mb["tvlg"].predict, oracle, window)
            episodes, history = tvlg_fit_data(window, mb["H"], cfg.tvlg)
            mb["tvlg"] = TVLGModel.fit(oracle, episodes, cfg.tvlg, history, np.random.default_rng([seed, host["episodes"]]))
            if cfg.ilqg_fraction > 0:
                try:
                    mb["kl"] = tvlg_kl_controller(oracle, mb["tvlg"], window, cfg.kl_eps_per_step, cfg.kl,
                                                  cfg.fd.reward_eps, cfg.tvlg.ridge).controller
                except np.linalg.LinAlgError:
                    mb["kl"] = None  # no valid controller this window: its episodes run mu
        elif cfg.model == "nn":
            if host["nn_fitted"]:
                host["model_error"] = one_step_error(
                    lambda x, a, t: np.asarray(nn_predict(nn_state.params, nn_state.norm, x, a), np.float64), oracle, window)
            nn_state, _ = nn_fit(nn_state, rmodel, steps=cfg.nn_fit_steps)
            host["nn_fitted"] = True
        mb["B_old"], mb["B"] = window, []

    ep_return = 0.0
    ctrl, ep = begin_episode()
    a = next_action(ctrl, 0, obs)
    while host["env_steps"] < loop.total_steps:
        a_env = to_env(a)
        prev_state = ep.states[-1]
        next_obs, r, term, trunc, _ = env.step(a_env)
        host["env_steps"] += 1
        t = host["env_steps"]
        ep_return += float(r)
        ep.states.append(env.get_state())
        ep.actions.append(np.asarray(a_env, np.float64))
        tr = {"obs": obs_fn(obs), "action": np.asarray(a, np.float32), "reward": np.float32(r),
              "next_obs": obs_fn(next_obs), "terminated": np.float32(term), "truncated": np.float32(trunc)}
        carry = carry._replace(replay=fns.store(carry.replay, tr))
        if rmodel is not None:
            rmodel = fns.store(rmodel, {"x": oracle.coords(prev_state), "a": np.asarray(a_env, np.float64),
                                        "x_next": oracle.coords(ep.states[-1])})
        imag = imagination_on()
        model = model_now() if imag else None
        if imag and model is not None and mb["B_old"] and t % m == 0:  # Algorithm 2: mod(episode T + t, m) = 0
            starts, t_start = sample_starts(mb["B_old"], m, rng)
            policy = functools.partial(_batch_policy, fns.greedy, carry.agent)
            out = imagine(model, oracle, policy, starts, t_start, length,
                          cfg.imagination_noise, sigma, theta, rng, to_env, obs_fn)
            carry = carry._replace(fict=fns.add_batch(carry.fict, out.transitions, out.mask))
            host["fict_size"] = min(host["fict_size"] + int(out.mask.sum()), cfg.fictional_capacity or loop.replay_capacity)
        n_real = n_upd if (t >= loop.learning_starts and t % loop.update_every == 0) else 0
        n_fict = n_upd * length if (n_real and imag and host["fict_size"] > 0) else 0
        carry, healthy = fns.update(carry, n_real, n_fict)
        healthy = bool(jax.device_get(healthy))  # before the next (donating) call
        host["real_updates"] += n_real
        host["fictional_updates"] += n_fict
        done = term or trunc
        if done:
            check(healthy, np.zeros(1))
            host["episodes"] += 1
            host["pending_returns"].append(ep_return)
            ep_return = 0.0
            mb["B"].append(Episode(np.stack(ep.states), np.stack(ep.actions)))
            if history_length(cfg):
                mb["H"] = [*mb["H"], mb["B"][-1]][-history_length(cfg):]
            if len(mb["B"]) >= cfg.refit_episodes:
                end_window()
        else:
            obs = next_obs
            a = next_action(ctrl, len(ep.actions), obs)
            check(healthy, a)
        if t >= host["next_eval"] or t == loop.total_steps:
            carry = log_row(carry, life, host, fns.greedy, eval_env, to_env, obs_fn, loop, seed, metric_names,
                            {"fictional_size": host["fict_size"], "real_updates": host["real_updates"],
                             "fictional_updates": host["fictional_updates"], "imagination_on": int(imagination_on()),
                             "ilqg_episodes": host["ilqg_episodes"], "model_error": host["model_error"]},
                            say=f", R_f {host['fict_size']}")
        if done:
            if checkpoint_due(host, t, loop.checkpoint_every):
                save()
            if t < loop.total_steps:
                obs, _ = env.reset()
                ctrl, ep = begin_episode()
                a = next_action(ctrl, 0, obs)
        life.progress(t)
    if not life.saved_at(host["env_steps"]):
        save()
    return life.finish()


def run_mb(task: str, seed: int, method: str, model: str, agent_overrides: Mapping[str, Any],
           mb_overrides: Mapping[str, Any], loop_cfg: LoopConfig, run_dir: str | Path, resume: bool,
           record: Mapping[str, Any], meta: dict | None = None, task_kwargs: Mapping[str, Any] | None = None) -> dict:
    """One Algorithm 2 run of ``task`` (a chapter-3 task; ``task_kwargs`` its options, e.g. the gripper's
    ``object_range`` for 3.3.3's single-target variant) with the thesis label ``method`` (:data:`MB_METHODS`)
    and ``model``; the agent is :func:`mb_agent_config` plus ``agent_overrides``."""
    return run_mb_cfg(task, seed, method, mb_config(method, task, model=model, **mb_overrides),
                      mb_agent_config(**agent_overrides), loop_cfg, run_dir, resume, record, meta, task_kwargs)


def run_mb_cfg(task: str, seed: int, method: str, cfg: MBNAFConfig, agent_cfg: hparams.NAFConfig, loop_cfg: LoopConfig,
               run_dir: str | Path, resume: bool, record: Mapping[str, Any], meta: dict | None = None,
               task_kwargs: Mapping[str, Any] | None = None) -> dict:
    """:func:`run_mb` with the resolved configs (``method``: the thesis label its record keeps, ``cfg.model`` the model)."""
    model = cfg.model
    kw = dict(task_kwargs or {})
    probe = tasks.make(task, seed=seed, **kw)
    obs_dim, act_dim = flat_obs(probe.reset(seed=seed)[0]).shape[0], probe.action_space.shape[0]
    probe.close()
    rec = {**record, "task": task, "task_kwargs": kw, "method": f"{method}_{model}", "agent": agent_cfg}
    agent = NAF(agent_cfg, obs_dim, act_dim)  # its metric_names: METRIC_NAMES, plus the BN diagnostics if asked for
    return run_mb_naf(agent, lambda s: tasks.make(task, seed=s, **kw), cfg, loop_cfg, run_dir, seed, rec,
                      metric_names=agent.metric_names, resume=resume, name=f"{task}/{method}_{model}/seed{seed}",
                      meta=meta)


# ----------------------------------------------------------------------------------------------
# Logging and checkpoints
# ----------------------------------------------------------------------------------------------


def _windows_to_arrays(mb: dict) -> dict:
    out = {}
    for w in WINDOWS:
        for i, e in enumerate(mb[w]):
            out[f"mb/{w}/{i:04d}/states"] = np.asarray(e.states)
            out[f"mb/{w}/{i:04d}/actions"] = np.asarray(e.actions)
    if mb["tvlg"] is not None:
        out.update({f"mb/tvlg/{k}": np.asarray(v) for k, v in mb["tvlg"].dyn._asdict().items()})
    if mb["kl"] is not None:
        out.update({f"mb/kl/{k}": np.asarray(v) for k, v in mb["kl"]._asdict().items()})
    return out


def _restore(template: MBCarry, nn_state, rmodel, ckpt: Checkpoint):
    carry = MBCarry(ckpt.tree("agent/", template.agent), replay_from_host(template.replay, ckpt.sub("replay/")),
                    replay_from_host(template.fict, ckpt.sub("fict/")), ckpt.array("loop/key"),
                    ckpt.array("loop/healthy"),
                    {k: jnp.asarray(v) for k, v in ckpt.sub("loop/msum/").items()},
                    {k: jnp.asarray(v) for k, v in ckpt.sub("loop/mcount/").items()})
    if nn_state is not None:
        nn_state = ckpt.tree("nn/", nn_state)
        rmodel = replay_from_host(rmodel, ckpt.sub("rmodel/"))
    return carry, nn_state, rmodel


def _restore_mb(ckpt: Checkpoint) -> dict:
    arrays, windows = ckpt.arrays, ckpt.info["windows"]
    mb = {w: [Episode(arrays[f"mb/{w}/{i:04d}/states"], arrays[f"mb/{w}/{i:04d}/actions"])
              for i in range(windows.get(w, 0))] for w in WINDOWS}
    tv = ckpt.sub("mb/tvlg/")
    mb["tvlg"] = TVLGModel(L.LinearDynamics(**tv)) if tv else None
    kl = ckpt.sub("mb/kl/")
    mb["kl"] = L.Controller(**kl) if kl else None
    return mb
