"""Chapter 4 (IPG / Q-Prop / TRPO; papers/qprop_ipg): the TRPO machinery, the Algorithm 3 surrogate,
its unbiasedness, Table 4.1's presets, GAE and the baseline, the replay ring, the beta states and the
critic fit.

Independent references: torch (float64) re-derivations of the Gaussian policy, the Fisher matrix
and Algorithm 3 line 12; plain numpy / Python loops for GAE, the ridge baseline and the replay.
The surrogate closure that ``ipg.policy_update`` builds is captured by temporarily replacing
``trpo.trust_region_step`` (monkeypatch; no source file is touched), so its gradient at theta_old is
tested as it is, not a re-built copy of it. Tiny networks and batches throughout; compiles dominate
(about 40 s of CPU for the whole file), so the test-side code is compiled few times and at -O0.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
import torch
from jax.flatten_util import ravel_pytree

from common.replay import Replay, replay_add, replay_add_batch, replay_init, transition_spec
from papers.qprop_ipg import ipg, trpo
from papers.qprop_ipg.hparams import DOMAINS, METHODS, TABLE_4_2_ROWS, IPGConfig, ipg_config
from verify import torch_ref

OBS, ACT = 3, 2
F64 = torch.float64
# The test-side compiles at XLA -O0: same semantics, half the compile time (which dominates this file).
_jit = functools.partial(jax.jit, compiler_options={"xla_backend_optimization_level": 0})


@pytest.fixture(autouse=True, scope="module")
def _torch_one_thread():
    """torch's intra-op threads spin against the other processes on a loaded machine (40x slower here)."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


# ----------------------------------------------------------------------------- torch references


def _t(x) -> torch.Tensor:
    return torch.as_tensor(np.asarray(x, np.float64), dtype=F64)


class TorchTree:
    """A jax parameter pytree as one float64 torch vector, in ``ravel_pytree``'s order."""

    def __init__(self, params):
        leaves, self.treedef = jax.tree_util.tree_flatten(params)
        self.shapes = [tuple(x.shape) for x in leaves]
        self.sizes = [int(np.prod(s)) for s in self.shapes]
        self.flat = np.asarray(ravel_pytree(params)[0], np.float64)

    def tree(self, flat: torch.Tensor):
        parts = torch.split(flat, self.sizes)
        return jax.tree_util.tree_unflatten(self.treedef, [p.reshape(s) for p, s in zip(parts, self.shapes, strict=True)])

    def leaf_mask(self, params, name: str) -> np.ndarray:
        marked = {k: jax.tree_util.tree_map(lambda x, on=(k == name): jnp.full(x.shape, float(on)), v)
                  for k, v in params.items()}
        return np.asarray(ravel_pytree(marked)[0], np.float64)


def t_mu(tp, obs):
    """A.4.1: tanh hidden layers, linear output."""
    return torch_ref.mlp(tp["mean"], obs, torch.tanh)


def t_q(cp, obs, act):
    """rllab++: ReLU MLP, the action joining at the 2nd hidden layer."""
    return torch_ref.mlp(cp, obs, torch.relu, act, 1)[..., 0]


def t_normal(tp, obs):
    return torch.distributions.Normal(t_mu(tp, obs), torch.exp(tp["log_std"])[None, :].expand(obs.shape[0], -1))


def t_critic(critic):
    return jax.tree_util.tree_map(_t, critic)


def explicit_fisher(params, obs, weights=None) -> np.ndarray:
    """Fisher of the diagonal Gaussian policy averaged over states: sum_s w_s J_mu(s)^T diag(1/sigma^2) J_mu(s)
    + 2 J_logstd^T J_logstd (J_logstd selects the log-std coordinates), float64 torch."""
    tt = TorchTree(params)
    o = _t(obs)
    jac = torch.autograd.functional.jacobian(lambda f: t_mu(tt.tree(f), o), torch.tensor(tt.flat, dtype=F64))
    w = torch.ones(o.shape[0], dtype=F64) if weights is None else _t(weights)
    w = w / w.sum()
    inv_var = torch.exp(-2.0 * _t(params["log_std"]))
    fisher = torch.einsum("n,nap,a,naq->pq", w, jac, inv_var, jac).numpy()
    return fisher + 2.0 * np.diag(tt.leaf_mask(params, "log_std"))


def _layers(rng, sizes, extra_dim=0, extra_at=0, scale_last=1.0) -> list:
    """common.nets' MLP parameter format ([{"w": (in, out), "b": (out,)}]; an extra input joins layer
    ``extra_at``) with fan-in uniform weights, drawn by numpy (no per-op compiles)."""
    out = []
    for i in range(len(sizes) - 1):
        fan_in = sizes[i] + (extra_dim if i == extra_at else 0)
        lim = 1.0 / np.sqrt(fan_in) * (scale_last if i == len(sizes) - 2 else 1.0)
        out.append({"w": jnp.asarray(rng.uniform(-lim, lim, (fan_in, sizes[i + 1])), jnp.float32),
                    "b": jnp.asarray(rng.uniform(-lim, lim, (sizes[i + 1],)), jnp.float32)})
    return out


def _policy(seed, hidden=(8,), log_std=(-0.4, 0.3)) -> dict:
    """trpo's policy parameters ({"mean": MLP, "log_std": (act_dim,)}; structure checked against
    trpo.policy_init in test_log_prob_kl_entropy_match_torch)."""
    rng = np.random.default_rng(seed)
    return {"mean": _layers(rng, [OBS, *hidden, ACT]), "log_std": jnp.asarray(log_std, jnp.float32)}


def _critic(seed, hidden=(8, 8), scale=3.0) -> list:
    """A deliberately wrong (random) Q_w in ipg.q_init's format, its output layer large enough that
    Q_w is O(1) (DDPG's 3e-3 output init would make every critic term negligible and the tests blind)."""
    return _layers(np.random.default_rng(seed), [OBS, *hidden, 1], ACT, 1, scale_last=scale)


def _normal(seed, *shape, scale=1.0):
    return jnp.asarray(np.random.default_rng(seed).standard_normal(shape) * scale, jnp.float32)


@_jit
def _sample_actions(policy, obs, eps):
    """a = mu(s) + sigma eps, the policy's own sampling rule."""
    return trpo.policy_mean(policy, obs) + jnp.exp(policy["log_std"])[None, :] * eps


_eps = _jit(jax.random.normal, static_argnums=1)  # the eps ipg draws, for the torch side
_split3 = _jit(lambda k: jax.random.split(k, 3))  # ipg.policy_update: k_cv, k_beta, k_eps


def _cos(u, v) -> float:
    return float(np.dot(u, v) / (np.linalg.norm(u) * np.linalg.norm(v)))


# ----------------------------------------------------------------------------- 1-4: TRPO pieces


def test_fisher_vector_product_equals_explicit_fisher():
    """trpo.fisher_vector_product on the mean KL is (F + damping I) v with F the Fisher of the diagonal
    Gaussian (the Hessian of mean KL(pi_old || pi) at pi_old; rllab++'s TRPO: exact Hessian-vector
    products plus damping): F = mean_s J_mu^T diag(1/sigma^2) J_mu + 2 J_logstd^T J_logstd. Every column
    of the product is checked, with and without damping."""
    params = _policy(0, hidden=(5,))
    obs = _normal(1, 6, OBS)
    flat, unravel = ravel_pytree(params)
    fisher = explicit_fisher(params, obs)
    mean_kl = lambda f: jnp.mean(trpo.kl(params, unravel(f), obs))  # noqa: E731
    eye = jnp.eye(flat.shape[0], dtype=jnp.float32)
    for damping in (0.0, 0.1):
        fvp = trpo.fisher_vector_product(mean_kl, flat, damping)
        got = np.asarray(_jit(jax.vmap(fvp))(eye), np.float64)  # row i = (F + dI) e_i (symmetric)
        expect = fisher + damping * np.eye(flat.shape[0])
        np.testing.assert_allclose(got, expect, rtol=1e-4, atol=1e-5 * np.abs(expect).max())
    v = np.random.default_rng(0).standard_normal(flat.shape[0])
    got = np.asarray(_jit(trpo.fisher_vector_product(mean_kl, flat, 0.1))(jnp.asarray(v, jnp.float32)))
    np.testing.assert_allclose(got, (fisher + 0.1 * np.eye(len(v))) @ v, rtol=1e-4, atol=1e-5 * np.abs(got).max())


def _np_cg(a: np.ndarray, b: np.ndarray, iters: int) -> np.ndarray:
    """Textbook conjugate gradient from x = 0 (float64)."""
    x, r = np.zeros_like(b), b.copy()
    p, rr = r.copy(), r @ r
    for _ in range(iters):
        z = a @ p
        alpha = rr / (p @ z)
        x, r = x + alpha * p, r - alpha * z
        rr_new = r @ r
        p, rr = r + rr_new / rr * p, rr_new
    return x


def _counting_matvec(a: np.ndarray, calls: list):
    a32 = jnp.asarray(a, jnp.float32)

    def mv(v):
        jax.debug.callback(lambda: calls.append(1))
        return a32 @ v
    return mv


def test_conjugate_gradient_solves_spd_and_stops_on_residual():
    """trpo.conjugate_gradient (rllab++: CG on H x = g, rllab's rule |r|^2 < 1e-10): a random
    SPD n x n system is solved within n iterations; k < n iterations give the textbook CG iterate;
    the loop stops early once the residual rule holds (A = 2I: one iteration, and no 0/0 NaN from
    continuing; 3 distinct eigenvalues: 3 iterations) and never runs past ``iters``."""
    rng = np.random.default_rng(1)
    n = 8
    q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    a = q @ np.diag(np.linspace(0.5, 4.0, n)) @ q.T
    b = rng.standard_normal(n)
    b /= np.linalg.norm(b)
    calls: list = []
    x = np.asarray(trpo.conjugate_gradient(_counting_matvec(a, calls), jnp.asarray(b, jnp.float32), n))
    jax.effects_barrier()
    np.testing.assert_allclose(x, np.linalg.solve(a, b), atol=2e-5)
    assert len(calls) <= n
    for k in (1, 3):
        calls.clear()
        xk = np.asarray(trpo.conjugate_gradient(_counting_matvec(a, calls), jnp.asarray(b, jnp.float32), k))
        jax.effects_barrier()
        assert len(calls) == k
        np.testing.assert_allclose(xk, _np_cg(a, b, k), atol=1e-5)
        assert np.linalg.norm(a @ xk - b) > 1e-3  # not yet solved: the iteration cap is what stopped it
    # A = 2I: exact after one step, the residual is exactly 0; without the early stop the next step is 0/0
    calls.clear()
    x = np.asarray(trpo.conjugate_gradient(_counting_matvec(2.0 * np.eye(n), calls), jnp.asarray(b, jnp.float32), n))
    jax.effects_barrier()
    assert len(calls) == 1 and np.all(np.isfinite(x))
    np.testing.assert_allclose(x, b / 2.0, atol=1e-7)
    # three distinct eigenvalues: CG is exact after 3 iterations, then |r|^2 < 1e-10 stops it
    a3 = q @ np.diag(np.repeat([1.0, 2.0, 4.0], [3, 3, 2])) @ q.T
    calls.clear()
    x = np.asarray(trpo.conjugate_gradient(_counting_matvec(a3, calls), jnp.asarray(b, jnp.float32), n))
    jax.effects_barrier()
    assert len(calls) == 3
    np.testing.assert_allclose(x, np.linalg.solve(a3, b), atol=2e-5)


TR = dict(cg_iters=10, cg_damping=1e-3, backtrack_ratio=0.8, max_backtracks=15)


def _jit_step(loss, mean_kl):
    """trpo.trust_region_step compiled once for all step sizes (step_size enters as a traced value)."""
    return _jit(lambda old, delta: trpo.trust_region_step(loss, mean_kl, old, delta, **TR))


def test_trust_region_full_step_hits_kl_boundary():
    """trpo.trust_region_step's full step s = sqrt(2 delta / x^T H x) x (rllab++) has
    0.5 s^T H s = delta: with a linear-mean policy and a loss of the mean only, the mean KL is exactly
    that quadratic form (log-std does not move), so the first candidate (backtracks 0) is accepted with
    0.5 delta < KL <= delta (here within 1% of delta, the damping's share), and the loss improves."""
    old = _policy(2, hidden=())
    obs, target = _normal(3, 16, OBS), _normal(4, 16, ACT, scale=3.0)
    loss_fn = lambda p: jnp.mean((trpo.policy_mean(p, obs) - target) ** 2)  # noqa: E731
    kl_fn = lambda p: jnp.mean(trpo.kl(old, p, obs))  # noqa: E731
    step, loss, mean_kl = _jit_step(loss_fn, kl_fn), _jit(loss_fn), _jit(kl_fn)
    for delta in (1e-3, 1e-2):
        new, info = step(old, delta)
        kl_new, loss_new = float(mean_kl(new)), float(loss(new))
        assert bool(info.accepted) and int(info.backtracks) == 0
        assert 0.99 * delta < kl_new <= delta and 0.5 * delta < float(info.kl) <= delta
        assert loss_new < float(loss(old))
        np.testing.assert_allclose([float(info.kl), float(info.loss_after), float(info.loss_before)],
                                   [kl_new, loss_new, float(loss(old))], rtol=1e-5)
        np.testing.assert_array_equal(np.asarray(new["log_std"]), np.asarray(old["log_std"]))


def test_trust_region_accepts_first_qualifying_candidate():
    """On an MLP policy with the TRPO surrogate -mean(ratio * A): the accepted step has mean KL <=
    delta and a lower loss, and it is the FIRST of theta_old - 0.8^k s (k = 0..14) that qualifies
    (rllab++'s line search: backtracking 0.8, at most 15, accept only if the surrogate improves and KL <= delta):
    every earlier candidate, rebuilt from the accepted one, fails a condition. KL of candidate k is
    about 0.64^k delta (second order), so 0.5 * 0.64^k delta < KL <= delta."""
    old = _policy(5, hidden=(6,))
    obs, adv = _normal(6, 32, OBS), _normal(7, 32)
    act = _sample_actions(old, obs, _normal(8, 32, ACT))
    logp_old = _jit(trpo.log_prob)(old, obs, act)
    loss_fn = lambda p: -jnp.mean(jnp.exp(trpo.log_prob(p, obs, act) - logp_old) * adv)  # noqa: E731
    kl_fn = lambda p: jnp.mean(trpo.kl(old, p, obs))  # noqa: E731
    step, loss, mean_kl = _jit_step(loss_fn, kl_fn), _jit(loss_fn), _jit(kl_fn)
    for delta in (0.01, 0.5):
        new, info = step(old, delta)
        k = int(info.backtracks)
        assert bool(info.accepted) and k < TR["max_backtracks"]
        kl_new = float(mean_kl(new))
        assert kl_new <= delta and float(loss(new)) < float(loss(old))
        assert kl_new > 0.5 * 0.64 ** k * delta
        f_old, unravel = ravel_pytree(old)
        full = (f_old - ravel_pytree(new)[0]) / 0.8 ** k
        for j in range(k):
            cand = unravel(f_old - 0.8 ** j * full)
            assert not (float(loss(cand)) < float(loss(old)) and float(mean_kl(cand)) <= delta), j
    # delta = 0.5 is a long step for this loss: the line search must have backtracked at least once
    assert k >= 1


@functools.cache
def _reject_step():
    """One compiled step for both losses of the next test: -lin g.d + (curv + 1) |d|^2, d = theta - theta_old."""
    obs = _normal(21, 8, OBS)

    def step(old, lin, curv):
        f_old = ravel_pytree(old)[0]
        g = _normal(22, *f_old.shape)

        def loss(p):
            d = ravel_pytree(p)[0] - f_old
            return -lin * jnp.vdot(g, d) + (curv + 1.0) * jnp.vdot(d, d)

        return trpo.trust_region_step(loss, lambda p: jnp.mean(trpo.kl(old, p, obs)), old, 0.01, **TR)
    return _jit(step)


@pytest.mark.parametrize("kind", ["bowl", "misleading"])
def test_trust_region_rejects_when_no_candidate_improves(kind):
    """When no candidate lowers the loss, theta_old comes back unchanged with accepted False, KL 0,
    loss_after = loss_before and backtracks = max_backtracks (rllab++'s line search: if none qualifies, keep
    theta_old). bowl: a loss with its minimum at theta_old (zero gradient); misleading: the gradient
    points downhill but a huge curvature makes every candidate (even 0.8^14 s) worse."""
    old = _policy(20, hidden=(4,))
    f_old, _ = ravel_pytree(old)
    lin, curv = (0.0, 0.0) if kind == "bowl" else (1.0, 1e6)
    new, info = _reject_step()(old, jnp.float32(lin), jnp.float32(curv))
    assert not bool(info.accepted)
    assert int(info.backtracks) == TR["max_backtracks"] and float(info.kl) == 0.0
    assert float(info.loss_after) == float(info.loss_before)
    np.testing.assert_array_equal(np.asarray(ravel_pytree(new)[0]), np.asarray(f_old))


def test_log_prob_kl_entropy_match_torch():
    """trpo.log_prob, trpo.kl (KL(old || new) per row) and trpo.entropy of the diagonal Gaussian policy
    (A.4.1) equal torch.distributions.Normal in float64; the mean network equals an independent torch
    tanh MLP with a linear output."""
    init = jax.eval_shape(lambda k: trpo.policy_init(k, OBS, ACT, (7, 5), 1.0), jax.random.PRNGKey(5))
    p0 = _policy(9, hidden=(7, 5), log_std=(-0.7, 0.4))
    p1 = _policy(10, hidden=(7, 5), log_std=(0.2, -0.1))
    assert jax.tree_util.tree_structure(init) == jax.tree_util.tree_structure(p0)
    assert [(x.shape, x.dtype) for x in jax.tree_util.tree_leaves(init)] == \
        [(x.shape, x.dtype) for x in jax.tree_util.tree_leaves(p0)]
    obs, act = _normal(11, 10, OBS), _normal(12, 10, ACT, scale=2.0)
    mu, lp, kl01, kl00, ent = _jit(lambda p0, p1: (trpo.policy_mean(p0, obs), trpo.log_prob(p0, obs, act),
                                                      trpo.kl(p0, p1, obs), trpo.kl(p0, p0, obs),
                                                      trpo.entropy(p0)))(p0, p1)
    t0, t1 = TorchTree(p0), TorchTree(p1)
    tp0, tp1 = t0.tree(torch.tensor(t0.flat)), t1.tree(torch.tensor(t1.flat))
    o, a = _t(obs), _t(act)
    np.testing.assert_allclose(np.asarray(mu), t_mu(tp0, o).numpy(), rtol=1e-5, atol=1e-6)
    d0, d1 = t_normal(tp0, o), t_normal(tp1, o)
    np.testing.assert_allclose(np.asarray(lp), d0.log_prob(a).sum(-1).numpy(), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.asarray(kl01), torch.distributions.kl_divergence(d0, d1).sum(-1).numpy(),
                               rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(kl00), 0.0, atol=1e-6)
    np.testing.assert_allclose(float(ent), float(d0.entropy()[0].sum()), rtol=1e-6)


# ----------------------------------------------------------------------------- 5: the surrogate of Algorithm 3


def _record_step(loss, mean_kl, old, *args, **kwargs):
    """A stand-in for trpo.trust_region_step: no step (theta_old back), zero StepInfo."""
    z = jnp.zeros((), jnp.float32)
    return old, trpo.StepInfo(z, z, z, jnp.zeros((), jnp.int32), jnp.zeros((), bool))


def _capture_surrogate(cfg, policy, critic, cv_critic, replay, batch, key, ready=True):
    """Run ipg.policy_update with trpo.trust_region_step replaced by a recorder; returns the surrogate
    ``loss`` and ``mean_kl`` closures it would have optimized."""
    box = {}

    def record(loss, mean_kl, old, *args, **kwargs):
        box["loss"], box["mean_kl"] = loss, mean_kl
        return _record_step(loss, mean_kl, old)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(trpo, "trust_region_step", record)
        ipg.policy_update(cfg, policy, critic, cv_critic, replay, batch, key, jnp.asarray(ready))
    return box


def torch_line12(cfg, policy, critic, cv_critic, batch, key, s_beta, m_beta, ready=True, parts=False):
    """Algorithm 3 line 12 re-derived in float64 torch from the thesis / rllab++ / ipg.py's
    docstring: grad J = sum_B grad log pi(a|s) l / |B| + sum_D b grad Qbar(s) / |D| with
    l = (1 - nu) standardize(A_hat - eta A_bar) (lines 4-10, A.4.1), b = nu (no CV), 1 (reparam) or
    (1 - nu) eta + nu (Q-Prop's eta; off-policy: its batch mean). Taylor: A_bar = grad_a Q_w(s, mu) .
    (a - mu), Qbar = Q_w(s, mu_theta(s)); reparam / none: Qbar = mean_m Q_w(s, mu_theta + sigma_theta eps_m).
    The eps are ipg's (split(key, 3) -> k_cv, k_beta, k_eps), as the surrogate fixes them per iteration.
    ``parts``: the two sums' gradients separately, ``(likelihood-ratio term, critic term)``."""
    tt = TorchTree(policy)
    f = torch.tensor(tt.flat, dtype=F64, requires_grad=True)
    tp = tt.tree(f)
    obs, act, adv, mask = (_t(batch[k]) for k in ("obs", "action", "adv", "mask"))
    cq, cv = t_critic(critic), t_critic(cv_critic)
    k_cv, _, k_eps = _split3(key)
    m = cfg.mc_samples
    with torch.no_grad():
        mu0, std0 = t_mu(tp, obs), torch.exp(tp["log_std"])[None, :]
    ones = torch.ones_like(adv)
    abar, eta = torch.zeros_like(adv), ones
    if cfg.cv == "taylor":
        a0 = mu0.clone().requires_grad_(True)
        dq = torch.autograd.grad(t_q(cv, obs, a0).sum(), a0)[0]
        abar = (dq * (act - mu0)).sum(-1)
        eta = {"standard": ones, "conservative": (adv * abar > 0).to(F64),
               "aggressive": torch.sign(adv * abar)}[cfg.eta]
    elif cfg.cv == "reparam":
        e = _t(_eps(k_cv, (m, *act.shape)))
        abar = t_q(cv, obs, act) - torch.stack([t_q(cv, obs, mu0 + std0 * e[j]) for j in range(m)]).mean(0)
    if not ready:
        abar, eta = torch.zeros_like(adv), ones
    sig = adv - eta * abar
    n = mask.sum()
    if cfg.normalize_signal:
        mean = (sig * mask).sum() / n
        std = torch.sqrt((((sig - mean) ** 2) * mask).sum() / n)
        sig = (sig - mean) / (std + 1e-8)
    sig = (1.0 - cfg.nu) * sig
    if cfg.cv == "none":
        b = torch.tensor(cfg.nu, dtype=F64)
    elif cfg.cv == "reparam":
        b = torch.tensor(1.0, dtype=F64)
    else:
        b = (1.0 - cfg.nu) * (eta if cfg.beta == "pi" else (eta * mask).sum() / n) + cfg.nu
    if not ready:
        b = torch.tensor(0.0, dtype=F64)
    sb, mb = _t(s_beta), _t(m_beta)
    logp = t_normal(tp, obs).log_prob(act).sum(-1)
    j_lr = (logp * sig.detach() * mask).sum() / n
    mu_b = t_mu(tp, sb)
    if cfg.cv == "taylor":
        qb = t_q(cq, sb, mu_b)
    else:
        e = _t(_eps(k_eps, (m, sb.shape[0], ACT)))
        qb = torch.stack([t_q(cq, sb, mu_b + torch.exp(tp["log_std"])[None, :] * e[j]) for j in range(m)]).mean(0)
    j_an = (b * qb * mb).sum() / mb.sum()
    if parts:
        return tuple(torch.autograd.grad(j, f, retain_graph=True)[0].numpy() for j in (j_lr, j_an))
    return torch.autograd.grad(j_lr + j_an, f)[0].numpy()


N_B = 12  # padded batch: 9 real rows, 3 padding


def _tiny_cfg(**kw) -> IPGConfig:
    return IPGConfig(policy_hidden=(8,), critic_hidden=(8, 8), batch_size=N_B, **kw)


@functools.cache
def _tiny_problem(n=N_B, n_real=9):
    """Policy, a critic and a CV critic (both random, O(1)), a padded batch (n_real valid rows) and a
    replay of capacity 10 holding 7 rows (distinct obs; ptr 7, size 7) for beta = last / rand."""
    policy = _policy(40, log_std=(-0.3, 0.2))
    critic, cv_critic = _critic(41), _critic(42)
    obs = _normal(43, n, OBS)
    act = _sample_actions(policy, obs, _normal(44, n, ACT))
    mask = (jnp.arange(n) < n_real).astype(jnp.float32)
    adv = (2.0 * _normal(45, n) + 0.5) * mask
    batch = {"obs": obs, "action": act, "adv": adv, "mask": mask}
    robs = np.asarray(_normal(46, 7, OBS, scale=1.5))
    data = {k: np.zeros((10, *shape), np.float32) for k, (shape, _) in transition_spec(OBS, ACT).items()}
    data["obs"][:7] = robs
    rb = Replay({k: jnp.asarray(v) for k, v in data.items()}, jnp.asarray(7, jnp.int32), jnp.asarray(7, jnp.int32))
    return policy, critic, cv_critic, batch, rb, robs, jax.random.PRNGKey(47)


SURR_CASES = (
    [("none", "standard", nu, "pi", True, True, 1) for nu in (0.0, 0.2, 1.0)]
    + [("taylor", "standard", nu, "pi", True, True, 1) for nu in (0.0, 0.2, 1.0)]
    + [("taylor", "conservative", 0.0, "pi", True, True, 1), ("taylor", "conservative", 0.2, "pi", True, True, 1),
       ("taylor", "aggressive", 0.2, "pi", True, True, 1)]
    + [("reparam", "standard", nu, "pi", True, True, 1) for nu in (0.0, 0.2, 1.0)]
    + [("taylor", "standard", 0.2, "pi", False, True, 1), ("reparam", "standard", 0.2, "pi", False, True, 1),
       ("reparam", "standard", 0.2, "pi", True, True, 3),
       ("taylor", "conservative", 0.0, "last", True, True, 1), ("taylor", "aggressive", 0.2, "last", True, True, 1),
       ("reparam", "standard", 0.2, "last", True, True, 1), ("none", "standard", 1.0, "last", True, True, 1),
       ("taylor", "conservative", 0.0, "rand", True, True, 1),
       ("taylor", "conservative", 0.2, "pi", True, False, 1)]
)


def _surr_cfg(case) -> tuple[IPGConfig, bool]:
    cv, eta, nu, beta, normalize, ready, m = case
    return _tiny_cfg(cv=cv, eta=eta, nu=nu, beta=beta, beta_size=(0 if beta == "pi" else N_B),
                     normalize_signal=normalize, mc_samples=m), ready


@functools.cache
def _surr_results() -> dict:
    """For every case: the captured surrogate's gradient at theta_old, its mean KL at another policy and at
    theta_old, all in ONE compiled call (21 eager warm-ups or compiles cost more)."""
    policy, critic, cv_critic, batch, rb, _, key = _tiny_problem()

    def run(policy, other, critic, cv_critic, rb, batch, key):
        out = []
        for case in SURR_CASES:
            cfg, ready = _surr_cfg(case)
            box = _capture_surrogate(cfg, policy, critic, cv_critic, rb, batch, key, ready)
            out.append((ravel_pytree(jax.grad(box["loss"])(policy))[0], box["mean_kl"](other), box["mean_kl"](policy)))
        return out

    res = _jit(run)(policy, _policy(13, log_std=(0.1, 0.0)), critic, cv_critic, rb, batch, key)
    return {case: tuple(np.asarray(x, np.float64) for x in r) for case, r in zip(SURR_CASES, res, strict=True)}


@pytest.mark.parametrize("case", SURR_CASES, ids=lambda c: "-".join(map(str, c)))
def test_surrogate_gradient_matches_torch_line12(case):
    """The gradient at theta_old of the surrogate that ipg.policy_update hands to TRPO (captured, not
    rebuilt) equals -(Algorithm 3 line 12) re-derived in torch (:func:`torch_line12`), for every CV,
    Q-Prop's eta variants, nu in {0, 0.2, 1}, beta in {pi, last, rand}, with and without the
    standardization (A.4.1), m > 1 reparameterized samples, padding rows, and critic_ready False
    (every critic term off). "last" asks for 12 states of a replay holding 7 (newest first, the rest masked);
    "rand" uses ipg.beta_states' own draw (its validity is tested below). Also: the captured mean KL
    is the masked batch mean of KL(pi_old || pi) (torch)."""
    cfg, ready = _surr_cfg(case)
    beta = cfg.beta
    policy, critic, cv_critic, batch, rb, robs, key = _tiny_problem()
    g_jax, kl_other, kl_self = _surr_results()[case]
    if beta == "pi":
        s_beta, m_beta = np.asarray(batch["obs"]), np.asarray(batch["mask"])
    elif beta == "last":  # 12 requested, 7 held: rows 6..0 newest first, then 5 invalid ones
        s_beta = np.concatenate([robs[::-1], np.zeros((N_B - 7, OBS))])
        m_beta = np.array([1.0] * 7 + [0.0] * (N_B - 7))
    else:
        s_beta, m_beta = ipg.beta_states("rand", cfg.n_beta, rb, batch, _split3(key)[1])
    g_t = torch_line12(cfg, policy, critic, cv_critic, batch, key, s_beta, m_beta, ready)
    assert np.linalg.norm(g_t) > 1e-3
    np.testing.assert_allclose(g_jax, -g_t, rtol=1e-4, atol=2e-5 * np.abs(g_t).max())
    # the KL the step is constrained by: the masked batch mean, zero at theta_old
    other = _policy(13, log_std=(0.1, 0.0))
    tp0 = TorchTree(policy).tree(torch.tensor(TorchTree(policy).flat))
    tp1 = TorchTree(other).tree(torch.tensor(TorchTree(other).flat))
    o, w = _t(batch["obs"]), _t(batch["mask"])
    kl = torch.distributions.kl_divergence(t_normal(tp0, o), t_normal(tp1, o)).sum(-1)
    np.testing.assert_allclose(float(kl_other), float((kl * w).sum() / w.sum()), rtol=1e-5)
    assert abs(float(kl_self)) < 1e-7


def test_policy_update_step_is_natural_gradient_direction():
    """Through the real TRPO step (no capture): ipg.policy_update moves theta along (F + d I)^-1 g with
    g = line 12 in torch and F the explicit Fisher of test 1 on the batch's valid rows (rllab++:
    x = H^-1 g by CG; here cg_iters >= dim and a small step so the accepted candidate is exactly a
    positive multiple of x). Direction cosine > 0.999; KL of the step <= step_size."""
    n = 64
    cfg = IPGConfig(policy_hidden=(4,), critic_hidden=(8, 8), batch_size=n, cv="taylor", nu=0.2,
                    step_size=1e-4, cg_iters=60, cg_damping=0.05)
    policy = _policy(14, hidden=(4,), log_std=(-0.3, 0.2))
    critic, cv_critic = _critic(15), _critic(16)
    obs = _normal(17, n, OBS)
    act = _sample_actions(policy, obs, _normal(18, n, ACT))
    mask = (jnp.arange(n) < 56).astype(jnp.float32)
    batch = {"obs": obs, "action": act, "adv": _normal(19, n) * mask, "mask": mask}
    rb = replay_init(transition_spec(OBS, ACT), 1)
    key = jax.random.PRNGKey(12)
    update = _jit(lambda *a: ipg.policy_update(cfg, *a))
    new, metrics = update(policy, critic, cv_critic, rb, batch, key, jnp.asarray(True))
    assert float(metrics["accepted"]) == 1.0 and 0.0 < float(metrics["kl"]) <= cfg.step_size
    step = np.asarray(ravel_pytree(new)[0] - ravel_pytree(policy)[0], np.float64)
    g = torch_line12(cfg, policy, critic, cv_critic, batch, key, np.asarray(obs), np.asarray(mask))
    fisher = explicit_fisher(policy, obs, np.asarray(mask))
    nat = np.linalg.solve(fisher + cfg.cg_damping * np.eye(len(g)), g)
    assert _cos(step, nat) > 0.999, _cos(step, nat)
    assert _cos(step, g) < 0.99  # the natural direction is not the plain gradient here (the check is not vacuous)



TERM_CASES = (("taylor", "conservative", 0.2, "pi", True, True, 1), ("reparam", "standard", 0.2, "last", True, True, 1),
              ("none", "standard", 0.0, "pi", True, True, 1), ("none", "standard", 1.0, "last", True, True, 1))


def test_policy_update_logs_each_terms_gradient_norm_and_cosine():
    """ipg.policy_update's metrics lr_grad_norm, critic_grad_norm and grad_cos (the effective nu
    measured) are the Euclidean norms of line 12's two sums at theta_old, (1/ET) sum grad log pi l and
    (b/M) sum grad Qbar_w, and their cosine, against the float64 torch split of :func:`torch_line12`:
    Q-Prop's Taylor CV with conservative eta at nu = 0.2, the reparameterized CV with "last" beta states,
    TRPO (critic term 0: norm 0, cosine 0) and nu = 1 (likelihood-ratio term 0). The metrics are taken at
    theta_old, so the TRPO step is replaced by _capture_surrogate's recorder (one compile for the four
    cases; the real step costs a compile each and does not enter these values)."""
    policy, critic, cv_critic, batch, rb, robs, key = _tiny_problem()
    cfgs = [_surr_cfg(c) for c in TERM_CASES]

    def run(*a):
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(trpo, "trust_region_step", _record_step)
            return [ipg.policy_update(cfg, *a, jnp.asarray(ready))[1] for cfg, ready in cfgs]

    metrics = _jit(run)(policy, critic, cv_critic, rb, batch, key)
    for case, (cfg, ready), m in zip(TERM_CASES, cfgs, metrics, strict=True):
        if cfg.beta == "pi":
            s_beta, m_beta = np.asarray(batch["obs"]), np.asarray(batch["mask"])
        else:  # 12 requested, 7 held: rows 6..0 newest first, then 5 invalid ones
            s_beta = np.concatenate([robs[::-1], np.zeros((N_B - 7, OBS))])
            m_beta = np.array([1.0] * 7 + [0.0] * (N_B - 7))
        g_lr, g_q = torch_line12(cfg, policy, critic, cv_critic, batch, key, s_beta, m_beta, ready, parts=True)
        n_lr, n_q = np.linalg.norm(g_lr), np.linalg.norm(g_q)
        got = [float(m[k]) for k in ("lr_grad_norm", "critic_grad_norm", "grad_cos")]
        want = [n_lr, n_q, _cos(g_lr, g_q) if n_lr > 0 and n_q > 0 else 0.0]
        np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-6, err_msg=str(case))
        assert (n_q == 0.0) == (cfg.cv == "none" and cfg.nu == 0.0) and (n_lr == 0.0) == (cfg.nu == 1.0), case
    assert all(0.05 < abs(float(m["grad_cos"])) < 0.99 for m in metrics[:2])  # not degenerate where both terms act

# ----------------------------------------------------------------------------- 6: unbiasedness


C_TARGET = np.array([[0.8, -0.5], [0.3, 0.9], [-0.6, 0.2]], np.float32)
BANDIT_CASES = (("taylor", 0.0, True), ("reparam", 0.0, True), ("none", 0.5, False))
K_BATCHES, N_BANDIT = 25, 1000


@functools.cache
def _bandit_estimates():
    """K_BATCHES batches of a one-step contextual bandit r(s, a) = -|a - C^T s|^2 (so Q = r and
    A_hat = Q - V exactly, V(s) = -|mu(s) - C^T s|^2 - sum sigma^2). Per batch and per BANDIT_CASES
    config: the gradient of J that ipg.policy_update's surrogate implies (minus its captured loss
    gradient); and the batch states. The same batches serve every config (one compiled call per batch)."""
    policy = _policy(21, hidden=(4,), log_std=(-0.5, -0.2))
    critic = _critic(22)
    cfgs = [IPGConfig(policy_hidden=(4,), critic_hidden=(8, 8), batch_size=N_BANDIT, cv=cv, nu=nu,
                      normalize_signal=False) for cv, nu, _ in BANDIT_CASES]
    c = jnp.asarray(C_TARGET)
    rb = replay_init(transition_spec(OBS, ACT), 1)

    @_jit
    def one(k):
        ks, ka, ku = jax.random.split(k, 3)
        s = jax.random.normal(ks, (N_BANDIT, OBS))
        mu, std = trpo.policy_mean(policy, s), jnp.exp(policy["log_std"])[None, :]
        a = mu + std * jax.random.normal(ka, (N_BANDIT, ACT))
        tgt = s @ c
        adv = -jnp.sum((a - tgt) ** 2, -1) + jnp.sum((mu - tgt) ** 2, -1) + jnp.sum(std ** 2)
        batch = {"obs": s, "action": a, "adv": adv, "mask": jnp.ones((N_BANDIT,), jnp.float32)}
        gs = [-ravel_pytree(jax.grad(_capture_surrogate(cfg, policy, critic, critic, rb, batch, ku)["loss"])(policy))[0]
              for cfg in cfgs]
        return jnp.stack(gs), s

    out = [one(k) for k in jax.random.split(jax.random.PRNGKey(23), K_BATCHES)]
    est = np.stack([np.asarray(g, np.float64) for g, _ in out], 1)  # (config, batch, dim)
    return policy, est, np.stack([np.asarray(s, np.float64) for _, s in out])


def _true_gradients(policy, states: np.ndarray) -> np.ndarray:
    """grad_theta of mean_s V_theta(s), V = E_pi r = -|mu(s) - C^T s|^2 - sum sigma^2, per batch (torch)."""
    tt = TorchTree(policy)
    out = []
    for s in states:
        f = torch.tensor(tt.flat, dtype=F64, requires_grad=True)
        tp = tt.tree(f)
        o = _t(s)
        v = -((t_mu(tp, o) - o @ _t(C_TARGET)) ** 2).sum(-1) - torch.exp(2.0 * tp["log_std"]).sum()
        out.append(torch.autograd.grad(v.mean(), f)[0].numpy())
    return np.stack(out)


@pytest.mark.parametrize("case", range(len(BANDIT_CASES)), ids=lambda i: "-".join(map(str, BANDIT_CASES[i])))
def test_estimator_unbiased_with_cv_biased_with_nu(case):
    """Eqs. 4.3-4.5 / Theorem 2: with beta = pi, nu = 0 and no standardization, the CV estimator
    mean(grad log pi (A_hat - A_bar)) + mean(grad Qbar_w) is unbiased for the exact policy gradient
    whatever Q_w is (here a random, wrong critic) -- for Q-Prop's Taylor CV (eta = 1) and the
    reparameterized CV (unbiased over eps too). With nu > 0 and no CV the critic's error enters with
    weight nu (the nu delta / (1 - gamma) term of Theorem 2): biased (z ~ 60 here). Monte Carlo over
    25 batches of 1000 one-step bandit samples; z = |mean(estimate - exact)| / standard error per
    coordinate (unbiased cases: max z ~ 1.5 over the 34 coordinates; threshold 4.5 / 10)."""
    cv, nu, unbiased = BANDIT_CASES[case]
    policy, est, states = _bandit_estimates()
    diff = est[case] - _true_gradients(policy, states)
    se = diff.std(0, ddof=1) / np.sqrt(len(diff))
    z = np.abs(diff.mean(0)) / np.maximum(se, 1e-12)
    if unbiased:
        assert z.max() < 4.5, (z.max(), z)
    else:
        assert z.max() > 10.0, (z.max(), z)


# Q-Prop's eta variants (rllab++: eta = 1, conservative 1[A_hat A_bar > 0], aggressive sign) on a
# 1-D Gaussian bandit whose answers are closed forms: one state, pi = N(mu, sigma^2) with mu = 0,
# sigma = 1, r(a) = -(a - c)^2 with c = 0.7 (so A(a) = -(a - c)^2 + c^2 + sigma^2 exactly and the true
# dJ/dmu = 2 c = 1.4), and a deliberately wrong linear critic Q_w(a) = k a, k = 2 (the true slope at mu
# is 1.4). The batches are split so that the standard error comes from the spread of batch means.
ETA_C, ETA_K, ETA_BATCHES, ETA_N = 0.7, 2.0, 128, 12_500  # 1,600,000 samples per eta variant


def _eta_closed_form() -> dict[str, float]:
    """E[dJ/dmu estimate] per eta, by hand. Per sample (x = a - mu = sigma z) Eq. 4.5 at nu = 0, beta = pi
    with Q-Prop's per-sample eta reads g = z / sigma (A - eta k x) + eta k (the analytic term's weight is eta,
    ipg.py's docstring), so E[g] - dJ/dmu = k E[eta (1 - z^2)], 0 for eta = 1 since E[1 - z^2] = 0. With
    k > 0, conservative eta = 1[x A(x) > 0] = 1 on (-inf, r-) and (0, r+), r+- = c +- sqrt(c^2 + sigma^2) the
    roots of A; int_l^u (1 - z^2) phi(z) dz = u phi(u) - l phi(l) gives the bias k (z+ phi(z+) + z- phi(z-)),
    z+- = r+- / sigma; aggressive eta = 2 conservative - 1 has twice that bias."""
    from scipy.stats import norm

    sigma = 1.0
    zp, zm = (ETA_C + np.sqrt(ETA_C ** 2 + sigma ** 2)) / sigma, (ETA_C - np.sqrt(ETA_C ** 2 + sigma ** 2)) / sigma
    bias = ETA_K * (zp * norm.pdf(zp) + zm * norm.pdf(zm))
    return {"standard": 2 * ETA_C, "conservative": 2 * ETA_C + bias, "aggressive": 2 * ETA_C + 2 * bias}


@functools.cache
def _eta_bandit_estimates() -> np.ndarray:
    """(ETA_BATCHES, 3) estimates of dJ/dmu for eta standard / conservative / aggressive: minus the gradient
    of the surrogate ipg.policy_update builds (captured, Q-Prop's Taylor CV, nu = 0, beta = pi, no
    standardization) with respect to mu's bias, the same samples for all three."""
    policy = {"mean": [{"w": jnp.zeros((1, 1), jnp.float32), "b": jnp.zeros((1,), jnp.float32)}],
              "log_std": jnp.zeros((1,), jnp.float32)}  # mu(s) = 0 s + 0, sigma = 1
    # ipg.q_init's layout with one hidden unit that is always 0 (zero weights): Q_w(s, a) = k a
    critic = [{"w": jnp.zeros((1, 1), jnp.float32), "b": jnp.zeros((1,), jnp.float32)},
              {"w": jnp.asarray([[0.0], [ETA_K]], jnp.float32), "b": jnp.zeros((1,), jnp.float32)}]
    rb = replay_init(transition_spec(1, 1), 1)
    cfgs = [IPGConfig(policy_hidden=(), critic_hidden=(1,), batch_size=ETA_N, cv="taylor", eta=eta, nu=0.0,
                      beta="pi", normalize_signal=False) for eta in ("standard", "conservative", "aggressive")]

    @_jit
    def one(k):
        a = jax.random.normal(k, (ETA_N, 1))  # mu + sigma eps
        adv = -(a[:, 0] - ETA_C) ** 2 + ETA_C ** 2 + 1.0  # exact A(a) = r(a) - V, V = -c^2 - sigma^2
        batch = {"obs": jnp.zeros((ETA_N, 1)), "action": a, "adv": adv, "mask": jnp.ones((ETA_N,))}
        return jnp.stack([-jax.grad(_capture_surrogate(cfg, policy, critic, critic, rb, batch, k)["loss"])(policy)
                          ["mean"][0]["b"][0] for cfg in cfgs])

    return np.stack([np.asarray(one(k), np.float64) for k in jax.random.split(jax.random.PRNGKey(48), ETA_BATCHES)])


def test_qprop_conservative_and_aggressive_eta_are_biased_standard_is_not():
    """Q-Prop's conservative eta (the qprop-* presets; rllab++'s "adapt1") and aggressive eta are biased even at
    beta = pi, nu = 0 without the standardization, with a wrong critic; eta = 1 is not (Eq. 4.5).
    Known answers (:func:`_eta_closed_form`): true dJ/dmu 1.4; standard 1.4; conservative 1.2795 (bias
    -0.1205); aggressive 1.1591 (-0.2409). Measured through ipg.policy_update's surrogate with 1,600,000
    samples: 1.4047 +- 0.0027, 1.2810 +- 0.0020, 1.1573 +- 0.0020; paired biases -0.1237 +- 0.0014 and
    -0.2474 +- 0.0027 (with 4,000,000 samples, 640 x 6,250: 1.4001 +- 0.0017, 1.2798 +- 0.0012,
    1.1596 +- 0.0013).

    Tolerances: se = std of the 128 batch means / sqrt(128) (that std is itself known to about +-6%, and a
    batch mean of 12,500 samples is near normal), and each check is at 4 se (a false failure about once
    in 10^4 runs). The conservative and aggressive biases are taken against standard eta on the same
    samples (paired: se 0.0014 / 0.0027, against 0.0020 unpaired). The test fails if the bias vanishes
    (conservative == standard: 0 is about 85 paired se from -0.1205) or drifts: the paired bias must lie
    within 4 se (+-0.0056, i.e. in about [-0.126, -0.115]) of the closed form, and 4 se is asserted to be
    under 10% of the bias, so the check stays sharp."""
    exact = _eta_closed_form()
    g = _eta_bandit_estimates()
    n = len(g)
    mean, se = g.mean(0), g.std(0, ddof=1) / np.sqrt(n)
    d = g[:, 1:] - g[:, :1]
    print(f"\n{n * ETA_N} samples, dJ/dmu (true 1.4): " + ", ".join(
        f"{eta} {m:.4f} +- {s:.4f} (exact {exact[eta]:.4f})" for eta, m, s in zip(exact, mean, se, strict=True))
        + "; paired biases " + ", ".join(f"{x:.4f} +- {y:.4f}" for x, y in zip(d.mean(0), d.std(0, ddof=1) / np.sqrt(n),
                                                                                strict=True)))
    assert abs(mean[0] - exact["standard"]) <= 4 * se[0], (mean, se)  # standard eta: unbiased
    for j, eta in ((1, "conservative"), (2, "aggressive")):
        d = g[:, j] - g[:, 0]
        bias, se_d = d.mean(), d.std(ddof=1) / np.sqrt(n)
        want = exact[eta] - exact["standard"]
        assert 4 * se_d < 0.1 * abs(want), (eta, se_d)  # the check can tell the bias from 0 and from 1.1x
        assert abs(bias - want) <= 4 * se_d, (eta, bias, want, se_d)
        assert abs(mean[j] - exact[eta]) <= 4 * se[j], (eta, mean[j], exact[eta], se[j])
    np.testing.assert_allclose(exact["conservative"], 1.2795, atol=1e-4)  # the numbers README.md quotes


# ----------------------------------------------------------------------------- 7: Table 4.1 presets


def test_presets_are_table_4_1_points():
    """hparams.METHODS / ipg_config encode Table 4.1-4.2 and Figs. 4.1-4.2: TRPO nu = 0 without CV
    (and no beta != pi row: "N.A."), Q-Prop nu = 0 with the Taylor CV (conservative eta, the Q-Prop paper's TR-c-Q-Prop),
    IPG-nu=0.2 / IPG-cv-nu=0.2 (reparameterized CV, A.4.1) / IPG-nu=1 with beta pi and rand, Fig. 4.1's
    beta variants and the OU run; A.4.1's per-domain step size and critic lr; Humanoid batch 10000."""
    c = ipg_config("Ant-v5", "trpo-pi")
    assert (c.nu, c.cv, c.beta) == (0.0, "none", "pi") and not c.uses_critic
    c = ipg_config("Ant-v5", "qprop-pi")
    assert (c.nu, c.cv, c.eta, c.beta) == (0.0, "taylor", "conservative", "pi") and c.uses_critic
    # standard-eta Q-Prop: a named option, the same point but eta, outside Table 4.2's grid
    from papers.qprop_ipg import experiments  # the grids (imports the task registry; only this test needs it)

    for beta in ("pi", "rand"):
        c = ipg_config("Ant-v5", f"qprop_standard-{beta}")
        assert c == ipg_config("Ant-v5", f"qprop-{beta}", eta="standard")
    assert not any(m.startswith("qprop_standard") for m in experiments.TABLE_4_2_METHODS)
    assert set(experiments.TABLE_4_2_METHODS) == {f"{r}-{b}" for r in TABLE_4_2_ROWS for b in ("pi", "rand")} - {"trpo-rand"}
    c = ipg_config("Ant-v5", "ipg_nu1-pi")
    assert (c.nu, c.cv, c.beta) == (1.0, "none", "pi")
    c = ipg_config("Ant-v5", "ipg_cv_nu0.2-rand")
    assert (c.nu, c.cv, c.beta) == (0.2, "reparam", "rand") and c.mc_samples == 1
    assert (ipg_config("Ant-v5", "ipg_nu0.2-pi").nu, ipg_config("Ant-v5", "ipg_nu0.2-pi").cv) == (0.2, "none")
    assert "trpo-rand" not in METHODS
    for name, beta, size in (("ipg_beta_rand05000", "rand", 5000), ("ipg_beta_rand30000", "rand", 30000),
                             ("ipg_beta_last30000", "last", 30000)):
        c = ipg_config("HalfCheetah-v5", name)
        assert (c.nu, c.cv, c.eta, c.beta, c.n_beta) == (0.0, "taylor", "conservative", beta, size)
    c = ipg_config("Ant-v5", "ipg_nu1-ou")
    assert (c.nu, c.exploration) == (1.0, "ou")
    assert ipg_config("HalfCheetah-v5", "qprop-pi").n_beta == 5000  # "last05000" = Q-Prop
    for task, ss, lr in (("HalfCheetah-v5", 0.1, 1e-4), ("Humanoid-v5", 0.1, 1e-4), ("Ant-v5", 0.01, 1e-4),
                         ("Walker2d-v5", 0.01, 1e-3)):
        c = ipg_config(task, "qprop-pi")
        assert (c.step_size, c.critic_lr) == (ss, lr)
    assert ipg_config("Humanoid-v5", "trpo-pi").batch_size == 10_000 and set(DOMAINS) >= {"Ant-v5"}


@functools.cache
def _surr_grad(cfg: IPGConfig):
    """(policy, critic, cv_critic, replay, batch, key) -> flat gradient at theta_old of the captured
    surrogate, compiled once per config."""
    def grad(policy, critic, cv_critic, rb, batch, key):
        return ravel_pytree(jax.grad(_capture_surrogate(cfg, policy, critic, cv_critic, rb, batch, key)["loss"])(policy))[0]
    jitted = _jit(grad)
    return lambda *a: np.asarray(jitted(*a), np.float64)


def _preset(method, **kw):
    return ipg_config("HalfCheetah-v5", method, policy_hidden=(8,), critic_hidden=(8, 8), batch_size=N_B, **kw)


def test_trpo_preset_is_plain_likelihood_ratio_gradient():
    """Table 4.1 row 1 (TRPO = nu 0, no CV): the trpo-pi surrogate's gradient is the plain likelihood
    ratio gradient mean(grad log pi * standardized A_hat) (torch), and the critic has no influence
    (other critic params: bitwise the same gradient)."""
    cfg = _preset("trpo-pi")
    policy, critic, cv_critic, batch, rb, _, key = _tiny_problem()
    g = _surr_grad(cfg)(policy, critic, cv_critic, rb, batch, key)
    g2 = _surr_grad(cfg)(policy, _critic(7), _critic(8), rb, batch, key)
    np.testing.assert_array_equal(g, g2)
    tt = TorchTree(policy)
    f = torch.tensor(tt.flat, dtype=F64, requires_grad=True)
    obs, act, adv, mask = (_t(batch[k]) for k in ("obs", "action", "adv", "mask"))
    valid = mask > 0
    a = adv[valid]
    a = (a - a.mean()) / (a.std(unbiased=False) + 1e-8)
    logp = t_normal(tt.tree(f), obs[valid]).log_prob(act[valid]).sum(-1)
    g_lr = torch.autograd.grad((logp * a).mean(), f)[0].numpy()
    np.testing.assert_allclose(g, -g_lr, rtol=1e-4, atol=2e-5 * np.abs(g_lr).max())


def test_ipg_nu1_preset_depends_only_on_critic_and_beta_states():
    """Table 4.1 row 3 (nu = 1): the ipg_nu1-pi gradient ignores A_hat and the actions (changing them
    changes nothing) but depends on the critic Q_w and on the beta states (here the batch states)."""
    cfg = _preset("ipg_nu1-pi")
    policy, critic, cv_critic, batch, rb, _, key = _tiny_problem()
    grad = lambda c, b: _surr_grad(cfg)(policy, c, cv_critic, rb, b, key)  # noqa: E731
    g = grad(critic, batch)
    assert np.linalg.norm(g) > 1e-3
    other = {**batch, "adv": -3.0 * batch["adv"] + 1.0, "action": batch["action"] + 0.7}
    np.testing.assert_array_equal(g, grad(critic, other))
    assert _cos(g, grad(_critic(77), batch)) < 0.99
    moved = {**batch, "obs": batch["obs"] + 0.5}
    assert np.linalg.norm(grad(critic, moved) - g) > 1e-3 * np.linalg.norm(g)


def test_qprop_preset_uses_taylor_cv():
    """Table 4.1 row 2 (Q-Prop = nu 0 with the CV; conservative eta): qprop-pi's gradient depends on
    the CV critic (through A_bar and eta) and equals the torch line 12 with taylor / conservative."""
    cfg = _preset("qprop-pi")
    assert (cfg.nu, cfg.cv, cfg.eta) == (0.0, "taylor", "conservative")
    policy, critic, cv_critic, batch, rb, _, key = _tiny_problem()
    g = _surr_grad(cfg)(policy, critic, cv_critic, rb, batch, key)
    g_other = _surr_grad(cfg)(policy, critic, _critic(5), rb, batch, key)
    assert np.linalg.norm(g - g_other) > 1e-3 * np.linalg.norm(g)
    g_t = torch_line12(cfg, policy, critic, cv_critic, batch, key, np.asarray(batch["obs"]), np.asarray(batch["mask"]))
    np.testing.assert_allclose(g, -g_t, rtol=1e-4, atol=2e-5 * np.abs(g_t).max())


# ----------------------------------------------------------------------------- 8: GAE and the baseline


def _loop_discount(x, d):
    out, acc = np.zeros(len(x)), 0.0
    for t in reversed(range(len(x))):
        acc = x[t] + d * acc
        out[t] = acc
    return out


def test_gae_and_discount_cumsum_match_loops():
    """ipg.discount_cumsum is y_t = sum_k d^k x_{t+k}; ipg.gae is GAE(lambda) (A.4.1; Schulman et al. 2016):
    delta_t = r_t + gamma V_{t+1} - V_t with V = 0 after the path's end, A_t = delta_t + gamma lambda A_{t+1}."""
    rng = np.random.default_rng(8)
    for T in (1, 2, 17):
        r, v = rng.standard_normal(T), rng.standard_normal(T)
        np.testing.assert_allclose(ipg.discount_cumsum(r, 0.9), _loop_discount(r, 0.9), rtol=1e-12, atol=1e-12)
        for gamma, lam in ((0.99, 0.97), (0.9, 0.0), (0.8, 1.0)):
            adv, nxt = np.zeros(T), 0.0
            for t in reversed(range(T)):
                v_next = v[t + 1] if t + 1 < T else 0.0
                nxt = r[t] + gamma * v_next - v[t] + gamma * lam * nxt
                adv[t] = nxt
            np.testing.assert_allclose(ipg.gae(r, v, gamma, lam), adv, rtol=1e-10, atol=1e-12)


def test_fit_baseline_is_ridge_regression():
    """ipg.fit_baseline (rllab++: rllab's linear feature baseline, ridge 1e-5) equals numpy lstsq of
    the stacked ridge system [X; sqrt(reg) I] w = [y; 0] on the features [clip(o, +-10), clip(o)^2, t/100,
    (t/100)^2, (t/100)^3, 1] (rllab squares the clipped observation) and the discounted returns."""
    rng = np.random.default_rng(9)
    paths = []
    for T in (30, 45, 12):
        obs = rng.standard_normal((T, OBS)) * 4.0
        obs[0, 0] = 25.0  # exercises the clip
        paths.append({"obs": obs, "t": np.arange(T), "reward": rng.standard_normal(T)})
    gamma = 0.95
    feats = []
    for p in paths:
        o = np.clip(p["obs"], -10, 10)
        al = np.arange(len(p["reward"]))[:, None] / 100.0
        feats.append(np.concatenate([o, o ** 2, al, al ** 2, al ** 3, np.ones_like(al)], 1))
    x = np.concatenate(feats)
    y = np.concatenate([_loop_discount(p["reward"], gamma) for p in paths])
    np.testing.assert_allclose(ipg.baseline_features(paths[0]["obs"], paths[0]["t"]), feats[0], rtol=1e-12)
    for reg in (1e-5, 1.0):
        w = ipg.fit_baseline(paths, gamma, reg)
        ref = np.linalg.lstsq(np.concatenate([x, np.sqrt(reg) * np.eye(x.shape[1])]),
                              np.concatenate([y, np.zeros(x.shape[1])]), rcond=None)[0]
        np.testing.assert_allclose(x @ w, x @ ref, rtol=1e-6, atol=1e-6 * np.abs(y).max())
        np.testing.assert_allclose(w, ref, rtol=1e-4, atol=1e-6)
    assert np.abs(ipg.fit_baseline(paths, gamma, 1.0) - ipg.fit_baseline(paths, gamma, 1e-5)).max() > 1e-3


# ----------------------------------------------------------------------------- 9-10: replay


def _rows(n, offset=0):
    i = np.arange(offset, offset + n, dtype=np.float32)
    return {"obs": np.stack([i, -i], 1), "action": (i * 10)[:, None], "reward": i + 0.5,
            "next_obs": np.stack([i + 1, i], 1), "terminated": (i % 2), "truncated": (i % 3 == 0).astype(np.float32)}


_add_one = _jit(replay_add)
_add_batch = _jit(replay_add_batch)


def _sequential(rb, items, mask):
    for j in np.flatnonzero(np.asarray(mask) > 0):
        rb = _add_one(rb, {k: v[j] for k, v in items.items()})
    return rb


def _assert_same_replay(a: Replay, b: Replay):
    assert int(a.ptr) == int(b.ptr) and int(a.size) == int(b.size)
    for k in a.data:
        np.testing.assert_array_equal(np.asarray(a.data[k]), np.asarray(b.data[k]), err_msg=k)


def test_replay_add_batch_equals_sequential_adds():
    """common.replay.replay_add_batch (Algorithm 3 line 1 via ipg.store): masked rows are skipped, kept rows
    land consecutively from ptr with wrap-around, size/ptr advance by the kept count, the result equals
    replay_add of the kept rows one by one; a batch with more kept rows than the capacity keeps its last
    rows (ring order as if added one by one). Also under jit with the buffer donated."""
    spec = {"obs": ((2,), jnp.float32), "action": ((1,), jnp.float32), "reward": ((), jnp.float32),
            "next_obs": ((2,), jnp.float32), "terminated": ((), jnp.float32), "truncated": ((), jnp.float32)}
    rb = _sequential(replay_init(spec, 5), _rows(3, 100), np.ones(3))  # ptr 3, size 3
    items, mask = _rows(6), np.array([1, 0, 1, 1, 0, 1], np.float32)
    got = _add_batch(rb, items, mask)
    assert int(got.ptr) == 2 and int(got.size) == 5
    np.testing.assert_array_equal(np.asarray(got.data["reward"]), [3.5, 5.5, 102.5, 0.5, 2.5])
    _assert_same_replay(got, _sequential(rb, items, mask))
    rng = np.random.default_rng(10)
    add_j = _jit(replay_add_batch, donate_argnums=0)
    for cap, pre, n in ((3, 1, 7), (5, 4, 11), (5, 0, 6)):
        mask = (rng.random(n) < 0.7).astype(np.float32)
        if cap == 3:
            mask[:] = 1.0  # 7 kept rows > capacity 3
        base = _sequential(replay_init(spec, cap), _rows(pre, 50), np.ones(pre))
        expect = _sequential(base, _rows(n), mask)
        _assert_same_replay(_add_batch(base, _rows(n), mask), expect)
        base = _sequential(replay_init(spec, cap), _rows(pre, 50), np.ones(pre))
        _assert_same_replay(add_j(base, _rows(n), mask), expect)
    # 7 rows into capacity 3 from ptr 1: rows 4, 5, 6 survive
    big = _add_batch(_sequential(replay_init(spec, 3), _rows(1, 50), np.ones(1)), _rows(7), np.ones(7))
    assert sorted(np.asarray(big.data["reward"]).tolist()) == [4.5, 5.5, 6.5] and int(big.size) == 3
    nothing = _add_batch(rb, items, np.zeros(6, np.float32))
    _assert_same_replay(nothing, rb)


def test_beta_states_last_and_rand():
    """ipg.beta_states (Algorithm 3 line 11; Fig. 4.1a's "last" and "rand"): "last" returns the M most
    recent replay rows, newest first, with mask 0 on the rows the replay does not hold yet (also after the
    ring wrapped); "rand" draws only valid rows (uniformly: every valid row appears); "pi" is the batch."""
    spec = transition_spec(OBS, ACT)
    rb = replay_init(spec, 6)
    z = lambda n: np.zeros(n, np.float32)  # noqa: E731

    def add(rb, ids):
        ids = np.asarray(ids, np.float32)
        o = np.repeat(ids[:, None], OBS, 1)
        return _add_batch(rb, {"obs": o, "action": np.zeros((len(ids), ACT), np.float32), "reward": z(len(ids)),
                               "next_obs": o, "terminated": z(len(ids)), "truncated": z(len(ids))},
                          np.ones(len(ids), np.float32))

    rb = add(rb, [1, 2, 3, 4])
    batch = {"obs": jnp.ones((5, OBS)), "mask": jnp.array([1, 1, 1, 0, 0], jnp.float32)}
    key = jax.random.PRNGKey(0)
    beta_states = _jit(ipg.beta_states, static_argnums=(0, 1))
    s, m = beta_states("last", 6, rb, batch, key)
    np.testing.assert_array_equal(np.asarray(m), [1, 1, 1, 1, 0, 0])
    np.testing.assert_array_equal(np.asarray(s)[:4, 0], [4, 3, 2, 1])
    s, m = beta_states("rand", 400, rb, batch, key)
    counts = np.unique(np.asarray(s)[:, 0], return_counts=True)
    np.testing.assert_array_equal(counts[0], [1, 2, 3, 4])  # never an empty row (obs 0)
    assert counts[1].min() > 60 and np.all(np.asarray(m) == 1.0)
    rb = add(rb, [5, 6, 7, 8])  # wrapped: holds 3..8, newest 8
    s, m = beta_states("last", 6, rb, batch, key)
    np.testing.assert_array_equal(np.asarray(s)[:, 0], [8, 7, 6, 5, 4, 3])
    np.testing.assert_array_equal(np.asarray(m), [1, 1, 1, 1, 1, 1])
    s, m = beta_states("rand", 400, rb, batch, key)
    assert set(np.asarray(s)[:, 0].tolist()) == {3.0, 4.0, 5.0, 6.0, 7.0, 8.0}
    s, m = ipg.beta_states("pi", 6, rb, batch, key)
    np.testing.assert_array_equal(np.asarray(s), np.asarray(batch["obs"]))
    np.testing.assert_array_equal(np.asarray(m), np.asarray(batch["mask"]))


# ----------------------------------------------------------------------------- 11: the critic fit


CHAIN_GAMMA, CHAIN_R = 0.9, (1.0, 2.0, 3.0)


def _chain_replay(policy, actions: str) -> tuple[Replay, np.ndarray, np.ndarray, np.ndarray]:
    """A deterministic chain A -> B -> C -> D (states: 4 fixed points of R^3) as replay rows, 64 per edge:
    A -> B (r 1), B -> C (r 2; half of these rows end an episode at the time limit: truncated = 1,
    terminated = 0), C -> D (r 3, terminated = 1). ``actions``: "mu" (a = mu(s), so the bootstrap points
    (s', mu(s')) are data points) or "fixed" (one random action per state, away from mu). Capacity 256,
    size 192: the 64 rows past ``size`` hold reward 1e3 and must never be sampled. Returns the replay,
    the states, mu at the states and the actions at the states."""
    states = np.asarray(_normal(60, 4, OBS), np.float32)
    mu = np.asarray(_jit(trpo.policy_mean)(policy, jnp.asarray(states)))
    act = mu if actions == "mu" else np.random.default_rng(61).uniform(-1.0, 1.0, (4, ACT)).astype(np.float32)
    per, cap = 64, 256
    src = np.repeat([0, 1, 2], per)
    trunc = np.zeros(3 * per, np.float32)
    trunc[per:per + per // 2] = 1.0

    def pad(x, fill):
        out = np.full((cap, *np.shape(x)[1:]), fill, np.float32)
        out[:len(x)] = x
        return jnp.asarray(out)

    data = {"obs": pad(states[src], 0.5), "action": pad(act[src], 0.5), "reward": pad(np.asarray(CHAIN_R)[src], 1e3),
            "next_obs": pad(states[src + 1], 0.5), "terminated": pad((src == 2).astype(np.float32), 0.0),
            "truncated": pad(trunc, 0.0)}
    return Replay(data, jnp.asarray(3 * per, jnp.int32), jnp.asarray(3 * per, jnp.int32)), states, mu, act


def _chain_fit(cfg: IPGConfig, policy, params, target, rb, states, act, steps: int):
    """ipg.fit_critic from (params, target) on the chain; returns its mean loss and Q_w(s, act(s))."""
    c0 = ipg.CriticState(params, target, optax.adam(cfg.critic_lr).init(params))

    @_jit
    def run(c0, k):
        c1, mean_loss = ipg.fit_critic(c0, policy, rb, k, cfg, steps)
        return mean_loss, ipg.q_value(c1.params, jnp.asarray(states), jnp.asarray(act))

    return (np.asarray(x, np.float64) for x in run(c0, jax.random.PRNGKey(63)))


def test_fit_critic_bootstraps_through_target_at_mu_except_on_termination():
    """ipg.fit_critic / ipg.critic_loss (Algorithm 3 line 2; A.4.1: DDPG's Q fitting, Eqs. 2.28-2.29, target
    tau, minibatch 64; rllab++'s critic target: y = r + gamma (1 - done) Q'(s', mean action of the current policy at
    s'), a time-limit end is not terminal) on the chain of :func:`_chain_replay`, two known answers:

    1. frozen target (tau = 1e-9, Q' a fixed critic unlike Q_w, strongly action-dependent): Q_w fits the
       one-step targets Q_w(A) = 1 + gamma Q'(B, mu(B)), Q_w(B) = 2 + gamma Q'(C, mu(C)) (truncated rows
       included) and Q_w(C) = 3. Fails if the bootstrap is dropped, applied at the terminal (C -> D), cut at
       the time limit, taken through the online Q_w instead of Q', or at another action than mu(s') (0, or
       the row's own action): each alternative moves a value by > 0.3 (asserted), the tolerance is 0.05.
    2. tracking target (tau = 0.05, Q' = Q_w at the start, a = mu(s)): the fit reaches the chain's exact
       Q^pi: Q(C) = 3, Q(B) = 2 + 0.9 * 3 = 4.7, Q(A) = 1 + 0.9 * 4.7 = 5.23 (truncation as terminal
       would give Q(B) = 3.35; no target update, Q(A) ~ 1).
    Rows past the replay's ``size`` (reward 1e3) are never drawn: one drawn row adds about 1e6 / 64 /
    steps >= 7 to the mean loss, which stays below 3 (measured: 0.08 and 0.05)."""
    g = CHAIN_GAMMA
    policy = _policy(62, hidden=(4,))
    hidden = (32, 32)
    q0 = _critic(64, hidden=hidden, scale=0.01)  # ipg.critic_init's layout, built without a compile
    ref = jax.eval_shape(lambda k: ipg.q_init(k, OBS, ACT, hidden), jax.random.PRNGKey(0))
    assert [x.shape for x in jax.tree_util.tree_leaves(ref)] == [x.shape for x in jax.tree_util.tree_leaves(q0)]

    # 1. frozen target: a fixed critic whose action rows are scaled up (action-dependent) and offset by -4
    target = _critic(65, hidden=hidden, scale=3.0)
    target[1]["w"] = target[1]["w"].at[hidden[0]:].multiply(10.0)
    target[2]["b"] = target[2]["b"] - 4.0
    rb, states, mu, act = _chain_replay(policy, "fixed")
    qt = _jit(ipg.q_value)
    q_t = lambda a: np.asarray(qt(target, jnp.asarray(states), jnp.asarray(a)), np.float64)  # noqa: E731
    at_mu, at_zero, at_own = q_t(mu), q_t(np.zeros_like(mu)), q_t(np.roll(act, 1, 0))  # own: row s's action at s'
    want = np.array([CHAIN_R[0] + g * at_mu[1], CHAIN_R[1] + g * at_mu[2], CHAIN_R[2]])
    wrong = {"no bootstrap": np.array(CHAIN_R),
             "terminal bootstraps": want + [0, 0, g * at_mu[3]],
             "time limit terminal": want - [0, 0.5 * g * at_mu[2], 0],
             "online Q_w (the chain's Q)": np.array([1 + g * (2 + g * 3), 2 + g * 3, 3.0]),
             "action 0 at s'": np.array([CHAIN_R[0] + g * at_zero[1], CHAIN_R[1] + g * at_zero[2], CHAIN_R[2]]),
             "row's action at s'": np.array([CHAIN_R[0] + g * at_own[1], CHAIN_R[1] + g * at_own[2], CHAIN_R[2]])}
    for name, w in wrong.items():
        assert np.abs(w - want).max() > 0.3, (name, w, want)  # each bug is visible at the tolerance
    cfg = IPGConfig(critic_hidden=hidden, critic_lr=3e-3, critic_batch=64, critic_tau=1e-9, gamma=g, nu=1.0)
    mean_loss, q = _chain_fit(cfg, policy, q0, target, rb, states, act, 1500)
    assert np.isfinite(mean_loss) and mean_loss < 3.0, mean_loss
    np.testing.assert_allclose(q[:3], want, atol=0.05)

    # 2. tracking target from Q' = Q_w: the exact Q of the chain
    rb, states, mu, act = _chain_replay(policy, "mu")
    cfg = IPGConfig(critic_hidden=hidden, critic_lr=3e-3, critic_batch=64, critic_tau=0.05, gamma=g, nu=1.0)
    mean_loss, q = _chain_fit(cfg, policy, q0, q0, rb, states, act, 2000)
    assert np.isfinite(mean_loss) and mean_loss < 3.0, mean_loss
    np.testing.assert_allclose(q[:3], [1 + g * (2 + g * 3), 2 + g * 3, 3.0], atol=0.05)


def test_offpolicy_eta_one_is_rllab_weight_on_replay_states():
    """IPGConfig.offpolicy_eta: with Q-Prop's Taylor CV, conservative eta and beta states from the
    replay, the analytic term's weight is the batch mean of eta (ours, the default) or 1 (rllab++): the critic
    term's gradient norm scales by exactly 1 / mean(eta), the likelihood-ratio term is the same, and on-policy
    (beta = pi) the option changes nothing."""
    policy, critic, cv_critic, batch, rb, _, key = _tiny_problem()
    cases = [("taylor", "conservative", 0.0, "last", True, True, 1)] * 2 + [("taylor", "conservative", 0.0, "pi", True, True, 1)] * 2
    cfgs = [(dataclasses.replace(c, offpolicy_eta=o), r) for ((c, r), o) in
            zip([_surr_cfg(x) for x in cases], ("mean_eta", "one", "mean_eta", "one"), strict=True)]

    def run(*a):
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(trpo, "trust_region_step", _record_step)
            return [ipg.policy_update(cfg, *a, jnp.asarray(ready))[1] for cfg, ready in cfgs]

    mean_eta, one, pi_mean, pi_one = [{k: float(m[k]) for k in ("lr_grad_norm", "critic_grad_norm", "eta_mean")}
                                      for m in _jit(run)(policy, critic, cv_critic, rb, batch, key)]
    assert 0.0 < mean_eta["eta_mean"] < 1.0  # conservative eta drops some samples: the two weights differ
    np.testing.assert_allclose(one["critic_grad_norm"] * mean_eta["eta_mean"], mean_eta["critic_grad_norm"], rtol=1e-5)
    assert one["lr_grad_norm"] == mean_eta["lr_grad_norm"]
    assert pi_one == pi_mean
