"""Typed methods: what a chapter's ``METHODS: dict[str, Method]`` holds, and the one way a grid cell, a CLI
run and the Python API turn a method, a task and overrides into the configs that run.

A :class:`Method` is a frozen dataclass of its config objects (per task: the chapter's cited per-task
presets apply) and its run function. Its variants (a sweep point, an ablation) are Methods too,
made by :meth:`Method.variant` with the fields they change, so a grid lists Methods by name and
nothing parses a name. Overrides are grouped by config group (``{"naf": {"lr": 1e-3}}``); a grid
cell's flat keys ``"<group>.<field>"`` are the CLI's flags ``--<group>.<field>`` and are grouped by
:func:`group_overrides`.

    m = METHODS["imr-tvlg"]                  # papers.naf_icml16.experiments
    cfgs = m.resolve("reacher_single", {"mb": {"rollout_length": 5}})   # {"naf": NAFConfig, "mb": ..., "loop": ...}
    row = m.run("reacher_single", 0, cfgs, run_dir, resume=False, record={}, meta=None)
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from common.config import ConfigError, replace

RunFn = Callable[..., dict]
"""``run(task, seed, configs, run_dir, resume, record, meta) -> the last metrics row``: ``configs`` maps each of
the method's groups to its config object (the loop's under ``"loop"``)."""


@dataclass(frozen=True)
class Method:
    """One method of a chapter.

    ``presets(task) -> {group: config object}`` gives the method's configs on ``task`` (its own values
    and the chapter's per-task presets); ``changes`` are the fields this method sets on top of them
    (a variant's); ``run`` is its run function (:data:`RunFn`); ``doc`` one line for listings and --help.
    """

    name: str
    run: RunFn
    presets: Callable[[str], Mapping[str, Any]]
    doc: str = ""
    changes: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    tasks: tuple[str, ...] = ()
    """The tasks the method runs on (empty: any the run function accepts)."""

    def configs(self, task: str) -> dict[str, Any]:
        """The method's config objects on ``task``: its presets with its own :attr:`changes`."""
        if self.tasks and task not in self.tasks:
            raise ConfigError(f"method {self.name!r} runs on {list(self.tasks)}; got task {task!r}")
        return apply(self.presets(task), self.changes, self.name)

    def groups(self, task: str) -> tuple[str, ...]:
        """The config groups the method reads on ``task`` (the CLI's ``--<group>.*`` flags)."""
        return tuple(self.configs(task))

    def resolve(self, task: str, overrides: Mapping[str, Mapping[str, Any]] | None = None) -> dict[str, Any]:
        """:meth:`configs` on ``task`` with grouped ``overrides`` applied (unknown group or field: a clear error)."""
        return apply(self.configs(task), overrides or {}, self.name)

    def variant(self, name: str, doc: str = "", **changes: Mapping[str, Any]) -> Method:
        """This method with more fields changed per group (``variant("naf-bn0", naf={"batch_norm": False})``)."""
        merged = {g: {**self.changes.get(g, {}), **c} for g, c in {**dict(self.changes), **changes}.items()}
        return dataclasses.replace(self, name=name, doc=doc or self.doc, changes=merged)


def apply(configs: Mapping[str, Any], overrides: Mapping[str, Mapping[str, Any]], method: str) -> dict[str, Any]:
    """``configs`` with each group's field overrides applied by :func:`common.config.replace` (validated)."""
    out = dict(configs)
    for group, fields in overrides.items():
        if group not in out:
            raise ConfigError(f"method {method!r} has no config group {group!r} (overrides {sorted(fields)}); "
                              f"its groups: {list(out)}")
        if fields:
            out[group] = replace(out[group], {k: tuple(v) if isinstance(v, list) else v for k, v in fields.items()})
    return out


def group_overrides(flat: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """``{"naf": {"lr": 1e-3}}`` from a grid cell's flat ``{"naf.lr": 1e-3}`` (a key without a group: an error)."""
    out: dict[str, dict[str, Any]] = {}
    for k, v in flat.items():
        group, dot, name = k.partition(".")
        if not dot or not group or not name:
            raise ConfigError(f"override {k!r} must be '<group>.<field>' (e.g. 'loop.total_steps')")
        out.setdefault(group, {})[name] = v
    return out


def lookup(methods: Mapping[str, Method], name: str, chapter: str) -> Method:
    """``methods[name]``, or a ConfigError that lists the known names."""
    if name not in methods:
        raise ConfigError(f"unknown {chapter} method {name!r}; known: {sorted(methods)}")
    return methods[name]


def run_cell(methods: Mapping[str, Method], cell, budget: str, run_dir: Path, resume: bool) -> dict:
    """A sweep cell (``common.sweep.Cell``) of a chapter whose ``METHODS`` is ``methods``: the cell's method on its
    task with its overrides, recorded with the experiment and budget."""
    m = lookup(methods, cell.method, cell.paper)
    return m.run(cell.task, cell.seed, m.resolve(cell.task, group_overrides(cell.overrides_dict)), run_dir, resume,
                 {"paper": cell.paper, "experiment": cell.experiment, "budget": budget},
                 {"command": f"python -m common.sweep {cell.experiment} --budget {budget}"})


def fields_of(cfg: Any) -> dict[str, Any]:
    """A config dataclass's fields as a dict (the values, not copies)."""
    return {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)}
