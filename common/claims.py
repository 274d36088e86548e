"""The claims ledger: every chapter's claims as data, their verdicts computed from committed results.

``python -m common.claims`` reads each ledger (``papers/<paper>/claims.toml``, ``common/claims.toml``),
computes every claim's verdict from the committed result CSVs (``results/``), and rewrites the
generated block (between :data:`BEGIN` and :data:`END`) of each chapter's ``CLAIMS.md`` and of the
top-level ``README.md``; the text outside the markers is left alone. ``--check`` writes nothing and
exits 1 if a generated block differs from what is committed (so a hand edit fails CI); ``--list``
prints the verdicts.

A claim states a direction on a metric, and :func:`verdict` compares the 95% interval of the
claim's quantity with the thesis's side of it:

- ``better``: method ``a`` better than ``b`` (the difference of their seed means, BCa over seeds;
  Welch's t from mean/std/n where only summaries are committed);
- ``not_worse``: ``a`` at most ``margin`` (a fraction of ``|mean b|``) worse than ``b``;
- ``ratio_at_least`` / ``ratio_at_most``: ``a``'s advantage factor over ``b`` (``mean b / mean a``
  for a lower-is-better metric such as episodes, else ``mean a / mean b``) against ``bound``;
- ``at_least`` / ``at_most`` / ``within``: ``a``'s seed mean against ``bound`` or ``range``;
- ``p_improvement``: the probability that ``a`` beats ``b`` on a random task of ``tasks`` (Agarwal
  et al. 2021; stratified bootstrap), above ``bound`` (default 1/2).

``consistent``: the interval lies on the thesis's side; ``inconsistent``: it lies on the other
side; ``undecided``: it straddles the boundary, reported with the seeds per method that the
observed effect and spread would need (:func:`common.stats.seeds_to_decide`); ``not run``: no
committed result for the claim's experiment, task or method, or (an ``unmeasured`` claim) a part
of the thesis's claim that no committed result can measure. Where a result is committed only as
a summary without the per-seed values a metric needs, the verdict is ``undecided`` and says so.

Where the per-seed values come from (in order): ``results/<experiment>_seeds.csv`` (written by
``common.report``); else the summary ``results/<experiment>.csv``, from which runs
of 3 or fewer seeds are recovered exactly (:func:`recover_seeds`); else the summary's mean, std
and seed count. Other committed tables are read by a claim's ``source`` table: ``seed_lists``
(per-seed values as ``;``-lists, ``-`` = never reached, censored at ``censored_at``),
``summary_text`` (cells ``"mean +- std [low high]"``) and ``exact`` (a computed, non-random
quantity such as a bound's worst ratio over all instances). Table 4.2's ``max_average_return`` is
read from ``results/<experiment>_curves.csv`` where it holds the cell's curves, so that the
interval re-picks the peak evaluation in each resample. Claims with an ``exact`` source are counted
apart from the claims decided by runs (:func:`common.claims_render.run_counts`).

The code is in four modules: :mod:`common.ledger` (the TOML schema, loading, validation),
:mod:`common.verdicts` (reading the committed samples, intervals, verdicts), :mod:`common.claims_render`
(the markdown blocks and plots) and this one (building every file's text, the CLI); every public
name is re-exported here.
"""

from __future__ import annotations

import argparse
import difflib
import sys
from collections.abc import Sequence
from pathlib import Path

from common.claims_render import (
    BEGIN,
    END,
    HOW_TO_READ,
    KIND_TEXT,
    _interval,
    _seeds,
    _warning,
    aggregate_lines,
    aggregate_values,
    chapter_block,
    plot_profile,
    readme_block,
    replace_block,
    run_counts,
)
from common.ledger import (
    COLUMN_HIGHER,
    DIRECTIONS,
    METRICS,
    RECOVERABLE,
    ROOT,
    SUMMARY_QUANTITIES,
    TWO_METHODS,
    VERDICTS,
    Aggregate,
    Check,
    Claim,
    ClaimsError,
    Ledger,
    MetricInfo,
    Source,
    _validate,
    ledger_paths,
    load_ledger,
)
from common.report import recover_seeds
from common.verdicts import (
    Result,
    Sample,
    command,
    evaluate,
    metric_column_higher,
    metric_higher,
    sample,
    verdict,
)

__all__ = [
    "BEGIN", "COLUMN_HIGHER", "DIRECTIONS", "END", "HOW_TO_READ", "KIND_TEXT", "METRICS", "RECOVERABLE", "ROOT",
    "SUMMARY_QUANTITIES", "TWO_METHODS", "VERDICTS", "Aggregate", "Check", "Claim", "ClaimsError", "Ledger",
    "MetricInfo", "Result", "Sample", "Source", "_interval", "_seeds", "_validate", "_warning", "aggregate_lines",
    "aggregate_values", "build", "chapter_block", "command", "evaluate", "ledger_paths", "load_ledger", "main",
    "metric_column_higher", "metric_higher", "plot_profile", "readme_block", "recover_seeds", "replace_block",
    "run_counts", "sample", "verdict",
]


def build(root: Path = ROOT) -> tuple[dict[Path, str], list[tuple[Ledger, list[Result]]]]:
    """Every generated file's new text, and the ledgers with their results."""
    ledgers = [load_ledger(p) for p in ledger_paths(root)]
    done = [(lg, [evaluate(lg, c) for c in lg.claims]) for lg in ledgers]
    out: dict[Path, str] = {}
    for lg, rs in done:
        if lg.claims_md is not None:
            out[lg.claims_md] = replace_block(lg.claims_md.read_text(encoding="utf-8"), chapter_block(lg, rs),
                                              lg.claims_md)
    readme = root / "README.md"
    out[readme] = replace_block(readme.read_text(encoding="utf-8"), readme_block(done), readme)
    return out, done


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry point: 0, 1 (``--check`` found a difference) or 2 (a malformed ledger)."""
    p = argparse.ArgumentParser(prog="python -m common.claims", description=__doc__.split("\n\n")[0])
    p.add_argument("--check", action="store_true", help="write nothing; exit 1 if a generated block is out of date")
    p.add_argument("--list", action="store_true", help="print every claim's verdict")
    p.add_argument("--no-plots", action="store_true", help="do not redraw the performance profiles")
    args = p.parse_args(argv)
    try:
        texts, done = build()
    except ClaimsError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.list:
        for lg, rs in done:
            for r in rs:
                print(f"{lg.paper:12s} {r.claim.id:6s} {r.verdict:13s} {_interval(r)}")
    stale = [path for path, text in texts.items() if path.read_text(encoding="utf-8") != text]
    if args.check:
        for path in stale:
            old = path.read_text(encoding="utf-8").splitlines()
            diff = difflib.unified_diff(old, texts[path].splitlines(), str(path), "regenerated", lineterm="", n=0)
            print("\n".join(list(diff)[:40]), file=sys.stderr)
        if stale:
            print(f"error: {len(stale)} generated block(s) out of date; run python -m common.claims", file=sys.stderr)
            return 1
        return 0
    from common import runs

    for path in stale:
        runs.atomic_write_text(path, texts[path])
        print(f"wrote {path.relative_to(ROOT)}")
    if not args.no_plots:
        for lg, _ in done:
            for agg in lg.aggregates:
                png = plot_profile(lg, agg)
                if png is not None:
                    print(f"wrote {png.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    from common.claims import main as _main  # the imported module's main (see common/report.py)

    sys.exit(_main())
