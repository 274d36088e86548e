"""The off-policy loop with the shared DDPG on a real MuJoCo task: it learns, a killed run resumes
bitwise, divergence stops the run and keeps the last good checkpoint, its first updates are pinned
(across CPU models) and a short run is deterministic."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from common import runs
from common.experiments import run_ddpg
from common.loop import DivergedError
from verify import margins, pins

REPO = Path(__file__).resolve().parents[1]
TASK = "InvertedPendulum-v5"  # gymnasium MuJoCo, episodes of up to 1,000 steps


_loop = margins.ddpg_loop


@pytest.mark.portable
def test_ddpg_gets_better(tmp_path):
    """6,000 steps (5,500 updates): the best of the last three evaluations clears a floor that every one
    of 5 seeds cleared under this CPU's code and under SSE4.2 code (verify/results/learning_margins.csv);
    a single final evaluation is not robust: the curve differs between CPU models."""
    m, s = margins.run_case("ddpg", 0, tmp_path / "run")
    assert margins.ddpg_holds(s), (s, m["eval_return"])
    assert np.all(np.isfinite(m["critic_loss"]))


@pytest.mark.portable
def test_first_updates_regression(tmp_path, num_regression):
    """The first 40 updates through the real loop, pinned at a tolerance that holds across instruction
    sets (verify/pins.py; the whole 6,000-step curve cannot be pinned across CPU models)."""
    pins.FIRST_UPDATES["ddpg"](tmp_path / "run")
    pins.check_first_updates(num_regression, tmp_path / "run")


def test_short_run_is_deterministic_on_this_machine(tmp_path):
    """The same command twice in one session: bitwise-equal metrics and checkpoints (what resume relies on)."""
    cfg = _loop(total_steps=1500, eval_every=500, eval_episodes=2, checkpoint_every=500)
    pins.assert_deterministic(lambda d: run_ddpg(TASK, 0, "cleanrl", {}, cfg, d, False, {}), tmp_path)


def _cli(root, *extra):
    return [sys.executable, "-m", "common.train", "--budget", "smoke", "--runs-root", str(root),
            "--loop.total-steps", "2000", "--loop.checkpoint-every", "500", "--loop.eval-every", "500",
            "--loop.learning-starts", "300", *extra]


def _run_dir(root):
    return runs.run_dir(root, "common", "ddpg_invpendulum", TASK, "ddpg", 0)


def test_resume_after_kill_is_bitwise_identical(tmp_path):
    env = {**os.environ, "PYTHONHASHSEED": "0"}
    a, b = tmp_path / "a", tmp_path / "b"
    subprocess.run(_cli(a), cwd=REPO, env=env, check=True, capture_output=True, timeout=300)
    proc = subprocess.Popen(_cli(b), cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    t0 = time.time()  # kill -9 as soon as the first checkpoint (first episode end after step 500) is on disk
    while not runs.list_checkpoints(_run_dir(b) / "checkpoints") and proc.poll() is None and time.time() - t0 < 240:
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL, "the run finished before it could be killed"
    assert runs.read_status(_run_dir(b))["state"] == "running"
    killed_at = runs.read_json(runs.list_checkpoints(_run_dir(b) / "checkpoints")[-1])["step"]
    assert killed_at < 2000
    r = subprocess.run(_cli(b, "--resume"), cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert f"resumed at env step {killed_at}" in r.stderr
    ma, mb = runs.read_metrics(_run_dir(a) / "metrics.csv"), runs.read_metrics(_run_dir(b) / "metrics.csv")
    assert set(ma) == set(mb)
    for k in ma:
        if k != "wall_time":
            np.testing.assert_array_equal(ma[k], mb[k], err_msg=k)
    fa, _ = runs.latest_checkpoint(_run_dir(a) / "checkpoints")
    fb, _ = runs.latest_checkpoint(_run_dir(b) / "checkpoints")
    assert set(fa) == set(fb)
    for k in fa:
        np.testing.assert_array_equal(fa[k], fb[k], err_msg=k)  # parameters, optimizer, replay, keys
    assert len(runs.read_json(_run_dir(b) / "meta.json")["resumed"]) == 1


def test_corrupt_checkpoint_stops_resume_and_is_kept(tmp_path):
    env = {**os.environ, "PYTHONHASHSEED": "0"}
    subprocess.run(_cli(tmp_path, "--loop.total-steps", "600"), cwd=REPO, env=env, check=True,
                   capture_output=True, timeout=300)
    man = runs.list_checkpoints(_run_dir(tmp_path) / "checkpoints")[-1]
    npz = man.with_suffix(".npz")
    npz.write_bytes(npz.read_bytes()[:-100])
    before = npz.read_bytes()
    # a done run has nothing to resume; make it look killed to force a resume from the checkpoint
    runs.write_status(_run_dir(tmp_path), "running")
    r = subprocess.run(_cli(tmp_path, "--loop.total-steps", "600", "--resume"), cwd=REPO, env=env,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "Traceback" not in r.stderr and "does not match the sha256" in r.stderr
    assert npz.read_bytes() == before


def test_nan_guard_stops_and_keeps_last_good_checkpoint(tmp_path):
    d = tmp_path / "run"
    with pytest.raises(DivergedError, match="non-finite values at env step"):
        run_ddpg(TASK, 0, "cleanrl", {"critic_lr": 1.0, "actor_lr": 1.0, "reward_scale": 1e30},
                 _loop(learning_starts=200, checkpoint_every=100, total_steps=2000), d, False, {})
    st = runs.read_status(d)
    assert st["state"] == "diverged" and "last good checkpoint" in st["message"]
    arrays, info = runs.latest_checkpoint(d / "checkpoints")  # still loads: it was not overwritten
    assert info["host"]["env_steps"] <= 300
    assert all(np.all(np.isfinite(v)) for k, v in arrays.items() if k.startswith("agent/") and v.dtype.kind == "f")


def test_goal_task_logs_final_distance(tmp_path):
    """Chapter-5 goal tasks: the goal is concatenated to the observation (B.1.3) and the final
    distance to the goal (Fig. 5.2's metric) is logged beside the return."""
    d = tmp_path / "run"
    row = run_ddpg("reacher7dof", 0, "ch5", {}, _loop(total_steps=400, learning_starts=200, eval_every=200,
                                                       eval_episodes=2), d, False, {})
    m = runs.read_metrics(d / "metrics.csv")
    assert "eval_final_distance" in m and np.all(np.isfinite(m["eval_final_distance"]))
    assert np.all(m["eval_final_distance"] >= 0) and float(row["eval_final_distance"]) == m["eval_final_distance"][-1]
    cfg = runs.read_json(d / "config.json")
    assert cfg["agent"]["actor_hidden"] == [300, 300] and cfg["agent"]["batch_size"] == 128
