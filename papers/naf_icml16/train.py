"""Chapter 3 (NAF) entry point: one (task, method, seed) run, or a named experiment grid.

    python papers/naf_icml16/train.py --task reacher --method naf              # one run, local budget
    python papers/naf_icml16/train.py --task canada2d --method naf_p --budget paper --seed 3
    python papers/naf_icml16/train.py --task peg --method ddpg --ddpg.critic-lr 1e-4
    python papers/naf_icml16/train.py --task reacher_single --method imr-tvlg    # Algorithm 2, fitted TVLG
    python papers/naf_icml16/train.py --experiment table_3_2 --budget local --workers 2
    python -m common.report table_3_2 --out papers/naf_icml16/results      # tables and plots

Methods: ``naf`` (Algorithm 1), ``naf_p`` (NAF with precision-term exploration, 3.1.1) and
``ddpg`` (the comparison, preset ``ch3``); Algorithm 2 (3.2) as ``<label>-<model>``: labels
``naf_mb`` (NAF alone with the model-based hyperparameters), ``ilqg_0.5``, ``imr``,
``imr_ilqg_0.5``, ``imr_ilqg_1``, models ``true``, ``tvlg``, ``nn``, optional suffixes ``-off<N>``
(imagination off after N episodes) and ``-bn0`` (batch norm off) (e.g. ``imr-tvlg``; its settings
are ``--mb.*``, NAF's ``--naf.*`` with batch norm on). Tasks: the ten Table 3.1
domains and 3.3.3's single-target variants ``reacher_single``, ``gripper_single``. A run writes its folder
``runs/naf_icml16/single/<task>/<method>/seed<k>`` (config, metrics.csv, checkpoints,
curve.png) and resumes with ``--resume``. The budget sets the loop (env steps, evaluation every
10 episodes); ``--naf.*``, ``--ddpg.*`` and ``--loop.*`` override single fields (a flag of a group the
method does not read, e.g. ``--ddpg.*`` for naf, is an error: :func:`used_groups`).
"""

from __future__ import annotations

import dataclasses
import sys
from dataclasses import dataclass

import tyro

from common import runs, tasks
from common.config import (
    ConfigError,
    check_flag_groups,
    check_replay_capacity,
    check_seed,
    given_flags,
    replace,
)
from common.ddpg import DDPGConfig, ddpg_config
from common.experiments import split_overrides
from common.loop import LoopConfig
from common.report import best_and_episodes_to_within
from common.train import RunArgs, guarded, plot_curve, pre_parse, run_experiment
from papers.naf_icml16 import hparams
from papers.naf_icml16.experiments import EXPERIMENTS, TASK_VARIANTS, loop_overrides, mb_method, run_mb_one, run_one
from papers.naf_icml16.hparams import NAFConfig
from papers.naf_icml16.mb_loop import MBNAFConfig, mb_agent_config, mb_config

PROG = "python papers/naf_icml16/train.py"
SINGLE_RUN_EXPERIMENT = "single"  # one-cell runs: runs/naf_icml16/single/<task>/<method>/seed<k>
GROUPS = ("naf", "ddpg", "mb", "loop")  # the config groups of Args (--naf.*, ...)


@dataclass(frozen=True)
class Args(RunArgs):
    task: str = "reacher"
    """One of the ten Table 3.1 domains (python -m common.tasks list)."""
    method: str = "naf"
    """naf, naf_p, ddpg, or an Algorithm 2 method <label>-<model> (e.g. imr-tvlg, ilqg_0.5-true)."""
    budget: str = "local"
    """smoke, local or paper: sets the loop (env steps, evaluation schedule)."""
    naf: NAFConfig = NAFConfig()
    ddpg: DDPGConfig = DDPGConfig()
    mb: MBNAFConfig = MBNAFConfig()
    """Algorithm 2's settings (only for the <label>-<model> methods)."""
    loop: LoopConfig = LoopConfig()


def _defaults(argv: list[str]) -> Args:
    """Defaults that depend on --method, --task and --budget (pre-parsed)."""
    known = pre_parse(argv, Args)
    mb = None
    if known.method not in hparams.METHODS:
        try:
            label, model, over, agent_over = mb_method(known.method)
        except ConfigError:
            raise ConfigError(f"unknown method {known.method!r}; known: {list(hparams.METHODS)} or an Algorithm 2 "
                              f"method '<label>-<model>' (e.g. imr-tvlg)") from None
        mb = mb_config(label, TASK_VARIANTS.get(known.task, (known.task,))[0], model=model, **over)
    if known.task not in tasks.names(3) and known.task not in TASK_VARIANTS:
        raise ConfigError(f"unknown chapter-3 task {known.task!r}; known: {tasks.names(3) + list(TASK_VARIANTS)}")
    if known.task in TASK_VARIANTS and mb is None:
        raise ConfigError(f"task {known.task!r} (3.3.3's single-target variant) is for the Algorithm 2 methods "
                          f"'<label>-<model>', e.g. naf_mb-true (NAF alone) or imr-tvlg; got {known.method!r}")
    _, _, loop = split_overrides(loop_overrides(known.budget, known.task))
    naf = (mb_agent_config(**agent_over) if mb else
           hparams.naf_config(known.method if known.method in hparams.NAF_METHODS else "naf"))
    ddpg = ddpg_config(hparams.DDPG_PRESET, **hparams.ddpg_overrides(*hparams.default_point()))
    return Args(method=known.method, task=known.task, budget=known.budget, naf=naf, ddpg=ddpg,
                mb=mb or MBNAFConfig(), loop=replace(LoopConfig(), loop))


def used_groups(method: str) -> tuple[str, ...]:
    """The config groups a run of ``method`` reads (experiments.run_one / run_mb_one); the others' flags are refused."""
    if method == "ddpg":
        return "ddpg", "loop"
    if method in hparams.NAF_METHODS:
        return "naf", "loop"
    return "naf", "mb", "loop"  # Algorithm 2: NAF with the model-based settings, mb_loop's, the loop's


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    return guarded(lambda: _main(argv))


def _main(argv: list[str]) -> int:
    args = tyro.cli(Args, default=_defaults(argv), args=argv, prog=PROG, description=__doc__)
    if args.experiment:
        return run_experiment(args.experiment, argv, EXPERIMENTS, "papers/naf_icml16/experiments.py", args.budget, args.workers,
                              args.runs_root)
    check_flag_groups(argv, used_groups(args.method), GROUPS, args.method)
    if args.method not in hparams.METHODS and "mb.model" in given_flags(argv):
        raise ConfigError(f"--mb.model does not apply to method {args.method!r}: an Algorithm 2 method names its "
                          "model (<label>-<model>, e.g. imr-tvlg)")
    check_seed(args.seed)
    cfg = args.ddpg if args.method == "ddpg" else args.naf
    check_replay_capacity(args.loop.replay_capacity, cfg.batch_size,
                          f"--{'ddpg' if args.method == 'ddpg' else 'naf'}.batch-size")
    over = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)}
    run_dir = runs.run_dir(args.runs_root, "naf_icml16", SINGLE_RUN_EXPERIMENT, args.task, args.method, args.seed)
    record = {"paper": "naf_icml16", "experiment": SINGLE_RUN_EXPERIMENT, "budget": args.budget}
    meta = {"command": f"{PROG} " + " ".join(argv)}
    if args.method in hparams.METHODS:
        row = run_one(args.task, args.seed, args.method, over, args.loop, run_dir, args.resume, record, meta)
    else:
        mb = {f.name: getattr(args.mb, f.name) for f in dataclasses.fields(args.mb)}
        mb.pop("model")  # set by the method name
        row = run_mb_one(args.task, args.seed, args.method, over, mb, args.loop, run_dir, args.resume, record, meta)
    plot_curve(run_dir / "metrics.csv", run_dir / "curve.png", f"{args.method} on {args.task}, seed {args.seed}")
    m = runs.read_metrics(run_dir / "metrics.csv")
    best, episodes = best_and_episodes_to_within(m["episodes"], m["eval_return"])
    print(f"final eval return {row.get('eval_return')} after {row.get('env_steps')} env steps; best test reward "
          f"{best:.4g}, reached within 5% after {episodes:.0f} episodes (Table 3.2's measures); "
          f"metrics: {run_dir / 'metrics.csv'}, curve: {run_dir / 'curve.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
