"""Diagnosis experiments for TDM on a trained checkpoint (RESULTS.md "Diagnosis"), each seconds.

    python -m papers.tdm_iclr18.diagnose reward-share RUN_DIR     # what the L1 reward and the TD error consist of
    python -m papers.tdm_iclr18.diagnose rank RUN_DIR             # can f rank Eq. 5.8's candidates?
    python -m papers.tdm_iclr18.diagnose acting RUN_DIR           # tau schedule x extraction, action saturation
    python -m papers.tdm_iclr18.diagnose dead-units RUN_DIR       # active ReLUs of Q and pi per tau

``RUN_DIR`` is a TDM run folder (``config.json`` + ``checkpoints/``); ``--step`` picks a checkpoint (default: the
newest). ``--csv FILE`` appends the printed rows to a CSV (columns: run, step, experiment, key, value).

* ``reward-share``: on minibatches relabelled from the checkpoint's own replay exactly as training relabels them
  (:meth:`TDM.relabel`), the share of the summed L1 reward ``sum_j |r_j|`` and of the summed squared TD error
  ``sum_j (Q_j - y_j)^2`` held by each group of goal components (reacher: joint angles, joint velocities, tip xyz).
* ``rank``: at states of deterministic test episodes, Eq. 5.8's candidates (B.1.6: free joint angles within the
  limits, zero velocities, the target tip) are each scored as TDM scores them, ``r_c(f(s, pi(s, g_c, tau), g_c,
  tau))``, and each is also *played out* in the simulator: the policy conditioned on ``g_c`` runs from ``s`` for
  ``tau + 1`` steps (tau counting down, the horizon f predicts), and the true tip-to-target distance at the end is
  measured. Prints the Spearman rank correlation of score and true outcome (1: f ranks the candidates as the
  simulator does; 0: the argmax is a random candidate) and the true distances reached by the argmax candidate,
  by the average candidate, by the best candidate (an oracle) and by the episode's own full-state goal (Eq. 5.9).
  The correlation is undefined (counted in ``states_with_constant_score``) where f's tip output is the same for every
  candidate. f is fitted to ``|f - g| = reward_scale |s_T - g|``, so the predicted distance is the score over the scale.
* ``acting``: final distance of the same checkpoint under each rollout-tau schedule (``cycle``: rlkit's; the
  ``remaining`` horizon of Algorithm 4 line 4) and extraction (Eq. 5.8 / 5.9), and the fraction of action
  components at the box (|a| > 0.99).
* ``dead-units``: the fraction of each hidden layer's ReLUs that are active, for Q (critic) and pi (actor), on the
  replay's relabelled minibatches with tau set to each of 0 .. max_tau. A layer with no active unit at some tau makes
  f (or pi) a constant there: Q(s, a, g, tau) = -|b - g| gives the actor no gradient and Eq. 5.8 no ranking.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from scipy import stats

from common import runs
from common.config import ConfigError
from common.loop import action_map
from common.replay import Replay
from papers.tdm_iclr18 import goals
from papers.tdm_iclr18.evaluate import load_tdm_checkpoint

# Groups of goal components per task, for reward-share (the others: one group of all components).
GROUPS = {"reacher7dof": {"joint angles": range(0, 7), "joint velocities": range(7, 14), "tip xyz": range(14, 17)},
          **{p: {"hand xy": range(0, 2), "puck xy": range(2, 4)} for p in goals.PUSHERS}}


def _replay(arrays: dict) -> Replay:
    data = {k[len("replay/data/"):]: jnp.asarray(v) for k, v in arrays.items() if k.startswith("replay/data/")}
    return Replay(data, jnp.asarray(arrays["replay/ptr"]), jnp.asarray(arrays["replay/size"]))


def reward_share(run_dir: str, step: int | None, batches: int = 50) -> list[tuple[str, float]]:
    agent, state, task, arrays = load_tdm_checkpoint(run_dir, step=step)
    replay = _replay(arrays)
    groups = GROUPS.get(task, {"all": range(agent.lay.goal_dim)})

    @jax.jit
    def one(key):
        b = agent.relabel(replay, key)
        y = agent.td_target(state.critic_target, state.actor_target, b)
        q = agent.q_vec(state.critic, b["obs"], b["action"])
        return jnp.mean(jnp.abs(b["reward"]), 0), jnp.mean((q - y) ** 2, 0), jnp.mean(b["tau0"])

    keys = jax.random.split(jax.random.PRNGKey(0), batches)
    r, e, _ = (np.mean(np.stack(x), 0) for x in zip(*(jax.device_get(one(k)) for k in keys), strict=True))
    rows = [("replay_size", float(arrays["replay/size"])), ("mean_l1_reward", float(r.sum())),
            ("mean_sq_td_error", float(e.sum()))]
    for name, idx in groups.items():
        idx = list(idx)
        rows += [(f"reward_share[{name}]", float(r[idx].sum() / r.sum())),
                 (f"td_error_share[{name}]", float(e[idx].sum() / e.sum()))]
    return rows


def dead_units(run_dir: str, step: int | None, batches: int = 4) -> list[tuple[str, float]]:
    """Fraction of the critic's and the actor's hidden ReLUs active, per tau, on relabelled replay minibatches whose
    tau is set to each value in turn (a layer at 0 makes f, or pi, constant in its input at that tau)."""
    agent, state, task, arrays = load_tdm_checkpoint(run_dir, step=step)
    replay, lay, c = _replay(arrays), agent.lay, agent.cfg
    rows = []

    def active(params, x, extra=None, extra_at=0):
        h, out = agent.net_input(x), []
        for i, layer in enumerate(params[:-1]):
            if extra is not None and i == extra_at:
                h = jnp.concatenate([h, extra], axis=-1)
            h = jax.nn.relu(h @ layer["w"] + layer["b"][None, :])
            out.append(float(jnp.mean(h > 0)))
        return out

    bs = [agent.relabel(replay, k) for k in jax.random.split(jax.random.PRNGKey(0), batches)]
    for tau in range(agent.tdm.max_tau + 1):
        crit, act = [], []
        for b in bs:
            s, g, _ = lay.split(b["obs"])
            x = lay.join(s, g, jnp.full((s.shape[0],), float(tau)))
            crit.append(active(state.critic, x, b["action"], c.critic_action_layer))
            act.append(active(state.actor, x))
        for name, v in (("critic", np.mean(crit, 0)), ("actor", np.mean(act, 0))):
            rows += [(f"active[{name} layer {i + 1}, tau {tau}]", float(x)) for i, x in enumerate(v)]
    return rows


def _closed_loop(env, sim_state: np.ndarray, obs0: np.ndarray, cand: np.ndarray, a0: np.ndarray, tau: int,
                 policy, lay, to_env) -> np.ndarray:
    """Each candidate goal's true outcome: from ``sim_state`` take ``a0[c]``, then ``pi(s, cand[c], tau - k)`` for
    k = 1 .. tau; returns the final observation vectors (C, obs_dim). The env's own state is restored."""
    u = env.unwrapped
    backup = u.get_state()
    C = cand.shape[0]
    states, obs = [sim_state] * C, np.broadcast_to(obs0, (C, obs0.shape[0])).copy()
    a = a0
    try:
        for k in range(tau + 1):
            if k:
                x = lay.join(jnp.asarray(obs), jnp.asarray(cand), jnp.full((C,), float(tau - k)))
                a = np.asarray(policy(x))
            for c in range(C):
                u.set_state(states[c])
                o, *_ = u._raw_step(to_env(a[c]))
                states[c], obs[c] = u.get_state(), o["observation"]
    finally:
        u.set_state(backup)
    return obs


def rank(run_dir: str, step: int | None, episodes: int = 5, candidates: int = 128, every: int = 20,
         seed0: int = 10_000) -> list[tuple[str, float]]:
    """Eq. 5.8's candidate ranking against the simulator (module docstring)."""
    agent, state, task, _ = load_tdm_checkpoint(run_dir, extraction="eq_5_8", candidates=candidates, step=step)
    lay, plan = agent.lay, agent.plan
    if plan.kind != "reacher_free":
        raise ValueError(f"rank: Eq. 5.8's candidate search exists for reacher7dof only, not {task!r}")
    policy = jax.jit(lambda x: agent.policy(state.actor, x))
    score_fn = jax.jit(lambda x, g: agent.score(state.actor, state.critic, x, g))
    greedy = jax.jit(lambda x: agent.act(state, x, False)[1])
    dist = goals.task_distance(task)
    env = goals.make_env(task, seed0)
    to_env = action_map(env.action_space)
    rho, d_arg, d_mean, d_best, d_goal, d_pred = [], [], [], [], [], []
    for ep in range(episodes):
        ob, _ = env.reset(seed=seed0 + ep)
        for t in range(lay.horizon):
            x = goals.flat_obs_t(ob)
            if t % every == 0:
                s, g = jnp.asarray(ob["observation"], jnp.float32), jnp.asarray(ob["desired_goal"], jnp.float32)
                tau = agent.rollout_tau(jnp.asarray(float(t)))
                cand, xs = agent.candidates(s, g, tau, jax.random.PRNGKey(seed0 + 1000 * ep + t))
                cand = jnp.concatenate([g[None], cand])  # row 0: the episode's goal (Eq. 5.9)
                xs = jnp.concatenate([lay.join(s, g, tau)[None], xs])
                a0, score = (np.asarray(v) for v in score_fn(xs, g))
                cand, s, g, tau = np.asarray(cand), np.asarray(s), np.asarray(g), int(tau)
                final = _closed_loop(env, env.unwrapped.get_state(), s, cand, a0, tau, policy, lay, to_env)
                true = np.asarray(dist(jnp.asarray(lay.phi(final)), jnp.asarray(g)[None]))
                r = stats.spearmanr(score[1:], -true[1:]).statistic
                rho.append(float(r))
                best = 1 + int(np.argmax(score[1:]))
                d_arg.append(true[best])
                d_mean.append(true[1:].mean())
                d_best.append(true[1:].min())
                d_goal.append(true[0])
                d_pred.append(-score[best] / agent.tdm.reward_scale)  # f - g is reward_scale x (s_T - g)
            ob, _, term, trunc, _ = env.step(to_env(np.asarray(greedy(jnp.asarray(x)))))
            if term or trunc:
                break
    rho = np.asarray(rho)
    return [("states", len(rho)), ("candidates", candidates), ("states_with_constant_score", int(np.sum(~np.isfinite(rho)))),
            ("spearman_mean", float(np.nanmean(rho))), ("spearman_median", float(np.nanmedian(rho))),
            ("true_dist[argmax score]", float(np.mean(d_arg))), ("pred_dist[argmax score]", float(np.mean(d_pred))),
            ("true_dist[mean candidate]", float(np.mean(d_mean))), ("true_dist[best candidate]", float(np.mean(d_best))),
            ("true_dist[episode goal, Eq. 5.9]", float(np.mean(d_goal)))]


def acting(run_dir: str, step: int | None, episodes: int = 10, candidates: int = 1_000,
           seed0: int = 10_000) -> list[tuple[str, float]]:
    """Final distance and action saturation under each (tau schedule, extraction) on the same checkpoint."""
    rows = []
    for sched in ("cycle", "remaining"):
        for ext in ("eq_5_8", "eq_5_9"):
            try:
                agent, state, task, _ = load_tdm_checkpoint(run_dir, extraction=ext, candidates=candidates, step=step,
                                                            tau_schedule=sched)
            except ConfigError:  # Eq. 5.8 is defined for the reacher and the pusher only (B.1.6)
                if ext == "eq_5_8":
                    continue
                raise
            greedy = jax.jit(lambda x, agent=agent, state=state: agent.act(state, x, False)[1])
            env = goals.make_env(task, seed0)
            to_env = action_map(env.action_space)
            d, sat = [], []
            for ep in range(episodes):
                ob, _ = env.reset(seed=seed0 + ep)
                done, info = False, {}
                while not done:
                    a = np.asarray(greedy(jnp.asarray(goals.flat_obs_t(ob))))
                    sat.append(np.mean(np.abs(a) > 0.99))
                    ob, _, term, trunc, info = env.step(to_env(a))
                    done = term or trunc
                d.append(info["task_distance"])
            rows += [(f"final_distance[{sched}, {ext}]", float(np.mean(d))),
                     (f"final_distance_std[{sched}, {ext}]", float(np.std(d))),
                     (f"saturated_fraction[{sched}, {ext}]", float(np.mean(sat)))]
    return rows


EXPERIMENTS = {"reward-share": reward_share, "rank": rank, "acting": acting, "dead-units": dead_units}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m papers.tdm_iclr18.diagnose", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("experiment", choices=sorted(EXPERIMENTS))
    ap.add_argument("run_dir", nargs="+")
    ap.add_argument("--step", type=int, default=None, help="checkpoint step (default: the newest)")
    ap.add_argument("--csv", type=Path, default=None, help="append the rows to this CSV")
    ap.add_argument("--episodes", type=int, default=None, help="test episodes (rank: 5, acting: 10)")
    args = ap.parse_args(argv)
    out = []
    try:
        for run_dir in args.run_dir:
            kw = {"episodes": args.episodes} if args.episodes and args.experiment != "reward-share" else {}
            rows = EXPERIMENTS[args.experiment](run_dir, args.step, **kw)
            step = args.step if args.step is not None else int(runs.list_checkpoints(f"{run_dir}/checkpoints")[-1]
                                                                 .stem.split("_")[-1])
            for k, v in rows:
                print(f"{run_dir} step {step} {args.experiment}: {k} = {v:.4g}")
                out.append({"run": run_dir, "step": step, "experiment": args.experiment, "key": k, "value": v})
    except (ValueError, OSError, ConfigError, runs.CheckpointError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.csv:
        new = not args.csv.exists()
        with args.csv.open("a", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=["run", "step", "experiment", "key", "value"])
            if new:
                w.writeheader()
            w.writerows(out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
