r"""Joint-space reference for the residual redundancy.

The error is the tangent vector from the target to the configuration,
:math:`e(q) = q \ominus q_{target}` (``pin.difference(model, q_target, q)``),
restricted to the velocity coordinates of the chosen joints, and
:math:`J = \partial e / \partial q` (``pin.dDifference``; the identity rows for
1-dof joints).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from hqp import _checks
from hqp.configuration import Configuration
from hqp.exceptions import TaskDefinitionError
from hqp.tasks.task import EqualityTask, selection_matrix

Array = npt.NDArray[np.float64]


class PostureTask(EqualityTask):
    """Drive chosen joints to a reference: ``J qdot = -gain * (q - q_target)``.

    Attributes:
        joints: Names of the joints in the task.
        gain: Decay rate of the error [1/s].
        v_indices: Velocity coordinates of the task's rows, shape (m,).
        target: Reference configuration, shape (nq,), read-only, or ``None``
            until set.
    """

    joints: tuple[str, ...]
    v_indices: npt.NDArray[np.int_]
    target: Array | None

    def __init__(
        self,
        model: pin.Model,
        target: npt.ArrayLike | None = None,
        gain: float = 1.0,
        joints: Sequence[str] | None = None,
        name: str = "posture",
    ) -> None:
        """Create the task.

        Args:
            model: The pinocchio model.
            target: Reference configuration, shape (nq,); set it later with
                :meth:`set_target` or :meth:`set_target_from_configuration` if
                ``None``.
            gain: Decay rate of the error [1/s], > 0.
            joints: Joints whose coordinates enter the task; every joint but the
                free-flyers (the carried object) if ``None``.
            name: Name of the rows.

        Raises:
            TaskDefinitionError: Unknown joint, no joint, non-positive gain or a
                bad target.
        """
        super().__init__(name, gain)
        self._bind_model(model)
        ids = self._joint_ids(model, joints)
        self.joints = tuple(model.names[j] for j in ids)
        self.v_indices = np.concatenate(
            [np.arange(model.idx_vs[j], model.idx_vs[j] + model.nvs[j]) for j in ids]
        )
        # On 1-dof joints q - q_target is linear: a constant selection is the exact Jacobian.
        self._linear = all(model.nqs[j] == model.nvs[j] == 1 for j in ids)
        self._q_indices = np.array([model.idx_qs[j] for j in ids]) if self._linear else None
        self._selection = selection_matrix(self.v_indices, model.nv)
        self.target = None
        if target is not None:
            self.set_target(target)

    def _joint_ids(self, model: pin.Model, joints: Sequence[str] | None) -> list[int]:
        """The named joints, or every joint but the free-flyers."""
        if joints is None:
            ids = [
                j for j in range(1, model.njoints)
                if model.joints[j].shortname() != "JointModelFreeFlyer"
            ]
        else:
            ids = _checks.joint_ids(model, joints, f"{self._label}: joints")
        if not ids:
            raise TaskDefinitionError(f"{self._label}: no joint in the task")
        return ids

    def set_target(self, target: npt.ArrayLike) -> None:
        """Set the reference configuration.

        Args:
            target: Configuration, shape (nq,), with unit quaternions.

        Raises:
            TaskDefinitionError: Wrong shape, non-finite entries or a non-unit
                quaternion.
        """
        q = _checks.configuration_vector(
            self._model, target, f"{self._label}: target", TaskDefinitionError
        )
        q.setflags(write=False)
        self.target = q

    def set_target_from_configuration(self, configuration: Configuration) -> None:
        """Set the reference to the current configuration.

        Args:
            configuration: The robot configuration.
        """
        self._check_model(configuration)
        self.set_target(configuration.q)

    def _require_target(self) -> Array:
        if self.target is None:
            raise TaskDefinitionError(f"{self._label}: no target; call set_target(...) first")
        return self.target

    def compute_error(self, configuration: Configuration) -> Array:
        """``q - q_target`` on the manifold, on the task's coordinates.

        Args:
            configuration: The updated robot configuration.

        Returns:
            The error, shape (m,) [rad or m].

        Raises:
            TaskDefinitionError: No target was set.
            ConfigurationError: The configuration is of another model.
        """
        self._check_model(configuration)
        target = self._require_target()
        if self._linear:
            return configuration.q[self._q_indices] - target[self._q_indices]
        return pin.difference(configuration.model, target, configuration.q)[self.v_indices]

    def compute_jacobian(self, configuration: Configuration) -> Array:
        """Derivative of the error.

        Args:
            configuration: The updated robot configuration.

        Returns:
            The Jacobian, shape (m, nv).

        Raises:
            TaskDefinitionError: No target was set.
            ConfigurationError: The configuration is of another model.
        """
        self._check_model(configuration)
        target = self._require_target()
        if self._linear:
            return self._selection
        jacobian = pin.dDifference(
            configuration.model, target, configuration.q, pin.ArgumentPosition.ARG1
        )
        return jacobian[self.v_indices]
