"""One arm's place in the whole system's arrays, and what a per-arm law reads.

:class:`ArmChannel` says where arm ``i``'s coordinates, velocities and contact rows sit in
``q``, ``v``, ``lambda`` and ``J_Phi``, and slices them (:meth:`ArmChannel.read`, written
once for both controllers). :class:`ArmSignals` are one arm's measured or desired signals,
:class:`ArmReading` the errors a law reads from them, and :func:`check_arm_inputs` the value
checks of one arm's step.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from coop._checks import checked_vector, is_count, is_positive
from coop.exceptions import ControllerError
from coop.model.system import CooperativeSystem

Array = npt.NDArray[np.float64]
IndexArray = npt.NDArray[np.intp]
Index = slice | IndexArray


class ArmSignals(NamedTuple):
    """What one arm's controller reads, measured or desired.

    Attributes:
        q: Joint positions, shape (n,) [rad].
        v: Joint velocities, shape (n,) [rad/s].
        lam: The arm's contact multipliers, shape (r,) [N, N m].
        p_dot: Rate of the arm's contact functions due to every other coordinate (the
            object), shape (r,) [m/s, rad/s]: ``J_Phi[rows, others] @ qdot[others]``.
    """

    q: Array
    v: Array
    lam: Array
    p_dot: Array


@dataclass(slots=True, eq=False)
class ArmReading:
    """One control period's errors of one arm, as a law reads them.

    One reading per controller, refilled in place every period (by :meth:`ArmChannel.read`
    or :meth:`ArmController.step`); ``lam_error`` and ``p_dot_error`` are views of the one
    ``errors`` buffer.

    Attributes:
        errors: ``[lambda - lambda_d, Delta Pdot]``, shape (2 r,).
        lam_error: ``lambda - lambda_d``, shape (r,) [N, N m].
        p_dot_error: ``Delta Pdot = Pdot - Pdot_d``, shape (r,) [m/s, rad/s].
        q: Measured joint positions, shape (n,) [rad].
        v: Measured joint velocities, shape (n,) [rad/s].
        dq: ``q - q_d``, shape (n,) [rad].
        dv: ``v - v_d``, shape (n,) [rad/s].
        lam_d: Desired contact multipliers, shape (r,) [N, N m].
        jacobian: The arm's own block of ``J_Phi``, shape (r, n).
        a_d: Desired joint accelerations, shape (n,) [rad/s^2], or ``None`` (zero).
    """

    errors: Array
    lam_error: Array
    p_dot_error: Array
    q: Array
    v: Array
    dq: Array
    dv: Array
    lam_d: Array
    jacobian: Array
    a_d: Array | None = None

    @classmethod
    def empty(cls, n: int, r: int) -> ArmReading:
        """A reading of an arm of ``n`` joints and ``r`` rows, to be filled."""
        errors = np.zeros(2 * r)
        zeros = np.zeros(n)
        return cls(errors, errors[:r], errors[r:], zeros, zeros, zeros, zeros, errors[:r],
                   np.zeros((r, n)))


def _index(indices: IndexArray) -> Index:
    """A slice when the indices are contiguous (a view, no copy), else the indices."""
    if indices.size and np.array_equal(indices, np.arange(indices[0], indices[0] + indices.size)):
        return slice(int(indices[0]), int(indices[0]) + int(indices.size))
    return indices


@dataclass(frozen=True, eq=False)
class ArmChannel:
    """Where one arm's signals sit in the whole system's arrays (build it with :meth:`from_system`).

    Attributes:
        arm: Arm index.
        q_indices: The arm's coordinates in ``q``, shape (n,).
        v_indices: Its velocities in ``v`` (and torques in ``tau``), shape (n,).
        rows: Its contacts' rows in the stacked ``Phi``, ``J_Phi``, ``lambda``, shape (r,).
        other_v: Every other velocity index (the other arms, the object), shape (nv - n,).
        q_index: ``q_indices`` as a slice when contiguous (then the reads are views).
        v_index: ``v_indices`` likewise.
        row_index: ``rows`` likewise.
        nq: The system's ``nq``.
        nv: The system's ``nv``.
        n_contact_rows: The system's stacked contact rows.
    """

    arm: int
    q_indices: IndexArray
    v_indices: IndexArray
    rows: IndexArray
    other_v: IndexArray
    q_index: Index
    v_index: Index
    row_index: Index
    nq: int
    nv: int
    n_contact_rows: int

    @classmethod
    def from_system(cls, system: CooperativeSystem, arm: int) -> ArmChannel:
        """The channel of arm ``arm`` of ``system``.

        Raises:
            ControllerError: No such arm, or an arm whose ``nq`` differs from its ``nv``.
        """
        if not (is_count(arm, 0) and arm < len(system.arms)):
            raise ControllerError(
                f"ArmChannel: arm={arm!r} is not an arm index in [0, {len(system.arms)})"
            )
        info = system.arms[arm]
        if info.q_indices.size != info.v_indices.size:
            raise ControllerError(
                f"ArmChannel: {info.name} has nq={info.q_indices.size} != nv="
                f"{info.v_indices.size}; the controller needs Delta q = q - q_d"
            )
        blocks = [np.arange(c.rows.start, c.rows.stop) for c in system.contacts_of_arm(arm)]
        rows = np.concatenate(blocks).astype(np.intp) if blocks else np.zeros(0, np.intp)
        return cls(
            arm=int(arm),
            q_indices=info.q_indices,
            v_indices=info.v_indices,
            rows=rows,
            other_v=np.setdiff1d(np.arange(system.nv), info.v_indices).astype(np.intp),
            q_index=_index(info.q_indices),
            v_index=_index(info.v_indices),
            row_index=_index(rows),
            nq=system.nq,
            nv=system.nv,
            n_contact_rows=system.n_contact_rows,
        )

    @property
    def system_shapes(self) -> tuple[tuple[int, ...], ...]:
        """Shapes of ``(q, v, lam, q_d, v_d, lam_d, J_Phi)`` in the system."""
        nq, nv, rows = self.nq, self.nv, self.n_contact_rows
        return (nq,), (nv,), (rows,), (nq,), (nv,), (rows,), (rows, nv)

    def arm_jacobian(self, contact_jacobian: Array) -> Array:
        """The arm's own block ``J_Phi[rows, arm]``, shape (r, n)."""
        return np.asarray(contact_jacobian)[self.row_index][:, self.v_index]

    def signals(
        self, q: npt.ArrayLike, v: npt.ArrayLike, lam: npt.ArrayLike, contact_jacobian: Array
    ) -> ArmSignals:
        """The arm's :class:`ArmSignals` from whole-system arrays.

        ``p_dot = J_Phi[rows, others] @ v[others]``, computed as
        ``J_Phi[rows] @ v - J_Phi[rows, arm] @ v[arm]`` (views only).

        Args:
            q: Configuration, shape (nq,).
            v: Velocity, shape (nv,).
            lam: Stacked contact multipliers, shape (n_contact_rows,).
            contact_jacobian: Stacked ``J_Phi``, shape (n_contact_rows, nv).

        Returns:
            The arm's positions, velocities, multipliers and ``p_dot``.
        """
        v_array = np.asarray(v, dtype=float)
        rows = np.asarray(contact_jacobian)[self.row_index]
        v_arm = v_array[self.v_index]
        return ArmSignals(
            q=np.asarray(q, dtype=float)[self.q_index],
            v=v_arm,
            lam=np.asarray(lam, dtype=float)[self.row_index],
            p_dot=rows @ v_array - rows[:, self.v_index] @ v_arm,
        )

    def read(
        self,
        q: Array,
        v: Array,
        lam: Array,
        q_d: Array,
        v_d: Array,
        lam_d: Array,
        contact_jacobian: Array,
        into: ArmReading,
    ) -> ArmReading:
        """Fill ``into`` with the arm's errors from whole-system arrays of :attr:`system_shapes`.

        ``Delta Pdot = J_Phi[rows, others] (v - v_d)[others]``, computed as
        ``J_Phi[rows] (v - v_d) - J_Phi[rows, arm] (v - v_d)[arm]`` (views only).

        Args:
            q: Measured configuration, shape (nq,).
            v: Measured velocity, shape (nv,).
            lam: Measured stacked contact multipliers, shape (n_contact_rows,).
            q_d: Desired configuration, shape (nq,).
            v_d: Desired velocity, shape (nv,).
            lam_d: Desired stacked multipliers, shape (n_contact_rows,).
            contact_jacobian: Stacked ``J_Phi`` at ``q``, shape (n_contact_rows, nv).
            into: The reading to fill.

        Returns:
            ``into``.
        """
        q_index, v_index, row_index = self.q_index, self.v_index, self.row_index
        rows = contact_jacobian[row_index]
        jacobian = rows[:, v_index]
        lam_d_arm = lam_d[row_index]
        velocity_error = v - v_d
        velocity_error_arm = velocity_error[v_index]
        q_arm = q[q_index]
        np.subtract(lam[row_index], lam_d_arm, out=into.lam_error)
        np.subtract(rows.dot(velocity_error), jacobian.dot(velocity_error_arm),
                    out=into.p_dot_error)
        into.q, into.v, into.dq = q_arm, v[v_index], q_arm - q_d[q_index]
        into.dv, into.lam_d, into.jacobian = velocity_error_arm, lam_d_arm, jacobian
        return into

    def check_system_shapes(self, label: str, arrays: tuple[Array, ...]) -> None:
        """Raise an error that names the first misshaped whole-system array, if any.

        Args:
            label: Who checks, for the message.
            arrays: ``(q, v, lam, q_d, v_d, lam_d, J_Phi)``, against :attr:`system_shapes`.

        Raises:
            ControllerError: A misshaped array.
        """
        names = ("q", "v", "lam", "q_d", "v_d", "lam_d", "contact_jacobian")
        for name, array, shape in zip(names, arrays, self.system_shapes, strict=True):
            if array.shape != shape:
                raise ControllerError(f"{label}: {name} must have shape {shape}, got {array.shape}")


def check_arm_inputs(
    label: str,
    n: int,
    r: int,
    measured: ArmSignals,
    desired: ArmSignals,
    jacobian: npt.ArrayLike,
    dt: float,
) -> None:
    """Raise an error that names the first bad input of one arm's control step, if any.

    Args:
        label: Who checks, for the message (e.g. ``"ForceMotionController 'arm0'"``).
        n: The arm's joints.
        r: Its contact rows.
        measured: Measured signals, shapes (n,), (n,), (r,), (r,).
        desired: Desired signals, the same shapes.
        jacobian: The arm's block of ``J_Phi``, shape (r, n).
        dt: Control period [s].

    Raises:
        ControllerError: A misshaped or non-finite signal or Jacobian, or ``dt`` not > 0.
    """
    for which, signals in (("measured", measured), ("desired", desired)):
        for name, value, size in zip(ArmSignals._fields, signals, (n, n, r, r), strict=True):
            checked_vector(value, size, f"{label}: {which}.{name}")
    J = np.asarray(jacobian, dtype=float)
    if J.shape != (r, n) or not np.isfinite(J).all():
        raise ControllerError(
            f"{label}: jacobian must be finite of shape ({r}, {n}), got {J.shape}"
        )
    if not is_positive(dt):
        raise ControllerError(f"{label}: dt must be finite and > 0 [s], got {dt!r}")
