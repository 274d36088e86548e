"""Chapter 4 hyperparameters, each cited: the thesis (4.4, Table 4.2, A.4.1) first; where it is
silent, the authors' rllab++ code (rlbayes/rllabplusplus; the chapter README lists each choice), marked.

:class:`IPGConfig` is Algorithm 3 with its three switches (beta, nu, useCV) and everything around
it: the TRPO policy optimizer, GAE, the baseline and the off-policy critic. TRPO and Q-Prop are
points of the same family (Table 4.1); :data:`METHODS` names every row of Table 4.2 and the
curves of Figs. 4.1-4.2, :data:`DOMAINS` the per-domain values of A.4.1.
"""

from __future__ import annotations

from dataclasses import dataclass

from common.config import ConfigError, hp, replace, validate

CVS = ("none", "taylor", "reparam")
ETAS = ("standard", "conservative", "aggressive")
BETAS = ("pi", "rand", "last")
EXPLORATIONS = ("gaussian", "ou")
BASELINE_FITS = ("before", "after")


@dataclass(frozen=True)
class IPGConfig:
    """One member of the IPG family (Algorithm 3) with its TRPO optimizer and Q_w critic."""

    # --- Algorithm 3's switches
    nu: float = hp(0.0, lo=0.0, hi=1.0)  # Eq. 4.1: weight of the analytic (critic) gradient; 0 = TRPO / Q-Prop
    cv: str = hp("none", choices=CVS)  # useCV (4.1.1): "taylor" = Q-Prop's first-order CV, "reparam" = Q_w(s,a) - E_pi Q_w
    eta: str = hp("standard", choices=ETAS)  # Q-Prop's CV weight: 1, 1[A_hat A_bar > 0] (conservative) or sign (aggressive)
    beta: str = hp("pi", choices=BETAS)  # Algorithm 3 line 11: analytic-term states: on-policy batch, uniform replay, last replay
    beta_size: int = hp(0, lo=0)  # M, the number of beta states for "rand"/"last" (0: the on-policy batch size; Table 4.2)
    # Q-Prop's Taylor CV with beta != pi: the analytic term's weight on the replay states. "mean_eta" (ours, default:
    # the batch mean of eta stands in, Eq. 4.5's second approximation); "one": rllab++'s (npo.py drops eta on the
    # replay states: `reduce_mean(off_e_qval)  # * eta_var`); RESULTS.md "Fig. 4.1a".
    offpolicy_eta: str = hp("mean_eta", choices=("mean_eta", "one"))
    mc_samples: int = hp(1, lo=1)  # A.4.1: m = 1 reparameterized sample per state for E_pi Q_w
    exploration: str = hp("gaussian", choices=EXPLORATIONS)  # 4.4.2: on-policy Gaussian; "ou": mu + OU noise (IPG-nu=1-OU)
    ou_theta: float = hp(0.15, lo=0.0, hi=1.0, lo_open=True)  # rllab++'s DDPG OU theta
    ou_sigma: float = hp(0.3, lo=0.0)  # rllab++'s DDPG OU sigma
    # --- batch, returns, baseline
    batch_size: int = hp(5000, lo=1)  # 4.4 / Table 4.2: 5000 transitions per policy update (10000 Humanoid)
    gamma: float = hp(0.99, lo=0.0, hi=1.0)  # rllab++'s discount (sandbox/rocky/tf/launchers/launcher_utils.py)
    gae_lambda: float = hp(0.97, lo=0.0, hi=1.0)  # A.4.1: GAE(lambda = 0.97)
    baseline_fit: str = hp("before", choices=BASELINE_FITS)  # Algorithm 3 line 2 fits V before line 3; rllab++: "after"
    baseline_reg: float = hp(1e-5, lo=0.0)  # rllab++: ridge coefficient of rllab's linear feature baseline
    normalize_signal: bool = hp(True)  # A.4.1: the learning signal is standardized (zero mean, unit variance)
    # --- TRPO (A.4.1: "trust-region update in TRPO is used as the policy optimizer")
    step_size: float = hp(0.01, lo=0.0, lo_open=True)  # KL bound delta; A.4.1 per domain (DOMAINS); 0.01 = rllab default
    policy_hidden: tuple[int, ...] = hp((100, 50))  # A.4.1: 100-50 tanh, linear output
    init_std: float = hp(1.0, lo=0.0, lo_open=True)  # rllab++: learned log-std initialized at std 1
    cg_iters: int = hp(10, lo=1)  # rllab++'s TRPO: 10 conjugate-gradient iterations
    cg_damping: float = hp(1e-5, lo=0.0)  # rllab++'s TRPO: damping of the Fisher-vector product
    backtrack_ratio: float = hp(0.8, lo=0.0, hi=1.0, lo_open=True)  # rllab++'s TRPO line search
    max_backtracks: int = hp(15, lo=1)  # rllab++'s TRPO line search
    # --- off-policy critic Q_w (A.4.1: "the standard Q-fitting routine from DDPG")
    critic_hidden: tuple[int, ...] = hp((100, 100))  # A.4.1: 100-100 ReLU; action joins the 2nd layer (rllab++)
    critic_lr: float = hp(1e-3, lo=0.0, lo_open=True)  # A.4.1 per domain (DOMAINS); 1e-3 = rllab++ default
    critic_batch: int = hp(64, lo=1)  # A.4.1: batch size 64
    critic_tau: float = hp(0.001, lo=0.0, hi=1.0, lo_open=True)  # A.4.1: target network tau = 0.001
    replay_capacity: int = hp(1_000_000, lo=1)  # A.4.1: experience replay of size 1e6
    critic_updates_ratio: float = hp(1.0, lo=0.0)  # rllab++: ceil(batch x ratio) Adam steps per iteration
    critic_min_pool: int = hp(1000, lo=0)  # rllab++: critic training starts at 1000 samples
    cv_before_fit: bool = hp(False)  # Algorithm 3 fits Q_w first (line 2); rllab++ computes A_bar before (rllab/sampler/base.py)

    def __post_init__(self):
        validate(self)
        if self.eta != "standard" and self.cv != "taylor":
            raise ConfigError(f"eta={self.eta!r} is Q-Prop's Taylor control variate weight; it needs cv='taylor' "
                              f"(got cv={self.cv!r})")
        if self.exploration == "ou" and self.nu != 1.0:
            raise ConfigError(f"exploration='ou' acts with mu + OU noise, whose actions have no likelihood under pi; "
                              f"only nu = 1 (no likelihood-ratio term) allows it (got nu={self.nu})")

    @property
    def uses_critic(self) -> bool:
        """Whether the update reads Q_w (nu > 0 or a control variate); TRPO does not fit one."""
        return self.nu > 0.0 or self.cv != "none"

    @property
    def critic_steps(self) -> int:
        return int(-(-self.batch_size * self.critic_updates_ratio // 1))

    @property
    def n_beta(self) -> int:
        return self.beta_size or self.batch_size


# Table 4.1 / Table 4.2 rows and the curves of Figs. 4.1-4.2. Q-Prop is the conservative variant
# (Q-Prop paper, Table 1 reports TR-c-Q-Prop); IPG-cv uses the reparameterized CV
# (A.4.1: "for the reparameterized control variates, we use Monte Carlo sample size m = 1").
_ROWS = {
    "trpo": {"nu": 0.0, "cv": "none"},
    "qprop": {"nu": 0.0, "cv": "taylor", "eta": "conservative"},
    "ipg_nu0.2": {"nu": 0.2, "cv": "none"},
    "ipg_cv_nu0.2": {"nu": 0.2, "cv": "reparam"},
    "ipg_nu1": {"nu": 1.0, "cv": "none"},
}
TABLE_4_2_ROWS = tuple(_ROWS)
# Not a thesis row: Q-Prop with eta = 1 (standard), which keeps Eq. 4.5 unbiased at beta = pi, nu = 0
# where the conservative eta of the "qprop" row is biased by a wrong critic (verify/test_qprop.py::
# test_qprop_conservative_and_aggressive_eta_are_biased_standard_is_not). A named option beside Table 4.2:
# qprop_standard-pi is a row of table_4_2's local grid (experiments.LOCAL_TABLE_METHODS), not of its paper grid.
_EXTRA_ROWS = {"qprop_standard": {**_ROWS["qprop"], "eta": "standard"}}
METHODS: dict[str, dict] = {
    **{f"{k}-pi": {**v, "beta": "pi"} for k, v in {**_ROWS, **_EXTRA_ROWS}.items()},
    **{f"{k}-rand": {**v, "beta": "rand"} for k, v in {**_ROWS, **_EXTRA_ROWS}.items() if k != "trpo"},  # TRPO: "N.A."
    # Fig. 4.1a: nu = 0 with Q-Prop's CV, beta states from the replay ("last05000" = Q-Prop)
    "ipg_beta_rand05000": {**_ROWS["qprop"], "beta": "rand", "beta_size": 5000},
    "ipg_beta_rand30000": {**_ROWS["qprop"], "beta": "rand", "beta_size": 30000},
    "ipg_beta_last30000": {**_ROWS["qprop"], "beta": "last", "beta_size": 30000},
    # Fig. 4.1b: IPG-nu=1 with on-policy exploration and with DDPG's OU noise
    "ipg_nu1-ou": {**_ROWS["ipg_nu1"], "beta": "pi", "exploration": "ou"},
}

# A.4.1: "the trust-region step size ... 0.1 for HalfCheetah-v1 and Humanoid-v1, and 0.01 for
# Ant-v1 and Walker2d-v1, while the learning rate for ADAM in critic update is ... 1e-4 for
# HalfCheetah-v1, Ant-v1, Humanoid-v1, and 1e-3 for Walker2d-v1"; Table 4.2: batch 10000 Humanoid.
DOMAINS: dict[str, dict] = {
    "HalfCheetah-v5": {"step_size": 0.1, "critic_lr": 1e-4},
    "Humanoid-v5": {"step_size": 0.1, "critic_lr": 1e-4, "batch_size": 10_000},
    "Ant-v5": {"step_size": 0.01, "critic_lr": 1e-4},
    "Walker2d-v5": {"step_size": 0.01, "critic_lr": 1e-3},
}


def ipg_config(task: str, method: str, **overrides) -> IPGConfig:
    """The ``method`` point (:data:`METHODS`) with ``task``'s A.4.1 values (:data:`DOMAINS`), then overrides."""
    if method not in METHODS:
        raise ConfigError(f"unknown chapter-4 method {method!r}; known: {sorted(METHODS)}")
    return replace(IPGConfig(), {**DOMAINS.get(task, {}), **METHODS[method], **overrides})
