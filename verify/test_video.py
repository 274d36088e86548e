"""common.video: a video of a policy's episodes holds (episode length + 1) frames per episode, read back
from the file, showing what the renderer rendered; ``python -m common.video --run`` films a trained run."""

import itertools
import sys

import mujoco
import numpy as np
import pytest

from common import api, tasks, video

TASK = "Reacher-v5"  # 50-step episodes


@pytest.fixture(scope="module", autouse=True)
def offscreen_gl():
    """Skip (naming the missing library) where MuJoCo cannot render offscreen here."""
    import os

    try:
        renderer = mujoco.Renderer(mujoco.MjModel.from_xml_string("<mujoco/>"), 16, 16)
        renderer.render()
        renderer.close()
    except Exception as e:  # noqa: BLE001 - any failure of the GL backend means no rendering here
        pytest.skip(f"MuJoCo offscreen rendering with MUJOCO_GL={os.environ.get('MUJOCO_GL')!r} failed "
                    f"({type(e).__name__}: {e}): egl needs libEGL (Debian libegl1, libegl-mesa0, libgl1-mesa-dri), "
                    "osmesa needs libOSMesa (libosmesa6)")


def bang_bang():
    """A plain ``obs -> action`` policy: the action box's upper and lower corner on alternate steps (every frame differs)."""
    space = tasks.make(TASK, seed=0).action_space
    sign = itertools.cycle((1.0, -1.0))
    return lambda obs: np.where(next(sign) > 0, space.high, space.low)


def lengths(policy, task, episodes, seed):
    """Steps of each episode of ``policy`` (episode i reset with seed + i, as video.frames runs them)."""
    env = api.policy_env(policy, task, seed)
    out = []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        n, done = 0, False
        while not done:
            obs, _, term, trunc, _ = env.step(np.asarray(policy(obs)))
            n, done = n + 1, term or trunc
        out.append(n)
    return out


def read_mp4(path):
    import imageio_ffmpeg

    gen = imageio_ffmpeg.read_frames(str(path))
    meta = next(gen)
    w, h = meta["size"]
    return np.stack([np.frombuffer(f, np.uint8).reshape(h, w, 3) for f in gen])


def test_mp4_holds_every_frame(tmp_path):
    expected = sum(n + 1 for n in lengths(bang_bang(), TASK, 2, seed=5))
    path = video.render(bang_bang(), TASK, tmp_path / "v.mp4", episodes=2, seed=5)
    assert path == tmp_path / "v.mp4"
    got = read_mp4(path)
    assert got.shape == (expected, 240, 320, 3)
    start = video.frames(bang_bang(), TASK, seed=5)
    first = next(start).astype(np.float64)
    start.close()
    assert np.mean(np.abs(got[0] - first)) < 8.0  # the start state, up to H.264's loss
    assert np.mean(np.abs(got[1] - got[0])) > np.mean(np.abs(got[0] - first))  # the cart moves


def test_gif_when_ffmpeg_is_missing(tmp_path, monkeypatch):
    from PIL import Image

    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # import fails
    expected = lengths(bang_bang(), TASK, 1, seed=0)[0] + 1
    path = video.render(bang_bang(), TASK, tmp_path / "v.mp4", fps=20)
    assert path == tmp_path / "v.gif" and not (tmp_path / "v.mp4").exists()
    with Image.open(path) as im:
        assert im.n_frames == expected


def test_show_renders_a_trained_run(tmp_path, capsys):
    res = api.train("ddpg", TASK, seed=0, budget="smoke", run_dir=tmp_path / "run", experiment="ddpg_invpendulum",
                    overrides={"loop.total_steps": 200, "loop.learning_starts": 100, "loop.eval_every": 200,
                               "loop.eval_episodes": 1, "loop.checkpoint_every": 200})
    out = tmp_path / "show.mp4"
    assert video.main(["--run", str(res.run_dir), "--out", str(out), "--episodes", "2", "--seed", "3"]) == 0
    assert capsys.readouterr().out.strip() == str(out)
    assert len(read_mp4(out)) == sum(n + 1 for n in lengths(res.policy, None, 2, seed=3))


def test_show_of_a_folder_without_a_run_is_one_error_line(tmp_path, capsys):
    from common import video

    assert video.main(["--run", str(tmp_path), "--out", str(tmp_path / "x.mp4")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: cannot load a policy from {tmp_path}: ") and "config.json" in err[0]
    assert not (tmp_path / "x.mp4").exists()
