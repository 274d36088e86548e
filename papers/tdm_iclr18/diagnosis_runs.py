"""One-seed diagnosis runs as data: their curves collected into a CSV, and the table RESULTS.md shows made from it;
and our curves beside the values read off the authors' plots.

    python -m papers.tdm_iclr18.diagnosis_runs collect results/diagnosis/iclr_point.csv NAME=RUN_DIR ...
    python -m papers.tdm_iclr18.diagnosis_runs table results/diagnosis/iclr_point.csv --at 1000 3000 5000 10000 20000 \
        --page RESULTS.md --block diagnosis
    python -m papers.tdm_iclr18.diagnosis_runs compare results/fig_5_2_curves.csv results/authors/fig_5_2_readoff.csv

``collect`` reads each run folder's ``config.json`` and ``metrics.csv`` and writes one row per evaluation (run name,
task, method, seed, what the run changed against the default configuration of its method on its task, env steps,
final distance, return, q_mean, wall time). The change is computed, not typed: every field of the run's TDM, DDPG
learner and loop that differs from today's single run of its method, task and budget (:func:`changes`), less the
loop's budget fields (the total steps and the evaluation and checkpoint schedule). ``table`` prints a markdown table of each run's final
distance at the given env steps. ``compare`` prints, per task and method, the seed mean +- sample std of a report's
curves (``<experiment>_curves.csv``) at each env-step count of the read-off CSV beside the authors' read-off value.
``costs`` prints the measured wall time of the runs of a ``collect`` CSV whose run names are ``GROUP/...`` (the
compute plan's table).
With ``--page RESULTS.md --block NAME`` either writes its table into the page, between the page's two
``<!-- generated:NAME ... -->`` lines; ``--check`` then exits 1 when the page's block differs from the data, which
``verify/test_tdm_results.py`` runs for every block of the chapter's pages.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import io
import math
import statistics
import sys
from collections.abc import Sequence
from pathlib import Path

from common import runs
from common.config import ConfigError

COLUMNS = ("run", "task", "method", "seed", "changes", "env_steps", "eval_final_distance", "eval_return", "q_mean",
           "wall_time")
BUDGET_FIELDS = {"total_steps", "eval_every", "checkpoint_every", "progress_every_s"}
_GROUPS = (("tdm", "tdm"), ("agent", "ddpg"), ("loop", "loop"))  # (config.json key, the method's config group)


def changes(config: dict) -> str:
    """``group.field=value`` for every field of a run's config that differs from the single run of its method, task
    and budget at today's defaults (``train.py --method M --task T --budget B``); a field the run's config lacks (it
    predates the field) counts at the field's own default."""
    from common import methods
    from papers.tdm_iclr18.experiments import METHODS, single_run_overrides

    method, task, budget = config["method"], config["task"], config.get("budget", "local")
    if method not in METHODS:
        raise ConfigError(f"run of unknown chapter-5 method {method!r}")
    m = METHODS[method]
    default = m.resolve(task, methods.group_overrides(single_run_overrides(budget, method)))
    out = []
    for key, group in _GROUPS:
        if key not in config or group not in default:
            continue
        cfg = default[group]
        for f in dataclasses.fields(cfg):
            if group == "loop" and f.name in BUDGET_FIELDS:
                continue
            want = getattr(cfg, f.name)
            value = config[key].get(f.name, f.default)
            if isinstance(want, tuple):
                want = list(want)
            if isinstance(value, tuple):
                value = list(value)
            if value != want:
                out.append(f"{group}.{f.name}={value}")
    return " ".join(out) or "(default)"


def collect(named_dirs: Sequence[str]) -> list[dict]:
    """The rows of ``NAME=RUN_DIR`` run folders (see the module docstring)."""
    rows = []
    for item in named_dirs:
        name, sep, run_dir = item.partition("=")
        if not sep or not name or not run_dir:
            raise ConfigError(f"{item!r}: give each run as NAME=RUN_DIR")
        d = Path(run_dir)
        if not (d / "config.json").is_file() or not (d / "metrics.csv").is_file():
            raise ConfigError(f"{run_dir}: not a run folder (needs config.json and metrics.csv)")
        cfg = runs.read_json(d / "config.json")
        what = changes(cfg)
        with (d / "metrics.csv").open(newline="") as fh:
            for r in csv.DictReader(fh):
                if not r.get("eval_final_distance"):
                    continue
                rows.append({"run": name, "task": cfg["task"], "method": cfg["method"], "seed": cfg.get("seed", ""),
                             "changes": what, **{k: r.get(k, "") for k in COLUMNS[5:]}})
    return rows


def _write_csv(rows: list[dict]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=COLUMNS, lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    return buf.getvalue()


def table(csv_path: str | Path, at: Sequence[int]) -> str:
    """Markdown: one line per run, its final distance at each of the env steps ``at`` ("-" where not reached)."""
    rows = _read(csv_path)
    order, by_run = [], {}
    for r in rows:
        if r["run"] not in by_run:
            order.append(r["run"])
            by_run[r["run"]] = {"meta": r, "d": {}}
        by_run[r["run"]]["d"][int(float(r["env_steps"]))] = float(r["eval_final_distance"])
    head = ["run", "task", "method", "seed", "changed against the method's default"] + [f"{s:,} steps" for s in at]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name in order:
        m, d = by_run[name]["meta"], by_run[name]["d"]
        vals = [f"{d[s]:.3f}" if s in d and not math.isnan(d[s]) else "-" for s in at]
        lines.append("| " + " | ".join([f"`{name}`", m["task"], m["method"], m["seed"], f"`{m['changes']}`", *vals])
                     + " |")
    return "\n".join(lines) + "\n"


def costs(csv_path: str | Path) -> str:
    """Markdown: the measured cost of the runs of a ``collect`` CSV whose run names are ``GROUP/...``, per group,
    task and method: how many runs, their env steps, and the median and largest wall time of their last evaluation
    (``wall_time`` of metrics.csv: seconds since the run started, so with two runs sharing the two cores)."""
    last: dict[str, dict] = {}
    for r in _read(csv_path):
        if r["run"] not in last or float(r["env_steps"]) >= float(last[r["run"]]["env_steps"]):
            last[r["run"]] = r
    cells: dict[tuple[str, str, str], list[dict]] = {}
    for name, r in last.items():
        cells.setdefault((name.split("/")[0], r["task"], r["method"]), []).append(r)
    lines = ["| runs of | task | method | runs | env steps each | wall time per run, median (max) |",
             "|---|---|---|---|---|---|"]
    for (group, task, method), rs in cells.items():
        mins = [float(r["wall_time"]) / 60 for r in rs]
        steps = sorted({int(float(r["env_steps"])) for r in rs})
        lines.append(f"| {group} | {task} | {method} | {len(rs)} | {', '.join(f'{x:,}' for x in steps)} | "
                     f"{statistics.median(mins):.1f} min ({max(mins):.1f}) |")
    return "\n".join(lines) + "\n"


def _read(path: str | Path) -> list[dict]:
    with Path(path).open(newline="") as fh:
        return list(csv.DictReader(fh))


def compare(curves_csv: str | Path, readoff_csv: str | Path) -> str:
    """Markdown: per (task, method) of the read-off CSV, ours (mean +- sample std over the seeds of the curves CSV
    at that env-step count, "-" where no seed reached it) beside the authors' read-off value at each count."""
    ours: dict[tuple[str, str, int], list[float]] = {}
    for r in _read(curves_csv):
        ours.setdefault((r["task"], r["method"], int(float(r["env_steps"]))), []).append(float(r["value"]))
    theirs: dict[tuple[str, str], dict[int, float]] = {}
    for r in _read(readoff_csv):
        theirs.setdefault((r["task"], r["method"]), {})[int(r["env_steps"])] = float(r["distance"])
    steps = sorted({s for v in theirs.values() for s in v})
    head = ["task", "method", "seeds"] + [f"{s:,} steps: ours / plot" for s in steps]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for (task, method), plot in theirs.items():
        cells, n = [], 0
        for s in steps:
            v = ours.get((task, method, s), [])
            n = max(n, len(v))
            mine = "-" if not v else (f"{v[0]:.2f}" if len(v) == 1 else
                                      f"{statistics.fmean(v):.2f} +- {statistics.stdev(v):.2f}")
            cells.append(f"{mine} / {f'~{plot[s]:.2f}' if s in plot else '-'}")
        lines.append("| " + " | ".join([task, method, str(n), *cells]) + " |")
    return "\n".join(lines) + "\n"


# The authors' plots' axes (results/authors/*.png): y from 0 to these, x in env steps / 1,000.
_PLOT_YMAX = {"reacher7dof": 1.3, "pusher2d": 1.6}
_LABELS = {"tdm": "TDM", "ddpg": "DDPG", "her": "HER", "ddpg_sparse": "DDPG-Sparse", "model_based": "Model Based"}


def plot_compare(curves_csv: str | Path, readoff_csv: str | Path, out: str | Path) -> None:
    """One panel per task of the read-off CSV, on the authors' axes (final distance to the goal against env steps
    / 1,000, y from 0): our seed mean (line) +- one sample std (band) per method, the authors' read-off values as
    markers of the same colour."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ours: dict[tuple[str, str], dict[int, list[float]]] = {}
    for r in _read(curves_csv):
        ours.setdefault((r["task"], r["method"]), {}).setdefault(int(float(r["env_steps"])), []).append(float(r["value"]))
    theirs: dict[tuple[str, str], dict[int, float]] = {}
    for r in _read(readoff_csv):
        theirs.setdefault((r["task"], r["method"]), {})[int(r["env_steps"])] = float(r["distance"])
    task_names = list(dict.fromkeys(t for t, _ in theirs))
    fig, axes = plt.subplots(1, len(task_names), figsize=(5.5 * len(task_names), 4.2), squeeze=False)
    for ax, task in zip(axes[0], task_names, strict=True):
        for i, method in enumerate(m for t, m in theirs if t == task):
            colour = f"C{i}"
            mine = ours.get((task, method), {})
            if mine:
                xs = sorted(mine)
                mean = [statistics.fmean(mine[x]) for x in xs]
                sd = [statistics.stdev(mine[x]) if len(mine[x]) > 1 else 0.0 for x in xs]
                n = min(len(mine[x]) for x in xs)
                kx = [x / 1000 for x in xs]
                ax.plot(kx, mean, color=colour, label=f"{_LABELS.get(method, method)} (ours, {n} seeds)")
                ax.fill_between(kx, [m - s for m, s in zip(mean, sd, strict=True)], [m + s for m, s in zip(mean, sd, strict=True)],
                                color=colour, alpha=0.15)
            pts = sorted(theirs[(task, method)].items())
            ax.plot([x / 1000 for x, _ in pts], [v for _, v in pts], "o--", color=colour, alpha=0.7, markersize=5,
                    label=f"{_LABELS.get(method, method)} (authors' plot, read off)")
        ax.set_title(task)
        ax.set_xlabel("Environment Steps (x1000)")
        ax.set_ylabel("Final Distance to Goal Position")
        ax.set_ylim(0, _PLOT_YMAX.get(task, None))
        ax.set_xlim(left=0)
        ax.legend(fontsize=7)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    runs.atomic_write_bytes(out, buf.getvalue())


def block_markers(name: str) -> tuple[str, str]:
    """The two lines that delimit the generated block ``name`` in a markdown page."""
    return (f"<!-- generated:{name} begin: by `python -m papers.tdm_iclr18.diagnosis_runs`; do not edit -->",
            f"<!-- generated:{name} end -->")


def with_block(text: str, name: str, md: str, page: str | Path = "page") -> str:
    """``text`` with its generated block ``name`` replaced by ``md`` (an error if the page has no such block)."""
    begin, end = block_markers(name)
    i, j = text.find(begin), text.find(end)
    if i < 0 or j < i:
        raise ConfigError(f"{page} has no generated block {name!r}: add the lines\n{begin}\n{end}\nwhere it goes")
    return text[:i] + begin + "\n\n" + md + "\n" + text[j:]


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m papers.tdm_iclr18.diagnosis_runs", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("collect", help="run folders -> CSV")
    c.add_argument("csv", type=Path)
    c.add_argument("runs", nargs="+", metavar="NAME=RUN_DIR")
    t = sub.add_parser("table", help="CSV -> markdown table")
    t.add_argument("csv", type=Path)
    t.add_argument("--at", type=int, nargs="+", default=[1000, 3000, 5000, 10000])
    w = sub.add_parser("costs", help="a collect CSV of GROUP/... runs -> markdown table of their measured cost")
    w.add_argument("csv", type=Path)
    k = sub.add_parser("compare", help="a report's curves beside the authors' read-off values -> markdown table")
    k.add_argument("curves", type=Path)
    k.add_argument("readoff", type=Path)
    k.add_argument("--plot", type=Path, default=None, help="also draw ours beside the read-off values on the "
                   "authors' axes into this PNG")
    for p in (t, w, k):
        p.add_argument("--page", type=Path, default=None, help="write the table into this markdown page's block")
        p.add_argument("--block", default=None, help="the name of the page's generated block (with --page)")
        p.add_argument("--check", action="store_true", help="exit 1 when the page's block differs; write nothing")
    args = ap.parse_args(argv)
    try:
        if args.cmd == "collect":
            runs.atomic_write_bytes(args.csv, _write_csv(collect(args.runs)).encode())
            print(f"wrote {args.csv}")
            return 0
        if (args.page is None) != (args.block is None) or (args.check and args.page is None):
            raise ConfigError("--page and --block go together (and --check needs them)")
        md = (table(args.csv, args.at) if args.cmd == "table" else costs(args.csv) if args.cmd == "costs"
              else compare(args.curves, args.readoff))
        if args.cmd == "compare" and args.plot is not None and not args.check:
            plot_compare(args.curves, args.readoff, args.plot)
            print(f"wrote {args.plot}")
        if args.page is None:
            print(md, end="")
            return 0
        old = args.page.read_text()
        new = with_block(old, args.block, md, args.page)
    except (ConfigError, OSError, KeyError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.check:
        print(f"{args.page} block {args.block!r}: {'up to date' if new == old else 'differs from its data'}")
        return 0 if new == old else 1
    if new != old:
        runs.atomic_write_bytes(args.page, new.encode())
    print(f"wrote block {args.block!r} of {args.page}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
