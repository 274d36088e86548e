"""common.stats: rliable's aggregates on hand-computed values and closed forms, interval coverage, seeds to decide."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.stats

from common import stats

# ----------------------------------------------------------------------------- known answers


def test_iqm_of_fixed_arrays():
    # 6 pooled scores 1, 2, 3, 4, 5, 100: floor(0.25 * 6) = 1 cut at each end -> mean(2, 3, 4, 5)
    assert stats.iqm(np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 100.0]])) == pytest.approx(3.5)
    # 8 scores 0..7: 2 cut at each end -> mean(2, 3, 4, 5); the outlier 1e6 does not move it
    assert stats.iqm(np.arange(8.0).reshape(4, 2)) == pytest.approx(3.5)
    assert stats.iqm(np.array([[0.0, 1e6], [2.0, 3.0], [4.0, 5.0], [6.0, 7.0]])) == pytest.approx(4.5)
    assert stats.iqm(np.array([1.0, 2.0, 3.0, 10.0])) == pytest.approx(2.5)  # one task: mean(2, 3)
    # leading axes are batch axes
    np.testing.assert_allclose(stats.iqm(np.stack([np.arange(8.0).reshape(4, 2)] * 3)), [3.5] * 3)


def test_optimality_gap_of_fixed_arrays():
    # 1 - mean(min(x, 1)) = 1 - (0.5 + 1 + 0.8 + 1) / 4
    assert stats.optimality_gap(np.array([[0.5, 1.2], [0.8, 1.0]])) == pytest.approx(0.175)
    assert stats.optimality_gap(np.array([[0.5, 1.2], [0.8, 1.0]]), gamma=2.0) == pytest.approx(2 - 3.5 / 4)
    assert stats.optimality_gap(np.full((3, 2), 1.5)) == 0.0


def test_probability_of_improvement_by_hand():
    # pairs (1, 2) no, (1, 0) yes, (2, 2) tie = 1/2, (2, 0) yes: 2.5 / 4
    assert stats.probability_of_improvement([1.0, 2.0], [2.0, 0.0]) == pytest.approx(0.625)
    x = np.array([[1.0, 5.0], [2.0, 6.0]])
    y = np.array([[2.0, 0.0], [0.0, 9.0]])  # task 0: 0.625; task 1: (5>0, 5<9, 6>0, 6<9) = 0.5
    assert stats.probability_of_improvement(x, y) == pytest.approx((0.625 + 0.5) / 2)
    assert stats.probability_of_improvement(x, x) == 0.5  # rliable: identical scores give 1/2
    # it is the Mann-Whitney U statistic over n_x n_y
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=7), rng.normal(size=5)
    u = scipy.stats.mannwhitneyu(a, b, alternative="greater").statistic
    assert stats.probability_of_improvement(a, b) == pytest.approx(u / 35)


def test_probability_of_improvement_matches_the_normal_closed_form():
    # X ~ N(1, 1), Y ~ N(0, 2^2): P(X > Y) = Phi((1 - 0) / sqrt(1 + 4)) = 0.6726; 3,000 x 3,000 pairs,
    # the estimate's standard error is about 0.006
    rng = np.random.default_rng(0)
    x, y = rng.normal(1.0, 1.0, size=3000), rng.normal(0.0, 2.0, size=3000)
    expected = scipy.stats.norm.cdf(1.0 / math.sqrt(5.0))
    assert stats.probability_of_improvement(x, y) == pytest.approx(expected, abs=0.02)
    # and its stratified bootstrap interval (rliable's independent resampling of X and Y) covers it
    p, lo, hi = stats.interval_estimate2(x[:200], y[:200], stats.probability_of_improvement, reps=500)
    assert lo < expected < hi and hi - lo < 0.2


def test_stratified_resamples_stay_within_their_task():
    x = np.array([[0.0, 10.0, 20.0], [1.0, 11.0, 21.0], [2.0, 12.0, 22.0]])
    r = stats.stratified_resamples(x, 200, np.random.default_rng(0))
    assert r.shape == (200, 3, 3)
    for m in range(3):
        assert set(np.unique(r[:, :, m])) <= set(x[:, m])  # task m's resamples draw from task m only
    assert len({tuple(r[k, :, 0]) for k in range(200)}) > 5  # and differ between resamples


def test_performance_profile_by_hand():
    x = np.array([[0.1, 0.6], [0.4, 0.9]])  # 4 runs
    prof, lo, hi = stats.performance_profile(x, [0.0, 0.5, 1.0], reps=300)
    np.testing.assert_allclose(prof, [1.0, 0.5, 0.0])
    assert np.all(lo <= prof) and np.all(prof <= hi) and lo[0] == hi[0] == 1.0 and hi[2] == 0.0


def test_normalize():
    np.testing.assert_allclose(stats.normalize(np.array([[-2.1, -11.0], [-0.6, -0.5]]), [-2.1, -11.0], [-0.6, -0.5]),
                               [[0.0, 0.0], [1.0, 1.0]])


# ----------------------------------------------------------------------------- per-task intervals


def test_bca_interval_special_cases():
    assert stats.mean_interval([1000.0, 1000.0, 1000.0]) == (1000.0, 1000.0, 1000.0, "exact")
    p, lo, hi, how = stats.mean_interval([3.0])
    assert p == 3.0 and math.isnan(lo) and how == "one seed"
    p, lo, hi, how = stats.difference_interval([1.0, 2.0, 4.0], [0.0, 0.5, 1.0])
    assert p == pytest.approx(7 / 3 - 0.5) and lo < p < hi and how == "BCa"
    assert stats.mean_interval([np.nan, 2.0, 2.0])[:3] == (2.0, 2.0, 2.0)  # NaN = not measured
    p, lo, hi, _ = stats.ratio_interval([80.0, 70.0, 50.0], [15.0, 20.0, 15.0])
    assert p == pytest.approx(4.0) and lo < 4.0 < hi
    # reproducible bit for bit (fixed generator seed)
    assert stats.difference_interval([1.0, 2.0, 4.0], [0.0, 0.5, 1.0]) == stats.difference_interval(
        [1.0, 2.0, 4.0], [0.0, 0.5, 1.0])


def test_welch_interval_from_summaries():
    d, lo, hi = stats.welch_difference_interval(10.0, 2.0, 5, 8.0, 1.0, 5)
    se = math.sqrt(4 / 5 + 1 / 5)
    df = (4 / 5 + 1 / 5) ** 2 / ((4 / 5) ** 2 / 4 + (1 / 5) ** 2 / 4)
    assert d == 2.0 and hi - d == pytest.approx(scipy.stats.t.ppf(0.975, df) * se)
    assert stats.welch_difference_interval(1.0, 0.0, 3, 1.0, 0.0, 3) == (0.0, 0.0, 0.0)


# Coverage on synthetic data (seeded): the fraction of intervals that contain the true value, over
# a few hundred samples. Tolerance 0.045 around 0.95: about 3 standard errors of a 200-400-trial
# coverage estimate, plus the known under-coverage of bootstrap intervals at 25 seeds (about 0.01-0.03).
COVERAGE_TOL = 0.045


def test_bca_coverage_of_the_mean_and_a_difference():
    rng = np.random.default_rng(1)
    hits = [stats.mean_interval(rng.normal(2.0, 1.0, 25), n_resamples=2000, seed=i)[1:3] for i in range(300)]
    coverage = np.mean([lo <= 2.0 <= hi for lo, hi in hits])
    assert abs(coverage - 0.95) <= COVERAGE_TOL, coverage
    hits = [stats.difference_interval(rng.normal(2.0, 1.0, 25), rng.normal(1.0, 2.0, 25), n_resamples=2000,
                                      seed=i)[1:3] for i in range(200)]
    coverage = np.mean([lo <= 1.0 <= hi for lo, hi in hits])
    assert abs(coverage - 0.95) <= COVERAGE_TOL, coverage


def test_stratified_bootstrap_coverage_of_the_iqm():
    # symmetric scores: the population IQM (25% trimmed mean) is the mean, 0.5
    rng = np.random.default_rng(2)
    hits = [stats.interval_estimate(rng.normal(0.5, 0.2, (25, 3)), stats.iqm, reps=1000, seed=i)[1:]
            for i in range(200)]
    coverage = np.mean([lo <= 0.5 <= hi for lo, hi in hits])
    assert abs(coverage - 0.95) <= COVERAGE_TOL, coverage


def test_seeds_to_decide():
    # effect 1 above the bound 0, lower half-width 2: the half-width must shrink by 2x -> 4x the seeds
    assert stats.seeds_to_decide(1.0, -1.0, 3.0, 3, (0.0, math.inf)) == 12
    # an effect on the wrong side is decided (inconsistent) by the upper half-width
    assert stats.seeds_to_decide(-1.0, -2.0, 0.5, 5, (0.0, math.inf)) == math.ceil(5 * 1.5 ** 2)
    # the nearest bound of a range counts
    assert stats.seeds_to_decide(0.9, 0.7, 1.3, 4, (0.0, 1.0)) == math.ceil(4 * (0.4 / 0.1) ** 2)
    assert stats.seeds_to_decide(0.0, -1.0, 1.0, 3, (0.0, math.inf)) == math.inf
    assert math.isnan(stats.seeds_to_decide(1.0, math.nan, math.nan, 3, (0.0, math.inf)))
