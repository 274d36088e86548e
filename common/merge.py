"""One report from the committed tables of runs made at different times, whose run folders are gone."""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from common.grid import Experiment
from common.metrics import ReportError, align_curves, max_average_return
from common.stats import bootstrap_ci, sample_std
from common.summary import Merged, Quantity, Summary, _metric_values, recover_seeds
from common.writers import SEED_COLUMNS, ReportFiles, write_files

MERGEABLE = {"final_distance": ("final_distance",),
             "best_and_episodes_to_within": ("best_return", "episodes_to_within")}
"""Metric kinds whose quantities are means of per-seed values, so tables of disjoint seeds merge
exactly. Table 4.2's ``max_average_return`` is taken on the seed-averaged curve and does not: its
tables merge cell by cell, each cell whole from one source (its summary kept as it is)."""


def _read_rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _num(v: str | None) -> float:
    return float(v) if v not in (None, "") else math.nan


def _md_lines(path: Path, key: str) -> list[str]:
    """The values of the ``| key | ... |`` row of a report's header, split on '; ' (machines) or ', ' (commits)."""
    if not path.exists():
        return []
    for line in path.read_text().splitlines():
        if line.startswith(f"| {key} | "):
            text = line[len(f"| {key} | "):].rstrip(" |")
            sep = "; " if key == "machine" else ", "
            return [t for t in text.split(sep) if t and t != "not recorded"]
    return []


def _typed_seed_row(r: Mapping[str, str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for c, v in r.items():
        if c in ("experiment", "budget", "task", "method"):
            out[c] = v
        elif c in ("seed", "evaluations", "eval_episodes"):
            out[c] = int(float(v)) if v not in (None, "") else None
        else:
            out[c] = _num(v)
    return out


def merge_tables(experiment: Experiment, sources: Sequence[str | os.PathLike], out_dir: str | os.PathLike,
                 command: str | None = None, tasks: Sequence[str] | None = None) -> ReportFiles:
    """One report from the committed tables of runs made at different times, whose run folders are gone.

    Each source folder holds ``<name>.csv`` (and, where written, ``<name>_seeds.csv`` and
    ``<name>_curves.csv``) of one budget. The merged cell of a (task, method) takes the union of
    its seeds over the sources; a seed in two sources is an error, not a silent pick. A source's
    cell with per-seed rows contributes them; one without (a table from before the per-seed CSV)
    contributes the values :func:`recover_seeds` recovers exactly from its summary (3 seeds or
    fewer; else an error), written with an empty ``seed`` since which seed had which value is not
    recorded. The merged summary is recomputed from the per-seed values with the same statistics as
    :func:`summarize` (mean, sample std, percentile bootstrap CI), the curves are the union of the
    recorded curves (the plot's ``n`` says how many), and the markdown names every source, its
    seeds, and the machines and commits the sources' reports record. A metric taken on the
    seed-averaged curve (Table 4.2's) cannot combine seeds of different sources: each of its cells
    must come whole from one source; it is recomputed from that source's recorded curves (``_curves.csv``) when
    they hold every seed of the cell, else the source's summary is kept as it is. ``tasks``, where given, keeps
    only those tasks' cells of the sources (a source may hold cells of a task the merged table leaves out).
    """
    m = experiment.metric
    keep = (lambda task: task in tasks) if tasks else (lambda task: True)
    whole = m.kind not in MERGEABLE  # a curve metric: each cell comes whole from one source
    names, qnames = experiment.name, MERGEABLE.get(m.kind, (m.kind,))
    kept: dict[tuple[str, str], dict[str, dict[str, str]]] = {}  # whole cells: their source's summary rows
    budgets: set[str] = set()
    per_seed: dict[tuple[str, str], list[dict[str, Any]]] = {}
    seeds_of: dict[tuple[str, str], dict[int, str]] = {}
    cells: dict[tuple[str, str], list[tuple[str, tuple[int, ...], bool]]] = {}
    evals: dict[tuple[str, str, int], dict[str, list[float]]] = {}
    machines: list[str] = []
    commits: list[str] = []
    for src in map(Path, sources):
        summary_csv = src / f"{names}.csv"
        if not summary_csv.exists():
            raise ReportError(f"{summary_csv} not found: a source folder holds the tables that "
                              f"`python -m common.report {names} --out <folder>` writes")
        summary = _read_rows(summary_csv)
        seeds_csv, curves_csv = src / f"{names}_seeds.csv", src / f"{names}_curves.csv"
        seed_rows = _read_rows(seeds_csv) if seeds_csv.exists() else []
        budgets |= {r["budget"] for r in summary}
        given: dict[tuple[str, str], dict[int, dict[str, str]]] = {}
        for r in seed_rows:
            given.setdefault((r["task"], r["method"]), {})[int(r["seed"])] = r
        by_cell: dict[tuple[str, str], dict[str, dict[str, str]]] = {}
        for r in summary:
            if int(r["n_seeds"] or 0) > 0:
                by_cell.setdefault((r["task"], r["method"]), {})[r["quantity"]] = r
        for cell, qs in by_cell.items():
            if not keep(cell[0]):
                continue
            missing = [q for q in qnames if q not in qs]
            if missing:
                raise ReportError(f"{summary_csv}: {cell[0]}/{cell[1]} has no {', '.join(missing)} row")
            seeds = tuple(int(x) for x in qs[qnames[0]]["seeds"].split())
            if whole:
                if cell in kept:
                    raise ReportError(f"{cell[0]}/{cell[1]} is in both {cells[cell][0][0]} and {src}: metric {m.kind!r} "
                                      "is computed on the seed-averaged curve, so a cell's seeds cannot be combined "
                                      "across sources; rerun the report from the run folders of all its seeds")
                kept[cell] = qs
            for k in seeds:
                if k in seeds_of.get(cell, {}):
                    raise ReportError(f"{cell[0]}/{cell[1]} seed {k} is in both {seeds_of[cell][k]} and {src}: "
                                      "drop it from one source")
                seeds_of.setdefault(cell, {})[k] = str(src)
            rows = given.get(cell, {})
            if whole and not rows:  # its summary is kept as it is; no per-seed values to recover
                new = []
            elif rows:
                if set(rows) != set(seeds):
                    raise ReportError(f"{src}: {cell[0]}/{cell[1]} summarizes seeds {list(seeds)} but "
                                      f"{seeds_csv.name} holds seeds {sorted(rows)}")
                new = [{c: rows[k].get(c, "") for c in SEED_COLUMNS} for k in seeds]
            else:
                new = [{"experiment": names, "budget": qs[qnames[0]]["budget"], "task": cell[0], "method": cell[1],
                        "seed": ""} for _ in seeds]
                for q in qnames:
                    r = qs[q]
                    vals = recover_seeds(len(seeds), _num(r["value"]), 0.0 if len(seeds) == 1 else _num(r["std"]),
                                         _num(r["ci_low"]), _num(r["ci_high"]))
                    if vals is None:
                        raise ReportError(f"{summary_csv}: {cell[0]}/{cell[1]} ({len(seeds)} seeds) has no per-seed "
                                          f"rows in {seeds_csv.name}, and only summaries of 3 seeds or fewer can be "
                                          "recovered exactly")
                    for row, v in zip(new, vals, strict=True):
                        row[q] = repr(float(v))
            per_seed.setdefault(cell, []).extend(new)
            cells.setdefault(cell, []).append((str(src), seeds, "recorded" if rows else "kept" if whole else "recovered"))
        if curves_csv.exists():
            for r in _read_rows(curves_csv):
                if not keep(r["task"]):
                    continue
                c = evals.setdefault((r["task"], r["method"], int(r["seed"])),
                                     {"env_steps": [], "episodes": [], m.column: []})
                c["env_steps"].append(_num(r["env_steps"]))
                c["episodes"].append(_num(r["episodes"]))
                c[m.column].append(_num(r["value"]))
        machines += [x for x in _md_lines(src / f"{names}.md", "machine") if x not in machines]
        commits += [x for x in _md_lines(src / f"{names}.md", "commit") if x not in commits]
    budgets.discard("")
    if len(budgets) > 1:
        raise ReportError(f"the sources hold several budgets ({', '.join(sorted(budgets))}); merge one at a time")
    budget = budgets.pop() if budgets else None
    rows_order: list[tuple[str, str]] = []
    if budget in experiment.grids:
        g = experiment.grids[budget]
        rows_order = [(t, mm) for t in g.tasks for mm in g.methods if (t, mm) not in g.exclude]
    rows_order += sorted(set(per_seed) - set(rows_order))
    quantities, curves, seed_out = [], {}, []
    for cell in rows_order:
        rows = per_seed.get(cell, [])
        seeds = tuple(sorted(seeds_of.get(cell, {})))
        paper = experiment.paper_numbers.get(cell, {})
        mine = sorted(k for k in evals if k[:2] == cell)
        if mine:
            curves[cell] = align_curves([np.array(evals[k]["env_steps"]) for k in mine],
                                        [np.array(evals[k][m.column]) for k in mine])
        redo = cell in kept and bool(mine) and tuple(k[2] for k in mine) == seeds
        if redo:  # a curve metric whose every seed's curve is recorded: recomputed from the curves
            found = {q: (value, std, ci) for q, value, std, ci in _metric_values(m.kind, m.within, [], m.column,
                                                                                  curves[cell])}
            peak = max_average_return(curves[cell][1])[1]
            by_seed = {int(r["seed"]): r for r in rows if r.get("seed", "") != ""}
            for k, sd in enumerate(seeds):
                if sd in by_seed:
                    by_seed[sd][m.kind] = repr(float(curves[cell][1][k, peak]))
            cells[cell] = [(src, ks, "curves") for src, ks, _ in cells[cell]]
        for q in qnames:
            x = np.array([_num(r.get(q)) for r in rows])
            if redo:
                value, std, (lo, hi) = found[q]
                quantities.append(Quantity(*cell, q, seeds, value, std, lo, hi, paper.get(q, math.nan)))
            elif cell in kept:  # a curve metric without its curves: the source's own summary of the cell
                r = kept[cell][q]
                quantities.append(Quantity(*cell, q, seeds, _num(r["value"]), _num(r["std"]), _num(r["ci_low"]),
                                           _num(r["ci_high"]), paper.get(q, math.nan)))
            elif x.size:
                quantities.append(Quantity(*cell, q, seeds, float(np.nanmean(x)), sample_std(x), *bootstrap_ci(x),
                                           paper.get(q, math.nan)))
            else:
                quantities.append(Quantity(*cell, q, (), math.nan, math.nan, math.nan, math.nan,
                                           paper.get(q, math.nan)))
        seed_out += sorted(rows, key=lambda r: (r["seed"] == "", int(r["seed"]) if r["seed"] != "" else 0))
    cmd = command or (f"python -m common.report {names} --merge " + " ".join(map(str, sources))
                      + (f" --tasks {','.join(tasks)}" if tasks else "") + f" --out {out_dir}")
    merged = Merged(cmd, tuple(map(str, sources)), {c: tuple(v) for c, v in cells.items()}, tuple(machines),
                    tuple(commits))
    s = Summary(experiment, budget, "", tuple(rows_order), tuple(quantities), curves, (), (),
                tuple(_typed_seed_row(r) for r in seed_out),
                {k: {c: np.array(v) for c, v in evals[k].items()} for k in evals}, merged)
    return write_files(s, out_dir)
