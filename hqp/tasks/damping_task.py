r"""Velocity damping: bring chosen joints to rest unless something else drives them.

The rows are :math:`S \dot q = 0`, with :math:`S` the selection of the joints'
velocity coordinates: :math:`S` is the exact Jacobian of their coordinates
:math:`q \ominus q_0` for any fixed :math:`q_0`, and the error is zero
(the task asks the coordinates not to move).

In its own level below the others it picks, among the velocities the higher
levels leave optimal, the one slowest on these joints (the solvers' final
tie-break ``min ||qdot||`` does the same on every coordinate). Inside a level
with other tasks its rows count as much as theirs in the level's
least-squares sum, in [rad/s] or [m/s].
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from hqp.configuration import Configuration
from hqp.tasks.task import EqualityTask, joint_velocity_indices, selection_matrix

Array = npt.NDArray[np.float64]


class DampingTask(EqualityTask):
    """Keep chosen joints at rest: ``S qdot = 0``.

    Attributes:
        joints: Names of the damped joints.
        v_indices: Their velocity coordinates, shape (m,).
    """

    joints: tuple[str, ...]
    v_indices: npt.NDArray[np.int_]

    def __init__(
        self, model: pin.Model, joints: Sequence[str] | None = None, name: str = "damping"
    ) -> None:
        """Create the task.

        Args:
            model: The pinocchio model.
            joints: Joints to damp; every joint but the free-flyers if ``None``.
            name: Name of the rows.

        Raises:
            TaskDefinitionError: An unknown joint, or no joint.
        """
        super().__init__(name, gain=1.0)  # the error is zero: the gain has no effect
        self._bind_model(model)
        self.joints, self.v_indices = joint_velocity_indices(model, joints, self._label)
        self._selection = selection_matrix(self.v_indices, model.nv)
        self._zero = np.zeros(self.v_indices.size)
        self._zero.setflags(write=False)

    def compute_error(self, configuration: Configuration) -> Array:
        """Zero: the joints are asked not to move.

        Args:
            configuration: The updated robot configuration.

        Returns:
            Zeros, shape (m,) [rad/s or m/s].

        Raises:
            ConfigurationError: The configuration is of another model.
        """
        self._check_model(configuration)
        return self._zero

    def compute_jacobian(self, configuration: Configuration) -> Array:
        """The selection of the joints' velocity coordinates.

        Args:
            configuration: The updated robot configuration.

        Returns:
            ``S``, shape (m, nv), read-only.

        Raises:
            ConfigurationError: The configuration is of another model.
        """
        self._check_model(configuration)
        return self._selection
