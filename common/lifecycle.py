"""One run's lifecycle, the bookkeeping every training loop shares.

    life = Lifecycle.open(run_dir, record, columns, resume=..., total=..., progress_every_s=..., name=...)
    if life.finished is not None: return life.finished         # a done run: its last metrics row
    ckpt = life.restore()                                       # None, or the latest checkpoint (metrics.csv
    ...  rebuild the loop's state from ckpt.tree / ckpt.sub     #   brought back to it, the resume line printed)
    life.start_clock(wall_time_so_far)
    while ...:                                                  # the loop's own step logic
        life.append(row)                                        # a metrics row
        life.save(step, arrays, info)                           # a checkpoint (non-finite state refused)
        life.progress(step)                                     # a progress line with ETA, every progress_every_s
        life.diverged(msg)                                      # NaN: status "diverged", DivergedError
    return life.finish()                                        # status "done", wall time in meta.json

The loops (``common.loop.run``, chapter 3's Algorithm 2 and asynchronous NAF, chapter 4's batch loop)
keep only their step logic. The run folder's layout (config.json, meta.json, status.json,
metrics.csv, checkpoints/) and its one-writer lock are :mod:`common.runs`'; a checkpoint's arrays are
keyed by tree paths (``agent/critic/0/w``), written by :func:`runs.flatten_tree` with a prefix and read
back by :meth:`Checkpoint.tree` against a template.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from common import runs
from common.text import hms


class DivergedError(RuntimeError):
    """Training produced non-finite values; the run stopped and its last good checkpoint was kept."""


class RunExistsError(runs.RunError):
    """A run folder already holds a run and ``resume`` was not asked for (or its config differs)."""


class NoRunToResumeError(RunExistsError):
    """``resume`` was asked for a folder that holds no run (a mistyped runs root would start one from scratch)."""


def all_finite(tree: Any) -> bool:
    """Whether every floating-point leaf of ``tree`` is finite (a host-side check, before a checkpoint)."""
    return all(bool(np.all(np.isfinite(x))) for x in jax.tree_util.tree_leaves(jax.device_get(tree))
               if np.issubdtype(np.asarray(x).dtype, np.floating))


def say(name: str, msg: str) -> None:
    """A progress line on stderr, prefixed by the run's name."""
    print(f"[{name}] {msg}" if name else msg, file=sys.stderr, flush=True)


def check_resume(run_dir: str | Path, resume: bool) -> None:
    """``resume`` asks to continue a run: ``run_dir`` must hold one (config.json); else :class:`NoRunToResumeError`."""
    if resume and not (Path(run_dir) / "config.json").exists():
        raise NoRunToResumeError(f"{run_dir} holds no run to resume (no config.json there): check --runs-root, or "
                                 "leave out --resume to start one")


def open_run(run_dir: Path, record: dict, resume: bool, meta: dict | None) -> dict | None:
    """Start or continue the run in ``run_dir``: the last metrics row if it is already done, else
    ``None`` after writing config.json (``record``; a resumed run must have the same one), meta.json
    (versions, git state, machine and ``meta``) and the "running" status.

    Every refusal comes before anything is written, so a refused run leaves its folder byte for byte as
    it was: no resume asked for, a config that differs, a damaged status.json or meta.json, and a newest
    checkpoint that does not verify (it is loaded here, and again by :meth:`Lifecycle.restore`), a done run's
    final one included."""
    run_dir = Path(run_dir)
    record = runs.read_json_text(runs.json_text(record))
    status = runs.read_status(run_dir)
    check_resume(run_dir, resume)
    if (run_dir / "config.json").exists():
        if not resume:
            raise RunExistsError(f"{run_dir} already holds a run; pass --resume to continue it or choose another folder")
        old = runs.read_run_json(run_dir / "config.json")
        if old != record:
            diff = sorted(k for k in set(old) | set(record) if old.get(k) != record.get(k))
            raise RunExistsError(f"{run_dir} holds a run with a different config (differs in {diff}); "
                                 "use another folder or the same settings")
        if status and status["state"] == "done":
            # a done run is not trained again, but its final checkpoint is what `evaluate` and `load_policy` load:
            # it is verified here too, so that a corrupt one is reported now (CheckpointError naming the file)
            runs.latest_checkpoint(run_dir / "checkpoints")
            log = runs.MetricsLog(run_dir / "metrics.csv", [])
            log.load()
            return log.rows[-1] if log.rows else {}
        if (run_dir / "meta.json").exists():
            runs.read_run_json(run_dir / "meta.json")  # damaged: refused here, not after config.json is rewritten
        runs.latest_checkpoint(run_dir / "checkpoints")  # a corrupt one: CheckpointError, the folder untouched
    runs.atomic_write_json(run_dir / "config.json", record)
    runs.write_meta(run_dir, task=record.get("task"), method=record.get("method"), budget=record.get("budget"),
                    **(meta or {}))
    runs.write_status(run_dir, "running")
    return None


@dataclass(frozen=True)
class Checkpoint:
    """A verified checkpoint: flat ``arrays`` keyed by tree paths and its JSON ``info``."""

    arrays: Mapping[str, np.ndarray]
    info: Mapping[str, Any]

    @property
    def host(self) -> dict:
        """The loop's host-side counters (``info["host"]``)."""
        return dict(self.info["host"])

    def sub(self, prefix: str) -> dict[str, np.ndarray]:
        """The arrays under ``prefix`` (e.g. ``"replay/"``), with the prefix stripped."""
        return {k[len(prefix):]: v for k, v in self.arrays.items() if k.startswith(prefix)}

    def tree(self, prefix: str, template: Any) -> Any:
        """The pytree saved under ``prefix`` (``"agent/"``), shaped and typed like ``template``, as device arrays."""
        return jax.tree_util.tree_map(jnp.asarray, runs.unflatten_like(jax.device_get(template), self.arrays, prefix))

    def array(self, key: str) -> jax.Array:
        return jnp.asarray(self.arrays[key])


@dataclass
class Lifecycle:
    """The bookkeeping of one run in ``run_dir`` (see the module docstring); build it with :meth:`open`.

    ``step_column`` names the loop's x axis in ``metrics.csv`` and in checkpoints' ``info["host"]``
    (``env_steps``, or ``updates`` for asynchronous NAF, whose budget is counted in updates); ``total``
    is the run's budget in that unit, for the progress lines' percentage and ETA."""

    run_dir: Path
    log: runs.MetricsLog | None
    finished: dict | None
    total: int
    progress_every_s: float  # the loop config's (every loop's config has the field; 0: no progress lines)
    name: str = ""
    step_column: str = "env_steps"
    _t0: float = field(default=0.0, repr=False)
    _last_print: tuple[float, int] = field(default=(0.0, 0), repr=False)

    @classmethod
    def open(cls, run_dir: str | Path, record: dict, columns: Sequence[str], *, resume: bool, total: int,
             progress_every_s: float, meta: dict | None = None, name: str = "",
             step_column: str = "env_steps") -> Lifecycle:
        """Open or resume ``run_dir`` (:func:`open_run`: the config check); ``finished`` is the last metrics
        row of a run that is already done, and then nothing else may be called."""
        run_dir = Path(run_dir)
        finished = open_run(run_dir, record, resume, meta)
        log = None if finished is not None else runs.MetricsLog(run_dir / "metrics.csv", columns)
        return cls(run_dir, log, finished, total, progress_every_s, name, step_column)

    @property
    def ckpt_dir(self) -> Path:
        return self.run_dir / "checkpoints"

    @property
    def rows(self) -> list[dict]:
        return self.log.rows

    def has_checkpoint(self) -> bool:
        return bool(runs.list_checkpoints(self.ckpt_dir))

    def restore(self) -> Checkpoint | None:
        """The latest checkpoint (verified; a corrupt one raises and is left as it is), with metrics.csv
        brought back to its step (:meth:`runs.MetricsLog.resume`) and the resume line printed; ``None``
        when the run has none."""
        loaded = runs.latest_checkpoint(self.ckpt_dir)
        if loaded is None:
            return None
        ckpt = Checkpoint(*loaded)
        step = ckpt.info["host"][self.step_column]
        repaired = self.log.resume(ckpt.info.get("metrics_rows"), step, step_column=self.step_column)
        if repaired:
            self.say(repaired)
        self.say(f"resumed at {self._unit1()} {step} "
                 f"from {runs.list_checkpoints(self.ckpt_dir)[-1].name}")
        return ckpt

    def start_clock(self, wall_time: float = 0.0, step: int = 0) -> None:
        """Start the run's clock at ``wall_time`` seconds already spent (a resumed run's) and ``step``."""
        self._t0 = time.perf_counter() - wall_time
        self._last_print = (time.perf_counter(), step)

    def elapsed(self) -> float:
        """Wall seconds of the run so far, its earlier sessions included."""
        return time.perf_counter() - self._t0

    def append(self, row: Mapping[str, Any]) -> None:
        """Append one metrics row (metrics.csv, rewritten atomically, and its sinks)."""
        self.log.append(row)

    def save(self, step: int, arrays: Mapping[str, np.ndarray], host: Mapping[str, Any],
             info: Mapping[str, Any] | None = None, finite: Any = None) -> None:
        """Checkpoint ``step``: ``arrays`` (flat, keyed by tree paths), ``host`` (the loop's counters, with
        the wall time so far) and ``info``, with the metrics rows so far. A non-finite ``finite`` (the
        learner's state) is never saved: the run is marked diverged and the last good checkpoint stays."""
        if finite is not None and not all_finite(finite):
            self.diverged(f"non-finite agent state at {self._unit1()} {step}; no checkpoint "
                          f"written, the last good checkpoint in {self.ckpt_dir} is kept")
        runs.save_checkpoint(self.ckpt_dir, step, arrays, {"host": {**host, "wall_time": self.elapsed()}, **(info or {})},
                             metrics=self.log, step_path=("host", self.step_column))

    def saved_at(self, step: int) -> bool:
        """Whether the newest checkpoint is at ``step`` (so the final save can be skipped)."""
        mans = runs.list_checkpoints(self.ckpt_dir)
        return bool(mans) and runs.read_json(mans[-1])["step"] == step

    def say(self, msg: str) -> None:
        say(self.name, msg)

    def _unit1(self) -> str:  # "env step", "update"
        return self.step_column.replace("_", " ").removesuffix("s")

    def progress(self, step: int, extra: str = "", force: bool = False) -> None:
        """Every ``progress_every_s`` seconds (or when ``force``; never when progress lines are off): ``env steps
        step/total (pct%), rate env steps/s, ETA h:mm:ss`` (in the loop's unit) and ``extra``; the rate is that
        since the previous line."""
        if not self.progress_every_s:
            return
        now = time.perf_counter()
        t_last, s_last = self._last_print
        if not force and now - t_last <= self.progress_every_s:
            return
        unit = self.step_column.replace("_", " ")
        rate = (step - s_last) / max(now - t_last, 1e-9)
        self.say(f"{unit} {step}/{self.total} ({100 * step / self.total:.0f}%), {rate:.0f} {unit}/s, "
                 f"ETA {hms((self.total - step) / max(rate, 1e-9))}{extra}")
        self._last_print = (now, step)

    def set_status(self, state: str, msg: str) -> None:
        """Record ``state`` with ``msg`` in status.json (for "failed", the caller raises; "running" with a message
        reports a fault the run survives)."""
        runs.write_status(self.run_dir, state, msg)

    def diverged(self, msg: str) -> None:
        """Mark the run diverged with ``msg`` and raise :class:`DivergedError` (the last good checkpoint stays)."""
        runs.write_status(self.run_dir, "diverged", msg)
        raise DivergedError(msg)

    def finish(self, message: str = "", **meta: Any) -> dict:
        """Mark the run done (``message`` in status.json, ``meta`` and the wall time in meta.json); returns
        the last metrics row."""
        runs.write_status(self.run_dir, "done", message)
        runs.finish_meta(self.run_dir, wall_time_s=self.elapsed(), **meta)
        return self.log.rows[-1] if self.log.rows else {}
