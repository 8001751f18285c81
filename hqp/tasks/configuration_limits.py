r"""Joint position limits alone, with a gain: the next step stays within range.

For each limited joint :math:`i` (1-dof, with finite limits),

.. math:: \frac{k}{\Delta t}(q_{min,i} - q_i) \le \dot q_i
   \le \frac{k}{\Delta t}(q_{max,i} - q_i),

so that one step of length :math:`\Delta t` covers at most the fraction
:math:`k \in (0, 1]` of the distance to either limit (Kanoun's gain; pink's
``ConfigurationLimit(config_limit_gain)``, mink's ``ConfigurationLimit(gain)``).
A joint outside its range must come back by that fraction in one step, which
another limit in the same level (a velocity limit) may forbid: the level is
then infeasible, and :func:`hqp.solve_ik` says so.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from hqp import _checks
from hqp.configuration import Configuration
from hqp.exceptions import TaskDefinitionError
from hqp.tasks.joint_limits import JointBoundsTask, checked_limit_gain, position_violations

Array = npt.NDArray[np.float64]

# Position limits at or beyond this magnitude [rad or m] mean "no limit" (URDFs write 1e308).
_NO_LIMIT = 1e20


class ConfigurationLimits(JointBoundsTask):
    """Position limits looked ahead over one step: ``k/dt (q_min - q) <= qdot <= k/dt (q_max - q)``.

    Attributes:
        joints: Names of the limited joints.
        dt: Integration step the limits look ahead [s].
        gain: Fraction ``k`` of the distance to a limit one step may cover.
        q_indices: Their configuration indices, shape (m,).
        v_indices: Their velocity indices, shape (m,).
        lower_position: Lower position limits, shape (m,) [rad or m].
        upper_position: Upper position limits, shape (m,) [rad or m].
    """

    dt: float
    gain: float
    lower_position: Array
    upper_position: Array

    def __init__(
        self,
        model: pin.Model,
        dt: float,
        gain: float = 0.5,
        joints: Sequence[str] | None = None,
        name: str = "configuration_limits",
    ) -> None:
        """Create the limits.

        Args:
            model: The pinocchio model; its ``lowerPositionLimit`` and
                ``upperPositionLimit`` are read once here.
            dt: Integration step [s], > 0.
            gain: Fraction of the distance to a limit covered in one step, in
                (0, 1].
            joints: 1-dof joints to limit; every 1-dof joint with finite
                limits if ``None``.
            name: Name of the rows.

        Raises:
            TaskDefinitionError: Non-positive ``dt``, ``gain`` outside (0, 1],
                an unknown or multi-dof joint, a named joint without finite
                limits, no joint to limit, or a lower limit above an upper one.
        """
        super().__init__(name)
        self.dt = _checks.positive(dt, f"{self._label}: dt")
        self.gain = checked_limit_gain(gain, self._label)
        self._select_joints(model, self._joints_with_limits(model, joints))
        self.lower_position, self.upper_position = self._model_position_limits(model)
        for array in (self.lower_position, self.upper_position):
            array.setflags(write=False)

    def _joints_with_limits(self, model: pin.Model, joints: Sequence[str] | None) -> list[str]:
        """The named joints, each with finite limits, or every 1-dof joint that has them."""
        if joints is None:
            names = [
                model.names[j] for j in range(1, model.njoints)
                if model.nqs[j] == 1 and model.nvs[j] == 1 and _limited(model, model.idx_qs[j])
            ]
            if not names:
                raise TaskDefinitionError(
                    f"{self._label}: the model has no 1-dof joint with finite position limits"
                )
            return names
        for joint in joints:
            if model.existJointName(joint):
                j = model.getJointId(joint)
                if model.nqs[j] == 1 and not _limited(model, model.idx_qs[j]):
                    raise TaskDefinitionError(
                        f"{self._label}: joint {joint!r} has no finite position limits"
                    )
        return list(joints)

    def compute_velocity_bounds(self, configuration: Configuration) -> tuple[Array, Array]:
        """``(k/dt)(q_min - q)`` and ``(k/dt)(q_max - q)``.

        Args:
            configuration: The updated robot configuration.

        Returns:
            ``(lower, upper)``, each shape (m,) [rad/s or m/s], lower <= upper.
        """
        self._check_model(configuration)
        q = configuration.q[self.q_indices]
        rate = self.gain / self.dt
        return (self.lower_position - q) * rate, (self.upper_position - q) * rate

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


def _limited(model: pin.Model, q_index: int) -> bool:
    """Whether configuration coordinate ``q_index`` has finite limits."""
    lower, upper = model.lowerPositionLimit[q_index], model.upperPositionLimit[q_index]
    return bool(-_NO_LIMIT < lower and upper < _NO_LIMIT)
