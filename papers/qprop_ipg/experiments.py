"""Chapter 4 (IPG) experiments as named grids, and the run function of their cells.

- ``table_4_2``: IPG-nu=0.2, IPG-cv-nu=0.2, IPG-nu=1, Q-Prop and TRPO, each with beta = pi and
  beta != pi (uniform replay states, M = the batch size), on HalfCheetah, Ant, Walker2d, Humanoid:
  the maximum of the average test return in the first 10,000 episodes of 1,000 steps (Table 4.2).
- ``fig_4_1a``: nu = 0 with Q-Prop's control variate and beta states from the replay
  (rand05000, rand30000, last30000) against Q-Prop on HalfCheetah (Fig. 4.1a).
- ``fig_4_1b``: IPG-nu=1 with on-policy exploration, with OU noise, DDPG and Q-Prop on Ant (Fig. 4.1b).
- ``fig_4_2``: IPG-cv-nu=0.2 (beta = pi) vs Q-Prop and TRPO on Humanoid, batch 10,000 (Fig. 4.2).

A cell's method is a :data:`hparams.METHODS` name (or ``ddpg``, the shared DDPG with the chapter's
A.4.1 sizes, preset ``ch4``); its overrides are flat keys ``ipg.<field>`` (:class:`IPGConfig`),
``loop.<field>`` (:class:`BatchLoopConfig`; for ``ddpg`` the shared :class:`common.loop.LoopConfig`)
and ``agent.<field>`` (DDPG only).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from common.config import ConfigError, replace
from common.experiments import run_ddpg
from common.loop import LoopConfig
from common.sweep import Cell, Experiment, Grid, Metric
from papers.qprop_ipg import hparams
from papers.qprop_ipg.loop import BatchLoopConfig, run_ipg

TASKS = ("HalfCheetah-v5", "Ant-v5", "Walker2d-v5", "Humanoid-v5")
DDPG_PRESET = "ch4"  # common.ddpg: A.4.1's 100-50 tanh policy (tanh output) and 100-100 ReLU critic


def split(overrides: Mapping[str, Any]) -> dict[str, dict]:
    """``{"ipg": {...}, "loop": {...}, "agent": {...}}`` from flat cell overrides."""
    parts: dict[str, dict] = {"ipg": {}, "loop": {}, "agent": {}}
    for k, v in overrides.items():
        head, _, field = k.partition(".")
        if head not in parts or not field:
            raise ConfigError(f"override {k!r} must be 'ipg.<field>', 'loop.<field>' or 'agent.<field>'")
        parts[head][field] = tuple(v) if isinstance(v, list) else v
    return parts


def run_one(task: str, method: str, seed: int, parts: Mapping[str, dict], run_dir: str | Path, resume: bool,
            record: Mapping[str, Any], meta: dict | None = None) -> dict:
    """One run of ``method`` on ``task``: an IPG-family member, or the DDPG baseline."""
    if method == "ddpg":
        if parts["ipg"]:
            raise ConfigError(f"ipg.* overrides are the IPG family's; ddpg takes agent.* ({sorted(parts['ipg'])})")
        return run_ddpg(task, seed, DDPG_PRESET, parts["agent"], replace(LoopConfig(), parts["loop"]), run_dir,
                        resume, dict(record), meta)
    if parts["agent"]:
        raise ConfigError(f"agent.* overrides are DDPG's; method {method!r} takes ipg.* ({sorted(parts['agent'])})")
    cfg = hparams.ipg_config(task, method, **parts["ipg"])
    return run_ipg(task, cfg, replace(BatchLoopConfig(), parts["loop"]), run_dir, seed,
                   {**record, "method": method}, resume=resume, name=f"{task}/{method}/seed{seed}", meta=meta)


def run_cell(cell: Cell, budget: str, run_dir: Path, resume: bool) -> None:
    """The sweep's entry point for chapter-4 cells (``Experiment.run_fn``)."""
    run_one(cell.task, cell.method, cell.seed, split(cell.overrides_dict), run_dir, resume,
            {"paper": cell.paper, "experiment": cell.experiment, "budget": budget},
            meta={"command": f"python -m common.sweep {cell.experiment} --budget {budget}"})


# ----------------------------------------------------------------------------- budgets
# smoke: seconds (batch 1,000, 3 iterations). local: what 2 CPU cores fit in about an hour for a
# 12-run grid: 500 "episodes" (500,000 env steps, 100 policy iterations of 5,000) per run, 5% of
# Table 4.2's 10,000; test returns every 5 iterations on 3 deterministic episodes. paper: 10,000
# episodes (Table 4.2, Fig. 4.2).
SMOKE = {"ipg.batch_size": 1000, "loop.total_steps": 3000, "loop.eval_every": 1, "loop.eval_episodes": 1,
         "loop.checkpoint_every": 2, "loop.progress_every_s": 0.0}
LOCAL = {"loop.total_steps": 500_000}
PAPER = {"loop.total_steps": 10_000_000}
# DDPG (fig_4_1b) runs the shared off-policy loop, whose keys differ; its budgets in env steps.
def _ddpg_loop(budget: dict) -> dict:
    """The budget's env steps, tests every 25,000 steps (the IPG runs' 5 iterations of 5,000) on 3 episodes."""
    return {"ddpg": {**budget, "loop.eval_every": 25_000, "loop.eval_episodes": 3, "loop.checkpoint_every": 100_000}}

TABLE_4_2_METHODS = tuple(m for m in hparams.METHODS if m.endswith(("-pi", "-rand"))
                          and m.rsplit("-", 1)[0] in hparams.TABLE_4_2_ROWS)  # the thesis's rows only
# issue 18: every Table 4.2 row on HalfCheetah (the thesis's IPG-cv-nu=0.2 with beta = pi is the one row
# where its nu = 0.2 beats Q-Prop there), plus Q-Prop with standard eta (unbiased) beside the conservative preset
LOCAL_TABLE_METHODS = ("trpo-pi", "qprop-pi", "qprop_standard-pi", "ipg_nu0.2-pi", "ipg_nu0.2-rand",
                       "ipg_cv_nu0.2-pi", "ipg_cv_nu0.2-rand", "ipg_nu1-pi", "ipg_nu1-rand")
FIG_4_1A_METHODS = ("qprop-pi", "ipg_beta_rand05000", "ipg_beta_rand30000", "ipg_beta_last30000")
FIG_4_1B_METHODS = ("ipg_nu1-pi", "ipg_nu1-ou", "ddpg", "qprop-pi")
FIG_4_2_METHODS = ("ipg_cv_nu0.2-pi", "qprop-pi", "trpo-pi")
SEEDS = (0, 1, 2)  # 4.4: "results presented for the average over three seeds" (the paper budget)
LOCAL_SEEDS = (0, 1, 2, 3, 4)  # issue 15: local verdicts need intervals over at least 5 seeds


def _grids(tasks: tuple[str, ...], methods: tuple[str, ...], local_tasks: tuple[str, ...],
           local_methods: tuple[str, ...], ddpg: bool = False) -> dict[str, Grid]:
    def grid(ts, ms, seeds, ov, ddpg_ov):
        mo = ddpg_ov if ddpg and "ddpg" in ms else {}
        return Grid(ts, ms, seeds, overrides=ov, method_overrides=mo)
    smoke_ddpg = {"ddpg": {"loop.total_steps": 1500, "loop.learning_starts": 500, "loop.eval_every": 500,
                           "loop.eval_episodes": 1, "loop.checkpoint_every": 500, "loop.progress_every_s": 0.0}}
    smoke_m = tuple(m for m in local_methods if m != "ddpg")[:2]
    return {"smoke": grid(local_tasks, smoke_m, (0,), SMOKE, smoke_ddpg),
            "local": grid(local_tasks, local_methods, LOCAL_SEEDS, LOCAL, _ddpg_loop(LOCAL)),
            "paper": grid(tasks, methods, SEEDS, PAPER, _ddpg_loop(PAPER))}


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



_RUN = "papers.qprop_ipg.experiments:run_cell"
EXPERIMENTS = {
    "table_4_2": Experiment(
        name="table_4_2", paper="qprop_ipg", run_fn=_RUN,
        grids=_grids(TASKS, TABLE_4_2_METHODS, ("HalfCheetah-v5",), LOCAL_TABLE_METHODS),
        metric=_metric("Table 4.2"), paper_numbers=TABLE_4_2,
        description="Table 4.2: IPG family (nu, beta, CV) vs Q-Prop and TRPO, max average test return"),
    "fig_4_1a": Experiment(
        name="fig_4_1a", paper="qprop_ipg", run_fn=_RUN,
        grids=_grids(("HalfCheetah-v5",), FIG_4_1A_METHODS, ("HalfCheetah-v5",), FIG_4_1A_METHODS),
        metric=_metric("Fig. 4.1a (plotted only)"),
        description="Fig. 4.1a: IPG nu=0 + CV with replay beta states vs Q-Prop on HalfCheetah"),
    "fig_4_1b": Experiment(
        name="fig_4_1b", paper="qprop_ipg", run_fn=_RUN,
        grids=_grids(("Ant-v5",), FIG_4_1B_METHODS, ("Ant-v5",), FIG_4_1B_METHODS, ddpg=True),
        metric=_metric("Fig. 4.1b (plotted only)"),
        description="Fig. 4.1b: IPG nu=1 with on-policy vs OU exploration, DDPG and Q-Prop on Ant"),
    "fig_4_2": Experiment(
        name="fig_4_2", paper="qprop_ipg", run_fn=_RUN,
        grids=_grids(("Humanoid-v5",), FIG_4_2_METHODS, ("Humanoid-v5",), FIG_4_2_METHODS),
        metric=_metric("Fig. 4.2 (plotted only)"),
        description="Fig. 4.2: IPG-cv-nu=0.2 (beta = pi) vs Q-Prop and TRPO on Humanoid, batch 10,000"),
}
