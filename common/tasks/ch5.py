"""Chapter 5 (TDM, 5.5 and B.1.6) tasks: five goal-conditioned MuJoCo tasks.

=============  =====================================================================
name           task (thesis B.1.6; the authors' code: rlkit v0.1.2)
=============  =====================================================================
reacher7dof    7-DoF arm (gym pusher/striker arm) reaches a random reachable tip target
pusher2d       3-DoF planar arm pushes a puck to a random target (two-stage reward)
cheetah_vel    gym's half-cheetah runs at a target x-velocity v* ~ U(-6, 6)
ant_pos        gym's ant with gear 30 walks to a target torso xy in a 6 x 6 square
ant_posvel     the same ant reaches a target xy (1 x 1 square) and xy-velocity
               (0.05 x 0.05 box), weights 0.1 (position) and 0.9 (velocity)
=============  =====================================================================

All follow the GoalEnv convention (``base.GoalTask``): ``obs["observation"]``
is the state vector s of the chapter, ``obs["achieved_goal"]`` its goal
components phi(s) = s[goal_indices] and ``obs["desired_goal"]`` the episode's
goal g, stored in ``data.userdata`` so that ``get_state()`` carries it. Each
``TaskSpec`` declares ``goal_indices`` and ``goal_weights``: TDM's vectorised
reward is ``-goal_weights * |phi(s') - g|`` per dimension (B.1.5, B.1.3: L1),
while ``compute_reward`` / the step reward is the task reward of B.1.6 used by
the DDPG and HER baselines (Euclidean for the arms, L1 for cheetah and ants).
Horizons (B.1.6): 50 for pusher and the ants, 100 for the others.
``terminated`` is always False (see ``GoalTask``).

Where the thesis and the authors' code disagree, the thesis gives the default
and the other value is a named option: ``ant_pos`` samples the
target from a 6-by-6 square (B.1.6; ``goal_half_width=3``) while the authors'
code used U(-6, 6)^2 (``goal_half_width=6``); ``ant_posvel`` uses a 1-by-1
square and a 0.05-by-0.05 velocity box (``goal_pos_half_width=0.5``,
``goal_vel_half_width=0.025``) while the code used max distance 1 and max
speed 0.05 (``1.0`` / ``0.05``).
"""

from __future__ import annotations

import os

import gymnasium.envs.mujoco as _gym_mujoco
import mujoco
import numpy as np

from .base import GoalTask, TaskSpec, compile_model, euclidean, weighted_sum
from .registry import register

ASSETS = os.path.join(os.path.dirname(__file__), "assets")
_GYM_ASSETS = os.path.join(os.path.dirname(_gym_mujoco.__file__), "assets")


# ----------------------------------------------------------------------------
# 7-DoF reacher
# ----------------------------------------------------------------------------


class Reacher7Dof(GoalTask):
    """7-DoF reacher (B.1.6 "7-DoF reacher"; rlkit v0.1.2 reacher_7dof: 17-D obs, gravity 0,
    dt 0.01, frame_skip 5, goals uniform within joint limits, goal velocities 0).

    * Model: ``assets/ch5_reacher7dof.xml``, the arm of gym's pusher/striker with
      the same joint limits and physical parameters; no contacts.
    * Observation (17): 7 joint angles, 7 joint velocities, tip xyz (site
      ``tip`` between the two finger tips).
    * Action (7): joint torques, [-1, 1] x gear 2 (gym pusher's +-2).
    * Goal (17, all state components, 5.5 "trained on all state components"):
      joint angles uniform within the joint limits, velocities 0, and the tip
      xyz those angles reach (forward kinematics), so targets are exactly the
      reachable tip positions. Reward ``-||tip - target||_2`` (B.1.6); the
      reward reads only the xyz part of the goal.
    * Start: joint angles U(-0.1, 0.1) (clipped to the limits), velocities
      U(-0.005, 0.005) (gym pusher's velocity noise). Horizon 100.
    """

    HORIZON = 100

    def __init__(self, render_mode: str | None = None) -> None:
        model = compile_model(path=os.path.join(ASSETS, "ch5_reacher7dof.xml"))
        super().__init__(
            model,
            obs_dim=17,
            goal_indices=range(17),
            goal_weights=np.ones(17),
            frame_skip=5,
            horizon=self.HORIZON,
            render_mode=render_mode,
            camera={"distance": 2.6, "elevation": -25.0, "azimuth": 135.0,
                    "lookat": [0.3, -0.6, -0.1]},
        )
        self._tip = model.site("tip").id
        self._fk = mujoco.MjData(model)
        self._limits = model.jnt_range.copy()

    def _tip_position(self, data: mujoco.MjData) -> np.ndarray:
        return data.site_xpos[self._tip]

    def _reset_task(self) -> None:
        lo, hi = self._limits.T
        rng = self.np_random
        goal_q = rng.uniform(lo, hi)
        self._fk.qpos[:] = goal_q
        mujoco.mj_kinematics(self.model, self._fk)
        goal_tip = self._tip_position(self._fk).copy()
        self._set_goal(np.concatenate([goal_q, np.zeros(7), goal_tip]))
        self.data.mocap_pos[0] = goal_tip
        self.data.qpos[:] = np.clip(rng.uniform(-0.1, 0.1, size=7), lo, hi)
        self.data.qvel[:] = rng.uniform(-0.005, 0.005, size=7)

    def _observation_vector(self, data: mujoco.MjData) -> np.ndarray:
        return np.concatenate([data.qpos, data.qvel, self._tip_position(data)])

    def _observation_jacobian(self, data: mujoco.MjData) -> np.ndarray:
        jacp = np.zeros((3, 7))
        mujoco.mj_jacSite(self.model, data, jacp, None, self._tip)
        jac = np.zeros((17, 14))
        jac[:14] = np.eye(14)
        jac[14:, :7] = jacp
        return jac

    def task_distance(self, achieved_goal, desired_goal) -> np.ndarray:
        """Tip-to-target Euclidean distance."""
        return euclidean(np.asarray(achieved_goal)[..., 14:17], np.asarray(desired_goal)[..., 14:17])

    def compute_reward(self, achieved_goal, desired_goal, info) -> np.ndarray:
        return -self.task_distance(achieved_goal, desired_goal)


# ----------------------------------------------------------------------------
# Pushers
# ----------------------------------------------------------------------------


class _PlanarPusher(GoalTask):
    """What both pushers share: a 3-DoF planar arm (hinges ``qpos[0:3]``), a puck on two slide
    joints (``qpos[3:5]``), a ``hand`` site; the 10-D observation ``[3 joint angles, 3 joint
    velocities, hand xy, puck xy]`` with goal indices (6, 7, 8, 9) = hand xy + puck xy; B.1.6's
    two-stage reward and the puck-to-target task distance.

    Subclasses set ``HORIZON``, ``ASSET``, ``CAMERA`` and implement ``_reset_task``.
    """

    HORIZON: int
    ASSET: str
    CAMERA: dict
    NEAR = 0.1  # B.1.6: "Once the hand is near (within 0.1) of the puck"
    BONUS = 2.0  # B.1.6: "increased by 2 minus the Euclidean distance"

    def __init__(self, render_mode: str | None = None) -> None:
        model = compile_model(path=os.path.join(ASSETS, self.ASSET))
        super().__init__(
            model,
            obs_dim=10,
            goal_indices=(6, 7, 8, 9),
            goal_weights=np.ones(4),
            frame_skip=5,
            horizon=self.HORIZON,
            render_mode=render_mode,
            camera=self.CAMERA,
        )
        self._hand = model.site("hand").id

    def _observation_vector(self, data: mujoco.MjData) -> np.ndarray:
        return np.concatenate([data.qpos[:3], data.qvel[:3], data.site_xpos[self._hand, :2],
                               data.qpos[3:5]])

    def _observation_jacobian(self, data: mujoco.MjData) -> np.ndarray:
        nv = self.model.nv
        jacp = np.zeros((3, nv))
        mujoco.mj_jacSite(self.model, data, jacp, None, self._hand)
        jac = np.zeros((10, 2 * nv))
        jac[0:3, 0:3] = np.eye(3)
        jac[3:6, nv:nv + 3] = np.eye(3)
        jac[6:8, :nv] = jacp[:2]
        jac[8:10, 3:5] = np.eye(2)
        return jac

    def task_distance(self, achieved_goal, desired_goal) -> np.ndarray:
        """Puck-to-target Euclidean distance."""
        return euclidean(np.asarray(achieved_goal)[..., 2:4], np.asarray(desired_goal)[..., 2:4])

    def compute_reward(self, achieved_goal, desired_goal, info) -> np.ndarray:
        achieved = np.asarray(achieved_goal, np.float64)
        desired = np.asarray(desired_goal, np.float64)
        hand, puck, target = achieved[..., 0:2], achieved[..., 2:4], desired[..., 2:4]
        reach = euclidean(hand, puck)
        carry = self.BONUS - euclidean(puck, target)
        return -reach + np.where(reach < self.NEAR, carry, 0.0)


class Pusher2D(_PlanarPusher):
    """Pusher as the authors built it (B.1.6 "Pusher"; the environment of the plotted TDM runs,
    ``HandCylinderXYPusher2DEnv`` of jcoreyes/erl railrl/envs/multitask/pusher2d.py @88f51eb1,
    launched by experiments/state_distance/get_results.py @88f51eb1 and @bbc6b20b, the launch of
    the 10-27 run that experiments/state_distance/iclr2018/pusher_results.py @88f51eb1 plots).

    * Model: ``assets/ch5_pusher2d_gripper.xml``, our MJCF with the physical facts of the
      authors' ``3link_gripper_push_2d.xml`` (cited there): top view, gravity 0, timestep 0.01,
      Euler; a fixed base capsule (radius 0.12), three 0.4-long capsule links (radius 0.06), a
      U-shaped gripper (bar and two 0.2-long fingers, radius 0.04) with the hand point 0.15
      inside the cup; a puck cylinder of radius 0.1, density 1e-5, on two slide joints with
      armature 0.04 and damping 0.5; frictionless contacts (condim 1), margin 0.002.
      frame_skip 5 (jcoreyes/erl railrl/envs/mujoco/pusher2d.py @88f51eb1), dt 0.05.
    * Observation (10): 3 joint angles, 3 joint velocities, hand xy (the gripper's "tip center"
      site, ``site_xpos[0]``), puck xy (``get_body_com("object")``), i.e. ``Pusher2DEnv._get_obs``
      of jcoreyes/erl railrl/envs/mujoco/pusher2d.py @88f51eb1. The puck velocity is not
      observed, so ``linearize(coords="obs")`` is undefined.
    * Action (3): joint torques, [-1, 1] x gear 3 = the authors' ctrlrange [-3, 3], onto which
      their ``normalize_box`` maps the agent's [-1, 1] (jcoreyes/erl railrl/envs/wrappers.py
      @88f51eb1).
    * Goal (4): hand xy and puck xy, ``obs[-4:]`` (``convert_obs_to_goal_states``), goal
      weights 1 (``goal_dim_weights`` [1, 1, 1, 1], jcoreyes/erl
      railrl/envs/multitask/pusher2d.py @88f51eb1). Desired goal: hand xy and puck xy
      independently uniform in [-1, 0] x [-1, 1] (``HandCylinderXYPusher2DEnv.
      sample_goal_states``: low (-1, -1, -1, -1), high (0, 1, 0, 1)); the red marker is the
      puck target, the blue one the hand target (``set_goal`` puts the authors' "goal" and
      "hand_goal" bodies there).
    * Start (``Pusher2DEnv.reset_model``): joint angles U(-0.1, 0.1) about the model's zero
      pose, zero velocities, puck uniform in [0.3, 0.8] x [-0.8, -0.3]. The initial
      puck-to-target distance has mean 1.3113 and standard deviation 0.3792 (exact, from these
      two boxes). Horizon 100 (``max_path_length = 100`` in get_results.py @88f51eb1 and
      @bbc6b20b; the thesis's B.1.6 says 50).
    * Reward: B.1.6's two-stage reward, ``-||hand - puck||``, plus ``2 - ||puck - target||``
      once ``||hand - puck|| < 0.1``: the reward of the authors' baselines
      (``CylinderXYPusher2DEnv.compute_her_reward_pytorch``, jcoreyes/erl
      railrl/envs/multitask/pusher2d.py, and ``Pusher2DEnv._step`` of
      railrl/envs/multitask/her_pusher_env.py, both @88f51eb1, which test ``<= 0.1``). The
      base env's own step reward, ``-||hand - puck|| - ||puck - target||``, is not used by
      any plotted method (TDM computes its own vectorised reward from the goal).
      The authors evaluate the reward at the state before the step; we evaluate it at the
      state after it, as every task of this repository does.
    * Task distance (Fig. 5.2's "final distance to the goal"): the puck-to-target distance in
      the plane. The authors' ``Final Euclidean distance to goal`` is ``||com(goal) -
      com(object)||`` in 3-D (their goal marker sits 0.045 below the puck centre, adding at
      most 0.045, under 0.001 at distances above 1) at the last step's *start*, i.e. after
      H - 1 actions (``Pusher2DEnv._step`` / ``log_diagnostics``, jcoreyes/erl
      railrl/envs/mujoco/pusher2d.py @88f51eb1); our ``info["task_distance"]`` after the
      last step is the planar distance after H actions.
    """

    HORIZON = 100  # get_results.py @88f51eb1: max_path_length = 100
    ASSET = "ch5_pusher2d_gripper.xml"
    CAMERA = {"distance": 3.3, "elevation": -90.0, "azimuth": 90.0, "lookat": [-0.1, 0.0, -0.1]}
    ARM_NOISE = 0.1  # reset_model: qpos = U(-0.1, 0.1) + init_qpos
    PUCK_LOW, PUCK_HIGH = (0.3, -0.8), (0.8, -0.3)  # reset_model: obj_pos
    GOAL_LOW, GOAL_HIGH = (-1.0, -1.0, -1.0, -1.0), (0.0, 1.0, 0.0, 1.0)  # sample_goal_states

    def __init__(self, render_mode: str | None = None) -> None:
        super().__init__(render_mode=render_mode)
        self._puck_goal = self.model.body("goal").mocapid[0]
        self._hand_goal = self.model.body("hand_goal").mocapid[0]

    def scripted_policy(self) -> PushController:
        """A hand-written pushing policy (:class:`PushController`), for ``python -m common.tasks show --policy
        scripted``."""
        return PushController()

    def _reset_task(self) -> None:
        rng = self.np_random
        goal = rng.uniform(self.GOAL_LOW, self.GOAL_HIGH)  # the authors set the goal first
        self.data.qpos[:3] = rng.uniform(-self.ARM_NOISE, self.ARM_NOISE, size=3)
        self.data.qpos[3:5] = rng.uniform(self.PUCK_LOW, self.PUCK_HIGH)
        self._set_goal(goal)
        self.data.mocap_pos[self._hand_goal, :2] = goal[0:2]
        self.data.mocap_pos[self._puck_goal, :2] = goal[2:4]


class PushController:
    """A hand-written pushing policy for :class:`Pusher2D` (a check of the task's contact physics and the picture
    of a push; no learner uses it). It moves the hand (inside the U) 0.3 behind the puck on the line from the
    target, then drives it through the puck towards the target, approaching again when the puck is lost:
    damped least squares on the hand's Jacobian to joint velocities, a joint-velocity servo with saturated torques.
    Call :meth:`reset` at each episode's start."""

    BEHIND, CAUGHT, LOST = 0.3, 0.06, 0.35

    def __init__(self) -> None:
        self.pushing = False

    def reset(self) -> None:
        self.pushing = False

    def __call__(self, env: Pusher2D) -> np.ndarray:
        m, d = env.model, env.data
        hand, puck, target = d.site_xpos[env._hand, :2].copy(), d.qpos[3:5].copy(), env.goal[2:4]
        dist = np.linalg.norm(target - puck)
        u = (target - puck) / max(dist, 1e-6)
        behind = puck - self.BEHIND * u
        if not self.pushing and np.linalg.norm(hand - behind) < self.CAUGHT:
            self.pushing = True
        elif self.pushing and np.linalg.norm(hand - puck) > self.LOST:
            self.pushing = False
        aim = puck + 0.1 * u * min(1.0, dist / 0.1) if self.pushing else behind
        jac = np.zeros((3, m.nv))
        mujoco.mj_jacSite(m, d, jac, None, env._hand)
        J = jac[:2, :3]
        velocity = np.clip(8.0 * (aim - hand), -1.0, 1.0)
        dq = J.T @ np.linalg.solve(J @ J.T + 1e-2 * np.eye(2), velocity)
        return np.clip(dq - 0.7 * d.qvel[:3], -1.0, 1.0).astype(np.float32)


class Pusher2DPoint(_PlanarPusher):
    """Our own point-hand pusher: NOT the authors' task (that is ``pusher2d``); kept as
    ``pusher2d_point`` for the runs made with it. Observation, goal layout and reward as
    ``pusher2d`` (B.1.6).

    * Model: ``assets/ch5_pusher2d.xml`` (ours; top view, gravity 0, puck on two damped slide
      joints whose ranges are the table edges +-1.2).
    * Observation (10): 3 joint angles, 3 joint velocities, hand xy, puck xy.
      The puck velocity is not observed (as in the thesis), so the
      observation-space linearization is undefined (``coords="state"`` only).
    * Action (3): joint torques, [-1, 1] (gears 2, 1.5, 0.5).
    * Goal (4): hand xy and puck xy; the desired goal puts both at the target
      (the optimal-control formulation of B.1.6 moves the hand goal with the
      puck; that is the planner's business). Reward (B.1.6):
      ``-||hand - puck||``, plus ``2 - ||puck - target||`` once
      ``||hand - puck|| < 0.1``; the reward reads the target from the puck part
      of the desired goal.
    * Start: arm straight along +x with U(-0.1, 0.1) joint noise, zero velocity;
      puck uniform in [-0.3, 0.3] x [0.4, 0.7]; target uniform in
      [-0.6, 0.6] x [0.3, 0.8] at least 0.2 from the puck. Horizon 50.
    """

    HORIZON = 50
    ASSET = "ch5_pusher2d.xml"
    CAMERA = {"distance": 2.4, "elevation": -90.0, "azimuth": 90.0, "lookat": [0.0, 0.2, 0.0]}

    def _reset_task(self) -> None:
        rng = self.np_random
        puck = rng.uniform((-0.3, 0.4), (0.3, 0.7))
        while True:  # rejection sampling keeps every draw on np_random
            target = rng.uniform((-0.6, 0.3), (0.6, 0.8))
            if np.linalg.norm(target - puck) >= 0.2:
                break
        self.data.qpos[:3] = rng.uniform(-0.1, 0.1, size=3)
        self.data.qpos[3:5] = puck
        self._set_goal(np.concatenate([target, target]))
        self.data.mocap_pos[0, :2] = target


# ----------------------------------------------------------------------------
# Half-cheetah with a target velocity
# ----------------------------------------------------------------------------


def _add_userdata(n: int):
    def edit(spec: mujoco.MjSpec) -> None:
        spec.nuserdata = n

    return edit


class CheetahVel(GoalTask):
    """Half-cheetah with a target velocity (B.1.6 "Half-Cheetah").

    * Model: gym's ``half_cheetah.xml`` (gymnasium 1.4.0 asset; "the same as in
      Brockman et al. (2016)"), dt 0.01, frame_skip 5, 1 userdata slot for v*.
    * Observation (17): qpos[1:] (8) and qvel (9), as gym's HalfCheetah.
    * Action (6): gym's, [-1, 1] x the model's gears.
    * Goal (1): the x-velocity ``qvel[0]`` (observation index 8), target
      v* ~ U(-6, 6) per episode. Reward ``-|qvel[0] - v*|`` (B.1.6: the only
      difference to gym's cheetah; no control cost). We use the simulator's
      velocity rather than gym's finite-difference x velocity so that the goal
      is a state component, as TDM's phi(s) needs.
    * Start: gym's (qpos + U(-0.1, 0.1), qvel + 0.1 N(0, 1)). Horizon 100.
    """

    HORIZON = 100
    V_MAX = 6.0  # B.1.6: "sampled uniformly in the range [-6, 6]"

    def __init__(self, render_mode: str | None = None) -> None:
        model = compile_model(path=os.path.join(_GYM_ASSETS, "half_cheetah.xml"),
                              edit=_add_userdata(1))
        super().__init__(
            model,
            obs_dim=17,
            goal_indices=(8,),
            goal_weights=(1.0,),
            frame_skip=5,
            horizon=self.HORIZON,
            render_mode=render_mode,
            camera={"trackbodyid": 1, "distance": 5.0, "elevation": -15.0, "azimuth": 90.0},
        )
        self._init_qpos = model.qpos0.copy()

    def _reset_task(self) -> None:
        rng = self.np_random
        self._set_goal(rng.uniform(-self.V_MAX, self.V_MAX, size=1))
        self.data.qpos[:] = self._init_qpos + rng.uniform(-0.1, 0.1, size=self.model.nq)
        self.data.qvel[:] = 0.1 * rng.standard_normal(self.model.nv)

    def _observation_vector(self, data: mujoco.MjData) -> np.ndarray:
        return np.concatenate([data.qpos[1:], data.qvel])

    def _observation_jacobian(self, data: mujoco.MjData) -> np.ndarray:
        nv = self.model.nv
        return np.eye(2 * nv)[1:]

    def compute_reward(self, achieved_goal, desired_goal, info) -> np.ndarray:
        diff = np.asarray(achieved_goal, np.float64) - np.asarray(desired_goal, np.float64)
        return -weighted_sum(np.abs(diff))


# ----------------------------------------------------------------------------
# Ants
# ----------------------------------------------------------------------------


def _ant_edit(nuserdata: int, marker_size: float):
    """Gym's ant with all gears lowered to 30 (B.1.6), userdata, a target marker."""

    def edit(spec: mujoco.MjSpec) -> None:
        for actuator in spec.actuators:
            actuator.gear[0] = 30.0  # B.1.6: "we lowered the gear ratio to 30 for all joints"
        spec.nuserdata = nuserdata
        marker = spec.worldbody.add_body(name="target", mocap=True, pos=[0.0, 0.0, 0.05])
        marker.add_geom(
            name="target",
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            size=[marker_size, 0.02, 0.0],
            rgba=[0.9, 0.2, 0.2, 0.7],
            contype=0,
            conaffinity=0,
        )

    return edit


class _Ant(GoalTask):
    """Common part of the two ant tasks (B.1.6 "Ant").

    Model: gym's ``ant.xml`` (RK4, dt 0.01; frame_skip 5 as rlkit v0.1.2's ant) with
    every motor gear 30 instead of 150. Observation: qpos (15: torso xyz,
    torso quaternion, 8 joint angles) and qvel (14), without gym's contact
    forces. Start: gym's (qpos + U(-0.1, 0.1), qvel + 0.1 N(0, 1)). Horizon 50.
    The torso position is the free joint's ``qpos[0:2]`` (the torso sphere's
    centre of mass). RK4 is not supported by ``mjd_transitionFD``, so
    ``linearize`` raises; the quaternion makes the observation Jacobian
    undefined in tangent coordinates.
    """

    HORIZON = 50
    N_USERDATA = 2

    def __init__(self, *, obs_dim, goal_indices, goal_weights, render_mode=None):
        model = compile_model(path=os.path.join(_GYM_ASSETS, "ant.xml"),
                              edit=_ant_edit(self.N_USERDATA, 0.25))
        super().__init__(
            model,
            obs_dim=obs_dim,
            goal_indices=goal_indices,
            goal_weights=goal_weights,
            frame_skip=5,
            horizon=self.HORIZON,
            render_mode=render_mode,
            camera={"distance": 9.0, "elevation": -60.0, "azimuth": 90.0,
                    "lookat": [0.0, 0.0, 0.0]},
        )
        self._init_qpos = model.qpos0.copy()

    def _reset_ant(self) -> None:
        rng = self.np_random
        self.data.qpos[:] = self._init_qpos + rng.uniform(-0.1, 0.1, size=self.model.nq)
        self.data.qvel[:] = 0.1 * rng.standard_normal(self.model.nv)

    def compute_reward(self, achieved_goal, desired_goal, info) -> np.ndarray:
        # B.1.6: "The reward is the l1 norm between the actual and desired ..."
        return -self.goal_distance(achieved_goal, desired_goal)


class AntPos(_Ant):
    """Ant to a target torso xy (B.1.6 target-position task).

    Goal (2): torso xy (observation indices 0, 1), target uniform in
    ``[-goal_half_width, goal_half_width]^2``: default 3 (the thesis's "6-by-6
    square"); the authors' code used 6. Reward ``-||xy - g||_1``.
    """

    def __init__(self, goal_half_width: float = 3.0, render_mode: str | None = None) -> None:
        if not goal_half_width > 0:
            raise ValueError(f"ant_pos: goal_half_width={goal_half_width}, must be > 0")
        self.goal_half_width = float(goal_half_width)
        super().__init__(obs_dim=29, goal_indices=(0, 1), goal_weights=(1.0, 1.0),
                         render_mode=render_mode)
        self._camera["distance"] = 4.0 * self.goal_half_width + 4.0

    def _reset_task(self) -> None:
        w = self.goal_half_width
        goal = self.np_random.uniform(-w, w, size=2)
        self._reset_ant()
        self._set_goal(goal)
        self.data.mocap_pos[0, :2] = goal

    def _observation_vector(self, data: mujoco.MjData) -> np.ndarray:
        return np.concatenate([data.qpos, data.qvel])


class AntPosVel(_Ant):
    """Ant to a target torso xy and xy-velocity (B.1.6 target-position-and-velocity task).

    Observation (31): qpos (15), qvel (14) and the torso's xy displacement over
    the last environment step (velocity as displacement per step, as rlkit
    v0.1.2's ant); the xy at the start of the step is kept in ``data.userdata[4:6]``
    so the observation stays a function of ``get_state()``. Goal (4): torso
    x, y, dx, dy (observation indices 0, 1, 29, 30), weights 0.1, 0.1, 0.9,
    0.9 (B.1.6). Target position uniform in ``[-goal_pos_half_width, +]^2``
    (default 0.5: the "1-by-1 square"), target displacement uniform in
    ``[-goal_vel_half_width, +]^2`` (default 0.025: the "0.05-by-0.05
    velocity-box"); the authors' code used 1.0 and 0.05. Reward
    ``-sum_j w_j |s_j - g_j|``.
    """

    N_USERDATA = 6

    def __init__(self, goal_pos_half_width: float = 0.5, goal_vel_half_width: float = 0.025,
                 render_mode: str | None = None) -> None:
        if not (goal_pos_half_width > 0 and goal_vel_half_width > 0):
            raise ValueError(
                f"ant_posvel: goal_pos_half_width={goal_pos_half_width}, goal_vel_half_width="
                f"{goal_vel_half_width}; both must be > 0"
            )
        self.goal_pos_half_width = float(goal_pos_half_width)
        self.goal_vel_half_width = float(goal_vel_half_width)
        super().__init__(obs_dim=31, goal_indices=(0, 1, 29, 30),
                         goal_weights=(0.1, 0.1, 0.9, 0.9), render_mode=render_mode)
        self._camera.update(distance=5.0, trackbodyid=1, elevation=-45.0)

    def _reset_task(self) -> None:
        rng = self.np_random
        pos = rng.uniform(-self.goal_pos_half_width, self.goal_pos_half_width, size=2)
        vel = rng.uniform(-self.goal_vel_half_width, self.goal_vel_half_width, size=2)
        self._reset_ant()
        self._set_goal(np.concatenate([pos, vel]))
        self.data.userdata[4:6] = self.data.qpos[0:2]
        self.data.mocap_pos[0, :2] = pos

    def _before_step(self) -> None:
        self.data.userdata[4:6] = self.data.qpos[0:2]

    def _observation_vector(self, data: mujoco.MjData) -> np.ndarray:
        return np.concatenate([data.qpos, data.qvel, data.qpos[0:2] - data.userdata[4:6]])


# ----------------------------------------------------------------------------
# Registration
# ----------------------------------------------------------------------------

_INF = float("inf")


def _register(cls: type[GoalTask], name: str, *, horizon: int, obs_dim: int, act_dim: int,
              goal_components: tuple[str, ...], goal_indices: tuple[int, ...], goal_weights: tuple[float, ...],
              reward_bounds: tuple[float, float], source: str, description: str) -> None:
    """Register ``cls`` as the goal-conditioned chapter-5 task ``name`` (all at frame_skip 5, dt 0.05)."""
    register(
        TaskSpec(
            name=name, chapter=5, horizon=horizon, obs_dim=obs_dim, act_dim=act_dim,
            goal_conditioned=True, goal_components=goal_components, goal_indices=goal_indices,
            goal_weights=goal_weights, reward_bounds=reward_bounds, frame_skip=5, dt=0.05,
            source=source, description=description,
        ),
        cls,
    )


_register(
    Reacher7Dof, "reacher7dof", horizon=100, obs_dim=17, act_dim=7,
    goal_components=tuple(f"q{i}" for i in range(7)) + tuple(f"qd{i}" for i in range(7)) + ("tip_x", "tip_y", "tip_z"),
    goal_indices=tuple(range(17)), goal_weights=(1.0,) * 17, reward_bounds=(-2.0, 0.0),
    source="own MJCF assets/ch5_reacher7dof.xml (arm of gym pusher/striker)",
    description="7-DoF arm reaches random reachable tip targets (5.5 (1), B.1.6)",
)
_register(
    Pusher2D, "pusher2d", horizon=100, obs_dim=10, act_dim=3,
    goal_components=("hand_x", "hand_y", "puck_x", "puck_y"), goal_indices=(6, 7, 8, 9), goal_weights=(1.0,) * 4,
    reward_bounds=(-4.0, 2.0),
    source="own MJCF assets/ch5_pusher2d_gripper.xml (facts of jcoreyes/erl 3link_gripper_push_2d.xml @88f51eb1)",
    description="3-link arm with a U gripper pushes a puck to a random target, authors' task (5.5 (2), B.1.6)",
)
_register(
    Pusher2DPoint, "pusher2d_point", horizon=50, obs_dim=10, act_dim=3,
    goal_components=("hand_x", "hand_y", "puck_x", "puck_y"), goal_indices=(6, 7, 8, 9), goal_weights=(1.0,) * 4,
    reward_bounds=(-3.0, 2.0), source="own MJCF assets/ch5_pusher2d.xml (our own design, not the authors')",
    description="our point-hand 3-DoF arm pushes a light puck to a near target (not the authors' task)",
)
_register(
    CheetahVel, "cheetah_vel", horizon=100, obs_dim=17, act_dim=6,
    goal_components=("vx",), goal_indices=(8,), goal_weights=(1.0,), reward_bounds=(-_INF, 0.0),
    source="gymnasium==1.4.0 assets/half_cheetah.xml",
    description="half-cheetah runs at a target velocity U(-6, 6) (5.5 (3), B.1.6)",
)
_register(
    AntPos, "ant_pos", horizon=50, obs_dim=29, act_dim=8,
    goal_components=("x", "y"), goal_indices=(0, 1), goal_weights=(1.0, 1.0), reward_bounds=(-_INF, 0.0),
    source="gymnasium==1.4.0 assets/ant.xml, gears 150 -> 30",
    description="ant (gear 30) walks to a target xy in a 6x6 square (5.5 (4), B.1.6)",
)
_register(
    AntPosVel, "ant_posvel", horizon=50, obs_dim=31, act_dim=8,
    goal_components=("x", "y", "dx", "dy"), goal_indices=(0, 1, 29, 30), goal_weights=(0.1, 0.1, 0.9, 0.9),
    reward_bounds=(-_INF, 0.0), source="gymnasium==1.4.0 assets/ant.xml, gears 150 -> 30",
    description="ant reaches a target xy (1x1) and xy-velocity (0.05x0.05) (5.5 (5), B.1.6)",
)
