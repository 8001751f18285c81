r"""Linear coupling of 1-dof joints: :math:`\sum_j r_j q_j = c`.

The error is

.. math:: e(q) = \sum_j r_j q_j - c \quad [\text{rad or m}],

one row, with the exact (constant) Jacobian :math:`r` on the joints' velocity
coordinates. Two fingers that move together are ``ratios=(1, -1)``,
``offset=0``; a joint that follows another at half its angle is
``ratios=(1, -0.5)``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from hqp import _checks
from hqp.configuration import Configuration
from hqp.exceptions import TaskDefinitionError
from hqp.tasks.task import EqualityTask

Array = npt.NDArray[np.float64]


class JointCouplingTask(EqualityTask):
    """Hold a linear relation between joints: ``r . qdot = -gain * (r . q - offset)``.

    Attributes:
        joints: Names of the coupled joints.
        ratios: Their coefficients ``r``, shape (m,).
        offset: The constant ``c`` [rad or m].
        gain: Decay rate of the error [1/s].
        q_indices: The joints' configuration indices, shape (m,).
        v_indices: Their velocity indices, shape (m,).
    """

    joints: tuple[str, ...]
    ratios: Array
    offset: float
    q_indices: npt.NDArray[np.int_]
    v_indices: npt.NDArray[np.int_]

    def __init__(
        self,
        model: pin.Model,
        joints: Sequence[str],
        ratios: npt.ArrayLike,
        offset: float = 0.0,
        gain: float = 1.0,
        name: str = "joint_coupling",
    ) -> None:
        """Create the task.

        Args:
            model: The pinocchio model.
            joints: Two or more distinct 1-dof joints (revolute or prismatic).
            ratios: One coefficient per joint, not all zero.
            offset: The value ``c`` of ``sum r_j q_j`` to hold [rad or m].
            gain: Decay rate of the error [1/s], > 0.
            name: Name of the rows.

        Raises:
            TaskDefinitionError: Fewer than two joints, a repeated, unknown
                or multi-dof joint, ratios of another length, non-finite or
                all zero, a non-finite offset or a non-positive gain.
        """
        super().__init__(name, gain)
        self._bind_model(model)
        ids = self._coupled_joints(model, joints)
        self.joints = tuple(model.names[j] for j in ids)
        self.q_indices = np.array([model.idx_qs[j] for j in ids])
        self.v_indices = np.array([model.idx_vs[j] for j in ids])
        self.ratios = _checks.finite_vector(
            ratios, len(ids), f"{self._label}: ratios", TaskDefinitionError
        )
        if not np.any(self.ratios):
            raise TaskDefinitionError(f"{self._label}: ratios are all zero")
        self.ratios.setflags(write=False)
        self.offset = float(
            _checks.finite_vector([offset], 1, f"{self._label}: offset", TaskDefinitionError)[0]
        )
        self._jacobian = np.zeros((1, model.nv))
        self._jacobian[0, self.v_indices] = self.ratios
        self._jacobian.setflags(write=False)

    def _coupled_joints(self, model: pin.Model, joints: Sequence[str]) -> list[int]:
        """Two or more distinct named 1-dof joints."""
        ids = _checks.joint_ids(model, joints, f"{self._label}: joints")
        if len(ids) < 2 or len(set(ids)) != len(ids):
            raise TaskDefinitionError(
                f"{self._label}: joints must name two or more distinct joints, got {joints!r}"
            )
        for joint, j in zip(joints, ids, strict=True):
            if model.nqs[j] != 1 or model.nvs[j] != 1:
                raise TaskDefinitionError(
                    f"{self._label}: joint {joint!r} ({model.joints[j].shortname()}) has "
                    f"nq={model.nqs[j]}, nv={model.nvs[j]}; only 1-dof joints are coupled"
                )
        return ids

    def compute_error(self, configuration: Configuration) -> Array:
        """``sum_j r_j q_j - offset``.

        Args:
            configuration: The updated robot configuration.

        Returns:
            The error, shape (1,) [rad or m].

        Raises:
            ConfigurationError: The configuration is of another model.
        """
        self._check_model(configuration)
        return np.array([self.ratios @ configuration.q[self.q_indices] - self.offset])

    def compute_jacobian(self, configuration: Configuration) -> Array:
        """The ratios on the joints' velocity columns.

        Args:
            configuration: The updated robot configuration.

        Returns:
            The Jacobian, shape (1, nv), read-only.

        Raises:
            ConfigurationError: The configuration is of another model.
        """
        self._check_model(configuration)
        return self._jacobian
