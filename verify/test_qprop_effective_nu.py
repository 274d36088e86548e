"""papers.qprop_ipg.effective_nu: the measured share of the critic term in Algorithm 3 line 12."""

from __future__ import annotations

import math

import pytest

from common import runs
from papers.qprop_ipg import effective_nu


def _run(root, method, seed, nu, cv, lr, q, sigma, state="done"):
    d = root / "qprop_ipg" / "table_4_2" / "HalfCheetah-v5" / method / f"seed{seed}"
    d.mkdir(parents=True)
    runs.atomic_write_json(d / "config.json", {"task": "HalfCheetah-v5", "method": method, "ipg": {"nu": nu, "cv": cv}})
    runs.write_status(d, state)
    log = runs.MetricsLog(d / "metrics.csv", ["env_steps", "lr_grad_norm", "critic_grad_norm", "grad_cos", "signal_std"],
                          tensorboard=False)
    for i, (a, b) in enumerate(zip(lr, q, strict=True)):
        log.append({"env_steps": 5000 * (i + 1), "lr_grad_norm": a, "critic_grad_norm": b, "grad_cos": 0.1,
                    "signal_std": sigma})


def test_the_share_is_the_critic_norm_over_both_and_the_predictions_follow_sigma(tmp_path):
    _run(tmp_path, "ipg_nu0.2-pi", 0, 0.2, "none", [3.0, 1.0], [1.0, 1.0], 10.0)   # shares 0.25, 0.5
    _run(tmp_path, "ipg_nu0.2-pi", 1, 0.2, "none", [1.0], [3.0], 10.0)             # share 0.75
    _run(tmp_path, "ipg_nu0.2-pi", 2, 0.2, "none", [1.0], [99.0], 10.0, state="running")  # not done: left out
    _run(tmp_path, "ipg_cv_nu0.2-pi", 0, 0.2, "reparam", [1.0], [1.0], 5.0)
    rows = {r["method"]: r for r in effective_nu.table(tmp_path)}
    r = rows["ipg_nu0.2-pi"]
    assert r["seeds"] == 2 and r["iterations_logged"] == 3
    assert r["effective_nu"] == pytest.approx(0.5) and r["effective_nu_q25"] == pytest.approx(0.375)
    assert r["a41_nu_prime"] == pytest.approx(1 - 0.8 / 10) and r["unscaled_b_mix"] == pytest.approx(0.2 / (0.2 + 0.08))
    c = rows["ipg_cv_nu0.2-pi"]
    assert c["effective_nu"] == pytest.approx(0.5) and math.isnan(c["a41_nu_prime"])  # formulas: no-CV rows only
    effective_nu.write(list(rows.values()), tmp_path / "out")
    text = (tmp_path / "out" / "effective_nu.csv").read_text().splitlines()
    assert text[0].split(",") == list(effective_nu.COLUMNS) and len(text) == 3


def test_no_run_is_a_one_line_error(tmp_path, capsys):
    assert effective_nu.main(["--runs-root", str(tmp_path), "--out", str(tmp_path / "o")]) == 2
    assert capsys.readouterr().err.startswith("error: no done IPG-family run")
