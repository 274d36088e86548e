"""The Gaussian policy of chapter 4 and the TRPO trust-region step (Schulman et al. 2015; thesis A.4.1).

Policy (A.4.1): pi_theta(a|s) = N(mu_theta(s), Sigma_theta), mu a 100-50 tanh MLP with a linear
output, Sigma diagonal and state-independent, log-std learned (initialized at std 1, as rllab++).

Step (the rllab++ ConjugateGradientOptimizer): minimize a surrogate loss L(theta)
subject to mean_s KL(pi_old(.|s) || pi_theta(.|s)) <= delta:

    g = grad L(theta_old);  x = H^-1 g by conjugate gradient (10 iterations), H the Hessian of the
    mean KL at theta_old (exact Hessian-vector products, + damping);  full step
    s = sqrt(2 delta / x^T H x) x;  try theta_old - 0.8^k s for k = 0..14 and take the first with
    L < L(theta_old) and KL <= delta; if none qualifies, keep theta_old.

The candidates of the line search are evaluated together (``vmap``), so one iteration's whole
step is one compiled call.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.flatten_util import ravel_pytree

from common.nets import mlp_apply, mlp_init

LOG_2PI = float(jnp.log(2.0 * jnp.pi))


def policy_init(key: jax.Array, obs_dim: int, act_dim: int, hidden: tuple[int, ...], init_std: float) -> dict:
    """``{"mean": MLP params, "log_std": (act_dim,)}``; fan-in init throughout (common.nets; rllab used Xavier)."""
    return {"mean": mlp_init(key, obs_dim, hidden, act_dim, final_init=None),
            "log_std": jnp.full((act_dim,), jnp.log(init_std), jnp.float32)}


def policy_mean(params: dict, obs: jax.Array) -> jax.Array:
    """mu_theta(s): tanh hidden layers, linear output (A.4.1)."""
    return mlp_apply(params["mean"], obs, activation=jnp.tanh)


def log_prob(params: dict, obs: jax.Array, act: jax.Array) -> jax.Array:
    """log pi_theta(a|s) of a diagonal Gaussian, one value per row."""
    mu, log_std = policy_mean(params, obs), params["log_std"]
    z = (act - mu) * jnp.exp(-log_std)[None, :]
    return -0.5 * jnp.sum(z * z, -1) - jnp.sum(log_std) - 0.5 * act.shape[-1] * LOG_2PI


def kl(old: dict, new: dict, obs: jax.Array) -> jax.Array:
    """KL(pi_old(.|s) || pi_new(.|s)) per row, in closed form for diagonal Gaussians."""
    mu0, mu1 = policy_mean(old, obs), policy_mean(new, obs)
    ls0, ls1 = old["log_std"][None, :], new["log_std"][None, :]
    v0, v1 = jnp.exp(2.0 * ls0), jnp.exp(2.0 * ls1)
    return jnp.sum(ls1 - ls0 + (v0 + (mu0 - mu1) ** 2) / (2.0 * v1) - 0.5, -1)


def entropy(params: dict) -> jax.Array:
    return jnp.sum(params["log_std"]) + 0.5 * params["log_std"].shape[0] * (1.0 + LOG_2PI)


def conjugate_gradient(matvec: Callable[[jax.Array], jax.Array], b: jax.Array, iters: int,
                       residual_tol: float = 1e-10) -> jax.Array:
    """Solve ``A x = b`` for symmetric positive definite ``A`` (given as ``matvec``), starting at 0;
    at most ``iters`` iterations, stopping early once ``|r|^2 < residual_tol`` (rllab's rule)."""

    def cond(c):
        i, _, _, _, rr = c
        return (i < iters) & (rr >= residual_tol)

    def body(c):
        i, x, r, p, rr = c
        z = matvec(p)
        alpha = rr / jnp.vdot(p, z)
        x, r = x + alpha * p, r - alpha * z
        rr_new = jnp.vdot(r, r)
        return i + 1, x, r, r + (rr_new / rr) * p, rr_new

    zero = jnp.zeros_like(b)
    return jax.lax.while_loop(cond, body, (jnp.asarray(0), zero, b, b, jnp.vdot(b, b)))[1]


class StepInfo(NamedTuple):
    loss_before: jax.Array
    loss_after: jax.Array
    kl: jax.Array  # mean KL(pi_old || pi_new) of the accepted step (0 if rejected)
    backtracks: jax.Array  # index k of the accepted candidate (max_backtracks if none)
    accepted: jax.Array


def fisher_vector_product(mean_kl: Callable[[jax.Array], jax.Array], flat_old: jax.Array,
                          damping: float) -> Callable[[jax.Array], jax.Array]:
    """v -> (H + damping I) v with H the Hessian of ``mean_kl`` at ``flat_old`` (forward-over-reverse)."""
    grad_kl = jax.grad(mean_kl)
    return lambda v: jax.jvp(grad_kl, (flat_old,), (v,))[1] + damping * v


def trust_region_step(loss: Callable[[dict], jax.Array], mean_kl: Callable[[dict], jax.Array], old: dict,
                      step_size: float, cg_iters: int, cg_damping: float, backtrack_ratio: float,
                      max_backtracks: int) -> tuple[dict, StepInfo]:
    """One TRPO update of the policy ``old``: ``loss`` is minimized within mean KL <= ``step_size``.

    ``mean_kl(params)`` must be the batch mean of KL(pi_old || pi_params) (zero with zero gradient
    at ``old``). Returns the new parameters (``old`` if no candidate qualified) and diagnostics.
    """
    flat_old, unravel = ravel_pytree(old)
    floss = lambda f: loss(unravel(f))  # noqa: E731
    fkl = lambda f: mean_kl(unravel(f))  # noqa: E731
    loss_before, g = jax.value_and_grad(floss)(flat_old)
    hvp = fisher_vector_product(fkl, flat_old, cg_damping)
    x = conjugate_gradient(hvp, g, cg_iters)
    full = jnp.sqrt(2.0 * step_size / (jnp.vdot(x, hvp(x)) + 1e-8)) * x
    ratios = backtrack_ratio ** jnp.arange(max_backtracks, dtype=jnp.float32)
    cands = flat_old[None, :] - ratios[:, None] * full[None, :]
    losses, kls = jax.vmap(lambda f: (floss(f), fkl(f)))(cands)
    ok = (losses < loss_before) & (kls <= step_size) & jnp.isfinite(losses) & jnp.isfinite(kls)
    k = jnp.argmax(ok)
    accepted = jnp.any(ok)
    flat_new = jnp.where(accepted, cands[k], flat_old)
    info = StepInfo(loss_before, jnp.where(accepted, losses[k], loss_before), jnp.where(accepted, kls[k], 0.0),
                    jnp.where(accepted, k, max_backtracks), accepted)
    return unravel(flat_new), info
