"""The metric sinks beside metrics.csv (common/sinks.py): every row a MetricsLog appends is
in a TensorBoard event file at the right step with the CSV's value, a resume hides the rows it dropped,
the switches work, no file handle or thread is held, and W&B is used only when asked for.

The event files are read back here without tensorboard: the TFRecord framing (uint64 length, masked
crc32c of the length, data, masked crc32c of the data) is parsed and both checksums are verified with a
crc32c written below (not tensorboardX's), and each record is decoded with tensorboardX's own
``event_pb2.Event``. Two views replay the records as TensorBoard's two loaders do: the Python
loader purges at a ``SessionLog.START`` every event at a step >= its step; the Rust data server drops a
tag's points at and after a step that comes again.
"""

from __future__ import annotations

import math
import os
import struct
import sys
import threading
import time
import types
from pathlib import Path

import numpy as np
import pytest

from common import runs, sinks
from common.config import ConfigError

COLUMNS = ["env_steps", "episodes", "wall_time", "train_return", "eval_return", "flag", "critic_loss"]


# ----------------------------------------------------------------------------- an independent reader
def _crc32c_table():
    table = []
    for i in range(256):
        c = i
        for _ in range(8):
            c = (c >> 1) ^ 0x82F63B78 if c & 1 else c >> 1  # Castagnoli, reflected
        table.append(c)
    return table


_TABLE = _crc32c_table()


def _masked_crc(data: bytes) -> int:
    c = 0xFFFFFFFF
    for b in data:
        c = _TABLE[(c ^ b) & 0xFF] ^ (c >> 8)
    c ^= 0xFFFFFFFF
    return ((((c >> 15) | (c << 17)) & 0xFFFFFFFF) + 0xA282EAD8) & 0xFFFFFFFF


def read_records(path: Path) -> list[bytes]:
    """The records of one TFRecord file; every checksum verified and no byte left over."""
    buf, out, i = path.read_bytes(), [], 0
    while i < len(buf):
        assert len(buf) - i >= 12, f"{path}: truncated header at byte {i}"
        header = buf[i:i + 8]
        (n,) = struct.unpack("<Q", header)
        (hcrc,) = struct.unpack("<I", buf[i + 8:i + 12])
        assert hcrc == _masked_crc(header), f"{path}: bad length crc at byte {i}"
        data = buf[i + 12:i + 12 + n]
        assert len(data) == n and len(buf) >= i + 16 + n, f"{path}: truncated record at byte {i}"
        (dcrc,) = struct.unpack("<I", buf[i + 12 + n:i + 16 + n])
        assert dcrc == _masked_crc(data), f"{path}: bad data crc at byte {i}"
        out.append(data)
        i += 16 + n
    return out


def read_events(tb: Path) -> list[list]:
    """Each event file's events, files in name order (the order both TensorBoard loaders read them in)."""
    from tensorboardX.proto.event_pb2 import Event

    files = sorted(p for p in tb.iterdir() if "tfevents" in p.name)
    out = []
    for f in files:
        evs = []
        for rec in read_records(f):
            e = Event()
            e.ParseFromString(rec)
            evs.append(e)
        out.append(evs)
    return out


def python_view(tb: Path) -> dict[str, list[tuple[int, float]]]:
    from tensorboardX.proto.event_pb2 import SessionLog

    series: dict[str, list] = {}
    for evs in read_events(tb):
        for e in evs:
            if e.HasField("session_log") and e.session_log.status == SessionLog.START:
                series = {k: [(s, v) for s, v in pts if s < e.step] for k, pts in series.items()}
            for v in e.summary.value:
                series.setdefault(v.tag, []).append((e.step, v.simple_value))
    return series


def rust_view(tb: Path) -> dict[str, list[tuple[int, float]]]:
    series: dict[str, list] = {}
    for evs in read_events(tb):
        for e in evs:
            for v in e.summary.value:
                pts = [(s, x) for s, x in series.get(v.tag, []) if s < e.step]  # preemption
                series[v.tag] = [*pts, (e.step, v.simple_value)]
    return series


def expected(rows: list[dict], step_col: str | None = "env_steps") -> dict[str, list[tuple[int, float]]]:
    """The CSV rows as TensorBoard should show them: numeric cells, as float32, at the row's step."""
    out: dict[str, list] = {}
    for i, r in enumerate(rows):
        step = int(float(r[step_col])) if step_col else i
        for k, cell in r.items():
            try:
                out.setdefault(k, []).append((step, float(np.float32(float(cell)))))
            except ValueError:
                pass
    return {k: v for k, v in out.items() if v}


def assert_same(got: dict, want: dict) -> None:
    assert sorted(got) == sorted(want)
    for k in want:
        steps = [s for s, _ in got[k]]
        assert steps == sorted(set(steps)), (k, steps)  # each step once, in order
        assert [s for s, _ in got[k]] == [s for s, _ in want[k]], k
        np.testing.assert_array_equal([v for _, v in got[k]], [v for _, v in want[k]], err_msg=k)  # nan == nan here


def csv_rows(path: Path) -> list[dict]:
    import csv

    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def _row(i: int, ret: float | None = None) -> dict:
    return {"env_steps": 100 * (i + 1), "episodes": i, "wall_time": 0.5 * i, "train_return": None if i == 0 else 0.1 * i,
            "eval_return": ret if ret is not None else 1.0 / 3 + i, "flag": "True",
            "critic_loss": float("nan") if i == 1 else 1e-8 * i}


@pytest.fixture(autouse=True)
def _sinks_env(monkeypatch):
    monkeypatch.delenv(sinks.TB_ENV, raising=False)
    monkeypatch.delenv(sinks.WANDB_ENV, raising=False)


# ----------------------------------------------------------------------------- TensorBoard
def test_each_row_is_in_the_event_file_at_its_step_once_flushed(tmp_path):
    log = runs.MetricsLog(tmp_path / "metrics.csv", COLUMNS)
    for i in range(4):
        log.append(_row(i))
        (evs,) = read_events(tmp_path / "tb")  # readable and whole after every row, the writer still "open"
        assert sum(1 for e in evs if e.HasField("summary")) == i + 1
    rows = csv_rows(tmp_path / "metrics.csv")
    want = expected(rows)
    assert "flag" not in want and want["train_return"][0][0] == 200  # non-numeric and empty cells left out
    assert math.isnan(want["critic_loss"][1][1])
    assert_same(python_view(tmp_path / "tb"), want)
    assert_same(rust_view(tmp_path / "tb"), want)
    (evs,) = read_events(tmp_path / "tb")
    assert evs[0].file_version == "brain.Event:2" and evs[1].session_log.status == 1 and evs[1].step == 0
    assert all(abs(e.wall_time - time.time()) < 600 for e in evs)


def test_the_step_is_env_steps_else_the_loops_own_x_axis_else_the_row_index(tmp_path):
    cases = {"a": (["updates", "env_steps", "eval_return"], "env_steps"),  # asynchronous NAF: env_steps first
             "b": (["updates", "eval_return"], "updates"), "c": (["iterations", "eval_return"], "iterations"),
             "d": (["eval_return", "loss"], None)}
    for name, (cols, step_col) in cases.items():
        assert sinks.step_column(cols) == step_col
        log = runs.MetricsLog(tmp_path / name / "metrics.csv", cols)
        for i in range(3):
            log.append({c: (7 * i + 3 if c in ("updates", "iterations") else 50 * i + 1 if c == "env_steps" else 0.25 * i)
                        for c in cols})
        want = expected(csv_rows(tmp_path / name / "metrics.csv"), step_col)
        assert_same(python_view(tmp_path / name / "tb"), want)
        assert_same(rust_view(tmp_path / name / "tb"), want)


def test_a_resume_hides_the_rows_it_dropped(tmp_path):
    """Rows after the checkpoint (env step 300) are dropped from the CSV and logged again with other values
    (as an asynchronous run would): every view shows each step once, with the final values."""
    path = tmp_path / "metrics.csv"
    log = runs.MetricsLog(path, COLUMNS)
    for i in range(5):
        log.append(_row(i))
    saved = [dict(r) for r in log.rows[:3]]  # what a checkpoint at env step 300 recorded
    del log
    again = runs.MetricsLog(path, COLUMNS)  # same second: the new file must still sort after the first
    assert again.resume(saved, 300) is None
    for i in range(3, 6):
        again.append(_row(i, ret=-10.0 - i))
    rows = csv_rows(path)
    assert [r["env_steps"] for r in rows] == ["100", "200", "300", "400", "500", "600"]
    assert rows[3]["eval_return"] == "-13.0"
    files = sorted((tmp_path / "tb").iterdir())
    assert len(files) == 2
    first, second = read_events(tmp_path / "tb")
    assert second[1].session_log.status == 1 and second[1].step == 301  # SummaryWriter(purge_step=301)'s records
    assert not any(e.HasField("summary") and e.step <= 300 for e in second)  # the kept rows are not written twice
    want = expected(rows)
    assert_same(python_view(tmp_path / "tb"), want)
    assert_same(rust_view(tmp_path / "tb"), want)


def test_a_run_that_began_with_tensorboard_off_gets_the_kept_rows_on_resume(tmp_path):
    path = tmp_path / "metrics.csv"
    log = runs.MetricsLog(path, COLUMNS, tensorboard=False)
    for i in range(3):
        log.append(_row(i))
    assert not (tmp_path / "tb").exists()
    again = runs.MetricsLog(path, COLUMNS)
    again.resume([dict(r) for r in log.rows[:2]], 200)
    again.append(_row(2, ret=5.0))
    want = expected(csv_rows(path))
    assert_same(python_view(tmp_path / "tb"), want)
    assert_same(rust_view(tmp_path / "tb"), want)


def test_the_switches(tmp_path, monkeypatch):
    def run(name, **kw):
        log = runs.MetricsLog(tmp_path / name / "metrics.csv", COLUMNS, **kw)
        log.append(_row(0))
        log.resume([dict(log.rows[0])], 100)
        log.append(_row(1))
        return (tmp_path / name / "tb").exists()

    monkeypatch.setenv(sinks.TB_ENV, "0")
    assert not run("env_off")
    assert run("argument_wins", tensorboard=True)
    monkeypatch.setenv(sinks.TB_ENV, "1")
    assert not run("argument_off", tensorboard=False)
    assert run("env_on")
    monkeypatch.setenv(sinks.TB_ENV, "maybe")
    with pytest.raises(ConfigError, match="THESIS_REPRO_TENSORBOARD='maybe'"):
        runs.MetricsLog(tmp_path / "bad" / "metrics.csv", COLUMNS)
    monkeypatch.delenv(sinks.TB_ENV)
    log = runs.MetricsLog(tmp_path / "loaded" / "metrics.csv", [])  # how open_run reads a finished run
    log.load()
    assert not (tmp_path / "loaded").exists()


def test_no_file_handle_or_thread_is_held_between_rows(tmp_path):
    fds, threads = len(os.listdir("/proc/self/fd")), threading.active_count()
    logs = [runs.MetricsLog(tmp_path / f"r{k}" / "metrics.csv", COLUMNS) for k in range(30)]
    for i in range(3):
        for log in logs:
            log.append(_row(i))
    assert len(os.listdir("/proc/self/fd")) == fds and threading.active_count() == threads
    assert not any("tfevents" in os.readlink(f"/proc/self/fd/{fd}") for fd in os.listdir("/proc/self/fd")
                   if os.path.exists(f"/proc/self/fd/{fd}"))


def test_a_failing_sink_is_turned_off_and_the_csv_goes_on(tmp_path, capsys):
    (tmp_path / "tb").write_text("not a folder")
    log = runs.MetricsLog(tmp_path / "metrics.csv", COLUMNS)
    log.append(_row(0))
    log.append(_row(1))
    assert "TensorBoard logging turned off" in capsys.readouterr().err
    assert len(csv_rows(tmp_path / "metrics.csv")) == 2


def test_tensorboardx_is_imported_without_torch(tmp_path):
    """import tensorboardX pulls in torch when it is installed; the mirror keeps it out (seconds per run)."""
    import subprocess

    code = ("import sys; from pathlib import Path; from common import runs; "
            f"runs.MetricsLog(Path({str(tmp_path)!r}) / 'metrics.csv', ['env_steps', 'r']).append({{'env_steps': 1, 'r': 2.0}}); "
            "assert 'tensorboardX' in sys.modules and 'torch' not in sys.modules")  # no None entry left behind
    subprocess.run([sys.executable, "-c", code], check=True, cwd=Path(__file__).resolve().parents[1], timeout=120)
    assert_same(python_view(tmp_path / "tb"), {"env_steps": [(1, 1.0)], "r": [(1, 2.0)]})


# ----------------------------------------------------------------------------- Weights & Biases
class _FakeRun:
    def __init__(self, calls, kw):
        self.calls, self.kw = calls, kw
        calls.append(("init", kw))

    def log(self, values, step):
        self.calls.append(("log", step, dict(values)))

    def finish(self):
        self.calls.append(("finish",))


def _fake_wandb(monkeypatch):
    calls: list = []
    mod = types.ModuleType("wandb")
    mod.init = lambda **kw: _FakeRun(calls, kw)
    monkeypatch.setitem(sys.modules, "wandb", mod)
    return calls


def test_wandb_only_when_asked_for(tmp_path, monkeypatch):
    calls = _fake_wandb(monkeypatch)
    log = runs.MetricsLog(tmp_path / "metrics.csv", ["env_steps", "eval_return"])
    log.append({"env_steps": 10, "eval_return": 1.0})
    log.close()
    assert calls == []


def test_wandb_offline_logs_each_session_whole(tmp_path, monkeypatch):
    calls = _fake_wandb(monkeypatch)
    monkeypatch.setenv(sinks.WANDB_ENV, "offline")
    runs.atomic_write_json(tmp_path / "config.json", {"seed": 3})
    cols = ["env_steps", "eval_return", "note"]
    log = runs.MetricsLog(tmp_path / "metrics.csv", cols)
    for i in range(3):
        log.append({"env_steps": 10 * (i + 1), "eval_return": float(i), "note": "x"})
    saved = [dict(r) for r in log.rows[:2]]
    del log  # the finalizer finishes the run
    again = runs.MetricsLog(tmp_path / "metrics.csv", cols)
    again.resume(saved, 20)
    again.append({"env_steps": 30, "eval_return": 9.0})
    again.close()
    kinds = [c[0] for c in calls]
    assert kinds == ["init", "log", "log", "log", "finish", "init", "log", "log", "log", "finish"]
    init = calls[0][1]
    assert init["mode"] == "offline" and init["dir"] == str(tmp_path) and init["config"] == {"seed": 3}
    assert [c[1:] for c in calls if c[0] == "log"][-3:] == [(10, {"env_steps": 10.0, "eval_return": 0.0}),
                                                            (20, {"env_steps": 20.0, "eval_return": 1.0}),
                                                            (30, {"env_steps": 30.0, "eval_return": 9.0})]
    assert (tmp_path / "tb").exists()  # beside TensorBoard, not instead of it


def test_wandb_asked_for_but_not_installed_is_one_note(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "wandb", None)  # import wandb raises ImportError
    monkeypatch.setattr(sinks, "_wandb_missing_said", False)
    monkeypatch.setenv(sinks.WANDB_ENV, "offline")
    for k in range(2):
        runs.MetricsLog(tmp_path / f"r{k}" / "metrics.csv", ["env_steps"]).append({"env_steps": 1})
    assert capsys.readouterr().err.count("wandb package is not installed") == 1
    monkeypatch.setenv(sinks.WANDB_ENV, "online")
    with pytest.raises(ConfigError, match="offline"):
        runs.MetricsLog(tmp_path / "metrics.csv", ["env_steps"])


# ----------------------------------------------------------------------------- a real training loop
def test_a_real_run_leaves_the_csvs_values_in_tensorboard(tmp_path):
    """The off-policy loop (common/loop.py) on InvertedPendulum, 300 steps: the event file holds metrics.csv's
    values at its env steps (the resume path is MetricsLog.resume, tested above)."""
    from common.experiments import run_ddpg
    from verify import margins

    d = tmp_path / "run"
    cfg = margins.ddpg_loop(total_steps=300, learning_starts=100, eval_every=100, eval_episodes=1, checkpoint_every=100)
    run_ddpg(margins.DDPG_TASK, 0, "cleanrl", {}, cfg, d, False, {})
    rows = csv_rows(d / "metrics.csv")
    assert [int(r["env_steps"]) for r in rows] == [100, 200, 300]
    got = python_view(d / "tb")
    assert_same(got, expected(rows))
    assert_same(rust_view(d / "tb"), expected(rows))
    assert [v for _, v in got["eval_return"]] == [float(np.float32(float(r["eval_return"]))) for r in rows]
    assert {"critic_loss", "eval_return", "wall_time"} <= set(got) and len(list((d / "tb").iterdir())) == 1
