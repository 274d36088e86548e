"""Look at the tasks.

    python -m common.tasks list
    MUJOCO_GL=egl python -m common.tasks show NAME [--out DIR] [--steps N] [--seed S] [--policy scripted]
    python -m common.tasks table [--episodes 10] [--chapter 5] [NAME ...]
    python -m common.tasks bench [--seconds 2] [NAME ...]

``show`` renders offscreen (set ``MUJOCO_GL=egl``; ``osmesa`` where there is
no GPU driver) a PNG of the start state and a GIF of a random rollout; with
``--policy scripted``, of the task's hand-written policy (``pusher2d``), and a
PNG of its last frame (``NAME_scripted_end.png``).
``table`` prints a markdown table of every task's sizes, horizon and
random-agent score (``registry.random_score``); ``bench`` prints env steps/s
beside the raw ``mj_step`` rate of the same model (``registry.bench_steps``).
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

import numpy as np

from . import bench_steps, make, names, random_score, spec


def _camera(env):
    import mujoco

    base = env.unwrapped
    if hasattr(base, "render_camera"):
        return base.render_camera()
    cam = mujoco.MjvCamera()
    mujoco.mjv_defaultFreeCamera(base.model, cam)
    return cam


POLICIES = ("random", "scripted")


def render_frames(name: str, *, seed: int = 0, steps: int = 60, width: int = 320,
                  height: int = 240, policy: str = "random") -> list[np.ndarray]:
    """RGB frames (uint8 HxWx3) of the start state and of ``steps`` actions of ``policy``: random, or the task's
    hand-written ``scripted_policy()``."""
    import mujoco

    env = make(name, seed=seed)
    base = env.unwrapped
    model = base.model
    width = min(width, int(model.vis.global_.offwidth))
    height = min(height, int(model.vis.global_.offheight))
    if policy not in POLICIES:
        raise ValueError(f"unknown policy {policy!r}; known: {list(POLICIES)}")
    if policy == "scripted" and not hasattr(base, "scripted_policy"):
        raise ValueError(f"task {name!r} has no scripted policy (pusher2d has one); use --policy random")
    scripted = base.scripted_policy() if policy == "scripted" else None
    renderer = mujoco.Renderer(model, height, width)
    frames = []
    try:
        env.reset()
        for t in range(steps + 1):
            renderer.update_scene(base.data, camera=_camera(env))
            frames.append(renderer.render().copy())
            if t == steps:
                break
            action = scripted(base) if scripted is not None else env.action_space.sample()
            _, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                env.reset()
                if scripted is not None:
                    scripted.reset()
    finally:
        renderer.close()
        env.close()
    return frames


def show(name: str, out: str, *, seed: int = 0, steps: int = 60, width: int = 320,
         height: int = 240, policy: str = "random") -> tuple[str, str]:
    """Write ``OUT/NAME.png`` (start state) and ``OUT/NAME.gif`` (random rollout); with ``policy="scripted"``,
    ``OUT/NAME_scripted.gif`` and the last frame ``OUT/NAME_scripted_end.png``."""
    import imageio.v3 as iio

    frames = render_frames(name, seed=seed, steps=steps, width=width, height=height, policy=policy)
    os.makedirs(out, exist_ok=True)
    stem = name if policy == "random" else f"{name}_{policy}"
    png = os.path.join(out, f"{name}.png")
    gif = os.path.join(out, f"{stem}.gif")
    iio.imwrite(png, frames[0])
    if policy != "random":
        iio.imwrite(os.path.join(out, f"{stem}_end.png"), frames[-1])
    fps = 1.0 / spec(name).dt if spec(name).dt > 0 else 20.0
    iio.imwrite(gif, np.stack(frames), duration=1000.0 / min(fps, 50.0), loop=0)
    return png, gif


def table(task_names: Sequence[str], episodes: int = 10, seed: int = 0) -> str:
    """Markdown table: sizes, horizon, random-agent return (mean +- std over episodes)."""
    lines = [
        "| task | ch | obs | act | goal | horizon | frame_skip x timestep | random return "
        "| random length | random final goal dist |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name in task_names:
        s = spec(name)
        score = random_score(name, episodes=episodes, seed=seed)
        goal = str(s.goal_dim) if s.goal_conditioned else "-"
        dist = score.get("final_goal_distance")
        lines.append(
            f"| {name} | {s.chapter} | {s.obs_dim} | {s.act_dim} | {goal} | {s.horizon} | "
            f"{s.frame_skip} x {s.dt / s.frame_skip:g} s | "
            f"{score['return_mean']:.4g} +- {score['return_std']:.3g} | "
            f"{score['length_mean']:.1f} | {'-' if dist is None else f'{dist:.3g}'} |"
        )
    return "\n".join(lines)


def bench_table(task_names: Sequence[str], seconds: float = 2.0) -> str:
    lines = [
        "| task | env steps/s | physics steps/s in env | raw mj_step/s | overhead |",
        "| --- | --- | --- | --- | --- |",
    ]
    for name in task_names:
        b = bench_steps(name, seconds)
        lines.append(
            f"| {name} | {b['env_steps_per_s']:.0f} | {b['env_physics_per_s']:.0f} | "
            f"{b['mj_step_per_s']:.0f} | {b['mj_step_per_s'] / b['env_physics_per_s']:.2f}x |"
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m common.tasks", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("list", help="registered task names with a one-line description")
    p_show = sub.add_parser("show", help="PNG of the start state and GIF of a random rollout")
    p_show.add_argument("name")
    p_show.add_argument("--out", default="task_images")
    p_show.add_argument("--seed", type=int, default=0)
    p_show.add_argument("--steps", type=int, default=60)
    p_show.add_argument("--width", type=int, default=320)
    p_show.add_argument("--height", type=int, default=240)
    p_show.add_argument("--policy", choices=POLICIES, default="random")
    p_table = sub.add_parser("table", help="sizes, horizon and random-agent score per task")
    p_table.add_argument("names", nargs="*")
    p_table.add_argument("--episodes", type=int, default=10)
    p_table.add_argument("--seed", type=int, default=0)
    p_table.add_argument("--chapter", type=int, choices=(3, 4, 5))
    p_bench = sub.add_parser("bench", help="env steps/s beside raw mj_step/s")
    p_bench.add_argument("names", nargs="*")
    p_bench.add_argument("--seconds", type=float, default=2.0)
    p_bench.add_argument("--chapter", type=int, choices=(3, 4, 5))
    args = parser.parse_args(argv)

    if args.command == "list":
        for name in names():
            s = spec(name)
            print(f"{name:22s} ch{s.chapter}  {s.description}")
        return 0
    if args.command == "show":
        try:
            png, gif = show(args.name, args.out, seed=args.seed, steps=args.steps,
                            width=args.width, height=args.height, policy=args.policy)
        except ValueError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        print(png)
        print(gif)
        return 0
    selected = list(args.names) or names(args.chapter)
    for name in selected:
        spec(name)  # fail early with the list of known names
    if args.command == "table":
        print(table(selected, episodes=args.episodes, seed=args.seed))
    else:
        print(bench_table(selected, seconds=args.seconds))
    return 0


if __name__ == "__main__":
    sys.exit(main())
