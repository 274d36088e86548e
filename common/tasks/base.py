"""Base classes and conventions of the MuJoCo task suite.

Every task of the three chapters (3.3 Table 3.1, 4.4, 5.5 / B.1.6) is built on
the pieces in this module and obeys the same conventions, so that learners,
the interaction loop and checkpoint/resume can treat all of them alike.

Conventions (every registered task; ``verify/test_tasks_*.py`` checks them)
---------------------------------------------------------------------------
1. Gymnasium API. ``reset(seed=None, options=None) -> (obs, info)`` and
   ``step(action) -> (obs, reward, terminated, truncated, info)``; the object
   returned by ``common.tasks.make`` is the raw environment
   (``env.unwrapped is env``) and passes ``gymnasium.utils.env_checker.check_env``.
2. ``terminated`` only for true terminal states of the MDP (a fallen walker);
   reaching the horizon sets ``truncated`` (exactly at step ``horizon``, as
   gymnasium's ``TimeLimit`` does, independent of ``terminated``). Learners
   must bootstrap through ``truncated`` and not through ``terminated``.
3. Observations are ``float32``: a ``Box`` or, for goal-conditioned tasks, a
   ``Dict`` with ``observation``, ``achieved_goal`` and ``desired_goal``
   (the GoalEnv convention), plus a vectorised
   ``compute_reward(achieved_goal, desired_goal, info)`` that equals the step
   reward, so that goal relabelling (HER, TDM, 5.2-5.3) can recompute rewards.
4. The action space is a float32 ``Box`` with declared finite bounds
   ([-1, 1] for our own models; gymnasium's tasks keep gymnasium's
   ``actuator_ctrlrange`` bounds). An action is written to ``data.ctrl``
   after clipping to the bounds (MuJoCo would clamp a limited actuator
   anyway; clipping here makes the stored control, part of the state, equal
   to the applied one).
5. All randomness of ``reset`` and ``step`` comes from gymnasium's
   ``self.np_random``. Saving ``env.unwrapped.np_random.bit_generator.state``
   before a reset and restoring it later reproduces the next episode
   bitwise. No ``dm_control`` ``task.random``, no global numpy RNG.
6. The seed is required: ``common.tasks.make(name, seed)`` seeds
   ``np_random`` (and the action/observation spaces' samplers) at once, so
   the first ``reset()`` after ``make`` equals ``reset(seed=seed)``.

True-dynamics access (used by NAF's model-based parts, 3.2, and by
checkpoint/resume): ``get_state`` / ``set_state``, ``simulate``, ``observe``,
``linearize`` and the tangent-space helpers come from the ``TrueDynamics``
mixin, documented with its conventions in ``common/tasks/true_dynamics.py``
and re-exported here together with ``STATE_SIG`` and ``state_slice``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import warnings
from collections.abc import Callable, Mapping, Sequence
from typing import Any, ClassVar

import gymnasium
import mujoco
import numpy as np
from gymnasium import spaces

# Re-exported: the tasks and their callers import these from base.
from .true_dynamics import STATE_SIG, TrueDynamics, state_slice  # noqa: F401

# ----------------------------------------------------------------------------
# Task specification
# ----------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class TaskSpec:
    """Static description of one registered task.

    Attributes:
        name: registry name, e.g. ``"HalfCheetah-v5"`` or ``"reacher7dof"``.
        chapter: thesis chapter whose experiments use it (3, 4 or 5).
        horizon: episode length in environment steps; ``truncated`` is set at
            exactly this step.
        obs_dim: size of the observation vector (for goal tasks: of
            ``obs["observation"]``).
        act_dim: size of the action vector.
        goal_conditioned: Dict observation with achieved/desired goals.
        goal_components: one name per goal dimension (e.g. ``("x", "y")``).
        goal_indices: for each goal dimension, its index into the observation
            vector: ``achieved_goal == observation[goal_indices]`` (TDM's
            phi(s), 5.2; B.1.5 reward -|phi(s') - g| per dimension).
        goal_weights: per-dimension weights of that vectorised distance (B.1.6:
            ant position-and-velocity weighs position 0.1, velocity 0.9).
        reward_bounds: closed interval every step reward lies in (may be
            infinite where the reward is unbounded, e.g. forward velocity).
        frame_skip: physics steps per environment step.
        dt: seconds of simulated time per environment step.
        source: where the model comes from (gymnasium asset, dm_control suite
            domain, own MJCF under ``common/tasks/assets``).
        description: one line for tables.
    """

    name: str
    chapter: int
    horizon: int
    obs_dim: int
    act_dim: int
    goal_conditioned: bool = False
    goal_components: tuple[str, ...] = ()
    goal_indices: tuple[int, ...] = ()
    goal_weights: tuple[float, ...] = ()
    reward_bounds: tuple[float, float] = (-math.inf, math.inf)
    frame_skip: int = 1
    dt: float = 0.0
    source: str = ""
    description: str = ""

    def __post_init__(self) -> None:
        if self.chapter not in (3, 4, 5):
            raise ValueError(f"TaskSpec {self.name!r}: chapter={self.chapter}, allowed 3, 4 or 5")
        for field in ("horizon", "obs_dim", "act_dim", "frame_skip"):
            value = getattr(self, field)
            if not (isinstance(value, int) and value >= 1):
                raise ValueError(f"TaskSpec {self.name!r}: {field}={value!r}, must be an int >= 1")
        n = len(self.goal_components)
        if self.goal_conditioned:
            if n == 0:
                raise ValueError(f"TaskSpec {self.name!r}: goal_conditioned needs goal_components")
            if len(self.goal_indices) != n or len(self.goal_weights) != n:
                raise ValueError(
                    f"TaskSpec {self.name!r}: goal_components ({n}), goal_indices "
                    f"({len(self.goal_indices)}) and goal_weights ({len(self.goal_weights)}) "
                    "must have the same length"
                )
            bad = [i for i in self.goal_indices if not 0 <= i < self.obs_dim]
            if bad:
                raise ValueError(
                    f"TaskSpec {self.name!r}: goal_indices {bad} outside [0, {self.obs_dim})"
                )
        elif n or self.goal_indices or self.goal_weights:
            raise ValueError(f"TaskSpec {self.name!r}: goal fields set but goal_conditioned=False")
        lo, hi = self.reward_bounds
        if not lo <= hi:
            raise ValueError(f"TaskSpec {self.name!r}: reward_bounds {self.reward_bounds} not ordered")

    @property
    def goal_dim(self) -> int:
        return len(self.goal_components)


# ----------------------------------------------------------------------------
# Model helpers
# ----------------------------------------------------------------------------


def compile_model(
    xml: str | None = None,
    *,
    path: str | None = None,
    assets: Mapping[str, bytes] | None = None,
    edit: Callable[[mujoco.MjSpec], None] | None = None,
) -> mujoco.MjModel:
    """Compile an MJCF model from a string or a file, optionally editing it first.

    ``edit`` receives the ``mujoco.MjSpec`` before compilation; use it to change
    a stock model without copying its XML (e.g. ``actuator.gear`` of the ant,
    B.1.6, or ``spec.nuserdata`` to store a goal in the state).
    """
    if (xml is None) == (path is None):
        raise ValueError("compile_model: give exactly one of xml= or path=")
    with quiet_settotalmass_warning():
        if path is not None:
            spec = mujoco.MjSpec.from_file(path)
        else:
            spec = mujoco.MjSpec.from_string(xml, assets=dict(assets) if assets else None)
        if edit is not None:
            edit(spec)
        return spec.compile()


@contextlib.contextmanager
def quiet_settotalmass_warning():
    """Drop MuJoCo's deprecation warning for ``<compiler settotalmass>`` while loading.

    gym's ``half_cheetah.xml`` uses the attribute, which MuJoCo 4 still applies
    but warns about, on stdout and in a ``MUJOCO_LOG.TXT`` in the working
    directory. Inside this block that one message is dropped and every other
    MuJoCo warning becomes a Python ``RuntimeWarning``; the previous handler is
    restored on exit.
    """
    previous = mujoco.get_mju_user_warning()

    def handler(message: str) -> None:
        if "settotalmass" not in message:
            warnings.warn(f"MuJoCo: {message}", RuntimeWarning, stacklevel=2)

    mujoco.set_mju_user_warning(handler)
    try:
        with warnings.catch_warnings():
            # MjSpec.compile re-raises compiler warnings as Python UserWarnings.
            warnings.filterwarnings("ignore", message=".*settotalmass.*")
            yield
    finally:
        mujoco.set_mju_user_warning(previous)


def dm_control_model(domain: str, edit: Callable[[mujoco.MjSpec], None] | None = None, **kwargs):
    """The MJCF of a ``dm_control.suite`` domain compiled as a plain ``MjModel``.

    Only the model is taken from dm_control; tasks, rewards and randomness are
    ours (convention 5: dm_control's ``task.random`` is never used). ``kwargs``
    go to the domain's ``get_model_and_assets`` (e.g. ``n_joints=6`` for
    swimmer).
    """
    import importlib

    try:
        module = importlib.import_module(f"dm_control.suite.{domain}")
    except ModuleNotFoundError as exc:
        raise ValueError(f"dm_control.suite has no domain {domain!r}") from exc
    xml, assets = module.get_model_and_assets(**kwargs)
    if isinstance(xml, bytes):
        xml = xml.decode()
    return compile_model(xml, assets=assets, edit=edit)


def weighted_sum(values: np.ndarray, weights: Sequence[float] | np.ndarray | None = None) -> np.ndarray:
    """``sum_j w_j values[..., j]``, bitwise independent of the leading (batch) shape.

    Rewards must be bitwise the same whether ``compute_reward`` gets one goal
    or a batch (relabelling recomputes them), which BLAS dot products and
    ``np.linalg.norm`` do not promise across shapes. The products are
    elementwise (exact per element); the sum runs over the last axis of a
    C-contiguous array, which numpy reduces row by row with the same inner loop
    for any number of rows (``verify/test_tasks_core.py`` checks it).
    """
    values = np.asarray(values, dtype=np.float64)
    if weights is not None:
        values = values * np.asarray(weights, dtype=np.float64)
    return np.ascontiguousarray(values).sum(axis=-1)


def euclidean(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``||a - b||_2`` over the last axis, bitwise independent of the batch shape."""
    diff = np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)
    return np.sqrt(weighted_sum(diff * diff))


def _float32_box(space: spaces.Box) -> spaces.Box:
    return spaces.Box(low=-np.inf, high=np.inf, shape=space.shape, dtype=np.float32)


# ----------------------------------------------------------------------------
# Our own MuJoCo tasks (own MJCF, dm_control models, edited gymnasium models)
# ----------------------------------------------------------------------------


def free_camera(model: mujoco.MjModel, settings: dict) -> mujoco.MjvCamera:
    """MuJoCo's default free camera of ``model`` with ``settings`` (distance, azimuth, lookat, ...)
    applied; a ``trackbodyid`` >= 0 makes it a tracking camera."""
    cam = mujoco.MjvCamera()
    mujoco.mjv_defaultFreeCamera(model, cam)
    for key, value in settings.items():
        if key == "lookat":
            cam.lookat[:] = value
        else:
            setattr(cam, key, value)
    if cam.trackbodyid >= 0:
        cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
    return cam


class MujocoTask(TrueDynamics, gymnasium.Env):
    """Base of every task whose model we load ourselves.

    Subclasses call ``super().__init__(model, frame_skip=..., horizon=...,
    observation_space=...)`` and implement

    * ``_reset_task()``: sample the start state (and goal) with
      ``self.np_random`` into ``self.data`` after ``mj_resetData``; ``mj_forward``
      runs afterwards;
    * ``_observe()``: observation of ``self.data`` (float32);
    * ``_reward(action, before) -> (reward, terminated, info)``: after the
      physics; ``before`` is what ``_before_step()`` returned (default
      ``None``), for rewards that compare two states.

    After the ``frame_skip`` physics steps ``mj_kinematics`` runs, so body,
    geom and site poses in ``self.data`` belong to the current ``qpos`` (after
    ``mj_step`` alone they belong to the state before its last integration):
    observations are functions of the current state, the same after a step and
    after ``set_state``. This does not change the trajectory (``mj_step``
    recomputes all of it).

    The action is clipped to ``action_space`` and written to ``data.ctrl``.
    Rendering: ``render_mode="rgb_array"`` with a free camera from
    ``camera`` (``mujoco.MjvCamera`` fields; ``trackbodyid`` follows a body).
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self,
        model: mujoco.MjModel,
        *,
        frame_skip: int,
        horizon: int,
        observation_space: spaces.Space,
        render_mode: str | None = None,
        width: int = 240,
        height: int = 240,
        camera: Mapping[str, Any] | None = None,
    ) -> None:
        if frame_skip < 1 or horizon < 1:
            raise ValueError(f"frame_skip={frame_skip}, horizon={horizon}: both must be >= 1")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode={render_mode!r}, allowed None or 'rgb_array'")
        self.model = model
        self.data = mujoco.MjData(model)
        self.frame_skip = int(frame_skip)
        self.horizon = int(horizon)
        self.observation_space = observation_space
        low, high = model.actuator_ctrlrange.T.astype(np.float32)
        limited = model.actuator_ctrllimited.astype(bool)
        if not limited.all():
            raise ValueError(
                f"{type(self).__name__}: every actuator needs ctrllimited (convention 4); "
                f"unlimited: {np.flatnonzero(~limited).tolist()}"
            )
        self.action_space = spaces.Box(low=low, high=high, dtype=np.float32)
        self._act_low, self._act_high = low.astype(np.float64), high.astype(np.float64)
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": max(1, round(1.0 / self.dt))}
        self._width, self._height = width, height
        self._camera = dict(camera or {})
        self._renderer: mujoco.Renderer | None = None
        self._elapsed: int | None = None

    @property
    def dt(self) -> float:
        """Simulated seconds per environment step."""
        return float(self.model.opt.timestep) * self.frame_skip

    @property
    def elapsed_steps(self) -> int | None:
        """Steps taken in the current episode (``None`` before the first reset)."""
        return self._elapsed

    # -- gymnasium API ---------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        mujoco.mj_resetData(self.model, self.data)
        self._reset_task()
        mujoco.mj_forward(self.model, self.data)
        self._elapsed = 0
        return self._observe(), self._reset_info()

    def step(self, action):
        if self._elapsed is None:
            raise RuntimeError(f"{type(self).__name__}: call reset() before step()")
        obs, reward, terminated, info = self._raw_step(action)
        self._elapsed += 1
        truncated = self._elapsed >= self.horizon
        return obs, reward, terminated, truncated, info

    def _raw_step(self, action):
        action, before = self._physics_step(action)
        reward, terminated, info = self._reward(action, before)
        return self._observe(), float(reward), bool(terminated), info

    def _physics_step(self, action) -> tuple[np.ndarray, Any]:
        """Validate and apply ``action`` for ``frame_skip`` physics steps; returns it and ``before``."""
        action = np.asarray(action, dtype=np.float64)
        if action.shape != self.action_space.shape:
            raise ValueError(
                f"{type(self).__name__}: action shape {action.shape}, expected {self.action_space.shape}"
            )
        if not np.all(np.isfinite(action)):
            raise ValueError(f"{type(self).__name__}: non-finite action {action}")
        before = self._before_step()
        self.data.ctrl[:] = np.clip(action, self._act_low, self._act_high)
        mujoco.mj_step(self.model, self.data, nstep=self.frame_skip)
        mujoco.mj_kinematics(self.model, self.data)
        return action, before

    @property
    def reward_reads_state(self) -> bool:
        """Whether the reward looks at the state before the step (the task overrides ``_before_step``);
        if not, it is a function of the action and the next state alone."""
        return type(self)._before_step is not MujocoTask._before_step

    def transition_rewards(self, states: np.ndarray, actions: np.ndarray, next_states: np.ndarray) -> np.ndarray:
        """Rewards of the steps ``states[i] --actions[i]--> next_states[i]`` without simulating them: the
        task's reward at ``next_states[i]`` (any state: a perturbed or predicted one) with ``before`` taken at
        ``states[i]``. Equals ``simulate``'s reward where ``next_states[i]`` is the true successor (both read
        the same fields after ``mj_kinematics`` / ``mj_forward``). The running episode is untouched."""
        actions = np.asarray(actions, np.float64)
        if actions.ndim != 2 or actions.shape[1] != self.model.nu or not len(states) == len(actions) == len(next_states):
            raise ValueError(f"transition_rewards: need states (m, {self.state_size}), actions (m, {self.model.nu}), "
                             f"next_states (m, {self.state_size}); got {len(states)} states, actions {actions.shape}, "
                             f"{len(next_states)} next states")
        backup = self._scratch_data("simulate")
        mujoco.mj_copyData(backup, self.model, self.data)
        reads = self.reward_reads_state
        out = np.empty(len(actions))
        try:
            for i, action in enumerate(actions):
                before = None
                if reads:
                    self.set_state(states[i])
                    before = self._before_step()
                self.set_state(next_states[i])
                out[i] = self._reward(action, before)[0]
        finally:
            mujoco.mj_copyData(self.data, self.model, backup)
        return out

    def render(self):
        if self.render_mode != "rgb_array":
            raise ValueError(f"{type(self).__name__}: render() needs render_mode='rgb_array'")
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, self._height, self._width)
        self._renderer.update_scene(self.data, camera=self.render_camera())
        return self._renderer.render().copy()

    def render_camera(self) -> mujoco.MjvCamera:
        """The free camera used by ``render`` and ``python -m common.tasks show``."""
        return free_camera(self.model, self._camera)

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # -- hooks -----------------------------------------------------------------------
    def _reset_task(self) -> None:
        raise NotImplementedError

    def _observe(self):
        raise NotImplementedError

    def _reward(self, action: np.ndarray, before: Any) -> tuple[float, bool, dict]:
        raise NotImplementedError

    def _before_step(self) -> Any:
        return None

    def _reset_info(self) -> dict:
        return {}


class GoalTask(MujocoTask):
    """Goal-conditioned task (GoalEnv convention, chapter 5).

    The desired goal lives in ``data.userdata[:goal_dim]`` (so it is part of
    ``get_state()``); ``achieved_goal = observation[goal_indices]``. The
    observation space is a ``Dict`` of float32 boxes. Subclasses set the goal
    in ``_reset_task`` with ``_set_goal`` and implement ``compute_reward``
    (vectorised over leading axes); the step reward is
    ``compute_reward(achieved_goal, desired_goal, info)`` of the new
    observation. ``terminated`` is always False: 5.5 says episodes end "when
    either the goal is reached or the time horizon is reached" but gives no
    reach threshold, and the authors' code runs fixed-length paths; we keep
    the fixed horizon (see the README).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        *,
        obs_dim: int,
        goal_indices: Sequence[int],
        goal_weights: Sequence[float],
        **kwargs: Any,
    ) -> None:
        goal_dim = len(goal_indices)
        if model.nuserdata < goal_dim:
            raise ValueError(
                f"{type(self).__name__}: model.nuserdata={model.nuserdata} < goal_dim={goal_dim}"
            )
        self.goal_indices = np.asarray(goal_indices, dtype=np.int64)
        self.goal_weights = np.asarray(goal_weights, dtype=np.float64)
        box = spaces.Box(-np.inf, np.inf, shape=(obs_dim,), dtype=np.float32)
        goal_box = spaces.Box(-np.inf, np.inf, shape=(goal_dim,), dtype=np.float32)
        observation_space = spaces.Dict(
            {"observation": box, "achieved_goal": goal_box, "desired_goal": goal_box}
        )
        super().__init__(model, observation_space=observation_space, **kwargs)

    @property
    def goal(self) -> np.ndarray:
        """The desired goal of the episode (float64 copy of ``data.userdata``)."""
        return self.data.userdata[: len(self.goal_indices)].copy()

    def _set_goal(self, goal: np.ndarray) -> None:
        self.data.userdata[: len(self.goal_indices)] = goal

    def _observation_vector(self, data: mujoco.MjData) -> np.ndarray:
        raise NotImplementedError

    def _observe(self):
        obs = self._observation_vector(self.data).astype(np.float32)
        return {
            "observation": obs,
            "achieved_goal": obs[self.goal_indices].copy(),
            "desired_goal": self.goal.astype(np.float32),
        }

    def _raw_step(self, action):
        self._physics_step(action)
        obs = self._observe()
        achieved, desired = obs["achieved_goal"], obs["desired_goal"]
        reward = self.compute_reward(achieved, desired, {})
        info = {
            "goal_distance": float(self.goal_distance(achieved, desired)),
            "task_distance": float(self.task_distance(achieved, desired)),
        }
        return obs, float(reward), False, info

    def goal_distance(self, achieved_goal: np.ndarray, desired_goal: np.ndarray) -> np.ndarray:
        """TDM's weighted L1 distance sum_j w_j |achieved_j - desired_j| (B.1.3, B.1.5)."""
        diff = np.abs(np.asarray(achieved_goal, np.float64) - np.asarray(desired_goal, np.float64))
        return weighted_sum(diff, self.goal_weights)

    def task_distance(self, achieved_goal: np.ndarray, desired_goal: np.ndarray) -> np.ndarray:
        """The distance the chapter reports (Fig. 5.2 "final distance to the goal").

        Default: ``goal_distance``; tasks whose thesis metric differs override it
        (the reacher's tip distance, the pusher's puck-to-target distance).
        """
        return self.goal_distance(achieved_goal, desired_goal)

    def compute_reward(self, achieved_goal, desired_goal, info) -> np.ndarray:
        raise NotImplementedError
