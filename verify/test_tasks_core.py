"""Conventions of the task suite (common/tasks/base.py) for the chapter-4 and chapter-5 tasks,
the registry API, and chapter 4's equivalence with gymnasium's own -v5 environments.

The chapter-3 tasks have their own file (verify/test_tasks_ch3.py). Every test here is
parametrized over ``TASKS`` (all chapter-4 and chapter-5 tasks).
"""

from __future__ import annotations

import dataclasses

import gymnasium
import mujoco
import numpy as np
import pytest

from common import tasks
from common.tasks.base import STATE_SIG, TaskSpec, quiet_settotalmass_warning, state_slice
from verify.task_checks import (
    assert_check_env_clean,
    assert_linearization_matches_fd,
    assert_observation_jacobian_matches_fd,
    step_twice_from,
)

TASKS = tasks.names(4) + tasks.names(5)
CH4 = tasks.names(4)
# mjd_transitionFD does not support RK4; these models integrate with it (gymnasium's assets).
RK4_TASKS = {"Ant-v5", "Walker2d-v5", "Hopper-v5", "Humanoid-v5", "Reacher-v5",
             "InvertedPendulum-v5", "ant_pos", "ant_posvel"}
# Tasks whose observation is a differentiable function of the state (observation_jacobian).
OBS_JACOBIAN = {"HalfCheetah-v5", "Walker2d-v5", "Hopper-v5", "InvertedPendulum-v5",
                "reacher7dof", "pusher2d", "pusher2d_point", "cheetah_vel"}
# ... and whose observation also determines the state it reads (coords="obs").
OBS_LINEAR = {"HalfCheetah-v5", "reacher7dof", "cheetah_vel"}
# gymnasium's forward rewards read body positions left over by the previous mj_step (one
# physics substep stale), which no state vector carries; see README "True dynamics".
STALE_XPOS_REWARD = {"Ant-v5", "Humanoid-v5"}
UNHEALTHY_TERMINATION = {"Ant-v5", "Walker2d-v5", "Hopper-v5", "Humanoid-v5"}

# check_env warnings that every MuJoCo task triggers by design.


def _obs_vec(obs):
    return obs["observation"] if isinstance(obs, dict) else obs


def _rollout(env, actions, *, reset_seed=None):
    obs, _ = env.reset(seed=reset_seed)
    out_obs, rewards, terms, truncs = [_obs_vec(obs).copy()], [], [], []
    for a in actions:
        obs, r, te, tr, _ = env.step(a)
        out_obs.append(_obs_vec(obs).copy())
        rewards.append(r)
        terms.append(te)
        truncs.append(tr)
    return np.stack(out_obs), np.asarray(rewards), np.asarray(terms), np.asarray(truncs)


def _actions(env, n, seed=123):
    rng = np.random.default_rng(seed)
    low, high = env.action_space.low, env.action_space.high
    return rng.uniform(low, high, size=(n, *env.action_space.shape)).astype(np.float32)


# ----------------------------------------------------------------------------
# Registry API
# ----------------------------------------------------------------------------


def test_registry_lists_every_task_once():
    all_names = tasks.names()
    assert len(all_names) == len(set(all_names))
    for name in ("HalfCheetah-v5", "Ant-v5", "Walker2d-v5", "Humanoid-v5", "Reacher-v5",
                 "InvertedPendulum-v5", "Hopper-v5", "reacher7dof", "pusher2d", "cheetah_vel",
                 "ant_pos", "ant_posvel"):
        assert name in all_names
        assert tasks.spec(name).name == name
    assert set(tasks.names(5)) == {"reacher7dof", "pusher2d", "cheetah_vel", "ant_pos",
                                   "ant_posvel", "pusher2d_point"}


def test_unknown_name_error_lists_known_names():
    with pytest.raises(tasks.UnknownTaskError) as info:
        tasks.make("NoSuchTask-v0", seed=0)
    assert isinstance(info.value, ValueError)
    message = str(info.value)
    assert "NoSuchTask-v0" in message
    for name in tasks.names():
        assert name in message
    with pytest.raises(tasks.UnknownTaskError):
        tasks.spec("halfcheetah")


@pytest.mark.parametrize("bad_seed", [None, -1, 1.5, "0", True])
def test_make_requires_an_integer_seed(bad_seed):
    with pytest.raises(TypeError):
        tasks.make("reacher7dof", seed=bad_seed)


def test_register_rejects_duplicates_and_non_specs():
    existing = tasks.spec("pusher2d")
    with pytest.raises(ValueError, match="already registered"):
        tasks.register(existing, lambda: None)
    with pytest.raises(TypeError):
        tasks.register({"name": "x"}, lambda: None)


def test_taskspec_validates_fields():
    base = {"name": "t", "chapter": 5, "horizon": 10, "obs_dim": 4, "act_dim": 2}
    TaskSpec(**base)
    with pytest.raises(ValueError, match="chapter"):
        TaskSpec(**{**base, "chapter": 6})
    with pytest.raises(ValueError, match="horizon"):
        TaskSpec(**{**base, "horizon": 0})
    with pytest.raises(ValueError, match="same length"):
        TaskSpec(**base, goal_conditioned=True, goal_components=("x",), goal_indices=(0, 1),
                 goal_weights=(1.0,))
    with pytest.raises(ValueError, match="outside"):
        TaskSpec(**base, goal_conditioned=True, goal_components=("x",), goal_indices=(4,),
                 goal_weights=(1.0,))
    with pytest.raises(ValueError, match="goal_conditioned=False"):
        TaskSpec(**base, goal_components=("x",))
    spec = tasks.spec("ant_posvel")
    assert dataclasses.is_dataclass(spec) and spec.goal_dim == 4
    with pytest.raises(dataclasses.FrozenInstanceError):
        spec.horizon = 3


def test_first_reset_after_make_uses_the_make_seed():
    a = tasks.make("pusher2d", seed=7)
    b = tasks.make("pusher2d", seed=7)
    obs_a, _ = a.reset()
    obs_b, _ = b.reset(seed=7)
    for key in obs_a:
        np.testing.assert_array_equal(obs_a[key], obs_b[key])
    np.testing.assert_array_equal(a.action_space.sample(), b.action_space.sample())


# ----------------------------------------------------------------------------
# Conventions, every chapter-4/5 task
# ----------------------------------------------------------------------------


@pytest.mark.parametrize("name", TASKS)
def test_check_env_passes(name):
    env = tasks.make(name, seed=0)
    assert env.unwrapped is env
    # InvertedPendulum-v5 keeps gymnasium's [-3, 3] action box, which check_env flags
    assert_check_env_clean(env, also_expected=("symmetric and normalized space",))


@pytest.mark.parametrize("name", TASKS)
def test_spaces_shapes_dtypes_and_spec(name):
    spec = tasks.spec(name)
    env = tasks.make(name, seed=0)
    assert isinstance(env.action_space, gymnasium.spaces.Box)
    assert env.action_space.dtype == np.float32 and env.action_space.shape == (spec.act_dim,)
    assert np.all(np.isfinite(env.action_space.low)) and np.all(np.isfinite(env.action_space.high))
    assert env.unwrapped.frame_skip == spec.frame_skip
    assert env.unwrapped.dt == pytest.approx(spec.dt)
    assert env.unwrapped.horizon == spec.horizon
    obs, info = env.reset()
    assert isinstance(info, dict)
    assert env.observation_space.contains(obs)
    obs2, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert type(reward) is float and type(terminated) is bool and type(truncated) is bool
    for o in (obs, obs2):
        if spec.goal_conditioned:
            assert set(o) == {"observation", "achieved_goal", "desired_goal"}
            assert o["observation"].shape == (spec.obs_dim,)
            assert o["achieved_goal"].shape == o["desired_goal"].shape == (spec.goal_dim,)
            assert all(v.dtype == np.float32 for v in o.values())
            np.testing.assert_array_equal(o["achieved_goal"],
                                          o["observation"][list(spec.goal_indices)])
        else:
            assert o.shape == (spec.obs_dim,) and o.dtype == np.float32
    with pytest.raises(ValueError):
        env.step(np.zeros(spec.act_dim + 1, dtype=np.float32))
    with pytest.raises(ValueError):
        env.step(np.full(spec.act_dim, np.nan, dtype=np.float32))


def test_step_before_reset_is_an_error():
    with pytest.raises(RuntimeError, match="reset"):
        tasks.make("reacher7dof", seed=0).step(np.zeros(7, np.float32))
    with pytest.raises(RuntimeError, match="reset"):
        tasks.make("HalfCheetah-v5", seed=0).step(np.zeros(6, np.float32))


@pytest.mark.parametrize("name", TASKS)
def test_same_seed_same_rollout_bitwise_and_seeds_differ(name):
    n = 20
    env_a, env_b, env_c = (tasks.make(name, seed=s) for s in (3, 3, 4))
    actions = _actions(env_a, n)
    obs_a, rew_a, term_a, _ = _rollout(env_a, actions)
    obs_b, rew_b, term_b, _ = _rollout(env_b, actions)
    np.testing.assert_array_equal(obs_a, obs_b)
    np.testing.assert_array_equal(rew_a, rew_b)
    np.testing.assert_array_equal(term_a, term_b)
    obs_c, _, _, _ = _rollout(env_c, actions)
    assert not np.array_equal(obs_a[0], obs_c[0])


@pytest.mark.parametrize("name", TASKS)
def test_restoring_np_random_reproduces_the_next_episode(name):
    env = tasks.make(name, seed=11)
    actions = _actions(env, 10)
    _rollout(env, actions)  # an episode in progress before the checkpoint
    saved = env.unwrapped.np_random.bit_generator.state
    first = _rollout(env, actions)
    _rollout(env, actions)  # something else happens in between
    env.unwrapped.np_random.bit_generator.state = saved
    second = _rollout(env, actions)
    for x, y in zip(first, second, strict=True):
        np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("name", TASKS)
def test_truncated_exactly_at_horizon_and_termination(name):
    spec = tasks.spec(name)
    env = tasks.make(name, seed=5)
    actions = _actions(env, spec.horizon, seed=9)
    env.reset()
    truncs, terms = [], []
    for a in actions:  # keep stepping through terminal states: the counter still runs
        _, _reward, te, tr, _ = env.step(a)
        truncs.append(tr)
        terms.append(te)
        base = env.unwrapped
        if name in UNHEALTHY_TERMINATION:
            assert te == (not base.is_healthy)
        elif name == "InvertedPendulum-v5":
            assert te == bool(abs(base.data.qpos[1]) > 0.2)
        else:
            assert te is False
    assert truncs == [False] * (spec.horizon - 1) + [True]
    env.reset()
    assert env.unwrapped.elapsed_steps == 0


@pytest.mark.parametrize("name", TASKS)
def test_rewards_finite_and_within_documented_bounds(name):
    spec = tasks.spec(name)
    env = tasks.make(name, seed=2)
    lo, hi = spec.reward_bounds
    for episode in range(2):
        _, rewards, _terms, _ = _rollout(env, _actions(env, min(spec.horizon, 100), seed=episode))
        assert np.all(np.isfinite(rewards))
        assert np.all((rewards >= lo) & (rewards <= hi)), (rewards.min(), rewards.max())


@pytest.mark.parametrize("name", [n for n in TASKS if tasks.spec(n).goal_conditioned])
def test_compute_reward_equals_step_reward_and_is_vectorised(name):
    env = tasks.make(name, seed=8)
    env.reset()
    achieved, desired, rewards = [], [], []
    for a in _actions(env, 30):
        obs, r, _, _, info = env.step(a)
        assert env.compute_reward(obs["achieved_goal"], obs["desired_goal"], info) == r
        achieved.append(obs["achieved_goal"])
        desired.append(obs["desired_goal"])
        rewards.append(r)
    batch = env.compute_reward(np.stack(achieved), np.stack(desired), {})
    assert batch.shape == (30,)
    np.testing.assert_array_equal(batch, np.asarray(rewards))
    # relabelled goals: a 2-D batch of (achieved, other-achieved) pairs
    grid = env.compute_reward(np.stack(achieved)[:, None], np.stack(achieved)[None, :], {})
    assert grid.shape == (30, 30)
    np.testing.assert_array_equal(np.diag(grid), [env.compute_reward(a, a, {}) for a in achieved])


# ----------------------------------------------------------------------------
# True dynamics: state, simulate, linearize
# ----------------------------------------------------------------------------


def _warm(env, steps=5, seed=1):
    env.reset()
    for a in _actions(env, steps, seed=seed):
        env.step(a)


@pytest.mark.parametrize("name", TASKS)
def test_get_set_state_round_trip(name):
    env = tasks.make(name, seed=4)
    _warm(env)
    state = env.get_state()
    assert state.dtype == np.float64 and state.shape == (mujoco.mj_stateSize(env.model, STATE_SIG),)
    first, second, _ = step_twice_from(env, state, _actions(env, 1, seed=77)[0])
    np.testing.assert_array_equal(_obs_vec(first[0]), _obs_vec(second[0]))
    if name not in STALE_XPOS_REWARD:
        assert first[1] == second[1]
    with pytest.raises(ValueError):
        env.set_state(state[:-1])


@pytest.mark.parametrize("name", TASKS)
def test_simulate_equals_stepping_and_leaves_episode_untouched(name):
    env = tasks.make(name, seed=6)
    _warm(env)
    state = env.get_state()
    data_before = (env.data.qpos.copy(), env.data.qvel.copy(), env.data.xpos.copy(),
                   env.data.qacc_warmstart.copy(), env.data.time)
    rng_before = env.unwrapped.np_random.bit_generator.state
    actions = _actions(env, 8, seed=21)
    states, observations, rewards = env.simulate(state, actions)
    # untouched: state, derived quantities, RNG
    np.testing.assert_array_equal(env.get_state(), state)
    for x, y in zip(data_before, (env.data.qpos, env.data.qvel, env.data.xpos,
                                   env.data.qacc_warmstart, env.data.time), strict=True):
        np.testing.assert_array_equal(x, y)
    assert env.unwrapped.np_random.bit_generator.state == rng_before
    # equal to continuing the episode with the same actions
    stepped_states, stepped_obs, stepped_rewards = [], [], []
    for a in actions:
        obs, r, *_ = env.step(a)
        stepped_states.append(env.get_state())
        stepped_obs.append(_obs_vec(obs))
        stepped_rewards.append(r)
    np.testing.assert_array_equal(states, np.stack(stepped_states))
    np.testing.assert_array_equal(_obs_vec(observations), np.stack(stepped_obs))
    skip = 1 if name in STALE_XPOS_REWARD else 0
    np.testing.assert_array_equal(rewards[skip:], np.asarray(stepped_rewards)[skip:])




@pytest.mark.parametrize("name", TASKS)
def test_linearize_matches_finite_differences_of_the_env_step(name):
    env = tasks.make(name, seed=3)
    _warm(env, steps=3)
    state = env.get_state()
    # an interior action (away from the control clamps, where the step is not differentiable)
    action = 0.5 * _actions(env, 1, seed=5)[0].astype(np.float64)
    if name in RK4_TASKS:
        with pytest.raises(NotImplementedError, match="RK4"):
            env.linearize(state, action)
        return
    assert_linearization_matches_fd(env, state, action)  # also: the episode is untouched


@pytest.mark.parametrize("name", sorted(OBS_JACOBIAN))
def test_observation_jacobian_matches_finite_differences(name):
    env = tasks.make(name, seed=3)
    _warm(env, steps=3)
    state = env.get_state()
    # observations are float32: a larger step (1e-3) keeps rounding below 1e-4
    assert_observation_jacobian_matches_fd(env, state, tasks.spec(name).obs_dim,
                                           lambda s: _obs_vec(env.observe(s)).astype(np.float64), eps=1e-3, atol=2e-3)
    np.testing.assert_array_equal(env.get_state(), state)


@pytest.mark.parametrize("name", sorted(OBS_LINEAR))
def test_obs_space_linearization_is_the_state_one_seen_through_the_observation(name):
    env = tasks.make(name, seed=3)
    _warm(env, steps=3)
    state = env.get_state()
    action = 0.5 * _actions(env, 1, seed=5)[0].astype(np.float64)
    A, B = env.linearize(state, action)
    A_o, B_o = env.linearize(state, action, coords="obs")
    spec = tasks.spec(name)
    assert A_o.shape == (spec.obs_dim, spec.obs_dim) and B_o.shape == (spec.obs_dim, spec.act_dim)
    next_state = env.simulate(state, action[None])[0][0]
    C0, C1 = env.observation_jacobian(state), env.observation_jacobian(next_state)
    # d obs' = C1 A dx + C1 B du must equal A_o (C0 dx) + B_o du for every dx, du
    np.testing.assert_allclose(A_o @ C0, C1 @ A, atol=1e-6 * max(1.0, np.abs(C1 @ A).max()))
    np.testing.assert_allclose(B_o, C1 @ B, atol=1e-12)


def test_obs_space_linearization_predicts_next_observation_reacher7dof():
    """End to end on the contact-free arm: perturb, step, compare with A_o dobs + B_o du."""
    env = tasks.make("reacher7dof", seed=3)
    _warm(env, steps=3)
    state = env.get_state()
    action = 0.5 * _actions(env, 1, seed=5)[0].astype(np.float64)
    A_o, B_o = env.linearize(state, action, coords="obs")
    rng = np.random.default_rng(0)
    obs0 = env.observe(state)["observation"].astype(np.float64)
    next0 = env.simulate(state, action[None])[1]["observation"][0].astype(np.float64)
    for _ in range(3):
        dx = 1e-3 * rng.standard_normal(env.tangent_size)
        du = 1e-3 * rng.standard_normal(env.model.nu)
        moved = env.state_perturb(state, dx)
        dobs = env.observe(moved)["observation"].astype(np.float64) - obs0
        actual = env.simulate(moved, (action + du)[None])[1]["observation"][0] - next0
        predicted = A_o @ dobs + B_o @ du
        assert np.abs(predicted - actual).max() <= 2e-2 * np.abs(actual).max()


def test_obs_space_linearization_refuses_unobserved_state():
    env = tasks.make("pusher2d", seed=0)
    _warm(env)
    with pytest.raises(ValueError, match="does not determine"):
        env.linearize(env.get_state(), np.zeros(3), coords="obs")
    humanoid = tasks.make("Humanoid-v5", seed=0)
    _warm(humanoid)
    with pytest.raises(NotImplementedError, match="not a differentiable function"):
        humanoid.observation_jacobian(humanoid.get_state())


def test_state_layout_helpers():
    env = tasks.make("ant_posvel", seed=0)
    _warm(env)
    state = env.get_state()
    np.testing.assert_array_equal(state[state_slice(env.model, "qpos")], env.data.qpos)
    np.testing.assert_array_equal(state[state_slice(env.model, "userdata")], env.data.userdata)
    dx = 1e-3 * np.arange(env.tangent_size)
    moved = env.state_perturb(state, dx)
    np.testing.assert_allclose(env.state_difference(moved, state), dx, atol=1e-12)
    quat = moved[state_slice(env.model, "qpos")][3:7]
    assert abs(np.linalg.norm(quat) - 1.0) < 1e-12


# ----------------------------------------------------------------------------
# Chapter 4: the wrapped tasks are gymnasium's -v5 environments
# ----------------------------------------------------------------------------


@pytest.mark.parametrize("name", CH4)
def test_chapter4_task_equals_gymnasium_make(name):
    ours = tasks.make(name, seed=10)
    with quiet_settotalmass_warning():  # gym's half_cheetah.xml; see common/tasks/base.py
        theirs = gymnasium.make(name)
    assert theirs.spec.max_episode_steps == ours.horizon
    assert theirs.action_space == ours.action_space
    actions = _actions(ours, 30)
    obs_o, _ = ours.reset()
    obs_t, _ = theirs.reset(seed=10)
    np.testing.assert_array_equal(obs_o, np.asarray(obs_t, dtype=np.float32))
    for a in actions:
        o1, r1, te1, _tr1, _ = ours.step(a)
        o2, r2, te2, _tr2, _ = theirs.step(a)
        np.testing.assert_array_equal(o1, np.asarray(o2, dtype=np.float32))
        assert r1 == r2 and te1 == te2
        if te1:
            break
    theirs.close()


def test_bench_steps_reports_both_rates():
    result = tasks.bench_steps("reacher7dof", seconds=0.2)
    assert set(result) >= {"env_steps_per_s", "mj_step_per_s"}
    assert result["env_steps_per_s"] > 0 and result["mj_step_per_s"] > 0
    # the env pays frame_skip physics steps per step plus the Python layer
    assert result["env_physics_per_s"] < 1.5 * result["mj_step_per_s"]


@pytest.mark.parametrize("n", [1, 2, 4, 9, 17, 33])
def test_reward_sums_are_bitwise_independent_of_batch_shape(n):
    from common.tasks.base import euclidean, weighted_sum

    rng = np.random.default_rng(n)
    x, y, w = rng.standard_normal((200, n)), rng.standard_normal((200, n)), rng.random(n)
    single = np.array([weighted_sum(row, w) for row in x])
    np.testing.assert_array_equal(weighted_sum(x, w), single)
    np.testing.assert_array_equal(weighted_sum(x.reshape(20, 10, n), w).ravel(), single)
    np.testing.assert_array_equal(weighted_sum(np.asfortranarray(x), w), single)
    np.testing.assert_array_equal(euclidean(x, y), [euclidean(a, b) for a, b in zip(x, y, strict=True)])
