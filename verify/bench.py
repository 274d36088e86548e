"""Speed benchmark of the off-policy stack (``make bench`` = ``python -m verify.bench``).

A benchmark, not a test: nothing here asserts a timing, and pytest does not collect this file.
Every rate is printed beside a baseline measured in the same run on the same machine:

1. ``loop``   DDPG on HalfCheetah-v5 (presets ``ch5`` and ``cleanrl``): env steps/s of the full
              training loop (:func:`common.loop.run`) after learning starts, the compiled update
              scan timed on its own (updates/s, us/update, FLOPs, GFLOP/s), the raw ``mj_step``
              rate of the same model, and the share of loop wall time spent outside updates.
2. ``matmul`` float32 matmul throughput at the updates' own shapes: a jitted ``lax.scan`` chain
              of ``(batch x H) @ (H x H)`` products (and 4 independent chains, which the cores
              can run side by side), timed in rounds interleaved with the update kernels so that
              their ratio (the kernel's share) sees the same machine load.
3. (with ``cleanrl``) the speed targets: >= 1.8x the env steps/s of CleanRL's JAX DDPG
              script, and an update kernel at >= 80% of the matmul throughput; and what fusing
              the updates of k env steps (``LoopConfig(update_every=k)``) buys.
4. ``tasks``  every registered task: env steps/s beside the raw ``mj_step`` rate of its model.
5. ``ch3``    chapter 3's NAF and DDPG (I = 5, 2x200 nets) on the chapter's reacher: loop env
              steps/s, us per update of each update scan, and the task's own stepping rate.
6. ``ch5``    chapter 5's TDM (at the task preset, I = 25 with 10,000 Eq. 5.8 goal candidates, and
              at the local budget, I = 5 with 1,000), DDPG (preset ch5, I = 1) and the model-based
              baseline (I = 1, 512x15 random shooting) on the 7-DoF reacher: loop env steps/s, us
              per update of each update scan, and ms per action choice (``agent.act`` alone).
7. ``ch4``    chapter 4's batch loop on HalfCheetah-v5 at Table 4.2's settings (batch 5,000, 5,000
              critic steps per iteration): seconds per policy iteration split into sampling,
              critic fitting and the TRPO step for TRPO, Q-Prop and IPG-nu=0.2 (beta != pi),
              beside the env-alone time of 5,000 steps and the us per critic Adam step.
7b. ``ch3mb`` chapter 3's Algorithm 2 on the single-target reacher: time per env step of plain NAF
              (model-based settings) vs imagination rollouts under the true and the TVLG model; and
              one TVLG refit (5 episodes) plain vs under the GMM prior (20 episodes), with each
              fit's one-step error on the next 5 episodes.
8. ``ilqg``   one time step of iLQG's expansion on the true dynamics (cartpole, reacher, gripper,
              cheetah): dynamics Jacobians and the reward expansion, chained vs differencing whole
              simulator steps, beside one ``simulate`` step; and one whole 10-iteration plan on the
              single-target reacher with each expansion.

Medians over interleaved repeats keep the numbers usable on a shared machine; the load average
is printed with the machine line. Threads: with jax 0.10.2 the XLA_FLAGS thread options
(``--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1``) leave the CPU client's
thread pool as it is; the process's CPU affinity sets it (``taskset -c 0 python -m verify.bench``
measures one core).

    python -m verify.bench                       # everything, both presets (~4 minutes on 2 cores, + ch5)
    python -m verify.bench --quick               # smoke check (~1 minute, + ch5)
    python -m verify.bench --sections ch4          # chapter 4 alone (~2 minutes)
    python -m verify.bench --sections ilqg         # iLQG expansions and plans (~1 minute)
    python -m verify.bench --sections ch5 --quick  # chapter 5 alone (~2.5 CPU-minutes: 3-5 minutes on 2 busy cores)
    python -m verify.bench --preset cleanrl --sections loop --out bench.json
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import os
import platform
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np

from common import runs, tasks
from common.config import replace
from common.ddpg import DDPG, ddpg_config
from common.experiments import METRIC_NAMES
from common.loop import LoopConfig, flat_obs, run
from common.replay import replay_init, transition_spec

TASK = "HalfCheetah-v5"
PRESETS = ("ch5", "cleanrl")
SECTIONS = ("loop", "matmul", "tasks", "ch3", "ch5", "ch4", "ch3mb", "ilqg")
# CleanRL's ddpg_continuous_action_jax.py on HalfCheetah, its default settings, 2 cores of this
# machine: 214-240 env steps/s after learning starts (measured earlier, in a separate run).
CLEANRL_REF_SPS = (214.0, 240.0)
TARGET_SPEEDUP = 1.8  # the speed target: >= 1.8x CleanRL's env steps/s (checked against the faster 240)
TARGET_MATMUL_SHARE = 0.80  # the speed target: update kernel >= 80% of the small-matrix matmul throughput
LARGE_MATMUL = (1024, 1024)  # a large product, for scale: near the machine's peak matmul rate
PARALLEL = 4  # independent chains in the "throughput" variant of the matmul chain


@dataclass(frozen=True)
class Durations:
    loop_steps: int  # env steps timed after learning starts
    learning_starts: int
    rounds: int  # interleaved repeats of the kernel / matmul timings (medians are printed)
    scan_updates: int  # updates per timed call of the update scan
    chain: int  # products per timed call of the matmul chain
    task_seconds: float  # per task, split between env.step and mj_step (common.tasks.bench_steps)
    mj_seconds: float  # raw mj_step rate of HalfCheetah beside the loop, per repeat
    # section ch5 (the TDM preset acts at a few env steps/s, so its loops are shorter)
    ch5_learning_starts: int = 200  # env steps before learning starts (a multiple of reacher7dof's H = 100)
    ch5_steps: int = 500  # env steps timed: DDPG, TDM at the local budget, model-based
    ch5_preset_steps: int = 60  # env steps timed: TDM (I = 25)
    ch4_iterations: int = 5  # section ch4: policy iterations of 5,000 steps per method (the first, compiling, is dropped)
    ch3mb_steps: int = 300  # section ch3mb: env steps timed per Algorithm 2 variant, after imagination starts


DEFAULT = Durations(loop_steps=3_000, learning_starts=1_000, rounds=7, scan_updates=32, chain=64,
                    task_seconds=0.8, mj_seconds=0.6, ch5_learning_starts=200, ch5_steps=500, ch5_preset_steps=60,
                    ch4_iterations=5, ch3mb_steps=300)
QUICK = Durations(loop_steps=500, learning_starts=1_000, rounds=3, scan_updates=8, chain=16,
                  task_seconds=0.2, mj_seconds=0.2, ch5_learning_starts=100, ch5_steps=100, ch5_preset_steps=20,
                  ch4_iterations=3, ch3mb_steps=100)


def _progress(msg: str) -> None:
    print(f"[bench] {msg}", file=sys.stderr, flush=True)


# ----------------------------------------------------------------------------- machine
def machine() -> dict:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    vers = {"python": platform.python_version()}
    for pkg in ("jax", "jaxlib", "numpy", "optax", "mujoco", "gymnasium"):
        try:
            vers[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            vers[pkg] = None
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return {"cpu": cpu, "cores": os.cpu_count(), "usable_cores": usable,
            "load_avg_1m": round(os.getloadavg()[0], 2) if hasattr(os, "getloadavg") else None,
            "xla_flags": os.environ.get("XLA_FLAGS", ""), "jax_backend": jax.default_backend(), "versions": vers}


def machine_line(m: dict) -> str:
    v = " ".join(f"{k} {x}" for k, x in m["versions"].items())
    return (f"machine: {m['cpu']}, {m['cores']} cores ({m['usable_cores']} usable), load avg {m['load_avg_1m']} "
            f"at start | XLA_FLAGS={m['xla_flags'] or '(unset)'} | jax backend {m['jax_backend']} | {v}")


# ----------------------------------------------------------------------------- timing helpers
def _time_call(fn, *args) -> float:
    t = time.perf_counter()
    jax.block_until_ready(fn(*args))
    return time.perf_counter() - t


def _median(xs) -> float:
    return float(np.median(np.asarray(xs, np.float64)))


def matmul_chain(batch: int, width: int, n: int, parallel: int = 1):
    """A jitted ``lax.scan`` of ``n`` steps ``h <- h @ W`` with ``h`` (batch x width), on ``parallel`` chains.

    One chain has a single product in flight (latency-bound); independent chains let XLA run
    products side by side on the cores, as the update's independent products can.
    """
    w = jnp.asarray(np.linalg.qr(np.random.default_rng(0).standard_normal((width, width)))[0], jnp.float32)
    hs = tuple(jnp.asarray(np.random.default_rng(1 + i).standard_normal((batch, width)), jnp.float32)
               for i in range(parallel))

    @jax.jit
    def chain(hs, w):  # orthogonal W keeps |h| fixed: no overflow or denormals along the chain
        return jax.lax.scan(lambda c, _: (tuple(h @ w for h in c), None), hs, None, length=n)[0]

    return (lambda: chain(hs, w)), 2.0 * batch * width * width * n * parallel


def _agent_dims(agent) -> tuple[int, int]:
    """(replay obs row size, action size) of an agent: its ``obs_dim, act_dim`` (DDPG, NAF, TDM) or
    its layout's ``[s | g | t]`` size (the chapter-5 model-based baseline, which has no obs_dim)."""
    if hasattr(agent, "obs_dim"):
        return agent.obs_dim, agent.act_dim
    return agent.lay.in_dim, agent.lay.act_dim


def update_scan(agent, n: int):
    """An agent's compiled update scan on its own: ``n`` updates with minibatch sampling inside, state donated.

    The same computation as the loop's update call (common.loop.make_step_fns), minus its metric
    sums and finiteness check, on a replay full of random transitions. (For the chapter-5 agents,
    whose rows are ``[s | g | t]``, ``t`` is random too: TDM's future-goal sampler clips the
    episode end it implies to the valid range, which is all the timing needs.)
    """
    obs_dim, act_dim = _agent_dims(agent)
    spec = transition_spec(obs_dim, act_dim)
    cap, rng = 100_000, np.random.default_rng(0)
    data = {k: rng.standard_normal((cap, *shape)) for k, (shape, _) in spec.items()}
    data["action"] = rng.uniform(-1.0, 1.0, (cap, act_dim))
    data["terminated"] = (rng.uniform(size=cap) < 1e-3).astype(np.float64)  # 0/1 flags: a stable TD target
    data["truncated"] = (rng.uniform(size=cap) < 1e-3).astype(np.float64)
    rb = replay_init(spec, 1)._replace(data={k: jnp.asarray(data[k], dtype) for k, (_, dtype) in spec.items()},
                                       size=jnp.asarray(cap, jnp.int32))

    def scan(state, key):
        key, sub = jax.random.split(key)
        batches = jax.vmap(lambda k: agent.sample(rb, k))(jax.random.split(sub, n))
        return jax.lax.scan(agent.update, state, batches)[0], key

    scan_j = jax.jit(scan, donate_argnums=(0, 1))
    box = {"state": agent.init(jax.random.PRNGKey(0)), "key": jax.random.PRNGKey(1)}

    def call():
        box["state"], box["key"] = scan_j(box["state"], box["key"])
        return box["state"]

    return call, agent


class Kernels:
    """Update scans and matmul chains, compiled once and timed in interleaved rounds.

    A round times every requested item once, back to back, so ratios of items taken from the
    same round (the update against the matmul chain at its shape) see the same machine load.
    """

    def __init__(self, dur: Durations, obs_dim: int, act_dim: int):
        self.dur, self.obs_dim, self.act_dim = dur, obs_dim, act_dim
        self.items: dict[str, tuple] = {}  # key -> (call, flops per call, updates or products per call, agent)
        self.times: dict[str, list[float]] = {}
        self.tagged: dict[str, dict[str, list[float]]] = {}  # tag -> key -> times of rounds given that tag

    def add_update(self, preset: str) -> str:
        return self.add_agent(f"update:{preset}", DDPG(ddpg_config(preset), self.obs_dim, self.act_dim))

    def add_agent(self, key: str, agent) -> str:
        """The update scan of any agent with ``update_flops()`` (DDPG, NAF, TDM, model-based), under ``key``."""
        if key not in self.items:
            call, agent = update_scan(agent, self.dur.scan_updates)
            self.items[key] = (call, agent.update_flops() * self.dur.scan_updates, self.dur.scan_updates, agent)
        return key

    def add_act(self, key: str, agent, obs: np.ndarray) -> str:
        """One exploring action choice, ``agent.act(state, obs, True)`` jitted with the state donated (as
        the loop's act call), on one network input ``obs``; timed like a matmul item (1 call, no FLOPs)."""
        if key not in self.items:
            act_j = jax.jit(lambda st, o: agent.act(st, o, True), donate_argnums=0)
            box = {"state": agent.init(jax.random.PRNGKey(0))}
            x = jnp.asarray(obs, jnp.float32)

            def call():
                box["state"], a = act_j(box["state"], x)
                return a

            self.items[key] = (call, 0.0, 1, None)
        return key

    def add_matmul(self, batch: int, width: int, parallel: int = 1) -> str:
        key = f"matmul:{batch}x{width}" + (f"x{parallel}" if parallel > 1 else "")
        if key not in self.items:
            n = self.dur.chain if (batch, width) != LARGE_MATMUL else max(2, self.dur.chain // 16)
            call, flops = matmul_chain(batch, width, max(2, n // parallel), parallel)
            self.items[key] = (call, flops, max(2, n // parallel) * parallel, None)
        return key

    def rounds(self, keys: list[str], n: int, tag: str = "") -> None:
        for k in keys:
            if k not in self.times:  # first use: compile and warm up
                self.times[k] = []
                for _ in range(2):
                    _time_call(self.items[k][0])
        for _ in range(n):
            for k in keys:
                t = _time_call(self.items[k][0])
                self.times[k].append(t)
                if tag:
                    self.tagged.setdefault(tag, {}).setdefault(k, []).append(t)

    def summary(self, key: str, tag: str = "") -> dict:
        _, flops, n, agent = self.items[key]
        ts = self.tagged[tag][key] if tag else self.times[key]
        med = _median(ts)
        rec = {"seconds_per_call": med, "per_call": n, "gflops": flops / med / 1e9, "rounds": len(ts),
               "gflops_rounds": [flops / t / 1e9 for t in ts]}
        if agent is not None:
            rec.update(us_per_update=med / n * 1e6, updates_per_s=n / med, flops_per_update=agent.update_flops(),
                       batch=agent.cfg.batch_size,
                       hidden=list(getattr(agent.cfg, "critic_hidden", None) or agent.cfg.hidden))
        else:
            rec["us_per_product"] = med / n * 1e6
        return rec

    def all(self) -> dict:
        return {k: self.summary(k) for k in self.times}


def xla_flops_ratio(preset: str, obs_dim: int, act_dim: int) -> float:
    """XLA's FLOP count of the compiled update over :meth:`DDPG.update_flops`, both with policy_delay 1.

    (XLA's cost analysis counts both branches of the policy-delay ``lax.cond``, so the check uses
    the variant without it; its count also includes the elementwise work: Adam, ReLU, Polyak.)
    """
    agent = DDPG(ddpg_config(preset, policy_delay=1), obs_dim, act_dim)
    state = agent.init(jax.random.PRNGKey(0))
    batch = agent.sample(replay_init(transition_spec(obs_dim, act_dim), 1), jax.random.PRNGKey(1))
    cost = jax.jit(agent.update).lower(state, batch).compile().cost_analysis()
    cost = cost[0] if isinstance(cost, (list, tuple)) else cost
    return float(cost.get("flops", float("nan"))) / agent.update_flops()


def _shape_of(preset: str) -> tuple[int, int]:
    c = ddpg_config(preset)
    return c.batch_size, max(*c.actor_hidden, *c.critic_hidden)


def kernel_share(kern: Kernels, preset: str, parallel: int = 1) -> tuple[float, float]:
    """(ratio of medians, median of per-round ratios) of the update's GFLOP/s to a matmul chain at its shape."""
    key = "matmul:{}x{}".format(*_shape_of(preset)) + (f"x{parallel}" if parallel > 1 else "")
    u, m = kern.summary(f"update:{preset}"), kern.summary(key)
    rounds = [x / y for x, y in zip(u["gflops_rounds"], m["gflops_rounds"], strict=True)]
    return u["gflops"] / m["gflops"], _median(rounds)


# ----------------------------------------------------------------------------- full loop
class _StepClock(gym.Wrapper):
    """Records ``perf_counter`` after every training-env step (one list append: negligible)."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.times: list[float] = []

    def step(self, action):
        out = self.env.step(action)
        self.times.append(time.perf_counter())
        return out


def bench_loop(preset: str, dur: Durations, update_every: int = 1, seed: int = 0, agent=None, task: str = TASK,
               metric_names: tuple[str, ...] = METRIC_NAMES, make_env_fn=None, obs_fn=flat_obs,
               warmup: int = 100, eval_steps: int | None = None) -> dict:
    """Env steps/s of :func:`common.loop.run` with DDPG ``preset`` (or ``agent``) on ``task`` after learning starts.

    The timed window starts ``warmup`` steps after learning starts and ends at the last training
    step. ``learning_starts`` is a multiple of the task's horizon (HalfCheetah's 1000-step
    episodes), so both update calls (at the boundary at ``learning_starts`` and inside the next
    episode, one step later) compile before the window opens. The window holds everything the loop
    does per step (env.step, store, the update/act call, device_get, episode resets and boundary
    calls); the single evaluation (1 episode; cut to ``eval_steps`` steps if given) and the final
    checkpoint come after the last step, outside it.

    ``make_env_fn(seed)`` builds the env (default ``tasks.make(task, seed=seed)``; the training env
    is wrapped in a step clock either way) and ``obs_fn`` is the loop's network input
    (default ``common.loop.flat_obs``): chapter 5's TDM and model-based baseline pass
    ``goals.make_env`` and ``goals.flat_obs_t``.
    """
    agent = agent or DDPG(ddpg_config(preset), tasks.spec(task).obs_dim, tasks.spec(task).act_dim)
    if dur.learning_starts % tasks.spec(task).horizon:
        raise ValueError(f"learning_starts={dur.learning_starts} must be a multiple of {task}'s horizon "
                         f"{tasks.spec(task).horizon} (so no update call compiles inside the timed window)")
    start = dur.learning_starts + warmup
    total = start + dur.loop_steps
    cfg = replace(LoopConfig(), {"total_steps": total, "learning_starts": dur.learning_starts, "eval_every": total,
                                 "eval_episodes": 1, "checkpoint_every": total, "update_every": update_every,
                                 "progress_every_s": 0.0})
    clocks = []

    def make_env(s: int) -> gym.Env:
        env = make_env_fn(s) if make_env_fn is not None else tasks.make(task, seed=s)
        if s == seed:  # the training env (the eval env gets another seed)
            env = _StepClock(env)
            clocks.append(env)
        elif eval_steps is not None:
            env = gym.wrappers.TimeLimit(env, max_episode_steps=eval_steps)
        return env

    with tempfile.TemporaryDirectory(prefix="bench_loop_") as d:
        t0 = time.perf_counter()
        run(agent, make_env, cfg, Path(d) / "run", seed, {"task": task, "method": type(agent).__name__,
                                                          "preset": preset, "agent": agent.cfg, "budget": "bench"},
            metric_names, obs_fn=obs_fn)
        wall = time.perf_counter() - t0
    ts = np.asarray(clocks[0].times)
    window = ts[total - 1] - ts[start - 1]
    chunk = 250 if dur.loop_steps >= 1000 else 100 if dur.loop_steps >= 300 else max(1, dur.loop_steps // 3)
    chunks = [chunk / (ts[i + chunk - 1] - ts[i - 1]) for i in range(start, total - chunk + 1, chunk)]
    return {"preset": preset, "update_every": update_every, "env_steps_timed": total - start,
            "env_steps_per_s": (total - start) / window, "window_s": float(window),
            "env_steps_per_s_chunks": [float(c) for c in chunks], "chunk_steps": chunk, "updates_per_env_step": agent.cfg.updates_per_step,
            "run_wall_s": wall}


def raw_mj_rate(dur: Durations, repeats: int = 3) -> dict:
    rs = [tasks.bench_steps(TASK, seconds=2 * dur.mj_seconds) for _ in range(repeats)]
    return {k: _median([r[k] for r in rs]) for k in rs[0]}


def timed_loop(preset: str, dur: Durations, kern: Kernels, update_every: int = 1) -> dict:
    """:func:`bench_loop` between kernel rounds and raw mj_step timings (half before, half after).

    ``share_outside_updates`` uses the update kernel timed right around this loop, so both see
    about the same machine load.
    """
    keys = [kern.add_update(preset), kern.add_matmul(*_shape_of(preset)), kern.add_matmul(*_shape_of(preset), PARALLEL)]
    tag = f"{preset}/update_every={update_every}"
    kern.rounds(keys, (dur.rounds + 1) // 2, tag)
    mj_before = raw_mj_rate(dur)
    _progress(f"loop {preset} (update_every={update_every}) on {TASK}: {dur.learning_starts} steps before "
              f"learning starts, {dur.loop_steps} timed")
    lp = bench_loop(preset, dur, update_every=update_every)
    mj_after = raw_mj_rate(dur)
    kern.rounds(keys, dur.rounds // 2, tag)
    k = kern.summary(keys[0], tag)
    upd_s = k["us_per_update"] * 1e-6 * lp["updates_per_env_step"] * lp["env_steps_timed"]
    _progress(f"loop {preset} (update_every={update_every}): {lp['env_steps_per_s']:.0f} env steps/s")
    return {**lp, "kernel_around_loop": k,
            "mj_step_per_s": _median([mj_before["mj_step_per_s"], mj_after["mj_step_per_s"]]),
            "env_only_steps_per_s": _median([mj_before["env_steps_per_s"], mj_after["env_steps_per_s"]]),
            "frame_skip": mj_before["frame_skip"], "share_outside_updates": 1.0 - upd_s / lp["window_s"]}


# ----------------------------------------------------------------------------- chapter 3
CH3_TASK = "reacher"  # a Table 3.1 domain (100-step episodes, 3 actions)


def ch3_agents() -> dict:
    """NAF (defaults: 3x 2x200 ReLU, batch 64, I = 5) and the chapter's DDPG (preset ch3 at the same sweep point)."""
    from papers.naf_icml16 import hparams
    from papers.naf_icml16.naf import NAF

    sp = tasks.spec(CH3_TASK)
    ddpg = ddpg_config(hparams.DDPG_PRESET, **hparams.ddpg_overrides(*hparams.default_point()))
    return {"naf": NAF(hparams.NAFConfig(), sp.obs_dim, sp.act_dim), "ddpg": DDPG(ddpg, sp.obs_dim, sp.act_dim)}


def ch3_section(dur: Durations) -> dict:
    """Chapter 3 training throughput: NAF vs DDPG loops at I = 5 on ``CH3_TASK``, kernels interleaved."""
    from papers.naf_icml16.experiments import METRIC_NAMES as NAF_METRICS

    agents = ch3_agents()
    sp = tasks.spec(CH3_TASK)
    kern = Kernels(dur, sp.obs_dim, sp.act_dim)
    keys = {m: kern.add_agent(f"update:ch3-{m}", a) for m, a in agents.items()}
    out = {}
    for m, a in agents.items():
        kern.rounds(list(keys.values()), (dur.rounds + 1) // 2, m)
        _progress(f"ch3 loop {m} on {CH3_TASK} (I = {a.cfg.updates_per_step})")
        lp = bench_loop("ch3", dur, agent=a, task=CH3_TASK, metric_names=NAF_METRICS if m == "naf" else METRIC_NAMES)
        kern.rounds(list(keys.values()), dur.rounds // 2, m)
        out[m] = {**lp, "kernel_around_loop": kern.summary(keys[m], m)}
    env = tasks.bench_steps(CH3_TASK, seconds=2 * dur.mj_seconds)
    for m in agents:
        out[m]["kernel"] = kern.summary(keys[m])
        out[m]["env_only_steps_per_s"] = env["env_steps_per_s"]
    return out


def _cells(res: dict, cols: list) -> Callable[[Callable[[dict], str]], list[str]]:
    """``g(f)``: one table row's cells, ``f(res[c])`` for each column ``c`` of ``cols``."""
    return lambda f: [f(res[c]) for c in cols]


def _chunks_cell(r: dict, digits: int = 0) -> str:
    """The loop's env steps/s over its chunks: median (min-max)."""
    c = r["env_steps_per_s_chunks"]
    return f"{_median(c):.{digits}f} ({min(c):.{digits}f}-{max(c):.{digits}f})"


def print_ch3(res: dict) -> None:
    ms = list(res)
    g = _cells(res, ms)
    rows = [
        ["networks, batch", *g(lambda r: f"{r['kernel']['hidden']}, {r['kernel']['batch']}")],
        ["updates per env step (I)", *g(lambda r: f"{r['updates_per_env_step']}")],
        ["env steps/s, full loop after learning starts", *g(lambda r: f"{r['env_steps_per_s']:.0f}")],
        [f"  same, {next(iter(res.values()))['chunk_steps']}-step chunks: median (min-max)",
         *g(_chunks_cell)],
        ["us per update, update scan alone", *g(lambda r: f"{r['kernel']['us_per_update']:.0f}")],
        ["FLOPs per update (update_flops)", *g(lambda r: f"{r['kernel']['flops_per_update'] / 1e6:.1f} M")],
        ["achieved GFLOP/s, update scan", *g(lambda r: f"{r['kernel']['gflops']:.1f}")],
        [f"env steps/s, {CH3_TASK} alone (random actions)", *g(lambda r: f"{r['env_only_steps_per_s']:.0f}")],
    ]
    ratio = res["naf"]["env_steps_per_s"] / res["ddpg"]["env_steps_per_s"] if {"naf", "ddpg"} <= set(res) else float("nan")
    print(_table(f"5. Chapter 3: NAF vs DDPG training loops on {CH3_TASK} at I = 5 (thesis 3.3)", ["", *ms], rows,
                 note=f"NAF / DDPG env steps/s: {ratio:.2f}x (same loop, same machine, measured one after the other)."),
          flush=True)


# ----------------------------------------------------------------------------- chapter 5
CH5_TASK = "reacher7dof"  # Fig. 5.2's 7-DoF reacher (100-step episodes, 7 actions, Eq. 5.8 goal choice)
CH5_WARMUP = 20  # loop steps after learning starts before the window (the update calls compile in the first 2)
CH5_EVAL_STEPS = 1  # the loop's closing evaluation, cut short (outside the window; the TDM preset acts slowly)
CH5_NAMES = {"tdm-preset": "TDM (preset, Eq. 5.9)", "tdm-eq58": "TDM (Eq. 5.8)", "ddpg": "DDPG", "model-based": "model-based"}


def ch5_agents(norm_rollouts: int) -> dict:
    """TDM at the task preset (I = 25, Eq. 5.9: the reacher's default, README "Departures") and with the thesis's
    Eq. 5.8 (I = 25, 10,000 candidates),
    DDPG preset ch5 (I = 1) on the plain ``[s | g]`` input, and the model-based baseline (I = 1, B.1.4's
    512 x 15 random shooting) with ``norm_rollouts`` normalization rollouts."""
    from papers.tdm_iclr18 import goals
    from papers.tdm_iclr18.experiments import make_tdm
    from papers.tdm_iclr18.mb import ModelBased, mb_config

    lay = goals.layout(CH5_TASK)
    probe = tasks.make(CH5_TASK, seed=0)
    ddpg_obs = flat_obs(probe.reset(seed=0)[0]).shape[0]  # [s | g], as common.experiments.run_ddpg
    probe.close()
    return {"tdm-preset": make_tdm(CH5_TASK),
            "tdm-eq58": make_tdm(CH5_TASK, {"extraction": "eq_5_8"}),
            "ddpg": DDPG(ddpg_config("ch5"), ddpg_obs, lay.act_dim),
            "model-based": ModelBased(mb_config(norm_rollouts=norm_rollouts), lay)}


def ch5_section(dur: Durations) -> dict:
    """Chapter 5 training throughput on ``CH5_TASK``: TDM (preset, local) vs DDPG vs model-based loops,
    update scans and action choices timed in rounds interleaved with the loops."""
    from papers.tdm_iclr18 import goals
    from papers.tdm_iclr18.experiments import TDM_METRICS
    from papers.tdm_iclr18.mb import METRIC_NAMES as MB_METRICS

    sp = tasks.spec(CH5_TASK)
    ls = dur.ch5_learning_starts
    if ls < sp.horizon or ls % sp.horizon:
        raise ValueError(f"ch5_learning_starts={ls} must be a positive multiple of {CH5_TASK}'s horizon {sp.horizon}")
    # The model-based agent's normalization statistics come from the replay's first N = norm_rollouts * H
    # rows (ModelBased.sample). mb.run_mb makes those rows random-action rollouts (random_steps =
    # learning_starts = N, 2,000 on reacher7dof); the bench keeps random_steps 0 and the Durations'
    # learning_starts, with norm_rollouts = learning_starts / H so that N = learning_starts: the rows
    # exist when the updates start. (They come from the shooting policy, not random actions: that
    # changes what the model learns, not what a step costs.)
    agents = ch5_agents(ls // sp.horizon)
    probe = goals.make_env(CH5_TASK, 0)
    obs, _ = probe.reset(seed=0)
    probe.close()
    metrics = {"tdm-preset": TDM_METRICS, "tdm-eq58": TDM_METRICS, "ddpg": METRIC_NAMES, "model-based": MB_METRICS}
    kern = Kernels(dur, sp.obs_dim, sp.act_dim)  # (its obs/act sizes serve add_update only, unused here)
    upd = {m: kern.add_agent(f"update:ch5-{m}", a) for m, a in agents.items()}
    act = {m: kern.add_act(f"act:ch5-{m}", a, flat_obs(obs) if m == "ddpg" else goals.flat_obs_t(obs))
           for m, a in agents.items()}
    items = [*upd.values(), *act.values()]
    out = {}
    for m, a in agents.items():
        kern.rounds(items, (dur.rounds + 1) // 2, m)
        d = dataclasses.replace(dur, learning_starts=ls,
                                loop_steps=dur.ch5_preset_steps if m.startswith("tdm") else dur.ch5_steps)
        _progress(f"ch5 loop {m} on {CH5_TASK} (I = {a.cfg.updates_per_step}): {ls} steps before learning starts, "
                  f"{CH5_WARMUP} warm-up, {d.loop_steps} timed")
        kw = {} if m == "ddpg" else {"make_env_fn": lambda s: goals.make_env(CH5_TASK, s), "obs_fn": goals.flat_obs_t}
        lp = bench_loop("ch5", d, agent=a, task=CH5_TASK, metric_names=metrics[m], warmup=CH5_WARMUP,
                        eval_steps=CH5_EVAL_STEPS, **kw)
        _progress(f"ch5 loop {m}: {lp['env_steps_per_s']:.1f} env steps/s")
        kern.rounds(items, dur.rounds // 2, m)
        out[m] = {**lp, "kernel_around_loop": kern.summary(upd[m], m),
                  "ms_per_act_around_loop": kern.summary(act[m], m)["seconds_per_call"] * 1e3}
    env = tasks.bench_steps(CH5_TASK, seconds=2 * dur.mj_seconds)
    for m, a in agents.items():
        out[m]["kernel"] = kern.summary(upd[m])
        act_s = kern.summary(act[m])
        out[m]["ms_per_act"] = act_s["seconds_per_call"] * 1e3
        out[m]["act_rounds"] = act_s["rounds"]
        out[m]["action_choice"] = (f"Eq. 5.8, {a.plan.n_candidates} candidates" if m == "tdm-eq58"
                                   else "Eq. 5.9 (policy + OU noise)" if m.startswith("tdm")
                                   else f"shooting {a.cfg.n_sequences}x{a.cfg.plan_horizon}" if m == "model-based"
                                   else "policy + OU noise")
        out[m]["env_only_steps_per_s"] = env["env_steps_per_s"]
    return out


def _eval_share(r: dict) -> float:
    """Share of a local run's time spent evaluating (papers/tdm_iclr18/experiments.LOCAL_LOOP: episodes every
    eval_every env steps), from the measured parts: an evaluation is episodes x horizon x (one act + one env step);
    the training between two is eval_every / (the loop's env steps/s)."""
    from papers.tdm_iclr18.experiments import LOCAL_LOOP

    ev = LOCAL_LOOP["loop.eval_episodes"] * tasks.spec(CH5_TASK).horizon * (
        r["ms_per_act"] * 1e-3 + 1.0 / r["env_only_steps_per_s"])
    return ev / (ev + LOCAL_LOOP["loop.eval_every"] / r["env_steps_per_s"])


def print_ch5(res: dict) -> None:
    ms = list(res)
    g = _cells(res, ms)
    rows = [
        ["networks, batch", *g(lambda r: f"{r['kernel']['hidden']}, {r['kernel']['batch']}")],
        ["updates per env step (I)", *g(lambda r: f"{r['updates_per_env_step']}")],
        ["action choice", *g(lambda r: r["action_choice"])],
        ["env steps timed (after learning starts + warm-up)", *g(lambda r: f"{r['env_steps_timed']}")],
        ["env steps/s, full loop after learning starts", *g(lambda r: f"{r['env_steps_per_s']:.1f}")],
        ["  same, chunks: median (min-max) [chunk steps]",
         *g(lambda r: f"{_chunks_cell(r, 1)} [{r['chunk_steps']}]")],
        ["us per update, update scan alone", *g(lambda r: f"{r['kernel']['us_per_update']:.0f}")],
        ["FLOPs per update (update_flops)", *g(lambda r: f"{r['kernel']['flops_per_update'] / 1e6:.1f} M")],
        ["achieved GFLOP/s, update scan", *g(lambda r: f"{r['kernel']['gflops']:.1f}")],
        ["ms per act (jitted agent.act alone)", *g(lambda r: f"{r['ms_per_act']:.2f}")],
        ["share of loop step time: I x update / act",
         *g(lambda r: "{:.0f}% / {:.0f}%".format(
            100 * r["kernel"]["us_per_update"] * 1e-6 * r["updates_per_env_step"] * r["env_steps_per_s"],
            100 * r["ms_per_act"] * 1e-3 * r["env_steps_per_s"]))],
        [f"env steps/s, {CH5_TASK} alone (random actions)", *g(lambda r: f"{r['env_only_steps_per_s']:.0f}")],
        ["evaluation share of a local run (its episodes x horizon x (act + env step))",
         *g(lambda r: f"{100 * _eval_share(r):.1f}%")],
    ]
    base = res["ddpg"]["env_steps_per_s"] if "ddpg" in res else float("nan")
    ratio = lambda m: res[m]["env_steps_per_s"] / base if m in res else float("nan")  # noqa: E731
    note = (f"TDM (preset, Eq. 5.9) / DDPG env steps/s: {ratio('tdm-preset'):.3f}x; TDM (Eq. 5.8) / DDPG: "
            f"{ratio('tdm-eq58'):.3f}x (same loop, same machine, measured one after the other).\n"
            "update scan and act: medians of rounds interleaved with the loops; share = that time x the loop's "
            "env steps/s (the rest: env.step, store, transfers, resets).\n"
            "evaluation share: at each column's measured act cost; the Eq. 5.8 column acts with the thesis's "
            "10,000 candidates, the local budget with 1,000 (LOCAL_TDM), so for it the row is an upper bound.")
    print(_table(f"6. Chapter 5: TDM vs DDPG vs model-based training loops on {CH5_TASK} (thesis 5.5, Fig. 5.2)",
                 ["", *(CH5_NAMES.get(m, m) for m in ms)], rows, note=note), flush=True)


# ----------------------------------------------------------------------------- ch4
CH4_TASK = "HalfCheetah-v5"
CH4_METHODS = ("trpo-pi", "qprop-pi", "ipg_nu0.2-rand")


def ch4_section(dur: Durations) -> dict:
    """Seconds per chapter-4 policy iteration (papers.qprop_ipg.loop), per phase, from the loop's own
    per-iteration timers (one metrics row per iteration; the first, which compiles, is dropped)."""
    from papers.qprop_ipg import hparams
    from papers.qprop_ipg.loop import BatchLoopConfig, run_ipg

    out = {}
    env = tasks.bench_steps(CH4_TASK, seconds=2 * dur.mj_seconds)
    for m in CH4_METHODS:
        cfg = hparams.ipg_config(CH4_TASK, m)
        lcfg = BatchLoopConfig(total_steps=cfg.batch_size * dur.ch4_iterations, eval_every_iterations=1, eval_episodes=1,
                               checkpoint_every_iterations=10 ** 6, progress_every_s=0.0)
        _progress(f"ch4 {m}: {dur.ch4_iterations} iterations of {cfg.batch_size} steps on {CH4_TASK}")
        with tempfile.TemporaryDirectory() as d:
            run_ipg(CH4_TASK, cfg, lcfg, Path(d) / "run", 0, {"budget": "bench"})
            mt = runs.read_metrics(Path(d) / "run" / "metrics.csv")
        ph = {k: float(np.median(mt[k][1:])) for k in ("sample_s", "critic_s", "policy_s")}
        out[m] = {**ph, "total_s": sum(ph.values()), "critic_steps": cfg.critic_steps if cfg.uses_critic else 0,
                  "us_per_critic_step": (1e6 * ph["critic_s"] / cfg.critic_steps) if cfg.uses_critic else None,
                  "batch_size": cfg.batch_size, "env_only_s": cfg.batch_size / env["env_steps_per_s"],
                  "iterations_timed": len(mt["sample_s"]) - 1}
    return out


def print_ch4(res: dict) -> None:
    ms = list(res)
    g = _cells(res, ms)
    rows = [
        ["env steps per iteration (batch)", *g(lambda r: f"{r['batch_size']}")],
        ["critic Adam steps per iteration", *g(lambda r: f"{r['critic_steps']}")],
        ["s per iteration: sampling (host policy + env)", *g(lambda r: f"{r['sample_s']:.2f}")],
        ["s per iteration: critic fit (one scan)", *g(lambda r: f"{r['critic_s']:.2f}")],
        ["s per iteration: baseline + GAE + TRPO step", *g(lambda r: f"{r['policy_s']:.2f}")],
        ["s per iteration: total", *g(lambda r: f"{r['total_s']:.2f}")],
        ["us per critic step (batch 64, 100-100)",
         *g(lambda r: f"{r['us_per_critic_step']:.0f}" if r["us_per_critic_step"] else "-")],
        [f"s for the same steps, {CH4_TASK} alone (random actions)", *g(lambda r: f"{r['env_only_s']:.2f}")],
    ]
    base = res["trpo-pi"]["total_s"] if "trpo-pi" in res else float("nan")
    note = ("medians over iterations after the first (compilation); "
            + ", ".join(f"{m} / TRPO: {res[m]['total_s'] / base:.2f}x" for m in ms if m != "trpo-pi")
            + " (same machine, one after the other).")
    print(_table(f"7. Chapter 4: seconds per policy iteration on {CH4_TASK} (Table 4.2 settings)",
                 ["", *ms], rows, note=note), flush=True)


# ----------------------------------------------------------------------------- tasks
def tasks_section(dur: Durations) -> dict:
    out = {}
    for i, name in enumerate(tasks.names()):
        _progress(f"task {i + 1}/{len(tasks.names())}: {name}")
        r = tasks.bench_steps(name, seconds=dur.task_seconds)
        out[name] = {**r, "chapter": tasks.spec(name).chapter,
                     "physics_overhead": r["mj_step_per_s"] / max(r["env_physics_per_s"], 1e-9)}
    return out


# ----------------------------------------------------------------------------- printing
# ----------------------------------------------------------------------------- chapter 3, Algorithm 2
CH3MB_VARIANTS = {"naf": ("naf_mb", "true"), "imr-true": ("imr", "true"), "imr-tvlg": ("imr", "tvlg")}


def ch3mb_section(dur: Durations) -> dict:
    """Algorithm 2's cost per env step on the single-target reacher (l = 10, I = 5, m = 64): plain NAF with
    the model-based settings vs imagination under the true and the TVLG model, each timed over
    ``dur.ch3mb_steps`` env steps once imagination runs (learning from step 500; ``B_old`` is full after the
    first 5-episode window), one after the other in one process."""
    from papers.naf_icml16.mb_loop import mb_agent_config, mb_config, run_mb_naf
    from papers.naf_icml16.naf import NAF

    start = 600  # learning (500) and imagination (B_old after 500 steps, the first event at 512) are on
    total = start + dur.ch3mb_steps
    loop = replace(LoopConfig(), {"total_steps": total, "learning_starts": 500, "eval_every": total, "eval_episodes": 1,
                                  "checkpoint_every": total, "progress_every_s": 0.0})
    out = {}
    for name, (label, model) in CH3MB_VARIANTS.items():
        times: list[float] = []

        def make_env(s: int, times=times):
            env = tasks.make("reacher", seed=s, single_target=True)
            if s == 0:  # the training env: time stamp every step
                step = env.step

                def timed(a):
                    r = step(a)
                    times.append(time.perf_counter())
                    return r
                env.step = timed
            return env

        _progress(f"ch3mb {name}: {total} env steps ({dur.ch3mb_steps} timed)")
        agent = NAF(mb_agent_config(), 15, 3)
        with tempfile.TemporaryDirectory(prefix="bench_mb_") as d:
            row = run_mb_naf(agent, make_env, mb_config(label, "reacher", model=model), loop, Path(d) / "run", 0, {})
        ts = np.asarray(times)
        window = ts[total - 1] - ts[start - 1]
        out[name] = {"env_steps_per_s": dur.ch3mb_steps / window, "s_per_env_step": window / dur.ch3mb_steps,
                     "updates_per_env_step": (int(row["real_updates"]) + int(row["fictional_updates"])) / (total - 500),
                     "fictional_size": int(row["fictional_size"])}
    out["tvlg_fit"] = tvlg_fit_times(dur)
    return out


def tvlg_fit_times(dur: Durations) -> dict:
    """One TVLG refit (``imagination.TVLGModel.fit``) on 5 single-target reacher episodes of smooth random
    actions (AR(1), coefficient 0.85, innovations 0.3, clipped), plain vs under the GMM prior on the last 20
    episodes (``TVLGConfig.prior = "gmm"``), medians of ``dur.rounds`` alternating calls over sliding windows;
    beside them each fit's relative one-step error on the next 5 episodes (1 = predicting no change)."""
    from common.tvlg import TVLGConfig
    from papers.naf_icml16.imagination import Episode, TaskOracle, TVLGModel, one_step_error

    env = tasks.make("reacher", seed=0, single_target=True)
    oracle = TaskOracle(tasks.make("reacher", seed=1, single_target=True))
    rng = np.random.default_rng(0)
    eps = []
    for i in range(20 + 5 + 5 + dur.rounds):
        env.reset(seed=i)
        states, actions, a = [env.get_state()], [], np.zeros(env.model.nu)
        for _ in range(env.horizon):
            a = np.clip(0.85 * a + 0.3 * rng.standard_normal(env.model.nu), -1.0, 1.0)
            env.step(a)
            states.append(env.get_state())
            actions.append(a.copy())
        eps.append(Episode(np.stack(states), np.stack(actions)))
    t = {"none": [], "gmm": []}
    err = {"none": [], "gmm": []}
    for r in range(dur.rounds):
        hist, test = eps[r:r + 20], eps[r + 20:r + 25]
        for prior in t:
            t0 = time.perf_counter()
            model = TVLGModel.fit(oracle, hist[-5:], TVLGConfig(prior=prior), hist, np.random.default_rng(r))
            t[prior].append(time.perf_counter() - t0)
            err[prior].append(one_step_error(model.predict, oracle, test))
    return {f"{p}_{k}": _median(v[p]) for p in t for k, v in (("s", t), ("error", err))}


def print_ch3mb(res: dict) -> None:
    fit = res.get("tvlg_fit")
    ms = [m for m in res if m != "tvlg_fit"]
    g = _cells(res, ms)
    rows = [["env steps/s (imagination on)", *g(lambda r: f"{r['env_steps_per_s']:.1f}")],
            ["ms per env step", *g(lambda r: f"{1e3 * r['s_per_env_step']:.0f}")],
            ["NAF updates per env step (learning on)", *g(lambda r: f"{r['updates_per_env_step']:.1f}")]]
    base = res["naf"]["env_steps_per_s"]
    note = ", ".join(f"{m}: {base / res[m]['env_steps_per_s']:.1f}x plain NAF's time per step" for m in ms if m != "naf")
    if fit is not None:
        note += (f". One TVLG refit (5 episodes): plain {1e3 * fit['none_s']:.0f} ms, under the GMM prior (20 episodes) "
                 f"{fit['gmm_s']:.2f} s ({fit['gmm_s'] / fit['none_s']:.0f}x); one-step error on the next 5 episodes "
                 f"{fit['none_error']:.2f} plain, {fit['gmm_error']:.2f} with the prior (1 = predicting no change)")
    print(_table("7b. Chapter 3, Algorithm 2 on the single-target reacher (l = 10, I = 5)", ["", *ms], rows, note=note),
          flush=True)


ILQG_TASKS = ("cartpole", "reacher", "gripper", "cheetah")


def ilqg_section(dur: Durations) -> dict:
    """One time step of an iLQG expansion on the true dynamics (``common.ilqg.task_dynamics``) after a few random
    steps: the dynamics Jacobians (``mjd_transitionFD``), and the reward's quadratic expansion chained through
    them (``task_reward = "chain"``; given the Jacobians, which ``task_dynamics`` computes once per time step
    for both) vs central differences of whole simulator steps (``"simulate"``); baseline: one ``simulate``
    step. Medians of ``dur.rounds`` calls, alternating the two expansions."""
    from common import ilqg as L

    out = {}
    for name in ILQG_TASKS:
        _progress(f"ilqg expansion: {name}")
        env = tasks.make(name, seed=0)
        env.reset(seed=0)
        for _ in range(3):
            env.step(0.5 * env.action_space.sample())
        s, a = env.get_state(), 0.3 * np.ones(env.model.nu)
        chain, sim = L.task_dynamics(env, L.FiniteDiff()), L.task_dynamics(env, L.FiniteDiff(task_reward="simulate"))
        t = {"step": [], "linearize": [], "chain": [], "simulate": []}
        for _ in range(dur.rounds):
            t["step"].append(_time_call(chain.step, s, a))
            t["linearize"].append(_time_call(functools.partial(env.linearize, coords="state"), s, a))  # uncached
            t["chain"].append(_time_call(chain.quadratize, s, a))
            t["simulate"].append(_time_call(sim.quadratize, s, a))
        med = {k: _median(v) for k, v in t.items()}
        out[name] = {**{f"{k}_s": v for k, v in med.items()}, "tangent": env.tangent_size, "act_dim": env.model.nu,
                     "reads_state": env.reward_reads_state, "simulate_over_chain": med["simulate"] / med["chain"]}
    # A whole plan as Algorithm 2's iLQG episodes run it (10 iterations, mb_loop's default), from zero actions
    # over one single-target reacher episode; once per reward expansion (tens of seconds each).
    env = tasks.make("reacher", seed=0, single_target=True)
    env.reset(seed=0)
    s0, zeros = env.get_state(), np.zeros((env.horizon, env.model.nu))
    for mode in ("chain", "simulate"):
        _progress(f"ilqg plan: reacher_single, {mode}")
        system = L.task_dynamics(env, L.FiniteDiff(task_reward=mode))
        t0 = time.perf_counter()
        res = L.ilqg(system, s0, zeros, L.ILQGConfig(iterations=10))
        out[f"plan_{mode}"] = {"s": time.perf_counter() - t0, "returns": [float(r) for r in res.returns]}
    return out


def print_ilqg(res: dict) -> None:
    ts = [n for n in res if not n.startswith("plan_")]
    g = _cells(res, ts)
    rows = [["tangent dim + action dim", *g(lambda r: f"{r['tangent']} + {r['act_dim']}")],
            ["reward reads the state before the step", *g(lambda r: "yes" if r["reads_state"] else "no")],
            ["ms: one simulate step (baseline)", *g(lambda r: f"{1e3 * r['step_s']:.2f}")],
            ["ms: dynamics Jacobians (mjd_transitionFD)", *g(lambda r: f"{1e3 * r['linearize_s']:.2f}")],
            ["ms: reward expansion, chained (given the Jacobians)", *g(lambda r: f"{1e3 * r['chain_s']:.1f}")],
            ["ms: reward expansion, differencing simulate", *g(lambda r: f"{1e3 * r['simulate_s']:.1f}")],
            ["differencing simulate / chained", *g(lambda r: f"{r['simulate_over_chain']:.1f}x")]]
    c, m = res["plan_chain"], res["plan_simulate"]
    note = (f"one 10-iteration iLQG plan over a 100-step single-target reacher episode from zero actions: chained "
            f"{c['s']:.1f} s, differencing simulate {m['s']:.1f} s; return {c['returns'][0]:.3f} -> "
            f"{c['returns'][-1]:.3f} (chained) / {m['returns'][-1]:.3f}")
    print(_table("8. iLQG expansion of one time step on the true dynamics (common.ilqg.task_dynamics)", ["", *ts], rows,
                 note=note), flush=True)


def _table(title: str, header: list[str], rows: list[list[str]], note: str = "") -> str:
    cols = [header, *rows]
    widths = [max(len(r[i]) for r in cols) for i in range(len(header))]

    def fmt(r: list[str]) -> str:
        return "  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths, strict=True)))

    lines = [title, fmt(header), "  ".join("-" * w for w in widths), *map(fmt, rows)]
    return "\n".join(lines + ([note] if note else [])) + "\n"


def print_loop(res: dict) -> None:
    ps = list(res)
    g = _cells(res, ps)
    rows = [
        ["network (actor / critic), batch", *g(lambda r: f"{r['kernel']['hidden']}, {r['kernel']['batch']}")],
        ["env steps/s, full loop after learning starts", *g(lambda r: f"{r['env_steps_per_s']:.0f}")],
        [f"  same, {next(iter(res.values()))['chunk_steps']}-step chunks: median (min-max)",
         *g(_chunks_cell)],
        ["updates per env step", *g(lambda r: f"{r['updates_per_env_step']}")],
        ["updates/s, update scan alone", *g(lambda r: f"{r['kernel']['updates_per_s']:.0f}")],
        ["us per update, update scan alone", *g(lambda r: f"{r['kernel']['us_per_update']:.0f}")],
        ["FLOPs per update (DDPG.update_flops)", *g(lambda r: f"{r['kernel']['flops_per_update'] / 1e6:.1f} M")],
        ["  XLA cost analysis / update_flops() (policy_delay 1)",
         *g(lambda r: f"{r['xla_flops_over_update_flops']:.2f}")],
        ["achieved GFLOP/s, update scan", *g(lambda r: f"{r['kernel']['gflops']:.1f}")],
        ["share of matmul GFLOP/s at its shape: 1 chain", *g(lambda r: f"{100 * r['kernel_matmul_share']:.0f}%")],
        [f"  same, vs {PARALLEL} independent chains", *g(lambda r: f"{100 * r['kernel_matmul_share_parallel']:.0f}%")],
        ["us per update, timed around the loop", *g(lambda r: f"{r['kernel_around_loop']['us_per_update']:.0f}")],
        ["share of loop wall time outside updates", *g(lambda r: f"{100 * r['share_outside_updates']:.0f}%")],
        [f"raw mj_step/s, {TASK} model", *g(lambda r: f"{r['mj_step_per_s']:.0f}")],
        [f"env steps/s, {TASK} alone (frame_skip {int(next(iter(res.values()))['frame_skip'])})",
         *g(lambda r: f"{r['env_only_steps_per_s']:.0f}")],
        ["loop env steps/s / env-alone steps/s", *g(lambda r: f"{100 * r['env_steps_per_s'] / r['env_only_steps_per_s']:.1f}%")],
    ]
    print(_table(f"1. DDPG training loop on {TASK} (common.loop.run, update_every=1)", ["", *ps], rows,
                 note="update scan: the compiled lax.scan of the updates (minibatch sampling inside) timed on its "
                      "own, median of all rounds;\nshare outside updates = 1 - (us/update timed around the loop) x "
                      "updates / loop wall time; mj_step timed before and after each loop."), flush=True)


def print_matmul(kern: dict) -> None:
    rows = []
    for k, r in kern.items():
        if k.startswith("matmul:"):
            b, w, *par = (int(x) for x in k[7:].split("x"))
            used = [p for p in PRESETS if _shape_of(p) == (b, w)]
            rows.append(((b * w * w, par[0] if par else 1), [
                f"({b} x {w}) @ ({w} x {w})", str(par[0] if par else 1), f"{r['us_per_product']:.0f}",
                f"{r['gflops']:.1f}", f"{min(r['gflops_rounds']):.1f}-{max(r['gflops_rounds']):.1f}",
                ", ".join(used) or "large, for scale"]))
    rows = [r for _, r in sorted(rows)]
    for k, r in kern.items():
        if k.startswith("update:"):
            rows.append([f"DDPG update, preset {k[7:]}", "", f"{r['us_per_update']:.0f}", f"{r['gflops']:.1f}",
                         f"{min(r['gflops_rounds']):.1f}-{max(r['gflops_rounds']):.1f}", "per update"])
    print(_table("2. float32 matmul throughput at the updates' shapes (jitted lax.scan chains of dependent products)",
                 ["product", "chains", "us each", "GFLOP/s", "rounds min-max", "shape of"], rows,
                 note="chains: independent chains stepped together (1: one product in flight at a time); us each: "
                      "wall time per product\n(per update for the update rows); medians over rounds that time the "
                      "chains and the updates back to back."), flush=True)


def print_cleanrl(res: dict, fused: dict, kern: dict) -> None:
    r = res["cleanrl"]
    sps = r["env_steps_per_s"]
    lo, hi = CLEANRL_REF_SPS
    need = TARGET_SPEEDUP * hi
    share, share_r = r["kernel_matmul_share"], r["kernel_matmul_share_rounds_median"]
    flops_step = r["kernel"]["flops_per_update"] * r["updates_per_env_step"]
    mm = max(kern["matmul:{}x{}".format(*_shape_of("cleanrl"))]["gflops"],
             kern["matmul:{}x{}x{}".format(*_shape_of("cleanrl"), PARALLEL)]["gflops"])
    met = lambda ok: "MET" if ok else "NOT MET"  # noqa: E731
    rows = [
        ["env steps/s after learning starts (this run)", f"{sps:.0f}"],
        [f"  vs CleanRL JAX DDPG, {lo:.0f}-{hi:.0f} steps/s (earlier, separate run)", f"{sps / hi:.2f}x-{sps / lo:.2f}x"],
        [f"  target >= {TARGET_SPEEDUP}x CleanRL: >= {need:.0f} steps/s (vs its faster {hi:.0f})", met(sps >= need)],
        ["update kernel share of (256 x 256) @ (256 x 256) matmul GFLOP/s, 1 chain",
         f"{100 * share:.0f}% (per-round {100 * share_r:.0f}%)"],
        [f"  target >= {100 * TARGET_MATMUL_SHARE:.0f}% of matmul throughput (1 chain)", met(share >= TARGET_MATMUL_SHARE)],
        [f"  same share vs {PARALLEL} independent chains (the stricter throughput)",
         f"{100 * r['kernel_matmul_share_parallel']:.0f}%: {met(r['kernel_matmul_share_parallel'] >= TARGET_MATMUL_SHARE)}"],
        ["feasibility: update math per env step (same in CleanRL's script)", f"{flops_step / 1e6:.0f} MFLOP"],
        [f"  GFLOP/s CleanRL's {lo:.0f}-{hi:.0f} steps/s imply / the target implies",
         f"{lo * flops_step / 1e9:.0f}-{hi * flops_step / 1e9:.0f} / {need * flops_step / 1e9:.0f}"],
        ["  best matmul GFLOP/s at this shape measured here, this run", f"{mm:.1f}"],
        ["  env steps/s if updates ran at that matmul rate, nothing else", f"{mm * 1e9 / flops_step:.0f}"],
    ]
    print(_table("3. CleanRL's DDPG settings on HalfCheetah (preset cleanrl: 256-256, batch 256, actor every 2nd step)",
                 ["", "value"], rows), flush=True)
    if len(fused) > 1:
        base = fused[1]["env_steps_per_s"]
        rows = [[f"update_every={k}", f"{f['env_steps_per_s']:.0f}", f"{f['env_steps_per_s'] / base:.2f}x",
                 f"{f['env_steps_per_s'] / hi:.2f}x", f"{f['kernel_around_loop']['us_per_update']:.0f}",
                 f"{100 * f['share_outside_updates']:.0f}%"] for k, f in sorted(fused.items())]
        print(_table("   fusing the updates of k env steps into one call (LoopConfig.update_every, off by default)",
                     ["loop", "env steps/s", "vs k=1", "vs CleanRL 240", "us/update around it", "outside updates"],
                     rows), flush=True)


def print_tasks(res: dict) -> None:
    rows = [[n, str(r["chapter"]), f"{int(r['frame_skip'])}", f"{r['env_steps_per_s']:.0f}",
             f"{r['env_physics_per_s']:.0f}", f"{r['mj_step_per_s']:.0f}", f"{r['physics_overhead']:.2f}x"]
            for n, r in res.items()]
    print(_table("4. Stepping speed of every task (common.tasks.bench_steps, random actions, resets included)",
                 ["task", "ch", "frame_skip", "env steps/s", "physics steps/s in env", "raw mj_step/s",
                  "raw / in env"], rows,
                 note="raw / in env: how much faster the bare model steps than through the task layer "
                      "(1.00x = no overhead)."), flush=True)


# ----------------------------------------------------------------------------- main
def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(prog="python -m verify.bench", description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", choices=PRESETS, action="append",
                    help="DDPG preset(s) for the loop section (repeatable; default: ch5 and cleanrl)")
    ap.add_argument("--sections", default=",".join(SECTIONS),
                    help=f"comma-separated subset of {','.join(SECTIONS)} (default: all)")
    ap.add_argument("--quick", action="store_true", help="short durations, for a smoke check")
    ap.add_argument("--out", type=Path, help="write every number to this JSON file (atomic)")
    args = ap.parse_args(argv)
    sections = tuple(s.strip() for s in args.sections.split(",") if s.strip())
    bad = sorted(set(sections) - set(SECTIONS))
    if bad:
        ap.error(f"unknown section(s) {bad}; known: {', '.join(SECTIONS)}")
    presets = tuple(dict.fromkeys(args.preset or PRESETS))
    dur = QUICK if args.quick else DEFAULT
    t_start = time.perf_counter()

    m = machine()
    print(machine_line(m), flush=True)
    print(f"settings: {'quick' if args.quick else 'default'} {dur}\n", flush=True)
    out: dict = {"machine": m, "settings": {"quick": args.quick, **dur.__dict__}, "sections": list(sections),
                 "cleanrl_reference_env_steps_per_s": list(CLEANRL_REF_SPS)}

    spec = tasks.spec(TASK)
    kern = Kernels(dur, spec.obs_dim, spec.act_dim)
    res, fused = {}, {}
    if "loop" in sections:
        res = {p: timed_loop(p, dur, kern) for p in presets}
        if "cleanrl" in presets:
            fused = {1: res["cleanrl"], 4: timed_loop("cleanrl", dur, kern, update_every=4)}
    if "matmul" in sections:
        _progress("matmul chains at the updates' shapes")
        shapes = sorted({_shape_of(p) for p in PRESETS})
        keys = [*(kern.add_matmul(*s, par) for s in shapes for par in (1, PARALLEL)), kern.add_matmul(*LARGE_MATMUL)]
        kern.rounds([*keys, *(k for k in kern.times if k.startswith("update:"))], dur.rounds)
    if "loop" in sections:
        for p, r in res.items():  # with the matmul rounds too, when they ran
            r["kernel"] = kern.summary(f"update:{p}")
            r["kernel_matmul_share"], r["kernel_matmul_share_rounds_median"] = kernel_share(kern, p)
            r["kernel_matmul_share_parallel"], _ = kernel_share(kern, p, PARALLEL)
            r["xla_flops_over_update_flops"] = xla_flops_ratio(p, spec.obs_dim, spec.act_dim)
        out["loop"] = res
        print_loop(res)
    out["kernels"] = kern.all()
    if "matmul" in sections:
        print_matmul(out["kernels"])
    if fused:
        out["update_every"] = {str(k): v for k, v in fused.items()}
        print_cleanrl(res, fused, out["kernels"])
    for name, measure, show in (("tasks", tasks_section, print_tasks), ("ch3", ch3_section, print_ch3),
                                ("ch5", ch5_section, print_ch5), ("ch4", ch4_section, print_ch4),
                                ("ch3mb", ch3mb_section, print_ch3mb), ("ilqg", ilqg_section, print_ilqg)):
        if name in sections:
            out[name] = measure(dur)
            show(out[name])

    out["runtime_s"] = time.perf_counter() - t_start
    out["load_avg_1m_end"] = round(os.getloadavg()[0], 2) if hasattr(os, "getloadavg") else None
    print(f"bench finished in {out['runtime_s']:.0f} s (load avg {out['load_avg_1m_end']} at the end)", flush=True)
    if args.out:
        runs.atomic_write_json(args.out, out)
        _progress(f"wrote {args.out}")
    return out


if __name__ == "__main__":
    main()
