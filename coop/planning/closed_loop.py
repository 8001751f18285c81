"""The controlled plant both planners drive.

One force-motion controller per arm and the plant, with the hold that
establishes the grasp before a run. The plant is the settings' choice
(:func:`make_plant`): the project's own Eq. 12 (:class:`coop.Simulator`) or
MuJoCo (:class:`coop.MujocoPlant`, bilateral equalities or frictional tips).
Both step ``(q, v)`` under the torques and report the contact forces they
applied in the project's rows (the rows of ``J_Phi``); the controllers read
those as the measured ``lambda`` of the next period, a force sensor's reading.
"""

from __future__ import annotations

import time
from dataclasses import replace
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

import hqp
from coop.control.force_motion import ForceMotionController
from coop.control.force_motion_group import ForceMotionGroup
from coop.dynamics.disturbances import (
    PlantDisturbances,
    object_wrench_force,
    plant_model,
    pulse_wrench,
)
from coop.dynamics.mujoco.plant import MujocoPlant, MujocoStep
from coop.dynamics.simulator import SimulationStep, Simulator
from coop.exceptions import PlannerError
from coop.planning.scenario import Scenario
from coop.planning.settings import PlannerSettings
from coop.planning.stack import PlanningStack

Array = npt.NDArray[np.float64]

Plant = Simulator | MujocoPlant
"""A plant the loop drives: ``step(q, v, tau, dt, contact_jacobian=J)``."""

PlantStep = SimulationStep | MujocoStep
"""What a plant's step returns: the next state, the applied torques and contact forces
(and, from MuJoCo, per-contact readings)."""


def make_plant(scenario: Scenario, settings: PlannerSettings) -> Plant:
    """The plant ``settings.plant`` names, for the scenario's system.

    Args:
        scenario: The problem (its ``q0`` is where MuJoCo's tip spheres touch).
        settings: The settings (``plant``, ``contacts``, ``friction_coefficient``,
            ``mujoco``, ``integrator``).

    Returns:
        A :class:`coop.Simulator` (``"own"``) or a :class:`coop.MujocoPlant` (``"mujoco"``).

    Raises:
        MujocoModelError: MuJoCo cannot build the model (its message and the body).
    """
    system = scenario.system
    disturbances = settings.disturbances
    if settings.plant == "mujoco":
        if disturbances is None:
            return MujocoPlant(system, settings.mujoco_options, contact_configuration=scenario.q0)
        model, effort, friction = _plant_parts(system, disturbances)
        return MujocoPlant(
            replace(system, model=model), settings.mujoco_options,
            contact_configuration=scenario.q0, effort_limit=effort,
            viscous_friction=disturbances.viscous_friction,
            coulomb_friction=disturbances.coulomb_friction,
        )
    if disturbances is not None:
        return _disturbed_simulator(scenario, settings, disturbances)
    return Simulator.for_system(system, integrator=settings.integrator)


def _plant_parts(system, disturbances: PlantDisturbances):
    """The plant's model (the object's mass and inertia), torque limits and friction."""
    model = system.model
    if disturbances.changes_model and system.object is not None:
        model = plant_model(
            model,
            system.object.joint_id,
            disturbances.object_mass_factor,
            disturbances.object_inertia_factor,
        )
    effort = np.array(system.model.effortLimit, dtype=float)
    effort[system.actuated_v] *= disturbances.torque_limit_factor
    friction = {}
    if disturbances.has_friction:
        friction = {
            "viscous_friction": disturbances.viscous_friction,
            "coulomb_friction": disturbances.coulomb_friction,
        }
    return model, effort, friction


def _disturbed_simulator(
    scenario: Scenario, settings: PlannerSettings, disturbances: PlantDisturbances
) -> Simulator:
    """The plant of ``disturbances``: object mass and inertia, friction, torque limits."""
    system = scenario.system
    model, effort, friction = _plant_parts(system, disturbances)
    contacts = system.contact_tasks
    if model is not system.model:
        # The plant's own contact tasks: a task alternating between two model objects
        # would re-check the frames at every call.
        contacts = tuple(
            hqp.ContactTask(model, c.frame_a, c.frame_b, c.kind, c.normal, c.gain, c.name)
            for c in contacts
        )
    return Simulator(
        model,
        contacts,
        system.actuated_v,
        integrator=settings.integrator,
        effort_limit=effort,
        **friction,
    )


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
        plant: The plant's step (next state, contact forces, applied torques).
        controller_time: Wall time of the controllers [s].
        dynamics_time: Wall time of the dynamics step [s].
    """

    plant: PlantStep
    controller_time: float
    dynamics_time: float

    @property
    def state(self) -> PlantState:
        """The plant's state after the step."""
        plant = self.plant
        return _TUPLE_NEW(PlantState, (plant.q, plant.v, plant.lam))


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
    """Controllers (Eq. 13, one per arm) and the plant.

    ``settings.disturbances`` (if any, either plant) make the plant differ from the
    planner's model (:func:`make_plant`: the object's mass and inertia, joint friction,
    torque limits); the controllers then read the contact forces with the sensor noise, and
    the wrench pulses act on the object at their times, counted from :meth:`reset`. With
    ``settings.load_filter_time``, each step also hands that reading to the force reference,
    which learns the object's real load from it (:class:`coop.LoadEstimator`).

    Attributes:
        controllers: One :class:`coop.ForceMotionController` per arm.
        plant: The plant (:func:`make_plant`).
        disturbances: The plant's departures from the model (``None``: none).
    """

    def __init__(self, scenario: Scenario, settings: PlannerSettings, planning: PlanningStack):
        system = scenario.system
        self.scenario, self.settings, self.planning = scenario, settings, planning
        self.controllers = [
            ForceMotionController.for_arm(system, k, settings.controller_gains)
            for k in range(len(system.arms))
        ]
        self._group = ForceMotionGroup()  # the controllers' steps in a few calls
        self.plant = make_plant(scenario, settings)
        self.disturbances = settings.disturbances
        self._learns_load = settings.load_filter_time is not None
        self._tau = np.zeros(system.nv)
        self._steps = 0
        self._noise: np.random.Generator | None = None

    def reset(self) -> None:
        """Start a run afresh.

        The controllers forget their integrals (their next step is t0), the force
        reference its previous forces, and MuJoCo its solver warm start, so that the same
        run twice gives the same result.
        """
        for controller in self.controllers:
            controller.reset()
        self.planning.reset_forces()
        if isinstance(self.plant, MujocoPlant):
            self.plant.reset()
        self._steps = 0  # the wrench pulses' clock; the noise sequence restarts
        if self.disturbances is not None and self.disturbances.force_noise_std > 0:
            self._noise = np.random.default_rng(self.disturbances.noise_seed)

    def step(
        self,
        state: PlantState,
        reference: LoopReference,
        contact_jacobian: Array,
        kinematics: hqp.Configuration | None = None,
    ) -> LoopStep:
        """Torques from the references (lines 4-5 of Algorithm 2), then the dynamics (line 6).

        Args:
            state: The measured state.
            reference: The desired state and contact forces.
            contact_jacobian: ``J_Phi`` at ``state.q``, shape (r, nv): read by the
                controllers and reused by the dynamics step (exactly the Jacobian the plant
                would compute, which saves computing it twice); the own plant keeps it in
                its step's ``dynamics.jacobian`` without a copy, so do not change it after.
            kinematics: The caller's configuration at exactly ``(state.q, state.v)``,
                updated with the velocity (the planner's): the own plant steps from its
                kinematics (:meth:`coop.Simulator.step_from`, the same step) instead of
                updating its own at the same state; ignored by MuJoCo and by a plant of
                another model. ``None``: the plant updates its own.

        Returns:
            The plant's step and the time each part took.

        Raises:
            PlannerError: ``kinematics`` is at another state than ``state``.
        """
        clock = time.perf_counter
        start = clock()
        q, v, lam = state
        q_d, v_d, lam_d = reference
        tau = self._tau
        tau[:] = 0.0
        dt = self.settings.dt
        disturbed = {}
        if self.disturbances is not None:
            lam, disturbed = self._disturb(q, lam)
        if self._learns_load:  # the force reference learns the load from the reading
            self.planning.forces.observe(lam, contact_jacobian)
        # Each controller's torque_into in turn (its arm's torques into tau), in a few calls.
        self._group.torques_into(
            self.controllers, tau, q, v, lam, q_d, v_d, lam_d, contact_jacobian, dt
        )
        controlled = clock()
        plant = self.plant
        if kinematics is not None and self._steps_from(kinematics, q, v):
            # tau: the controllers' (finite, zero on the object); contact_jacobian: this
            # step's own. The plant skips its second look at both.
            plant = plant._step_from_controllers(
                kinematics, tau, dt, contact_jacobian, **disturbed
            )
        else:
            plant = plant.step(q, v, tau, dt, contact_jacobian=contact_jacobian, **disturbed)
        # tuple.__new__: the NamedTuple's __new__ is a Python call on top of it.
        return _TUPLE_NEW(LoopStep, (plant, controlled - start, clock() - controlled))

    def _steps_from(self, kinematics: hqp.Configuration, q: Array, v: Array) -> bool:
        """Whether the plant can step from ``kinematics`` (the own plant, of its model).

        Raises:
            PlannerError: ``kinematics`` is not at ``(q, v)``.
        """
        plant = self.plant
        if not isinstance(plant, Simulator) or kinematics.model is not plant.model:
            return False
        # Bit for bit (a byte comparison: a tenth of np.array_equal's cost); _same_bits
        # inlined for a state's float64 arrays.
        own_q, own_v = kinematics.q, kinematics.v
        if q.__class__ is _NDARRAY and v.__class__ is _NDARRAY and own_v is not None:
            at = (
                q.dtype == _FLOAT64 and v.dtype == _FLOAT64
                and own_q.shape == q.shape and own_v.shape == v.shape
                and own_q.tobytes() == q.tobytes() and own_v.tobytes() == v.tobytes()
            )  # fmt: skip
        else:
            at = own_v is not None and _same_bits(own_q, q) and _same_bits(own_v, v)
        if not at:
            raise PlannerError(
                "ClosedLoop.step: kinematics must be updated at the state's (q, v), with the "
                "velocity"
            )
        return True

    def _disturb(self, q: Array, lam: Array) -> tuple[Array, dict]:
        """The force sensor's reading with its noise; the pulses' generalized force now."""
        disturbances = self.disturbances
        time_now = self._steps * self.settings.dt
        self._steps += 1
        if self._noise is not None:
            lam = lam + self._noise.normal(0.0, disturbances.force_noise_std, lam.shape)
        wrench = pulse_wrench(disturbances.wrench_pulses, time_now)
        obj = self.scenario.system.object
        if wrench is None or obj is None:
            return lam, {}
        external = np.zeros(self.scenario.system.nv)
        external[obj.v_indices] = object_wrench_force(q[obj.q_indices[3:]], *wrench)
        return lam, {"external_force": external}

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
        q, v = np.array(q0, dtype=float), np.zeros(system.nv)
        zero = np.zeros(system.nv)
        # With the velocity: the same kinematics serve the plant's step.
        configuration = system.configuration(q0, v, geometry=False)
        lam = self.planning.force_reference(configuration).lam_d
        lowest = np.inf
        for k in range(steps):
            if k:
                configuration.update(q, v)
            jacobian = system.contact_jacobian(configuration)
            lam_d, normal_matrix = self.planning.force_reference(
                configuration, jacobian, velocity=v
            )
            reference = LoopReference(q, zero, lam_d)
            plant = self.step(PlantState(q, v, lam), reference, jacobian, configuration).plant
            if normal_matrix.size:
                lowest = min(lowest, float((normal_matrix @ plant.lam).min()))
            q, v, lam = plant.q, plant.v, plant.lam
        return HoldResult(q, v, lam, steps, lowest)


def _same_bits(a: Array, b: npt.ArrayLike) -> bool:
    """Whether ``b`` holds exactly ``a``'s float64 values (same shape, same bits)."""
    if b.__class__ is not np.ndarray or b.dtype != _FLOAT64:  # a state's arrays need none
        b = np.asarray(b, dtype=np.float64)
    return a.shape == b.shape and a.tobytes() == b.tobytes()


_FLOAT64 = np.dtype(np.float64)
_NDARRAY = np.ndarray
_TUPLE_NEW = tuple.__new__
