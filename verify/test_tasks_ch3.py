"""The ten chapter-3 domains of thesis Table 3.1 (common/tasks/ch3.py).

Every convention of common/tasks/base.py is checked on every task
(parametrized over ``CH3``), followed by analytic checks of each task's own
reward, start distribution and termination.  The random-agent calibration
against Table 3.2 is a command (``python -m common.tasks.ch3_tools
calibrate``), not a test: it needs tens of episodes per task; here a cheap
3-episode version checks only that no task drifts beyond a factor of 3.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from common import tasks
from common.tasks import ch3
from common.tasks import ch3_features as F
from verify.task_checks import (
    assert_check_env_clean,
    assert_linearization_matches_fd,
    assert_observation_jacobian_matches_fd,
    step_twice_from,
)

CH3 = list(ch3.TASKS)
TERMINATING = {"walker2d", "ant"}  # falls end the episode (DDPG's locomotion note)
FIXED_START = {"ant"}  # Table 3.1: "from a fixed starting position and posture"



def _actions(env, n, seed=123, scale=1.0):
    rng = np.random.default_rng(seed)
    low, high = env.action_space.low, env.action_space.high
    return (scale * rng.uniform(low, high, size=(n, *env.action_space.shape))).astype(np.float32)


def _rollout(env, actions, reset_seed=None):
    obs, _ = env.reset(seed=reset_seed)
    out, rewards = [obs.copy()], []
    for a in actions:
        obs, r, te, _, _ = env.step(a)
        out.append(obs.copy())
        rewards.append(r)
        if te:
            break
    return np.stack(out), np.asarray(rewards)


def _block(env, name):
    """Slice of the observation block called ``name``."""
    start = 0
    for block, size, _ in env.obs_fn.layout():
        if block == name:
            return slice(start, start + size)
        start += size
    raise KeyError(name)


def _warm(env, steps=5, seed=1, scale=1.0):
    env.reset()
    for a in _actions(env, steps, seed=seed, scale=scale):
        _, _, te, _, _ = env.step(a)
        assert not te, "warm-up must not end the episode"


# ----------------------------------------------------------------------------
# Registry and gymnasium API
# ----------------------------------------------------------------------------


def test_all_ten_domains_of_table_3_1_are_registered():
    assert tasks.names(3) == CH3 == ["cartpole", "reacher", "peg", "gripper", "gripperM",
                                     "canada2d", "cheetah", "swimmer6", "ant", "walker2d"]
    assert set(ch3.TABLE_3_2_RANDOM) == set(CH3)


@pytest.mark.parametrize("name", CH3)
def test_check_env_passes(name):
    env = tasks.make(name, seed=0)
    assert env.unwrapped is env
    assert_check_env_clean(env, skip_render_check=True)


@pytest.mark.parametrize("name", CH3)
def test_shapes_dtypes_and_spec(name):
    spec = tasks.spec(name)
    env = tasks.make(name, seed=0)
    assert spec.chapter == 3 and spec.horizon == env.horizon == type(env).horizon_default
    assert env.dt == pytest.approx(spec.dt) and spec.frame_skip == env.frame_skip
    obs, info = env.reset()
    assert obs.shape == (spec.obs_dim,) and obs.dtype == np.float32 and isinstance(info, dict)
    assert env.observation_space.contains(obs)
    assert env.action_space.dtype == np.float32 and env.action_space.shape == (spec.act_dim,)
    np.testing.assert_array_equal(env.action_space.low, -1.0)
    np.testing.assert_array_equal(env.action_space.high, 1.0)
    obs, r, te, tr, info = env.step(env.action_space.sample())
    assert obs.shape == (spec.obs_dim,) and obs.dtype == np.float32
    assert type(r) is float and type(te) is bool and type(tr) is bool
    assert "action_cost" in info
    # the observation layout adds up
    assert sum(size for _, size, _ in env.obs_fn.layout()) == spec.obs_dim


@pytest.mark.parametrize("name", CH3)
def test_same_seed_bitwise_and_different_seeds_differ(name):
    env_a, env_b = tasks.make(name, seed=11), tasks.make(name, seed=11)
    acts = _actions(env_a, 15)
    obs_a, rew_a = _rollout(env_a, acts)
    obs_b, rew_b = _rollout(env_b, acts)
    assert obs_a.tobytes() == obs_b.tobytes() and rew_a.tobytes() == rew_b.tobytes()
    starts = {tasks.make(name, seed=s).reset()[0].tobytes() for s in range(4)}
    if name in FIXED_START:
        assert len(starts) == 1  # the same start for every seed, by design ...
        rollouts = set()
        for s in range(3):  # ... but seeded random actions still differ
            env = tasks.make(name, seed=s)
            rollouts.add(_rollout(env, [env.action_space.sample() for _ in range(5)])[0].tobytes())
        assert len(rollouts) == 3
    else:
        assert len(starts) == 4


@pytest.mark.parametrize("name", CH3)
def test_restoring_np_random_reproduces_the_next_episode(name):
    env = tasks.make(name, seed=5)
    env.reset()
    saved = env.np_random.bit_generator.state
    acts = _actions(env, 10, seed=9)
    first = _rollout(env, acts)
    _rollout(env, acts)  # another episode moves the generator on
    env.np_random.bit_generator.state = saved
    again = _rollout(env, acts)
    assert first[0].tobytes() == again[0].tobytes() and first[1].tobytes() == again[1].tobytes()


@pytest.mark.parametrize("name", CH3)
def test_full_episode_rewards_termination_and_truncation(name):
    env = tasks.make(name, seed=2)
    spec = tasks.spec(name)
    lo, hi = spec.reward_bounds
    env.reset()
    for t in range(1, spec.horizon + 1):
        obs, r, te, tr, info = env.step(env.action_space.sample())
        assert math.isfinite(r) and lo <= r <= hi, (t, r, spec.reward_bounds)
        assert np.all(np.isfinite(obs))
        assert tr == (t == spec.horizon), t
        if te:
            assert name in TERMINATING and info["fell"] and env.fallen()
            assert t < spec.horizon or tr
            break
        if name in TERMINATING:
            assert not info["fell"]
    else:
        assert t == spec.horizon and tr


# ----------------------------------------------------------------------------
# True dynamics
# ----------------------------------------------------------------------------


@pytest.mark.parametrize("name", CH3)
def test_get_set_state_round_trip(name):
    env = tasks.make(name, seed=4)
    _warm(env)
    first, second, after = step_twice_from(env, env.get_state(), _actions(env, 1, seed=77)[0])
    assert first[0].tobytes() == second[0].tobytes() and first[1] == second[1]
    # the observation is a function of the state: same after set_state as after the step
    env.set_state(after)
    assert env._observe().tobytes() == second[0].tobytes()


@pytest.mark.parametrize("name", CH3)
def test_simulate_equals_stepping_and_leaves_episode_untouched(name):
    env = tasks.make(name, seed=6)
    _warm(env)
    state = env.get_state()
    rng_before = env.np_random.bit_generator.state
    acts = _actions(env, 6, seed=21)
    states, observations, rewards = env.simulate(state, acts)
    np.testing.assert_array_equal(env.get_state(), state)
    assert env.np_random.bit_generator.state == rng_before
    stepped = [env.step(a) for a in acts]
    np.testing.assert_array_equal(observations, np.stack([s[0] for s in stepped]))
    np.testing.assert_array_equal(rewards, np.array([s[1] for s in stepped]))
    np.testing.assert_array_equal(states[-1], env.get_state())


@pytest.mark.parametrize("name", CH3)
def test_transition_rewards_equal_simulated_rewards_and_leave_episode_untouched(name):
    """transition_rewards(s, a, s') on true successors gives simulate's rewards (to rounding: set_state runs
    mj_forward, the step mj_kinematics), reads the state before the step exactly when the task says so,
    and does not move the running episode."""
    env = tasks.make(name, seed=6)
    _warm(env)
    state = env.get_state()
    acts = _actions(env, 6, seed=22)
    nxt, _, rewards = env.simulate(state, acts)
    prev = np.concatenate([state[None], nxt[:-1]])
    got = env.transition_rewards(prev, acts, nxt)
    np.testing.assert_array_equal(env.get_state(), state)
    np.testing.assert_allclose(got, rewards, rtol=1e-9, atol=1e-12)
    shuffled = env.transition_rewards(prev[::-1], acts, nxt)
    if env.reward_reads_state:
        assert not np.allclose(shuffled, got), "a state-reading reward must depend on the state before the step"
    else:
        np.testing.assert_array_equal(shuffled, got)
    with pytest.raises(ValueError, match="5 next states"):
        env.transition_rewards(prev, acts, nxt[:5])




@pytest.mark.parametrize("name", CH3)
def test_linearize_matches_finite_differences_of_the_env_step(name):
    env = tasks.make(name, seed=3)
    _warm(env, steps=3, scale=0.5)
    state = env.get_state()
    action = 0.5 * _actions(env, 1, seed=5)[0].astype(np.float64)  # interior: no clamp kinks
    assert_linearization_matches_fd(env, state, action, b_scale_floor=1e-3)


@pytest.mark.parametrize("name", CH3)
def test_observation_jacobian_matches_finite_differences(name):
    """The analytic ``d obs / d x`` of ch3_features against central differences (float64 obs)."""
    env = tasks.make(name, seed=3)
    _warm(env, steps=3)
    data = mujoco.MjData(env.model)

    def obs64(s):
        mujoco.mj_setState(env.model, data, s, mujoco.mjtState.mjSTATE_INTEGRATION)
        mujoco.mj_forward(env.model, data)
        return env.obs_fn(env.model, data)

    assert_observation_jacobian_matches_fd(env, env.get_state(), tasks.spec(name).obs_dim, obs64, eps=1e-6, atol=1e-6)


@pytest.mark.parametrize("name", CH3)
def test_obs_space_linearization_predicts_the_next_observation(name):
    """``A_o dobs + B_o du`` against stepping perturbed states (obs = f(state) for every ch3 task)."""
    env = tasks.make(name, seed=3)
    _warm(env, steps=3, scale=0.5)
    state = env.get_state()
    action = 0.5 * _actions(env, 1, seed=5)[0].astype(np.float64)
    A_o, B_o = env.linearize(state, action, coords="obs")
    n = tasks.spec(name).obs_dim
    assert A_o.shape == (n, n) and B_o.shape == (n, env.model.nu)
    const = env.obs_fn.constant_rows()  # mocap targets: target' = target
    np.testing.assert_array_equal(A_o[const], np.eye(n)[const])
    np.testing.assert_array_equal(B_o[const], 0.0)
    data = mujoco.MjData(env.model)

    def obs64(s):
        mujoco.mj_setState(env.model, data, s, mujoco.mjtState.mjSTATE_INTEGRATION)
        mujoco.mj_forward(env.model, data)
        return env.obs_fn(env.model, data)

    rng = np.random.default_rng(0)
    obs0 = obs64(state)
    next0 = obs64(env.simulate(state, action[None])[0][0])
    eps = 1e-5
    for _ in range(2):
        dx = eps * rng.standard_normal(env.tangent_size)
        du = eps * rng.standard_normal(env.model.nu)
        moved = env.state_perturb(state, dx)
        actual = obs64(env.simulate(moved, (action + du)[None])[0][0]) - next0
        predicted = A_o @ (obs64(moved) - obs0) + B_o @ du
        assert np.abs(predicted - actual).max() <= 2e-2 * np.abs(actual).max() + 1e-9


# ----------------------------------------------------------------------------
# Task-specific analytic checks
# ----------------------------------------------------------------------------


def test_smooth_distance_is_quadratic_near_zero_and_linear_far():
    d = np.array([0.0, 1e-4, 10.0])
    v = ch3.smooth_distance(d, 0.1)
    assert v[0] == 0.0
    assert v[1] == pytest.approx(1e-8 / 0.2, rel=1e-3)
    assert v[2] == pytest.approx(10.0 - 0.1, rel=1e-3)


def test_cartpole_starts_hanging_down_and_upright_is_the_goal():
    env = tasks.make("cartpole", seed=0)
    obs, _ = env.reset()
    assert obs[1] < -0.999  # cos(pole angle): hanging
    env.data.qpos[:] = [0.0, 0.0]
    env.data.qvel[:] = 0.0
    mujoco.mj_forward(env.model, env.data)
    assert env.tip_distance() == 0.0
    env.data.qpos[:] = [0.0, math.pi]
    assert env.tip_distance() == pytest.approx(2.0)
    r, _, _ = env._reward(np.zeros(1), None)
    assert r == pytest.approx(-env.reward_scale * ch3.smooth_distance(2.0, env.DELTA))


def test_reacher_targets_and_starts_are_random_and_reachable():
    env = tasks.make("reacher", seed=0)
    radii, starts = [], []
    for _ in range(30):
        obs, _ = env.reset()
        tip, target = obs[_block(env, "tip")], obs[_block(env, "target")]
        radii.append(np.linalg.norm(target))
        starts.append(obs[_block(env, "joint_cos_sin")])
        np.testing.assert_allclose(tip - target, obs[_block(env, "tip_to_target")], atol=1e-6)
    assert min(radii) >= env.R_MIN - 1e-6 and max(radii) <= env.R_MAX + 1e-6
    assert np.std(radii) > 0.03 and np.std(np.stack(starts), axis=0).min() > 0.1


def test_reacher_reward_formula():
    env = tasks.make("reacher", seed=0)
    env.reset()
    a = np.array([0.5, -0.2, 0.1])
    _, r, *_ , info = env.step(a.astype(np.float32))
    a32 = a.astype(np.float32).astype(np.float64)
    expected = -env.reward_scale * (ch3.smooth_distance(info["tip_distance"], env.DELTA)
                                    + env.action_cost * float(a32 @ a32))
    assert r == pytest.approx(expected, rel=1e-12)


def test_peg_inserted_pose_has_zero_cost_and_no_penetration():
    env = tasks.make("peg", seed=0)
    env.reset()
    env.data.qpos[:] = ch3._planar_ik(tuple(env._bottom), 0.0, (0.12, 0.12, 0.10))
    env.data.qvel[:] = 0.0
    mujoco.mj_forward(env.model, env.data)
    assert np.linalg.norm(env._site("tip")[:2] - env._bottom) < 1e-9
    assert all(env.data.contact[i].dist > -1e-3 for i in range(env.data.ncon))
    r, _, info = env._reward(np.zeros(3), None)
    assert r == 0.0 and info["hole_distance"] < 1e-9


def _reacher_pd(env):
    """Jacobian-transpose PD on the tip (a hand-written controller, test-only)."""
    m, d = env.model, env.data
    jac = np.zeros((3, m.nv))
    mujoco.mj_jacSite(m, d, jac, None, m.site("tip").id)
    err = (d.mocap_pos[0] - d.site("tip").xpos)[:2]
    tau = jac[:2].T @ (20.0 * err) - 0.05 * d.qvel
    return np.clip(tau / m.actuator_gear[:, 0], -1, 1).astype(np.float32)


def test_reacher_is_solvable_by_a_simple_controller():
    env = tasks.make("reacher", seed=0)
    finals, returns = [], []
    for _ in range(4):
        env.reset()
        total = 0.0
        for _ in range(env.horizon):
            _, r, _, _, info = env.step(_reacher_pd(env))
            total += r
        finals.append(info["tip_distance"])
        returns.append(total)
    assert np.median(finals) < 0.01
    assert np.mean(returns) > 0.5 * ch3.TABLE_3_2_RANDOM["reacher"]  # far better than random


def _peg_controller(env, stage):
    """Resolved-rate control of the tip: first onto the hole's axis, then in (test-only)."""
    m, d = env.model, env.data
    waypoints = (np.array([0.17, 0.0]), env._bottom)
    tip = d.site("tip").xpos[:2].copy()
    if stage == 0 and np.linalg.norm(tip - waypoints[0]) < 0.008:
        stage = 1
    jac = np.zeros((3, m.nv))
    mujoco.mj_jacSite(m, d, jac, None, m.site("tip").id)
    J = np.vstack([jac[:2], np.ones(3)])  # tip xy and the peg's angle (sum of the joints)
    e = np.r_[waypoints[stage] - tip, -d.qpos.sum()]
    qd = np.linalg.solve(J, 15.0 * e / max(1.0, np.linalg.norm(e[:2]) / 0.01))
    tau = 0.5 * (qd - d.qvel)
    return np.clip(tau / m.actuator_gear[:, 0], -1, 1).astype(np.float32), stage


def test_peg_is_insertable_from_the_perturbed_starts():
    env = tasks.make("peg", seed=0)
    finals = []
    for _ in range(4):
        env.reset()
        stage = 0
        for _ in range(env.horizon):
            a, stage = _peg_controller(env, stage)
            _, _, _, _, info = env.step(a)
        finals.append(info["hole_distance"])
    assert sorted(finals)[2] < 0.01  # at least 3 of 4 fully inserted (tip within 1 cm of the bottom)


def test_peg_starts_are_local_perturbations():
    env = tasks.make("peg", seed=0)
    for _ in range(20):
        env.reset()
        assert np.abs(env.data.qpos - env._q0).max() <= env.START_NOISE
    assert np.linalg.norm(env._site("tip")[:2] - np.array(env.START_TIP)) < 0.06


@pytest.mark.parametrize("name", ["gripper", "gripperM"])
def test_gripper_two_stage_reward_and_bonus(name):
    env = tasks.make(name, seed=0)
    env.reset()
    # ball resting on the floor at the start, inside the object range
    assert env.object_x[0] <= env._ball()[0] <= env.object_x[1]
    _, r, _, _, info = env.step(np.zeros(env.action_space.shape, np.float32))
    expected = env.reward_scale * (
        -ch3.smooth_distance(info["reach_distance"], env.DELTA)
        - ch3.smooth_distance(info["target_distance"], env.DELTA)
        + env.BONUS * math.exp(-(info["target_distance"] / env.BONUS_RADIUS) ** 2))
    assert r == pytest.approx(expected, rel=1e-12)
    # ball held at the target by the pinch: the reward is the bonus
    env.data.qpos[env._ball_q:env._ball_q + 2] = env._target
    mujoco.mj_forward(env.model, env.data)
    env.data.qpos[env._ball_q:env._ball_q + 2] = env._site("pinch")[[0, 2]]
    env._target = env._site("pinch")[[0, 2]].copy()
    r, _, _ = env._reward(np.zeros(env.action_space.shape), None)
    assert r == pytest.approx(env.reward_scale * env.BONUS)
    assert tasks.spec(name).reward_bounds[1] == pytest.approx(env.reward_scale * env.BONUS)


def test_gripper_single_target_variant_and_bad_range():
    env = tasks.make("gripper", seed=0, object_range=(0.25, 0.25))
    ball = _block(env, "ball")
    xs = {env.reset()[0][ball][0] for _ in range(3)}
    assert xs == {np.float32(0.25)}
    with pytest.raises(ValueError, match="object_range"):
        tasks.make("gripper", seed=0, object_range=(0.3, 0.1))


def test_reacher_single_target_variant():
    env = tasks.make("reacher", seed=0, single_target=True)
    obs = np.stack([env.reset()[0] for _ in range(20)])
    target = _block(env, "target")
    np.testing.assert_allclose(obs[:, target], np.tile(env.unwrapped.SINGLE_TARGET, (20, 1)), atol=1e-6)
    angles = np.arctan2(obs[:, 3:6], obs[:, 0:3])  # joint_cos_sin = (cos j1..j3, sin j1..j3)
    assert np.all(np.abs(angles) <= 0.1 + 1e-6) and np.ptp(angles, axis=0).min() > 0.05  # low-variance, not fixed
    assert np.linalg.norm(env.unwrapped.SINGLE_TARGET) < env.unwrapped.R_MAX  # reachable
    random = tasks.make("reacher", seed=0)
    assert np.ptp(np.stack([random.reset()[0][target] for _ in range(5)]), axis=0).min() > 0.01
    with pytest.raises(ValueError, match="single_target"):
        tasks.make("reacher", seed=0, single_target="yes")


def test_gripperM_platform_moves_the_arm():
    env = tasks.make("gripperM", seed=0)
    env.reset()
    x0 = env._site("pinch")[0]
    a = np.zeros(6, np.float32)
    a[0] = 1.0
    for _ in range(10):
        obs, *_ = env.step(a)
    assert obs[0] > 0.1 and env._site("pinch")[0] - x0 > 0.1


def test_canada2d_puck_starts_clear_of_the_stick_and_targets_are_random():
    env = tasks.make("canada2d", seed=0)
    targets = []
    for _ in range(20):
        env.reset()
        puck = env.data.qpos[env._puck_q:env._puck_q + 2]
        for g in env._arm_geoms:
            assert ch3._segment_distance(puck, env.data, env.model, g) > env.CLEARANCE
        assert env.data.ncon == 0 or all(
            env.model.geom_bodyid[env.data.contact[i].geom1] != env.model.body("puck").id
            and env.model.geom_bodyid[env.data.contact[i].geom2] != env.model.body("puck").id
            for i in range(env.data.ncon))
        targets.append(env.data.mocap_pos[0, :2].copy())
    assert np.std(np.stack(targets), axis=0).min() > 0.05


def test_canada2d_struck_puck_moves():
    env = tasks.make("canada2d", seed=0)
    env.reset()
    m, d = env.model, env.data
    d.qpos[env._puck_q:env._puck_q + 2] = [0.43, 0.08]
    mujoco.mj_forward(m, d)
    a = np.array([1.0, 0.0, 0.0], np.float32)  # swing the arm counter-clockwise
    for _ in range(25):
        env.step(a)
    assert np.linalg.norm(d.qvel[env._puck_q:env._puck_q + 2]) > 0.05 or \
        np.linalg.norm(d.qpos[env._puck_q:env._puck_q + 2] - [0.43, 0.08]) > 0.02


def test_cheetah_reward_is_forward_progress_minus_costs():
    env = tasks.make("cheetah", seed=0)
    env.reset()
    x0 = env.data.qpos[0]
    a = _actions(env, 1)[0]
    _, r, _, _, info = env.step(a)
    a64 = a.astype(np.float64)
    assert info["forward_velocity"] == pytest.approx((env.data.qpos[0] - x0) / env.dt)
    expected = env.reward_scale * (info["forward_velocity"] - env.impact_cost * info["impact"]
                                   - env.action_cost * float(a64 @ a64))
    assert r == pytest.approx(expected, rel=1e-12)


def test_impact_is_zero_at_rest_and_positive_for_a_drop():
    env = tasks.make("ant", seed=0)
    env.reset()
    for _ in range(20):
        _, _, _, _, info = env.step(np.zeros(8, np.float32))
    assert info["impact"] == 0.0
    env.data.qpos[2] = 1.5  # drop the ant from 1.5 m
    mujoco.mj_forward(env.model, env.data)
    impacts = [env.step(np.zeros(8, np.float32))[4]["impact"] for _ in range(15)]
    assert max(impacts) > 1.0


def test_walker_falls_terminate_with_a_penalty():
    env = tasks.make("walker2d", seed=0)
    env.reset()
    env.data.qpos[env._pitch] = 1.2  # torso pitched beyond 1 rad
    mujoco.mj_forward(env.model, env.data)
    _, r, te, tr, info = env.step(np.zeros(6, np.float32))
    assert te and not tr and info["fell"]
    assert r < -env.reward_scale * (env.fall_penalty - env.alive_bonus - 1.0)


def test_walker_standing_is_not_a_fall():
    env = tasks.make("walker2d", seed=0)
    env.reset()
    assert not env.fallen()
    _, r, te, _, _ = env.step(np.zeros(6, np.float32))
    assert not te and r > 0


def test_ant_fixed_start_and_target():
    env = tasks.make("ant", seed=0)
    obs, _ = env.reset()
    assert obs[0] == pytest.approx(env.START_HEIGHT)
    np.testing.assert_allclose(obs[-2:], -np.array(env.TARGET), atol=1e-6)
    env.data.qpos[3:7] = [0.0, 1.0, 0.0, 0.0]  # upside down
    mujoco.mj_forward(env.model, env.data)
    assert env.fallen()


def test_swimmer6_has_six_actuated_joints_and_random_poses():
    env = tasks.make("swimmer6", seed=0)
    assert env.model.nu == 6 and env.model.njnt == 9
    poses = np.stack([env.reset()[0][:8] for _ in range(10)])
    assert poses.std(axis=0).min() > 0.05
    lim = env._ranges
    assert np.all(poses[:, :6] >= lim[:, 0] - 1e-6) and np.all(poses[:, :6] <= lim[:, 1] + 1e-6)


def test_feature_quaternion_jacobian_on_a_rotated_free_body():
    """free_quat's dq/dtheta against mj_integratePos at a generic orientation."""
    env = tasks.make("ant", seed=0)
    env.reset()
    q = np.array([0.8, 0.3, -0.4, 0.33])
    env.data.qpos[3:7] = q / np.linalg.norm(q)
    mujoco.mj_forward(env.model, env.data)
    feat = F.free_quat(env.model, "root")
    J = feat.jacobian(env.model, env.data)[:, 3:6]
    for i in range(3):
        dq = np.zeros(env.model.nv)
        dq[3 + i] = 1e-7
        qpos = env.data.qpos.copy()
        mujoco.mj_integratePos(env.model, qpos, dq, 1.0)
        np.testing.assert_allclose((qpos[3:7] - env.data.qpos[3:7]) / 1e-7, J[:, i], atol=1e-6)


@pytest.mark.parametrize("name", CH3)
def test_random_agent_score_stays_near_table_3_2(name):
    """Cheap guard on the calibration (3 episodes; the full table uses 20, see README_ch3.md)."""
    score = tasks.random_score(name, episodes=3, seed=0)["return_mean"]
    thesis = ch3.TABLE_3_2_RANDOM[name]
    assert 1 / 3 <= score / thesis <= 3, (score, thesis)
