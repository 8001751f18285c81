r"""The planners' desired contact forces :math:`\lambda_d` at a state.

Two references, chosen by :attr:`coop.PlannerSettings.force_reference` (its module docstring
says which is the default where, and why):

* :class:`SqueezeReference` (``"squeeze"``): the scenario's squeeze per contact
  (:func:`coop.internal_contact_forces`) plus the minimum-norm share of the object's weight
  (:func:`coop.load_contact_forces`), recomputed at each configuration (a squeeze computed
  once stops being internal when the object turns). It ignores the velocity and the
  commanded acceleration.
* :class:`GraspForceReference` (``"grasp_optimization"``): the grasp-force optimisation
  (:class:`coop.GraspForceOptimizer`) at each state. The object's wrench balance covers
  gravity, the velocity terms at the measured velocity, and the inertial wrench
  :math:`M_o a_o` of the commanded object acceleration :math:`a_o`. Every contact stays
  inside its cone of ``mu_design < mu`` with :math:`f_n \ge f_{min}`, as close as possible
  to the previous reference. It keeps that memory between calls;
  :meth:`GraspForceReference.reset` forgets it at the start of a run.

Both return a :class:`ForceReference`: :math:`\lambda_d` and the normal-force map
:math:`N` at the configuration.

Both balance the NOMINAL object, the model's mass and inertia. When the real object differs,
no contact forces can both equal that :math:`\lambda_d` and hold the object: the measured
forces must carry the real load, so :math:`G(\lambda - \lambda_d)` stays away from zero and
Eq. 13's force integrals grow without bound (docs/real_contacts.md, "A load the model does
not know"). With :attr:`coop.PlannerSettings.load_filter_time` set, a :class:`LoadEstimator`
learns the wrench the model misses from the measured forces (the closed loop feeds it
through :meth:`GraspForceReference.observe`), and the reference balances the nominal wrench
plus that estimate: on frictional contacts the grasp-force optimisation then distributes the
real load inside the cones, and the internal forces stay its choice.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import numpy.typing as npt

import hqp
from coop._checks import is_positive
from coop.exceptions import PlannerError
from coop.model.contact_forces import SqueezeAndLoad
from coop.model.grasp_forces import GraspForceOptimizer
from coop.planning.scenario import Scenario
from coop.planning.settings import PlannerSettings

Array = npt.NDArray[np.float64]


class ForceReference(NamedTuple):
    """Desired contact forces at a configuration.

    Attributes:
        lam_d: The desired contact forces, shape (n_contact_rows,) [N, N m].
        normal_matrix: ``N``: ``N @ lam`` are the contacts' normal forces [N],
            shape (n_contacts, n_contact_rows).
    """

    lam_d: Array
    normal_matrix: Array


class LoadEstimator:
    r"""The wrench on the object that the nominal model misses, from the measured forces.

    A first-order filter of time constant :math:`T` (backward Euler at the control period
    :math:`dt`) on the difference between the wrench the measured contact forces exert on
    the object, :math:`G\lambda` (:func:`coop.grasp_matrix`), and the nominal wrench the
    reference balanced at that state, :math:`w_{nom}`:

    .. math:: d_{k+1} = d_k + \frac{dt}{T + dt}\,(G\lambda_k - w_{nom,k} - d_k).

    Held still, :math:`G\lambda = M_o a_o + h_o` of the REAL object, so :math:`d` tends to
    the load the model misses (with a mass factor :math:`f`, :math:`(f - 1)` times the
    nominal weight).

    Attributes:
        time_constant: :math:`T` [s], > 0.
        dt: The control period [s], > 0.
        offset: The estimate :math:`d`, object LOCAL frame ``[force; torque]`` [N, N m],
            shape (6,) (zero after :meth:`reset`).
    """

    def __init__(self, time_constant: float, dt: float) -> None:
        """Start with a zero estimate.

        Raises:
            PlannerError: ``time_constant`` or ``dt`` not finite and > 0.
        """
        for name, value in (("time_constant", time_constant), ("dt", dt)):
            if not is_positive(value):
                raise PlannerError(f"LoadEstimator: {name} must be finite and > 0 [s], got "
                                   f"{value!r}")
        self.time_constant, self.dt = float(time_constant), float(dt)
        self._gain = self.dt / (self.time_constant + self.dt)
        self.offset = np.zeros(6)

    def reset(self) -> None:
        """Forget the estimate (zero)."""
        self.offset = np.zeros(6)

    def update(self, measured_wrench: npt.ArrayLike, nominal_wrench: npt.ArrayLike) -> Array:
        r"""One filter step.

        Args:
            measured_wrench: :math:`G\lambda` of the measured forces, shape (6,) [N, N m].
            nominal_wrench: :math:`w_{nom}` at the same state, shape (6,) [N, N m].

        Returns:
            The new estimate, shape (6,) (also :attr:`offset`).
        """
        error = np.asarray(measured_wrench, dtype=float) - nominal_wrench - self.offset
        self.offset = self.offset + self._gain * error
        return self.offset


class _MeasuredLoad:
    """What both references share when they learn the load (``settings.load_filter_time``).

    Attributes:
        scenario: The problem.
        load: The estimator, or ``None`` (the nominal model's load only, the default).
    """

    def __init__(self, scenario: Scenario, settings: PlannerSettings | None) -> None:
        self.scenario = scenario
        time_constant = None if settings is None else settings.load_filter_time
        self.load = None if time_constant is None else LoadEstimator(time_constant, settings.dt)
        self._nominal: Array | None = None  # w_nom of the last reference, for observe()

    def _reset_load(self) -> None:
        if self.load is not None:
            self.load.reset()
        self._nominal = None

    def observe(self, lam: npt.ArrayLike, contact_jacobian: Array) -> None:
        """Learn from the contact forces measured at the state of the last reference.

        Nothing happens without an estimator, or before the first reference.

        Args:
            lam: The measured contact forces (the controllers' reading), shape
                (n_contact_rows,) [N, N m].
            contact_jacobian: ``J_Phi`` at that state, shape (n_contact_rows, nv).
        """
        if self.load is None or self._nominal is None:
            return
        grasp = contact_jacobian[:, self.scenario.system.object_v].T
        self.load.update(grasp @ np.asarray(lam, dtype=float), self._nominal)


class SqueezeReference(_MeasuredLoad):
    """The scenario's squeeze plus the minimum-norm load share (module docstring).

    With a load estimator (``settings.load_filter_time``), the load share is that of the
    object's nominal weight plus the estimate.

    Attributes:
        scenario: The problem (its ``contact_force`` is the squeeze per contact [N]).
        load: The load estimator, or ``None``.
    """

    def __init__(self, scenario: Scenario, settings: PlannerSettings | None = None) -> None:
        """Args: scenario: the problem; settings: resolved settings (``None``: no estimator)."""
        super().__init__(scenario, settings)
        self._forces = SqueezeAndLoad(scenario.system, scenario.contact_force)

    def reset(self) -> None:
        """Forget the load estimate, if any (the reference is a function of the state)."""
        self._reset_load()

    def __call__(
        self,
        configuration: hqp.Configuration,
        contact_jacobian: Array | None = None,
        *,
        velocity: Array | None = None,
        object_acceleration: Array | None = None,
    ) -> ForceReference:
        """``lambda_d`` at ``configuration`` (the velocity and acceleration are not used).

        Args:
            configuration: The system's configuration, updated.
            contact_jacobian: ``J_Phi`` there, if the caller has it.
            velocity: The measured velocity (ignored).
            object_acceleration: The commanded object acceleration (ignored).

        Returns:
            The reference and the normal-force map.
        """
        offset = None if self.load is None else self.load.offset
        forces = self._forces(configuration, contact_jacobian, offset)
        if offset is not None and self.scenario.system.object is not None:
            self._nominal = forces.wrench
        return ForceReference(forces.lam, forces.normal_matrix)


class GraspForceReference(_MeasuredLoad):
    """The grasp-force optimisation at each state (module docstring).

    With a load estimator (``settings.load_filter_time``), the wrench balanced is the
    nominal one plus the estimate :math:`d`. It is passed as the acceleration
    :math:`M_o^{-1} d` added to the commanded one (:math:`M_o`: the object's spatial
    inertia, the object's block of the mass matrix, constant in its LOCAL frame), which the
    optimiser's RNEA turns back into exactly :math:`+d`.

    Attributes:
        scenario: The problem.
        optimizer: The optimiser, with the settings' design and friction coefficient.
        load: The load estimator, or ``None``.
    """

    def __init__(self, scenario: Scenario, settings: PlannerSettings) -> None:
        """Build the optimiser of ``settings.grasp_design`` (and the estimator, if set).

        Raises:
            ContactForceError: ``mu_design`` not below ``settings.friction_coefficient``.
            SystemDefinitionError: The scenario's system has no object.
        """
        super().__init__(scenario, settings)
        self.optimizer = GraspForceOptimizer(
            scenario.system, settings.grasp_design,
            friction_coefficient=settings.friction_coefficient,
        )
        if self.load is not None:
            system = scenario.system
            spatial_inertia = system.model.inertias[system.object.joint_id].matrix()
            self._inverse_inertia = np.linalg.inv(spatial_inertia)

    def reset(self) -> None:
        """Forget the previous reference (the next one is the smallest forces) and the load."""
        self.optimizer.reset()
        self._reset_load()

    def __call__(
        self,
        configuration: hqp.Configuration,
        contact_jacobian: Array | None = None,
        *,
        velocity: Array | None = None,
        object_acceleration: Array | None = None,
    ) -> ForceReference:
        """``lambda_d`` at the state, as close as possible to the previous one.

        Args:
            configuration: The system's configuration, updated.
            contact_jacobian: ``J_Phi`` there, if the caller has it.
            velocity: The measured velocity, shape (nv,), for the object's velocity terms
                (``None``: at rest).
            object_acceleration: The commanded object acceleration, pinocchio's free-flyer
                convention, shape (6,) (``None``: zero).

        Returns:
            The reference and the normal-force map.

        Raises:
            InfeasibleGraspError: No forces balance the object inside the cones (the error
                names the contact and the cone).
        """
        if self.load is not None:
            offset = self.load.offset
            commanded = np.zeros(6) if object_acceleration is None else object_acceleration
            object_acceleration = commanded + self._inverse_inertia @ offset
        forces = self.optimizer.compute(
            configuration,
            object_acceleration=object_acceleration,
            contact_jacobian=contact_jacobian,
            velocity=velocity,
        )
        if self.load is not None:
            self._nominal = forces.wrench - offset
        return ForceReference(np.array(forces.lam), forces.normal_map)


def make_force_reference(
    scenario: Scenario, settings: PlannerSettings
) -> SqueezeReference | GraspForceReference:
    """The reference ``settings.force_reference`` names (resolved settings).

    Args:
        scenario: The problem.
        settings: Resolved settings (``force_reference`` is not ``None``).

    Returns:
        A :class:`SqueezeReference` or a :class:`GraspForceReference`.
    """
    if settings.force_reference == "grasp_optimization":
        return GraspForceReference(scenario, settings)
    return SqueezeReference(scenario, settings)
