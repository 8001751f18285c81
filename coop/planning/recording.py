"""What both planners record about a state, and the record itself.

:class:`PlantMonitor` (:mod:`coop.planning.monitor`, re-exported here) measures a state
(distances, limits, contact closure, the object's error); :class:`TrajectoryRecorder`
writes one row per iteration from a :class:`StepRecord`, through the one path every loop
uses: the iterative planner, the two-stage kinematic plan and its execution.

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

import hqp
from coop.dynamics.mujoco.plant import MujocoStep
from coop.dynamics.simulator import SimulationStep
from coop.exceptions import PlannerError
from coop.model.contact_readings import ContactReader, ContactReadings
from coop.planning.monitor import PlantMonitor, StateMeasures, limits_and_closure_reference
from coop.planning.trajectory import RUN_STATUSES, STAGES, Trajectory

__all__ = [
    "PlantMonitor",
    "StateMeasures",
    "StepRecord",
    "TrajectoryRecorder",
    "limits_and_closure_reference",
]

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
