"""common.report: the thesis's metrics on hand-computed curves, bootstrap CIs, the written report."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from common import report, runs
from common.report import (
    align_curves,
    best_and_episodes_to_within,
    bootstrap_ci,
    final_distance,
    max_average_return,
)
from common.sweep import Experiment, Grid, Metric

COLUMNS = ["env_steps", "episodes", "wall_time", "train_return", "eval_return", "eval_return_std",
           "eval_final_distance"]


# ----------------------------------------------------------------------------- metric functions


def test_best_and_episodes_to_within_negative_rewards():
    # best -0.5; within 5% means |r - (-0.5)| <= 0.025, i.e. r >= -0.525: -0.53 is not, -0.51 is.
    # (The naive "r >= 0.95 * best" = -0.475 would never be reached; "r >= 1.05 * best" only
    # agrees with |r - best| <= 0.05 |best| because best < 0.)
    episodes = np.array([10, 20, 30, 40, 50])
    returns = np.array([-2.0, -0.6, -0.53, -0.51, -0.5])
    assert best_and_episodes_to_within(episodes, returns) == (-0.5, 40.0)
    # the first close evaluation counts, even if the curve dips afterwards
    assert best_and_episodes_to_within(episodes, np.array([-2.0, -0.52, -0.9, -0.5, -0.7])) == (-0.5, 20.0)


def test_best_and_episodes_to_within_positive_zero_and_missing():
    # best 8.0: threshold 7.6; 7.5 is not within, 7.7 is
    assert best_and_episodes_to_within([1, 2, 3, 4], [1.0, 7.5, 7.7, 8.0]) == (8.0, 3.0)
    assert best_and_episodes_to_within([1, 2, 3], [1.0, 7.5, 8.0], within=0.1) == (8.0, 2.0)  # 7.5 >= 7.2
    assert best_and_episodes_to_within([1, 2, 3], [-1.0, 0.0, -1e-4]) == (0.0, 2.0)  # best 0 needs 0 itself
    assert best_and_episodes_to_within([5, 6, 7], [np.nan, -1.0, -0.99]) == (-0.99, 6.0)  # NaN = not measured
    best, eps = best_and_episodes_to_within([1, 2], [np.nan, np.nan])
    assert math.isnan(best) and math.isnan(eps)


def test_max_average_return_is_max_of_the_mean_curve():
    y = np.array([[1.0, 4.0, 2.0],
                  [3.0, 2.0, 5.0]])  # mean curve [2, 3, 3.5]; the mean of per-seed maxima would be 4.5
    assert max_average_return(y) == (3.5, 2)
    assert max_average_return(np.array([[-3.0, -1.0, -2.0]])) == (-1.0, 1)
    with pytest.raises(ValueError):
        max_average_return(np.array([1.0, 2.0]))


def test_final_distance_is_the_last_measured_value():
    assert final_distance(np.array([0.9, 0.5, 0.2])) == 0.2
    assert final_distance(np.array([0.9, 0.5, np.nan])) == 0.5
    assert math.isnan(final_distance(np.array([np.nan])))


def test_align_curves_common_steps_and_interpolation():
    x, y = align_curves([np.array([0, 10, 20, 30]), np.array([0, 10, 20])],
                        [np.array([1.0, 2.0, 3.0, 4.0]), np.array([5.0, np.nan, 7.0])])
    np.testing.assert_array_equal(x, [0, 20])  # seed 2 never measured step 10; seed 1 is cut at 20
    np.testing.assert_array_equal(y, [[1.0, 3.0], [5.0, 7.0]])
    x, y = align_curves([np.array([0, 10, 20, 30]), np.array([5, 15, 25])],
                        [np.array([0.0, 1.0, 2.0, 3.0]), np.array([0.0, 10.0, 20.0])])
    np.testing.assert_array_equal(x, [2.5, 12.5, 22.5])  # no shared steps: the median k-th step, k < 3
    np.testing.assert_array_equal(y, [[0.0, 1.0, 2.0], [0.0, 10.0, 20.0]])  # each seed's k-th evaluation


def test_align_curves_keeps_every_seeds_first_evaluation_for_every_method():
    """On-policy batches put each seed's k-th evaluation at a slightly different step. The grid must not start at
    the latest first evaluation (which dropped the first, often best, evaluation of a method whose densest seed
    started earlier, and kept another method's): each seed's first evaluation is the first point's."""
    first = [27135.0, 26674.0, 26001.0, 28022.0, 26382.0]  # Q-Prop's five Ant seeds
    xs = [np.array([f, f + 26_500, f + 53_000, f + 79_000]) for f in first]
    ys = [np.array([900.0 + k, 700.0, 600.0, 500.0]) for k in range(5)]
    x, y = align_curves(xs, ys)
    assert x.size == 4 and x[0] == np.median(first)
    np.testing.assert_array_equal(y[:, 0], 900.0 + np.arange(5))
    assert max_average_return(y)[1] == 0 and max_average_return(y)[0] > 890  # the peak is the first evaluation


# ----------------------------------------------------------------------------- bootstrap


def test_bootstrap_ci_contains_the_mean_narrows_and_is_reproducible():
    rng = np.random.default_rng(123)
    few, many = rng.normal(1.0, 2.0, size=5), rng.normal(1.0, 2.0, size=80)
    lo5, hi5 = bootstrap_ci(few)
    lo80, hi80 = bootstrap_ci(many)
    assert lo5 < few.mean() < hi5 and lo80 < many.mean() < hi80
    assert hi80 - lo80 < 0.5 * (hi5 - lo5)  # ~ 1 / sqrt(n): 80 seeds vs 5 is 4x narrower
    assert abs((hi80 - lo80) - 2 * 1.96 * many.std(ddof=1) / np.sqrt(80)) < 0.15 * (hi80 - lo80)
    assert bootstrap_ci(few) == (lo5, hi5)  # fixed generator seed
    assert bootstrap_ci(np.array([2.5])) == (2.5, 2.5)
    assert bootstrap_ci(np.array([1.0, np.nan, 3.0])) == bootstrap_ci(np.array([1.0, 3.0]))


def test_bootstrap_means_match_index_resampling():
    x = np.array([0.0, 1.0, 4.0])
    means = report.bootstrap_means(x, n_resamples=20_000, seed=1)
    assert means.shape == (20_000,)
    # exact bootstrap: 27 equally likely index triples; mean of means = mean, var = var_pop / n
    assert abs(means.mean() - x.mean()) < 0.02
    assert abs(means.var() - x.var() / 3) < 0.03
    assert set(np.round(means * 3).astype(int)) <= {a + b + c for a in (0, 1, 4) for b in (0, 1, 4) for c in (0, 1, 4)}
    curves = report.bootstrap_means(np.array([[0.0, 1.0], [2.0, 3.0]]), n_resamples=100)
    assert curves.shape == (100, 2)
    np.testing.assert_allclose(curves[:, 1] - curves[:, 0], 1.0)  # a whole seed's curve is resampled


# ----------------------------------------------------------------------------- summaries and files


def write_run(root, exp, task, method, seed, rows, state="done", budget="local", **meta):
    d = runs.run_dir(root, exp.paper, exp.name, task, method, seed)
    log = runs.MetricsLog(d / "metrics.csv", COLUMNS)
    for r in rows:
        log.append(r)
    runs.atomic_write_json(d / "meta.json", {"budget": budget, "machine": {"host": "box", "cpus": 2},
                                             "git": {"commit": "abcdef1234567890", "dirty": False}, **meta})
    runs.write_status(d, state, "")
    return d


def rows_from(returns, episodes=None, steps=100, distances=None):
    episodes = episodes if episodes is not None else list(range(10, 10 * len(returns) + 1, 10))
    return [{"env_steps": (i + 1) * steps, "episodes": episodes[i], "wall_time": float(i), "train_return": None,
             "eval_return": r, "eval_return_std": 0.0,
             "eval_final_distance": None if distances is None else distances[i]} for i, r in enumerate(returns)]


def table32_experiment():
    return Experiment(
        name="table3_2_toy", paper="naf_icml16", run_fn="x.y:z", description="NAF vs DDPG (toy)",
        grids={"local": Grid(("cartpole",), ("DDPG", "NAF"), (0, 1, 2))},
        metric=Metric("best_and_episodes_to_within", source="Table 3.2"),
        paper_numbers={("cartpole", "DDPG"): {"best_return": -0.601, "episodes_to_within": 420},
                       ("cartpole", "NAF"): {"best_return": -0.604, "episodes_to_within": 190},
                       ("reacher", "NAF"): {"best_return": -0.331, "episodes_to_within": 1260}})


def test_table32_summary_markdown_csv_and_png(tmp_path):
    exp = table32_experiment()
    root = tmp_path / "runs"
    # DDPG seeds: (best, episodes) = (-0.5, 30), (-0.7, 20), (-0.6, 40)
    write_run(root, exp, "cartpole", "DDPG", 0, rows_from([-2.0, -1.0, -0.52, -0.5]), command="train.py --seed 0")
    write_run(root, exp, "cartpole", "DDPG", 1, rows_from([-2.0, -0.7, -0.72, -0.9]))
    write_run(root, exp, "cartpole", "DDPG", 2, rows_from([-3.0, -1.0, -0.8, -0.6]))
    write_run(root, exp, "cartpole", "NAF", 0, rows_from([-1.0, -0.4, -0.4, -0.4]))
    write_run(root, exp, "cartpole", "NAF", 1, rows_from([-1.0, -1.0, -1.0, -1.0]), state="failed")
    files = report.write_report(exp, root, tmp_path / "out")

    s = report.summarize(exp, report.load_runs(exp, root))
    q = {(x.method, x.quantity): x for x in s.quantities}
    ddpg_best, ddpg_eps = q[("DDPG", "best_return")], q[("DDPG", "episodes_to_within")]
    assert ddpg_best.seeds == (0, 1, 2) and s.budget == "local"
    assert ddpg_best.value == pytest.approx(-0.6) and ddpg_best.std == pytest.approx(0.1)
    assert ddpg_eps.value == pytest.approx(30.0) and ddpg_eps.std == pytest.approx(10.0)
    assert ddpg_best.ci_low <= ddpg_best.value <= ddpg_best.ci_high
    assert -0.7 <= ddpg_best.ci_low and ddpg_best.ci_high <= -0.5
    assert q[("NAF", "best_return")].seeds == (0,) and q[("NAF", "best_return")].value == pytest.approx(-0.4)
    assert ddpg_best.paper == -0.601 and q[("NAF", "episodes_to_within")].paper == 190

    md = files.markdown.read_text()
    assert "python -m common.sweep table3_2_toy --budget local --runs-root" in md
    assert "train.py --seed 0" in md  # the command recorded in meta.json
    assert "| budget | local |" in md and "| seeds | 0, 1, 2 (1/3 per cell) |" in md
    assert "box, 2 CPUs" in md and "abcdef123456" in md and "Table 3.2" in md
    assert "| cartpole | DDPG | 3 | -0.6 ± 0.1 [" in md and "| -0.601 |" in md
    assert "| 30 ± 10 [" in md and "| 420 |" in md
    assert "| cartpole | NAF | 1 | -0.4 | -0.604 | 20 | 190 |" in md
    assert "reacher/NAF" in md  # paper numbers outside the grid are mentioned
    assert "not included: cartpole/NAF/seed1 is failed" in md

    with open(files.csv, newline="") as f:
        table = list(csv.DictReader(f))
    assert len(table) == 4 and tuple(table[0]) == report.CSV_COLUMNS
    row = next(r for r in table if r["method"] == "DDPG" and r["quantity"] == "episodes_to_within")
    assert float(row["value"]) == 30.0 and float(row["paper"]) == 420.0 and row["seeds"] == "0 1 2"
    assert files.png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and files.png.stat().st_size > 5000


def test_table42_max_of_average_within_episode_budget(tmp_path):
    exp = Experiment(name="table4_2_toy", paper="qprop_ipg", run_fn="x.y:z",
                     grids={"local": Grid(("ant",), ("IPG",), (0, 1))},
                     metric=Metric("max_average_return", budget=30, budget_column="episodes", source="Table 4.2"),
                     paper_numbers={("ant", "IPG"): {"max_average_return": 4237}})
    # mean curve within episodes <= 30: [2, 3, 3.5]; the 4th evaluation (episodes 40, mean 10) is past the budget
    write_run(tmp_path, exp, "ant", "IPG", 0, rows_from([1.0, 4.0, 2.0, 10.0]))
    write_run(tmp_path, exp, "ant", "IPG", 1, rows_from([3.0, 2.0, 5.0, 10.0]))
    s = report.summarize(exp, report.load_runs(exp, tmp_path))
    (q,) = s.quantities
    assert q.value == 3.5 and q.std == pytest.approx(np.std([2.0, 5.0], ddof=1)) and q.paper == 4237
    # bootstrap over the 2 seeds: resamples {0,0}, {1,1}, {0,1}: max of mean curve 4, 5, 3.5
    assert (q.ci_low, q.ci_high) == (3.5, 5.0)
    np.testing.assert_array_equal(s.curves[("ant", "IPG")][0], [100, 200, 300])
    md = report.to_markdown(s)
    assert "episodes <= 30" in md and "| ant | IPG | 2 | 3.5 ± 2.12 [3.5, 5] | 4237 |" in md


def test_fig52_final_distance_mean_and_std(tmp_path):
    exp = Experiment(name="fig5_2_toy", paper="tdm_iclr18", run_fn="x.y:z",
                     grids={"smoke": Grid(("reacher",), ("TDM", "DDPG"), (0, 1, 2))},
                     metric=Metric("final_distance", column="eval_final_distance", source="Fig. 5.2"))
    for seed, last in enumerate([0.1, 0.2, 0.6]):
        write_run(tmp_path, exp, "reacher", "TDM", seed, rows_from([0.0] * 3, distances=[1.0, 0.5, last]),
                  budget="smoke")
    s = report.summarize(exp, report.load_runs(exp, tmp_path))
    tdm, ddpg = s.quantities
    assert tdm.value == pytest.approx(0.3) and tdm.std == pytest.approx(np.std([0.1, 0.2, 0.6], ddof=1))
    assert tdm.ci_low <= 0.3 <= tdm.ci_high and tdm.n_seeds == 3
    assert ddpg.n_seeds == 0 and math.isnan(ddpg.value)
    md = report.to_markdown(s)
    assert "| reacher | DDPG | 0 | not run | — |" in md and "| budget | smoke |" in md


def test_mixed_budgets_need_a_choice_and_cli_errors(tmp_path, capsys):
    exp = table32_experiment()
    write_run(tmp_path, exp, "cartpole", "DDPG", 0, rows_from([-1.0, -0.5]), budget="local")
    write_run(tmp_path, exp, "cartpole", "DDPG", 1, rows_from([-1.0, -0.5]), budget="smoke")
    with pytest.raises(report.ReportError, match="several budgets"):
        report.summarize(exp, report.load_runs(exp, tmp_path))
    s = report.summarize(exp, report.load_runs(exp, tmp_path), budget="smoke")
    assert s.quantities[0].seeds == (1,)
    assert report.main(["nope"], experiments={exp.name: exp}) == 2
    assert "known experiments: table3_2_toy" in capsys.readouterr().err
    empty = tmp_path / "empty"
    assert report.main([exp.name, "--runs-root", str(empty)], experiments={exp.name: exp}) == 2
    assert "no run folders" in capsys.readouterr().err


# ----------------------------------------------------------------------------- merging committed tables


def fig52_toy(seeds=(0, 1, 2, 3, 4)):
    return Experiment(name="fig5_2_toy", paper="tdm_iclr18", run_fn="x.y:z",
                      grids={"local": Grid(("reacher",), ("TDM", "DDPG"), seeds)},
                      metric=Metric("final_distance", column="eval_final_distance", source="Fig. 5.2"))


def test_merge_tables_of_two_sessions_equals_the_report_of_all_runs(tmp_path):
    """Seeds 0-2 reported in one session (summary only, as before the per-seed CSV), seeds 3-4 in
    another (full tables): the merge gives the numbers a report over all five runs gives."""
    exp = fig52_toy()
    last = {"TDM": [0.1, 0.25, 0.6, 0.3, 0.2], "DDPG": [0.7, 0.5, 0.9, 0.8, 0.65]}
    everything, first, second = tmp_path / "all", tmp_path / "first", tmp_path / "second"
    for method, values in last.items():
        for seed, v in enumerate(values):
            for root in (everything, first if seed < 3 else second):
                write_run(root, exp, "reacher", method, seed, rows_from([0.0] * 3, distances=[1.0, 0.8, v]))
    ref = report.write_report(exp, everything, tmp_path / "ref")
    report.write_report(exp, first, tmp_path / "s1")
    for suffix in ("_seeds.csv", "_curves.csv"):  # tables from before per-seed rows and curves were written
        (tmp_path / "s1" / f"{exp.name}{suffix}").unlink()
    report.write_report(exp, second, tmp_path / "s2")
    files = report.merge_tables(exp, [tmp_path / "s1", tmp_path / "s2"], tmp_path / "merged")

    def summary(path):
        with open(path) as f:
            return {(r["task"], r["method"]): r for r in csv.DictReader(f)}

    got, want = summary(files.csv), summary(ref.csv)
    assert set(got) == set(want) == {("reacher", "TDM"), ("reacher", "DDPG")}
    for cell in want:
        assert got[cell]["seeds"] == "0 1 2 3 4"
        for k in ("value", "std", "ci_low", "ci_high"):
            assert float(got[cell][k]) == pytest.approx(float(want[cell][k]), rel=1e-9), (cell, k)
    with open(files.seeds_csv) as f:
        seed_rows = list(csv.DictReader(f))
    tdm = [r for r in seed_rows if r["method"] == "TDM"]
    assert [r["seed"] for r in tdm] == ["3", "4", "", "", ""]  # recovered values carry no seed number
    assert sorted(float(r["final_distance"]) for r in tdm) == pytest.approx(sorted(last["TDM"]))
    with open(files.curves_csv) as f:
        assert {r["seed"] for r in csv.DictReader(f)} == {"3", "4"}  # the first session's curves were not kept
    md = files.markdown.read_text()
    assert "recovered from the source's summary" in md and f"`{tmp_path / 's2'}` | 3 4 | recorded" in md
    assert "| machine | box, 2 CPUs |" in md and "abcdef123456" in md
    assert files.png.stat().st_size > 0


def test_merge_tables_refuses_overlaps_unrecoverable_cells_and_curve_metrics_across_sources(tmp_path, capsys):
    exp = fig52_toy()
    for seed in range(4):
        write_run(tmp_path / "runs", exp, "reacher", "TDM", seed, rows_from([0.0] * 2, distances=[1.0, 0.1 * seed]))
    a = report.write_report(exp, tmp_path / "runs", tmp_path / "a")
    report.write_report(exp, tmp_path / "runs", tmp_path / "b")
    with pytest.raises(report.ReportError, match="seed 0 is in both"):
        report.merge_tables(exp, [tmp_path / "a", tmp_path / "b"], tmp_path / "out")
    a.seeds_csv.unlink()  # 4 seeds without per-seed rows: the summary does not determine them
    with pytest.raises(report.ReportError, match="3 seeds or fewer"):
        report.merge_tables(exp, [tmp_path / "a"], tmp_path / "out")
    t42 = Experiment(name="t42", paper="qprop_ipg", run_fn="x.y:z", grids={"local": Grid(("hc",), ("A", "B"), (0, 1))},
                     metric=Metric("max_average_return", source="Table 4.2"))
    for seed in (0, 1):
        write_run(tmp_path / "r42a", t42, "hc", "A", seed, rows_from([1.0, 5.0 + seed, 2.0]))
    write_run(tmp_path / "r42b", t42, "hc", "A", 2, rows_from([0.0, 0.0, 9.0]))
    report.write_report(t42, tmp_path / "r42a", tmp_path / "t42a")
    report.write_report(t42, tmp_path / "r42b", tmp_path / "t42b")
    with pytest.raises(report.ReportError, match="seed-averaged curve, so a cell's seeds cannot be combined"):
        report.merge_tables(t42, [tmp_path / "t42a", tmp_path / "t42b"], tmp_path / "out")
    assert report.main([exp.name, "--merge", str(tmp_path / "b")], experiments={exp.name: exp}) == 2
    assert "--merge needs --out" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()  # nothing written by a refused merge


def test_an_out_that_is_a_file_is_one_error_line(tmp_path, capsys):
    exp = fig52_toy()
    write_run(tmp_path / "runs", exp, "reacher", "TDM", 0, rows_from([0.0] * 2, distances=[1.0, 0.2]))
    report.write_report(exp, tmp_path / "runs", tmp_path / "src")
    (tmp_path / "a_file").write_text("x")
    assert report.main([exp.name, "--merge", str(tmp_path / "src"), "--out", str(tmp_path / "a_file")],
                       experiments={exp.name: exp}) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: cannot write the report: ") and "writable folder" in err[0]
    assert (tmp_path / "a_file").read_text() == "x"


def test_merge_tables_keeps_only_the_given_tasks(tmp_path):
    """A source holding cells of a task the merged table leaves out (a task since renamed): ``tasks`` keeps the
    others' cells, curves and seeds, and the command it records names the filter."""
    exp = fig52_toy()
    for task in ("reacher", "old_pusher"):
        for seed in range(2):
            write_run(tmp_path / "runs", exp, task, "TDM", seed, rows_from([0.0] * 2, distances=[1.0, 0.2 + seed]))
    report.write_report(exp, tmp_path / "runs", tmp_path / "src")
    files = report.merge_tables(exp, [tmp_path / "src"], tmp_path / "merged", tasks=["reacher"])
    for path in (files.csv, files.seeds_csv, files.curves_csv):
        with open(path) as f:
            assert {r["task"] for r in csv.DictReader(f)} == {"reacher"}, path
    assert "--tasks reacher" in files.markdown.read_text()
    everything = report.merge_tables(exp, [tmp_path / "src"], tmp_path / "all")
    with open(everything.csv) as f:
        assert {r["task"] for r in csv.DictReader(f)} == {"reacher", "old_pusher"}


def test_a_curve_metric_merges_cell_by_cell_keeping_each_cells_summary(tmp_path):
    """Table 4.2's metric (max of the seed-averaged curve) cannot combine seeds of two sources, but tables of
    disjoint cells merge: each cell's summary is the one its own source's report computed, bit for bit."""
    t42 = Experiment(name="t42", paper="qprop_ipg", run_fn="x.y:z", grids={"local": Grid(("hc",), ("A", "B"), (0, 1))},
                     metric=Metric("max_average_return", source="Table 4.2"), paper_numbers={("hc", "B"): {
                         "max_average_return": 7.0}})
    for seed in (0, 1):  # A's seed-mean curve peaks at its 2nd evaluation (5.5), B's at its 3rd
        write_run(tmp_path / "ra", t42, "hc", "A", seed, rows_from([1.0, 5.0 + seed, 2.0]))
        write_run(tmp_path / "rb", t42, "hc", "B", seed, rows_from([0.0, 1.0, 3.0 * (seed + 1)]))
    a = report.write_report(t42, tmp_path / "ra", tmp_path / "sa")
    b = report.write_report(t42, tmp_path / "rb", tmp_path / "sb")
    a.seeds_csv.unlink()  # a source from before the per-seed and curve CSVs: its cell is kept whole
    a.curves_csv.unlink()
    files = report.merge_tables(t42, [tmp_path / "sa", tmp_path / "sb"], tmp_path / "merged")

    def rows(path):
        with open(path) as f:
            return {r["method"]: r for r in csv.DictReader(f)}

    got = rows(files.csv)
    assert got["A"] == {**rows(a.csv)["A"]} and got["B"] == rows(b.csv)["B"]
    assert float(got["A"]["value"]) == 5.5 and float(got["B"]["value"]) == 4.5 and got["B"]["paper"] == "7.0"
    md = files.markdown.read_text()
    assert "the source's summary of the cell kept as it is (a curve metric)" in md
    assert "| 0 1 | recomputed from the source's recorded curves (a curve metric) |" in md  # B: the same numbers


def test_a_curve_metric_is_recomputed_from_recorded_curves_with_todays_alignment(tmp_path):
    """A source whose summary was computed by an older alignment, but which recorded every seed's curve, gets its
    cell recomputed from the curves (the seeds' peaks at today's alignment), not its stale summary copied."""
    t42 = Experiment(name="t42", paper="qprop_ipg", run_fn="x.y:z", grids={"local": Grid(("ant",), ("A",), (0, 1))},
                     metric=Metric("max_average_return", source="Table 4.2"))
    src = tmp_path / "src"
    src.mkdir()
    (src / "t42.csv").write_text("experiment,budget,task,method,quantity,n_seeds,seeds,value,std,ci_low,ci_high,paper\n"
                                 "t42,local,ant,A,max_average_return,2,0 1,1.0,0.0,1.0,1.0,\n")
    (src / "t42_curves.csv").write_text("budget,task,method,seed,env_steps,episodes,value\n"
                                        + "".join(f"local,ant,A,{sd},{x + 500 * sd},{k},{v}\n" for sd in (0, 1)
                                                  for k, (x, v) in enumerate([(1000, 9.0 + sd), (2000, 3.0)])))
    files = report.merge_tables(t42, [src], tmp_path / "merged")
    with open(files.csv) as f:
        row = next(csv.DictReader(f))
    assert float(row["value"]) == 9.5  # both seeds' first evaluations: (9 + 10) / 2, not the stale 1.0


def test_seeds_that_ran_different_configurations_are_flagged(tmp_path):
    """A cell whose seeds recorded different config.json values (a default changed between runs)
    carries a note naming the key and each seed's value; a field absent from one run's config counts too."""
    exp = table32_experiment()
    cfg = {"agent": {"lr": 1e-3, "bn_target_mode": "eval"}, "seed": 0, "task": "cartpole"}
    for seed in (0, 1, 2):
        d = write_run(tmp_path, exp, "cartpole", "NAF", seed, rows_from([-1.0, -0.5]))
        runs.atomic_write_json(d / "config.json", {**cfg, "seed": seed})  # the same apart from the seed
        d = write_run(tmp_path, exp, "cartpole", "DDPG", seed, rows_from([-1.0, -0.5]))
        agent = {"lr": 1e-3} if seed == 0 else {"lr": 1e-3, "bn_target_mode": "train" if seed == 1 else "eval"}
        runs.atomic_write_json(d / "config.json", {**cfg, "agent": agent, "seed": seed})
    s = report.summarize(exp, report.load_runs(exp, tmp_path))
    flagged = [n for n in s.notes if "different configurations" in n]
    assert flagged == ["cartpole/DDPG: the seeds ran different configurations: agent.bn_target_mode "
                       "(seed0 absent, seed1 'train', seed2 'eval')"]
    assert "different configurations" in report.to_markdown(s)


def test_curves_of_many_rows_get_distinct_colors(tmp_path, monkeypatch):
    """The plot colors the methods that have curves, not every row: a merged table with more than 10 rows
    (not-run cells, summaries without curves) drew its 2nd and 12th rows in one color (as Fig. 3.4's plot once did)."""
    exp = table32_experiment()
    methods = [f"m{i}" for i in range(12)]
    x, y = np.array([1.0, 2.0]), np.array([[0.0, 1.0], [0.5, 1.5]])
    curves = {("cartpole", methods[i]): (x, y + i) for i in (1, 11)}
    s = report.Summary(exp, "local", "", tuple(("cartpole", m) for m in methods), (), curves, (), ())
    shown = {}

    def keep(fig, path, **kw):
        shown["colors"] = [line.get_color() for line in fig.axes[0].lines]

    monkeypatch.setattr(report.runs, "save_png", keep)
    report.plot_curves(s, tmp_path / "p.png")
    assert len(shown["colors"]) == 2 and shown["colors"][0] != shown["colors"][1]


def test_many_methods_share_one_legend_under_the_panels(tmp_path, monkeypatch):
    """More than SHARED_LEGEND_AFTER methods with curves: one figure legend naming each once, under the panels,
    and no panel legend (16 methods' legend once covered screen_3_2's peg panel); few methods: a legend in
    each panel and none under them."""
    exp = table32_experiment()
    x, y = np.array([1.0, 2.0]), np.array([[0.0, 1.0], [0.5, 1.5]])
    shown = {}

    def keep(fig, path, **kw):
        shown["fig"] = [len(lg.get_texts()) for lg in fig.legends]
        shown["axes"] = [ax.get_legend() is not None for ax in fig.axes if ax.get_visible()]
        shown["bottom"] = min(ax.get_position().y0 for ax in fig.axes if ax.get_visible())

    monkeypatch.setattr(report.runs, "save_png", keep)
    for n, fig_legends, in_panels in ((report.SHARED_LEGEND_AFTER + 1, [report.SHARED_LEGEND_AFTER + 1], False),
                                      (2, [], True)):
        methods = [f"m{i}" for i in range(n)]
        rows = tuple((t, m) for t in ("cartpole", "peg") for m in methods)
        curves = {(t, m): (x, y + i) for i, (t, m) in enumerate(rows)}
        report.plot_curves(report.Summary(exp, "local", "", rows, (), curves, (), ()), tmp_path / "p.png")
        assert shown["fig"] == fig_legends and shown["axes"] == [in_panels, in_panels]
        if fig_legends:  # the panels sit above the legend's rows
            assert shown["bottom"] > 0.1
