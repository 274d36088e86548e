"""Shared machinery of the chapter-3 tasks: the per-task constants of Table 3.1 and the base class.

``SPECS`` holds one ``Ch3Spec`` row per task (dimensions, control step,
horizon, reward scale, action cost, camera, model source and Table 3.2's
random-agent score); ``Ch3Task`` turns a row into class attributes and adds
the feature observations (``ch3_features``) and the reward scaling that every
task shares.  The task classes live in ``ch3_manipulation`` and
``ch3_locomotion``; ``ch3`` collects and registers them.

Shared reward pieces (all per environment step):

* ``smooth_distance(d) = sqrt(d^2 + delta^2) - delta``: the "smooth
  distance-to-goal" cost: quadratic within ``delta`` of the goal (so the
  gradient vanishes at the goal and a policy can settle, cf. 3.3.1's
  discussion of DDPG's tip "fluctuating around the target"), linear far away;
* ``action_cost = c_a * sum(a^2)``, ``c_a`` per task, small;
* ``reward = reward_scale * (task terms - action_cost)``, with ``reward_scale``
  calibrated per task so that a uniform random agent scores within a factor
  of 2 of Table 3.2's "-" column (``python -m common.tasks.ch3_tools
  calibrate``; the table is in ``common/tasks/README_ch3.md``).

All randomness comes from ``self.np_random`` (base convention 5); targets that
change between episodes are mocap bodies, so they are part of ``get_state()``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any, ClassVar

import mujoco
import numpy as np
from gymnasium import spaces

from . import ch3_features as F
from .base import MujocoTask


def smooth_distance(d: np.ndarray | float, delta: float) -> np.ndarray | float:
    """``sqrt(d^2 + delta^2) - delta``: ~``d^2 / (2 delta)`` near 0, ~``d - delta`` far away."""
    return np.sqrt(np.square(d) + delta * delta) - delta


@dataclasses.dataclass(frozen=True)
class Ch3Spec:
    """The per-task constants of one chapter-3 task, which ``Ch3Task`` turns into class attributes.

    ``obs_dim``, ``act_dim``, ``dt`` (s per environment step = ``frame_skip``
    physics steps) and ``horizon`` (steps) go into the registered ``TaskSpec``;
    ``reward_scale`` is ``s`` (calibrated, see the module docstring),
    ``action_cost`` is ``c_a``; ``camera`` holds the free-camera settings of
    ``render``; ``source`` names the model; ``table_3_2_random`` is Table 3.2's
    random-agent score that ``reward_scale`` was calibrated against.
    """

    obs_dim: int
    act_dim: int
    dt: float
    frame_skip: int
    horizon: int
    reward_scale: float
    action_cost: float
    camera: Mapping[str, Any] = dataclasses.field(hash=False)
    source: str
    table_3_2_random: float


SPECS: dict[str, Ch3Spec] = {
    # Table 3.1 "Cartpole" (swing-up); dm_control physics 0.01 s x 5, 5 s episodes.
    "cartpole": Ch3Spec(
        obs_dim=5, act_dim=1, dt=0.05, frame_skip=5, horizon=100, reward_scale=0.01, action_cost=0.1,
        camera={"distance": 4.5, "elevation": 0.0, "azimuth": 90.0, "lookat": (0.0, 0.0, 1.0)},
        source="dm_control cartpole.xml", table_3_2_random=-2.1,
    ),
    # Table 3.1 "Reacher" (3-DOF arm, random targets); physics 0.005 s x 4, 2 s episodes.
    "reacher": Ch3Spec(
        obs_dim=15, act_dim=3, dt=0.02, frame_skip=4, horizon=100, reward_scale=0.085, action_cost=0.01,
        camera={"distance": 0.9, "elevation": -90.0, "azimuth": 90.0, "lookat": (0.0, 0.0, 0.0)},
        source="own MJCF assets/ch3_reacher.xml", table_3_2_random=-2.3,
    ),
    # Table 3.1 "Peg" (2-D insertion into a fixed hole); physics 0.005 s x 4, 2 s episodes.
    "peg": Ch3Spec(
        obs_dim=13, act_dim=3, dt=0.02, frame_skip=4, horizon=100, reward_scale=0.44, action_cost=0.01,
        camera={"distance": 0.75, "elevation": -90.0, "azimuth": 90.0, "lookat": (0.1, 0.0, 0.0)},
        source="own MJCF assets/ch3_peg.xml", table_3_2_random=-11.0,
    ),
    # Table 3.1 "Gripper" (ball to a fixed target); dm_control physics 0.001 s x 40, ~150-step
    # episodes (3.3.3: "after 130 episodes (20,000 steps)").
    "gripper": Ch3Spec(
        obs_dim=39, act_dim=5, dt=0.04, frame_skip=40, horizon=150, reward_scale=0.16, action_cost=0.01,
        camera={"distance": 1.3, "elevation": 0.0, "azimuth": 90.0, "lookat": (0.0, 0.0, 0.4)},
        source="dm_control manipulator.xml, edited", table_3_2_random=-29.0,
    ),
    # Table 3.1 "GripperM" (DDPG's "movingGripper"); the gripper's step, cost and episode length.
    "gripperM": Ch3Spec(
        obs_dim=41, act_dim=6, dt=0.04, frame_skip=40, horizon=150, reward_scale=0.26, action_cost=0.01,
        camera={"distance": 1.9, "elevation": 0.0, "azimuth": 90.0, "lookat": (0.0, 0.0, 0.45)},
        source="dm_control manipulator.xml, edited: arm on a slide platform", table_3_2_random=-90.0,
    ),
    # Table 3.1 "Canada2d" (hockey-stick arm hits a puck to a random target); physics 0.005 s x 4, 3 s.
    "canada2d": Ch3Spec(
        obs_dim=21, act_dim=3, dt=0.02, frame_skip=4, horizon=150, reward_scale=0.13, action_cost=0.01,
        camera={"distance": 1.6, "elevation": -90.0, "azimuth": 90.0, "lookat": (0.3, 0.0, 0.0)},
        source="own MJCF assets/ch3_canada2d.xml", table_3_2_random=-12.0,
    ),
    # Table 3.1 "Cheetah" ("move forward as quickly as possible"); dm_control physics 0.01 s x 5, 10 s.
    "cheetah": Ch3Spec(
        obs_dim=17, act_dim=6, dt=0.05, frame_skip=5, horizon=200, reward_scale=0.005, action_cost=0.1,
        camera={"distance": 4.0, "elevation": -10.0, "azimuth": 90.0, "trackbodyid": 1},
        source="dm_control cheetah.xml", table_3_2_random=-0.3,
    ),
    # Table 3.1 "Swimmer6" (swim to a fixed target); dm_control physics 0.002 s x 20, 10 s episodes.
    "swimmer6": Ch3Spec(
        obs_dim=19, act_dim=6, dt=0.04, frame_skip=20, horizon=250, reward_scale=1.4, action_cost=0.01,
        camera={"distance": 2.0, "elevation": -90.0, "azimuth": 90.0, "lookat": (0.4, 0.0, 0.0)},
        source="dm_control swimmer.xml with 7 bodies (6 joints)", table_3_2_random=-325.0,
    ),
    # Table 3.1 "Ant" (to a fixed target "from a fixed starting position and posture"); physics 0.01 s x 5, 10 s.
    "ant": Ch3Spec(
        obs_dim=29, act_dim=8, dt=0.05, frame_skip=5, horizon=200, reward_scale=0.012, action_cost=0.01,
        camera={"distance": 5.0, "elevation": -35.0, "azimuth": 90.0, "lookat": (1.0, 0.0, 0.0)},
        source="own MJCF assets/ch3_ant.xml", table_3_2_random=-4.8,
    ),
    # Table 3.1 "Walker2d" (walk forward without falling); dm_control physics 0.0025 s x 10, 5 s episodes.
    "walker2d": Ch3Spec(
        obs_dim=24, act_dim=6, dt=0.025, frame_skip=10, horizon=200, reward_scale=0.11, action_cost=0.01,
        camera={"distance": 4.0, "elevation": -10.0, "azimuth": 90.0, "trackbodyid": 1},
        source="dm_control walker.xml", table_3_2_random=0.3,
    ),
}
"""One row per task of Table 3.1, in the registration order of ``TASKS``."""


class Ch3Task(MujocoTask):
    """Common machinery of the chapter-3 tasks: feature observations and reward scale.

    Subclasses define ``_features(model)`` (the observation layout, see
    ``ch3_features``), ``_reset_task`` and ``_task_reward(action, before) ->
    (terms, terminated, info)`` where ``terms`` is the unscaled reward before
    the action cost (fall penalties included).  A task class sets
    ``SPEC = SPECS[name]`` (its row of the table above), from which
    ``__init_subclass__`` derives the class attributes ``reward_scale``
    (``s``, calibrated, see the module docstring), ``action_cost`` (``c_a``;
    ``info["action_cost"]`` reports the unscaled ``c_a |a|^2``),
    ``frame_skip_default``, ``horizon_default``, ``camera_default``, and
    ``OBS_DIM``, ``ACT_DIM``, ``DT`` for the ``TaskSpec`` (registered without
    building the model; ``registry.make`` checks them against the env).
    """

    SPEC: ClassVar[Ch3Spec | None] = None
    OBS_DIM: ClassVar[int]
    ACT_DIM: ClassVar[int]
    DT: ClassVar[float]
    reward_scale: float = 1.0
    action_cost: float = 0.0
    frame_skip_default: int = 1
    horizon_default: int = 1
    camera_default: ClassVar[dict[str, Any]] = {}

    def __init_subclass__(cls, **kwargs: Any) -> None:
        """Class attributes from ``SPEC`` of a class that sets one (a subclass without inherits them)."""
        super().__init_subclass__(**kwargs)
        spec = cls.__dict__.get("SPEC")
        if spec is None:
            return
        cls.OBS_DIM, cls.ACT_DIM, cls.DT = spec.obs_dim, spec.act_dim, spec.dt
        cls.reward_scale = spec.reward_scale
        cls.action_cost = spec.action_cost
        cls.frame_skip_default = spec.frame_skip
        cls.horizon_default = spec.horizon
        cls.camera_default = dict(spec.camera)

    def __init__(self, model: mujoco.MjModel, *, render_mode: str | None = None,
                 width: int = 240, height: int = 240) -> None:
        self.obs_fn = F.Observation(self._features(model))
        box = spaces.Box(-np.inf, np.inf, shape=(self.obs_fn.size,), dtype=np.float32)
        super().__init__(
            model,
            frame_skip=self.frame_skip_default,
            horizon=self.horizon_default,
            observation_space=box,
            render_mode=render_mode,
            width=width,
            height=height,
            camera=self.camera_default,
        )

    # -- hooks of MujocoTask -------------------------------------------------------
    def _features(self, model: mujoco.MjModel) -> list[F.Feature]:
        raise NotImplementedError

    def _observe(self) -> np.ndarray:
        return self.obs_fn(self.model, self.data).astype(np.float32)

    def _observation_jacobian(self, data: mujoco.MjData) -> np.ndarray:
        return self.obs_fn.jacobian(self.model, data)

    def linearize(self, state, action, *, coords: str = "state", **kwargs):
        """The base class's ``linearize``; in ``coords="obs"`` constant rows map to themselves.

        ``A_o = C' A C^+`` (true_dynamics.py) gives a zero row to an observed quantity
        that is not in the tangent state (a target's mocap position, constant
        within the episode); its true next value is itself, so those rows of
        ``A_o`` become unit rows (``target' = target``).
        """
        A, B = super().linearize(state, action, coords=coords, **kwargs)
        rows = self.obs_fn.constant_rows()
        if coords == "obs" and rows.size:
            A[rows] = 0.0
            A[rows, rows] = 1.0
        return A, B

    def _reward(self, action: np.ndarray, before: Any) -> tuple[float, bool, dict]:
        a = self._clip_action(action)
        terms, terminated, info = self._task_reward(a, before)
        ctrl_cost = self.action_cost * float(a @ a)
        info["action_cost"] = ctrl_cost
        return self.reward_scale * (terms - ctrl_cost), terminated, info

    def _task_reward(self, action: np.ndarray, before: Any) -> tuple[float, bool, dict]:
        raise NotImplementedError

    # -- helpers ---------------------------------------------------------------------
    def _uniform(self, low, high, size=None) -> np.ndarray:
        return self.np_random.uniform(low, high, size)

    def _site(self, name: str) -> np.ndarray:
        return self.data.site(name).xpos

    @classmethod
    def reward_range_bound(cls) -> tuple[float, float]:
        """Closed interval of the step reward (TaskSpec.reward_bounds)."""
        raise NotImplementedError
