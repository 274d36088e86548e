"""Aggregate an experiment's seeds and write our numbers beside the thesis's.

``python -m common.report <experiment> [--runs-root runs] [--budget B] [--out DIR]`` reads every
run folder ``<runs-root>/<paper>/<experiment>/<task>/<method>/seed<k>/`` whose ``status.json``
says ``done``, computes the experiment's :class:`common.grid.Metric` per seed or on the
seed-averaged curve, and writes

- ``<out>/<experiment>.md``: a markdown table, our numbers (mean +- std over seeds and a 95%
  bootstrap confidence interval) beside the paper's, headed with the command that made the
  runs, the budget, the seeds and the machine;
- ``<out>/<experiment>.csv``: the same summary, one row per (task, method, quantity);
- ``<out>/<experiment>.png``: learning curves, x = environment steps, y = the metric's column,
  the seed mean with a 95% bootstrap confidence band;
- ``<out>/<experiment>_seeds.csv``: one row per run (task, method, seed) with the per-run metrics
  (:data:`SEED_COLUMNS`: final performance, normalized area under the evaluation curve, the
  thesis's own measure), which the claims ledger (:mod:`common.claims`) reads;
- ``<out>/<experiment>_curves.csv``: each run's evaluation curve (env steps, episodes, the
  metric's column), so that later measures (steps to a threshold) need no rerun.

``python -m common.report <experiment> --merge FOLDER [FOLDER ...] --out DIR`` writes the same
files from committed tables instead of run folders: the seeds of one budget run in several
sessions (a top-up of seeds 3-4 beside a 3-seed table), see :func:`merge_tables`.

The metric functions are pure and take numpy arrays; each docstring cites where the thesis
defines it. Statistics over seeds: ``std`` is the sample standard deviation (``ddof=1``; NaN
for one seed); confidence intervals are percentile bootstrap intervals over seeds with
:data:`N_RESAMPLES` resamples from a fixed generator seed (:data:`BOOTSTRAP_SEED`), so a
report is reproducible bit for bit. The per-run metrics table of the markdown shows the seed mean
with a BCa interval (:func:`common.stats.mean_interval`) and warns when a cell has fewer than
:data:`common.stats.MIN_SEEDS` seeds.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path

from common import runs
from common.grid import DEFAULT_RUNS_ROOT, Experiment, SweepError, get_experiment
from common.merge import MERGEABLE, merge_tables
from common.metrics import (
    FINAL_FRACTION,
    ReportError,
    align_curves,
    best_and_episodes_to_within,
    final_distance,
    final_performance,
    max_average_return,
    normalized_auc,
    steps_to_threshold,
)
from common.stats import CONFIDENCE, N_RESAMPLES, bootstrap_ci, bootstrap_means, sample_std
from common.stats import SEED as BOOTSTRAP_SEED
from common.summary import (
    CONFIG_KEYS_PER_SEED,
    MERGE_HOW,
    Merged,
    Quantity,
    RunRecord,
    Summary,
    config_differences,
    load_runs,
    recover_seeds,
    summarize,
)
from common.writers import (
    CSV_COLUMNS,
    CURVE_COLUMNS,
    SEED_COLUMNS,
    SHARED_LEGEND_AFTER,
    ReportFiles,
    fmt,
    per_run_markdown,
    plot_curves,
    seeds_warning,
    to_csv,
    to_curves_csv,
    to_markdown,
    to_seeds_csv,
    write_files,
)

__all__ = ["BOOTSTRAP_SEED", "CONFIDENCE", "CONFIG_KEYS_PER_SEED", "CSV_COLUMNS", "CURVE_COLUMNS", "FINAL_FRACTION",
           "MERGEABLE", "MERGE_HOW", "N_RESAMPLES", "SEED_COLUMNS", "SHARED_LEGEND_AFTER", "Merged", "Quantity",
           "ReportError", "ReportFiles", "RunRecord", "Summary", "align_curves", "best_and_episodes_to_within",
           "bootstrap_ci", "bootstrap_means", "config_differences", "final_distance", "final_performance", "fmt",
           "load_runs", "main", "max_average_return", "merge_tables", "normalized_auc", "per_run_markdown",
           "plot_curves", "recover_seeds", "runs", "sample_std", "seeds_warning", "steps_to_threshold", "summarize",
           "to_csv", "to_curves_csv", "to_markdown", "to_seeds_csv", "write_files", "write_report"]


def write_report(experiment: Experiment, runs_root: str | os.PathLike = DEFAULT_RUNS_ROOT,
                 out_dir: str | os.PathLike | None = None, budget: str | None = None) -> ReportFiles:
    """Load, summarize and write ``<out>/<name>.md``, ``.csv`` and ``.png``; returns the paths.

    ``out_dir`` defaults to ``papers/<paper>/results`` when ``papers/<paper>`` exists (relative
    to the working directory), else ``<runs_root>/<paper>/<name>/report``.
    """
    records = load_runs(experiment, runs_root)
    if not records:
        raise ReportError(f"no run folders under {Path(runs_root) / experiment.paper / experiment.name}; "
                          f"run `python -m common.sweep {experiment.name} --budget <budget>` first")
    s = summarize(experiment, records, budget, str(runs_root))
    if not s.used:
        raise ReportError(f"no finished runs of {experiment.name!r} to report:\n  " + "\n  ".join(s.notes))
    if out_dir is None:
        paper_dir = Path("papers") / experiment.paper
        out_dir = paper_dir / "results" if paper_dir.is_dir() else Path(runs_root) / experiment.paper / \
            experiment.name / "report"
    return write_files(s, out_dir)


def main(argv: Sequence[str] | None = None, experiments: Mapping[str, Experiment] | None = None) -> int:
    """CLI entry point; returns 0, or 2 for a user error. ``experiments`` replaces entry-point discovery."""
    p = argparse.ArgumentParser(prog="python -m common.report", description=__doc__.split("\n\n")[0])
    p.add_argument("experiment", help="experiment name (python -m common.sweep --list shows them)")
    p.add_argument("--runs-root", default=DEFAULT_RUNS_ROOT, help="root of the run folders (default: runs)")
    p.add_argument("--budget", default=None, help="which budget's runs (default: the one found in meta.json)")
    p.add_argument("--out", default=None, help="output folder (default: papers/<paper>/results)")
    p.add_argument("--merge", nargs="+", metavar="FOLDER", default=None,
                   help="instead of reading runs, merge the committed tables in these folders (seeds of "
                        "one budget run at different times) into --out")
    p.add_argument("--tasks", default=None, help="with --merge: comma-separated, merge only these tasks' cells")
    args = p.parse_args(argv)
    try:
        exp = get_experiment(args.experiment, experiments)
        if args.merge:
            if args.out is None:
                raise ReportError("--merge needs --out (the folder the merged tables are written to)")
            files = merge_tables(exp, args.merge, args.out,
                                 tasks=[t for t in args.tasks.split(",") if t] if args.tasks else None)
        else:
            if args.tasks:
                raise ReportError("--tasks goes with --merge")
            files = write_report(exp, args.runs_root, args.out, args.budget)
    except (ReportError, SweepError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # --out names a file, or a folder that cannot be written
        where = f"{e.filename}: " if e.filename else ""
        print(f"error: cannot write the report: {where}{e.strerror or e}; --out must be a writable folder",
              file=sys.stderr)
        return 2
    print(f"wrote {files.markdown}, {files.csv}, {files.png}, {files.seeds_csv}, {files.curves_csv}")
    return 0


if __name__ == "__main__":
    # Run the imported module's main, not this __main__ copy: the experiments' modules import
    # common.report, and its classes (Experiment, Cell, ...) must be the ones isinstance checks see
    # and the ones pickled to the workers.
    from common.report import main as _main

    sys.exit(_main())
