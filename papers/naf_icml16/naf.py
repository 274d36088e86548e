"""Normalized advantage functions (NAF): continuous Q-learning with an analytic argmax (thesis 3.1).

Q-function (Eq. 3.3)::

    Q(s, a) = A(s, a) + V(s),    A(s, a) = -1/2 (a - mu(s))^T P(s) (a - mu(s)),    P = L L^T

with ``L(s)`` lower triangular, its entries from a linear output layer, its diagonal
exponentiated, so P is positive definite and ``argmax_a Q(s, a) = mu(s)`` (Eq. 3.2). We compute
``A = -1/2 ||L^T (a - mu)||^2`` and never form P in the loss.

Learning (Algorithm 1): minibatches from the replay buffer, target ``y = r + gamma (1 -
terminated) V'(s')`` with ``V'`` the value head of the target network (only a real terminal state
stops the bootstrap, a time-limit truncation does not), loss ``mean (y - Q(s, a))^2``, one Adam
step, then the soft target update ``theta' <- tau theta + (1 - tau) theta'``. The loop runs the
``I`` updates of an env step in one compiled ``lax.scan``.

Exploration (3.1.1): ``a = mu(s) + N_t`` with N an Ornstein-Uhlenbeck process (default) or
Gaussian noise; with ``precision_noise`` (NAF-P) the innovations of the OU process are drawn from
the Boltzmann policy of Eq. 3.4, ``N(0, c P(s)^-1)``, with an adaptive scale ``c`` (see
:meth:`NAF.act` and the chapter README).

Networks (3.3): "two layers of 200 ReLU to produce each of the output parameters ... the value
function V, the advantage matrix L, and the mean mu": by default three separate 2x200 networks;
``shared_torso`` is the option of one 2x200 network with all outputs on its last layer.
``batch_norm`` (swept on/off in 3.3.1; the thesis does not say where) normalizes by default the input of every
layer of every network; see the README for the train/test-mode choices. Options:
``bn_layers = "hidden"`` leaves the output layers' inputs unnormalized, ``"rllab"`` is the placement of the
author's rllab++ NAF Q-function (no batch norm on V's and L's output-layer inputs, one on mu's);
``bn_target_mode`` is the batch-norm mode of the bootstrap V'(s') (:meth:`NAF.bootstrap_value`): by default
"train", the minibatch's statistics (the eval-mode target, rllab++'s, diverged in every diag_bn seed); ``bn_diagnostics``
adds the metrics of :meth:`NAF.bn_diagnostics`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.scipy.linalg import solve_triangular

from common.nets import BN_EPS, bn_init, mlp_bn_apply, mlp_flops, mlp_init, soft_update
from common.noise import NoiseState, noise_init, noise_reset, noise_step
from common.replay import replay_sample
from papers.naf_icml16.hparams import NAFConfig


class NAFState(NamedTuple):
    params: dict       # name -> {"layers": mlp params, "bn": [{"scale", "offset"}] per layer (empty without BN)}
    target: dict       # the target network Q' (same structure)
    stats: dict        # name -> [{"mean", "var"}] running batch-norm statistics per layer (empty without BN)
    target_stats: dict
    opt: optax.OptState
    noise: NoiseState
    log_precision_scale: jax.Array  # NAF-P: log of m, the running mean of tr(P(s)^-1) / n over visited states
    acts: jax.Array    # exploring env steps taken (int32): NAF-P switches on at precision_start
    step: jax.Array    # gradient steps taken (int32)


def l_matrix(l_flat: jax.Array, n: int) -> jax.Array:
    """Lower-triangular L (Eq. 3.3) from the ``n (n + 1) / 2`` linear outputs, diagonal exponentiated."""
    rows, cols = np.tril_indices(n)
    diag = rows == cols
    # exp of the diagonal entries only: exp of an off-diagonal entry above ~88 would overflow to
    # inf and, although masked in the forward pass, give 0 * inf = NaN in the gradient.
    vals = jnp.where(diag, jnp.exp(jnp.where(diag, l_flat, 0.0)), l_flat)
    return jnp.zeros(l_flat.shape[:-1] + (n, n), l_flat.dtype).at[..., rows, cols].set(vals)


def advantage(l_mat: jax.Array, mu: jax.Array, action: jax.Array) -> jax.Array:
    """A(s, a) = -1/2 (a - mu)^T L L^T (a - mu) = -1/2 ||L^T (a - mu)||^2 (Eq. 3.3)."""
    u = jnp.einsum("...ji,...j->...i", l_mat, action - mu)
    return -0.5 * jnp.sum(u * u, axis=-1)


def _net_apply(net, stats, x, train: bool, decay: float):
    """One of NAF's MLPs (ReLU hidden, linear output), with batch norm before every layer if ``net["bn"]``."""
    return mlp_bn_apply(net["layers"], x, net["bn"], stats, train=train, decay=decay)


@dataclass(frozen=True)
class NAF:
    """NAF learner (Algorithm 1): pure functions closed over a static config."""

    cfg: NAFConfig
    obs_dim: int
    act_dim: int

    health_metrics = ("loss", "q_mean")  # computed on every update: the loop's NaN guard
    base_metrics = ("loss", "q_mean", "v_mean", "log_l_diag_max")  # = experiments.METRIC_NAMES

    @property
    def metric_names(self) -> tuple[str, ...]:
        """The update metrics a loop logs: :attr:`base_metrics`, plus :meth:`bn_diagnostics`' with ``bn_diagnostics``."""
        if not self.cfg.bn_diagnostics:
            return self.base_metrics
        v = "vml" if self.cfg.shared_torso else "v"
        nets = (*self._heads(), f"{v}_tgt")
        count = lambda n: self.bn_count(n.removesuffix("_tgt"))  # noqa: E731
        return (*self.base_metrics, "bn_target_gap", "bn_mode_gap",
                *(f"bn_logvar_{n}{i}" for n in nets for i in range(count(n))),
                *(f"bn_shift_{n}{i}" for n in (v, f"{v}_tgt") for i in range(count(n))))

    def bn_count(self, net: str) -> int:
        """Batch norms of network ``net`` (``v``, ``mu``, ``l`` or ``vml``): every layer's input ("all"), all but the
        output layer's ("hidden"), or "rllab": all for mu, all but the output layer's for V and L."""
        if not self.cfg.batch_norm:
            return 0
        full = self.cfg.bn_layers == "all" or (self.cfg.bn_layers == "rllab" and net == "mu")
        return len(self.cfg.hidden) + (1 if full else 0)

    @property
    def n_l(self) -> int:
        return self.act_dim * (self.act_dim + 1) // 2

    def _heads(self) -> dict[str, int]:
        """Output sizes per network: V (1), mu (n), L (n(n+1)/2); one network with all three if shared."""
        sizes = {"v": 1, "mu": self.act_dim, "l": self.n_l}
        return {"vml": sum(sizes.values())} if self.cfg.shared_torso else sizes

    # ------------------------------------------------------------------ networks
    def init(self, key: jax.Array) -> NAFState:
        c = self.cfg
        knet, kn = jax.random.split(key)
        params, stats = {}, {}
        for k, (name, out) in zip(jax.random.split(knet, len(self._heads())), self._heads().items(), strict=True):
            layers = mlp_init(k, self.obs_dim, c.hidden, out, final_init=c.final_init)
            # the inputs of the network's first bn_count layers: every layer's, or all but the output layer's
            bn, stats[name] = bn_init([layer["w"].shape[0] for layer in layers][:self.bn_count(name)])
            params[name] = {"layers": layers, "bn": bn}
        copy = lambda t: jax.tree_util.tree_map(jnp.copy, t)  # noqa: E731  (no aliasing: the loop donates buffers)
        return NAFState(params, copy(params), stats, copy(stats), self._opt().init(params),
                        noise_init(kn, self.act_dim), jnp.zeros((), jnp.float32), jnp.zeros((), jnp.int32),
                        jnp.zeros((), jnp.int32))

    def _opt(self):
        return optax.adam(self.cfg.lr)

    def outputs(self, params, stats, obs, train: bool = False):
        """``(V(s), mu(s), L(s), new running stats)``; ``train`` uses batch statistics (BN only).

        mu has a tanh output so the greedy action lies in the action box ``[-1, 1]^n`` (ours, as
        DDPG's actor; the thesis is silent). Without batch norm ``train`` changes nothing.
        """
        outs, new_stats = {}, {}
        for name in self._heads():
            outs[name], new_stats[name] = _net_apply(params[name], stats[name], obs, train, self.cfg.bn_decay)
        if self.cfg.shared_torso:
            o = outs["vml"]
            outs = {"v": o[..., :1], "mu": o[..., 1:1 + self.act_dim], "l": o[..., 1 + self.act_dim:]}
        return outs["v"][..., 0], jnp.tanh(outs["mu"]), l_matrix(outs["l"], self.act_dim), new_stats

    def value(self, params, stats, obs, train: bool = False) -> jax.Array:
        """V(s), by default in test mode (running BN statistics; ``train``: the batch's, running statistics not
        returned); with separate networks only V's is evaluated."""
        if self.cfg.shared_torso:
            return self.outputs(params, stats, obs, train)[0]
        return _net_apply(params["v"], stats["v"], obs, train, self.cfg.bn_decay)[0][..., 0]

    def q(self, params, stats, obs, action, train: bool = False):
        """Q(s, a) = A(s, a) + V(s) (Eq. 3.3)."""
        v, mu, l_mat, _ = self.outputs(params, stats, obs, train)
        return v + advantage(l_mat, mu, action)

    def precision(self, params, stats, obs) -> jax.Array:
        """P(s) = L(s) L(s)^T (for checks and analysis; the loss never forms it)."""
        _, _, l_mat, _ = self.outputs(params, stats, obs)
        return l_mat @ jnp.swapaxes(l_mat, -1, -2)

    # ------------------------------------------------------------------ acting
    def episode_start(self, state: NAFState) -> NAFState:
        return state._replace(noise=noise_reset(state.noise))

    def act(self, state: NAFState, obs: jax.Array, explore: bool) -> tuple[NAFState, jax.Array]:
        """mu(s), plus exploration noise (clipped to the action box) if ``explore``.

        NAF-P (3.1.1): the OU innovation is ``L(s)^-T z / sqrt(m)`` with ``z ~ N(0, I)``, a sample
        of ``N(0, P(s)^-1 / m)``; ``m`` is a running mean (rate ``precision_rate``) of ``tr(P^-1)/n``
        over the visited states. The OU process then scales it by ``noise_sigma``, so its
        covariance is ``c P(s)^-1`` with ``c = sigma^2 / m``: the shape of the noise (its
        correlations, and how it varies between states) follows P, its overall size stays that of
        the plain OU noise however P's scale drifts -- the "adaptive-scaling trick" the thesis
        names without describing. Before ``precision_start`` exploring steps the innovations are
        standard normal (plain OU), while ``m`` is already tracked.

        ``m`` is kept as ``log m``: where the advantage is nearly flat along some action direction,
        Adam drives L's diagonal down without bound (on canada2d tr(P^-1)/n passed 1e34 within
        40,000 steps, and its float32 square sum overflowed to inf). In logs, with L^-1 rescaled
        by its largest entry, every quantity stays finite while L^-1 itself is (log-diagonal of L
        above about -88); past that the loop's guard stops the run as diverged.
        """
        c = self.cfg
        _, mu, l_mat, _ = self.outputs(state.params, state.stats, obs)
        if not explore:
            return state, mu
        innovation, log_m = None, state.log_precision_scale
        if c.precision_noise:
            key, sub = jax.random.split(state.noise.key)
            z = jax.random.normal(sub, (self.act_dim,), jnp.float32)
            eye = jnp.eye(self.act_dim, dtype=jnp.float32)
            l_inv = solve_triangular(l_mat, eye, lower=True)  # L^-1; tr(P^-1) = ||L^-1||_F^2
            peak = jnp.max(jnp.abs(l_inv))
            log_tr = 2.0 * jnp.log(peak) + jnp.log(jnp.sum((l_inv / peak) ** 2) / self.act_dim)  # log(tr(P^-1) / n)
            log_m = jnp.logaddexp(jnp.log1p(-c.precision_rate) + log_m, jnp.log(c.precision_rate) + log_tr)
            eps_p = solve_triangular(l_mat, z, lower=True, trans="T") * jnp.exp(-0.5 * log_m)  # ~ N(0, P^-1 / m)
            innovation = jnp.where(state.acts >= c.precision_start, eps_p, z)
            state = state._replace(noise=state.noise._replace(key=key))
        noise, eps = noise_step(state.noise, c.noise, c.noise_sigma, c.noise_theta, innovation)
        return (state._replace(noise=noise, log_precision_scale=log_m, acts=state.acts + 1),
                jnp.clip(mu + eps, -1.0, 1.0))

    # ------------------------------------------------------------------ learning
    def sample(self, replay, key):
        return replay_sample(replay, key, self.cfg.batch_size)

    def _joint(self, batch) -> jax.Array:
        """[s; s'] (2 x batch rows): the rows both forwards normalize over with ``bn_target_mode = "joint"``."""
        return jnp.concatenate([batch["obs"], batch["next_obs"]], axis=0)

    def bootstrap_value(self, target, target_stats, batch) -> jax.Array:
        """V'(s') of the target network, in the batch-norm mode ``bn_target_mode`` (the same in all without BN).

        "train" (default): the s' minibatch's own statistics through the target network's layers;
        ``target_stats`` is neither read nor updated. "eval": running statistics ``target_stats`` (the Polyak
        averages of the online running statistics), as rllab++'s DDPG computes its targets. "joint": the target
        network in train mode on [s; s'], the s' rows; the statistics are those of the same 2B rows the loss's online
        forward normalizes over (each network's own activations; at the state input they are the same numbers).
        """
        mode = self.cfg.bn_target_mode
        if mode == "joint":
            return self.value(target, target_stats, self._joint(batch), train=True)[batch["obs"].shape[0]:]
        return self.value(target, target_stats, batch["next_obs"], train=mode == "train")

    def target_value(self, target, target_stats, batch) -> jax.Array:
        """y = reward_scale * r + gamma * (1 - terminated) * V'(s') (Algorithm 1), V' of the target net
        (:meth:`bootstrap_value`)."""
        c = self.cfg
        v_next = self.bootstrap_value(target, target_stats, batch)
        return c.reward_scale * batch["reward"] + c.gamma * (1.0 - batch["terminated"]) * v_next

    def loss(self, params, stats, y, batch):
        """L = mean_i (y_i - Q(s_i, a_i))^2 (Algorithm 1); returns (loss, (Q, V, L, new stats)).

        With ``bn_target_mode = "joint"`` the train-mode forward runs on [s; s'] (its batch statistics, and the
        running statistics' update, are the 2B rows'); the loss reads the s rows only."""
        if self.cfg.bn_target_mode == "joint":
            n = batch["obs"].shape[0]
            v, mu, l_mat, new_stats = self.outputs(params, stats, self._joint(batch), train=True)
            v, mu, l_mat = v[:n], mu[:n], l_mat[:n]
        else:
            v, mu, l_mat, new_stats = self.outputs(params, stats, batch["obs"], train=True)
        q = v + advantage(l_mat, mu, batch["action"])
        return jnp.mean((jax.lax.stop_gradient(y) - q) ** 2), (q, v, l_mat, new_stats)

    def update(self, state: NAFState, batch: dict) -> tuple[NAFState, dict]:
        """One Adam step on the Q loss, then the soft target update (Algorithm 1's inner loop)."""
        c = self.cfg
        y = self.target_value(state.target, state.target_stats, batch)
        (loss, (q, v, l_mat, stats)), g = jax.value_and_grad(self.loss, has_aux=True)(state.params, state.stats, y, batch)
        upd, opt = self._opt().update(g, state.opt, state.params)
        params = optax.apply_updates(state.params, upd)
        log_diag = jnp.log(jnp.diagonal(l_mat, axis1=-2, axis2=-1))
        new = state._replace(params=params, target=soft_update(state.target, params, c.tau), stats=stats,
                             target_stats=soft_update(state.target_stats, stats, c.tau), opt=opt,
                             step=state.step + 1)
        # log_l_diag_max: the largest log-diagonal entry of L in the batch, the early sign of the
        # precision blowing up that precedes the NaN divergence public ports report.
        metrics = {"loss": loss, "q_mean": jnp.mean(q), "v_mean": jnp.mean(v), "log_l_diag_max": jnp.max(log_diag)}
        if c.bn_diagnostics:
            metrics.update(self.bn_diagnostics(state, batch, stats))
        return new, metrics

    def bn_diagnostics(self, state: NAFState, batch: dict, stats: dict) -> dict:
        """The batch-norm diagnostics of one update (names: :attr:`metric_names`); ``state`` is the state before
        the update, ``stats`` the online running statistics after the loss's forward.

        - ``bn_target_gap``: mean over the minibatch of the V'(s') the target uses (:meth:`bootstrap_value`) minus
          mean V(s') of the online network in train mode (the s' batch's statistics); the TD fixed point moves V
          by about this gap / (1 - gamma) if it persists.
        - ``bn_mode_gap``: mean V'(s') of the target network in eval mode (running statistics) minus in train mode
          (the s' batch's): the part of the gap the mode alone makes, target lag excluded.
        - ``bn_logvar_<net><i>``: mean over features of log((batch var + eps) / (running var + eps)) at the input of
          batch norm ``i`` of network ``<net>``: the online V, mu, L (or ``vml``) on the loss's rows (s, or [s; s']
          for "joint") against ``stats`` before the update, and ``<v>_tgt``, the target V network on the s' rows
          against ``target_stats``; 0 where batch and running variances agree.
        - ``bn_shift_<v or v_tgt><i>``: mean over features of |batch mean - running mean| / sqrt(running var + eps)
          (the same rows and statistics; the V networks only).

        The batch statistics are read back from the running statistics' update ``new = d old + (1 - d) batch``
        (no extra forward; float32 rounding then leaves a relative error of about 1e-7 / (1 - d), 1e-5 at the
        default d = 0.99).
        """
        c, s2, d = self.cfg, batch["next_obs"], self.cfg.bn_decay
        v = "vml" if c.shared_torso else "v"
        out_t, target_new = _net_apply(state.target[v], state.target_stats[v], s2, True, d)
        v_target_train = out_t[..., 0]
        v_online_train = self.value(state.params, state.stats, s2, train=True)
        v_target_eval = self.value(state.target, state.target_stats, s2)
        out = {"bn_target_gap": jnp.mean(self.bootstrap_value(state.target, state.target_stats, batch))
                                - jnp.mean(v_online_train),
               "bn_mode_gap": jnp.mean(v_target_eval) - jnp.mean(v_target_train)}
        nets = [(n, state.stats[n], stats[n]) for n in self._heads()]
        nets.append((f"{v}_tgt", state.target_stats[v], target_new))
        for label, old, new in nets:
            for i, (o, n) in enumerate(zip(old, new, strict=True)):
                mean, var = ((n[k] - d * o[k]) / (1.0 - d) for k in ("mean", "var"))
                out[f"bn_logvar_{label}{i}"] = jnp.mean(jnp.log((jnp.maximum(var, 0.0) + BN_EPS) / (o["var"] + BN_EPS)))
                if label in (v, f"{v}_tgt"):
                    out[f"bn_shift_{label}{i}"] = jnp.mean(jnp.abs(mean - o["mean"]) * jax.lax.rsqrt(o["var"] + BN_EPS))
        return out

    def update_flops(self) -> int:
        """Matmul FLOPs of one :meth:`update`: target V' forward + online forward and backward (3F); both over
        2B rows with ``bn_target_mode = "joint"`` (the diagnostics' forwards are not counted)."""
        B = self.cfg.batch_size * (2 if self.cfg.bn_target_mode == "joint" else 1)
        flops = {name: mlp_flops(self.obs_dim, self.cfg.hidden, out, B) for name, out in self._heads().items()}
        return int(flops.get("v", flops.get("vml", 0)) + 3 * sum(flops.values()))
