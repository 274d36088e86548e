"""Numbers in the repository's pages, generated from the committed result tables, never typed.

A page (``README.md``, a chapter's ``REPORT.md`` or ``RESULTS.md``) holds blocks between two marker lines::

    <!-- report:table table_4_2 tasks=Ant-v5 begin: by `python -m common.pages`; do not edit -->
    ...
    <!-- report:table end -->

``python -m common.pages`` rewrites every block of every page from the chapter's ``results/`` (the folder
beside the page; ``from=DIR`` names another, relative to the page); ``--check`` rewrites nothing and exits 1
when a block differs from what the data give (``make verify`` runs it through ``verify/test_pages.py``). Kinds:

- ``table EXPERIMENT [tasks=A,B] [methods=a,b] [from=DIR]``: the experiment's summary rows
  (``<experiment>.csv``: ours as mean ± sample std [95% percentile bootstrap CI] over seeds, beside the
  thesis's value) and, from ``<experiment>_seeds.csv`` where committed, each cell's final performance
  (the last 10% of the run) and area under the curve with 95% BCa intervals over seeds;
- ``claims EXPERIMENT``: the verdict of every claim of the chapter's ledger that the experiment tests
  (``common.claims``), with its interval, seeds and the thesis's region;
- ``verdicts PAPER``: how many of the chapter's claims each verdict holds, and how many are decided by
  runs rather than computed exactly;
- ``provenance EXPERIMENT [from=DIR]``: the budget, seeds, machines and commits that
  ``<experiment>.md`` (the report :mod:`common.report` wrote beside the CSV) records, and its command.
"""

from __future__ import annotations

import argparse
import csv
import math
import re
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np

from common import runs, stats
from common.text import md_cell
from common.writers import QUANTITY_TEXT, fmt

ROOT = Path(__file__).resolve().parents[1]
KINDS = ("table", "claims", "provenance", "verdicts")
_BEGIN = re.compile(r"^<!-- report:(\w+) (.*?) ?begin: by `python -m common\.pages`; do not edit -->$")


class PageError(Exception):
    """A block that names an unknown kind, option or experiment, or data that are not committed."""


def begin_line(kind: str, args: str) -> str:
    """The first marker line of a block."""
    return f"<!-- report:{kind} {args} begin: by `python -m common.pages`; do not edit -->"


def end_line(kind: str) -> str:
    """The last marker line of a block."""
    return f"<!-- report:{kind} end -->"


def pages(root: Path = ROOT) -> list[Path]:
    """Every page that may hold blocks: the top-level README and each chapter's markdown files."""
    return [p for p in [root / "README.md", *sorted((root / "papers").glob("*/*.md"))] if p.exists()]


def _options(args: str, where: str) -> tuple[str, dict[str, str]]:
    words = args.split()
    if not words:
        raise PageError(f"{where}: a block names its experiment first (e.g. `report:table table_4_2 ...`)")
    opts = {}
    for w in words[1:]:
        k, sep, v = w.partition("=")
        if not sep or k not in ("tasks", "methods", "from"):
            raise PageError(f"{where}: option {w!r} is not one of tasks=A,B methods=a,b from=DIR")
        opts[k] = v
    return words[0], opts


def _read(path: Path) -> list[dict[str, str]]:
    if not path.exists():
        raise PageError(f"{path.relative_to(ROOT) if path.is_relative_to(ROOT) else path} is not committed")
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def _num(v: str | None) -> float:
    return float(v) if v not in (None, "") else math.nan


def _keep(opts: Mapping[str, str]) -> Callable[[Mapping[str, str]], bool]:
    tasks = set(opts["tasks"].split(",")) if "tasks" in opts else None
    methods = set(opts["methods"].split(",")) if "methods" in opts else None
    return lambda r: (tasks is None or r["task"] in tasks) and (methods is None or r["method"] in methods)


def _interval(vals: Sequence[float]) -> str:
    vals = [v for v in vals if np.isfinite(v)]
    if not vals:
        return "—"
    p, lo, hi, _ = stats.mean_interval(vals)
    return fmt(p) + (f" [{fmt(lo)}, {fmt(hi)}]" if len(vals) > 1 and np.isfinite(lo) else "")


def table_block(results: Path, experiment: str, opts: Mapping[str, str]) -> list[str]:
    """The ``table`` block's lines (see the module docstring)."""
    keep = _keep(opts)
    rows = [r for r in _read(results / f"{experiment}.csv") if keep(r)]
    if not rows:
        raise PageError(f"{results / experiment}.csv has no row for {dict(opts)}")
    seeds_path = results / f"{experiment}_seeds.csv"
    per_seed: dict[tuple[str, str], list[dict[str, str]]] = {}
    if seeds_path.exists():
        for r in _read(seeds_path):
            if keep(r):
                per_seed.setdefault((r["task"], r["method"]), []).append(r)
    quantities = list(dict.fromkeys(r["quantity"] for r in rows))
    header = ["task", "method", "seeds"]
    for q in quantities:
        name = QUANTITY_TEXT.get(q, q).format(within=0.05)
        header += [f"{name}, ours", f"{name}, thesis"]
    if per_seed:
        header += ["final (last 10%)", "area under the curve / steps"]
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    cells = list(dict.fromkeys((r["task"], r["method"]) for r in rows))
    by = {(r["task"], r["method"], r["quantity"]): r for r in rows}
    for task, method in cells:
        first = by[(task, method, quantities[0])]
        line = [task, method, first["n_seeds"]]
        for q in quantities:
            r = by.get((task, method, q))
            if r is None or int(r["n_seeds"] or 0) == 0:
                line += ["not run", fmt(_num(r["paper"])) if r else "—"]
                continue
            v = fmt(_num(r["value"]))
            if int(r["n_seeds"]) > 1:
                v += f" ± {fmt(_num(r['std']))} [{fmt(_num(r['ci_low']))}, {fmt(_num(r['ci_high']))}]"
            line += [v, fmt(_num(r["paper"]))]
        if per_seed:
            mine = per_seed.get((task, method), [])
            line += [_interval([_num(r.get("final")) for r in mine]), _interval([_num(r.get("auc")) for r in mine])]
        out.append("| " + " | ".join(line) + " |")
    rel = results.relative_to(ROOT) if results.is_relative_to(ROOT) else results
    out += ["", f"Ours: mean ± sample std over seeds [95% percentile bootstrap interval over seeds]; final and area "
                f"under the curve: seed mean [95% BCa interval]; — where the thesis gives no number. Data: "
                f"`{rel}/{experiment}.csv`" + (f", `{experiment}_seeds.csv`." if per_seed else ".")]
    return out


def _md_field(md: Path, key: str) -> str | None:
    for line in md.read_text(encoding="utf-8").splitlines():
        if line.startswith(f"| {key} | "):
            return line[len(f"| {key} | "):].rstrip(" |")
    return None


def provenance_block(results: Path, experiment: str) -> list[str]:
    """The ``provenance`` block's lines: what ``<experiment>.md`` records of the runs behind the numbers."""
    md = results / f"{experiment}.md"
    if not md.exists():
        raise PageError(f"{md} is not committed")
    text = md.read_text(encoding="utf-8").splitlines()
    how = next((line for line in text if line.startswith(("Generated by", "Merged by"))), "")
    cmd = re.search(r"`([^`]+)`", how)
    out = ["| | |", "|---|---|"]
    for key in ("budget", "seeds", "machine", "commit"):
        v = _md_field(md, key)
        if v is not None:
            out.append(f"| {key} | {v} |")
    if cmd:
        out.append(f"| {'merged by' if how.startswith('Merged') else 'report'} | `{cmd.group(1)}` |")
    out.append(f"| full report | `{results.relative_to(ROOT) if results.is_relative_to(ROOT) else results}/"
               f"{experiment}.md` |")
    return out


_CLAIMS_CACHE: dict[Path, list] = {}


def _claim_results(root: Path) -> list:
    if root not in _CLAIMS_CACHE:
        from common import claims

        _CLAIMS_CACHE[root] = claims.build(root)[1]
    return _CLAIMS_CACHE[root]


def _region(region: tuple[float, float] | None, strict: bool) -> str:
    """The thesis's side of a claim's bound, as the ledger states it."""
    if not region:
        return "—"
    lo, hi = region
    if math.isinf(hi) and math.isfinite(lo):
        return f"{'>' if strict else '>='} {fmt(lo)}"
    if math.isinf(lo) and math.isfinite(hi):
        return f"{'<' if strict else '<='} {fmt(hi)}"
    return f"in [{fmt(lo)}, {fmt(hi)}]"


def claims_block(paper: str, experiment: str, root: Path = ROOT) -> list[str]:
    """The ``claims`` block's lines: each claim of ``paper``'s ledger tested by ``experiment``, with its verdict."""
    found = [r for lg, rs in _claim_results(root) if lg.paper == paper for r in rs
             if r.claim.experiment == experiment]
    if not found:
        raise PageError(f"no claim of {paper}/claims.toml is tested by {experiment!r}")
    out = ["| claim | the thesis says | ours | thesis's region | seeds | verdict |", "|---|---|---|---|---|---|"]
    for r in found:
        if math.isfinite(getattr(r, "point", math.nan)):
            ours = f"{md_cell(r.quantity)} = {fmt(r.point)}"
            if math.isfinite(r.low) and math.isfinite(r.high) and (r.low, r.high) != (r.point, r.point):
                ours += f" [{fmt(r.low)}, {fmt(r.high)}]"
        else:
            ours = md_cell(r.reason or r.no_data or "—")
        out_region = _region(r.region, r.claim.direction in ("better", "p_improvement"))
        seeds = "/".join(map(str, r.seeds)) if r.seeds else "—"
        out.append(f"| {r.claim.id} | {md_cell(r.claim.thesis)} | {ours} | {out_region} | {seeds} | **{r.verdict}** |")
    out += ["", f"Verdicts by `python -m common.claims` from `papers/{paper}/claims.toml` (its CLAIMS.md explains "
                "each measure)."]
    return out


def verdicts_block(paper: str, root: Path = ROOT) -> list[str]:
    """The ``verdicts`` block's lines: the count of each verdict over ``paper``'s ledger."""
    from common import claims

    found = [r for lg, rs in _claim_results(root) if lg.paper == paper for r in rs]
    if not found:
        raise PageError(f"papers/{paper}/claims.toml holds no claim")
    exact = sum(1 for r in found if r.claim.source is not None and r.claim.source.kind == "exact")
    checks = next((len(lg.checks) for lg, _ in _claim_results(root) if lg.paper == paper), 0)
    out = ["| verdict | claims |", "|---|---|"]
    out += [f"| {v} | {sum(1 for r in found if r.verdict == v)} |" for v in claims.VERDICTS]
    out += ["", f"{len(found) - exact} claims decided by runs (those marked not run included), {exact} by an exact "
                f"computation, and {checks} more checked by tests that `make verify` runs "
                f"(`papers/{paper}/claims.toml`, `papers/{paper}/CLAIMS.md`)."]
    return out


def render(page: Path, root: Path = ROOT) -> str:
    """``page``'s text with every block rewritten from the data."""
    lines = page.read_text(encoding="utf-8").split("\n")
    out: list[str] = []
    i = 0
    paper = page.parent.name if page.parent.parent.name == "papers" else None
    while i < len(lines):
        m = _BEGIN.match(lines[i])
        if not m:
            out.append(lines[i])
            i += 1
            continue
        kind, args = m.group(1), m.group(2)
        where = f"{page.relative_to(root) if page.is_relative_to(root) else page}:{i + 1}"
        if kind not in KINDS:
            raise PageError(f"{where}: block kind {kind!r} is not one of {', '.join(KINDS)}")
        end = end_line(kind)
        try:
            j = lines.index(end, i + 1)
        except ValueError:
            raise PageError(f"{where}: no closing `{end}` line") from None
        experiment, opts = _options(args, where)
        results = (page.parent / opts["from"]).resolve() if "from" in opts else page.parent / "results"
        if kind == "table":
            body = table_block(results, experiment, opts)
        elif kind == "provenance":
            body = provenance_block(results, experiment)
        elif kind == "verdicts":
            body = verdicts_block(experiment, root)
        else:
            if paper is None:
                raise PageError(f"{where}: a claims block belongs in a chapter's page (papers/<paper>/)")
            body = claims_block(paper, experiment, root)
        out += [lines[i], "", *body, "", end]
        i = j + 1
    return "\n".join(out)


def main(argv: Sequence[str] | None = None) -> int:
    """CLI: rewrite (or with ``--check`` compare) every page's blocks; 0 ok, 1 out of date, 2 a bad block."""
    p = argparse.ArgumentParser(prog="python -m common.pages", description=__doc__.split("\n\n")[0])
    p.add_argument("pages", nargs="*", help="pages to rewrite (default: README.md and papers/*/*.md)")
    p.add_argument("--check", action="store_true", help="rewrite nothing; exit 1 if a page's blocks are out of date")
    args = p.parse_args(argv)
    stale = []
    try:
        for page in [Path(x).resolve() for x in args.pages] or pages():
            text = page.read_text(encoding="utf-8")
            new = render(page)
            if new != text:
                stale.append(page)
                if not args.check:
                    runs.atomic_write_text(page, new)
    except PageError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    for page in stale:
        print(f"{'out of date' if args.check else 'rewrote'}: {page.relative_to(ROOT) if page.is_relative_to(ROOT) else page}")
    return 1 if (args.check and stale) else 0


if __name__ == "__main__":
    sys.exit(main())
