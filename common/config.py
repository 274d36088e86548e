"""Hyperparameters as data: frozen dataclasses validated at construction.

A field declared with :func:`hp` carries its allowed range or choices; :func:`validate` (called
from ``__post_init__``) checks every field's type and range and raises :class:`ConfigError`
naming the class, the field, the value and what is allowed. Defaults live only in the
dataclass; presets are ``dataclasses.replace`` calls with cited values. The ``check_*`` functions are
the command-line checks the four entry points share (a flag the run would drop, a negative seed).
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np


class ConfigError(ValueError):
    """A hyperparameter has the wrong type or is outside its allowed range."""


def hp(default: Any, *, lo: float | None = None, hi: float | None = None,
       choices: Sequence[Any] | None = None, lo_open: bool = False) -> Any:
    """A dataclass field with a default and its allowed range ``[lo, hi]`` (``(lo, hi]`` if ``lo_open``)."""
    return dataclasses.field(default=default, metadata={"lo": lo, "hi": hi, "choices": choices, "lo_open": lo_open})


def _type_ok(value: Any, tp: Any) -> bool:
    origin = typing.get_origin(tp)
    if tp is Any:
        return True
    if origin in (typing.Union, types.UnionType):
        return any(_type_ok(value, a) for a in typing.get_args(tp))
    if tp is type(None):
        return value is None
    if origin is typing.Literal:
        return value in typing.get_args(tp)
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, tuple):
            return False
        if len(args) == 2 and args[1] is Ellipsis:
            return all(_type_ok(v, args[0]) for v in value)
        return len(args) == len(value) and all(_type_ok(v, a) for v, a in zip(value, args, strict=True))
    if tp is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if tp is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if isinstance(tp, type):
        return isinstance(value, tp)
    return True


def validate(cfg: Any) -> None:
    """Check every field of dataclass instance ``cfg`` against its type and declared range."""
    cls = type(cfg).__name__
    hints = typing.get_type_hints(type(cfg))
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        tp = hints.get(f.name, Any)
        if not _type_ok(v, tp):
            raise ConfigError(f"{cls}.{f.name} = {v!r} has type {type(v).__name__}; expected {_tpname(tp)}")
        m = f.metadata
        if m.get("choices") is not None and v not in m["choices"]:
            raise ConfigError(f"{cls}.{f.name} = {v!r} is not allowed; choose one of {list(m['choices'])}")
        lo, hi = m.get("lo"), m.get("hi")
        vals = v if isinstance(v, tuple) else (v,)
        for x in vals:
            if not isinstance(x, (int, float)) or isinstance(x, bool):
                continue
            bad = (isinstance(x, float) and not math.isfinite(x)) or \
                  (lo is not None and (x <= lo if m.get("lo_open") else x < lo)) or (hi is not None and x > hi)
            if bad:
                rng = f"{'(' if m.get('lo_open') else '['}{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}]"
                raise ConfigError(f"{cls}.{f.name} = {v!r} is out of range; allowed {rng}")


def _tpname(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def replace(cfg: Any, overrides: Mapping[str, Any]) -> Any:
    """``dataclasses.replace`` with a clear error for unknown field names."""
    names = {f.name for f in dataclasses.fields(cfg)}
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise ConfigError(f"{type(cfg).__name__} has no field(s) {unknown}; known fields: {sorted(names)}")
    return dataclasses.replace(cfg, **overrides)


# ----------------------------------------------------------------------------- command-line checks
# The entry points parse every config group with tyro, whether or not the chosen method reads it;
# these checks turn what the run would silently drop into one-line errors (exit 2).
def given_flags(argv: Sequence[str]) -> list[str]:
    """The ``--`` options of ``argv`` as ``group.field`` names: ``=value`` cut, ``_`` written ``-`` (tyro takes
    both), a boolean's ``no-`` kept (``--tdm.no-vectorized`` -> ``tdm.no-vectorized``); nothing after ``--``."""
    out = []
    for a in argv:
        if a == "--":
            break
        if a.startswith("--") and len(a) > 2:
            out.append(a[2:].partition("=")[0].replace("_", "-"))
    return out


def check_flag_groups(argv: Sequence[str], used_groups: Sequence[str], all_groups: Sequence[str], method: str) -> None:
    """Refuse a ``--<group>.<field>`` flag of ``argv`` whose group (one of ``all_groups``) ``method`` does not read."""
    for name in given_flags(argv):
        group, dot, _ = name.partition(".")
        if dot and group in all_groups and group not in used_groups:
            raise ConfigError(f"--{name} does not apply to method {method!r}; its settings are "
                              + ", ".join(f"--{g}.*" for g in used_groups))


EXPERIMENT_FLAGS = ("budget", "workers", "runs-root")  # what an entry point's --experiment hands to the sweep


def check_experiment_flags(argv: Sequence[str], grids: str, accepted: Sequence[str] = EXPERIMENT_FLAGS) -> None:
    """Refuse, with ``--experiment``, every flag of ``argv`` but ``accepted``: the cells of a grid take their settings
    from the grid (defined in module ``grids``), so any other flag would be dropped."""
    extra = [f"--{n}" for n in dict.fromkeys(given_flags(argv)) if n not in ("experiment", *accepted)]
    if extra:
        raise ConfigError(f"{', '.join(extra)} cannot be combined with --experiment: the cells of a grid take their "
                          f"settings from the grid ({grids}); --experiment accepts "
                          + ", ".join(f"--{a}" for a in accepted))


# A run's PRNG keys are jax.random.PRNGKey(seed) and PRNGKey(seed + 1), which keep 32 bits: a larger seed would
# silently share its network initialization and exploration with a smaller one (or overflow).
MAX_SEED = 2**32 - 2


def seed_error(seed) -> str | None:
    """Why ``seed`` is not a run seed (a whole number from 0 to :data:`MAX_SEED`), or None."""
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or not 0 <= seed <= MAX_SEED:
        return f"seed {seed!r}: a seed must be a whole number from 0 to {MAX_SEED:,} (it seeds 32-bit random keys)"
    return None


def check_seed(seed: int) -> None:
    """A run's seed (its folder ``seed<k>``, the PRNG keys) is a whole number from 0 to :data:`MAX_SEED`."""
    if (why := seed_error(seed)) is not None:
        raise ConfigError(f"--{why}")


def check_replay_capacity(capacity: int, batch_size: int, batch_flag: str) -> None:
    """The replay holds at least one minibatch of the off-policy updates (``batch_flag`` names the batch size)."""
    if capacity < batch_size:
        raise ConfigError(f"--loop.replay-capacity {capacity} is below the minibatch size {batch_size} ({batch_flag}): "
                          "the replay must hold at least one minibatch")
