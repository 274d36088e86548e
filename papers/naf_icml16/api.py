"""Chapter 3's policy loader for :func:`common.api.load_policy` (entry point group ``thesis_repro.policies``)."""

from __future__ import annotations

from pathlib import Path

from common import api, tasks
from common.loop import flat_obs
from papers.naf_icml16.hparams import NAFConfig
from papers.naf_icml16.naf import NAF


def load_policy(run_dir: Path, config: dict, step: int | None) -> api.Policy:
    """The greedy NAF policy mu(s) of a chapter-3 run at checkpoint ``step``: Algorithm 1 (``common.loop``),
    Algorithm 2 (``mb_loop``: the task with its options ``task_kwargs``) or asynchronous NAF (config ``async``: its
    task and :func:`async_naf.obs_fn`). DDPG runs are common.api's."""
    if "async" in config:
        from papers.naf_icml16.async_naf import obs_fn

        task, options = config["async"]["task"], {}
    else:
        obs_fn, task, options = flat_obs, config["task"], api.tuples(config.get("task_kwargs", {}))
    make_env = lambda s: tasks.make(task, seed=s, **options)
    agent = NAF(api.config_from(NAFConfig, config["agent"]), *api.dims(make_env, obs_fn))
    return api.agent_policy(agent, run_dir, task, step, obs_fn, make_env)
