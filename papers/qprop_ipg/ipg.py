"""Interpolated Policy Gradient (thesis Algorithm 3) with TRPO and Q-Prop as its special cases.

One policy iteration, after a batch B of whole episodes has been collected with pi_theta:

    line 1   B joins the replay R                                        (:func:`store`)
    line 2   fit Q_w on R (DDPG-style, one compiled scan of Adam steps)   (:func:`fit_critic`)
             fit the linear baseline V_phi on B                          (:func:`fit_baseline`)
    line 3   A_hat = GAE(lambda) from B and V_phi                         (:func:`gae`)
    l. 4-9   learning signal l = A_hat - eta A_bar (useCV) or A_hat, standardized (A.4.1)
    line 10  l <- (1 - nu) l
    line 11  D = s_1:M from B (beta = pi) or R (uniform / most recent)
    l. 12-13 grad J ~ mean(grad log pi l) + mean(b grad Qbar_w(s_m)), applied by a TRPO step

as the surrogate loss (rllab++'s form) minimized by :func:`papers.qprop_ipg.trpo.trust_region_step`:

    L(theta) = -mean_B[ pi_theta(a|s) / pi_old(a|s) * l ] - mean_D[ b(s) * Qbar_theta(s) ]

whose gradient at theta_old is line 12 (the ratio's gradient there is grad log pi). The analytic
term's weight b is nu without a control variate and 1 with one (line 6 / 8), generalized to
(1 - nu) eta + nu for Q-Prop's per-sample eta (Eqs. 4.3-4.5 with eta kept: the CV's correction
E_pi[eta grad Qbar] joins the nu term); off-policy (beta != pi) the batch mean of eta stands in,
as Eq. 4.5's second approximation moves the correction to beta's states (``offpolicy_eta = "one"``:
1 instead, as rllab++ does).

Control variates (``cv``):
- ``taylor`` (Q-Prop, Gu et al. 2017): first-order expansion of Q_w around the mean,
  A_bar(s, a) = grad_a Q_w(s, mu(s)) . (a - mu(s)) and Qbar_theta(s) = Q_w(s, mu_theta(s)).
- ``reparam`` (IPG-cv, A.4.1): A_bar(s, a) = Q_w(s, a) - Qbar(s) and Qbar_theta(s) =
  E_eps Q_w(s, mu_theta(s) + sigma_theta eps), each expectation by m = 1 reparameterized sample.
- ``none``: TRPO (nu = 0), IPG-nu (0 < nu <= 1; Qbar reparameterized as for ``reparam``).
The eps of the analytic term are drawn once per iteration, so the surrogate is one deterministic
function during the line search.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.flatten_util import ravel_pytree
from scipy.signal import lfilter

from common.nets import mlp_apply, mlp_init, soft_update
from common.replay import Replay, replay_add_batch
from papers.qprop_ipg import trpo
from papers.qprop_ipg.hparams import IPGConfig


# ----------------------------------------------------------------------------- critic Q_w
def q_init(key: jax.Array, obs_dim: int, act_dim: int, hidden: tuple[int, ...]) -> list:
    """Q_w(s, a): ReLU MLP, the action joining at the 2nd hidden layer (rllab++; DDPG init)."""
    return mlp_init(key, obs_dim, hidden, 1, extra_dim=act_dim, extra_at=1)


def q_value(params: list, obs: jax.Array, act: jax.Array) -> jax.Array:
    return mlp_apply(params, obs, extra=act, extra_at=1)[..., 0]


class CriticState(NamedTuple):
    params: list
    target: list
    opt: optax.OptState


def critic_init(key: jax.Array, obs_dim: int, act_dim: int, cfg: IPGConfig) -> CriticState:
    p = q_init(key, obs_dim, act_dim, cfg.critic_hidden)
    return CriticState(p, jax.tree_util.tree_map(jnp.copy, p), optax.adam(cfg.critic_lr).init(p))


def critic_loss(params: list, target: list, policy: dict, b: dict, gamma: float) -> jax.Array:
    """DDPG's Q fitting (Eqs. 2.28-2.29) with the current policy's mean at s' and no target policy
    (rllab++'s critic target). Only termination stops the bootstrap: a time-limit end is not terminal."""
    a_next = trpo.policy_mean(policy, b["next_obs"])
    y = b["reward"] + gamma * (1.0 - b["terminated"]) * q_value(target, b["next_obs"], a_next)
    return jnp.mean((q_value(params, b["obs"], b["action"]) - jax.lax.stop_gradient(y)) ** 2)


def fit_critic(c: CriticState, policy: dict, replay: Replay, key: jax.Array, cfg: IPGConfig,
               n_steps: int) -> tuple[CriticState, jax.Array]:
    """``n_steps`` Adam steps on uniform minibatches of R (A.4.1: batch 64, target tau 0.001) as one
    ``lax.scan``; returns the critic and its mean loss."""
    opt = optax.adam(cfg.critic_lr)

    def step(c: CriticState, k):
        idx = jax.random.randint(k, (cfg.critic_batch,), 0, jnp.maximum(replay.size, 1))
        b = {name: v[idx] for name, v in replay.data.items()}
        loss, g = jax.value_and_grad(critic_loss)(c.params, c.target, policy, b, cfg.gamma)
        upd, o = opt.update(g, c.opt, c.params)
        p = optax.apply_updates(c.params, upd)
        return CriticState(p, soft_update(c.target, p, cfg.critic_tau), o), loss

    c, losses = jax.lax.scan(step, c, jax.random.split(key, n_steps))
    return c, jnp.mean(losses)


def store(replay: Replay, batch: dict) -> Replay:
    """Algorithm 3 line 1: the batch's valid rows join the replay ring."""
    return replay_add_batch(replay, {k: batch[k] for k in replay.data}, batch["mask"])


# ----------------------------------------------------------------------------- baseline and GAE (host, float64)
def baseline_features(obs: np.ndarray, t: np.ndarray) -> np.ndarray:
    """rllab's linear feature baseline: [clip(o, +-10), o^2, t/100, (t/100)^2, (t/100)^3, 1]."""
    o = np.clip(np.asarray(obs, np.float64), -10.0, 10.0)
    al = (np.asarray(t, np.float64) / 100.0)[:, None]
    return np.concatenate([o, o * o, al, al ** 2, al ** 3, np.ones_like(al)], axis=1)


def discount_cumsum(x: np.ndarray, discount: float) -> np.ndarray:
    """y_t = sum_k discount^k x_{t+k} over one path."""
    return lfilter([1.0], [1.0, -discount], np.asarray(x, np.float64)[::-1])[::-1]


def fit_baseline(paths: list[dict], gamma: float, reg: float) -> np.ndarray:
    """Ridge regression of the discounted returns on :func:`baseline_features` (rllab: the ridge
    coefficient grows tenfold, up to 5 times, until the solution is finite)."""
    f = np.concatenate([baseline_features(p["obs"], p["t"]) for p in paths])
    y = np.concatenate([discount_cumsum(p["reward"], gamma) for p in paths])
    for k in range(5):
        w = np.linalg.lstsq(f.T @ f + reg * 10.0 ** k * np.eye(f.shape[1]), f.T @ y, rcond=-1)[0]
        if np.all(np.isfinite(w)):
            return w
    return np.zeros(f.shape[1])


def gae(reward: np.ndarray, value: np.ndarray, gamma: float, lam: float) -> np.ndarray:
    """GAE(lambda) of one path (Schulman et al. 2016). The path's end counts as terminal (V = 0
    after the last step), as in rllab, also when a time limit cut it."""
    v_next = np.append(value[1:], 0.0)
    delta = np.asarray(reward, np.float64) + gamma * v_next - value
    return discount_cumsum(delta, gamma * lam)


def advantages(paths: list[dict], w: np.ndarray, cfg: IPGConfig) -> tuple[np.ndarray, np.ndarray]:
    """Algorithm 3 lines 2-3 on the host: (A_hat per step, the new baseline weights). With
    ``baseline_fit="before"`` (Algorithm 3's order) V_phi is fitted on B first; with ``"after"``
    (rllab++) the previous fit is used and B is fitted afterwards."""
    if cfg.baseline_fit == "before":
        w = fit_baseline(paths, cfg.gamma, cfg.baseline_reg)
    adv = np.concatenate([gae(p["reward"], baseline_features(p["obs"], p["t"]) @ w, cfg.gamma, cfg.gae_lambda)
                          for p in paths])
    if cfg.baseline_fit == "after":
        w = fit_baseline(paths, cfg.gamma, cfg.baseline_reg)
    return adv, w


# ----------------------------------------------------------------------------- the policy update
def _masked_mean(x: jax.Array, mask: jax.Array) -> jax.Array:
    return jnp.sum(x * mask) / jnp.maximum(jnp.sum(mask), 1.0)


def control_variate(cv: str, eta: str, critic: list, policy: dict, obs: jax.Array, act: jax.Array,
                    adv: jax.Array, key: jax.Array, m: int) -> tuple[jax.Array, jax.Array]:
    """``(A_bar, eta)`` per on-policy sample (Algorithm 3 line 5; Q-Prop's eta variants)."""
    mu = trpo.policy_mean(policy, obs)
    if cv == "none":
        return jnp.zeros_like(adv), jnp.ones_like(adv)
    if cv == "taylor":
        dq = jax.grad(lambda a: jnp.sum(q_value(critic, obs, a)))(mu)
        abar = jnp.sum(dq * (act - mu), -1)
        if eta == "conservative":
            return abar, (adv * abar > 0).astype(adv.dtype)
        if eta == "aggressive":
            return abar, jnp.sign(adv * abar)
        return abar, jnp.ones_like(adv)
    eps = jax.random.normal(key, (m, *act.shape), act.dtype)
    std = jnp.exp(policy["log_std"])[None, :]
    qbar = jnp.mean(jax.vmap(lambda e: q_value(critic, obs, mu + std * e))(eps), 0)
    return q_value(critic, obs, act) - qbar, jnp.ones_like(adv)


def beta_states(beta: str, n_beta: int, replay: Replay, batch: dict, key: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Algorithm 3 line 11: ``(states, mask)`` of D: the batch (pi), M uniform replay rows (rand)
    or the M most recent replay rows (last; fewer if R holds fewer)."""
    if beta == "pi":
        return batch["obs"], batch["mask"]
    cap = replay.data["obs"].shape[0]
    if beta == "rand":
        idx = jax.random.randint(key, (n_beta,), 0, jnp.maximum(replay.size, 1))
        return replay.data["obs"][idx], jnp.ones((n_beta,), jnp.float32)
    back = jnp.arange(n_beta)
    idx = (replay.ptr - 1 - back) % cap
    return replay.data["obs"][idx], (back < replay.size).astype(jnp.float32)


def policy_update(cfg: IPGConfig, policy: dict, critic: list, cv_critic: list, replay: Replay, batch: dict,
                  key: jax.Array, critic_ready: jax.Array) -> tuple[dict, dict]:
    """Algorithm 3 lines 4-13 as one TRPO step. ``batch`` is padded: obs, action, adv (raw A_hat)
    and mask. ``critic_ready`` False (R below its minimum size) turns every critic term off."""
    obs, act, adv, mask = batch["obs"], batch["action"], batch["adv"], batch["mask"]
    k_cv, k_beta, k_eps = jax.random.split(key, 3)
    abar, eta = control_variate(cfg.cv, cfg.eta, cv_critic, policy, obs, act, adv, k_cv, cfg.mc_samples)
    abar, eta = jnp.where(critic_ready, abar, 0.0), jnp.where(critic_ready, eta, 1.0)
    signal = adv - eta * abar                                          # lines 6 / 8
    mean = _masked_mean(signal, mask)
    std = jnp.sqrt(_masked_mean((signal - mean) ** 2, mask))
    if cfg.normalize_signal:                                           # A.4.1
        signal = (signal - mean) / (std + 1e-8)
    signal = (1.0 - cfg.nu) * signal * mask                            # line 10

    s_beta, m_beta = beta_states(cfg.beta, cfg.n_beta, replay, batch, k_beta)   # line 11
    if cfg.cv == "none":
        b = jnp.asarray(cfg.nu)
    elif cfg.cv == "reparam":
        b = jnp.asarray(1.0)
    elif cfg.beta == "pi":  # taylor with eta: (1 - nu) eta + nu per state
        b = (1.0 - cfg.nu) * eta + cfg.nu
    else:  # off-policy: the batch mean of eta stands in, or 1 as in rllab++ (IPGConfig.offpolicy_eta)
        b = (1.0 - cfg.nu) * (_masked_mean(eta, mask) if cfg.offpolicy_eta == "mean_eta" else 1.0) + cfg.nu
    b = jnp.where(critic_ready, b, 0.0)
    eps = jax.random.normal(k_eps, (cfg.mc_samples, *s_beta.shape[:1], act.shape[-1]), jnp.float32)

    def qbar(p: dict) -> jax.Array:
        mu = trpo.policy_mean(p, s_beta)
        if cfg.cv == "taylor":
            return q_value(critic, s_beta, mu)
        std_p = jnp.exp(p["log_std"])[None, :]
        return jnp.mean(jax.vmap(lambda e: q_value(critic, s_beta, mu + std_p * e))(eps), 0)

    logp_old = trpo.log_prob(policy, obs, act)

    def lr_term(p: dict) -> jax.Array:                                 # line 12's first sum (ratio: grad log pi)
        ratio = jnp.exp(trpo.log_prob(p, obs, act) - logp_old)
        return jnp.sum(ratio * signal) / jnp.maximum(jnp.sum(mask), 1.0)

    def critic_term(p: dict) -> jax.Array:                             # line 12's second sum, b / M sum grad Qbar
        return _masked_mean(b * qbar(p), m_beta)

    def loss(p: dict) -> jax.Array:                                    # line 12, as a surrogate
        return -(lr_term(p) + critic_term(p))

    def mean_kl(p: dict) -> jax.Array:
        return _masked_mean(trpo.kl(policy, p, obs), mask)

    new, info = trpo.trust_region_step(loss, mean_kl, policy, cfg.step_size, cfg.cg_iters, cfg.cg_damping,
                                       cfg.backtrack_ratio, cfg.max_backtracks)  # line 13
    # the two terms of line 12 at theta_old, as the step sees them (the effective nu is measured,
    # not inferred): Euclidean norms in parameter space and their cosine (0 when either term is 0)
    g_lr = ravel_pytree(jax.grad(lr_term)(policy))[0]
    g_q = ravel_pytree(jax.grad(critic_term)(policy))[0]
    n_lr, n_q = jnp.linalg.norm(g_lr), jnp.linalg.norm(g_q)
    cos = jnp.where((n_lr > 0) & (n_q > 0), jnp.vdot(g_lr, g_q) / jnp.maximum(n_lr * n_q, 1e-30), 0.0)
    metrics = {"surr_before": info.loss_before, "surr_after": info.loss_after, "kl": info.kl,
               "backtracks": info.backtracks.astype(jnp.float32), "accepted": info.accepted.astype(jnp.float32),
               "signal_std": std, "abar_std": jnp.sqrt(_masked_mean(abar ** 2, mask)),
               "eta_mean": _masked_mean(eta, mask), "policy_std": jnp.mean(jnp.exp(new["log_std"])),
               "entropy": trpo.entropy(new), "lr_grad_norm": n_lr, "critic_grad_norm": n_q, "grad_cos": cos}
    return new, metrics
