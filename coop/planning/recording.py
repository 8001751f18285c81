"""What both planners record about a state, and the record itself.

:class:`PlantMonitor` measures a state (distances, limits, contact closure, the
object's error); :class:`TrajectoryRecorder` writes one row per iteration from a
:class:`StepRecord`, through the one path every loop uses: the iterative
planner, the two-stage kinematic plan and its execution.

A row with a plant step also records what each contact did at the plant
(:class:`coop.ContactReadings`): MuJoCo's own readings on the MuJoCo plant, and
on the own plant the readings of its multipliers at the row's state
(:func:`coop.contact_readings`).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
import pinocchio as pin

import hqp
from coop.dynamics.mujoco.plant import MujocoStep
from coop.dynamics.simulator import SimulationStep
from coop.exceptions import PlannerError
from coop.model.contact_readings import ContactReader, ContactReadings, contact_readings
from coop.planning._monitor_kernel import limits_and_closure, state_row
from coop.planning.scenario import Scenario
from coop.planning.stack import PlanningStack
from coop.planning.trajectory import RUN_STATUSES, STAGES, Trajectory

Array = npt.NDArray[np.float64]


class StepRecord(NamedTuple):
    """What one iteration leaves in its row.

    The commands and the plant's answer are ``None`` in a kinematic plan's rows.

    Attributes:
        configuration: The configuration at the iteration's start (updated, with geometry).
        v: The velocity there, shape (nv,) (a kinematic plan: the planned one).
        phi: ``Phi`` there, shape (r,) [m, rad].
        residuals: Residual of each level of the stack, shape (L,).
        waypoint: The waypoint the commands pulled to.
        timings: Wall time of each stage (:data:`~coop.planning.trajectory.STAGES`) [s].
        q_d: Desired configuration, shape (nq,).
        v_d: Desired velocity, shape (nv,).
        lam_d: Desired contact forces, shape (r,) [N, N m].
        normal_matrix: ``N`` at the configuration, shape (n_contacts, r).
        plant: The plant's step from the state (applied torques, forces, and on the
            MuJoCo plant its contact readings).
    """

    configuration: hqp.Configuration
    v: Array
    phi: Array
    residuals: Array
    waypoint: int
    timings: tuple[float, float, float, float]
    q_d: Array | None = None
    v_d: Array | None = None
    lam_d: Array | None = None
    normal_matrix: Array | None = None
    plant: SimulationStep | MujocoStep | None = None


class StateMeasures(NamedTuple):
    """What :class:`PlantMonitor` measures about one state.

    Attributes:
        min_distance: Smallest signed distance of any collision pair [m].
        min_obstacle_distance: Smallest over the pairs with a static obstacle [m].
        joint_limit_excess: Largest excess of a joint beyond its limits [rad] (0 within).
        object_error: The object's position [m] and orientation [rad] error to the goal.
        closure_error: Per contact, the norm of the linear part of ``Phi`` [m].
        closure_angle: Per contact, the norm of the angular part [rad].
    """

    min_distance: float
    min_obstacle_distance: float
    joint_limit_excess: float
    object_error: tuple[float, float]
    closure_error: Array
    closure_angle: Array


class PlantMonitor:
    """Per-row quantities both planners record about the real (or kinematic) state.

    Attributes:
        dt: The planner's step [s] (row ``k`` is at time ``k dt``).
        obstacle_pairs: Indices of the collision pairs that involve a static obstacle.
        linear_rows: Mask of the rows of ``Phi`` (and ``lambda``) that are
            positions [m] (forces [N]); the others, the angular rows of rigid
            grasps, are angles [rad] (torques [N m]). Shape (r,).
    """

    def __init__(self, scenario: Scenario, planning: PlanningStack) -> None:
        system = scenario.system
        self.scenario = scenario
        self.planning = planning
        obstacle_ids = {o.geometry_id for o in system.obstacles}
        pairs = system.collision_model.collisionPairs
        self.obstacle_pairs = np.array(
            [k for k, p in enumerate(pairs) if p.first in obstacle_ids or p.second in obstacle_ids],
            dtype=np.intp,
        )
        self._obstacle_mask = np.zeros(len(pairs), dtype=bool)
        self._obstacle_mask[self.obstacle_pairs] = True
        model = system.model
        self._limited_q = np.concatenate([arm.q_indices for arm in system.arms])
        self._lower = model.lowerPositionLimit[self._limited_q]
        self._upper = model.upperPositionLimit[self._limited_q]
        # Which contact each row of Phi belongs to, and whether it is linear
        # (frictionless, point, and the first three rows of a rigid log6).
        self._contact_of_row = np.concatenate(
            [np.full(c.rows.stop - c.rows.start, k) for k, c in enumerate(system.contacts)]
        ).astype(np.intp) if system.contacts else np.zeros(0, np.intp)
        linear = np.ones(system.n_contact_rows, dtype=bool)
        for contact in system.contacts:
            if contact.kind == "rigid":
                linear[contact.rows.start + 3 : contact.rows.stop] = False
        self.linear_rows = linear
        self._n_contacts = len(system.contacts)
        self.dt = planning.settings.dt
        goal = scenario.object_goal
        if goal is not None:  # pose_error's operands that do not change
            self._object_q = system.object_q
            self._goal_translation = goal.translation
            self._goal_rotation_t = goal.rotation.T

    def object_error(self, q: Array) -> tuple[float, float]:
        """Position [m] and orientation [rad] error of the object to the final goal.

        :func:`coop.pose_error` of the object's placement and the goal, the same numbers
        (``np.linalg.norm`` of a vector is ``sqrt(x.dot(x))``), with the goal's parts read
        once.
        """
        if self.scenario.object_goal is None:
            return float("nan"), float("nan")
        current = pin.XYZQUATToSE3(q[self._object_q])
        position = current.translation - self._goal_translation
        rotation = pin.log3(self._goal_rotation_t @ current.rotation)
        return math.sqrt(position.dot(position)), math.sqrt(rotation.dot(rotation))

    def closure_of(self, phi: Array) -> tuple[Array, Array]:
        """Per contact, the norms of the linear [m] and angular [rad] parts of ``Phi``."""
        squares = phi * phi
        count = self._n_contacts
        linear = np.bincount(self._contact_of_row, squares * self.linear_rows, count)
        angular = np.bincount(self._contact_of_row, squares * ~self.linear_rows, count)
        return np.sqrt(linear), np.sqrt(angular)

    def readings_of(
        self, configuration: hqp.Configuration, v: Array, plant: SimulationStep | MujocoStep
    ) -> ContactReadings:
        """What each contact did at the plant in a step from ``(configuration, v)``.

        MuJoCo's own readings, or those of the own plant's multipliers
        (:func:`coop.contact_readings`).
        """
        if isinstance(plant, MujocoStep):
            return plant.contacts
        return contact_readings(self.scenario.system, configuration, v, plant.lam)

    def contact_error_at(self, configuration: hqp.Configuration) -> Array:
        """``Phi`` of the planner's contact tasks at ``configuration``."""
        if not self.planning.contacts:
            return np.zeros(0)
        return np.concatenate([c.compute_error(configuration) for c in self.planning.contacts])

    def measure(self, configuration: hqp.Configuration, phi: Array) -> StateMeasures:
        """Distances, limits, closure and the object's error at ``configuration``.

        Args:
            configuration: The state's configuration, updated, with geometry.
            phi: ``Phi`` there, shape (r,) [m, rad].

        Returns:
            What a row records about the state.
        """
        # The planner's collision task holds every pair in order: its broad phase reads
        # only the pairs near the influence distance (the minima are the same numbers).
        collisions = self.planning.collisions
        excess, closure_error, closure_angle = limits_and_closure(
            configuration.q[self._limited_q], self._lower, self._upper, phi,
            self._contact_of_row, self.linear_rows, self._n_contacts,
        )
        return StateMeasures(
            collisions.smallest_distance(configuration),
            collisions.smallest_distance(configuration, self._obstacle_mask),
            excess,
            self.object_error(configuration.q),
            closure_error,
            closure_angle,
        )

    def write_state(
        self,
        row: int,
        configuration: hqp.Configuration,
        phi: Array,
        recorder: TrajectoryRecorder,
    ) -> None:
        """:meth:`measure`'s numbers written in row ``row`` of ``recorder``'s state columns.

        One compiled call (:func:`coop.planning._monitor_kernel.state_row`) for the limits,
        the closure and the writes; the distances and the object's error as in
        :meth:`measure` (tests/test_recording.py compares the rows with it bit for bit).

        Args:
            row: The row.
            configuration: As for :meth:`measure`.
            phi: As for :meth:`measure`, float64.
            recorder: The record to write (this monitor's shapes).
        """
        collisions = self.planning.collisions
        state_row(
            configuration.q, self._limited_q, self._lower, self._upper, phi,
            self._contact_of_row, self.linear_rows, self._n_contacts,
            (collisions.smallest_distance(configuration),
             collisions.smallest_distance(configuration, self._obstacle_mask)),
            self.object_error(configuration.q), row, recorder.min_distance,
            recorder.min_obstacle_distance, recorder.joint_limit_excess, recorder.object_error,
            recorder.closure_error, recorder.closure_angle,
        )

    def recorder(self, capacity: int) -> TrajectoryRecorder:
        """An empty record for ``capacity`` iterations of this scenario."""
        system = self.scenario.system
        return TrajectoryRecorder(
            capacity,
            system.nq,
            system.nv,
            system.n_contact_rows,
            len(system.contacts),
            self.planning.level_names,
            self.linear_rows,
            monitor=self,
            friction_coefficient=self.planning.settings.friction_coefficient,
        )


def limits_and_closure_reference(
    joints: Array,
    lower: Array,
    upper: Array,
    phi: Array,
    contact_of_row: npt.NDArray[np.intp],
    linear_rows: npt.NDArray[np.bool_],
    count: int,
) -> tuple[float, Array, Array]:
    """What :func:`coop.planning._monitor_kernel.limits_and_closure` computes, in numpy.

    The definition the compiled kernel is tested against (its arguments and results).
    """
    excess = max(0.0, float(np.max(joints - upper)), float(np.max(lower - joints)))
    squares = phi * phi
    linear = np.bincount(contact_of_row, squares * linear_rows, count)
    angular = np.bincount(contact_of_row, squares * ~linear_rows, count)
    return excess, np.sqrt(linear), np.sqrt(angular)


class TrajectoryRecorder:
    """Preallocated rows, filled one iteration at a time (no appends in the loop).

    :meth:`record` and :meth:`record_final` are the one way the planners write a
    row; the arrays are public for the metrics' tests, which fill them by hand.
    """

    def __init__(
        self,
        capacity: int,
        nq: int,
        nv: int,
        n_rows: int,
        n_contacts: int,
        level_names: tuple[str, ...],
        linear_rows: npt.ArrayLike,
        monitor: PlantMonitor | None = None,
        friction_coefficient: float = math.nan,
    ) -> None:
        """Allocate ``capacity + 1`` rows (the last for the final state).

        Args:
            capacity: Largest number of iterations.
            nq: Configuration size.
            nv: Velocity size.
            n_rows: Contact rows (of ``lam``).
            n_contacts: Contacts.
            level_names: Names of the stack's levels.
            linear_rows: Which of the ``n_rows`` rows are forces [N] (the others a rigid
                grasp's torques [N m]), shape (n_rows,).
            monitor: What :meth:`record` and :meth:`record_final` measure the
                states with (:meth:`PlantMonitor.recorder` passes itself).
            friction_coefficient: The cone the contact forces are measured against
                (the settings'; NaN: none).

        Raises:
            PlannerError: ``linear_rows`` is not a boolean mask of shape (n_rows,).
        """
        mask = np.asarray(linear_rows)
        if mask.dtype != np.bool_ or mask.shape != (n_rows,):
            raise PlannerError(
                f"TrajectoryRecorder: linear_rows must be a boolean mask of shape ({n_rows},), "
                f"got {mask.dtype} of shape {mask.shape}"
            )
        n = capacity + 1
        self.monitor = monitor
        self._reader: ContactReader | None = None
        self.friction_coefficient = float(friction_coefficient)
        self.linear_rows = mask.copy()
        self.level_names = level_names
        self.count = 0
        nan = np.nan
        self.t = np.full(n, nan)
        self.q = np.full((n, nq), nan)
        self.v = np.full((n, nv), nan)
        self.q_d = np.full((n, nq), nan)
        self.v_d = np.full((n, nv), nan)
        self.tau = np.full((n, nv), nan)
        self.lam = np.full((n, n_rows), nan)
        self.lam_d = np.full((n, n_rows), nan)
        self.level_residuals = np.full((n, len(level_names)), nan)
        self.closure_error = np.full((n, n_contacts), nan)
        self.closure_angle = np.full((n, n_contacts), nan)
        self.normal_force = np.full((n, n_contacts), nan)
        self.tangential_force = np.full((n, n_contacts), nan)
        self.contact_gap = np.full((n, n_contacts), nan)
        self.tip_drift = np.full((n, n_contacts), nan)
        self.contact_drift = np.full((n, n_contacts), nan)
        self.slip_speed = np.full((n, n_contacts), nan)
        self.object_error = np.full((n, 2), nan)
        self.waypoint = np.zeros(n, dtype=int)
        self.min_distance = np.full(n, nan)
        self.min_obstacle_distance = np.full(n, nan)
        self.joint_limit_excess = np.zeros(n)
        self.saturated = np.zeros(n, dtype=bool)
        self.timings = np.full((n, len(STAGES)), nan)
        self.iteration_time = np.full(n, nan)

    def record(self, row: int, step: StepRecord) -> None:
        """Row ``row``: the iteration's state, its commands and the plant's answer.

        Args:
            row: The iteration's row (its time is ``row * dt``).
            step: What the iteration did; a kinematic row (``step.plant`` is
                ``None``) keeps no commands or forces.

        Raises:
            PlannerError: The recorder has no monitor to measure the state with.
        """
        monitor = self._monitor()
        self.t[row] = row * monitor.dt
        self.q[row], self.v[row] = step.configuration.q, step.v
        self.level_residuals[row] = step.residuals
        self.waypoint[row] = step.waypoint
        self.timings[row] = step.timings
        plant = step.plant
        if plant is not None:
            self.q_d[row], self.v_d[row] = step.q_d, step.v_d
            self.tau[row], self.lam[row], self.lam_d[row] = plant.tau, plant.lam, step.lam_d
            self.saturated[row] = np.count_nonzero(plant.saturated) > 0
            self.normal_force[row] = step.normal_matrix @ plant.lam
            if isinstance(plant, MujocoStep):
                self._record_contacts(row, plant.contacts)
            else:  # monitor.readings_of's, without the normal force (recorded above)
                self._contact_reader(monitor).write_rows(
                    step.configuration, step.v, plant.lam, row, self.tangential_force,
                    self.contact_gap, self.tip_drift, self.contact_drift, self.slip_speed,
                )
        monitor.write_state(row, step.configuration, step.phi, self)

    def record_final(
        self, row: int, configuration: hqp.Configuration, v: Array, waypoint: int
    ) -> None:
        """The final state ``(configuration.q, v)`` as the last row (no command); close.

        Args:
            row: The row after the last iteration's.
            configuration: The final configuration, updated, with geometry.
            v: The final velocity, shape (nv,).
            waypoint: The waypoint the goal task pulls to there.
        """
        monitor = self._monitor()
        self._clear_commands(row)
        self.t[row] = row * monitor.dt
        self.q[row] = configuration.q
        self.v[row] = v
        self.waypoint[row] = waypoint
        phi = monitor.contact_error_at(configuration)
        self._record_state(row, monitor.measure(configuration, phi))
        self.count = row + 1

    def _record_contacts(self, row: int, readings: ContactReadings) -> None:
        self.tangential_force[row] = readings.tangential_force
        self.contact_gap[row] = readings.gap
        self.tip_drift[row] = readings.tangential_drift
        self.contact_drift[row] = readings.contact_point_drift
        self.slip_speed[row] = readings.slip_speed

    def _clear_commands(self, row: int) -> None:
        """Empty the command columns of ``row``: an interrupted iteration may have begun it."""
        for column in (self.q_d, self.v_d, self.tau, self.lam, self.lam_d, self.level_residuals,
                       self.normal_force, self.tangential_force, self.contact_gap,
                       self.tip_drift, self.contact_drift, self.slip_speed, self.timings,
                       self.iteration_time):
            column[row] = np.nan
        self.saturated[row] = False

    def _record_state(self, row: int, state: StateMeasures) -> None:
        self.min_distance[row] = state.min_distance
        self.min_obstacle_distance[row] = state.min_obstacle_distance
        self.joint_limit_excess[row] = state.joint_limit_excess
        self.object_error[row] = state.object_error
        self.closure_error[row], self.closure_angle[row] = state.closure_error, state.closure_angle

    def _contact_reader(self, monitor: PlantMonitor) -> ContactReader:
        """The own plant's contact readings of the monitor's system, made at the first row."""
        reader = self._reader
        if reader is None or reader.system is not monitor.scenario.system:
            reader = self._reader = ContactReader(monitor.scenario.system)
        return reader

    def _monitor(self) -> PlantMonitor:
        if self.monitor is None:
            raise PlannerError("TrajectoryRecorder: recording a row needs a monitor")
        return self.monitor

    def finish(
        self,
        method: str,
        dt: float,
        extras: dict | None = None,
        status: str = "not_converged",
        failure_cause: str = "",
    ) -> Trajectory:
        """The rows written so far as a :class:`Trajectory`.

        Args:
            method: The trajectory's method.
            dt: Its step [s].
            extras: Method-specific details.
            status: How the run ended, one of :data:`~coop.planning.trajectory.RUN_STATUSES`.
            failure_cause: Why a run that did not converge stopped, in words.

        Raises:
            PlannerError: ``status`` is not one of them.
        """
        if status not in RUN_STATUSES:
            raise PlannerError(
                f"TrajectoryRecorder.finish: status must be one of {RUN_STATUSES}, got {status!r}"
            )
        k = self.count
        return Trajectory(
            method=method,
            dt=dt,
            t=self.t[:k].copy(),
            q=self.q[:k].copy(),
            v=self.v[:k].copy(),
            q_d=self.q_d[:k].copy(),
            v_d=self.v_d[:k].copy(),
            tau=self.tau[:k].copy(),
            lam=self.lam[:k].copy(),
            lam_d=self.lam_d[:k].copy(),
            level_residuals=self.level_residuals[:k].copy(),
            level_names=self.level_names,
            closure_error=self.closure_error[:k].copy(),
            closure_angle=self.closure_angle[:k].copy(),
            normal_force=self.normal_force[:k].copy(),
            tangential_force=self.tangential_force[:k].copy(),
            contact_gap=self.contact_gap[:k].copy(),
            tip_drift=self.tip_drift[:k].copy(),
            contact_drift=self.contact_drift[:k].copy(),
            slip_speed=self.slip_speed[:k].copy(),
            object_error=self.object_error[:k].copy(),
            waypoint=self.waypoint[:k].copy(),
            min_distance=self.min_distance[:k].copy(),
            min_obstacle_distance=self.min_obstacle_distance[:k].copy(),
            joint_limit_excess=self.joint_limit_excess[:k].copy(),
            saturated=self.saturated[:k].copy(),
            linear_rows=self.linear_rows.copy(),
            timings=self.timings[:k].copy(),
            iteration_time=self.iteration_time[:k].copy(),
            friction_coefficient=self.friction_coefficient,
            status=status,
            failure_cause=failure_cause,
            extras=dict(extras or {}),
        )
