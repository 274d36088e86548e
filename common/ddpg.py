"""DDPG (Lillicrap et al. 2016): the baseline of all three chapters and TDM's base learner.

Critic loss (thesis Eq. 2.28-2.29 with a deterministic policy, Sec. 2.3.2):

    y_t     = reward_scale * r_t + gamma * (1 - terminated_t) * Q'(s_{t+1}, mu'(s_{t+1}))
    L(w)    = mean_t (Q_w(s_t, a_t) - y_t)^2  [+ critic_weight_decay/2 * ||W||^2]
    L(theta)= -mean_t Q_w(s_t, mu_theta(s_t))            (Eq. 2.30, deterministic policy)

followed by Polyak updates of both target networks (named options: ``target_every``, the target update
only after every k-th update, a hard copy with tau = 1; ``actor_first``, the actor's step first). Only a real terminal state stops the
bootstrap: a time-limit truncation still bootstraps from s_{t+1}.

Optional batch normalization (``batch_norm``, off by default), placed as in the DDPG paper's
low-dimensional runs (supp. 7): on the state input and every hidden activation of mu (the input of
every layer), and on the state input and the hidden activations of Q up to where the action joins
(the inputs of layers ``0 .. critic_action_layer``, normalized before the action is concatenated).
Modes: the critic loss's Q(s, a) and the actor loss's mu(s) use batch statistics (train mode) and
update their network's running statistics; Q in the actor loss, the targets mu'(s') and
Q'(s', mu'(s')), acting and evaluation use running statistics (eval mode); the target networks'
statistics are Polyak-averaged with their weights.

Defaults are the DDPG paper's (supplementary 7); per-chapter presets in :data:`PRESETS` carry
what each chapter of the thesis changed, cited beside each value.

The learner is pure functions of a config and a :class:`DDPGState`: the networks (:func:`policy`,
:func:`q`), the losses (:func:`critic_loss`, :func:`actor_loss`), :func:`init_state`,
:func:`update_step` (which takes the two losses as arguments) and :func:`act`. :class:`DDPG`
binds them to a config as an agent of :mod:`common.loop`; TDM and HER (``papers/tdm_iclr18``)
are other agents that pass their own losses, samplers and action rules to the same functions.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

from common.config import hp, replace, validate
from common.nets import bn_init, mlp_bn_apply, mlp_flops, mlp_init, soft_update
from common.noise import KINDS, NoiseState, noise_init, noise_reset, noise_step
from common.replay import replay_sample

ACTIVATIONS = {"relu": jax.nn.relu, "tanh": jnp.tanh, "softplus": jax.nn.softplus}


@dataclass(frozen=True)
class DDPGConfig:
    """DDPG hyperparameters; defaults from Lillicrap et al. 2016, supplementary section 7."""

    actor_hidden: tuple[int, ...] = hp((400, 300), lo=1)  # supp. 7: 400 and 300 units
    critic_hidden: tuple[int, ...] = hp((400, 300), lo=1)  # supp. 7: 400 and 300 units
    actor_activation: str = hp("relu", choices=tuple(ACTIVATIONS))  # supp. 7: ReLU hidden, tanh output
    # Hidden units of Q (supp. 7: ReLU). The authors' TDM critics used softplus (papers/tdm_iclr18/AUTHORS_CODE.md).
    critic_activation: str = hp("relu", choices=tuple(ACTIVATIONS))
    critic_action_layer: int = hp(1, lo=0)  # supp. 7: actions join Q at the 2nd hidden layer (index 1)
    final_init: float | None = hp(3e-3, lo=0.0, lo_open=True)  # supp. 7: final layers U[-3e-3, 3e-3]; None: fan-in rule
    actor_lr: float = hp(1e-4, lo=0.0, hi=1.0, lo_open=True)  # supp. 7: Adam 1e-4 for the actor
    critic_lr: float = hp(1e-3, lo=0.0, hi=1.0, lo_open=True)  # supp. 7: Adam 1e-3 for the critic
    critic_weight_decay: float = hp(1e-2, lo=0.0)  # supp. 7: L2 weight decay 1e-2 on Q (weights, not biases)
    gamma: float = hp(0.99, lo=0.0, hi=1.0)  # supp. 7: discount 0.99
    tau: float = hp(1e-3, lo=0.0, hi=1.0, lo_open=True)  # supp. 7: soft target updates tau = 0.001
    # The target update (Polyak with tau) runs after every k-th update: 1 every update (supp. 7); 0 once per env step
    # (k = updates_per_step; chapter 5's reading of B.1.3, papers/tdm_iclr18/README.md); tau 1 with k = 25,000 is
    # rlkit's TDM hard copy every 1,000 env steps at I = 25 (named option).
    target_every: int = hp(1, lo=0)
    actor_first: bool = hp(False)  # True: the actor steps against the critic before the critic's step (rlkit's order)
    batch_size: int = hp(64, lo=1)  # supp. 7: minibatch 64
    updates_per_step: int = hp(1, lo=1)  # I: gradient steps per env step (supp. 7: one)
    policy_delay: int = hp(1, lo=1)  # actor + target update every k critic steps (1 = DDPG paper)
    reward_scale: float = hp(1.0, lo=0.0, lo_open=True)  # multiplies r in the target (1 = DDPG paper)
    noise: str = hp("ou", choices=KINDS)  # supp. 7: Ornstein-Uhlenbeck exploration
    noise_sigma: float = hp(0.2, lo=0.0)  # supp. 7: OU sigma 0.2 (in units of the [-1, 1] action range)
    noise_theta: float = hp(0.15, lo=0.0, hi=1.0, lo_open=True)  # supp. 7: OU theta 0.15
    # supp. 7, low-dimensional runs: "batch normalization on the state input and all layers of the mu network and all
    # layers of the Q network prior to the action input" (placement: module docstring). Off by default (ours: no chapter
    # pins it on, chapter 3 sweeps it on/off, 3.3.1), so preset ddpg_paper runs without it.
    batch_norm: bool = hp(False)
    bn_decay: float = hp(0.99, lo=0.0, hi=1.0, lo_open=True)  # ours: running-statistics decay per update (paper silent; NAFConfig's)

    def __post_init__(self):
        validate(self)
        if self.critic_action_layer > len(self.critic_hidden):
            raise ValueError(f"DDPGConfig.critic_action_layer = {self.critic_action_layer} must be in "
                             f"[0, {len(self.critic_hidden)}] for critic_hidden = {self.critic_hidden}")


# Per-chapter presets: only the values a chapter (or the cited code) sets differently.
PRESETS: dict[str, dict] = {
    "ddpg_paper": {},
    # Thesis 3.3: "two layers of 200 ReLU ... the Q-function and policy in DDPG"; I = 5 for DDPG too.
    # No critic weight decay: the author's rllab++ DDPG (rlbayes/rllabplusplus) has none; with the DDPG
    # paper's 1e-2 and the small returns of the Table 3.1 tasks (cartpole ~ -2) the decay term
    # outweighs the TD gradient (papers/naf_icml16/README.md: DDPG stayed at the random level).
    "ch3": {"actor_hidden": (200, 200), "critic_hidden": (200, 200), "updates_per_step": 5,
            "critic_weight_decay": 0.0},
    # Thesis A.4.1: deterministic 100-50 tanh policy with tanh output, 100-100 ReLU critic, batch 64,
    # tau 0.001; critic Adam lr 1e-4 (HalfCheetah/Ant/Humanoid; 1e-3 Walker2d: override per task).
    # rllab++'s DDPG (rlbayes/rllabplusplus, the author's code): OU sigma 0.3, actor lr 1e-3, no weight decay.
    "ch4": {"actor_hidden": (100, 50), "actor_activation": "tanh", "critic_hidden": (100, 100),
            "critic_lr": 1e-4, "actor_lr": 1e-3, "critic_weight_decay": 0.0, "noise_sigma": 0.3},
    # Thesis B.1.3: 2x300 ReLU, batch 128, polyak 0.999 (tau 0.001), Adam defaults but lr (no decay);
    # lrs from {1e-4, 1e-3}: rlkit v0.1.2's DDPG uses policy 1e-4, qf 1e-3. rlkit's critic
    # concatenates the action at the input and its TDM examples use OU theta 0.1 sigma 0.1 (rlkit/torch/tdm).
    "ch5": {"actor_hidden": (300, 300), "critic_hidden": (300, 300), "batch_size": 128,
            "critic_weight_decay": 0.0, "critic_action_layer": 0, "noise_theta": 0.1, "noise_sigma": 0.1},
    # CleanRL ddpg_continuous_action_jax.py defaults (the speed reference of `make bench`):
    # 256-256, action at the input, Adam 3e-4, tau 0.005, batch 256, Gaussian noise 0.1, actor every 2.
    "cleanrl": {"actor_hidden": (256, 256), "critic_hidden": (256, 256), "critic_action_layer": 0,
                "actor_lr": 3e-4, "critic_lr": 3e-4, "critic_weight_decay": 0.0, "tau": 0.005,
                "batch_size": 256, "noise": "gaussian", "noise_sigma": 0.1, "policy_delay": 2,
                "final_init": None},
}


def ddpg_config(preset: str = "ddpg_paper", **overrides) -> DDPGConfig:
    """The preset's config with ``overrides`` applied (unknown preset or field: clear error)."""
    if preset not in PRESETS:
        raise ValueError(f"unknown DDPG preset {preset!r}; known: {sorted(PRESETS)}")
    cfg = replace(DDPGConfig(), PRESETS[preset])
    return replace(cfg, overrides) if overrides else cfg


class DDPGState(NamedTuple):
    # Networks: mlp_init layers [{"w", "b"}]; with batch_norm, a layer whose input is normalized also
    # holds that batch norm's {"scale", "offset"} under "bn", so without it the tree is the plain MLP's.
    actor: list
    critic: list
    actor_target: list
    critic_target: list
    # Running batch-norm statistics [{"mean", "var"}], one per normalized layer input ([] without batch norm).
    actor_stats: list
    critic_stats: list
    actor_target_stats: list
    critic_target_stats: list
    actor_opt: optax.OptState
    critic_opt: optax.OptState
    noise: NoiseState
    step: jax.Array  # gradient steps taken (int32)


def _decay_mask(params):
    return jax.tree_util.tree_map_with_path(lambda p, _: p[-1].key == "w", params)


# Computed on every update (actor_loss is NaN on the steps policy_delay skips): the loop's NaN guard.
HEALTH_METRICS = ("critic_loss", "q_mean")


# ---------------------------------------------------------------------------------------------- networks
def policy_bn(cfg: DDPGConfig, actor, stats, obs, train: bool):
    """``(mu(s), new running stats)``, mu in [-1, 1]^act_dim (tanh output, supp. 7); ``train``: batch statistics."""
    bn = [layer["bn"] for layer in actor if "bn" in layer]
    return mlp_bn_apply(actor, obs, bn, stats, train=train, decay=cfg.bn_decay,
                        activation=ACTIVATIONS[cfg.actor_activation], out_activation=jnp.tanh)


def q_bn(cfg: DDPGConfig, critic, stats, obs, action, train: bool):
    """``(Q(s, a), new running stats)``; ``train``: batch statistics."""
    bn = [layer["bn"] for layer in critic if "bn" in layer]
    q, new = mlp_bn_apply(critic, obs, bn, stats, train=train, decay=cfg.bn_decay, extra=action,
                          extra_at=cfg.critic_action_layer, activation=ACTIVATIONS[cfg.critic_activation])
    return q[..., 0], new


def policy(cfg: DDPGConfig, actor, obs, stats=()):
    """mu(s) in eval mode (running batch-norm statistics ``stats``; none without batch norm)."""
    return policy_bn(cfg, actor, stats, obs, train=False)[0]


def q(cfg: DDPGConfig, critic, obs, action, stats=()):
    """Q(s, a) in eval mode (running batch-norm statistics ``stats``; none without batch norm)."""
    return q_bn(cfg, critic, stats, obs, action, train=False)[0]


# ---------------------------------------------------------------------------------------------- losses
def critic_loss(cfg: DDPGConfig, critic, actor_target, critic_target, batch, critic_stats=(), actor_target_stats=(),
                critic_target_stats=()):
    """Eq. 2.28-2.29 with mu' the target policy; terminal mask on real terminations only.

    Returns ``(loss, (Q(s, a), the critic's new running stats))``. With batch norm, Q(s, a) uses
    batch statistics (train mode), the targets mu'(s') and Q'(s', .) their running ones.
    """
    next_a = policy(cfg, actor_target, batch["next_obs"], actor_target_stats)
    q_next = q(cfg, critic_target, batch["next_obs"], next_a, critic_target_stats)
    y = cfg.reward_scale * batch["reward"] + cfg.gamma * (1.0 - batch["terminated"]) * q_next
    q_sa, critic_stats = q_bn(cfg, critic, critic_stats, batch["obs"], batch["action"], train=True)
    return jnp.mean((q_sa - jax.lax.stop_gradient(y)) ** 2), (q_sa, critic_stats)


def actor_loss(cfg: DDPGConfig, actor, critic, batch, actor_stats=(), critic_stats=()):
    """Eq. 2.30 for a deterministic policy: -mean Q(s, mu(s)); returns ``(loss, the actor's new running stats)``.

    With batch norm mu(s) uses batch statistics (train mode) and Q its running ones (eval mode,
    so the critic's statistics move only in the critic loss), as rllab's DDPG (the base of the
    author's rllab++) evaluates ``qf.get_qval_sym(obs, policy.get_action_sym(obs), deterministic=True)``.
    Q's normalized layers see the state only, so either mode leaves dQ/da per-sample.
    """
    a, actor_stats = policy_bn(cfg, actor, actor_stats, batch["obs"], train=True)
    return -jnp.mean(q(cfg, critic, batch["obs"], a, critic_stats)), actor_stats


# ---------------------------------------------------------------------------------------------- learner
def optimizers(cfg: DDPGConfig):
    """``(actor's, critic's)`` Adam; the critic's with coupled L2 weight decay on weights (not biases)."""
    critic = optax.adam(cfg.critic_lr)
    if cfg.critic_weight_decay > 0:  # coupled L2 (added to the gradient), as in the DDPG paper
        critic = optax.chain(optax.add_decayed_weights(cfg.critic_weight_decay, mask=_decay_mask), critic)
    return optax.adam(cfg.actor_lr), critic


def init_state(key: jax.Array, cfg: DDPGConfig, obs_dim: int, act_dim: int, critic_out_dim: int = 1) -> DDPGState:
    """Networks mu (obs_dim -> act_dim) and Q (obs_dim + act_dim -> ``critic_out_dim``: 1 for DDPG, TDM's f has
    one output per goal component), their copies as targets, optimizer and noise states."""
    ka, kc, kn = jax.random.split(key, 3)
    actor = mlp_init(ka, obs_dim, cfg.actor_hidden, act_dim, final_init=cfg.final_init)
    critic = mlp_init(kc, obs_dim, cfg.critic_hidden, critic_out_dim, final_init=cfg.final_init,
                      extra_dim=act_dim, extra_at=cfg.critic_action_layer)
    # Normalized inputs: every layer of mu; Q's layers up to the action's (state part).
    dims = ([obs_dim, *cfg.actor_hidden], [obs_dim, *cfg.critic_hidden][:cfg.critic_action_layer + 1])
    (abn, astats), (cbn, cstats) = (bn_init(d) for d in (dims if cfg.batch_norm else ([], [])))
    actor = [{**layer, "bn": abn[i]} if i < len(abn) else layer for i, layer in enumerate(actor)]
    critic = [{**layer, "bn": cbn[i]} if i < len(cbn) else layer for i, layer in enumerate(critic)]
    aopt, copt = optimizers(cfg)
    copy = lambda t: jax.tree_util.tree_map(jnp.copy, t)  # noqa: E731  (targets must not alias: buffers are donated)
    return DDPGState(actor, critic, copy(actor), copy(critic), astats, cstats, copy(astats), copy(cstats),
                     aopt.init(actor), copt.init(critic), noise_init(kn, act_dim), jnp.zeros((), jnp.int32))


def update_step(cfg: DDPGConfig, state: DDPGState, batch: dict, *, critic_loss, actor_loss) -> tuple[DDPGState, dict]:
    """One critic step, then (every ``policy_delay`` steps) one actor step and target updates.

    ``critic_loss(critic, actor_target, critic_target, batch, critic_stats, actor_target_stats,
    critic_target_stats) -> (loss, (Q(s, a), critic_stats))`` and ``actor_loss(actor, critic, batch,
    actor_stats, critic_stats) -> (loss, actor_stats)`` are this module's (cfg bound) or a
    learner's own (TDM's Eq. 5.5 critic, HER's penalized actor).
    """
    aopt, copt = optimizers(cfg)
    (closs, (q_sa, critic_stats)), cg = jax.value_and_grad(critic_loss, has_aux=True)(
        state.critic, state.actor_target, state.critic_target, batch, state.critic_stats,
        state.actor_target_stats, state.critic_target_stats)
    cupd, copt_state = copt.update(cg, state.critic_opt, state.critic)
    critic = optax.apply_updates(state.critic, cupd)

    def actor_step(_):
        (aloss, actor_stats), ag = jax.value_and_grad(actor_loss, has_aux=True)(
            state.actor, state.critic if cfg.actor_first else critic, batch, state.actor_stats,
            state.critic_stats if cfg.actor_first else critic_stats)
        aupd, aopt_state = aopt.update(ag, state.actor_opt, state.actor)
        actor = optax.apply_updates(state.actor, aupd)
        return (actor, aopt_state, actor_stats, soft_update(state.actor_target, actor, cfg.tau),
                soft_update(state.critic_target, critic, cfg.tau),
                soft_update(state.actor_target_stats, actor_stats, cfg.tau),
                soft_update(state.critic_target_stats, critic_stats, cfg.tau), aloss)

    def skip(_):
        return (state.actor, state.actor_opt, state.actor_stats, state.actor_target, state.critic_target,
                state.actor_target_stats, state.critic_target_stats, jnp.float32(jnp.nan))

    if cfg.policy_delay == 1:
        actor, aopt_state, actor_stats, at, ct, ats, cts, aloss = actor_step(None)
    else:
        actor, aopt_state, actor_stats, at, ct, ats, cts, aloss = jax.lax.cond(
            state.step % cfg.policy_delay == 0, actor_step, skip, None)
    every = cfg.target_every or cfg.updates_per_step
    if every > 1:  # keep the old targets except after update number j * every
        at, ct, ats, cts = jax.lax.cond(
            (state.step + 1) % every == 0, lambda _: (at, ct, ats, cts),
            lambda _: (state.actor_target, state.critic_target, state.actor_target_stats,
                       state.critic_target_stats), None)
    new = DDPGState(actor, critic, at, ct, actor_stats, critic_stats, ats, cts, aopt_state, copt_state,
                    state.noise, state.step + 1)
    return new, {"critic_loss": closs, "actor_loss": aloss, "q_mean": jnp.mean(q_sa)}


def episode_start(state: DDPGState) -> DDPGState:
    """Reset the exploration noise (OU restarts at 0) at an episode's first step."""
    return state._replace(noise=noise_reset(state.noise))


def add_noise(cfg: DDPGConfig, state: DDPGState, a: jax.Array) -> tuple[DDPGState, jax.Array]:
    """``a`` plus one step of exploration noise, clipped to the action box [-1, 1]."""
    noise, eps = noise_step(state.noise, cfg.noise, cfg.noise_sigma, cfg.noise_theta)
    return state._replace(noise=noise), jnp.clip(a + eps, -1.0, 1.0)


def act(cfg: DDPGConfig, state: DDPGState, obs: jax.Array, explore: bool) -> tuple[DDPGState, jax.Array]:
    """mu(s) plus exploration noise (clipped to the action box) if ``explore``."""
    a = policy(cfg, state.actor, obs, state.actor_stats)  # eval mode: works on one observation
    return add_noise(cfg, state, a) if explore else (state, a)


def update_flops(cfg: DDPGConfig, obs_dim: int, act_dim: int, critic_out_dim: int = 1) -> int:
    """Matmul FLOPs of one :func:`update_step`, in units of forward passes F: a trained net's forward +
    backward is 3F (activation and weight gradients), an input-gradient-only backward is 1F.
    Batch norm adds no matmuls (its elementwise work is not counted).
    `make bench` prints the ratio of XLA's own count of the compiled update to this."""
    B = cfg.batch_size
    actor = mlp_flops(obs_dim, cfg.actor_hidden, act_dim, B)
    critic = mlp_flops(obs_dim, cfg.critic_hidden, critic_out_dim, B, act_dim, cfg.critic_action_layer)
    crit_step = actor + critic + 3 * critic  # target mu', target Q', Q fwd+bwd
    act_step = 3 * actor + 2 * critic  # mu fwd+bwd, Q fwd + input-gradient bwd (no weight grads)
    return int(crit_step + act_step / cfg.policy_delay)


# ---------------------------------------------------------------------------------------------- the agent
@dataclass(frozen=True)
class DDPG:
    """The DDPG agent of :mod:`common.loop`: this module's functions with a static config bound (hashable,
    safe as a jit static)."""

    cfg: DDPGConfig
    obs_dim: int
    act_dim: int

    health_metrics = HEALTH_METRICS

    def init(self, key: jax.Array) -> DDPGState:
        return init_state(key, self.cfg, self.obs_dim, self.act_dim)

    # The pure functions above with this config bound.
    def policy(self, actor, obs, stats=()):
        return policy(self.cfg, actor, obs, stats)

    def q(self, critic, obs, action, stats=()):
        return q(self.cfg, critic, obs, action, stats)

    def critic_loss(self, *args):
        return critic_loss(self.cfg, *args)

    def actor_loss(self, *args):
        return actor_loss(self.cfg, *args)

    def episode_start(self, state: DDPGState) -> DDPGState:
        return episode_start(state)

    def act(self, state: DDPGState, obs: jax.Array, explore: bool) -> tuple[DDPGState, jax.Array]:
        return act(self.cfg, state, obs, explore)

    def sample(self, replay, key):
        return replay_sample(replay, key, self.cfg.batch_size)

    def update(self, state: DDPGState, batch: dict) -> tuple[DDPGState, dict]:
        return update_step(self.cfg, state, batch, critic_loss=self.critic_loss, actor_loss=self.actor_loss)

    def update_flops(self) -> int:
        return update_flops(self.cfg, self.obs_dim, self.act_dim)
