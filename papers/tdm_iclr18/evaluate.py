"""Evaluate a TDM run's latest checkpoint with a chosen policy extraction (Eq. 5.8 or 5.9).

    python -m papers.tdm_iclr18.evaluate runs/tdm_iclr18/fig_5_2/reacher7dof/tdm/seed0 --episodes 10
    python -m papers.tdm_iclr18.evaluate RUN_DIR --extraction eq_5_9 eq_5_8 --candidates 1000 10000

Prints the final distance to the goal (Fig. 5.2's metric; mean and std over deterministic test
episodes, seeds ``seed0 .. seed0 + episodes - 1``) for each extraction and candidate count, so the
same learned TDM can be compared under both rules of B.1.6 without retraining.
"""

from __future__ import annotations

import argparse
import sys

import jax
import jax.numpy as jnp

from common import runs
from common.loop import action_map, evaluate
from papers.tdm_iclr18 import experiments, goals


def load_tdm(run_dir: str, extraction: str | None = None, candidates: int | None = None, **tdm_overrides):
    """``(agent, state, task)`` of a TDM run folder's latest checkpoint, with the extraction (and any other
    :class:`hparams.TDMConfig` field that only changes acting, e.g. ``tau_schedule``) overridden."""
    agent, state, task, _ = load_tdm_checkpoint(run_dir, extraction, candidates, **tdm_overrides)
    return agent, state, task


def load_tdm_checkpoint(run_dir: str, extraction: str | None = None, candidates: int | None = None,
                        step: int | None = None, **tdm_overrides):
    """``(agent, state, task, arrays)``: :func:`load_tdm` of checkpoint ``step`` (None: the latest), with all the
    checkpoint's arrays (the replay under ``replay/``)."""
    cfg = runs.read_json(f"{run_dir}/config.json")
    if cfg.get("method") != "tdm":
        raise ValueError(f"{run_dir} holds a {cfg.get('method')!r} run, not a TDM run")
    tdm = {**cfg["tdm"], **tdm_overrides}
    if extraction:
        tdm["extraction"] = extraction
    if candidates:
        tdm["goal_candidates"] = candidates
    ddpg = {k: tuple(v) if isinstance(v, list) else v for k, v in cfg["agent"].items()}
    agent = experiments.make_tdm(cfg["task"], tdm, ddpg)
    if step is None:
        latest = runs.latest_checkpoint(f"{run_dir}/checkpoints")
        if latest is None:
            raise ValueError(f"{run_dir} has no checkpoint")
        arrays, _ = latest
    else:
        arrays, _ = runs.load_checkpoint(f"{run_dir}/checkpoints/ckpt_{step:012d}.json")
    template = jax.device_get(agent.init(jax.random.PRNGKey(0)))
    state = runs.unflatten_like(template, {k[len("agent/"):]: v for k, v in arrays.items() if k.startswith("agent/")})
    return agent, jax.tree_util.tree_map(jnp.asarray, state), cfg["task"], arrays


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m papers.tdm_iclr18.evaluate", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run_dir")
    ap.add_argument("--extraction", nargs="+", default=["auto"], choices=("auto", "eq_5_8", "eq_5_9"))
    ap.add_argument("--candidates", nargs="+", type=int, default=[0], help="Eq. 5.8 candidates (0: the run's)")
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--seed0", type=int, default=10_000)
    args = ap.parse_args(argv)
    try:
        for ext in args.extraction:
            for n in args.candidates:
                agent, state, task = load_tdm(args.run_dir, ext, n or None)
                greedy = jax.jit(lambda st, x, agent=agent: agent.act(st, x, False)[1])
                env = goals.make_env(task, args.seed0)
                _, d = evaluate(env, greedy, state, args.episodes, args.seed0, action_map(env.action_space),
                                goals.flat_obs_t)
                print(f"{task} {agent.plan.kind} ({ext}, {agent.tdm.goal_candidates} candidates): final distance "
                      f"{d.mean():.4f} ± {d.std():.4f} over {args.episodes} episodes")
    except (ValueError, OSError, runs.CheckpointError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
