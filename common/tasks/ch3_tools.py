"""Command line of the chapter-3 tasks: ``python -m common.tasks.ch3_tools <command>``.

Commands
--------
``calibrate [--episodes N] [--seed S] [--tasks a,b]``
    Random-agent score of every chapter-3 task beside Table 3.2's "-"
    column: the undiscounted episode return of uniform
    random actions (``common.tasks.random_score``), mean and standard
    deviation over ``N`` episodes, with the ratio ours / thesis.
``layout``
    Observation layout (blocks, sizes, meaning) of every task, as in the README.
``images [--out DIR]``
    One PNG of each task's start state (offscreen; set ``MUJOCO_GL=egl``).
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

from . import ch3
from .registry import make, random_score, spec


def calibration_table(episodes: int = 20, seed: int = 0, tasks: list[str] | None = None) -> list[dict]:
    """Rows of the calibration table (one per task)."""
    rows = []
    for name in tasks or list(ch3.TASKS):
        start = time.perf_counter()
        score = random_score(name, episodes=episodes, seed=seed)
        s = spec(name)
        thesis = ch3.TABLE_3_2_RANDOM[name]
        rows.append({
            "task": name,
            "obs": s.obs_dim,
            "act": s.act_dim,
            "horizon": s.horizon,
            "dt": s.dt,
            "scale": ch3.TASKS[name].reward_scale,
            "ours": score["return_mean"],
            "std": score["return_std"],
            "length": score["length_mean"],
            "thesis": thesis,
            "ratio": score["return_mean"] / thesis,
            "seconds": time.perf_counter() - start,
        })
    return rows


def format_table(rows: list[dict], episodes: int, seed: int) -> str:
    head = ("| task | obs | act | horizon | dt (s) | reward scale | random return (ours) "
            "| mean length | Table 3.2 \"-\" | ours / thesis |")
    lines = [head, "|" + "---|" * 10]
    for r in rows:
        lines.append(
            f"| {r['task']} | {r['obs']} | {r['act']} | {r['horizon']} | {r['dt']:g} | {r['scale']:g} "
            f"| {r['ours']:.3g} +- {r['std']:.2g} | {r['length']:.1f} | {r['thesis']:g} | {r['ratio']:.2f} |"
        )
    lines.append("")
    lines.append(
        f"{episodes} episodes per task, seed {seed}, uniform random actions "
        f"(action_space.sample()); machine: {platform.machine()} {platform.processor() or ''} "
        f"{os.cpu_count()} cores, python {platform.python_version()}, numpy {np.__version__}."
    )
    return "\n".join(lines)


def layout_text() -> str:
    out = []
    for name in ch3.TASKS:
        env = make(name, seed=0)
        out.append(f"{name} (obs {env.observation_space.shape[0]}, act {env.action_space.shape[0]}):")
        start = 0
        for block, size, doc in env.obs_fn.layout():
            out.append(f"  [{start}:{start + size}] {block}: {doc}")
            start += size
        env.close()
    return "\n".join(out)


def save_images(out_dir: str, size: int = 240) -> list[str]:
    import imageio.v3 as iio

    os.makedirs(out_dir, exist_ok=True)
    paths = []
    for name, cls in ch3.TASKS.items():
        env = cls(render_mode="rgb_array", width=size, height=size)
        env.reset(seed=0)
        # a few random steps so that dropped bodies (ant, ball) have settled
        rng = np.random.default_rng(0)
        for _ in range(3):
            env.step(rng.uniform(-0.3, 0.3, env.action_space.shape).astype(np.float32))
        frame = env.render()
        path = os.path.join(out_dir, f"ch3_{name}.png")
        iio.imwrite(path, frame)
        env.close()
        paths.append(path)
    return paths


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="python -m common.tasks.ch3_tools", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    cal = sub.add_parser("calibrate", help="random-agent scores beside Table 3.2")
    cal.add_argument("--episodes", type=int, default=20)
    cal.add_argument("--seed", type=int, default=0)
    cal.add_argument("--tasks", type=str, default="")
    sub.add_parser("layout", help="observation layout of every task")
    img = sub.add_parser("images", help="one PNG per task")
    img.add_argument("--out", type=str, default=os.path.join(os.path.dirname(__file__), "images"))
    args = parser.parse_args(argv)
    if args.command == "calibrate":
        if args.episodes < 1:
            parser.error(f"--episodes={args.episodes}, must be >= 1")
        tasks = [t for t in args.tasks.split(",") if t] or None
        rows = calibration_table(args.episodes, args.seed, tasks)
        print(format_table(rows, args.episodes, args.seed))
    elif args.command == "layout":
        print(layout_text())
    elif args.command == "images":
        for path in save_images(args.out):
            print(path)
    return 0


if __name__ == "__main__":  # pragma: no cover - CLI
    import sys

    sys.exit(main(sys.argv[1:]))
