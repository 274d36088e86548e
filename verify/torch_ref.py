"""Torch pieces shared by the tests that cross-check a JAX learner's losses and gradients against an
independent torch implementation (torch appears only in verify/)."""

import jax
import numpy as np
import torch

tmap = jax.tree_util.tree_map
leaves = jax.tree_util.tree_leaves


def mlp(params, x, act=torch.relu, extra=None, extra_at=0, out_act=None, n_bn=0, stats=None, train=False, decay=0.0):
    """``common.nets``' MLP in torch: ``act`` between layers, ``extra`` joined to the input of layer ``extra_at``,
    ``out_act`` (if any) on the output. With torch's functional batch norm on the inputs of the first ``n_bn``
    layers (before ``extra`` joins); training mode normalizes with the biased batch variance and updates
    ``stats`` in place (running variance from the unbiased one)."""
    h = x
    for i, layer in enumerate(params):
        if i < n_bn:
            h = torch.nn.functional.batch_norm(h, stats[i]["mean"], stats[i]["var"], layer["bn"]["scale"],
                                               layer["bn"]["offset"], training=train, momentum=1 - decay, eps=1e-5)
        else:
            assert "bn" not in layer
        if extra is not None and i == extra_at:
            h = torch.cat([h, extra], -1)
        h = h @ layer["w"] + layer["b"]
        if i < len(params) - 1:
            h = act(h)
    return out_act(h) if out_act else h


def is_stat(x) -> bool:
    """A batch-norm running-statistics leaf group: ``{"mean": ..., "var": ...}``."""
    return isinstance(x, dict) and "mean" in x


def _field(stats, key: str) -> list:
    return leaves(tmap(lambda s: s[key], stats, is_leaf=is_stat))


def assert_running_stats_match(new, torch_stats, old, decay: float, batch: int) -> None:
    """Our updated running statistics ``new`` against torch's (``torch_stats``, updated in place from ``old``):
    the means equal torch's; our variance is decay old + (1 - decay) biased batch variance, where torch's
    update uses the unbiased one."""
    for a, t in zip(_field(new, "mean"), _field(torch_stats, "mean"), strict=True):
        np.testing.assert_allclose(np.asarray(a), t.numpy(), rtol=1e-5, atol=1e-6)
    for a, t, o in zip(_field(new, "var"), _field(torch_stats, "var"), _field(old, "var"), strict=True):
        o = np.asarray(o, np.float64)
        np.testing.assert_allclose(np.asarray(a), decay * o + (t.numpy() - decay * o) * (batch - 1) / batch,
                                   rtol=1e-5, atol=1e-6)
