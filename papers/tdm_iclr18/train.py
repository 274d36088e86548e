"""Chapter 5 (Temporal Difference Models) entry point: one (task, method, seed) run, or a named grid.

With no arguments it is the repository's main job (``make demo``): TDM on the 7-DoF reacher,
seed 0, the ``local`` budget (the authors' reacher run: 10,000 env steps at I = 25, Eq. 5.9; README
"Departures"), with progress lines, into ``runs/tdm_iclr18/single/reacher7dof/tdm/seed0`` (config, metrics.csv, checkpoints,
curve.png: final distance to the goal and return against env steps).

    python papers/tdm_iclr18/train.py                                       # the main job
    python papers/tdm_iclr18/train.py --task pusher2d --method model_based --seed 1
    python papers/tdm_iclr18/train.py --task reacher7dof --tdm.no-vectorized   # scalar ablation
    python papers/tdm_iclr18/train.py --budget paper --tdm.max-tau 25 --ddpg.updates-per-step 10
    python papers/tdm_iclr18/train.py --experiment fig_5_2 --budget local --workers 2
    python -m common.report fig_5_2 --out papers/tdm_iclr18/results         # tables and plots

Methods: ``tdm`` (Algorithm 4 on DDPG; per-task presets in hparams.TASK_PRESETS), ``ddpg`` (dense
task reward, preset ch5), ``model_based`` (B.1.4), ``her`` and ``ddpg_sparse`` (sparse reward,
B.1.3). ``--tdm.*``, ``--ddpg.*`` (the DDPG base learner of tdm / her / ddpg_sparse, or the DDPG
baseline), ``--mb.*``, ``--her.*`` and ``--loop.*`` override single fields (a flag of a group the method
does not read is an error: :data:`USED_GROUPS`); ``--resume`` continues a killed run. A run's defaults are
those of fig_5_2's cell of the method at the budget, so it reproduces the grid's row.
"""

from __future__ import annotations

import dataclasses
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import tyro

from common import runs, sweep
from common.config import ConfigError, check_flag_groups, check_replay_capacity, check_seed, replace
from common.ddpg import DDPGConfig, ddpg_config
from common.loop import LoopConfig
from common.train import RunArgs, guarded, pre_parse, run_experiment
from papers.tdm_iclr18 import hparams
from papers.tdm_iclr18.experiments import ALGOS, EXPERIMENTS, TASKS, run_one, single_run_overrides, split
from papers.tdm_iclr18.her import HERConfig, her_configs
from papers.tdm_iclr18.hparams import TDMConfig
from papers.tdm_iclr18.mb import MBConfig, mb_config

PROG = "python papers/tdm_iclr18/train.py"
SINGLE_RUN_EXPERIMENT = "single"
BUDGETS = tuple(EXPERIMENTS["fig_5_2"].grids)  # a single run's settings are fig_5_2's cell (single_run_overrides)
GROUPS = ("tdm", "ddpg", "mb", "her", "loop")  # the config groups of Args (--tdm.*, ...)
# The groups each method's run reads (experiments.run_one; --ddpg.* is its parts["agent"]); the others' flags are refused.
USED_GROUPS = {"tdm": ("tdm", "ddpg", "loop"), "ddpg": ("ddpg", "loop"), "model_based": ("mb", "loop"),
               "her": ("her", "ddpg", "loop"), "ddpg_sparse": ("her", "ddpg", "loop")}


@dataclass(frozen=True)
class Args(RunArgs):
    task: str = "reacher7dof"
    """One of the five chapter-5 tasks: reacher7dof, pusher2d, cheetah_vel, ant_pos, ant_posvel."""
    method: str = "tdm"
    """tdm, ddpg, model_based, her or ddpg_sparse."""
    budget: str = "local"
    """smoke, local or paper: the loop (env steps, evaluation schedule) and the budget's TDM settings."""
    threads: int = 1
    """CPU threads of a single run's XLA and BLAS (sweep.thread_env, what each sweep worker gets; set before JAX starts
    its backend); 0 leaves the environment's XLA_FLAGS alone. The demo was measured with 1 (README), as the sweep runs
    its cells with 2 workers on 2 cores."""
    tdm: TDMConfig = TDMConfig()
    ddpg: DDPGConfig = DDPGConfig()
    mb: MBConfig = MBConfig()
    her: HERConfig = HERConfig()
    loop: LoopConfig = LoopConfig()


def _defaults(argv: list[str]) -> Args:
    """Defaults that depend on --task, --method and --budget (pre-parsed): those of fig_5_2's cell of the method at the
    budget (the budget's loop; for tdm its I and Eq. 5.8 candidates, for model_based its smoke sizes)."""
    known = pre_parse(argv, Args)
    if known.method not in ALGOS:
        raise ConfigError(f"unknown method {known.method!r}; known: {list(ALGOS)}")
    if known.task not in TASKS:
        raise ConfigError(f"unknown chapter-5 task {known.task!r}; known: {list(TASKS)}")
    if known.budget not in BUDGETS:
        raise ConfigError(f"unknown budget {known.budget!r}; known: {list(BUDGETS)}")
    _, parts = split(single_run_overrides(known.budget, known.method))
    tdm, her = TDMConfig(), HERConfig()
    if known.method == "tdm":
        tdm, ddpg = hparams.tdm_configs(known.task, parts["tdm"], parts["agent"])
    elif known.method in ("her", "ddpg_sparse"):
        her, ddpg = her_configs(known.method, parts["her"], parts["agent"])
    else:
        ddpg = ddpg_config(hparams.DDPG_PRESET, **parts["agent"])
    return Args(task=known.task, method=known.method, budget=known.budget, tdm=tdm, ddpg=ddpg,
                mb=mb_config(**parts["mb"]), her=her, loop=replace(LoopConfig(), parts["loop"]))


def _restore(saved: dict[str, str | None]) -> None:
    """Put back the thread variables ``--threads`` set (main may be called in a process that goes on)."""
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


def _fields(cfg) -> dict:
    return {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    return guarded(lambda: _main(argv))


def _main(argv: list[str]) -> int:
    args = tyro.cli(Args, default=_defaults(argv), args=argv, prog=PROG, description=__doc__)
    if args.experiment:
        return run_experiment(args.experiment, argv, EXPERIMENTS, "papers/tdm_iclr18/experiments.py", args.budget, args.workers,
                              args.runs_root)
    check_flag_groups(argv, USED_GROUPS[args.method], GROUPS, args.method)
    check_seed(args.seed)
    if args.threads < 0:
        raise ConfigError(f"--threads {args.threads}: must be >= 0 (0 = leave XLA_FLAGS as set)")
    if args.method != "model_based":  # (mb.run_mb: the replay holds its normalization rollouts, well above a batch)
        check_replay_capacity(args.loop.replay_capacity, args.ddpg.batch_size, "--ddpg.batch-size")
    run_dir = runs.run_dir(args.runs_root, "tdm_iclr18", SINGLE_RUN_EXPERIMENT, args.task, args.method, args.seed)
    parts = {"tdm": _fields(args.tdm), "agent": _fields(args.ddpg), "mb": _fields(args.mb),
             "her": _fields(args.her)}
    saved = {k: os.environ.get(k) for k in sweep.thread_env(1)}
    if args.threads:
        os.environ.update(sweep.thread_env(args.threads))
    try:
        row = run_one(args.task, args.seed, args.method, parts, args.loop, run_dir, args.resume,
                      {"paper": "tdm_iclr18", "experiment": SINGLE_RUN_EXPERIMENT, "budget": args.budget},
                      meta={"command": f"{PROG} " + " ".join(argv)})
    finally:
        _restore(saved)
    plot_distance(run_dir / "metrics.csv", run_dir / "curve.png", f"{args.method} on {args.task}, seed {args.seed}")
    print(f"final distance to the goal {row.get('eval_final_distance')} (eval return {row.get('eval_return')}) "
          f"after {row.get('env_steps')} env steps; metrics: {run_dir / 'metrics.csv'}, curve: {run_dir / 'curve.png'}")
    return 0


def plot_distance(metrics_csv: Path, png: Path, title: str) -> None:
    """Final distance to the goal (Fig. 5.2's y axis) and eval return against env steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    m = runs.read_metrics(metrics_csv)
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    a1.plot(m["env_steps"], m["eval_final_distance"], marker="o")
    a1.set_xlabel("env steps")
    a1.set_ylabel("final distance to the goal (test episodes)")
    a2.plot(m["env_steps"], m["eval_return"], label="eval (deterministic)")
    a2.plot(m["env_steps"], m["train_return"], label="train (with noise)", alpha=0.7)
    a2.set_xlabel("env steps")
    a2.set_ylabel("episode return (task reward)")
    a2.legend()
    fig.suptitle(title)
    fig.tight_layout()
    runs.save_png(fig, png)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
