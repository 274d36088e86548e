"""Observation features of the chapter-3 tasks, each with its analytic Jacobian.

An observation is a concatenation of features.  Each feature knows its value
on an ``MjData`` (after ``mj_kinematics`` or ``mj_forward``) and its Jacobian
with respect to MuJoCo's tangent state ``x = (dqpos [nv], qvel [nv])`` (none of
our chapter-3 models has actuator activations).  The Jacobians feed
``MujocoTask._observation_jacobian`` and hence ``linearize(coords="obs")`` of
the base class (``common/tasks/base.py``).

Thesis 3.3: "the input to the policy consisted of the state of the system,
defined in terms of joint angles and root link positions.  Angles were often
converted to sine and cosine encoding."  So: angles of hinges that wrap or
nearly wrap (unlimited, or limits near +-pi) are observed as (cos, sin),
hinges with small ranges as raw angles; where the source model has an
established observation we keep its convention (dm_control's manipulator
encodes every arm and finger hinge as (cos, sin); gym's HalfCheetah layout,
used for ``cheetah``, keeps raw angles, its root pitch included).

Quantities that are constant during an episode and not part of the tangent
state (the position of a mocap target) have zero Jacobian rows.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence

import mujoco
import numpy as np


@dataclasses.dataclass(frozen=True)
class Feature:
    """One named block of the observation vector."""

    name: str
    size: int
    value: Callable[[mujoco.MjModel, mujoco.MjData], np.ndarray]
    jacobian: Callable[[mujoco.MjModel, mujoco.MjData], np.ndarray]
    doc: str = ""
    constant: bool = False
    """Constant within an episode and outside the tangent state (a mocap target)."""


def _jid(model: mujoco.MjModel, name: str) -> int:
    jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
    if jid < 0:
        raise KeyError(f"joint {name!r} not in model {model.names[:40]!r}...")
    return jid


def _id(model: mujoco.MjModel, kind: mujoco.mjtObj, name: str) -> int:
    i = mujoco.mj_name2id(model, kind, name)
    if i < 0:
        raise KeyError(f"{kind.name} {name!r} not in model")
    return i


def _scalar_joints(model: mujoco.MjModel, joints: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """qpos and dof addresses of hinge/slide joints."""
    ids = [_jid(model, j) for j in joints]
    for j, i in zip(joints, ids, strict=True):
        if int(model.jnt_type[i]) not in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)):
            raise ValueError(f"joint {j!r} is not a hinge or slide joint")
    return model.jnt_qposadr[ids].copy(), model.jnt_dofadr[ids].copy()


def _joint_coordinates(model: mujoco.MjModel, joints: Sequence[str], name: str, velocity: bool) -> Feature:
    """Raw positions (``velocity=False``) or velocities of hinge/slide joints: rows of the tangent state."""
    qadr, dadr = _scalar_joints(model, joints)
    nv = model.nv
    adr, column = (dadr, nv + dadr) if velocity else (qadr, dadr)

    def value(m, d):
        return (d.qvel if velocity else d.qpos)[adr].copy()

    def jac(m, d):
        J = np.zeros((len(adr), 2 * nv))
        J[np.arange(len(adr)), column] = 1.0
        return J

    what = "velocities" if velocity else "positions"
    return Feature(name, len(adr), value, jac, f"{what} of {', '.join(joints)}")


def joint_pos(model: mujoco.MjModel, joints: Sequence[str], name: str = "qpos") -> Feature:
    """Raw positions of hinge (rad) / slide (m) joints."""
    return _joint_coordinates(model, joints, name, velocity=False)


def joint_cos_sin(model: mujoco.MjModel, joints: Sequence[str], name: str = "cos_sin") -> Feature:
    """(cos q_1..q_k, sin q_1..q_k) of hinge joints (thesis 3.3's sine/cosine encoding)."""
    qadr, dadr = _scalar_joints(model, joints)
    nv, k = model.nv, len(qadr)

    def value(m, d):
        q = d.qpos[qadr]
        return np.concatenate([np.cos(q), np.sin(q)])

    def jac(m, d):
        q = d.qpos[qadr]
        J = np.zeros((2 * k, 2 * nv))
        J[np.arange(k), dadr] = -np.sin(q)
        J[k + np.arange(k), dadr] = np.cos(q)
        return J

    return Feature(name, 2 * k, value, jac, f"cos and sin of {', '.join(joints)}")


def joint_vel(model: mujoco.MjModel, joints: Sequence[str], name: str = "qvel") -> Feature:
    """Velocities of hinge/slide joints (rad/s, m/s)."""
    return _joint_coordinates(model, joints, name, velocity=True)


def all_vel(model: mujoco.MjModel, name: str = "qvel") -> Feature:
    """The whole ``qvel`` (free-joint velocities are MuJoCo's: linear world, angular local)."""
    nv = model.nv

    def value(m, d):
        return d.qvel.copy()

    def jac(m, d):
        return np.hstack([np.zeros((nv, nv)), np.eye(nv)])

    return Feature(name, nv, value, jac, "all joint velocities (qvel)")


def _point_jac(model, data, kind: str, idx: int) -> np.ndarray:
    jacp = np.zeros((3, model.nv))
    if kind == "site":
        mujoco.mj_jacSite(model, data, jacp, None, idx)
    elif kind == "geom":
        mujoco.mj_jacGeom(model, data, jacp, None, idx)
    elif kind == "body":
        mujoco.mj_jacBody(model, data, jacp, None, idx)
    else:
        raise ValueError(kind)
    return jacp


def _point_pos(data, kind: str, idx: int) -> np.ndarray:
    return {"site": data.site_xpos, "geom": data.geom_xpos, "body": data.xpos}[kind][idx]


def point(
    model: mujoco.MjModel,
    kind: str,
    obj: str,
    axes: Sequence[int],
    minus: tuple[str, str] | None = None,
    name: str | None = None,
) -> Feature:
    """World position of a site/geom/body (selected axes), optionally minus another point.

    ``minus=(kind, name)`` subtracts a second point; a mocap body as the second
    point contributes nothing to the Jacobian (mocap poses are not in x).
    """
    mj_kind = {"site": mujoco.mjtObj.mjOBJ_SITE, "geom": mujoco.mjtObj.mjOBJ_GEOM,
               "body": mujoco.mjtObj.mjOBJ_BODY}
    i = _id(model, mj_kind[kind], obj)
    axes = np.asarray(axes)
    nv = model.nv
    if minus is not None:
        k2 = minus[0]
        i2 = _id(model, mj_kind[k2], minus[1])
        mocap2 = k2 == "body" and model.body_mocapid[i2] >= 0
    label = name or (f"{obj}" if minus is None else f"{obj}-{minus[1]}")

    def value(m, d):
        p = _point_pos(d, kind, i)
        if minus is not None:
            p = p - _point_pos(d, k2, i2)
        return p[axes].copy()

    def jac(m, d):
        J = _point_jac(m, d, kind, i)
        if minus is not None and not mocap2:
            J = J - _point_jac(m, d, k2, i2)
        return np.hstack([J[axes], np.zeros((len(axes), nv))])

    doc = f"world {'xyz'[axes[0]] if len(axes) == 1 else ''.join('xyz'[a] for a in axes)} of {kind} {obj}"
    if minus is not None:
        doc += f" minus {minus[0]} {minus[1]}"
    return Feature(label, len(axes), value, jac, doc)


def mocap_pos(model: mujoco.MjModel, body: str, axes: Sequence[int], name: str | None = None) -> Feature:
    """Position of a mocap body (a target): constant in an episode, zero Jacobian."""
    bid = _id(model, mujoco.mjtObj.mjOBJ_BODY, body)
    mid = int(model.body_mocapid[bid])
    if mid < 0:
        raise ValueError(f"body {body!r} is not a mocap body")
    axes = np.asarray(axes)
    nv = model.nv

    def value(m, d):
        return d.mocap_pos[mid][axes].copy()

    def jac(m, d):
        return np.zeros((len(axes), 2 * nv))

    return Feature(name or body, len(axes), value, jac, f"position of mocap body {body} (constant in an episode)",
                   constant=True)


def rotation_entries(
    model: mujoco.MjModel, bodies: Sequence[str], entries: Sequence[int], name: str = "orientations"
) -> Feature:
    """Selected entries of the world rotation matrices of bodies (dm_control walker style).

    ``entries`` index the row-major 3x3 ``xmat`` (0 = xx, 2 = xz).  Jacobian:
    ``dR/dq_k = [w_k]x R`` with ``w_k`` the k-th column of the body's rotational
    Jacobian ``jacr`` (world frame).
    """
    ids = [_id(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in bodies]
    entries = np.asarray(entries)
    nv = model.nv
    size = len(ids) * len(entries)

    def value(m, d):
        return np.concatenate([d.xmat[i][entries] for i in ids])

    def jac(m, d):
        J = np.zeros((size, 2 * nv))
        jacr = np.zeros((3, nv))
        for n, i in enumerate(ids):
            mujoco.mj_jacBody(m, d, None, jacr, i)
            R = d.xmat[i].reshape(3, 3)
            # (w x R) for every dof k at once: einsum over the skew product.
            wx = np.zeros((nv, 3, 3))
            wx[:, 0, 1], wx[:, 0, 2] = -jacr[2], jacr[1]
            wx[:, 1, 0], wx[:, 1, 2] = jacr[2], -jacr[0]
            wx[:, 2, 0], wx[:, 2, 1] = -jacr[1], jacr[0]
            dR = np.einsum("kij,jl->kil", wx, R).reshape(nv, 9)
            J[n * len(entries):(n + 1) * len(entries), :nv] = dR[:, entries].T
        return J

    return Feature(name, size, value, jac, f"xmat entries {entries.tolist()} of {', '.join(bodies)}")


def free_quat(model: mujoco.MjModel, joint: str, name: str = "quat") -> Feature:
    """Orientation quaternion of a free joint, (w, x, y, z), sign as stored in qpos.

    The tangent of a free joint's rotation is a rotation vector in the body
    frame (MuJoCo integrates ``q <- q * exp(w dt / 2)``), so
    ``dq / dtheta_i = q * (0, e_i) / 2``.
    """
    jid = _jid(model, joint)
    if int(model.jnt_type[jid]) != int(mujoco.mjtJoint.mjJNT_FREE):
        raise ValueError(f"joint {joint!r} is not a free joint")
    qadr, dadr = int(model.jnt_qposadr[jid]), int(model.jnt_dofadr[jid])
    nv = model.nv

    def value(m, d):
        return d.qpos[qadr + 3:qadr + 7].copy()

    def jac(m, d):
        q = d.qpos[qadr + 3:qadr + 7]
        J = np.zeros((4, 2 * nv))
        for i in range(3):
            e = np.zeros(4)
            e[1 + i] = 1.0
            out = np.zeros(4)
            mujoco.mju_mulQuat(out, q, e)
            J[:, dadr + 3 + i] = 0.5 * out
        return J

    return Feature(name, 4, value, jac, f"orientation quaternion of free joint {joint}")


def free_pos(model: mujoco.MjModel, joint: str, axes: Sequence[int], minus: np.ndarray | None = None,
             name: str = "root_pos") -> Feature:
    """Position of a free joint (world), selected axes, minus a fixed point if given."""
    jid = _jid(model, joint)
    qadr, dadr = int(model.jnt_qposadr[jid]), int(model.jnt_dofadr[jid])
    axes = np.asarray(axes)
    offset = np.zeros(len(axes)) if minus is None else np.asarray(minus, dtype=np.float64)
    nv = model.nv

    def value(m, d):
        return d.qpos[qadr + axes] - offset

    def jac(m, d):
        J = np.zeros((len(axes), 2 * nv))
        J[np.arange(len(axes)), dadr + axes] = 1.0
        return J

    doc = f"root {''.join('xyz'[a] for a in axes)}" + (" minus the fixed target" if minus is not None else "")
    return Feature(name, len(axes), value, jac, doc)


def head_frame_vector(model: mujoco.MjModel, head_body: str, from_geom: str, to_point: np.ndarray,
                      name: str = "to_target") -> Feature:
    """x, y of (fixed world point - geom position) in the head body's frame (dm_control swimmer)."""
    bid = _id(model, mujoco.mjtObj.mjOBJ_BODY, head_body)
    gid = _id(model, mujoco.mjtObj.mjOBJ_GEOM, from_geom)
    target = np.asarray(to_point, dtype=np.float64)
    nv = model.nv

    def value(m, d):
        R = d.xmat[bid].reshape(3, 3)
        return (R.T @ (target - d.geom_xpos[gid]))[:2]

    def jac(m, d):
        R = d.xmat[bid].reshape(3, 3)
        vec = target - d.geom_xpos[gid]
        jp = np.zeros((3, nv))
        mujoco.mj_jacGeom(m, d, jp, None, gid)
        jr = np.zeros((3, nv))
        mujoco.mj_jacBody(m, d, None, jr, bid)
        # d(R^T v) = -R^T (J_p dq) - R^T (w x v) = -R^T (J_p + [w]x v)
        cross = np.cross(jr.T, vec).T  # (3, nv): w_k x v
        dv = -R.T @ (jp + cross)
        return np.hstack([dv[:2], np.zeros((2, nv))])

    return Feature(name, 2, value, jac, f"{from_geom}-to-target vector in the {head_body} frame")


class Observation:
    """Concatenation of features: value and Jacobian of the whole observation."""

    def __init__(self, features: Sequence[Feature]):
        self.features = tuple(features)
        self.size = sum(f.size for f in self.features)

    def __call__(self, model, data) -> np.ndarray:
        return np.concatenate([f.value(model, data) for f in self.features])

    def jacobian(self, model, data) -> np.ndarray:
        return np.vstack([f.jacobian(model, data) for f in self.features])

    def constant_rows(self) -> np.ndarray:
        """Indices of the observation entries that belong to constant features."""
        rows, start = [], 0
        for f in self.features:
            if f.constant:
                rows.extend(range(start, start + f.size))
            start += f.size
        return np.asarray(rows, dtype=np.int64)

    def layout(self) -> list[tuple[str, int, str]]:
        """(name, size, description) of each block, in order (for the README)."""
        return [(f.name, f.size, f.doc) for f in self.features]
