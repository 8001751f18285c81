r"""Exact maps between pinocchio's state and MuJoCo's, for a :class:`coop.MujocoModel`.

The arm joints are the same numbers in both. A free joint differs (mujoco.md):

* ``q``: pinocchio ``[p, qx, qy, qz, qw]``, MuJoCo ``qpos = [p, qw, qx, qy, qz]``;
* ``v``: pinocchio ``[v_local, w_local]``, MuJoCo ``qvel = [v_world, w_local]``, so
  :math:`v_{pin} = S\,v_{mj}` with :math:`S = \mathrm{blkdiag}(R^T, I_3)` on the free joint
  and the identity elsewhere (:math:`R` the body's rotation);
* accelerations: :math:`\dot v_{local} = R^T \dot v_{world} - \omega \times v_{local}`;
* generalised forces (power is invariant): :math:`f_{mj} = S^T \tau_{pin}`, and the mass
  matrices :math:`M_{mj} = S^T M_{pin} S`.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from coop.dynamics.mujoco.model import MujocoModel
from coop.exceptions import DynamicsError

Array = npt.NDArray[np.float64]


def _rotation(q: Array, start: int) -> Array:
    """The rotation of a free flyer from pinocchio's ``[qx, qy, qz, qw]`` at ``q[start+3:]``."""
    x, y, z, w = q[start + 3 : start + 7]
    return pin.Quaternion(w, x, y, z).normalized().matrix()


def _checked(values: npt.ArrayLike, size: int, what: str, owner: str) -> Array:
    array = np.asarray(values, dtype=float)
    if array.shape != (size,) or not np.isfinite(array).all():
        raise DynamicsError(f"{owner}: {what} must be finite of shape ({size},), got {array.shape}")
    return array


def to_mujoco(
    mj: MujocoModel, q: npt.ArrayLike, v: npt.ArrayLike | None = None
) -> tuple[Array, Array | None]:
    """``(qpos, qvel)`` of pinocchio's ``(q, v)``.

    Args:
        mj: The MuJoCo model.
        q: Pinocchio configuration, shape (nq,).
        v: Pinocchio velocity, shape (nv,), or ``None``.

    Returns:
        ``qpos`` (nq,) and ``qvel`` (nv,) (``None`` without ``v``).

    Raises:
        DynamicsError: Bad shapes or non-finite values.
    """
    nq, nv = mj.system.model.nq, mj.system.model.nv
    q = _checked(q, nq, "q", "to_mujoco")
    qpos = np.empty(nq)
    qpos[mj.qpos_index] = q
    if v is None:
        return qpos, None
    v = _checked(v, nv, "v", "to_mujoco")
    qvel = np.empty(nv)
    qvel[mj.dof_index] = v
    for q_start, v_start in mj.free_joints:
        adr = mj.dof_index[v_start]
        qvel[adr : adr + 3] = _rotation(q, q_start) @ v[v_start : v_start + 3]
    return qpos, qvel


def from_mujoco(
    mj: MujocoModel, qpos: npt.ArrayLike, qvel: npt.ArrayLike | None = None
) -> tuple[Array, Array | None]:
    """``(q, v)`` in pinocchio's convention of MuJoCo's ``(qpos, qvel)``.

    The free joints' quaternions are returned as MuJoCo holds them (MuJoCo keeps them unit).

    Args:
        mj: The MuJoCo model.
        qpos: MuJoCo positions, shape (nq,).
        qvel: MuJoCo velocities, shape (nv,), or ``None``.

    Returns:
        ``q`` (nq,) and ``v`` (nv,) (``None`` without ``qvel``).
    """
    qpos = np.asarray(qpos, dtype=float)
    q = qpos[mj.qpos_index]
    if qvel is None:
        return q, None
    qvel = np.asarray(qvel, dtype=float)
    v = qvel[mj.dof_index]
    for q_start, v_start in mj.free_joints:
        v[v_start : v_start + 3] = _rotation(q, q_start).T @ v[v_start : v_start + 3]
    return q, v


def velocity_map(mj: MujocoModel, q: npt.ArrayLike) -> Array:
    """``S`` with ``v_pin = S qvel`` (MuJoCo's velocity order mapped to pinocchio's).

    Args:
        mj: The MuJoCo model.
        q: Pinocchio configuration, shape (nq,).

    Returns:
        ``S``, shape (nv, nv).
    """
    q = np.asarray(q, dtype=float)
    nv = mj.system.model.nv
    out = np.zeros((nv, nv))
    out[np.arange(nv), mj.dof_index] = 1.0
    for q_start, v_start in mj.free_joints:
        adr = mj.dof_index[v_start]
        out[v_start : v_start + 3, adr : adr + 3] = _rotation(q, q_start).T
    return out


def force_to_mujoco(mj: MujocoModel, q: npt.ArrayLike, tau: npt.ArrayLike) -> Array:
    """MuJoCo's generalised force ``S^T tau`` of pinocchio's ``tau``, shape (nv,)."""
    q, tau = np.asarray(q, dtype=float), np.asarray(tau, dtype=float)
    out = np.empty_like(tau)
    out[mj.dof_index] = tau
    for q_start, v_start in mj.free_joints:
        adr = mj.dof_index[v_start]
        out[adr : adr + 3] = _rotation(q, q_start) @ tau[v_start : v_start + 3]
    return out


def force_from_mujoco(mj: MujocoModel, q: npt.ArrayLike, force: npt.ArrayLike) -> Array:
    """Pinocchio's generalised force ``S^-T f`` of MuJoCo's ``f``, shape (nv,)."""
    q, force = np.asarray(q, dtype=float), np.asarray(force, dtype=float)
    out = force[mj.dof_index]
    for q_start, v_start in mj.free_joints:
        out[v_start : v_start + 3] = _rotation(q, q_start).T @ out[v_start : v_start + 3]
    return out


def acceleration_from_mujoco(
    mj: MujocoModel, q: npt.ArrayLike, v: npt.ArrayLike, qacc: npt.ArrayLike
) -> Array:
    r"""Pinocchio's :math:`\dot v` of MuJoCo's ``qacc`` at pinocchio's ``(q, v)``, shape (nv,).

    On a free joint :math:`\dot v_{local} = R^T \dot v_{world} - \omega \times v_{local}`.
    """
    q, v = np.asarray(q, dtype=float), np.asarray(v, dtype=float)
    out = np.asarray(qacc, dtype=float)[mj.dof_index]
    for q_start, v_start in mj.free_joints:
        x, y, z = v[v_start : v_start + 3].tolist()
        a, b, c = v[v_start + 3 : v_start + 6].tolist()
        omega_cross_v = np.array([b * z - c * y, c * x - a * z, a * y - b * x])
        out[v_start : v_start + 3] = (
            _rotation(q, q_start).T @ out[v_start : v_start + 3] - omega_cross_v
        )
    return out
