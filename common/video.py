"""Videos of a policy's test episodes.

    python -m common.video --run RUN_DIR --out FILE.mp4 [--episodes N] [--seed S] [--step K]

:func:`render` runs the episodes :func:`common.api.evaluate` runs (episode ``i`` reset with seed
``seed + i``, in the policy's own env) and films them with MuJoCo's offscreen renderer
(``mujoco.Renderer`` on the env's model and data, from the task's ``render_camera()``). An episode
of ``T`` steps gives ``T + 1`` frames: its start state, then the state after each step.

Files: MP4 (H.264) for a ``.mp4`` path, through imageio-ffmpeg (requirements/base.txt), which ships
its own ffmpeg; where it is not installed a GIF is written instead (same name, ``.gif``). A ``.gif``
path writes a GIF (imageio with pillow; pillow merges identical consecutive frames).

Offscreen OpenGL: ``MUJOCO_GL`` must name a headless backend before mujoco is imported. This module
sets ``egl`` when it is unset (as the Makefile, the Dockerfile and verify/conftest.py do); EGL works
without a display or GPU through Mesa's software renderer (Debian packages libegl1, libegl-mesa0
and libgl1-mesa-dri; ``MUJOCO_GL=osmesa`` needs libosmesa6 instead).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported (by common.api below)

import argparse  # noqa: E402
import sys  # noqa: E402
import warnings  # noqa: E402
from collections.abc import Callable, Iterator  # noqa: E402
from pathlib import Path  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from common import api, runs  # noqa: E402


def frames(policy: Callable, task: str | None = None, episodes: int = 1, seed: int = 0, width: int = 320,
           height: int = 240) -> Iterator[np.ndarray]:
    """RGB frames (uint8, ``height x width x 3``) of ``episodes`` episodes of ``policy`` (``task`` as in
    :func:`common.api.policy_env`): per episode its start state and the state after each step."""
    env = api.policy_env(policy, task, seed)
    base = env.unwrapped
    renderer = mujoco.Renderer(base.model, min(height, base.model.vis.global_.offheight),
                               min(width, base.model.vis.global_.offwidth))
    camera = base.render_camera()
    try:
        for i in range(episodes):
            obs, _ = env.reset(seed=seed + i)
            done = False
            while True:
                renderer.update_scene(base.data, camera=camera)
                yield renderer.render().copy()
                if done:
                    break
                obs, _, term, trunc, _ = env.step(np.asarray(policy(obs)))
                done = term or trunc
    finally:
        renderer.close()
        env.close()


def render(policy: Callable, task: str | None, path: str | Path, episodes: int = 1, seed: int = 0,
           fps: float | None = None, width: int = 320, height: int = 240) -> Path:
    """Write a video of :func:`frames` to ``path`` at ``fps`` frames per second (None: the task's real time,
    one frame per env step of ``dt`` seconds); returns the path written (a ``.gif`` in place of an ``.mp4``
    when imageio-ffmpeg is missing)."""
    if episodes < 1:
        raise ValueError(f"episodes = {episodes}: need at least 1")
    path = Path(path)
    env = api.policy_env(policy, task, seed)
    fps = fps or 1.0 / env.unwrapped.dt
    env.close()
    if path.suffix.lower() == ".mp4":
        try:
            import imageio_ffmpeg
        except ImportError:
            path = path.with_suffix(".gif")
            print(f"note: imageio-ffmpeg is not installed; writing a GIF, {path}", file=sys.stderr)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".mp4":
        writer = None
        for f in frames(policy, task, episodes, seed, width, height):
            if writer is None:
                writer = imageio_ffmpeg.write_frames(str(path), (f.shape[1], f.shape[0]), fps=fps, codec="libx264")
                with warnings.catch_warnings():  # JAX warns of any fork; this child execs ffmpeg at once
                    warnings.filterwarnings("ignore", "os.fork", RuntimeWarning)
                    writer.send(None)  # starts ffmpeg
            writer.send(np.ascontiguousarray(f))
        writer.close()
    else:
        import imageio.v3 as iio

        iio.imwrite(path, np.stack(list(frames(policy, task, episodes, seed, width, height))),
                    duration=1000.0 / fps, loop=0)
    return path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m common.video", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", required=True, help="a run folder (config.json and checkpoints/)")
    ap.add_argument("--out", required=True, help="the video file: .mp4 or .gif")
    ap.add_argument("--episodes", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0, help="episode i resets with seed SEED + i")
    ap.add_argument("--step", type=int, default=None, help="the checkpoint's step (default: the latest)")
    ap.add_argument("--fps", type=float, default=None, help="default: the task's real time")
    args = ap.parse_args(argv)
    if args.episodes < 1:
        ap.error(f"--episodes must be >= 1, got {args.episodes}")
    try:
        policy = api.load_policy(args.run, args.step)
    except (OSError, ValueError, KeyError, runs.RunError) as e:  # as `evaluate` reports it
        print(f"error: cannot load a policy from {args.run}: {e}", file=sys.stderr)
        return 2
    out = render(policy, None, args.out, args.episodes, args.seed, args.fps)
    print(out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
