"""Chapter 3 (NAF, thesis section 3.3): the ten domains of Table 3.1.

Registered names: ``cartpole``, ``reacher``, ``peg``, ``gripper``,
``gripperM``, ``canada2d``, ``cheetah``, ``swimmer6``, ``ant``, ``walker2d``.

The NAF paper (Gu et al. 2016) took its tasks from Lillicrap et al. (2016,
"DDPG"), whose MuJoCo models and reward code were never published; the
thesis itself gives only the one-line descriptions of Table 3.1 and the
random-agent scores of Table 3.2.  Every task here is therefore our
reconstruction, built from

* the DDPG paper's task notes (its supplementary section 9.2, summarised in
  ``shared/REFERENCE.md``): every task has a small action cost; static-goal
  tasks use a smooth distance-to-goal cost, optionally with a bonus inside a
  small radius; grasping tasks use a "move to payload" plus a "payload to
  target" term; locomotion rewards forward progress, penalises hard impacts
  and gives a negative reward with early termination on falls;
* dm_control suite models where one fits (``ch3_models.py``);
* a reward scale and episode length per task chosen so that a uniform random
  agent scores within a factor of 2 of Table 3.2's "-" column (the
  calibration, ``python -m common.tasks.ch3_tools calibrate``; the table is in
  ``common/tasks/README_ch3.md``).

Shared reward pieces (all per environment step):

* ``smooth_distance(d) = sqrt(d^2 + delta^2) - delta``: the "smooth
  distance-to-goal" cost: quadratic within ``delta`` of the goal (so the
  gradient vanishes at the goal and a policy can settle, cf. 3.3.1's
  discussion of DDPG's tip "fluctuating around the target"), linear far away;
* ``action_cost = c_a * sum(a^2)``, ``c_a`` per task, small;
* ``reward = reward_scale * (task terms - action_cost)``.

All randomness comes from ``self.np_random`` (base convention 5); targets that
change between episodes are mocap bodies, so they are part of ``get_state()``.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import mujoco
import numpy as np
from gymnasium import spaces

from . import ch3_features as F
from . import ch3_models
from .base import MujocoTask, TaskSpec
from .registry import register


def smooth_distance(d: np.ndarray | float, delta: float) -> np.ndarray | float:
    """``sqrt(d^2 + delta^2) - delta``: ~``d^2 / (2 delta)`` near 0, ~``d - delta`` far away."""
    return np.sqrt(np.square(d) + delta * delta) - delta


class Ch3Task(MujocoTask):
    """Common machinery of the chapter-3 tasks: feature observations and reward scale.

    Subclasses define ``_features(model)`` (the observation layout, see
    ``ch3_features``), ``_reset_task`` and ``_task_reward(action, before) ->
    (terms, terminated, info)`` where ``terms`` is the unscaled reward before
    the action cost (fall penalties included).  Class attributes:
    ``reward_scale`` (``s``, calibrated, see the module docstring),
    ``action_cost`` (``c_a``; ``info["action_cost"]`` reports the unscaled
    ``c_a |a|^2``), ``frame_skip_default``, ``horizon_default``, and
    ``OBS_DIM``, ``ACT_DIM``, ``DT`` for the ``TaskSpec`` (registered without
    building the model; ``registry.make`` checks them against the env).
    """

    reward_scale: float = 1.0
    action_cost: float = 0.0
    frame_skip_default: int = 1
    horizon_default: int = 1
    camera_default: ClassVar[dict[str, Any]] = {}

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

        ``A_o = C' A C^+`` (base.py) gives a zero row to an observed quantity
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


# ============================================================================
# Manipulation and control (static or per-episode goals)
# ============================================================================


class Cartpole(Ch3Task):
    """Cart-pole swing-up (Table 3.1: "The pole starts each episode hanging upside-down").

    Model: dm_control ``cartpole.xml`` (1 m pole of 0.1 kg on a 1 kg cart,
    rail +-1.8 m, force gear 10 N, 0.01 s physics step; integrator changed
    from RK4 to implicitfast so that ``linearize`` works, see
    ``ch3_models.cartpole``); control every 5 physics steps (dt 0.05 s),
    horizon 100 steps (5 s).
    Start: slider ~ N(0, 0.01^2), hinge ~ pi + N(0, 0.01^2), velocities
    ~ N(0, 0.01^2) (dm_control's swing-up start, drawn from ``np_random``).
    Observation (5): cart position, cos and sin of the pole angle, cart and
    pole velocities (dm_control's cartpole observation).
    Reward: ``-s (smooth_distance(|tip - goal|, 0.1) + c_a a^2)`` where the
    goal is the upright tip position above the rail centre, i.e.
    ``|tip - goal|^2 = (x + sin th)^2 + (1 - cos th)^2`` (pole length 1 m).
    """

    OBS_DIM, ACT_DIM, DT = 5, 1, 0.05
    reward_scale = 0.01
    action_cost = 0.1
    frame_skip_default = 5
    horizon_default = 100
    camera_default: ClassVar[dict[str, Any]] = {
        "distance": 4.5, "elevation": 0.0, "azimuth": 90.0, "lookat": (0.0, 0.0, 1.0),
    }
    DELTA = 0.1
    TIP_MAX = math.hypot(1.8 + 1.0, 2.0) + 0.1  # rail end (+ soft limit) and pole down

    def __init__(self, **kwargs):
        super().__init__(ch3_models.cartpole(), **kwargs)

    def _features(self, model):
        return [
            F.joint_pos(model, ["slider"], "cart_x"),
            F.joint_cos_sin(model, ["hinge_1"], "pole_cos_sin"),
            F.joint_vel(model, ["slider", "hinge_1"], "velocities"),
        ]

    def _reset_task(self):
        n = self.np_random.normal
        self.data.qpos[:] = [0.01 * n(), math.pi + 0.01 * n()]
        self.data.qvel[:] = 0.01 * n(size=2)

    def tip_distance(self) -> float:
        x, th = self.data.qpos
        return math.hypot(x + math.sin(th), 1.0 - math.cos(th))

    def _task_reward(self, action, before):
        d = self.tip_distance()
        return -float(smooth_distance(d, self.DELTA)), False, {"tip_distance": d}

    @classmethod
    def reward_range_bound(cls):
        worst = smooth_distance(cls.TIP_MAX, cls.DELTA) + cls.action_cost
        return (-cls.reward_scale * worst, 0.0)


class _PlanarArm(Ch3Task):
    """Shared observation of the 3-link planar arms (reacher, peg, canada2d)."""

    JOINTS = ("j1", "j2", "j3")

    def _arm_features(self, model):
        return [
            F.joint_cos_sin(model, self.JOINTS, "joint_cos_sin"),
            F.joint_vel(model, self.JOINTS, "joint_vel"),
        ]


class Reacher(_PlanarArm):
    """3-DOF reacher (Table 3.1: "move a 3-DOF arm from random starting locations to random target positions").

    Model: ours, ``assets/ch3_reacher.xml``: links 0.12, 0.12, 0.10 m in the
    horizontal plane, motors 0.4/0.25/0.1 N m, physics 0.005 s (implicitfast); control
    every 4 physics steps (dt 0.02 s), horizon 100 steps (2 s).
    Start: j1 ~ U(-pi, pi), j2, j3 ~ U(-2.5, 2.5) rad (limits +-2.79), zero
    velocity; target uniform (in area) on the annulus 0.05 m <= r <= 0.32 m
    around the base (all reachable, reach 0.34 m).
    Observation (15): cos and sin of the 3 joint angles, 3 joint velocities,
    tip xy, target xy, tip - target xy.
    Reward: ``-s (smooth_distance(|tip - target|, 0.02) + c_a |a|^2)``.

    ``single_target=True`` is 3.3.3's "single-target variant" for the fitted time-varying linear
    models, which need "the initial state to be either deterministic or low-variance Gaussian"
    (3.2.3; the thesis gives neither the target nor the start): target fixed at ``SINGLE_TARGET``
    (r = 0.22 m, 117 degrees from the arm's rest direction), start joints ``SINGLE_START`` +
    U(-0.1, 0.1) rad each (the gripper's arm noise), zero velocity.
    """

    OBS_DIM, ACT_DIM, DT = 15, 3, 0.02
    reward_scale = 0.085
    action_cost = 0.01
    frame_skip_default = 4
    horizon_default = 100
    camera_default: ClassVar[dict[str, Any]] = {
        "distance": 0.9, "elevation": -90.0, "azimuth": 90.0, "lookat": (0.0, 0.0, 0.0),
    }
    DELTA = 0.02
    R_MIN, R_MAX = 0.05, 0.32
    SINGLE_TARGET = (-0.1, 0.196)
    SINGLE_START = (0.0, 0.0, 0.0)
    SINGLE_NOISE = 0.1

    def __init__(self, single_target: bool = False, **kwargs):
        if not isinstance(single_target, bool):
            raise ValueError(f"single_target={single_target!r} must be True or False")
        self.single_target = single_target
        super().__init__(ch3_models.reacher(), **kwargs)

    def _features(self, model):
        return self._arm_features(model) + [
            F.point(model, "site", "tip", [0, 1], name="tip"),
            F.mocap_pos(model, "target", [0, 1]),
            F.point(model, "site", "tip", [0, 1], minus=("body", "target"), name="tip_to_target"),
        ]

    def _reset_task(self):
        if self.single_target:
            self.data.qpos[:] = np.asarray(self.SINGLE_START) + self._uniform(-self.SINGLE_NOISE, self.SINGLE_NOISE, 3)
            self.data.mocap_pos[0] = [*self.SINGLE_TARGET, 0.0]
            return
        self.data.qpos[:] = [self._uniform(-math.pi, math.pi), *self._uniform(-2.5, 2.5, 2)]
        r = math.sqrt(self._uniform(self.R_MIN**2, self.R_MAX**2))
        phi = self._uniform(-math.pi, math.pi)
        self.data.mocap_pos[0] = [r * math.cos(phi), r * math.sin(phi), 0.0]

    def _task_reward(self, action, before):
        d = float(np.linalg.norm(self._site("tip")[:2] - self.data.mocap_pos[0, :2]))
        return -float(smooth_distance(d, self.DELTA)), False, {"tip_distance": d}

    @classmethod
    def reward_range_bound(cls):
        worst = smooth_distance(0.34 + cls.R_MAX, cls.DELTA) + cls.ACT_DIM * cls.action_cost
        return (-cls.reward_scale * worst, 0.0)


class Peg(_PlanarArm):
    """2-D peg insertion (Table 3.1: "insert the tip of a 3-DOF arm ... to a fixed hole").

    Table 3.1: "Agent is required to insert the tip of a 3-DOF arm from
    locally-perturbed starting locations to a fixed hole."

    Model: ours, ``assets/ch3_peg.xml``: the reacher's arm (its last link is
    the peg, radius 0.01 m) and a fixed block with a hole 0.03 m wide and
    0.1 m deep (mouth at x = 0.20 m, bottom wall at x = 0.30 m); contacts between
    the arm and the block; physics 0.005 s (implicitfast), dt 0.02 s,
    horizon 100 steps (2 s).
    Start: ``q0 + U(-0.1, 0.1)^3`` rad with ``q0`` the pose whose tip is at
    (0.17, 0.07), 3 cm short of the mouth and 7 cm beside the hole's axis,
    with the peg tilted by -0.4 rad (elbow on the same side as in the inserted
    pose); zero velocity.
    Observation (13): cos and sin of the joint angles, joint velocities, tip
    xy, tip - hole-bottom xy.
    Reward: ``-s (smooth_distance(|tip - hole bottom|, 0.01) + c_a |a|^2)``.
    """

    OBS_DIM, ACT_DIM, DT = 13, 3, 0.02
    reward_scale = 0.44
    action_cost = 0.01
    frame_skip_default = 4
    horizon_default = 100
    camera_default: ClassVar[dict[str, Any]] = {
        "distance": 0.75, "elevation": -90.0, "azimuth": 90.0, "lookat": (0.1, 0.0, 0.0),
    }
    DELTA = 0.01
    START_TIP = (0.17, 0.07)
    START_PHI = -0.4
    START_NOISE = 0.1

    def __init__(self, **kwargs):
        super().__init__(ch3_models.peg(), **kwargs)
        self._bottom = self.model.site("hole_bottom").pos[:2].copy()
        self._q0 = _planar_ik(self.START_TIP, self.START_PHI, (0.12, 0.12, 0.10))

    def _features(self, model):
        return self._arm_features(model) + [
            F.point(model, "site", "tip", [0, 1], name="tip"),
            F.point(model, "site", "tip", [0, 1], minus=("site", "hole_bottom"), name="tip_to_hole"),
        ]

    def _reset_task(self):
        self.data.qpos[:] = self._q0 + self._uniform(-self.START_NOISE, self.START_NOISE, 3)

    def _task_reward(self, action, before):
        d = float(np.linalg.norm(self._site("tip")[:2] - self._bottom))
        return -float(smooth_distance(d, self.DELTA)), False, {"hole_distance": d}

    @classmethod
    def reward_range_bound(cls):
        worst = smooth_distance(0.34 + 0.30, cls.DELTA) + cls.ACT_DIM * cls.action_cost
        return (-cls.reward_scale * worst, 0.0)


def _planar_ik(tip: tuple[float, float], phi: float, lengths: tuple[float, float, float]) -> np.ndarray:
    """Joint angles of a 3-link planar arm with its tip at ``tip`` and last link at angle ``phi``."""
    l1, l2, l3 = lengths
    wx, wy = tip[0] - l3 * math.cos(phi), tip[1] - l3 * math.sin(phi)
    c2 = (wx * wx + wy * wy - l1 * l1 - l2 * l2) / (2 * l1 * l2)
    if not -1.0 <= c2 <= 1.0:
        raise ValueError(f"_planar_ik: tip {tip} with phi {phi} is out of reach")
    q2 = math.acos(c2)
    q1 = math.atan2(wy, wx) - math.atan2(l2 * math.sin(q2), l1 + l2 * math.cos(q2))
    return np.array([q1, q2, phi - q1 - q2])


class Canada2d(_PlanarArm):
    """Hockey-stick arm hits a puck to a random target (Table 3.1 "Canada2d").

    Table 3.1: "use an arm with hockey-stick like appendage to hit a ball
    initialized to a random start location to a random target location".

    Model: ours, ``assets/ch3_canada2d.xml``: links 0.15, 0.15 m and a stick
    (0.14 m shaft, 0.06 m blade at a right angle), a 6 cm puck (60 g) on two
    damped slide joints, a walled rink x in [-0.3, 0.9], y in [-0.5, 0.5] m;
    physics 0.005 s (implicitfast), dt 0.02 s, horizon 150 steps (3 s).
    Start: arm stretched along +x (all joints 0, the blade pointing to +y)
    + U(-0.1, 0.1)^3 rad, zero velocity; puck uniform in x in [0.2, 0.4],
    y in [-0.3, 0.3] with at least 0.08 m clearance from every arm geom's axis
    (redrawn otherwise, all from ``np_random``); target uniform in
    x in [0.45, 0.85], y in [-0.4, 0.4] (mostly beyond the 0.44 m reach, so
    the puck must be struck, not pushed).
    Observation (21): cos and sin of the joint angles, joint velocities, puck
    xy, puck velocity, target xy, blade xy, blade - puck xy, puck - target xy.
    Reward: ``-s (w_p smooth_distance(|blade - puck|, 0.02)
    + smooth_distance(|puck - target|, 0.02) + c_a |a|^2)`` with the
    reach weight ``w_p = 0.2`` (the DDPG note's "move to payload" term; the
    puck-to-target term dominates).
    """

    OBS_DIM, ACT_DIM, DT = 21, 3, 0.02
    reward_scale = 0.13
    action_cost = 0.01
    frame_skip_default = 4
    horizon_default = 150
    camera_default: ClassVar[dict[str, Any]] = {
        "distance": 1.6, "elevation": -90.0, "azimuth": 90.0, "lookat": (0.3, 0.0, 0.0),
    }
    DELTA = 0.02
    W_PUCK = 0.2
    PUCK_BOX = ((0.2, 0.4), (-0.3, 0.3))
    TARGET_BOX = ((0.45, 0.85), (-0.4, 0.4))
    CLEARANCE = 0.08

    def __init__(self, **kwargs):
        super().__init__(ch3_models.canada2d(), **kwargs)
        self._puck_q = self.model.joint("puck_x").qposadr[0]
        self._arm_geoms = [self.model.geom(n).id for n in ("link1", "link2", "shaft", "blade")]

    def _features(self, model):
        return self._arm_features(model) + [
            F.joint_pos(model, ["puck_x", "puck_y"], "puck"),
            F.joint_vel(model, ["puck_x", "puck_y"], "puck_vel"),
            F.mocap_pos(model, "target", [0, 1]),
            F.point(model, "site", "blade", [0, 1], name="blade"),
            F.point(model, "site", "blade", [0, 1], minus=("body", "puck"), name="blade_to_puck"),
            F.point(model, "body", "puck", [0, 1], minus=("body", "target"), name="puck_to_target"),
        ]

    def _reset_task(self):
        m, d = self.model, self.data
        d.qpos[:3] = self._uniform(-0.1, 0.1, 3)
        mujoco.mj_kinematics(m, d)
        (x0, x1), (y0, y1) = self.PUCK_BOX
        for _ in range(1000):
            p = np.array([self._uniform(x0, x1), self._uniform(y0, y1)])
            if all(_segment_distance(p, d, m, g) > self.CLEARANCE for g in self._arm_geoms):
                break
        else:  # pragma: no cover - the box has ample free area
            raise RuntimeError("canada2d: no collision-free puck start found")
        d.qpos[self._puck_q:self._puck_q + 2] = p
        (x0, x1), (y0, y1) = self.TARGET_BOX
        d.mocap_pos[0, :2] = [self._uniform(x0, x1), self._uniform(y0, y1)]

    def _task_reward(self, action, before):
        puck = self.data.qpos[self._puck_q:self._puck_q + 2]
        d_blade = float(np.linalg.norm(self._site("blade")[:2] - puck))
        d_goal = float(np.linalg.norm(puck - self.data.mocap_pos[0, :2]))
        terms = -(self.W_PUCK * smooth_distance(d_blade, self.DELTA) + smooth_distance(d_goal, self.DELTA))
        return float(terms), False, {"blade_distance": d_blade, "target_distance": d_goal}

    @classmethod
    def reward_range_bound(cls):
        diag = math.hypot(1.2, 1.0)
        worst = (1 + cls.W_PUCK) * smooth_distance(diag, cls.DELTA) + cls.ACT_DIM * cls.action_cost
        return (-cls.reward_scale * worst, 0.0)


def _segment_distance(p: np.ndarray, data: mujoco.MjData, model: mujoco.MjModel, geom: int) -> float:
    """Distance in the x-y plane from point ``p`` to the axis of capsule ``geom``."""
    centre = data.geom_xpos[geom][:2]
    axis = data.geom_xmat[geom].reshape(3, 3)[:2, 2]
    half = model.geom_size[geom][1]
    t = float(np.clip((p - centre) @ axis, -half, half))
    return float(np.linalg.norm(p - (centre + t * axis)))


class Gripper(Ch3Task):
    """Planar arm with a gripper brings a ball to a fixed target (Table 3.1 "Gripper").

    Model: dm_control ``manipulator.xml`` (4 arm hinges: root, shoulder,
    elbow, wrist; a two-finger hand closed by one tendon motor; 5 actuators)
    with only the ball and its target kept; physics 0.001 s (dm_control's),
    control every 40 physics steps (dt 0.04 s), horizon 150 steps (6 s).
    The thesis's gripper episodes are ~150 steps long: 3.3.3 switches
    imagination rollouts off "after 130 episodes (20,000 steps)".
    Start: arm pointing up (all joints 0) + U(-0.1, 0.1) per arm joint; the
    ball rests on the floor at x ~ U(0.15, 0.35) (``object_range`` widens or
    removes this, e.g. 0 for 3.3.3's "single-target variant").
    Target: ball centre at (-0.2, 0.4) (fixed).
    Observation (39): cos and sin of the 8 arm/finger joints, their 8
    velocities, pinch xz and cos/sin of the hand angle, ball xz and cos/sin of
    its angle, ball velocities (3), pinch - ball xz, ball - target xz.
    Reward (two-stage, DDPG's grasping note):
    ``s (-smooth_distance(|pinch - ball|, 0.02) - smooth_distance(|ball - target|, 0.02)
    + b exp(-(|ball - target| / 0.05)^2) - c_a |a|^2)`` with bonus ``b = 0.5``
    (positive returns for a policy that holds the ball at the target, as
    Table 3.2's best gripper scores are positive).
    """

    OBS_DIM, ACT_DIM, DT = 39, 5, 0.04
    reward_scale = 0.16
    action_cost = 0.01
    frame_skip_default = 40
    horizon_default = 150
    camera_default: ClassVar[dict[str, Any]] = {
        "distance": 1.3, "elevation": 0.0, "azimuth": 90.0, "lookat": (0.0, 0.0, 0.4),
    }
    DELTA = 0.02
    BONUS = 0.5
    BONUS_RADIUS = 0.05
    TARGET = (-0.2, 0.4)
    OBJECT_X = (0.15, 0.35)
    ARM_NOISE = 0.1
    ARM_JOINTS = ("arm_root", "arm_shoulder", "arm_elbow", "arm_wrist")
    HAND_JOINTS = ("finger", "fingertip", "thumb", "thumbtip")
    BALL_RADIUS = 0.022

    def __init__(self, object_range: tuple[float, float] | None = None, **kwargs):
        self.object_x = tuple(object_range) if object_range is not None else self.OBJECT_X
        if not self.object_x[0] <= self.object_x[1]:
            raise ValueError(f"object_range={object_range!r} must be (low, high) with low <= high")
        super().__init__(self._model(), **kwargs)
        m = self.model
        self._ball_q = m.joint("ball_x").qposadr[0]
        self._arm_q = np.array([m.joint(j).qposadr[0] for j in self.ARM_JOINTS])
        self._target = np.array(self.TARGET)
        m.body("target_ball").pos[[0, 2]] = self._target

    def _model(self):
        return ch3_models.gripper()

    def _features(self, model):
        joints = self.ARM_JOINTS + self.HAND_JOINTS
        return [
            *self._base_features(model),
            F.joint_cos_sin(model, joints, "arm_cos_sin"),
            F.joint_vel(model, joints, "arm_vel"),
            F.point(model, "site", "pinch", [0, 2], name="pinch"),
            _hand_angle(model, self.ARM_JOINTS),
            F.joint_pos(model, ["ball_x", "ball_z"], "ball"),
            F.joint_cos_sin(model, ["ball_y"], "ball_cos_sin"),
            F.joint_vel(model, ["ball_x", "ball_z", "ball_y"], "ball_vel"),
            F.point(model, "site", "pinch", [0, 2], minus=("body", "ball"), name="pinch_to_ball"),
            F.point(model, "body", "ball", [0, 2], minus=("body", "target_ball"), name="ball_to_target"),
        ]

    def _base_features(self, model):
        return []

    def _reset_task(self):
        d = self.data
        d.qpos[self._arm_q] = self._uniform(-self.ARM_NOISE, self.ARM_NOISE, len(self._arm_q))
        d.qpos[self._ball_q] = self._uniform(*self.object_x)
        d.qpos[self._ball_q + 1] = self.BALL_RADIUS

    def _ball(self) -> np.ndarray:
        return self.data.qpos[self._ball_q:self._ball_q + 2]

    def _task_reward(self, action, before):
        ball = self._ball()
        d_reach = float(np.linalg.norm(self._site("pinch")[[0, 2]] - ball))
        d_goal = float(np.linalg.norm(ball - self._target))
        bonus = self.BONUS * math.exp(-((d_goal / self.BONUS_RADIUS) ** 2))
        terms = -smooth_distance(d_reach, self.DELTA) - smooth_distance(d_goal, self.DELTA) + bonus
        return float(terms), False, {"reach_distance": d_reach, "target_distance": d_goal}

    @classmethod
    def reward_range_bound(cls):
        # Above: the bonus (both distances 0, no action).  Below: unbounded in
        # principle, since nothing stops a thrown ball (MuJoCo planes are
        # infinite and the gripperM floor has no walls).
        return (-math.inf, cls.reward_scale * cls.BONUS)


def _hand_angle(model: mujoco.MjModel, arm_joints) -> F.Feature:
    """cos and sin of the hand's angle in the plane: the sum of the arm's hinge angles."""
    qadr = np.array([model.joint(j).qposadr[0] for j in arm_joints])
    dadr = np.array([model.joint(j).dofadr[0] for j in arm_joints])
    nv = model.nv

    def value(m, d):
        a = d.qpos[qadr].sum()
        return np.array([math.cos(a), math.sin(a)])

    def jac(m, d):
        a = d.qpos[qadr].sum()
        J = np.zeros((2, 2 * nv))
        J[0, dadr] = -math.sin(a)
        J[1, dadr] = math.cos(a)
        return J

    return F.Feature("hand_cos_sin", 2, value, jac, "cos and sin of the hand angle (sum of arm hinges)")


class GripperM(Gripper):
    """Gripper on a movable platform (Table 3.1 "GripperM"; DDPG's "movingGripper").

    Model: the gripper model with the arm's root on an actuated slide
    ("platform", +-0.9 m, 30 N gear, 1 kg carriage), floor widened to
    +-1.4 m, side walls removed (``ch3_models.gripper_mobile``); 6 actuators
    (platform first); dt 0.04 s, horizon 150 steps (6 s).
    Start: platform at x = 0, arm as in ``gripper``; ball on the floor at
    x ~ U(-0.75, -0.55) (out of the fixed arm's reach, so the platform must
    move).  Target: ball centre at (0.6, 0.4), on the other side.
    Observation (41): the gripper's 39 plus platform position and velocity.
    Reward: the gripper's (same weights and bonus).
    """

    OBS_DIM, ACT_DIM, DT = 41, 6, 0.04
    reward_scale = 0.26
    horizon_default = 150
    camera_default: ClassVar[dict[str, Any]] = {
        "distance": 1.9, "elevation": 0.0, "azimuth": 90.0, "lookat": (0.0, 0.0, 0.45),
    }
    TARGET = (0.6, 0.4)
    OBJECT_X = (-0.75, -0.55)

    def _model(self):
        return ch3_models.gripper_mobile()

    def _base_features(self, model):
        return [F.joint_pos(model, ["platform_x"], "platform_x"),
                F.joint_vel(model, ["platform_x"], "platform_vel")]


# ============================================================================
# Locomotion
# ============================================================================


def com_velocity(model: mujoco.MjModel, data: mujoco.MjData, body: int) -> np.ndarray:
    """Velocity of the centre of mass of ``body``'s subtree (world frame).

    Computed as ``J_com qvel`` after ``mj_comPos`` (which only refreshes
    derived quantities; ``mj_step`` recomputes them, so the trajectory is
    unchanged).
    """
    mujoco.mj_comPos(model, data)
    jac = np.zeros((3, model.nv))
    mujoco.mj_jacSubtreeCom(model, data, jac, body)
    return jac @ data.qvel


class _Locomotion(Ch3Task):
    """Shared impact penalty of the locomotion tasks (DDPG: "penalises hard impacts").

    Over one environment step the mean external force on the robot is
    ``F = M ((v_com' - v_com) / dt - g)`` (momentum balance; all external
    forces are contacts), a function of the two consecutive states that
    integrates over every physics sub-step.  The penalty is
    ``c_imp * max(0, |F| / (M g) - 2)^2``: nothing while the ground carries up
    to twice the body weight, quadratic above (a hard landing).
    """

    impact_cost = 0.0
    IMPACT_FREE = 2.0
    ROOT_BODY = 1

    def __init__(self, model, **kwargs):
        super().__init__(model, **kwargs)
        self._mass = float(self.model.body_subtreemass[self.ROOT_BODY])
        self._g = float(np.linalg.norm(self.model.opt.gravity))

    def _before_step(self):
        return com_velocity(self.model, self.data, self.ROOT_BODY), self.data.qpos.copy()

    def _impact(self, v_before: np.ndarray) -> float:
        v_after = com_velocity(self.model, self.data, self.ROOT_BODY)
        force = self._mass * ((v_after - v_before) / self.dt - self.model.opt.gravity)
        excess = max(0.0, float(np.linalg.norm(force)) / (self._mass * self._g) - self.IMPACT_FREE)
        return excess * excess


class Cheetah(_Locomotion):
    """Planar cheetah runs forward (Table 3.1: "move forward as quickly as possible").

    Model: dm_control ``cheetah.xml`` (14 kg, 6 motors), physics 0.01 s,
    control every 5 physics steps (dt 0.05 s), horizon 200 steps (10 s).
    Start: qpos ~ U(-0.1, 0.1) added to the standing pose, qvel ~ 0.1 N(0, 1)
    (the gym HalfCheetah start noise).
    Observation (17): qpos without root x (8) and qvel (9): the layout of
    gym's HalfCheetah, which has the DDPG paper's cheetah size (17).
    Reward: ``s (dx/dt - c_a |a|^2 - c_imp impact)`` with ``dx`` the torso's
    forward displacement over the step.  No termination (a flipped cheetah
    is slow, not terminal; as in gym and dm_control).
    """

    OBS_DIM, ACT_DIM, DT = 17, 6, 0.05
    reward_scale = 0.005
    action_cost = 0.1
    impact_cost = 0.1
    frame_skip_default = 5
    horizon_default = 200
    camera_default: ClassVar[dict[str, Any]] = {
        "distance": 4.0, "elevation": -10.0, "azimuth": 90.0, "trackbodyid": 1,
    }

    def __init__(self, **kwargs):
        super().__init__(ch3_models.cheetah(), **kwargs)

    def _features(self, model):
        names = [model.joint(i).name for i in range(model.njnt)]
        return [F.joint_pos(model, names[1:], "qpos_no_x"), F.all_vel(model)]

    def _reset_task(self):
        m, d = self.model, self.data
        d.qpos[:] = self._uniform(-0.1, 0.1, m.nq)
        d.qvel[:] = 0.1 * self.np_random.standard_normal(m.nv)

    def _task_reward(self, action, before):
        v_com, qpos = before
        forward = (self.data.qpos[0] - qpos[0]) / self.dt
        impact = self._impact(v_com)
        terms = forward - self.impact_cost * impact
        return float(terms), False, {"forward_velocity": float(forward), "impact": impact}

    @classmethod
    def reward_range_bound(cls):
        return (-math.inf, math.inf)


class Walker2d(_Locomotion):
    """Planar biped walks forward without falling (Table 3.1 "Walker2d").

    Model: dm_control ``walker.xml`` (6 motors), physics 0.0025 s, control
    every 10 physics steps (dt 0.025 s, dm_control's control step), horizon
    200 steps (5 s).
    Start: the standing pose (all joints 0, feet on the floor) + U(-0.005,
    0.005) on qpos and qvel (gym Walker2d's start noise).
    Observation (24): dm_control's walker observation: xx and xz entries of
    the 7 body orientations (14), torso height (1), qvel (9).
    Reward: ``s (dx/dt + alive - c_a |a|^2 - c_imp impact)`` per step;
    a fall (torso height < 0.8 m, or torso pitch beyond +-1 rad, Table 3.1's
    "pitching the torso too far forward or backward") terminates the episode
    with the extra reward ``-s P`` (DDPG: "negative reward with early
    termination on falls").
    """

    OBS_DIM, ACT_DIM, DT = 24, 6, 0.025
    reward_scale = 0.11
    action_cost = 0.01
    impact_cost = 0.1
    alive_bonus = 1.0
    fall_penalty = 10.0
    frame_skip_default = 10
    horizon_default = 200
    camera_default: ClassVar[dict[str, Any]] = {
        "distance": 4.0, "elevation": -10.0, "azimuth": 90.0, "trackbodyid": 1,
    }
    MIN_HEIGHT = 0.8
    MAX_PITCH = 1.0
    BODIES = ("torso", "right_thigh", "right_leg", "right_foot", "left_thigh", "left_leg", "left_foot")

    def __init__(self, **kwargs):
        super().__init__(ch3_models.walker2d(), **kwargs)
        self._torso = self.model.body("torso").id
        self._x = self.model.joint("rootx").qposadr[0]
        self._pitch = self.model.joint("rooty").qposadr[0]

    def _features(self, model):
        return [
            F.rotation_entries(model, self.BODIES, [0, 2]),
            F.point(model, "body", "torso", [2], name="torso_height"),
            F.all_vel(model),
        ]

    def _reset_task(self):
        m, d = self.model, self.data
        d.qpos[:] = self._uniform(-0.005, 0.005, m.nq)
        d.qvel[:] = self._uniform(-0.005, 0.005, m.nv)

    def fallen(self) -> bool:
        height = self.data.xpos[self._torso, 2]
        return bool(height < self.MIN_HEIGHT or abs(self.data.qpos[self._pitch]) > self.MAX_PITCH)

    def _task_reward(self, action, before):
        v_com, qpos = before
        forward = (self.data.qpos[self._x] - qpos[self._x]) / self.dt
        impact = self._impact(v_com)
        fell = self.fallen()
        terms = forward + self.alive_bonus - self.impact_cost * impact - (self.fall_penalty if fell else 0.0)
        return float(terms), fell, {"forward_velocity": float(forward), "impact": impact, "fell": fell}

    @classmethod
    def reward_range_bound(cls):
        return (-math.inf, math.inf)


class Swimmer6(Ch3Task):
    """Six-joint swimmer swims to a fixed target (Table 3.1 "Swimmer6").

    Model: dm_control's swimmer grown to 7 bodies, i.e. 6 actuated joints
    (``ch3_models.swimmer``; viscous-fluid model of dm_control, physics
    0.002 s), control every 20 physics steps (dt 0.04 s), horizon 250
    steps (10 s).  Target: fixed at (1, 0) (the suite's target geom moved).
    Start: "from random poses": head at the origin with heading ~ U(-pi, pi),
    each joint ~ U over its range (+-51.4 deg), zero velocity.
    Observation (19): the 6 joint angles, cos and sin of the heading,
    nose-to-target xy in the head frame, qvel (9: root x, y, heading rate and
    6 joint rates).
    Reward: ``-s (smooth_distance(|nose - target|, 0.1) + c_a |a|^2)``.
    """

    OBS_DIM, ACT_DIM, DT = 19, 6, 0.04
    reward_scale = 1.4
    action_cost = 0.01
    frame_skip_default = 20
    horizon_default = 250
    camera_default: ClassVar[dict[str, Any]] = {
        "distance": 2.0, "elevation": -90.0, "azimuth": 90.0, "lookat": (0.4, 0.0, 0.0),
    }
    DELTA = 0.1
    TARGET = (1.0, 0.0)

    def __init__(self, **kwargs):
        model = ch3_models.swimmer(7)
        model.geom("target").pos[:2] = self.TARGET
        model.light("target_light").pos[:2] = self.TARGET
        self._target = np.array([*self.TARGET, model.geom("target").pos[2]])
        super().__init__(model, **kwargs)
        self._nose = self.model.geom("nose").id
        self._joints_q = np.array([self.model.joint(f"joint_{i}").qposadr[0] for i in range(6)])
        self._ranges = self.model.jnt_range[[self.model.joint(f"joint_{i}").id for i in range(6)]]

    def _features(self, model):
        return [
            F.joint_pos(model, [f"joint_{i}" for i in range(6)], "joints"),
            F.joint_cos_sin(model, ["rootz"], "heading_cos_sin"),
            F.head_frame_vector(model, "head", "nose", self._target),
            F.all_vel(model),
        ]

    def _reset_task(self):
        d = self.data
        d.qpos[2] = self._uniform(-math.pi, math.pi)
        d.qpos[self._joints_q] = self._uniform(self._ranges[:, 0], self._ranges[:, 1])

    def _task_reward(self, action, before):
        dist = float(np.linalg.norm(self.data.geom_xpos[self._nose, :2] - self._target[:2]))
        return -float(smooth_distance(dist, self.DELTA)), False, {"target_distance": dist}

    @classmethod
    def reward_range_bound(cls):
        return (-math.inf, 0.0)


class Ant(_Locomotion):
    """3-D ant walks to a fixed target (Table 3.1: "from a fixed starting position and posture").

    Model: ours, ``assets/ch3_ant.xml`` (0.84 kg quadruped, 8 motors of gear
    30), physics 0.01 s (implicitfast), control every 5 physics steps
    (dt 0.05 s), horizon 200 steps (10 s).
    Start: fixed (the thesis's "fixed starting position and posture"): torso
    at (0, 0, 0.40) upright, hips 0, knees 50 deg (feet 1.7 cm above the
    floor), zero velocity.  Target: fixed at (2, 0) on the floor.
    Observation (29): torso height, torso quaternion, 8 joint angles, qvel
    (14), torso xy - target xy.
    Reward: ``-s (smooth_distance(|torso xy - target|, 0.1) + c_a |a|^2
    + c_imp impact)``; a fall (torso up-axis tilted beyond ~78 deg, i.e. its
    z component < 0.2) terminates with the extra reward ``-s P``.
    """

    OBS_DIM, ACT_DIM, DT = 29, 8, 0.05
    reward_scale = 0.012
    action_cost = 0.01
    impact_cost = 0.1
    fall_penalty = 10.0
    frame_skip_default = 5
    horizon_default = 200
    camera_default: ClassVar[dict[str, Any]] = {
        "distance": 5.0, "elevation": -35.0, "azimuth": 90.0, "lookat": (1.0, 0.0, 0.0),
    }
    DELTA = 0.1
    TARGET = (2.0, 0.0)
    KNEE = math.radians(50.0)
    START_HEIGHT = 0.40  # feet 1.7 cm above the floor with the knees at 50 deg: no drop impact
    MIN_UP = 0.2

    def __init__(self, **kwargs):
        super().__init__(ch3_models.ant(), **kwargs)
        self.model.body("target").pos[:2] = self.TARGET
        self._target = np.array(self.TARGET)
        self._torso = self.model.body("torso").id
        self._start = self.model.qpos0.copy()
        knees = [self.model.joint(n).qposadr[0] for n in ("fl_knee", "fr_knee", "bl_knee", "br_knee")]
        self._start[knees] = self.KNEE
        self._start[2] = self.START_HEIGHT

    def _features(self, model):
        joints = [model.joint(i).name for i in range(1, model.njnt)]
        return [
            F.free_pos(model, "root", [2], name="torso_height"),
            F.free_quat(model, "root", "torso_quat"),
            F.joint_pos(model, joints, "joints"),
            F.all_vel(model),
            F.free_pos(model, "root", [0, 1], minus=np.array(self.TARGET), name="torso_to_target"),
        ]

    def _reset_task(self):
        self.data.qpos[:] = self._start
        self.data.mocap_pos[0, :2] = self._target

    def fallen(self) -> bool:
        return bool(self.data.xmat[self._torso, 8] < self.MIN_UP)

    def _task_reward(self, action, before):
        v_com, _ = before
        dist = float(np.linalg.norm(self.data.qpos[:2] - self._target))
        impact = self._impact(v_com)
        fell = self.fallen()
        terms = -smooth_distance(dist, self.DELTA) - self.impact_cost * impact
        if fell:
            terms -= self.fall_penalty
        return float(terms), fell, {"target_distance": dist, "impact": impact, "fell": fell}

    @classmethod
    def reward_range_bound(cls):
        return (-math.inf, 0.0)


# ============================================================================
# Registration
# ============================================================================

TASKS: dict[str, type[Ch3Task]] = {
    "cartpole": Cartpole,
    "reacher": Reacher,
    "peg": Peg,
    "gripper": Gripper,
    "gripperM": GripperM,
    "canada2d": Canada2d,
    "cheetah": Cheetah,
    "swimmer6": Swimmer6,
    "ant": Ant,
    "walker2d": Walker2d,
}

SOURCES = {
    "cartpole": "dm_control cartpole.xml",
    "reacher": "own MJCF assets/ch3_reacher.xml",
    "peg": "own MJCF assets/ch3_peg.xml",
    "gripper": "dm_control manipulator.xml, edited",
    "gripperM": "dm_control manipulator.xml, edited: arm on a slide platform",
    "canada2d": "own MJCF assets/ch3_canada2d.xml",
    "cheetah": "dm_control cheetah.xml",
    "swimmer6": "dm_control swimmer.xml with 7 bodies (6 joints)",
    "ant": "own MJCF assets/ch3_ant.xml",
    "walker2d": "dm_control walker.xml",
}

TABLE_3_2_RANDOM = {
    "cartpole": -2.1, "reacher": -2.3, "peg": -11.0, "gripper": -29.0, "gripperM": -90.0,
    "canada2d": -12.0, "cheetah": -0.3, "swimmer6": -325.0, "ant": -4.8, "walker2d": 0.3,
}
"""Table 3.2, column "-": scores of a random agent (our reading: episode return)."""

def _register_all() -> None:
    for name, cls in TASKS.items():
        lo, hi = cls.reward_range_bound()
        spec = TaskSpec(
            name=name,
            chapter=3,
            horizon=cls.horizon_default,
            obs_dim=cls.OBS_DIM,
            act_dim=cls.ACT_DIM,
            reward_bounds=(float(lo), float(hi)),
            frame_skip=cls.frame_skip_default,
            dt=cls.DT,
            source=SOURCES[name],
            description=(cls.__doc__ or "").strip().splitlines()[0],
        )
        register(spec, cls)


_register_all()
