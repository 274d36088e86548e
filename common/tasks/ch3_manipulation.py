"""Chapter-3 manipulation and control tasks (static or per-episode goals) of Table 3.1.

``Cartpole`` (swing-up), the 3-link planar arms ``Reacher``, ``Peg`` and
``Canada2d``, and the grasping tasks ``Gripper`` and ``GripperM`` (gripper on
a movable platform), with the geometric helpers they use.  Each class takes
its constants from its row of ``ch3_base.SPECS``; ``ch3`` registers them.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from . import ch3_features as F
from . import ch3_models
from .ch3_base import SPECS, Ch3Task, smooth_distance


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

    SPEC = SPECS["cartpole"]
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

    SPEC = SPECS["reacher"]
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

    SPEC = SPECS["peg"]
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

    SPEC = SPECS["canada2d"]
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

    SPEC = SPECS["gripper"]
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

    SPEC = SPECS["gripperM"]
    TARGET = (0.6, 0.4)
    OBJECT_X = (-0.75, -0.55)

    def _model(self):
        return ch3_models.gripper_mobile()

    def _base_features(self, model):
        return [F.joint_pos(model, ["platform_x"], "platform_x"),
                F.joint_vel(model, ["platform_x"], "platform_vel")]
