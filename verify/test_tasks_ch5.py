"""Chapter 5 (TDM) tasks against thesis B.1.6 and the authors' code (rlkit v0.1.2), with hand-computed rewards.

The generic conventions (check_env, seeding, truncation, state, simulate, linearize,
compute_reward == step reward) are checked for these tasks in verify/test_tasks_core.py;
this file checks what makes each task the thesis's task.
"""

from __future__ import annotations

import math
from pathlib import Path

import gymnasium.envs.mujoco
import mujoco
import numpy as np
import pytest

from common import tasks
from common.tasks.base import state_slice

CH5 = ("reacher7dof", "pusher2d", "cheetah_vel", "ant_pos", "ant_posvel", "pusher2d_point")


def _goals(name, n, **kwargs):
    env = tasks.make(name, seed=0, **kwargs)
    return np.stack([env.reset()[0]["desired_goal"] for _ in range(n)]).astype(np.float64)


@pytest.mark.parametrize(
    "name, horizon, obs_dim, act_dim, goal_indices, weights",
    [
        ("reacher7dof", 100, 17, 7, tuple(range(17)), (1.0,) * 17),  # 5.5: all state components
        ("pusher2d", 100, 10, 3, (6, 7, 8, 9), (1.0,) * 4),  # hand xy + puck xy; the authors' horizon 100
        ("pusher2d_point", 50, 10, 3, (6, 7, 8, 9), (1.0,) * 4),  # B.1.6's horizon 50
        ("cheetah_vel", 100, 17, 6, (8,), (1.0,)),  # x-velocity qvel[0]
        ("ant_pos", 50, 29, 8, (0, 1), (1.0, 1.0)),  # torso xy
        ("ant_posvel", 50, 31, 8, (0, 1, 29, 30), (0.1, 0.1, 0.9, 0.9)),  # B.1.6 weights
    ],
)
def test_b16_sizes_horizons_and_goal_layout(name, horizon, obs_dim, act_dim, goal_indices,
                                            weights):
    spec = tasks.spec(name)
    assert spec.chapter == 5 and spec.goal_conditioned
    assert (spec.horizon, spec.obs_dim, spec.act_dim) == (horizon, obs_dim, act_dim)
    assert spec.goal_indices == goal_indices and spec.goal_weights == weights
    assert len(spec.goal_components) == len(goal_indices)
    env = tasks.make(name, seed=0)
    np.testing.assert_array_equal(env.goal_indices, goal_indices)
    np.testing.assert_array_equal(env.goal_weights, weights)


@pytest.mark.parametrize("name", CH5)
def test_physics_options_and_goal_in_state(name):
    env = tasks.make(name, seed=1)
    assert env.model.opt.timestep == 0.01 and env.frame_skip == 5  # rlkit v0.1.2 reacher_7dof
    obs, _ = env.reset()
    state = env.get_state()
    # The goal is part of the simulator state: restoring a state restores its goal.
    goal = state[state_slice(env.model, "userdata")][: len(env.goal_indices)]
    np.testing.assert_array_equal(goal.astype(np.float32), obs["desired_goal"])
    other, _ = env.reset()
    assert not np.array_equal(other["desired_goal"], obs["desired_goal"])
    env.set_state(state)
    np.testing.assert_array_equal(env.goal.astype(np.float32), obs["desired_goal"])


# ----------------------------------------------------------------------------
# 7-DoF reacher
# ----------------------------------------------------------------------------


def test_reacher7dof_model_is_the_gym_pusher_arm():
    env = tasks.make("reacher7dof", seed=0)
    m = env.model
    assert tuple(m.opt.gravity) == (0.0, 0.0, 0.0)
    assert m.nq == m.nv == m.nu == 7
    gym_arm = mujoco.MjModel.from_xml_path(
        str(Path(gymnasium.envs.mujoco.__file__).parent / "assets" / "pusher_v5.xml"))
    names = [m.joint(i).name for i in range(7)]
    for i, joint in enumerate(names):
        j = gym_arm.joint(joint)
        np.testing.assert_array_equal(m.jnt_range[i], j.range)
        assert m.dof_damping[i] == gym_arm.dof_damping[j.dofadr[0]]
        assert m.dof_armature[i] == gym_arm.dof_armature[j.dofadr[0]]
        np.testing.assert_array_equal(m.jnt_axis[i], j.axis)
    # same torque range: ctrl in [-1, 1] times gear 2 == gym's ctrlrange [-2, 2] times gear 1
    np.testing.assert_array_equal(m.actuator_ctrlrange * m.actuator_gear[:, :1],
                                  gym_arm.actuator_ctrlrange * gym_arm.actuator_gear[:, :1])


def test_reacher7dof_targets_are_reachable_tip_positions():
    env = tasks.make("reacher7dof", seed=2)
    lo, hi = env.model.jnt_range.T
    for _ in range(20):
        obs, _ = env.reset()
        goal = obs["desired_goal"].astype(np.float64)
        q_goal = env.goal[:7]
        assert np.all(q_goal >= lo) and np.all(q_goal <= hi)
        assert np.all(goal[7:14] == 0.0)  # goal velocities zero (rlkit v0.1.2 reacher_7dof)
        # put the arm at the goal joint angles: the tip is at the target
        state = env.get_state()
        state[state_slice(env.model, "qpos")] = q_goal
        at_goal = env.observe(state)
        np.testing.assert_allclose(at_goal["observation"][14:17], goal[14:17], atol=1e-6)
        assert env.compute_reward(at_goal["achieved_goal"], obs["desired_goal"], {}) > -1e-6
        np.testing.assert_allclose(env.data.mocap_pos[0], env.goal[14:17])


def test_reacher7dof_reward_is_negative_tip_distance():
    env = tasks.make("reacher7dof", seed=3)
    env.reset()
    _obs, reward, *_ = env.step(np.full(7, 0.3, np.float32))
    tip = env.data.site_xpos[env.model.site("tip").id]
    assert reward == pytest.approx(-math.dist(tip, env.goal[14:17]), abs=1e-6)
    # hand-computed: tip 3-4-0 from the target -> -5, whatever the joint parts say
    achieved = np.zeros(17)
    desired = np.ones(17) * 9.0
    desired[14:17] = (3.0, 4.0, 0.0)
    assert env.compute_reward(achieved, desired, {}) == -5.0


# ----------------------------------------------------------------------------
# Pusher
# ----------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["pusher2d", "pusher2d_point"])
def test_pusher_reward_two_stage_hand_computed(name):
    env = tasks.make(name, seed=0)
    target = np.array([1.0, 0.0])
    desired = np.concatenate([target, target])
    # far from the puck: only -||hand - puck||
    far = np.array([0.0, 0.0, 0.3, 0.4])  # hand (0, 0), puck (0.3, 0.4): distance 0.5
    assert env.compute_reward(far, desired, {}) == pytest.approx(-0.5)
    # within 0.1: + 2 - ||puck - target||
    near = np.array([0.0, 0.0, 0.06, 0.08])  # distance 0.1 - not yet "within"
    assert env.compute_reward(near, desired, {}) == pytest.approx(-0.1)
    near = np.array([0.6, 0.0, 0.65, 0.0])  # distance 0.05; puck 0.35 from the target
    assert env.compute_reward(near, desired, {}) == pytest.approx(-0.05 + 2.0 - 0.35)
    batch = env.compute_reward(np.stack([far, near]), np.stack([desired, desired]), {})
    np.testing.assert_allclose(batch, [-0.5, 1.6])


def test_pusher_model_has_the_authors_physical_facts():
    """jcoreyes/erl railrl/envs/assets/3link_gripper_push_2d.xml @88f51eb1, as cited in the asset."""
    m = tasks.make("pusher2d", seed=0).model
    assert (m.nq, m.nv, m.nu) == (5, 5, 3) and m.opt.gravity.tolist() == [0.0, 0.0, 0.0]
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER
    links = [m.geom(n) for n in ("link1", "link2", "link3")]
    assert [g.size[1] * 2 for g in links] == pytest.approx([0.4] * 3)  # capsule half-length 0.2
    assert [g.size[0] for g in links] == pytest.approx([0.06] * 3)
    puck = m.geom("puck")
    assert puck.type == mujoco.mjtGeom.mjGEOM_CYLINDER and puck.size[:2] == pytest.approx([0.1, 0.1])
    assert m.body("puck").mass[0] == pytest.approx(1e-5 * np.pi * 0.1**2 * 0.2)  # density 1e-5
    np.testing.assert_allclose(m.dof_armature, 0.04)
    np.testing.assert_allclose(m.dof_damping, [1.0, 1.0, 1.0, 0.5, 0.5])
    assert set(m.geom_condim[m.geom_contype > 0].tolist()) == {1}  # frictionless contacts
    np.testing.assert_allclose(m.actuator_gear[:, 0] * m.actuator_ctrlrange[:, 1], 3.0)  # +-3 torque
    # the hand point sits inside the U: 0.15 in front of the bar, between the two fingers
    hand = m.site_pos[m.site("hand").id]
    fingers = [m.geom(n) for n in ("finger_l", "finger_r")]
    assert hand[0] == pytest.approx(0.15) and all(abs(g.pos[1]) == pytest.approx(0.2) for g in fingers)


def test_pusher_start_and_goal_distributions():
    """Pusher2DEnv.reset_model and HandCylinderXYPusher2DEnv.sample_goal_states (jcoreyes/erl @88f51eb1): puck
    start in [0.3, 0.8] x [-0.8, -0.3], hand and puck goals in [-1, 0] x [-1, 1]; the start puck-to-target
    distance of Fig. 5.2b's curves (about 1.2 at their first point) has mean 1.3113 over these boxes."""
    env = tasks.make("pusher2d", seed=4)
    starts, hand_to_puck = [], []
    for _ in range(400):
        obs, _ = env.reset()
        o, g = obs["observation"], obs["desired_goal"]
        puck = o[8:10]
        assert 0.3 <= puck[0] <= 0.8 and -0.8 <= puck[1] <= -0.3
        assert np.all(g[[0, 2]] >= -1.0) and np.all(g[[0, 2]] <= 0.0)
        assert np.all(np.abs(g[[1, 3]]) <= 1.0)
        np.testing.assert_allclose(o[6:8], env.data.site_xpos[env.model.site("hand").id][:2])
        assert np.all(np.abs(o[:3]) <= 0.1) and np.all(o[3:6] == 0.0)
        starts.append(np.linalg.norm(puck - g[2:4]))
        hand_to_puck.append(np.linalg.norm(o[6:8] - puck))
    assert np.mean(starts) == pytest.approx(1.3113, abs=0.05)  # standard error 0.019
    assert 0.2 < np.mean(hand_to_puck) < 0.5  # the hand starts about 0.35 from the puck
    assert np.corrcoef(*np.stack([env.reset()[0]["desired_goal"][[0, 2]] for _ in range(200)]).T)[0, 1] ** 2 < 0.05


def test_a_hand_written_controller_pushes_the_puck_to_its_goal():
    """Real contact dynamics of the gripper and the light puck, over one 100-step episode per seed: the controller
    brings half of the pucks within 0.2 of their goals (targets behind the base it cannot push around to), where
    doing nothing leaves them where they start (about 1.3 away)."""
    finals, starts = [], []
    for seed in range(20):
        env = tasks.make("pusher2d", seed=seed)
        obs, _ = env.reset(seed=seed)
        starts.append(np.linalg.norm(obs["achieved_goal"][2:] - obs["desired_goal"][2:]))
        controller = env.unwrapped.scripted_policy()
        for _ in range(tasks.spec("pusher2d").horizon):
            obs, _, terminated, truncated, info = env.step(controller(env.unwrapped))
            if terminated or truncated:
                break
        finals.append(info["task_distance"])
    assert np.mean(np.array(finals) < 0.2) >= 0.4, np.round(finals, 3)
    assert np.median(finals) < 0.5 * np.median(starts), (np.median(finals), np.median(starts))


def test_point_pusher_start_distribution_and_observation():
    env = tasks.make("pusher2d_point", seed=4)
    for _ in range(20):
        obs, _ = env.reset()
        o = obs["observation"]
        puck, target = o[8:10], obs["desired_goal"][2:4]
        assert -0.3 <= puck[0] <= 0.3 and 0.4 <= puck[1] <= 0.7
        assert -0.6 <= target[0] <= 0.6 and 0.3 <= target[1] <= 0.8
        assert np.linalg.norm(puck - target) >= 0.2
        np.testing.assert_array_equal(obs["desired_goal"][:2], obs["desired_goal"][2:])
        np.testing.assert_allclose(o[6:8], env.data.site_xpos[env.model.site("hand").id][:2])
        assert np.all(np.abs(o[:3]) <= 0.1)


def test_point_pusher_arm_actually_pushes_the_puck():
    """Real contact dynamics: sweep the arm into a puck placed beside the last link."""
    env = tasks.make("pusher2d_point", seed=0)
    env.reset()
    state = env.get_state()
    qpos = state_slice(env.model, "qpos")
    state[qpos] = [0.0, 0.0, 0.0, 0.8, 0.12]  # puck just left of the straight arm's link 2/3
    state[state_slice(env.model, "qvel")] = 0.0
    env.set_state(state)
    start = env.data.qpos[3:5].copy()
    for _ in range(10):
        env.step(np.array([1.0, 0.0, 0.0], np.float32))  # shoulder turns counter-clockwise
    moved = env.data.qpos[3:5] - start
    assert np.linalg.norm(moved) > 0.05, moved


# ----------------------------------------------------------------------------
# Half-cheetah with target velocity
# ----------------------------------------------------------------------------


def test_cheetah_vel_goals_uniform_in_pm6_and_reward():
    goals = _goals("cheetah_vel", 200)[:, 0]
    assert goals.min() >= -6.0 and goals.max() <= 6.0
    assert goals.min() < -5.0 and goals.max() > 5.0 and abs(goals.mean()) < 1.0
    env = tasks.make("cheetah_vel", seed=1)
    env.reset()
    _, reward, *_ = env.step(np.ones(6, np.float32))
    assert reward == pytest.approx(-abs(float(np.float32(env.data.qvel[0])) - env.goal[0]),
                                   abs=1e-5)
    assert env.compute_reward(np.array([1.5]), np.array([-2.0]), {}) == -3.5


def test_cheetah_vel_model_is_gyms_half_cheetah():
    env = tasks.make("cheetah_vel", seed=0)
    gym_env = tasks.make("HalfCheetah-v5", seed=0)
    np.testing.assert_array_equal(env.model.actuator_gear, gym_env.model.actuator_gear)
    np.testing.assert_array_equal(env.model.body_mass, gym_env.model.body_mass)
    assert env.model.nq == gym_env.model.nq and env.dt == gym_env.dt
    # same start distribution as gym's (qpos U(+-0.1) and qvel 0.1 N(0, 1) draws, same order
    # after our goal draw): the observation layout equals gym's
    obs, _ = env.reset()
    assert obs["observation"].shape == gym_env.observation_space.shape


# ----------------------------------------------------------------------------
# Ants
# ----------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["ant_pos", "ant_posvel"])
def test_ant_gear_30_rk4_and_reward(name):
    env = tasks.make(name, seed=0)
    m = env.model
    np.testing.assert_array_equal(m.actuator_gear[:, 0], np.full(8, 30.0))  # B.1.6
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4  # rlkit v0.1.2's ant
    gym_ant = tasks.make("Ant-v5", seed=0).model
    np.testing.assert_array_equal(m.body_mass[: gym_ant.nbody], gym_ant.body_mass)
    env.reset()
    obs, reward, terminated, *_ = env.step(env.action_space.sample())
    w = np.asarray(tasks.spec(name).goal_weights)
    diff = obs["achieved_goal"].astype(np.float64) - obs["desired_goal"].astype(np.float64)
    expected = -np.sum(w * np.abs(diff))
    assert reward == pytest.approx(expected, rel=1e-12)
    assert terminated is False
    np.testing.assert_array_equal(obs["achieved_goal"][:2], np.float32(env.data.qpos[:2]))


def test_ant_pos_goal_square_thesis_default_and_code_option():
    goals = _goals("ant_pos", 200)
    assert np.abs(goals).max() <= 3.0 and np.abs(goals).max() > 2.7  # 6-by-6 square
    wide = _goals("ant_pos", 200, goal_half_width=6.0)  # the authors' U(-6, 6)^2
    assert np.abs(wide).max() <= 6.0 and np.abs(wide).max() > 5.0
    with pytest.raises(ValueError, match="goal_half_width"):
        tasks.make("ant_pos", seed=0, goal_half_width=0.0)


def test_ant_posvel_goal_boxes_and_displacement_velocity():
    goals = _goals("ant_posvel", 200)
    assert np.abs(goals[:, :2]).max() <= 0.5 and np.abs(goals[:, :2]).max() > 0.45
    assert np.abs(goals[:, 2:]).max() <= 0.025 and np.abs(goals[:, 2:]).max() > 0.022
    wide = _goals("ant_posvel", 100, goal_pos_half_width=1.0, goal_vel_half_width=0.05)
    assert np.abs(wide[:, :2]).max() > 0.9 and np.abs(wide[:, 2:]).max() > 0.045
    env = tasks.make("ant_posvel", seed=2)
    obs, _ = env.reset()
    np.testing.assert_array_equal(obs["observation"][29:31], 0.0)  # no displacement yet
    for a in np.random.default_rng(0).uniform(-1, 1, size=(5, 8)):
        before = env.data.qpos[:2].copy()
        obs, *_ = env.step(a.astype(np.float32))
        displacement = env.data.qpos[:2] - before
        np.testing.assert_array_equal(obs["observation"][29:31], displacement.astype(np.float32))
    # the displacement is a function of the saved state: simulate reproduces it
    state = env.get_state()
    action = np.zeros((1, 8), np.float32)
    _, sim_obs, _ = env.simulate(state, action)
    stepped, *_ = env.step(action[0])
    np.testing.assert_array_equal(sim_obs["observation"][0], stepped["observation"])


def test_linearize_is_unavailable_for_rk4_ants_but_simulate_works():
    env = tasks.make("ant_pos", seed=0)
    env.reset()
    with pytest.raises(NotImplementedError, match="RK4"):
        env.linearize(env.get_state(), np.zeros(8))
    states, obs, rewards = env.simulate(env.get_state(), np.zeros((3, 8)))
    assert states.shape[0] == 3 and obs["observation"].shape == (3, 29) and rewards.shape == (3,)


def test_info_reports_tdm_and_task_distances():
    env = tasks.make("pusher2d", seed=0)
    env.reset()
    obs, reward, _, _, info = env.step(np.zeros(3, np.float32))
    achieved, desired = obs["achieved_goal"].astype(float), obs["desired_goal"].astype(float)
    assert info["goal_distance"] == pytest.approx(np.abs(achieved - desired).sum())
    assert info["task_distance"] == pytest.approx(np.linalg.norm(achieved[2:] - desired[2:]))
    env = tasks.make("reacher7dof", seed=0)
    env.reset()
    _, reward, _, _, info = env.step(np.zeros(7, np.float32))
    assert info["task_distance"] == pytest.approx(-reward)
    score = tasks.random_score("ant_posvel", episodes=1)
    assert score["length_mean"] == 50 and score["final_goal_distance"] > 0
