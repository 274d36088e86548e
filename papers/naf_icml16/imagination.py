"""Model-based acceleration of NAF (thesis 3.2, Algorithm 2): dynamics models, imagination rollouts and
iLQG-guided exploration. The training loop that wires them together is :mod:`papers.naf_icml16.mb_loop`.

Models (``MODELS``), all predicting one *environment* step:

* ``"true"`` (3.3.2, "best-case ... with true models"): the task's own simulator. A step is
  ``set_state`` + the task's step hook on a separate copy of the environment, so it equals ``env.step``
  bitwise from the same state (``verify/test_naf_imagination.py`` checks it).
* ``"tvlg"`` (3.2.3): time-varying linear-Gaussian dynamics ``N(F_t [s_t; a_t] + f_t, N_t)`` refitted
  every ``n`` episodes on the last ``nT`` transitions (``common.tvlg.fit_tvlg``); an imagined step from
  a state stored with time index ``t`` uses ``F_t, f_t`` (its mean: we do not add the ``N_t`` noise),
  and a rollout stops at the horizon ``T`` (the model has no step beyond ``T - 1``).
* ``"nn"`` (Fig. 3.4b "-NN": "fits a neural network to global dynamics"): an MLP fitted on all real
  transitions. The thesis gives no architecture; ours is :class:`NNDynamics` (2x200 ReLU as the chapter's
  other networks, 3.3; normalized inputs and normalized state differences as targets, MSE, Adam 1e-3,
  minibatch 512: the recipe of Nagabandi et al. 2018, "Neural network dynamics for model-based deep RL
  with model-free fine-tuning", whose own net was 2x500).

Coordinates. The fitted models work in the simulator's physical coordinates ``x = (qpos, qvel, act)``
(the thesis's "state of the system, defined in terms of joint angles and root link positions", 3.3),
not in the observation features (cos/sin, Cartesian points) the Q-network sees: a predicted ``x`` is
written into a copy of the start state (whose mocap targets, userdata and the like stay, as they are
constant in an episode), and both the observation and the reward are then the task's own at that
state. Only models whose ``qpos`` is a vector space (hinge and slide joints: every chapter-3 task but
ant) are supported (:class:`TaskOracle`).

Rewards of imagined steps. The chapter-3 tasks compute their reward inside the step, after the physics,
from the simulator data (``MujocoTask._reward(action, before)`` with ``before = _before_step()``); there
is no public reward function of ``(s, a, s')``. For ``true`` the reward is the simulator's, exactly as in
``env.step``. For ``tvlg`` and ``nn`` it is evaluated by setting the simulator to the start state (for
``_before_step``, e.g. the cheetah's previous position) and then to the model's predicted next state and
calling the task's ``_reward`` hook there (:meth:`TaskOracle.reward`); on a true transition this equals
the step's reward (checked in the tests). This uses the private hooks ``_raw_step``, ``_before_step``,
``_reward`` and ``_observe`` of ``common.tasks.base.MujocoTask``; a public ``reward(state, action,
next_state)`` on ``TrueDynamics`` would replace them.

Imagination rollout (Algorithm 2): from ``m`` states sampled from ``B_old``, ``l`` steps of
``mu(s) + N'`` under the model, where ``N'`` is an Ornstein-Uhlenbeck process (the kind of the real
rollouts' noise, 3.1.1; the thesis does not specify ``N'``) restarted at 0 for each rollout. A rollout
also stops at a terminal state. Every generated transition goes to the fictional buffer ``R_f``.

iLQG exploration (3.2.1, 2.2.1): with the true model, :class:`ILQGExplorer` runs iLQG (``common.ilqg``,
warm-started from the current policy's rollout under the true dynamics) from the episode's start state,
or every ``k`` steps from the current state (MPC, 3.3.2's "iLQG with replanning"), and acts with the
maximum-entropy linear-Gaussian controller of Eq. 2.10; with TVLG, :func:`tvlg_kl_controller` takes one
KL-constrained step (Levine & Abbeel 2014) on the fitted model from a linear-Gaussian fit of the window's
actions (Algorithm 2's ``iLQG_OneStep(B_f, M)``). Both need second-order reward expansions, which here are
central finite differences of the task's reward, the dominant cost (see :mod:`mb_loop`'s docstring).

Everything here except :class:`NNDynamics` is float64 numpy at the environment boundary.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from common import ilqg as L
from common.nets import mlp_apply, mlp_init
from common.replay import Replay, replay_sample
from common.tasks.base import MujocoTask, state_slice
from common.tvlg import TVLGConfig, fit_prior, fit_tvlg

MODELS = ("true", "tvlg", "nn")


# ----------------------------------------------------------------------------------------------
# Simulator access
# ----------------------------------------------------------------------------------------------


class TaskOracle:
    """Simulator-state access for model-based NAF on a ``common.tasks`` MujocoTask (module docstring).

    Give it an environment instance of its own (it sets that instance's state freely and never restores
    it): :mod:`mb_loop` builds one beside the training and evaluation environments.
    """

    def __init__(self, env: Any):
        if not isinstance(env, MujocoTask):
            raise TypeError(f"model-based NAF needs a common.tasks MujocoTask (simulator-state access), got {type(env).__name__}")
        m = env.model
        if m.nq != m.nv:
            raise NotImplementedError(f"{type(env).__name__}: qpos ({m.nq}) is not a vector space of size nv ({m.nv}) "
                                      "(free or ball joints); the fitted models need hinge/slide-only models")
        self.env = env
        self._slices = [state_slice(m, "qpos"), state_slice(m, "qvel")] + ([state_slice(m, "act")] if m.na else [])
        self._ctrl = state_slice(m, "ctrl")
        self._time = state_slice(m, "time")
        self.dim = m.nq + m.nv + m.na
        self.state_size = env.state_size
        self.low = np.asarray(env.action_space.low, np.float64)
        self.high = np.asarray(env.action_space.high, np.float64)

    def coords(self, states: np.ndarray) -> np.ndarray:
        """``x = (qpos, qvel, act)`` of full states (any leading shape)."""
        states = np.asarray(states, np.float64)
        return np.concatenate([states[..., s] for s in self._slices], axis=-1)

    def at(self, template: np.ndarray, x: np.ndarray) -> np.ndarray:
        """A copy of full state(s) ``template`` with physical coordinates ``x``."""
        out = np.array(template, np.float64, copy=True)
        i = 0
        for s in self._slices:
            n = s.stop - s.start
            out[..., s] = x[..., i:i + n]
            i += n
        return out

    def after(self, template: np.ndarray, x_next: np.ndarray, action: np.ndarray) -> np.ndarray:
        """The full state one env step after ``template`` with coordinates ``x_next``: the applied control
        (the clipped action, as ``env.step`` stores it) and the time advanced by ``dt``."""
        out = self.at(template, x_next)
        out[..., self._ctrl] = np.clip(action, self.low, self.high)
        out[..., self._time] += self.env.dt
        return out

    def observe(self, state: np.ndarray):
        self.env.set_state(state)
        return self.env._observe()

    def step(self, state: np.ndarray, action: np.ndarray) -> tuple[np.ndarray, Any, float, bool]:
        """One true env step from ``state``: ``(next state, obs, reward, terminated)`` (= ``env.step``)."""
        self.env.set_state(state)
        obs, reward, terminated, _ = self.env._raw_step(np.asarray(action, np.float64))
        return self.env.get_state(), obs, float(reward), bool(terminated)

    def reward(self, state: np.ndarray, action: np.ndarray, next_state: np.ndarray) -> tuple[float, bool, Any]:
        """The task's reward, terminal flag and observation of the step ``state --action--> next_state``
        (``next_state`` need not be the true successor: a model's prediction)."""
        env = self.env
        env.set_state(state)
        before = env._before_step()
        env.set_state(next_state)
        reward, terminated, _ = env._reward(np.asarray(action, np.float64), before)
        return float(reward), bool(terminated), env._observe()


# ----------------------------------------------------------------------------------------------
# Models: one env step of m states at once
# ----------------------------------------------------------------------------------------------


class StepResult(NamedTuple):
    next_states: np.ndarray  # (m, S) full simulator states
    obs: list  # m observations (None where not valid)
    reward: np.ndarray  # (m,)
    terminated: np.ndarray  # (m,) bool
    valid: np.ndarray  # (m,) bool: the model produced this step


def _complete(oracle: TaskOracle, states, x_next, actions, valid) -> StepResult:
    """Full next states, observations and task rewards for model-predicted coordinates ``x_next``."""
    m = len(states)
    nxt = np.array(states, np.float64, copy=True)
    obs, rew, term = [None] * m, np.zeros(m), np.zeros(m, bool)
    valid = valid & np.all(np.isfinite(x_next), axis=1)
    for i in np.flatnonzero(valid):
        nxt[i] = oracle.after(states[i], x_next[i], actions[i])
        rew[i], term[i], obs[i] = oracle.reward(states[i], actions[i], nxt[i])
    return StepResult(nxt, obs, rew, term, valid)


class TrueModel:
    """The task's simulator (3.3.2)."""

    name = "true"

    def step(self, oracle: TaskOracle, states, t, actions, active) -> StepResult:
        m = len(states)
        nxt = np.array(states, np.float64, copy=True)
        obs, rew, term = [None] * m, np.zeros(m), np.zeros(m, bool)
        for i in np.flatnonzero(active):
            nxt[i], obs[i], rew[i], term[i] = oracle.step(states[i], actions[i])
        return StepResult(nxt, obs, rew, term, np.asarray(active, bool).copy())


class TVLGModel:
    """Fitted time-varying linear-Gaussian dynamics (3.2.3), indexed by the stored time step; mean prediction."""

    name = "tvlg"

    def __init__(self, dyn: L.LinearDynamics):
        self.dyn = dyn

    @property
    def horizon(self) -> int:
        return self.dyn.F.shape[0]

    @staticmethod
    def fit(oracle: TaskOracle, episodes: Sequence[Episode], cfg: TVLGConfig, history: Sequence[Episode] = (),
            rng: np.random.Generator | None = None) -> TVLGModel:
        """``fit_tvlg`` on the episodes of the window (3.2.3: every n episodes, the last nT transitions); with
        ``cfg.prior == "gmm"``, under the GMM prior fitted (initialized by ``rng``) to the real episodes ``history``."""
        def arrays(eps, what):
            lengths = {len(e.actions) for e in eps}
            if len(lengths) != 1:
                raise ValueError(f"TVLG needs episodes of one length (fixed horizon); the {what} has lengths {sorted(lengths)}")
            return np.stack([oracle.coords(e.states) for e in eps]), np.stack([e.actions for e in eps])

        prior = None
        if cfg.prior == "gmm":
            if rng is None or not history:
                raise ValueError("TVLGConfig.prior 'gmm' needs the episodes to fit the prior to and an rng")
            prior = fit_prior(*arrays(history, "prior's history"), cfg, rng)
        return TVLGModel(fit_tvlg(*arrays(episodes, "window"), cfg, prior))

    def predict(self, x: np.ndarray, a: np.ndarray, t: np.ndarray) -> np.ndarray:
        """``F_t [x; a] + f_t`` row by row (``t`` must be < horizon)."""
        z = np.concatenate([x, a], axis=1)
        return np.einsum("mij,mj->mi", self.dyn.F[t], z) + self.dyn.f[t]

    def step(self, oracle: TaskOracle, states, t, actions, active) -> StepResult:
        valid = np.asarray(active, bool) & (t < self.horizon)
        x_next = np.full((len(states), oracle.dim), np.nan)
        if valid.any():
            x_next[valid] = self.predict(oracle.coords(states[valid]), actions[valid], t[valid])
        return _complete(oracle, states, x_next, actions, valid)


def _row(v: jax.Array) -> jax.Array:
    """A (d,) vector as a (1, d) row (explicit broadcasting: the tests raise on rank promotion)."""
    return v[None, :]


class NNState(NamedTuple):
    params: list
    opt: optax.OptState
    norm: dict  # x_mean, x_std, a_mean, a_std, d_mean, d_std (normalization of the last fit's data)
    key: jax.Array


@dataclass(frozen=True)
class NNDynamics:
    """Global MLP dynamics ``x' = x + d_mean + d_std * net((x - x_mean) / x_std, (a - a_mean) / a_std)``
    (Fig. 3.4b "-NN"; recipe of Nagabandi et al. 2018, module docstring), fitted by MSE on the
    normalized differences with Adam on minibatches of a device-resident buffer of real ``(x, a, x')``."""

    x_dim: int
    a_dim: int
    hidden: tuple[int, ...]
    lr: float
    batch_size: int

    def init(self, key: jax.Array) -> NNState:
        kp, key = jax.random.split(key)
        params = mlp_init(kp, self.x_dim + self.a_dim, self.hidden, self.x_dim, final_init=None)
        ones = lambda n: jnp.ones((n,), jnp.float32)  # noqa: E731
        zeros = lambda n: jnp.zeros((n,), jnp.float32)  # noqa: E731
        norm = {"x_mean": zeros(self.x_dim), "x_std": ones(self.x_dim), "a_mean": zeros(self.a_dim),
                "a_std": ones(self.a_dim), "d_mean": zeros(self.x_dim), "d_std": ones(self.x_dim)}
        return NNState(params, optax.adam(self.lr).init(params), norm, key)

    def _net(self, params, norm, x, a):
        z = jnp.concatenate([(x - _row(norm["x_mean"])) / _row(norm["x_std"]),
                             (a - _row(norm["a_mean"])) / _row(norm["a_std"])], axis=-1)
        return mlp_apply(params, z)

    def predict(self, params, norm, x, a) -> jax.Array:
        """Next coordinates ``x'`` for batches ``x (m, x_dim)``, ``a (m, a_dim)``."""
        x, a = jnp.asarray(x, jnp.float32), jnp.asarray(a, jnp.float32)
        return x + _row(norm["d_mean"]) + _row(norm["d_std"]) * self._net(params, norm, x, a)

    def loss(self, params, norm, batch) -> jax.Array:
        target = (batch["x_next"] - batch["x"] - _row(norm["d_mean"])) / _row(norm["d_std"])
        return jnp.mean(jnp.square(self._net(params, norm, batch["x"], batch["a"]) - target))

    @staticmethod
    def normalization(data: Replay) -> dict:
        """Means and standard deviations of the buffer's valid rows (a constant coordinate gets std 1)."""
        n = jnp.maximum(data.size, 1).astype(jnp.float32)
        valid = (jnp.arange(data.data["x"].shape[0]) < data.size).astype(jnp.float32)[:, None]

        def stats(v):
            mean = jnp.sum(v * valid, axis=0) / n
            std = jnp.sqrt(jnp.sum(jnp.square(v - _row(mean)) * valid, axis=0) / n)
            return mean, jnp.where(std > 1e-6, std, 1.0)

        xm, xs = stats(data.data["x"])
        am, as_ = stats(data.data["a"])
        dm, ds = stats(data.data["x_next"] - data.data["x"])
        return {"x_mean": xm, "x_std": xs, "a_mean": am, "a_std": as_, "d_mean": dm, "d_std": ds}

    def fit(self, state: NNState, data: Replay, steps: int) -> tuple[NNState, jax.Array]:
        """``steps`` Adam steps on minibatches of ``data`` (normalization refreshed from it first); jit with
        ``steps`` static. Returns the new state and the last minibatch loss."""
        norm = self.normalization(data)
        opt = optax.adam(self.lr)

        def one(carry, key):
            params, ost = carry
            loss, g = jax.value_and_grad(self.loss)(params, norm, replay_sample(data, key, self.batch_size))
            upd, ost = opt.update(g, ost, params)
            return (optax.apply_updates(params, upd), ost), loss

        key, sub = jax.random.split(state.key)
        (params, ost), losses = jax.lax.scan(one, (state.params, state.opt), jax.random.split(sub, steps))
        return NNState(params, ost, norm, key), losses[-1]


class NNModel:
    """A fitted :class:`NNDynamics` as a step model (host side)."""

    name = "nn"

    def __init__(self, predict: Callable[[np.ndarray, np.ndarray], np.ndarray]):
        self._predict = predict  # (x, a) -> x', batched, numpy in and out

    def step(self, oracle: TaskOracle, states, t, actions, active) -> StepResult:
        valid = np.asarray(active, bool)
        x_next = np.full((len(states), oracle.dim), np.nan)
        if valid.any():
            x_next[valid] = self._predict(oracle.coords(states[valid]), actions[valid])
        return _complete(oracle, states, x_next, actions, valid)


def one_step_error(predict: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray], oracle: TaskOracle,
                   episodes: Sequence[Episode]) -> float:
    """Relative one-step error ``sqrt(sum |x'_pred - x'|^2 / sum |x' - x|^2)`` of ``predict(x, a, t)`` on
    ``episodes`` (1 = no better than predicting no change): the ``model_error`` column."""
    x = np.concatenate([oracle.coords(e.states[:-1]) for e in episodes])
    x1 = np.concatenate([oracle.coords(e.states[1:]) for e in episodes])
    a = np.concatenate([e.actions for e in episodes])
    t = np.concatenate([np.arange(len(e.actions)) for e in episodes])
    err = np.sum(np.square(predict(x, a, t) - x1))
    return float(np.sqrt(err / max(np.sum(np.square(x1 - x)), 1e-300)))


# ----------------------------------------------------------------------------------------------
# Windows B / B_old and the imagination rollout
# ----------------------------------------------------------------------------------------------


class Episode(NamedTuple):
    """One real episode as the models see it: full simulator states and env-space actions."""

    states: np.ndarray  # (T+1, S)
    actions: np.ndarray  # (T, da) in the task's action units (what the simulator received, before clipping)


def sample_starts(window: Sequence[Episode], m: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``m`` transitions of ``window`` uniformly (with replacement): their start states and time indices
    (Algorithm 2: "Sample m (s_i, a_i, r_i, s_i+1, i) from B_old")."""
    lengths = np.array([len(e.actions) for e in window])
    flat = rng.integers(0, lengths.sum(), size=m)
    ep = np.searchsorted(np.cumsum(lengths), flat, side="right")
    t = flat - np.concatenate([[0], np.cumsum(lengths)[:-1]])[ep]
    return np.stack([window[e].states[i] for e, i in zip(ep, t, strict=True)]), t.astype(np.int64)


class Imagined(NamedTuple):
    """``m * l`` slots in step-major order (slot ``k * m + i``: step ``k`` of rollout ``i``)."""

    transitions: dict  # obs, action (agent units), reward, next_obs, terminated, truncated (float32 arrays)
    mask: np.ndarray  # (m*l,) 1.0 where a transition was generated
    states: np.ndarray  # (m*l, S) full start state of each slot's step
    next_states: np.ndarray  # (m*l, S)
    t: np.ndarray  # (m*l,) time index of each slot's step
    actions_env: np.ndarray  # (m*l, da)


def imagine(model, oracle: TaskOracle, policy: Callable[[np.ndarray], np.ndarray], starts: np.ndarray,
            t0: np.ndarray, length: int, noise: str, sigma: float, theta: float, rng: np.random.Generator,
            to_env: Callable[[np.ndarray], np.ndarray], obs_fn: Callable[[Any], np.ndarray]) -> Imagined:
    """Algorithm 2's imagination rollout: ``length`` steps of ``clip(mu(s) + N', -1, 1)`` under ``model``
    from each row of ``starts`` (time indices ``t0``). ``policy(obs (m, obs_dim)) -> mu (m, da)`` in the
    agent's [-1, 1] units; ``to_env`` maps them to the task's. ``N'`` is per-rollout noise of kind
    ``noise`` (``"ou"``: ``x <- x - theta x + sigma eps`` from ``x = 0``; ``"gaussian"``: ``sigma eps``;
    ``"none"``). A rollout ends early at a terminal state or where the model has no step (TVLG past T)."""
    m = len(starts)
    states = np.array(starts, np.float64, copy=True)
    t = np.asarray(t0, np.int64).copy()
    obs = np.stack([obs_fn(oracle.observe(s)) for s in states])
    alive = np.ones(m, bool)
    ou = np.zeros((m, oracle.low.shape[0]))
    rows = {k: [] for k in ("obs", "action", "reward", "next_obs", "terminated")}
    mask, s_in, s_out, ts, a_env_all = [], [], [], [], []
    for _ in range(length):
        mu = np.asarray(policy(obs), np.float64)
        eps = rng.standard_normal(mu.shape)
        if noise == "ou":
            ou = ou - theta * ou + sigma * eps
        elif noise == "gaussian":
            ou = sigma * eps
        elif noise != "none":
            raise ValueError(f"imagination noise {noise!r}; known: ou, gaussian, none")
        a = np.clip(mu + (ou if noise != "none" else 0.0), -1.0, 1.0)
        a_env = np.stack([to_env(ai) for ai in a]).astype(np.float64)
        res = model.step(oracle, states, t, a_env, alive)
        ok = res.valid & alive
        next_obs = np.stack([obs_fn(o) if ok[i] else obs[i] for i, o in enumerate(res.obs)])
        rows["obs"].append(obs)
        rows["action"].append(a)
        rows["reward"].append(res.reward)
        rows["next_obs"].append(next_obs)
        rows["terminated"].append(res.terminated & ok)
        mask.append(ok)
        s_in.append(states)
        s_out.append(res.next_states)
        ts.append(t.copy())
        a_env_all.append(a_env)
        alive = ok & ~res.terminated
        states = np.where(ok[:, None], res.next_states, states)
        obs, t = next_obs, t + 1
    mask = np.stack(mask)  # (l, m)
    last = mask & ~np.concatenate([mask[1:], np.zeros((1, m), bool)])  # each rollout's final generated step
    tr = {k: np.concatenate(v).reshape(length * m, *np.shape(v[0])[1:]).astype(np.float32) for k, v in rows.items()}
    tr["truncated"] = (last & ~np.stack(rows["terminated"])).reshape(-1).astype(np.float32)
    return Imagined(tr, mask.reshape(-1).astype(np.float32), np.concatenate(s_in), np.concatenate(s_out),
                    np.concatenate(ts), np.concatenate(a_env_all))


# ----------------------------------------------------------------------------------------------
# iLQG exploration (3.2.1): true dynamics (iLQG / MPC) and fitted TVLG (KL-constrained step)
# ----------------------------------------------------------------------------------------------


def scaled_max_ent(bw: L.BackwardPass, s_hat, a_hat, alpha: float, c: float | None, sigma: float) -> L.Controller:
    """Eq. 2.10's ``N(g(s), -c Q_aa^-1)``. ``c = None`` picks ``c`` so that the mean over steps of
    ``tr(cov_t) / da`` is ``sigma^2`` (ours: Eq. 2.10's ``c`` "adjusts for arbitrary scaling of the reward
    magnitudes", and this makes the controller explore as much as the policy's noise does)."""
    base = L.max_ent_controller(bw, s_hat, a_hat, 1.0 if c is None else c, alpha)
    if c is not None:
        return base
    da = base.cov.shape[-1]
    size = float(np.mean(np.trace(base.cov, axis1=1, axis2=2)) / da)
    return base._replace(cov=base.cov * (sigma ** 2 / size)) if sigma > 0 else base._replace(cov=None)


def _controller_from(system: L.System, res: L.ILQGResult, cfg: L.ILQGConfig, c, sigma) -> L.Controller:
    """The max-ent controller whose mean rollout is ``res.trajectory``: the last accepted step's backward
    pass, or (no step accepted) a backward pass at the trajectory itself with ``alpha = 0``."""
    if res.backward is not None:
        return scaled_max_ent(res.backward, res.controller.s_hat, res.controller.a_hat, res.alpha, c, sigma)
    traj = res.trajectory
    T = traj.actions.shape[0]
    try:
        bw, _ = L.regularized_backward_pass(*L.expand(system, traj), L.Regularization(cfg.mu_init), cfg)
        return scaled_max_ent(bw, traj.states[:T], traj.actions, 0.0, c, sigma)
    except L.NotNegativeDefiniteError:
        da = traj.actions.shape[1]
        ds = res.controller.K.shape[2]
        return L.Controller(traj.states[:T], traj.actions, np.zeros((T, da)), np.zeros((T, da, ds)),
                            np.repeat((sigma ** 2) * np.eye(da)[None], T, 0) if sigma > 0 else None)


class ILQGExplorer:
    """Real-rollout controller of Algorithm 2's iLQG episodes under the true dynamics.

    ``start(s0, plan)`` runs :func:`common.ilqg.ilqg` from ``s0`` with initial actions ``plan`` (env units;
    the caller passes the current policy's rollout under the true dynamics) for the whole episode
    (``replan_every = None``), or for the first ``len(plan)`` steps of an MPC episode (3.3.2): then every
    ``replan_every`` steps ``action`` replans from the current state, warm-started with the previous plan
    shifted by the executed steps (its last action repeated). Actions are samples of Eq. 2.10's controller.
    Cost: one iLQG iteration expands the task along the plan (``common.ilqg.task_dynamics``: ``mjd_transitionFD``
    and central differences of the transition reward, ``~2 n^2`` reward evaluations per time step,
    ``n = (2 or 1) (2 nv + na) + da``).
    """

    def __init__(self, system: L.System, cfg: L.ILQGConfig, c: float | None, sigma: float,
                 replan_every: int | None = None):
        self.system, self.cfg, self.c, self.sigma, self.replan_every = system, cfg, c, sigma, replan_every
        self.ctrl: L.Controller | None = None
        self.offset = 0
        self.plans = 0
        self.last: L.ILQGResult | None = None

    def _plan(self, s, plan: np.ndarray) -> None:
        self.last = L.ilqg(self.system, s, plan, self.cfg)
        self.ctrl = _controller_from(self.system, self.last, self.cfg, self.c, self.sigma)
        self.plans += 1

    def start(self, s0, plan: np.ndarray) -> None:
        self.offset = 0
        self._plan(s0, np.asarray(plan, np.float64))

    def action(self, t: int, s, rng: np.random.Generator) -> np.ndarray:
        k = self.replan_every
        if k is not None and t > self.offset and (t - self.offset) % k == 0:
            done = self.last.trajectory.actions
            n = t - self.offset
            self._plan(s, np.concatenate([done[n:], np.repeat(done[-1:], n, axis=0)]))
            self.offset = t
        j = t - self.offset
        if self.ctrl.cov is None:
            a = L.controller_action(self.ctrl, j, s, self.system.difference)
        else:
            a = L.controller_sample(self.ctrl, j, s, rng, self.system.difference)
        return np.clip(a, *self.system.action_bounds) if self.system.action_bounds is not None else a


def policy_plan(system: L.System, s0, act_env: Callable[[Any], np.ndarray], observe: Callable[[Any], Any],
                steps: int) -> np.ndarray:
    """The greedy policy's actions along its own rollout of ``steps`` steps under ``system`` from ``s0``
    (iLQG's warm start: "around the current policy's trajectory")."""
    s, out = s0, []
    for _ in range(steps):
        a = np.asarray(act_env(observe(s)), np.float64)
        if system.action_bounds is not None:
            a = np.clip(a, *system.action_bounds)
        out.append(a)
        s = system.step(s, a)
    return np.stack(out)


def fit_action_distribution(x: np.ndarray, a: np.ndarray, floor: float) -> L.Controller:
    """A linear-Gaussian controller for the window's behaviour: per step the mean state, the mean action and
    the action covariance (+ ``floor I``), no feedback (``K = 0``; ours: with n = 5 samples a regression on
    the state would interpolate the actions, GPS uses a prior for this). ``x (N, T(+1), ds)``, ``a (N, T, da)``."""
    T, da = a.shape[1], a.shape[2]
    d = a - a.mean(axis=0)
    cov = np.einsum("nti,ntj->tij", d, d) / a.shape[0] + floor * np.eye(da)
    return L.Controller(s_hat=x[:, :T].mean(axis=0), a_hat=a.mean(axis=0), k=np.zeros((T, da)),
                        K=np.zeros((T, da, x.shape[2])), cov=0.5 * (cov + np.swapaxes(cov, 1, 2)))


def model_reward_expansion(oracle: TaskOracle, model: TVLGModel, templates: np.ndarray, x_bar: np.ndarray,
                           a_bar: np.ndarray, eps: float) -> L.QuadraticReward:
    """Quadratic expansion, in absolute model coordinates ``z = [x; a]``, of the reward of one model step
    ``r_t(z) = reward(s_t(x), a, s_t+1(F_t z + f_t))`` around the window means ``(x_bar_t, a_bar_t)``
    (central finite differences, ``common.ilqg.fd_quadratize``); the Hessian is projected onto the negative
    semidefinite cone (ours: a Gauss-Newton-like safeguard for the non-concave distance rewards)."""
    T, ds = x_bar.shape[0], x_bar.shape[1]
    n = ds + a_bar.shape[1]
    R, r, c = np.empty((T, n, n)), np.empty((T, n)), np.empty(T)
    for t in range(T):
        def rew(x, a, t=t):
            nxt = model.predict(x[None], a[None], np.array([t]))[0]
            return oracle.reward(oracle.at(templates[t], x), a, oracle.after(templates[t], nxt, a))[0]

        H, g = L.fd_quadratize(rew, x_bar[t], a_bar[t], eps)
        w, V = np.linalg.eigh(0.5 * (H + H.T))
        H = (V * np.minimum(w, 0.0)) @ V.T
        zb = np.concatenate([x_bar[t], a_bar[t]])
        R[t], r[t] = H, g - H @ zb
        c[t] = rew(x_bar[t], a_bar[t]) - g @ zb + 0.5 * zb @ H @ zb
    return L.QuadraticReward(R=R, r=r, R_T=np.zeros((ds, ds)), r_T=np.zeros(ds), c=c)


def tvlg_kl_controller(oracle: TaskOracle, model: TVLGModel, window: Sequence[Episode], eps_per_step: float,
                       kl: L.KLConfig, fd_eps: float, floor: float) -> L.KLStepResult:
    """Algorithm 2's ``iLQG_OneStep(B_f, M)``: the KL-constrained update (Levine & Abbeel 2014,
    ``common.ilqg.kl_step``) under the fitted TVLG model from :func:`fit_action_distribution` of the window,
    with ``eps = eps_per_step * T``, the initial-state Gaussian of the window's start states, and the
    reward expansion of :func:`model_reward_expansion`. Raises ``numpy.linalg.LinAlgError`` if no ``eta``
    gives a valid controller."""
    x = np.stack([oracle.coords(e.states) for e in window])
    a = np.stack([e.actions for e in window])
    prev = fit_action_distribution(x, a, floor)
    T = a.shape[1]
    rew = model_reward_expansion(oracle, model, window[0].states, x[:, :T].mean(axis=0), a.mean(axis=0), fd_eps)
    d0 = x[:, 0] - x[:, 0].mean(axis=0)
    s0_cov = d0.T @ d0 / len(window) + floor * np.eye(x.shape[2])
    return L.kl_step(model.dyn, rew, prev, x[:, 0].mean(axis=0), s0_cov, eps_per_step * T, kl)
