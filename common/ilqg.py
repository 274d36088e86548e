"""iLQG and MPC on nonlinear systems (thesis 2.2.1; used by the NAF chapter, 3.2 and 3.3.2).

The linear-quadratic pieces (dynamics and reward models, the Eq. 2.9 backward pass, the controllers of
Eq. 2.10 and the KL-constrained update) are in ``common.lqr``, with its conventions; this module
re-exports all of them, so ``common.ilqg`` offers the whole toolkit.

* Systems: a :class:`System` is a nonlinear deterministic control problem given as callables (states may
  be MuJoCo states); :func:`make_system` fills in missing derivatives by central finite differences,
  :func:`task_dynamics` wraps a ``common.tasks`` task with true-dynamics access.
* Levenberg-Marquardt regularization: the gains use ``Q_aa - mu I``; ``mu`` starts at 0 and grows
  (Tassa 2012, Sec. II-F schedule) while ``Q_aa - mu I`` is not negative definite (Cholesky of its
  negative fails) or a line search finds no improvement; it shrinks after an accepted step.
* iLQG (:func:`ilqg`): expand the true system around the current trajectory (linearize the dynamics,
  quadratize the reward), backward pass, forward pass on the true system with line search over
  ``alpha`` in ``{1, 1/2, 1/4, ...}`` scaling ``k_t``; a step is accepted only if the true total reward
  improves, so accepted returns increase monotonically.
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

from common.config import hp, validate
from common.lqr import (
    BackwardPass,
    Controller,
    KLConfig,
    KLStepResult,
    LinearDynamics,
    NotNegativeDefiniteError,
    QuadraticReward,
    _absolute_gains,
    _as_nominal,
    _diff,
    _sym,
    backward_pass,
    controller_action,
    controller_sample,
    expected_reward,
    feedback_controller,
    gaussian_marginals,
    kl_step,
    log_policy_reward,
    max_ent_controller,
    trajectory_kl,
)

__all__ = [
    # re-exported from common.lqr
    "BackwardPass", "Controller", "KLConfig", "KLStepResult", "LinearDynamics", "NotNegativeDefiniteError",
    "QuadraticReward", "backward_pass", "controller_action", "controller_sample", "expected_reward",
    "feedback_controller", "gaussian_marginals", "kl_step", "log_policy_reward", "max_ent_controller",
    "trajectory_kl", "_absolute_gains", "_as_nominal", "_diff", "_sym",
    # this module
    "FiniteDiff", "ILQGConfig", "ILQGResult", "MPCConfig", "MPCResult", "Regularization", "System", "Trajectory",
    "chained_quadratize", "controller_policy", "decrease_mu", "expand", "fd_linearize", "fd_quadratize",
    "fd_quadratize_terminal", "ilqg", "increase_mu", "make_system", "mpc", "open_loop_policy",
    "regularized_backward_pass", "rollout", "task_dynamics",
]


# ----------------------------------------------------------------------------------------------
# Systems and trajectories
# ----------------------------------------------------------------------------------------------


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
# Levenberg-Marquardt regularization (Tassa 2012, II-F)
# ----------------------------------------------------------------------------------------------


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
