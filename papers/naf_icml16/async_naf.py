"""Asynchronous NAF (thesis 3.4; Gu et al. 2017a): N collectors feed one trainer.

The thesis's robots "execute policies at 20 Hz, while the training thread simply updates the
network continuously at approximately 100 Hz" (3.4.1), and more workers "significantly improve
learning speed" (Fig. 3.7). The simulation analogue here:

- ``workers`` collector processes (``multiprocessing``, spawn), each with its own task instance
  (seed ``seed * 1000 + 17 k + 1``), its own NAF exploration noise (OU, its own key) and its own
  copy of the policy, step their task at ``control_hz * time_scale`` steps per second of wall
  time and send their transitions (chunks of ``send_every`` steps) through one
  ``multiprocessing.Queue`` to the trainer;
- the trainer (this process) moves arriving transitions into its replay buffer (one buffer shared
  by all workers, ``common.replay``), runs NAF updates (Algorithm 1's inner step, ``chunk`` per
  compiled call) at most ``update_hz * time_scale`` per second on average since learning started
  (``learning_starts`` transitions in; after a pause it catches up, so updates and wall time stay in
  proportion), and every ``publish_every`` updates publishes the policy's parameters
  (online network and batch-norm statistics, one flat float32 vector) into a
  ``multiprocessing.shared_memory`` block with a version counter, which collectors copy before
  their next step when the version changed;
- every ``eval_every_updates`` updates the trainer runs ``eval_episodes`` deterministic test episodes on
  its own task instance (training pauses meanwhile, as the robots' "periodic policy evaluation",
  3.4.2) and logs a row of metrics.csv;
- a collector that dies is reported (progress line, the ``workers_alive`` column, status message)
  and the trainer goes on with the others (and with what is already in the replay, if none is left).

Throttling both sides to fixed rates keeps the thesis's ratio of data to updates (5 updates per
collector step at one worker) independent of how fast this machine is, as long as it keeps up:
the achieved rates are logged (``updates_per_s``, ``steps_per_s``); a trainer slower than its cap
just updates less often per collected step. Run folders follow ``common.loop.run`` (config.json,
meta.json, status.json, metrics.csv, checkpoints every ``checkpoint_every_updates`` updates with the agent,
the replay and the counters); a killed run resumes from its last checkpoint with fresh collectors
(async runs are not bitwise reproducible: arrival order depends on timing).
"""

from __future__ import annotations

import functools
import math
import multiprocessing as mp
import os
import queue as queue_mod
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass
from multiprocessing import shared_memory
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from common import methods, runs, tasks
from common.api import dims
from common.config import ConfigError, hp, replace, validate
from common.lifecycle import Lifecycle
from common.loop import Carry, action_map, evaluate, metric_means, metric_zeros, scan_updates
from common.methods import Method, lookup
from common.replay import replay_add_batch, replay_from_host, replay_init, replay_to_host, transition_spec
from common.sweep import Grid
from papers.naf_icml16 import hparams
from papers.naf_icml16.naf import NAF

METRIC_NAMES = ("loss", "q_mean", "v_mean", "log_l_diag_max")
COLUMNS = ("updates", "env_steps", "episodes", "wall_time", "train_time", "eval_return", "eval_return_std",
           "eval_final_distance", *METRIC_NAMES, "workers_alive", "updates_per_s", "steps_per_s", "param_version")


@dataclass(frozen=True)
class AsyncConfig:
    """Asynchronous NAF's settings (3.4); the agent is a :class:`NAFConfig`."""

    workers: int = hp(1, lo=1, hi=64)  # collectors; Fig. 3.7: 1, 2, 4
    task: str = "reacher7dof"  # 3.4.1's 7-DoF random-target reaching (the chapter-5 arm, common.tasks)
    control_hz: float = hp(20.0, lo=0.0, lo_open=True)  # 3.4.1: "Robots execute policies at 20 Hz"
    update_hz: float = hp(100.0, lo=0.0, lo_open=True)  # 3.4.1: "updates the network continuously at approximately 100 Hz"
    time_scale: float = hp(2.5, lo=0.0, lo_open=True)  # ours: simulated time runs this much faster than the robots'
    publish_every: int = hp(100, lo=1)  # updates between parameter publications; thesis silent, ours (1 s of robot time)
    send_every: int = hp(10, lo=1)  # collector steps per message to the trainer (ours; 0.5 s of robot time)
    chunk: int = hp(10, lo=1)  # updates per compiled call (ours: amortizes the call, 0.1 s of robot time)
    total_updates: int = hp(30_000, lo=1)
    learning_starts: int = hp(1_000, lo=1)  # transitions before the first update (the chapter-3 loop's local value)
    replay_capacity: int = hp(200_000, lo=1)
    eval_every_updates: int = hp(1_000, lo=1)  # updates between test rows
    eval_episodes: int = hp(10, lo=1)
    checkpoint_every_updates: int = hp(10_000, lo=1)  # updates
    progress_every_s: float = hp(30.0, lo=0.0)
    # ours: where the collectors run. "process": spawned processes on this machine, parameters through
    # shared memory; "ray": Ray actors (local instance, or the cluster at `address`), parameters through the
    # object store; the trainer, its rates and its updates are the same code in both.
    # "sync": the synchronous control (the same workers stepped in the trainer's process at the same update-to-data
    # ratio, no wall clock).
    backend: str = hp("process", choices=("process", "ray", "sync"))
    address: str = ""  # backend "ray": a cluster's address (ray start --head prints it); "" starts a local instance

    def __post_init__(self):
        validate(self)
        if self.address and self.backend != "ray":
            raise ConfigError(f"AsyncConfig.address = {self.address!r} is a Ray cluster's; it needs backend = 'ray'")
        known = tasks.names()
        if self.task not in known:
            raise ConfigError(f"AsyncConfig.task {self.task!r} is not a registered task; known: {known}")


def obs_fn(obs) -> np.ndarray:
    """The network input: the 7-DoF reacher's 17-D observation plus the target's xyz (20-D, as the ICRA
    2017 simulated reaching state (Gu, Holly et al., ICRA 2017): "7 joint angles, their velocities, end-effector position
    and target position"); other tasks: ``common.loop.flat_obs``."""
    if isinstance(obs, dict):
        return np.concatenate([obs["observation"], obs["desired_goal"][-3:]]).astype(np.float32)
    return np.asarray(obs, np.float32)


def _policy_tree(state):
    return state.params, state.stats  # what a collector needs to act (the rest is the trainer's)


# ----------------------------------------------------------------------------------------------
# Collector process
# ----------------------------------------------------------------------------------------------


class Stepper:
    """One worker's task, policy copy and noise: :meth:`step` takes one env step with the latest parameters it was
    given (:meth:`set_params`) and returns a message of transitions every ``send_every`` steps or at an episode's
    end (else None). The collectors of every backend are this."""

    def __init__(self, k: int, agent_cfg: dict, cfg: dict, seed: int):
        self.k, self.cfg = k, AsyncConfig(**cfg)
        self.agent = NAF(hparams.NAFConfig(**agent_cfg), *dims(functools.partial(tasks.make, self.cfg.task), obs_fn))
        self.state = self.agent.init(jax.random.PRNGKey(seed))
        self._unravel = ravel_pytree(_policy_tree(self.state))[1]
        self._act = jax.jit(self.agent.act, static_argnames=("explore",))
        self.env = tasks.make(self.cfg.task, seed=seed)
        self._to_env = action_map(self.env.action_space)
        self.version, self._rows = -1, []
        self._obs, _ = self.env.reset(seed=seed)
        self.state = self.agent.episode_start(self.state)
        self._act(self.state, obs_fn(self._obs), explore=True)  # compiled now (its result dropped: no state moves)

    def set_params(self, version: int, flat) -> None:
        params, stats = self._unravel(jnp.asarray(flat))
        self.state, self.version = self.state._replace(params=params, stats=stats), version

    def step(self) -> dict | None:
        o = obs_fn(self._obs)
        self.state, a = self._act(self.state, o, explore=True)
        a = np.asarray(a)
        self._obs, r, term, trunc, _ = self.env.step(self._to_env(a))
        self._rows.append((o, a, np.float32(r), obs_fn(self._obs), np.float32(term), np.float32(trunc)))
        if term or trunc:
            self._obs, _ = self.env.reset()
            self.state = self.agent.episode_start(self.state)
        if len(self._rows) < self.cfg.send_every and not (term or trunc):
            return None
        fields = [np.stack(x) for x in zip(*self._rows, strict=True)]
        self._rows = []
        return {"worker": self.k, "version": self.version, "episodes": int(term or trunc),
                **dict(zip(("obs", "action", "reward", "next_obs", "terminated", "truncated"), fields, strict=True))}


def collect(w: Stepper, latest: Callable[[int], tuple[int, Any] | None], emit: Callable[[dict], None],
            stopped: Callable[[], bool]) -> None:
    """One asynchronous worker's loop (backends "process" and "ray"): the :class:`Stepper` ``w`` with the latest
    published policy (``latest(seen_version)`` gives ``(version, flat parameters)`` when a newer one is out, else
    None), its messages to ``emit``, at ``control_hz * time_scale`` steps per second of wall time, until ``stopped()``."""
    period = 1.0 / (w.cfg.control_hz * w.cfg.time_scale)
    next_t = time.perf_counter()
    while not stopped():
        if (new := latest(w.version)) is not None:
            w.set_params(*new)
        if (msg := w.step()) is not None:
            emit(msg)
        next_t += period
        time.sleep(max(0.0, next_t - time.perf_counter()))


def collector_main(k: int, agent_cfg: dict, cfg: dict, seed: int, shm_name: str, n_params: int, lock, version,
                   out_queue, stop) -> None:
    """A collector process (backend "process"): :func:`collect`, parameters from shared memory, transitions
    into the trainer's queue."""
    out_queue.cancel_join_thread()  # exit without waiting for the trainer to read everything
    shm = shared_memory.SharedMemory(name=shm_name)
    try:
        published = np.ndarray((n_params,), np.float32, buffer=shm.buf)

        def latest(seen: int):
            if version.value == seen:
                return None
            with lock:
                return version.value, published.copy()

        collect(Stepper(k, agent_cfg, cfg, seed), latest, out_queue.put, stop.is_set)
    finally:
        shm.close()


class RayCollector:
    """A collector as a Ray actor (backend "ray"): :func:`collect` in a thread of the actor; the trainer pulls
    the transitions gathered since its last call (:meth:`take`) and pushes parameters (:meth:`set_params`, an
    object-store reference resolved by Ray)."""

    def __init__(self, k: int, agent_cfg: dict, cfg: dict, seed: int):
        import threading

        self._lock, self._stop = threading.Lock(), threading.Event()
        self._out: list[dict] = []
        self._params: tuple[int, Any] | None = None
        self._error: str | None = None
        stepper = Stepper(k, agent_cfg, cfg, seed)  # built and compiled before the actor answers (ready())

        def run():
            try:
                collect(stepper, self._latest, self._emit, self._stop.is_set)
            except BaseException as e:  # noqa: BLE001 - reported to the trainer by take()
                self._error = f"{type(e).__name__}: {e}"

        self._thread = threading.Thread(target=run, name=f"collector-{k}", daemon=True)
        self._thread.start()

    def _latest(self, seen: int):
        with self._lock:
            p = self._params
        return p if p is not None and p[0] != seen else None

    def _emit(self, msg: dict) -> None:
        with self._lock:
            self._out.append(msg)

    def ready(self) -> bool:
        """True once the actor is constructed: its task, policy copy and compiled act exist."""
        return True

    def set_params(self, version: int, flat: np.ndarray) -> None:
        with self._lock:
            self._params = (version, flat)

    def take(self) -> list[dict]:
        """The messages since the last call; raises if the collector's loop died (the trainer counts it dead)."""
        if self._error is not None:
            raise RuntimeError(f"collector loop died: {self._error}")
        with self._lock:
            out, self._out = self._out, []
        return out

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=10)


class _ProcessCollectors:
    """``workers`` spawned collector processes on this machine; parameters through shared memory, transitions
    through one queue."""

    def __init__(self, agent_cfg: dict, cfg: AsyncConfig, seeds: list[int], n_params: int):
        ctx = mp.get_context("spawn")
        self._shm = shared_memory.SharedMemory(create=True, size=4 * n_params)
        self._published = np.ndarray((n_params,), np.float32, buffer=self._shm.buf)
        self._lock, self._version, self._stop, self._q = ctx.Lock(), ctx.Value("q", 0), ctx.Event(), ctx.Queue()
        self.handles: list = []
        with _light_xla():
            for k, wseed in enumerate(seeds):
                p = ctx.Process(target=collector_main, name=f"collector-{k}", daemon=True,
                                args=(k, agent_cfg, asdict(cfg), wseed, self._shm.name, n_params, self._lock,
                                      self._version, self._q, self._stop))
                p.start()
                self.handles.append(p)

    @property
    def version(self) -> int:
        return int(self._version.value)

    def publish(self, flat: np.ndarray) -> None:
        with self._lock:
            self._published[:] = flat
            self._version.value += 1

    def messages(self, host: dict) -> list[dict]:
        out = []
        while True:
            try:
                out.append(self._q.get_nowait())
            except queue_mod.Empty:
                return out

    def exitcodes(self) -> list:
        return [p.exitcode for p in self.handles]

    def close(self) -> None:
        self._stop.set()
        for p in self.handles:
            p.join(timeout=10)
            if p.exitcode is None:
                p.terminate()
                p.join(timeout=5)
        self._q.close()
        self._shm.close()
        self._shm.unlink()


class _RayCollectors:
    """``workers`` :class:`RayCollector` actors on a local Ray instance or the cluster at ``cfg.address`` (one CPU
    each; the same code on one machine and on many); parameters through the object store. A Ray instance this
    started is shut down by :meth:`close`."""

    def __init__(self, agent_cfg: dict, cfg: AsyncConfig, seeds: list[int], n_params: int):
        import ray

        from common.sweep import init_ray

        self._ray = ray
        self._started = init_ray(cfg.address or None, num_cpus=len(seeds) + 1)
        actor = ray.remote(num_cpus=1, max_restarts=0)(RayCollector)
        env = {"env_vars": {"XLA_FLAGS": _LIGHT_XLA, "RAY_USAGE_STATS_ENABLED": "0"}}
        self.handles = [actor.options(runtime_env=env, name=None).remote(k, agent_cfg, asdict(cfg), wseed)
                        for k, wseed in enumerate(seeds)]
        ray.get([h.ready.remote() for h in self.handles])  # every collector built before the run's clock starts
        self._codes: list = [None] * len(seeds)
        self._pending = {h.take.remote(): k for k, h in enumerate(self.handles)}
        self._version = 0

    @property
    def version(self) -> int:
        return self._version

    def publish(self, flat: np.ndarray) -> None:
        self._version += 1
        ref = self._ray.put(np.asarray(flat))
        for k, h in enumerate(self.handles):
            if self._codes[k] is None:
                h.set_params.remote(self._version, ref)

    def messages(self, host: dict) -> list[dict]:
        ready, _ = self._ray.wait(list(self._pending), num_returns=len(self._pending), timeout=0)
        out = []
        for ref in ready:
            k = self._pending.pop(ref)
            try:
                out += self._ray.get(ref)
            except Exception as e:  # noqa: BLE001 - RayActorError, the loop's RuntimeError, ...
                self._codes[k] = f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}"
                continue
            self._pending[self.handles[k].take.remote()] = k
        return out

    def exitcodes(self) -> list:
        return list(self._codes)

    def close(self) -> None:
        try:
            self._ray.get([h.stop.remote() for k, h in enumerate(self.handles) if self._codes[k] is None], timeout=20)
        except Exception:  # noqa: BLE001 - a collector already gone
            pass
        for h in self.handles:
            self._ray.kill(h)
        if self._started:
            self._ray.shutdown()


class _SyncCollectors:
    """Backend "sync", the synchronous control: the workers' :class:`Stepper` objects run in the trainer's process in
    lockstep with the updates; before each call of updates the workers (in turn) are stepped until ``learning_starts
    + updates * workers * control_hz / update_hz`` env steps are taken: the rates' update-to-data ratio (5, 2.5, 1.25
    updates per env step at 1, 2, 4 workers) with no wall clock, no arrival order, and so reproducible bitwise."""

    def __init__(self, agent_cfg: dict, cfg: AsyncConfig, seeds: list[int], n_params: int):
        self.handles = [Stepper(k, agent_cfg, asdict(cfg), wseed) for k, wseed in enumerate(seeds)]
        self._per_update = len(seeds) * cfg.control_hz / cfg.update_hz
        self._learning_starts = cfg.learning_starts
        self._stepped: int | None = None  # env steps taken (set from the run's count on the first call: resume)
        self.version = 0

    def publish(self, flat: np.ndarray) -> None:
        self.version += 1
        for w in self.handles:
            w.set_params(self.version, flat)

    def messages(self, host: dict) -> list[dict]:
        if self._stepped is None:
            self._stepped = host["env_steps"]
        target = self._learning_starts + math.ceil(host["updates"] * self._per_update)
        out = []
        while self._stepped < target:
            msg = self.handles[self._stepped % len(self.handles)].step()
            self._stepped += 1
            if msg is not None:
                out.append(msg)
        return out

    def exitcodes(self) -> list:
        return [None] * len(self.handles)

    def close(self) -> None:
        for w in self.handles:
            w.env.close()


_LIGHT_XLA = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"  # collectors: one thread each


class _light_xla:
    """XLA_FLAGS for the spawned collector processes (light: one thread each), the caller's put back after."""

    def __enter__(self):
        self._old = os.environ.get("XLA_FLAGS")
        os.environ["XLA_FLAGS"] = _LIGHT_XLA

    def __exit__(self, *exc):
        if self._old is None:
            os.environ.pop("XLA_FLAGS", None)
        else:
            os.environ["XLA_FLAGS"] = self._old


# ----------------------------------------------------------------------------------------------
# Trainer
# ----------------------------------------------------------------------------------------------


def _drain(collectors, replay, add: Callable, pad: int, host: dict):
    """Move every chunk the collectors sent since the last call into the replay (padded to ``pad`` rows, the
    padding masked out); count its env steps, episodes and the sending collector's steps in ``host``."""
    for msg in collectors.messages(host):
        n = len(msg["reward"])
        items = {f: np.zeros((pad, *np.shape(msg[f])[1:]), np.float32) for f in replay.data}
        for f in replay.data:
            items[f][:n] = msg[f]
        replay = add(replay, items, (np.arange(pad) < n).astype(np.float32))
        host["env_steps"] += n
        host["episodes"] += msg["episodes"]
        host["steps_by_worker"][msg["worker"]] += n
    return replay


def _report_dead(collectors, host: dict, life: Lifecycle) -> None:
    """Record each collector that exited since the last call (``host["dead"]``) in the progress output
    and the run's status; training goes on."""
    codes = collectors.exitcodes()
    for k, code in enumerate(codes):
        if code is not None and k not in host["dead"]:
            host["dead"].append(k)
            alive = sum(c is None for c in codes)
            msg = (f"collector {k} died (exit code {code}) at update {host['updates']}; "
                   f"training goes on with {alive} collector(s)")
            life.say(msg)
            life.set_status("running", msg)


@runs.exclusive
def run_async(agent_cfg: hparams.NAFConfig, cfg: AsyncConfig, run_dir: str | Path, seed: int,
              record: Mapping[str, Any] | None = None, resume: bool = False, name: str = "",
              meta: dict | None = None, on_update=None) -> dict:
    """Train NAF with ``cfg.workers`` asynchronous collectors into ``run_dir``; returns the last metrics row.

    ``on_update(updates, handles)`` is called after every compiled update call with the collectors' processes
    (backend "process") or actor handles (backend "ray"); tests use it to kill a collector mid-run."""
    life = Lifecycle.open(run_dir, {**(record or {}), "agent": agent_cfg, "async": asdict(cfg), "seed": seed}, COLUMNS,
                          resume=resume, total=cfg.total_updates, meta=meta, name=name, step_column="updates",
                          progress_every_s=cfg.progress_every_s)
    if life.finished is not None:
        return life.finished
    obs_dim, act_dim = dims(functools.partial(tasks.make, cfg.task), obs_fn)
    agent = NAF(agent_cfg, obs_dim, act_dim)
    greedy = jax.jit(lambda st, o: agent.act(st, o, False)[1])

    def updates(c: Carry, rb, n: int):
        c = scan_updates(agent, METRIC_NAMES, c, rb, n)
        return c, c.healthy

    update = jax.jit(updates, static_argnames=("n",), donate_argnums=0)
    add = jax.jit(replay_add_batch, donate_argnums=0)
    carry = Carry(agent.init(jax.random.PRNGKey(seed)), None, jax.random.PRNGKey(seed + 1), jnp.array(True),
                  metric_zeros(METRIC_NAMES), metric_zeros(METRIC_NAMES))
    replay = replay_init(transition_spec(obs_dim, act_dim), cfg.replay_capacity)
    host = {"updates": 0, "env_steps": 0, "episodes": 0, "wall_time": 0.0, "eval_time": 0.0, "restarts": 0,
            "dead": [], "eval_index": 0, "steps_by_worker": [0] * cfg.workers}
    ckpt = life.restore()
    if ckpt is not None:
        carry = carry._replace(agent=ckpt.tree("agent/", carry.agent), key=ckpt.array("key"))
        replay = replay_from_host(replay, ckpt.sub("replay/"))
        host = {**ckpt.host, "restarts": ckpt.host["restarts"] + 1}
    flat, _ = ravel_pytree(_policy_tree(carry.agent))
    n_params = int(flat.size)
    eval_env = tasks.make(cfg.task, seed=seed + 1_000_003)
    to_env = action_map(eval_env.action_space)
    pad = cfg.send_every

    # Compile the trainer's calls before the collectors start (a cold trainer would let them run ahead).
    jax.block_until_ready(update(jax.tree_util.tree_map(jnp.copy, carry), replay, n=cfg.chunk))
    greedy(carry.agent, jnp.zeros((obs_dim,), jnp.float32))
    seeds = [seed * 1000 + 17 * k + 1 + 7919 * host["restarts"] for k in range(cfg.workers)]
    backends = {"process": _ProcessCollectors, "ray": _RayCollectors, "sync": _SyncCollectors}
    collectors = backends[cfg.backend](asdict(agent_cfg), cfg, seeds, n_params)

    def publish():
        collectors.publish(np.asarray(ravel_pytree(_policy_tree(carry.agent))[0]))

    publish()

    life.start_clock(host["wall_time"], host["updates"])
    t_train0, u_train0 = None, host["updates"]
    last_row_t = time.perf_counter()
    last_row = (host["updates"], host["env_steps"])
    next_eval = (host["updates"] // cfg.eval_every_updates + 1) * cfg.eval_every_updates
    next_ckpt = (host["updates"] // cfg.checkpoint_every_updates + 1) * cfg.checkpoint_every_updates

    def log_row(carry: Carry) -> Carry:
        """Test the greedy policy (training pauses), append a metrics row."""
        nonlocal last_row, last_row_t
        te = time.perf_counter()
        rets, dists = evaluate(eval_env, greedy, carry.agent, cfg.eval_episodes,
                               seed + 7919 * (host["eval_index"] + 1), to_env, obs_fn)
        host["eval_time"] += time.perf_counter() - te
        now = time.perf_counter()
        msum, mcount = jax.device_get((carry.msum, carry.mcount))
        du, ds, dt = host["updates"] - last_row[0], host["env_steps"] - last_row[1], max(now - last_row_t, 1e-9)
        life.append({"updates": host["updates"], "env_steps": host["env_steps"], "episodes": host["episodes"],
                     "wall_time": round(life.elapsed(), 3), "train_time": round(life.elapsed() - host["eval_time"], 3),
                     "eval_return": float(np.mean(rets)), "eval_return_std": float(np.std(rets)),
                     "eval_final_distance": float(np.mean(dists)) if dists is not None else None,
                     **metric_means(msum, mcount, METRIC_NAMES),
                     "workers_alive": sum(c is None for c in collectors.exitcodes()),
                     "updates_per_s": round(du / dt, 2), "steps_per_s": round(ds / dt, 2),
                     "param_version": collectors.version})
        carry = carry._replace(msum=metric_zeros(METRIC_NAMES), mcount=metric_zeros(METRIC_NAMES))
        last_row, last_row_t = (host["updates"], host["env_steps"]), now
        host["eval_index"] += 1
        life.say(f"update {host['updates']}: eval return {life.rows[-1]['eval_return']} "
                 f"({host['env_steps']} env steps, {life.rows[-1]['workers_alive']} collectors)")
        return carry

    try:
        while host["updates"] < cfg.total_updates:
            replay = _drain(collectors, replay, add, pad, host)
            _report_dead(collectors, host, life)
            if host["env_steps"] < cfg.learning_starts:
                if all(c is not None for c in collectors.exitcodes()):
                    replay = _drain(collectors, replay, add, pad, host)  # what they sent before they died
                if all(c is not None for c in collectors.exitcodes()) and host["env_steps"] < cfg.learning_starts:
                    msg = (f"every collector died before learning_starts = {cfg.learning_starts} transitions arrived "
                           f"({host['env_steps']}); exit codes {collectors.exitcodes()}")
                    life.set_status("failed", msg)
                    raise RuntimeError(msg)
                time.sleep(0.005)
                continue
            if t_train0 is None:
                t_train0, u_train0 = time.perf_counter(), host["updates"]
                if host["updates"] == 0:
                    carry = log_row(carry)  # the untrained policy
            wait = t_train0 + (host["updates"] - u_train0) / (cfg.update_hz * cfg.time_scale) - time.perf_counter()
            if wait > 0 and cfg.backend != "sync":  # (the synchronous control keeps the ratio by its steps)
                time.sleep(wait)
            n = min(cfg.chunk, cfg.total_updates - host["updates"])
            carry, healthy = update(carry, replay, n=n)
            host["updates"] += n
            if not bool(healthy):
                life.diverged(f"non-finite NAF losses at update {host['updates']}; the last good checkpoint in "
                              f"{life.ckpt_dir} is kept")
            if on_update is not None:
                on_update(host["updates"], collectors.handles)
            if host["updates"] % cfg.publish_every < n:
                publish()
            if host["updates"] >= next_eval or host["updates"] == cfg.total_updates:
                carry = log_row(carry)
                next_eval = (host["updates"] // cfg.eval_every_updates + 1) * cfg.eval_every_updates
            if host["updates"] >= next_ckpt:
                next_ckpt = (host["updates"] // cfg.checkpoint_every_updates + 1) * cfg.checkpoint_every_updates
                _save(life, carry, replay, host)
            life.progress(host["updates"], extra=f"; {host['env_steps']} env steps")
    finally:
        collectors.close()
    if not life.saved_at(host["updates"]):
        _save(life, carry, replay, host)
    return life.finish(f"collectors that died: {host['dead']}" if host["dead"] else "", dead_collectors=host["dead"],
                       steps_by_worker=host["steps_by_worker"])


def _save(life: Lifecycle, carry: Carry, replay, host: dict) -> None:
    arrays = {**runs.flatten_tree(jax.device_get(carry.agent), "agent/"),
              **{f"replay/{k}": v for k, v in replay_to_host(replay).items()}, "key": np.asarray(carry.key)}
    life.save(host["updates"], arrays, host)


# ----------------------------------------------------------------------------------------------
# Fig. 3.7: the sweep's cells and the figure
# ----------------------------------------------------------------------------------------------


def _run(task: str, seed: int, configs, run_dir: str | Path, resume: bool, record, meta: dict | None = None, *,
         method: str) -> dict:
    """One asynchronous NAF run of ``task`` (``configs``: ``naf`` the learner, ``async`` the collectors and trainer)."""
    return run_async(configs["naf"], configs["async"], run_dir, seed, record, resume=resume,
                     name=f"{task}/{method}/seed{seed}", meta=meta)


def _presets(task: str, *, workers: int) -> dict:
    return {"naf": hparams.naf_config("naf"), "async": replace(AsyncConfig(), {"task": task, "workers": workers})}


METHODS: dict[str, Method] = {
    f"w{n}": Method(f"w{n}", functools.partial(_run, method=f"w{n}"), functools.partial(_presets, workers=n),
                    f"asynchronous NAF with {n} collector process{'es' if n > 1 else ''} (Fig. 3.7)")
    for n in (1, 2, 4)}
METHODS.update({f"{k}-{b}": m.variant(f"{k}-{b}", m.doc + doc, **{"async": {"backend": b}})
                for k, m in list(METHODS.items())
                for b, doc in (("ray", ", as Ray actors"), ("sync", ": the synchronous control at its update-to-data ratio"))})
"""fig_3_7's methods: 1, 2 and 4 collector processes, the same as Ray actors (``w2-ray``: a local Ray instance, or
the cluster that ``RAY_ADDRESS`` names) and the synchronous control at each one's update-to-data ratio (``w2-sync``);
typed ``common.methods.Method``s, groups ``naf`` and ``async``."""


def workers_of(method: str, task: str = "reacher7dof") -> int:
    """The number of collector processes of a :data:`METHODS` name (``w2`` -> 2)."""
    return lookup(METHODS, method, "asynchronous NAF").configs(task)["async"].workers


def run_cell(cell, budget: str, run_dir: Path, resume: bool) -> None:
    """The sweep's entry point for fig_3_7 cells; overrides ``naf.<field>`` and ``async.<field>``."""
    methods.run_cell(METHODS, cell, budget, run_dir, resume)


# Fig. 3.7 (asynchronous NAF, 3.4.1): 1, 2, 4 workers on the 7-DoF reacher. Local: the robots' own rates
# (20 Hz collectors, trainer at most 100 updates/s, time_scale 1), 30,000 updates (5 minutes), 5 seeds; run
# one cell at a time (--workers 1: the rates are wall-clock rates). Paper: 3 x longer, 5 seeds.
# With the synchronous control at each one's update-to-data ratio (not throttled: minutes a run).
EXPERIMENT = "fig_3_7"
_GRID_METHODS = ("w1", "w2", "w4", "w1-sync", "w2-sync", "w4-sync")
_LOCAL = {"async.time_scale": 1.0, "async.total_updates": 30_000, "async.eval_every_updates": 1_500,
          "async.eval_episodes": 5, "async.checkpoint_every_updates": 15_000}
GRIDS: dict[str, Grid] = {
    "smoke": Grid(("reacher7dof",), ("w1", "w2"), (0,),
                  overrides={"async.time_scale": 10.0, "async.total_updates": 400, "async.learning_starts": 200,
                             "async.eval_every_updates": 200, "async.eval_episodes": 2, "async.progress_every_s": 0.0}),
    "local": Grid(("reacher7dof",), _GRID_METHODS, (0, 1, 2, 3, 4), overrides=_LOCAL),  # = experiments.LOCAL_SEEDS
    "paper": Grid(("reacher7dof",), _GRID_METHODS, (0, 1, 2, 3, 4),
                  overrides={**_LOCAL, "async.total_updates": 90_000, "async.checkpoint_every_updates": 30_000}),
}
"""fig_3_7's cells per budget, of :data:`METHODS`; ``papers.naf_icml16.experiments`` registers the experiment
(named :data:`EXPERIMENT`, run by :func:`run_cell`) and :func:`report` reads its done runs."""


def _done_runs(root: Path, budget: str) -> dict[int, list[dict]]:
    """workers -> metrics (``runs.read_metrics``) of the done fig_3_7 runs of ``budget`` under ``root``."""
    by_w: dict[int, list] = {}
    for cell in GRIDS[budget].cells("naf_icml16", EXPERIMENT):
        d = cell.run_dir(root)
        status = runs.read_status(d) if d.exists() else None
        if status is not None and status.get("state") == "done":
            by_w.setdefault(workers_of(cell.method), []).append(runs.read_metrics(d / "metrics.csv"))
    return dict(sorted(by_w.items()))


def report(root: str | Path = "runs", budget: str = "local", out: str | Path = "papers/naf_icml16/results") -> Path:
    """Fig. 3.7's two panels (test return against updates and against wall time; mean over seeds, shaded
    range) as ``fig_3_7.png``, and ``fig_3_7.csv``: per worker count the seeds, the env steps collected, the
    test return (mean +- sample std over seeds) after 1/3, 2/3 and all of the updates, and the mean test
    return over each third of the evaluations (less noisy than single evaluations) with its 95% bootstrap
    interval over seeds."""
    import matplotlib

    from common.report import bootstrap_ci, sample_std

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    root, out = Path(root), Path(out)
    by_w = _done_runs(root, budget)
    if not by_w:
        raise FileNotFoundError(f"no done fig_3_7 runs of budget {budget!r} under {root}")
    out.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    rows = ["workers,seeds,env_steps,updates,return_at_third,return_at_two_thirds,return_final,"
            "mean_first_third,mean_second_third,mean_last_third"]
    for w, ms in by_w.items():
        u = ms[0]["updates"]  # every run of a budget logs at the same updates
        ys = np.stack([m["eval_return"][: len(u)] for m in ms])
        for ax, x in ((axes[0], u), (axes[1], np.mean([m["wall_time"][: len(u)] for m in ms], 0))):
            ax.plot(x, ys.mean(0), label=f"{w} worker{'s' if w > 1 else ''}")
            ax.fill_between(x, ys.min(0), ys.max(0), alpha=0.2)
        n = len(u) - 1
        cols = [f"{ys[:, i].mean():.2f} +- {sample_std(ys[:, i]):.2f}" for i in (round(n / 3), round(2 * n / 3), n)]
        for part in np.array_split(np.arange(1, n + 1), 3):  # the evaluations after update 0, in thirds
            per_seed = ys[:, part].mean(1)
            lo, hi = bootstrap_ci(per_seed)
            cols.append(f"{per_seed.mean():.2f} +- {sample_std(per_seed):.2f} [{lo:.2f} {hi:.2f}]")
        steps = np.mean([m["env_steps"][-1] for m in ms])
        rows.append(f"{w},{len(ms)},{steps:.0f},{int(u[-1])},{','.join(cols)}")
    for ax, label in ((axes[0], "parameter updates"), (axes[1], "wall time (s, seed mean)")):
        ax.set_xlabel(label)
        ax.set_ylabel("test return")
        ax.legend()
    fig.suptitle(f"Fig. 3.7 analogue: asynchronous NAF on the 7-DoF reacher ({budget} budget)")
    fig.tight_layout()
    runs.save_png(fig, out / "fig_3_7.png")
    runs.atomic_write_text(out / "fig_3_7.csv", "\n".join(rows) + "\n")
    return out / "fig_3_7.png"


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(prog="python -m papers.naf_icml16.async_naf",
                                 description="Fig. 3.7 (asynchronous NAF): plot and summarize the done fig_3_7 runs")
    ap.add_argument("--runs-root", default="runs")
    ap.add_argument("--budget", default="local", choices=("smoke", "local", "paper"))
    ap.add_argument("--out", default="papers/naf_icml16/results")
    a = ap.parse_args()
    print(report(a.runs_root, a.budget, a.out))
