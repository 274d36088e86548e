"""Issue 17: the batch-norm diagnostics of NAF runs (``NAFConfig.bn_diagnostics``) at the rows that matter.

    python -m papers.naf_icml16.diagnose RUN_DIR [RUN_DIR ...] [--out bn_summary.csv]

For each run folder, from its ``metrics.csv`` (each update metric a mean over the updates since the previous row):
the first row with a finite ``q_mean`` (``first``), the last row with ``q_mean <= 0`` before the first row where
``q_mean > 0`` (``before_sign``) and that row (``sign``; rewards here are <= 0, so a positive mean Q estimate is
wrong), and the last row (``last``). Columns: ``run, at, env_steps, episodes, q_mean`` and every ``bn_*``
column of the run (absent ones empty). Without ``--out`` the CSV goes to stdout.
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


def write_csv(rows: list[dict]) -> str:
    cols = ["run", "at", *KEY_COLUMNS, *sorted({k for r in rows for k in r if k.startswith("bn_")})]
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
    a = p.parse_args(argv)
    missing = [d for d in a.runs if not (Path(d) / "metrics.csv").exists()]
    if missing:
        print(f"error: no metrics.csv in {missing}", file=sys.stderr)
        return 2
    text = write_csv([r for d in a.runs for r in summary_rows(d)])
    if a.out:
        runs.atomic_write_text(a.out, text)
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
