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
only (README, "What we ran"). A cell's method is a typed :class:`common.methods.Method` of
:data:`ALGORITHM_1` (Algorithm 1, DDPG, the sweep points) or :data:`ALGORITHM_2` (Algorithm 2);
:data:`METHODS` holds both for single runs. A cell's overrides are the CLI's flags as flat keys
``<group>.<field>``: ``naf.*`` (:class:`NAFConfig`), ``ddpg.*``, ``mb.*`` (``MBNAFConfig``) and
``loop.*`` (:class:`common.loop.LoopConfig`).
"""

from __future__ import annotations

import dataclasses
import functools
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from common import methods, tasks
from common.config import ConfigError
from common.ddpg import ddpg_config
from common.experiments import run_ddpg_cfg
from common.loop import LoopConfig, flat_obs, run
from common.methods import Method, lookup
from common.sweep import Cell, Experiment, Grid, Metric
from papers.naf_icml16 import async_naf, hparams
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


# ----------------------------------------------------------------------------- methods
def _run_naf(task: str, seed: int, configs: Mapping[str, Any], run_dir: str | Path, resume: bool,
             record: Mapping[str, Any], meta: dict | None = None, *, method: str) -> dict:
    """One NAF / NAF-P run (Algorithm 1) of ``task`` into ``run_dir`` (resumable); returns the last metrics row."""
    cfg = configs["naf"]
    probe = tasks.make(task, seed=seed)
    obs_dim, act_dim = flat_obs(probe.reset(seed=seed)[0]).shape[0], probe.action_space.shape[0]
    probe.close()
    rec = {**record, "task": task, "method": method, "agent": cfg}
    agent = NAF(cfg, obs_dim, act_dim)  # its metric_names: METRIC_NAMES, plus the BN diagnostics if asked for
    return run(agent, lambda s: tasks.make(task, seed=s), configs["loop"], run_dir, seed,
               rec, agent.metric_names, resume=resume, name=f"{task}/{method}/seed{seed}", meta=meta)


def _run_ddpg(task: str, seed: int, configs: Mapping[str, Any], run_dir: str | Path, resume: bool,
              record: Mapping[str, Any], meta: dict | None = None) -> dict:
    """One DDPG run (the comparison, preset ``ch3``) of ``task``."""
    return run_ddpg_cfg(task, seed, hparams.DDPG_PRESET, configs["ddpg"], configs["loop"], run_dir, resume, record, meta)


def _naf_presets(task: str, *, method: str) -> dict:
    return {"naf": hparams.naf_config(method), "loop": LoopConfig()}


def _ddpg_presets(task: str) -> dict:  # the DDPG fields of the default sweep point (hparams.ddpg_overrides)
    return {"ddpg": ddpg_config(hparams.DDPG_PRESET, **hparams.ddpg_overrides(*hparams.default_point())),
            "loop": LoopConfig()}


def _algorithm_1() -> dict[str, Method]:
    """NAF, NAF-P and DDPG at the default sweep point, and every point of the 3.3.1 sweep for NAF and DDPG."""
    out = {m: Method(m, functools.partial(_run_naf, method=m), functools.partial(_naf_presets, method=m), doc, tasks=TASKS)
           for m, doc in (("naf", "NAF (Algorithm 1)"), ("naf_p", "NAF-P: precision-term exploration (3.1.1)"))}
    out["ddpg"] = Method("ddpg", _run_ddpg, _ddpg_presets, "DDPG, the comparison (preset ch3)", tasks=TASKS)
    for bn, lr, noise in hparams.sweep_points():
        for algo, fields in (("naf", hparams.naf_overrides(bn, lr, noise)), ("ddpg", hparams.ddpg_overrides(bn, lr, noise))):
            name = _point_name(algo, bn, lr, noise)
            out[name] = out[algo].variant(name, f"{algo} at a 3.3.1 sweep point", **{algo: fields})
    return out


def _point_name(algo: str, bn: bool, lr: float, noise: float) -> str:
    return f"{algo}-bn{int(bn)}-lr{lr:g}-noise{noise:g}"


# Task variants of 3.3.3 ("single-target variants of two of the manipulation tasks"): grid task name ->
# (registered task, its options).
TASK_VARIANTS: dict[str, tuple[str, dict]] = {
    "reacher_single": ("reacher", {"single_target": True}),
    "gripper_single": ("gripper", {"object_range": (0.25, 0.25)}),
}
MB_TASKS = (*TASKS, *TASK_VARIANTS)


def base_task(name: str) -> tuple[str, dict]:
    """``(registered task, task options)`` of a grid task name (a Table 3.1 domain or a :data:`TASK_VARIANTS` key)."""
    return TASK_VARIANTS.get(name, (name, {}))


def _run_alg2(task: str, seed: int, configs: Mapping[str, Any], run_dir: str | Path, resume: bool,
              record: Mapping[str, Any], meta: dict | None = None, *, label: str) -> dict:
    """One Algorithm 2 run: ``task`` a Table 3.1 domain or a :data:`TASK_VARIANTS` name, ``label`` a thesis label
    (``mb_loop.MB_METHODS``), the model ``configs["mb"].model``."""
    from papers.naf_icml16.mb_loop import run_mb_cfg

    base, task_kwargs = base_task(task)
    return run_mb_cfg(base, seed, label, configs["mb"], configs["naf"], configs["loop"], run_dir, resume,
                      {**record, "grid_task": task}, meta=meta, task_kwargs=task_kwargs)


def _alg2_presets(task: str, *, label: str, model: str) -> dict:
    """NAF with the model-based hyperparameters (3.3.2), Algorithm 2's settings of ``label`` on ``task``."""
    from papers.naf_icml16.mb_loop import mb_agent_config, mb_config

    return {"naf": mb_agent_config(), "mb": mb_config(label, base_task(task)[0], model=model), "loop": LoopConfig()}


# The batch-norm readings, each relative to the first one we ran (batch norm on every layer's input, V'(s') in
# eval mode): "bneval" that reading itself (bn_target_mode "train" is the default: RESULTS.md, batch-normed NAF);
# batch norm on hidden-layer inputs only; V'(s') with batch statistics (of s' alone, or of one forward over [s; s']);
# the author's rllab++ code (its placement, eval-mode targets); mixed real/imagined minibatches (10:1).
_EVAL = {"bn_target_mode": "eval"}
BN_FIXES = {"bneval": {"naf": _EVAL}, "bnhidden": {"naf": {"bn_layers": "hidden", **_EVAL}},
            "bntrain": {"naf": {"bn_target_mode": "train"}}, "bnjoint": {"naf": {"bn_target_mode": "joint"}},
            "bnrllab": {"naf": {"bn_layers": "rllab", **_EVAL}}, "mix": {"mb": {"mix_minibatches": True}}}


def _algorithm_2() -> dict[str, Method]:
    """Algorithm 2's methods: ``<label>-<model>`` for every thesis label (``mb_loop.MB_METHODS``) and model
    (``imagination.MODELS``; NAF alone, ``naf_mb``, with the true model, which it never calls), each also with batch
    norm off (``-bn0``, against 3.3.2's fixed "on"); the grids' variants (imagination off after 20 episodes, 3.3.3;
    TVLG under Levine & Abbeel 2014's GMM prior, ``common.tvlg``, or fitted to the last 20 real episodes, ``-pool20``;
    the batch-norm readings, :data:`BN_FIXES`); and
    the grids' short names ``naf[-<variant>]`` for ``naf_mb-true[-<variant>]`` (Table 3.3's "-")."""
    from common.tvlg import TVLGConfig
    from papers.naf_icml16.imagination import MODELS
    from papers.naf_icml16.mb_loop import MB_METHODS

    out: dict[str, Method] = {}
    for label in MB_METHODS:
        for model in (("true",) if label == "naf_mb" else MODELS):
            name = f"{label}-{model}"
            out[name] = Method(name, functools.partial(_run_alg2, label=label),
                               functools.partial(_alg2_presets, label=label, model=model),
                               f"Algorithm 2: {label} with the {model} model", tasks=MB_TASKS)
    no_bn = {"naf": {"batch_norm": False}}
    for name in list(out):
        out[f"{name}-bn0"] = out[name].variant(f"{name}-bn0", out[name].doc + ", batch norm off", **no_bn)
    gmm = {"mb": {"tvlg": TVLGConfig(prior="gmm")}}
    for name, base, changes in (("imr-tvlg-off20", "imr-tvlg", {"mb": {"imagination_off_episode": 20}}),
                                ("imr-tvlg-gmm", "imr-tvlg", gmm), ("imr-tvlg-gmm-bn0", "imr-tvlg-bn0", gmm),
                                ("imr-tvlg-pool20", "imr-tvlg", {"mb": {"tvlg": TVLGConfig(pool_episodes=20)}}),
                                # each TVLG fit also at l = 5 (Fig. 3.4's gripper length)
                                *((f"{b}-l5", b, {"mb": {"rollout_length": 5}})
                                  for b in ("imr-tvlg", "imr-tvlg-gmm", "imr-tvlg-pool20")),
                                *((f"{b}-{f}", b, c) for b in ("naf_mb-true", "imr-true", "imr-tvlg")
                                  for f, c in BN_FIXES.items() if f != "mix" or b != "naf_mb-true")):
        out[name] = out[base].variant(name, f"{out[base].doc}, {name[len(base) + 1:]}", **changes)
    for name in [n for n in out if n.startswith("naf_mb-true")]:
        short = "naf" + name[len("naf_mb-true"):]
        out[short] = dataclasses.replace(out[name], name=short)
    return out


ALGORITHM_1 = _algorithm_1()
ALGORITHM_2 = _algorithm_2()
"""The grids of Algorithm 2 (fig_3_4, table_3_3, diag_bn) use these names; their ``naf`` is NAF alone in Algorithm 2."""
METHODS: dict[str, Method] = {**ALGORITHM_1, **{k: v for k, v in ALGORITHM_2.items() if not k.startswith("naf-")
                                                and k != "naf"}}
"""The chapter's methods for a single run and the API: Algorithm 1 (``naf``, ``naf_p``, ``ddpg``, the 3.3.1 sweep
points) and Algorithm 2 by its long names (``naf_mb-true`` is its NAF alone)."""


def run_one(task: str, seed: int, algo: str, agent_overrides: Mapping[str, Any], loop_cfg: LoopConfig,
            run_dir: str | Path, resume: bool, record: Mapping[str, Any], meta: dict | None = None) -> dict:
    """One Algorithm-1 run of ``algo`` (``naf``, ``naf_p``, ``ddpg`` or a sweep point) with the agent's field overrides."""
    m = lookup(ALGORITHM_1, algo, "chapter-3")
    cfgs = {**m.resolve(task, {next(iter(m.configs(task))): agent_overrides}), "loop": loop_cfg}
    return m.run(task, seed, cfgs, run_dir, resume, record, meta)


def run_cell(cell: Cell, budget: str, run_dir: Path, resume: bool) -> None:
    """The sweep's entry point for Algorithm-1 cells (table_3_2, fig_3_3, sweep_3_3_1)."""
    methods.run_cell(ALGORITHM_1, cell, budget, run_dir, resume)


def run_mb_cell(cell: Cell, budget: str, run_dir: Path, resume: bool) -> None:
    """The sweep's entry point for Algorithm 2 cells (fig_3_4, table_3_3, diag_bn)."""
    methods.run_cell(ALGORITHM_2, cell, budget, run_dir, resume)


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
# Local grids of the learning experiments run 5 seeds (a verdict needs intervals over at least 5;
# some committed results have 3). The thesis's own seed counts are not given for chapter 3.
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
    "smoke": _grid("smoke", ("canada2d",), ("naf", "naf_p"), (0,), overrides={"naf.precision_start": 300}),
    "local": Grid(("canada2d",), ("naf", "naf_p"), LOCAL_SEEDS,
                  task_overrides={"canada2d": {**loop_overrides("local", "canada2d"), "loop.total_steps": 70_000}}),
    "paper": _grid("paper", ("canada2d", "reacher", "peg"), ("ddpg", "naf", "naf_p"), (0, 1, 2, 3, 4)),
}


SWEEP_METHODS = tuple(_point_name(a, *pt) for pt in hparams.sweep_points() for a in ("naf", "ddpg"))  # the 36 points
_SWEEP_GRIDS = {
    "smoke": _grid("smoke", ("cartpole",), SWEEP_METHODS[:2], (0,)),
    # one seed per point: a hyperparameter search that picks the sweep point, not a verdict (those come from
    # table_3_2's seeds at the chosen point)
    "local": _grid("local", ("cartpole",), SWEEP_METHODS, (0,)),
    "paper": _grid("paper", TASKS, SWEEP_METHODS, (0, 1, 2)),
}

# Table 3.2 beyond one sweep point. Screening (screen_3_2): the 3.3.1 sweep at two values of each
# of its three dimensions (batch norm off / on x Adam lr 1e-4 / 1e-3 x OU sigma 0.1 / 0.3: 8 points; lr 1e-2 and
# sigma 1.0, the sweep's extremes, cut), NAF and DDPG, on reacher, peg, cartpole and on cheetah and walker2d (the
# thesis's two domains where DDPG wins), 2 seeds at half the local episodes. papers.naf_icml16.best_points then
# picks each (domain, algorithm)'s best point from the screening's report (results/bn_diagnosis_and_screen/screen_3_2_best.json),
# and table_3_2_best runs those points at the local budget with LOCAL_SEEDS.
SCREEN_POINTS = tuple((bn, lr, noise) for bn in (False, True) for lr in (1e-4, 1e-3) for noise in (0.1, 0.3))
SCREEN_METHODS = tuple(_point_name(a, *pt) for a in ("naf", "ddpg") for pt in SCREEN_POINTS)
SCREEN_TASKS = ("reacher", "peg", "cartpole", "cheetah", "walker2d")
SCREEN_SEEDS = (0, 1)


def _screen_overrides(task: str) -> dict:
    """Half the local episodes of ``task`` (cartpole, peg 100; the others 150), evaluations every 10 as there."""
    h = tasks.spec(task).horizon
    n = _LOCAL_EPISODES.get(task, _LOCAL_DEFAULT_EPISODES) // 2
    return {**loop_overrides("local", task), "loop.total_steps": n * h}


_SCREEN_GRIDS = {
    "smoke": _grid("smoke", ("cartpole",), SCREEN_METHODS[:2], (0,)),
    "local": Grid(SCREEN_TASKS, SCREEN_METHODS, SCREEN_SEEDS,
                  task_overrides={t: _screen_overrides(t) for t in SCREEN_TASKS}),
    "paper": _grid("paper", SCREEN_TASKS, SCREEN_METHODS, (0, 1)),
}
BEST_POINTS_FILE = Path(__file__).parent / "results" / "bn_diagnosis_and_screen" / "screen_3_2_best.json"


def table_3_2_best_grids(best: Mapping[str, Mapping[str, str]]) -> dict[str, Grid]:
    """Grids of table_3_2_best from ``best`` (task -> {"naf": point method, "ddpg": point method}, the file
    :data:`BEST_POINTS_FILE` that ``papers.naf_icml16.best_points`` writes): each task runs its two chosen points
    only, at the local budget and :data:`LOCAL_SEEDS` (paper: the paper budget, 5 seeds)."""
    unknown = sorted({m for pts in best.values() for m in pts.values()} - set(ALGORITHM_1))
    if unknown or not best:
        raise ConfigError(f"best points {unknown or 'none'}: not methods of ALGORITHM_1 (a 3.3.1 sweep point, "
                          f"e.g. {SCREEN_METHODS[0]!r}); rewrite {BEST_POINTS_FILE.name} with best_points")
    task_list = tuple(best)
    chosen = tuple(dict.fromkeys(m for t in task_list for m in best[t].values()))
    skip = tuple((t, m) for t in task_list for m in chosen if m not in best[t].values())
    return {"smoke": _grid("smoke", task_list[:1], tuple(best[task_list[0]].values()), (0,)),
            "local": _grid("local", task_list, chosen, LOCAL_SEEDS, exclude=skip),
            "paper": _grid("paper", task_list, chosen, (0, 1, 2, 3, 4), exclude=skip)}


def table_3_2_best_numbers(best: Mapping[str, Mapping[str, str]]) -> dict:
    """Table 3.2's numbers keyed by the chosen point methods (the thesis reports each domain's best point)."""
    return {(t, m): TABLE_3_2_NUMBERS[(t, algo)] for t, pts in best.items() for algo, m in pts.items()
            if (t, algo) in TABLE_3_2_NUMBERS}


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
                           "ilqg_0.5-true-bn0": 100, "imr_ilqg_0.5-true-bn0": 60, "imr-tvlg-gmm-bn0": 60,
                           # batch norm on, at its fixed default: the three TVLG fits at l = 10 and 5
                           "imr-tvlg-gmm": 60, "imr-tvlg-pool20": 60,
                           "imr-tvlg-l5": 60, "imr-tvlg-gmm-l5": 60, "imr-tvlg-pool20-l5": 60}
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
# Plain batch-normed NAF (Algorithm 2's "naf" cell of fig_3_4: 3.3.2's fixed batch norm, the
# model-based hyperparameters, no model) under each batch-norm reading of BN_FIXES ("naf-bneval": the first reading we
# ran, the cell named "naf" in fig_3_4's first runs), the batch-norm diagnostics logged in every run.
# Local: fig_3_4's 200 episodes of the single-target reacher (30,000 steps, 150,000 updates; the unfixed runs'
# q_mean turned positive at 57k-90k updates).
BN_FIX_METHODS = ("naf-bneval", "naf-bnhidden", "naf-bntrain", "naf-bnjoint", "naf-bnrllab")
_DIAG_BN = {"naf.bn_diagnostics": True}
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

# Fig. 3.7 (asynchronous NAF): its methods and grids are async_naf.METHODS and async_naf.GRIDS, next to the
# plot that reads its runs.


def _experiment(name: str, grids: dict[str, Grid], source: str, description: str, run: str = "experiments:run_cell",
                methods: Mapping[str, Method] = ALGORITHM_1, **kw) -> Experiment:
    """A chapter-3 experiment: cells of ``methods`` run by ``papers.naf_icml16.<run>``, scored by Table 3.2's measures."""
    return Experiment(name=name, paper="naf_icml16", run_fn=f"papers.naf_icml16.{run}", methods=methods, grids=grids,
                      metric=Metric("best_and_episodes_to_within", source=source), description=description, **kw)


_ALG2 = {"run": "experiments:run_mb_cell", "methods": ALGORITHM_2}


def _table_3_2_best() -> tuple[Experiment, ...]:
    """table_3_2_best, once the screening's choice (:data:`BEST_POINTS_FILE`) is committed; before it, none."""
    if not BEST_POINTS_FILE.exists():
        return ()
    try:
        best = json.loads(BEST_POINTS_FILE.read_text())["best"]
    except (ValueError, KeyError, TypeError) as e:
        raise ConfigError(f"{BEST_POINTS_FILE}: not a best_points file ({type(e).__name__}: {e}); rewrite it with "
                          "python -m papers.naf_icml16.best_points SCREEN_CSV --out FILE") from e
    return (_experiment("table_3_2_best", table_3_2_best_grids(best), "Table 3.2", "Table 3.2 at each domain's best "
                        "point of the screen_3_2 sweep", paper_numbers=table_3_2_best_numbers(best)),)


EXPERIMENTS = {e.name: e for e in (
    _experiment("table_3_2", _TABLE_3_2_GRIDS, "Table 3.2", "Table 3.2: NAF vs DDPG (2x200 ReLU, I = 5) at one sweep "
                "point (BN off, lr 1e-3, noise 0.3)", paper_numbers=TABLE_3_2_NUMBERS),
    _experiment("fig_3_3", _FIG_3_3_GRIDS, "Table 3.2",
                "Fig. 3.3: NAF vs NAF-P (precision-term OU innovations from step 50,000) vs DDPG"),
    _experiment("sweep_3_3_1", _SWEEP_GRIDS, "Table 3.2",
                "3.3.1 sweep: batch norm x Adam lr {1e-4, 1e-3, 1e-2} x noise {0.1, 0.3, 1.0}"),
    _experiment("screen_3_2", _SCREEN_GRIDS, "Table 3.2", "the 3.3.1 sweep reduced to 8 points (batch norm x "
                "lr {1e-4, 1e-3} x noise {0.1, 0.3}), NAF and DDPG, 2 seeds at half the local episodes"),
    *_table_3_2_best(),
    _experiment("fig_3_4", _FIG_3_4_GRIDS, "Fig. 3.4", "Fig. 3.4: Algorithm 2 on single-target reacher / gripper: NAF "
                "vs iLQG mixing vs imagination rollouts (true, TVLG, NN models)", **_ALG2),
    _experiment("diag_bn", _DIAG_BN_GRIDS, "Fig. 3.4", "plain batch-normed NAF (Algorithm 2, no model) under "
                "each batch-norm reading (V'(s') in eval / train / joint mode, hidden-layer BN, rllab++'s placement), "
                "BN diagnostics logged",
                **_ALG2),
    _experiment(async_naf.EXPERIMENT, async_naf.GRIDS, "Fig. 3.7", "Fig. 3.7: asynchronous NAF with 1, 2, 4 collector "
                "processes on the 7-DoF reacher (python -m papers.naf_icml16.async_naf plots it)", run="async_naf:run_cell",
                methods=async_naf.METHODS),
    _experiment("table_3_3", _TABLE_3_3_GRIDS, "Table 3.3", "Table 3.3: best-case model-based acceleration with true "
                "dynamics (MPC exploration)", paper_numbers=TABLE_3_3_NUMBERS, **_ALG2),
)}
