"""The learning tests' configurations, and the measurement behind their margins.

``verify/test_loop.py``, ``test_naf_train.py`` and ``test_qprop_train.py`` assert that a learner
got better on a real task. A short run's curve differs between CPU models (float rounding in XLA's
kernels, amplified by training), so each assertion uses a statistic that is robust to
that (the best of the last k evaluations, a mean over the last iterations) and a threshold set
from this measurement: every case below, for 5 seeds, under this CPU's own instruction set and
under XLA's SSE4.2 code (``--xla_cpu_max_isa=SSE4_2``, what an older or different CPU runs).

    python -m verify.margins                       # all cases x seeds 0-4 x {native, SSE4_2}
    python -m verify.margins --cases ddpg --seeds 0,1
    python -m verify.margins --one ddpg --seed 3 --isa SSE4_2 --out DIR   # one run (used internally)

Writes ``verify/results/learning_margins.csv``: one row per (case, isa, seed) with the statistic
each test asserts on and whether today's assertion holds. Each run is its own process, since XLA
reads its flags when JAX starts.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
OUT_CSV = REPO / "verify" / "results" / "learning_margins.csv"
ISAS = ("native", "SSE4_2")


@dataclass(frozen=True)
class Case:
    """One learning test: how to run a seed into a folder, and the statistics its assertion reads."""

    name: str
    run: Callable[[int, Path], None]
    stats: Callable[[dict], dict]
    holds: Callable[[dict], bool]  # the test's assertion on ``stats``
    what: str


def loop_config(base: dict | None = None, **kw):
    """A ``LoopConfig`` with the fields ``base``, then ``kw``, and no progress lines (every test run's)."""
    from common.config import replace
    from common.loop import LoopConfig

    return replace(LoopConfig(), {"progress_every_s": 0.0, **(base or {}), **kw})


def run_case(case: str, seed: int, d: Path) -> tuple[dict, dict]:
    """Run ``case``'s ``seed`` into the folder ``d``: its metrics columns and the statistics its assertion reads."""
    from common import runs

    CASES[case].run(seed, d)
    m = runs.read_metrics(d / "metrics.csv")
    return m, CASES[case].stats(m)


# ----------------------------------------------------------------------------- DDPG, InvertedPendulum-v5
DDPG_TASK = "InvertedPendulum-v5"


def ddpg_loop(**kw):
    return loop_config(dict(total_steps=6000, learning_starts=500, eval_every=1000, eval_episodes=5, checkpoint_every=1000), **kw)


def ddpg_run(seed: int, d: Path) -> None:
    from common.experiments import run_ddpg

    run_ddpg(DDPG_TASK, seed, "cleanrl", {}, ddpg_loop(), d, False, {"budget": "test"})


def eval_return_stats(m: dict) -> dict:
    """The first and last evaluation returns, and the best of the last three (DDPG's and NAF's statistics)."""
    ev = m["eval_return"]
    return {"first": float(ev[0]), "last": float(ev[-1]), "best_last3": float(ev[-3:].max())}


ddpg_stats = eval_return_stats


def ddpg_holds(s: dict) -> bool:
    return s["best_last3"] > DDPG_FLOOR


# Uniform-random actions score about 5 (common/tasks/README.md), the maximum is 1,000. Measured
# (learning_margins.csv, 5 seeds x {native, SSE4_2}): first evaluation 2.0-16.8, best of the last
# three 56.8-162.6; the final evaluation alone went as low as 52.0 (the old test's "last > 60"
# failed for 4 of the 10 runs).
DDPG_FLOOR = 40.0

# ----------------------------------------------------------------------------- NAF, chapter-3 cartpole
NAF_TASK = "cartpole"


def naf_loop(**kw):
    return loop_config(dict(total_steps=8000, learning_starts=1000, eval_every=1000, eval_episodes=3, checkpoint_every=2000), **kw)


def naf_run(seed: int, d: Path) -> None:
    from papers.naf_icml16.experiments import run_one

    run_one(NAF_TASK, seed, "naf", {}, naf_loop(), d, False, {"budget": "test"})


naf_stats = eval_return_stats


# A uniform-random cartpole agent scores -2.15 (common/tasks/README_ch3.md); NAF's best in Table 3.2
# is -0.604. The first evaluation is before any update. Measured (learning_margins.csv, 5 seeds x
# {native, SSE4_2}): after 8,000 steps the best of the last three beats the first by 0.81-1.10 and
# is -1.01 to -1.33. At 4,000 steps (the old test's length, rows naf_4000_steps) the gain was
# 0.07-1.0: too short for NAF on cartpole (the old test passed on seed 0 of one CPU by luck).
NAF_GAIN = 0.4
NAF_FLOOR = -1.6


def naf_holds(s: dict) -> bool:
    return s["best_last3"] > s["first"] + NAF_GAIN and s["best_last3"] > NAF_FLOOR


# ----------------------------------------------------------------------------- TRPO / Q-Prop, InvertedPendulum-v5
QPROP_SMALL = {"policy_hidden": (32, 32), "critic_hidden": (32, 32), "batch_size": 1000}
# Measured (learning_margins.csv, 5 seeds x {native, SSE4_2}): the first iteration's return 3.7-4.4
# (random level); the mean of the last two after 20 iterations, TRPO 112-302; Q-Prop 43-111 in 9 of
# 10 runs and 8.6 in one (seed 1 under SSE4_2: it had not left the random level). So the Q-Prop test
# averages two seeds (the floor applies to the mean over QPROP_SEEDS), TRPO's one seed suffices.
QPROP_FLOORS = {"trpo-pi": 80.0, "qprop-pi": 20.0}
QPROP_SEEDS = {"trpo-pi": (0,), "qprop-pi": (0, 1)}


def qprop_run_fn(method: str) -> Callable[[int, Path], None]:
    def run(seed: int, d: Path, iters: int = 20) -> None:
        from papers.qprop_ipg import loop
        from papers.qprop_ipg.hparams import ipg_config

        cfg = ipg_config(DDPG_TASK, method, **QPROP_SMALL)
        lcfg = loop.BatchLoopConfig(total_steps=cfg.batch_size * iters, eval_every_iterations=2, eval_episodes=2,
                                    checkpoint_every_iterations=2, progress_every_s=0.0)
        loop.run_ipg(DDPG_TASK, cfg, lcfg, d, seed, {"budget": "test"})

    return run


def qprop_stats(m: dict) -> dict:
    tr = m["train_return"]
    return {"first": float(tr[0]), "last2_mean": float(np.mean(tr[-2:]))}


def qprop_holds_fn(method: str) -> Callable[[dict], bool]:
    """One run's part of the test: it starts at the random level and ends above the floor (the test
    itself applies the floor to the mean over :data:`QPROP_SEEDS`)."""
    return lambda s: s["first"] < 10.0 and s["last2_mean"] > QPROP_FLOORS[method]


# ----------------------------------------------------------------------------- TDM, 7-DoF reacher
TDM_TASK = "reacher7dof"
# The TDM test: the "rlkit" configuration's reacher point (I = 25, Eq. 5.9, ...) with the target networks
# Polyak-averaged after every update (target_every 1, the DDPG paper's rule), so that 3,000 env steps show learning
# (papers/tdm_iclr18/RESULTS.md, "Diagnosis"). The margins below were measured on this configuration.
TDM_METHOD = "tdm_rlkit"
TDM_OVERRIDES = {"agent.target_every": 1}


def tdm_loop(**kw):
    return loop_config(dict(total_steps=3000, learning_starts=1000, eval_every=500, eval_episodes=5, checkpoint_every=1000), **kw)


def tdm_run(seed: int, d: Path) -> None:
    from papers.tdm_iclr18.experiments import run_one, split

    _, parts = split(TDM_OVERRIDES)
    run_one(TDM_TASK, seed, TDM_METHOD, parts, tdm_loop(), d, False, {"budget": "test"})


def tdm_stats(m: dict) -> dict:
    d = m["eval_final_distance"]
    return {"first": float(d[0]), "last": float(d[-1]), "best_last3": float(d[-3:].min())}


# Uniform-random actions end at 0.848 (common/tasks, 10 episodes); the first evaluation is before any update.
# Measured (learning_margins.csv, 5 seeds x {native, SSE4_2}, 397-535 s per run two at a time): the best of the last
# three ends at 0.11-0.33 (native) and 0.13-0.30 (SSE4.2), 0.45-0.79 below the first evaluation (0.73-0.99). The
# ceiling sits 0.17 above the worst run, the gain 0.25 below the smallest.
TDM_CEIL = 0.5
TDM_GAIN = 0.2


def tdm_holds(s: dict) -> bool:
    return s["best_last3"] < TDM_CEIL and s["best_last3"] < s["first"] - TDM_GAIN


CASES = {
    "ddpg": Case("ddpg", ddpg_run, ddpg_stats, ddpg_holds,
                 f"DDPG cleanrl, {DDPG_TASK}, 6,000 steps: best of the last 3 evals > {DDPG_FLOOR}"),
    "naf": Case("naf", naf_run, naf_stats, naf_holds,
                f"NAF, {NAF_TASK}, 8,000 steps: best of the last 3 evals > first + {NAF_GAIN} and > {NAF_FLOOR}"),
    "tdm": Case("tdm", tdm_run, tdm_stats, tdm_holds,
                f"TDM, {TDM_TASK}, 3,000 steps: best of the last 3 final distances < {TDM_CEIL} and < first - {TDM_GAIN}"),
    **{m: Case(m, qprop_run_fn(m), qprop_stats, qprop_holds_fn(m),
               f"{m}, {DDPG_TASK}, 20 iterations of 1,000: mean train return of the last 2 > {QPROP_FLOORS[m]} "
               f"(mean over seeds {QPROP_SEEDS[m]})")
       for m in QPROP_FLOORS},
}


# ----------------------------------------------------------------------------- measurement
def _one(case: str, seed: int, out: Path) -> None:
    """Run one case in this process (XLA_FLAGS already set by the parent) and write its stats as JSON."""
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        _, stats = run_case(case, seed, Path(tmp) / "run")
    stats["seconds"] = round(time.perf_counter() - t0, 1)
    out.write_text(json.dumps(stats))


def xla_flags(isa: str) -> str:
    base = "--xla_cpu_experimental_ynn_fusion_type="  # as verify/conftest.py sets for the tests
    return base if isa == "native" else f"{base} --xla_cpu_max_isa={isa}"


def measure(cases: list[str], seeds: list[int], isas: list[str]) -> list[dict]:
    rows = []
    for case in cases:
        for isa in isas:
            for seed in seeds:
                with tempfile.TemporaryDirectory() as tmp:
                    out = Path(tmp) / "stats.json"
                    env = {**os.environ, "XLA_FLAGS": xla_flags(isa), "MUJOCO_GL": "egl", "PYTHONHASHSEED": "0"}
                    r = subprocess.run([sys.executable, "-m", "verify.margins", "--one", case, "--seed", str(seed),
                                        "--out", str(out)], cwd=REPO, env=env, capture_output=True, text=True)
                    if r.returncode != 0:
                        raise SystemExit(f"{case} seed {seed} ({isa}) failed:\n{r.stderr[-3000:]}")
                    stats = json.loads(out.read_text())
                row = {"case": case, "isa": isa, "seed": seed, **stats, "holds": CASES[case].holds(stats)}
                print(json.dumps(row), flush=True)
                rows.append(row)
    return rows


def write_csv(rows: list[dict], path: Path) -> None:
    from common import runs

    cols = ["case", "isa", "seed", *sorted({k for r in rows for k in r} - {"case", "isa", "seed", "holds", "seconds"}),
            "holds", "seconds"]
    lines = [",".join(cols)] + [",".join(str(r.get(c, "")) for c in cols) for r in rows]
    runs.atomic_write_text(path, "\n".join(lines) + "\n")


def read_csv(path: Path = OUT_CSV) -> list[dict]:
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m verify.margins", description=__doc__.split("\n\n")[0])
    p.add_argument("--cases", default=",".join(CASES), help=f"comma-separated, of {list(CASES)}")
    p.add_argument("--seeds", default="0,1,2,3,4")
    p.add_argument("--isas", default=",".join(ISAS), help="native and/or XLA ISA names (SSE4_2, AVX, AVX2)")
    p.add_argument("--csv", default=str(OUT_CSV))
    p.add_argument("--one", default=None, help=argparse.SUPPRESS)
    p.add_argument("--seed", type=int, default=0, help=argparse.SUPPRESS)
    p.add_argument("--out", default=None, help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.one:
        _one(a.one, a.seed, Path(a.out))
        return 0
    cases = a.cases.split(",")
    unknown = sorted(set(cases) - set(CASES))
    if unknown:
        p.error(f"unknown case(s) {unknown}; known: {list(CASES)}")
    rows = measure(cases, [int(s) for s in a.seeds.split(",")], a.isas.split(","))
    write_csv(rows, Path(a.csv))
    print(f"wrote {a.csv}: {sum(r['holds'] for r in rows)} of {len(rows)} runs satisfy today's assertions")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
