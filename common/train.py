"""Train the shared DDPG learner on one task: ``python -m common.train [options]``.

With no options it runs the repository's embedded default (``make demo``): DDPG with CleanRL's
settings on InvertedPendulum-v5, seed 0, the ``local`` budget of experiment ``ddpg_invpendulum``,
and writes ``metrics.csv`` and ``curve.png`` into the run folder. Budgets set the loop
(env steps, evaluation schedule); ``--agent.*`` and ``--loop.*`` override single fields.

    python -m common.train --task Reacher-v5 --preset ch5 --budget smoke --agent.actor-lr 3e-4
    python -m common.train --resume            # continue a killed run in the same folder
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import tyro

from common import runs, sweep, tasks
from common.config import (
    ConfigError,
    check_experiment_flags,
    check_flag_groups,
    check_replay_capacity,
    check_seed,
    replace,
)
from common.ddpg import PRESETS, DDPGConfig, ddpg_config
from common.experiments import EXPERIMENTS, run_ddpg, split_overrides
from common.lifecycle import check_resume
from common.loop import DivergedError, LoopConfig
from common.sweep import Experiment

USER_ERRORS = (ConfigError, tasks.UnknownTaskError, runs.RunError, sweep.SweepError)
"""What a CLI reports as one ``error:`` line with exit code 2 (with OSError: a folder it cannot write)."""

EXPERIMENT = EXPERIMENTS["ddpg_invpendulum"]


@dataclass(frozen=True)
class Args:
    task: str = ""
    """Task name (``python -m common.tasks table`` lists them); default: the experiment's first task."""
    seed: int = 0
    """Seed of the run (network init, exploration, environment)."""
    preset: str = ""
    """DDPG preset: one of common.ddpg.PRESETS (values per thesis chapter); default: the experiment's."""
    budget: str = "local"
    """Loop budget of the experiment: smoke, local or paper."""
    runs_root: Path = Path("runs")
    """Root of the run folders (runs/<paper>/<experiment>/<task>/<method>/seed<k>)."""
    resume: bool = False
    """Continue the run in its folder from its last checkpoint."""
    agent: DDPGConfig = DDPGConfig()
    loop: LoopConfig = LoopConfig()


def _defaults(argv: list[str], experiment: Experiment) -> Args:
    """Defaults of one budget of ``experiment``: its first task, its preset, its loop overrides."""
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--preset", default=None)
    pre.add_argument("--budget", default=Args.budget)
    known, _ = pre.parse_known_args(argv)
    if known.budget not in experiment.grids:
        raise ConfigError(f"unknown budget {known.budget!r}; known: {list(experiment.grids)}")
    grid = experiment.grids[known.budget]
    preset, _, loop = split_overrides(dict(grid.overrides))
    preset = known.preset or preset
    if preset not in PRESETS:
        raise ConfigError(f"unknown preset {preset!r}; known: {sorted(PRESETS)}")
    return Args(task=grid.tasks[0], preset=preset, budget=known.budget, agent=ddpg_config(preset),
                loop=replace(LoopConfig(), loop))



def _first_line(event: object) -> None:
    """Print the one line that matters before tyro's box of a rejected command line.

    tyro 1.0.16 (pinned) calls this hook just before it prints its error box and exits 2; the hook API
    (``tyro._errors.on_parse_error``) is tyro's experimental one, so a tyro upgrade must recheck it."""
    def name(arg: object) -> str:
        try:
            return arg.display_name()  # type: ignore[attr-defined]
        except Exception:  # noqa: BLE001 - an unknown tyro internal: fall back to its text
            return str(arg)

    kind = type(event).__name__
    if kind == "InstantiationFailure":
        arg = getattr(event, "argument", None)
        msg = (f"{name(arg)}: " if arg is not None else "") + " ".join(str(event.message).split())
    elif kind == "BadValue":
        msg = f"{name(event.argument)} {event.offending_value!r}: {' '.join(str(event.reason).split())}"
    elif kind == "InvalidChoice":
        msg = f"{name(event.argument)} {event.value!r} is not one of {', '.join(event.choices)}"
    elif kind == "UnrecognizedArgs":
        msg = f"unrecognized arguments: {' '.join(event.tokens)}"
    elif kind == "MissingArgs":
        msg = "missing: " + ", ".join(name(a.arg) for a in event.missing_arguments)
    else:
        msg = f"the command line was rejected ({kind})"
    print(f"error: {msg} (--help lists every flag)", file=sys.stderr)


def _cli(cls: type, **kw: Any) -> Any:
    """``tyro.cli`` with :func:`_first_line` printed first on a parse error."""
    from tyro._errors import on_parse_error

    with on_parse_error(_first_line):
        return tyro.cli(cls, **kw)

def main(argv: list[str] | None = None, experiment: Experiment = EXPERIMENT,
         prog: str = "python -m common.train", description: str = __doc__) -> int:
    """Parse ``argv`` and run one DDPG cell of ``experiment``; user errors print one line, exit 2."""
    argv = sys.argv[1:] if argv is None else argv
    return guarded(lambda: _main(argv, experiment, prog, description))


def _main(argv: list[str], experiment: Experiment, prog: str, description: str) -> int:
    args = _cli(Args, default=_defaults(argv, experiment), args=argv, prog=prog, description=description)
    check_seed(args.seed)
    check_replay_capacity(args.loop.replay_capacity, args.agent.batch_size, "--agent.batch-size")
    run_dir = runs.run_dir(args.runs_root, experiment.paper, experiment.name, args.task, "ddpg", args.seed)
    check_resume(run_dir, args.resume)
    agent_over = {f.name: getattr(args.agent, f.name) for f in dataclasses.fields(DDPGConfig)}
    row = run_ddpg(args.task, args.seed, args.preset, agent_over, args.loop, run_dir, args.resume,
                   {"paper": experiment.paper, "experiment": experiment.name, "budget": args.budget},
                   meta={"command": f"{prog} " + " ".join(argv)})
    plot_curve(run_dir / "metrics.csv", run_dir / "curve.png", f"DDPG ({args.preset}) on {args.task}, seed {args.seed}")
    dist = f"; final distance to the goal {row['eval_final_distance']}" if row.get("eval_final_distance") else ""
    print_summary(row, run_dir, dist)
    return 0


@dataclass(frozen=True)
class RunArgs:
    """The run flags every chapter CLI shares; its own ``Args`` (a subclass) adds task, method, budget, experiment
    and the method's config groups."""

    seed: int = 0
    """Seed of the run (network init, exploration, environment)."""
    experiment: str = ""
    """Run a whole named grid of the chapter through the shared sweep instead (``python -m common.sweep --list``);
    its cells take their settings from the grid, so only --budget, --workers and --runs-root apply."""
    workers: int = 2
    """Parallel runs for --experiment."""
    runs_root: Path = Path("runs")
    """Root of the run folders."""
    resume: bool = False
    """Continue the run in its folder from its last checkpoint."""


def pre_parse(argv: list[str], args_cls: type, names: tuple[str, ...] = ("method", "task", "budget")) -> argparse.Namespace:
    """The values of ``--<name>`` in ``argv`` (``args_cls``'s defaults where absent), read before the full parse
    because the other flags' defaults depend on them."""
    pre = argparse.ArgumentParser(add_help=False)
    for name in names:
        pre.add_argument(f"--{name}", default=getattr(args_cls, name))
    return pre.parse_known_args(argv)[0]


def method_argv(argv: list[str]) -> list[str]:
    """``argv`` with a leading method name (the subcommand form ``train.py imr-tvlg --task ...``) written as
    ``--method imr-tvlg``; otherwise unchanged."""
    return ["--method", argv[0], *argv[1:]] if argv and not argv[0].startswith("-") else list(argv)


def method_args(base: type, configs: Mapping[str, Any], **values: Any) -> Any:
    """The flags of one method: an instance of a subclass of ``base`` (a chapter's ``Args``: the run flags) with one
    field per config group the method reads (``configs``: ``common.methods.Method.resolve``'s), so that ``--help``
    shows only the method's own settings and tyro parses only those groups."""
    cls = dataclasses.make_dataclass(base.__name__, [(g, type(c), dataclasses.field(default=c)) for g, c in configs.items()],
                                     bases=(base,), frozen=True)
    cls.__doc__ = base.__doc__
    return cls(**values, **configs)


def parse_method_cli(argv: list[str], defaults: Callable[[list[str]], tuple[Any, Any]], all_groups: tuple[str, ...],
                     prog: str, description: str) -> tuple[Any, Any, tuple[str, ...]]:
    """A chapter CLI's parse: ``defaults(argv) -> (method, method_args instance)`` (the pre-parsed method, task and
    budget), a flag of a group the method does not read refused in one line (``check_flag_groups``; not with
    ``--experiment``, whose own check names the flags its grid sets), then tyro's parse. Returns ``(method, args,
    its groups)``."""
    m, default = defaults(argv)
    groups = tuple(m.configs(default.task))
    if not any(a == "--experiment" or a.startswith("--experiment=") for a in argv):
        check_flag_groups(argv, groups, all_groups, m.name)
    return m, _cli(type(default), default=default, args=argv, prog=prog, description=description), groups


@dataclass(frozen=True)
class ChapterCLI:
    """What the three chapter CLIs share: ``train.py [METHOD] [--method M] [flags]`` parsed per method
    (:func:`parse_method_cli`), ``--experiment NAME`` through the sweep (:func:`run_experiment`), the seed checked,
    user errors as one line (:func:`guarded`); ``body(method, args, groups, argv) -> exit code`` does the rest."""

    prog: str
    description: str
    defaults: Callable[[list[str]], tuple[Any, Any]]
    groups: tuple[str, ...]
    experiments: Mapping[str, Experiment]
    grids_file: str

    def main(self, argv: list[str] | None, body: Callable[..., int]) -> int:
        argv = method_argv(sys.argv[1:] if argv is None else argv)
        return guarded(lambda: self._main(argv, body))

    def _main(self, argv: list[str], body: Callable[..., int]) -> int:
        m, args, groups = parse_method_cli(argv, self.defaults, self.groups, self.prog, self.description)
        if args.experiment:
            return run_experiment(args.experiment, argv, self.experiments, self.grids_file, args.budget, args.workers,
                                  args.runs_root)
        check_seed(args.seed)
        return body(m, args, groups, argv)


def run_single(m: Any, args: Any, groups: tuple[str, ...], paper: str, prog: str, argv: list[str]) -> tuple[dict, Path]:
    """One run of method ``m`` with the parsed ``args`` into ``<runs_root>/<paper>/single/<task>/<method>/seed<k>``;
    returns ``(the last metrics row, the run folder)``."""
    run_dir = runs.run_dir(args.runs_root, paper, SINGLE_RUN_EXPERIMENT, args.task, args.method, args.seed)
    check_resume(run_dir, args.resume)
    row = m.run(args.task, args.seed, {g: getattr(args, g) for g in groups}, run_dir, args.resume,
                {"paper": paper, "experiment": SINGLE_RUN_EXPERIMENT, "budget": args.budget},
                {"command": f"{prog} " + " ".join(argv)})
    return row, run_dir


def print_summary(row: Mapping[str, Any], run_dir: Path, measures: str = "") -> None:
    """The final line every CLI prints: the last evaluation, the budget run, the chapter's own ``measures``
    (e.g. the final distance to the goal), and where the metrics and the curve are."""
    print(f"final eval return {row.get('eval_return')} (train return {row.get('train_return')}) after "
          f"{row.get('env_steps')} env steps{measures}; metrics: {run_dir / 'metrics.csv'}, curve: {run_dir / 'curve.png'}")


SINGLE_RUN_EXPERIMENT = "single"
"""The experiment folder of a chapter CLI's single runs: ``runs/<paper>/single/<task>/<method>/seed<k>``."""


def guarded(body: Callable[[], int]) -> int:
    """Run a CLI's ``body``: a user error (:data:`USER_ERRORS`, or an OSError writing a run) prints one
    ``error:`` line and returns 2, a diverged run one ``diverged:`` line and 3; else ``body()``'s code."""
    try:
        return body()
    except USER_ERRORS as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"error: {os_error(e)}", file=sys.stderr)
        return 2
    except DivergedError as e:
        print(f"diverged: {e}", file=sys.stderr)
        return 3


def run_experiment(name: str, argv: list[str], experiments: Mapping[str, Experiment], grids_file: str, budget: str,
                   workers: int, runs_root: Path) -> int:
    """A chapter CLI's ``--experiment NAME``: the whole named grid through the shared sweep; its cells take their
    settings from ``grids_file``, so any other run flag in ``argv`` is refused (check_experiment_flags)."""
    if name not in experiments:
        raise ConfigError(f"unknown experiment {name!r}; known: {sorted(experiments)}")
    check_experiment_flags(argv, grids_file)
    return sweep.main([name, "--budget", budget, "--workers", str(workers), "--runs-root", str(runs_root)],
                      experiments=experiments)


def os_error(e: OSError) -> str:
    """The one-line report of an OSError while writing a run (``--runs-root`` unwritable, disk full)."""
    return f"cannot write {e.filename}: {e.strerror}" if e.filename else str(e)


def plot_curve(metrics_csv: Path, png: Path, title: str) -> None:
    """Eval return (mean +- std over test episodes) and train return against env steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    m = runs.read_metrics(metrics_csv)
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(m["env_steps"], m["eval_return"], label="eval return (deterministic)")
    ax.fill_between(m["env_steps"], m["eval_return"] - m["eval_return_std"],
                    m["eval_return"] + m["eval_return_std"], alpha=0.2)
    ax.plot(m["env_steps"], m["train_return"], label="train return (with noise)", alpha=0.7)
    ax.set_xlabel("env steps")
    ax.set_ylabel("episode return")
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    runs.save_png(fig, png)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
