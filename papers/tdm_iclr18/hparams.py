"""Chapter 5 hyperparameters, each cited: the thesis (5.3, B.1.1-B.1.6), the authors' ICLR 2018 runs
(``AUTHORS_CODE.md``: repository jcoreyes/erl, file and commit per field) and their later rlkit v0.1.2
examples, as three named configurations (:data:`CONFIGURATIONS`; the default is the one that reproduces
Fig. 5.2, README "Configurations").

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

    max_tau: int = hp(15, lo=0)  # B.1.2: tau_max from {15, 25, H-1}; per-task values in task_point
    reward_scale: float = hp(1.0, lo=0.0, lo_open=True)  # B.1.2: grid {0.01, 1, 100, 10000}; per task in task_point
    vectorized: bool = hp(True)  # 5.3.1 / B.1.5: each component of f regressed on its own target (False: scalar)
    relabel: str = hp("future", choices=RELABELS)  # B.1.1: goals = future states of the same trajectory (strategy 1)
    rollout_goal_fraction: float = hp(0.0, lo=0.0, hi=1.0)  # B.1.1 relabels every sample; rlkit keeps 25% rollout goals
    loss: str = hp("mse", choices=LOSSES)  # Algorithm 4 line 11: squared error (rlkit: Huber, delta 1)
    extraction: str = hp("auto", choices=EXTRACTIONS)  # B.1.6: Eq. 5.8 for reacher and pusher, Eq. 5.9 otherwise
    goal_candidates: int = hp(10_000, lo=1)  # B.1.6: "sample 10,000 different vectors and choose the best value"
    # The rollout's tau at episode step t. "cycle": max_tau, max_tau - 1, ..., 0, max_tau, ... (rlkit v0.1.2 rlkit/torch/tdm/tdm.py);
    # "remaining": min(max_tau, H - 1 - t), Algorithm 4 line 4's MPC(r_c, s_t, Q, T - t), so the last action has tau 0.
    tau_schedule: str = hp("cycle", choices=TAU_SCHEDULES)
    # How tau enters Q and pi. "raw": the integer as a scalar input (rlkit v0.1.2 rlkit/torch/tdm/networks.py); "scaled": tau / max_tau in
    # [0, 1] (named option; RESULTS.md "Diagnosis": with raw tau the critic's second layer is dead at tau = max_tau).
    tau_input: str = hp("raw", choices=TAU_INPUTS)

    def __post_init__(self):
        validate(self)


# ----------------------------------------------------------------------------- named configurations
# Three configurations of TDM, each a full set of fields (the per-task points, what TDM adds, its DDPG learner and
# the loop fields it needs). Where they disagree, each value is cited to its source:
# - "iclr2018": the authors' plotted runs of Fig. 5.2a / 5.2b (AUTHORS_CODE.md: jcoreyes/erl,
#   experiments/state_distance/vectorized_train_q.py @5dad39ad for the reacher, get_results.py @88f51eb1 for the
#   pusher, the TDM code they import @88f51eb1). The default: RESULTS.md "Fig. 5.2" has the measurement.
# - "rlkit": the authors' later public example scripts (rlkit v0.1.2: examples/tdm/{reacher_7dof, cheetah,
#   ant_position, ant_position_and_velocity}.py) with two readings of ours (Polyak once per env step; Eq. 5.9 on the
#   reacher), the default before the ICLR runs were read (RESULTS.md "Diagnosis").
# - "thesis": the thesis text literally (B.1.1-B.1.6, Algorithm 4); the thesis gives grids, not chosen points, so its
#   per-task points are rlkit's.
# A task the ICLR runs did not cover (cheetah_vel, the ants: their launch scripts were not read) takes rlkit's point.
CONFIGURATIONS = ("iclr2018", "rlkit", "thesis")
DEFAULT_CONFIGURATION = "iclr2018"

# Per-task points, "I" = DDPGConfig.updates_per_step.
RLKIT_POINTS: dict[str, dict] = {
    # rlkit v0.1.2 reacher_7dof.py: max_tau 10 (outside B.1.2's grid), reward scale 100, I = 25; Eq. 5.9 with the
    # episode's full-state goal (rlkit hands it to the policy; Eq. 5.8's search fails here: RESULTS.md "Diagnosis")
    "reacher7dof": {"max_tau": 10, "reward_scale": 100.0, "I": 25, "extraction": "eq_5_9"},
    "pusher2d": {"max_tau": 15, "reward_scale": 100.0, "I": 25},  # no rlkit example: the reacher's scale and I, B.1.2's tau_max
    "pusher2d_point": {"max_tau": 15, "reward_scale": 100.0, "I": 25},  # as pusher2d (the point its runs used)
    "cheetah_vel": {"max_tau": 10, "reward_scale": 10.0, "I": 25},  # rlkit cheetah.py
    "ant_pos": {"max_tau": 49, "reward_scale": 10.0, "I": 5},  # rlkit ant_position.py
    "ant_posvel": {"max_tau": 32, "reward_scale": 1000.0, "I": 10},  # rlkit ant_position_and_velocity.py
}
ICLR_POINTS: dict[str, dict] = {
    # vectorized_train_q.py @5dad39ad, the plotted grid point (reacher_results.py @7bc11b74: discount schedule value
    # 15, 25 updates per env step, eval_with_oc_policy False): tau_max 15, I = 25; no reward scale (vectorized_sdql.py
    # VectorizedTauSdql.compute_rewards: -|w (phi(s') - g)|); evaluation and the plotted curve by the plain policy on
    # the full 17-D goal, i.e. Eq. 5.9
    "reacher7dof": {"max_tau": 15, "reward_scale": 1.0, "I": 25, "extraction": "eq_5_9"},
    # get_results.py @88f51eb1, the plotted point (pusher_results.py @7bc11b74: discount 5, 5 updates per env step,
    # tau 0.001): tau_max 5, I = 5; the two-stage goal rule with one sample (B.1.6's, our "auto" for the pusher)
    "pusher2d": {"max_tau": 5, "reward_scale": 1.0, "I": 5},
}

# What each configuration sets besides the per-task point, per config group.
_THESIS_TEXT = {
    # Algorithm 4 line 11 squared error; B.1.1 relabels every sample; B.1.6 Eq. 5.8 on reacher and pusher ("auto");
    # B.1.3 polyak 0.999 after every gradient step (DDPG's rule), batch 128 and ReLU (preset ch5)
    "tdm": {"loss": "mse", "rollout_goal_fraction": 0.0, "extraction": "auto"},
    "ddpg": {"target_every": 1},
    "loop": {},
}
_RLKIT = {
    # rlkit v0.1.2 tdm.py / her_replay_buffer.py: Huber loss (delta 1), 25% of each minibatch keeps its rollout goal,
    # the actor steps first; B.1.3's 0.999 read as one Polyak step per env step (target_every 0): per gradient step at
    # I = 25 diverged (RESULTS.md "Diagnosis"), per env step is the period of rlkit's hard copy (1,000 env steps)
    "tdm": {"loss": "huber", "rollout_goal_fraction": 0.25},
    "ddpg": {"actor_first": True, "target_every": 0},
    "loop": {},
}
_ICLR = {
    # The code both ICLR launches import @88f51eb1 (AUTHORS_CODE.md "Fig. 5.2a"):
    # modules.py HuberLoss (delta 1); her_replay_buffer.py: the first 25% of each batch keep the rollout goal;
    # ddpg.py _do_training: the actor steps, then the critic, then both targets move by tau = 0.001 after every
    # gradient update; batch 64 (vectorized_train_q.py, get_results.py); networks/state_distance.py
    # VectorizedGoalStructuredUniversalQfunction: 300-300 softplus hidden units in the critic (the policy keeps ReLU)
    "tdm": {"loss": "huber", "rollout_goal_fraction": 0.25},
    "ddpg": {"actor_first": True, "target_every": 1, "tau": 1e-3, "batch_size": 64, "critic_activation": "softplus"},
    # replay 200,000 (replay_buffer_size); training from 64 stored transitions (online_algorithm.py _can_train: a
    # batch's worth); evaluation on 10 episodes of fresh goals per 1,000 env steps (num_steps_per_eval 1000 / path
    # length 100). The 20% of paths the authors held out for validation (split_buffer.py) are trained on here.
    "loop": {"replay_capacity": 200_000, "learning_starts": 64, "eval_episodes": 10},
}
_CONFIG_FIELDS = {"thesis": _THESIS_TEXT, "rlkit": _RLKIT, "iclr2018": _ICLR}


def task_point(task: str, configuration: str = DEFAULT_CONFIGURATION) -> dict:
    """The per-task point (max_tau, reward_scale, I, [extraction]) of ``configuration`` on ``task``."""
    _check(configuration)
    if task not in RLKIT_POINTS:
        raise ConfigError(f"no TDM preset for task {task!r}; known: {sorted(RLKIT_POINTS)}")
    return dict((ICLR_POINTS if configuration == "iclr2018" else {}).get(task, RLKIT_POINTS[task]))


def loop_fields(configuration: str = DEFAULT_CONFIGURATION) -> dict:
    """The loop fields (``LoopConfig``) that ``configuration`` sets: its replay size, learning start, evaluation."""
    _check(configuration)
    return dict(_CONFIG_FIELDS[configuration]["loop"])


def _check(configuration: str) -> None:
    if configuration not in CONFIGURATIONS:
        raise ConfigError(f"unknown TDM configuration {configuration!r}; known: {list(CONFIGURATIONS)}")


def tdm_configs(task: str, tdm: dict | None = None, ddpg: dict | None = None,
                configuration: str = DEFAULT_CONFIGURATION) -> tuple[TDMConfig, DDPGConfig]:
    """``configuration``'s TDM on ``task`` (its per-task point and fields) on DDPG preset ch5, with field overrides."""
    p = task_point(task, configuration)
    fields = _CONFIG_FIELDS[configuration]
    point = {k: v for k, v in p.items() if k != "I"}
    tcfg = replace(TDMConfig(), {**point, **fields["tdm"], **(tdm or {})})  # the configuration wins over the point
    # gamma 1: Eq. 5.5 has no discount (TDM's target never reads gamma; the value keeps config.json truthful)
    dcfg = ddpg_config(DDPG_PRESET, **{"updates_per_step": p["I"], "gamma": 1.0, **fields["ddpg"], **(ddpg or {})})
    return tcfg, dcfg
