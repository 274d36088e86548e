"""Chapter 5's policy loader for :func:`common.api.load_policy` (entry point group ``thesis_repro.policies``)."""

from __future__ import annotations

from pathlib import Path

from common import api
from common.ddpg import DDPGConfig
from papers.tdm_iclr18 import goals
from papers.tdm_iclr18.evaluate import load_tdm_checkpoint
from papers.tdm_iclr18.her import HER, METHODS, HERConfig
from papers.tdm_iclr18.mb import MBConfig, ModelBased


def load_policy(run_dir: Path, config: dict, step: int | None) -> api.Policy:
    """The test policy of a chapter-5 run at checkpoint ``step``, acting on ``[s | g | t]`` of the run's
    :func:`goals.make_env` env: TDM with the run's extraction (Eq. 5.8 / 5.9; :func:`load_tdm_checkpoint`),
    HER / DDPG-sparse's pi(s, g), or the model-based baseline's MPC. DDPG runs are common.api's."""
    task, method = config["task"], config["method"]
    make_env = lambda s: goals.make_env(task, s)
    if method == "tdm":
        agent, state, _, _ = load_tdm_checkpoint(str(run_dir), step=step)
        return api.greedy_policy(agent, state, task, goals.flat_obs_t, make_env)
    lay = goals.layout(task)
    if method in METHODS:
        agent = HER(api.config_from(DDPGConfig, config["agent"]), lay.obs_dim + lay.goal_dim, lay.act_dim,
                    her=api.config_from(HERConfig, config["her"]), lay=lay)
    elif method == "model_based":
        agent = ModelBased(api.config_from(MBConfig, config["agent"]), lay)
    else:
        raise ValueError(f"{run_dir}: unknown chapter-5 method {method!r}")
    return api.agent_policy(agent, run_dir, task, step, goals.flat_obs_t, make_env)
