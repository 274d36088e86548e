"""The reduced 3.3.1 screening grid, the best-point choice and the table_3_2_best grid it makes."""

from __future__ import annotations

import csv
import json

import pytest

from common.config import ConfigError
from papers.naf_icml16 import best_points, experiments

FIELDS = ("experiment", "budget", "task", "method", "quantity", "n_seeds", "seeds", "value", "std", "ci_low",
          "ci_high", "paper")


def _csv(path, cells):
    """A screen_3_2 report CSV: cells = {(task, method): (best_return, episodes_to_within)}."""
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, FIELDS)
        w.writeheader()
        for (task, method), (best, eps) in cells.items():
            for q, v in (("best_return", best), ("episodes_to_within", eps)):
                w.writerow({"experiment": "screen_3_2", "budget": "local", "task": task, "method": method,
                            "quantity": q, "n_seeds": 2, "seeds": "0 1", "value": v, "std": 0.1, "ci_low": "",
                            "ci_high": "", "paper": ""})
    return path


def test_screening_grid_is_the_reduced_sweep():
    e = experiments.EXPERIMENTS["screen_3_2"]
    local = e.cells("local")
    assert len(experiments.SCREEN_POINTS) == 8 and len(local) == 5 * 16 * 2
    assert {c.method for c in local} == set(experiments.SCREEN_METHODS) <= set(experiments.ALGORITHM_1)
    # half the local episodes: cartpole 100 x 100 steps, reacher 150 x 100, cheetah 150 x 200
    steps = {c.task: c.overrides_dict["loop.total_steps"] for c in local}
    assert steps == {"cartpole": 10_000, "peg": 10_000, "reacher": 15_000, "cheetah": 30_000, "walker2d": 30_000}
    naf = experiments.ALGORITHM_1["naf-bn1-lr0.0001-noise0.1"].configs("reacher")["naf"]
    assert (naf.batch_norm, naf.lr, naf.noise_sigma) == (True, 1e-4, 0.1)


def test_choice_is_the_highest_best_return_then_fewest_episodes(tmp_path):
    cells = {("peg", "naf-bn0-lr0.001-noise0.3"): (-1.0, 100), ("peg", "naf-bn1-lr0.0001-noise0.1"): (-0.5, 90),
             ("peg", "naf-bn1-lr0.001-noise0.1"): (-0.5, 60),  # ties the best on reward, fewer episodes: chosen
             ("peg", "ddpg-bn0-lr0.001-noise0.3"): (-0.9, 50), ("peg", "ddpg-bn1-lr0.001-noise0.1"): (-2.0, 10),
             ("reacher", "naf-bn0-lr0.0001-noise0.3"): (-0.4, 200), ("reacher", "ddpg-bn0-lr0.0001-noise0.1"): ("nan", "nan")}
    doc = best_points.best_points(_csv(tmp_path / "s.csv", cells))
    assert doc["best"] == {"peg": {"ddpg": "ddpg-bn0-lr0.001-noise0.3", "naf": "naf-bn1-lr0.001-noise0.1"},
                           "reacher": {"naf": "naf-bn0-lr0.0001-noise0.3"}}  # a cell without a score is not chosen
    assert len(doc["scores"]) == len(cells)
    out = tmp_path / "best.json"
    assert best_points.main([str(tmp_path / "s.csv"), "--out", str(out)]) == 0
    assert json.loads(out.read_text())["best"] == doc["best"]


def test_bad_screening_input_is_refused(tmp_path, capsys):
    for bad in ("naf", "naf-bneval", "naf-bn1-lr0.01-noise0.2"):  # a name that merely looks like a point is refused too
        with pytest.raises(best_points.BestPointsError, match="not a 3.3.1 sweep point"):
            best_points.best_points(_csv(tmp_path / "a.csv", {("peg", bad): (-1.0, 10)}))
    assert best_points.main([str(tmp_path / "missing.csv"), "--out", str(tmp_path / "x.json")]) == 2
    assert "missing.csv" in capsys.readouterr().err and not (tmp_path / "x.json").exists()


def test_table_3_2_best_runs_each_domains_chosen_points_only():
    best = {"peg": {"naf": "naf-bn1-lr0.001-noise0.1", "ddpg": "ddpg-bn0-lr0.001-noise0.3"},
            "reacher": {"naf": "naf-bn0-lr0.001-noise0.3", "ddpg": "ddpg-bn0-lr0.001-noise0.3"}}
    grids = experiments.table_3_2_best_grids(best)
    e = experiments._experiment("t", grids, "Table 3.2", "test")
    local = e.cells("local")
    assert {(c.task, c.method) for c in local} == {(t, m) for t, pts in best.items() for m in pts.values()}
    assert {c.seed for c in local} == set(experiments.LOCAL_SEEDS) and len(local) == 4 * 5
    assert {c.task: c.overrides_dict["loop.total_steps"] for c in local} == {"peg": 20_000, "reacher": 30_000}
    numbers = experiments.table_3_2_best_numbers(best)
    assert numbers[("peg", "naf-bn1-lr0.001-noise0.1")] == experiments.TABLE_3_2_NUMBERS[("peg", "naf")]
    assert numbers[("reacher", "ddpg-bn0-lr0.001-noise0.3")] == experiments.TABLE_3_2_NUMBERS[("reacher", "ddpg")]
    with pytest.raises(ConfigError, match="not methods of ALGORITHM_1"):
        experiments.table_3_2_best_grids({"peg": {"naf": "naf-bn2"}})


def test_a_damaged_best_points_file_is_a_clear_error(tmp_path, monkeypatch):
    bad = tmp_path / "screen_3_2_best.json"
    bad.write_text("{not json")
    monkeypatch.setattr(experiments, "BEST_POINTS_FILE", bad)
    with pytest.raises(ConfigError, match="not a best_points file .* rewrite it"):
        experiments._table_3_2_best()
    monkeypatch.setattr(experiments, "BEST_POINTS_FILE", tmp_path / "absent.json")
    assert experiments._table_3_2_best() == ()  # before the screening: no table_3_2_best
    good = tmp_path / "good.json"
    good.write_text(json.dumps({"best": {"peg": {"naf": "naf-bn1-lr0.001-noise0.1", "ddpg": "ddpg-bn0-lr0.001-noise0.3"}}}))
    monkeypatch.setattr(experiments, "BEST_POINTS_FILE", good)
    (e,) = experiments._table_3_2_best()
    assert e.name == "table_3_2_best" and len(e.cells("local")) == 10
