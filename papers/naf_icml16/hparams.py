"""Pinned hyperparameters of chapter 3 (NAF, NAF-P and the DDPG comparison), each value cited.

The thesis pins the networks (3.3: two layers of 200 ReLU per output), I = 5 updates per env step
for both methods (3.3), the NAF-P switch-on step (Fig. 3.3) and the sweep space of 3.3.1 (batch
norm on/off, Adam lr in {1e-4, 1e-3, 1e-2}, exploration noise scale in {0.1, 0.3, 1.0}), of which
Table 3.2 reports the best per domain. It does not give the best point per domain, so there are
no per-task presets: every task uses the dataclass defaults, i.e. the sweep point the chapter's
model-based experiments fix (lr 1e-3, noise 0.3; 3.3.2), with batch norm off (Algorithm 1
has none; the on/off choice is a sweep axis). The values the thesis leaves open (minibatch,
gamma, tau, replay size, OU theta) are the DDPG paper's (Lillicrap et al. 2016, supp. 7); the
chapter README tabulates every choice.

DDPG, the comparison method, is :class:`common.ddpg.DDPGConfig` with preset ``ch3`` (2x200 ReLU,
I = 5; the rest the DDPG paper's), and at a sweep point its batch norm, Adam rates and noise scale
are set by :func:`ddpg_overrides`.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

from common.config import ConfigError, hp, replace, validate
from common.noise import KINDS

BN_LAYERS = ("all", "hidden", "rllab")  # NAFConfig.bn_layers
BN_TARGET_MODES = ("eval", "train", "joint")  # NAFConfig.bn_target_mode


@dataclass(frozen=True)
class NAFConfig:
    """NAF hyperparameters. Thesis values are cited; where it is silent, DDPG-paper values (supp. 7)."""

    hidden: tuple[int, ...] = hp((200, 200), lo=1)  # 3.3: "two layers of 200 ReLU" for each of V, L, mu
    shared_torso: bool = False  # 3.3 reads as one network per output (default); True: one torso, three heads
    batch_norm: bool = False  # 3.3.1: swept on/off (Algorithm 1 has none: off by default); placement ours, README
    bn_decay: float = hp(0.99, lo=0.0, hi=1.0, lo_open=True)  # ours: running-statistics decay per update (thesis silent)
    # Which layer inputs batch norm normalizes (batch_norm only; the thesis says nowhere). "all": the input of every
    # layer, the linear output layer's included (ours). "hidden": the state input and the hidden
    # layers' inputs, not the output layer's, so a train-mode V's batch mean is not pinned to b_out + w_out . offset.
    # Reading: the DDPG paper (supp. 7) normalizes "the state input and all layers of the mu network and all layers of
    # the Q network prior to the action input"; V, L and mu are all parts of NAF's Q. "rllab": the author's rllab++
    # NAFMLPQFunction (sandbox/rocky/tf/q_functions/naf_mlp_q_function.py): batch norm before every hidden layer of
    # the V, L and mu branches and before mu's output layer, none before V's and L's output layers.
    bn_layers: str = hp("all", choices=BN_LAYERS)
    # Batch-norm mode of the bootstrap V'(s') (batch_norm only; the thesis is silent). "train" (default): the target
    # network on the s' minibatch with that minibatch's statistics (target_stats neither read nor updated by it). The
    # DDPG paper (3): batch norm "maintains a running average of the mean and variance to use for normalization during
    # testing (in our case, during exploration or evaluation)", so a forward made in training, the target's included,
    # uses the minibatch's statistics. "eval": running statistics (target_stats), as acting and evaluation; rllab++'s
    # DDPG computes its targets so (target_qf.get_qval, compiled with deterministic=True), and with it plain
    # batch-normed NAF diverged in every seed of diag_bn (RESULTS.md); RESULTS.md's "Fig. 3.4 / Table 3.3" runs used it.
    # "joint": the online network's loss forward and the target network's forward both run on [s; s'] (2 x batch_size
    # rows) in train mode, so Q(s, a) and V'(s') are normalized over the same rows, each network with its own weights
    # (the online running statistics then move towards the joint batch's). See NAF.bootstrap_value.
    bn_target_mode: str = hp("train", choices=BN_TARGET_MODES)
    # Extra update metrics (NAF.metric_names): bn_target_gap, bn_mode_gap, per-layer batch/running variance log-ratios
    # and mean shifts. Diagnostics only: off by default so default runs' metrics.csv keep their columns. Ours.
    bn_diagnostics: bool = False
    lr: float = hp(1e-3, lo=0.0, hi=1.0, lo_open=True)  # 3.3.1 sweeps {1e-4, 1e-3, 1e-2}; 1e-3: model-based runs, rllab++ qf lr
    gamma: float = hp(0.99, lo=0.0, hi=1.0)  # thesis silent; DDPG paper supp. 7 and rllab++: 0.99
    tau: float = hp(1e-3, lo=0.0, hi=1.0, lo_open=True)  # thesis silent; DDPG paper supp. 7 and rllab++: 0.001
    batch_size: int = hp(64, lo=1)  # thesis silent; DDPG paper supp. 7 and rllab++ qf batch: 64
    updates_per_step: int = hp(5, lo=1)  # 3.3: "the Q-learning update 5 times per each step of experience (I = 5)"
    final_init: float | None = hp(3e-3, lo=0.0, lo_open=True)  # thesis silent; DDPG paper supp. 7: U[-3e-3, 3e-3]
    reward_scale: float = hp(1.0, lo=0.0, lo_open=True)  # multiplies r in the target (1: the task's rewards)
    noise: str = hp("ou", choices=KINDS)  # 3.1.1: Ornstein-Uhlenbeck process noise (Lillicrap et al.)
    noise_sigma: float = hp(0.3, lo=0.0)  # 3.3.1 sweeps {0.1, 0.3, 1.0}; 0.3: model-based runs, rllab++ OU sigma
    noise_theta: float = hp(0.15, lo=0.0, hi=1.0, lo_open=True)  # thesis silent; DDPG paper supp. 7: OU theta 0.15
    precision_noise: bool = False  # NAF-P (3.1.1, Eq. 3.4): OU innovations from N(0, c P(s)^-1)
    precision_start: int = hp(50_000, lo=0)  # Fig. 3.3: "Precision term is not used until step 50,000" (env steps)
    precision_rate: float = hp(0.01, lo=0.0, hi=1.0, lo_open=True)  # ours: EMA rate of NAF-P's adaptive scale, per env step

    def __post_init__(self):
        validate(self)
        if self.bn_layers == "rllab" and self.shared_torso:
            raise ConfigError("NAFConfig.bn_layers = 'rllab' places batch norm per branch (V, L, mu); it needs "
                              "shared_torso = False")
        for name in ("bn_layers", "bn_target_mode"):
            default = type(self).__dataclass_fields__[name].default
            if getattr(self, name) != default and not self.batch_norm:
                raise ConfigError(f"NAFConfig.{name} = {getattr(self, name)!r} chooses a batch-norm variant; it needs "
                                  f"batch_norm = True (without batch norm only {default!r} applies)")
        if self.precision_noise and self.noise != "ou":
            raise ConfigError(f"NAFConfig.precision_noise replaces the innovations of the OU process; "
                              f"it needs noise = 'ou', got {self.noise!r}")


# The chapter's methods and what each changes from the defaults.
NAF_METHODS: dict[str, dict] = {
    "naf": {},
    "naf_p": {"precision_noise": True},  # 3.1.1 / Fig. 3.3: NAF-P
}
DDPG_PRESET = "ch3"  # common.ddpg.PRESETS["ch3"]: 3.3 "two layers of 200 ReLU", I = 5 for DDPG too
# (The chapter's typed methods, these and DDPG, Algorithm 2's and the sweep points, are experiments.METHODS.)

# 3.3.1: "the most sensitive hyperparameters [are] presence or absence of batch normalization, base
# learning rate for Adam in {1e-4, 1e-3, 1e-2}, and exploration noise scale in {0.1, 0.3, 1.0}".
SWEEP_BATCH_NORM = (False, True)
SWEEP_LR = (1e-4, 1e-3, 1e-2)
SWEEP_NOISE = (0.1, 0.3, 1.0)
# DDPG has two Adam rates; the "base learning rate" is its critic's, the actor's keeps the DDPG
# paper's ratio 1e-4 / 1e-3 (supp. 7). Ours: the thesis does not say how it mapped one base rate.
DDPG_ACTOR_LR_RATIO = 0.1


def sweep_points() -> list[tuple[bool, float, float]]:
    """The 18 (batch_norm, lr, noise scale) points of the 3.3.1 sweep."""
    return list(itertools.product(SWEEP_BATCH_NORM, SWEEP_LR, SWEEP_NOISE))


def naf_overrides(batch_norm: bool, lr: float, noise: float) -> dict:
    """NAFConfig fields of one sweep point."""
    return {"batch_norm": batch_norm, "lr": lr, "noise_sigma": noise}


def ddpg_overrides(batch_norm: bool, lr: float, noise: float) -> dict:
    """DDPGConfig fields of one sweep point (on top of preset ``ch3``).

    Batch norm is the shared learner's, placed as in the DDPG paper (supp. 7: the state input and
    every layer of mu, Q's layers before the action input; chapter README); the base lr is the
    critic's, the actor's is ``DDPG_ACTOR_LR_RATIO`` times it; the noise scale is OU sigma.
    """
    return {"batch_norm": batch_norm, "critic_lr": lr, "actor_lr": lr * DDPG_ACTOR_LR_RATIO, "noise_sigma": noise}


def default_point() -> tuple[bool, float, float]:
    """The sweep point of :class:`NAFConfig`'s defaults (the point every default run uses)."""
    c = NAFConfig()
    return c.batch_norm, c.lr, c.noise_sigma


def naf_config(method: str, **overrides) -> NAFConfig:
    """NAFConfig of ``method`` (``naf`` or ``naf_p``) with ``overrides`` applied; clear errors."""
    if method not in NAF_METHODS:
        raise ConfigError(f"unknown NAF method {method!r}; known: {list(NAF_METHODS)}")
    return replace(NAFConfig(), {**NAF_METHODS[method], **overrides})
