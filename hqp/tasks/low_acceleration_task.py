r"""Low acceleration: keep chosen joints near the velocity they have now.

With :math:`v` the configuration's current velocity (``configuration.v``, as
:func:`hqp.integrate` leaves it after a step), the rows are

.. math:: S \dot q = S v,

which minimise the finite-difference acceleration
:math:`S (\dot q - v) / \Delta t` (any :math:`\Delta t`: the scale does not
change the level's optimum). :math:`S`, the selection of the joints' velocity
coordinates, is the exact Jacobian of their coordinates. In the
``J qdot = -gain * e`` form the error is :math:`e = -S v` with gain 1 (pink's
``LowAccelerationTask`` writes it the same way).

On its own this task keeps any motion going; pair it with a
:class:`hqp.DampingTask` below, or with a posture, to let the robot come to rest.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from hqp.configuration import Configuration
from hqp.tasks.task import EqualityTask, joint_velocity_indices, selection_matrix

Array = npt.NDArray[np.float64]


class LowAccelerationTask(EqualityTask):
    """Keep chosen joints at their current velocity: ``S qdot = S v``.

    Attributes:
        joints: Names of the joints.
        v_indices: Their velocity coordinates, shape (m,).
    """

    joints: tuple[str, ...]
    v_indices: npt.NDArray[np.int_]

    def __init__(
        self,
        model: pin.Model,
        joints: Sequence[str] | None = None,
        name: str = "low_acceleration",
    ) -> None:
        """Create the task.

        Args:
            model: The pinocchio model.
            joints: Joints whose acceleration is kept low; every joint but the
                free-flyers if ``None``.
            name: Name of the rows.

        Raises:
            TaskDefinitionError: An unknown joint, or no joint.
        """
        super().__init__(name, gain=1.0)  # b = -gain * e = S v: the gain is part of the form
        self._bind_model(model)
        self.joints, self.v_indices = joint_velocity_indices(model, joints, self._label)
        self._selection = selection_matrix(self.v_indices, model.nv)

    def compute_error(self, configuration: Configuration) -> Array:
        """``-S v``, so that the rows read ``S qdot = S v``.

        Args:
            configuration: A configuration updated with a velocity
                (``configuration.update(q, v)`` or :func:`hqp.integrate`).

        Returns:
            The error, shape (m,) [rad/s or m/s].

        Raises:
            ConfigurationError: The configuration has no velocity, or is of
                another model.
        """
        self._check_model(configuration)
        velocity = configuration.require_velocity(self._label)
        return -velocity[self.v_indices]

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
