"""common.runs: atomic files, checkpoint round trip, corrupt checkpoints reported and never overwritten."""

import json

import numpy as np
import pytest

from common import runs


def test_atomic_write_leaves_no_temp_files(tmp_path):
    p = tmp_path / "a" / "x.json"
    runs.atomic_write_json(p, {"b": 1, "a": (1, 2)})
    runs.atomic_write_json(p, {"b": 2})
    assert runs.read_json(p) == {"b": 2}
    assert [q.name for q in p.parent.iterdir()] == ["x.json"]


def test_status_and_meta(tmp_path):
    runs.write_status(tmp_path, "running")
    assert runs.read_status(tmp_path)["state"] == "running"
    with pytest.raises(ValueError, match="not one of"):
        runs.write_status(tmp_path, "finished")
    m = runs.write_meta(tmp_path, budget="smoke")
    assert m["packages"]["jax"] == "0.10.2" and m["budget"] == "smoke" and "commit" in m["git"]
    m2 = runs.write_meta(tmp_path, budget="smoke")
    assert m2["started"] == m["started"] and len(m2["resumed"]) == 1


def test_metrics_log_resume_and_read(tmp_path):
    log = runs.MetricsLog(tmp_path / "metrics.csv", ["env_steps", "eval_return", "loss"])
    for t in (100, 200, 300):
        log.append({"env_steps": t, "eval_return": -t / 100, "loss": None})
    with pytest.raises(KeyError):
        log.append({"env_steps": 1, "bogus": 2})
    log2 = runs.MetricsLog(tmp_path / "metrics.csv", log.columns)
    log2.load()
    assert log2.resume(None, 200) is None  # a checkpoint of an older version (no saved rows): keep rows up to 200
    m = runs.read_metrics(tmp_path / "metrics.csv")
    np.testing.assert_array_equal(m["env_steps"], [100, 200])
    assert np.isnan(m["loss"]).all()


def test_tree_flatten_round_trip():
    from typing import NamedTuple

    class S(NamedTuple):
        a: list
        b: dict

    tree = S([np.zeros(3), np.ones((2, 2), np.float32)], {"k": np.int32(4)})
    flat = runs.flatten_tree(tree)
    assert set(flat) == {"a/0", "a/1", "b/k"}
    back = runs.unflatten_like(tree, flat)
    assert isinstance(back, S) and back.b["k"] == 4
    flat["a/1"] = np.ones((3, 2), np.float32)
    with pytest.raises(runs.CheckpointError, match="a/1"):
        runs.unflatten_like(tree, flat)


def test_checkpoint_round_trip_keep_and_no_overwrite(tmp_path):
    for step in (10, 20, 30):
        runs.save_checkpoint(tmp_path, step, {"x": np.arange(step)}, {"step": step, "rng": {"s": 2**100}})
    mans = runs.list_checkpoints(tmp_path)
    assert [runs.read_json(m)["step"] for m in mans] == [20, 30]  # keeps the newest two
    arrays, info = runs.latest_checkpoint(tmp_path)
    np.testing.assert_array_equal(arrays["x"], np.arange(30))
    assert info["rng"]["s"] == 2**100
    with pytest.raises(runs.CheckpointError, match="refusing to overwrite"):
        runs.save_checkpoint(tmp_path, 30, {"x": np.zeros(1)}, {})


def test_corrupt_checkpoint_reported_and_left_alone(tmp_path):
    runs.save_checkpoint(tmp_path, 5, {"x": np.arange(1000.0)}, {})
    npz = tmp_path / "ckpt_000000000005.npz"
    data = bytearray(npz.read_bytes())
    data[len(data) // 2] ^= 0xFF
    npz.write_bytes(bytes(data))
    before = npz.read_bytes()
    with pytest.raises(runs.CheckpointError, match="does not match the sha256"):
        runs.latest_checkpoint(tmp_path)
    assert npz.read_bytes() == before
    (tmp_path / "ckpt_000000000005.json").write_text("{not json")
    with pytest.raises(runs.CheckpointError, match="unreadable"):
        runs.latest_checkpoint(tmp_path)


def test_checkpoint_never_loads_pickles(tmp_path):
    runs.save_checkpoint(tmp_path, 1, {"x": np.zeros(2)}, {})
    npz = tmp_path / "ckpt_000000000001.npz"
    obj = np.array([{"evil": 1}], dtype=object)
    import io
    buf = io.BytesIO()
    np.savez(buf, x=obj)
    npz.write_bytes(buf.getvalue())
    man = tmp_path / "ckpt_000000000001.json"
    m = json.loads(man.read_text())
    m["sha256"] = runs._checkpoint_sha256(buf.getvalue(), 1, m["info"])  # a consistent but hostile checkpoint
    man.write_text(json.dumps(m))
    with pytest.raises(runs.CheckpointError, match="pickle"):
        runs.latest_checkpoint(tmp_path)
