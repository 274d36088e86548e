"""Chapter 3 (NAF) entry point: one (task, method, seed) run, or a named experiment grid.

    python papers/naf_icml16/train.py --task reacher --method naf              # one run, local budget
    python papers/naf_icml16/train.py --task canada2d --method naf_p --budget paper --seed 3
    python papers/naf_icml16/train.py --task peg --method ddpg --ddpg.critic-lr 1e-4
    python papers/naf_icml16/train.py --task reacher_single --method imr-tvlg    # Algorithm 2, fitted TVLG
    python papers/naf_icml16/train.py --experiment table_3_2 --budget local --workers 2
    python -m common.report table_3_2 --out papers/naf_icml16/results      # tables and plots

Methods (``experiments.METHODS``, typed ``common.methods.Method``s; ``--method M`` or ``M`` first, as a subcommand):
``naf`` (Algorithm 1), ``naf_p`` (NAF with precision-term exploration, 3.1.1), ``ddpg`` (the
comparison, preset ``ch3``), the 3.3.1 sweep points (``naf-bn1-lr0.001-noise0.3``, ``ddpg-...``);
Algorithm 2 (3.2) as ``<label>-<model>``: labels ``naf_mb`` (NAF alone with the model-based
hyperparameters), ``ilqg_0.5``, ``imr``, ``imr_ilqg_0.5``, ``imr_ilqg_1``, models ``true``, ``tvlg``,
``nn``, each also with ``-bn0`` (batch norm off), and the grids' variants (``imr-tvlg-off20``,
``imr-tvlg-gmm``, the batch-norm readings ``-bneval`` / ``-bnhidden`` / ``-bntrain`` / ``-bnjoint`` /
``-bnrllab`` / ``-mix``); their settings are
``--mb.*`` and NAF's ``--naf.*`` with batch norm on (``--mb.imagination-off-episode N`` switches imagination off). Tasks: the ten Table 3.1
domains and 3.3.3's single-target variants ``reacher_single``, ``gripper_single``. A run writes its folder
``runs/naf_icml16/single/<task>/<method>/seed<k>`` (config, metrics.csv, checkpoints,
curve.png) and resumes with ``--resume``. The budget sets the loop (env steps, evaluation every
10 episodes); the method's groups (``--naf.*``, ``--ddpg.*``, ``--mb.*``, ``--loop.*``) override single fields,
and ``--help`` after the method shows only those (a flag of a group the method does not read, e.g. ``--ddpg.*``
for naf, is an error).
"""

from __future__ import annotations

from dataclasses import dataclass

from common import methods, runs
from common.config import ConfigError, check_replay_capacity, given_flags
from common.report import best_and_episodes_to_within
from common.train import ChapterCLI, RunArgs, method_args, plot_curve, pre_parse, print_summary, run_single
from papers.naf_icml16.experiments import ALGORITHM_1, EXPERIMENTS, MB_TASKS, METHODS, TASK_VARIANTS, loop_overrides

PROG = "python papers/naf_icml16/train.py"
GROUPS = ("naf", "ddpg", "mb", "loop")  # every config group of the chapter's methods (--naf.*, ...)


@dataclass(frozen=True)
class Args(RunArgs):
    """Chapter 3 (NAF): one run of a method of experiments.METHODS; the config groups are the method's own."""

    task: str = "reacher"
    """One of the ten Table 3.1 domains (python -m common.tasks list), or reacher_single / gripper_single (3.3.3)."""
    method: str = "naf"
    """naf, naf_p, ddpg, a 3.3.1 sweep point (naf-bn1-lr0.001-noise0.3), or an Algorithm 2 method (imr-tvlg, ...)."""
    budget: str = "local"
    """smoke, local or paper: sets the loop (env steps, evaluation schedule)."""


def _defaults(argv: list[str]):
    """The method's flags (--method, --task and --budget pre-parsed): its configs on the task with the budget's loop."""
    known = pre_parse(argv, Args)
    m = methods.lookup(METHODS, known.method, "chapter-3")
    if known.task not in MB_TASKS:
        raise ConfigError(f"unknown chapter-3 task {known.task!r}; known: {list(MB_TASKS)}")
    if known.task in TASK_VARIANTS and m.name in ALGORITHM_1:
        raise ConfigError(f"task {known.task!r} (3.3.3's single-target variant) is for the Algorithm 2 methods "
                          f"'<label>-<model>', e.g. naf_mb-true (NAF alone) or imr-tvlg; got {known.method!r}")
    configs = m.resolve(known.task, methods.group_overrides(loop_overrides(known.budget, known.task)))
    return m, method_args(Args, configs, method=known.method, task=known.task, budget=known.budget)


def main(argv: list[str] | None = None) -> int:
    return ChapterCLI(PROG, __doc__, _defaults, GROUPS, EXPERIMENTS, "papers/naf_icml16/experiments.py").main(argv, _run)


def _run(m, args, groups: tuple[str, ...], argv: list[str]) -> int:
    """The chapter's checks, then one run of method ``m`` with the parsed ``args``, its curve and summary line."""
    if "mb" in groups and "mb.model" in given_flags(argv):
        raise ConfigError(f"--mb.model does not apply to method {args.method!r}: an Algorithm 2 method names its "
                          "model (<label>-<model>, e.g. imr-tvlg)")
    agent = "ddpg" if "ddpg" in groups else "naf"
    check_replay_capacity(args.loop.replay_capacity, getattr(args, agent).batch_size, f"--{agent}.batch-size")
    row, run_dir = run_single(m, args, groups, "naf_icml16", PROG, argv)
    plot_curve(run_dir / "metrics.csv", run_dir / "curve.png", f"{args.method} on {args.task}, seed {args.seed}")
    metrics = runs.read_metrics(run_dir / "metrics.csv")
    best, episodes = best_and_episodes_to_within(metrics["episodes"], metrics["eval_return"])
    print_summary(row, run_dir, f"; best test reward {best:.4g}, reached within 5% after {episodes:.0f} episodes "
                                "(Table 3.2's measures)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
