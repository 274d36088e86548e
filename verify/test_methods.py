"""Typed methods (common.methods): variants, overrides, the grids' method tables."""

from __future__ import annotations

import dataclasses

import pytest

from common import methods, sweep
from common.config import ConfigError
from common.methods import Method


@dataclasses.dataclass(frozen=True)
class A:
    lr: float = 1e-3
    hidden: tuple = (8, 8)


@dataclasses.dataclass(frozen=True)
class L:
    total_steps: int = 100


def _presets(task: str) -> dict:
    return {"agent": A(lr=2e-3 if task == "hard" else 1e-3), "loop": L()}


BASE = Method("base", lambda *a, **k: {"ran": a[:2]}, _presets, "a test method")


def test_variants_stack_their_changes_per_group_and_overrides_come_last():
    v = BASE.variant("v", agent={"hidden": (4,)}).variant("w", loop={"total_steps": 5}, agent={"lr": 0.5})
    assert v.changes == {"agent": {"hidden": (4,), "lr": 0.5}, "loop": {"total_steps": 5}}
    assert v.configs("easy") == {"agent": A(lr=0.5, hidden=(4,)), "loop": L(5)}
    assert BASE.configs("hard")["agent"].lr == 2e-3  # the per-task preset; the base is unchanged by its variants
    got = v.resolve("hard", {"agent": {"lr": 0.1, "hidden": [3, 3]}})  # a list (from JSON / a grid) becomes a tuple
    assert got["agent"] == A(lr=0.1, hidden=(3, 3)) and got["loop"] == L(5)


def test_bad_overrides_name_what_is_allowed():
    with pytest.raises(ConfigError, match=r"method 'base' has no config group 'naf'.*its groups: \['agent', 'loop'\]"):
        BASE.resolve("easy", {"naf": {"lr": 1.0}})
    with pytest.raises(ConfigError, match=r"A has no field\(s\) \['lrr'\]"):
        BASE.resolve("easy", {"agent": {"lrr": 1.0}})
    with pytest.raises(ConfigError, match="must be '<group>.<field>'"):
        methods.group_overrides({"lr": 1.0})
    assert methods.group_overrides({"agent.lr": 1.0, "loop.total_steps": 3}) == {"agent": {"lr": 1.0},
                                                                                 "loop": {"total_steps": 3}}
    with pytest.raises(ConfigError, match=r"unknown test method 'x'; known: \['base'\]"):
        methods.lookup({"base": BASE}, "x", "test")
    only = dataclasses.replace(BASE, tasks=("easy",))
    with pytest.raises(ConfigError, match=r"method 'base' runs on \['easy'\]; got task 'hard'"):
        only.configs("hard")


def test_an_experiment_refuses_a_grid_method_its_table_lacks():
    grid = sweep.Grid(("easy",), ("base", "typo"), (0,))
    with pytest.raises(sweep.SweepError, match=r"the local grid's methods \['typo'\] are not in its method table"):
        sweep.Experiment("e", "common", "verify.test_methods:run", {"local": grid},
                         sweep.Metric("max_average_return"), methods={"base": BASE})


def test_run_cell_resolves_the_cells_overrides_and_records_the_experiment():
    seen = {}

    def run(task, seed, configs, run_dir, resume, record, meta):
        seen.update(task=task, seed=seed, configs=configs, record=record)
        return {}

    m = dataclasses.replace(BASE, run=run).variant("v", agent={"hidden": (2,)})
    cell = sweep.Cell("common", "e", "hard", "v", 3, {"loop.total_steps": 7, "agent.lr": 0.25})
    methods.run_cell({"v": m}, cell, "local", None, False)
    assert seen == {"task": "hard", "seed": 3, "configs": {"agent": A(0.25, (2,)), "loop": L(7)},
                    "record": {"paper": "common", "experiment": "e", "budget": "local"}}


@pytest.mark.parametrize("paper", ["naf_icml16", "qprop_ipg", "tdm_iclr18"])
def test_every_grid_cell_of_a_chapter_resolves_to_configs(paper):
    """Every cell of every budget names a Method of its experiment's table, and its overrides apply to that
    method's config groups (a typo in a grid's override fails here, not hours into a sweep)."""
    exps = [e for e in sweep.discover_experiments().values() if e.paper == paper]
    assert exps and all(e.methods for e in exps)
    n = 0
    for e in exps:
        for budget in e.grids:
            for c in e.cells(budget):
                configs = e.methods[c.method].resolve(c.task, methods.group_overrides(c.overrides_dict))
                assert "loop" in configs or "async" in configs
                n += 1
    assert n > 200
