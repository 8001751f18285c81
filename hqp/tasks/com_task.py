r"""Centre-of-mass position goal.

The error is the offset of the centre of mass from its target, in the world
frame,

.. math:: e(q) = c(q) - c_{target} \quad [\text{m}],

and :math:`J = \partial c / \partial q`, pinocchio's ``jacobianCenterOfMass``
(:meth:`hqp.Configuration.get_com_jacobian`). A mask keeps some of the three
world axes: ``(True, True, False)`` holds the centre of mass over a support
polygon and leaves its height free.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from hqp import _checks
from hqp.configuration import Configuration
from hqp.exceptions import TaskDefinitionError
from hqp.tasks.task import EqualityTask

Array = npt.NDArray[np.float64]


class ComTask(EqualityTask):
    """Drive the centre of mass to a target: ``J_com qdot = -gain * (c - c_target)``.

    Attributes:
        gain: Decay rate of the error [1/s].
        mask: Which world axes ``x, y, z`` are kept, shape (3,) of bool.
        target: Target position [m], shape (3,), read-only, or ``None`` until set.
    """

    mask: npt.NDArray[np.bool_]
    target: Array | None

    def __init__(
        self,
        model: pin.Model,
        target: npt.ArrayLike | None = None,
        gain: float = 1.0,
        mask: npt.ArrayLike | None = None,
        name: str = "com",
    ) -> None:
        """Create the task.

        Args:
            model: The pinocchio model.
            target: Target position of the centre of mass in the world [m],
                shape (3,), or ``None`` to set it later with :meth:`set_target`
                or :meth:`set_target_from_configuration`.
            gain: Decay rate of the error [1/s], > 0.
            mask: Three booleans selecting world axes; all three if ``None``.
            name: Name of the rows.

        Raises:
            TaskDefinitionError: A model without mass, a non-positive gain, a
                bad mask or a bad target.
        """
        super().__init__(name, gain)
        self._bind_model(model)
        if not sum(inertia.mass for inertia in model.inertias) > 0.0:
            raise TaskDefinitionError(f"{self._label}: the model has no mass")
        self.mask = self._checked_mask(mask)
        self._rows = np.flatnonzero(self.mask)
        self._all_rows = bool(self.mask.all())
        self.target = None
        if target is not None:
            self.set_target(target)

    def _checked_mask(self, mask: npt.ArrayLike | None) -> npt.NDArray[np.bool_]:
        """Three booleans selecting at least one axis; all three for ``None``."""
        if mask is None:
            return np.ones(3, dtype=bool)
        mask_array = _checks.float_array(mask, f"{self._label}: mask", TaskDefinitionError)
        if mask_array.shape != (3,) or not np.isin(mask_array, (0.0, 1.0)).all():
            raise TaskDefinitionError(
                f"{self._label}: mask must be three booleans (x, y, z), got {mask!r}"
            )
        if not mask_array.any():
            raise TaskDefinitionError(f"{self._label}: mask selects no axis")
        return mask_array.astype(bool)

    def set_target(self, target: npt.ArrayLike) -> None:
        """Set the target position.

        Args:
            target: Position in the world [m], shape (3,).

        Raises:
            TaskDefinitionError: Wrong shape or non-finite entries.
        """
        position = _checks.finite_vector(target, 3, f"{self._label}: target", TaskDefinitionError)
        position.setflags(write=False)
        self.target = position

    def set_target_from_configuration(self, configuration: Configuration) -> None:
        """Set the target to the current centre of mass.

        Args:
            configuration: The updated robot configuration.
        """
        self._check_model(configuration)
        self.set_target(configuration.get_com_position())

    def compute_error(self, configuration: Configuration) -> Array:
        """``c(q) - c_target`` on the masked axes.

        Args:
            configuration: The updated robot configuration.

        Returns:
            The error [m], shape (number of mask axes,).

        Raises:
            TaskDefinitionError: No target was set.
            ConfigurationError: The configuration is of another model.
        """
        self._check_model(configuration)
        if self.target is None:
            raise TaskDefinitionError(f"{self._label}: no target; call set_target(...) first")
        error = configuration.get_com_position() - self.target
        return error if self._all_rows else error[self._rows]

    def compute_jacobian(self, configuration: Configuration) -> Array:
        """The centre-of-mass Jacobian on the masked axes.

        Args:
            configuration: The updated robot configuration.

        Returns:
            ``J_com``, shape (number of mask axes, nv).

        Raises:
            ConfigurationError: The configuration is of another model.
        """
        self._check_model(configuration)
        jacobian = configuration.get_com_jacobian()
        return jacobian if self._all_rows else jacobian[self._rows]
