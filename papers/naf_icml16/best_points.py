"""Pick each domain's best 3.3.1 sweep point from a screening report.

The thesis "report[s] the best performance for each domain in Table 3.2" over its sweep (3.3.1).
``screen_3_2`` runs a reduced sweep at a short budget; its report CSV (``python -m common.report screen_3_2
--out DIR``) holds each cell's seed-mean best test reward. This module reads that CSV and, per (domain,
algorithm), keeps the point with the highest seed-mean best test reward (ties: fewer episodes to within
5% of it, then the name), and writes the choice as JSON for ``table_3_2_best``
(:data:`papers.naf_icml16.experiments.BEST_POINTS_FILE`)::

    python -m papers.naf_icml16.best_points papers/naf_icml16/results/bn_diagnosis_and_screen/screen_3_2.csv \\
        --out papers/naf_icml16/results/bn_diagnosis_and_screen/screen_3_2_best.json

The JSON also lists every screened point's score, so the choice can be read beside the alternatives.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

from common.runs import atomic_write_text
from papers.naf_icml16.experiments import SWEEP_METHODS


class BestPointsError(ValueError):
    """A screening CSV that cannot give a choice (no rows, a method that is not a sweep point)."""


def _algorithm(method: str) -> str:
    """``naf`` or ``ddpg``: the algorithm of a 3.3.1 sweep point (:data:`experiments.SWEEP_METHODS`)."""
    if method not in SWEEP_METHODS:
        raise BestPointsError(f"method {method!r} is not a 3.3.1 sweep point (expected one of experiments.SWEEP_METHODS, "
                              f"e.g. {SWEEP_METHODS[0]!r})")
    return method.split("-", 1)[0]


def scores(rows: Iterable[Mapping[str, str]]) -> dict[tuple[str, str], dict]:
    """(task, method) -> {"best_return", "episodes_to_within", "n_seeds"} from a report CSV's rows."""
    out: dict[tuple[str, str], dict] = {}
    for r in rows:
        if r["quantity"] not in ("best_return", "episodes_to_within"):
            continue
        cell = out.setdefault((r["task"], r["method"]), {"n_seeds": int(r["n_seeds"])})
        cell[r["quantity"]] = float(r["value"]) if r["value"] not in ("", "nan") else math.nan
    return out


def choose(cell_scores: Mapping[tuple[str, str], Mapping[str, float]]) -> dict[str, dict[str, str]]:
    """task -> {algorithm: the best point's method name}: highest best_return, then fewest episodes, then name."""
    ranked: dict[tuple[str, str], list[tuple[float, float, str]]] = {}
    for (task, method), sc in cell_scores.items():
        best = sc.get("best_return", math.nan)
        if math.isnan(best):
            continue
        eps = sc.get("episodes_to_within", math.nan)
        ranked.setdefault((task, _algorithm(method)), []).append((-best, math.inf if math.isnan(eps) else eps, method))
    if not ranked:
        raise BestPointsError("no screened cell has a best_return (was the report made from finished runs?)")
    out: dict[str, dict[str, str]] = {}
    for (task, algo), cands in sorted(ranked.items()):
        out.setdefault(task, {})[algo] = min(cands)[2]
    return out


def best_points(csv_path: str | Path) -> dict:
    """The JSON document: ``best`` (task -> algorithm -> method) and ``scores`` (every screened point)."""
    with open(csv_path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise BestPointsError(f"{csv_path}: no rows")
    sc = scores(rows)
    return {"source": str(csv_path), "rule": "max seed-mean best test reward; ties: fewer episodes to within 5%",
            "best": choose(sc),
            "scores": [{"task": t, "method": m, **v} for (t, m), v in sorted(sc.items())]}


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m papers.naf_icml16.best_points", description=__doc__.splitlines()[0])
    ap.add_argument("csv", help="the screen_3_2 report CSV (python -m common.report screen_3_2 --out DIR)")
    ap.add_argument("--out", required=True, help="the JSON to write (table_3_2_best reads experiments.BEST_POINTS_FILE)")
    args = ap.parse_args(argv)
    try:
        doc = best_points(args.csv)
    except (OSError, BestPointsError, KeyError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    atomic_write_text(Path(args.out), json.dumps(doc, indent=1) + "\n")
    for task, pts in doc["best"].items():
        print(f"{task}: " + ", ".join(f"{a} {m}" for a, m in pts.items()))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
