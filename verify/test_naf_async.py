"""Asynchronous NAF (thesis 3.4, papers/naf_icml16/async_naf.py): collectors feed one trainer.

Real processes, real MuJoCo tasks: every worker contributes transitions, the trainer survives a
collector killed mid-run and reports it, a run resumes from its checkpoint, bad settings are
named, and the asynchronously trained policy gets better on cartpole.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from common import runs
from common.config import ConfigError
from papers.naf_icml16 import hparams
from papers.naf_icml16.async_naf import AsyncConfig, run_async

FAST = dict(time_scale=50.0, learning_starts=300, eval_episodes=2, progress_every_s=0.0, chunk=10)


def _metrics(d):
    return runs.read_metrics(d / "metrics.csv")


def test_two_collectors_feed_the_trainer_and_a_killed_one_is_reported(tmp_path):
    killed = {}

    def kill_first(updates, procs):
        if updates > 300 and not killed:  # after the row of update 300
            procs[0].kill()
            procs[0].join(timeout=10)
            killed["at"] = updates

    cfg = AsyncConfig(task="cartpole", workers=2, total_updates=900, eval_every_updates=300, **FAST)
    run_async(hparams.naf_config("naf"), cfg, tmp_path, seed=0, on_update=kill_first)
    status = runs.read_status(tmp_path)
    meta = json.loads((tmp_path / "meta.json").read_text())
    assert status["state"] == "done" and "[0]" in status["message"], status
    assert meta["dead_collectors"] == [0] and all(n > 0 for n in meta["steps_by_worker"]), meta
    m = _metrics(tmp_path)
    assert list(m["updates"]) == [0, 300, 600, 900]  # update 0: the untrained policy
    assert m["workers_alive"][0] == 2 and m["workers_alive"][-1] == 1
    assert m["env_steps"][-1] > m["env_steps"][1]  # the surviving worker kept sending
    assert np.all(np.isfinite(m["eval_return"]))


def test_resume_after_a_crash_continues_from_the_checkpoint(tmp_path):
    cfg = AsyncConfig(task="cartpole", workers=1, total_updates=600, eval_every_updates=200, checkpoint_every_updates=200, **FAST)

    def crash(updates, procs):
        if updates >= 300:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_async(hparams.naf_config("naf"), cfg, tmp_path, seed=0, on_update=crash)
    assert runs.read_json(runs.list_checkpoints(tmp_path / "checkpoints")[-1])["step"] == 200
    run_async(hparams.naf_config("naf"), cfg, tmp_path, seed=0, resume=True)
    m = _metrics(tmp_path)
    assert list(m["updates"]) == [0, 200, 400, 600] and runs.read_status(tmp_path)["state"] == "done"


def test_async_naf_learns_cartpole(tmp_path):
    # One worker at 80 steps/s and the trainer capped at 400 updates/s (the thesis's 20 Hz / 100 Hz x 4):
    # 5 updates per collected step while the trainer keeps up, as in the synchronous loop (I = 5).
    # 45,000 updates take in ~10,000 env steps: the synchronous table_3_2 cartpole runs (3 seeds) score
    # -1.32 or better at one of 8,000 / 9,000 / 10,000 steps, from -1.99 to -2.24 untrained; at ~4,000
    # steps (the old length of this test) they were still within noise of the start, and arrival order
    # makes an async run a different draw every time.
    cfg = AsyncConfig(task="cartpole", workers=1, total_updates=45_000, eval_every_updates=5_000, time_scale=4.0,
                      learning_starts=1_000, eval_episodes=5, progress_every_s=0.0)
    run_async(hparams.naf_config("naf"), cfg, tmp_path, seed=0)
    m = _metrics(tmp_path)
    # First row: the untrained policy (a uniform-random agent scores -2.15, Table 3.2: -2.1).
    best_late = m["eval_return"][-3:].max()
    assert m["updates"][0] == 0 and best_late > m["eval_return"][0] + 0.4 and best_late > -1.6, (
        m["eval_return"], m["updates_per_s"], m["env_steps"])


def test_bad_settings_are_named():
    with pytest.raises(ConfigError, match="reacher7dof"):
        AsyncConfig(task="no_such_task")
    with pytest.raises(ConfigError, match="workers"):
        AsyncConfig(workers=0)


def test_ray_backend_two_actor_collectors_feed_the_learner_and_shut_down(tmp_path):
    """The collectors as Ray actors on a local instance (the code a cluster runs with
    ``address``), parameters through the object store; both actors' transitions reach the learner's replay,
    it trains, and the instance it started is shut down at the end."""
    import ray

    # at 2 x the robots' rates (40 steps/s per actor, 200 updates/s): both actors, started and compiled before the
    # run's clock (RayCollector.ready), send throughout the ~8 s it takes (at FAST's 50 x, 600 updates take 0.1 s)
    cfg = AsyncConfig(task="cartpole", workers=2, total_updates=600, eval_every_updates=300, backend="ray",
                      **{**FAST, "time_scale": 2.0})
    row = run_async(hparams.naf_config("naf"), cfg, tmp_path, seed=0)
    assert not ray.is_initialized()  # the local instance it started is gone
    meta = json.loads((tmp_path / "meta.json").read_text())
    m = _metrics(tmp_path)
    assert runs.read_status(tmp_path)["state"] == "done" and meta["dead_collectors"] == []
    assert len(meta["steps_by_worker"]) == 2 and all(n > 0 for n in meta["steps_by_worker"]), meta
    assert sum(meta["steps_by_worker"]) == int(float(row["env_steps"])) >= cfg.learning_starts  # each transition once
    assert list(m["updates"]) == [0, 300, 600] and np.isfinite(m["loss"][-1]) and m["param_version"][-1] > 1
    assert m["workers_alive"][-1] == 2


def test_ray_address_needs_the_ray_backend():
    with pytest.raises(ConfigError, match="needs backend = 'ray'"):
        AsyncConfig(address="10.0.0.1:6379")


def test_sync_control_keeps_the_update_to_data_ratio_and_is_reproducible(tmp_path):
    """The synchronous control (backend "sync"): the same workers stepped in the trainer's process,
    learning_starts + updates x workers x control_hz / update_hz env steps (2 workers: 0.4 per update, 2.5 updates
    per step), no wall clock, so two runs are bitwise the same; the workers take turns."""
    cfg = AsyncConfig(task="cartpole", workers=2, total_updates=600, eval_every_updates=300, backend="sync", **FAST)
    rows = [run_async(hparams.naf_config("naf"), cfg, tmp_path / d, seed=0) for d in ("a", "b")]
    ma, mb = _metrics(tmp_path / "a"), _metrics(tmp_path / "b")
    meta = json.loads((tmp_path / "a" / "meta.json").read_text())
    # env steps delivered by each evaluation row: at most one unsent chunk (send_every = 10) per worker behind
    for u, steps in zip(ma["updates"], ma["env_steps"], strict=True):
        taken = cfg.learning_starts + np.ceil(u * 2 * cfg.control_hz / cfg.update_hz)
        assert taken - 2 * cfg.send_every <= steps <= taken, (u, steps, taken)
    assert abs(meta["steps_by_worker"][0] - meta["steps_by_worker"][1]) <= cfg.send_every  # in turn
    for k in ("env_steps", "eval_return", "loss", "q_mean"):
        np.testing.assert_array_equal(ma[k], mb[k])
    assert rows[0]["env_steps"] == rows[1]["env_steps"]
