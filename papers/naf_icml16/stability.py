"""Final and late test rewards of a chapter-3 experiment's runs: how stable a learned policy is.

Table 3.2's metric is the *best* test reward; 3.3.1 also claims that "DDPG ... causes the tip to
fluctuate continuously around the target" while NAF "stabilizes". This prints, per (task,
method), the last evaluation's test reward and the worst of the last five evaluations, mean ±
sample std over seeds with a 95% bootstrap CI (the same estimators as ``common.report``):

    python -m papers.naf_icml16.stability table_3_2 [--budget local] [--runs-root runs]
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from common.report import bootstrap_ci, fmt, load_runs, sample_std
from papers.naf_icml16.experiments import EXPERIMENTS

LATE = 5  # evaluations counted as "late" (50 episodes at the 10-episode evaluation interval)


def table(experiment: str, budget: str, runs_root: str) -> str:
    exp = EXPERIMENTS[experiment]
    done = [r for r in load_runs(exp, runs_root) if r.state == "done" and r.budget == budget]
    rows = ["| task | method | seeds | final test reward | worst of the last 5 evaluations |", "|---|---|---|---|---|"]
    grid = exp.grids[budget]
    for task in grid.tasks:
        for method in grid.methods:
            rs = [r for r in done if r.task == task and r.method == method]
            if not rs:
                continue
            final = np.array([r.metrics["eval_return"][-1] for r in rs])
            worst = np.array([np.min(r.metrics["eval_return"][-LATE:]) for r in rs])
            cells = []
            for x in (final, worst):
                lo, hi = bootstrap_ci(x)
                cells.append(f"{fmt(x.mean())} ± {fmt(sample_std(x))} [{fmt(lo)}, {fmt(hi)}]" if len(x) > 1 else fmt(x[0]))
            rows.append(f"| {task} | {method} | {len(rs)} | {cells[0]} | {cells[1]} |")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m papers.naf_icml16.stability", description=__doc__.split("\n\n")[0])
    ap.add_argument("experiment", choices=sorted(EXPERIMENTS))
    ap.add_argument("--budget", default="local")
    ap.add_argument("--runs-root", default="runs")
    args = ap.parse_args(argv)
    print(table(args.experiment, args.budget, args.runs_root))
    return 0


if __name__ == "__main__":
    sys.exit(main())
