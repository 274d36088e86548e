"""Chapter 3 (NAF) experiments as named grids, and the run function of their cells.

- ``table_3_2``: NAF vs DDPG on the ten Table 3.1 domains; Table 3.2's best test reward and the
  episodes to reach within 5% of it.
- ``fig_3_3``: NAF vs NAF-P (precision-term exploration from step 50,000) vs DDPG, canada2d first.
- ``sweep_3_3_1``: the 3.3.1 sweep space (batch norm x Adam lr x noise scale) for both methods.

Every cell runs one sweep point; by default the point of :class:`NAFConfig`'s defaults (batch
norm off, lr 1e-3, noise 0.3), for DDPG mapped by :func:`hparams.ddpg_overrides`. The thesis
reports the best of its 18-point sweep per domain; our ``local`` budget runs the default point
only (README, "What we ran"). A cell's overrides are flat keys: ``algo`` (``naf``, ``naf_p`` or
``ddpg``; default: the method name), ``agent.<field>`` and ``loop.<field>``.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from common import tasks
from common.config import ConfigError, replace
from common.experiments import run_ddpg, split_overrides
from common.loop import LoopConfig, flat_obs, run
from common.sweep import Cell, Experiment, Grid, Metric
from papers.naf_icml16 import hparams
from papers.naf_icml16.naf import NAF

METRIC_NAMES = ("loss", "q_mean", "v_mean", "log_l_diag_max")
TASKS = tuple(tasks.names(3))  # the ten Table 3.1 domains, in Table 3.2's order

# Table 3.2: (DDPG best, episodes, NAF best, episodes) per domain.
_TABLE_3_2 = {
    "cartpole": (-0.601, 420, -0.604, 190), "reacher": (-0.509, 1370, -0.331, 1260),
    "peg": (-0.950, 690, -0.438, 130), "gripper": (1.03, 2420, 1.81, 1920),
    "gripperM": (-20.2, 1350, -12.4, 730), "canada2d": (-4.64, 1040, -4.21, 900),
    "cheetah": (8.23, 1590, 7.91, 2390), "swimmer6": (-174, 220, -172, 190),
    "ant": (-2.54, 2450, -2.58, 1350), "walker2d": (2.96, 850, 1.85, 1530),
}
TABLE_3_2_NUMBERS = {(t, m): {"best_return": b, "episodes_to_within": e}
                     for t, (db, de, nb, ne) in _TABLE_3_2.items()
                     for m, b, e in (("ddpg", db, de), ("naf", nb, ne))}


def run_naf(task: str, seed: int, method: str, agent_overrides: Mapping[str, Any], loop_cfg: LoopConfig,
            run_dir: str | Path, resume: bool, record: Mapping[str, Any], meta: dict | None = None) -> dict:
    """One NAF / NAF-P run of ``task`` into ``run_dir`` (resumable); returns the last metrics row."""
    cfg = hparams.naf_config(method, **agent_overrides)
    probe = tasks.make(task, seed=seed)
    obs_dim, act_dim = flat_obs(probe.reset(seed=seed)[0]).shape[0], probe.action_space.shape[0]
    probe.close()
    rec = {**record, "task": task, "method": method, "agent": cfg}
    return run(NAF(cfg, obs_dim, act_dim), lambda s: tasks.make(task, seed=s), loop_cfg, run_dir, seed,
               rec, METRIC_NAMES, resume=resume, name=f"{task}/{method}/seed{seed}", meta=meta)


def run_one(task: str, seed: int, algo: str, agent_overrides: Mapping[str, Any], loop_cfg: LoopConfig,
            run_dir: str | Path, resume: bool, record: Mapping[str, Any], meta: dict | None = None) -> dict:
    """One run of ``algo`` (one of :data:`hparams.METHODS`) at the default sweep point plus overrides."""
    if algo == "ddpg":
        over = {**hparams.ddpg_overrides(*hparams.default_point()), **agent_overrides}
        return run_ddpg(task, seed, hparams.DDPG_PRESET, over, loop_cfg, run_dir, resume, record, meta)
    if algo in hparams.NAF_METHODS:
        return run_naf(task, seed, algo, agent_overrides, loop_cfg, run_dir, resume, record, meta)
    raise ConfigError(f"unknown chapter-3 method {algo!r}; known: {list(hparams.METHODS)}")


def run_cell(cell: Cell, budget: str, run_dir: Path, resume: bool) -> None:
    """The sweep's entry point for chapter-3 cells (``Experiment.run_fn``)."""
    over = dict(cell.overrides_dict)
    algo = over.pop("algo", cell.method)
    preset, agent, loop = split_overrides(over)
    if preset != "ddpg_paper":
        raise ConfigError(f"chapter-3 cells take no 'preset' (DDPG always uses {hparams.DDPG_PRESET!r}); got {preset!r}")
    run_one(cell.task, cell.seed, algo, agent, replace(LoopConfig(), loop), run_dir, resume,
            {"paper": cell.paper, "experiment": cell.experiment, "budget": budget},
            meta={"command": f"python -m common.sweep {cell.experiment} --budget {budget}"})


# ----------------------------------------------------------------------------- budgets
# Evaluations every 10 episodes (the resolution of "episodes to within 5%"), 10 deterministic
# test episodes each (ours: the thesis gives no protocol). "local" starts learning after 1,000
# steps (10 episodes); "paper" keeps rllab++'s 10,000 (the LoopConfig default).
_SMOKE = {"loop.total_steps": 600, "loop.learning_starts": 200, "loop.eval_every": 300, "loop.eval_episodes": 2,
          "loop.checkpoint_every": 300, "loop.progress_every_s": 0.0}
_LOCAL = {"loop.learning_starts": 1_000, "loop.eval_episodes": 10, "loop.checkpoint_every": 10_000}
_PAPER = {"loop.eval_episodes": 10, "loop.checkpoint_every": 50_000}
# Local lengths in episodes: 200 of cartpole and peg (Table 3.2: NAF within 5% after 190 and 130
# episodes, DDPG after 420 and 690), 300 of reacher and of the others (the table's counts up to
# 2,450 are out of reach here). Paper: 3,000 episodes, past the table's largest count (2,450).
_LOCAL_EPISODES = {"cartpole": 200, "peg": 200}
_LOCAL_DEFAULT_EPISODES = 300
_PAPER_EPISODES = 3_000
_EVAL_EVERY_EPISODES = 10


def loop_overrides(budget: str, task: str) -> dict:
    """The ``loop.*`` overrides of ``budget`` for ``task`` (any of the ten domains)."""
    h = tasks.spec(task).horizon
    if budget == "smoke":
        return dict(_SMOKE)
    if budget == "local":
        n = _LOCAL_EPISODES.get(task, _LOCAL_DEFAULT_EPISODES)
        return {**_LOCAL, "loop.total_steps": n * h, "loop.eval_every": _EVAL_EVERY_EPISODES * h}
    if budget == "paper":
        return {**_PAPER, "loop.total_steps": _PAPER_EPISODES * h, "loop.eval_every": _EVAL_EVERY_EPISODES * h}
    raise ConfigError(f"unknown budget {budget!r}; known: smoke, local, paper")


def _grid(budget: str, task_list, methods, seeds, **kw) -> Grid:
    """A grid whose per-task loop settings are :func:`loop_overrides` (plus ``overrides``)."""
    over = kw.pop("overrides", {})
    return Grid(tuple(task_list), tuple(methods), tuple(seeds), overrides=over,
                task_overrides={t: loop_overrides(budget, t) for t in task_list}, **kw)


_LOCAL_TASKS = ("cartpole", "reacher", "peg")
_TABLE_3_2_GRIDS = {
    "smoke": _grid("smoke", ("cartpole",), ("ddpg", "naf"), (0,)),
    "local": _grid("local", _LOCAL_TASKS, ("ddpg", "naf"), (0, 1, 2)),
    "paper": _grid("paper", TASKS, ("ddpg", "naf"), (0, 1, 2, 3, 4)),
}

# Fig. 3.3: canada2d, where NAF-P helped; "did not make a significant difference on the other
# domains" -> reacher and peg too at the paper budget, with DDPG (the figure's reference line).
# NAF-P switches on at env step 50,000 (Fig. 3.3), so the local budget runs 70,000 steps (467
# episodes: 20,000 with the precision noise) of canada2d, NAF and NAF-P only (DDPG has no canada2d run locally).
_FIG_3_3_GRIDS = {
    "smoke": _grid("smoke", ("canada2d",), ("naf", "naf_p"), (0,), overrides={"agent.precision_start": 300}),
    "local": Grid(("canada2d",), ("naf", "naf_p"), (0, 1, 2),
                  task_overrides={"canada2d": {**loop_overrides("local", "canada2d"), "loop.total_steps": 70_000}}),
    "paper": _grid("paper", ("canada2d", "reacher", "peg"), ("ddpg", "naf", "naf_p"), (0, 1, 2, 3, 4)),
}


def _point_name(algo: str, bn: bool, lr: float, noise: float) -> str:
    return f"{algo}-bn{int(bn)}-lr{lr:g}-noise{noise:g}"


def _sweep_methods() -> dict[str, dict]:
    """Method name -> overrides for every point of the 3.3.1 sweep, for NAF and for DDPG."""
    out = {}
    for bn, lr, noise in hparams.sweep_points():
        out[_point_name("naf", bn, lr, noise)] = {"algo": "naf", **{f"agent.{k}": v for k, v in
                                                                    hparams.naf_overrides(bn, lr, noise).items()}}
        out[_point_name("ddpg", bn, lr, noise)] = {"algo": "ddpg", **{f"agent.{k}": v for k, v in
                                                                      hparams.ddpg_overrides(bn, lr, noise).items()}}
    return out


_SWEEP = _sweep_methods()
_SWEEP_GRIDS = {
    "smoke": _grid("smoke", ("cartpole",), tuple(_SWEEP)[:2], (0,),
                   method_overrides={m: _SWEEP[m] for m in tuple(_SWEEP)[:2]}),
    "local": _grid("local", ("cartpole",), tuple(_SWEEP), (0,), method_overrides=_SWEEP),
    "paper": _grid("paper", TASKS, tuple(_SWEEP), (0, 1, 2), method_overrides=_SWEEP),
}

_METRIC = Metric("best_and_episodes_to_within", source="Table 3.2")
EXPERIMENTS = {
    "table_3_2": Experiment(
        name="table_3_2", paper="naf_icml16", run_fn="papers.naf_icml16.experiments:run_cell",
        grids=_TABLE_3_2_GRIDS, metric=_METRIC, paper_numbers=TABLE_3_2_NUMBERS,
        description="Table 3.2: NAF vs DDPG (2x200 ReLU, I = 5) at one sweep point (BN off, lr 1e-3, noise 0.3)"),
    "fig_3_3": Experiment(
        name="fig_3_3", paper="naf_icml16", run_fn="papers.naf_icml16.experiments:run_cell",
        grids=_FIG_3_3_GRIDS, metric=_METRIC,
        description="Fig. 3.3: NAF vs NAF-P (precision-term OU innovations from step 50,000) vs DDPG"),
    "sweep_3_3_1": Experiment(
        name="sweep_3_3_1", paper="naf_icml16", run_fn="papers.naf_icml16.experiments:run_cell",
        grids=_SWEEP_GRIDS, metric=_METRIC,
        description="3.3.1 sweep: batch norm x Adam lr {1e-4, 1e-3, 1e-2} x noise {0.1, 0.3, 1.0}"),
}
