"""What both planners record about a state: distances, limits, closure, the object's error."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

import hqp
from coop.planning_stack import PlanningStack, pose_error
from coop.scenarios import Scenario
from coop.trajectory import TrajectoryRecorder

Array = npt.NDArray[np.float64]


class PlantMonitor:
    """Per-row quantities both planners record about the real (or kinematic) state.

    Attributes:
        obstacle_pairs: Indices of the collision pairs that involve a static obstacle.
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
        # Contact c's rows in Phi, and the reduceat offsets of the squared norms.
        self._contact_starts = np.array([c.rows.start for c in system.contacts], dtype=np.intp)
        self._contact_gain = planning.settings.contact_gain

    def object_error(self, q: Array) -> tuple[float, float]:
        """Position [m] and orientation [rad] error of the object to the final goal."""
        goal = self.scenario.object_goal
        if goal is None:
            return float("nan"), float("nan")
        return pose_error(self.scenario.system.object_placement(q), goal)

    def closure_errors(self, contact_rows: hqp.Level) -> Array:
        """``||Phi_c||`` per contact from the stack's contact rows ``J qdot = -k Phi``."""
        phi = contact_rows.b / -self._contact_gain
        return np.sqrt(np.add.reduceat(phi * phi, self._contact_starts))

    def record_state(
        self,
        recorder: TrajectoryRecorder,
        row: int,
        configuration: hqp.Configuration,
        closure_errors: Array,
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
        recorder.closure_error[row] = closure_errors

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
        closure = np.array(
            [np.linalg.norm(c.compute_error(configuration)) for c in self.planning.contacts]
        )
        self.record_state(recorder, row, configuration, closure)
        recorder.count = row + 1

