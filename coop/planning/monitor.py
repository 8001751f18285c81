"""What both planners measure about a state: :class:`PlantMonitor`.

It measures a state (distances, limits, contact closure, the object's error, and what the
contacts did at the plant) for :class:`coop.planning.recording.TrajectoryRecorder`'s rows:
:meth:`PlantMonitor.measure` is the definition, :meth:`PlantMonitor.write_state` the same
numbers written into a row in one compiled call (:mod:`coop.planning._monitor_kernel`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np
import numpy.typing as npt

import hqp
from coop.dynamics.mujoco.plant import MujocoStep
from coop.dynamics.simulator import SimulationStep
from coop.model.contact_readings import ContactReadings, contact_readings
from coop.model.poses import ObjectPoses
from coop.planning._monitor_kernel import limits_and_closure, state_row
from coop.planning.scenario import Scenario
from coop.planning.stack import PlanningStack

if TYPE_CHECKING:
    from coop.planning.recording import TrajectoryRecorder

Array = npt.NDArray[np.float64]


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
        self._poses: ObjectPoses | None = None
        if goal is not None:  # the planner's (its arrival test's errors), if the same goal
            same = planning.scenario.object_goal is goal and planning.scenario.system is system
            self._poses = (
                planning.object_poses() if same else ObjectPoses(system.object_q, (goal,))
            )

    def object_error(self, q: Array) -> tuple[float, float]:
        """Position [m] and orientation [rad] error of the object to the final goal.

        :func:`coop.pose_error` of the object's placement and the goal, the same numbers
        (:class:`coop.model.poses.ObjectPoses`: the planner's, whose arrival test at the
        same ``q`` computed them already).

        Args:
            q: The configuration, float64, shape (nq,).
        """
        poses = self._poses
        if poses is None:
            return float("nan"), float("nan")
        return poses.error(q, len(poses.targets) - 1)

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
        from coop.planning.recording import TrajectoryRecorder  # it imports this module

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
