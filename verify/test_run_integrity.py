"""One writer per run folder, checkpoints whose digest covers everything, metrics.csv checked on
resume, and one-line messages (with the status set) for the ways a run folder fails.

Each test here failed on the code before that issue: a second process wrote into a running run's
folder, a flipped bit in a checkpoint's info block resumed silently, a truncated metrics.csv was
kept, a full disk left the status ``running``, damaged JSON files raised raw tracebacks.
"""

from __future__ import annotations

import errno
import json
import os
import re
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from common import runs, train
from common.experiments import run_ddpg
from verify.margins import ddpg_loop

REPO = Path(__file__).resolve().parents[1]
TASK = "InvertedPendulum-v5"
ENV = {**os.environ, "PYTHONHASHSEED": "0"}


def _cli(root, *extra, steps=2000):
    return [sys.executable, "-m", "common.train", "--budget", "smoke", "--runs-root", str(root),
            "--loop.total-steps", str(steps), "--loop.checkpoint-every", "500", "--loop.eval-every", "500",
            "--loop.learning-starts", "300", *extra]


def _run_dir(root):
    return runs.run_dir(root, "common", "ddpg_invpendulum", TASK, "ddpg", 0)


# ----------------------------------------------------------------------------- the lock
_HOLDER = """
import sys, time
from common import runs
runs.acquire(sys.argv[1])
print("held", flush=True)
time.sleep(120)
"""


def _holder(d: Path) -> subprocess.Popen:
    p = subprocess.Popen([sys.executable, "-c", _HOLDER, str(d)], cwd=REPO, stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "held"
    return p


def test_a_held_folder_is_refused_naming_its_holder_and_a_dead_holders_lock_is_taken_over(tmp_path, capsys):
    d = tmp_path / "run"
    p = _holder(d)
    try:
        with pytest.raises(runs.RunLockedError, match=f"in use by pid {p.pid} on host"):
            runs.acquire(d)
        assert not runs.holds(d)
    finally:
        p.kill()
        p.wait()
    assert runs.lock_holder(d)["pid"] == p.pid  # killed: it could not release
    with runs.hold(d):
        assert f"taking over the lock left by pid {p.pid}" in capsys.readouterr().err
        assert runs.lock_holder(d)["pid"] == os.getpid()
        with runs.hold(d):  # re-entrant within the process
            pass
        assert runs.holds(d)
    assert not runs.holds(d) and runs.lock_holder(d) is None  # a clean end empties the lock file


def test_a_second_process_on_a_running_folder_stops_and_the_first_keeps_every_row(tmp_path):
    """A --resume started while the run is going exits 2 ("is in use by pid ..."): it does not race the run, which
    keeps every row."""
    first = subprocess.Popen(_cli(tmp_path, steps=3000), cwd=REPO, env=ENV, stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE, text=True)
    t0 = time.time()
    while not runs.list_checkpoints(_run_dir(tmp_path) / "checkpoints") and time.time() - t0 < 240:
        assert first.poll() is None, first.stderr.read()
        time.sleep(0.05)
    second = subprocess.run(_cli(tmp_path, "--resume", steps=3000), cwd=REPO, env=ENV, capture_output=True,
                            text=True, timeout=300)
    assert first.wait(timeout=600) == 0, first.stderr.read()
    assert second.returncode == 2, second.stderr
    assert f"is in use by pid {first.pid}" in second.stderr and "Traceback" not in second.stderr
    m = runs.read_metrics(_run_dir(tmp_path) / "metrics.csv")
    assert list(m["env_steps"]) == [500, 1000, 1500, 2000, 2500, 3000]
    assert runs.read_status(_run_dir(tmp_path))["state"] == "done"


# ----------------------------------------------------------------------------- checkpoint integrity
def _ckpt(tmp_path):
    runs.save_checkpoint(tmp_path, 7, {"x": np.arange(4.0)},
                         {"host": {"env_steps": 7}, "env_rng": {"state": 123456789, "inc": 42}})
    return tmp_path / "ckpt_000000000007.json"


def test_a_flipped_bit_in_the_info_block_is_refused(tmp_path):
    man = _ckpt(tmp_path)
    text = man.read_text()
    before = text.replace("123456789", "123456788")  # one bit of the env generator's state
    man.write_text(before)
    with pytest.raises(runs.CheckpointError, match="does not match the sha256"):
        runs.latest_checkpoint(tmp_path)
    assert man.read_text() == before  # left as it is


def test_a_checkpoint_whose_name_or_counter_disagrees_with_its_step_is_refused(tmp_path):
    man = _ckpt(tmp_path)
    renamed = man.with_name("ckpt_000000000009.json")
    man.rename(renamed)
    man.with_suffix(".npz").rename(renamed.with_suffix(".npz"))
    with pytest.raises(runs.CheckpointError, match="name says step 000000000009 but it holds step 7"):
        runs.load_checkpoint(renamed)
    with pytest.raises(ValueError, match="host/env_steps is 6"):
        runs.save_checkpoint(tmp_path / "b", 7, {"x": np.zeros(1)}, {"host": {"env_steps": 6}})


def test_a_checkpoint_made_before_the_digest_covered_info_still_loads(tmp_path):
    """Runs checkpointed by earlier versions resume: their sha256 covers the arrays only."""
    import hashlib

    man = _ckpt(tmp_path)
    m = json.loads(man.read_text())
    m.pop("sha256_covers")
    m.pop("step_path")
    m["sha256"] = hashlib.sha256(man.with_suffix(".npz").read_bytes()).hexdigest()
    man.write_text(json.dumps(m))
    arrays, info = runs.load_checkpoint(man)
    assert info["host"]["env_steps"] == 7 and list(arrays) == ["x"]


# ----------------------------------------------------------------------------- metrics.csv on resume
def _killed_twin(tmp_path, total=1500):
    """An uninterrupted run and its twin 'killed' after its first checkpoint (later checkpoints removed)."""
    cfg = ddpg_loop(total_steps=total, learning_starts=300, eval_every=250, eval_episodes=2, checkpoint_every=500)
    full, part = tmp_path / "full", tmp_path / "part"
    run_ddpg(TASK, 0, "cleanrl", {}, cfg, full, False, {})
    run_ddpg(TASK, 0, "cleanrl", {}, cfg, part, False, {})
    ckpts = runs.list_checkpoints(part / "checkpoints")
    for c in ckpts[1:]:
        for f in part.joinpath("checkpoints").glob(c.stem + ".*"):
            f.unlink()
    runs.write_status(part, "running")
    return cfg, full, part, runs.read_json(ckpts[0])["step"]


@pytest.mark.parametrize("damage", ["cut_row", "lost_rows", "altered_value"])
def test_a_damaged_metrics_csv_is_reported_and_rebuilt_from_the_checkpoint(tmp_path, capsys, damage):
    cfg, full, part, at = _killed_twin(tmp_path)
    csv_path = part / "metrics.csv"
    lines = csv_path.read_text().splitlines()
    assert len(lines) == 1 + 6  # header + evaluations at 250 ... 1500
    if damage == "cut_row":  # the file ends inside its second row (e.g. copied while a disk filled)
        csv_path.write_text("\n".join(lines[:2]) + "\n" + lines[2][: len(lines[2]) // 2])
    elif damage == "lost_rows":
        csv_path.write_text("\n".join(lines[:2]) + "\n")
    else:
        csv_path.write_text("\n".join([lines[0], lines[1].replace(",", ",9", 1), *lines[2:]]) + "\n")
    capsys.readouterr()
    run_ddpg(TASK, 0, "cleanrl", {}, cfg, part, True, {})
    err = capsys.readouterr().err
    assert "metrics.csv was damaged" in err and "rebuilt its" in err and f"up to env_steps {at}" in err, err
    a, b = runs.read_metrics(full / "metrics.csv"), runs.read_metrics(csv_path)
    for k in a:
        if k != "wall_time":
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_a_whole_metrics_csv_resumes_without_a_word(tmp_path, capsys):
    cfg, full, part, _ = _killed_twin(tmp_path, total=1000)
    capsys.readouterr()
    run_ddpg(TASK, 0, "cleanrl", {}, cfg, part, True, {})
    assert "damaged" not in capsys.readouterr().err


def test_metrics_log_resume_on_an_old_checkpoint_cuts_at_the_first_damaged_row(tmp_path):
    log = runs.MetricsLog(tmp_path / "metrics.csv", ["env_steps", "x"])
    for i in range(1, 5):
        log.append({"env_steps": 10 * i, "x": i})
    text = (tmp_path / "metrics.csv").read_text().splitlines()
    (tmp_path / "metrics.csv").write_text("\n".join([*text[:3], "30"]) + "\n")  # row 3 lost a field
    fresh = runs.MetricsLog(tmp_path / "metrics.csv", ["env_steps", "x"])
    msg = fresh.resume(None, 40)
    assert msg and "line 4 has 1 fields, not 2" in msg and "kept its 2 whole rows" in msg
    assert [r["env_steps"] for r in fresh.rows] == ["10", "20"]


# ----------------------------------------------------------------------------- failures get a message and a status
def test_a_full_disk_while_checkpointing_fails_the_run_with_the_reason(tmp_path, monkeypatch, capsys):
    real, npz_writes = runs.atomic_write_bytes, []

    def full_disk(path, data):  # the disk fills while the second checkpoint is written
        if str(path).endswith(".npz"):
            npz_writes.append(path)
            if len(npz_writes) == 2:
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
        return real(path, data)

    monkeypatch.setattr(runs, "atomic_write_bytes", full_disk)
    code = train.main(["--budget", "smoke", "--runs-root", str(tmp_path), "--loop.total-steps", "1500",
                       "--loop.checkpoint-every", "500", "--loop.learning-starts", "300"])
    err = capsys.readouterr().err
    assert code == 2 and "No space left on device" in err and "Traceback" not in err, err
    d = _run_dir(tmp_path)
    st = runs.read_status(d)
    assert st["state"] == "failed" and "No space left on device" in st["message"], st
    assert len(runs.list_checkpoints(d / "checkpoints")) == 1  # the first checkpoint is kept, whole
    runs.latest_checkpoint(d / "checkpoints")
    assert not runs.holds(d) and runs.lock_holder(d) is None


def test_a_runs_root_under_a_file_or_not_writable_is_one_line(tmp_path, monkeypatch, capsys):
    (tmp_path / "afile").write_text("x")
    assert train.main(["--budget", "smoke", "--runs-root", str(tmp_path / "afile" / "runs")]) == 2
    err = capsys.readouterr().err
    assert "cannot create the run folder" in err and "Not a directory" in err and "Traceback" not in err, err
    real_mkdir = Path.mkdir

    def refuse(self, *a, **kw):  # the tests run as root, which ignores mode bits: inject what a user sees
        if str(self).startswith(str(tmp_path / "ro")):
            raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(self))
        return real_mkdir(self, *a, **kw)

    monkeypatch.setattr(Path, "mkdir", refuse)
    assert train.main(["--budget", "smoke", "--runs-root", str(tmp_path / "ro")]) == 2
    err = capsys.readouterr().err
    assert "cannot create the run folder" in err and "Permission denied" in err and "Traceback" not in err, err


@pytest.mark.parametrize("name, content", [("config.json", '{"task": "Inv'), ("status.json", '{"state": "runn'),
                                           ("meta.json", "")])
def test_a_damaged_run_file_is_named_and_left_alone(tmp_path, capsys, name, content):
    args = ["--budget", "smoke", "--runs-root", str(tmp_path), "--loop.total-steps", "600",
            "--loop.checkpoint-every", "500", "--loop.learning-starts", "300"]
    assert train.main(args) == 0
    d = _run_dir(tmp_path)
    runs.write_status(d, "running")  # as if killed, so that --resume opens every file
    (d / name).write_text(content)
    capsys.readouterr()
    assert train.main([*args, "--resume"]) == 2
    err = capsys.readouterr().err
    assert f"{name} is damaged" in err and "left as it is" in err and "Traceback" not in err, err
    assert (d / name).read_text() == content


def test_a_refused_resume_leaves_the_status_and_a_finished_run_has_no_stale_error(tmp_path, capsys):
    args = ["--budget", "smoke", "--runs-root", str(tmp_path), "--loop.total-steps", "600",
            "--loop.checkpoint-every", "500", "--loop.learning-starts", "300"]
    d = _run_dir(tmp_path)
    d.mkdir(parents=True)
    (d / "error.txt").write_text("an earlier attempt's error")
    assert train.main(args) == 0
    assert not (d / "error.txt").exists()
    before = (d / "status.json").read_text()
    assert train.main([*args, "--loop.eval-episodes", "3", "--resume"]) == 2
    assert "different config" in capsys.readouterr().err
    assert (d / "status.json").read_text() == before


def test_run_files_follow_the_process_umask(tmp_path):
    """Run files used to be 0600 whatever the umask (mkstemp's mode)."""
    code = "import sys; from common import runs; runs.atomic_write_text(sys.argv[1], 'x')"
    subprocess.run(["sh", "-c", 'umask 027 && exec "$0" -c "$1" "$2"', sys.executable, code, str(tmp_path / "a.txt")],
                   cwd=REPO, check=True)
    assert stat.S_IMODE((tmp_path / "a.txt").stat().st_mode) == 0o640


def test_a_negative_seed_is_refused_before_any_folder(tmp_path):
    from common.config import ConfigError

    for bad in (-1, 2**32 - 1, True, 1.0):
        with pytest.raises(ConfigError, match="a seed must be a whole number from 0 to 4,294,967,294"):
            runs.run_dir(tmp_path, "p", "e", "t", "m", bad)
    assert runs.run_dir(tmp_path, "p", "e", "t", "m", 2**32 - 2).name == "seed4294967294"
    assert not any(tmp_path.iterdir())


def test_a_full_disk_names_the_file_it_could_not_write(tmp_path, monkeypatch, capsys):
    """ENOSPC comes from write/fsync without a file name; the one-line error names the file (here the second
    checkpoint's arrays), in the CLI's message and in status.json, and leaves no temp file behind."""
    real_fsync, npz_syncs = os.fsync, []

    def full_disk(fd):
        if ".npz." in os.readlink(f"/proc/self/fd/{fd}"):  # the temp file of a checkpoint's arrays
            npz_syncs.append(fd)
            if len(npz_syncs) == 2:
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))  # as the kernel reports it: no file name
        return real_fsync(fd)

    monkeypatch.setattr(os, "fsync", full_disk)
    code = train.main(["--budget", "smoke", "--runs-root", str(tmp_path), "--loop.total-steps", "1500",
                       "--loop.checkpoint-every", "500", "--loop.learning-starts", "300"])
    err = capsys.readouterr().err
    d = _run_dir(tmp_path)
    assert code == 2 and "Traceback" not in err, err
    (line,) = [x for x in err.splitlines() if x.startswith("error:")]
    target = line.removeprefix("error: cannot write ").removesuffix(": No space left on device")
    assert Path(target).parent == d / "checkpoints" and re.fullmatch(r"ckpt_\d{12}\.npz", Path(target).name), line
    assert not Path(target).exists() and len(runs.list_checkpoints(d / "checkpoints")) == 1  # the first one is kept
    st = runs.read_status(d)
    assert st["state"] == "failed" and target in st["message"] and "No space left on device" in st["message"], st
    assert not list((d / "checkpoints").glob(".*.tmp"))


def test_resume_of_a_done_run_verifies_its_final_checkpoint(tmp_path, capsys):
    """``--resume`` on a finished run exits 0 without training when its final checkpoint is sound, and fails with
    one line naming the file when it is corrupt (as ``evaluate`` and ``load_policy`` would on loading it)."""
    args = ["--budget", "smoke", "--runs-root", str(tmp_path), "--loop.total-steps", "600",
            "--loop.checkpoint-every", "500", "--loop.learning-starts", "300"]
    assert train.main(args) == 0
    d = _run_dir(tmp_path)
    assert runs.read_status(d)["state"] == "done"
    capsys.readouterr()
    assert train.main([*args, "--resume"]) == 0
    capsys.readouterr()
    final = runs.list_checkpoints(d / "checkpoints")[-1]
    npz = final.with_suffix(".npz")
    data = bytearray(npz.read_bytes())
    data[len(data) // 2] ^= 0xFF
    npz.write_bytes(bytes(data))
    before = {p.name: p.read_bytes() for p in d.iterdir() if p.is_file()}
    assert train.main([*args, "--resume"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: checkpoint {final} does not match the sha256"), err
    assert {p.name: p.read_bytes() for p in d.iterdir() if p.is_file()} == before  # refused: nothing rewritten
