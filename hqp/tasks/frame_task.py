r"""SE(3) goal for one frame (e.g. the carried object): the paper's lowest level.

The error is the LOCAL twist from the target to the frame,

.. math:: e(q) = \log_6\!\left(T_{target}^{-1}\, T_{frame}(q)\right) \in \mathbb{R}^6
   \quad [\text{m}, \text{rad}],

with Jacobian :math:`J = J_{\log_6}(T_{target}^{-1} T_{frame})\, J_{frame}^{LOCAL}`.
A mask keeps a subset of the six rows: the linear part vanishes exactly when
the frame's origin is at the target's, whatever the orientation, and the
angular part is :math:`\log_3` of the relative rotation. Both are in the
target's axes, so a mask selects axes of the target frame.
"""

from __future__ import annotations

import abc

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from hqp import _checks
from hqp.configuration import Configuration
from hqp.exceptions import TaskDefinitionError
from hqp.tasks.task import EqualityTask

Array = npt.NDArray[np.float64]

_LOCAL = pin.ReferenceFrame.LOCAL

POSITION_ONLY = (True, True, True, False, False, False)
"""Mask of a position-only :class:`FrameTask`."""

ORIENTATION_ONLY = (False, False, False, True, True, True)
"""Mask of an orientation-only :class:`FrameTask`."""


def checked_mask(mask: npt.ArrayLike | None, label: str) -> npt.NDArray[np.bool_]:
    """Six booleans ``[linear; angular]`` selecting at least one row; all six for ``None``.

    Args:
        mask: Six booleans or 0/1, or ``None``.
        label: The task, for the message.

    Returns:
        The mask, shape (6,) of bool.

    Raises:
        TaskDefinitionError: Not six booleans or 0/1, or no row selected.
    """
    if mask is None:
        return np.ones(6, dtype=bool)
    mask_array = _checks.float_array(mask, f"{label}: mask", TaskDefinitionError)
    if mask_array.shape != (6,):
        raise TaskDefinitionError(
            f"{label}: mask must have shape (6,) ([linear; angular]), got {mask_array.shape}"
        )
    if not np.isin(mask_array, (0.0, 1.0)).all():
        raise TaskDefinitionError(f"{label}: mask must hold booleans or 0/1, got {mask}")
    if not mask_array.any():
        raise TaskDefinitionError(f"{label}: mask selects no row")
    return mask_array.astype(bool)


class PoseTask(EqualityTask):
    """Base of the SE(3) tasks: a target placement, a row mask and ``log6`` rows.

    A subclass supplies the placement of its frame in the target's reference
    (:meth:`_transform_frame_to_reference`) and the Jacobian of that
    placement in the frame's LOCAL coordinates (:meth:`_frame_jacobian`).

    Attributes:
        frame: Name of the moved frame.
        frame_id: Its index in the model.
        mask: Which of the six error rows ``[linear; angular]`` are kept,
            shape (6,) of bool.
    """

    frame: str
    frame_id: int
    mask: npt.NDArray[np.bool_]

    def __init__(
        self, model: pin.Model, frame: str, gain: float, mask: npt.ArrayLike | None, name: str
    ) -> None:
        super().__init__(name, gain)
        self._bind_model(model)
        self.frame = frame
        self.frame_id = _checks.frame_id(model, frame, f"{self._label}: frame")
        self.mask = checked_mask(mask, self._label)
        self._rows = np.flatnonzero(self.mask)
        self._all_rows = bool(self.mask.all())
        self._transform_reference_to_target: pin.SE3 | None = None

    def _checked_target(self, target: object) -> pin.SE3:
        """``target`` as a proper rigid transform, and its inverse kept for the error."""
        transform = _checks.rigid_transform(target, f"{self._label}: target")
        self._transform_reference_to_target = transform.inverse()
        return transform

    @abc.abstractmethod
    def _transform_frame_to_reference(self, configuration: Configuration) -> pin.SE3:
        """Placement of the frame in the target's reference frame."""

    @abc.abstractmethod
    def _frame_jacobian(self, configuration: Configuration) -> Array:
        """Jacobian of that placement, in the frame's LOCAL coordinates, shape (6, nv)."""

    def _transform_frame_to_target(self, configuration: Configuration) -> pin.SE3:
        if self._transform_reference_to_target is None:
            raise TaskDefinitionError(f"{self._label}: no target; call set_target(...) first")
        return self._transform_reference_to_target * self._transform_frame_to_reference(
            configuration
        )

    def compute_error(self, configuration: Configuration) -> Array:
        """Masked ``log6(T_target^-1 T_frame)`` [m, rad].

        Args:
            configuration: The updated robot configuration.

        Returns:
            The error, shape (number of mask rows,).

        Raises:
            TaskDefinitionError: No target was set.
            ConfigurationError: The configuration is of another model.
        """
        self._check_model(configuration)
        error = pin.log6(self._transform_frame_to_target(configuration)).vector
        return error if self._all_rows else error[self._rows]

    def compute_jacobian(self, configuration: Configuration) -> Array:
        """Masked ``Jlog6(T_target^-1 T_frame) J_frame``.

        Args:
            configuration: The updated robot configuration.

        Returns:
            The Jacobian, shape (number of mask rows, nv).

        Raises:
            TaskDefinitionError: No target was set.
            ConfigurationError: The configuration is of another model.
        """
        self._check_model(configuration)
        transform = self._transform_frame_to_target(configuration)
        jlog = pin.Jlog6(transform)
        if not self._all_rows:
            jlog = jlog[self._rows]
        return jlog @ self._frame_jacobian(configuration)

    def compute_error_and_jacobian(self, configuration: Configuration) -> tuple[Array, Array]:
        """The error and its Jacobian from one relative placement.

        Args:
            configuration: The updated robot configuration.

        Returns:
            ``(e, J)``: shapes (number of mask rows,) [m, rad] and (number of
            mask rows, nv).

        Raises:
            TaskDefinitionError: No target was set.
            ConfigurationError: The configuration is of another model.
        """
        self._check_model(configuration)
        transform = self._transform_frame_to_target(configuration)
        error = pin.log6(transform).vector
        jlog = pin.Jlog6(transform)
        if not self._all_rows:
            error, jlog = error[self._rows], jlog[self._rows]
        return error, jlog @ self._frame_jacobian(configuration)

    def write_rows(self, configuration: Configuration, A: Array, b: Array) -> None:
        """Write ``J`` and ``-gain * e`` in place (the products straight into the buffers).

        Args:
            configuration: The updated robot configuration.
            A: Where ``J`` goes, shape (number of mask rows, nv).
            b: Where ``-gain * e`` goes, shape (number of mask rows,).

        Raises:
            TaskDefinitionError: No target was set.
            ConfigurationError: The configuration is of another model.
        """
        if configuration.model is not self._accepted_model:  # _check_model, inlined
            self._accept_model(configuration.model)
        transform = self._transform_frame_to_target(configuration)
        error = pin.log6(transform).vector
        jlog = pin.Jlog6(transform)
        if not self._all_rows:
            error, jlog = error[self._rows], jlog[self._rows]
        np.matmul(jlog, self._frame_jacobian(configuration), out=A)
        np.multiply(error, -self.gain, out=b)


class FrameTask(PoseTask):
    """Drive a frame to a target placement: ``J qdot = -gain * log6(T_target^-1 T_frame)``.

    Attributes:
        frame: Name of the frame.
        frame_id: Its index in the model.
        gain: Decay rate of the error [1/s].
        mask: Which of the six error rows ``[linear; angular]`` are kept,
            shape (6,) of bool.
        transform_target_to_world: The target placement, or ``None`` until set.
    """

    transform_target_to_world: pin.SE3 | None

    def __init__(
        self,
        model: pin.Model,
        frame: str,
        target: pin.SE3 | None = None,
        gain: float = 1.0,
        mask: npt.ArrayLike | None = None,
        name: str | None = None,
    ) -> None:
        """Create the task.

        Args:
            model: The pinocchio model the frame belongs to.
            frame: Name of the frame to move.
            target: Target placement in the world (a ``pin.SE3`` or a 4x4
                homogeneous matrix), or ``None`` to set it later with
                :meth:`set_target` or :meth:`set_target_from_configuration`.
            gain: Decay rate of the error [1/s], > 0.
            mask: Six booleans selecting rows of ``[linear; angular]``; all six
                if ``None``. :data:`POSITION_ONLY` and :data:`ORIENTATION_ONLY`
                are the usual ones.
            name: Name of the rows; ``"frame:<frame>"`` if ``None``.

        Raises:
            TaskDefinitionError: Unknown frame, non-positive gain, a mask
                that is not 6 booleans or selects nothing, or a target that is
                not a proper rigid transform.
        """
        super().__init__(model, frame, gain, mask, f"frame:{frame}" if name is None else name)
        self.transform_target_to_world = None
        if target is not None:
            self.set_target(target)

    def set_target(self, transform_target_to_world: pin.SE3) -> None:
        """Set the target placement.

        Args:
            transform_target_to_world: Target placement of the frame in the
                world, a ``pin.SE3`` or a 4x4 homogeneous matrix.

        Raises:
            TaskDefinitionError: The target is not a proper rigid transform
                (finite, orthonormal rotation with determinant +1).
        """
        self.transform_target_to_world = self._checked_target(transform_target_to_world)

    def set_target_from_configuration(self, configuration: Configuration) -> None:
        """Set the target to the frame's current placement.

        Args:
            configuration: The updated robot configuration.
        """
        self._check_model(configuration)
        self.set_target(configuration.get_transform_frame_to_world(self.frame_id))

    def _transform_frame_to_reference(self, configuration: Configuration) -> pin.SE3:
        # The data's own placement, not a copy: it is only multiplied into a new one.
        return configuration.data.oMf[self.frame_id]

    def _frame_jacobian(self, configuration: Configuration) -> Array:
        return pin.getFrameJacobian(configuration.model, configuration.data, self.frame_id, _LOCAL)
