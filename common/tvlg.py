"""Time-varying linear-Gaussian (TVLG) dynamics fitted to sampled trajectories (thesis 3.2.3).

3.2.3: "Every n episodes, we refit the parameters F_t, f_t, and N_t by fitting a Gaussian distribution at
each time step to the vectors [s_t^i; a_t^i; s_{t+1}^i] ... and conditioning this Gaussian on [s_t; a_t]"
(Levine & Abbeel 2014, without their GMM prior). At each step ``t``, with ``x = [s_t; a_t]`` (size n) and
``y = s_{t+1}``:

    mu = mean_i [x_i; y_i],   Sigma = 1/N sum_i ([x_i; y_i] - mu)([x_i; y_i] - mu)^T   (maximum likelihood, Eq. 2.8)
    Sigma_xx <- Sigma_xx + ridge I                                                     (regularization)
    F_t = Sigma_yx Sigma_xx^-1,   f_t = mu_y - F_t mu_x,   N_t = Sigma_yy - F_t Sigma_xx F_t^T

The ridge keeps ``Sigma_xx`` invertible when a direction of ``[s_t; a_t]`` has no spread (a deterministic
initial state, fewer samples than dimensions): in that direction ``F_t`` falls back to 0 and the mean
``f_t`` carries the prediction. ``n = 5`` episodes per refit (3.2.3) is the caller's batch size.

Optional GMM prior (``TVLGConfig.prior = "gmm"``; off by default: the thesis describes the plain fit).
Levine & Abbeel (2014), whose fit 3.2.3 cites, regularize each step's Gaussian with a Gaussian
mixture fitted to the ``[s; a; s']`` of all steps of the last trajectories; we follow their public code
(cbfinn/gps: ``DynamicsPriorGMM``, ``gauss_fit_joint_prior``): ``K = max(2, min(max_clusters,
floor(P / min_per_cluster)))`` clusters on ``P`` points (:func:`fit_gmm`, EM); at step ``t`` the clusters
weighted by the step's mean responsibilities give a normal-inverse-Wishart prior (:func:`niw_prior`)
``mu0 = sum_k w_k mu_k``, ``Phi = m sum_k w_k (Sigma_k + (mu_k - mu0)(mu_k - mu0)^T)``, ``m = strength``,
``n0 = strength (P - 2 - D) / P``, and the step's covariance is the MAP estimate

    Sigma = (N Sigma_emp + Phi + N m / (N + m) (mu - mu0)(mu - mu0)^T) / (N + n0),   mu = mean_i [x_i; y_i]

(the mean stays empirical, as in the GPS code), conditioned as above.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from common.config import hp, validate
from common.ilqg import LinearDynamics


@dataclass(frozen=True)
class TVLGConfig:
    """TVLG fitting (3.2.3); the thesis gives no regularization, so we take the GPS code's."""

    # GPS code (cbfinn/gps, dynamics_lr_prior.py): regularization 1e-6 added to the [x; u] block of the covariance.
    ridge: float = hp(1e-6, lo=0.0)
    # Ours, off by default: "gmm" = Levine & Abbeel 2014's GMM prior (module docstring); the rest: GPS code's
    # DYN_PRIOR_GMM (max_samples 20 trajectories, min_samples_per_cluster 20, max_clusters 50, strength 1.0)
    # and GMM.update's max_iterations 100.
    prior: str = hp("none", choices=("none", "gmm"))
    prior_episodes: int = hp(20, lo=1)
    prior_min_per_cluster: int = hp(20, lo=1)
    prior_max_clusters: int = hp(50, lo=2)
    prior_strength: float = hp(1.0, lo=0.0)
    prior_iterations: int = hp(100, lo=1)
    # Ours, off by default: fit on the last `pool_episodes` real episodes instead of the refit window's n
    # (0, the thesis's 3.2.3: "Every n episodes, we refit ... We use n = 5"); more samples per time step than n = 5
    # give the per-step covariance of [s; a] full rank.
    pool_episodes: int = hp(0, lo=0)

    def __post_init__(self):
        validate(self)


class GMM(NamedTuple):
    """A Gaussian mixture: means (K, D), covariances (K, D, D), log mixing weights (K,)."""

    mu: np.ndarray
    sigma: np.ndarray
    logmass: np.ndarray
    points: int  # P, the number of points it was fitted to (sets n0 of the prior)


def _log_obs(g: GMM, pts: np.ndarray) -> np.ndarray:
    """``log(w_k N(p_i; mu_k, Sigma_k))``, (N, K)."""
    chol = np.linalg.cholesky(g.sigma)  # (K, D, D)
    z = (pts[None] - g.mu[:, None, :]) @ np.linalg.inv(chol).transpose(0, 2, 1)  # (K, N, D): L^-1 (p - mu)
    logdet = np.sum(np.log(np.diagonal(chol, axis1=1, axis2=2)), axis=1)
    return (-0.5 * np.sum(z * z, axis=2) - logdet[:, None] - 0.5 * pts.shape[1] * np.log(2 * np.pi)).T + g.logmass


def _logsumexp(v: np.ndarray, axis: int) -> np.ndarray:
    top = np.max(v, axis=axis, keepdims=True)
    return np.log(np.sum(np.exp(v - top), axis=axis, keepdims=True)) + top


def gmm_log_likelihood(g: GMM, pts: np.ndarray) -> float:
    return float(np.sum(_logsumexp(_log_obs(g, pts), axis=1)))


def fit_gmm(pts: np.ndarray, K: int, iterations: int, rng: np.random.Generator, reg: float = 1e-6) -> GMM:
    """EM for a ``K``-cluster full-covariance mixture from a random assignment of the points to clusters.

    As the GPS code: ``reg * I`` (1e-6) added to every covariance, a cluster whose mass falls under
    ``1e-4 / K`` refitted to all points with equal weights, and a stop when the log-likelihood falls
    or changes by less than ``1e-5`` of itself.
    """
    pts = np.asarray(pts, np.float64)
    P, D = pts.shape
    if P < 2:
        raise ValueError(f"fit_gmm needs at least 2 points, got {P}")

    def m_step(w):  # w: (P, K) weights, each column summing to 1
        mu = w.T @ pts
        sigma = (w.T[:, :, None] * pts[None]).transpose(0, 2, 1) @ pts - mu[:, :, None] * mu[:, None, :]
        return mu, 0.5 * (sigma + sigma.transpose(0, 2, 1)) + reg * np.eye(D)

    assign = rng.integers(0, K, size=P)
    w = (assign[:, None] == np.arange(K)[None, :]).astype(np.float64)
    w[:, w.sum(axis=0) == 0] = 1.0  # an empty initial cluster starts from all points
    mu, sigma = m_step(w / w.sum(axis=0))
    g = GMM(mu, sigma, np.full(K, -np.log(K)), P)
    prev = -np.inf
    for _ in range(iterations):
        logobs = _log_obs(g, pts)
        ll = float(np.sum(_logsumexp(logobs, axis=1)))
        if ll < prev or abs(ll - prev) < 1e-5 * abs(prev):
            break
        prev = ll
        logw = logobs - _logsumexp(logobs, axis=1)  # responsibilities
        logmass = _logsumexp(logw, axis=0)[0]
        logmass = logmass - _logsumexp(logmass, axis=0)[0]
        w = np.exp(logw - _logsumexp(logw, axis=0))
        w[:, np.exp(logmass) < 1e-4 / K] = 1.0 / P
        mu, sigma = m_step(w)
        g = GMM(mu, sigma, logmass, P)
    return g


def prior_clusters(points: int, cfg: TVLGConfig) -> int:
    """The GPS code's cluster count ``max(2, min(max_clusters, floor(P / min_per_cluster)))``."""
    return int(max(2, min(cfg.prior_max_clusters, points // cfg.prior_min_per_cluster)))


def fit_prior(states: np.ndarray, actions: np.ndarray, cfg: TVLGConfig, rng: np.random.Generator) -> GMM:
    """The GMM prior on every ``[s_t; a_t; s_t+1]`` of the trajectories (N, T+1, ds) / (N, T, da)."""
    states, actions = _check(states, actions)
    pts = np.concatenate([states[:, :-1], actions, states[:, 1:]], axis=2).reshape(-1, 2 * states.shape[2] + actions.shape[2])
    return fit_gmm(pts, prior_clusters(len(pts), cfg), cfg.prior_iterations, rng)


def niw_prior(g: GMM, pts: np.ndarray, strength: float) -> tuple[np.ndarray, np.ndarray, float, float]:
    """``(mu0, Phi, m, n0)`` for the points ``pts`` of one step (module docstring; GPS ``GMM.inference``)."""
    if g.points <= pts.shape[1] + 2:
        raise ValueError(f"the GMM prior needs more than D + 2 = {pts.shape[1] + 2} points, it was fitted to {g.points}")
    logw = _log_obs(g, pts)
    logw = logw - _logsumexp(logw, axis=1)
    w = np.exp(_logsumexp(logw, axis=0)[0] - np.log(len(pts)))  # mean responsibility of each cluster
    mu0 = w @ g.mu
    d = g.mu - mu0
    phi = np.einsum("k,kij->ij", w, g.sigma + np.einsum("ki,kj->kij", d, d))
    m = strength
    n0 = strength * (g.points - 2 - pts.shape[1]) / g.points
    return mu0, m * phi, m, n0


def _check(states, actions) -> tuple[np.ndarray, np.ndarray]:
    states = np.asarray(states, np.float64)
    actions = np.asarray(actions, np.float64)
    if states.ndim != 3 or actions.ndim != 3 or states.shape[:1] != actions.shape[:1] or states.shape[1] != actions.shape[1] + 1:
        raise ValueError(f"TVLG data: states {states.shape} must be (N, T+1, ds) and actions {actions.shape} (N, T, da)")
    return states, actions


def fit_tvlg(states: np.ndarray, actions: np.ndarray, cfg: TVLGConfig, prior: GMM | None = None) -> LinearDynamics:
    """Fit ``p_t(s_{t+1}|s_t, a_t) = N(F_t [s_t; a_t] + f_t, N_t)`` at every step (3.2.3; module docstring).

    ``states``: (N, T+1, ds), ``actions``: (N, T, da), N trajectories from the same (low-variance) start;
    ``prior``: :func:`fit_prior`'s mixture (``None``: the plain maximum-likelihood fit).
    """
    states, actions = _check(states, actions)
    N, T1, ds = states.shape
    T, n = T1 - 1, ds + actions.shape[2]
    F = np.empty((T, ds, n))
    f = np.empty((T, ds))
    cov = np.empty((T, ds, ds))
    for t in range(T):
        xy = np.concatenate([states[:, t], actions[:, t], states[:, t + 1]], axis=1)
        mu = xy.mean(axis=0)
        d = xy - mu
        sigma = d.T @ d / N
        if prior is not None:
            mu0, phi, m, n0 = niw_prior(prior, xy, cfg.prior_strength)
            sigma = (N * sigma + phi + N * m / (N + m) * np.outer(mu - mu0, mu - mu0)) / (N + n0)
        sigma = 0.5 * (sigma + sigma.T)
        sxx = sigma[:n, :n] + cfg.ridge * np.eye(n)
        F[t] = np.linalg.solve(sxx, sigma[:n, n:]).T
        f[t] = mu[n:] - F[t] @ mu[:n]
        Nt = sigma[n:, n:] - F[t] @ sxx @ F[t].T
        cov[t] = 0.5 * (Nt + Nt.T)
    return LinearDynamics(F=F, f=f, N=cov)


def tvlg_step(dyn: LinearDynamics, t: int, s: np.ndarray, a: np.ndarray, rng: np.random.Generator | None) -> np.ndarray:
    """One step of the fitted model: the mean ``F_t [s; a] + f_t``, plus ``N(0, N_t)`` noise if ``rng`` is given."""
    mean = dyn.F[t] @ np.concatenate([s, a]) + dyn.f[t]
    if rng is None or dyn.N is None:
        return mean
    w, V = np.linalg.eigh(dyn.N[t])  # N_t may be only semidefinite (noise-free directions)
    return mean + V @ (np.sqrt(np.clip(w, 0.0, None)) * rng.standard_normal(mean.shape[0]))
