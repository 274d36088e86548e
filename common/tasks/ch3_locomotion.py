"""Chapter-3 locomotion tasks of Table 3.1: ``Cheetah``, ``Walker2d``, ``Swimmer6`` and ``Ant``.

``_Locomotion`` adds the impact penalty shared by the legged robots (DDPG's
"penalises hard impacts"); ``Swimmer6`` swims in a viscous fluid and has none.
Each class takes its constants from its row of ``ch3_base.SPECS``; ``ch3``
registers them.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from . import ch3_features as F
from . import ch3_models
from .ch3_base import SPECS, Ch3Task, smooth_distance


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

    SPEC = SPECS["cheetah"]
    impact_cost = 0.1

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

    SPEC = SPECS["walker2d"]
    impact_cost = 0.1
    alive_bonus = 1.0
    fall_penalty = 10.0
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

    SPEC = SPECS["swimmer6"]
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

    SPEC = SPECS["ant"]
    impact_cost = 0.1
    fall_penalty = 10.0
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
