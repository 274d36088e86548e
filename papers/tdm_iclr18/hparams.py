"""Chapter 5 hyperparameters, each cited: the thesis (5.3, B.1.1-B.1.6) first; where it gives a grid
but not the chosen point, the authors' code (rlkit v0.1.2, REFERENCE.md "Chapter 5"), marked.

The base learner of TDM and of the DDPG / HER / DDPG-sparse baselines is the shared DDPG with
preset ``ch5`` (B.1.3: 2x300 ReLU, tanh policy output, batch 128, replay 1e6, polyak 0.999, Adam
with actor lr 1e-4 and critic lr 1e-3 from {1e-4, 1e-3}, the action at the critic's input, OU
theta 0.1 sigma 0.1 from rlkit's examples). :class:`TDMConfig` holds what TDM adds.
"""

from __future__ import annotations

from dataclasses import dataclass

from common.config import ConfigError, hp, replace, validate
from common.ddpg import DDPGConfig, ddpg_config

DDPG_PRESET = "ch5"
RELABELS = ("future", "buffer")
LOSSES = ("mse", "huber")
EXTRACTIONS = ("auto", "eq_5_8", "eq_5_9")
TAU_SCHEDULES = ("cycle", "remaining")
TAU_INPUTS = ("raw", "scaled")


@dataclass(frozen=True)
class TDMConfig:
    """What TDM adds to its DDPG base learner (Algorithm 4, B.1)."""

    max_tau: int = hp(15, lo=0)  # B.1.2: tau_max from {15, 25, H-1}; per-task values in TASK_PRESETS
    reward_scale: float = hp(1.0, lo=0.0, lo_open=True)  # B.1.2: grid {0.01, 1, 100, 10000}; per task in TASK_PRESETS
    vectorized: bool = hp(True)  # 5.3.1 / B.1.5: each component of f regressed on its own target (False: scalar)
    relabel: str = hp("future", choices=RELABELS)  # B.1.1: goals = future states of the same trajectory (strategy 1)
    rollout_goal_fraction: float = hp(0.0, lo=0.0, hi=1.0)  # B.1.1 relabels every sample; rlkit keeps 25% rollout goals
    loss: str = hp("mse", choices=LOSSES)  # Algorithm 4 line 11: squared error (rlkit: Huber, delta 1)
    extraction: str = hp("auto", choices=EXTRACTIONS)  # B.1.6: Eq. 5.8 for reacher and pusher, Eq. 5.9 otherwise
    goal_candidates: int = hp(10_000, lo=1)  # B.1.6: "sample 10,000 different vectors and choose the best value"
    # The rollout's tau at episode step t. "cycle": max_tau, max_tau - 1, ..., 0, max_tau, ... (rlkit, REFERENCE.md);
    # "remaining": min(max_tau, H - 1 - t), Algorithm 4 line 4's MPC(r_c, s_t, Q, T - t), so the last action has tau 0.
    tau_schedule: str = hp("cycle", choices=TAU_SCHEDULES)
    # How tau enters Q and pi. "raw": the integer as a scalar input (rlkit, REFERENCE.md); "scaled": tau / max_tau in
    # [0, 1] (named option; RESULTS.md "Diagnosis": with raw tau the critic's second layer is dead at tau = max_tau).
    tau_input: str = hp("raw", choices=TAU_INPUTS)

    def __post_init__(self):
        validate(self)


# Per-task points. The thesis reports its grids (B.1.2) but not the point chosen per task; these
# are the authors' example scripts (REFERENCE.md: rlkit reacher_7dof / cheetah / ant_position /
# ant_position_and_velocity), except the pusher, which has no example there (ours: the reacher's
# scale and I, tau_max 15 from the B.1.2 grid). "I" is DDPGConfig.updates_per_step. "extraction", where
# given, departs from B.1.6's choice ("auto"): on the reacher the thesis's Eq. 5.8 candidate search fails
# (RESULTS.md "Diagnosis": f does not rank its candidates) and rlkit's reacher example hands the full-state
# goal to the policy, Eq. 5.9.
TASK_PRESETS: dict[str, dict] = {
    "reacher7dof": {"max_tau": 10, "reward_scale": 100.0, "I": 25, "extraction": "eq_5_9"},  # rlkit (max_tau 10 is outside B.1.2's grid)
    "pusher2d": {"max_tau": 15, "reward_scale": 100.0, "I": 25},  # ours (see above)
    "cheetah_vel": {"max_tau": 10, "reward_scale": 10.0, "I": 25},  # rlkit
    "ant_pos": {"max_tau": 49, "reward_scale": 10.0, "I": 5},  # rlkit
    "ant_posvel": {"max_tau": 32, "reward_scale": 1000.0, "I": 10},  # rlkit
}
# Departures of every task's TDM from the thesis's literal settings, each the authors' code's value (REFERENCE.md,
# rlkit v0.1.2) and each decided by a measurement (RESULTS.md "Diagnosis"); the thesis's values stay reachable as
# options (README "Departures from the thesis's literal settings"):
# - loss Huber (delta 1) instead of Algorithm 4 line 11's squared error, and 25% of each minibatch keeping its
#   rollout goal (B.1.1 relabels every sample): with both, the reacher learned (0.23 at 10,000 steps, seed 0); with
#   the thesis's two it ended at 0.50 (same seed, same target rule).
# - the actor steps before the critic (rlkit's order; the thesis does not say).
TDM_DEPARTURES = {"loss": "huber", "rollout_goal_fraction": 0.25}
DDPG_DEPARTURES = {"actor_first": True,
                   # B.1.3's "polyak averaging coefficient of 0.999" read as one Polyak step per env step
                   # (DDPGConfig.target_every 0), not per gradient step: at I = 25 a per-update 0.999 has a time
                   # constant of 40 env steps and TDM diverges (RESULTS.md "Diagnosis"); per env step it is 1,000 env
                   # steps, the period of rlkit's hard target copy. A reading of the thesis, not a departure.
                   "target_every": 0}


def tdm_configs(task: str, tdm: dict | None = None, ddpg: dict | None = None) -> tuple[TDMConfig, DDPGConfig]:
    """The task's TDM point (TASK_PRESETS) on DDPG preset ch5, with field overrides applied."""
    if task not in TASK_PRESETS:
        raise ConfigError(f"no TDM preset for task {task!r}; known: {sorted(TASK_PRESETS)}")
    p = TASK_PRESETS[task]
    point = {k: v for k, v in p.items() if k != "I"}
    tcfg = replace(TDMConfig(), {**TDM_DEPARTURES, **point, **(tdm or {})})
    # gamma 1: Eq. 5.5 has no discount (TDM's target never reads gamma; the value keeps config.json truthful)
    dcfg = ddpg_config(DDPG_PRESET, **{"updates_per_step": p["I"], "gamma": 1.0, **DDPG_DEPARTURES, **(ddpg or {})})
    return tcfg, dcfg
