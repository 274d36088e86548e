"""common.claims (the ledger) and the per-run metrics: the verdict function on constructed cases, seed
recovery from summaries, censoring, Table 4.2's peak re-picked per resample, the README's counts, the
ledger's names, byte-for-byte regeneration of the tables, and CLAIMS.md prose that quotes the rows."""

from __future__ import annotations

import csv
import math
import re
from pathlib import Path

import numpy as np
import pytest

from common import claims, report, stats, sweep
from common.claims import Claim, Ledger, Source, verdict
from verify.test_report import rows_from, table32_experiment, write_run

INF = math.inf

# ----------------------------------------------------------------------------- the verdict function


@pytest.mark.parametrize("low, high, region, strict, expected", [
    (0.1, 0.6, (0.0, INF), True, "consistent"),           # a better than b: the whole interval above 0
    (-0.6, -0.1, (0.0, INF), True, "inconsistent"),       # wholly on the other side
    (-0.2, 0.4, (0.0, INF), True, "undecided"),           # straddles 0
    (-0.3, 0.0, (0.0, INF), True, "inconsistent"),        # at most 0 is not "better"
    (0.0, 0.3, (0.0, INF), True, "undecided"),            # touches the bound from the thesis's side
    (-0.5, -0.2, (-INF, 0.0), True, "consistent"),        # lower is better (episodes, distances)
    (2.0, 3.0, (2.0, INF), False, "consistent"),          # a ratio at least 2 (closed)
    (1.1, 1.9, (2.0, INF), False, "inconsistent"),
    (0.4, 0.8, (0.0, 1.0), False, "consistent"),          # within a range
    (1.2, 1.5, (0.0, 1.0), False, "inconsistent"),
    (0.8, 1.2, (0.0, 1.0), False, "undecided"),
    (math.nan, math.nan, (0.0, INF), True, "undecided"),  # no interval (one seed)
])
def test_verdict_constructed_cases(low, high, region, strict, expected):
    assert verdict(low, high, region, strict) == expected


def _ledger(tmp_path: Path) -> Ledger:
    (tmp_path / "results").mkdir(exist_ok=True)
    return Ledger(tmp_path / "claims.toml", "toy", "toy", "toy", None, (), (), ())


def _summary(path: Path, rows: list[tuple[str, str, str, list[float]]], experiment: str = "toy_exp") -> None:
    """A common.report summary CSV built from known per-seed values (its bootstrap, its columns)."""
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(report.CSV_COLUMNS)
        for task, method, quantity, vals in rows:
            x = np.array(vals, float)
            lo, hi = report.bootstrap_ci(x) if x.size else (math.nan, math.nan)
            cells = [x.mean(), report.sample_std(x), lo, hi] if x.size else [math.nan] * 4
            w.writerow([experiment, "local", task, method, quantity, x.size, " ".join(map(str, range(x.size)))]
                       + ["" if not np.isfinite(v) else repr(float(v)) for v in cells] + [""])


def _claim(**kw) -> Claim:
    base = dict(id="t", section="s", thesis="t", experiment="toy_exp", tasks=("cartpole",), metric="best_return",
                direction="better", a="A", b="B")
    return Claim(**{**base, **kw})


def test_evaluate_each_outcome_on_constructed_summaries(tmp_path):
    lg = _ledger(tmp_path)
    _summary(lg.results / "toy_exp.csv", [
        ("cartpole", "A", "best_return", [1.0, 1.1, 1.2]), ("cartpole", "B", "best_return", [0.0, 0.1, 0.2]),
        ("cartpole", "C", "best_return", [0.5, 1.5, 1.0]), ("cartpole", "D", "best_return", []),
        ("cartpole", "A", "episodes_to_within", [10.0, 20.0, 30.0]), ("cartpole", "B", "episodes_to_within", [50.0, 60.0, 55.0]),
        ("cartpole", "E", "best_return", [1.0, 2.0, 3.0, 4.0])])
    ok = claims.evaluate(lg, _claim())
    assert ok.verdict == "consistent" and ok.point == pytest.approx(1.0) and ok.seeds == (3, 3)
    assert all(s.kind == "recovered" for _, _, s in ok.samples)
    np.testing.assert_allclose(ok.samples[0][2].values, [1.0, 1.1, 1.2])  # the per-seed values behind the summary
    assert claims.evaluate(lg, _claim(a="B", b="A")).verdict == "inconsistent"
    undecided = claims.evaluate(lg, _claim(a="C", b="A"))
    assert undecided.verdict == "undecided" and undecided.to_decide > 3
    assert claims.evaluate(lg, _claim(a="D")).verdict == "not run"  # no finished seed
    assert claims.evaluate(lg, _claim(a="X")).verdict == "not run"  # not in the file
    fewer = claims.evaluate(lg, _claim(metric="episodes_to_within"))  # lower is better: A's 20 vs B's 55
    assert fewer.verdict == "consistent" and fewer.region == (-INF, 0.0)
    # 4 seeds cannot be recovered from a summary: Welch's t from mean, std and n
    welch = claims.evaluate(lg, _claim(a="E", b="B"))
    assert welch.samples[0][2].kind == "summary" and welch.interval.startswith("Welch")
    assert welch.verdict == "consistent"
    ratio = claims.evaluate(lg, _claim(metric="episodes_to_within", direction="ratio_at_least", bound=2.0))
    assert ratio.quantity == "B / A" and ratio.point == pytest.approx(55.0 / 20.0)
    assert claims.evaluate(lg, _claim(direction="at_least", bound=0.5, b="")).verdict == "consistent"
    assert claims.evaluate(lg, _claim(direction="within", range=(1.5, 2.0), b="")).verdict == "inconsistent"
    nw = claims.evaluate(lg, _claim(direction="not_worse", margin=0.1, a="C", b="A"))
    assert nw.region[0] == pytest.approx(-0.1 * 1.1) and nw.region[1] == INF


def test_evaluate_reads_the_per_seed_csv_first_and_reports_missing_metrics(tmp_path):
    lg = _ledger(tmp_path)
    _summary(lg.results / "table_3_2.csv", [("cartpole", "A", "best_return", [1.0, 1.1, 1.2]),
                                            ("cartpole", "B", "best_return", [0.0, 0.1, 0.2])], "table_3_2")
    final = claims.evaluate(lg, _claim(experiment="table_3_2", metric="final"))
    assert final.verdict == "undecided" and "per-seed results not committed" in final.reason
    assert "python -m common.sweep table_3_2 --budget local" in final.reason and final.no_data
    with open(lg.results / "table_3_2_seeds.csv", "w", newline="") as f:
        w = csv.DictWriter(f, report.SEED_COLUMNS)
        w.writeheader()
        for m, vals in (("A", [1.0, 1.2, 1.4, 1.1, 1.3]), ("B", [0.5, 0.7, 0.6, 0.4, 0.8])):
            for seed, v in enumerate(vals):
                w.writerow({"experiment": "table_3_2", "budget": "local", "task": "cartpole", "method": m,
                            "seed": seed, "final": v, "best_return": v})
    final = claims.evaluate(lg, _claim(experiment="table_3_2", metric="final"))
    assert final.verdict == "consistent" and final.seeds == (5, 5)
    assert final.samples[0][2].kind == "seeds" and final.interval == "BCa over seeds"


def test_steps_to_threshold_from_the_committed_curves(tmp_path):
    lg = _ledger(tmp_path)
    kw = dict(experiment="table_3_2", metric="steps_to_threshold", threshold=0.5)
    _summary(lg.results / "table_3_2.csv", [("cartpole", "A", "best_return", [1.0])], "table_3_2")
    assert claims.evaluate(lg, _claim(**kw)).no_data  # a summary but no curves: rerun
    curves = {("A", 0): [0.6, 0.7], ("A", 1): [0.2, 0.6], ("A", 2): [0.5, 0.9],
              ("B", 0): [0.1, 0.2, 0.3, 0.6], ("B", 1): [0.1, 0.1, 0.2, 0.3, 0.4], ("B", 2): [0.0, 0.2, 0.5]}
    lines = [",".join(report.CURVE_COLUMNS)]
    for (m, seed), ys in curves.items():
        lines += [f"local,cartpole,{m},{seed},{100.0 * (i + 1)},{i + 1},{y}" for i, y in enumerate(ys)]
    (lg.results / "table_3_2_curves.csv").write_text("\n".join(lines) + "\n")
    r = claims.evaluate(lg, _claim(**kw))
    a, b = r.samples[0][2], r.samples[1][2]
    assert a.values == (100.0, 200.0, 100.0) and b.values == (400.0, 500.0, 300.0) and b.censored == 1
    # B's censored seed (never reached 0.5; counted at its last evaluation, 500) can only make B look faster
    assert r.verdict == "consistent" and "cannot overturn" in r.reason
    with pytest.raises(claims.ClaimsError, match="threshold"):
        claims._validate(Ledger(Path("x"), "x", "", "", None, (_claim(metric="steps_to_threshold"),), (), ()))


def test_recover_seeds_from_report_summaries():
    for vals in ([-0.49, -0.47, -0.44], [3.0, 3.0, 7.0], [5.0, 1.0], [2.0]):
        x = np.array(vals)
        lo, hi = report.bootstrap_ci(x)
        got = claims.recover_seeds(x.size, float(x.mean()), report.sample_std(x) if x.size > 1 else 0.0, lo, hi)
        np.testing.assert_allclose(sorted(got), sorted(vals), rtol=1e-12)
    x = np.array([1.0, 2.0, 3.0, 10.0])  # 4 seeds: the percentile bounds are no longer the extremes
    assert claims.recover_seeds(4, x.mean(), x.std(ddof=1), *report.bootstrap_ci(x)) is None
    assert claims.recover_seeds(3, 2.0, 5.0, 1.0, 3.0) is None  # the std does not match: not a 3-seed summary


def test_p_improvement_claim_and_censored_seed_lists(tmp_path):
    lg = _ledger(tmp_path)
    rows = [(t, m, "best_return", list(v)) for t in ("t1", "t2", "t3")
            for m, v in (("A", [1.0, 1.1, 1.2]), ("B", [0.0, 0.1, 0.2]))]
    _summary(lg.results / "toy_exp.csv", rows)
    p = claims.evaluate(lg, _claim(direction="p_improvement", tasks=("t1", "t2", "t3")))
    assert p.point == 1.0 and p.low == 1.0 and p.verdict == "consistent"
    (lg.results / "eff.csv").write_text("task,method,frac,episodes_base_per_seed,episodes_method_per_seed\n"
                                        "r,fast,0.9,80;70;50,15;20;15\nr,slow,0.9,80;70;50,-;-;-\n")
    src = Source("seed_lists", "eff.csv", (("frac", "0.9"),), column="episodes_method_per_seed", base="base",
                 base_column="episodes_base_per_seed")
    eff = dict(tasks=("r",), metric="episodes_to_threshold", source=src, command="x", b="base")
    fast = claims.evaluate(lg, _claim(a="fast", direction="ratio_at_least", bound=2.0, **eff))
    assert fast.point == pytest.approx((200 / 3) / (50 / 3)) and fast.verdict == "consistent"
    with pytest.raises(claims.ClaimsError, match="censored_at"):
        claims.evaluate(lg, _claim(a="slow", direction="ratio_at_least", bound=2.0, **eff))
    # never reached within 60 episodes: counted at 60, a lower bound of its true episodes. The factor
    # 66.7 / 60 is then an upper bound: "below 2" (inconsistent) is safe; had the runs stopped at 20
    # episodes, "slow is faster" (consistent) would not be.
    slow = claims.evaluate(lg, _claim(a="slow", direction="ratio_at_least", bound=2.0, censored_at=(("slow", 60.0),),
                                      **eff))
    assert slow.verdict == "inconsistent" and "cannot overturn" in slow.reason
    better = claims.evaluate(lg, _claim(a="slow", direction="better", censored_at=(("slow", 20.0),), **eff))
    assert better.verdict == "undecided" and "not safe" in better.reason


def test_summary_text_and_exact_sources(tmp_path):
    lg = _ledger(tmp_path)
    (lg.results / "async.csv").write_text("workers,seeds,last\n1,3,-68.55 +- 3.30 [-72.36 -66.49]\n"
                                          "2,3,-57.23 +- 2.76 [-59.11 -54.06]\n")
    src = Source("summary_text", "async.csv", method_column="workers", column="last", count_column="seeds",
                 methods=(("w1", "1"), ("w2", "2")))
    r = claims.evaluate(lg, _claim(a="w2", b="w1", metric="mean_return", source=src, command="x"))
    vals = r.samples[1][2].values
    assert r.samples[1][2].kind == "recovered" and vals[0] == -72.36 and vals[1] == pytest.approx(-66.80)
    assert r.verdict == "consistent"
    (lg.results / "bounds.csv").write_text("family,statement,instances,max_ratio\nf1,thm,10,0.5\nf2,thm,5,0.9\n"
                                           "f1,typo,10,0.2\nf2,typo,5,6.0\n")
    ex = Source("exact", "bounds.csv", task_column="family", method_column="statement", column="max_ratio",
                count_column="instances")
    kw = dict(tasks=("f1", "f2"), metric="bound_ratio", direction="at_most", bound=1.0, b="", source=ex, command="x")
    assert claims.evaluate(lg, _claim(a="thm", **kw)).verdict == "consistent"
    typo = claims.evaluate(lg, _claim(a="typo", **kw))
    assert typo.verdict == "inconsistent" and typo.point == 6.0 and claims._seeds(typo) == "exact (15 instances)"


def test_malformed_ledgers_fail_with_the_key(tmp_path):
    bad = tmp_path / "claims.toml"
    bad.write_text('paper = "x"\n[[claim]]\nid = "1"\nsection = ""\nthesis = ""\nexperiment = "e"\ntasks = ["t"]\n'
                   'metric = "best"\ndirection = "better"\na = "A"\nb = "B"\n')
    with pytest.raises(claims.ClaimsError, match="metric 'best'"):
        claims.load_ledger(bad)
    bad.write_text('paper = "x"\n[[claim]]\nid = "1"\nsurprise = 1\n')
    with pytest.raises(claims.ClaimsError, match="unknown key"):
        claims.load_ledger(bad)
    with pytest.raises(claims.ClaimsError, match="no generated block"):
        claims.replace_block("no markers here", "x", tmp_path / "CLAIMS.md")


# ----------------------------------------------------------------------------- Table 4.2's peak, re-picked per resample

# Two methods whose seeds peak at different evaluations: A's seed-mean curve peaks at the 3rd
# evaluation (A's seeds 0-1 peak at the 2nd, 2-4 at the 4th), B's at the 2nd.
PEAK_A = np.array([[0.0, 9.0, 6.0, 1.0], [0.0, 8.0, 6.0, 2.0], [0.0, 2.0, 6.5, 9.0], [0.0, 1.0, 6.5, 8.0],
                   [0.0, 2.0, 6.0, 9.5]])
PEAK_B = np.array([[0.0, 6.0, 5.0, 1.0], [0.0, 5.5, 5.0, 2.0], [0.0, 5.0, 4.5, 3.0], [0.0, 4.0, 5.5, 2.0],
                   [0.0, 6.5, 4.0, 3.0]])


def _write_peak_results(results: Path, with_curves: bool) -> None:
    """table_4_2's per-seed CSV (each seed's value at its cell's full-data peak, as common.report writes
    it) and, if asked, its curves CSV, for PEAK_A and PEAK_B on HalfCheetah-v5."""
    with open(results / "table_4_2_seeds.csv", "w", newline="") as f:
        w = csv.DictWriter(f, report.SEED_COLUMNS)
        w.writeheader()
        for m, y in (("A", PEAK_A), ("B", PEAK_B)):
            peak = int(np.argmax(y.mean(axis=0)))
            for seed in range(y.shape[0]):
                w.writerow({"experiment": "table_4_2", "budget": "local", "task": "HalfCheetah-v5", "method": m,
                            "seed": seed, "max_average_return": y[seed, peak]})
    if with_curves:
        lines = [",".join(report.CURVE_COLUMNS)]
        for m, y in (("A", PEAK_A), ("B", PEAK_B)):
            for seed in range(y.shape[0]):
                lines += [f"local,HalfCheetah-v5,{m},{seed},{1000.0 * (t + 1) + seed},{t + 1},{v}"
                          for t, v in enumerate(y[seed])]
        (results / "table_4_2_curves.csv").write_text("\n".join(lines) + "\n")


def test_peak_difference_interval_re_picks_each_methods_peak():
    point, lo, hi, how = stats.peak_difference_interval(PEAK_A, PEAK_B)
    assert point == pytest.approx(PEAK_A.mean(0).max() - PEAK_B.mean(0).max()) and how == "BCa"
    # the statistic of one resample, by hand: A's seeds (0, 0, 1, 3, 3) peak at the 2nd evaluation
    stat = stats._peak_statistic((PEAK_A, PEAK_B), lambda pa, pb: pa - pb)
    ia, ib = np.array([[0, 0, 1, 3, 3.0]]), np.array([[2, 2, 2, 2, 2.0]])
    assert stat(ia, ib)[0] == pytest.approx(PEAK_A[[0, 0, 1, 3, 3]].mean(0).max() - 5.0)
    # fixing each method's evaluation at the full data's peak gives another (narrower) interval
    fixed = stats.difference_interval(PEAK_A[:, 2], PEAK_B[:, 1])
    assert fixed[0] == pytest.approx(point) and (lo, hi) != pytest.approx(fixed[1:3], abs=0.05)
    assert lo < fixed[1] - 0.1 or hi > fixed[2] + 0.1
    one = stats.peak_interval(PEAK_A)
    assert one[0] == pytest.approx(6.2) and one[1] < one[0] < one[2]


def test_max_average_return_claim_re_picks_the_peak_from_the_committed_curves(tmp_path):
    """The claim's interval comes from the curves CSV (peak re-picked), not from the per-seed values at the
    full data's peak evaluation; without curves it falls back to those, and says so."""
    lg = _ledger(tmp_path)
    kw = dict(experiment="table_4_2", tasks=("HalfCheetah-v5",), metric="max_average_return")
    fixed = stats.difference_interval(PEAK_A[:, 2], PEAK_B[:, 1])  # each seed at its cell's full-data peak
    _write_peak_results(lg.results, with_curves=True)
    new = claims.evaluate(lg, _claim(**kw))
    assert new.point == pytest.approx(fixed[0])
    assert (new.low, new.high) != pytest.approx(fixed[1:3], abs=0.05)
    assert (new.low, new.high) == pytest.approx(stats.peak_difference_interval(PEAK_A, PEAK_B)[1:3])
    assert "re-picked per resample" in new.interval and new.samples[0][2].kind == "peak"
    one = claims.evaluate(lg, _claim(direction="at_least", bound=5.0, b="", **kw))
    assert (one.low, one.high) == pytest.approx(stats.peak_interval(PEAK_A)[1:3]) and "re-picked" in one.interval
    (lg.results / "table_4_2_curves.csv").unlink()  # no curves committed: the per-seed values, and the text says so
    old = claims.evaluate(lg, _claim(**kw))
    assert (old.point, old.low, old.high) == pytest.approx(fixed[:3]) and "not re-picked" in old.interval
    assert old.samples[0][2].kind == "seeds"


# ----------------------------------------------------------------------------- counts and unmeasured parts


def test_readme_counts_exact_computations_apart_from_claims_tested_by_runs(tmp_path):
    lg = _ledger(tmp_path)
    _summary(lg.results / "toy_exp.csv", [("cartpole", "A", "best_return", [1.0, 1.1, 1.2]),
                                          ("cartpole", "B", "best_return", [0.0, 0.1, 0.2])])
    (lg.results / "bounds.csv").write_text("family,statement,instances,max_ratio\nf1,thm,10,0.5\n")
    ex = Source("exact", "bounds.csv", task_column="family", method_column="statement", column="max_ratio",
                count_column="instances")
    run = claims.evaluate(lg, _claim(id="r1"))
    exact = claims.evaluate(lg, _claim(id="x1", tasks=("f1",), metric="bound_ratio", direction="at_most",
                                       bound=1.0, a="thm", b="", source=ex, command="x"))
    assert run.verdict == exact.verdict == "consistent"
    block = claims.readme_block([(lg, [run, exact])])
    assert "1 claims are tested by runs (1 decided" in block and "1 more are exact computations" in block
    assert "| toy | 1 | 1 | 0 | 0 | 0 | 1 (1 consistent) | 0 |" in block
    assert "Seeds: 1 of the claims" in block  # 3 seeds per method; the exact claim has none
    c = claims.run_counts([run, exact])
    assert c.n_runs == 1 and c.n_exact == 1 and c.runs["consistent"] == 1 and c.exact["consistent"] == 1
    assert c.few_seeds == ("r1",)


def test_unmeasured_claims_load_and_report_not_run(tmp_path):
    """A part of a claim that no committed result measures is a row marked not run, with why."""
    path = tmp_path / "claims.toml"
    path.write_text('paper = "x"\n[[claim]]\nid = "1"\nsection = ""\nthesis = "a drop"\nexperiment = "e"\n'
                    'tasks = ["t"]\nunmeasured = "no metric reads it"\n')
    lg = claims.load_ledger(path)
    c = lg.claims[0]
    assert c.unmeasured and c.metric == c.direction == c.a == ""
    r = claims.evaluate(lg, c)
    assert r.verdict == "not run" and "not measurable from the committed results: no metric reads it" in r.reason
    path.write_text(path.read_text() + 'metric = "final"\n')
    with pytest.raises(claims.ClaimsError, match="unmeasured"):
        claims.load_ledger(path)


def test_chapter_3_switch_off_claim_rows_say_no_more_than_their_tests():
    lg = claims.load_ledger(claims.ROOT / "papers" / "naf_icml16" / "claims.toml")
    by = {c.id: c for c in lg.claims}
    assert "10" not in by and by["10a"].metric == "final" and by["10a"].direction == "better"
    assert "drop" not in by["10a"].thesis and "diverg" not in by["10a"].thesis
    assert "drop" in by["10b"].thesis and by["10b"].unmeasured and "diverg" in by["10c"].thesis and by["10c"].unmeasured
    assert {claims.evaluate(lg, by[i]).verdict for i in ("10b", "10c")} == {"not run"}


# ----------------------------------------------------------------------------- prose that quotes a claim's row

_NUM = r"[-+−]?\d[\d,]*(?:\.\d+)?"
_IV = rf"(?P<point>{_NUM})x?(?: sooner| faster)? \[(?P<lo>{_NUM}), (?P<hi>{_NUM})\]"
QUOTE_PATTERNS = (
    # "claim 9e: 5.53 [4.05, 6.82]", "(9e: 5.53 [4.05, 6.82]", "Claim 10a** ... -41 [-84, -13]" (no other interval between)
    re.compile(rf"(?:\b[Cc]laims? |\()(?P<id>\d+[a-z]?(?:-best)?)\b(?:\*\*)?[:,]? (?:[^\[\]\n]{{0,80}}?)(?<![\d.]){_IV}"),
    # "5.53x [4.05, 6.82] ... (9e, **consistent**)", "(9e: the thesis's 2-5x, **consistent**)"
    re.compile(rf"(?<![\d.]){_IV}[^\[\]\n]{{0,80}}?\((?P<id>\d+[a-z]?(?:-best)?)[,:][^()\n]{{0,40}}?\*\*"),
    # "7f comes out **consistent** (+163 [53, 309])"
    re.compile(rf"\b(?P<id>\d+[a-z]?(?:-best)?)\b[^\[\]\n]{{0,40}}?\*\*(?:in)?consistent\*\*[^\[\]\n]{{0,10}}?\({_IV}"),
    re.compile(rf"\b(?P<id>\d+[a-z]?(?:-best)?)\b[^\[\]\n]{{0,40}}?\*\*undecided\*\*[^\[\]\n]{{0,10}}?\({_IV}"),
)


def _num(text: str) -> float:
    return float(text.replace("−", "-").replace(",", "").lstrip("+"))


def _agrees(prose: str, value: float) -> bool:
    """The prose's number is the row's, to the prose's own decimals."""
    decimals = len(prose.split(".")[1]) if "." in prose else 0
    return abs(_num(prose) - value) <= 0.5 * 10.0 ** -decimals + 1e-9 * max(1.0, abs(value))


def prose_disagreements(text: str, results: dict[str, claims.Result]) -> list[str]:
    """Intervals the prose of a CLAIMS.md (outside its generated block) quotes for a claim that differ from the claim's row."""
    i, j = text.find(claims.BEGIN), text.find(claims.END)
    prose = text[:i] + text[j + len(claims.END):] if 0 <= i < j else text
    bad = []
    for pattern in QUOTE_PATTERNS:
        for m in pattern.finditer(prose):
            r = results.get(m["id"])
            if r is None or not math.isfinite(r.point) or not math.isfinite(r.low):
                continue
            if not all(_agrees(m[k], v) for k, v in (("point", r.point), ("lo", r.low), ("hi", r.high))):
                bad.append(f"claim {m['id']}: prose {m['point']} [{m['lo']}, {m['hi']}], row {claims._interval(r)}")
    return bad


def test_prose_disagreement_is_found():
    r = claims.Result(_claim(id="9e"), "consistent", quantity="q", point=5.53, low=4.05, high=6.82)
    ok = "learning level with the true model (claim 9e: 5.53 [4.05, 6.8]) and more"
    assert prose_disagreements(ok, {"9e": r}) == []
    for bad in ("the GMM prior, 4.6x [2.6, 7.67], learning level (9e, **consistent**)",
                "**Claim 9e** (the GMM fit) is consistent: 4.6x [2.6, 7.67]", "as before (9e: 5.5 [4.1, 7.0])"):
        assert len(prose_disagreements(bad, {"9e": r})) == 1, bad
    block = f"{claims.BEGIN}\nclaim 9e: 1 [0, 2]\n{claims.END}\n"
    assert prose_disagreements(block, {"9e": r}) == []  # the generated block is not prose


def test_claims_md_prose_quotes_each_claims_interval_as_its_generated_row():
    """One number per claim: an interval the hand prose of a CLAIMS.md quotes for a claim is its row's."""
    texts, done = claims.build()
    bad = []
    for lg, rs in done:
        if lg.claims_md is None:
            continue
        bad += [f"{lg.claims_md.relative_to(claims.ROOT)}: {b}"
                for b in prose_disagreements(lg.claims_md.read_text(encoding="utf-8"), {r.claim.id: r for r in rs})]
    assert not bad, "\n".join(bad)


# ----------------------------------------------------------------------------- the committed ledgers


@pytest.fixture(scope="module")
def ledgers():
    return [claims.load_ledger(p) for p in claims.ledger_paths()]


def test_every_claim_names_an_existing_experiment_task_method_and_metric(ledgers):
    experiments = sweep.discover_experiments()
    assert {lg.paper for lg in ledgers} == {"common", "naf_icml16", "qprop_ipg", "tdm_iclr18"}
    for lg in ledgers:
        for c in lg.claims:
            where = f"{lg.paper} claim {c.id}"
            if c.unmeasured:
                grids = experiments[c.experiment].grids.values()
                assert set(c.tasks) <= {t for g in grids for t in g.tasks} and not c.metric and not c.source, where
                continue
            assert c.metric in claims.METRICS, where
            methods = [c.a] + ([c.b] if c.direction in claims.TWO_METHODS else [])
            if c.source is not None and c.source.kind == "exact":
                rows = list(csv.DictReader(open(lg.results / c.source.file)))
                for m in methods:
                    assert {r[c.source.task_column] for r in rows if r[c.source.method_column] == m} >= set(c.tasks), where
                continue
            assert c.experiment in experiments, where
            e = experiments[c.experiment]
            assert e.paper == lg.paper, where
            grid = e.grids[c.budget]
            for t in c.tasks:
                assert t in grid.tasks, where
                for m in methods:
                    assert m in grid.methods and (t, m) not in grid.exclude, where
            if c.source is None:
                assert c.metric in (*e.metric.quantities, "final", "auc", "steps_to_threshold"), where
                assert e.metric.column in claims.COLUMN_HIGHER, where
            else:
                assert (lg.results / c.source.file).exists(), where


def test_censored_at_is_the_runs_length(ledgers):
    """A censored seed stands at its run's length in episodes: the experiment grid's loop.total_steps / horizon."""
    from common import tasks
    from papers.naf_icml16.experiments import base_task

    experiments = sweep.discover_experiments()
    checked = 0
    for lg in ledgers:
        for c in lg.claims:
            for method, episodes in c.censored_at:
                cells = [x for x in experiments[c.experiment].cells(c.budget) if x.method == method and x.task in c.tasks]
                horizon = tasks.spec(base_task(cells[0].task)[0]).horizon
                assert {x.overrides_dict["loop.total_steps"] / horizon for x in cells} == {episodes}, (c.id, method)
                checked += 1
    assert checked >= 10


def test_checks_name_existing_tests(ledgers):
    root = claims.ROOT
    n = 0
    for lg in ledgers:
        for k in lg.checks:
            for t in k.tests:
                path, name = t.split("::")
                assert re.search(rf"^def {re.escape(name)}\(", (root / path).read_text(), re.M), t
                n += 1
    assert n >= 10


def test_regenerating_reproduces_the_committed_tables_byte_for_byte():
    """``python -m common.claims`` from the committed claims.toml and results/*.csv gives the committed
    CLAIMS.md and README.md: a hand edit inside a generated block fails here (and ``--check``)."""
    texts, done = claims.build()
    assert {p.name for p in texts} == {"CLAIMS.md", "README.md"} and len(texts) == 4
    for path, text in texts.items():
        assert path.read_text(encoding="utf-8") == text, f"{path} is out of date: run python -m common.claims"
    verdicts = {(lg.paper, r.claim.id): r.verdict for lg, rs in done for r in rs}
    assert set(verdicts.values()) <= set(claims.VERDICTS)
    # the existing results re-reported: Table 3.2, Table 4.2 (HalfCheetah), Fig. 5.2 (reacher, pusher)
    assert verdicts[("naf_icml16", "3b")] == "consistent" and verdicts[("naf_icml16", "3d")] == "inconsistent"
    assert verdicts[("qprop_ipg", "6")] == "consistent" and verdicts[("qprop_ipg", "3e")] == "inconsistent"
    assert verdicts[("tdm_iclr18", "4a")] == "consistent" and verdicts[("tdm_iclr18", "5b")] == "consistent"
    readme = claims.ROOT / "README.md"
    text = readme.read_text(encoding="utf-8")
    edited = text.replace("| **all** |", "| **none** |", 1)
    assert edited != text and claims.replace_block(edited, claims.readme_block(done), readme) == text
    assert text.index(claims.BEGIN) > text.index("## Results") and claims.HOW_TO_READ in text


# ----------------------------------------------------------------------------- per-run metrics and seeds


def test_per_run_metrics_by_hand():
    steps = np.array([100.0, 200.0, 300.0, 400.0, 500.0, 1000.0])
    values = np.array([0.0, 1.0, np.nan, 3.0, 4.0, 6.0])
    assert report.final_performance(steps, values) == 6.0  # last 10% of 1,000 steps: >= 900
    assert report.final_performance(steps, values, fraction=0.6) == pytest.approx((3.0 + 4.0 + 6.0) / 3)
    # trapezoids over 100-200 (0.5), 200-400 (4), 400-500 (3.5), 500-1000 (25) = 33 over 900 steps
    assert report.normalized_auc(steps, values) == pytest.approx(33.0 * 100 / 900)
    assert report.normalized_auc([5.0], [2.0]) == 2.0
    assert report.steps_to_threshold(steps, values, 2.5) == 400.0
    assert report.steps_to_threshold(steps, -values, -0.5, higher_is_better=False) == 200.0
    assert math.isnan(report.steps_to_threshold(steps, values, 7.0))


def test_report_writes_per_seed_metrics_and_curves(tmp_path):
    exp = table32_experiment()
    root = tmp_path / "runs"
    write_run(root, exp, "cartpole", "DDPG", 0, rows_from([-2.0, -1.0, -0.52, -0.5]))
    write_run(root, exp, "cartpole", "DDPG", 1, rows_from([-2.0, -0.7, -0.72, -0.9]))
    write_run(root, exp, "cartpole", "DDPG", 2, rows_from([-3.0, -1.0, -0.8, -0.6]))
    files = report.write_report(exp, root, tmp_path / "out")
    rows = list(csv.DictReader(open(files.seeds_csv)))
    assert tuple(rows[0]) == report.SEED_COLUMNS and len(rows) == 3
    assert [float(r["best_return"]) for r in rows] == [-0.5, -0.7, -0.6]
    assert [float(r["final"]) for r in rows] == [-0.5, -0.9, -0.6]  # 4 evaluations: the last 10% is the last one
    assert float(rows[0]["episodes_to_within"]) == 30.0 and rows[0]["evaluations"] == "4"
    curves = list(csv.DictReader(open(files.curves_csv)))
    assert len(curves) == 12 and curves[0] == {"budget": "local", "task": "cartpole", "method": "DDPG", "seed": "0",
                                               "env_steps": "100.0", "episodes": "10.0", "value": "-2.0"}
    md = files.markdown.read_text()
    assert "**Warning: built from fewer than 5 seeds** (n = 3" in md and "Per-run metrics" in md
    # the summary's mean is the per-seed CSV's mean (one source of numbers)
    s = report.summarize(exp, report.load_runs(exp, root))
    assert s.quantities[0].value == pytest.approx(np.mean([float(r["best_return"]) for r in rows]))


def test_max_average_return_per_seed_is_the_value_at_the_mean_curves_peak(tmp_path):
    from common.sweep import Experiment, Grid, Metric

    exp = Experiment(name="t42", paper="qprop_ipg", run_fn="x.y:z", grids={"local": Grid(("ant",), ("IPG",), (0, 1))},
                     metric=Metric("max_average_return"))
    write_run(tmp_path, exp, "ant", "IPG", 0, rows_from([1.0, 4.0, 2.0]))
    write_run(tmp_path, exp, "ant", "IPG", 1, rows_from([3.0, 2.0, 5.0]))
    s = report.summarize(exp, report.load_runs(exp, tmp_path))
    assert [r["max_average_return"] for r in s.per_seed] == [2.0, 5.0]  # the mean curve peaks at its 3rd evaluation
    assert np.mean([r["max_average_return"] for r in s.per_seed]) == s.quantities[0].value


def test_local_budgets_run_five_seeds():
    """Every learning experiment's local grid runs at least 5 seeds (the 3.3.1 sweep is a search)."""
    for name, e in sweep.discover_experiments().items():
        if name in ("sweep_3_3_1", "screen_3_2"):  # hyperparameter searches (screen_3_2: 2 seeds)
            continue
        assert len(e.grids["local"].seeds) >= stats.MIN_SEEDS, name
