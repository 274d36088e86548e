"""Analytic checks of common/ilqg.py (LQR / iLQG, Eqs. 2.9-2.10; KL step) and common/tvlg.py (3.2.3).

All numpy float64 with fixed seeds. Reward-maximization convention throughout (Q, V sums of rewards);
the independent references below are written in the cost-minimization convention and mapped by
``reward = -cost`` (so ``V = -P`` and the gains are identical).
"""

import numpy as np
import pytest
import scipy.linalg

from common import ilqg as L
from common.tvlg import GMM, TVLGConfig, fit_gmm, fit_prior, fit_tvlg, gmm_log_likelihood, niw_prior, tvlg_step

# ----------------------------------------------------------------------------------------------
# Random LQR problems (reward form) and an independent cost-form Riccati recursion
# ----------------------------------------------------------------------------------------------


def _psd(rng, n, floor):
    G = rng.standard_normal((n, n))
    return G @ G.T / n + floor * np.eye(n)


def _random_lqr(rng, T, ds, da, time_varying=True):
    """Cost-form LQR: x' = A x + B u + f, cost 1/2 [x;u]^T W [x;u] + w^T [x;u], terminal 1/2 x^T W_T x + w_T^T x."""
    n = ds + da

    def one():
        A = np.eye(ds) + 0.3 * rng.standard_normal((ds, ds)) / np.sqrt(ds)
        return A, rng.standard_normal((ds, da)), 0.1 * rng.standard_normal(ds), _psd(rng, n, 0.1), rng.standard_normal(n)

    steps = [one() for _ in range(T)] if time_varying else [one()] * T
    A, B, f, W, w = (np.stack(z) for z in zip(*steps, strict=True))
    return dict(A=A, B=B, f=f, W=W, w=w, W_T=_psd(rng, ds, 0.1), w_T=rng.standard_normal(ds))


def _as_reward_problem(p):
    dyn = L.LinearDynamics(F=np.concatenate([p["A"], p["B"]], axis=2), f=p["f"])
    rew = L.QuadraticReward(R=-p["W"], r=-p["w"], R_T=-p["W_T"], r_T=-p["w_T"])
    return dyn, rew


def _riccati(p):
    """Finite-horizon discrete Riccati recursion for cost minimization (written independently of ilqg.py)."""
    A, B, f, W, w = p["A"], p["B"], p["f"], p["W"], p["w"]
    T, ds, da = B.shape
    P, pv = p["W_T"].copy(), p["w_T"].copy()
    Ks, ks, Ps, ps, Hs = [None] * T, [None] * T, [None] * (T + 1), [None] * (T + 1), [None] * T
    Ps[T], ps[T] = P, pv
    for t in reversed(range(T)):
        Qxx, Sxu, Ruu = W[t][:ds, :ds], W[t][:ds, ds:], W[t][ds:, ds:]
        qx, qu = w[t][:ds], w[t][ds:]
        H = Ruu + B[t].T @ P @ B[t]
        G = Sxu.T + B[t].T @ P @ A[t]
        h = qu + B[t].T @ (P @ f[t] + pv)
        Ks[t], ks[t] = -np.linalg.solve(H, G), -np.linalg.solve(H, h)
        Hs[t] = np.block([[Qxx + A[t].T @ P @ A[t], Sxu + A[t].T @ P @ B[t]], [G, H]])
        pv = qx + A[t].T @ (P @ f[t] + pv) - G.T @ np.linalg.solve(H, h)
        P = Qxx + A[t].T @ P @ A[t] - G.T @ np.linalg.solve(H, G)
        Ps[t], ps[t] = P, pv
    return np.stack(Ks), np.stack(ks), np.stack(Ps), np.stack(ps), np.stack(Hs)


def test_backward_pass_equals_finite_horizon_riccati():
    """Eq. 2.9 on random time-varying linear dynamics with negative definite quadratic rewards: gains k, K,
    value matrices/vectors V, v and the Q Hessians equal the cost-form Riccati recursion (V = -P) to 1e-8."""
    rng = np.random.default_rng(0)
    p = _random_lqr(rng, T=15, ds=4, da=2)
    bw = L.backward_pass(*_as_reward_problem(p))
    K, k, P, pv, H = _riccati(p)
    assert bw.mu == 0.0
    for got, want in [(bw.K, K), (bw.k, k), (bw.V, -P), (bw.v, -pv), (bw.Q, -H)]:
        np.testing.assert_allclose(got, want, rtol=1e-8, atol=1e-8 * np.abs(want).max())
    # the quadratic model's predicted improvement of one full step: 1/2 sum q_a^T (-Q_aa)^-1 q_a > 0
    assert bw.dJ[0] + bw.dJ[1] > 0


def test_long_horizon_gain_converges_to_dare():
    """For a time-invariant problem the first-step gain and value matrix converge to the infinite-horizon
    solution of scipy.linalg.solve_discrete_are (cost form: Q = W_xx, R = W_uu, cross term S = W_xu;
    K_inf = -(R + B'PB)^-1 (B'PA + S'), V_0 -> -P); the error shrinks with T and is < 1e-8 at T = 400."""
    rng = np.random.default_rng(1)
    ds, da = 4, 2
    p = _random_lqr(rng, T=1, ds=ds, da=da)
    A, B = p["A"][0] * 1.05, p["B"][0]  # open loop slightly unstable: the regulator has work to do
    W = p["W"][0]
    Q, S, R = W[:ds, :ds], W[:ds, ds:], W[ds:, ds:]
    P = scipy.linalg.solve_discrete_are(A, B, Q, R, s=S)
    K_inf = -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A + S.T)
    errs = []
    for T in (5, 40, 400):
        dyn = L.LinearDynamics(F=np.repeat(np.hstack([A, B])[None], T, 0), f=np.zeros((T, ds)))
        rew = L.QuadraticReward(R=np.repeat(-W[None], T, 0), r=np.zeros((T, ds + da)), R_T=np.zeros((ds, ds)), r_T=np.zeros(ds))
        bw = L.backward_pass(dyn, rew)
        errs.append((np.abs(bw.K[0] - K_inf).max(), np.abs(bw.V[0] + P).max() / np.abs(P).max()))
    errs = np.array(errs)
    assert np.all(np.diff(errs[:, 0]) < 0) and np.all(np.diff(errs[:, 1]) < 0), errs
    assert errs[-1, 0] < 1e-8 and errs[-1, 1] < 1e-8, errs


def test_max_ent_controller_covariance():
    """Eq. 2.10: the linear-Gaussian controller has mean g(s) = a_hat + k + K (s - s_hat) and covariance
    -c Q_aa^-1 (exactly, and PD); its samples have that mean and covariance (Monte Carlo, 10k draws)."""
    rng = np.random.default_rng(2)
    T, ds, da, c = 6, 3, 2, 0.3
    bw = L.backward_pass(*_as_reward_problem(_random_lqr(rng, T=T, ds=ds, da=da)))
    s_hat, a_hat = rng.standard_normal((T, ds)), rng.standard_normal((T, da))
    ctrl = L.max_ent_controller(bw, s_hat, a_hat, c)
    for t in range(T):
        np.testing.assert_allclose(ctrl.cov[t], -c * np.linalg.inv(bw.Q[t, ds:, ds:]), rtol=1e-12, atol=1e-14)
        np.linalg.cholesky(ctrl.cov[t])
    t, s = 2, rng.standard_normal(ds)
    mean = a_hat[t] + bw.k[t] + bw.K[t] @ (s - s_hat[t])
    np.testing.assert_allclose(L.controller_action(ctrl, t, s), mean, rtol=1e-12)
    draws = np.stack([L.controller_sample(ctrl, t, s, rng) for _ in range(10000)])
    sd = np.sqrt(np.diag(ctrl.cov[t]))
    assert np.all(np.abs(draws.mean(0) - mean) < 4 * sd / np.sqrt(len(draws)))
    np.testing.assert_allclose(np.cov(draws.T), ctrl.cov[t], rtol=0.05, atol=0.02 * sd.max() ** 2)


def test_regularization_makes_qaa_negative_definite():
    """A reward with a positive-definite action Hessian (no maximum) makes the plain backward pass fail;
    the Levenberg-Marquardt loop raises mu until Q_aa - mu I is negative definite, and the resulting
    V is the exact value of the regularized controller (Tassa 2012 Eq. 11) rather than Eq. 2.9's formula."""
    rng = np.random.default_rng(3)
    dyn, rew = _as_reward_problem(_random_lqr(rng, T=5, ds=3, da=2))
    R = rew.R.copy()
    R[2, 3:, 3:] += 5.0 * np.eye(2)  # convex in a at t = 2
    rew = rew._replace(R=R)
    with pytest.raises(L.NotNegativeDefiniteError):
        L.backward_pass(dyn, rew)
    bw, reg = L.regularized_backward_pass(dyn, rew, L.Regularization(0.0), L.ILQGConfig())
    assert reg.mu > 0 and bw.mu == reg.mu
    for t in range(5):
        assert np.linalg.eigvalsh(bw.Q[t, 3:, 3:] - bw.mu * np.eye(2)).max() < 0
    # value of the linear controller under the unregularized quadratic Q at t = 2, directly
    t, ds = 2, 3
    M = np.vstack([np.eye(ds), bw.K[t]])
    np.testing.assert_allclose(bw.V[t], M.T @ bw.Q[t] @ M, rtol=1e-10, atol=1e-10)


# ----------------------------------------------------------------------------------------------
# Nonlinear pendulum: iLQG and MPC
# ----------------------------------------------------------------------------------------------

G_L, DT = 9.81, 0.05  # theta'' = -g/l sin(theta) + u, Euler step, theta = 0 hanging down


def _pendulum(analytic=True):
    def step(s, a):
        return np.array([s[0] + DT * s[1], s[1] + DT * (-G_L * np.sin(s[0]) + a[0])])

    def reward(s, a):  # toward upright (theta = pi)
        return -((s[0] - np.pi) ** 2 + 0.01 * a[0] ** 2)

    def terminal(s):
        return -10.0 * ((s[0] - np.pi) ** 2 + 0.1 * s[1] ** 2)

    if not analytic:
        return L.make_system(step, reward, fd=L.FiniteDiff(), terminal_reward=terminal)
    lin = lambda s, a: (np.array([[1.0, DT], [-DT * G_L * np.cos(s[0]), 1.0]]), np.array([[0.0], [DT]]))
    quad = lambda s, a: (-2.0 * np.diag([1.0, 0.0, 0.01]), np.array([-2 * (s[0] - np.pi), 0.0, -0.02 * a[0]]))
    tquad = lambda s: (-20.0 * np.diag([1.0, 0.1]), np.array([-20 * (s[0] - np.pi), -2.0 * s[1]]))
    return L.System(step, reward, lin, quad, terminal, tquad)


def test_finite_difference_helpers_match_analytic_pendulum():
    """make_system's central differences reproduce the pendulum's analytic Jacobians and reward expansion."""
    fd, an = _pendulum(analytic=False), _pendulum()
    s, a = np.array([0.3, -0.2]), np.array([0.7])
    for got, want in zip(fd.linearize(s, a), an.linearize(s, a), strict=True):
        np.testing.assert_allclose(got, want, atol=1e-8)
    for got, want in [*zip(fd.quadratize(s, a), an.quadratize(s, a), strict=True),
                      *zip(fd.terminal_quadratize(s), an.terminal_quadratize(s), strict=True)]:
        np.testing.assert_allclose(got, want, atol=1e-5)


def test_ilqg_pendulum_swings_up_monotonically():
    """iLQG on the nonlinear pendulum from rest hanging down (zero initial actions, T = 100, dt = 0.05):
    the true total reward never decreases over iterations, every accepted step strictly increases it,
    and the final trajectory ends upright at rest with a total reward > 10x better than the initial one;
    the returned controller reproduces the final trajectory on the true system."""
    system = _pendulum()
    s0 = np.zeros(2)
    res = L.ilqg(system, s0, np.zeros((100, 1)), L.ILQGConfig(iterations=60))
    ret = res.returns
    assert np.all(np.diff(ret) >= 0), ret
    assert np.all(np.diff(ret)[res.accepted] > 0)
    assert res.accepted.sum() >= 3
    assert ret[-1] > ret[0] / 10, ret
    th, w = res.trajectory.states[-1]
    assert abs(th - np.pi) < 0.05 and abs(w) < 0.1, res.trajectory.states[-1]
    replay = L.rollout(system, s0, L.controller_policy(res.controller), 100)
    np.testing.assert_allclose(replay.total, res.trajectory.total, rtol=1e-12)


def test_line_search_rejects_overshooting_steps():
    """s' = s + a with a pseudo-Huber terminal reward -sqrt(1 + (s_T - 3)^2) (the shape of the ch3 tasks'
    smooth distance): from s = 0 the quadratic model's full step (alpha = 1) overshoots the goal and lowers
    the true return, so the forward pass must reject it; the first accepted step has alpha < 1, returns
    never decrease, and iLQG ends at the goal."""
    huber_grad = lambda s: np.array([-(s[0] - 3) / np.sqrt(1 + (s[0] - 3) ** 2)])
    system = L.System(
        step=lambda s, a: s + a,
        reward=lambda s, a: -1e-3 * float(a @ a),
        linearize=lambda s, a: (np.eye(1), np.eye(1)),
        quadratize=lambda s, a: (np.diag([0.0, -2e-3]), np.array([0.0, -2e-3 * a[0]])),
        terminal_reward=lambda s: -np.sqrt(1 + (s[0] - 3) ** 2),
        terminal_quadratize=lambda s: (np.array([[-(1 + (s[0] - 3) ** 2) ** -1.5]]), huber_grad(s)),
    )
    res = L.ilqg(system, np.zeros(1), np.zeros((3, 1)), L.ILQGConfig(iterations=30))
    assert res.accepted[0] and res.alphas[0] < 1.0, res.alphas
    assert np.all(np.diff(res.returns) >= 0), res.returns
    assert abs(res.trajectory.states[-1, 0] - 3.0) < 0.05, res.trajectory.states[-1]


def test_mpc_pendulum_replanning_swings_up():
    """MPC (iLQG replanned every 10 steps over a 40-step window, warm-started) swings the pendulum up
    over a 100-step episode: it ends upright and beats the zero-action episode by > 10x."""
    system = _pendulum()
    s0 = np.zeros(2)
    cfg = L.MPCConfig(replan_every=10, ilqg=L.ILQGConfig(iterations=15))
    res = L.mpc(system, s0, np.zeros((40, 1)), steps=100, cfg=cfg)
    assert res.replans == 10 and res.trajectory.actions.shape == (100, 1)
    zero = L.rollout(system, s0, L.open_loop_policy(np.zeros((100, 1))), 100)
    assert res.trajectory.total > zero.total / 10, (res.trajectory.total, zero.total)
    assert abs(res.trajectory.states[-1, 0] - np.pi) < 0.1, res.trajectory.states[-1]


# ----------------------------------------------------------------------------------------------
# Time-varying linear-Gaussian dynamics fit (3.2.3)
# ----------------------------------------------------------------------------------------------


def _random_tvlg(rng, T, ds, da):
    F = np.concatenate([np.eye(ds)[None] + 0.3 * rng.standard_normal((T, ds, ds)), rng.standard_normal((T, ds, da))], 2)
    f = rng.standard_normal((T, ds))
    N = np.stack([0.05 * _psd(rng, ds, 0.2) for _ in range(T)])
    return L.LinearDynamics(F, f, N)


def _sample(rng, dyn, n):
    T, ds, nx = dyn.F.shape
    da = nx - ds
    s = np.empty((n, T + 1, ds))
    a = rng.standard_normal((n, T, da))
    s[:, 0] = 1.0 + 0.5 * rng.standard_normal((n, ds))
    for t in range(T):
        noise = rng.multivariate_normal(np.zeros(ds), dyn.N[t], size=n)
        s[:, t + 1] = np.concatenate([s[:, t], a[:, t]], 1) @ dyn.F[t].T + dyn.f[t] + noise
    return s, a


def test_tvlg_fit_recovers_linear_gaussian_system():
    """Fitting a Gaussian to [s_t; a_t; s_t+1] and conditioning (3.2.3) recovers the true F_t, f_t, N_t of a
    random time-varying linear-Gaussian system; the max-over-t errors of all three shrink as the number of
    trajectories grows (20, 200, 2000) and at 2000 are within 5% (F, f) and 10% (N) of their scale."""
    rng = np.random.default_rng(4)
    true = _random_tvlg(rng, T=5, ds=3, da=2)
    errs = []
    for n in (20, 200, 2000):
        fit = fit_tvlg(*_sample(rng, true, n), TVLGConfig())
        errs.append([np.abs(getattr(fit, k) - getattr(true, k)).max() / np.abs(getattr(true, k)).max() for k in ("F", "f", "N")])
    errs = np.array(errs)
    assert np.all(np.diff(errs, axis=0) < 0), errs
    assert errs[-1, 0] < 0.05 and errs[-1, 1] < 0.05 and errs[-1, 2] < 0.1, errs


def test_tvlg_ridge_handles_deterministic_start():
    """With a deterministic initial state (zero spread in s_0) the ridge keeps the fit finite: F_0's state
    columns are 0, the mean prediction at s_0 is exact up to noise, and later steps are unaffected."""
    rng = np.random.default_rng(5)
    true = _random_tvlg(rng, T=3, ds=3, da=2)
    s, a = _sample(rng, true, 500)
    s0 = s[0, 0].copy()
    s[:, 0] = s0
    for t in range(3):  # re-simulate from the fixed start
        noise = rng.multivariate_normal(np.zeros(3), true.N[t], size=500)
        s[:, t + 1] = np.concatenate([s[:, t], a[:, t]], 1) @ true.F[t].T + true.f[t] + noise
    fit = fit_tvlg(s, a, TVLGConfig())
    assert np.all(np.isfinite(fit.F)) and np.abs(fit.F[0][:, :3]).max() < 1e-9
    pred = tvlg_step(fit, 0, s0, np.zeros(2), None)
    np.testing.assert_allclose(pred, tvlg_step(true, 0, s0, np.zeros(2), None), atol=0.1)
    assert np.abs(fit.F[1:] - true.F[1:]).max() < 0.2


def test_fit_gmm_finds_separated_clusters():
    """EM (the TVLG prior's mixture) on three well-separated 4-d Gaussians: the fitted means and mixing
    weights match the true ones, and the 3-cluster fit's log-likelihood beats the 1-cluster fit's."""
    rng = np.random.default_rng(6)
    means = np.array([[0, 0, 0, 0], [8, 0, 0, 0], [0, 8, 8, 0]], float)
    sizes = (600, 300, 100)
    pts = np.concatenate([m + rng.standard_normal((n, 4)) @ (0.3 * np.eye(4) + 0.2 * rng.standard_normal((4, 4)))
                          for m, n in zip(means, sizes, strict=True)])
    g = fit_gmm(pts, 3, 100, np.random.default_rng(0))
    order = [int(np.argmin(np.linalg.norm(g.mu - m, axis=1))) for m in means]
    assert sorted(order) == [0, 1, 2]
    np.testing.assert_allclose(g.mu[order], means, atol=0.1)
    np.testing.assert_allclose(np.exp(g.logmass[order]), np.array(sizes) / 1000, atol=0.01)
    assert gmm_log_likelihood(g, pts) > gmm_log_likelihood(fit_gmm(pts, 1, 100, np.random.default_rng(0)), pts) + 500


def test_gmm_prior_map_estimate():
    """With a one-cluster prior N(mu_p, S_p) fitted to P points, each step's covariance is the
    normal-inverse-Wishart MAP (N S_emp + m S_p + N m / (N + m) d d^T) / (N + n0), m = strength,
    n0 = strength (P - 2 - D) / P, d = mean - mu_p (module docstring; GPS code); conditioning it gives F_t,
    f_t, N_t. Strength 0 is the plain fit, exactly."""
    rng = np.random.default_rng(7)
    true = _random_tvlg(rng, T=3, ds=3, da=2)
    s, a = _sample(rng, true, 6)
    D, n, P = 8, 5, 400
    mu_p, S_p = rng.standard_normal(D), _psd(rng, D, 0.5)
    prior = GMM(mu_p[None], S_p[None], np.zeros(1), P)
    cfg = TVLGConfig(prior="gmm", prior_strength=2.0)
    fit = fit_tvlg(s, a, cfg, prior)
    for t in range(3):
        xy = np.concatenate([s[:, t], a[:, t], s[:, t + 1]], 1)
        mu0, phi, m, n0 = niw_prior(prior, xy, 2.0)
        np.testing.assert_allclose(mu0, mu_p, rtol=1e-12)
        np.testing.assert_allclose(phi, 2.0 * S_p, rtol=1e-12)
        assert m == 2.0 and n0 == pytest.approx(2.0 * (P - 2 - D) / P)
        mu, emp = xy.mean(0), np.cov(xy.T, bias=True)
        sig = (6 * emp + 2.0 * S_p + 6 * 2.0 / 8.0 * np.outer(mu - mu_p, mu - mu_p)) / (6 + n0)
        sxx = sig[:n, :n] + cfg.ridge * np.eye(n)
        F = sig[n:, :n] @ np.linalg.inv(sxx)
        np.testing.assert_allclose(fit.F[t], F, rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(fit.f[t], mu[n:] - F @ mu[:n], rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(fit.N[t], sig[n:, n:] - F @ sxx @ F.T, rtol=1e-8, atol=1e-10)
    plain = fit_tvlg(s, a, TVLGConfig())
    zero = fit_tvlg(s, a, TVLGConfig(prior="gmm", prior_strength=0.0), prior)
    for k in ("F", "f", "N"):
        np.testing.assert_array_equal(getattr(zero, k), getattr(plain, k))


def test_gmm_prior_rescues_a_fit_from_fewer_trajectories_than_dimensions():
    """The case the prior is for (Levine & Abbeel 2014): 5 trajectories per fit and 5 dimensions of
    [s; a], so each step's empirical covariance is singular. On a linear-Gaussian system whose F is the same
    at every step, the GMM prior fitted to 20 earlier trajectories (all their steps) brings the one-step
    prediction error on fresh trajectories to less than a third of the plain fit's."""
    rng = np.random.default_rng(8)
    T, ds, da = 20, 3, 2
    one = _random_tvlg(rng, T=1, ds=ds, da=da)
    F = np.concatenate([0.8 * one.F[:, :, :ds], one.F[:, :, ds:]], 2)
    true = L.LinearDynamics(np.repeat(F, T, 0), np.repeat(0.1 * one.f, T, 0), np.repeat(one.N, T, 0))
    history, window, test = (_sample(rng, true, k) for k in (20, 5, 50))
    cfg = TVLGConfig(prior="gmm")

    def err(fit):
        s, a = test
        z = np.concatenate([s[:, :-1], a], 2)
        pred = np.einsum("tij,ntj->nti", fit.F, z) + fit.f
        return float(np.sqrt(np.mean(np.sum((pred - s[:, 1:]) ** 2, 2))))

    plain = err(fit_tvlg(*window, TVLGConfig()))
    with_prior = err(fit_tvlg(*window, cfg, fit_prior(*history, cfg, np.random.default_rng(0))))
    noise = float(np.sqrt(np.trace(one.N[0])))
    assert with_prior < plain / 3 and with_prior < 2 * noise, (plain, with_prior, noise)


# ----------------------------------------------------------------------------------------------
# KL-constrained update (Levine & Abbeel 2014)
# ----------------------------------------------------------------------------------------------


def _kl_problem(seed):
    rng = np.random.default_rng(seed)
    T, ds, da = 10, 3, 2
    dyn = _random_tvlg(rng, T, ds, da)
    dyn = dyn._replace(F=np.concatenate([0.9 * dyn.F[:, :, :ds], 0.5 * dyn.F[:, :, ds:]], 2), N=0.2 * dyn.N)
    rew = L.QuadraticReward(R=-np.stack([_psd(rng, ds + da, 0.1) for _ in range(T)]), r=rng.standard_normal((T, ds + da)),
                            R_T=-_psd(rng, ds, 0.1), r_T=rng.standard_normal(ds))
    prev = L.Controller(s_hat=rng.standard_normal((T, ds)), a_hat=rng.standard_normal((T, da)), k=np.zeros((T, da)),
                        K=0.1 * rng.standard_normal((T, da, ds)), cov=np.repeat(0.3 * np.eye(da)[None], T, 0))
    return dyn, rew, prev, rng.standard_normal(ds), 0.05 * np.eye(ds)


def test_gaussian_marginals_and_kl_match_monte_carlo():
    """The closed-form trajectory KL and expected reward used by the KL step equal Monte Carlo estimates
    (sum_t log p_new(a_t|s_t) - log p_old(a_t|s_t) and sum_t r_t over 20k sampled trajectories)."""
    dyn, rew, prev, m0, S0 = _kl_problem(6)
    new = L.kl_step(dyn, rew, prev, m0, S0, 2.0, L.KLConfig()).controller
    rng = np.random.default_rng(7)
    n, (T, ds, nx) = 20000, dyn.F.shape
    s = rng.multivariate_normal(m0, S0, size=n)
    kl_mc = np.zeros(n)
    r_mc = np.zeros(n)

    def logp(ctrl, t, s, a):
        mean = ctrl.a_hat[t] + ctrl.k[t] + (s - ctrl.s_hat[t]) @ ctrl.K[t].T
        d = a - mean
        return -0.5 * np.einsum("ni,ij,nj->n", d, np.linalg.inv(ctrl.cov[t]), d) - 0.5 * np.linalg.slogdet(2 * np.pi * ctrl.cov[t])[1]

    for t in range(T):
        mean = new.a_hat[t] + new.k[t] + (s - new.s_hat[t]) @ new.K[t].T
        a = mean + rng.multivariate_normal(np.zeros(nx - ds), new.cov[t], size=n)
        x = np.concatenate([s, a], 1)
        kl_mc += logp(new, t, s, a) - logp(prev, t, s, a)
        r_mc += 0.5 * np.einsum("ni,ij,nj->n", x, rew.R[t], x) + x @ rew.r[t]
        s = x @ dyn.F[t].T + dyn.f[t] + rng.multivariate_normal(np.zeros(ds), dyn.N[t], size=n)
    r_mc += 0.5 * np.einsum("ni,ij,nj->n", s, rew.R_T, s) + s @ rew.r_T
    kl = L.trajectory_kl(dyn, new, prev, m0, S0)
    er = L.expected_reward(rew, L.gaussian_marginals(dyn, new, m0, S0))
    assert abs(kl_mc.mean() - kl) < 4 * kl_mc.std() / np.sqrt(n), (kl, kl_mc.mean())
    assert abs(r_mc.mean() - er) < 4 * r_mc.std() / np.sqrt(n), (er, r_mc.mean())
    assert abs(L.trajectory_kl(dyn, prev, prev, m0, S0)) < 1e-10


def test_kl_step_meets_target_and_larger_eps_earns_more():
    """The dual search finds eta with |KL(p_new || p_prev) - eps| / eps < 0.1 for eps = 0.3, 1, 3; the
    expected reward under the linear-Gaussian model increases with eps and beats p_prev's; eta falls as
    eps grows; with an eps far above what the eta_min solution needs, it returns eta_min with KL <= eps."""
    dyn, rew, prev, m0, S0 = _kl_problem(8)
    cfg = L.KLConfig()
    base = L.expected_reward(rew, L.gaussian_marginals(dyn, prev, m0, S0))
    res = [L.kl_step(dyn, rew, prev, m0, S0, eps, cfg) for eps in (0.3, 1.0, 3.0)]
    for eps, r in zip((0.3, 1.0, 3.0), res, strict=True):
        assert r.converged and abs(r.kl - eps) / eps < 0.1, (eps, r.kl)
        np.testing.assert_allclose(r.kl, L.trajectory_kl(dyn, r.controller, prev, m0, S0), rtol=1e-12)
    ers = [base] + [r.expected_reward for r in res]
    assert np.all(np.diff(ers) > 0), ers
    assert res[0].eta > res[1].eta > res[2].eta
    loose = L.kl_step(dyn, rew, prev, m0, S0, 1e6, cfg)
    assert loose.converged and loose.kl <= 1e6 and loose.eta == pytest.approx(cfg.eta_min)


# ----------------------------------------------------------------------------------------------
# Chapter-3 reacher with true dynamics (common.tasks TrueDynamics access)
# ----------------------------------------------------------------------------------------------


def test_task_dynamics_reacher_linearization_and_one_ilqg_step():
    """task_dynamics on the ch3 reacher: env.linearize's tangent-space (A, B) match central differences of
    env.simulate through state_perturb/state_difference, and one iLQG iteration with the true dynamics
    (horizon 20, finite-difference reward expansion) strictly improves the true return of the zero-action
    trajectory; replaying the new actions with env.simulate gives the same return."""
    from common import tasks

    env = tasks.make("reacher", seed=0)
    env.reset()
    system = L.task_dynamics(env, L.FiniteDiff())
    s0 = env.get_state()
    a = np.array([0.3, -0.2, 0.1])
    A, B = system.linearize(s0, a)
    A_fd, B_fd = L.fd_linearize(system.step, s0, a, 1e-6, env.state_perturb, env.state_difference)
    np.testing.assert_allclose(A, A_fd, atol=1e-5 * max(1.0, np.abs(A).max()))
    np.testing.assert_allclose(B, B_fd, atol=1e-5 * max(1.0, np.abs(B).max()))
    res = L.ilqg(system, s0, np.zeros((20, 3)), L.ILQGConfig(iterations=1))
    assert res.accepted[0] and res.returns[1] > res.returns[0], res.returns
    replay = env.simulate(s0, res.trajectory.actions)[2].sum()
    np.testing.assert_allclose(replay, res.returns[1], rtol=1e-12)
    np.testing.assert_allclose(env.simulate(s0, np.zeros((20, 3)))[2].sum(), res.returns[0], rtol=1e-12)


def test_chained_reward_expansion_is_exact_under_linear_dynamics():
    """chained_quadratize of r(s, a) = G(s, a, s') with s' = A s + B a: iLQG's dropped term (G_s' times the
    dynamics' curvature) is zero, so gradient and Hessian equal central differences of r itself; with and
    without the dx block (a G that ignores s)."""
    rng = np.random.default_rng(3)
    ds, da = 3, 2
    A, B = rng.standard_normal((ds, ds)), rng.standard_normal((ds, da))
    s, a = rng.standard_normal(ds), rng.standard_normal(da)
    W = rng.standard_normal((ds, ds))

    def G(S, Acts, S1, reads=True):
        out = -np.log1p(np.sum((S1 @ W) ** 2, axis=-1)) - 0.3 * np.sum(Acts**2, axis=-1) * np.sin(S1[:, 0])
        return out + (np.cos(S @ W[0]) * Acts[:, 0] if reads else 0.0)

    plus = lambda x, d: x + d
    for reads in (True, False):
        g3 = lambda S, Acts, S1, reads=reads: G(S, Acts, S1, reads)
        H, g = L.chained_quadratize(g3, s, a, A @ s + B @ a, A, B, 1e-4, plus, reads)
        r = lambda x, u, reads=reads: float(G(x[None], u[None], (A @ x + B @ u)[None], reads)[0])
        H_ref, g_ref = L.fd_quadratize(r, s, a, 1e-4)
        np.testing.assert_allclose(g, g_ref, rtol=1e-7, atol=1e-8)
        np.testing.assert_allclose(H, H_ref, rtol=1e-5, atol=1e-5)


def test_chained_task_reward_expansion_matches_differencing_simulate():
    """On the ch3 reacher (reward of the next state) and cheetah (reads the state before the step too), the
    chained expansion's gradient equals central differences through whole simulator steps; on the reacher
    (smooth, no contacts) the Hessians agree to 1% (measured 0.13%: the dynamics' curvature is small); the
    Jacobians linearize returns (computed once per (s, a) for both expansions) are env.linearize's."""
    from common import tasks

    for name, hess_tol in (("reacher", 1e-2), ("cheetah", None)):
        env = tasks.make(name, seed=0)
        env.reset()
        for _ in range(3):
            env.step(0.5 * env.action_space.sample())
        s, a = env.get_state(), 0.3 * np.ones(env.model.nu)
        Hc, gc = L.task_dynamics(env, L.FiniteDiff()).quadratize(s, a)
        Hs, gs = L.task_dynamics(env, L.FiniteDiff(task_reward="simulate")).quadratize(s, a)
        np.testing.assert_allclose(gc, gs, atol=1e-6 * np.abs(gs).max())
        if hess_tol is not None:
            np.testing.assert_allclose(Hc, Hs, atol=hess_tol * np.abs(Hs).max())
    # the Jacobians that linearize and the chained quadratize share are those of the (s, a) asked for
    system = L.task_dynamics(env, L.FiniteDiff())
    s2 = env.simulate(s, a[None])[0][0]
    for x, u in ((s, a), (s2, a), (s2, -a), (s, a)):
        for got, ref in zip(system.linearize(x, u), env.linearize(x, u, coords="state"), strict=True):
            np.testing.assert_array_equal(got, ref)
