"""The controlled plant both planners drive.

One force-motion controller per arm and the constrained dynamics, with the
hold that establishes the grasp before a run.
"""

from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from coop.control.force_motion import ForceMotionController
from coop.dynamics.simulator import SimulationStep, Simulator
from coop.planning.scenario import Scenario
from coop.planning.settings import PlannerSettings
from coop.planning.stack import PlanningStack

Array = npt.NDArray[np.float64]


class PlantState(NamedTuple):
    """The plant's measured state.

    Attributes:
        q: Configuration, shape (nq,).
        v: Velocity, shape (nv,).
        lam: Contact multipliers of the last dynamics step (a force sensor's
            reading), shape (r,) [N, N m].
    """

    q: Array
    v: Array
    lam: Array


class LoopReference(NamedTuple):
    """What the controllers track.

    Attributes:
        q_d: Desired configuration, shape (nq,).
        v_d: Desired velocity, shape (nv,).
        lam_d: Desired contact forces, shape (r,) [N, N m].
    """

    q_d: Array
    v_d: Array
    lam_d: Array


class LoopStep(NamedTuple):
    """One control period of the closed loop.

    Attributes:
        plant: The simulator's step (next state, contact forces, applied torques).
        controller_time: Wall time of the controllers [s].
        dynamics_time: Wall time of the dynamics step [s].
    """

    plant: SimulationStep
    controller_time: float
    dynamics_time: float

    @property
    def state(self) -> PlantState:
        """The plant's state after the step."""
        plant = self.plant
        return PlantState(plant.q, plant.v, plant.lam)


class HoldResult(NamedTuple):
    """The state after the grasp hold.

    Attributes:
        q: Configuration, shape (nq,).
        v: Velocity, shape (nv,).
        lam: Last contact multipliers, shape (r,).
        steps: Control periods held.
        min_normal_force: Smallest normal force of any contact during the hold [N].
    """

    q: Array
    v: Array
    lam: Array
    steps: int
    min_normal_force: float

    @property
    def state(self) -> PlantState:
        """The plant's state at the end of the hold."""
        return PlantState(self.q, self.v, self.lam)


class ClosedLoop:
    """Controllers (Eq. 13, one per arm) and the plant (Eq. 12).

    Attributes:
        controllers: One :class:`coop.ForceMotionController` per arm.
        simulator: The constrained dynamics and their integration.
    """

    def __init__(self, scenario: Scenario, settings: PlannerSettings, planning: PlanningStack):
        system = scenario.system
        self.scenario, self.settings, self.planning = scenario, settings, planning
        self.controllers = [
            ForceMotionController.for_arm(system, k, settings.controller_gains)
            for k in range(len(system.arms))
        ]
        self.simulator = Simulator.for_system(system, integrator=settings.integrator)
        self._tau = np.zeros(system.nv)

    def reset(self) -> None:
        """Forget the controllers' integrals (their next step is t0)."""
        for controller in self.controllers:
            controller.reset()

    def step(
        self, state: PlantState, reference: LoopReference, contact_jacobian: Array
    ) -> LoopStep:
        """Torques from the references (lines 4-5 of Algorithm 2), then the dynamics (line 6).

        Args:
            state: The measured state.
            reference: The desired state and contact forces.
            contact_jacobian: ``J_Phi`` at ``state.q``, shape (r, nv): read by the
                controllers and reused by the dynamics step (exactly the Jacobian the plant
                would compute, which saves computing it twice).

        Returns:
            The plant's step and the time each part took.
        """
        clock = time.perf_counter
        start = clock()
        q, v, lam = state
        q_d, v_d, lam_d = reference
        tau = self._tau
        tau[:] = 0.0
        dt = self.settings.dt
        for controller in self.controllers:
            command = controller.step_in_system(q, v, lam, q_d, v_d, lam_d, contact_jacobian, dt)
            tau[controller.channel.v_indices] = command.tau
        controlled = clock()
        plant = self.simulator.step(q, v, tau, dt, contact_jacobian=contact_jacobian)
        return LoopStep(plant, controlled - start, clock() - controlled)

    def hold(self, q0: Array, duration: float) -> HoldResult:
        """Hold still from ``q0`` for ``duration`` so that the controllers carry the load.

        The problem starts from a stable grasp ("the end-effectors have already
        established a stable grasp and the arms are holding the object",
        Section I.A); the model-free controllers only learn the arms' weight
        through their integrals, so both planners first hold still (the
        desired configuration is the measured one, as Algorithm 2's
        ``q_d = q + qdot_d dt`` with ``qdot_d = 0``; the force reference at the
        measured state) and start from where this leaves the system.

        Args:
            q0: Configuration to hold, shape (nq,).
            duration: Hold time [s], >= 0.

        Returns:
            The state at the end and the smallest normal force seen.
        """
        system = self.scenario.system
        steps = int(round(duration / self.settings.dt))
        configuration = system.configuration(q0, geometry=False)
        q, v = np.array(q0, dtype=float), np.zeros(system.nv)
        zero = np.zeros(system.nv)
        lam = self.planning.force_reference(configuration).lam_d
        lowest = np.inf
        for k in range(steps):
            if k:
                configuration.update(q)
            jacobian = system.contact_jacobian(configuration)
            lam_d, normal_matrix = self.planning.force_reference(configuration, jacobian)
            plant = self.step(PlantState(q, v, lam), LoopReference(q, zero, lam_d), jacobian).plant
            if normal_matrix.size:
                lowest = min(lowest, float((normal_matrix @ plant.lam).min()))
            q, v, lam = plant.q, plant.v, plant.lam
        return HoldResult(q, v, lam, steps, lowest)

