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
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from coop._checks import checked_vector
from coop._numerics import REAL_TYPES, solve_small_spd
from coop.control.force_motion import ArmChannel, ArmSignals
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
            try:
                number = float(value)
            except (TypeError, ValueError):
                raise ControllerError(
                    f"ComputedTorqueGains: {field.name} must be a number, got {value!r}"
                ) from None
            if not np.isfinite(number) or number < 0:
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


class ComputedTorqueController:
    """Hybrid computed torque for one arm of a cooperative system (uses ``M`` and ``h``).

    Attributes:
        model: The model whose CRBA and RNEA it cancels (the nominal one).
        channel: Where the arm sits in the system's arrays.
        gains: The gains.
        name: Label for error messages.
    """

    model: pin.Model
    channel: ArmChannel
    gains: ComputedTorqueGains
    name: str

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
            ControllerError: Bad model, channel or gains.
        """
        if not isinstance(model, pin.Model):
            raise ControllerError(
                f"ComputedTorqueController: model must be a pinocchio.Model, got "
                f"{type(model).__name__}"
            )
        if not isinstance(channel, ArmChannel) or (
            channel.v_indices.size and channel.v_indices.max() >= model.nv
        ):
            raise ControllerError(
                "ComputedTorqueController: channel must be an ArmChannel of this model"
            )
        self.gains = ComputedTorqueGains() if gains is None else gains
        if not isinstance(self.gains, ComputedTorqueGains):
            raise ControllerError(
                f"ComputedTorqueController: gains must be ComputedTorqueGains, got "
                f"{type(self.gains).__name__}"
            )
        self.model, self.channel, self.name = model, channel, name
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

    @property
    def n_joints(self) -> int:
        """The arm's joints ``n``."""
        return int(self.channel.v_indices.size)

    @property
    def n_rows(self) -> int:
        """The arm's contact rows ``r``."""
        return int(self.channel.rows.size)

    def reset(self) -> None:
        """Zero the force-error and constraint-position integrals."""
        self._force_error_integral = np.zeros(self.n_rows)
        self._p_error_integral = np.zeros(self.n_rows)

    def step(
        self,
        measured: ArmSignals,
        desired: ArmSignals,
        jacobian: npt.ArrayLike,
        dt: float,
        a_d: npt.ArrayLike | None = None,
    ) -> ComputedTorqueCommand:
        """One control period.

        Args:
            measured: Measured ``q, v`` (n,), ``lam``, ``p_dot`` (r,).
            desired: Desired ``q_d, v_d`` (n,), ``lam_d``, ``p_dot_d`` (r,).
            jacobian: The arm's block of ``J_Phi`` at the measured configuration, (r, n).
            dt: Control period [s], > 0.
            a_d: Desired acceleration (n,) [rad/s^2]; zero if ``None``.

        Returns:
            The :class:`ComputedTorqueCommand`.

        Raises:
            ControllerError: Wrong shapes, NaN or inf, ``dt <= 0``, or rank-deficient
                contact rows (the state is then unchanged).
        """
        n, r = self.n_joints, self.n_rows
        q, v, lam, p_dot = self._signals(measured, "measured")
        q_d, v_d, lam_d, p_dot_d = self._signals(desired, "desired")
        J = np.asarray(jacobian, dtype=float)
        if J.shape != (r, n) or not np.isfinite(J).all():
            raise ControllerError(
                f"ComputedTorqueController {self.name!r}: jacobian must be finite of shape "
                f"({r}, {n}), got {J.shape}"
            )
        if not (isinstance(dt, REAL_TYPES) and np.isfinite(dt) and dt > 0):
            raise ControllerError(
                f"ComputedTorqueController {self.name!r}: dt must be finite and > 0 [s], "
                f"got {dt!r}"
            )
        acceleration = np.zeros(n) if a_d is None else self._vector(a_d, n, "a_d")
        if r:  # before any state changes
            pinv = solve_small_spd(J @ J.T, J).T  # Moore-Penrose J^+ = J^T (J J^T)^-1
            if not np.isfinite(pinv).all():
                raise ControllerError(
                    f"ComputedTorqueController {self.name!r}: the contact rows are rank "
                    f"deficient (J J^T singular, J of shape {J.shape}); the projection needs "
                    "independent rows"
                )
        g = self.gains
        dq, dv = q - q_d, v - v_d
        lam_error = lam - lam_d
        dp_dot = p_dot - p_dot_d
        self._force_error_integral = self._force_error_integral + dt * lam_error
        self._p_error_integral = self._p_error_integral + dt * dp_dot
        feedback = -g.kv * dv - g.kp * dq
        if r:
            feedback = feedback - pinv @ (J @ feedback)  # P(-K_v dv - K_p dq)
            feedback = feedback + pinv @ (g.kv * dp_dot + g.kp * self._p_error_integral)
            lam_ref = lam_d - g.kf * lam_error - g.kfi * self._force_error_integral
            tau_force = -J.T @ lam_ref
        else:
            lam_ref = np.zeros(0)
            tau_force = np.zeros(n)
        a_ref = acceleration + feedback

        channel = self.channel
        self._q[channel.q_indices] = q
        self._v[channel.v_indices] = v
        mass = pin.crba(self.model, self._data, self._q)[self._block]
        bias = pin.nonLinearEffects(self.model, self._data, self._q, self._v)[channel.v_indices]
        tau_inertial = mass @ a_ref
        return ComputedTorqueCommand(
            tau=tau_inertial + bias + tau_force,
            tau_inertial=tau_inertial,
            tau_bias=bias,
            tau_force=tau_force,
            a_ref=a_ref,
            lam_ref=lam_ref,
        )

    def step_in_system(
        self,
        q: npt.ArrayLike,
        v: npt.ArrayLike,
        lam: npt.ArrayLike,
        q_d: npt.ArrayLike,
        v_d: npt.ArrayLike,
        lam_d: npt.ArrayLike,
        contact_jacobian: npt.ArrayLike,
        dt: float,
        a_d: npt.ArrayLike | None = None,
    ) -> ComputedTorqueCommand:
        """:meth:`step` from whole-system arrays (only the arm's slices are read).

        Args:
            q: Measured configuration, shape (nq,).
            v: Measured velocity, shape (nv,).
            lam: Measured stacked contact multipliers, shape (n_contact_rows,).
            q_d: Desired configuration, shape (nq,).
            v_d: Desired velocity, shape (nv,).
            lam_d: Desired stacked multipliers, shape (n_contact_rows,).
            contact_jacobian: Stacked ``J_Phi`` at ``q``, shape (n_contact_rows, nv).
            dt: Control period [s].
            a_d: Desired acceleration of the whole system (nv,), or ``None``.

        Returns:
            The command; put ``command.tau`` at ``channel.v_indices``.

        Raises:
            ControllerError: Bad shapes or values.
        """
        channel = self.channel
        arrays = [np.asarray(x, dtype=float) for x in (q, v, lam, q_d, v_d, lam_d)]
        J = np.asarray(contact_jacobian, dtype=float)
        nv, nq = self.model.nv, self.model.nq
        expected = ((nq,), (nv,), (J.shape[0],), (nq,), (nv,), (J.shape[0],))
        names = ("q", "v", "lam", "q_d", "v_d", "lam_d")
        if J.ndim != 2 or J.shape[1] != nv:
            raise ControllerError(
                f"ComputedTorqueController {self.name!r}: contact_jacobian must have shape "
                f"(n_contact_rows, {nv}), got {J.shape}"
            )
        for name, array, shape in zip(names, arrays, expected, strict=True):
            if array.shape != shape:
                raise ControllerError(
                    f"ComputedTorqueController {self.name!r}: {name} must have shape {shape}, "
                    f"got {array.shape}"
                )
        measured = channel.signals(arrays[0], arrays[1], arrays[2], J)
        desired = channel.signals(arrays[3], arrays[4], arrays[5], J)
        acceleration = None
        if a_d is not None:
            acceleration = self._vector(a_d, nv, "a_d")[channel.v_indices]
        return self.step(measured, desired, channel.arm_jacobian(J), dt, acceleration)

    def _signals(self, signals: ArmSignals, which: str) -> tuple[Array, Array, Array, Array]:
        if not isinstance(signals, ArmSignals):
            raise ControllerError(
                f"ComputedTorqueController {self.name!r}: {which} must be ArmSignals, got "
                f"{type(signals).__name__}"
            )
        n, r = self.n_joints, self.n_rows
        return (
            self._vector(signals.q, n, f"{which}.q"),
            self._vector(signals.v, n, f"{which}.v"),
            self._vector(signals.lam, r, f"{which}.lam"),
            self._vector(signals.p_dot, r, f"{which}.p_dot"),
        )

    def _vector(self, value: npt.ArrayLike, size: int, name: str) -> Array:
        return checked_vector(value, size, f"ComputedTorqueController {self.name!r}: {name}")
