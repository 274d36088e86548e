"""Run records: folders, metadata, metric logs, checkpoints, resume (everything a run did is on disk).

A run folder is ``runs/<paper>/<experiment>/<task>/<method>/seed<k>/`` and holds

- ``config.json``   every resolved hyperparameter of the run,
- ``meta.json``     package versions, git commit and dirty flag, machine, start/end times,
- ``metrics.csv``   one row per evaluation (env steps, episodes, wall time, returns, losses),
- ``tb/``           the same rows as TensorBoard scalars (``events.out.tfevents.*``, one file per session
                    of the run; :mod:`common.sinks`), unless ``THESIS_REPRO_TENSORBOARD=0``,
- ``status.json``   ``running`` / ``done`` / ``failed`` / ``diverged`` with a message,
- ``checkpoints/``  ``ckpt_<step>.npz`` (arrays only, loaded with ``allow_pickle=False``)
                    beside ``ckpt_<step>.json`` (manifest: keys, shapes, scalars, the metrics rows
                    logged so far, and one sha256 over the arrays and all of that),
- ``.lock``         the one-writer lock (an OS file lock held for the run's life; the holder's pid,
                    host and start time inside while it runs).

One process writes a run folder at a time: :func:`hold` takes an exclusive ``flock`` on ``.lock``
before anything else is written, and a second process (a rerun, a ``--resume``, a sweep worker)
that finds it held stops with :class:`RunLockedError` naming the holder. The OS releases the lock
when its holder dies, so a lock left by a killed run is taken over (and said so) by the next one.

Every file is written atomically (temp file in the same folder, fsync, ``os.replace``): a
killed run leaves either the old or the new file, never half of one (TensorBoard's event files,
which its readers follow as they grow, are instead appended one flushed row at a time). A checkpoint whose
checksum or manifest does not match is reported with :class:`CheckpointError` and left
untouched on disk; it is never overwritten.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import datetime as _dt
import fcntl
import functools
import hashlib
import inspect
import io
import json
import os
import platform
import socket
import subprocess
import sys
import tempfile
import weakref
from collections.abc import Iterable, Mapping, Sequence
from importlib import metadata as _md
from pathlib import Path
from typing import Any

import numpy as np

from common import sinks
from common.config import ConfigError, seed_error

STATES = ("running", "done", "failed", "diverged")
PACKAGES = ("jax", "jaxlib", "optax", "numpy", "scipy", "mujoco", "dm-control", "gymnasium", "tyro")


class RunError(RuntimeError):
    """A run folder cannot be used as asked (held by another process, a damaged file, a refused resume).

    Every such error carries a one-line message for the user; the command-line entry points print
    it and exit with status 2 instead of showing a traceback.
    """


class CheckpointError(RunError):
    """A checkpoint is missing, truncated or does not match its manifest."""


class RunLockedError(RunError):
    """Another live process holds the run folder's lock."""


class RunFileError(RunError):
    """A run file (config.json, status.json, meta.json, metrics.csv) is unreadable or damaged."""


def _process_umask() -> int:
    old = os.umask(0o022)
    os.umask(old)
    return old


_UMASK = _process_umask()  # read once: os.umask can only be read by setting it


# ----------------------------------------------------------------------------- atomic files
def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (temp file + fsync + rename).

    An OSError names ``path`` (its ``filename``), so that a full disk (ENOSPC, which ``write`` and ``fsync``
    raise without a file name) or any other write error is reported with the file it could not write."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = None
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        os.fchmod(fd, 0o666 & ~_UMASK)  # mkstemp makes 0600; a run file gets the process umask like open() would
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as e:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
        if isinstance(e, OSError) and e.errno is not None and _names_tmp_or(e.filename, tmp, path):
            raise OSError(e.errno, e.strerror or os.strerror(e.errno), str(path)) from e  # (the subclass follows errno)
        raise


def _names_tmp_or(filename: Any, tmp: str | None, path: Path) -> bool:
    """Whether an OSError's ``filename`` is none, ``path`` or one of its temp files (what a reader should see as ``path``)."""
    if filename is None or str(filename) in (tmp, str(path)):
        return True
    name = Path(str(filename))
    return name.parent == path.parent and name.name.startswith(f".{path.name}.") and name.name.endswith(".tmp")


def save_png(fig, path: str | os.PathLike, dpi: int = 100) -> None:
    """Save a matplotlib figure as a PNG atomically (a reader never sees a half-written plot)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    atomic_write_bytes(path, buf.getvalue())


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | os.PathLike, obj: Any) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True, default=_json_default) + "\n")


def read_json(path: str | os.PathLike) -> Any:
    with open(path, encoding="utf-8") as f:
        return json.load(f)


def read_run_json(path: str | os.PathLike) -> Any:
    """:func:`read_json` for a run's own files: a damaged one raises :class:`RunFileError` naming it."""
    try:
        return read_json(path)
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise RunFileError(f"{path} is damaged ({e}); it was left as it is: repair or move it aside, "
                           "or start the run in a new folder") from e


def _json_default(x: Any) -> Any:
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return dataclasses.asdict(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.floating,)):
        return float(x)
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, Path):
        return str(x)
    if isinstance(x, tuple):
        return list(x)
    raise TypeError(f"not JSON serializable: {type(x).__name__}")


def _now() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


# ----------------------------------------------------------------------------- layout, status, meta
def run_dir(root: str | os.PathLike, paper: str, experiment: str, task: str, method: str, seed: int) -> Path:
    """``<root>/<paper>/<experiment>/<task>/<method>/seed<k>``; ``seed`` must be a run seed (``config.seed_error``)."""
    if (why := seed_error(seed)) is not None:
        raise ConfigError(why)
    return Path(root) / paper / experiment / task / method / f"seed{int(seed)}"


def write_status(run_dir: str | os.PathLike, state: str, message: str = "") -> None:
    """Write ``status.json``; ``running`` and ``done`` remove a stale ``error.txt`` of an earlier attempt."""
    if state not in STATES:
        raise ValueError(f"status state {state!r} is not one of {STATES}")
    atomic_write_json(Path(run_dir) / "status.json", {"state": state, "message": message, "updated": _now()})
    if state in ("running", "done"):
        (Path(run_dir) / "error.txt").unlink(missing_ok=True)


def read_status(run_dir: str | os.PathLike) -> dict | None:
    """``status.json`` as a dict, ``None`` if absent; a damaged one raises :class:`RunFileError`."""
    p = Path(run_dir) / "status.json"
    return read_run_json(p) if p.exists() else None


def git_info(cwd: str | os.PathLike | None = None) -> dict:
    """Commit hash and dirty flag of the repository holding this file (``None`` outside git)."""
    cwd = Path(cwd) if cwd else Path(__file__).resolve().parent
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=cwd, capture_output=True, text=True,
                                timeout=10, check=True).stdout.strip()
        dirty = bool(subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=cwd,
                                    capture_output=True, text=True, timeout=10, check=True).stdout.strip())
        return {"commit": commit, "dirty": dirty}
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}


def package_versions(names: Iterable[str] = PACKAGES) -> dict:
    out = {"python": platform.python_version()}
    for n in names:
        try:
            out[n] = _md.version(n)
        except _md.PackageNotFoundError:
            out[n] = None
    return out


def machine_info() -> dict:
    return {"host": socket.gethostname(), "platform": platform.platform(), "processor": platform.machine(),
            "cpus": os.cpu_count(), "xla_flags": os.environ.get("XLA_FLAGS", "")}


def write_meta(run_dir: str | os.PathLike, **extra: Any) -> dict:
    """Write ``meta.json`` (versions, git, machine, start time, ``extra``); keeps an earlier start time."""
    p = Path(run_dir) / "meta.json"
    old = read_run_json(p) if p.exists() else {}
    meta = {"packages": package_versions(), "git": git_info(), "machine": machine_info(),
            "started": old.get("started", _now()), "resumed": old.get("resumed", []), **extra}
    if old:
        meta["resumed"] = [*old.get("resumed", []), _now()]
    atomic_write_json(p, meta)
    return meta


def finish_meta(run_dir: str | os.PathLike, **extra: Any) -> None:
    p = Path(run_dir) / "meta.json"
    meta = read_run_json(p) if p.exists() else {}
    meta.update(extra, ended=_now())
    atomic_write_json(p, meta)


# ----------------------------------------------------------------------------- one writer per run folder
LOCK_NAME = ".lock"
_held: dict[Path, list] = {}  # run folder -> [open lock file, depth]: hold() is re-entrant within a process


def _describe_holder(text: str) -> str:
    try:
        h = json.loads(text)
        return f"pid {h['pid']} on host {h['host']} (since {h['since']})"
    except (json.JSONDecodeError, KeyError, TypeError):
        return "an unknown process"


def acquire(run_dir: str | os.PathLike) -> None:
    """Take the exclusive lock on ``run_dir`` for this process (re-entrant); :class:`RunLockedError` if
    another live process holds it. Creates ``run_dir`` if needed; writes nothing else."""
    d = Path(run_dir).resolve()
    if d in _held:
        _held[d][1] += 1
        return
    try:
        d.mkdir(parents=True, exist_ok=True)
        f = open(d / LOCK_NAME, "a+", encoding="utf-8")  # noqa: SIM115 - held open for the run's life
    except OSError as e:
        raise RunFileError(f"cannot create the run folder {d}: {e.strerror or e}") from e
    try:
        fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.seek(0)
        holder = _describe_holder(f.read())
        f.close()
        raise RunLockedError(f"{d} is in use by {holder} (lock file {d / LOCK_NAME}); wait for that run to "
                             "end or stop it, then run the command again") from None
    f.seek(0)
    stale = f.read().strip()
    if stale:  # a holder that ended without releasing: killed, or its machine went down
        print(f"note: {d}: taking over the lock left by {_describe_holder(stale)}, which no longer holds it",
              file=sys.stderr, flush=True)
    f.seek(0)
    f.truncate()
    f.write(json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "since": _now()}) + "\n")
    f.flush()
    os.fsync(f.fileno())
    _held[d] = [f, 1]


def release(run_dir: str | os.PathLike) -> None:
    """Undo one :func:`acquire`; the last one empties the lock file (a clean end) and unlocks it."""
    d = Path(run_dir).resolve()
    if d not in _held:
        return
    _held[d][1] -= 1
    if _held[d][1] > 0:
        return
    f, _ = _held.pop(d)
    try:
        f.seek(0)
        f.truncate()
        f.flush()
    except OSError:
        pass  # a full disk must not hide the run's own error; the lock is released either way
    finally:
        fcntl.flock(f.fileno(), fcntl.LOCK_UN)
        f.close()


def lock_holder(run_dir: str | os.PathLike) -> dict | None:
    """What ``.lock`` says of its last holder (pid, host, since), ``None`` if it was released cleanly or never
    taken. A holder named here that no longer holds the lock ended without releasing it (killed)."""
    try:
        text = (Path(run_dir) / LOCK_NAME).read_text(encoding="utf-8").strip()
        return json.loads(text) if text else None
    except (OSError, json.JSONDecodeError, UnicodeDecodeError):
        return None


def holds(run_dir: str | os.PathLike) -> bool:
    """Whether this process holds ``run_dir``'s lock."""
    return Path(run_dir).resolve() in _held


@contextlib.contextmanager
def hold(run_dir: str | os.PathLike):
    """Hold ``run_dir``'s lock for the block. A block that fails with an error (an ``Exception``) other
    than a :class:`RunError` (a refusal that leaves the folder as it is) marks a run still ``running``
    as ``failed`` with the reason, so that a full disk or a crash never leaves "running"; a divergence
    has already recorded itself. An interrupt (``KeyboardInterrupt``, ``SystemExit``) leaves
    ``running``: the run is resumable, as after a kill."""
    acquire(run_dir)
    try:
        yield Path(run_dir)
    except RunError:
        raise
    except Exception as e:
        _mark_failed(Path(run_dir), e)
        raise
    finally:
        release(run_dir)


def _mark_failed(run_dir: Path, e: BaseException) -> None:
    try:
        st = read_status(run_dir)
    except RunError:
        st = None
    if st is not None and st.get("state") != "running":
        return  # diverged / done / failed already say how it ended
    if isinstance(e, OSError):
        reason = f"{type(e).__name__}: {e.strerror or e}" + (f" ({e.filename})" if e.filename else "")
    else:
        reason = f"{type(e).__name__}: {e}"
    try:
        write_status(run_dir, "failed", reason)
    except OSError:
        pass  # e.g. the disk is still full: the exception itself carries the reason to the user


def exclusive(fn):
    """Decorator for a loop's ``run(..., run_dir, ...)``: the whole call holds ``run_dir``'s lock."""
    sig = inspect.signature(fn)

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with hold(sig.bind(*args, **kwargs).arguments["run_dir"]):
            return fn(*args, **kwargs)

    return wrapper


# ----------------------------------------------------------------------------- metrics log
class MetricsLog:
    """``metrics.csv`` with a fixed column order; the whole file is rewritten atomically per row.

    Rows are few (one per evaluation), so rewriting keeps the file whole at every moment. The CSV is
    the record; each appended row is also mirrored to the sinks of :mod:`common.sinks`: TensorBoard
    event files in ``tb/`` beside the CSV (on unless ``tensorboard=False`` or
    ``THESIS_REPRO_TENSORBOARD=0``; step: the row's ``env_steps``, else its ``updates`` /
    ``iterations``) and, when asked for (``wandb=True`` or ``THESIS_REPRO_WANDB=offline``) and installed,
    an offline Weights & Biases run. Nothing is mirrored until the first :meth:`append` or
    :meth:`resume` (a log only :meth:`load`-ed writes nothing); a resume starts a new event stream that
    hides the rows it dropped. TensorBoard holds no file open between rows; :meth:`close` (also run
    when the log is garbage-collected) finishes a W&B run.
    """

    def __init__(self, path: str | os.PathLike, columns: Sequence[str], tensorboard: bool | None = None,
                 wandb: bool | None = None):
        self.path = Path(path)
        self.columns = list(columns)
        self.rows: list[dict] = []
        self._sinks = sinks.make_sinks(self.path.parent, tensorboard=tensorboard, wandb=wandb)
        self._session = False  # whether the sinks have started this log's session
        self._finalizer = weakref.finalize(self, sinks.close_all, self._sinks)

    def load(self) -> None:
        if not self.path.exists():
            return
        with open(self.path, newline="", encoding="utf-8") as f:
            self.rows = list(csv.DictReader(f))

    def resume(self, saved_rows: Sequence[Mapping[str, str]] | None, step: int,
               step_column: str = "env_steps") -> str | None:
        """Bring ``metrics.csv`` back to a checkpoint at ``step`` before a run continues from it.

        ``saved_rows`` are the rows the checkpoint recorded (:func:`save_checkpoint`'s ``metrics``):
        the file must start with exactly those; rows logged after the checkpoint are dropped (the
        resumed run logs them again, bitwise). A file that is unreadable, cut short or altered is
        rebuilt from the checkpoint's rows. Checkpoints of older versions hold no rows: then the file's
        rows up to ``step`` are kept, cut at the first damaged row. Returns a message saying what
        was repaired (the caller prints it), ``None`` when the file was whole.
        """
        rows, problem = self._read_checked(step_column)
        kept = [r for r in rows if int(float(r[step_column])) <= step]
        if saved_rows is not None:
            want = [dict(r) for r in saved_rows]
            n_ok = 0
            while n_ok < min(len(kept), len(want)) and kept[n_ok] == want[n_ok]:
                n_ok += 1
            msg = None
            if problem or n_ok < len(want) or len(kept) > len(want):
                what = problem or f"{n_ok} of its first {len(want)} rows match the checkpoint's"
                msg = (f"{self.path} was damaged ({what}); rebuilt its {len(want)} rows up to {step_column} "
                       f"{step} from the checkpoint")
            self.rows = want
        else:
            msg = (f"{self.path} was damaged ({problem}); kept its {len(kept)} whole rows up to {step_column} "
                   f"{step} (this checkpoint is older than the rows' copy in checkpoints)") if problem else None
            self.rows = kept
        self._write()
        self._start_session()  # a new event stream from the rows kept: later steps of earlier streams are hidden
        return msg

    def _read_checked(self, step_column: str) -> tuple[list[dict], str | None]:
        """The file's rows up to the first damaged one, and what was wrong (``None`` if nothing)."""
        if not self.path.exists():
            return [], "the file is missing"
        try:
            with open(self.path, newline="", encoding="utf-8") as f:
                table = list(csv.reader(f))
        except (OSError, UnicodeDecodeError, csv.Error) as e:
            return [], f"unreadable: {e}"
        if not table:
            return [], "the file is empty"
        header, body = table[0], table[1:]
        if self.columns and header != self.columns:
            return [], f"its header {header} is not the run's columns {self.columns}"
        out: list[dict] = []
        last = -1
        for i, cells in enumerate(body, start=2):
            if len(cells) != len(header):
                return out, f"line {i} has {len(cells)} fields, not {len(header)}"
            row = dict(zip(header, cells, strict=True))
            try:
                st = int(float(row[step_column]))
            except (KeyError, ValueError):
                return out, f"line {i} has no valid {step_column}"
            if st < last:
                return out, f"line {i}'s {step_column} {st} is below the previous row's {last}"
            last = st
            out.append(row)
        return out, None

    def append(self, row: Mapping[str, Any]) -> None:
        unknown = set(row) - set(self.columns)
        if unknown:
            raise KeyError(f"metrics {sorted(unknown)} are not columns of {self.path}: {self.columns}")
        self.rows.append({c: _fmt(row.get(c)) for c in self.columns})
        self._write()
        if not self._sinks:
            return
        if not self._session:
            self._start_session(len(self.rows) - 1)
        i = len(self.rows) - 1
        step = sinks.row_step(self.rows[i], i, sinks.step_column(self.columns))
        if step is not None:
            values = sinks.scalars(self.rows[i])
            self._each(lambda s: s.write(step, values))

    def close(self) -> None:
        """Close the sinks (finish a W&B run); a later :meth:`append` starts a new session."""
        sinks.close_all(self._sinks)
        self._session = False

    def _start_session(self, n_rows: int | None = None) -> None:
        """Start the sinks' session on the first ``n_rows`` rows (all by default), which stay visible."""
        if not self._sinks:
            return
        if self._session:
            self.close()
        hist = sinks.history(self.rows[:n_rows], sinks.step_column(self.columns))
        purge = max(s for s, _ in hist) + 1 if hist else 0
        self._each(lambda s: s.start(purge, hist))
        self._session = True

    def _each(self, fn) -> None:
        for s in list(self._sinks):
            try:
                fn(s)
            except Exception as e:  # noqa: BLE001 - the CSV is the record; a sink's trouble never ends the run
                self._sinks.remove(s)
                sinks.close_all([s])
                print(f"note: {self.path.parent}: {s.name} logging turned off ({type(e).__name__}: {e}); "
                      f"{self.path.name} goes on", file=sys.stderr, flush=True)

    def _write(self) -> None:
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=self.columns, lineterminator="\n")
        w.writeheader()
        w.writerows(self.rows)
        atomic_write_text(self.path, buf.getvalue())


def _fmt(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    return str(v)


def read_metrics(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Columns of a ``metrics.csv`` as float arrays (empty cells are NaN)."""
    with open(path, newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return {}
    return {k: np.array([float(r[k]) if r[k] not in ("", None) else np.nan for r in rows]) for k in rows[0]}


# ----------------------------------------------------------------------------- checkpoints
def flatten_tree(tree: Any, prefix: str = "") -> dict[str, np.ndarray]:
    """Flatten nested dicts/tuples/lists/NamedTuples of arrays to ``{"a/b/0": array}``."""
    out: dict[str, np.ndarray] = {}
    if hasattr(tree, "_asdict"):  # NamedTuple
        tree = tree._asdict()
    if isinstance(tree, Mapping):
        for k in tree:
            out.update(flatten_tree(tree[k], f"{prefix}{k}/"))
    elif isinstance(tree, (tuple, list)):
        for i, v in enumerate(tree):
            out.update(flatten_tree(v, f"{prefix}{i}/"))
    elif tree is None:
        pass
    else:
        out[prefix.rstrip("/")] = np.asarray(tree)
    return out


def unflatten_like(template: Any, flat: Mapping[str, np.ndarray], prefix: str = "") -> Any:
    """Inverse of :func:`flatten_tree`, shaped like ``template`` (arrays checked for shape/dtype)."""
    if hasattr(template, "_asdict"):
        d = template._asdict()
        return type(template)(**{k: unflatten_like(v, flat, f"{prefix}{k}/") for k, v in d.items()})
    if isinstance(template, Mapping):
        return type(template)({k: unflatten_like(v, flat, f"{prefix}{k}/") for k, v in template.items()})
    if isinstance(template, (tuple, list)):
        return type(template)(unflatten_like(v, flat, f"{prefix}{i}/") for i, v in enumerate(template))
    if template is None:
        return None
    key = prefix.rstrip("/")
    if key not in flat:
        raise CheckpointError(f"checkpoint has no entry {key!r}")
    arr = flat[key]
    want = np.asarray(template)
    if arr.shape != want.shape or arr.dtype != want.dtype:
        raise CheckpointError(f"checkpoint entry {key!r} is {arr.dtype}{arr.shape}, expected {want.dtype}{want.shape}")
    return arr


def _checkpoint_sha256(data: bytes, step: int, info: Mapping[str, Any]) -> str:
    """One digest over the arrays, the step and the whole ``info`` (canonical JSON)."""
    h = hashlib.sha256(data)
    h.update(b"\0step\0" + str(int(step)).encode())
    h.update(b"\0info\0" + json.dumps(info, sort_keys=True, separators=(",", ":"), default=_json_default).encode())
    return h.hexdigest()


def _at(info: Mapping[str, Any], path: Sequence[str]) -> Any:
    for k in path:
        if not isinstance(info, Mapping) or k not in info:
            return None
        info = info[k]
    return info


def save_checkpoint(ckpt_dir: str | os.PathLike, step: int, arrays: Mapping[str, np.ndarray],
                    info: Mapping[str, Any], keep: int = 2, metrics: MetricsLog | None = None,
                    step_path: Sequence[str] = ("host", "env_steps")) -> Path:
    """Save ``arrays`` (flat name -> array) and JSON ``info`` as checkpoint ``step``; keep the newest ``keep``.

    ``metrics`` (the run's log) adds its rows so far to ``info`` as ``metrics_rows``: a resumed run
    checks and, if need be, rebuilds ``metrics.csv`` from them (:meth:`MetricsLog.resume`).
    ``info`` at ``step_path`` (the loop's own step counter) must equal ``step``; it is checked again
    on load. The manifest's sha256 covers the arrays, the step and all of ``info``.

    The ``.npz`` is written first, then the manifest holding the digest: a checkpoint counts only
    once its manifest exists, so a kill between the two leaves the previous checkpoint in charge.
    """
    ckpt_dir = Path(ckpt_dir)
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    info = dict(info)
    if metrics is not None:
        info["metrics_rows"] = [dict(r) for r in metrics.rows]
    at = _at(info, step_path)
    if at is not None and int(at) != int(step):
        raise ValueError(f"checkpoint step {step} but info at {'/'.join(step_path)} is {at}")
    info = json.loads(json.dumps(info, default=_json_default))  # what load will see, hashed as such
    buf = io.BytesIO()
    np.savez(buf, **{k: np.asarray(v) for k, v in arrays.items()})
    data = buf.getvalue()
    npz = ckpt_dir / f"ckpt_{step:012d}.npz"
    man = ckpt_dir / f"ckpt_{step:012d}.json"
    if man.exists():  # steps only grow; an existing manifest here is never replaced
        raise CheckpointError(f"checkpoint {man} already exists; refusing to overwrite it")
    atomic_write_bytes(npz, data)
    atomic_write_json(man, {"step": int(step), "sha256": _checkpoint_sha256(data, step, info),
                            "sha256_covers": "npz+step+info", "bytes": len(data),
                            "step_path": list(step_path) if at is not None else None,
                            "keys": {k: [str(np.asarray(v).dtype), list(np.shape(v))] for k, v in arrays.items()},
                            "info": info, "saved": _now()})
    for old in list_checkpoints(ckpt_dir)[:-keep]:
        old.with_suffix(".npz").unlink(missing_ok=True)
        old.unlink(missing_ok=True)
    return man


def list_checkpoints(ckpt_dir: str | os.PathLike) -> list[Path]:
    """Manifests of the checkpoints in ``ckpt_dir``, oldest first."""
    d = Path(ckpt_dir)
    return sorted(d.glob("ckpt_*.json")) if d.exists() else []


def load_checkpoint(manifest: str | os.PathLike) -> tuple[dict[str, np.ndarray], dict]:
    """Load and verify one checkpoint; raise :class:`CheckpointError` naming the file if it is bad."""
    man = Path(manifest)
    npz = man.with_suffix(".npz")
    left = "; it was left as it is. Move it aside to resume from an older one, or start the run again in a new folder."
    try:
        m = read_json(man)
        data = npz.read_bytes()
        step, info = int(m["step"]), m["info"]
    except (OSError, json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
        raise CheckpointError(f"checkpoint {man} is unreadable ({type(e).__name__}: {e}){left}") from e
    if m.get("sha256_covers") == "npz+step+info":
        ok = _checkpoint_sha256(data, step, info) == m.get("sha256")
    else:  # written before the digest covered info: the arrays only
        ok = hashlib.sha256(data).hexdigest() == m.get("sha256")
    if not ok:
        raise CheckpointError(f"checkpoint {man} does not match the sha256 in its manifest (the arrays, the step or the info "
                              f"block are truncated or corrupted){left}")
    name_step = man.stem.removeprefix("ckpt_")
    if not name_step.isdigit() or int(name_step) != step:
        raise CheckpointError(f"checkpoint {man}'s name says step {name_step} but it holds step {step}{left}")
    if m.get("step_path") and _at(info, m["step_path"]) != step:
        raise CheckpointError(f"checkpoint {man} holds step {step} but its {'/'.join(m['step_path'])} is "
                              f"{_at(info, m['step_path'])}{left}")
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (ValueError, OSError) as e:
        raise CheckpointError(f"checkpoint {npz} is not a readable array file ({e}){left}") from e
    if set(arrays) != set(m["keys"]):
        raise CheckpointError(f"checkpoint {npz} holds keys that differ from its manifest")
    return arrays, info


def latest_checkpoint(ckpt_dir: str | os.PathLike) -> tuple[dict[str, np.ndarray], dict] | None:
    """The newest checkpoint, verified; ``None`` if there is none. A corrupt newest one raises."""
    mans = list_checkpoints(ckpt_dir)
    return load_checkpoint(mans[-1]) if mans else None


def json_text(obj: Any) -> str:
    return json.dumps(obj, indent=2, sort_keys=True, default=_json_default)


def read_json_text(text: str) -> Any:
    return json.loads(text)
