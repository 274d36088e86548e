"""Chapter 5 (TDM) experiments as named grids, and the run functions of their cells.

- ``fig_5_2``: TDM vs DDPG (dense reward) vs the model-based baseline (Nagabandi et al. 2017) on
  the five simulated tasks: final distance to the goal against env steps (Fig. 5.2).
- ``fig_5_3a``: vectorized vs scalar TDM supervision on the 7-DoF reacher (Fig. 5.3a).
- ``fig_5_3b``: tau_max in {0, 5, 15, 25, H - 1} on the pusher (Fig. 5.3b).
- ``fig_b_1``: updates per env step I in {1, 5, 10, 25} on ant_pos (Fig. B.1).

A cell's overrides are flat keys: ``algo`` (``tdm``, ``ddpg`` or ``model_based``; default: the
method name), ``tdm.<field>`` (:class:`hparams.TDMConfig`), ``agent.<field>`` (the DDPG base
learner, :class:`common.ddpg.DDPGConfig`), ``mb.<field>`` (the model-based baseline) and
``loop.<field>`` (:class:`common.loop.LoopConfig`).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from common import tasks
from common.config import ConfigError, replace
from common.experiments import run_ddpg
from common.loop import LoopConfig, run
from common.sweep import Cell, Experiment, Grid, Metric
from papers.tdm_iclr18 import goals, hparams
from papers.tdm_iclr18.her import run_her
from papers.tdm_iclr18.mb import run_mb
from papers.tdm_iclr18.tdm import TDM

TASKS = ("reacher7dof", "pusher2d", "cheetah_vel", "ant_pos", "ant_posvel")
ALGOS = ("tdm", "ddpg", "model_based", "her", "ddpg_sparse")
TDM_METRICS = ("critic_loss", "actor_loss", "q_mean")


def make_tdm(task: str, tdm: Mapping[str, Any] | None = None, ddpg: Mapping[str, Any] | None = None) -> TDM:
    """The TDM agent of ``task`` at its preset (hparams.TASK_PRESETS) with field overrides."""
    tcfg, dcfg = hparams.tdm_configs(task, dict(tdm or {}), dict(ddpg or {}))
    lay = goals.layout(task)
    return TDM(dcfg, lay.in_dim, lay.act_dim, tdm=tcfg, lay=lay,
               plan=goals.planner(task, tcfg.extraction, tcfg.goal_candidates))


def run_tdm(task: str, seed: int, tdm: Mapping[str, Any], ddpg: Mapping[str, Any], loop_cfg: LoopConfig,
            run_dir: str | Path, resume: bool, record: Mapping[str, Any], meta: dict | None = None) -> dict:
    """One TDM run of ``task`` into ``run_dir`` (resumable); returns the last metrics row."""
    agent = make_tdm(task, tdm, ddpg)
    rec = {**record, "task": task, "method": "tdm", "tdm": agent.tdm, "agent": agent.cfg}
    return run(agent, lambda s: goals.make_env(task, s), loop_cfg, run_dir, seed, rec, TDM_METRICS,
               resume=resume, obs_fn=goals.flat_obs_t, name=f"{task}/tdm/seed{seed}", meta=meta)


def split(overrides: Mapping[str, Any]) -> tuple[str | None, dict[str, dict]]:
    """``(algo, {"tdm": {...}, "agent": {...}, "mb": {...}, "loop": {...}})`` from flat overrides."""
    algo, parts = None, {"tdm": {}, "agent": {}, "mb": {}, "her": {}, "loop": {}}
    for k, v in overrides.items():
        head, _, field = k.partition(".")
        if k == "algo":
            algo = v
        elif head in parts and field:
            parts[head][field] = tuple(v) if isinstance(v, list) else v
        else:
            raise ConfigError(f"override {k!r} must be 'algo', 'tdm.<field>', 'agent.<field>', 'mb.<field>', "
                              "'her.<field>' or 'loop.<field>'")
    return algo, parts


def run_one(task: str, seed: int, algo: str, parts: Mapping[str, dict], loop_cfg: LoopConfig, run_dir, resume: bool,
            record: Mapping[str, Any], meta: dict | None = None) -> dict:
    """One run of ``algo`` (one of :data:`ALGOS`) on ``task``."""
    if task not in TASKS:
        raise ConfigError(f"unknown chapter-5 task {task!r}; known: {list(TASKS)}")
    if algo == "tdm":
        return run_tdm(task, seed, parts["tdm"], parts["agent"], loop_cfg, run_dir, resume, record, meta)
    if algo == "ddpg":  # B.1.3: dense task reward, the goal concatenated to the observation
        return run_ddpg(task, seed, hparams.DDPG_PRESET, parts["agent"], loop_cfg, run_dir, resume, record, meta)
    if algo == "model_based":
        return run_mb(task, seed, parts["mb"], loop_cfg, run_dir, resume, record, meta)
    if algo in ("her", "ddpg_sparse"):
        return run_her(task, seed, algo, parts["her"], parts["agent"], loop_cfg, run_dir, resume, record, meta)
    raise ConfigError(f"unknown chapter-5 method {algo!r}; known: {list(ALGOS)}")


def run_cell(cell: Cell, budget: str, run_dir: Path, resume: bool) -> None:
    """The sweep's entry point for chapter-5 cells (``Experiment.run_fn``)."""
    algo, parts = split(cell.overrides_dict)
    run_one(cell.task, cell.seed, algo or cell.method, parts, replace(LoopConfig(), parts["loop"]), run_dir, resume,
            {"paper": cell.paper, "experiment": cell.experiment, "budget": budget},
            meta={"command": f"python -m common.sweep {cell.experiment} --budget {budget}"})


# ----------------------------------------------------------------------------- budgets
# smoke: seconds. local: the authors' reacher budget (rlkit's reacher_7dof example: 10,000 env steps at
# I = 25, REFERENCE.md; 100 reacher / 200 pusher episodes), evaluation every 1,000 steps on 5 test
# episodes, TDM at its presets' I and 1,000 Eq. 5.8 candidates where Eq. 5.8 is used (B.1.6: 10,000).
# paper: Fig. 5.2's x axes (up to a few 100k steps).
SMOKE_LOOP = {"loop.total_steps": 400, "loop.learning_starts": 200, "loop.eval_every": 200,
              "loop.eval_episodes": 2, "loop.checkpoint_every": 200, "loop.progress_every_s": 0.0}
LOCAL_LOOP = {"loop.total_steps": 10_000, "loop.learning_starts": 1_000, "loop.eval_every": 1_000,
              "loop.eval_episodes": 5, "loop.checkpoint_every": 2_000}
PAPER_LOOP = {"loop.total_steps": 500_000, "loop.learning_starts": 10_000, "loop.eval_every": 5_000,
              "loop.eval_episodes": 10, "loop.checkpoint_every": 50_000}
LOCAL_TDM = {"tdm.goal_candidates": 1_000}
SMOKE_TDM = {"agent.updates_per_step": 2, "tdm.goal_candidates": 64}
SMOKE_MB = {"mb.norm_rollouts": 2, "mb.n_sequences": 32}
_ALGO = {m: {"algo": m} for m in ALGOS}
LOCAL_SEEDS = (0, 1, 2, 3, 4)  # issue 15: local verdicts need intervals over at least 5 seeds
PAPER_SEEDS = (0, 1, 2)  # Fig. 5.2: "mean across 3 random seeds"


def _fig_5_2() -> dict[str, Grid]:
    return {
        "smoke": Grid(("reacher7dof",), ALGOS, (0,), overrides=SMOKE_LOOP,
                      method_overrides={"tdm": {"algo": "tdm", **SMOKE_TDM}, "ddpg": _ALGO["ddpg"],
                                        "model_based": {"algo": "model_based", **SMOKE_MB}}),
        "local": Grid(("reacher7dof", "pusher2d"), ALGOS, LOCAL_SEEDS, overrides=LOCAL_LOOP,
                      method_overrides={"tdm": {"algo": "tdm", **LOCAL_TDM}}),
        "paper": Grid(TASKS, ALGOS, PAPER_SEEDS, overrides=PAPER_LOOP),
    }


def single_run_overrides(budget: str, algo: str) -> dict:
    """The flat overrides of a ``fig_5_2`` cell of ``algo`` at ``budget``, which ``train.py``'s single runs take, so
    that a single run is the grid's cell; fig_5_2 has no per-task overrides, so they hold for every task."""
    grid = EXPERIMENTS["fig_5_2"].grids[budget]
    assert not grid.task_overrides, "fig_5_2's cells differ per task; single_run_overrides needs the task"
    return {**dict(grid.overrides), **dict(dict(grid.method_overrides).get(algo, ()))}


def _variants(task: str, variants: Mapping[str, dict], budget_tdm: dict, loop: dict, seeds) -> Grid:
    return Grid((task,), tuple(variants), tuple(seeds), overrides={"algo": "tdm", **loop, **budget_tdm},
                method_overrides=variants)


_VEC = {"tdm": {}, "tdm_scalar": {"tdm.vectorized": False}}
_H_PUSHER = tasks.spec("pusher2d").horizon
_TAUS = {f"tdm_tau{k}": {"tdm.max_tau": k} for k in (0, 5, 15, 25, _H_PUSHER - 1)}
_IS = {f"tdm_I{k}": {"agent.updates_per_step": k} for k in (1, 5, 10, 25)}
_NO_I = {k: v for k, v in LOCAL_TDM.items() if k != "agent.updates_per_step"}

_METRIC = Metric("final_distance", column="eval_final_distance", source="Fig. 5.2 (plotted only)")
EXPERIMENTS = {
    "fig_5_2": Experiment(
        name="fig_5_2", paper="tdm_iclr18", run_fn="papers.tdm_iclr18.experiments:run_cell", grids=_fig_5_2(),
        metric=_METRIC,
        description="Fig. 5.2: TDM vs DDPG (dense) vs model-based, final distance to the goal"),
    "fig_5_3a": Experiment(
        name="fig_5_3a", paper="tdm_iclr18", run_fn="papers.tdm_iclr18.experiments:run_cell",
        grids={"smoke": _variants("reacher7dof", _VEC, SMOKE_TDM, SMOKE_LOOP, (0,)),
               "local": _variants("reacher7dof", _VEC, LOCAL_TDM, LOCAL_LOOP, LOCAL_SEEDS),
               "paper": _variants("reacher7dof", _VEC, {}, PAPER_LOOP, PAPER_SEEDS)},
        metric=Metric("final_distance", column="eval_final_distance", source="Fig. 5.3a (plotted only)"),
        description="Fig. 5.3a: vectorized vs scalar TDM supervision on the 7-DoF reacher"),
    "fig_5_3b": Experiment(
        name="fig_5_3b", paper="tdm_iclr18", run_fn="papers.tdm_iclr18.experiments:run_cell",
        grids={"smoke": _variants("pusher2d", dict(list(_TAUS.items())[:2]), SMOKE_TDM, SMOKE_LOOP, (0,)),
               "local": _variants("pusher2d", _TAUS, LOCAL_TDM, LOCAL_LOOP, LOCAL_SEEDS),
               "paper": _variants("pusher2d", _TAUS, {}, PAPER_LOOP, PAPER_SEEDS)},
        metric=Metric("final_distance", column="eval_final_distance", source="Fig. 5.3b (plotted only)"),
        description="Fig. 5.3b: TDM tau_max sweep on the pusher"),
    "fig_b_1": Experiment(
        name="fig_b_1", paper="tdm_iclr18", run_fn="papers.tdm_iclr18.experiments:run_cell",
        grids={"smoke": _variants("ant_pos", dict(list(_IS.items())[:2]), {}, SMOKE_LOOP, (0,)),
               "local": _variants("ant_pos", _IS, _NO_I, LOCAL_LOOP, LOCAL_SEEDS),
               "paper": _variants("ant_pos", _IS, {}, PAPER_LOOP, PAPER_SEEDS)},
        metric=Metric("final_distance", column="eval_final_distance", source="Fig. B.1 (plotted only)"),
        description="Fig. B.1: TDM updates per env step I on ant_pos"),
}
