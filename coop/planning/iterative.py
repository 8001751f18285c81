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
from coop.planning.closed_loop import ClosedLoop
from coop.planning.recording import PlantMonitor
from coop.planning.scenario import Scenario
from coop.planning.stack import PlannerSettings, PlanningStack, solve_stack
from coop.planning.trajectory import Trajectory

Array = npt.NDArray[np.float64]

Progress = Callable[[int, int, float], None]
"""Called as ``progress(iteration, max_iterations, object_position_error)``."""


class IterativePlanner:
    """Algorithm 2: the planner, the controllers and the plant in one loop.

    Attributes:
        scenario: The problem (system, start, goal and via points, forces).
        settings: Resolved settings.
        planning: The task stack of Section IV.A.
        solver: The hqp backend (stateful: warm-started across iterations).
        loop: The controllers and the plant.
        monitor: What is recorded about each state.
    """

    method = "iterative"

    def __init__(self, scenario: Scenario, settings: PlannerSettings | None = None) -> None:
        self.scenario = scenario
        self.settings = (settings or PlannerSettings()).resolved(scenario)
        self.planning = PlanningStack(scenario, self.settings)
        self.solver = self.planning.make_solver(self.settings.solver)
        self.loop = ClosedLoop(scenario, self.settings, self.planning)
        self.monitor = PlantMonitor(scenario, self.planning)

    def run(self, progress: Progress | None = None) -> Trajectory:
        """Hold the grasp, then run Algorithm 2 until the object reaches its goal.

        Args:
            progress: Called after each iteration (for a progress bar).

        Returns:
            The trajectory record, from the end of the hold;
            ``extras["converged"]`` tells whether the object reached the goal
            within the scenario's tolerance, ``extras["hold"]`` what the hold did.
        """
        scenario, settings = self.scenario, self.settings
        system = scenario.system
        model = system.model
        dt = settings.dt
        self.planning.reset()
        self.solver.reset()
        self.loop.reset()
        held = self.loop.hold(scenario.q0, settings.hold_time)
        q, v, lam = held.q, held.v, held.lam
        configuration = system.configuration(q)
        recorder = self.monitor.recorder(settings.max_iterations)
        converged = False
        clock = time.perf_counter
        error: hqp.SolverError | None = None
        k = 0
        for k in range(settings.max_iterations):
            start = clock()
            # Lines 1 and 7: evaluate E(q_c); while E(q_c) >= tol.
            if self.planning.arrived(q):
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
                solution = solve_stack(settings.solver, self.solver, stack)
            except hqp.SolverError as failure:
                error = failure
                break
            v_d = solution.x
            # Line 3: q_c^d = q_c + qdot_c^d dt, on the manifold.
            q_d = pin.integrate(model, q, v_d * dt)
            solved = clock()
            # Lines 4-5: per arm, the controller's torques from its slices of the
            # state, the desired state and the forces. The measured lambda is the
            # one the dynamics gave at the previous step (a force sensor's
            # reading); line 6: Eq. 12 gives the real motion and the new forces.
            step = self.loop.step(q, v, lam, q_d, v_d, lam_d, contact_jacobian)
            plant = step.plant
            self.monitor.record_step(
                recorder, k, configuration, v, q_d, v_d, lam_d, normal_matrix, plant,
                self.monitor.contact_error_from_rows(stack.levels[0]), solution.residuals,
                (built - start, solved - built, step.controller_time, step.dynamics_time),
                self.planning.waypoint,
            )
            # Line 7: the new state, fed back to the planner.
            q, v, lam = plant.q, plant.v, plant.lam
            if progress is not None:
                progress(k + 1, settings.max_iterations, float(recorder.object_error[k, 0]))
            recorder.iteration_time[k] = clock() - start
        else:
            k = settings.max_iterations
            converged = self.planning.arrived(q)
        configuration.update(q)
        self.monitor.record_final(recorder, k, configuration, v, self.planning.waypoint)
        extras = {
            "converged": converged,
            "scenario": scenario.name,
            "solver": settings.solver,
            "hold": {"steps": held.steps, "min_normal_force": held.min_normal_force},
        }
        if error is not None:
            extras["solver_error"] = str(error)
        return recorder.finish(self.method, dt, extras)
