"""Statistics over seeds and tasks: the reports' summaries and the verdicts of the claims ledger.

Two kinds of interval, each from one function here:

- **per task** (one number per seed): the mean with a BCa bootstrap interval over seeds
  (:func:`bca_interval`, ``scipy.stats.bootstrap(method="BCa")``), and the same for a difference
  or ratio of two methods' means (:func:`difference_interval`, :func:`ratio_interval`);
- **across tasks** (a ``[runs, tasks]`` score matrix per method): the interquartile mean
  (:func:`iqm`), the optimality gap (:func:`optimality_gap`) and the probability of improvement
  (:func:`probability_of_improvement`), with stratified bootstrap intervals
  (:func:`interval_estimate`, :func:`interval_estimate2`) and performance profiles
  (:func:`performance_profile`), as defined by Agarwal et al. 2021, "Deep Reinforcement Learning
  at the Edge of the Statistical Precipice" (NeurIPS), and their ``rliable`` library.

Why not ``rliable`` itself: rliable 1.2.0 (the last release) requires ``arch>=5.3.1,<8``, and
arch 7.2.0 (the newest it allows) fails at import under our pinned pandas 3.1.1
(``arch.univariate.base`` calls pandas' ``deprecate_kwarg`` with its pandas-2 signature). So the
definitions are reimplemented here, each against rliable 1.2.0's code (``rliable/metrics.py``,
``rliable/library.py``), and checked against hand-computed values and closed forms in
``verify/test_stats.py``:

- IQM: the 25% trimmed mean of all runs of all tasks pooled (``scipy.stats.trim_mean(scores,
  0.25, axis=None)``);
- optimality gap: ``gamma - mean(min(scores, gamma))``, ``gamma = 1`` on normalized scores;
- probability of improvement: per task ``P(X > Y) + P(X = Y) / 2`` over all pairs of runs (the
  Mann-Whitney U statistic divided by ``n_x n_y``), averaged over tasks;
- stratified bootstrap: each resample draws, for every task separately, ``n`` runs with
  replacement from that task's ``n`` runs (rliable's ``StratifiedBootstrap`` without task
  bootstrap); two-method statistics resample the methods independently
  (``StratifiedIndependentBootstrap``); intervals are percentile intervals (rliable's default);
- performance profile: the fraction of all runs whose score exceeds ``tau``
  (``run_score_deviation``), with stratified bootstrap bands.

Every resampling draws from ``numpy.random.default_rng(seed)`` with a fixed seed, so a table
built from these numbers is the same bit for bit on every run (the claims ledger relies on it).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import scipy.stats

CONFIDENCE = 0.95
SEED = 0
N_RESAMPLES = 10_000
"""Resamples of the per-task BCa intervals."""
N_STRATIFIED = 50_000
"""Resamples of the stratified bootstrap (rliable's ``get_interval_estimates`` default)."""
N_PROFILE = 2_000
"""Resamples of performance-profile bands (rliable's ``create_performance_profile`` default)."""
MIN_SEEDS = 5
"""Tables built from fewer seeds per cell carry a warning."""

# seaborn's "colorblind" palette, which rliable's plots use (written out: seaborn is not a dependency)
COLORBLIND = ("#0173b2", "#de8f05", "#029e73", "#d55e00", "#cc78bc", "#ca9161", "#fbafe4", "#949494",
              "#ece133", "#56b4e9")


# ----------------------------------------------------------------------------- aggregates (Agarwal et al. 2021)


def _scores(scores: np.ndarray) -> np.ndarray:
    """``[..., runs, tasks]`` float array; a 1-D array is one task's runs."""
    x = np.asarray(scores, float)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim < 2 or x.shape[-2] < 1 or x.shape[-1] < 1:
        raise ValueError(f"scores must be [runs >= 1, tasks >= 1] (with optional leading axes), got {x.shape}")
    if np.isnan(x).any():
        raise ValueError("scores hold NaN: drop unmeasured runs before aggregating")
    return x


def iqm(scores: np.ndarray) -> np.ndarray | float:
    """Interquartile mean: the mean of the middle 50% of all runs of all tasks pooled.

    rliable ``aggregate_iqm``: ``scipy.stats.trim_mean(scores, proportiontocut=0.25, axis=None)``,
    which cuts ``floor(0.25 N)`` scores from each end of the ``N`` pooled scores. Leading axes of
    ``scores`` (``[..., runs, tasks]``) are batch axes (bootstrap resamples).
    """
    x = _scores(scores)
    flat = x.reshape(*x.shape[:-2], -1)
    out = scipy.stats.trim_mean(flat, proportiontocut=0.25, axis=-1)
    return float(out) if np.ndim(out) == 0 else out


def optimality_gap(scores: np.ndarray, gamma: float = 1.0) -> np.ndarray | float:
    """``gamma - mean(min(scores, gamma))`` over all runs and tasks (rliable ``aggregate_optimality_gap``).

    On scores normalized so that 1 is the reference (here: the thesis's number), the amount by
    which the method falls short of it, scores above the reference counting as the reference.
    """
    x = _scores(scores)
    out = gamma - np.minimum(x, gamma).mean(axis=(-2, -1))
    return float(out) if np.ndim(out) == 0 else out


def probability_of_improvement(x: np.ndarray, y: np.ndarray) -> np.ndarray | float:
    """``P(X > Y)`` averaged over tasks: per task the fraction of run pairs with ``x > y``, ties half.

    rliable ``probability_of_improvement``: the Mann-Whitney U statistic of task ``m`` divided by
    ``n_x n_y``, averaged over the tasks. ``x`` is ``[..., n_x, tasks]``, ``y`` ``[..., n_y, tasks]``.
    """
    x, y = _scores(x), _scores(y)
    if x.shape[-1] != y.shape[-1]:
        raise ValueError(f"x and y must have the same tasks, got {x.shape[-1]} and {y.shape[-1]}")
    a, b = x[..., :, None, :], y[..., None, :, :]
    per_task = (a > b).mean(axis=(-3, -2)) + 0.5 * (a == b).mean(axis=(-3, -2))
    out = per_task.mean(axis=-1)
    return float(out) if np.ndim(out) == 0 else out


def normalize(scores: np.ndarray, low: np.ndarray | float, high: np.ndarray | float) -> np.ndarray:
    """``(scores - low) / (high - low)`` per task (last axis): 0 = ``low`` (e.g. a random agent), 1 = ``high``."""
    x = np.asarray(scores, float)
    low, high = np.broadcast_to(np.asarray(low, float), x.shape[-1:]), np.broadcast_to(np.asarray(high, float),
                                                                                       x.shape[-1:])
    if np.any(high == low):
        raise ValueError("normalize: high equals low for a task")
    return (x - low) / (high - low)


# ----------------------------------------------------------------------------- stratified bootstrap


def stratified_resamples(scores: np.ndarray, reps: int, rng: np.random.Generator) -> np.ndarray:
    """``[reps, runs, tasks]``: every task's runs resampled with replacement, independently per task."""
    x = _scores(scores)
    n, m = x.shape
    idx = rng.integers(0, n, size=(reps, n, m))
    return x[idx, np.arange(m)[None, None, :]]


def _percentile(stats: np.ndarray, confidence: float) -> tuple[np.ndarray, np.ndarray]:
    alpha = (1.0 - confidence) / 2.0
    lo, hi = np.quantile(stats, [alpha, 1.0 - alpha], axis=0)
    return lo, hi


def interval_estimate(scores: np.ndarray, statistic: Callable[[np.ndarray], np.ndarray], *,
                      reps: int = N_STRATIFIED, confidence: float = CONFIDENCE,
                      seed: int = SEED) -> tuple[float, float, float]:
    """``(point, low, high)`` of ``statistic`` with a stratified bootstrap percentile interval.

    ``statistic`` maps ``[..., runs, tasks]`` to a value per leading index (e.g. :func:`iqm`).
    rliable ``get_interval_estimates`` with a single score matrix, ``method="percentile"``.
    """
    x = _scores(scores)
    stats = np.asarray(statistic(stratified_resamples(x, reps, np.random.default_rng(seed))))
    lo, hi = _percentile(stats, confidence)
    return float(statistic(x)), float(lo), float(hi)


def interval_estimate2(x: np.ndarray, y: np.ndarray, statistic: Callable[[np.ndarray, np.ndarray], np.ndarray], *,
                       reps: int = N_STRATIFIED, confidence: float = CONFIDENCE,
                       seed: int = SEED) -> tuple[float, float, float]:
    """:func:`interval_estimate` for a statistic of two methods' scores, each resampled independently.

    rliable ``get_interval_estimates`` with a pair of score matrices (its
    ``StratifiedIndependentBootstrap``), e.g. ``statistic=probability_of_improvement``.
    """
    x, y = _scores(x), _scores(y)
    rng = np.random.default_rng(seed)
    stats = np.asarray(statistic(stratified_resamples(x, reps, rng), stratified_resamples(y, reps, rng)))
    lo, hi = _percentile(stats, confidence)
    return float(statistic(x, y)), float(lo), float(hi)


def performance_profile(scores: np.ndarray, taus: Sequence[float], *, reps: int = N_PROFILE,
                        confidence: float = CONFIDENCE, seed: int = SEED) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(profile, low, high)``, each ``[len(taus)]``: the fraction of runs (all tasks) scoring above each tau.

    rliable ``create_performance_profile`` with ``use_score_distribution=True``: the run-score
    distribution ``mean(scores > tau)``, with stratified bootstrap percentile bands.
    """
    x = _scores(scores)
    taus = np.asarray(taus, float)

    def profile(s: np.ndarray) -> np.ndarray:
        return (s[..., None] > taus).mean(axis=(-3, -2))

    boot = profile(stratified_resamples(x, reps, np.random.default_rng(seed)))
    lo, hi = _percentile(boot, confidence)
    return profile(x), lo, hi


# ----------------------------------------------------------------------------- per-task intervals over seeds


def _clean(a: Sequence[float]) -> np.ndarray:
    a = np.asarray(a, float).ravel()
    return a[~np.isnan(a)]


def bca_interval(samples: Sequence[Sequence[float]], statistic: Callable[..., np.ndarray], *,
                 n_resamples: int = N_RESAMPLES, confidence: float = CONFIDENCE,
                 seed: int = SEED) -> tuple[float, float, float, str]:
    """``(point, low, high, method)``: a BCa bootstrap interval over seeds (``scipy.stats.bootstrap``).

    ``samples`` holds one 1-D array of per-seed values per method (resampled independently);
    ``statistic(*arrays, axis=-1)`` must be vectorized. When every sample is constant the
    interval is the point (``method = "exact"``: no spread to resample); when BCa is undefined
    (a jackknife with no spread) the percentile interval is returned and ``method`` says so;
    with a single seed in a sample the interval is ``(nan, nan)`` (``method = "one seed"``).
    """
    data = tuple(_clean(s) for s in samples)
    if any(d.size == 0 for d in data):
        return math.nan, math.nan, math.nan, "no data"
    point = float(statistic(*data, axis=-1))
    if any(d.size < 2 for d in data):
        return point, math.nan, math.nan, "one seed"
    if all(np.all(d == d[0]) for d in data):
        return point, point, point, "exact"
    kw = dict(n_resamples=n_resamples, confidence_level=confidence, vectorized=True, paired=False,
              rng=np.random.default_rng(seed))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # DegenerateDataWarning / jackknife warnings on tiny samples
        res = scipy.stats.bootstrap(data, statistic, method="BCa", **kw)
        lo, hi = float(res.confidence_interval.low), float(res.confidence_interval.high)
        method = "BCa"
        if not (np.isfinite(lo) and np.isfinite(hi)):
            kw["rng"] = np.random.default_rng(seed)
            res = scipy.stats.bootstrap(data, statistic, method="percentile", **kw)
            lo, hi = float(res.confidence_interval.low), float(res.confidence_interval.high)
            method = "percentile"
    return point, lo, hi, method


def _mean(a: np.ndarray, axis: int = -1) -> np.ndarray:
    return np.mean(a, axis=axis)


def _difference(a: np.ndarray, b: np.ndarray, axis: int = -1) -> np.ndarray:
    return np.mean(a, axis=axis) - np.mean(b, axis=axis)


def _ratio(a: np.ndarray, b: np.ndarray, axis: int = -1) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.mean(a, axis=axis) / np.mean(b, axis=axis)


def mean_interval(a: Sequence[float], **kw) -> tuple[float, float, float, str]:
    """The mean over seeds with its BCa interval (:func:`bca_interval`)."""
    return bca_interval((a,), _mean, **kw)


def difference_interval(a: Sequence[float], b: Sequence[float], **kw) -> tuple[float, float, float, str]:
    """``mean(a) - mean(b)`` over independent seeds with its BCa interval."""
    return bca_interval((a, b), _difference, **kw)


def ratio_interval(a: Sequence[float], b: Sequence[float], **kw) -> tuple[float, float, float, str]:
    """``mean(a) / mean(b)`` over independent seeds with its BCa interval (positive quantities)."""
    return bca_interval((a, b), _ratio, **kw)


def welch_difference_interval(mean_a: float, std_a: float, n_a: int, mean_b: float, std_b: float, n_b: int,
                              confidence: float = CONFIDENCE) -> tuple[float, float, float]:
    """``(difference, low, high)``: Welch's t interval of ``mean_a - mean_b`` from summary statistics.

    For results whose per-seed values were not committed, only their mean, sample std and
    number of seeds (Welch 1947; Satterthwaite's degrees of freedom).
    """
    d = mean_a - mean_b
    va, vb = std_a ** 2 / n_a, std_b ** 2 / n_b
    se = math.sqrt(va + vb)
    if se == 0:
        return d, d, d
    if n_a < 2 or n_b < 2:
        return d, math.nan, math.nan
    df = (va + vb) ** 2 / (va ** 2 / (n_a - 1) + vb ** 2 / (n_b - 1))
    h = float(scipy.stats.t.ppf(0.5 + confidence / 2.0, df)) * se
    return d, d - h, d + h


def seeds_to_decide(point: float, low: float, high: float, n: int, bounds: tuple[float, float]) -> float:
    """Seeds per method the observed effect and spread would need to put the interval on one side.

    The interval's half-width on the side facing the nearest bound of the thesis's region
    ``bounds = (lower, upper)`` is taken to shrink as ``1/sqrt(n)`` (the normal approximation):
    ``n' = n (w / |point - bound|)^2``, rounded up. ``inf`` for an effect exactly at the bound;
    ``nan`` when the interval is not finite.
    """
    if not all(np.isfinite(v) for v in (point, low, high)) or n < 1:
        return math.nan
    edges = [b for b in bounds if np.isfinite(b)]
    if not edges:
        return math.nan
    bound = min(edges, key=lambda b: abs(point - b))
    effect = abs(point - bound)
    if effect == 0:
        return math.inf
    w = point - low if point > bound else high - point
    return float(max(n, math.ceil(n * (w / effect) ** 2 - 1e-9)))  # (- 1e-9: 4 * 4.0000000001 is 16)


def t_mean_interval(mean: float, std: float, n: int, confidence: float = CONFIDENCE) -> tuple[float, float, float]:
    """``(mean, low, high)``: Student's t interval of a mean from its summary statistics (no per-seed values)."""
    if n >= 1 and std == 0:
        return mean, mean, mean
    if n < 2:
        return mean, math.nan, math.nan
    h = float(scipy.stats.t.ppf(0.5 + confidence / 2.0, n - 1)) * std / math.sqrt(n)
    return mean, mean - h, mean + h

# ----------------------------------------------------------------------------- percentile bootstrap of a report
# The reports' summary tables (mean, std and a percentile interval per cell) use these; the verdicts use BCa above.


def bootstrap_means(x: np.ndarray, n_resamples: int = N_RESAMPLES, seed: int = SEED) -> np.ndarray:
    """Means of ``n_resamples`` resamples (with replacement) of the rows of ``x``.

    ``x`` has shape ``[n, ...]`` (one row per seed); the result has shape ``[n_resamples, ...]``.
    Each resample is drawn as multinomial counts of the ``n`` rows, which is the same
    distribution as drawing ``n`` row indices with replacement.
    """
    x = np.asarray(x, float)
    n = x.shape[0]
    if n < 1:
        raise ValueError("bootstrap needs at least one sample")
    counts = np.random.default_rng(seed).multinomial(n, np.full(n, 1.0 / n), size=n_resamples)
    return np.tensordot(counts / n, x, axes=(1, 0))


def bootstrap_ci(x: np.ndarray, statistic: Callable[[np.ndarray], np.ndarray] | None = None, *,
                 n_resamples: int = N_RESAMPLES, confidence: float = CONFIDENCE,
                 seed: int = SEED) -> tuple[Any, Any]:
    """Percentile bootstrap confidence interval over the rows (seeds) of ``x``.

    ``statistic`` maps the resampled seed means, shape ``[n_resamples, ...]``, to the statistic
    per resample (default: the means themselves, i.e. the CI of the mean, pointwise for a
    ``[seeds, T]`` curve array). Returns ``(low, high)`` (floats, or arrays for curves). With one
    seed the interval collapses to the value; NaN rows are dropped.
    """
    x = np.asarray(x, float)
    x = x[~np.isnan(x).reshape(x.shape[0], -1).any(axis=1)] if x.size else x
    if x.shape[0] == 0:
        return math.nan, math.nan
    draws = bootstrap_means(x, n_resamples, seed)
    if statistic is not None:
        draws = statistic(draws)
    alpha = (1.0 - confidence) / 2.0
    lo, hi = np.quantile(draws, [alpha, 1.0 - alpha], axis=0)
    return (float(lo), float(hi)) if np.ndim(lo) == 0 else (lo, hi)


def sample_std(x: np.ndarray) -> float:
    """Standard deviation over seeds with ``ddof=1``; NaN for fewer than two seeds."""
    x = np.asarray(x, float)
    x = x[~np.isnan(x)]
    return float(np.std(x, ddof=1)) if x.size > 1 else math.nan


# ----------------------------------------------------------------------------- the peak of a seed-averaged curve


def _peak_statistic(curves: Sequence[np.ndarray], combine: Callable[..., np.ndarray]) -> Callable[..., np.ndarray]:
    """A vectorized statistic of resampled seed indices: each method's ``max_t mean_seeds Y[idx]``, combined.

    ``idx`` of shape ``(..., n)`` (the resampled seeds of a ``[n, T]`` curve matrix) gives ``Y[idx]``
    of shape ``(..., n, T)``; its mean over seeds is the resample's mean curve, whose maximum over
    evaluations is its peak, re-picked in every resample.
    """
    mats = [np.asarray(y, float) for y in curves]

    def statistic(*idx: np.ndarray, axis: int = -1) -> np.ndarray:
        peaks = [y[np.moveaxis(np.asarray(i), axis, -1).astype(int)].mean(axis=-2).max(axis=-1)
                 for y, i in zip(mats, idx, strict=True)]
        return combine(*peaks)

    return statistic


def _check_curves(*curves: np.ndarray) -> None:
    for y in curves:
        y = np.asarray(y, float)
        if y.ndim != 2 or y.shape[0] < 1 or y.shape[1] < 1 or np.isnan(y).any():
            raise ValueError(f"curves must be [seeds >= 1, T >= 1] without NaN, got shape {y.shape}")


def peak_interval(curves: np.ndarray, **kw) -> tuple[float, float, float, str]:
    """``max_t mean(curves[:, t])`` (Table 4.2's measure) with a BCa interval over seeds, peak re-picked per resample.

    ``curves`` is ``[seeds, T]`` (aligned, as ``common.report.align_curves`` returns). The resampled
    data are the seed indices (:func:`bca_interval`), so each resample averages its seeds' curves and
    takes that mean curve's own maximum.
    """
    _check_curves(curves)
    n = np.asarray(curves).shape[0]
    return bca_interval((np.arange(n, dtype=float),), _peak_statistic((curves,), lambda p: p), **kw)


def peak_difference_interval(curves_a: np.ndarray, curves_b: np.ndarray, **kw) -> tuple[float, float, float, str]:
    """``max_t mean_a(t) - max_t mean_b(t)`` with a BCa interval that re-picks each method's peak per resample.

    The two methods' seeds are resampled independently; the point is the difference of the full
    data's peaks. Compare the value of each seed at the full data's peak evaluation, which fixes the
    evaluation and so leaves out the uncertainty of where the peak is.
    """
    _check_curves(curves_a, curves_b)
    ia, ib = (np.arange(np.asarray(c).shape[0], dtype=float) for c in (curves_a, curves_b))
    return bca_interval((ia, ib), _peak_statistic((curves_a, curves_b), lambda pa, pb: pa - pb), **kw)
