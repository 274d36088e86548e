"""Chapter 4 (IPG, Q-Prop, TRPO) entry point: one (task, method, seed) run, or a named grid.

With no arguments: Q-Prop (beta = pi, conservative) on HalfCheetah-v5, seed 0, the ``local``
budget (500 "episodes" of 1,000 steps = 100 policy iterations of 5,000), with progress lines, into
``runs/qprop_ipg/single/HalfCheetah-v5/qprop-pi/seed0`` (config, metrics.csv, checkpoints, curve.png).

    python papers/qprop_ipg/train.py                                        # Q-Prop on HalfCheetah
    python papers/qprop_ipg/train.py --method ipg_nu0.2-rand --seed 1      # a Table 4.2 row, beta != pi
    python papers/qprop_ipg/train.py --method trpo-pi --ipg.step-size 0.05  # any IPGConfig field
    python papers/qprop_ipg/train.py --method qprop-pi --ipg.eta standard   # Q-Prop's variants
    python papers/qprop_ipg/train.py --task Humanoid-v5 --method ipg_cv_nu0.2-pi --budget paper
    python papers/qprop_ipg/train.py --experiment table_4_2 --budget local --workers 2
    python -m common.report table_4_2 --out papers/qprop_ipg/results         # tables and plots

Methods (hparams.METHODS): ``<row>-pi`` / ``<row>-rand`` for the rows trpo, qprop, ipg_nu0.2,
ipg_cv_nu0.2 and ipg_nu1 of Table 4.2 (``-rand``: beta states uniform from the replay, M = the
batch size), Fig. 4.1a's ipg_beta_rand05000 / rand30000 / last30000 and Fig. 4.1b's ipg_nu1-ou;
qprop_standard-pi / -rand: Q-Prop with eta = 1 (not a thesis row; qprop_standard-pi is in table_4_2's local grid; README.md);
``ddpg``: Fig. 4.1b's DDPG baseline. The method may come first, as a subcommand (``train.py ipg_nu1-pi --seed 1``).
The method's groups (``--ipg.*`` and ``--loop.*``; DDPG's ``--ddpg.*`` and ``--loop.*``) override single fields, and
``--help`` after the method shows only those; ``--resume`` continues a killed run.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass

from common import methods, tasks
from common.config import ConfigError, check_replay_capacity, given_flags
from common.train import ChapterCLI, RunArgs, method_args, plot_curve, pre_parse, print_summary, run_single
from papers.qprop_ipg.experiments import EXPERIMENTS, METHODS, TASKS, single_run_overrides
from papers.qprop_ipg.hparams import IPGConfig
from papers.qprop_ipg.loop import BatchLoopConfig

PROG = "python papers/qprop_ipg/train.py"
GROUPS = ("ipg", "ddpg", "loop")  # every config group of the chapter's methods
# IPGConfig fields only the off-policy critic Q_w reads (ipg.fit_critic, loop.run_ipg); a method without one
# (IPGConfig.uses_critic False: TRPO) would drop them.
CRITIC_FIELDS = ("critic_hidden", "critic_lr", "critic_batch", "critic_tau", "replay_capacity", "critic_updates_ratio",
                 "critic_min_pool", "cv_before_fit")


@dataclass(frozen=True)
class Args(RunArgs):
    """Chapter 4 (IPG, Q-Prop, TRPO): one run of a method of experiments.METHODS; the config groups are its own."""

    task: str = "HalfCheetah-v5"
    """A chapter-4 task: HalfCheetah-v5, Ant-v5, Walker2d-v5, Humanoid-v5 (Table 4.2; others of common.tasks work too)."""
    method: str = "qprop-pi"
    """An IPG-family member of hparams.METHODS (e.g. trpo-pi, qprop-pi, ipg_nu0.2-rand, ipg_cv_nu0.2-pi, ipg_nu1-pi),
    or ddpg (Fig. 4.1b's baseline)."""
    budget: str = "local"
    """smoke, local or paper: total env steps and the evaluation schedule."""


def _defaults(argv: list[str]):
    """The method's flags (--method, --task and --budget pre-parsed): its configs on the task with the budget's."""
    known = pre_parse(argv, Args)
    m = methods.lookup(METHODS, known.method, "chapter-4")
    tasks.spec(known.task)  # an unknown task lists the known ones
    configs = m.resolve(known.task, methods.group_overrides(single_run_overrides(known.budget, known.method)))
    return m, method_args(Args, configs, method=known.method, task=known.task, budget=known.budget)


def check_critic_flags(argv: list[str], method: str, cfg: IPGConfig) -> None:
    """Refuse a --ipg.<critic field> flag (:data:`CRITIC_FIELDS`) when ``cfg`` fits no critic."""
    if cfg.uses_critic:
        return
    critic = {f"ipg.{p}{f.replace('_', '-')}" for f in CRITIC_FIELDS for p in ("", "no-")}
    for name in given_flags(argv):
        if name in critic:
            raise ConfigError(f"--{name} does not apply to method {method!r}: it fits no critic Q_w (nu = {cfg.nu}, "
                              f"cv = {cfg.cv!r}); the critic's settings need nu > 0 or a control variate")


def total_steps_note(loop: BatchLoopConfig, cfg: IPGConfig) -> str | None:
    """The line that says how run_ipg rounds ``loop.total_steps``: it runs policy iterations, each on a batch of at
    least ``batch_size`` steps (whole episodes: more where an episode ends past it), until the total is reached, so a
    total that is no whole number of batches is rounded up; None when it is."""
    if loop.total_steps % cfg.batch_size == 0:
        return None
    rounded = -(-loop.total_steps // cfg.batch_size) * cfg.batch_size
    return (f"--loop.total-steps {loop.total_steps} rounded up to {rounded}, a whole number of policy-iteration "
            f"batches of {cfg.batch_size} steps")


def main(argv: list[str] | None = None) -> int:
    return ChapterCLI(PROG, __doc__, _defaults, GROUPS, EXPERIMENTS, "papers/qprop_ipg/experiments.py").main(argv, _run)


def _run(m, args, groups: tuple[str, ...], argv: list[str]) -> int:
    """The chapter's checks, then one run of method ``m`` with the parsed ``args``, its curve and summary line."""
    if "ipg" in groups:
        check_critic_flags(argv, args.method, args.ipg)
        if note := total_steps_note(args.loop, args.ipg):
            print(f"note: {note}", file=sys.stderr)
    else:
        check_replay_capacity(args.loop.replay_capacity, args.ddpg.batch_size, "--ddpg.batch-size")
    if args.task not in TASKS:
        print(f"note: {args.task} is not a Table 4.2 task ({', '.join(TASKS)}); the configs' defaults apply "
              "where A.4.1 gives no per-domain value", file=sys.stderr)
    row, run_dir = run_single(m, args, groups, "qprop_ipg", PROG, argv)
    plot_curve(run_dir / "metrics.csv", run_dir / "curve.png", f"{args.method} on {args.task}, seed {args.seed}")
    print_summary(row, run_dir, f" ({row.get('iterations')} policy iterations)" if "ipg" in groups else "")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
