"""The batch-norm diagnostics of NAF runs (``NAFConfig.bn_diagnostics``) at the rows that matter.

    python -m papers.naf_icml16.diagnose RUN_DIR [RUN_DIR ...] [--out bn_summary.csv]
    python -m papers.naf_icml16.diagnose --by-method RUNS_ROOT/naf_icml16/diag_bn/reacher_single/*/seed* [--out F]

For each run folder, from its ``metrics.csv`` (each update metric a mean over the updates since the previous row):
the first row with a finite ``q_mean`` (``first``), the last row with ``q_mean <= 0`` before the first row where
``q_mean > 0`` (``before_sign``) and that row (``sign``; rewards here are <= 0, so a positive mean Q estimate is
wrong), and the last row (``last``). Columns: ``run, at, env_steps, episodes, q_mean`` and every ``bn_*``
column of the run (absent ones empty). ``--by-method``: one row per method instead (:func:`by_method`: seeds whose
mean Q estimate diverged, when, and the best / final test return). Without ``--out`` the CSV goes to stdout.
"""

from __future__ import annotations

import argparse
import csv
import io
import sys
from pathlib import Path

import numpy as np

from common import runs

KEY_COLUMNS = ("env_steps", "episodes", "q_mean")


def summary_rows(run_dir: str | Path) -> list[dict]:
    """The ``first`` / ``before_sign`` / ``sign`` / ``last`` rows of one run (no sign rows if q_mean stays <= 0)."""
    m = runs.read_metrics(Path(run_dir) / "metrics.csv")
    q = m.get("q_mean", np.array([]))
    ok = np.flatnonzero(np.isfinite(q))
    if not len(ok):
        return []
    picks = [("first", ok[0])]
    pos = ok[q[ok] > 0]
    if len(pos):
        before = ok[(ok < pos[0]) & (q[ok] <= 0)]
        if len(before):
            picks.append(("before_sign", before[-1]))
        picks.append(("sign", pos[0]))
    picks.append(("last", ok[-1]))
    cols = [*KEY_COLUMNS, *sorted(k for k in m if k.startswith("bn_"))]
    return [{"run": str(run_dir), "at": at, **{k: float(m[k][i]) if k in m else float("nan") for k in cols}}
            for at, i in picks]


DIVERGED_Q = 1.0
"""A run has diverged once its mean Q estimate exceeds this: the reacher's rewards are <= 0, so a positive Q is
wrong, and one above 1 is no early noise (the fixed runs' q_mean stays below 0.01)."""


def run_stats(run_dir: str | Path) -> dict:
    """One run's divergence and learning measures: ``q_max``, ``diverged`` (q_mean > :data:`DIVERGED_Q`),
    ``diverged_at_updates`` (the real updates by the first such row: I x its env steps past ``learning_starts``,
    both from config.json), ``best`` and ``final`` test return (final: mean of the last 10% of the evaluations),
    and the mean |bn_target_gap| over the second half of the run."""
    config = runs.read_run_json(Path(run_dir) / "config.json")
    updates_per_step, learning_starts = config["agent"]["updates_per_step"], config["loop"]["learning_starts"]
    m = runs.read_metrics(Path(run_dir) / "metrics.csv")
    q, e, steps = m["q_mean"], m["eval_return"], m["env_steps"]
    ok = np.isfinite(e)
    k = max(1, int(round(0.1 * ok.sum())))
    over = np.flatnonzero(np.isfinite(q) & (q > DIVERGED_Q))
    gap = m.get("bn_target_gap", np.full_like(q, np.nan))
    half = gap[len(gap) // 2:]
    return {"run": str(run_dir), "q_max": float(np.nanmax(q)), "diverged": bool(len(over)),
            "diverged_at_updates": (float(max(0.0, steps[over[0]] - learning_starts) * updates_per_step) if len(over)
                                    else float("nan")),
            "best": float(np.nanmax(e)), "final": float(np.mean(e[ok][-k:])),
            "target_gap_late": float(np.nanmean(np.abs(half))) if np.isfinite(half).any() else float("nan")}


def by_method(run_dirs: list[str | Path]) -> list[dict]:
    """:func:`run_stats` of each finished run folder (``.../<method>/seed<k>``) aggregated per method: seeds, diverged
    seeds, the median updates at divergence, mean +- std of the best and final test return, and the median late
    |bn_target_gap|."""
    groups: dict[str, list[dict]] = {}
    for d in run_dirs:
        if (runs.read_status(Path(d)) or {}).get("state") == "done":  # runs still going or failed are left out
            groups.setdefault(Path(d).parent.name, []).append(run_stats(d))
    out = []
    for method, rs in groups.items():
        def col(k: str, rs: list[dict] = rs) -> np.ndarray:
            return np.array([r[k] for r in rs], float)

        at = col("diverged_at_updates")
        out.append({"method": method, "seeds": len(rs), "diverged": int(col("diverged").sum()),
                    "diverged_at_updates_median": float(np.nanmedian(at)) if np.isfinite(at).any() else float("nan"),
                    "q_max_median": float(np.median(col("q_max"))),
                    "best_mean": float(col("best").mean()),
                    "best_std": float(col("best").std(ddof=1)) if len(rs) > 1 else float("nan"),
                    "final_mean": float(col("final").mean()),
                    "final_std": float(col("final").std(ddof=1)) if len(rs) > 1 else float("nan"),
                    "target_gap_late_median": float(np.nanmedian(col("target_gap_late")))})
    return out


def write_csv(rows: list[dict]) -> str:
    cols = (list(rows[0]) if rows and "method" in rows[0] else
            ["run", "at", *KEY_COLUMNS, *sorted({k for r in rows for k in r if k.startswith("bn_")})])
    out = io.StringIO()
    w = csv.DictWriter(out, cols, restval="", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if isinstance(v, float) and not np.isfinite(v) else (f"{v:.6g}" if isinstance(v, float) else v))
                    for k, v in r.items()})
    return out.getvalue()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m papers.naf_icml16.diagnose", description=__doc__.split("\n\n")[0])
    p.add_argument("runs", nargs="+", help="run folders (each with a metrics.csv)")
    p.add_argument("--out", default=None, help="CSV to write (default: stdout)")
    p.add_argument("--by-method", action="store_true",
                   help="one row per method (the runs' parent folder): divergence and test-return summary (by_method)")
    a = p.parse_args(argv)
    missing = [d for d in a.runs if not (Path(d) / "metrics.csv").exists()]
    if missing:
        print(f"error: no metrics.csv in {missing}", file=sys.stderr)
        return 2
    text = write_csv(by_method(a.runs) if a.by_method else [r for d in a.runs for r in summary_rows(d)])
    if a.out:
        runs.atomic_write_text(a.out, text)
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
