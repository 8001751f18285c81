r"""Joint acceleration limits over one step, with the braking distance to the position limits.

With :math:`v` the configuration's current velocity (``configuration.v``) and
:math:`a_{max}` the limits, two blocks of rows on the same joints:

.. math:: v_i - a_{max,i} \Delta t \le \dot q_i \le v_i + a_{max,i} \Delta t

(the finite-difference acceleration over the step is within
:math:`\pm a_{max}`), and, for the joints with finite position limits, the
braking condition of Flacco et al. (ICRA 2015) and Del Prete (RA-L 2018): a
joint can still stop before its limit at deceleration :math:`a_{max}`,

.. math:: -\sqrt{2 a_{max,i} (q_i - q_{min,i})} \le \dot q_i
   \le \sqrt{2 a_{max,i} (q_{max,i} - q_i)}

(zero past a limit). This is pink's ``AccelerationLimit``. Each block is
consistent on its own; both together may not be (a joint moving fast toward a
limit it can no longer brake for): the level is then infeasible, and
:func:`hqp.solve_ik` says so.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from hqp import _checks
from hqp.configuration import Configuration
from hqp.exceptions import TaskDefinitionError
from hqp.stack import Inequality
from hqp.tasks.joint_limits import JointBoundsTask

Array = npt.NDArray[np.float64]

_NO_LIMIT = 1e20  # [rad or m] position limits this large mean "no limit"


class AccelerationLimits(JointBoundsTask):
    """Acceleration limits over ``dt`` from the current velocity, plus braking rows.

    Attributes:
        joints: Names of the limited joints.
        dt: Integration step [s].
        acceleration_limit: ``a_max``, shape (m,) [rad/s^2 or m/s^2].
        q_indices: Their configuration indices, shape (m,).
        v_indices: Their velocity indices, shape (m,).
        braking_joints: Indices (into ``joints``) of the joints with finite
            position limits, which get a braking row, shape (b,).
    """

    dt: float
    acceleration_limit: Array
    braking_joints: npt.NDArray[np.int_]

    def __init__(
        self,
        model: pin.Model,
        dt: float,
        acceleration_limit: npt.ArrayLike,
        joints: Sequence[str] | None = None,
        name: str = "acceleration_limits",
    ) -> None:
        """Create the limits.

        Args:
            model: The pinocchio model; its position limits are read once here.
            dt: Integration step [s], > 0.
            acceleration_limit: ``a_max`` [rad/s^2 or m/s^2], a scalar or
                shape (m,) in the order of ``joints``, finite and > 0.
            joints: 1-dof joints to limit; every 1-dof joint if ``None``.
            name: Name of the rows.

        Raises:
            TaskDefinitionError: Non-positive ``dt``, an unknown or multi-dof
                joint, no joint, or limits of the wrong shape, not finite or
                not > 0.
        """
        super().__init__(name)
        self.dt = _checks.positive(dt, f"{self._label}: dt")
        self._select_joints(model, joints)
        self.acceleration_limit = _checks.scalar_or_vector(
            acceleration_limit, self.v_indices.size, f"{self._label}: acceleration_limit",
            "joint", finite=True,
        )
        if (self.acceleration_limit <= 0.0).any():
            raise TaskDefinitionError(
                f"{self._label}: acceleration_limit must be > 0, got {self.acceleration_limit}"
            )
        lower, upper = self._model_position_limits(model)
        self.braking_joints = np.flatnonzero((lower > -_NO_LIMIT) & (upper < _NO_LIMIT))
        self._lower_position = lower[self.braking_joints]
        self._upper_position = upper[self.braking_joints]
        self._two_a_braking = 2.0 * self.acceleration_limit[self.braking_joints]
        self._step = self.acceleration_limit * self.dt
        self._matrix = np.concatenate([self._selection, self._selection[self.braking_joints]])
        for array in (self.acceleration_limit, self.braking_joints, self._matrix):
            array.setflags(write=False)

    def describe_row(self, row: int) -> str:
        """The joint of row ``row`` and which block it is in.

        Args:
            row: Row index within the task's rows (window rows, then braking rows).

        Returns:
            ``"joint <name> (acceleration)"`` or ``"joint <name> (braking)"``.
        """
        m = self.v_indices.size
        if row < m:
            return f"joint {self.joints[row]} (acceleration)"
        return f"joint {self.joints[int(self.braking_joints[row - m])]} (braking)"

    def compute_value(self, configuration: Configuration) -> Array:
        """Positions of the limited joints, then again those with a braking row.

        Args:
            configuration: The updated robot configuration.

        Returns:
            Shape (m + b,) [rad or m].
        """
        q = super().compute_value(configuration)
        return np.concatenate([q, q[self.braking_joints]])

    def compute_jacobian(self, configuration: Configuration) -> Array:
        """The selection of both blocks.

        Args:
            configuration: The updated robot configuration.

        Returns:
            Shape (m + b, nv), read-only.
        """
        self._check_model(configuration)
        return self._matrix

    def compute_velocity_bounds(self, configuration: Configuration) -> tuple[Array, Array]:
        """Bounds of both blocks: the acceleration window, then the braking rows.

        Args:
            configuration: A configuration updated with a velocity
                (``configuration.update(q, v)`` or :func:`hqp.integrate`).

        Returns:
            ``(lower, upper)``, each shape (m + b,) [rad/s or m/s]; each row
            has lower <= upper.

        Raises:
            ConfigurationError: The configuration has no velocity, or is of
                another model.
        """
        self._check_model(configuration)
        velocity = configuration.require_velocity(self._label)[self.v_indices]
        q = configuration.q[self.q_indices][self.braking_joints]
        to_upper = np.sqrt(self._two_a_braking * np.maximum(self._upper_position - q, 0.0))
        to_lower = np.sqrt(self._two_a_braking * np.maximum(q - self._lower_position, 0.0))
        lower = np.concatenate([velocity - self._step, -to_lower])
        upper = np.concatenate([velocity + self._step, to_upper])
        return lower, upper

    def compute_bounds(self, configuration: Configuration) -> tuple[Array, Array]:
        """The tightest full-size ``lb <= qdot <= ub`` implied by both blocks.

        Args:
            configuration: A configuration updated with a velocity.

        Returns:
            ``(lb, ub)``, each shape (nv,); where the two blocks do not
            intersect, ``lb > ub`` on that coordinate (the limits are infeasible).
        """
        lower, upper = self.compute_velocity_bounds(configuration)
        m = self.v_indices.size
        lb = np.full(configuration.nv, -np.inf)
        ub = np.full(configuration.nv, np.inf)
        lb[self.v_indices], ub[self.v_indices] = lower[:m], upper[:m]
        braking = self.v_indices[self.braking_joints]
        lb[braking] = np.maximum(lb[braking], lower[m:])
        ub[braking] = np.minimum(ub[braking], upper[m:])
        return lb, ub

    def compute_rows(self, configuration: Configuration) -> Inequality:
        """Rows ``lower <= [S; S_b] qdot <= upper``.

        Args:
            configuration: A configuration updated with a velocity.

        Returns:
            The inequality rows, shape (m + b, nv).
        """
        lower, upper = self.compute_velocity_bounds(configuration)
        return Inequality(self._matrix, lower, upper, self.name)

    def write_rows(
        self, configuration: Configuration, C: Array, lower: Array, upper: Array
    ) -> None:
        """Write both blocks in place (the fast path).

        Args:
            configuration: A configuration updated with a velocity.
            C: Where the matrix goes, shape (m + b, nv).
            lower: Where the lower bounds go, shape (m + b,).
            upper: Where the upper bounds go, shape (m + b,).
        """
        lower[...], upper[...] = self.compute_velocity_bounds(configuration)
        C[...] = self._matrix
