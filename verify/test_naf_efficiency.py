"""The data-efficiency factor of papers/naf_icml16/efficiency.py (3.3.3's "2-5 factors") on curves
whose answer is known."""

import math

import numpy as np
import pytest

from papers.naf_icml16 import efficiency as E

EPS = np.arange(5, 205, 5, dtype=float)  # evaluations every 5 episodes, 200 episodes


def _curve(speed: float, noise: float = 0.0, seed: int = 0, n: int = len(EPS)):
    """A saturating learning curve from -4 to -0.5; ``speed`` x faster in episodes."""
    r = -0.5 - 3.5 * np.exp(-speed * EPS[:n] / 40.0)
    return EPS[:n], r + np.random.default_rng(seed).normal(0, noise, n)


def test_threshold_is_ninety_percent_of_the_baselines_improvement():
    base = [_curve(1.0)]
    r = base[0][1]
    assert E.threshold(base) == pytest.approx(r[0] + 0.9 * (r.max() - r[0]))
    with pytest.raises(ValueError, match="frac"):
        E.threshold(base, 0.0)


def test_a_curve_three_times_faster_has_factor_three():
    f = E.factor([_curve(1.0)], [_curve(3.0, n=14)])
    # tau is crossed between grid points: the ratio of the first evaluations past it
    assert f["episodes_base"] / f["episodes_method"] == pytest.approx(f["factor"])
    assert 2.5 <= f["factor"] <= 3.5 and f["ci_low"] == f["ci_high"] == f["factor"]  # one seed each: no spread
    assert math.isnan(f["factor_upper_bound"]) and f["episodes_method_per_seed"] == f"{f['episodes_method']:g}"


def test_seed_noise_gives_an_interval_around_the_factor():
    base = [_curve(1.0, 0.15, s) for s in range(3)]
    meth = [_curve(3.0, 0.15, 10 + s, n=14) for s in range(3)]
    f = E.factor(base, meth, n_boot=500)
    assert f["ci_low"] < f["ci_high"] and f["ci_low"] <= 3.0 <= f["ci_high"] * 1.5
    assert f["n_boot"] == 500


def test_a_method_that_never_reaches_tau_gets_an_upper_bound():
    f = E.factor([_curve(1.0)], [_curve(0.2, n=12)])  # slower and shorter
    assert math.isnan(f["factor"]) and math.isnan(f["episodes_method"])
    assert f["factor_upper_bound"] == pytest.approx(f["episodes_base"] / 65.0)  # 60 episodes + one interval
    assert f["boot_missed"] == f["n_boot"] and f["episodes_method_per_seed"] == "-"


def test_curves_of_different_grids_are_refused():
    with pytest.raises(ValueError, match="same episodes"):
        E.mean_curve([_curve(1.0), (EPS + 1, _curve(1.0)[1])])


def test_report_writes_a_row_per_threshold_and_filters_methods(tmp_path):
    """report() on fake done runs of fig_3_4's smoke grid (naf, imr-true, imr-tvlg on reacher_single): one CSV
    row per (method, frac) with factor()'s value, a PNG, and the methods filter honoured."""
    import csv

    from common import runs
    from papers.naf_icml16.experiments import EXPERIMENTS

    speeds = {"naf": 1.0, "imr-true": 3.0, "imr-tvlg": 2.0}
    for cell in EXPERIMENTS["fig_3_4"].cells("smoke"):
        d = cell.run_dir(tmp_path)
        d.mkdir(parents=True)
        e, r = _curve(speeds[cell.method])
        runs.atomic_write_text(d / "metrics.csv", "episodes,eval_return\n"
                               + "".join(f"{a:g},{float(b)!r}\n" for a, b in zip(e, r, strict=True)))
        runs.write_status(d, "done")
    out = E.report("fig_3_4", "smoke", tmp_path, tmp_path / "out", fracs=(0.5, 0.9))
    rows = list(csv.DictReader(out.open()))
    assert [(r["method"], float(r["frac"])) for r in rows] == [("imr-true", 0.5), ("imr-true", 0.9),
                                                               ("imr-tvlg", 0.5), ("imr-tvlg", 0.9)]
    ref = E.factor([_curve(1.0)], [_curve(3.0)], 0.9)["factor"]
    assert float(rows[1]["factor"]) == pytest.approx(ref, rel=1e-3) and rows[1]["runs_stopped"] == "0"
    assert (tmp_path / "out" / "fig_3_4_efficiency.png").stat().st_size > 0
    only = E.report("fig_3_4", "smoke", tmp_path, tmp_path / "out2", fracs=(0.9,), methods=("imr-tvlg",))
    assert [r["method"] for r in csv.DictReader(only.open())] == ["imr-tvlg"]
    with pytest.raises(ValueError, match="frac"):
        E.report("fig_3_4", "smoke", tmp_path, tmp_path / "out3", fracs=(1.5,))
