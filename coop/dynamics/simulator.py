r"""The plant: one integration step of the constrained dynamics (Eq. 12).

:class:`Simulator` advances ``(q, v)`` under joint torques held constant over the step
(zero-order hold, as a digital controller applies them):

* ``"semi_implicit_euler"`` (default): :math:`v^+ = v + dt\,\ddot q(q, v)`,
  :math:`q^+ = q \oplus dt\,v^+`, one dynamics solve per step;
* ``"rk4"``: the classical Runge-Kutta scheme in the chart :math:`q = q_0 \oplus \delta`
  (Munthe-Kaas): :math:`\dot\delta = J_r(\delta)^{-1} v` with :math:`J_r` pinocchio's
  ``dIntegrate`` with respect to the velocity, so the scheme keeps its fourth order on the
  object's SE(3) as well; four dynamics solves per step.

Configurations are always integrated with ``pinocchio.integrate``, so the object's
quaternion stays unit. Torques are saturated at each actuated joint's effort limit (the
result says which joints saturated); the unactuated coordinates (the object's free-flyer)
must receive zero torque.

Optional plant-side effects the planner's model does not have (all off by default, which
leaves every step exactly as before): viscous and Coulomb joint friction on the actuated
joints (:func:`coop.dynamics.disturbances.joint_friction_torque`) and an external
generalized force per step (``external_force``, e.g. a wrench pulse on the object), both
evaluated at the start state and held over the step like the torques.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal, NamedTuple

import numpy as np
import numpy.typing as npt
import pinocchio as pin

import hqp
from coop._checks import checked_matrix, checked_vector
from coop._numerics import FLOAT64, all_finite
from coop.dynamics._kernel import ConstrainedDynamics, constrained_dynamics
from coop.dynamics._point_contacts import PointContactTerms
from coop.dynamics._simulator_setup import actuated_indices, as_slice, effort_limits, friction_terms
from coop.dynamics.constrained_dynamics import BaumgarteGains, ProximalSettings
from coop.dynamics.disturbances import joint_friction_torque
from coop.exceptions import DynamicsError
from coop.model.system import CooperativeSystem

Array = npt.NDArray[np.float64]
IndexArray = npt.NDArray[np.intp]

Integrator = Literal["semi_implicit_euler", "rk4"]
"""The integration schemes of :class:`Simulator`."""

INTEGRATORS: tuple[str, ...] = ("semi_implicit_euler", "rk4")


class SimulationStep(NamedTuple):
    """The outcome of one :meth:`Simulator.step`.

    Attributes:
        q: Configuration at the end of the step, shape (nq,).
        v: Velocity at the end of the step, shape (nv,).
        qddot: Acceleration at the start state, shape (nv,).
        lam: Contact multipliers at the start state, shape (r,) [N, N m]: what a force
            sensor reads during the step (the controller's next measurement).
        lam_mean: Multipliers averaged over the step with the integrator's weights, shape
            (r,): ``dt * lam_mean`` is the contact impulse of the step (equal to ``lam`` for
            semi-implicit Euler).
        tau: Torques applied after saturation, shape (nv,) [N m].
        saturated: Which coordinates were clipped at their effort limit, shape (nv,) bool.
        dynamics: The dynamics solve at the start state (``phi``, ``jacobian``, ``rank``,
            ``proximal``...).
    """

    q: Array
    v: Array
    qddot: Array
    lam: Array
    lam_mean: Array
    tau: Array
    saturated: npt.NDArray[np.bool_]
    dynamics: ConstrainedDynamics

    @property
    def any_saturated(self) -> bool:
        """``True`` when at least one joint torque was clipped."""
        return bool(self.saturated.any())


class Simulator:
    """Integrates the constrained dynamics of a model with contacts.

    Attributes:
        model: The pinocchio model (its ``effortLimit`` bounds the torques).
        contacts: The contact tasks, stacked in this order.
        actuated_v: Velocity indices of the actuated joints.
        effort_limit: Torque bound of every coordinate [N m], shape (nv,); 0 on the
            unactuated ones.
        integrator: ``"semi_implicit_euler"`` or ``"rk4"``.
        baumgarte: Stabiliser gains.
        proximal: Settings of the rank-deficient solve.
    """

    model: pin.Model
    contacts: tuple[hqp.ContactTask, ...]
    integrator: Integrator
    baumgarte: BaumgarteGains
    proximal: ProximalSettings

    def __init__(
        self,
        model: pin.Model,
        contacts: Sequence[hqp.ContactTask] = (),
        actuated_v: npt.ArrayLike | None = None,
        *,
        integrator: Integrator = "semi_implicit_euler",
        baumgarte: BaumgarteGains | None = None,
        proximal: ProximalSettings | None = None,
        effort_limit: npt.ArrayLike | None = None,
        viscous_friction: npt.ArrayLike | None = None,
        coulomb_friction: npt.ArrayLike | None = None,
    ) -> None:
        """Create the simulator.

        Args:
            model: The pinocchio model.
            contacts: The contact tasks (frames of ``model``).
            actuated_v: Velocity indices that receive torques; every coordinate if ``None``.
            integrator: ``"semi_implicit_euler"`` (default) or ``"rk4"``.
            baumgarte: Stabiliser gains; :class:`coop.BaumgarteGains` defaults if ``None``.
            proximal: Rank-deficient solve settings; defaults if ``None``.
            effort_limit: Torque bounds of the actuated coordinates [N m], shape (nv,);
                ``model.effortLimit`` if ``None``. ``inf`` means no bound.
            viscous_friction: Unmodelled viscous friction ``b`` of each actuated coordinate
                [N m s/rad], a scalar or shape (nv,), >= 0; ``None``: none.
            coulomb_friction: Unmodelled Coulomb friction ``c`` of each actuated coordinate
                [N m], a scalar or shape (nv,), >= 0; ``None``: none.

        Raises:
            DynamicsError: Unknown integrator, bad indices, a non-positive or NaN effort
                limit on an actuated coordinate, or a negative or NaN friction.
        """
        if integrator not in INTEGRATORS:
            raise DynamicsError(
                f"Simulator: integrator={integrator!r} is not one of {list(INTEGRATORS)}"
            )
        nv = model.nv
        actuated = actuated_indices(actuated_v, nv)
        self.model = model
        self.contacts = tuple(contacts)
        self.integrator = integrator
        self.baumgarte = BaumgarteGains() if baumgarte is None else baumgarte
        self.proximal = ProximalSettings() if proximal is None else proximal
        self._actuated_v = actuated
        self._unactuated = np.setdiff1d(np.arange(nv), actuated)
        self._unactuated_index = as_slice(self._unactuated)
        self._effort_limit = effort_limits(model, effort_limit, actuated, self._unactuated)
        self._lower_limit = -self._effort_limit
        self._friction = friction_terms(viscous_friction, coulomb_friction, nv, self._unactuated)
        self._configuration = hqp.Configuration(model)  # the validated state of each solve
        self._contact_rows = sum(c.dim for c in self.contacts)
        self._nv = nv
        # Phi and the drift of all-point contacts in one kernel call (the tasks' numbers).
        self._point_terms = PointContactTerms.of(model, self.contacts)

    @property
    def actuated_v(self) -> IndexArray:
        """Velocity indices of the actuated joints (read-only: fixed at construction)."""
        return self._actuated_v

    @property
    def effort_limit(self) -> Array:
        """Torque bounds [N m], shape (nv,); read-only (others: a new simulator)."""
        return self._effort_limit

    @classmethod
    def for_system(cls, system: CooperativeSystem, **options: object) -> Simulator:
        """The simulator of a cooperative system: its contacts, the arms actuated.

        Args:
            system: The system (its object, if any, is unactuated).
            **options: ``integrator``, ``baumgarte``, ``proximal``, ``effort_limit``.

        Returns:
            The simulator.
        """
        return cls(system.model, system.contact_tasks, system.actuated_v, **options)  # type: ignore[arg-type]

    def saturate(self, tau: npt.ArrayLike) -> tuple[Array, npt.NDArray[np.bool_]]:
        """Clip torques at the effort limits.

        Args:
            tau: Requested torques, shape (nv,) [N m]; zero on unactuated coordinates.

        Returns:
            ``(applied, saturated)``: the clipped torques and which were clipped, (nv,).

        Raises:
            DynamicsError: Wrong shape, NaN or inf, or torque on an unactuated coordinate.
        """
        nv = self._nv
        tau_array = np.asarray(tau, FLOAT64)
        if tau_array.shape != (nv,):
            raise DynamicsError(f"Simulator: tau must have shape ({nv},), got {tau_array.shape}")
        if not all_finite(tau_array):
            raise DynamicsError("Simulator: tau contains NaN or inf")
        if self._unactuated.size and np.count_nonzero(tau_array[self._unactuated_index]):
            raise DynamicsError(
                "Simulator: tau must be zero on the unactuated coordinates "
                f"{self._unactuated.tolist()} (the object), got "
                f"{tau_array[self._unactuated].tolist()}"
            )
        applied = np.minimum(np.maximum(tau_array, self._lower_limit), self._effort_limit)
        return applied, applied != tau_array

    def dynamics(
        self, q: npt.ArrayLike, v: npt.ArrayLike, tau: npt.ArrayLike
    ) -> ConstrainedDynamics:
        """Solve Eq. 12 at ``(q, v)`` with the torques as given (no saturation).

        Args:
            q: Configuration, shape (nq,).
            v: Velocity, shape (nv,).
            tau: Torques, shape (nv,) [N m].

        Returns:
            The :class:`coop.ConstrainedDynamics`.

        Raises:
            DynamicsError: Bad shapes or values.
        """
        tau_array = checked_vector(tau, self._nv, "Simulator.dynamics: tau", DynamicsError)
        return self._solve(q, v, tau_array)

    def step(
        self,
        q: npt.ArrayLike,
        v: npt.ArrayLike,
        tau: npt.ArrayLike,
        dt: float,
        *,
        contact_jacobian: npt.ArrayLike | None = None,
        external_force: npt.ArrayLike | None = None,
    ) -> SimulationStep:
        """Advance the state by ``dt`` under the (saturated) torques.

        Args:
            q: Configuration, shape (nq,).
            v: Velocity, shape (nv,) [rad/s, m/s].
            tau: Requested torques, shape (nv,) [N m]; zero on unactuated coordinates.
            dt: Step [s], > 0.
            contact_jacobian: ``J_Phi`` of :attr:`contacts` at ``q``, in their order, if the
                caller already has it (the planner's contact rows at the same ``q``), shape
                (r, nv); it is copied and used as given (only its shape and finiteness are
                checked), which saves computing it here: the step is the same when it is
                exactly the contacts' Jacobian. Only the start state uses it (the other RK4
                stages compute their own). ``None``: computed here.
            external_force: A generalized force added to the applied torques for this
                step (not saturated), shape (nv,) [N m, N]; e.g. a wrench on the object
                (:func:`coop.dynamics.disturbances.object_wrench_force`). ``None``: none.

        Returns:
            The :class:`SimulationStep`: next state, forces, applied torques, saturation.

        Raises:
            DynamicsError: Bad shapes, NaN, a non-unit quaternion, torque on the object, a
                non-positive ``dt``, a ``contact_jacobian`` not finite of shape (r, nv), or
                an ``external_force`` not finite of shape (nv,).
        """
        return self._step(q, v, None, tau, dt, contact_jacobian, external_force)

    def step_from(
        self,
        kinematics: hqp.Configuration,
        tau: npt.ArrayLike,
        dt: float,
        *,
        contact_jacobian: npt.ArrayLike | None = None,
        external_force: npt.ArrayLike | None = None,
    ) -> SimulationStep:
        """:meth:`step` from the state of a configuration the caller has already updated.

        The same step as ``step(kinematics.q, kinematics.v, ...)``, the same numbers, without
        the simulator's own update at that state: Phi, J_Phi and the drift are read from
        ``kinematics`` (a planner's configuration, say, updated once per step for both);
        ``M^-1`` and ``h`` go to the simulator's own data, so ``kinematics`` keeps its
        kinematics. Only the start state uses it (the other RK4 stages update the
        simulator's own).

        Args:
            kinematics: A configuration of :attr:`model`, updated with a velocity
                (``kinematics.update(q, v)``: validated, joint Jacobians and frame placements).
            tau: Requested torques, shape (nv,) [N m]; zero on unactuated coordinates.
            dt: Step [s], > 0.
            contact_jacobian: As for :meth:`step`.
            external_force: As for :meth:`step`.

        Returns:
            The :class:`SimulationStep`, as :meth:`step`'s.

        Raises:
            DynamicsError: ``kinematics`` of another model or without a velocity, and
                :meth:`step`'s errors.
        """
        if kinematics.model is not self.model or kinematics.v is None:
            raise DynamicsError(
                "Simulator.step_from: kinematics must be a configuration of the simulator's "
                "model updated with a velocity, got "
                + ("another model" if kinematics.model is not self.model else "no velocity")
            )
        q, v = kinematics.q, kinematics.v
        return self._step(q, v, kinematics, tau, dt, contact_jacobian, external_force)

    def _step_from_controllers(
        self,
        kinematics: hqp.Configuration,
        tau: Array,
        dt: float,
        contact_jacobian: Array,
        external_force: npt.ArrayLike | None = None,
    ) -> SimulationStep:
        """:meth:`step_from` for :class:`coop.planning.closed_loop.ClosedLoop`: the same step.

        Without the second look at inputs the loop has already made sure of: ``tau`` is the
        controllers' torques (a float64 vector of shape (nv,), finite, as a controller raises
        on a torque that is not, and zero off the arms' joints), and ``contact_jacobian`` is
        the loop's own array of shape (r, nv), which it does not change afterwards: used
        without a copy (its shape and finiteness are still checked).

        Raises:
            DynamicsError: As :meth:`step_from`, for the inputs still checked.
        """
        if kinematics.model is not self.model or kinematics.v is None:
            return self.step_from(
                kinematics, tau, dt, contact_jacobian=contact_jacobian,
                external_force=external_force,
            )  # raises, naming the cause
        return self._step(
            kinematics.q, kinematics.v, kinematics, tau, dt, contact_jacobian, external_force,
            checked=True,
        )

    def _step(
        self,
        q: npt.ArrayLike,
        v: npt.ArrayLike,
        kinematics: hqp.Configuration | None,
        tau: npt.ArrayLike,
        dt: float,
        contact_jacobian: npt.ArrayLike | None,
        external_force: npt.ArrayLike | None,
        checked: bool = False,
    ) -> SimulationStep:
        """:meth:`step` at ``(q, v)``, from ``kinematics`` there (``None``: its own update).

        ``checked``: ``tau`` and ``contact_jacobian`` as :meth:`_step_from_controllers`
        takes them.
        """
        if not (math.isfinite(dt) and dt > 0):
            raise DynamicsError(f"Simulator.step: dt must be finite and > 0 [s], got {dt!r}")
        if checked:  # saturate's clip of the same array
            applied = np.minimum(np.maximum(tau, self._lower_limit), self._effort_limit)
            saturated = applied != tau
        else:
            applied, saturated = self.saturate(tau)
        drive = applied
        if self._friction is not None or external_force is not None:
            drive = self._drive(applied, v, external_force)
        first = self._solve(q, v, drive, contact_jacobian, kinematics, checked)
        if kinematics is None:
            q0, v0 = self._configuration.q, self._configuration.v  # validated copies
        else:
            q0, v0 = q, v  # kinematics' own (step_from passes them)
        qddot = first[0]
        if self.integrator == "semi_implicit_euler":
            v_next = v0 + qddot * dt
            q_next = pin.integrate(self.model, q0, v_next * dt)
            lam_mean = first[1]
        else:
            q_next, v_next, lam_mean = self._rk4(q0, v0, drive, dt, first)
        # tuple.__new__ in field order: the NamedTuple's __new__ is a Python call on top of it.
        return _TUPLE_NEW(SimulationStep, (
            q_next, v_next, qddot, first[1], lam_mean, applied, saturated, first
        ))  # fmt: skip

    def _drive(
        self, applied: Array, v: npt.ArrayLike, external_force: npt.ArrayLike | None
    ) -> Array:
        """The applied torques plus the friction at ``v`` and the external force."""
        drive = applied.copy()
        if self._friction is not None:
            velocity = np.asarray(v, dtype=float)
            if velocity.shape == (self._nv,):  # other shapes: _solve names the error
                drive += joint_friction_torque(velocity, *self._friction)
        if external_force is not None:
            drive += checked_vector(
                external_force, self._nv, "Simulator.step: external_force", DynamicsError
            )
        return drive

    def _solve(
        self,
        q: npt.ArrayLike,
        v: npt.ArrayLike,
        tau: Array,
        contact_jacobian: npt.ArrayLike | None = None,
        kinematics: hqp.Configuration | None = None,
        owned: bool = False,
    ) -> ConstrainedDynamics:
        """Update the workspace at ``(q, v)`` (validating them) and solve Eq. 12.

        With ``kinematics`` (updated at ``(q, v)`` by the caller, :meth:`step_from`), the
        kinematics are read there and only ``M^-1`` and ``h`` use the workspace's data.
        ``owned``: a finite float64 ``contact_jacobian`` of the right shape is used without a
        copy (:meth:`_step_from_controllers`); any other is checked and copied as usual.
        """
        dynamics_data = None
        if kinematics is None:
            kinematics = self._configuration
            try:
                kinematics.update(q, v)
            except hqp.ConfigurationError as error:
                model = self.model
                raise DynamicsError(
                    f"Simulator: bad state (q must have shape ({model.nq},) with unit "
                    f"quaternions, v ({model.nv},), both finite): {error}"
                ) from None
        else:
            dynamics_data = self._configuration.data
        jacobian = None
        if (  # a finite float64 array of the shape: the caller's own, used without a copy
            owned
            and contact_jacobian.__class__ is np.ndarray
            and contact_jacobian.dtype == FLOAT64
            and contact_jacobian.shape == (self._contact_rows, self._nv)
            and _COUNT(_ISFINITE(contact_jacobian)) == contact_jacobian.size
        ):
            jacobian = contact_jacobian
        elif contact_jacobian is not None:
            jacobian = checked_matrix(
                contact_jacobian,
                (self._contact_rows, self._nv),
                "Simulator: contact_jacobian",
                DynamicsError,
            )
        return constrained_dynamics(
            kinematics, self.contacts, tau, self.baumgarte, self.proximal, jacobian,
            dynamics_data, self._point_terms,
        )

    def _rk4(
        self, q0: Array, v0: Array, tau: Array, dt: float, first: ConstrainedDynamics
    ) -> tuple[Array, Array, Array]:
        model = self.model
        rates = [v0]  # d(delta)/dt at the stages; J_r(0) = I
        accelerations = [first.qddot]
        forces = [first.lam]
        for fraction in (0.5, 0.5, 1.0):
            delta = fraction * dt * rates[-1]
            velocity = v0 + fraction * dt * accelerations[-1]
            q_stage = pin.integrate(model, q0, delta)
            stage = self._solve(q_stage, velocity, tau)
            jr = pin.dIntegrate(model, q0, delta, pin.ArgumentPosition.ARG1)
            rates.append(np.linalg.solve(jr, velocity))
            accelerations.append(stage.qddot)
            forces.append(stage.lam)
        weights = (1.0 / 6.0, 1.0 / 3.0, 1.0 / 3.0, 1.0 / 6.0)
        delta = dt * sum(w * r for w, r in zip(weights, rates, strict=True))
        v_next = v0 + dt * sum(w * a for w, a in zip(weights, accelerations, strict=True))
        lam_mean = sum(w * f for w, f in zip(weights, forces, strict=True))
        return pin.integrate(model, q0, delta), v_next, np.asarray(lam_mean, dtype=float)


_TUPLE_NEW = tuple.__new__
_COUNT = np.count_nonzero
_ISFINITE = np.isfinite
