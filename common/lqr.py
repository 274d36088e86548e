"""LQR and linear-Gaussian controllers (thesis 2.2.1, Eqs. 2.9-2.10) and the KL-constrained update (3.2.3).

Everything here works on a linear-quadratic model of a problem; ``common.ilqg`` builds such models from a
nonlinear system (iLQG, MPC) and re-exports every name of this module.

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
  The gains use ``Q_aa - mu I`` for a given Levenberg-Marquardt ``mu`` (its schedule is iLQG's, ``common.ilqg``).
* Controllers: :class:`Controller` is ``a = a_hat_t + k_t + K_t (s_t - s_hat_t)`` (the thesis's ``g(s_t)``,
  2.2.1), optionally with a covariance, the maximum-entropy linear-Gaussian controller
  ``N(g(s_t), -c Q_aa^-1)`` (Eq. 2.10). States may live on a manifold: ``s_t - s_hat_t`` is then a
  ``difference(s, s_hat)`` callable (MuJoCo tangent coordinates, see ``common.ilqg.task_dynamics``).
* KL-constrained update (:func:`kl_step`, Levine & Abbeel 2014; Levine, Finn, Darrell & Abbeel
  2016, GPS): ``max_p E_p[sum_t r] s.t. KL(p(tau) || p_prev(tau)) <= eps`` under linear-Gaussian dynamics.
  The Lagrangian ``E_p[sum r] - eta (KL - eps)`` equals ``eta (E_p[sum r/eta + log p_prev(a_t|s_t)] + H(p))``
  up to terms free of ``p`` (the dynamics terms of the two trajectory densities cancel), so for fixed
  ``eta`` its maximizer is the maximum-entropy solution (Eq. 2.10 with ``c = 1``) for the surrogate reward
  ``r/eta + log p_prev(a|s)``, quadratic in ``x`` for a linear-Gaussian ``p_prev``. The dual variable
  ``eta`` is found by bracketing and bisecting ``log eta`` until ``KL`` (decreasing in ``eta``) is within
  ``rel_tol`` of ``eps``; ``KL`` and the expected reward are computed exactly by propagating Gaussian
  state-action marginals through the linear-Gaussian dynamics (:func:`gaussian_marginals`).

Everything here is float64 numpy/scipy (this is environment-side code, outside any jit).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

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
# Linear-Gaussian trajectory distributions and the KL-constrained update (Levine & Abbeel 2014)
# ----------------------------------------------------------------------------------------------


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
