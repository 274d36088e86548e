"""Checks shared by the task tests: gymnasium's env checker, and finite differences as an
independent check of the mujoco.mjd_transitionFD-based linearization."""

import warnings

import numpy as np
from gymnasium.utils.env_checker import check_env

# Warnings check_env gives for every task by design (unbounded observations, envs made without a
# gymnasium registry spec); anything else fails the test.
EXPECTED_CHECK_ENV_WARNINGS = (
    "observation space minimum value is -infinity",
    "observation space maximum value is infinity",
    "not having a spec",
)


def assert_check_env_clean(env, also_expected=(), **kwargs):
    """``check_env`` passes and warns about nothing beyond :data:`EXPECTED_CHECK_ENV_WARNINGS`."""
    expected = EXPECTED_CHECK_ENV_WARNINGS + tuple(also_expected)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, **kwargs)
    unexpected = [str(w.message) for w in caught if not any(s in str(w.message) for s in expected)]
    assert not unexpected, unexpected


def fd_linearization(env, state, action, eps=1e-6):
    """Central differences (A, B) of one whole env step through ``env.simulate``, in tangent coordinates."""
    nx, nu = env.tangent_size, env.model.nu

    def next_state(s, a):
        return env.simulate(s, a[None])[0][0]

    base = next_state(state, action)
    A, B = np.zeros((nx, nx)), np.zeros((nx, nu))
    for i in range(nx):
        dx = np.zeros(nx)
        dx[i] = eps
        plus, minus = next_state(env.state_perturb(state, dx), action), next_state(env.state_perturb(state, -dx), action)
        A[:, i] = (env.state_difference(plus, base) - env.state_difference(minus, base)) / (2 * eps)
    for j in range(nu):
        du = np.zeros(nu)
        du[j] = eps
        plus, minus = next_state(state, action + du), next_state(state, action - du)
        B[:, j] = (env.state_difference(plus, base) - env.state_difference(minus, base)) / (2 * eps)
    return A, B


def step_twice_from(env, state, action):
    """``set_state(state)`` gives ``state`` back, and ``action`` stepped from it twice (``set_state`` between)
    reaches the same state both times. Returns the two ``step`` results and that state."""
    env.set_state(state)
    np.testing.assert_array_equal(env.get_state(), state)
    first = env.step(action)
    after = env.get_state()
    env.set_state(state)
    second = env.step(action)
    np.testing.assert_array_equal(env.get_state(), after)
    return first, second, after


def assert_linearization_matches_fd(env, state, action, b_scale_floor=1.0):
    """``env.linearize(state, action)`` has the tangent shapes and equals :func:`fd_linearization` to 1e-3 of
    the largest entry (at least 1 for A, ``b_scale_floor`` for B); the running episode is untouched."""
    A, B = env.linearize(state, action)
    assert A.shape == (env.tangent_size,) * 2 and B.shape == (env.tangent_size, env.model.nu)
    A_fd, B_fd = fd_linearization(env, state, action)
    scale_a, scale_b = max(1.0, np.abs(A_fd).max()), max(b_scale_floor, np.abs(B_fd).max())
    assert np.abs(A - A_fd).max() <= 1e-3 * scale_a, np.abs(A - A_fd).max() / scale_a
    assert np.abs(B - B_fd).max() <= 1e-3 * scale_b, np.abs(B - B_fd).max() / scale_b
    np.testing.assert_array_equal(env.get_state(), state)


def assert_observation_jacobian_matches_fd(env, state, obs_dim, observe, eps, atol):
    """``env.observation_jacobian(state)`` is ``(obs_dim, tangent_size)`` and equals central differences
    (step ``eps``, tangent coordinates) of ``observe(state)``, a float64 observation of a state, to ``atol``."""
    C = env.observation_jacobian(state)
    assert C.shape == (obs_dim, env.tangent_size)
    C_fd = np.zeros_like(C)
    for i in range(env.tangent_size):
        dx = np.zeros(env.tangent_size)
        dx[i] = eps
        C_fd[:, i] = (observe(env.state_perturb(state, dx)) - observe(env.state_perturb(state, -dx))) / (2 * eps)
    np.testing.assert_allclose(C, C_fd, atol=atol)
