"""Run records: folders, metadata, metric logs, checkpoints, resume (DESIGN.md "Everything a run did is on disk").

A run folder is ``runs/<paper>/<experiment>/<task>/<method>/seed<k>/`` and holds

- ``config.json``   every resolved hyperparameter of the run,
- ``meta.json``     package versions, git commit and dirty flag, machine, start/end times,
- ``metrics.csv``   one row per evaluation (env steps, episodes, wall time, returns, losses),
- ``status.json``   ``running`` / ``done`` / ``failed`` / ``diverged`` with a message,
- ``checkpoints/``  ``ckpt_<step>.npz`` (arrays only, loaded with ``allow_pickle=False``)
                    beside ``ckpt_<step>.json`` (manifest: keys, shapes, sha256, scalars).

Every file is written atomically (temp file in the same folder, fsync, ``os.replace``): a
killed run leaves either the old or the new file, never half of one. A checkpoint whose
checksum or manifest does not match is reported with :class:`CheckpointError` and left
untouched on disk; it is never overwritten.
"""

from __future__ import annotations

import csv
import dataclasses
import datetime as _dt
import hashlib
import io
import json
import os
import platform
import socket
import subprocess
import tempfile
from collections.abc import Iterable, Mapping, Sequence
from importlib import metadata as _md
from pathlib import Path
from typing import Any

import numpy as np

STATES = ("running", "done", "failed", "diverged")
PACKAGES = ("jax", "jaxlib", "optax", "numpy", "scipy", "mujoco", "dm-control", "gymnasium", "tyro")


class RunError(RuntimeError):
    """A run folder cannot be used as asked (held by another process, a damaged file, a refused resume).

    Every such error carries a one-line message for the user; the command-line entry points print
    it and exit with status 2 instead of showing a traceback.
    """


class CheckpointError(RunError):
    """A checkpoint is missing, truncated or does not match its manifest."""


# ----------------------------------------------------------------------------- atomic files
def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (temp file + fsync + rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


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
    """``<root>/<paper>/<experiment>/<task>/<method>/seed<k>``."""
    return Path(root) / paper / experiment / task / method / f"seed{int(seed)}"


def write_status(run_dir: str | os.PathLike, state: str, message: str = "") -> None:
    if state not in STATES:
        raise ValueError(f"status state {state!r} is not one of {STATES}")
    atomic_write_json(Path(run_dir) / "status.json", {"state": state, "message": message, "updated": _now()})


def read_status(run_dir: str | os.PathLike) -> dict | None:
    p = Path(run_dir) / "status.json"
    return read_json(p) if p.exists() else None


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
    old = read_json(p) if p.exists() else {}
    meta = {"packages": package_versions(), "git": git_info(), "machine": machine_info(),
            "started": old.get("started", _now()), "resumed": old.get("resumed", []), **extra}
    if old:
        meta["resumed"] = [*old.get("resumed", []), _now()]
    atomic_write_json(p, meta)
    return meta


def finish_meta(run_dir: str | os.PathLike, **extra: Any) -> None:
    p = Path(run_dir) / "meta.json"
    meta = read_json(p) if p.exists() else {}
    meta.update(extra, ended=_now())
    atomic_write_json(p, meta)


# ----------------------------------------------------------------------------- metrics log
class MetricsLog:
    """``metrics.csv`` with a fixed column order; the whole file is rewritten atomically per row.

    Rows are few (one per evaluation), so rewriting keeps the file whole at every moment.
    """

    def __init__(self, path: str | os.PathLike, columns: Sequence[str]):
        self.path = Path(path)
        self.columns = list(columns)
        self.rows: list[dict] = []

    def load(self) -> None:
        if not self.path.exists():
            return
        with open(self.path, newline="", encoding="utf-8") as f:
            self.rows = list(csv.DictReader(f))

    def truncate(self, max_env_steps: int) -> None:
        """Drop rows logged after a checkpoint (resume repeats them exactly)."""
        self.rows = [r for r in self.rows if int(float(r["env_steps"])) <= max_env_steps]
        self._write()

    def append(self, row: Mapping[str, Any]) -> None:
        unknown = set(row) - set(self.columns)
        if unknown:
            raise KeyError(f"metrics {sorted(unknown)} are not columns of {self.path}: {self.columns}")
        self.rows.append({c: _fmt(row.get(c)) for c in self.columns})
        self._write()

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


def save_checkpoint(ckpt_dir: str | os.PathLike, step: int, arrays: Mapping[str, np.ndarray],
                    info: Mapping[str, Any], keep: int = 2) -> Path:
    """Save ``arrays`` (flat name -> array) and JSON ``info`` as checkpoint ``step``; keep the newest ``keep``.

    The ``.npz`` is written first, then the manifest holding its sha256: a checkpoint counts only
    once its manifest exists, so a kill between the two leaves the previous checkpoint in charge.
    """
    ckpt_dir = Path(ckpt_dir)
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    np.savez(buf, **{k: np.asarray(v) for k, v in arrays.items()})
    data = buf.getvalue()
    npz = ckpt_dir / f"ckpt_{step:012d}.npz"
    man = ckpt_dir / f"ckpt_{step:012d}.json"
    if man.exists():  # steps only grow; an existing manifest here is never replaced
        raise CheckpointError(f"checkpoint {man} already exists; refusing to overwrite it")
    atomic_write_bytes(npz, data)
    atomic_write_json(man, {"step": int(step), "sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data),
                            "keys": {k: [str(np.asarray(v).dtype), list(np.shape(v))] for k, v in arrays.items()},
                            "info": dict(info), "saved": _now()})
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
    try:
        m = read_json(man)
        data = npz.read_bytes()
    except (OSError, json.JSONDecodeError) as e:
        raise CheckpointError(f"checkpoint {man} is unreadable ({e}); it was left as it is") from e
    if hashlib.sha256(data).hexdigest() != m.get("sha256"):
        raise CheckpointError(f"checkpoint {npz} does not match the sha256 in {man.name} (truncated or "
                              "corrupted); it was left as it is. Move it aside to resume from an older one, "
                              "or start the run again in a new folder.")
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    if set(arrays) != set(m["keys"]):
        raise CheckpointError(f"checkpoint {npz} holds keys that differ from its manifest")
    return arrays, m["info"]


def latest_checkpoint(ckpt_dir: str | os.PathLike) -> tuple[dict[str, np.ndarray], dict] | None:
    """The newest checkpoint, verified; ``None`` if there is none. A corrupt newest one raises."""
    mans = list_checkpoints(ckpt_dir)
    return load_checkpoint(mans[-1]) if mans else None


def json_text(obj: Any) -> str:
    return json.dumps(obj, indent=2, sort_keys=True, default=_json_default)


def read_json_text(text: str) -> Any:
    return json.loads(text)
