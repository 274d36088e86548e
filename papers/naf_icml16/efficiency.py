"""Data-efficiency factors of Algorithm 2 against plain NAF (thesis 3.3.3, Fig. 3.4).

3.3.3: "Adding imagination rollouts in these domains provided 2-5 factors of improvement in data
efficiency." The thesis does not define the factor; ours is the ratio of training episodes that the
seed-averaged test-return curves need to first reach a threshold ``tau``:

    factor = E_base(tau) / E_method(tau)

with ``tau`` fixed by the baseline alone, ``tau = r_0 + frac (r_best - r_0)`` (``r_0`` the baseline's
first evaluation, ``r_best`` the best of its mean curve, ``frac = 0.9``: 90% of plain NAF's
improvement), so that the threshold is one that plain NAF does reach. The 95% interval is a
percentile bootstrap over seeds (seeds of each method resampled with replacement, ``tau`` kept); a
resample in which the method's mean curve never reaches ``tau`` within its budget counts as a factor
of ``E_base / (budget + eval interval)``, an upper bound, and the number of such resamples is reported.
Beside it, each seed's own first episode at ``tau`` (``episodes_*_per_seed``, ``-`` if never): a
method whose seeds peak at different times (or fall back, as a diverging Q-function does) can reach
``tau`` in every seed while its mean curve never does.

    python -m papers.naf_icml16.efficiency fig_3_4 --budget local                       # all methods vs naf
    python -m papers.naf_icml16.efficiency fig_3_4 --budget local --base naf-bn0 \
        --methods imr-true-bn0,imr-tvlg-bn0,imr-nn-bn0,ilqg_0.5-true-bn0,imr_ilqg_0.5-true-bn0  # batch norm off
    (write fig_3_4_efficiency[_base-naf-bn0].{csv,png} to --out, default papers/naf_icml16/results;
    a row per threshold, --fracs 0.5,0.9 by default)
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from common import runs

FRAC = 0.9


def mean_curve(curves: Sequence[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """Seed mean of ``(episodes, returns)`` curves logged at the same points (truncated to the shortest)."""
    n = min(len(e) for e, _ in curves)
    eps = np.asarray(curves[0][0][:n], float)
    for e, _ in curves:
        if not np.array_equal(np.asarray(e[:n], float), eps):
            raise ValueError("the curves are not logged at the same episodes; give runs of one grid")
    return eps, np.mean([np.asarray(r[:n], float) for _, r in curves], axis=0)


def episodes_to(episodes: np.ndarray, returns: np.ndarray, tau: float) -> float:
    """First ``episodes[i]`` with ``returns[i] >= tau``; NaN if the curve never gets there."""
    hit = np.flatnonzero(np.asarray(returns) >= tau)
    return float(episodes[hit[0]]) if hit.size else math.nan


def _check_frac(frac: float) -> None:
    if not 0 < frac <= 1:
        raise ValueError(f"frac must be in (0, 1], got {frac}")


def threshold(base: Sequence[tuple[np.ndarray, np.ndarray]], frac: float = FRAC) -> float:
    """``tau = r_0 + frac (r_best - r_0)`` of the baseline's mean curve."""
    _check_frac(frac)
    _, r = mean_curve(base)
    return float(r[0] + frac * (np.max(r) - r[0]))


def factor(base: Sequence[tuple[np.ndarray, np.ndarray]], method: Sequence[tuple[np.ndarray, np.ndarray]],
           frac: float = FRAC, n_boot: int = 2000, seed: int = 0) -> dict:
    """The data-efficiency factor of ``method`` over ``base`` (per-seed curves), with its bootstrap interval."""
    tau = threshold(base, frac)
    e_base = episodes_to(*mean_curve(base), tau)
    eps_m, r_m = mean_curve(method)
    cap = float(eps_m[-1] + (eps_m[-1] - eps_m[-2] if len(eps_m) > 1 else eps_m[-1]))  # "past the budget"
    e_m = episodes_to(eps_m, r_m, tau)
    rng = np.random.default_rng(seed)
    boot, missed = [], 0
    for _ in range(n_boot):
        b = [base[i] for i in rng.integers(0, len(base), len(base))]
        m = [method[i] for i in rng.integers(0, len(method), len(method))]
        eb, em = episodes_to(*mean_curve(b), tau), episodes_to(*mean_curve(m), tau)
        if math.isnan(eb):
            continue  # this baseline resample never reaches tau: no finite ratio
        if math.isnan(em):
            missed += 1
            em = cap
        boot.append(eb / em)
    lo, hi = (np.percentile(boot, [2.5, 97.5]) if boot else (math.nan, math.nan))
    def per_seed(curves):
        hits = [episodes_to(np.asarray(e, float), np.asarray(r, float), tau) for e, r in curves]
        return ";".join("-" if math.isnan(x) else f"{x:g}" for x in hits)

    return {"tau": tau, "episodes_base": e_base, "episodes_method": e_m,
            "episodes_base_per_seed": per_seed(base), "episodes_method_per_seed": per_seed(method),
            "factor": e_base / e_m if not math.isnan(e_m) else math.nan,
            "factor_upper_bound": e_base / cap if math.isnan(e_m) else math.nan,
            "ci_low": float(lo), "ci_high": float(hi), "boot_missed": missed, "n_boot": len(boot),
            "seeds_base": len(base), "seeds_method": len(method)}


def _curves(root: Path, experiment: str, budget: str) -> tuple[dict[tuple[str, str], list], dict[tuple[str, str], int]]:
    """``(curves, stopped)``: (task, method) -> per-seed (episodes, eval_return) of the done runs of a chapter-3
    grid, and -> the number of its runs that stopped early (diverged or failed; left out, as common.report does)."""
    from papers.naf_icml16.experiments import EXPERIMENTS

    out: dict[tuple[str, str], list] = {}
    stopped: dict[tuple[str, str], int] = {}
    for cell in EXPERIMENTS[experiment].cells(budget):
        d = cell.run_dir(root)
        st = runs.read_status(d) if d.exists() else None
        if st is not None and st.get("state") == "done":
            m = runs.read_metrics(d / "metrics.csv")
            out.setdefault((cell.task, cell.method), []).append((m["episodes"], m["eval_return"]))
        elif st is not None and st.get("state") in ("diverged", "failed"):
            stopped[(cell.task, cell.method)] = stopped.get((cell.task, cell.method), 0) + 1
    return out, stopped


def report(experiment: str, budget: str, root: str | Path = "runs", out: str | Path = "papers/naf_icml16/results",
           base: str = "naf", fracs: Sequence[float] = (0.5, FRAC), methods: Sequence[str] | None = None) -> Path:
    """``<experiment>_efficiency.csv``: every method (or those in ``methods``) against ``base`` per task, one row
    per ``frac`` of ``fracs`` (``runs_stopped``: the method's runs that diverged or failed, left out), and
    ``<experiment>_efficiency.png``: seed-mean test return against episodes of the done runs, the range over
    seeds shaded, one dashed ``tau`` per ``frac``. ``_base-<name>`` is added to both names for another ``base``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curves, stopped = _curves(Path(root), experiment, budget)
    if methods is not None:
        curves = {k: v for k, v in curves.items() if k[1] in methods or k[1] == base}
    task_names = sorted({t for t, _ in curves})
    if not task_names:
        raise FileNotFoundError(f"no done {experiment} runs of budget {budget!r} under {root}"
                                + (f" among methods {list(methods)}" if methods is not None else ""))
    for frac in fracs:
        _check_frac(frac)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cols = ["task", "method", "frac", "seeds_base", "seeds_method", "tau", "episodes_base", "episodes_method", "factor",
            "factor_upper_bound", "ci_low", "ci_high", "boot_missed", "n_boot", "episodes_base_per_seed",
            "episodes_method_per_seed", "runs_stopped"]
    lines = [",".join(cols)]
    fig, axes = plt.subplots(1, len(task_names), figsize=(6 * len(task_names), 4), squeeze=False)
    for ax, task in zip(axes[0], task_names, strict=True):
        if (task, base) not in curves:
            continue
        for (t, meth), cs in sorted(curves.items()):
            if t != task:
                continue
            e, r = mean_curve(cs)
            ys = np.stack([np.asarray(c[1][: len(e)], float) for c in cs])
            ax.plot(e, r, label=f"{meth} ({len(cs)} seeds)")
            ax.fill_between(e, ys.min(0), ys.max(0), alpha=0.15)
            if meth == base:
                continue
            for frac in fracs:
                f = {"frac": frac, **factor(curves[(task, base)], cs, frac), "runs_stopped": stopped.get((task, meth), 0)}
                lines.append(",".join([task, meth] + [f"{f[c]:.4g}" if isinstance(f[c], float) else str(f[c])
                                                       for c in cols[2:]]))
        for i, frac in enumerate(fracs):
            tau = threshold(curves[(task, base)], frac)
            ax.axhline(tau, ls=("--", ":", "-.")[i % 3], c="k", lw=0.8, label=f"tau = {tau:.2f} ({frac:g} of {base}'s gain)")
        ax.set_title(task)
        ax.set_xlabel("training episodes")
        ax.set_ylabel("test return")
        ax.legend(fontsize=8)
    fig.suptitle(f"{experiment} ({budget} budget)")
    fig.tight_layout()
    suffix = "" if base == "naf" else f"_base-{base}"
    runs.save_png(fig, out / f"{experiment}_efficiency{suffix}.png")
    runs.atomic_write_text(out / f"{experiment}_efficiency{suffix}.csv", "\n".join(lines) + "\n")
    return out / f"{experiment}_efficiency{suffix}.csv"


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m papers.naf_icml16.efficiency", description=__doc__.split("\n\n")[0])
    ap.add_argument("experiment", choices=("fig_3_4", "table_3_3"))
    ap.add_argument("--budget", default="local", choices=("smoke", "local", "paper"))
    ap.add_argument("--runs-root", default="runs")
    ap.add_argument("--out", default="papers/naf_icml16/results")
    ap.add_argument("--base", default="naf", help="the baseline method (default: naf)")
    ap.add_argument("--fracs", default=f"0.5,{FRAC:g}",
                    help="tau's fractions of the baseline's improvement, comma-separated (default: 0.5,0.9)")
    ap.add_argument("--methods", default=None, help="comma-separated: only these methods (default: all)")
    a = ap.parse_args(argv)
    try:
        fracs = tuple(float(x) for x in a.fracs.split(","))
    except ValueError:
        ap.error(f"--fracs: {a.fracs!r} is not a comma-separated list of numbers in (0, 1]")
    methods = tuple(a.methods.split(",")) if a.methods else None
    try:
        path = report(a.experiment, a.budget, a.runs_root, a.out, a.base, fracs, methods)
    except ValueError as e:
        ap.error(str(e))
    print(Path(path).read_text(), end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
