r"""Joint position and velocity limits as inequalities on ``qdot``.

For each limited joint :math:`i` (a 1-dof actuated joint: revolute or
prismatic, never the object's free-flyer),

.. math:: \max\!\left(\frac{k}{\Delta t}(q_{min,i} - q_i),\, -\dot q_{max,i}\right)
   \le \dot q_i \le
   \min\!\left(\frac{k}{\Delta t}(q_{max,i} - q_i),\, \dot q_{max,i}\right),

so that one integration step of length :math:`\Delta t` covers at most the
fraction :math:`k \in (0, 1]` of the distance to the limit and the joint never
crosses it. A joint already outside its range is driven back, at most at its
velocity limit.

:class:`JointLimits` is the intersection of :class:`hqp.ConfigurationLimits`
and :class:`hqp.VelocityLimits` in one block of rows, clipped so that it is
always feasible. :class:`JointBoundsTask` is the base of every such limit:
rows :math:`l(q) \le S \dot q \le u(q)` on the velocities of chosen 1-dof
joints, whose Jacobian is the selection :math:`S` (the derivative of the
joints' positions).
"""

from __future__ import annotations

import abc
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from hqp import _checks
from hqp.configuration import Configuration
from hqp.exceptions import TaskDefinitionError
from hqp.stack import Inequality
from hqp.tasks.task import InequalityTask, selection_matrix

Array = npt.NDArray[np.float64]


class JointBoundsTask(InequalityTask):
    """Bounds on the velocities of chosen 1-dof joints: ``lower(q) <= S qdot <= upper(q)``.

    A subclass supplies :meth:`compute_velocity_bounds`; the value it bounds
    the rate of is the joints' positions.

    Attributes:
        joints: Names of the limited joints.
        q_indices: Their configuration indices, shape (m,).
        v_indices: Their velocity indices (columns of ``x = qdot``), shape (m,).
    """

    joints: tuple[str, ...]
    q_indices: npt.NDArray[np.int_]
    v_indices: npt.NDArray[np.int_]

    def _select_joints(self, model: pin.Model, joints: Sequence[str] | None) -> None:
        """Bind the model and set the joints, their indices and the selection."""
        self._bind_model(model)
        ids = self._limited_joints(model, joints)
        self.joints = tuple(model.names[j] for j in ids)
        self.q_indices = np.array([model.idx_qs[j] for j in ids])
        self.v_indices = np.array([model.idx_vs[j] for j in ids])
        self._selection = selection_matrix(self.v_indices, model.nv)

    def _limited_joints(self, model: pin.Model, joints: Sequence[str] | None) -> list[int]:
        """The named joints, each 1-dof, or every 1-dof joint of the model."""
        if joints is None:
            ids = [j for j in range(1, model.njoints) if model.nqs[j] == 1 and model.nvs[j] == 1]
        else:
            ids = _checks.joint_ids(model, joints, f"{self._label}: joints")
            for joint, j in zip(joints, ids, strict=True):
                if model.nqs[j] != 1 or model.nvs[j] != 1:
                    raise TaskDefinitionError(
                        f"{self._label}: joint {joint!r} ({model.joints[j].shortname()}) has "
                        f"nq={model.nqs[j]}, nv={model.nvs[j]}; only 1-dof joints are limited"
                    )
        if not ids:
            raise TaskDefinitionError(f"{self._label}: the model has no 1-dof joint to limit")
        return ids

    def _model_position_limits(self, model: pin.Model) -> tuple[Array, Array]:
        """The model's position limits of the limited joints, lower <= upper."""
        lower = np.array(model.lowerPositionLimit[self.q_indices], dtype=float)
        upper = np.array(model.upperPositionLimit[self.q_indices], dtype=float)
        bad = np.flatnonzero(lower > upper)
        if bad.size:
            i = int(bad[0])
            raise TaskDefinitionError(
                f"{self._label}: joint {self.joints[i]!r} has lower position limit "
                f"{lower[i]} > upper {upper[i]}"
            )
        return lower, upper

    def _model_velocity_limits(
        self, model: pin.Model, velocity_limit: npt.ArrayLike | None
    ) -> Array:
        """The given velocity limits, or the model's, each > 0."""
        if velocity_limit is None:
            limit = np.array(model.velocityLimit[self.v_indices], dtype=float)
        else:
            limit = _checks.scalar_or_vector(
                velocity_limit, self.v_indices.size, f"{self._label}: velocity_limit",
                "joint", finite=False,
            )
        if np.isnan(limit).any() or (limit <= 0.0).any():
            hint = (
                " (from model.velocityLimit, 0 where the URDF gives none: pass "
                "velocity_limit, np.inf for no limit)" if velocity_limit is None else ""
            )
            raise TaskDefinitionError(
                f"{self._label}: velocity_limit must be > 0, got {limit}{hint}"
            )
        return limit

    def compute_value(self, configuration: Configuration) -> Array:
        """Positions of the limited joints.

        Args:
            configuration: The updated robot configuration.

        Returns:
            ``q[q_indices]``, shape (m,) [rad or m].
        """
        self._check_model(configuration)
        return configuration.q[self.q_indices]

    def compute_jacobian(self, configuration: Configuration) -> Array:
        """Selection of the limited joints' velocities.

        Args:
            configuration: The updated robot configuration.

        Returns:
            The selection matrix, shape (m, nv), read-only.
        """
        self._check_model(configuration)
        return self._selection

    def describe_row(self, row: int) -> str:
        """The joint of row ``row``.

        Args:
            row: Row index within the task's rows.

        Returns:
            ``"joint <name>"``.
        """
        return f"joint {self.joints[row]}"

    @abc.abstractmethod
    def compute_velocity_bounds(self, configuration: Configuration) -> tuple[Array, Array]:
        """Bounds on the limited joints' velocities at the configuration.

        Args:
            configuration: The updated robot configuration.

        Returns:
            ``(lower, upper)``, each shape (m,) [rad/s or m/s], lower <= upper.
        """

    def compute_bounds(self, configuration: Configuration) -> tuple[Array, Array]:
        """The same bounds as full-size ``lb <= qdot <= ub``, for :class:`hqp.Stack`.

        Args:
            configuration: The updated robot configuration.

        Returns:
            ``(lb, ub)``, each shape (nv,), ``-inf``/``+inf`` on the coordinates
            that are not limited.
        """
        lower, upper = self.compute_velocity_bounds(configuration)
        lb = np.full(configuration.nv, -np.inf)
        ub = np.full(configuration.nv, np.inf)
        lb[self.v_indices], ub[self.v_indices] = lower, upper
        return lb, ub

    def compute_rows(self, configuration: Configuration) -> Inequality:
        """Rows ``lower <= S qdot <= upper`` with ``S`` the selection.

        Args:
            configuration: The updated robot configuration.

        Returns:
            The inequality rows, shape (m, nv).
        """
        lower, upper = self.compute_velocity_bounds(configuration)
        return Inequality(self._selection, lower, upper, self.name)

    def write_rows(
        self, configuration: Configuration, C: Array, lower: Array, upper: Array
    ) -> None:
        """Write the selection and the bounds in place (the fast path).

        Args:
            configuration: The updated robot configuration.
            C: Where the selection goes, shape (m, nv).
            lower: Where the lower bounds go, shape (m,).
            upper: Where the upper bounds go, shape (m,).
        """
        lower[...], upper[...] = self.compute_velocity_bounds(configuration)
        C[...] = self._selection


class JointLimits(JointBoundsTask):
    """Position limits (with gain ``k`` over ``dt``) intersected with velocity limits.

    Attributes:
        joints: Names of the limited joints.
        dt: Integration step the position limits look ahead [s].
        gain: Fraction ``k`` of the distance to a limit one step may cover.
        q_indices: Their configuration indices, shape (m,).
        v_indices: Their velocity indices (columns of ``x = qdot``), shape (m,).
        lower_position: Lower position limits, shape (m,) [rad or m].
        upper_position: Upper position limits, shape (m,) [rad or m].
        velocity_limit: Velocity limits, shape (m,) [rad/s or m/s], ``inf``
            where absent.
    """

    joints: tuple[str, ...]
    dt: float
    gain: float
    q_indices: npt.NDArray[np.int_]
    v_indices: npt.NDArray[np.int_]
    lower_position: Array
    upper_position: Array
    velocity_limit: Array

    def __init__(
        self,
        model: pin.Model,
        dt: float,
        gain: float = 0.5,
        velocity_limit: npt.ArrayLike | None = None,
        joints: Sequence[str] | None = None,
        name: str = "joint_limits",
    ) -> None:
        """Create the limits.

        Args:
            model: The pinocchio model; its ``lowerPositionLimit``,
                ``upperPositionLimit`` and ``velocityLimit`` are read once here.
            dt: Integration step [s], > 0.
            gain: Fraction of the distance to a position limit covered in one
                step, in (0, 1].
            velocity_limit: Velocity limits [rad/s or m/s], a scalar or shape
                (m,) in the order of ``joints``, > 0 (``inf`` for none); the
                model's ``velocityLimit`` if ``None``.
            joints: Names of the joints to limit, each with one configuration
                and one velocity coordinate; all such joints of the model if
                ``None`` (free-flyers and other multi-dof joints are never
                included).
            name: Name of the rows.

        Raises:
            TaskDefinitionError: Non-positive ``dt``, ``gain`` outside (0, 1],
                an unknown or multi-dof joint, no joint to limit, a lower limit
                above an upper one, or velocity limits of the wrong shape or
                not > 0.
        """
        super().__init__(name)
        self.dt = _checks.positive(dt, f"{self._label}: dt")
        self.gain = checked_limit_gain(gain, self._label)
        self._select_joints(model, joints)
        self.lower_position, self.upper_position = self._model_position_limits(model)
        self.velocity_limit = self._model_velocity_limits(model, velocity_limit)
        self._negative_velocity_limit = -self.velocity_limit
        for array in (self.lower_position, self.upper_position, self.velocity_limit):
            array.setflags(write=False)
        # The joints' positions as a slice where their indices are a run (a view, not a copy).
        first = int(self.q_indices[0])
        run = np.array_equal(self.q_indices, np.arange(first, first + self.q_indices.size))
        self._q_part = slice(first, first + self.q_indices.size) if run else self.q_indices

    def compute_velocity_bounds(self, configuration: Configuration) -> tuple[Array, Array]:
        """Bounds on the limited joints' velocities at the configuration.

        Args:
            configuration: The updated robot configuration.

        Returns:
            ``(lower, upper)``, each shape (m,) [rad/s or m/s], lower <= upper.
        """
        lower, upper = np.empty(self.q_indices.size), np.empty(self.q_indices.size)
        self._write_velocity_bounds(configuration, lower, upper)
        return lower, upper

    def write_rows(
        self, configuration: Configuration, C: Array, lower: Array, upper: Array
    ) -> None:
        """Write the selection and the bounds in place, the bounds computed into them.

        Args:
            configuration: The updated robot configuration.
            C: Where the selection goes, shape (m, nv).
            lower: Where the lower bounds go, shape (m,).
            upper: Where the upper bounds go, shape (m,).
        """
        self._write_velocity_bounds(configuration, lower, upper)
        C[...] = self._selection

    def _write_velocity_bounds(
        self, configuration: Configuration, lower: Array, upper: Array
    ) -> None:
        """:meth:`compute_velocity_bounds` written into ``lower`` and ``upper``, shape (m,)."""
        if configuration.model is not self._accepted_model:  # _check_model, inlined
            self._accept_model(configuration.model)
        q = configuration.q[self._q_part]
        rate = self.gain / self.dt
        limit, negative = self.velocity_limit, self._negative_velocity_limit
        # Clipping both sides to [-limit, limit] keeps lower <= upper when q is outside
        # its range: the joint then returns at most at its velocity limit.
        # (np.minimum/np.maximum: np.clip's wrapper costs more than the work here)
        for bound, position in ((lower, self.lower_position), (upper, self.upper_position)):
            np.subtract(position, q, out=bound)
            np.multiply(bound, rate, out=bound)
            np.maximum(bound, negative, out=bound)
            np.minimum(bound, limit, out=bound)

    def find_violations(self, configuration: Configuration, tolerance: float = 0.0) -> list[str]:
        """The limited joints outside their position range, described for a message.

        Args:
            configuration: The updated robot configuration.
            tolerance: Allowed excess [rad or m], >= 0.

        Returns:
            One ``"<joint> = <q> outside [<lower>, <upper>]"`` per joint out of range.
        """
        return position_violations(
            self, configuration, self.lower_position, self.upper_position, tolerance
        )


def checked_limit_gain(gain: float, label: str) -> float:
    """``gain`` in (0, 1]: a step covers at most the distance to the limit."""
    checked = _checks.positive(gain, f"{label}: gain")
    if checked > 1.0:
        raise TaskDefinitionError(
            f"{label}: gain must be in (0, 1] (a step covers at most the distance "
            f"to the limit), got {gain!r}"
        )
    return checked


def position_violations(
    task: JointBoundsTask,
    configuration: Configuration,
    lower: Array,
    upper: Array,
    tolerance: float,
) -> list[str]:
    """The task's joints whose position is outside ``[lower - tol, upper + tol]``, described.

    Args:
        task: The limit task (its joints and indices).
        configuration: The updated robot configuration.
        lower: Lower position limits of the task's joints, shape (m,).
        upper: Upper position limits, shape (m,).
        tolerance: Allowed excess [rad or m].

    Returns:
        One ``"<joint> = <q> outside [<lower>, <upper>]"`` per joint out of range.
    """
    q = task.compute_value(configuration)
    outside = np.flatnonzero((q < lower - tolerance) | (q > upper + tolerance))
    return [
        f"{task.joints[i]} = {q[i]:.6g} outside [{lower[i]:.6g}, {upper[i]:.6g}]"
        for i in outside.tolist()
    ]
