"""Chapter 5 (TDM) experiments as named grids, and the run functions of their cells.

- ``fig_5_2``: TDM vs DDPG (dense reward) vs the model-based baseline (Nagabandi et al. 2017) on
  the five simulated tasks: final distance to the goal against env steps (Fig. 5.2).
- ``fig_5_3a``: vectorized vs scalar TDM supervision on the 7-DoF reacher (Fig. 5.3a).
- ``fig_5_3b``: tau_max in {0, 5, 15, 25, H - 1} on the pusher (Fig. 5.3b).
- ``fig_b_1``: updates per env step I in {1, 5, 10, 25} on ant_pos (Fig. B.1).

A cell's method is a typed :class:`common.methods.Method` of :data:`METHODS` (:data:`ALGOS` and the TDM
variants of the ablations); its overrides are the CLI's flags as flat keys ``tdm.<field>``
(:class:`hparams.TDMConfig`), ``ddpg.<field>`` (the DDPG base learner, :class:`common.ddpg.DDPGConfig`),
``mb.<field>`` (the model-based baseline), ``her.<field>`` and ``loop.<field>`` (:class:`common.loop.LoopConfig`).
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from common import methods
from common.config import ConfigError
from common.ddpg import ddpg_config
from common.experiments import run_ddpg_cfg
from common.loop import LoopConfig, run
from common.methods import Method, fields_of
from common.sweep import Cell, Experiment, Grid, Metric
from papers.tdm_iclr18 import goals, hparams
from papers.tdm_iclr18.her import her_configs, run_her
from papers.tdm_iclr18.mb import mb_config, run_mb
from papers.tdm_iclr18.tdm import TDM

TASKS = ("reacher7dof", "pusher2d", "cheetah_vel", "ant_pos", "ant_posvel")  # the chapter's five (5.5)
# What a single run may name: the five, and our earlier point-hand pusher (not the authors' task; in no grid).
RUN_TASKS = TASKS + ("pusher2d_point",)
ALGOS = ("tdm", "ddpg", "model_based", "her", "ddpg_sparse")
TDM_METRICS = ("critic_loss", "actor_loss", "q_mean")


def make_tdm(task: str, tdm: Mapping[str, Any] | None = None, ddpg: Mapping[str, Any] | None = None,
             configuration: str = hparams.DEFAULT_CONFIGURATION) -> TDM:
    """The TDM agent of ``task`` in ``configuration`` (hparams.CONFIGURATIONS) with field overrides."""
    return _tdm_agent(task, *hparams.tdm_configs(task, dict(tdm or {}), dict(ddpg or {}), configuration))


def _tdm_agent(task: str, tcfg: hparams.TDMConfig, dcfg) -> TDM:
    lay = goals.layout(task)
    return TDM(dcfg, lay.in_dim, lay.act_dim, tdm=tcfg, lay=lay,
               plan=goals.planner(task, tcfg.extraction, tcfg.goal_candidates))


def _run_tdm(task: str, seed: int, configs: Mapping[str, Any], run_dir: str | Path, resume: bool,
             record: Mapping[str, Any], meta: dict | None = None) -> dict:
    """One TDM run of ``task`` (``configs``: ``tdm``, ``ddpg`` its base learner, ``loop``); the last metrics row."""
    agent = _tdm_agent(task, configs["tdm"], configs["ddpg"])
    rec = {**record, "task": task, "method": "tdm", "tdm": agent.tdm, "agent": agent.cfg}
    return run(agent, lambda s: goals.make_env(task, s), configs["loop"], run_dir, seed, rec, TDM_METRICS,
               resume=resume, obs_fn=goals.flat_obs_t, name=f"{task}/tdm/seed{seed}", meta=meta)


def _run_ddpg(task, seed, configs, run_dir, resume, record, meta=None) -> dict:
    """B.1.3's DDPG baseline: dense task reward, the goal concatenated to the observation."""
    return run_ddpg_cfg(task, seed, hparams.DDPG_PRESET, configs["ddpg"], configs["loop"], run_dir, resume, record, meta)


def _run_model_based(task, seed, configs, run_dir, resume, record, meta=None) -> dict:
    return run_mb(task, seed, fields_of(configs["mb"]), configs["loop"], run_dir, resume, record, meta)


def _run_her(task, seed, configs, run_dir, resume, record, meta=None, *, method: str) -> dict:
    return run_her(task, seed, method, fields_of(configs["her"]), fields_of(configs["ddpg"]), configs["loop"], run_dir,
                   resume, record, meta)


def _presets(task: str, *, algo: str, configuration: str = hparams.DEFAULT_CONFIGURATION) -> dict:
    """The configs of ``algo`` on ``task``: TDM in a named configuration (hparams), DDPG preset ch5, B.1.3-B.1.4.
    (The loop fields a TDM configuration sets reach a grid's cells through :func:`tdm_loop`: a grid's own overrides
    win over a method's.)"""
    if algo == "tdm":
        tdm, ddpg = hparams.tdm_configs(task, configuration=configuration)
        return {"tdm": tdm, "ddpg": ddpg, "loop": LoopConfig(**hparams.loop_fields(configuration))}
    if algo in ("her", "ddpg_sparse"):
        her, ddpg = her_configs(algo)
        return {"her": her, "ddpg": ddpg, "loop": LoopConfig()}
    if algo == "model_based":
        return {"mb": mb_config(), "loop": LoopConfig()}
    return {"ddpg": ddpg_config(hparams.DDPG_PRESET), "loop": LoopConfig()}


def _methods() -> dict[str, Method]:
    runs_ = {"tdm": _run_tdm, "ddpg": _run_ddpg, "model_based": _run_model_based,
             "her": functools.partial(_run_her, method="her"), "ddpg_sparse": functools.partial(_run_her, method="ddpg_sparse")}
    docs = {"tdm": "TDM (Algorithm 4 on DDPG)", "ddpg": "DDPG, dense task reward (B.1.3)",
            "model_based": "model-based baseline (Nagabandi et al. 2017, B.1.4)",
            "her": "HER, sparse reward (B.1.3)", "ddpg_sparse": "DDPG, sparse reward (B.1.3)"}
    out = {a: Method(a, runs_[a], functools.partial(_presets, algo=a), docs[a], tasks=RUN_TASKS) for a in ALGOS}
    for c in hparams.CONFIGURATIONS:  # each named configuration by name; "tdm" is the default one
        out[f"tdm_{c}"] = Method(f"tdm_{c}", _run_tdm, functools.partial(_presets, algo="tdm", configuration=c),
                                 f"TDM, configuration {c!r} (hparams.CONFIGURATIONS)", tasks=RUN_TASKS)
    tdm = out["tdm"]
    variants = {"tdm_scalar": ("scalar supervision (Fig. 5.3a)", {"tdm": {"vectorized": False}}),
                **{f"tdm_tau{k}": (f"tau_max {k} (Fig. 5.3b)", {"tdm": {"max_tau": k}}) for k in _TAU_SWEEP},
                **{f"tdm_I{k}": (f"I = {k} updates per env step (Fig. B.1)", {"ddpg": {"updates_per_step": k}})
                   for k in (1, 5, 10, 25)}}
    out.update({n: tdm.variant(n, f"TDM, {doc}", **c) for n, (doc, c) in variants.items()})
    return out


# Fig. 5.3b as the authors plotted it (AUTHORS_CODE.md "Fig. 5.3b": tau_sweep.py @7bc11b74, launched by get_results.py
# @bbc6b20b): tau_max in {1, 5, 15, 50} on the pusher (horizon 100) at I = 25 (:data:`FIG_5_3B_I`). The thesis's text
# names the grid {15, 25, H - 1} (B.1.2) and the figure's caption no values: the plot's are the figure's.
_TAU_SWEEP = (1, 5, 15, 50)
FIG_5_3B_I = {"ddpg.updates_per_step": 25}
# The local budget's cut of Fig. 5.3b's 35,000-step axis: 5,000 env steps, where the plot's four curves have already
# separated (tau_max 15 and 5 near 0.45-0.55, 1 near 0.8, 50 above 1); a run at I = 25 costs about as much as the
# reacher's (RESULTS.md "Compute plan").
FIG_5_3B_LOCAL = {**FIG_5_3B_I, "loop.total_steps": 5_000}
METHODS: dict[str, Method] = _methods()
"""The chapter's methods (typed ``common.methods.Method``): :data:`ALGOS` and the TDM variants of Figs. 5.3 and B.1."""


def split(overrides: Mapping[str, Any]) -> tuple[str | None, dict[str, dict]]:
    """``(algo, {"tdm": {...}, "agent": {...}, "mb": {...}, "her": {...}, "loop": {...}})`` from flat overrides
    (``agent``: the DDPG learner, the CLI's ``--ddpg.*``; tests and :func:`run_one` take this form)."""
    flat = dict(overrides)
    algo = flat.pop("algo", None)
    parts = {"tdm": {}, "agent": {}, "mb": {}, "her": {}, "loop": {}}
    for k in flat:
        head, _, field = k.partition(".")
        if head not in parts or not field:
            raise ConfigError(f"override {k!r} must be 'algo', 'tdm.<field>', 'agent.<field>', 'mb.<field>', "
                              "'her.<field>' or 'loop.<field>'")
    for g, fields in methods.group_overrides(flat).items():
        parts[g].update({k: tuple(v) if isinstance(v, list) else v for k, v in fields.items()})
    return algo, parts


def run_one(task: str, seed: int, algo: str, parts: Mapping[str, dict], loop_cfg: LoopConfig, run_dir, resume: bool,
            record: Mapping[str, Any], meta: dict | None = None) -> dict:
    """One run of method ``algo`` (:data:`METHODS`) on ``task`` with :func:`split`'s field overrides (those of groups the
    method reads; ``loop_cfg`` is its loop)."""
    if task not in RUN_TASKS:
        raise ConfigError(f"unknown chapter-5 task {task!r}; known: {list(RUN_TASKS)}")
    m = methods.lookup(METHODS, algo, "chapter-5")
    groups = m.configs(task)
    over = {g: f for g, f in ((("ddpg" if k == "agent" else k), f) for k, f in parts.items()) if g in groups and g != "loop"}
    return m.run(task, seed, {**m.resolve(task, over), "loop": loop_cfg}, run_dir, resume, record, meta)


def run_cell(cell: Cell, budget: str, run_dir: Path, resume: bool) -> None:
    """The sweep's entry point for chapter-5 cells (``Experiment.run_fn``)."""
    methods.run_cell(METHODS, cell, budget, run_dir, resume)


# ----------------------------------------------------------------------------- budgets
# smoke: seconds. local: the authors' reacher budget (rlkit v0.1.2's reacher_7dof example: 10,000 env steps
# at I = 25; 100 reacher / 200 pusher episodes), evaluation every 1,000 steps on 5 test
# episodes, TDM at its presets' I and 1,000 Eq. 5.8 candidates where Eq. 5.8 is used (B.1.6: 10,000).
# paper: Fig. 5.2's x axes (up to a few 100k steps).
SMOKE_LOOP = {"loop.total_steps": 400, "loop.learning_starts": 200, "loop.eval_every": 200,
              "loop.eval_episodes": 2, "loop.checkpoint_every": 200, "loop.progress_every_s": 0.0}
LOCAL_LOOP = {"loop.total_steps": 10_000, "loop.learning_starts": 1_000, "loop.eval_every": 1_000,
              "loop.eval_episodes": 5, "loop.checkpoint_every": 2_000}
PAPER_LOOP = {"loop.total_steps": 500_000, "loop.learning_starts": 10_000, "loop.eval_every": 5_000,
              "loop.eval_episodes": 10, "loop.checkpoint_every": 50_000}
LOCAL_TDM = {"tdm.goal_candidates": 1_000}


def tdm_loop(configuration: str = hparams.DEFAULT_CONFIGURATION) -> dict:
    """The loop fields of a TDM configuration (hparams.loop_fields) as a grid's flat overrides: a grid's overrides
    (the budget's loop) win over a method's own, so a grid hands them to its TDM cells explicitly."""
    return {f"loop.{k}": v for k, v in hparams.loop_fields(configuration).items()}


SMOKE_TDM = {"ddpg.updates_per_step": 2, "tdm.goal_candidates": 64}
SMOKE_MB = {"mb.norm_rollouts": 2, "mb.n_sequences": 32}
LOCAL_SEEDS = (0, 1, 2, 3, 4)  # local verdicts need intervals over at least 5 seeds
PAPER_SEEDS = (0, 1, 2)  # Fig. 5.2: "mean across 3 random seeds"


def _fig_5_2() -> dict[str, Grid]:
    return {
        "smoke": Grid(("reacher7dof",), ALGOS, (0,), overrides=SMOKE_LOOP,
                      method_overrides={"tdm": SMOKE_TDM, "model_based": SMOKE_MB}),
        "local": Grid(("reacher7dof", "pusher2d"), ALGOS, LOCAL_SEEDS, overrides=LOCAL_LOOP,
                      method_overrides={"tdm": {**LOCAL_TDM, **tdm_loop()}}),
        "paper": Grid(TASKS, ALGOS, PAPER_SEEDS, overrides=PAPER_LOOP, method_overrides={"tdm": tdm_loop()}),
    }


def single_run_overrides(budget: str, algo: str) -> dict:
    """The flat overrides of a ``fig_5_2`` cell of ``algo`` at ``budget``, which ``train.py``'s single runs take, so
    that a single run is the grid's cell; fig_5_2 has no per-task overrides, so they hold for every task. A TDM
    variant (``tdm_scalar``, ...) takes TDM's, less the fields the variant sets."""
    grid = EXPERIMENTS["fig_5_2"].grids[budget]
    assert not grid.task_overrides, "fig_5_2's cells differ per task; single_run_overrides needs the task"
    over = {**dict(grid.overrides), **dict(dict(grid.method_overrides).get(algo if algo in ALGOS else "tdm", ()))}
    own = {f"{g}.{k}" for g, fields in methods.lookup(METHODS, algo, "chapter-5").changes.items() for k in fields}
    configuration = algo.removeprefix("tdm_")
    if configuration in hparams.CONFIGURATIONS:  # a named configuration: its own loop fields for the default's
        over = {**{k: v for k, v in over.items() if k not in tdm_loop()},
                **{k: v for k, v in dict(grid.overrides).items() if k in tdm_loop()}, **tdm_loop(configuration)}
    return {k: v for k, v in over.items() if k not in own}


def _variants(task: str, variants: tuple[str, ...], budget_tdm: dict, loop: dict, seeds) -> Grid:
    """A grid of TDM variants (:data:`METHODS`) on ``task`` with the budget's loop and TDM settings."""
    return Grid((task,), tuple(variants), tuple(seeds), overrides={**loop, **budget_tdm})


_VEC = ("tdm", "tdm_scalar")
_TAUS = tuple(f"tdm_tau{k}" for k in _TAU_SWEEP)
_IS = ("tdm_I1", "tdm_I5", "tdm_I10", "tdm_I25")
_NO_I = {k: v for k, v in LOCAL_TDM.items() if k != "ddpg.updates_per_step"}  # (a grid's overrides win over a variant's)


def _experiment(name: str, source: str, description: str, grids: dict[str, Grid]) -> Experiment:
    """A chapter-5 experiment: its cells run :func:`run_cell` on :data:`METHODS`, scored by the final distance."""
    return Experiment(name=name, paper="tdm_iclr18", run_fn="papers.tdm_iclr18.experiments:run_cell", methods=METHODS,
                      grids=grids, metric=Metric("final_distance", column="eval_final_distance", source=source),
                      description=description)


def _variant_grids(task: str, variants: tuple[str, ...], local_tdm: dict, smoke_tdm: dict,
                   paper_tdm: dict | None = None) -> dict[str, Grid]:
    """smoke (the first two variants), local and paper grids of TDM variants (of the default configuration) on
    ``task``, with that configuration's loop fields (:func:`tdm_loop`)."""
    paper_tdm = paper_tdm or {}
    return {"smoke": _variants(task, variants[:2], smoke_tdm, SMOKE_LOOP, (0,)),
            "local": _variants(task, variants, {**local_tdm, **tdm_loop()}, LOCAL_LOOP, LOCAL_SEEDS),
            "paper": _variants(task, variants, {**paper_tdm, **tdm_loop()}, PAPER_LOOP, PAPER_SEEDS)}


EXPERIMENTS = {e.name: e for e in (
    _experiment("fig_5_2", "Fig. 5.2 (plotted only)",
                "Fig. 5.2: TDM vs DDPG (dense) vs model-based, final distance to the goal", _fig_5_2()),
    _experiment("fig_5_3a", "Fig. 5.3a (plotted only)", "Fig. 5.3a: vectorized vs scalar TDM supervision on the 7-DoF "
                "reacher", _variant_grids("reacher7dof", _VEC, LOCAL_TDM, SMOKE_TDM)),
    _experiment("fig_5_3b", "Fig. 5.3b (plotted only)", "Fig. 5.3b: TDM tau_max sweep on the pusher",
                _variant_grids("pusher2d", _TAUS, {**LOCAL_TDM, **FIG_5_3B_LOCAL}, SMOKE_TDM, FIG_5_3B_I)),
    _experiment("fig_b_1", "Fig. B.1 (plotted only)", "Fig. B.1: TDM updates per env step I on ant_pos",
                _variant_grids("ant_pos", _IS, _NO_I, {})),
)}
