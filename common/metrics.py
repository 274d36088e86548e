"""The thesis's measures of one learning curve, and the alignment of several seeds' curves.

Each function is pure, takes numpy arrays, and cites where the thesis defines its measure."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


class ReportError(Exception):
    """A user error (no runs, mixed budgets, a missing column): the CLI prints it and exits 2."""





def best_and_episodes_to_within(episodes: np.ndarray, returns: np.ndarray,
                                within: float = 0.05) -> tuple[float, float]:
    """Best test reward and the episodes needed to get within ``within`` of it (Table 3.2).

    Thesis Table 3.2 (Sec. 3.3.1, also Table 3.3): "Best test rewards of DDPG and NAF policies,
    and the episodes it requires to reach within 5% of the best value". Rewards there are
    mostly negative (costs), so "within 5%" is measured relative to the magnitude of the best:
    the first evaluation ``i`` with ``|returns[i] - best| <= within * |best|``; since no value
    exceeds the best this is ``returns[i] >= best - within * |best|`` (best = -0.5: reach
    -0.525; best = 8.0: reach 7.6). A best of exactly 0 needs the best itself.

    Args:
      episodes: training episodes completed at each evaluation, shape ``[T]``.
      returns: test (evaluation) reward at each evaluation, shape ``[T]``; NaN = not measured.
    Returns:
      ``(best, episodes[i])``; ``(nan, nan)`` for a curve with no measured value.
    """
    episodes, returns = np.asarray(episodes, float), np.asarray(returns, float)
    if episodes.shape != returns.shape or episodes.ndim != 1:
        raise ValueError(f"episodes {episodes.shape} and returns {returns.shape} must be equal 1-D shapes")
    ok = ~np.isnan(returns)
    if not ok.any():
        return math.nan, math.nan
    best = float(np.max(returns[ok]))
    close = ok & (np.abs(np.where(ok, returns, best) - best) <= within * abs(best))
    return best, float(episodes[int(np.argmax(close))])


def max_average_return(returns: np.ndarray) -> tuple[float, int]:
    """Maximum over evaluations of the seed-averaged test reward (Table 4.2).

    Thesis Table 4.2 (Sec. 4.4.3): "We compare the maximum of average test rewards in the first
    10000 episodes": average the seeds' curves at each evaluation, then take the maximum of that
    curve. The budget ("first 10000 episodes") is applied by the caller, which cuts each seed's
    curve before aligning (see :func:`align_curves`).

    Args:
      returns: aligned curves, shape ``[seeds, T]`` (no NaN).
    Returns:
      ``(max of the mean curve, index of that evaluation)``.
    """
    returns = np.asarray(returns, float)
    if returns.ndim != 2 or returns.shape[0] < 1 or returns.shape[1] < 1:
        raise ValueError(f"returns must be [seeds >= 1, T >= 1], got {returns.shape}")
    mean = returns.mean(axis=0)
    i = int(np.argmax(mean))
    return float(mean[i]), i


def final_distance(distances: np.ndarray) -> float:
    """The last evaluation's distance to the goal of one seed (Fig. 5.2).

    Thesis Fig. 5.2 (Sec. 5.5.1): "All plots show the final distance to the goal versus 1000
    environment steps ... mean across 3 random seeds, and the shaded region show one standard
    deviation". "Final" is the distance at the end of each evaluation episode (column
    ``eval_final_distance``); the number we tabulate is that curve's last measured value,
    averaged over seeds by the caller.

    Args:
      distances: ``eval_final_distance`` per evaluation, shape ``[T]``; NaN = not measured.
    """
    d = np.asarray(distances, float)
    if d.ndim != 1:
        raise ValueError(f"distances must be 1-D, got {d.shape}")
    d = d[~np.isnan(d)]
    return float(d[-1]) if d.size else math.nan


FINAL_FRACTION = 0.1
"""Final performance averages the evaluations in this last fraction of a run."""


def _measured(steps: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    steps, values = np.asarray(steps, float), np.asarray(values, float)
    if steps.shape != values.shape or steps.ndim != 1:
        raise ValueError(f"steps {steps.shape} and values {values.shape} must be equal 1-D shapes")
    ok = ~(np.isnan(steps) | np.isnan(values))
    return steps[ok], values[ok]


def final_performance(steps: np.ndarray, values: np.ndarray, fraction: float = FINAL_FRACTION) -> float:
    """Mean of the evaluations in the last ``fraction`` of the run (the final performance of the per-run metrics).

    The run is taken to span env steps ``0 .. steps[-1]`` (its last measured evaluation); the
    evaluations at ``steps >= (1 - fraction) * steps[-1]`` are averaged, so at least the last
    one is. Unlike the best evaluation (Table 3.2) or the peak of the mean curve (Table 4.2) this
    is not biased upward by evaluation noise (Agarwal et al. 2021 report final scores too).

    Args:
      steps: env steps of each evaluation, shape ``[T]``.
      values: the evaluation's measure (test reward, final distance), shape ``[T]``; NaN = not measured.
    """
    if not 0 < fraction <= 1:
        raise ValueError(f"fraction must be in (0, 1], got {fraction}")
    x, y = _measured(steps, values)
    if not x.size:
        return math.nan
    return float(y[x >= (1.0 - fraction) * x[-1]].mean())


def normalized_auc(steps: np.ndarray, values: np.ndarray) -> float:
    """Area under the evaluation curve divided by its length in env steps (sample efficiency).

    The trapezoid area between the first and the last measured evaluation, over
    ``steps[-1] - steps[0]``: the curve's average height, in the measure's own units, so runs of
    different lengths compare; a single evaluation gives its value.
    """
    x, y = _measured(steps, values)
    if not x.size:
        return math.nan
    if x.size == 1 or x[-1] == x[0]:
        return float(y[-1])
    return float(np.sum((y[1:] + y[:-1]) * np.diff(x)) / 2.0 / (x[-1] - x[0]))


def steps_to_threshold(steps: np.ndarray, values: np.ndarray, threshold: float, higher_is_better: bool = True) -> float:
    """Env steps of the first evaluation at or past ``threshold`` (``>=``, or ``<=`` for a distance); NaN if never."""
    x, y = _measured(steps, values)
    hit = y >= threshold if higher_is_better else y <= threshold
    return float(x[int(np.argmax(hit))]) if hit.any() else math.nan

def align_curves(xs: Sequence[np.ndarray], ys: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Put the seeds' curves on one x grid: returns ``(x [T], Y [seeds, T])``.

    Unmeasured (NaN) points are dropped first. When the seeds were evaluated at the same steps,
    the grid is the steps every seed has (a longer seed is cut to the shortest). Otherwise (an
    on-policy batch ends after a whole episode, so each seed's k-th evaluation falls at a slightly
    different step) the seeds are aligned by evaluation: the k-th point holds every seed's k-th
    evaluation, at the median over seeds of its step, for k up to the shortest seed's count. No
    evaluation is dropped or blended with its neighbour, for every method alike (a grid starting at
    the latest first evaluation of any seed dropped the first, often best, evaluation of some
    methods and kept other methods').
    """
    clean = []
    for x, y in zip(xs, ys, strict=True):
        x, y = np.asarray(x, float), np.asarray(y, float)
        ok = ~(np.isnan(x) | np.isnan(y))
        x, y = x[ok], y[ok]
        order = np.argsort(x, kind="stable")
        x, y = x[order], y[order]
        keep = np.append(x[1:] != x[:-1], True)  # a repeated x keeps its last value
        clean.append((x[keep], y[keep]))
    if not clean or any(c[0].size == 0 for c in clean):
        raise ReportError("a seed has no measured points to align")
    common = clean[0][0]
    for x, _ in clean[1:]:
        common = np.intersect1d(common, x)
    n = min(c[0].size for c in clean)
    if common.size >= max(1, n // 2):
        return common, np.stack([y[np.searchsorted(x, common)] for x, y in clean])
    return np.median(np.stack([x[:n] for x, _ in clean]), axis=0), np.stack([y[:n] for _, y in clean])
