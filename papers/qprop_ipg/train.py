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
qprop_standard-pi / -rand: Q-Prop with eta = 1 (not a thesis row; qprop_standard-pi is in table_4_2's local grid; README.md).
``--ipg.*`` and ``--loop.*`` override single fields; ``--resume`` continues a killed run.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass

import tyro

from common import runs, tasks
from common.config import ConfigError, check_seed, given_flags, replace, to_dict
from common.train import RunArgs, guarded, plot_curve, pre_parse, run_experiment
from papers.qprop_ipg import hparams
from papers.qprop_ipg.experiments import EXPERIMENTS, LOCAL, PAPER, SMOKE, TASKS, run_one, split
from papers.qprop_ipg.hparams import IPGConfig
from papers.qprop_ipg.loop import BatchLoopConfig

PROG = "python papers/qprop_ipg/train.py"
SINGLE_RUN_EXPERIMENT = "single"
BUDGETS = {"smoke": SMOKE, "local": LOCAL, "paper": PAPER}
# IPGConfig fields only the off-policy critic Q_w reads (ipg.fit_critic, loop.run_ipg); a method without one
# (IPGConfig.uses_critic False: TRPO) would drop them.
CRITIC_FIELDS = ("critic_hidden", "critic_lr", "critic_batch", "critic_tau", "replay_capacity", "critic_updates_ratio",
                 "critic_min_pool", "cv_before_fit")


@dataclass(frozen=True)
class Args(RunArgs):
    task: str = "HalfCheetah-v5"
    """A chapter-4 task: HalfCheetah-v5, Ant-v5, Walker2d-v5, Humanoid-v5 (Table 4.2; others of common.tasks work too)."""
    method: str = "qprop-pi"
    """An IPG-family member of hparams.METHODS (e.g. trpo-pi, qprop-pi, ipg_nu0.2-rand, ipg_cv_nu0.2-pi, ipg_nu1-pi)."""
    budget: str = "local"
    """smoke, local or paper: total env steps and the evaluation schedule."""
    ipg: IPGConfig = IPGConfig()
    loop: BatchLoopConfig = BatchLoopConfig()


def _defaults(argv: list[str]) -> Args:
    """Defaults that depend on --task, --method and --budget (pre-parsed)."""
    known = pre_parse(argv, Args)
    if known.method not in hparams.METHODS:
        raise ConfigError(f"unknown chapter-4 method {known.method!r}; known: {sorted(hparams.METHODS)}")
    tasks.spec(known.task)  # an unknown task lists the known ones
    if known.budget not in BUDGETS:
        raise ConfigError(f"unknown budget {known.budget!r}; known: {list(BUDGETS)}")
    parts = split(BUDGETS[known.budget])
    return Args(task=known.task, method=known.method, budget=known.budget,
                ipg=hparams.ipg_config(known.task, known.method, **parts["ipg"]),
                loop=replace(BatchLoopConfig(), parts["loop"]))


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
    argv = sys.argv[1:] if argv is None else argv
    return guarded(lambda: _main(argv))


def _main(argv: list[str]) -> int:
    args = tyro.cli(Args, default=_defaults(argv), args=argv, prog=PROG, description=__doc__)
    if args.experiment:
        return run_experiment(args.experiment, argv, EXPERIMENTS, "papers/qprop_ipg/experiments.py", args.budget, args.workers,
                              args.runs_root)
    check_critic_flags(argv, args.method, args.ipg)
    check_seed(args.seed)
    if args.task not in TASKS:
        print(f"note: {args.task} is not a Table 4.2 task ({', '.join(TASKS)}); IPGConfig defaults apply "
              "where A.4.1 gives no per-domain value", file=sys.stderr)
    if note := total_steps_note(args.loop, args.ipg):
        print(f"note: {note}", file=sys.stderr)
    run_dir = runs.run_dir(args.runs_root, "qprop_ipg", SINGLE_RUN_EXPERIMENT, args.task, args.method, args.seed)
    row = run_one(args.task, args.method, args.seed, {"ipg": to_dict(args.ipg), "loop": to_dict(args.loop),
                                                      "agent": {}}, run_dir, args.resume,
                  {"paper": "qprop_ipg", "experiment": SINGLE_RUN_EXPERIMENT, "budget": args.budget},
                  meta={"command": f"{PROG} " + " ".join(argv)})
    plot_curve(run_dir / "metrics.csv", run_dir / "curve.png", f"{args.method} on {args.task}, seed {args.seed}")
    print(f"eval return {row.get('eval_return')} (train return {row.get('train_return')}) after "
          f"{row.get('env_steps')} env steps; metrics: {run_dir / 'metrics.csv'}, curve: {run_dir / 'curve.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
