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
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import numpy.typing as npt

import hqp
from coop.model.contact_forces import (
    internal_contact_forces,
    load_contact_forces,
    normal_force_matrix,
)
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


class SqueezeReference:
    """The scenario's squeeze plus the minimum-norm load share (module docstring).

    Attributes:
        scenario: The problem (its ``contact_force`` is the squeeze per contact [N]).
    """

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self._data = scenario.system.model.createData()

    def reset(self) -> None:
        """Nothing to forget: the reference is a function of the configuration."""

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
        system = self.scenario.system
        normal_matrix = normal_force_matrix(system, configuration)
        reference = internal_contact_forces(
            system, configuration, self.scenario.contact_force, contact_jacobian, normal_matrix
        )
        if system.object is not None:
            reference = reference + load_contact_forces(
                system, configuration, contact_jacobian, self._data
            )
        return ForceReference(reference, normal_matrix)


class GraspForceReference:
    """The grasp-force optimisation at each state (module docstring).

    Attributes:
        scenario: The problem.
        optimizer: The optimiser, with the settings' design and friction coefficient.
    """

    def __init__(self, scenario: Scenario, settings: PlannerSettings) -> None:
        """Build the optimiser of ``settings.grasp_design``.

        Raises:
            ContactForceError: ``mu_design`` not below ``settings.friction_coefficient``.
            SystemDefinitionError: The scenario's system has no object.
        """
        self.scenario = scenario
        self.optimizer = GraspForceOptimizer(
            scenario.system, settings.grasp_design,
            friction_coefficient=settings.friction_coefficient,
        )

    def reset(self) -> None:
        """Forget the previous reference: the next one is the smallest forces."""
        self.optimizer.reset()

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
        forces = self.optimizer.compute(
            configuration,
            object_acceleration=object_acceleration,
            contact_jacobian=contact_jacobian,
            velocity=velocity,
        )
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
    return SqueezeReference(scenario)
