"""common.lifecycle: the run bookkeeping every training loop shares.

The loops' own tests (test_loop, test_run_integrity, test_naf_imagination, test_naf_async, test_qprop_train)
check the lifecycle through real runs (bitwise resume after a kill, corrupt checkpoints, diverged
runs); these check its parts directly."""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
import pytest

from common import runs
from common.lifecycle import DivergedError, Lifecycle, NoRunToResumeError, RunExistsError
from common.text import hms

COLUMNS = ("env_steps", "eval_return")


class Agent(NamedTuple):
    w: jnp.ndarray
    layers: tuple


def _agent(x: float) -> Agent:
    return Agent(jnp.full((2, 3), x, jnp.float32), ({"b": jnp.arange(3, dtype=jnp.int32)}, jnp.float32(x)))


def _open(d, resume=False, record=None) -> Lifecycle:
    return Lifecycle.open(d, record or {"task": "t", "lr": 1e-3}, COLUMNS, resume=resume, total=100, name="unit",
                          progress_every_s=30.0)


def test_a_checkpoint_round_trips_by_tree_path_and_brings_the_metrics_back(tmp_path, capsys):
    life = _open(tmp_path)
    assert life.finished is None and runs.read_status(tmp_path)["state"] == "running"
    assert life.restore() is None  # a new run has none
    life.start_clock()
    life.append({"env_steps": 10, "eval_return": 1.5})
    life.save(10, runs.flatten_tree(_agent(2.0), "agent/"), {"env_steps": 10, "k": 3}, {"extra": [1, 2]},
              finite=_agent(2.0))
    life.append({"env_steps": 20, "eval_return": 2.5})  # after the checkpoint: a resume drops it
    keys = set(np.load(next((tmp_path / "checkpoints").glob("*.npz"))).files)
    assert keys == {"agent/w", "agent/layers/0/b", "agent/layers/1"}

    again = _open(tmp_path, resume=True)
    ckpt = again.restore()
    got = ckpt.tree("agent/", _agent(0.0))
    assert isinstance(got, Agent) and np.array_equal(got.w, np.full((2, 3), 2.0, np.float32))
    assert got.layers[0]["b"].dtype == jnp.int32 and float(got.layers[1]) == 2.0
    assert ckpt.host["env_steps"] == 10 and ckpt.host["k"] == 3 and ckpt.host["wall_time"] >= 0
    assert ckpt.info["extra"] == [1, 2]
    assert [r["env_steps"] for r in again.rows] == ["10"]  # the row after the checkpoint is gone
    assert "resumed at env step 10 from ckpt_000000000010.json" in capsys.readouterr().err
    with pytest.raises(runs.CheckpointError, match=r"expected float32\(3, 2\)"):  # the template decides shapes
        ckpt.tree("agent/", Agent(jnp.zeros((3, 2), jnp.float32), _agent(0.0).layers))


def test_a_non_finite_state_is_never_saved_and_marks_the_run_diverged(tmp_path):
    life = _open(tmp_path)
    life.start_clock()
    life.save(5, runs.flatten_tree(_agent(1.0), "agent/"), {"env_steps": 5}, finite=_agent(1.0))
    with pytest.raises(DivergedError, match="non-finite agent state at env step 9; no checkpoint written"):
        life.save(9, runs.flatten_tree(_agent(np.nan), "agent/"), {"env_steps": 9}, finite=_agent(np.nan))
    assert [m.name for m in runs.list_checkpoints(tmp_path / "checkpoints")] == ["ckpt_000000000005.json"]
    assert runs.read_status(tmp_path)["state"] == "diverged"
    assert life.saved_at(5) and not life.saved_at(9)


def test_finish_then_reopen_returns_the_last_row_and_a_changed_config_is_refused(tmp_path):
    life = _open(tmp_path)
    life.start_clock()
    life.append({"env_steps": 100, "eval_return": -3.0})
    assert life.finish("all good", extra_meta=7) == {"env_steps": "100", "eval_return": "-3.0"}
    assert runs.read_status(tmp_path)["state"] == "done"
    assert runs.read_json(tmp_path / "meta.json")["extra_meta"] == 7
    assert _open(tmp_path, resume=True).finished == {"env_steps": "100", "eval_return": "-3.0"}
    with pytest.raises(RunExistsError, match="pass --resume"):
        _open(tmp_path)
    with pytest.raises(RunExistsError, match=r"differs in \['lr'\]"):
        _open(tmp_path, resume=True, record={"task": "t", "lr": 1e-4})


def test_resume_of_an_empty_folder_is_refused_and_writes_nothing(tmp_path):
    with pytest.raises(NoRunToResumeError, match="holds no run to resume"):
        _open(tmp_path / "missing", resume=True)
    assert not (tmp_path / "missing").exists() or not any((tmp_path / "missing").iterdir())


def _files(d) -> dict:
    return {p.relative_to(d).as_posix(): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


def _corrupt_newest_checkpoint(d) -> None:
    npz = runs.list_checkpoints(d / "checkpoints")[-1].with_suffix(".npz")
    npz.write_bytes(npz.read_bytes()[:-10])


@pytest.mark.parametrize("refusal, resume, record, error, match", [
    ("none", False, None, RunExistsError, "pass --resume"),
    ("none", True, {"task": "t", "lr": 0.5}, RunExistsError, r"differs in \['lr'\]"),
    ("corrupt checkpoint", True, None, runs.CheckpointError, "does not match the sha256"),
    ("damaged meta.json", True, None, runs.RunFileError, "meta.json is damaged"),
])
def test_a_refused_resume_leaves_the_folder_byte_for_byte_as_it_was(tmp_path, refusal, resume, record, error, match):
    """A run that is refused (no --resume, another config, a corrupt newest checkpoint, a damaged meta.json) writes
    nothing: status.json keeps saying how the run ended (not "running") and meta.json gets no resume entry. A corrupt
    checkpoint used to be found only by restore(), after open had rewritten both."""
    life = _open(tmp_path)
    life.start_clock()
    life.append({"env_steps": 10, "eval_return": 1.5})
    life.save(10, runs.flatten_tree(_agent(2.0), "agent/"), {"env_steps": 10}, finite=_agent(2.0))
    life.set_status("failed", "killed for memory")
    if refusal == "corrupt checkpoint":
        _corrupt_newest_checkpoint(tmp_path)
    elif refusal == "damaged meta.json":
        (tmp_path / "meta.json").write_text("{not json")
    before = _files(tmp_path)
    with pytest.raises(error, match=match):
        _open(tmp_path, resume=resume, record=record).restore()
    assert _files(tmp_path) == before
    assert runs.read_status(tmp_path)["state"] == "failed"


def test_progress_lines_give_the_rate_and_eta_in_the_loops_unit(tmp_path, capsys):
    life = Lifecycle.open(tmp_path, {}, ("updates",), resume=False, total=1000, name="async", step_column="updates",
                          progress_every_s=3600.0)
    life.start_clock(step=0)
    life.progress(10)  # not due
    assert capsys.readouterr().err == ""
    life.progress(250, extra="; 40 env steps", force=True)
    line = capsys.readouterr().err.strip()
    assert line.startswith("[async] updates 250/1000 (25%), ") and " updates/s, ETA " in line
    assert line.endswith("; 40 env steps")
    off = Lifecycle.open(tmp_path / "quiet", {}, COLUMNS, resume=False, total=10, progress_every_s=0.0)
    off.start_clock()
    off.progress(5, force=True)
    assert capsys.readouterr().err == ""
    assert hms(3725.2) == "1:02:05" and hms(float("inf")) == "?"


def test_reopening_a_done_run_verifies_its_final_checkpoint(tmp_path):
    life = _open(tmp_path)
    life.start_clock()
    life.append({"env_steps": 10, "eval_return": 1.5})
    life.save(10, runs.flatten_tree(_agent(2.0), "agent/"), {"env_steps": 10})
    life.finish()
    assert _open(tmp_path, resume=True).finished == {"env_steps": "10", "eval_return": "1.5"}
    man = runs.list_checkpoints(tmp_path / "checkpoints")[-1]
    info = man.read_text()
    man.write_text(info.replace('"env_steps": 10', '"env_steps": 11', 1))
    with pytest.raises(runs.CheckpointError, match=f"checkpoint {man}"):
        _open(tmp_path, resume=True)
    assert runs.read_status(tmp_path)["state"] == "done"
