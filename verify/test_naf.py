"""papers.naf_icml16.naf: the analytic argmax, P = L L^T positive definite, l_matrix by hand, loss and
gradients against an independent torch re-implementation (plain, batch norm, shared torso), the
Boltzmann policy of Eq. 3.4 (quadrature vs the NAF-P sampler, and through ``act``), the TD target and
soft update, a learning check, and the config errors."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize
import torch
from jax.scipy.linalg import solve_triangular

from common.config import ConfigError
from common.noise import noise_init
from papers.naf_icml16 import hparams
from papers.naf_icml16.hparams import NAFConfig
from papers.naf_icml16.naf import NAF, NAFState, advantage, l_matrix
from verify import torch_ref

tmap = jax.tree_util.tree_map
leaves = jax.tree_util.tree_leaves


def _agent(obs_dim=5, act_dim=3, **kw):
    return NAF(NAFConfig(**{"hidden": (16, 16), **kw}), obs_dim, act_dim)


def _f32(x):
    return jnp.asarray(np.asarray(x, np.float32))


# Random data and perturbations come from numpy and agent methods run jitted: every eager jax op
# compiles on its own, which costs seconds on a busy CPU.
def _init(agent, seed=0):
    """A NAFState like agent.init's (same tree, shapes, init ranges: fan-in uniform, last layer U(+-final_init)),
    built in numpy: agent.init's many random draws cost seconds to compile. test_state_builder_matches_init
    checks the structure against jax.eval_shape(agent.init)."""
    rng, c = np.random.default_rng(seed), agent.cfg
    params, stats = {}, {}
    for name, out in agent._heads().items():
        sizes, layers = [agent.obs_dim, *c.hidden, out], []
        for i in range(len(sizes) - 1):
            lim = c.final_init if (i == len(sizes) - 2 and c.final_init is not None) else 1 / np.sqrt(sizes[i])
            layers.append({"w": _f32(rng.uniform(-lim, lim, (sizes[i], sizes[i + 1]))), "b": _f32(rng.uniform(-lim, lim, sizes[i + 1]))})
        ins = sizes[:-1][:agent.bn_count(name)]  # every layer's input, or all but the output layer's
        params[name] = {"layers": layers, "bn": [{"scale": _f32(np.ones(d)), "offset": _f32(np.zeros(d))} for d in ins]}
        stats[name] = [{"mean": _f32(np.zeros(d)), "var": _f32(np.ones(d))} for d in ins]
    copy = lambda t: tmap(lambda x: _f32(np.asarray(x)), t)
    noise = noise_init(jax.random.PRNGKey(seed), agent.act_dim)
    return NAFState(params, copy(params), stats, copy(stats), agent._opt().init(params), noise,
                    jnp.zeros((), jnp.float32), jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32))


@pytest.mark.parametrize("variant", [{}, {"shared_torso": True, "batch_norm": True},
                                     {"batch_norm": True, "bn_layers": "hidden"}], ids=["separate", "shared_bn", "bn_hidden"])
def test_state_builder_matches_init(variant):
    agent = _agent(obs_dim=4, act_dim=3, **variant)
    ref = jax.eval_shape(agent.init, jax.random.PRNGKey(0))
    mine = _init(agent)
    assert jax.tree_util.tree_structure(ref) == jax.tree_util.tree_structure(mine)
    for r, m in zip(leaves(ref), leaves(mine), strict=True):
        assert (r.shape, r.dtype) == (m.shape, m.dtype)
    assert set(mine.params) == ({"vml"} if agent.cfg.shared_torso else {"v", "mu", "l"})


def _jitter(tree, seed, s):
    """Every leaf plus s * N(0, 1): params far from the init, so P is not ~identity and mu not ~0."""
    rng = np.random.default_rng(seed)
    return tmap(lambda x: _f32(np.asarray(x) + s * rng.standard_normal(x.shape)), tree)


def _random_stats(stats, seed):
    """Running batch-norm statistics far from (0, 1): means N(0, 0.5), variances U(0.3, 3)."""
    rng = np.random.default_rng(seed)
    return tmap(lambda s: {"mean": _f32(0.5 * rng.standard_normal(s["mean"].shape)),
                           "var": _f32(rng.uniform(0.3, 3.0, s["var"].shape))}, stats, is_leaf=torch_ref.is_stat)


def _batch(n, obs_dim, act_dim, seed=0):
    rng = np.random.default_rng(seed)
    return {"obs": _f32(rng.standard_normal((n, obs_dim))), "action": _f32(rng.uniform(-1, 1, (n, act_dim))),
            "reward": _f32(rng.standard_normal(n)), "next_obs": _f32(rng.standard_normal((n, obs_dim))),
            "terminated": _f32([0.0, 1.0, 0.0, 1.0] * (n // 4)), "truncated": _f32([1.0, 0.0, 0.0, 1.0] * (n // 4))}


# ---------------------------------------------------------------------------------------- 1. argmax
@functools.lru_cache
def _probe(agent):
    """One jitted pass: mu, P, V at the states obs, and Q at (obs_rep, a) for a batch of actions a."""
    def f(params, stats, obs, obs_rep, a):
        v, mu, L, _ = agent.outputs(params, stats, obs)
        return {"mu": mu, "L": L, "P": agent.precision(params, stats, obs), "v": agent.value(params, stats, obs),
                "q_mu": agent.q(params, stats, obs, mu), "v_out": v, "q": agent.q(params, stats, obs_rep, a),
                "A": advantage(L, mu, a[: obs.shape[0]]), "A_mu": advantage(L, mu, mu)}
    return jax.jit(f)


@pytest.mark.parametrize("variant", [{}, {"shared_torso": True}, {"batch_norm": True}], ids=["separate", "shared", "bn"])
def test_argmax_of_q_is_mu(variant):
    """Eq. 3.2: maximizing Q(s, .) numerically over R^3 (BFGS from 5 random starts, unconstrained) lands on
    mu(s) for 4 states, and Q(s, mu) >= Q(s, a) for 512 random a per state."""
    agent, n_s, n_a = _agent(act_dim=3, **variant), 4, 512
    st = _init(agent)
    params, stats = _jitter(st.params, 1, 0.3), _random_stats(st.stats, 2)
    rng = np.random.default_rng(3)
    obs = rng.standard_normal((n_s, 5))
    a = rng.uniform(-1.5, 1.5, (n_s * n_a, 3))
    out = _probe(agent)(params, stats, _f32(obs), _f32(np.repeat(obs, n_a, 0)), _f32(a))
    mu, P = np.asarray(out["mu"]), np.asarray(out["P"], np.float64)
    ev = np.linalg.eigvalsh(P)
    assert np.max(ev.max(-1) / ev.min(-1)) > 3.0  # P is far from a multiple of I: the argmax is not trivial
    assert np.max(np.abs(mu)) > 0.2  # mu is not ~0 either
    vg = jax.jit(jax.value_and_grad(lambda a, o: agent.q(params, stats, o, a)))

    def neg_q(a, o):
        v, g = vg(_f32(a), o)
        return -float(v), -np.asarray(g, np.float64)

    for i in range(n_s):
        for _ in range(5):
            res = scipy.optimize.minimize(neg_q, rng.uniform(-3, 3, 3), args=(_f32(obs[i]),), jac=True, method="BFGS",
                                          options={"gtol": 1e-6, "maxiter": 500})
            np.testing.assert_allclose(res.x, mu[i], atol=1e-3)
    q_mu, q = np.asarray(out["q_mu"]), np.asarray(out["q"]).reshape(n_s, n_a)
    assert np.all(q <= q_mu[:, None])
    assert np.all(q_mu - q.max(1) > 1e-3)  # random actions are strictly worse
    np.testing.assert_allclose(q_mu, np.asarray(out["v"]), rtol=0, atol=1e-6)  # Q(s, mu) = V(s): A(s, mu) = 0
    np.testing.assert_allclose(np.asarray(out["v_out"]), np.asarray(out["v"]), rtol=1e-6, atol=1e-6)  # value() = outputs' V


# ---------------------------------------------------------------------------------------- 2. P and L
def _scaled_l(params, how, w):
    """The L network's weights times w: all layers or only the last."""
    net = params["l"]
    layers = [tmap(lambda x: _f32(w * np.asarray(x)), layer) if (how == "all" or j == len(net["layers"]) - 1) else layer
              for j, layer in enumerate(net["layers"])]
    return {**params, "l": {**net, "layers": layers}}


@pytest.mark.parametrize("how,w,x_scale,extreme", [("all", 1, 1, False), ("all", 5, 1, False), ("all", 5, 10, False),
                                                   ("last", 20, 100, False), ("all", 20, 1, True)])
def test_precision_positive_definite(how, w, x_scale, extreme):
    """P = L L^T is symmetric PD, A(s, a) < 0 for a != mu and A(s, mu) = 0, for plain, scaled (x5, x20) L
    weights and large (x10, x100) inputs.

    The eigenvalues are checked in float64 where float64 resolves them (cond(P) < 1e12), those of the
    float32 agent.precision where float32 does (cond < 1e5). The "extreme" case (log-diagonal of L over
    a range > 20, cond(P) beyond 1e16) is checked through L (finite, positive diagonal, lower
    triangular) and the strict sign of A."""
    agent = _agent(act_dim=3)
    st = _init(agent)
    params = _scaled_l(st.params, how, w)
    rng = np.random.default_rng(1)
    obs = x_scale * rng.standard_normal((64, 5))
    a = rng.uniform(-1, 1, (64, 3))
    out = _probe(agent)(params, st.stats, _f32(obs), _f32(obs), _f32(a))
    mu, L64, P = np.asarray(out["mu"], np.float64), np.asarray(out["L"], np.float64), np.asarray(out["P"], np.float64)
    assert np.isfinite(L64).all() and np.isfinite(P).all()
    log_diag = np.log(np.diagonal(L64, axis1=-2, axis2=-1))
    assert np.all(np.isfinite(log_diag))  # diagonal > 0
    assert np.all(np.triu(L64, 1) == 0)
    np.testing.assert_allclose(P, np.swapaxes(P, -1, -2), rtol=1e-6, atol=0)
    P64 = L64 @ np.swapaxes(L64, -1, -2)
    scale = np.max(np.abs(P64), axis=(-2, -1), keepdims=True)
    assert np.max(np.abs(P - P64) / scale) < 1e-6  # agent.precision is L L^T
    sv = np.linalg.svd(L64, compute_uv=False)
    cond = (sv[:, 0] / sv[:, -1]) ** 2
    if extreme:
        assert np.ptp(log_diag) > 20  # the case is as extreme as it claims
    else:
        assert np.all(cond < 1e12)
        assert np.min(np.linalg.eigvalsh(P64)) > 0
        well = cond < 1e5
        assert well.sum() >= 16
        assert np.min(np.linalg.eigvalsh(P[well])) > 0
    A = np.asarray(out["A"])
    assert np.all(A < 0)
    np.testing.assert_allclose(A, -0.5 * np.einsum("bi,bij,bj->b", a - mu, P64, a - mu), rtol=1e-3 if extreme else 1e-4)
    assert np.all(np.asarray(out["A_mu"]) == 0)


def test_l_matrix_and_advantage_by_hand():
    lm, adv = jax.jit(l_matrix, static_argnums=1), jax.jit(advantage)
    L2 = np.asarray(lm(_f32([0.0, 2.0, np.log(3.0)]), 2))
    np.testing.assert_allclose(L2, [[1.0, 0.0], [2.0, 3.0]], rtol=1e-6)
    L3 = np.asarray(lm(_f32([np.log(2.0), 2.0, 0.0, -1.0, 0.5, np.log(0.5)]), 3))
    np.testing.assert_allclose(L3, [[2.0, 0.0, 0.0], [2.0, 1.0, 0.0], [-1.0, 0.5, 0.5]], rtol=1e-6)
    # batched: each row of a (2, 4, 6) input fills its own matrix
    flat = _f32(np.random.default_rng(0).standard_normal((2, 4, 6)))
    Lb = lm(flat, 3)
    assert Lb.shape == (2, 4, 3, 3)
    np.testing.assert_allclose(np.asarray(Lb[1, 2]), np.asarray(lm(flat[1, 2], 3)), rtol=1e-6)
    # A = -1/2 d^T L L^T d with L = [[1, 0], [2, 3]], d = (1, 1): L L^T = [[1, 2], [2, 13]], d^T P d = 18
    # (the transposed product d^T L^T L d would give 26)
    assert float(adv(_f32(L2), _f32([0.0, 0.0]), _f32([1.0, 1.0]))) == pytest.approx(-9.0, rel=1e-6)
    assert float(adv(_f32(L2), _f32([0.5, -0.5]), _f32([1.5, 0.5]))) == pytest.approx(-9.0, rel=1e-6)


def test_l_matrix_gradient_finite_for_large_off_diagonal():
    """exp only on the diagonal: an off-diagonal entry past float32's exp overflow (~88.7) must not
    turn the gradient into 0 * inf = NaN (the first form of l_matrix did; found by this test)."""
    g = jax.jit(jax.grad(lambda x: advantage(l_matrix(x, 2), jnp.zeros(2), jnp.ones(2))))(_f32([0.0, 100.0, 0.0]))
    # by hand: L = [[1, 0], [100, 1]], u = L^T d = (101, 1), A = -(101^2 + 1) / 2; dA/dx = (-101, -101, -1)
    np.testing.assert_allclose(np.asarray(g), [-101.0, -101.0, -1.0], rtol=1e-5)


# ---------------------------------------------------------------------------------------- 3. torch
def _t_net(net, stats, x, train, decay):
    """MLP with ReLU hidden layers and torch's functional batch norm before every layer."""
    h = x
    for i, layer in enumerate(net["layers"]):
        if net["bn"]:
            rm, rv = stats[i]["mean"], stats[i]["var"]
            h = torch.nn.functional.batch_norm(h, rm, rv, net["bn"][i]["scale"], net["bn"][i]["offset"], training=train,
                                               momentum=1 - decay, eps=1e-5)  # training: biased batch variance
        h = h @ layer["w"] + layer["b"]
        if i < len(net["layers"]) - 1:
            h = torch.relu(h)
    return h


def _t_heads(params, stats, x, n, shared, train, decay):
    if shared:
        o = _t_net(params["vml"], stats["vml"], x, train, decay)
        v, m, lf = o[:, 0], o[:, 1:1 + n], o[:, 1 + n:]
    else:
        v = _t_net(params["v"], stats["v"], x, train, decay)[:, 0]
        m = _t_net(params["mu"], stats["mu"], x, train, decay)
        lf = _t_net(params["l"], stats["l"], x, train, decay)
    rows, cols = np.tril_indices(n)
    diag = torch.tensor(rows == cols)
    lf = torch.where(diag, torch.exp(lf), lf)
    L = torch.zeros(x.shape[0], n, n, dtype=x.dtype)
    L[:, rows, cols] = lf
    return v, torch.tanh(m), L


@pytest.mark.parametrize("variant", [{}, {"batch_norm": True}, {"batch_norm": True, "bn_target_mode": "eval"},
                                     {"shared_torso": True}], ids=["plain", "bn", "bn-eval-target", "shared"])
def test_loss_and_gradients_match_torch(variant):
    n, d, B, gamma, decay = 3, 4, 16, 0.95, 0.9
    agent = _agent(obs_dim=d, act_dim=n, gamma=gamma, bn_decay=decay, **variant)
    st = _init(agent)
    params, target = _jitter(st.params, 1, 0.2), _jitter(st.params, 2, 0.2)
    stats, tstats = _random_stats(st.stats, 3), _random_stats(st.stats, 4)
    b = _batch(B, d, n, seed=5)

    @jax.jit
    def jax_side(params, stats, target, tstats, b):
        y = agent.target_value(target, tstats, b)
        return y, jax.value_and_grad(agent.loss, has_aux=True)(params, stats, y, b)

    y, ((loss, (q, _, _, new_stats)), g) = jax_side(params, stats, target, tstats, b)

    T = lambda tree, grad: tmap(lambda x: torch.tensor(np.asarray(x), dtype=torch.float64, requires_grad=grad), tree)
    tp, tt, ts, tts = T(params, True), T(target, False), T(stats, False), T(tstats, False)
    tb = {k: torch.tensor(np.asarray(v), dtype=torch.float64) for k, v in b.items()}
    shared = agent.cfg.shared_torso
    # target: V' of the target network with the s' batch's statistics (bn_target_mode "train", the default), or in
    # test mode with its running statistics ("eval"); torch updates its own copy of tts in train mode, unused after
    train_target = agent.cfg.bn_target_mode == "train"
    with torch.no_grad():
        v_next = _t_heads(tt, tmap(lambda x: x.clone(), tts), tb["next_obs"], n, shared, train_target, decay)[0]
        ty = tb["reward"] + gamma * (1 - tb["terminated"]) * v_next
    v, mu, L = _t_heads(tp, ts, tb["obs"], n, shared, True, decay)  # online: batch statistics
    u = (L.transpose(-1, -2) @ (tb["action"] - mu).unsqueeze(-1)).squeeze(-1)
    tq = v - 0.5 * (u ** 2).sum(-1)
    tl = torch.mean((ty - tq) ** 2)
    tl.backward()

    np.testing.assert_allclose(np.asarray(y), ty.numpy(), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(q), tq.detach().numpy(), rtol=1e-4, atol=1e-5)
    assert float(loss) == pytest.approx(tl.item(), rel=1e-4)
    assert float(loss) > 0.1  # not a trivial zero loss
    n_checked = 0
    for gj, pt in zip(leaves(g), leaves(tp), strict=True):
        tg = pt.grad.numpy()  # float32 jax vs float64 torch: absolute error relative to the leaf's scale
        np.testing.assert_allclose(np.asarray(gj), tg, rtol=2e-3, atol=1e-5 * max(1.0, np.max(np.abs(tg))))
        n_checked += 1
    assert n_checked == len(leaves(params)) and n_checked > 0
    if agent.cfg.batch_norm:  # running means moved as torch's (momentum 1 - decay); torch's own copies were updated in place
        torch_ref.assert_running_stats_match(new_stats, ts, stats, decay, B)


# ---------------------------------------------------------------------------------------- 4. NAF-P
def _cov_tol(S, N, k=5.0):
    """k standard errors of a sample covariance of N Gaussian draws with covariance S."""
    return k * np.sqrt((np.outer(np.diag(S), np.diag(S)) + S ** 2) / N)


def test_boltzmann_policy_moments_quadrature_vs_sampler():
    """Eq. 3.4 with c = 1: exp(Q(s, .)) / Z has mean mu(s) and covariance P(s)^-1 (quadrature on a grid);
    the sampler of naf.act, L^-T z, has the same covariance (200k draws)."""
    agent = _agent(obs_dim=4, act_dim=2)
    st = _init(agent)
    params = _jitter(st.params, 7, 0.5)
    obs = _f32(np.random.default_rng(8).standard_normal(4))
    _, mu, L, _ = jax.jit(agent.outputs)(params, st.stats, obs)
    Pinv = np.linalg.inv(np.asarray(jax.jit(agent.precision)(params, st.stats, obs), np.float64))
    rho = Pinv[0, 1] / np.sqrt(Pinv[0, 0] * Pinv[1, 1])
    assert abs(rho) > 0.3 and not np.isclose(Pinv[0, 0], Pinv[1, 1], rtol=0.2)  # a correlated, anisotropic P^-1

    m = np.asarray(mu, np.float64)
    half = 9.0 * np.sqrt(np.diag(Pinv))
    g0, g1 = (np.linspace(m[i] - half[i], m[i] + half[i], 601) for i in range(2))
    A0, A1 = np.meshgrid(g0, g1, indexing="ij")
    grid = np.stack([A0.ravel(), A1.ravel()], -1)
    obs_rep = _f32(np.broadcast_to(np.asarray(obs), (grid.shape[0], 4)))
    qv = np.asarray(jax.jit(agent.q)(params, st.stats, obs_rep, _f32(grid)), np.float64)
    w = np.exp(qv - qv.max())
    w /= w.sum()
    mean_q = w @ grid
    cov_q = (grid - mean_q).T @ ((grid - mean_q) * w[:, None])
    np.testing.assert_allclose(mean_q, m, atol=1e-4 * np.sqrt(np.max(np.diag(Pinv))))
    np.testing.assert_allclose(cov_q, Pinv, rtol=2e-3, atol=2e-3 * np.max(np.diag(Pinv)))

    N = 200_000
    z = _f32(np.random.default_rng(9).standard_normal((N, 2)))
    eps = np.asarray(jax.jit(jax.vmap(lambda zz: solve_triangular(L, zz, lower=True, trans="T")))(z), np.float64)
    samples = m + eps
    np.testing.assert_allclose(samples.mean(0), mean_q, atol=5 * np.sqrt(np.max(np.diag(cov_q)) / N))
    cov_s = np.cov(samples.T)
    assert np.all(np.abs(cov_s - cov_q) < _cov_tol(cov_q, N))
    # the untransposed solve L^-1 z has covariance (L^T L)^-1 != P^-1: this check would catch it
    wrong = np.linalg.inv(np.asarray(L, np.float64).T @ np.asarray(L, np.float64))
    assert np.any(np.abs(wrong - cov_q) > 10 * _cov_tol(cov_q, N))


def _fixed_l_params(params, l_bias):
    """L network with zero output weights and bias l_bias: L(s) = l_matrix(l_bias) for every s."""
    net = params["l"]
    last = {"w": _f32(np.zeros(net["layers"][-1]["w"].shape)), "b": _f32(l_bias)}
    return {**params, "l": {**net, "layers": [*net["layers"][:-1], last]}}


def _run_act(agent, st, obs, n_steps):
    def step(s, _):
        return agent.act(s, obs, True)
    return jax.jit(lambda s: jax.lax.scan(step, s, None, length=n_steps))(st)


@pytest.mark.parametrize("start", [0, 10**9], ids=["precision", "before_start"])
def test_naf_p_act_noise(start):
    """NAF-P through act with theta = 1 (the OU value is sigma times the innovation): with precision_start = 0
    the noise has the shape of P^-1 and, through the adaptive scale m -> tr(P^-1) / n, per-dimension average
    variance sigma^2; before precision_start it is isotropic sigma^2 I while m is already tracked."""
    sigma, burn, N = 0.1, 1000, 20_000
    agent = _agent(obs_dim=4, act_dim=2, precision_noise=True, precision_start=start, noise_theta=1.0, noise_sigma=sigma)
    st = _init(agent)
    # L = [[3, 0], [2, 1.5]]: P = [[9, 6], [6, 6.25]], P^-1 correlation -0.8, tr(P^-1) / 2 = 0.376 (far from 1)
    st = st._replace(params=_fixed_l_params(st.params, [np.log(3.0), 2.0, np.log(1.5)]))
    obs = _f32(np.random.default_rng(1).standard_normal(4))
    _, mu = jax.jit(agent.act, static_argnums=2)(st, obs, False)
    Pinv = np.linalg.inv(np.asarray(jax.jit(agent.precision)(st.params, st.stats, obs), np.float64))
    np.testing.assert_allclose(Pinv, np.linalg.inv([[9.0, 6.0], [6.0, 6.25]]), rtol=1e-5)
    st2, acts = _run_act(agent, st, obs, burn + N)
    assert int(st2.acts) == burn + N
    assert float(np.exp(st2.log_precision_scale)) == pytest.approx(np.trace(Pinv) / 2, rel=1e-4)  # m = tr(P^-1) / n
    noise = np.asarray(acts[burn:], np.float64) - np.asarray(mu, np.float64)
    assert np.max(np.abs(np.asarray(acts))) < 0.95  # nothing clipped
    cov = np.cov(noise.T)
    if start == 0:
        target = sigma ** 2 * Pinv / (np.trace(Pinv) / 2)  # c P^-1 with c = sigma^2 / m
        np.testing.assert_allclose(cov / np.trace(cov), Pinv / np.trace(Pinv), atol=0.02)  # shape of P^-1
        assert np.trace(cov) / 2 == pytest.approx(sigma ** 2, rel=0.05)  # adaptive scale: average variance sigma^2
    else:
        target = sigma ** 2 * np.eye(2)
    assert np.all(np.abs(cov - target) < _cov_tol(target, N)), (cov, target)
    # theta = 1: consecutive noise values are independent innovations
    lag1 = np.mean(noise[1:] * noise[:-1], 0) / np.diag(cov)
    assert np.all(np.abs(lag1) < 5 / np.sqrt(N))


def test_naf_p_scale_stays_finite_for_a_nearly_flat_advantage():
    """L = diag(e^-45, 1): tr(P^-1) / n = (e^90 + 1) / 2 ~ 6e38 exceeds float32's range (the first,
    linear-domain form of the adaptive scale overflowed to inf on canada2d at ~40,000 steps). In logs
    the scale is exact and the noise finite, all of it along the flat direction."""
    sigma = 0.1
    agent = _agent(obs_dim=4, act_dim=2, precision_noise=True, precision_start=0, noise_theta=1.0, noise_sigma=sigma,
                   precision_rate=0.5)
    st = _init(agent)
    st = st._replace(params=_fixed_l_params(st.params, [-45.0, 0.0, 0.0]))
    obs = _f32(np.random.default_rng(2).standard_normal(4))
    st2, acts = _run_act(agent, st, obs, 200)
    log_target = np.log((np.exp(90.0) + 1.0) / 2.0)
    assert float(st2.log_precision_scale) == pytest.approx(log_target, rel=1e-5)
    assert np.all(np.isfinite(np.asarray(acts)))
    _, mu = jax.jit(agent.act, static_argnums=2)(st, obs, False)
    noise = np.asarray(acts, np.float64) - np.asarray(mu, np.float64)
    # c P^-1 = sigma^2 P^-1 / m = diag(2 sigma^2, ~0): first component's variance 2 sigma^2 (clipping aside), second ~0
    assert np.max(np.abs(noise[:, 1])) < 1e-12
    assert np.std(noise[:, 0]) > sigma


# ---------------------------------------------------------------------------------------- 5. target
def _np_v(net, x):
    h = np.asarray(x, np.float64)
    for i, layer in enumerate(net["layers"]):
        h = h @ np.asarray(layer["w"], np.float64) + np.asarray(layer["b"], np.float64)
        if i < len(net["layers"]) - 1:
            h = np.maximum(h, 0)
    return h[:, 0]


def test_target_value_uses_target_v_and_terminal_mask():
    gamma, rs = 0.9, 2.0
    agent = _agent(obs_dim=4, act_dim=2, gamma=gamma, reward_scale=rs, final_init=None)
    st = _init(agent)
    online, target = _jitter(st.params, 1, 0.3), _jitter(st.params, 2, 0.3)
    b = _batch(16, 4, 2, seed=3)
    b["reward"] = _f32(np.asarray(b["reward"]) + 1.0)  # no reward near 0: the wrong formulas below differ from it clearly
    y = np.asarray(jax.jit(agent.target_value)(target, st.target_stats, b), np.float64)
    r, term = np.asarray(b["reward"], np.float64), np.asarray(b["terminated"], np.float64)
    v_t, v_o = _np_v(target["v"], b["next_obs"]), _np_v(online["v"], b["next_obs"])
    assert np.min(np.abs(v_t - v_o)) > 1e-3
    np.testing.assert_allclose(y, rs * r + gamma * (1 - term) * v_t, rtol=1e-5, atol=1e-6)
    assert not np.allclose(y, rs * r + gamma * (1 - term) * v_o, rtol=1e-3, atol=1e-4)  # not the online V
    # terminated rows: exactly reward_scale * r; truncated-only rows (index 0 mod 4) bootstrap
    assert np.array_equal(y[term == 1], (rs * np.asarray(b["reward"])[term == 1]).astype(np.float32))
    trunc_only = (np.asarray(b["truncated"]) == 1) & (term == 0)
    assert trunc_only.sum() == 4
    np.testing.assert_allclose(y[trunc_only], rs * r[trunc_only] + gamma * v_t[trunc_only], rtol=1e-5)
    assert np.all(np.abs(y[trunc_only] - rs * r[trunc_only]) > 1e-3)
    # the DDPG-port bug r + (gamma * mask + V') must not match
    bad = rs * r + (gamma * (1 - term) + v_t)
    assert np.min(np.abs(y - bad)) > 1e-2
    # default reward scale 1: y = r exactly on terminals
    agent1 = _agent(obs_dim=4, act_dim=2)
    y1 = np.asarray(jax.jit(agent1.target_value)(target, st.target_stats, b))
    assert np.array_equal(y1[term == 1], np.asarray(b["reward"])[term == 1])


def test_update_soft_target_and_learning():
    """After update, every target leaf (params and BN statistics) is tau new + (1 - tau) old; repeated
    updates on one batch fit it; the health metrics are finite."""
    tau = 0.1
    agent = _agent(obs_dim=4, act_dim=2, batch_norm=True, tau=tau, lr=1e-2, batch_size=16)
    st = _init(agent)
    st = st._replace(target=_jitter(st.target, 1, 0.1), target_stats=_random_stats(st.target_stats, 2))
    b = _batch(16, 4, 2, seed=3)
    upd = jax.jit(agent.update)
    new, m = upd(st, b)
    assert int(new.step) == 1
    assert all(np.max(np.abs(np.asarray(a) - np.asarray(c))) > 0 for a, c in zip(leaves(new.params), leaves(st.params), strict=True))
    for t_new, p_new, t_old in zip(leaves(new.target), leaves(new.params), leaves(st.target), strict=True):
        np.testing.assert_allclose(np.asarray(t_new), tau * np.asarray(p_new) + (1 - tau) * np.asarray(t_old), rtol=1e-5, atol=1e-7)
    for t_new, s_new, t_old in zip(leaves(new.target_stats), leaves(new.stats), leaves(st.target_stats), strict=True):
        np.testing.assert_allclose(np.asarray(t_new), tau * np.asarray(s_new) + (1 - tau) * np.asarray(t_old), rtol=1e-5, atol=1e-7)
    losses = [float(m["loss"])]
    for _ in range(50):
        new, m = upd(new, b)
        assert all(np.isfinite(float(m[k])) for k in agent.health_metrics)
        losses.append(float(m["loss"]))
    assert losses[0] > 0.5
    assert losses[-1] < 0.05 * losses[0], losses[::10]  # 1.2 -> ~1e-4 here


# ---------------------------------------------------------------------------------------- 7. config
def test_config_errors_and_sweep():
    with pytest.raises(ConfigError, match=r"NAFConfig\.lr"):
        NAFConfig(lr=0)
    with pytest.raises(ConfigError, match="precision_noise"):
        NAFConfig(precision_noise=True, noise="gaussian")
    NAFConfig(precision_noise=True, noise="ou")
    with pytest.raises(ConfigError, match="nope") as e:
        hparams.naf_config("nope")
    assert "naf" in str(e.value) and "naf_p" in str(e.value)
    assert hparams.naf_config("naf_p", lr=1e-4).precision_noise and hparams.naf_config("naf_p", lr=1e-4).lr == 1e-4
    assert hparams.ddpg_overrides(False, 1e-3, 0.3) == {"batch_norm": False, "critic_lr": 1e-3, "actor_lr": pytest.approx(1e-4),
                                                        "noise_sigma": 0.3}
    assert hparams.ddpg_overrides(True, 1e-2, 1.0)["batch_norm"] is True
    pts = hparams.sweep_points()
    assert len(pts) == 18 and len(set(pts)) == 18
    assert hparams.default_point() in pts
