"""MLPs as pure functions over parameter pytrees (no framework state).

Initialization follows the DDPG paper (Lillicrap et al. 2016, supp. 7): hidden layers
uniform in [-1/sqrt(f), 1/sqrt(f)] with f the layer's fan-in, the final layer uniform in
[-final_init, final_init] (3e-3 there) so initial outputs are near zero.

Batch normalization (Ioffe & Szegedy 2015), optional, on the inputs of chosen layers
(:func:`bn_init`, :func:`batch_norm`, :func:`mlp_bn_apply`): its learned scale and offset are
parameters, its running mean and variance a separate non-trained pytree ("stats"). Train mode
normalizes with the minibatch's mean and biased variance and moves the running statistics by an
exponential moving average; eval mode normalizes with the running statistics.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp

Params = list  # [{"w": (in, out), "b": (out,)}, ...]
BN_EPS = 1e-5  # variance floor of batch normalization (the usual value; not a swept hyperparameter)


def mlp_init(key: jax.Array, in_dim: int, hidden: Sequence[int], out_dim: int, *,
             final_init: float | None = 3e-3, extra_dim: int = 0, extra_at: int = 0) -> Params:
    """Layers ``in_dim -> hidden... -> out_dim``; an ``extra`` input of ``extra_dim`` joins layer ``extra_at``.

    ``extra_at = 0`` concatenates it to the input; ``extra_at = 1`` to the first hidden layer's
    output (the DDPG critic: "actions were not included until the 2nd hidden layer of Q").
    ``final_init = None`` uses the fan-in rule for the last layer too.
    """
    sizes = [in_dim, *hidden, out_dim]
    if not 0 <= extra_at < len(sizes) - 1:
        raise ValueError(f"extra_at = {extra_at} must index a layer in [0, {len(sizes) - 2}]")
    keys = jax.random.split(key, len(sizes) - 1)
    params = []
    for i, k in enumerate(keys):
        fan_in = sizes[i] + (extra_dim if i == extra_at else 0)
        last = i == len(sizes) - 2
        lim = final_init if (last and final_init is not None) else 1.0 / jnp.sqrt(fan_in)
        kw, kb = jax.random.split(k)
        params.append({"w": jax.random.uniform(kw, (fan_in, sizes[i + 1]), jnp.float32, -lim, lim),
                       "b": jax.random.uniform(kb, (sizes[i + 1],), jnp.float32, -lim, lim)})
    return params


def mlp_apply(params: Params, x: jax.Array, extra: jax.Array | None = None, extra_at: int = 0,
              activation: Callable = jax.nn.relu, out_activation: Callable | None = None) -> jax.Array:
    """Apply an MLP made by :func:`mlp_init` to ``x`` (batched over leading axes)."""
    return mlp_bn_apply(params, x, [], [], train=False, decay=0.0, extra=extra, extra_at=extra_at,
                        activation=activation, out_activation=out_activation)[0]


def bn_init(dims: Sequence[int]) -> tuple[list, list]:
    """Batch norms of inputs of sizes ``dims``: parameters ``[{"scale": 1, "offset": 0}]`` and running
    statistics ``[{"mean": 0, "var": 1}]`` (so eval mode starts as the identity)."""
    bn = [{"scale": jnp.ones((d,)), "offset": jnp.zeros((d,))} for d in dims]
    stats = [{"mean": jnp.zeros((d,)), "var": jnp.ones((d,))} for d in dims]
    return bn, stats


def batch_norm(bn: dict, stats: dict, h: jax.Array, train: bool, decay: float,
               eps: float = BN_EPS) -> tuple[jax.Array, dict]:
    """Batch normalization of ``h`` over its leading axes: ``(h - m) / sqrt(v + eps) * scale + offset``.

    ``train``: ``m, v`` are the batch mean and biased variance, and the returned running statistics
    are ``decay * old + (1 - decay) * batch`` (no gradient flows into them); otherwise ``m, v`` are
    the running statistics, returned unchanged. Returns ``(normalized h, new running statistics)``.
    """
    if train:
        axes = tuple(range(h.ndim - 1))
        mean, var = jnp.mean(h, axis=axes), jnp.var(h, axis=axes)
        new = {"mean": decay * stats["mean"] + (1 - decay) * jax.lax.stop_gradient(mean),
               "var": decay * stats["var"] + (1 - decay) * jax.lax.stop_gradient(var)}
    else:
        mean, var, new = stats["mean"], stats["var"], stats
    shape = (1,) * (h.ndim - 1) + (-1,)  # explicit rank (rank promotion raises in tests)
    h = (h - mean.reshape(shape)) * jax.lax.rsqrt(var.reshape(shape) + eps)
    return h * bn["scale"].reshape(shape) + bn["offset"].reshape(shape), new


def mlp_bn_apply(params: Params, x: jax.Array, bn: Sequence[dict], stats: Sequence[dict], *, train: bool,
                 decay: float, extra: jax.Array | None = None, extra_at: int = 0, activation: Callable = jax.nn.relu,
                 out_activation: Callable | None = None) -> tuple[jax.Array, list]:
    """:func:`mlp_apply` with batch normalization of the inputs of the first ``len(bn)`` layers.

    ``bn[i]`` (with running statistics ``stats[i]``) normalizes the input of layer ``i``; at layer
    ``extra_at`` that is ``x``'s features only, before ``extra`` joins (the DDPG critic: "batch
    normalization on ... all layers of the Q network prior to the action input"). ``bn = []`` is
    the plain MLP. Returns ``(output, new running statistics)`` (see :func:`batch_norm` for modes).
    """
    if len(bn) != len(stats) or len(bn) > len(params):
        raise ValueError(f"{len(bn)} batch norms with {len(stats)} statistics for an MLP of {len(params)} layers")
    h, new_stats = x, []
    for i, layer in enumerate(params):
        if i < len(bn):
            h, st = batch_norm(bn[i], stats[i], h, train, decay)
            new_stats.append(st)
        if extra is not None and i == extra_at:
            h = jnp.concatenate([h, extra], axis=-1)
        h = h @ layer["w"]
        h = h + layer["b"].reshape((1,) * (h.ndim - 1) + (-1,))  # explicit rank (rank promotion raises in tests)
        if i < len(params) - 1:
            h = activation(h)
    return (out_activation(h) if out_activation is not None else h), new_stats


def soft_update(target, online, tau: float):
    """Polyak averaging ``target <- tau * online + (1 - tau) * target`` (Lillicrap et al. 2016)."""
    return jax.tree_util.tree_map(lambda t, o: tau * o + (1.0 - tau) * t, target, online)


def mlp_flops(in_dim: int, hidden: Sequence[int], out_dim: int, batch: int, extra_dim: int = 0,
              extra_at: int = 0) -> int:
    """Multiply-add FLOPs (2 per MAC) of one forward pass over ``batch`` rows."""
    sizes = [in_dim, *hidden, out_dim]
    return sum(2 * batch * (sizes[i] + (extra_dim if i == extra_at else 0)) * sizes[i + 1]
               for i in range(len(sizes) - 1))
