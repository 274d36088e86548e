"""Simulator-state access, simulation and linearization of the MuJoCo tasks (``TrueDynamics``).

The mixin under every task of the suite (``base.MujocoTask`` for our own
models, ``ch4.GymTask`` for gymnasium's); ``base`` re-exports it, so
``from common.tasks.base import TrueDynamics`` keeps working.

True-dynamics access (used by NAF's model-based parts, 3.2,
and by checkpoint/resume)
----------------------------------------------------------------------
``get_state()`` returns the full simulator state, ``mujoco.mj_getState`` with
the ``mjSTATE_INTEGRATION`` signature: time, qpos, qvel, act, mocap poses,
userdata, controls, applied forces and the solver warm start -- everything
``mj_step`` reads, so stepping after ``set_state(get_state())`` is bitwise
identical to stepping without it. Goal-conditioned tasks keep their goal
(and any other per-episode variable that the reward or the observation
reads) in ``data.userdata``, so the goal is part of that state too.
The episode step counter is not part of it.

``simulate(state, actions)`` replays ``actions`` from ``state`` on the
environment's own model and restores the complete ``MjData`` (and
``np_random``) afterwards, so the running episode is untouched.

``linearize(state, action)`` returns ``(A, B)`` of one *environment* step
(``frame_skip`` physics steps with the action held), built only from
``mujoco.mjd_transitionFD`` (MuJoCo's own finite differences of ``mj_step``)
chained along the nominal trajectory: ``A = A_K ... A_1``,
``B = sum_k A_K ... A_{k+1} B_k``. The state coordinates are MuJoCo's
tangent coordinates ``x = (dqpos [nv], qvel [nv], act [na])``; for models with
only hinge and slide joints ``dqpos`` is ``qpos`` itself. The control
coordinates are ``data.ctrl``, which equals the action (convention 4 of
``base``).
With ``coords="obs"`` the same step is expressed in observation coordinates,
``A_o = C' A C^+`` and ``B_o = C' B``, where ``C = d obs / d x`` at the start
state and ``C'`` at the end state; a task provides ``C`` analytically (a
selection matrix, or ``mj_jacSite`` for Cartesian points). This is exact to
first order when the observation determines the part of the state that
drives the observed part of the next observation; otherwise ``linearize``
raises (e.g. a pusher whose observation omits the puck velocity).
``mjd_transitionFD`` does not support the RK4 integrator, so for models that
use it (gym's ant, walker, hopper, humanoid, reacher, inverted pendulum and
our chapter-5 ants) ``linearize`` raises ``NotImplementedError``; a task that
needs linear models has to integrate with Euler or an implicit integrator.

Helpers: ``state_perturb(state, dx)`` / ``state_difference(s1, s0)`` do
tangent-space arithmetic on state vectors (quaternions via
``mj_integratePos`` / ``mj_differentiatePos``), ``observe(state)`` gives the
observation at a state, ``observation_jacobian(state)`` its ``C``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import mujoco
import numpy as np

STATE_SIG = int(mujoco.mjtState.mjSTATE_INTEGRATION)
"""``mj_getState`` signature of ``get_state``: all that ``mj_step`` reads."""


def state_slice(model: mujoco.MjModel, field: str, sig: int = STATE_SIG) -> slice:
    """Where ``field`` (``"qpos"``, ``"qvel"``, ``"userdata"``, ...) lies in a state vector.

    ``mj_getState`` concatenates the selected elements in the order of their
    ``mjtState`` bits, so the offset of an element is the size of all selected
    elements with lower bits.
    """
    bit = int(getattr(mujoco.mjtState, f"mjSTATE_{field.upper()}"))
    if not sig & bit:
        raise ValueError(f"state field {field!r} is not in signature {sig:#x}")
    start = mujoco.mj_stateSize(model, sig & (bit - 1))
    return slice(start, start + mujoco.mj_stateSize(model, bit))


def _stack(items: Sequence[Any]) -> Any:
    if items and isinstance(items[0], dict):
        return {k: np.stack([it[k] for it in items]) for k in items[0]}
    return np.stack(items)


class TrueDynamics:
    """Simulator-state access, simulation and linearization.

    Needs ``self.model``, ``self.data``, ``self.frame_skip``, ``self.np_random``
    and two hooks:

    * ``_raw_step(action) -> (obs, reward, terminated, info)``: one environment
      step without touching the episode step counter;
    * ``_observe() -> obs``: the observation of the current ``self.data``.

    Optional hook ``_observation_jacobian(data) -> ndarray | None``:
    ``d obs / d x`` (x in tangent coordinates, see the module docstring) at a
    ``data`` on which ``mj_forward`` has run; ``None`` where the observation is
    not a differentiable function of the state.
    """

    model: mujoco.MjModel
    data: mujoco.MjData
    frame_skip: int

    # -- state -----------------------------------------------------------------
    @property
    def state_size(self) -> int:
        return mujoco.mj_stateSize(self.model, STATE_SIG)

    @property
    def tangent_size(self) -> int:
        """Size of ``x = (dqpos, qvel, act)`` used by ``linearize``."""
        return 2 * self.model.nv + self.model.na

    def get_state(self) -> np.ndarray:
        """Full simulator state (``mj_getState``, ``mjSTATE_INTEGRATION``), float64."""
        state = np.empty(self.state_size)
        mujoco.mj_getState(self.model, self.data, state, STATE_SIG)
        return state

    def set_state(self, state: np.ndarray, qvel: np.ndarray | None = None) -> None:
        """Restore a state from ``get_state`` and recompute derived quantities.

        ``set_state(qpos, qvel)`` (two arguments) keeps gymnasium's
        ``MujocoEnv.set_state`` meaning, which gymnasium's own ``reset_model``
        calls: write qpos and qvel only.
        """
        if qvel is not None:
            qpos = np.asarray(state, dtype=np.float64)
            qvel = np.asarray(qvel, dtype=np.float64)
            if qpos.shape != (self.model.nq,) or qvel.shape != (self.model.nv,):
                raise ValueError(
                    f"set_state(qpos, qvel): shapes {qpos.shape}, {qvel.shape}; expected "
                    f"({self.model.nq},), ({self.model.nv},)"
                )
            self.data.qpos[:] = qpos
            self.data.qvel[:] = qvel
        else:
            self._write_state(self.data, state)
        self._sync_derived(self.data)

    def _write_state(self, data: mujoco.MjData, state: np.ndarray) -> None:
        state = np.asarray(state, dtype=np.float64)
        if state.shape != (self.state_size,):
            raise ValueError(
                f"{type(self).__name__}: state has shape {state.shape}, expected "
                f"({self.state_size},) (from get_state())"
            )
        if not np.all(np.isfinite(state)):
            raise ValueError(f"{type(self).__name__}: state contains non-finite values")
        mujoco.mj_setState(self.model, data, state, STATE_SIG)

    def _sync_derived(self, data: mujoco.MjData) -> None:
        """Recompute positions, velocities, contacts and forces from the state."""
        mujoco.mj_forward(self.model, data)

    def state_perturb(self, state: np.ndarray, dx: np.ndarray) -> np.ndarray:
        """``state (+) dx``: a copy of ``state`` moved by tangent vector ``dx``.

        ``dx = (dqpos [nv], dqvel [nv], dact [na])`` as in ``linearize``; qpos
        moves by ``mj_integratePos`` (quaternions stay unit), the rest adds.
        """
        m = self.model
        dx = np.asarray(dx, dtype=np.float64)
        if dx.shape != (self.tangent_size,):
            raise ValueError(f"state_perturb: dx shape {dx.shape}, expected ({self.tangent_size},)")
        out = np.array(state, dtype=np.float64, copy=True)
        qs, vs = state_slice(m, "qpos"), state_slice(m, "qvel")
        qpos = out[qs].copy()
        mujoco.mj_integratePos(m, qpos, dx[: m.nv], 1.0)
        out[qs] = qpos
        out[vs] += dx[m.nv : 2 * m.nv]
        if m.na:
            out[state_slice(m, "act")] += dx[2 * m.nv :]
        return out

    def state_difference(self, state1: np.ndarray, state0: np.ndarray) -> np.ndarray:
        """Tangent vector ``dx`` with ``state_perturb(state0, dx) == state1`` (qpos, qvel, act)."""
        m = self.model
        qs, vs = state_slice(m, "qpos"), state_slice(m, "qvel")
        dq = np.zeros(m.nv)
        mujoco.mj_differentiatePos(m, dq, 1.0, np.asarray(state0[qs], np.float64),
                                   np.asarray(state1[qs], np.float64))
        parts = [dq, state1[vs] - state0[vs]]
        if m.na:
            a = state_slice(m, "act")
            parts.append(state1[a] - state0[a])
        return np.concatenate(parts)

    # -- simulation --------------------------------------------------------------
    def _scratch_data(self, role: str = "scratch") -> mujoco.MjData:
        """A cached spare ``MjData`` of the model (one per role, allocated once)."""
        cache = self.__dict__.setdefault("_spare_data", {})
        if role not in cache:
            cache[role] = mujoco.MjData(self.model)
        return cache[role]

    def simulate(self, state: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, Any, np.ndarray]:
        """Step the true dynamics from ``state`` under ``actions`` (T, act_dim).

        Returns ``(next_states [T, state_size], observations [T, ...] (a dict of
        arrays for goal tasks), rewards [T])``. Terminal states do not stop the
        replay. The environment's ``MjData`` and ``np_random`` are restored
        afterwards, so the running episode continues as if nothing happened.
        """
        actions = np.asarray(actions)  # the dtype is kept: float32 actions cost as in step()
        if not np.issubdtype(actions.dtype, np.floating):
            actions = actions.astype(np.float64)
        if actions.ndim != 2 or actions.shape[1] != self.model.nu:
            raise ValueError(
                f"simulate: actions must have shape (T, {self.model.nu}), got {actions.shape}"
            )
        backup = self._scratch_data("simulate")
        mujoco.mj_copyData(backup, self.model, self.data)
        rng_state = self.np_random.bit_generator.state
        states, observations, rewards = [], [], []
        try:
            self.set_state(state)
            for action in actions:
                obs, reward, _, _ = self._raw_step(action)
                states.append(self.get_state())
                observations.append(obs)
                rewards.append(reward)
        finally:
            mujoco.mj_copyData(self.data, self.model, backup)
            self.np_random.bit_generator.state = rng_state
        return np.stack(states), _stack(observations), np.asarray(rewards, dtype=np.float64)

    def observe(self, state: np.ndarray) -> Any:
        """The observation the task shows at ``state`` (the running episode is untouched)."""
        backup = self._scratch_data("observe")
        mujoco.mj_copyData(backup, self.model, self.data)
        try:
            self.set_state(state)
            return self._observe()
        finally:
            mujoco.mj_copyData(self.data, self.model, backup)

    # -- linearization -------------------------------------------------------------
    def observation_jacobian(self, state: np.ndarray) -> np.ndarray:
        """``d obs / d x`` at ``state`` (obs = ``obs["observation"]`` for goal tasks)."""
        scratch = self._scratch_data()
        self._write_state(scratch, state)
        self._sync_derived(scratch)
        jac = self._observation_jacobian(scratch)
        if jac is None:
            raise NotImplementedError(
                f"{type(self).__name__}: the observation is not a differentiable function of "
                "the simulator state (see the task's docstring); use coords='state'"
            )
        return jac

    def _observation_jacobian(self, data: mujoco.MjData) -> np.ndarray | None:
        return None

    def linearize(
        self,
        state: np.ndarray,
        action: np.ndarray,
        *,
        coords: str = "state",
        eps: float = 1e-6,
        centered: bool = True,
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(A, B)`` of one environment step at ``(state, action)`` via ``mjd_transitionFD``.

        ``coords="state"``: ``dx' = A dx + B du`` with ``x = (dqpos, qvel, act)``
        (tangent space, size ``tangent_size``) and ``u = ctrl = action``.
        ``coords="obs"``: ``dobs' = A dobs + B du`` (see the module docstring);
        raises ``ValueError`` where the observation does not determine its own
        next value to first order.
        """
        if coords not in ("state", "obs"):
            raise ValueError(f"linearize: coords={coords!r}, allowed 'state' or 'obs'")
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (self.model.nu,):
            raise ValueError(f"linearize: action shape {action.shape}, expected ({self.model.nu},)")
        if self.model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4:
            raise NotImplementedError(
                f"{type(self).__name__}: the model integrates with RK4, which "
                "mujoco.mjd_transitionFD does not support; linearize needs Euler or an "
                "implicit integrator (get_state/set_state/simulate still work)"
            )
        scratch = self._scratch_data()
        self._write_state(scratch, state)
        scratch.ctrl[:] = self._clip_action(action)
        nx, nu = self.tangent_size, self.model.nu
        A = np.eye(nx)
        B = np.zeros((nx, nu))
        Ak = np.zeros((nx, nx))
        Bk = np.zeros((nx, nu))
        for _ in range(self.frame_skip):
            mujoco.mjd_transitionFD(self.model, scratch, eps, centered, Ak, Bk, None, None)
            A = Ak @ A
            B = Ak @ B + Bk
            mujoco.mj_step(self.model, scratch)
        if coords == "state":
            return A, B
        next_state = np.empty(self.state_size)
        mujoco.mj_getState(self.model, scratch, next_state, STATE_SIG)
        C0 = self.observation_jacobian(state)
        C1 = self.observation_jacobian(next_state)
        C0_pinv = np.linalg.pinv(C0)
        C1A = C1 @ A
        # Part of dx that the observation cannot see: it must not move obs'.
        residual = C1A @ (np.eye(nx) - C0_pinv @ C0)
        scale = max(1.0, float(np.abs(C1A).max()))
        if float(np.abs(residual).max()) > 1e-6 * scale:
            raise ValueError(
                f"{type(self).__name__}: the observation does not determine the state it "
                f"depends on (unobserved-state sensitivity {np.abs(residual).max():.3g}); "
                "obs-space linearization is undefined, use coords='state'"
            )
        return C1A @ C0_pinv, C1 @ B

    def _clip_action(self, action: np.ndarray) -> np.ndarray:
        return np.clip(action, self.action_space.low, self.action_space.high)
