r"""The model-based baseline: hybrid position/force computed torque, one per arm.

The paper contrasts its model-free law (Eq. 13, :mod:`coop.control.force_motion`) with
controllers that cancel the robot's dynamics. This is that comparison point: for arm
:math:`i`, with its own inertia block :math:`M_i(q_i)` and bias :math:`h_i(q_i, \dot q_i)`
(Coriolis, centrifugal, gravity) from pinocchio's CRBA and RNEA, its contact rows
:math:`J` (:math:`r \times n`), :math:`J^+` their Moore-Penrose pseudo-inverse and
:math:`P = I - J^+ J`,

.. math::

   \tau = M_i\, a_{ref} + h_i - J^T \lambda_{ref},\qquad
   a_{ref} = \ddot q_d + P(-K_v\Delta\dot q - K_p\Delta q)
             + J^+(K_v\Delta\dot P + K_p\Delta P),\qquad
   \lambda_{ref} = \lambda_d - K_F\Delta\lambda - K_{FI}\textstyle\int\Delta\lambda\,dt,

with :math:`\Delta q = q - q_d`, :math:`\Delta\lambda = \lambda - \lambda_d`, and
:math:`\Delta\dot P, \Delta P` the constraint-velocity errors of
:mod:`coop.control.force_motion` (the rate of the arm's contact functions due to the other
coordinates, and its integral): while the contact holds :math:`\Delta\dot P \approx
-J\Delta\dot q`, so the last term of :math:`a_{ref}` is the PD feedback
:math:`-J^+J(K_v\Delta\dot q + K_p\Delta q)` of the motion error along the constrained
directions, through the signal that does not fight the contact. This is the classical hybrid
split: position feedback in the tangent space, force feedforward plus PI feedback along
:math:`J^T`, the arm's dynamics cancelled. It needs the model (here the nominal
``pinocchio.Model``); with a wrong model its cancellation is wrong, which is what the
comparison with Eq. 13 shows.

Its cost per step is one CRBA and one RNEA of the model (the arm's blocks are read from the
whole tree's; the arms are independent branches, so the block depends on that arm's
coordinates only) plus small linear algebra.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import NamedTuple, NoReturn

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from coop._checks import is_finite_real, is_positive
from coop._numerics import all_finite, solve_small_spd
from coop.control.arm_controller import ArmController
from coop.control.channel import ArmChannel, ArmReading, ArmSignals, check_arm_inputs
from coop.exceptions import ControllerError
from coop.model.system import CooperativeSystem

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class ComputedTorqueGains:
    r"""Gains of the hybrid computed-torque law.

    Defaults: with the dynamics cancelled the joint error obeys
    :math:`\Delta\ddot q + K_v\Delta\dot q + K_p\Delta q = 0`; ``kp`` = 100 1/s^2 and ``kv``
    = 20 1/s make it critically damped at 10 rad/s, the decay rate :math:`\alpha` of the
    model-free law's defaults, so both aim at the same tracking. With the dynamics cancelled
    the contact force follows :math:`\lambda_{ref}` up to what the tangent feedback leaks
    into it, seen one sample late: :math:`\Delta\lambda_k \approx -K_F\Delta\lambda_{k-1}`;
    ``kf`` = 0.5 halves a force error every step. ``kfi`` = 0: the model is exact, so there
    is no steady force error to integrate, and in the directions that move the object an
    integral of the force error is the object's momentum (Newton), so integrating it fights
    the position feedback and lets the object drift (about 14 mm in 2 s holding
    ``three_pa10`` with ``kfi`` = 100 1/s). Use ``kfi`` > 0 for a single arm on a fixed
    surface with a model error.

    Attributes:
        kp: :math:`K_p` [1/s^2], >= 0.
        kv: :math:`K_v` [1/s], >= 0.
        kf: :math:`K_F` [-], in [0, 1).
        kfi: :math:`K_{FI}` [1/s], >= 0.
    """

    kp: float = 100.0
    kv: float = 20.0
    kf: float = 0.5
    kfi: float = 0.0

    def __post_init__(self) -> None:
        for field in fields(self):
            value = getattr(self, field.name)
            if not (is_finite_real(value) and value >= 0):
                raise ControllerError(
                    f"ComputedTorqueGains: {field.name} must be finite and >= 0, got {value!r}"
                )
        if self.kf >= 1.0:
            raise ControllerError(
                f"ComputedTorqueGains: kf must be < 1 (the sampled force loop diverges "
                f"otherwise), got {self.kf!r}"
            )


class ComputedTorqueCommand(NamedTuple):
    """One control step's output.

    Attributes:
        tau: Joint torques, shape (n,) [N m].
        tau_inertial: ``M_i a_ref``, shape (n,).
        tau_bias: ``h_i``, shape (n,).
        tau_force: ``-J^T lambda_ref``, shape (n,).
        a_ref: Reference acceleration, shape (n,) [rad/s^2].
        lam_ref: Force reference, shape (r,) [N, N m].
    """

    tau: Array
    tau_inertial: Array
    tau_bias: Array
    tau_force: Array
    a_ref: Array
    lam_ref: Array


class ComputedTorqueController(ArmController[ComputedTorqueCommand]):
    """Hybrid computed torque for one arm of a cooperative system (uses ``M`` and ``h``).

    Attributes:
        model: The model whose CRBA and RNEA it cancels (the nominal one).
        channel: Where the arm sits in the system's arrays.
        gains: The gains.
        takes_acceleration: ``True``: :meth:`step` and :meth:`step_in_system` take the
            desired accelerations ``a_d`` (zero if ``None``).
        n_joints: ``n``, the arm's joints.
        n_rows: ``r``, the arm's contact rows.
        name: Label for error messages.
    """

    model: pin.Model
    gains: ComputedTorqueGains
    takes_acceleration = True

    def __init__(
        self,
        model: pin.Model,
        channel: ArmChannel,
        gains: ComputedTorqueGains | None = None,
        *,
        name: str = "arm",
    ) -> None:
        """Create the controller with zero state.

        Args:
            model: The pinocchio model of the whole system (the arm's block is used).
            channel: The arm's indices (:meth:`coop.ArmChannel.from_system`).
            gains: Gains; :class:`ComputedTorqueGains` defaults if ``None``.
            name: Label for error messages.

        Raises:
            ControllerError: A channel that does not fit the model.
        """
        if channel.nv != model.nv or channel.nq != model.nq:
            raise ControllerError(
                f"ComputedTorqueController: the channel is for a system of nq={channel.nq}, "
                f"nv={channel.nv}, the model has nq={model.nq}, nv={model.nv}"
            )
        super().__init__(channel.v_indices.size, channel.rows.size, channel, name)
        self.gains = ComputedTorqueGains() if gains is None else gains
        self.model = model
        self._data = model.createData()
        # Placeholders for the other branches: the arm's blocks of M and h do not depend on them.
        self._q = pin.neutral(model)
        self._v = np.zeros(model.nv)
        self._block = np.ix_(channel.v_indices, channel.v_indices)
        self.reset()

    @classmethod
    def for_arm(
        cls,
        system: CooperativeSystem,
        arm: int,
        gains: ComputedTorqueGains | None = None,
        *,
        model: pin.Model | None = None,
    ) -> ComputedTorqueController:
        """The controller of arm ``arm``.

        Args:
            system: The system.
            arm: Arm index.
            gains: Gains; defaults if ``None``.
            model: The model to cancel; ``system.model`` if ``None`` (pass another one to
                study a model error).

        Returns:
            The controller.
        """
        channel = ArmChannel.from_system(system, arm)
        return cls(
            system.model if model is None else model,
            channel,
            gains,
            name=system.arms[arm].name,
        )

    def reset(self) -> None:
        """Zero the force-error and constraint-position integrals."""
        self._force_error_integral = np.zeros(self.n_rows)
        self._p_error_integral = np.zeros(self.n_rows)

    def _control(self, reading: ArmReading, dt: float) -> ComputedTorqueCommand | None:
        if not is_positive(dt):
            return None
        g, n, r = self.gains, self.n_joints, self.n_rows
        J = reading.jacobian
        dq, dv, lam_error, dp_dot = reading.dq, reading.dv, reading.lam_error, reading.p_dot_error
        force_error_integral = self._force_error_integral + dt * lam_error
        p_error_integral = self._p_error_integral + dt * dp_dot
        feedback = -g.kv * dv - g.kp * dq
        if r:
            pinv = solve_small_spd(J @ J.T, J).T  # Moore-Penrose J^+ = J^T (J J^T)^-1
            feedback = feedback - pinv @ (J @ feedback)  # P(-K_v dv - K_p dq)
            feedback = feedback + pinv @ (g.kv * dp_dot + g.kp * p_error_integral)
            lam_ref = reading.lam_d - g.kf * lam_error - g.kfi * force_error_integral
            tau_force = -J.T @ lam_ref
        else:
            lam_ref = np.zeros(0)
            tau_force = np.zeros(n)
        a_ref = (np.zeros(n) if reading.a_d is None else reading.a_d) + feedback
        channel = self.channel
        self._q[channel.q_index] = reading.q
        self._v[channel.v_index] = reading.v
        mass = pin.crba(self.model, self._data, self._q)[self._block]
        bias = pin.nonLinearEffects(self.model, self._data, self._q, self._v)[channel.v_indices]
        tau_inertial = mass @ a_ref
        tau = tau_inertial + bias + tau_force
        if not all_finite(tau):
            return None
        self._force_error_integral, self._p_error_integral = force_error_integral, p_error_integral
        return ComputedTorqueCommand(tau, tau_inertial, bias, tau_force, a_ref, lam_ref)

    def _diagnose(
        self, measured: ArmSignals, desired: ArmSignals, jacobian: npt.ArrayLike, dt: float
    ) -> NoReturn:
        n, r = self.n_joints, self.n_rows
        check_arm_inputs(self.label, n, r, measured, desired, jacobian, dt)
        J = np.asarray(jacobian, dtype=float)
        if r and not all_finite(solve_small_spd(J @ J.T, J)):
            raise ControllerError(
                f"{self.label}: the contact rows are rank deficient (J J^T singular, J of "
                f"shape {J.shape}); the projection needs independent rows"
            )
        raise ControllerError(f"{self.label}: the torque overflowed (inputs too large)")
