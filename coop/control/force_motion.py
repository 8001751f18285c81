r"""The decentralised model-free force-motion controller of the paper (Section III, Eq. 13).

One :class:`ForceMotionController` runs per arm. It reads only that arm's joints, its own
rows of :math:`J_\Phi`, the measured :math:`q, \dot q, \lambda` and the planner's
:math:`q_d, \dot q_d, \lambda_d`; it holds no model (no :math:`M`, :math:`h` or gravity):

.. math::

   \tau = -K_d\, s - J^T\big(\lambda_d - \tanh(\nu B) - \eta\, s_F\big) - J^T \dot\Xi_f,
   \qquad
   s = P\,\big(A + K_i \textstyle\int \mathrm{sgn}(A)\big)
       - J^+\big(s_F + C + K_{ir}\textstyle\int \mathrm{sgn}(C)\big).

The law term by term is :func:`~coop.control.force_motion_law.force_motion_torque`; the
controller runs the same law fused (``coop/control/_force_motion_kernel.py``) and keeps its
memory. The derivation of every sign, the discrete-time scheme and the gain tuning are in
``docs/force_motion_controller.md``.
"""

from __future__ import annotations

import math
from typing import NoReturn

import numpy as np
import numpy.typing as npt

from coop._checks import checked_vector, is_positive
from coop.control._force_motion_kernel import Memory, build_workspace, fused_step
from coop.control.arm_controller import ArmController
from coop.control.channel import ArmChannel, ArmReading, ArmSignals
from coop.control.force_motion_law import (
    ForceMotionCommand,
    ForceMotionGains,
    ForceMotionState,
    check_state,
    diagnose_step,
)
from coop.exceptions import ControllerError
from coop.model.system import CooperativeSystem

__all__ = ["ForceMotionCommand", "ForceMotionController", "ForceMotionGains", "ForceMotionState"]

_INF = math.inf


class ForceMotionController(ArmController[ForceMotionCommand]):
    """Eq. 13 for one arm: model-free, decentralised, with explicit integrator state.

    :meth:`step` and :meth:`step_in_system` (from :class:`ArmController`) run the fused law;
    :attr:`state` and :meth:`set_state` read and restore its memory.

    Attributes:
        gains: The gains (assignable; see the property).
        n_joints: ``n``, the arm's joints.
        n_rows: ``r``, the arm's contact rows.
        channel: Where the arm sits in a cooperative system, or ``None``
            (see :meth:`for_arm`).
        name: Label for error messages.
    """

    def __init__(
        self,
        n_joints: int,
        n_rows: int,
        gains: ForceMotionGains,
        *,
        channel: ArmChannel | None = None,
        name: str = "arm",
    ) -> None:
        """Create the controller with zero state.

        Args:
            n_joints: Number of the arm's joints ``n``, >= 1.
            n_rows: Number of its contact rows ``r``, >= 0.
            gains: Gains (``ForceMotionGains.for_rotor_inertia`` of the arm).
            channel: Its place in a cooperative system, for :meth:`step_in_system`.
            name: Label for error messages.

        Raises:
            ControllerError: Bad sizes, a channel of other sizes, or ``kd`` of another
                length than ``n_joints``.
        """
        super().__init__(n_joints, n_rows, channel, name)
        self.gains = gains
        self.reset()

    @classmethod
    def for_arm(
        cls, system: CooperativeSystem, arm: int, gains: ForceMotionGains | None = None
    ) -> ForceMotionController:
        """The controller of arm ``arm`` of a cooperative system.

        Args:
            system: The system.
            arm: Arm index.
            gains: Gains; if ``None``, :meth:`ForceMotionGains.for_rotor_inertia` of the
                arm's rotor inertias in ``system.model`` (``model.armature``).

        Returns:
            A controller with its :class:`ArmChannel` set.

        Raises:
            ControllerError: No such arm, or ``gains`` is ``None`` and the model gives the
                arm no rotor inertia (a zero armature, as the example-robot-data Panda).
        """
        channel = ArmChannel.from_system(system, arm)
        name = system.arms[arm].name
        if gains is None:
            armature = np.asarray(system.model.armature)[channel.v_indices]
            if not np.all(armature > 0):
                raise ControllerError(
                    f"ForceMotionController.for_arm: {name} has no rotor inertia in the model "
                    f"(armature {armature.tolist()}); pass gains, e.g. "
                    "ForceMotionGains.for_rotor_inertia(lower bounds of its joint inertias)"
                )
            gains = ForceMotionGains.for_rotor_inertia(armature)
        return cls(channel.v_indices.size, channel.rows.size, gains, channel=channel, name=name)

    @property
    def gains(self) -> ForceMotionGains:
        """The gains; assigning new ones rebuilds the workspace and keeps the state.

        Raises:
            ControllerError: On assignment, ``kd`` of another length than the arm's joints
                (the controller is then unchanged).
        """
        return self._gains

    @gains.setter
    def gains(self, gains: ForceMotionGains) -> None:
        kd = gains.kd_vector(self.n_joints)
        self._gains = gains
        self._workspace = build_workspace(gains, kd, self.n_joints, self.n_rows)

    def reset(self, force_integral: npt.ArrayLike | None = None) -> None:
        r"""Forget the integrals; the next step is ``t0``.

        Args:
            force_integral: ``Delta F`` already accumulated before ``t0`` [N s], shape (r,);
                zero if ``None``. A non-zero one gives a non-zero :math:`\Xi_f`.

        Raises:
            ControllerError: ``force_integral`` misshaped or not finite.
        """
        if force_integral is not None:
            force_integral = checked_vector(
                force_integral, self.n_rows, f"{self.label}: force_integral"
            )
        self._memory = Memory.from_state(
            ForceMotionState.zero(self.n_joints, self.n_rows, force_integral)
        )

    @property
    def state(self) -> ForceMotionState:
        """The current memory (a snapshot: its arrays are copies)."""
        return self._memory.to_state()

    def set_state(self, state: ForceMotionState) -> None:
        """Restore a memory taken with :attr:`state`.

        Raises:
            ControllerError: Shapes that do not fit the arm, or non-finite values.
        """
        checked = check_state(self.label, state, self.n_joints, self.n_rows)
        self._memory = Memory.from_state(checked)

    def _control(self, reading: ArmReading, dt: float) -> ForceMotionCommand | None:
        if not ((dt.__class__ is float and 0.0 < dt < _INF) or is_positive(dt)):
            return None  # (a float tested first: the common case costs one type test)
        return fused_step(self._workspace, self._memory, reading, dt)

    def _diagnose(
        self, measured: ArmSignals, desired: ArmSignals, jacobian: npt.ArrayLike, dt: float
    ) -> NoReturn:
        diagnose_step(
            self.label, self._gains, self.n_joints, self.n_rows, measured, desired, jacobian, dt
        )
