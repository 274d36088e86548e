"""The effective nu of IPG runs, measured from the two terms of Algorithm 3 line 12.

Line 12's gradient is ``g = g_lr + g_q``: the likelihood-ratio term (weight 1 - nu, on the
standardized learning signal, A.4.1) and the critic term (weight b = nu without a control variate, 1
with the reparameterized one). The loop logs, every iteration at theta_old, the Euclidean norms of
both (``lr_grad_norm``, ``critic_grad_norm``) and their cosine (``grad_cos``); a metrics row holds
their means over the iterations since the previous row. The **measured effective nu** is the critic
term's share of the two norms, ``|g_q| / (|g_lr| + |g_q|)``: nu itself if both terms had the same norm
per unit weight. (TRPO steps along F^-1 g, not g, and only its direction matters: the share says
which term the step mostly follows, not the step's exact mix.)

Beside it, for the rows without a control variate, two predictions from the signal's standard
deviation sigma before standardization (``signal_std``): A.4.1's ``nu' = 1 - (1 - nu) / sigma`` and
``nu / (nu + (1 - nu) / sigma)``, the mix with b = nu left unscaled while the signal is divided by sigma.

    python -m papers.qprop_ipg.effective_nu --runs-root runs --out papers/qprop_ipg/results
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from common import runs

COLUMNS = ("task", "method", "nu", "cv", "seeds", "iterations_logged", "lr_grad_norm", "critic_grad_norm",
           "effective_nu", "effective_nu_q25", "effective_nu_q75", "grad_cos", "signal_std",
           "a41_nu_prime", "unscaled_b_mix")


def run_rows(root: Path, experiment: str = "table_4_2") -> dict[tuple[str, str], list[dict]]:
    """``(task, method) -> [per-seed {metric: array over rows}]`` of the done IPG-family runs under ``root``."""
    out: dict[tuple[str, str], list[dict]] = {}
    for cfg_path in sorted((root / "qprop_ipg" / experiment).glob("*/*/seed*/config.json")):
        d = cfg_path.parent
        status = runs.read_status(d)
        if not status or status["state"] != "done":
            continue
        cfg = runs.read_run_json(cfg_path)
        if "ipg" not in cfg:  # a DDPG cell
            continue
        m = runs.read_metrics(d / "metrics.csv")
        if "critic_grad_norm" not in m:  # a run from before the per-term norms were logged
            continue
        out.setdefault((cfg["task"], cfg["method"]), []).append({**m, "_nu": cfg["ipg"]["nu"], "_cv": cfg["ipg"]["cv"]})
    return out


def summarize(per_seed: list[dict]) -> dict:
    """One table row from a cell's seeds: medians over every logged row of every seed."""
    nu, cv = per_seed[0]["_nu"], per_seed[0]["_cv"]
    cat = {k: np.concatenate([s[k] for s in per_seed]) for k in ("lr_grad_norm", "critic_grad_norm", "grad_cos",
                                                                   "signal_std")}
    lr, q = cat["lr_grad_norm"], cat["critic_grad_norm"]
    ok = np.isfinite(lr) & np.isfinite(q) & (lr + q > 0)
    share = q[ok] / (lr[ok] + q[ok])
    sigma = float(np.nanmedian(cat["signal_std"]))
    no_cv = cv == "none" and 0 < nu < 1
    return {"nu": nu, "cv": cv, "seeds": len(per_seed), "iterations_logged": int(ok.sum()),
            "lr_grad_norm": float(np.median(lr[ok])), "critic_grad_norm": float(np.median(q[ok])),
            "effective_nu": float(np.median(share)), "effective_nu_q25": float(np.quantile(share, 0.25)),
            "effective_nu_q75": float(np.quantile(share, 0.75)), "grad_cos": float(np.nanmedian(cat["grad_cos"])),
            "signal_std": sigma,
            "a41_nu_prime": (1 - (1 - nu) / sigma) if no_cv else math.nan,
            "unscaled_b_mix": (nu / (nu + (1 - nu) / sigma)) if no_cv else math.nan}


def table(root: Path, experiment: str = "table_4_2") -> list[dict]:
    return [{"task": t, "method": m, **summarize(s)} for (t, m), s in sorted(run_rows(root, experiment).items())]


def write(rows: list[dict], out: Path, stem: str = "effective_nu") -> None:
    out.mkdir(parents=True, exist_ok=True)
    lines = [",".join(COLUMNS)]
    for r in rows:
        lines.append(",".join("" if isinstance(r[c], float) and math.isnan(r[c]) else str(r[c]) for c in COLUMNS))
    runs.atomic_write_text(out / f"{stem}.csv", "\n".join(lines) + "\n")
    f = lambda x: "-" if isinstance(x, float) and math.isnan(x) else f"{x:.3g}"  # noqa: E731
    md = ["| task | method | nu | CV | seeds | rows | median \\|g_lr\\| | median \\|g_q\\| | effective nu "
          "(median [q25, q75]) | median cos | median sigma | A.4.1 nu' | nu / (nu + (1 - nu) / sigma) |",
          "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        md.append(f"| {r['task']} | {r['method']} | {r['nu']} | {r['cv']} | {r['seeds']} | {r['iterations_logged']} | "
                  f"{f(r['lr_grad_norm'])} | {f(r['critic_grad_norm'])} | {f(r['effective_nu'])} "
                  f"[{f(r['effective_nu_q25'])}, {f(r['effective_nu_q75'])}] | {f(r['grad_cos'])} | "
                  f"{f(r['signal_std'])} | {f(r['a41_nu_prime'])} | {f(r['unscaled_b_mix'])} |")
    runs.atomic_write_text(out / f"{stem}.md", "\n".join(md) + "\n")


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m papers.qprop_ipg.effective_nu", description=__doc__.split("\n\n")[0])
    p.add_argument("--runs-root", default="runs", help="root of the run folders (default: runs)")
    p.add_argument("--experiment", default="table_4_2", help="the grid whose runs to read (default: table_4_2)")
    p.add_argument("--out", default="papers/qprop_ipg/results", help="folder of effective_nu.csv / .md")
    a = p.parse_args(argv)
    rows = table(Path(a.runs_root), a.experiment)
    if not rows:
        print(f"error: no done IPG-family run with per-term gradient norms under {a.runs_root}/qprop_ipg/{a.experiment}",
              file=sys.stderr)
        return 2
    write(rows, Path(a.out))
    print(f"wrote {a.out}/effective_nu.csv and .md ({len(rows)} cells)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
