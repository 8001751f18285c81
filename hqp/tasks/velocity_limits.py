r"""Joint velocity limits: :math:`-\dot q_{max} \le \dot q \le \dot q_{max}`.

The rows bound the velocities of chosen 1-dof joints directly (pink's and
mink's ``VelocityLimit``); their Jacobian is the selection :math:`S`, the
derivative of the joints' positions.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from hqp.configuration import Configuration
from hqp.tasks.joint_limits import JointBoundsTask

Array = npt.NDArray[np.float64]


class VelocityLimits(JointBoundsTask):
    """Velocity limits: ``-velocity_limit <= S qdot <= velocity_limit``.

    Attributes:
        joints: Names of the limited joints.
        q_indices: Their configuration indices, shape (m,).
        v_indices: Their velocity indices, shape (m,).
        velocity_limit: The limits, shape (m,) [rad/s or m/s], ``inf`` where absent.
    """

    velocity_limit: Array

    def __init__(
        self,
        model: pin.Model,
        velocity_limit: npt.ArrayLike | None = None,
        joints: Sequence[str] | None = None,
        name: str = "velocity_limits",
    ) -> None:
        """Create the limits.

        Args:
            model: The pinocchio model.
            velocity_limit: Limits [rad/s or m/s], a scalar or shape (m,) in
                the order of ``joints``, > 0 (``inf`` for none); the model's
                ``velocityLimit`` if ``None``.
            joints: 1-dof joints to limit; every 1-dof joint if ``None``.
            name: Name of the rows.

        Raises:
            TaskDefinitionError: An unknown or multi-dof joint, no joint, or
                limits of the wrong shape or not > 0.
        """
        super().__init__(name)
        self._select_joints(model, joints)
        self.velocity_limit = self._model_velocity_limits(model, velocity_limit)
        self._negative_velocity_limit = -self.velocity_limit
        for array in (self.velocity_limit, self._negative_velocity_limit):
            array.setflags(write=False)

    def compute_velocity_bounds(self, configuration: Configuration) -> tuple[Array, Array]:
        """``(-velocity_limit, velocity_limit)``, whatever the configuration.

        Args:
            configuration: The updated robot configuration.

        Returns:
            ``(lower, upper)``, each shape (m,) [rad/s or m/s], read-only.
        """
        self._check_model(configuration)
        return self._negative_velocity_limit, self.velocity_limit
