"""Pins that hold on any x86-64 CPU, and the measurement of their tolerance.

A whole short training curve cannot be pinned across CPU models: XLA's kernels round differently
on each instruction set and training amplifies the difference (a 6,000-step DDPG curve on
InvertedPendulum-v5 ended at 162.6 under this machine's code and far away under SSE4.2 code).
What is pinned instead:

- **determinism on the machine** (:func:`assert_same_run`): the same short run twice in one
  session gives bitwise-equal metrics and checkpoints (parameters, optimizer, replay, keys). It
  is what a bitwise resume relies on, and it holds on every machine as a property;
- **the first updates** (:data:`FIRST_UPDATES`, :func:`pin_values`): each learner through the real
  loop up to its first evaluation after a few dozen updates: the losses, Q statistics and eval
  return of that row and the sum and sum of squares of the learned parameters, at the relative
  tolerance :data:`PIN_RTOL` set from ``python -m verify.pins`` (each configuration under this
  CPU's code and under XLA's AVX and SSE4.2 code; ``verify/results/pin_tolerance.csv``).

    python -m verify.pins            # measure: every FIRST_UPDATES run under native, AVX, SSE4_2
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
OUT_CSV = REPO / "verify" / "results" / "pin_tolerance.csv"
ISAS = ("native", "AVX", "SSE4_2")

# The largest relative deviation between instruction sets over all FIRST_UPDATES values, measured on
# a 2-core AMD EPYC (AVX2) against XLA's AVX and SSE4.2 code, was 2.0e-5 (TDM's parameter sum; the
# losses and returns 1e-7 to 7e-6): verify/results/pin_tolerance.csv. The tolerance is 50x that,
# for CPUs we could not emulate (AVX-512, other vendors' libm), and still far below what a changed
# algorithm moves (a 10% change of a learning rate moves the losses after 40 updates by percents).
PIN_RTOL = 1e-3
PIN_ATOL = 1e-6


def _loop(**kw):
    from verify.margins import loop_config

    return loop_config(**kw)


def _ddpg(d: Path) -> None:
    from common.experiments import run_ddpg

    run_ddpg("InvertedPendulum-v5", 0, "cleanrl", {}, _loop(total_steps=540, learning_starts=500, eval_every=540,
                                                             eval_episodes=3, checkpoint_every=540), d, False, {})


def _naf(d: Path) -> None:
    from papers.naf_icml16.experiments import run_one

    run_one("cartpole", 0, "naf", {}, _loop(total_steps=1008, learning_starts=1000, eval_every=1008,
                                            eval_episodes=2, checkpoint_every=1008), d, False, {})


TDM_SMALL = {"tdm": {"goal_candidates": 64}, "agent": {"updates_per_step": 2, "actor_hidden": (64, 64),
                                                        "critic_hidden": (64, 64)},
             "mb": {"norm_rollouts": 2, "n_sequences": 32, "hidden": (64, 64)}, "her": {}, "loop": {}}


def _tdm(method: str) -> Callable[[Path], None]:
    def run(d: Path) -> None:
        from papers.tdm_iclr18.experiments import run_one

        run_one("reacher7dof", 0, method, TDM_SMALL, _loop(total_steps=220, learning_starts=200, eval_every=220,
                                                            eval_episodes=1, checkpoint_every=220), d, False, {})

    return run


FIRST_UPDATES: dict[str, Callable[[Path], None]] = {
    "ddpg": _ddpg,  # 40 env steps x 1 update after 500 random ones, one evaluation
    "naf": _naf,  # 8 env steps x I = 5 updates after 1,000 random ones
    **{f"tdm_{m}": _tdm(m) for m in ("tdm", "ddpg", "model_based", "her", "ddpg_sparse")},  # 20 steps x 2
}


def pin_values(run_dir: Path) -> dict[str, float]:
    """The first (only) metrics row's numbers, and the learned parameters' sum and sum of squares."""
    from common import runs

    m = runs.read_metrics(run_dir / "metrics.csv")
    # the spread over test episodes (*_std) is a difference of near-equal returns: left out, it
    # amplifies rounding (3.6e-5 between instruction sets for NAF's 2 episodes)
    out = {k: float(v[-1]) for k, v in m.items()
           if k != "wall_time" and not k.endswith("_std") and np.isfinite(v[-1])}
    arrays, _ = runs.latest_checkpoint(run_dir / "checkpoints")
    params = [v.astype(np.float64) for k, v in sorted(arrays.items())
              if v.dtype.kind == "f" and not k.startswith(("replay/", "fict/", "rmodel/", "loop/"))]
    out["param_sum"] = float(sum(p.sum() for p in params))
    out["param_sq_sum"] = float(sum((p * p).sum() for p in params))
    return out


def assert_same_run(a: Path, b: Path) -> None:
    """Two run folders made by the same command hold bitwise-equal metrics (but wall time) and checkpoints."""
    from common import runs

    ma, mb = runs.read_metrics(a / "metrics.csv"), runs.read_metrics(b / "metrics.csv")
    assert set(ma) == set(mb)
    for k in ma:
        if k != "wall_time":
            np.testing.assert_array_equal(ma[k], mb[k], err_msg=k)
    assert_same_checkpoint(a, b)


def assert_same_checkpoint(a: Path, b: Path) -> None:
    """The latest checkpoints of two run folders hold the same arrays, bitwise."""
    from common import runs

    fa, _ = runs.latest_checkpoint(a / "checkpoints")
    fb, _ = runs.latest_checkpoint(b / "checkpoints")
    assert set(fa) == set(fb)
    for k in fa:
        np.testing.assert_array_equal(fa[k], fb[k], err_msg=k)


def assert_deterministic(run: Callable[[Path], object], tmp_path: Path) -> None:
    """``run(folder)`` twice, into ``tmp_path / "a"`` and ``/ "b"``, makes the same run (:func:`assert_same_run`)."""
    for d in ("a", "b"):
        run(tmp_path / d)
    assert_same_run(tmp_path / "a", tmp_path / "b")


def check_first_updates(num_regression, run_dir: Path, **kwargs) -> None:
    """pytest-regressions' ``num_regression.check`` of :func:`pin_values` at the cross-CPU tolerance."""
    num_regression.check(pin_values(run_dir), default_tolerance={"rtol": PIN_RTOL, "atol": PIN_ATOL}, **kwargs)


# ----------------------------------------------------------------------------- measurement
def measure(names: list[str], isas: list[str]) -> list[dict]:
    from verify.margins import xla_flags

    rows = []
    for name in names:
        vals = {}
        for isa in isas:
            with tempfile.TemporaryDirectory() as tmp:
                out = Path(tmp) / "v.json"
                env = {**os.environ, "XLA_FLAGS": xla_flags(isa), "MUJOCO_GL": "egl", "PYTHONHASHSEED": "0"}
                r = subprocess.run([sys.executable, "-m", "verify.pins", "--one", name, "--out", str(out)],
                                   cwd=REPO, env=env, capture_output=True, text=True)
                if r.returncode != 0:
                    raise SystemExit(f"{name} ({isa}) failed:\n{r.stderr[-3000:]}")
                vals[isa] = json.loads(out.read_text())
        for key in vals[isas[0]]:
            ref = vals[isas[0]][key]
            dev = max(abs(vals[i][key] - ref) / max(abs(ref), PIN_ATOL / PIN_RTOL) for i in isas[1:])
            row = {"run": name, "value": key, **{i: repr(vals[i][key]) for i in isas}, "max_rel_dev": f"{dev:.3g}"}
            rows.append(row)
            print(json.dumps(row), flush=True)
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m verify.pins", description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", default=",".join(FIRST_UPDATES))
    p.add_argument("--isas", default=",".join(ISAS))
    p.add_argument("--csv", default=str(OUT_CSV))
    p.add_argument("--one", default=None, help=argparse.SUPPRESS)
    p.add_argument("--out", default=None, help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.one:
        with tempfile.TemporaryDirectory() as tmp:
            FIRST_UPDATES[a.one](Path(tmp) / "run")
            Path(a.out).write_text(json.dumps(pin_values(Path(tmp) / "run")))
        return 0
    from common import runs

    isas = a.isas.split(",")
    rows = measure(a.runs.split(","), isas)
    cols = ["run", "value", *isas, "max_rel_dev"]
    runs.atomic_write_text(a.csv, "\n".join([",".join(cols), *(",".join(r[c] for c in cols) for r in rows)]) + "\n")
    worst = max(float(r["max_rel_dev"]) for r in rows)
    print(f"wrote {a.csv}: largest relative deviation between instruction sets {worst:.3g} (PIN_RTOL {PIN_RTOL})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
