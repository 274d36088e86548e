"""Foundation experiments of the shared DDPG learner, and the run function every grid cell uses.

``ddpg_invpendulum`` backs the claim "the shared DDPG learns on a real MuJoCo task": DDPG with
CleanRL's settings (256-256, batch 256, Adam 3e-4, tau 0.005, Gaussian noise 0.1, actor every 2nd
step; preset ``cleanrl``) on gymnasium's InvertedPendulum-v5, against the maximum return 1,000 that
DDPG reaches in the TD3 paper (Fujimoto et al. 2018, Table 1). The random agent scores about 5.

A cell's overrides are flat keys: ``preset`` (a :data:`common.ddpg.PRESETS` name),
``agent.<field>`` (a :class:`common.ddpg.DDPGConfig` field) and ``loop.<field>`` (a
:class:`common.loop.LoopConfig` field).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from common import tasks
from common.config import ConfigError, replace
from common.ddpg import DDPG, DDPGConfig, ddpg_config
from common.loop import LoopConfig, flat_obs, run
from common.sweep import Cell, Experiment, Grid, Metric

METRIC_NAMES = ("critic_loss", "actor_loss", "q_mean")


def split_overrides(overrides: Mapping[str, Any]) -> tuple[str, dict, dict]:
    """``(preset, agent overrides, loop overrides)`` from flat cell overrides."""
    preset, agent, loop = "ddpg_paper", {}, {}
    for k, v in overrides.items():
        if k == "preset":
            preset = v
        elif k.startswith("agent."):
            agent[k[6:]] = tuple(v) if isinstance(v, list) else v
        elif k.startswith("loop."):
            loop[k[5:]] = v
        else:
            raise ConfigError(f"override {k!r} must be 'preset', 'agent.<field>' or 'loop.<field>'")
    return preset, agent, loop


def run_ddpg(task: str, seed: int, preset: str, agent_overrides: Mapping[str, Any],
             loop_cfg: LoopConfig, run_dir: str | Path, resume: bool, record: Mapping[str, Any],
             meta: dict | None = None) -> dict:
    """One DDPG run of ``task`` into ``run_dir`` (resumable); returns the last metrics row."""
    return run_ddpg_cfg(task, seed, preset, ddpg_config(preset, **agent_overrides), loop_cfg, run_dir, resume, record,
                        meta)


def run_ddpg_cfg(task: str, seed: int, preset: str, cfg: DDPGConfig, loop_cfg: LoopConfig, run_dir: str | Path,
                 resume: bool, record: Mapping[str, Any], meta: dict | None = None) -> dict:
    """:func:`run_ddpg` with the resolved config ``cfg`` (``preset``: the name its record keeps)."""
    probe = tasks.make(task, seed=seed)
    obs_dim, act_dim = flat_obs(probe.reset(seed=seed)[0]).shape[0], probe.action_space.shape[0]
    probe.close()
    rec = {**record, "task": task, "method": "ddpg", "preset": preset, "agent": cfg}
    return run(DDPG(cfg, obs_dim, act_dim), lambda s: tasks.make(task, seed=s), loop_cfg, run_dir, seed,
               rec, METRIC_NAMES, resume=resume, name=f"{task}/ddpg/seed{seed}", meta=meta)


def run_cell(cell: Cell, budget: str, run_dir: Path, resume: bool) -> None:
    """The sweep's entry point for DDPG cells (``Experiment.run_fn``)."""
    preset, agent, loop = split_overrides(cell.overrides_dict)
    run_ddpg(cell.task, cell.seed, preset, agent, replace(LoopConfig(), loop), run_dir, resume,
             {"paper": cell.paper, "experiment": cell.experiment, "budget": budget},
             meta={"command": f"python -m common.sweep {cell.experiment} --budget {budget}"})


# Budgets of ddpg_invpendulum. InvertedPendulum-v5 episodes last up to 1,000 steps (reward 1 per
# step upright), so 1,000 is the maximum return. "local" takes 5-10 minutes per seed on 2 cores (5 seeds; the committed results have 3);
# "paper" is the 1M-step budget of the TD3 paper's comparison.
_LOCAL_LOOP = {"loop.learning_starts": 1_000, "loop.eval_every": 2_500, "loop.eval_episodes": 10,
               "loop.checkpoint_every": 5_000}
_INVPENDULUM = {
    "smoke": Grid(("InvertedPendulum-v5",), ("ddpg",), (0,), overrides={
        "preset": "cleanrl", "loop.total_steps": 1_500, "loop.learning_starts": 500, "loop.eval_every": 500,
        "loop.eval_episodes": 2, "loop.checkpoint_every": 500, "loop.progress_every_s": 0.0}),
    "local": Grid(("InvertedPendulum-v5",), ("ddpg",), (0, 1, 2, 3, 4), overrides={  # local verdicts need intervals over at least 5 seeds
        "preset": "cleanrl", "loop.total_steps": 50_000, **_LOCAL_LOOP}),
    "paper": Grid(("InvertedPendulum-v5",), ("ddpg",), (0, 1, 2, 3, 4), overrides={
        "preset": "cleanrl", "loop.total_steps": 1_000_000, "loop.eval_every": 5_000}),
}

EXPERIMENTS = {
    "ddpg_invpendulum": Experiment(
        name="ddpg_invpendulum", paper="common", run_fn="common.experiments:run_cell", grids=_INVPENDULUM,
        metric=Metric("max_average_return", source="TD3 paper (Fujimoto et al. 2018) Table 1, 'Our DDPG'"),
        description="Shared DDPG (CleanRL/TD3-style settings, preset 'cleanrl') on gymnasium InvertedPendulum-v5",
        paper_numbers={("InvertedPendulum-v5", "ddpg"): {"max_average_return": 1000.0}}),
}
