"""Algorithm 2 of the paper: simultaneous local motion planning and control.

At each iteration the task-priority stack gives the next desired velocity of
the whole system, one force-motion controller per arm turns it into torques,
the constrained dynamics give the real motion and contact forces, and the real
state is fed back to the planner (Section IV.B).
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
import numpy.typing as npt
import pinocchio as pin

import hqp
from coop.force_motion_controller import ForceMotionController
from coop.planning_stack import PlannerSettings, PlanningStack, pose_error
from coop.scenarios import Scenario
from coop.simulator import Simulator
from coop.trajectory import Trajectory, TrajectoryRecorder

Array = npt.NDArray[np.float64]

Progress = Callable[[int, int, float], None]
"""Called as ``progress(iteration, max_iterations, object_position_error)``."""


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


class IterativePlanner:
    """Algorithm 2: the planner, the controllers and the plant in one loop.

    Attributes:
        scenario: The problem (system, start, goal and via points, forces).
        settings: Resolved settings.
        planning: The task stack of Section IV.A.
        solver: The hqp backend (stateful: warm-started across iterations).
        controllers: One :class:`coop.ForceMotionController` per arm.
        simulator: The plant: constrained dynamics (Eq. 12) and integration.
    """

    method = "iterative"

    def __init__(self, scenario: Scenario, settings: PlannerSettings | None = None) -> None:
        self.scenario = scenario
        self.settings = (settings or PlannerSettings()).resolved(scenario)
        self.planning = PlanningStack(scenario, self.settings)
        self.solver = hqp.make_solver(self.settings.solver)
        system = scenario.system
        self.controllers = [
            ForceMotionController.for_arm(system, k, self.settings.controller_gains)
            for k in range(len(system.arms))
        ]
        self.simulator = Simulator.for_system(system, integrator=self.settings.integrator)
        self.monitor = PlantMonitor(scenario, self.planning)

    def run(
        self,
        q0: npt.ArrayLike | None = None,
        v0: npt.ArrayLike | None = None,
        progress: Progress | None = None,
    ) -> Trajectory:
        """Run Algorithm 2 from ``(q0, v0)`` (the scenario's start, at rest, by default).

        Args:
            q0: Start configuration, shape (nq,).
            v0: Start velocity, shape (nv,).
            progress: Called after each iteration (for a progress bar).

        Returns:
            The trajectory record; ``extras["converged"]`` tells whether the
            object reached the goal within the scenario's tolerance.
        """
        scenario, settings = self.scenario, self.settings
        system = scenario.system
        model = system.model
        dt = settings.dt
        q = np.array(scenario.q0 if q0 is None else q0, dtype=float)
        v = np.zeros(system.nv) if v0 is None else np.array(v0, dtype=float)
        self.planning.reset()
        self.solver.reset()
        for controller in self.controllers:
            controller.reset()
        configuration = system.configuration(q)
        recorder = TrajectoryRecorder(
            settings.max_iterations,
            system.nq,
            system.nv,
            system.n_contact_rows,
            len(system.contacts),
            PlanningStack.LEVEL_NAMES[: 3 + (self.planning.goal is not None)],
        )
        tau = np.zeros(system.nv)
        lam = self.planning.force_reference(configuration).lam_d  # the grasp holds at the start
        tolerance = scenario.goal_tolerance
        converged = False
        clock = time.perf_counter

        for k in range(settings.max_iterations):
            start = clock()
            # Lines 1 and 7: evaluate E(q_c); while E(q_c) >= tol.
            if self._arrived(q, tolerance):
                converged = True
                break
            if k:
                configuration.update(q)
            stack = self.planning.build(configuration)
            contact_jacobian = stack.levels[0].A  # J_Phi, in the system's contact order
            lam_d, normal_matrix = self.planning.force_reference(configuration, contact_jacobian)
            built = clock()
            # Line 2: qdot_c^d from the stack (the HQP in place of Algorithm 1).
            try:
                solution = self.solver.solve(stack)
            except hqp.SolverError as error:
                return self._finish(recorder, k, q, v, configuration, converged, error)
            v_d = solution.x
            # Line 3: q_c^d = q_c + qdot_c^d dt, on the manifold.
            q_d = pin.integrate(model, q, v_d * dt)
            solved = clock()
            # Lines 4-5: per arm, its slices of (q, qdot, q_d, qdot_d, lambda, lambda_d) -> tau.
            tau[:] = 0.0
            for controller in self.controllers:
                command = controller.step_in_system(
                    q, v, lam, q_d, v_d, lam_d, contact_jacobian, dt
                )
                tau[controller.channel.v_indices] = command.tau
            controlled = clock()
            # Line 6: the constrained dynamics (Eq. 12) give the real motion and forces.
            step = self.simulator.step(q, v, tau, dt)
            simulated = clock()

            recorder.t[k] = k * dt
            recorder.q[k], recorder.v[k] = q, v
            recorder.q_d[k], recorder.v_d[k] = q_d, v_d
            recorder.tau[k], recorder.lam[k], recorder.lam_d[k] = step.tau, step.lam, lam_d
            recorder.level_residuals[k] = solution.residuals
            recorder.waypoint[k] = self.planning.waypoint
            recorder.saturated[k] = bool(step.saturated.any())
            recorder.timings[k] = (built - start, solved - built, controlled - solved,
                                   simulated - controlled)
            self.monitor.record_state(
                recorder, k, configuration, self.monitor.closure_errors(stack.levels[0])
            )
            recorder.normal_force[k] = normal_matrix @ step.lam
            # Line 7: the new state, fed back to the planner.
            q, v, lam = step.q, step.v, step.lam
            if progress is not None:
                progress(k + 1, settings.max_iterations, float(recorder.object_error[k, 0]))
            recorder.iteration_time[k] = clock() - start
        else:
            k = settings.max_iterations
            converged = self._arrived(q, tolerance)
        if k:
            configuration.update(q)
        return self._finish(recorder, k, q, v, configuration, converged, None)

    def _arrived(self, q: Array, tolerance: tuple[float, float]) -> bool:
        """Advance the waypoint; whether the object is within tolerance of the goal."""
        if self.scenario.object_goal is None:
            return False
        pose = self.scenario.system.object_placement(q)
        if not self.planning.advance_waypoint(pose):
            return False
        position, rotation = pose_error(pose, self.scenario.object_goal)
        return position <= tolerance[0] and rotation <= tolerance[1]

    def _finish(
        self,
        recorder: TrajectoryRecorder,
        k: int,
        q: Array,
        v: Array,
        configuration: hqp.Configuration,
        converged: bool,
        error: hqp.SolverError | None,
    ) -> Trajectory:
        """Write the final state as the last row and package the run."""
        recorder.t[k] = k * self.settings.dt
        recorder.q[k], recorder.v[k] = q, v
        recorder.waypoint[k] = self.planning.waypoint
        closure = np.array([np.linalg.norm(c.compute_error(configuration))
                            for c in self.planning.contacts])
        self.monitor.record_state(recorder, k, configuration, closure)
        recorder.count = k + 1
        extras = {"converged": converged, "scenario": self.scenario.name,
                  "solver": self.settings.solver}
        if error is not None:
            extras["solver_error"] = str(error)
        return recorder.finish(self.method, self.settings.dt, extras)
