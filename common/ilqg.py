"""LQR, iLQG and linear-Gaussian controllers (thesis 2.2.1, Eqs. 2.9-2.10; used by the NAF chapter, 3.2).

Conventions (the thesis's, footnote to Eq. 2.9): ``Q`` and ``V`` are sums of *rewards*, maximized, so a
well-posed step has a negative definite ``Q_aa``. ``x = [s; a]`` stacks a state (size ``ds``) and an
action (size ``da``), ``n = ds + da``; step ``t`` runs ``t = 0 .. T-1``, state ``s_T`` gets a terminal reward.

* Time-varying linear(-Gaussian) dynamics ``s_{t+1} = F_t x_t + f_t (+ noise N(0, N_t))``
  (:class:`LinearDynamics`; 3.2.3's ``p_t(s_{t+1}|s_t,a_t) = N(F_t[s_t;a_t] + f_t, N_t)``).
* Quadratic reward ``r_t(x) = 1/2 x^T R_t x + r_t^T x + c_t`` and terminal ``1/2 s^T R_T s + r_T^T s + c_T``
  (:class:`QuadraticReward`; ``R_t`` is the thesis's ``r_{sa,sa t}``, ``r_t`` its ``r_{sa t}``).
* Backward pass (Eq. 2.9, with the offset ``f_t`` that Eq. 2.9 leaves out):
  ``Q_t = R_t + F_t^T V_{t+1} F_t``, ``q_t = r_t + F_t^T (V_{t+1} f_t + v_{t+1})``, ``V_T = R_T``, ``v_T = r_T``;
  gains ``k_t = -Q_aa^-1 q_a``, ``K_t = -Q_aa^-1 Q_as``;
  ``V_t = Q_ss + K^T Q_aa K + K^T Q_as + Q_sa K`` and ``v_t = q_s + K^T Q_aa k + K^T q_a + Q_sa k``,
  which is Eq. 2.9's ``Q_ss - Q_sa Q_aa^-1 Q_as`` (and ``q_s - Q_sa Q_aa^-1 q_a``) when no regularization
  is added, and the exact value of the regularized controller otherwise (Tassa, Erez & Todorov 2012, Eq. 11).
* Levenberg-Marquardt regularization: the gains use ``Q_aa - mu I``; ``mu`` starts at 0 and grows
  (Tassa 2012, Sec. II-F schedule) while ``Q_aa - mu I`` is not negative definite (Cholesky of its
  negative fails) or a line search finds no improvement; it shrinks after an accepted step.
* Controllers: :class:`Controller` is ``a = a_hat_t + k_t + K_t (s_t - s_hat_t)`` (the thesis's ``g(s_t)``,
  2.2.1), optionally with a covariance, the maximum-entropy linear-Gaussian controller
  ``N(g(s_t), -c Q_aa^-1)`` (Eq. 2.10). States may live on a manifold: ``s_t - s_hat_t`` is then a
  ``difference(s, s_hat)`` callable (MuJoCo tangent coordinates, see :func:`task_dynamics`).
* iLQG (:func:`ilqg`): expand the true system around the current trajectory (linearize the dynamics,
  quadratize the reward), backward pass, forward pass on the true system with line search over
  ``alpha`` in ``{1, 1/2, 1/4, ...}`` scaling ``k_t``; a step is accepted only if the true total reward
  improves, so accepted returns increase monotonically.
* KL-constrained update (:func:`kl_step`, Levine & Abbeel 2014; Levine, Finn, Darrell & Abbeel
  2016, GPS): ``max_p E_p[sum_t r] s.t. KL(p(tau) || p_prev(tau)) <= eps`` under linear-Gaussian dynamics.
  The Lagrangian ``E_p[sum r] - eta (KL - eps)`` equals ``eta (E_p[sum r/eta + log p_prev(a_t|s_t)] + H(p))``
  up to terms free of ``p`` (the dynamics terms of the two trajectory densities cancel), so for fixed
  ``eta`` its maximizer is the maximum-entropy solution (Eq. 2.10 with ``c = 1``) for the surrogate reward
  ``r/eta + log p_prev(a|s)``, quadratic in ``x`` for a linear-Gaussian ``p_prev``. The dual variable
  ``eta`` is found by bracketing and bisecting ``log eta`` until ``KL`` (decreasing in ``eta``) is within
  ``rel_tol`` of ``eps``; ``KL`` and the expected reward are computed exactly by propagating Gaussian
  state-action marginals through the linear-Gaussian dynamics (:func:`gaussian_marginals`).
* MPC (:func:`mpc`): rerun iLQG from the current true state every ``replan_every`` steps, warm-started
  with the shifted previous plan (3.3.2: "iLQG with replanning").

Everything here is float64 numpy/scipy (this is environment-side code, outside any jit).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import mujoco
import numpy as np
import scipy.linalg

from common.config import hp, validate

# ----------------------------------------------------------------------------------------------
# Data
# ----------------------------------------------------------------------------------------------


class LinearDynamics(NamedTuple):
    """``s_{t+1} ~ N(F_t [s_t; a_t] + f_t, N_t)`` for ``t = 0 .. T-1`` (3.2.3)."""

    F: np.ndarray  # (T, ds, ds + da)
    f: np.ndarray  # (T, ds)
    N: np.ndarray | None = None  # (T, ds, ds) noise covariance; None: deterministic


class QuadraticReward(NamedTuple):
    """``r_t(x) = 1/2 x^T R_t x + r_t^T x + c_t`` with ``x = [s; a]``; terminal ``1/2 s^T R_T s + r_T^T s + c_T``."""

    R: np.ndarray  # (T, n, n) Hessian (negative semidefinite for a well-posed problem)
    r: np.ndarray  # (T, n) gradient
    R_T: np.ndarray  # (ds, ds)
    r_T: np.ndarray  # (ds,)
    c: np.ndarray | None = None  # (T,) constants (only needed for absolute expected rewards)
    c_T: float = 0.0


class BackwardPass(NamedTuple):
    """Result of :func:`backward_pass` (Eq. 2.9): gains, Q and V expansions per step, the ``mu`` used."""

    k: np.ndarray  # (T, da) open-loop gains k_t = -(Q_aa - mu I)^-1 q_a
    K: np.ndarray  # (T, da, ds) feedback gains K_t = -(Q_aa - mu I)^-1 Q_as
    Q: np.ndarray  # (T, n, n) Q_{sa,sa t} (unregularized)
    q: np.ndarray  # (T, n) Q_{sa t}
    V: np.ndarray  # (T+1, ds, ds) V_{s,s t}
    v: np.ndarray  # (T+1, ds) V_{s t}
    mu: float  # regularization subtracted from Q_aa for the gains
    dJ: np.ndarray  # (2,) expected improvement of the quadratic model: alpha dJ[0] + alpha^2 dJ[1]


class Controller(NamedTuple):
    """``a_t = a_hat_t + k_t + K_t (s_t - s_hat_t)`` (2.2.1's ``g(s_t)``), Gaussian with ``cov`` if given (Eq. 2.10)."""

    s_hat: np.ndarray  # (T, ...) nominal states (any representation that `difference` accepts)
    a_hat: np.ndarray  # (T, da) nominal actions
    k: np.ndarray  # (T, da)
    K: np.ndarray  # (T, da, ds) with ds the size of s - s_hat
    cov: np.ndarray | None = None  # (T, da, da); None: deterministic


class Trajectory(NamedTuple):
    """A rollout on a :class:`System`: ``T + 1`` states, ``T`` actions and rewards, a terminal reward."""

    states: np.ndarray  # (T+1, ...)
    actions: np.ndarray  # (T, da)
    rewards: np.ndarray  # (T,)
    terminal_reward: float

    @property
    def total(self) -> float:
        return float(np.sum(self.rewards) + self.terminal_reward)


class System(NamedTuple):
    """A nonlinear deterministic control problem given as callables (states may be MuJoCo states).

    ``linearize(s, a) -> (A, B)`` and ``quadratize(s, a) -> (H, g)`` (Hessian and gradient of
    ``reward`` w.r.t. ``[dx; da]``) are in the tangent coordinates ``dx = difference(s', s)``;
    ``terminal_*`` may be ``None`` (no terminal reward). Actions are clipped to ``action_bounds``
    before they are applied and stored (a simple stand-in for Tassa et al. 2014's box-QP).
    """

    step: Callable[[Any, np.ndarray], Any]
    reward: Callable[[Any, np.ndarray], float]
    linearize: Callable[[Any, np.ndarray], tuple[np.ndarray, np.ndarray]]
    quadratize: Callable[[Any, np.ndarray], tuple[np.ndarray, np.ndarray]]
    terminal_reward: Callable[[Any], float] | None = None
    terminal_quadratize: Callable[[Any], tuple[np.ndarray, np.ndarray]] | None = None
    difference: Callable[[Any, Any], np.ndarray] | None = None
    action_bounds: tuple[np.ndarray, np.ndarray] | None = None


# ----------------------------------------------------------------------------------------------
# Configuration
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ILQGConfig:
    """iLQG iteration, regularization and line search. The thesis gives none of these (2.2.1 cites
    Tassa et al. 2012); values marked "Tassa" are the defaults of Tassa's public ``iLQG.m``, whose default
    regType 1 (``q_uu + lambda I`` in cost form) is our ``Q_aa - mu I``."""

    iterations: int = hp(50, lo=1)  # ours: max outer iterations (Tassa's maxIter 500 is for longer problems)
    mu_init: float = hp(0.0, lo=0.0)  # ours: no regularization until Q_aa needs it (Tassa starts at 1)
    mu_min: float = hp(1e-6, lo=0.0)  # Tassa: lambdaMin 1e-6 (below it mu snaps to 0)
    mu_max: float = hp(1e10, lo=0.0, lo_open=True)  # Tassa: lambdaMax 1e10 (give up above it)
    mu_factor: float = hp(1.6, lo=1.0, lo_open=True)  # Tassa: lambdaFactor 1.6
    line_search_steps: int = hp(11, lo=1)  # alpha = 1, 1/2, ..., 2^-(n-1) (Tassa: 11 values 10^linspace(0, -3, 11))
    tol: float = hp(1e-6, lo=0.0)  # ours: stop when an accepted step improves the return by < tol * |return|

    def __post_init__(self):
        validate(self)

    @property
    def alphas(self) -> np.ndarray:
        return 0.5 ** np.arange(self.line_search_steps)


@dataclass(frozen=True)
class KLConfig:
    """Dual search over ``eta`` in :func:`kl_step` (Levine & Abbeel 2014; not pinned by the thesis)."""

    eta_init: float = hp(1.0, lo=0.0, lo_open=True)  # GPS code (cbfinn/gps): IterationData's initial eta 1.0
    eta_min: float = hp(1e-8, lo=0.0, lo_open=True)  # GPS code: TRAJ_OPT_LQR min_eta 1e-8 (gps/algorithm/traj_opt/config.py)
    eta_max: float = hp(1e16, lo=0.0, lo_open=True)  # GPS code: TRAJ_OPT_LQR max_eta 1e16
    rel_tol: float = hp(0.05, lo=0.0, hi=1.0, lo_open=True)  # ours: |KL - eps| <= rel_tol eps (GPS code accepts 0.1)
    max_iter: int = hp(100, lo=1)  # ours: bracketing + bisection steps in log eta

    def __post_init__(self):
        validate(self)
        if not self.eta_min <= self.eta_init <= self.eta_max:
            raise ValueError(f"KLConfig: need eta_min <= eta_init <= eta_max, got {self.eta_min}, {self.eta_init}, {self.eta_max}")


@dataclass(frozen=True)
class MPCConfig:
    """Receding-horizon iLQG (3.3.2 "iLQG with replanning"; the replanning interval is not given)."""

    replan_every: int = hp(1, lo=1)  # ours: replan every step (MPC as 5.1 describes it: "a new action plan is generated at each time step")
    ilqg: ILQGConfig = hp(ILQGConfig())  # iterations per replan (warm-started, so few are needed)

    def __post_init__(self):
        validate(self)


@dataclass(frozen=True)
class FiniteDiff:
    """Central finite-difference steps for :func:`make_system` (units of the tangent coordinates) and how
    :func:`task_dynamics` expands a task's reward. All ours: the thesis gives no numerical details of iLQG."""

    dynamics_eps: float = hp(1e-6, lo=0.0, lo_open=True)  # = TrueDynamics.linearize's mjd_transitionFD eps
    reward_eps: float = hp(1e-4, lo=0.0, lo_open=True)  # ours: ~ machine-eps^(1/4), the usual step for 2nd differences
    # task rewards (task_dynamics): "chain" expands the reward as a function of (s, a, s') and chains it with the
    # linearized dynamics (iLQG's first-order dynamics; make bench section 8: 2.9-7.7x cheaper on cartpole, reacher,
    # gripper, 1.7x dearer on cheetah, whose reward also reads s), "simulate" differences whole simulator steps
    task_reward: str = hp("chain", choices=("chain", "simulate"))

    def __post_init__(self):
        validate(self)


# ----------------------------------------------------------------------------------------------
# LQR backward pass (Eq. 2.9) and controllers (Eq. 2.10)
# ----------------------------------------------------------------------------------------------


class NotNegativeDefiniteError(np.linalg.LinAlgError):
    """``Q_aa - mu I`` is not negative definite at step ``t`` (the backward pass needs more ``mu``)."""

    def __init__(self, t: int, mu: float):
        super().__init__(f"Q_aa - mu I is not negative definite at t={t} (mu={mu:g})")
        self.t, self.mu = t, mu


def _sym(M: np.ndarray) -> np.ndarray:
    return 0.5 * (M + np.swapaxes(M, -1, -2))


def backward_pass(dyn: LinearDynamics, rew: QuadraticReward, mu: float = 0.0) -> BackwardPass:
    """Dynamic programming for linear dynamics and quadratic rewards (Eq. 2.9, reward maximization).

    Raises :class:`NotNegativeDefiniteError` if ``Q_aa - mu I`` is not negative definite at some step.
    """
    F, f = np.asarray(dyn.F, np.float64), np.asarray(dyn.f, np.float64)
    T, ds, n = F.shape
    da = n - ds
    V = np.empty((T + 1, ds, ds))
    v = np.empty((T + 1, ds))
    V[T], v[T] = _sym(np.asarray(rew.R_T, np.float64)), rew.r_T  # Q_{s,s T} = V_{s,s T} = r_{s,s T}
    k = np.empty((T, da))
    K = np.empty((T, da, ds))
    Q = np.empty((T, n, n))
    q = np.empty((T, n))
    dJ = np.zeros(2)
    for t in range(T - 1, -1, -1):
        Qt = _sym(rew.R[t] + F[t].T @ V[t + 1] @ F[t])
        qt = rew.r[t] + F[t].T @ (V[t + 1] @ f[t] + v[t + 1])
        Qss, Qas, Qaa = Qt[:ds, :ds], Qt[ds:, :ds], Qt[ds:, ds:]
        qs, qa = qt[:ds], qt[ds:]
        try:
            chol = scipy.linalg.cho_factor(-(Qaa - mu * np.eye(da)), lower=True)
        except np.linalg.LinAlgError:
            raise NotNegativeDefiniteError(t, mu) from None
        kt = scipy.linalg.cho_solve(chol, qa)  # = -(Q_aa - mu I)^-1 q_a
        Kt = scipy.linalg.cho_solve(chol, Qas)  # = -(Q_aa - mu I)^-1 Q_as
        V[t] = _sym(Qss + Kt.T @ Qaa @ Kt + Kt.T @ Qas + Qas.T @ Kt)
        v[t] = qs + Kt.T @ Qaa @ kt + Kt.T @ qa + Qas.T @ kt
        k[t], K[t], Q[t], q[t] = kt, Kt, Qt, qt
        dJ += (kt @ qa, 0.5 * kt @ Qaa @ kt)
    return BackwardPass(k=k, K=K, Q=Q, q=q, V=V, v=v, mu=float(mu), dJ=dJ)


class Regularization(NamedTuple):
    """Levenberg-Marquardt state: ``mu`` and its multiplicative momentum ``dmu`` (Tassa 2012, II-F)."""

    mu: float
    dmu: float = 1.0


def increase_mu(reg: Regularization, cfg: ILQGConfig) -> Regularization:
    """Tassa 2012, II-F: ``dmu <- max(dmu * f, f)``, ``mu <- max(mu * dmu, mu_min)``."""
    dmu = max(reg.dmu * cfg.mu_factor, cfg.mu_factor)
    return Regularization(max(reg.mu * dmu, cfg.mu_min), dmu)


def decrease_mu(reg: Regularization, cfg: ILQGConfig) -> Regularization:
    """Tassa 2012, II-F: ``dmu <- min(dmu / f, 1 / f)``, ``mu <- mu * dmu`` (0 below ``mu_min``)."""
    dmu = min(reg.dmu / cfg.mu_factor, 1.0 / cfg.mu_factor)
    mu = reg.mu * dmu
    return Regularization(mu if mu > cfg.mu_min else 0.0, dmu)


def regularized_backward_pass(dyn: LinearDynamics, rew: QuadraticReward, reg: Regularization,
                              cfg: ILQGConfig) -> tuple[BackwardPass, Regularization]:
    """:func:`backward_pass`, increasing ``mu`` until ``Q_aa - mu I`` is negative definite at every step.

    Raises :class:`NotNegativeDefiniteError` once ``mu`` exceeds ``cfg.mu_max``.
    """
    while True:
        try:
            return backward_pass(dyn, rew, reg.mu), reg
        except NotNegativeDefiniteError:
            reg = increase_mu(reg, cfg)
            if reg.mu > cfg.mu_max:
                raise


def feedback_controller(bw: BackwardPass, s_hat: np.ndarray, a_hat: np.ndarray, alpha: float = 1.0) -> Controller:
    """The deterministic controller ``g(s_t) = a_hat_t + alpha k_t + K_t (s_t - s_hat_t)`` (2.2.1; ``alpha`` the line-search step)."""
    return Controller(s_hat=np.asarray(s_hat), a_hat=np.asarray(a_hat, np.float64), k=alpha * bw.k, K=bw.K)


def max_ent_controller(bw: BackwardPass, s_hat: np.ndarray, a_hat: np.ndarray, c: float, alpha: float = 1.0) -> Controller:
    """Eq. 2.10: ``N(g(s_t), -c Q_aa^-1)``, with the regularized ``Q_aa - mu I`` the gains used (``mu = 0``: exact)."""
    if not c > 0:
        raise ValueError(f"max_ent_controller: c = {c!r} must be > 0")
    da = bw.k.shape[1]
    Qaa = bw.Q[:, -da:, -da:] - bw.mu * np.eye(da)
    cov = _sym(-c * np.linalg.inv(Qaa))
    return feedback_controller(bw, s_hat, a_hat, alpha)._replace(cov=cov)


def _diff(difference: Callable | None) -> Callable:
    return difference if difference is not None else (lambda s, s_hat: np.asarray(s, np.float64) - s_hat)


def controller_action(ctrl: Controller, t: int, s: Any, difference: Callable | None = None) -> np.ndarray:
    """Mean action ``a_hat_t + k_t + K_t (s - s_hat_t)`` at step ``t``."""
    return ctrl.a_hat[t] + ctrl.k[t] + ctrl.K[t] @ _diff(difference)(s, ctrl.s_hat[t])


def controller_sample(ctrl: Controller, t: int, s: Any, rng: np.random.Generator,
                      difference: Callable | None = None) -> np.ndarray:
    """A sample of the linear-Gaussian controller (Eq. 2.10) at step ``t``."""
    if ctrl.cov is None:
        raise ValueError("controller_sample: the controller is deterministic (cov is None)")
    mean = controller_action(ctrl, t, s, difference)
    return mean + np.linalg.cholesky(ctrl.cov[t]) @ rng.standard_normal(mean.shape[0])


# ----------------------------------------------------------------------------------------------
# Nonlinear systems: rollouts, finite differences, iLQG, MPC
# ----------------------------------------------------------------------------------------------


def rollout(system: System, s0: Any, policy: Callable[[int, Any], np.ndarray], horizon: int) -> Trajectory:
    """Run ``policy(t, s)`` for ``horizon`` steps on the true ``system`` from ``s0`` (actions clipped to its bounds)."""
    states, actions, rewards = [s0], [], []
    s = s0
    for t in range(horizon):
        s = _record_step(system, s, np.asarray(policy(t, s), np.float64), states, actions, rewards)
    return _trajectory(system, states, actions, rewards)


def _record_step(system: System, s: Any, a: np.ndarray, states: list, actions: list, rewards: list) -> Any:
    """One true step from ``s`` with ``a`` clipped to the bounds; appends ``s'``, ``a``, ``r(s, a)``; returns ``s'``."""
    if system.action_bounds is not None:
        a = np.clip(a, *system.action_bounds)
    rewards.append(float(system.reward(s, a)))
    s = system.step(s, a)
    states.append(s)
    actions.append(a)
    return s


def _trajectory(system: System, states: list, actions: list, rewards: list) -> Trajectory:
    """The recorded steps as a :class:`Trajectory`, with the terminal reward of the last state."""
    term = float(system.terminal_reward(states[-1])) if system.terminal_reward is not None else 0.0
    return Trajectory(np.stack([np.asarray(x, np.float64) for x in states]), np.stack(actions),
                      np.asarray(rewards), term)


def open_loop_policy(actions: np.ndarray) -> Callable[[int, Any], np.ndarray]:
    """``policy(t, s) = actions[t]``."""
    actions = np.asarray(actions, np.float64)
    return lambda t, s: actions[t]


def controller_policy(ctrl: Controller, difference: Callable | None = None) -> Callable[[int, Any], np.ndarray]:
    """``policy(t, s)`` = the mean action of ``ctrl`` (see :func:`controller_action`)."""
    return lambda t, s: controller_action(ctrl, t, s, difference)


def _fd_points(n: int, h: float) -> np.ndarray:
    """The evaluation points of :func:`_fd_assemble`'s central differences in ``R^n``: ``0``, ``+-h e_i``,
    then ``h (+-e_i +-e_j)`` for ``i < j``."""
    E = h * np.eye(n)
    pairs = [p for i in range(n) for j in range(i + 1, n) for p in (E[i] + E[j], E[i] - E[j], E[j] - E[i], -E[i] - E[j])]
    return np.concatenate([np.zeros((1, n)), E, -E, np.reshape(pairs, (-1, n))])


def _fd_assemble(values: np.ndarray, n: int, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Hessian and gradient at ``0`` from the values of a scalar function at :func:`_fd_points`."""
    f0, fp, fm, quad = values[0], values[1:n + 1], values[n + 1:2 * n + 1], values[2 * n + 1:].reshape(-1, 4)
    g = (fp - fm) / (2 * h)
    H = np.diag((fp - 2 * f0 + fm) / h**2)
    iu = np.triu_indices(n, 1)
    H[iu] = (quad[:, 0] - quad[:, 1] - quad[:, 2] + quad[:, 3]) / (4 * h * h)
    H[iu[1], iu[0]] = H[iu]
    return H, g


def _fd_quadratic(fn: Callable[[np.ndarray], float], n: int, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Hessian and gradient of scalar ``fn`` at ``0`` in ``R^n`` by central differences (step ``h``)."""
    return _fd_assemble(np.array([fn(z) for z in _fd_points(n, h)]), n, h)


def fd_linearize(step: Callable, s: Any, a: np.ndarray, eps: float, perturb: Callable | None = None,
                 difference: Callable | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(A, B)`` of ``step`` at ``(s, a)`` by central differences: ``dx' = A dx + B da`` in tangent coordinates
    (``perturb(s, dx)`` moves a state, ``difference(s1, s0)`` returns ``dx``; both default to vector arithmetic)."""
    diff = _diff(difference)
    plus = perturb if perturb is not None else (lambda s_, dx: np.asarray(s_, np.float64) + dx)
    a = np.asarray(a, np.float64)
    s1 = step(s, a)
    nx, nu = np.asarray(diff(s, s)).shape[0], a.shape[0]
    A, B = np.empty((diff(s1, s1).shape[0], nx)), np.empty((diff(s1, s1).shape[0], nu))
    for i in range(nx):
        e = np.zeros(nx)
        e[i] = eps
        A[:, i] = (diff(step(plus(s, e), a), s1) - diff(step(plus(s, -e), a), s1)) / (2 * eps)
    for i in range(nu):
        e = np.zeros(nu)
        e[i] = eps
        B[:, i] = (diff(step(s, a + e), s1) - diff(step(s, a - e), s1)) / (2 * eps)
    return A, B


def fd_quadratize(reward: Callable, s: Any, a: np.ndarray, eps: float, perturb: Callable | None = None,
                  nx: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Hessian ``H`` (n, n) and gradient ``g`` (n,) of ``reward(s (+) dx, a + da)`` w.r.t. ``[dx; da]`` at 0."""
    plus = perturb if perturb is not None else (lambda s_, dx: np.asarray(s_, np.float64) + dx)
    a = np.asarray(a, np.float64)
    nx = np.asarray(s).shape[0] if nx is None else nx
    return _fd_quadratic(lambda z: float(reward(plus(s, z[:nx]), a + z[nx:])), nx + a.shape[0], eps)


def fd_quadratize_terminal(terminal_reward: Callable, s: Any, eps: float, perturb: Callable | None = None,
                           nx: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Hessian and gradient of ``terminal_reward(s (+) dx)`` w.r.t. ``dx`` at 0."""
    plus = perturb if perturb is not None else (lambda s_, dx: np.asarray(s_, np.float64) + dx)
    nx = np.asarray(s).shape[0] if nx is None else nx
    return _fd_quadratic(lambda z: float(terminal_reward(plus(s, z))), nx, eps)


def make_system(step: Callable, reward: Callable, *, fd: FiniteDiff, terminal_reward: Callable | None = None,
                linearize: Callable | None = None, quadratize: Callable | None = None,
                terminal_quadratize: Callable | None = None, perturb: Callable | None = None,
                difference: Callable | None = None, action_bounds: tuple | None = None) -> System:
    """A :class:`System` whose missing derivatives are central finite differences with steps ``fd``.

    ``perturb(s, dx)`` / ``difference(s1, s0)`` define the tangent coordinates (default: vector space).
    """
    if difference is not None:
        nx_of = lambda s: np.asarray(difference(s, s)).shape[0]
    else:
        nx_of = lambda s: np.asarray(s).shape[0]
    if linearize is None:
        linearize = lambda s, a: fd_linearize(step, s, a, fd.dynamics_eps, perturb, difference)
    if quadratize is None:
        quadratize = lambda s, a: fd_quadratize(reward, s, a, fd.reward_eps, perturb, nx_of(s))
    if terminal_quadratize is None and terminal_reward is not None:
        terminal_quadratize = lambda s: fd_quadratize_terminal(terminal_reward, s, fd.reward_eps, perturb, nx_of(s))
    if action_bounds is not None:
        action_bounds = (np.asarray(action_bounds[0], np.float64), np.asarray(action_bounds[1], np.float64))
    return System(step=step, reward=reward, linearize=linearize, quadratize=quadratize, terminal_reward=terminal_reward,
                  terminal_quadratize=terminal_quadratize, difference=difference, action_bounds=action_bounds)


def expand(system: System, traj: Trajectory) -> tuple[LinearDynamics, QuadraticReward]:
    """Linearize the dynamics and quadratize the reward along ``traj`` (deviation coordinates ``dx``, ``da``).

    The trajectory is a true rollout, so the deviation dynamics have no offset (``f_t = 0``).
    """
    T = traj.actions.shape[0]
    Fs, Rs, rs = [], [], []
    for t in range(T):
        A, B = system.linearize(traj.states[t], traj.actions[t])
        H, g = system.quadratize(traj.states[t], traj.actions[t])
        Fs.append(np.hstack([A, B]))
        Rs.append(H)
        rs.append(g)
    F = np.stack(Fs)
    ds = F.shape[1]
    if system.terminal_quadratize is not None:
        R_T, r_T = system.terminal_quadratize(traj.states[T])
    else:
        R_T, r_T = np.zeros((ds, ds)), np.zeros(ds)
    return (LinearDynamics(F=F, f=np.zeros((T, ds))),
            QuadraticReward(R=_sym(np.stack(Rs)), r=np.stack(rs), R_T=_sym(np.asarray(R_T)), r_T=np.asarray(r_T)))


class ILQGResult(NamedTuple):
    """Output of :func:`ilqg`.

    ``controller`` is the deterministic controller of the last accepted step, around the trajectory it
    improved (its rollout from ``s0`` is ``trajectory``); ``backward`` its backward pass (build Eq. 2.10's
    Gaussian with ``max_ent_controller(backward, controller.s_hat, controller.a_hat, c, alpha)``; ``None`` if
    no step was accepted) and ``alpha`` its line-search step. ``returns[i]`` is the true total reward after
    iteration ``i`` (``returns[0]``: the initial trajectory); ``accepted[i-1]`` whether iteration ``i`` found
    an improving step and ``alphas[i-1]`` the step it accepted (0 if none); ``mu`` the final regularization.
    """

    trajectory: Trajectory
    controller: Controller
    backward: BackwardPass | None
    alpha: float
    returns: np.ndarray
    accepted: np.ndarray
    alphas: np.ndarray
    mu: float


def ilqg(system: System, s0: Any, actions: np.ndarray, cfg: ILQGConfig) -> ILQGResult:
    """iLQG (Tassa et al. 2012; thesis 2.2.1) from state ``s0``, initial open-loop ``actions`` (T, da).

    Each iteration: :func:`expand` the true system around the current trajectory, :func:`regularized_backward_pass`,
    then roll out ``g(s) = a_hat + alpha k + K (s - s_hat)`` on the true system for
    ``alpha = 1, 1/2, ...`` and accept the first that improves the true total reward; if none does, ``mu``
    grows and the iteration is retried on the same expansion. Stops after ``cfg.iterations`` iterations,
    when an accepted step improves by less than ``cfg.tol`` (relative), or when ``mu > cfg.mu_max``.
    """
    actions = np.asarray(actions, np.float64)
    T = actions.shape[0]
    traj = rollout(system, s0, open_loop_policy(actions), T)
    da = traj.actions.shape[1]
    reg = Regularization(cfg.mu_init)
    ctrl = Controller(s_hat=traj.states[:T], a_hat=traj.actions, k=np.zeros((T, da)),
                      K=np.zeros((T, da, np.asarray(_diff(system.difference)(traj.states[0], traj.states[0])).shape[0])))
    best_bw, best_alpha = None, 0.0
    returns, accepted, alphas = [traj.total], [], []
    expansion = None
    for _ in range(cfg.iterations):
        if expansion is None:
            expansion = expand(system, traj)
        try:
            bw, reg = regularized_backward_pass(*expansion, reg, cfg)
        except NotNegativeDefiniteError:
            break
        ok = False
        for alpha in cfg.alphas:
            cand = feedback_controller(bw, traj.states[:T], traj.actions, float(alpha))
            new = rollout(system, s0, controller_policy(cand, system.difference), T)
            if np.isfinite(new.total) and new.total > traj.total:
                ok = True
                break
        accepted.append(ok)
        alphas.append(float(alpha) if ok else 0.0)
        if ok:
            gain = new.total - traj.total
            traj, ctrl, best_bw, best_alpha = new, cand, bw, float(alpha)
            expansion = None
            reg = decrease_mu(reg, cfg)
            returns.append(traj.total)
            if gain < cfg.tol * abs(traj.total):
                break
        else:
            returns.append(traj.total)
            reg = increase_mu(reg, cfg)
            if reg.mu > cfg.mu_max:
                break
    return ILQGResult(trajectory=traj, controller=ctrl, backward=best_bw, alpha=best_alpha,
                      returns=np.asarray(returns), accepted=np.asarray(accepted, bool), alphas=np.asarray(alphas),
                      mu=reg.mu)


class MPCResult(NamedTuple):
    """The executed trajectory of :func:`mpc` and the number of iLQG replans."""

    trajectory: Trajectory
    replans: int


def mpc(system: System, s0: Any, plan: np.ndarray, steps: int, cfg: MPCConfig) -> MPCResult:
    """Receding-horizon iLQG with the true dynamics (3.3.2): plan ``len(plan)`` steps ahead from the current
    state, execute ``cfg.replan_every`` steps of the plan's feedback controller, shift the plan (repeating
    its last action) and replan. Returns the ``steps``-step executed trajectory (terminal reward at its end).
    """
    plan = np.asarray(plan, np.float64)
    s, states, actions, rewards = s0, [s0], [], []
    replans, t = 0, 0
    while t < steps:
        res = ilqg(system, s, plan, cfg.ilqg)
        replans += 1
        n = min(cfg.replan_every, steps - t, plan.shape[0])
        for j in range(n):
            s = _record_step(system, s, controller_action(res.controller, j, s, system.difference), states, actions, rewards)
        t += n
        done = res.trajectory.actions
        plan = np.concatenate([done[n:], np.repeat(done[-1:], n, axis=0)])
    return MPCResult(_trajectory(system, states, actions, rewards), replans)


def chained_quadratize(transition_rewards: Callable, s: Any, a: np.ndarray, s1: Any, A: np.ndarray, B: np.ndarray,
                       eps: float, perturb: Callable, reads_state: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Quadratic expansion of a reward of the transition, ``r(s, a) = G(s, a, s'(s, a))``, in ``[dx; da]``.

    ``G``'s gradient and Hessian in ``w = [dx; da; dx']`` are central differences (step ``eps``) of
    ``transition_rewards(S, A, S')`` (batched over the points: states ``s (+) dx``, actions ``a + da``, next
    states ``s1 (+) dx'``, ``s1`` the true successor); with the dynamics' Jacobians ``dx' = A dx + B da`` and
    ``M = [[I, 0], [0, I], [A, B]]``: ``g = M^T g_w``, ``H = M^T H_w M``. The gradient is exact (to the
    differences' error); the Hessian leaves out ``G_s' d^2 s'`` -- the second-order dynamics term that iLQG
    leaves out of the value expansion too (Tassa et al. 2012; DDP keeps it). ``reads_state = False``: ``G``
    does not depend on ``s`` (no ``dx`` block in ``w``).
    """
    a = np.asarray(a, np.float64)
    nx, nu = A.shape[1], B.shape[1]
    eye = np.eye(nx + nu)
    M = np.vstack([eye, np.hstack([A, B])]) if reads_state else np.vstack([eye[nx:], np.hstack([A, B])])
    n = M.shape[0]
    W = _fd_points(n, eps)
    o = nx if reads_state else 0
    S = [perturb(s, w[:nx]) if reads_state else s for w in W]
    S1 = [perturb(s1, w[o + nu:]) for w in W]
    Hw, gw = _fd_assemble(np.asarray(transition_rewards(np.stack(S), a + W[:, o:o + nu], np.stack(S1)), np.float64),
                          n, eps)
    return M.T @ Hw @ M, M.T @ gw


def task_dynamics(env: Any, fd: FiniteDiff) -> System:
    """A :class:`System` for a ``common.tasks`` task with true-dynamics access (``TrueDynamics``, base.py).

    States are full simulator states (``env.get_state()``); tangent coordinates are MuJoCo's
    ``(dqpos, qvel, act)`` via ``env.state_perturb`` / ``env.state_difference``. ``step`` and ``reward``
    replay one environment step with ``env.simulate`` (the running episode is untouched); the dynamics
    Jacobians come from ``env.linearize(coords="state")`` (``mjd_transitionFD``; central finite
    differences of ``simulate`` for RK4 models, which it does not support). The tasks compute the reward
    after the physics, from the next state (and, for some, the state before), so it has no closed-form
    derivative here: with ``fd.task_reward = "chain"`` (default) its expansion is
    :func:`chained_quadratize` of ``env.transition_rewards`` (differences of the reward function alone,
    chained with the Jacobians), with ``"simulate"`` central differences of whole ``simulate`` steps (exact
    second order: ~2 n^2 simulator steps per time step, ``n = 2 nv + na + da``; ``make bench`` section 8:
    2.9-7.7x the cost on cartpole, reacher and gripper, 0.6x on the cheetah, whose reward reads ``s``); both step
    ``fd.reward_eps``. The goal of a goal-conditioned task is part of the state (``data.userdata`` /
    mocap), so it stays fixed.
    """

    def step(s, a):
        return env.simulate(s, np.asarray(a, np.float64)[None])[0][0]

    def reward(s, a):
        return float(env.simulate(s, np.asarray(a, np.float64)[None])[2][0])

    if env.model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4:
        jacobians = lambda s, a: fd_linearize(step, s, a, fd.dynamics_eps, env.state_perturb, env.state_difference)
    else:
        jacobians = lambda s, a: env.linearize(s, np.asarray(a, np.float64), coords="state")
    last: dict = {}

    def linearize(s, a):  # expand() asks for (A, B) and then the chained reward at the same (s, a): compute once
        key = (np.asarray(s, np.float64).tobytes(), np.asarray(a, np.float64).tobytes())
        if last.get("key") != key:
            last.update(key=key, value=jacobians(s, a))
        return last["value"]

    quadratize = None
    if fd.task_reward == "chain":

        def quadratize(s, a):
            return chained_quadratize(env.transition_rewards, s, a, step(s, a), *linearize(s, a), fd.reward_eps,
                                      env.state_perturb, env.reward_reads_state)

    bounds = (env.action_space.low, env.action_space.high)
    return make_system(step, reward, fd=fd, linearize=linearize, quadratize=quadratize, perturb=env.state_perturb,
                       difference=env.state_difference, action_bounds=bounds)


# ----------------------------------------------------------------------------------------------
# Linear-Gaussian trajectory distributions and the KL-constrained update (Levine & Abbeel 2014)
# ----------------------------------------------------------------------------------------------


def _absolute_gains(ctrl: Controller) -> tuple[np.ndarray, np.ndarray]:
    """``(kbar, K)`` with ``a = kbar_t + K_t s`` (vector-space states): ``kbar = a_hat + k - K s_hat``."""
    kbar = ctrl.a_hat + ctrl.k - np.einsum("tij,tj->ti", ctrl.K, ctrl.s_hat)
    return kbar, ctrl.K


def gaussian_marginals(dyn: LinearDynamics, ctrl: Controller, s0_mean: np.ndarray,
                       s0_cov: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Exact state-action marginals ``x_t ~ N(m_t, S_t)`` of the linear-Gaussian controller under ``dyn``.

    ``a_t | s_t ~ N(kbar_t + K_t s_t, cov_t)``; ``s_{t+1} = F_t x_t + f_t + N(0, N_t)``. Returns
    ``m (T, n)``, ``S (T, n, n)`` and the final state's ``m_T (ds,)``, ``S_T (ds, ds)``.
    """
    T, ds, n = dyn.F.shape
    da = n - ds
    kbar, K = _absolute_gains(ctrl)
    cov = ctrl.cov if ctrl.cov is not None else np.zeros((T, da, da))
    noise = dyn.N if dyn.N is not None else np.zeros((T, ds, ds))
    m_s, S_s = np.asarray(s0_mean, np.float64), np.asarray(s0_cov, np.float64)
    m = np.empty((T, n))
    S = np.empty((T, n, n))
    for t in range(T):
        SK = S_s @ K[t].T
        m[t] = np.concatenate([m_s, kbar[t] + K[t] @ m_s])
        S[t] = np.block([[S_s, SK], [SK.T, K[t] @ SK + cov[t]]])
        m_s = dyn.F[t] @ m[t] + dyn.f[t]
        S_s = _sym(dyn.F[t] @ S[t] @ dyn.F[t].T + noise[t])
    return m, S, m_s, S_s


def expected_reward(rew: QuadraticReward, marginals: tuple) -> float:
    """``E[sum_t r_t(x_t) + r_T(s_T)]`` for Gaussian marginals: ``E[1/2 x^T R x + r^T x] = 1/2 tr(R S) + 1/2 m^T R m + r^T m``."""
    m, S, m_T, S_T = marginals
    total = 0.5 * np.einsum("tij,tji->", rew.R, S) + 0.5 * np.einsum("ti,tij,tj->", m, rew.R, m) + np.einsum("ti,ti->", rew.r, m)
    total += 0.5 * np.trace(rew.R_T @ S_T) + 0.5 * m_T @ rew.R_T @ m_T + rew.r_T @ m_T + rew.c_T
    if rew.c is not None:
        total += np.sum(rew.c)
    return float(total)


def trajectory_kl(dyn: LinearDynamics, new: Controller, old: Controller, s0_mean: np.ndarray, s0_cov: np.ndarray) -> float:
    """``KL(p_new(tau) || p_old(tau))`` for two linear-Gaussian controllers under the same dynamics and initial state.

    The dynamics factors cancel: ``KL = sum_t E_{s_t ~ p_new}[KL(p_new(a|s_t) || p_old(a|s_t))]`` with
    ``2 KL_t = tr(P C_new) - da + log|C_old| - log|C_new| + d^T P d + tr(dK^T P dK S_s)``, ``P = C_old^-1``,
    ``dK = K_new - K_old``, ``d = (kbar_new - kbar_old) + dK m_s`` (Gaussian expectation of the mean gap).
    """
    m, S, _, _ = gaussian_marginals(dyn, new, s0_mean, s0_cov)
    ds = dyn.F.shape[1]
    da = dyn.F.shape[2] - ds
    kb_new, K_new = _absolute_gains(new)
    kb_old, K_old = _absolute_gains(old)
    kl = 0.0
    for t in range(dyn.F.shape[0]):
        c_old, c_new = scipy.linalg.cho_factor(old.cov[t], lower=True), scipy.linalg.cho_factor(new.cov[t], lower=True)
        dK = K_new[t] - K_old[t]
        d = kb_new[t] - kb_old[t] + dK @ m[t, :ds]
        logdet_old = 2 * np.sum(np.log(np.diag(c_old[0])))
        logdet_new = 2 * np.sum(np.log(np.diag(c_new[0])))
        kl += 0.5 * (np.trace(scipy.linalg.cho_solve(c_old, new.cov[t])) - da + logdet_old - logdet_new
                     + d @ scipy.linalg.cho_solve(c_old, d)
                     + np.trace(dK.T @ scipy.linalg.cho_solve(c_old, dK) @ S[t, :ds, :ds]))
    return float(kl)


def log_policy_reward(prev: Controller) -> QuadraticReward:
    """``log p_prev(a_t|s_t)`` as a quadratic in ``x = [s; a]`` (vector-space states, no terminal term).

    With ``M = [-K, I]``, ``P = cov^-1``, ``a - kbar - K s = M x - kbar``: Hessian ``-M^T P M``,
    gradient ``M^T P kbar``, constant ``-1/2 kbar^T P kbar - 1/2 log|2 pi cov|``.
    """
    kbar, K = _absolute_gains(prev)
    T, da, ds = K.shape
    R = np.empty((T, ds + da, ds + da))
    r = np.empty((T, ds + da))
    c = np.empty(T)
    for t in range(T):
        P = np.linalg.inv(prev.cov[t])
        M = np.hstack([-K[t], np.eye(da)])
        R[t] = _sym(-M.T @ P @ M)
        r[t] = M.T @ P @ kbar[t]
        c[t] = -0.5 * kbar[t] @ P @ kbar[t] - 0.5 * np.linalg.slogdet(2 * np.pi * prev.cov[t])[1]
    return QuadraticReward(R=R, r=r, R_T=np.zeros((ds, ds)), r_T=np.zeros(ds), c=c)


def _as_nominal(bw: BackwardPass, prev: Controller, eta: float) -> Controller:
    """Express the absolute-coordinate max-ent solution ``a = k_abs + K s`` around ``prev``'s nominal."""
    da = bw.k.shape[1]
    cov = _sym(-np.linalg.inv(bw.Q[:, -da:, -da:]))  # Eq. 2.10 with c = 1 for r/eta + log p_prev (c = eta in reward units)
    k = bw.k + np.einsum("tij,tj->ti", bw.K, prev.s_hat) - prev.a_hat
    return Controller(s_hat=prev.s_hat, a_hat=prev.a_hat, k=k, K=bw.K, cov=cov)


class KLStepResult(NamedTuple):
    """Output of :func:`kl_step`: the new controller, its dual variable, KL to the old one, expected reward."""

    controller: Controller
    eta: float
    kl: float
    expected_reward: float
    converged: bool  # |kl - eps| <= rel_tol eps, or kl <= eps at eta_min (constraint inactive)


def kl_step(dyn: LinearDynamics, rew: QuadraticReward, prev: Controller, s0_mean: np.ndarray, s0_cov: np.ndarray,
            eps: float, cfg: KLConfig) -> KLStepResult:
    """The KL-constrained iLQG update of Levine & Abbeel 2014 for fitted linear-Gaussian ``dyn``.

    ``dyn``, ``rew`` and ``prev`` share one vector-space coordinate system (e.g. the fitted TVLG's);
    ``prev`` must be Gaussian. For a given ``eta``, the backward pass (Eq. 2.9, no regularization) runs on
    ``r/eta + log p_prev(a|s)`` (:func:`log_policy_reward`) and gives the max-entropy controller
    ``N(., -Q~_aa^-1)``; ``eta`` is where ``KL(eta) = eps`` (``KL`` falls as ``eta`` grows: ``eta -> inf``
    gives back ``p_prev``), found by geometric bracketing from ``cfg.eta_init`` and bisection in ``log eta``.
    An ``eta`` whose ``Q~_aa`` is not negative definite counts as "KL too large". If even ``eta_min`` is
    inside the trust region it is returned; if ``eta_max`` is outside, ``eta_max`` is returned (not converged).
    """
    if not eps > 0:
        raise ValueError(f"kl_step: eps = {eps!r} must be > 0")
    if prev.cov is None:
        raise ValueError("kl_step: the previous controller must be linear-Gaussian (prev.cov is None)")
    logp = log_policy_reward(prev)
    cache: dict[float, tuple] = {}

    def solve(log_eta: float):
        if log_eta not in cache:
            eta = float(np.exp(log_eta))
            surrogate = QuadraticReward(R=rew.R / eta + logp.R, r=rew.r / eta + logp.r, R_T=rew.R_T / eta, r_T=rew.r_T / eta)
            try:
                ctrl = _as_nominal(backward_pass(dyn, surrogate, 0.0), prev, eta)
                kl = trajectory_kl(dyn, ctrl, prev, s0_mean, s0_cov)
            except np.linalg.LinAlgError:
                ctrl, kl = None, np.inf
            cache[log_eta] = (ctrl, kl)
        return cache[log_eta]

    def result(log_eta: float, converged: bool) -> KLStepResult:
        ctrl, kl = solve(log_eta)
        er = expected_reward(rew, gaussian_marginals(dyn, ctrl, s0_mean, s0_cov))
        return KLStepResult(ctrl, float(np.exp(log_eta)), kl, er, converged)

    lo_lim, hi_lim = np.log(cfg.eta_min), np.log(cfg.eta_max)
    within = lambda kl: abs(kl - eps) <= cfg.rel_tol * eps
    x = float(np.log(cfg.eta_init))
    lo = hi = None  # lo: KL > eps (eta too small); hi: KL <= eps
    for _ in range(cfg.max_iter):  # bracket by factors of 10 in eta
        kl = solve(x)[1]
        if within(kl):
            return result(x, True)
        if kl > eps:
            lo = x
            if hi is not None:
                break
            if x >= hi_lim:
                if solve(x)[0] is None:
                    raise np.linalg.LinAlgError(f"kl_step: Q~_aa not negative definite even at eta_max = {cfg.eta_max:g}")
                return result(x, False)
            x = min(x + np.log(10.0), hi_lim)
        else:
            hi = x
            if lo is not None:
                break
            if x <= lo_lim:
                return result(x, True)  # constraint inactive even at eta_min
            x = max(x - np.log(10.0), lo_lim)
    for _ in range(cfg.max_iter):  # bisection in log eta
        x = 0.5 * (lo + hi)
        kl = solve(x)[1]
        if within(kl):
            return result(x, True)
        lo, hi = (x, hi) if kl > eps else (lo, x)
    return result(hi, False)
