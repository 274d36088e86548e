"""Chapter 4 (IPG) experiments as named grids, and the run function of their cells.

- ``table_4_2``: IPG-nu=0.2, IPG-cv-nu=0.2, IPG-nu=1, Q-Prop and TRPO, each with beta = pi and
  beta != pi (uniform replay states, M = the batch size), on HalfCheetah, Ant, Walker2d, Humanoid:
  the maximum of the average test return in the first 10,000 episodes of 1,000 steps (Table 4.2).
- ``fig_4_1a``: nu = 0 with Q-Prop's control variate and beta states from the replay
  (rand05000, rand30000, last30000) against Q-Prop on HalfCheetah (Fig. 4.1a).
- ``fig_4_1b``: IPG-nu=1 with on-policy exploration, with OU noise, DDPG and Q-Prop on Ant (Fig. 4.1b).
- ``fig_4_2``: IPG-cv-nu=0.2 (beta = pi) vs Q-Prop and TRPO on Humanoid, batch 10,000 (Fig. 4.2).

A cell's method is a typed :class:`common.methods.Method` of :data:`METHODS`: an IPG-family point of
:data:`hparams.METHODS`, or ``ddpg`` (the shared DDPG with the chapter's A.4.1 sizes, preset ``ch4``);
its overrides are the CLI's flags as flat keys ``ipg.<field>`` (:class:`IPGConfig`), ``loop.<field>``
(:class:`BatchLoopConfig`; for ``ddpg`` the shared :class:`common.loop.LoopConfig`) and ``ddpg.<field>``.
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
from common.loop import LoopConfig
from common.methods import Method
from common.sweep import Cell, Experiment, Grid, Metric
from papers.qprop_ipg import hparams
from papers.qprop_ipg.loop import BatchLoopConfig, run_ipg

TASKS = ("HalfCheetah-v5", "Ant-v5", "Walker2d-v5", "Humanoid-v5")
DDPG_PRESET = "ch4"  # common.ddpg: A.4.1's 100-50 tanh policy (tanh output) and 100-100 ReLU critic


def _run_ipg(task: str, seed: int, configs: Mapping[str, Any], run_dir: str | Path, resume: bool,
             record: Mapping[str, Any], meta: dict | None = None, *, method: str) -> dict:
    """One run of an IPG-family member (``configs``: ``ipg`` the estimator and learner, ``loop`` the batch loop)."""
    return run_ipg(task, configs["ipg"], configs["loop"], run_dir, seed, {**record, "method": method}, resume=resume,
                   name=f"{task}/{method}/seed{seed}", meta=meta)


def _run_ddpg(task: str, seed: int, configs: Mapping[str, Any], run_dir: str | Path, resume: bool,
              record: Mapping[str, Any], meta: dict | None = None) -> dict:
    """The DDPG baseline of Fig. 4.1b (the shared off-policy loop; ``configs``: ``ddpg``, ``loop``)."""
    return run_ddpg_cfg(task, seed, DDPG_PRESET, configs["ddpg"], configs["loop"], run_dir, resume, dict(record), meta)


def _ipg_presets(task: str, *, method: str) -> dict:
    return {"ipg": hparams.ipg_config(task, method), "loop": BatchLoopConfig()}


def _ddpg_presets(task: str) -> dict:
    return {"ddpg": ddpg_config(DDPG_PRESET), "loop": LoopConfig()}


METHODS: dict[str, Method] = {
    **{m: Method(m, functools.partial(_run_ipg, method=m), functools.partial(_ipg_presets, method=m),
                 "IPG family: " + ", ".join(f"{k} {v}" for k, v in hparams.METHODS[m].items())) for m in hparams.METHODS},
    "ddpg": Method("ddpg", _run_ddpg, _ddpg_presets, "DDPG (Fig. 4.1b; A.4.1's sizes, preset ch4)"),
}
"""The chapter's methods (typed ``common.methods.Method``): every IPG-family point of :data:`hparams.METHODS`
(groups ``ipg``, ``loop``) and the DDPG baseline (groups ``ddpg``, ``loop``)."""


def run_cell(cell: Cell, budget: str, run_dir: Path, resume: bool) -> None:
    """The sweep's entry point for chapter-4 cells (``Experiment.run_fn``)."""
    methods.run_cell(METHODS, cell, budget, run_dir, resume)


# ----------------------------------------------------------------------------- budgets
# smoke: seconds (batch 1,000, 3 iterations). local: what 2 CPU cores fit in about an hour for a
# 12-run grid: 500 "episodes" (500,000 env steps, 100 policy iterations of 5,000) per run, 5% of
# Table 4.2's 10,000; test returns every 5 iterations on 3 deterministic episodes. paper: 10,000
# episodes (Table 4.2, Fig. 4.2).
SMOKE = {"ipg.batch_size": 1000, "loop.total_steps": 3000, "loop.eval_every_iterations": 1, "loop.eval_episodes": 1,
         "loop.checkpoint_every_iterations": 2, "loop.progress_every_s": 0.0}
LOCAL = {"loop.total_steps": 500_000}
PAPER = {"loop.total_steps": 10_000_000}
# DDPG (fig_4_1b) runs the shared off-policy loop, whose keys differ; its budgets in env steps.
def _ddpg_loop(budget: dict) -> dict:
    """The budget's env steps, tests every 25,000 steps (the IPG runs' 5 iterations of 5,000) on 3 episodes
    unless ``budget`` sets its own schedule."""
    return {"ddpg": {"loop.eval_every": 25_000, "loop.eval_episodes": 3, "loop.checkpoint_every": 100_000, **budget}}


# The shared off-policy loop runs DDPG at ~190 env steps/s on the 2-core VM (make bench), about 45 min
# per 500,000-step run, so at the local budget Fig. 4.1b's DDPG cells run the first 100,000 env steps only (a cut
# stated beside its curve in RESULTS.md; measured on Ant, 2.5-7 min a run, so 500,000 would take 13-35 min). The
# paper budget runs all 10M.
LOCAL_DDPG = {"loop.total_steps": 100_000, "loop.eval_every": 10_000, "loop.checkpoint_every": 25_000}
_SMOKE_DDPG = {"ddpg": {"loop.total_steps": 1500, "loop.learning_starts": 500, "loop.eval_every": 500,
                        "loop.eval_episodes": 1, "loop.checkpoint_every": 500, "loop.progress_every_s": 0.0}}
BUDGETS = {"smoke": SMOKE, "local": LOCAL, "paper": PAPER}
_DDPG_BUDGETS = {"local": LOCAL_DDPG, "paper": PAPER}


def single_run_overrides(budget: str, method: str) -> dict:
    """The flat overrides of a single run of ``method`` at ``budget`` (those of the method's grid cells)."""
    if budget not in BUDGETS:
        raise ConfigError(f"unknown budget {budget!r}; known: {list(BUDGETS)}")
    if method == "ddpg":
        return {**_SMOKE_DDPG["ddpg"]} if budget == "smoke" else _ddpg_loop(_DDPG_BUDGETS[budget])["ddpg"]
    return dict(BUDGETS[budget])

TABLE_4_2_METHODS = tuple(m for m in hparams.METHODS if m.endswith(("-pi", "-rand"))
                          and m.rsplit("-", 1)[0] in hparams.TABLE_4_2_ROWS)  # the thesis's rows only
# Every Table 4.2 row on HalfCheetah (the thesis's IPG-cv-nu=0.2 with beta = pi is the one row
# where its nu = 0.2 beats Q-Prop there), plus Q-Prop with standard eta (unbiased) beside the conservative preset
LOCAL_TABLE_METHODS = ("trpo-pi", "qprop-pi", "qprop_standard-pi", "ipg_nu0.2-pi", "ipg_nu0.2-rand",
                       "ipg_cv_nu0.2-pi", "ipg_cv_nu0.2-rand", "ipg_nu1-pi", "ipg_nu1-rand")
# Ant (Table 4.2's second column) for the thesis's best rows there, TRPO, Q-Prop and IPG-nu=0.2 (beta = pi);
# Q-Prop's Ant cells are the same runs as fig_4_1b's (same config and budget)
LOCAL_ANT_METHODS = ("trpo-pi", "qprop-pi", "ipg_nu0.2-pi")
FIG_4_1A_METHODS = ("qprop-pi", "ipg_beta_rand05000", "ipg_beta_rand30000", "ipg_beta_last30000")
FIG_4_1B_METHODS = ("ipg_nu1-pi", "ipg_nu1-ou", "ddpg", "qprop-pi")
FIG_4_2_METHODS = ("ipg_cv_nu0.2-pi", "qprop-pi", "trpo-pi")
SEEDS = (0, 1, 2)  # 4.4: "results presented for the average over three seeds" (the paper budget)
LOCAL_SEEDS = (0, 1, 2, 3, 4)  # local verdicts need intervals over at least 5 seeds


def _grids(tasks: tuple[str, ...], methods: tuple[str, ...], local_tasks: tuple[str, ...],
           local_methods: tuple[str, ...], ddpg: bool = False,
           local_only: Mapping[str, tuple[str, ...]] | None = None) -> dict[str, Grid]:
    """smoke / local / paper grids; ``local_only``: task -> the only local methods run on it (the rest excluded)."""
    def grid(ts, ms, seeds, ov, ddpg_ov, exclude=()):
        mo = ddpg_ov if ddpg and "ddpg" in ms else {}
        return Grid(ts, ms, seeds, overrides=ov, method_overrides=mo, exclude=exclude)
    smoke_m = tuple(m for m in local_methods if m != "ddpg")[:2]
    skip = tuple((t, m) for t, keep in (local_only or {}).items() for m in local_methods if m not in keep)
    return {"smoke": grid(local_tasks[:1], smoke_m, (0,), SMOKE, _SMOKE_DDPG),
            "local": grid(local_tasks, local_methods, LOCAL_SEEDS, LOCAL, _ddpg_loop(_DDPG_BUDGETS["local"]), skip),
            "paper": grid(tasks, methods, SEEDS, PAPER, _ddpg_loop(_DDPG_BUDGETS["paper"]))}


# Table 4.2 (thesis), "maximum of average test rewards in the first 10000 episodes"; -v1 tasks.
_T42 = {"ipg_nu0.2": (3356, 3458, 4237, 4415, 3047, 1932, 1231, 920),
        "ipg_cv_nu0.2": (4216, 4023, 3943, 3421, 1896, 1411, 1651, 1613),
        "ipg_nu1": (2962, 4767, 3469, 3780, 2704, 805, 1571, 1530),
        "qprop": (4178, 4182, 3374, 3479, 2832, 1692, 1423, 1519),
        "trpo": (2889, None, 1520, None, 1487, None, 615, None)}
TABLE_4_2 = {(task, f"{row}-{beta}"): {"max_average_return": float(v[2 * i + j])}
             for row, v in _T42.items() for i, task in enumerate(TASKS) for j, beta in enumerate(("pi", "rand"))
             if v[2 * i + j] is not None}

def _metric(source: str) -> Metric:
    """Table 4.2's metric: the max of the seed-averaged test return within 10,000 episodes of 1,000 steps
    (counted in env steps, which the DDPG cells of the shared loop log too)."""
    return Metric("max_average_return", column="eval_return", budget=10_000_000, budget_column="env_steps",
                  source=source)



def _experiment(name: str, source: str, description: str, *grid_args, **kw) -> Experiment:
    """A chapter-4 experiment: its cells run :func:`run_cell` on :data:`METHODS`, scored by :func:`_metric`."""
    return Experiment(name=name, paper="qprop_ipg", run_fn="papers.qprop_ipg.experiments:run_cell", methods=METHODS,
                      grids=_grids(*grid_args, ddpg=kw.pop("ddpg", False), local_only=kw.pop("local_only", None)),
                      metric=_metric(source), description=description, **kw)


_HC, _ANT, _HUMANOID = ("HalfCheetah-v5",), ("Ant-v5",), ("Humanoid-v5",)
EXPERIMENTS = {e.name: e for e in (
    _experiment("table_4_2", "Table 4.2", "Table 4.2: IPG family (nu, beta, CV) vs Q-Prop and TRPO, max average test "
                "return", TASKS, TABLE_4_2_METHODS, (*_HC, *_ANT), LOCAL_TABLE_METHODS, paper_numbers=TABLE_4_2,
                local_only={"Ant-v5": LOCAL_ANT_METHODS}),
    _experiment("fig_4_1a", "Fig. 4.1a (plotted only)", "Fig. 4.1a: IPG nu=0 + CV with replay beta states vs Q-Prop on "
                "HalfCheetah", _HC, FIG_4_1A_METHODS, _HC, FIG_4_1A_METHODS),
    _experiment("fig_4_1b", "Fig. 4.1b (plotted only)", "Fig. 4.1b: IPG nu=1 with on-policy vs OU exploration, DDPG and "
                "Q-Prop on Ant", _ANT, FIG_4_1B_METHODS, _ANT, FIG_4_1B_METHODS, ddpg=True),
    _experiment("fig_4_2", "Fig. 4.2 (plotted only)", "Fig. 4.2: IPG-cv-nu=0.2 (beta = pi) vs Q-Prop and TRPO on "
                "Humanoid, batch 10,000", _HUMANOID, FIG_4_2_METHODS, _HUMANOID, FIG_4_2_METHODS),
)}
