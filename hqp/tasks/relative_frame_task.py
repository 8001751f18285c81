r"""SE(3) goal for one frame in another's: the natural task of dual-arm manipulation.

With :math:`T_{root}` and :math:`T_{frame}` the world placements of the two
frames, the task drives the placement of ``frame`` in ``root``,
:math:`{}^{r}T_{f} = T_{root}^{-1} T_{frame}`, to a target
:math:`{}^{r}T_{target}`. The error is the LOCAL twist

.. math:: e(q) = \log_6\!\left({}^{r}T_{target}^{-1}\; {}^{r}T_{f}(q)\right)
   \quad [\text{m}, \text{rad}],

and since :math:`{}^{r}T_{f}(q \oplus \delta) = {}^{r}T_{f} \exp(\nu)` with the
relative body twist :math:`\nu = (J_f - {}^{f}X_{r} J_r)\,\delta` (both LOCAL
frame Jacobians, :math:`{}^{f}X_{r}` the adjoint of :math:`{}^{r}T_{f}^{-1}`),

.. math:: J = J_{\log_6}\!\left({}^{r}T_{target}^{-1}\; {}^{r}T_{f}\right)
   \left(J_f - {}^{f}X_{r} J_r\right).

With ``root`` the world (``"universe"``) this is :class:`hqp.FrameTask`.
Both frames may move: the task leaves free every motion that keeps their
relative placement, such as two arms carrying a rigid object together.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from hqp import _checks
from hqp.configuration import Configuration
from hqp.exceptions import TaskDefinitionError
from hqp.tasks.frame_task import PoseTask

Array = npt.NDArray[np.float64]

_LOCAL = pin.ReferenceFrame.LOCAL


class RelativeFrameTask(PoseTask):
    """Drive the pose of ``frame`` in ``root``: ``J qdot = -gain * log6(T_target^-1 rT_f)``.

    Attributes:
        frame: Name of the moved frame.
        root: Name of the frame the target is expressed in.
        frame_id: Index of ``frame``.
        root_id: Index of ``root``.
        gain: Decay rate of the error [1/s].
        mask: Which of the six error rows ``[linear; angular]`` are kept,
            shape (6,) of bool, in the target's axes.
        transform_target_to_root: The target placement of ``frame`` in
            ``root``, or ``None`` until set.
    """

    root: str
    root_id: int
    transform_target_to_root: pin.SE3 | None

    def __init__(
        self,
        model: pin.Model,
        frame: str,
        root: str,
        target: pin.SE3 | None = None,
        gain: float = 1.0,
        mask: npt.ArrayLike | None = None,
        name: str | None = None,
    ) -> None:
        """Create the task.

        Args:
            model: The pinocchio model both frames belong to.
            frame: Name of the frame to place.
            root: Name of the frame the target is relative to.
            target: Target placement of ``frame`` in ``root`` (a ``pin.SE3``
                or a 4x4 homogeneous matrix), or ``None`` to set it later with
                :meth:`set_target` or :meth:`set_target_from_configuration`.
            gain: Decay rate of the error [1/s], > 0.
            mask: Six booleans selecting rows of ``[linear; angular]``; all six
                if ``None``.
            name: Name of the rows; ``"relative:<frame>@<root>"`` if ``None``.

        Raises:
            TaskDefinitionError: Unknown frame, ``frame`` equal to ``root``,
                non-positive gain, a bad mask, or a target that is not a
                proper rigid transform.
        """
        super().__init__(
            model, frame, gain, mask, f"relative:{frame}@{root}" if name is None else name
        )
        self.root = root
        self.root_id = _checks.frame_id(model, root, f"{self._label}: root")
        if self.root_id == self.frame_id:
            raise TaskDefinitionError(f"{self._label}: frame and root are both {frame!r}")
        self.transform_target_to_root = None
        if target is not None:
            self.set_target(target)

    def set_target(self, transform_target_to_root: pin.SE3) -> None:
        """Set the target placement of ``frame`` in ``root``.

        Args:
            transform_target_to_root: The target, a ``pin.SE3`` or a 4x4
                homogeneous matrix.

        Raises:
            TaskDefinitionError: The target is not a proper rigid transform.
        """
        self.transform_target_to_root = self._checked_target(transform_target_to_root)

    def set_target_from_configuration(self, configuration: Configuration) -> None:
        """Set the target to the current placement of ``frame`` in ``root``.

        Args:
            configuration: The updated robot configuration.
        """
        self._check_model(configuration)
        self.set_target(self._transform_frame_to_reference(configuration))

    def _transform_frame_to_reference(self, configuration: Configuration) -> pin.SE3:
        data = configuration.data
        return data.oMf[self.root_id].actInv(data.oMf[self.frame_id])

    def _frame_jacobian(self, configuration: Configuration) -> Array:
        jacobian_frame = configuration.get_frame_jacobian(self.frame_id, _LOCAL)
        jacobian_root = configuration.get_frame_jacobian(self.root_id, _LOCAL)
        transform_root_to_frame = self._transform_frame_to_reference(configuration).inverse()
        return jacobian_frame - transform_root_to_frame.action @ jacobian_root
