"""Chapter 4 (IPG, section 4.4) tasks: gymnasium's MuJoCo ``-v5`` environments.

The thesis ran ``HalfCheetah-v1``, ``Ant-v1``, ``Walker2d-v1`` (its "Walker-v1")
and ``Humanoid-v1`` of OpenAI Gym on mujoco-py (4.4, Table 4.2); those
versions need the retired mujoco-py and MuJoCo 1.x, so we use gymnasium's
current ``-v5`` versions of the same robots. The
differences we know of are listed in ``common/tasks/README.md``. The shared
DDPG demo also needs ``Reacher-v5`` and ``InvertedPendulum-v5``, and
``Hopper-v5`` is registered beside them (tasks of the Q-Prop
paper's Table 1).

Each class is gymnasium's own environment class (reward, termination, reset
noise and observation untouched, built with its default arguments) with our
conventions added by ``GymTask`` (``base.py``): the episode horizon (1000
steps, gymnasium's ``max_episode_steps``; 50 for Reacher) counted inside
the env, float32 observations, actions clipped to the bounds, and
true-dynamics access. ``get_state``/``set_state(state)``/``simulate``/
``linearize`` work for all; ``set_state(qpos, qvel)`` keeps gymnasium's
meaning. Observation-space linearization (``coords="obs"``) exists where the
observation is a selection of qpos/qvel (HalfCheetah, Hopper, Walker2d,
InvertedPendulum; Hopper's and Walker2d's qvel clip at +-10 enters as a zero
Jacobian row); Ant's and Humanoid's observations contain contact forces and
com-based quantities, and Reacher's reads body positions one physics substep
stale, so those offer ``coords="state"`` only.
"""

from __future__ import annotations

from typing import Any, ClassVar

import mujoco
import numpy as np
from gymnasium.envs.mujoco.ant_v5 import AntEnv
from gymnasium.envs.mujoco.half_cheetah_v5 import HalfCheetahEnv
from gymnasium.envs.mujoco.hopper_v5 import HopperEnv
from gymnasium.envs.mujoco.humanoid_v5 import HumanoidEnv
from gymnasium.envs.mujoco.inverted_pendulum_v5 import InvertedPendulumEnv
from gymnasium.envs.mujoco.reacher_v5 import ReacherEnv
from gymnasium.envs.mujoco.walker2d_v5 import Walker2dEnv

from .base import TaskSpec, TrueDynamics, _float32_box, free_camera, quiet_settotalmass_warning
from .registry import register


class GymTask(TrueDynamics):
    """Our conventions over a gymnasium ``MujocoEnv`` subclass (put first in the bases)."""

    horizon: int
    camera: ClassVar[dict[str, Any]] = {}
    HORIZON: ClassVar[int] = 1000  # gymnasium's max_episode_steps
    # For coords="obs": the observation is qpos[OBS_SKIP_QPOS:] + qvel (None: not a
    # selection of the state), with qvel clipped at +-OBS_CLIP_QVEL (None: unclipped).
    OBS_SKIP_QPOS: ClassVar[int | None] = None
    OBS_CLIP_QVEL: ClassVar[float | None] = None
    # obs = x[_obs_rows] (tangent coordinates) or None.
    _obs_rows: np.ndarray | None = None

    def __init__(self, **kwargs: Any) -> None:
        # The gymnasium class's own __init__ (next in the MRO after TrueDynamics).
        super(TrueDynamics, self).__init__(**kwargs)
        self.horizon = self.HORIZON
        self.observation_space = _float32_box(self.observation_space)
        self._elapsed: int | None = None
        if self.OBS_SKIP_QPOS is not None:
            self._obs_rows = _selection(self.OBS_SKIP_QPOS, self.model.nq, self.model.nv)

    @property
    def elapsed_steps(self) -> int | None:
        return self._elapsed

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = super().reset(seed=seed, options=options)
        self._elapsed = 0
        return np.asarray(obs, dtype=np.float32), info

    def step(self, action):
        if self._elapsed is None:
            raise RuntimeError(f"{type(self).__name__}: call reset() before step()")
        obs, reward, terminated, info = self._raw_step(action)
        self._elapsed += 1
        return obs, reward, terminated, self._elapsed >= self.horizon, info

    def _raw_step(self, action):
        # Keep the caller's dtype: gymnasium's control costs are computed from the
        # action as passed (float32 from a policy), and ours must equal theirs bitwise.
        action = np.asarray(action)
        if action.shape != self.action_space.shape or not np.all(np.isfinite(action)):
            raise ValueError(
                f"{type(self).__name__}: action must be finite with shape "
                f"{self.action_space.shape}, got {action!r}"
            )
        # The gymnasium class's own step (next in the MRO after TrueDynamics).
        obs, reward, terminated, _, info = super(TrueDynamics, self).step(self._clip_action(action))
        return np.asarray(obs, dtype=np.float32), float(reward), bool(terminated), info

    def _observe(self):
        return np.asarray(self._get_obs(), dtype=np.float32)

    def set_state(self, state, qvel=None):
        if qvel is not None:
            # gymnasium's set_state(qpos, qvel), called by its reset_model: exactly its
            # semantics (qpos and qvel written, mj_forward), so resets match gymnasium.
            qpos, qvel = np.asarray(state, np.float64), np.asarray(qvel, np.float64)
            if qpos.shape != (self.model.nq,) or qvel.shape != (self.model.nv,):
                raise ValueError(f"set_state(qpos, qvel): shapes {qpos.shape}, {qvel.shape}")
            self.data.qpos[:] = qpos
            self.data.qvel[:] = qvel
            mujoco.mj_forward(self.model, self.data)
            return
        TrueDynamics.set_state(self, state)

    def _sync_derived(self, data: mujoco.MjData) -> None:
        mujoco.mj_forward(self.model, data)
        # Contact forces (cfrc_ext) of Ant's/Humanoid's observation, as after a step.
        mujoco.mj_rnePostConstraint(self.model, data)

    def _observation_jacobian(self, data: mujoco.MjData) -> np.ndarray | None:
        if self._obs_rows is None:
            return None
        nx = self.tangent_size
        jac = np.eye(nx)[self._obs_rows]
        if self.OBS_CLIP_QVEL is not None:
            nv = self.model.nv
            clipped = np.abs(data.qvel) > self.OBS_CLIP_QVEL
            rows = np.flatnonzero(np.isin(self._obs_rows, nv + np.flatnonzero(clipped)))
            jac[rows] = 0.0
        return jac

    def render_camera(self) -> mujoco.MjvCamera:
        return free_camera(self.model, self.camera)


def _selection(skip_qpos: int, nq: int, nv: int) -> np.ndarray:
    return np.concatenate([np.arange(skip_qpos, nq), nv + np.arange(nv)])


class HalfCheetahV5(GymTask, HalfCheetahEnv):
    """``HalfCheetah-v5``: obs qpos[1:] (8) + qvel (9); reward forward velocity - 0.1|a|^2."""

    camera: ClassVar[dict[str, Any]] = {"trackbodyid": 1, "distance": 5.0, "elevation": -15.0, "azimuth": 90.0}
    OBS_SKIP_QPOS = 1

    def __init__(self, **kwargs: Any) -> None:
        with quiet_settotalmass_warning():
            super().__init__(**kwargs)


class AntV5(GymTask, AntEnv):
    """``Ant-v5``: obs qpos[2:] (13) + qvel (14) + clipped cfrc_ext of 13 bodies (78)."""

    camera: ClassVar[dict[str, Any]] = {"trackbodyid": 1, "distance": 6.0, "elevation": -25.0}


class Walker2dV5(GymTask, Walker2dEnv):
    """``Walker2d-v5``: obs qpos[1:] (8) + clip(qvel, +-10) (9); terminates when unhealthy."""

    camera: ClassVar[dict[str, Any]] = {"trackbodyid": 1, "distance": 5.0, "elevation": -15.0, "azimuth": 90.0}
    OBS_SKIP_QPOS, OBS_CLIP_QVEL = 1, 10.0


class HopperV5(GymTask, HopperEnv):
    """``Hopper-v5``: obs qpos[1:] (5) + clip(qvel, +-10) (6); terminates when unhealthy."""

    camera: ClassVar[dict[str, Any]] = {"trackbodyid": 1, "distance": 4.0, "elevation": -15.0, "azimuth": 90.0}
    OBS_SKIP_QPOS, OBS_CLIP_QVEL = 1, 10.0


class HumanoidV5(GymTask, HumanoidEnv):
    """``Humanoid-v5``: 348-D obs (qpos[2:], qvel, cinert, cvel, qfrc_actuator, cfrc_ext)."""

    camera: ClassVar[dict[str, Any]] = {"trackbodyid": 1, "distance": 5.0, "elevation": -15.0}


class ReacherV5(GymTask, ReacherEnv):
    """``Reacher-v5``: 2-link planar arm, 10-D obs, horizon 50 (gymnasium's)."""

    camera: ClassVar[dict[str, Any]] = {"distance": 0.9, "elevation": -90.0, "azimuth": 90.0, "lookat": [0.0, 0.0, 0.0]}
    HORIZON = 50


class InvertedPendulumV5(GymTask, InvertedPendulumEnv):
    """``InvertedPendulum-v5``: cart-pole balance, obs qpos + qvel (4), terminates at |angle| > 0.2."""

    camera: ClassVar[dict[str, Any]] = {"distance": 2.5, "elevation": 0.0, "azimuth": 90.0, "lookat": [0.0, 0.0, 0.5]}
    OBS_SKIP_QPOS = 0


_INF = float("inf")


def _register(cls: type[GymTask], name: str, *, obs: int, act: int, frame_skip: int, dt: float,
              description: str, bounds: tuple[float, float] = (-_INF, _INF)) -> None:
    """Register gymnasium's ``name`` as ``cls`` (horizon ``cls.HORIZON``; reward unbounded unless ``bounds``)."""
    register(
        TaskSpec(
            name=name,
            chapter=4,
            horizon=cls.HORIZON,
            obs_dim=obs,
            act_dim=act,
            reward_bounds=bounds,
            frame_skip=frame_skip,
            dt=dt,
            source=f"gymnasium==1.4.0 {name} (gymnasium.envs.mujoco, default arguments)",
            description=description,
        ),
        cls,
    )


_register(HalfCheetahV5, "HalfCheetah-v5", obs=17, act=6, frame_skip=5, dt=0.05,
          description="planar cheetah runs forward (4.4, Table 4.2)")
_register(AntV5, "Ant-v5", obs=105, act=8, frame_skip=5, dt=0.05,
          description="quadruped runs forward; terminates when torso z leaves [0.2, 1] (4.4)")
_register(Walker2dV5, "Walker2d-v5", obs=17, act=6, frame_skip=4, dt=0.008,
          description="planar biped walks forward; terminates when unhealthy (4.4)")
_register(HumanoidV5, "Humanoid-v5", obs=348, act=17, frame_skip=5, dt=0.015,
          description="3-D humanoid runs forward; terminates when torso z leaves [1, 2] (Fig. 4.2)")
_register(HopperV5, "Hopper-v5", obs=11, act=3, frame_skip=4, dt=0.008,
          description="planar one-legged hopper hops forward; terminates when unhealthy")
_register(ReacherV5, "Reacher-v5", obs=10, act=2, frame_skip=2, dt=0.02, bounds=(-_INF, 0.0),
          description="2-link arm reaches a random target; -dist - |a|^2")
_register(InvertedPendulumV5, "InvertedPendulum-v5", obs=4, act=1, frame_skip=2, dt=0.04, bounds=(0.0, 1.0),
          description="cart balances a pole; reward 1 per step until |angle| > 0.2")
