"""Chapter 5 (Temporal Difference Models) entry point: one (task, method, seed) run, or a named grid.

With no arguments it is the repository's main job (``make demo``): TDM on the 7-DoF reacher,
seed 0, the ``local`` budget (10,000 env steps) in the ``iclr2018`` configuration, the authors' plotted reacher
run of Fig. 5.2a (tau_max 15, reward scale 1, I = 25, batch 64, softplus critic, a 0.001 soft target step after every
update; README "Configurations"), with progress lines, into ``runs/tdm_iclr18/single/reacher7dof/tdm/seed0``
(config, metrics.csv, checkpoints, curve.png: final distance to the goal and return against env steps).

    python papers/tdm_iclr18/train.py                                       # the main job
    python papers/tdm_iclr18/train.py --task pusher2d --method model_based --seed 1
    python papers/tdm_iclr18/train.py --task reacher7dof --tdm.no-vectorized   # scalar ablation
    python papers/tdm_iclr18/train.py --budget paper --tdm.max-tau 25 --ddpg.updates-per-step 10
    python papers/tdm_iclr18/train.py --experiment fig_5_2 --budget local --workers 2
    python -m common.report fig_5_2 --out papers/tdm_iclr18/results         # tables and plots

Methods: ``tdm`` (Algorithm 4 on DDPG in the default configuration; ``tdm_iclr2018``, ``tdm_rlkit`` and
``tdm_thesis`` name each of hparams.CONFIGURATIONS), ``ddpg`` (dense
task reward, preset ch5), ``model_based`` (B.1.4), ``her`` and ``ddpg_sparse`` (sparse reward,
B.1.3). ``--tdm.*``, ``--ddpg.*`` (the DDPG base learner of tdm / her / ddpg_sparse, or the DDPG
baseline), ``--mb.*``, ``--her.*`` and ``--loop.*`` override single fields (a flag of a group the method
does not read is an error; ``--help`` after the method shows only its own groups); ``--resume`` continues a killed
run. The method may come first, as a subcommand (``train.py her --task pusher2d``). A run's defaults are
those of fig_5_2's cell of the method at the budget, so it reproduces the grid's row.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from common import methods, runs, sweep
from common.config import ConfigError, check_replay_capacity
from common.train import ChapterCLI, RunArgs, method_args, pre_parse, print_summary, run_single
from papers.tdm_iclr18.experiments import EXPERIMENTS, METHODS, RUN_TASKS, single_run_overrides

PROG = "python papers/tdm_iclr18/train.py"
BUDGETS = tuple(EXPERIMENTS["fig_5_2"].grids)  # a single run's settings are fig_5_2's cell (single_run_overrides)
GROUPS = ("tdm", "ddpg", "mb", "her", "loop")  # every config group of the chapter's methods (--tdm.*, ...)


@dataclass(frozen=True)
class Args(RunArgs):
    """Chapter 5 (TDM): one run of a method of experiments.METHODS; the config groups are the method's own."""

    task: str = "reacher7dof"
    """One of the five chapter-5 tasks: reacher7dof, pusher2d, cheetah_vel, ant_pos, ant_posvel (or pusher2d_point, our
    earlier point-hand pusher, not the authors' task)."""
    method: str = "tdm"
    """tdm, ddpg, model_based, her, ddpg_sparse, or a TDM ablation (tdm_scalar, tdm_tau<k>, tdm_I<k>)."""
    budget: str = "local"
    """smoke, local or paper: the loop (env steps, evaluation schedule) and the budget's TDM settings."""
    threads: int = 1
    """CPU threads of a single run's XLA and BLAS (sweep.thread_env, what each sweep worker gets; set before JAX starts
    its backend); 0 leaves the environment's XLA_FLAGS alone. The demo was measured with 1 (README), as the sweep runs
    its cells with 2 workers on 2 cores."""


def _defaults(argv: list[str]):
    """The method's flags (--task, --method and --budget pre-parsed): those of fig_5_2's cell of the method at the
    budget (the budget's loop; for tdm its I and Eq. 5.8 candidates, for model_based its smoke sizes)."""
    known = pre_parse(argv, Args)
    m = methods.lookup(METHODS, known.method, "chapter-5")
    if known.task not in RUN_TASKS:
        raise ConfigError(f"unknown chapter-5 task {known.task!r}; known: {list(RUN_TASKS)}")
    if known.budget not in BUDGETS:
        raise ConfigError(f"unknown budget {known.budget!r}; known: {list(BUDGETS)}")
    configs = m.resolve(known.task, methods.group_overrides(single_run_overrides(known.budget, known.method)))
    return m, method_args(Args, configs, method=known.method, task=known.task, budget=known.budget)


def _restore(saved: dict[str, str | None]) -> None:
    """Put back the thread variables ``--threads`` set (main may be called in a process that goes on)."""
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


def main(argv: list[str] | None = None) -> int:
    return ChapterCLI(PROG, __doc__, _defaults, GROUPS, EXPERIMENTS, "papers/tdm_iclr18/experiments.py").main(argv, _run)


def _run(m, args, groups: tuple[str, ...], argv: list[str]) -> int:
    """The chapter's checks, then one run of method ``m`` with the parsed ``args``, its curve and summary line."""
    if args.threads < 0:
        raise ConfigError(f"--threads {args.threads}: must be >= 0 (0 = leave XLA_FLAGS as set)")
    if "ddpg" in groups:  # (model_based: the replay holds its normalization rollouts, well above a batch)
        check_replay_capacity(args.loop.replay_capacity, args.ddpg.batch_size, "--ddpg.batch-size")
    saved = {k: os.environ.get(k) for k in sweep.thread_env(1)}
    if args.threads:
        os.environ.update(sweep.thread_env(args.threads))
    try:
        row, run_dir = run_single(m, args, groups, "tdm_iclr18", PROG, argv)
    finally:
        _restore(saved)
    plot_distance(run_dir / "metrics.csv", run_dir / "curve.png", f"{args.method} on {args.task}, seed {args.seed}")
    print_summary(row, run_dir, f"; final distance to the goal {row.get('eval_final_distance')} (Fig. 5.2's measure)")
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
