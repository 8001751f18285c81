"""What both planners record about a state: distances, limits, closure, the object's error."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

import hqp
from coop.dynamics.simulator import SimulationStep
from coop.model.poses import pose_error
from coop.planning.scenario import Scenario
from coop.planning.stack import PlanningStack
from coop.planning.trajectory import TrajectoryRecorder

Array = npt.NDArray[np.float64]


class PlantMonitor:
    """Per-row quantities both planners record about the real (or kinematic) state.

    Attributes:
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
        self._contact_gain = planning.settings.contact_gain

    def object_error(self, q: Array) -> tuple[float, float]:
        """Position [m] and orientation [rad] error of the object to the final goal."""
        goal = self.scenario.object_goal
        if goal is None:
            return float("nan"), float("nan")
        return pose_error(self.scenario.system.object_placement(q), goal)

    def closure_of(self, phi: Array) -> tuple[Array, Array]:
        """Per contact, the norms of the linear [m] and angular [rad] parts of ``Phi``."""
        squares = phi * phi
        count = self._n_contacts
        linear = np.bincount(self._contact_of_row, squares * self.linear_rows, count)
        angular = np.bincount(self._contact_of_row, squares * ~self.linear_rows, count)
        return np.sqrt(linear), np.sqrt(angular)

    def contact_error_from_rows(self, contact_rows: hqp.Level) -> Array:
        """``Phi`` from the stack's contact rows ``J_Phi qdot = -k Phi``."""
        return contact_rows.b / -self._contact_gain

    def contact_error_at(self, configuration: hqp.Configuration) -> Array:
        """``Phi`` of the planner's contact tasks at ``configuration``."""
        if not self.planning.contacts:
            return np.zeros(0)
        return np.concatenate([c.compute_error(configuration) for c in self.planning.contacts])

    def record_state(
        self, recorder: TrajectoryRecorder, row: int, configuration: hqp.Configuration, phi: Array
    ) -> None:
        """Distances, limits, closure and the object's error at ``configuration``."""
        distances = configuration.distances
        recorder.min_distance[row] = distances.min() if distances.size else np.inf
        recorder.min_obstacle_distance[row] = (
            distances[self.obstacle_pairs].min() if self.obstacle_pairs.size else np.inf
        )
        joints = configuration.q[self._limited_q]
        recorder.joint_limit_excess[row] = max(
            0.0, float(np.max(joints - self._upper)), float(np.max(self._lower - joints))
        )
        recorder.object_error[row] = self.object_error(configuration.q)
        recorder.closure_error[row], recorder.closure_angle[row] = self.closure_of(phi)

    def record_step(
        self,
        recorder: TrajectoryRecorder,
        row: int,
        configuration: hqp.Configuration,
        v: Array,
        q_d: Array,
        v_d: Array,
        lam_d: Array,
        normal_matrix: Array,
        plant: SimulationStep,
        phi: Array,
        residuals: Array,
        timings: tuple[float, float, float, float],
        waypoint: int,
    ) -> None:
        """One iteration's row: the state at its start, its commands, the plant's answer.

        ``waypoint`` is the one the commands pulled to (the plan's, when executing one).
        """
        recorder.t[row] = row * self.planning.settings.dt
        recorder.q[row], recorder.v[row] = configuration.q, v
        recorder.q_d[row], recorder.v_d[row] = q_d, v_d
        recorder.tau[row], recorder.lam[row], recorder.lam_d[row] = plant.tau, plant.lam, lam_d
        recorder.level_residuals[row] = residuals
        recorder.waypoint[row] = waypoint
        recorder.saturated[row] = bool(plant.saturated.any())
        recorder.timings[row] = timings
        recorder.normal_force[row] = normal_matrix @ plant.lam
        self.record_state(recorder, row, configuration, phi)

    def record_final(
        self,
        recorder: TrajectoryRecorder,
        row: int,
        configuration: hqp.Configuration,
        v: Array,
        waypoint: int,
    ) -> None:
        """The final state ``(configuration.q, v)`` as the last row (no command); close."""
        recorder.t[row] = row * self.planning.settings.dt
        recorder.q[row] = configuration.q
        recorder.v[row] = v
        recorder.waypoint[row] = waypoint
        self.record_state(recorder, row, configuration, self.contact_error_at(configuration))
        recorder.count = row + 1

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
        )
