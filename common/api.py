"""A Python API for notebooks: train one run, load a run's policy, evaluate it.

    from common import api
    res = api.train("naf", "cartpole", seed=0, budget="smoke")    # into a temporary folder
    res.final["eval_return"], res.column("eval_return"), res.run_dir
    returns, distances = api.evaluate(res.policy, None, episodes=10, seed=0)
    policy = api.load_policy("runs/tdm_iclr18/single/reacher7dof/tdm/seed0")
    action = policy(obs)                                          # obs as policy.make_env(seed) returns it

:func:`train` runs one cell of a named experiment grid, found through the registry that
``python -m common.sweep`` uses (entry point group ``thesis_repro.experiments``): the cell's settings
are the grid's at that budget (``overrides``, in the grid's flat keys, go on top) and its chapter's
``run_fn`` trains it, so nothing here repeats a chapter's training code.

:func:`load_policy` rebuilds a run's agent from its ``config.json`` and a checkpoint. DDPG runs of
any chapter (``common.experiments.run_ddpg``) are loaded here; every other method by its chapter's
loader, found through the entry point group ``thesis_repro.policies`` (``<paper> =
"papers.<paper>.api:load_policy"``, called as ``load_policy(run_dir, config, step) -> Policy``), so
that common never imports papers/. The chapters' loaders build their :class:`Policy` with
:func:`agent_policy`, :func:`greedy_policy` or :func:`policy_from`.

Reproducing a logged evaluation: the loops test episode ``i`` of their ``k``-th evaluation row
(``k = 1, 2, ...``) with reset seed ``run seed + 7919 * k + i``; chapter 4's batch loop uses ``k`` = the
row's ``iterations`` (the seed their test env was built with does not matter: every episode resets
with its own). So ``evaluate(policy, None, episodes, seed=run_seed + 7919 * k)`` with the policy of a
checkpoint at that row's step (the final checkpoint, for the last row) gives the logged
``eval_return`` bitwise (``verify/test_api.py``).
"""

from __future__ import annotations

import csv
import dataclasses
import tempfile
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np

from common import runs, sweep, tasks
from common.ddpg import DDPG, DDPGConfig
from common.loop import action_map, flat_obs
from common.loop import evaluate as _evaluate

POLICY_GROUP = "thesis_repro.policies"


@dataclass(frozen=True)
class Policy:
    """A trained policy. ``policy(obs)`` maps an observation of ``make_env(seed)``'s env, as that env returns
    it (a dict for goal tasks), to that env's action (in the env's own bounds)."""

    act: Callable[[Any], np.ndarray]
    task: str
    make_env: Callable[[int], gym.Env]
    """The env the policy was trained in, seeded: the run's task with its options and wrappers."""

    def __call__(self, obs: Any) -> np.ndarray:
        return self.act(obs)


@dataclass(frozen=True)
class Result:
    """One run: its last metrics row, all rows (numbers, ``None`` for empty cells), its folder, its policy."""

    final: dict[str, Any]
    metrics: tuple[dict[str, Any], ...]
    run_dir: Path
    policy: Policy

    @classmethod
    def load(cls, run_dir: str | Path) -> Result:
        """The :class:`Result` of the run in ``run_dir`` (its metrics.csv and its latest checkpoint's policy)."""
        run_dir = Path(run_dir)
        with open(run_dir / "metrics.csv", newline="", encoding="utf-8") as f:
            rows = tuple({k: _number(v) for k, v in r.items()} for r in csv.DictReader(f))
        return cls(rows[-1] if rows else {}, rows, run_dir, load_policy(run_dir))

    def column(self, name: str) -> np.ndarray:
        """One metrics column as a float array (NaN for empty cells)."""
        return np.array([np.nan if r[name] is None else r[name] for r in self.metrics], np.float64)


def _number(s: str) -> int | float | None:
    if s == "":
        return None
    try:
        return int(s)
    except ValueError:
        return float(s)


# ----------------------------------------------------------------------------- training


def find_cell(method: str, task: str, budget: str, experiment: str | None = None) -> tuple[sweep.Experiment, sweep.Cell]:
    """The experiment whose ``budget`` grid runs ``method`` on ``task``, and that cell (seed: the grid's first).

    A grid matches when it holds the (task, method) cell; failing that, when it runs ``method`` with
    settings that do not depend on the task (no per-task overrides), on ``task`` instead of its own.
    Matches of different run functions or settings are ambiguous: name ``experiment``.
    """
    known = sweep.discover_experiments()
    exps = [sweep.get_experiment(experiment, known)] if experiment else list(known.values())
    exact, generic = [], []
    for exp in exps:
        grid = exp.grids.get(budget)
        if grid is None or method not in grid.methods:
            continue
        if task in grid.tasks and (task, method) not in grid.exclude:
            exact += [(exp, c) for c in grid.cells(exp.paper, exp.name) if c.task == task and c.method == method][:1]
        elif not grid.task_overrides:
            one = dataclasses.replace(grid, tasks=(task,), exclude=())
            generic += [(exp, c) for c in one.cells(exp.paper, exp.name) if c.method == method][:1]
    found = exact or generic
    if not found:
        where = [f"{e.name} ({', '.join(e.grids[budget].tasks)})" for e in exps
                 if budget in e.grids and method in e.grids[budget].methods]
        raise sweep.SweepError(f"no {budget!r} grid runs method {method!r} on task {task!r}; "
                               f"{'grids with the method: ' + '; '.join(where) if where else 'no grid has the method'}")
    if len({(e.run_fn, c.overrides) for e, c in found}) > 1:
        raise sweep.SweepError(f"method {method!r} on {task!r} at budget {budget!r} is a cell of experiments "
                               f"{[e.name for e, _ in found]} with different settings; name one with experiment=")
    return found[0]


def train(method: str, task: str, seed: int = 0, budget: str = "smoke", run_dir: str | Path | None = None,
          overrides: Mapping[str, Any] | None = None, *, experiment: str | None = None, resume: bool = False) -> Result:
    """Train ``method`` on ``task`` with the settings of its experiment cell at ``budget`` (:func:`find_cell`)
    plus ``overrides`` (the grid's flat keys, e.g. ``{"loop.total_steps": 300}``), into ``run_dir`` (None: a
    new temporary folder), through the chapter's run function; returns the run's :class:`Result`.

    ``resume`` continues the run already in ``run_dir`` (a finished one is not trained again). Errors of the
    run (a bad override, a diverged run) are raised as the chapter's run function raises them.
    """
    exp, cell = find_cell(method, task, budget, experiment)
    cell = sweep.Cell(exp.paper, exp.name, task, method, seed, {**cell.overrides_dict, **dict(overrides or {})})
    run_dir = Path(tempfile.mkdtemp(prefix=f"{exp.paper}-{task}-{method}-")) if run_dir is None else Path(run_dir)
    sweep.resolve_run_fn(exp.run_fn)(cell, budget, run_dir, resume)
    return Result.load(run_dir)


# ----------------------------------------------------------------------------- policies


def load_policy(run_dir: str | Path, step: int | None = None) -> Policy:
    """The deterministic policy of the run in ``run_dir`` at checkpoint ``step`` (None: the latest), as the
    run's loop acts in its test episodes; rebuilt from config.json (module docstring: who loads what)."""
    run_dir = Path(run_dir)
    config = runs.read_run_json(run_dir / "config.json")
    if config.get("method") == "ddpg":  # common.experiments.run_ddpg, in every chapter
        task = config["task"]
        make_env = lambda s: tasks.make(task, seed=s)
        agent = DDPG(config_from(DDPGConfig, config["agent"]), *dims(make_env))
        return agent_policy(agent, run_dir, task, step, make_env=make_env)
    hooks = {ep.name: ep for ep in metadata.entry_points(group=POLICY_GROUP)}
    paper = config.get("paper")
    if paper not in hooks:
        raise ValueError(f"{run_dir}: no policy loader for paper {paper!r} (method {config.get('method')!r}); "
                         f"entry point group {POLICY_GROUP!r} has {sorted(hooks)}")
    return hooks[paper].load()(run_dir, config, step)


def policy_from(act: Callable[[np.ndarray], Any], task: str, obs_fn: Callable[[Any], np.ndarray] = flat_obs,
                make_env: Callable[[int], gym.Env] | None = None) -> Policy:
    """The :class:`Policy` ``obs -> to_env(np.asarray(act(obs_fn(obs))))``: ``act`` maps the network input to an
    action in [-1, 1], ``to_env`` (common.loop.action_map) to the env's box, as the loops' test episodes do.
    ``make_env``: the run's env (None: ``tasks.make(task, seed=s)``)."""
    make_env = make_env or (lambda s: tasks.make(task, seed=s))
    env = make_env(0)
    to_env = action_map(env.action_space)
    env.close()
    return Policy(lambda obs: to_env(np.asarray(act(obs_fn(obs)))), task, make_env)


def greedy_policy(agent: Any, state: Any, task: str, obs_fn: Callable[[Any], np.ndarray] = flat_obs,
                  make_env: Callable[[int], gym.Env] | None = None) -> Policy:
    """:func:`policy_from` of an off-policy agent's greedy action ``agent.act(state, x, False)``, compiled as
    the loops compile it (common.loop.make_step_fns)."""
    greedy = jax.jit(lambda st, x: agent.act(st, x, False)[1])
    return policy_from(lambda x: greedy(state, x), task, obs_fn, make_env)


def agent_policy(agent: Any, run_dir: str | Path, task: str, step: int | None = None,
                 obs_fn: Callable[[Any], np.ndarray] = flat_obs, make_env: Callable[[int], gym.Env] | None = None) -> Policy:
    """:func:`greedy_policy` of ``agent`` with the state saved under ``agent/`` in checkpoint ``step`` of
    ``run_dir`` (the checkpoints of common.loop, Algorithm 2 and asynchronous NAF)."""
    template = jax.device_get(agent.init(jax.random.PRNGKey(0)))
    state = runs.unflatten_like(template, checkpoint(run_dir, step), "agent/")
    return greedy_policy(agent, jax.tree_util.tree_map(jnp.asarray, state), task, obs_fn, make_env)


def checkpoint(run_dir: str | Path, step: int | None = None) -> dict[str, np.ndarray]:
    """The verified arrays of checkpoint ``step`` of ``run_dir`` (None: the newest)."""
    mans = runs.list_checkpoints(Path(run_dir) / "checkpoints")
    pick = [m for m in mans if step is None or m.name == f"ckpt_{step:012d}.json"][-1:]
    if not pick:
        steps = [int(m.stem.removeprefix("ckpt_")) for m in mans]
        raise runs.CheckpointError(f"{run_dir} has no checkpoint{'' if step is None else f' at step {step}'} "
                                   f"(it has {steps or 'none'})")
    return runs.load_checkpoint(pick[0])[0]


def dims(make_env: Callable[[int], gym.Env], obs_fn: Callable[[Any], np.ndarray] = flat_obs) -> tuple[int, int]:
    """``(network input size, action size)`` in ``make_env(0)``'s env, as the run functions probe them."""
    env = make_env(0)
    out = int(obs_fn(env.reset(seed=0)[0]).shape[0]), int(np.prod(env.action_space.shape))
    env.close()
    return out


def config_from(cls: type, d: Mapping[str, Any]) -> Any:
    """The frozen config dataclass ``cls`` from its config.json dict (``dataclasses.asdict``): lists become
    tuples, dicts of dataclass-typed fields become those dataclasses (unknown keys are an error)."""
    hints = typing.get_type_hints(cls)
    return cls(**{k: config_from(hints[k], v) if dataclasses.is_dataclass(hints.get(k)) else tuples(v)
                  for k, v in d.items()})


def tuples(v: Any) -> Any:
    """``v`` read from JSON with its lists as tuples (what configs and task options hold), recursively."""
    if isinstance(v, list):
        return tuple(tuples(x) for x in v)
    if isinstance(v, dict):
        return {k: tuples(x) for k, x in v.items()}
    return v


# ----------------------------------------------------------------------------- evaluation


def policy_env(policy: Callable, task: str | None = None, seed: int = 0) -> gym.Env:
    """The env ``policy`` acts in, seeded with ``seed``: a :class:`Policy`'s own (``task`` None or its task),
    else ``tasks.make(task, seed=seed)`` for a plain callable ``obs -> env action``."""
    if isinstance(policy, Policy):
        if task not in (None, policy.task):
            raise ValueError(f"the policy was trained on {policy.task!r}, not {task!r}")
        return policy.make_env(seed)
    if task is None:
        raise ValueError("a plain callable policy needs the task name")
    return tasks.make(task, seed=seed)


def evaluate(policy: Callable, task: str | None = None, episodes: int = 10,
             seed: int = 0) -> tuple[np.ndarray, np.ndarray | None]:
    """``(returns, final distances)`` of ``episodes`` episodes of ``policy`` in :func:`policy_env`'s env, episode ``i``
    reset with seed ``seed + i`` (common.loop.evaluate); final distances to the goal for goal tasks, else None.
    ``episodes`` is a whole number >= 1 (a :class:`ValueError` otherwise: no result is not a result)."""
    if isinstance(episodes, bool) or not isinstance(episodes, int | np.integer) or episodes < 1:
        raise ValueError(f"episodes={episodes!r}: the number of test episodes must be a whole number >= 1")
    env = policy_env(policy, task, seed)
    try:
        return _evaluate(env, lambda _, obs: policy(obs), None, episodes, seed, lambda a: a, lambda obs: obs)
    finally:
        env.close()


def main(argv: list[str] | None = None) -> int:
    """``python -m common.api --run RUN_DIR [--episodes N] [--seed S] [--step K]``: test episodes of a run's policy."""
    import argparse
    import sys

    p = argparse.ArgumentParser(prog="python -m common.api", description="Test episodes of a trained run's policy "
                                "(deterministic: the mean action / mu(s)); prints the mean return (and final distance).")
    p.add_argument("--run", required=True, help="a run folder (config.json and checkpoints/)")
    p.add_argument("--episodes", type=int, default=10, help="test episodes (default 10)")
    p.add_argument("--seed", type=int, default=0, help="episode i resets with seed + i (default 0)")
    p.add_argument("--step", type=int, default=None, help="the checkpoint's step (default: the newest)")
    a = p.parse_args(argv)
    if a.episodes < 1:
        p.error(f"--episodes must be >= 1, got {a.episodes}")
    try:
        policy = load_policy(a.run, a.step)
    except (OSError, ValueError, KeyError, runs.RunError) as e:
        print(f"error: cannot load a policy from {a.run}: {e}", file=sys.stderr)
        return 2
    rets, dists = evaluate(policy, episodes=a.episodes, seed=a.seed)
    line = f"{policy.task}: return {rets.mean():.3f} +- {rets.std():.3f} over {a.episodes} episodes"
    print(line + (f", final distance {dists.mean():.4f}" if dists is not None else ""))
    return 0


if __name__ == "__main__":
    # Run the imported module's main, not this __main__ copy: the chapters' loaders build common.api.Policy.
    from common.api import main as _main

    raise SystemExit(_main())
