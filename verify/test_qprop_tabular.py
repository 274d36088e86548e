"""Exact tabular checks of chapter 4's IPG analysis (papers/qprop_ipg/tabular.py).

Thousands of random finite MDPs: the local objectives (Eq. 4.8, Eq. 4.9, Theorem 2) against exact
policy evaluation, the bounds of Lemma 3, Lemma 4, Theorem 1, Corollary 2 and Theorem 2 (with the
A.3 erratum), Corollary 1 and Algorithm 5's monotone improvement with arbitrary ``beta`` and bad
critics, Table 4.1's special cases, and a Monte Carlo check of 4.2.3's bias ~ nu / variance ~ (1 - nu)^2
against exact moments (finite differences, enumerated paths) computed here, not by tabular.py.
numpy only, fixed seeds.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from papers.qprop_ipg import tabular as T


def _fd_grad(f, theta: np.ndarray, h: float = 1e-5) -> np.ndarray:
    g = np.zeros_like(theta)
    for idx in np.ndindex(theta.shape):
        e = np.zeros_like(theta)
        e[idx] = h
        g[idx] = (f(theta + e) - f(theta - e)) / (2 * h)
    return g


def _small_instance(rng, S=None, A=None, gamma=None):
    S = S or int(rng.integers(2, 7))
    A = A or int(rng.integers(2, 5))
    gamma = gamma if gamma is not None else float(rng.uniform(0.5, 0.95))
    mdp = T.random_mdp(rng, S, A, gamma, concentration=10 ** rng.uniform(-1, 0.5))
    theta_t = rng.standard_normal((S, A))
    pi_t = T.softmax(theta_t)
    beta = T.perturb(rng, pi_t, 10 ** rng.uniform(-2, 0.5))
    ev_t = T.evaluate(mdp, pi_t)
    Q_w = T.noisy_critic(rng, ev_t.Q, float(np.abs(ev_t.A).max()))
    return mdp, theta_t, pi_t, beta, ev_t, Q_w


# ---------------------------------------------------------------- independent references (test-side)


def _bellman_values(mdp: T.MDP, pi: np.ndarray, iters: int = 3000) -> tuple[np.ndarray, np.ndarray]:
    """``(V^pi, Q^pi)`` by repeated Bellman backups, plain loops over the arrays (not T.evaluate's solve)."""
    V = np.zeros(mdp.n_states)
    for _ in range(iters):
        Q = mdp.R + mdp.gamma * np.einsum("sat,t->sa", mdp.P, V)
        V = (pi * Q).sum(-1)
    return V, mdp.R + mdp.gamma * np.einsum("sat,t->sa", mdp.P, V)


def _marginals(mdp: T.MDP, pi: np.ndarray, horizon: int) -> np.ndarray:
    """``p_t^pi`` for t < horizon by stepping the state distribution forward."""
    p, out = mdp.rho0.copy(), []
    for _ in range(horizon):
        out.append(p)
        p = np.einsum("s,sa,sat->t", p, pi, mdp.P)
    return np.stack(out)


def _discounted_visitation(mdp: T.MDP, pi: np.ndarray, horizon: int = 3000) -> np.ndarray:
    """``rho^pi = sum_t gamma^t p_t^pi`` (2.2's unnormalized visitation), summed term by term."""
    return ((mdp.gamma ** np.arange(horizon))[:, None] * _marginals(mdp, pi, horizon)).sum(0)


def _finite_horizon_J(mdp: T.MDP, pi: np.ndarray, horizon: int) -> float:
    """``E[sum_{t < H} gamma^t r_t]`` under ``pi``."""
    m = _marginals(mdp, pi, horizon)
    return float(((mdp.gamma ** np.arange(horizon)) * (m @ (pi * mdp.R).sum(-1))).sum())


def _kl_max(p: np.ndarray, q: np.ndarray) -> float:
    return float((p * (np.log(p) - np.log(q))).sum(-1).max())


def _theorem2_bound_by_hand(gamma: float, A: np.ndarray, pi_t, pi, beta, Q_w, nu: float, cv: bool) -> float:
    """Theorem 2 (4.2.3) transcribed from the thesis with every term computed here from ``A = A^{pi_t}``:
    ``nu delta / (1 - gamma) + 2 gamma / (1 - gamma)^2 (w eps sqrt(D_KL^max(pi_t, beta)) + zeta sqrt(D_KL^max(pi, pi_t)))``,
    ``w = 1`` with the CV and ``nu`` without; ``delta = max |A^{pi_t} - A_w^{pi_t}|``, ``eps = max_s |E_pi A_w^{pi_t}|``,
    ``zeta = max_s |E_pi A^{pi_t}|``, ``A_w^{pi_t} = Q_w - E_{pi_t} Q_w``."""
    g = gamma
    A_w = Q_w - (pi_t * Q_w).sum(-1, keepdims=True)
    delta, eps, zeta = np.abs(A - A_w).max(), np.abs((pi * A_w).sum(-1)).max(), np.abs((pi * A).sum(-1)).max()
    w = 1.0 if cv else nu
    return nu * delta / (1 - g) + 2 * g / (1 - g) ** 2 * (w * eps * np.sqrt(_kl_max(pi_t, beta))
                                                          + zeta * np.sqrt(_kl_max(pi, pi_t)))


@pytest.fixture(autouse=True, scope="module")
def _committed_csv_untouched():
    """Tests never write tracked files: results/tabular_bounds.csv keeps its bytes and its
    modification time through this module (the report below goes to a temporary file)."""
    before = (T.DEFAULT_CSV.read_bytes(), T.DEFAULT_CSV.stat().st_mtime_ns)
    yield
    assert (T.DEFAULT_CSV.read_bytes(), T.DEFAULT_CSV.stat().st_mtime_ns) == before, f"a test wrote {T.DEFAULT_CSV}"


@pytest.fixture(scope="module")
def report():
    """The bound-tightness report on the fixed seed, written to a temporary CSV (tests never write
    tracked files; ``python -m papers.qprop_ipg.tabular`` regenerates results/tabular_bounds.csv)."""
    rows = T.tightness_report()
    print("\n" + T.format_table(rows))
    return {(r["family"], r["statement"]): r for r in rows}


def test_committed_report_matches_a_fresh_one(report, tmp_path):
    """results/tabular_bounds.csv is what the code computes now: same statements and counts, the ratios
    within 0.1% (printed to 4 significant digits; float64 rounding may differ between CPUs)."""
    import csv

    def load(p):
        with open(p, newline="") as f:
            return {(r["family"], r["statement"]): r for r in csv.DictReader(f)}

    fresh, committed = load(T.write_csv(list(report.values()), tmp_path / "tabular_bounds.csv")), load(T.DEFAULT_CSV)
    assert fresh.keys() == committed.keys()
    for k, row in fresh.items():
        for col, v in row.items():
            if col.endswith("_ratio"):
                assert float(v) == pytest.approx(float(committed[k][col]), rel=1e-3, abs=1e-4), (k, col)
            else:
                assert v == committed[k][col], (k, col)


# ---------------------------------------------------------------- exact evaluation


def test_evaluate_matches_iterative_and_monte_carlo():
    rng = np.random.default_rng(0)
    mdp = T.random_mdp(rng, 6, 3, 0.8)
    pi = T.random_policy(rng, 6, 3)
    ev = T.evaluate(mdp, pi)
    np.testing.assert_allclose(ev.V, T.iterative_evaluation(mdp, pi), atol=1e-9)
    np.testing.assert_allclose(ev.V, (pi * ev.Q).sum(-1), atol=1e-10)  # V = E_pi Q
    np.testing.assert_allclose(ev.Q, mdp.R + mdp.gamma * mdp.P @ ev.V, atol=1e-10)  # Bellman
    np.testing.assert_allclose((pi * ev.A).sum(-1), 0.0, atol=1e-10)
    n = 20000
    _, _, rewards = T.sample_trajectories(mdp, pi, rng, n, T.horizon_for(mdp.gamma))
    ret = T.discounted_to_go(rewards, mdp.gamma)[:, 0]
    se = ret.std(ddof=1) / math.sqrt(n)
    assert abs(ret.mean() - ev.J) < 4 * se, (ret.mean(), ev.J, se)
    assert se < 0.05 * (1 + abs(ev.J))


def test_visitation_is_discounted_sum_of_marginals():
    rng = np.random.default_rng(1)
    for gamma in (0.5, 0.9, 0.99):
        mdp = T.random_mdp(rng, 8, 3, gamma, concentration=0.2)
        pi = T.random_policy(rng, 8, 3)
        H = T.horizon_for(gamma, 1e-13)
        marg = T.state_marginals(mdp, pi, H)
        rho_sum = (gamma ** np.arange(H + 1))[:, None] * marg
        ev = T.evaluate(mdp, pi)
        np.testing.assert_allclose(ev.rho, rho_sum.sum(0), rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(T.visitation(mdp, pi), ev.rho, rtol=1e-10)
        assert ev.rho.sum() == pytest.approx(1 / (1 - gamma), rel=1e-10)
        _, r_pi = T.policy_transition(mdp, pi)
        assert ev.rho @ r_pi == pytest.approx(ev.J, rel=1e-9, abs=1e-9)  # J = E_{rho^pi}[r]


def test_divergences_pinsker_both_orders():
    rng = np.random.default_rng(2)
    for _ in range(200):
        S, A = int(rng.integers(2, 10)), int(rng.integers(2, 7))
        p = T.random_policy(rng, S, A, 2.0)
        q = T.perturb(rng, p, 10 ** rng.uniform(-3, 1))
        assert T.kl_max(p, p) == 0.0 and T.tv_max(p, p) == 0.0
        tv = T.tv(p, q)
        assert np.all(tv <= np.sqrt(T.kl(p, q) / 2) + 1e-12)
        assert np.all(tv <= np.sqrt(T.kl(q, p) / 2) + 1e-12)
    p = np.array([[0.5, 0.5]])
    assert T.kl_max(p, np.array([[1.0, 0.0]])) == math.inf
    assert T.kl_max(np.array([[1.0, 0.0]]), p) == pytest.approx(math.log(2))


# ---------------------------------------------------------------- local objectives


def test_local_objective_matches_J_to_first_order():
    """Eq. 4.8 / A.1.1: J_tilde(pi, pi) = J(pi) and grad J_tilde(., pi_t) = grad J at pi_t."""
    rng = np.random.default_rng(3)
    for _ in range(15):
        mdp, theta_t, pi_t, _, ev_t, _ = _small_instance(rng)
        assert T.local_objective(ev_t, pi_t) == pytest.approx(ev_t.J, abs=1e-10)
        grad = T.policy_gradient(mdp, theta_t)
        np.testing.assert_allclose(_fd_grad(lambda th, mdp=mdp: T.evaluate(mdp, T.softmax(th)).J, theta_t), grad, atol=1e-6)
        np.testing.assert_allclose(_fd_grad(lambda th, ev_t=ev_t: T.local_objective(ev_t, T.softmax(th)), theta_t), grad, atol=1e-6)
        # ... but only to first order: away from pi_t the two differ (Lemma 3's gap)
        pi = T.perturb(rng, pi_t, 1.0)
        assert abs(T.local_objective(ev_t, pi) - T.evaluate(mdp, pi).J) > 1e-8


def test_ipg_objectives_equal_J_at_current_policy():
    """J_tilde^{beta,nu}(pi_t, pi_t) = J_tilde^{beta,nu,CV}(pi_t, pi_t) = J(pi_t) for any beta, critic, nu."""
    rng = np.random.default_rng(4)
    for _ in range(500):
        inst = T.random_instance(rng)
        ev_t = T.evaluate(inst.mdp, inst.pi_t)
        rho_b = T.visitation(inst.mdp, inst.beta)
        scale = 1 + np.abs(ev_t.Q).max() + np.abs(inst.Q_w).max()
        for nu in (0.0, inst.nu, 1.0):
            for cv in (False, True):
                assert T.ipg_objective(ev_t, inst.pi_t, rho_b, inst.Q_w, nu, cv) == pytest.approx(
                    ev_t.J, abs=1e-9 * scale / (1 - inst.mdp.gamma)
                )


def test_ipg_objective_gradients_are_the_expected_estimators():
    """At pi = pi_t, grad J_tilde^{beta,nu} = E[Eq. 4.1] = (1 - nu) grad J + nu E_beta[grad Q_bar_w] and
    grad J_tilde^{beta,nu,CV} = E[Eq. 4.5] = (1 - nu)(grad J - E_pi[grad Q_bar_w]) + E_beta[grad Q_bar_w]
    (in particular nu = 0 with CV gives Eq. 4.6)."""
    rng = np.random.default_rng(5)
    for _ in range(10):
        mdp, theta_t, pi_t, beta, ev_t, Q_w = _small_instance(rng)
        rho_b = T.visitation(mdp, beta)
        grad = T.policy_gradient(mdp, theta_t)
        ac_beta = T.expected_critic_gradient(theta_t, rho_b, Q_w)
        ac_pi = T.expected_critic_gradient(theta_t, ev_t.rho, Q_w)
        for nu in (0.0, 0.3, 1.0):
            for cv, expected in ((False, (1 - nu) * grad + nu * ac_beta), (True, (1 - nu) * (grad - ac_pi) + ac_beta)):

                def objective(th, nu=nu, cv=cv, ev_t=ev_t, rho_b=rho_b, Q_w=Q_w):
                    return T.ipg_objective(ev_t, T.softmax(th), rho_b, Q_w, nu, cv)

                np.testing.assert_allclose(_fd_grad(objective, theta_t), expected, atol=1e-6)


def test_table_4_1_special_cases():
    """Table 4.1 on the exact objectives. nu = 0 without CV (REINFORCE/TRPO) is the plain local
    objective for any beta and critic; nu = 0 with CV and beta = pi (Q-Prop; beta is the data policy
    pi_t in the local objective) is J_tilde exactly, the CV cancelling in expectation; nu = 1
    (DDPG / SVG(0)) is J(pi_t) + E_{rho^beta}[A_bar_w]: CV or not, it does not see the true returns."""
    rng = np.random.default_rng(6)
    n_off_policy_differs = 0
    for _ in range(300):
        inst = T.random_instance(rng)
        mdp, pi_t, pi, Q_w = inst.mdp, inst.pi_t, inst.pi, inst.Q_w
        ev_t = T.evaluate(mdp, pi_t)
        rho_b = T.visitation(mdp, inst.beta)
        tol = 1e-9 * (1 + np.abs(ev_t.Q).max() + np.abs(Q_w).max()) / (1 - mdp.gamma)
        J_loc = T.local_objective(ev_t, pi)
        assert T.ipg_objective(ev_t, pi, rho_b, Q_w, 0.0, cv=False) == pytest.approx(J_loc, abs=tol)
        assert T.ipg_objective(ev_t, pi, ev_t.rho, Q_w, 0.0, cv=True) == pytest.approx(J_loc, abs=tol)
        n_off_policy_differs += abs(T.ipg_objective(ev_t, pi, rho_b, Q_w, 0.0, cv=True) - J_loc) > 1e3 * tol
        J1 = T.ipg_objective(ev_t, pi, rho_b, Q_w, 1.0, cv=False)
        assert T.ipg_objective(ev_t, pi, rho_b, Q_w, 1.0, cv=True) == pytest.approx(J1, abs=tol)
        # replace the rewards (so A^{pi_t} and J change) keeping P, beta, pi_t, pi and the critic
        mdp2 = T.MDP(mdp.P, rng.standard_normal(mdp.R.shape), mdp.rho0, mdp.gamma)
        ev2 = T.evaluate(mdp2, pi_t)
        J1_2 = T.ipg_objective(ev2, pi, T.visitation(mdp2, inst.beta), Q_w, 1.0, cv=False)
        assert J1_2 - ev2.J == pytest.approx(J1 - ev_t.J, abs=tol)
        A_w = T.critic_advantage(Q_w, pi_t)
        assert J1 - ev_t.J == pytest.approx(float(rho_b @ T.expect(pi, A_w)), abs=tol)
    assert n_off_policy_differs > 150  # with beta != pi the CV objective is not J_tilde (Theorem 1's eps term)


# ---------------------------------------------------------------- bounds


BOUND_ROWS = [n for n, _ in T.STATEMENTS if n != "a3_step_typo"]


@pytest.mark.parametrize("family", sorted(T.FAMILIES))
def test_bounds_hold_on_every_instance(report, family):
    """Lemma 3 (TV and both sqrt-KL orders), Lemma 4, A.3's corrected step, Theorem 1, Corollary 2
    and both bounds of Theorem 2 hold on every instance (gap / bound <= 1); see the CSV for tightness."""
    assert T.DEFAULT_CSV.exists()
    for name in BOUND_ROWS:
        r = report[(family, name)]
        assert r["instances"] >= (2000 if family == "random" else 500)
        assert r["positive_bound"] == r["instances"], name  # no degenerate (zero) bound was skipped
        assert r["violations"] == 0, (family, name, r)
        assert r["max_ratio"] <= 1.0 + 1e-9, (family, name, r)
        assert 0.0 < r["median_ratio"] <= r["p90_ratio"] <= r["max_ratio"]


def test_a3_printed_step_is_false_and_corrected_step_holds(report):
    """A.1.2 Eq. (A.3) prints ``2 eps (sum_t gamma^t) D_TV^max`` (= 2 eps D_TV / (1 - gamma)) where
    Lemma 4 gives ``2 eps (sum_t t gamma^t) D_TV^max`` (= 2 eps gamma / (1 - gamma)^2 D_TV, the constant
    the next line already uses). The printed step is not violated on any generic random instance
    (fast mixing; max ratio < 1 there) but it is on slow-mixing instances with an aligned critic,
    and on a closed-form two-state chain; the corrected step holds on all of them."""
    slow_typo = report[("slow_mixing", "a3_step_typo")]
    assert slow_typo["violations"] > 0 and slow_typo["max_ratio"] > 2.0
    assert report[("slow_mixing", "a3_step_tv")]["violations"] == 0
    print(
        f"\nA.3 as printed: violated on {report[('random', 'a3_step_typo')]['violations']} / "
        f"{report[('random', 'a3_step_typo')]['instances']} random and {slow_typo['violations']} / "
        f"{slow_typo['instances']} slow-mixing instances"
    )

    g, p, a = 0.9, 0.01, 0.01
    res = T.check_instance(T.typo_counterexample(g, p, a))
    gap, typo = res["a3_step_typo"]
    d = g * a / ((1 - g * (1 - p)) * (1 - g * (1 - p - a)))
    assert gap == pytest.approx(2 * d, rel=1e-9)
    assert typo == pytest.approx(2 * a / (1 - g), rel=1e-9)
    assert gap / typo == pytest.approx(7.0, abs=0.01)
    gap_c, corrected = res["a3_step_tv"]
    assert gap_c / corrected == pytest.approx((1 - g) ** 2 / ((1 - g * (1 - p)) * (1 - g * (1 - p - a))), rel=1e-9)
    assert gap_c <= corrected
    assert res["lemma4_tv"][0] == pytest.approx(1.0)  # Lemma 4 is attained at t = 1 on this chain
    for name in BOUND_ROWS:
        assert res[name][0] <= res[name][1] + 1e-12, name


def test_corollary1_minorizer_chain():
    """Corollary 1 (with M^{beta,0,CV} built on J_tilde^{beta,0,CV}, see ERRATA.md):
    J(pi) >= M(pi, pi_t) >= M^{beta,0,CV}(pi, pi_t), with equality at pi = pi_t."""
    rng = np.random.default_rng(7)
    for _ in range(300):
        inst = T.random_instance(rng)
        mdp, pi_t, beta, Q_w = inst.mdp, inst.pi_t, inst.beta, inst.Q_w
        ev_t = T.evaluate(mdp, pi_t)
        rho_b = T.visitation(mdp, beta)
        C = T.bound_constant(mdp.gamma)
        tol = 1e-9 * (1 + np.abs(mdp.R).max() / (1 - mdp.gamma))
        cands = np.stack([pi_t, inst.pi])
        m_cv = T.minorizer(ev_t, cands, beta, rho_b, Q_w, mdp.gamma)
        b = T.bound_terms(ev_t, inst.pi, beta, Q_w)
        m = T.local_objective(ev_t, inst.pi) - C * b.zeta * math.sqrt(b.kl_pi_t)
        J = T.evaluate(mdp, inst.pi).J
        assert J >= m - tol and m >= m_cv[1] - tol
        assert m_cv[0] == pytest.approx(ev_t.J, abs=tol)


# ---------------------------------------------------------------- Algorithm 5


def _beta_choices(rng, ev):
    kind = rng.integers(3)
    if kind == 0:
        return ev.pi
    if kind == 1:
        return T.perturb(rng, ev.pi, 10 ** rng.uniform(-3, 0.5))
    return T.random_policy(rng, *ev.pi.shape, 2.0)  # unrelated to pi_i


def _bad_critics(rng, ev):
    kind = rng.integers(4)
    scale = 1.0 + np.abs(ev.Q).max()
    if kind == 0:
        return ev.Q
    if kind == 1:
        return T.noisy_critic(rng, ev.Q, scale * 10 ** rng.uniform(-2, 0.5))
    if kind == 2:
        return -ev.Q  # adversarial
    return 10 * scale * rng.standard_normal(ev.Q.shape)  # unrelated


def test_algorithm5_monotone_improvement_with_arbitrary_beta_and_critic():
    """A.2: J(pi_{i+1}) >= M(pi_{i+1}, pi_i) >= M(pi_i, pi_i) = J(pi_i) whatever beta_i and Q_w are,
    over 12 iterations on 40 random MDPs. Also not vacuous: J does increase, and the same candidate
    search without the penalty (argmax of J_tilde^{beta,0,CV} alone) does decrease J sometimes."""
    rng = np.random.default_rng(8)
    improved = 0
    naive_decreases = 0
    for _ in range(40):
        S, A = int(rng.integers(2, 9)), int(rng.integers(2, 5))
        mdp = T.random_mdp(rng, S, A, float(rng.uniform(0.5, 0.95)), concentration=10 ** rng.uniform(-1, 0.5))
        pi0 = T.random_policy(rng, S, A)
        tr = T.run_algorithm5(mdp, pi0, 12, rng, _beta_choices, _bad_critics)
        tol = 1e-9 * (1 + np.abs(mdp.R).max() / (1 - mdp.gamma))
        assert np.all(np.diff(tr.J) >= -tol), tr.J
        assert np.all(tr.J[1:] >= tr.M - tol)  # the minorizer lower-bounds J at the chosen policy
        assert np.all(tr.M >= tr.J[:-1] - tol)  # ... and is at least M(pi_i, pi_i) = J(pi_i)
        improved += tr.J[-1] - tr.J[0] > 1e-3 * (1 + np.abs(tr.J[0]))
        # negative control: maximize the CV objective alone over the same candidates
        ev = T.evaluate(mdp, pi0)
        for _ in range(3):
            beta, Q_w = _beta_choices(rng, ev), _bad_critics(rng, ev)
            rho_b = T.visitation(mdp, beta)
            cands = T.algorithm5_candidates(rng, ev, rho_b, Q_w)
            j_cv = [T.ipg_objective(ev, c, rho_b, Q_w, 0.0, cv=True) for c in cands]
            naive_decreases += T.evaluate(mdp, cands[int(np.argmax(j_cv))]).J < ev.J - tol
    assert improved >= 20, improved
    assert naive_decreases > 0


def test_algorithm5_relaxed_minorizer_of_footnote_1_is_still_monotone():
    """A.2's footnote 1 says zeta cannot be replaced by its pi-free-coefficient bound
    2 max|A^{pi_i}| D_TV^max(pi, pi_i) without losing M(pi_i, pi_i) = J(pi_i). Checked: the relaxed
    minorizer (both zeta and eps so replaced) stays below M and J, equals J at pi_i, and Algorithm 5
    with it still never decreases J (see ERRATA.md)."""
    rng = np.random.default_rng(11)
    for _ in range(15):
        S, A = int(rng.integers(2, 8)), int(rng.integers(2, 5))
        mdp = T.random_mdp(rng, S, A, float(rng.uniform(0.5, 0.95)), concentration=10 ** rng.uniform(-1, 0.5))
        ev = T.evaluate(mdp, T.random_policy(rng, S, A))
        beta, Q_w = _beta_choices(rng, ev), _bad_critics(rng, ev)
        rho_b = T.visitation(mdp, beta)
        cands = T.algorithm5_candidates(rng, ev, rho_b, Q_w)
        tol = 1e-9 * (1 + np.abs(mdp.R).max() / (1 - mdp.gamma))
        m = T.minorizer(ev, cands, beta, rho_b, Q_w, mdp.gamma)
        m_rel = T.minorizer(ev, cands, beta, rho_b, Q_w, mdp.gamma, relaxed=True)
        J = np.array([T.evaluate(mdp, c).J for c in cands])
        assert np.all(m_rel <= m + tol) and np.all(m <= J + tol)
        assert m_rel[0] == pytest.approx(ev.J, abs=tol)
        tr = T.run_algorithm5(mdp, ev.pi, 10, rng, _beta_choices, _bad_critics, relaxed=True)
        assert np.all(np.diff(tr.J) >= -tol) and np.all(tr.J[1:] >= tr.M - tol)


def test_nu1_bound_is_not_tight_at_current_policy():
    """Why 4.2.2's "beta != pi, nu = 1, CV = true" cannot be the monotone algorithm (A.2 uses nu = 0;
    ERRATA.md 5): at pi = pi_t Theorem 2's nu = 1 bound keeps delta / (1 - gamma) > 0 for an inexact
    critic, so the MM step on M1(pi) = J_tilde^{beta,1,CV}(pi, pi_t) - bound(pi) only guarantees
    J(pi_{t+1}) >= J(pi_t) - delta / (1 - gamma), and does decrease J.

    Independent checks: (1) T.theorem2_bound / T.bound_terms equal Theorem 2 transcribed here with every
    term from Bellman backups (:func:`_theorem2_bound_by_hand`), at pi_t and away from it, nu in {0, 0.5, 1},
    with and without CV; at pi = pi_t the nu = 1 bound is delta / (1 - gamma) and the nu = 0 one 0.
    (2) On 40 instances with beta = pi_t and a wrong critic (-Q, or noisy), the MM step over candidates
    moving towards the critic's greedy policy and T.algorithm5_candidates: M1 <= J for every candidate
    (exact J), the chosen policy lowers J on some instances (a decrease is what a tight bound would
    forbid), never by more than delta / (1 - gamma); the nu = 0 minorizer (Algorithm 5) on the same
    instances and candidates never lowers J. Measured: J fell on 30 / 40 instances, at worst by 4% of
    delta / (1 - gamma)."""
    rng = np.random.default_rng(12)
    for _ in range(20):  # (1) the formula
        inst = T.random_instance(rng)
        ev_t = T.evaluate(inst.mdp, inst.pi_t)
        V, Q = _bellman_values(inst.mdp, inst.pi_t)
        for pi in (inst.pi_t, inst.pi):
            b = T.bound_terms(ev_t, pi, inst.beta, inst.Q_w)
            for nu in (0.0, 0.5, 1.0):
                for cv in (False, True):
                    want = _theorem2_bound_by_hand(inst.mdp.gamma, Q - V[:, None], inst.pi_t, pi, inst.beta, inst.Q_w,
                                                   nu, cv)
                    assert T.theorem2_bound(inst.mdp.gamma, b, nu, cv) == pytest.approx(want, rel=1e-7, abs=1e-9)
        b = T.bound_terms(ev_t, inst.pi_t, inst.beta, inst.Q_w)
        assert T.theorem2_bound(inst.mdp.gamma, b, 1.0, cv=True) == pytest.approx(b.delta / (1 - inst.mdp.gamma))
        assert T.theorem2_bound(inst.mdp.gamma, b, 0.0, cv=True) < 1e-6
    decreased, worst = 0, 0.0
    for i in range(40):  # (2) the MM step
        S, A = int(rng.integers(2, 6)), int(rng.integers(2, 4))
        mdp = T.random_mdp(rng, S, A, float(rng.uniform(0.5, 0.9)), concentration=10 ** rng.uniform(-1, 0.5))
        ev = T.evaluate(mdp, T.random_policy(rng, S, A))
        Q_w = -ev.Q if i % 2 == 0 else T.noisy_critic(rng, ev.Q, 2.0 * (1 + np.abs(ev.A).max()))
        beta, rho_b = ev.pi, ev.rho  # beta = pi_t: the eps term vanishes, only delta is left at pi_t
        greedy = np.eye(A)[T.critic_advantage(Q_w, ev.pi).argmax(-1)]
        alphas = np.geomspace(1e-4, 0.5, 30)[:, None, None]
        cands = np.concatenate([(1 - alphas) * ev.pi + alphas * greedy, T.algorithm5_candidates(rng, ev, rho_b, Q_w)])
        J = np.array([T.evaluate(mdp, c).J for c in cands])
        m1 = np.array([T.ipg_objective(ev, c, rho_b, Q_w, 1.0, cv=True)
                       - T.theorem2_bound(mdp.gamma, T.bound_terms(ev, c, beta, Q_w), 1.0, cv=True) for c in cands])
        tol = 1e-9 * (1 + np.abs(mdp.R).max() / (1 - mdp.gamma))
        delta = T.bound_terms(ev, ev.pi, beta, Q_w).delta
        assert np.all(m1 <= J + tol)  # Theorem 2 holds for every candidate
        assert m1[30] == pytest.approx(ev.J - delta / (1 - mdp.gamma), abs=tol)  # M1(pi_t)
        j_next = J[int(np.argmax(m1))]
        assert j_next >= ev.J - delta / (1 - mdp.gamma) - tol
        decreased += j_next < ev.J - 1e-6 * (1 + abs(ev.J))
        worst = max(worst, (ev.J - j_next) / (delta / (1 - mdp.gamma)))
        m0 = T.minorizer(ev, cands, beta, rho_b, Q_w, mdp.gamma)
        assert J[int(np.argmax(m0))] >= ev.J - tol  # Algorithm 5 (nu = 0): monotone on the same candidates
    print(f"\nnu = 1 MM step: J decreased on {decreased} / 40 instances, worst drop {worst:.3f} of delta / (1 - gamma)")
    assert decreased >= 5, decreased


# ---------------------------------------------------------------- Monte Carlo: 4.2.3's bias/variance


def _enumerated_lr_moments(mdp: T.MDP, pi: np.ndarray, baseline: np.ndarray, horizon: int) -> tuple[np.ndarray, float]:
    """Exact mean ``(S, A)`` and trace of the covariance of the single-trajectory likelihood-ratio estimate
    ``sum_{t < H} gamma^t grad log pi(a_t|s_t) (Q_hat_t - b(s_t))`` (Eq. 4.1's first term with a state
    baseline, Q_hat_t the reward-to-go within the horizon) of the softmax-tabular ``pi``, by enumerating every
    (s_0, a_0, ..., s_{H-1}, a_{H-1}) with its probability; grad_theta[s, .] log pi(a|s) = e_a - pi(.|s)."""
    S, A = pi.shape
    g = mdp.gamma
    mean, second = np.zeros((S, A)), 0.0
    for path in itertools.product(range(S * A), repeat=horizon):
        s, a = np.divmod(np.asarray(path), A)
        p = mdp.rho0[s[0]] * np.prod(pi[s, a]) * np.prod(mdp.P[s[:-1], a[:-1], s[1:]])
        if p == 0.0:
            continue
        r = mdp.R[s, a]
        to_go = np.array([sum(g ** (k - t) * r[k] for k in range(t, horizon)) for t in range(horizon)])
        est = np.zeros((S, A))
        for t in range(horizon):
            est[s[t]] += g ** t * (to_go[t] - baseline[s[t]]) * (np.eye(A)[a[t]] - pi[s[t]])
        mean += p * est
        second += p * float((est ** 2).sum())
    return mean, second - float((mean ** 2).sum())


def test_nu_bias_is_linear_and_lr_variance_quadratic():
    """4.2.3: the bias of Eq. 4.1 is nu times the nu = 1 bias and the variance of the likelihood-ratio part
    scales as (1 - nu)^2, checked against quantities computed here, not by the code under test:

    1. exact: T.policy_gradient equals the finite-difference gradient of J from Bellman backups, and
       T.expected_critic_gradient (E_beta[grad Qbar_w], Eq. 4.1's analytic term) the finite-difference
       gradient of sum_s rho^beta(s) E_pi Q_w(s, .) with rho^beta summed from the state marginals;
    2. T.nu_bias_variance (independent batches per nu, horizon where gamma^H <= 1e-8): bias ratio nu and
       variance ratio (1 - nu)^2 within 4 se, with its nu = 1 bias direction b1 the one of (1);
    3. T.ipg_gradient_samples at a short horizon H = 4 on a 3-state, 2-action MDP, against the exact
       moments from enumerating all 6^4 (state, action) paths (:func:`_enumerated_lr_moments`, the baseline
       V^pi from Bellman backups): mean = (1 - nu) E[LR_H] + nu E_beta[grad Qbar_w] per coordinate (4.5 se)
       and trace variance = (1 - nu)^2 tr Cov[LR_H] (4.5 se); E[LR_H] also equals the finite-difference
       gradient of the H-step return. A wrong weight (nu^2, 1 for the analytic term), a dropped gamma^t or a
       wrong score function fails (3); a wrong analytic term fails (1)."""
    # 1 and 2: the README's numbers (bias ratio 0.2499 at nu = 0.25, variance ratio 0.250 at nu = 0.5)
    rng = np.random.default_rng(9)
    S, A = 4, 3
    mdp = T.random_mdp(rng, S, A, 0.8, concentration=0.5)
    theta = rng.standard_normal((S, A))
    pi = T.softmax(theta)
    beta = T.perturb(rng, pi, 2.0)
    ev = T.evaluate(mdp, pi)
    Q_w = T.noisy_critic(rng, ev.Q, 2.0 * float(np.abs(ev.A).max()))
    rho_b = _discounted_visitation(mdp, beta)
    grad_fd = _fd_grad(lambda th: float(mdp.rho0 @ _bellman_values(mdp, T.softmax(th), 400)[0]), theta)
    critic_fd = _fd_grad(lambda th: float(rho_b @ (T.softmax(th) * Q_w).sum(-1)), theta)
    np.testing.assert_allclose(T.policy_gradient(mdp, theta), grad_fd, atol=1e-6)
    np.testing.assert_allclose(T.expected_critic_gradient(theta, T.visitation(mdp, beta), Q_w), critic_fd, atol=1e-6)
    assert np.linalg.norm(critic_fd - grad_fd) > 0.1  # the nu = 1 bias is not small: the ratios mean something
    nus = [0.0, 0.25, 0.5, 0.75, 1.0]
    res = T.nu_bias_variance(mdp, theta, beta, Q_w, nus, rng, n=20000)
    print("\nnu, bias ratio (se), |bias| ratio, var ratio (se):")
    for i, nu in enumerate(nus):
        print(
            f"  {nu:.2f}  {res['bias_ratio'][i]:.4f} ({res['bias_se'][i]:.4f})  {res['bias_norm_ratio'][i]:.4f}"
            f"  {res['var_ratio'][i]:.4f} ({res['var_ratio_se'][i]:.4f})"
        )
    for i, nu in enumerate(nus):
        assert abs(res["bias_ratio"][i] - nu) <= 4 * res["bias_se"][i] + 1e-6, (nu, res["bias_ratio"][i])
        assert res["bias_se"][i] < 0.04  # tight enough to tell nu from nu^2 or sqrt(nu)
        assert abs(res["var_ratio"][i] - (1 - nu) ** 2) <= 4 * res["var_ratio_se"][i] + 1e-12, (nu, res["var_ratio"][i])
    assert np.all(res["var_ratio_se"][1:4] < 0.05)
    assert res["bias_ratio"][-1] == pytest.approx(1.0, abs=1e-9) and res["var"][-1] < 1e-20  # nu = 1: no sampling
    assert res["bias_norm_ratio"][0] < 0.1 and res["bias_norm_ratio"][-1] == pytest.approx(1.0)

    # 3: the estimator itself against exact enumerated moments at a short horizon
    rng = np.random.default_rng(13)
    S, A, H = 3, 2, 4
    mdp = T.random_mdp(rng, S, A, 0.7, concentration=0.7)
    theta = rng.standard_normal((S, A))
    pi = T.softmax(theta)
    beta = T.perturb(rng, pi, 1.5)
    V, Q = _bellman_values(mdp, pi)
    Q_w = T.noisy_critic(rng, Q, 2.0)
    rho_b = _discounted_visitation(mdp, beta)
    critic_fd = _fd_grad(lambda th: float(rho_b @ (T.softmax(th) * Q_w).sum(-1)), theta)
    lr_mean, lr_var = _enumerated_lr_moments(mdp, pi, V, H)
    np.testing.assert_allclose(lr_mean, _fd_grad(lambda th: _finite_horizon_J(mdp, T.softmax(th), H), theta), atol=1e-6)
    assert np.abs(critic_fd - lr_mean).max() > 0.05 and lr_var > 0.05
    n = 40000
    for nu in (0.0, 0.3, 0.7, 1.0):
        g = T.ipg_gradient_samples(mdp, theta, nu, rho_b, Q_w, rng, n, horizon=H).reshape(n, -1)
        want = ((1 - nu) * lr_mean + nu * critic_fd).ravel()
        se = g.std(0, ddof=1) / np.sqrt(n)
        assert np.all(np.abs(g.mean(0) - want) <= 4.5 * se + 1e-6), (nu, g.mean(0), want, se)
        dev2 = ((g - want) ** 2).sum(-1)
        var_se = dev2.std(ddof=1) / np.sqrt(n)
        assert abs(dev2.mean() - (1 - nu) ** 2 * lr_var) <= 4.5 * var_se + 1e-9, (nu, dev2.mean(), (1 - nu) ** 2 * lr_var)
        if nu < 1.0:
            assert var_se < 0.05 * (1 - nu) ** 2 * lr_var  # the variance is pinned to within ~20% at 4.5 se


def test_cv_estimator_mean_and_variance_reduction():
    """Eq. 4.5's Monte Carlo mean equals the gradient of J_tilde^{beta,nu,CV} at pi_t, and with an
    accurate critic the residual likelihood-ratio term has a lower variance than the plain one (4.1.1)."""
    rng = np.random.default_rng(10)
    S, A = 4, 3
    mdp = T.random_mdp(rng, S, A, 0.8, concentration=0.5, reward_scale=1.0)
    mdp = T.MDP(mdp.P, mdp.R + 2.0, mdp.rho0, mdp.gamma)  # offset rewards: large returns, large LR variance
    theta = rng.standard_normal((S, A))
    pi = T.softmax(theta)
    beta = T.perturb(rng, pi, 1.0)
    ev = T.evaluate(mdp, pi)
    rho_b = T.visitation(mdp, beta)
    Q_w = T.noisy_critic(rng, ev.Q, 0.5)
    n, nu = 20000, 0.4
    g = T.ipg_gradient_samples(mdp, theta, nu, rho_b, Q_w, rng, n, cv=True).reshape(n, -1)
    expected = _fd_grad(lambda th: T.ipg_objective(ev, T.softmax(th), rho_b, Q_w, nu, cv=True), theta).ravel()
    se = g.std(0, ddof=1) / math.sqrt(n)
    assert np.all(np.abs(g.mean(0) - expected) <= 4.5 * se + 1e-6)
    H = T.horizon_for(mdp.gamma)
    s, a, r = T.sample_trajectories(mdp, pi, rng, n, H)
    var_plain = T.lr_gradient_samples(mdp, pi, s, a, r).reshape(n, -1).var(0).sum()
    var_cv = T.lr_gradient_samples(mdp, pi, s, a, r, Q_w=ev.Q).reshape(n, -1).var(0).sum()
    assert var_cv < 0.2 * var_plain, (var_cv, var_plain)


# ---------------------------------------------------------------- command line


def test_cli_writes_csv(tmp_path, capsys):
    out = tmp_path / "bounds.csv"
    assert T.main(["--instances", "20", "--slow-instances", "20", "--out", str(out)]) == 0
    lines = out.read_text().splitlines()
    assert lines[0].startswith("family,statement,")
    assert len(lines) == 1 + 2 * len(T.STATEMENTS)
    assert "theorem2_cv" in capsys.readouterr().out
