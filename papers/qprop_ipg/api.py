"""Chapter 4's policy loader for :func:`common.api.load_policy` (entry point group ``thesis_repro.policies``)."""

from __future__ import annotations

from pathlib import Path

import jax

from common import api, runs, tasks
from papers.qprop_ipg import trpo
from papers.qprop_ipg.loop import np_mean, np_params


def load_policy(run_dir: Path, config: dict, step: int | None) -> api.Policy:
    """The test policy of a chapter-4 batch-loop run at checkpoint ``step``: the mean mu_theta(s) of the policy
    saved under ``state/policy/``, in numpy (``loop.np_mean``), as the loop's test episodes act. DDPG runs are
    common.api's."""
    task, ipg = config["task"], config["ipg"]
    make_env = lambda s: tasks.make(task, seed=s)
    template = trpo.policy_init(jax.random.PRNGKey(0), *api.dims(make_env), tuple(ipg["policy_hidden"]), ipg["init_std"])
    layers, _ = np_params(runs.unflatten_like(jax.device_get(template), api.checkpoint(run_dir, step), "state/policy/"))
    return api.policy_from(lambda x: np_mean(layers, x), task, make_env=make_env)
