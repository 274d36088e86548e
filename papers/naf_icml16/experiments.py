"""Chapter 3 (NAF) experiments as named grids, and the run function of their cells.

- ``table_3_2``: NAF vs DDPG on the ten Table 3.1 domains; Table 3.2's best test reward and the
  episodes to reach within 5% of it.
- ``fig_3_3``: NAF vs NAF-P (precision-term exploration from step 50,000) vs DDPG, canada2d first.
- ``sweep_3_3_1``: the 3.3.1 sweep space (batch norm x Adam lr x noise scale) for both methods.
- ``fig_3_4``: Algorithm 2 (``mb_loop``) on the single-target reacher (and gripper at the paper
  budget): plain NAF vs iLQG mixing vs imagination rollouts under the true, fitted time-varying
  linear (TVLG) and neural-network models.
- ``table_3_3``: best-case acceleration with the true dynamics on reacher, canada2d and cheetah
  (MPC exploration, 3.3.2).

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
    agent = NAF(cfg, obs_dim, act_dim)  # its metric_names: METRIC_NAMES, plus the BN diagnostics if asked for
    return run(agent, lambda s: tasks.make(task, seed=s), loop_cfg, run_dir, seed,
               rec, agent.metric_names, resume=resume, name=f"{task}/{method}/seed{seed}", meta=meta)


def run_one(task: str, seed: int, algo: str, agent_overrides: Mapping[str, Any], loop_cfg: LoopConfig,
            run_dir: str | Path, resume: bool, record: Mapping[str, Any], meta: dict | None = None) -> dict:
    """One run of ``algo`` (one of :data:`hparams.METHODS`) at the default sweep point plus overrides."""
    if algo == "ddpg":
        over = {**hparams.ddpg_overrides(*hparams.default_point()), **agent_overrides}
        return run_ddpg(task, seed, hparams.DDPG_PRESET, over, loop_cfg, run_dir, resume, record, meta)
    if algo in hparams.NAF_METHODS:
        return run_naf(task, seed, algo, agent_overrides, loop_cfg, run_dir, resume, record, meta)
    raise ConfigError(f"unknown chapter-3 method {algo!r}; known: {list(hparams.METHODS)}")


# ----------------------------------------------------------------------------- Algorithm 2 cells
# Task variants of 3.3.3 ("single-target variants of two of the manipulation tasks"): grid task name ->
# (registered task, its options).
TASK_VARIANTS: dict[str, tuple[str, dict]] = {
    "reacher_single": ("reacher", {"single_target": True}),
    "gripper_single": ("gripper", {"object_range": (0.25, 0.25)}),
}


def base_task(name: str) -> tuple[str, dict]:
    """``(registered task, task options)`` of a grid task name (a Table 3.1 domain or a :data:`TASK_VARIANTS` key)."""
    return TASK_VARIANTS.get(name, (name, {}))


# Issue 17's candidate batch-norm fixes as method options: batch norm on hidden-layer inputs only, V'(s') with batch
# statistics (of s' alone, or of one forward over [s; s']), mixed real/imagined minibatches (10:1).
_BN_FIX_OPTIONS = {"bnhidden": {"bn_layers": "hidden"}, "bntrain": {"bn_target_mode": "train"},
                   "bnjoint": {"bn_target_mode": "joint"}, "mix": {"mix_minibatches": True}}


def mb_method(name: str) -> tuple[str, str, dict, dict]:
    """``(mb_loop.MB_METHODS label, model, MBNAFConfig overrides, NAFConfig overrides)`` of an Algorithm 2
    method name ``<base>[-<option>...]``: base ``naf`` (NAF alone with the model-based hyperparameters, Table
    3.3's "-") or ``<label>-<model>`` (e.g. ``imr-tvlg``, ``ilqg_0.5-true``); options ``off<N>`` (imagination
    switched off after N episodes, 3.3.3), ``bn0`` (batch norm off, against 3.3.2's fixed "on"), the batch-norm
    fixes of issue 17 (``bnhidden``, ``bntrain``, ``bnjoint``, ``mix``: :data:`_BN_FIX_OPTIONS`) and, for TVLG,
    ``gmm`` (Levine & Abbeel 2014's GMM prior on the fit, ``common.tvlg``; ours, not in the thesis)."""
    from common.tvlg import TVLGConfig
    from papers.naf_icml16.imagination import MODELS
    from papers.naf_icml16.mb_loop import MB_METHODS

    parts = name.split("-")
    if parts[0] == "naf":
        label, model, opts = "naf_mb", "true", parts[1:]  # no model is used (rollout_length 0, no iLQG episodes)
    elif len(parts) >= 2 and parts[0] in MB_METHODS and parts[1] in MODELS:
        label, model, opts = parts[0], parts[1], parts[2:]
    else:
        raise ConfigError(f"unknown Algorithm 2 method {name!r}: 'naf' or '<label>-<model>' with label in "
                          f"{list(MB_METHODS)} and model in {list(MODELS)}, then options -off<N>, -bn0, -gmm")
    mb, agent = {}, {}
    for o in opts:
        if o.startswith("off") and o[3:].isdigit():
            mb["imagination_off_episode"] = int(o[3:])
        elif o == "bn0":
            agent["batch_norm"] = False
        elif o in _BN_FIX_OPTIONS:  # issue 17's candidate batch-norm fixes (NAFConfig / MBNAFConfig options)
            (mb if o == "mix" else agent).update(_BN_FIX_OPTIONS[o])
        elif o == "gmm" and model == "tvlg":  # ("naf" runs model "true")
            mb["tvlg"] = TVLGConfig(prior="gmm")
        else:
            raise ConfigError(f"unknown option {o!r} in Algorithm 2 method {name!r}; known: off<N>, bn0, "
                              f"{', '.join(_BN_FIX_OPTIONS)}, gmm (TVLG only)")
    return label, model, mb, agent


def run_mb_one(task: str, seed: int, method: str, agent_overrides: Mapping[str, Any], mb_overrides: Mapping[str, Any],
               loop_cfg: LoopConfig, run_dir: str | Path, resume: bool, record: Mapping[str, Any],
               meta: dict | None = None) -> dict:
    """One Algorithm 2 run: ``task`` a Table 3.1 domain or a :data:`TASK_VARIANTS` name, ``method`` as :func:`mb_method`."""
    from papers.naf_icml16.mb_loop import run_mb

    label, model, mb_over, agent_over = mb_method(method)
    base, task_kwargs = base_task(task)
    return run_mb(base, seed, label, model, {**agent_over, **agent_overrides}, {**mb_over, **mb_overrides}, loop_cfg,
                  run_dir, resume,
                  {**record, "grid_task": task}, meta=meta, task_kwargs=task_kwargs)


def run_mb_cell(cell: Cell, budget: str, run_dir: Path, resume: bool) -> None:
    """The sweep's entry point for Algorithm 2 cells (fig_3_4, table_3_3); overrides ``agent.*``, ``mb.*``, ``loop.*``."""
    over = dict(cell.overrides_dict)
    mb = {k[3:]: v for k, v in over.items() if k.startswith("mb.")}
    _, agent, loop = split_overrides({k: v for k, v in over.items() if not k.startswith("mb.")})
    run_mb_one(cell.task, cell.seed, cell.method, agent, mb, replace(LoopConfig(), loop), run_dir, resume,
               {"paper": cell.paper, "experiment": cell.experiment, "budget": budget},
               meta={"command": f"python -m common.sweep {cell.experiment} --budget {budget}"})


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
    h = tasks.spec(base_task(task)[0]).horizon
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
# Local grids of the learning experiments run 5 seeds (issue 15: a verdict needs intervals over at least 5;
# the committed results of earlier sessions have 3). The thesis's own seed counts are not given for chapter 3.
LOCAL_SEEDS = (0, 1, 2, 3, 4)
_TABLE_3_2_GRIDS = {
    "smoke": _grid("smoke", ("cartpole",), ("ddpg", "naf"), (0,)),
    "local": _grid("local", _LOCAL_TASKS, ("ddpg", "naf"), LOCAL_SEEDS),
    "paper": _grid("paper", TASKS, ("ddpg", "naf"), (0, 1, 2, 3, 4)),
}

# Fig. 3.3: canada2d, where NAF-P helped; "did not make a significant difference on the other
# domains" -> reacher and peg too at the paper budget, with DDPG (the figure's reference line).
# NAF-P switches on at env step 50,000 (Fig. 3.3), so the local budget runs 70,000 steps (467
# episodes: 20,000 with the precision noise) of canada2d, NAF and NAF-P only (DDPG has no canada2d run locally).
_FIG_3_3_GRIDS = {
    "smoke": _grid("smoke", ("canada2d",), ("naf", "naf_p"), (0,), overrides={"agent.precision_start": 300}),
    "local": Grid(("canada2d",), ("naf", "naf_p"), LOCAL_SEEDS,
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
    # one seed per point: a hyperparameter search that picks the sweep point, not a verdict (those come from
    # table_3_2's seeds at the chosen point)
    "local": _grid("local", ("cartpole",), tuple(_SWEEP), (0,), method_overrides=_SWEEP),
    "paper": _grid("paper", TASKS, tuple(_SWEEP), (0, 1, 2), method_overrides=_SWEEP),
}

# Fig. 3.4 (Algorithm 2). Local: the single-target reacher (3.3.3), where all three models apply and one
# plain-NAF baseline serves them all: NAF 200 episodes, imagination runs 60 (each of their env steps costs
# I * (l + 1) = 55 NAF updates: ~0.19 s per step on this VM, two runs sharing it). Paper: 1,000 episodes of the single-target reacher and
# gripper (the thesis's x-axis is not given; Table 3.3's reacher converges within 740), 5 seeds, with the
# iLQG-mixing columns of Fig. 3.4a.
_MB_SMOKE = {**_SMOKE, "loop.total_steps": 700, "loop.eval_every": 350}


def _episodes(task: str, n: int) -> dict:
    return {"loop.total_steps": n * tasks.spec(base_task(task)[0]).horizon}


# "imr-tvlg-off20": imagination off after 20 episodes (3.3.3's switch-off; 20 is ours, chosen after the local
# imr runs' Q estimates turned positive -- impossible with rewards <= 0 -- from about episode 25). "-bn0":
# batch norm off (a diagnostic against 3.3.2's fixed "on": with it, plain NAF's Q diverged after ~60k updates).
# Fig. 3.4a's iLQG-mixing columns and the NN model run with batch norm off only (with it, every imagination run's
# Q diverged within 20-30 episodes), iLQG-0.5 for 100 episodes (one iLQG plan of 10 iterations costs ~15 s here,
# half the episodes plan). "-gmm": TVLG under Levine & Abbeel 2014's GMM prior (ours, common.tvlg), added after the
# prior-free fit's one-step error came out at 2-5x "no change".
_FIG_3_4_LOCAL_EPISODES = {"naf": 200, "imr-true": 60, "imr-tvlg": 60, "imr-tvlg-off20": 60,
                           "naf-bn0": 200, "imr-true-bn0": 60, "imr-tvlg-bn0": 60, "imr-nn-bn0": 60,
                           "ilqg_0.5-true-bn0": 100, "imr_ilqg_0.5-true-bn0": 60, "imr-tvlg-gmm-bn0": 60}
_FIG_3_4_GRIDS = {
    "smoke": Grid(("reacher_single",), ("naf", "imr-true", "imr-tvlg"), (0,), overrides=_MB_SMOKE),
    "local": Grid(("reacher_single",), tuple(_FIG_3_4_LOCAL_EPISODES), LOCAL_SEEDS,
                  task_overrides={"reacher_single": {**loop_overrides("local", "reacher_single"), "loop.eval_every": 500}},
                  method_overrides={m: _episodes("reacher_single", n) for m, n in _FIG_3_4_LOCAL_EPISODES.items()}),
    "paper": Grid(("reacher_single", "gripper_single"),
                  ("naf", "ilqg_0.5-true", "imr-true", "imr_ilqg_0.5-true", "imr-tvlg", "imr_ilqg_0.5-tvlg", "imr-nn"),
                  (0, 1, 2, 3, 4),
                  task_overrides={t: {**loop_overrides("paper", t), **_episodes(t, 1_000)}
                                  for t in ("reacher_single", "gripper_single")},
                  exclude=(("gripper_single", "ilqg_0.5-true"), ("gripper_single", "imr_ilqg_0.5-true"))),
}
# Issue 17 item 1: plain batch-normed NAF (Algorithm 2's "naf" cell of fig_3_4: 3.3.2's fixed batch norm, the
# model-based hyperparameters, no model) with each candidate fix, the batch-norm diagnostics logged in every run.
# Local: fig_3_4's 200 episodes of the single-target reacher (30,000 steps, 150,000 updates; the unfixed runs'
# q_mean turned positive at 57k-90k updates).
BN_FIX_METHODS = ("naf", "naf-bnhidden", "naf-bntrain", "naf-bnjoint")
_DIAG_BN = {"agent.bn_diagnostics": True}
_DIAG_BN_GRIDS = {
    "smoke": Grid(("reacher_single",), BN_FIX_METHODS, (0,), overrides={**_MB_SMOKE, **_DIAG_BN}),
    "local": Grid(("reacher_single",), BN_FIX_METHODS, LOCAL_SEEDS, overrides=_DIAG_BN,
                  task_overrides={"reacher_single": {**loop_overrides("local", "reacher_single"), "loop.eval_every": 500,
                                                     **_episodes("reacher_single", 200)}}),
    "paper": Grid(("reacher_single",), BN_FIX_METHODS, (0, 1, 2, 3, 4), overrides=_DIAG_BN,
                  task_overrides={"reacher_single": {**loop_overrides("paper", "reacher_single"),
                                                     **_episodes("reacher_single", 1_000)}}),
}
# Table 3.3: true dynamics, MPC exploration (3.3.2 "we therefore run iLQG with replanning"; replanning
# every 10 steps over a 20-step plan: ours, the thesis gives neither). Local: the two cheapest columns ("-" and
# "ImR") on the random-target reacher, batch norm off (with it on, fig_3_4's imagination runs' Q diverged within
# 20-30 episodes); NAF 300 episodes, ImR 100.
_MPC = {"mb.ilqg_replan_every": 10}
_TABLE_3_3_METHODS = ("naf", "ilqg_0.5-true", "imr-true", "imr_ilqg_0.5-true", "imr_ilqg_1-true")
_TABLE_3_3_GRIDS = {
    "smoke": Grid(("reacher",), ("naf", "imr-true"), (0,), overrides=_MB_SMOKE),
    "local": Grid(("reacher",), ("naf-bn0", "imr-true-bn0"), LOCAL_SEEDS,
                  task_overrides={"reacher": loop_overrides("local", "reacher")},
                  method_overrides={"naf-bn0": _episodes("reacher", 300), "imr-true-bn0": _episodes("reacher", 100)}),
    "paper": _grid("paper", ("reacher", "canada2d", "cheetah"), _TABLE_3_3_METHODS, (0, 1, 2, 3, 4),
                   method_overrides={m: _MPC for m in _TABLE_3_3_METHODS if "ilqg" in m}),
}
# Table 3.3 (best test reward, episodes to within 5% of it): "-", "0.5", "ImR", "ImR,0.5", "ImR,1".
_TABLE_3_3 = {"reacher": ((-0.488, 740), (-0.449, 670), (-0.448, 450), (-0.426, 430), (-0.548, 90)),
              "canada2d": ((-6.23, 1970), (-6.23, 1580), (-5.89, 570), (-5.88, 140), (-12.0, 210)),
              "cheetah": ((7.00, 580), (7.10, 1080), (7.36, 590), (7.29, 740), (6.43, 390))}
TABLE_3_3_NUMBERS = {(t, m): {"best_return": b, "episodes_to_within": e}
                     for t, row in _TABLE_3_3.items() for m, (b, e) in zip(_TABLE_3_3_METHODS, row, strict=True)}

# Fig. 3.7 (asynchronous NAF, 3.4.1): 1, 2, 4 workers on the 7-DoF reacher. Local: the robots' own rates
# (20 Hz collectors, trainer at most 100 updates/s, time_scale 1), 30,000 updates (5 minutes), 5 seeds; run
# one cell at a time (--workers 1: the rates are wall-clock rates). Paper: 3 x longer, 5 seeds.
_ASYNC_LOCAL = {"async.time_scale": 1.0, "async.total_updates": 30_000, "async.eval_every": 1_500,
                "async.eval_episodes": 5, "async.checkpoint_every": 15_000}
_FIG_3_7_GRIDS = {
    "smoke": Grid(("reacher7dof",), ("w1", "w2"), (0,),
                  overrides={"async.time_scale": 10.0, "async.total_updates": 400, "async.learning_starts": 200,
                             "async.eval_every": 200, "async.eval_episodes": 2, "async.progress_every_s": 0.0}),
    "local": Grid(("reacher7dof",), ("w1", "w2", "w4"), LOCAL_SEEDS, overrides=_ASYNC_LOCAL),
    "paper": Grid(("reacher7dof",), ("w1", "w2", "w4"), (0, 1, 2, 3, 4),
                  overrides={**_ASYNC_LOCAL, "async.total_updates": 90_000, "async.checkpoint_every": 30_000}),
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
    "fig_3_4": Experiment(
        name="fig_3_4", paper="naf_icml16", run_fn="papers.naf_icml16.experiments:run_mb_cell",
        grids=_FIG_3_4_GRIDS, metric=Metric("best_and_episodes_to_within", source="Fig. 3.4"),
        description="Fig. 3.4: Algorithm 2 on single-target reacher / gripper: NAF vs iLQG mixing vs "
                    "imagination rollouts (true, TVLG, NN models)"),
    "diag_bn": Experiment(
        name="diag_bn", paper="naf_icml16", run_fn="papers.naf_icml16.experiments:run_mb_cell",
        grids=_DIAG_BN_GRIDS, metric=Metric("best_and_episodes_to_within", source="Fig. 3.4"),
        description="Issue 17: plain batch-normed NAF (Algorithm 2, no model) with the candidate batch-norm fixes "
                    "(hidden-layer BN, V'(s') in train / joint mode), BN diagnostics logged"),
    "fig_3_7": Experiment(
        name="fig_3_7", paper="naf_icml16", run_fn="papers.naf_icml16.async_naf:run_cell",
        grids=_FIG_3_7_GRIDS, metric=Metric("best_and_episodes_to_within", source="Fig. 3.7"),
        description="Fig. 3.7: asynchronous NAF with 1, 2, 4 collector processes on the 7-DoF reacher "
                    "(python -m papers.naf_icml16.async_naf plots it)"),
    "table_3_3": Experiment(
        name="table_3_3", paper="naf_icml16", run_fn="papers.naf_icml16.experiments:run_mb_cell",
        grids=_TABLE_3_3_GRIDS, metric=Metric("best_and_episodes_to_within", source="Table 3.3"),
        paper_numbers=TABLE_3_3_NUMBERS,
        description="Table 3.3: best-case model-based acceleration with true dynamics (MPC exploration)"),
}
