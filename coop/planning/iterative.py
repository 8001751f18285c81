"""Algorithm 2 of the paper: simultaneous local motion planning and control.

At each iteration the task-priority stack gives the next desired velocity of
the whole system, one force-motion controller per arm turns it into torques,
the constrained dynamics give the real motion and contact forces, and the real
state is fed back to the planner (Section IV.B).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

import hqp
from coop.planning.closed_loop import ClosedLoop, LoopReference, LoopStep, PlantState
from coop.planning.recording import PlantMonitor, StepRecord, TrajectoryRecorder
from coop.planning.scenario import Scenario
from coop.planning.settings import PlannerSettings
from coop.planning.stack import PlanningStack, PlanStep
from coop.planning.trajectory import RunStop, Stopwatch, Trajectory

Progress = Callable[[int, int, float], None]
"""Called as ``progress(iteration, max_iterations, object_position_error)``."""


class _LoopEnd(NamedTuple):
    """Where Algorithm 2's loop stopped: its row, the state there, and why."""

    row: int
    state: PlantState
    converged: bool
    stop: RunStop | None


class IterativePlanner:
    """Algorithm 2: the planner, the controllers and the plant in one loop.

    Attributes:
        scenario: The problem (system, start, goal and via points, forces).
        settings: Resolved settings.
        planning: The task stack of Section IV.A.
        solver: The hqp backend (stateful: warm-started across iterations).
        loop: The controllers and the plant.
        monitor: What is recorded about each state.
        last_run: The record of the last :meth:`run`, kept also when an interrupt or an
            error stopped it (``None`` before the first run).
    """

    method = "iterative"

    def __init__(self, scenario: Scenario, settings: PlannerSettings | None = None) -> None:
        self.scenario = scenario
        self.settings = (settings or PlannerSettings()).resolved(scenario)
        self.planning = PlanningStack(scenario, self.settings)
        self.solver = self.planning.make_solver(self.settings.solver)
        self.loop = ClosedLoop(scenario, self.settings, self.planning)
        self.monitor = PlantMonitor(scenario, self.planning)
        self.last_run: Trajectory | None = None

    def run(self, progress: Progress | None = None) -> Trajectory:
        """Hold the grasp, then run Algorithm 2 until the object reaches its goal.

        Args:
            progress: Called after each iteration (for a progress bar).

        Returns:
            The trajectory record, from the end of the hold, also left in
            :attr:`last_run`. Its ``status`` (:data:`~coop.planning.trajectory.RUN_STATUSES`)
            says how the run ended: ``"converged"`` (the object within the scenario's
            tolerance of its goal, also ``extras["converged"]``), ``"not_converged"`` (the
            budget spent), ``"solver_error"`` (a stack could not be solved) or
            ``"step_error"`` (the controller or the plant refused a state); its
            ``failure_cause`` says why in words (also ``extras["solver_error"]`` for a
            solver error). The rows up to a failure are kept. ``extras["hold"]`` says what
            the hold did.

        Raises:
            KeyboardInterrupt: The run was interrupted; :attr:`last_run` holds the rows up
                to the interrupt, with ``status="interrupted"``. Any other exception of an
                iteration (a bug) is raised likewise, after the rows are kept
                (``status="error"``). During the hold, before the first row, nothing is
                kept (:attr:`last_run` stays ``None``).
        """
        scenario, settings = self.scenario, self.settings
        self.last_run = None
        self.planning.reset()
        self.solver.reset()
        self.loop.reset()
        held = self.loop.hold(scenario.q0, settings.hold_time)
        # With the velocity: the planner's kinematics also serve the plant's step.
        configuration = scenario.system.configuration(held.q, held.v)
        recorder = self.monitor.recorder(settings.max_iterations)
        end = self._loop(held.state, configuration, recorder, progress)
        configuration.update(end.state.q)
        recorder.record_final(end.row, configuration, end.state.v, self.planning.waypoint)
        extras = {
            "converged": end.converged,
            "scenario": scenario.name,
            "solver": settings.solver,
            "hold": {"steps": held.steps, "min_normal_force": held.min_normal_force},
        }
        status, cause = self._outcome(end, recorder)
        if status == "solver_error":
            extras["solver_error"] = cause
        self.last_run = recorder.finish(self.method, settings.dt, extras, status, cause)
        if end.stop is not None and end.stop.raised is not None:
            raise end.stop.raised
        return self.last_run

    def _outcome(self, end: _LoopEnd, recorder: TrajectoryRecorder) -> tuple[str, str]:
        """The run's status and failure cause, from how its loop ended."""
        if end.stop is not None:
            return end.stop.status, end.stop.failure_cause
        if end.converged:
            return "converged", ""
        distance = float(recorder.object_error[end.row, 0])  # the final row's; NaN: no object
        left = "" if np.isnan(distance) else f", the object {1e3 * distance:.1f} mm from its goal"
        return "not_converged", f"the budget of {end.row} iterations was spent{left}"

    def _loop(
        self,
        state: PlantState,
        configuration: hqp.Configuration,
        recorder: TrajectoryRecorder,
        progress: Progress | None,
    ) -> _LoopEnd:
        """Algorithm 2's loop from ``state``: one recorded row per iteration.

        It stops when the object arrives, when the budget is spent, or when an
        iteration raises (a solver error, a refused state, an interrupt): the state and
        row where that happened are kept, with the reason.
        """
        planning, budget = self.planning, self.settings.max_iterations
        watch = Stopwatch()  # each iteration's stages; restarted at its end
        row = 0
        try:
            # Lines 1 and 7: evaluate E(q_c); while E(q_c) >= tol (and within the budget).
            while not (converged := planning.arrived(state.q)) and row < budget:
                if row:
                    configuration.update(state.q, state.v)
                # Lines 2-3: qdot_c^d from the stack (the HQP in place of Algorithm 1);
                # q_c^d = q_c + qdot_c^d dt, on the manifold.
                plan = planning.plan(configuration, self.solver, watch, velocity=state.v)
                # Lines 4-6: per arm, Eq. 13's torques from its slices of the state, the
                # desired state and the forces (the measured lambda is the one the
                # dynamics gave at the previous step, a force sensor's reading); Eq. 12
                # gives the real motion and the new forces.
                desired = _TUPLE_NEW(LoopReference, (plan.q_d, plan.v_d, plan.lam_d))
                step = self.loop.step(state, desired, plan.contact_jacobian, configuration)
                recorder.record(row, self._record(configuration, state, plan, step))
                # Line 7: the new state, fed back to the planner.
                recorder.iteration_time[row] = watch.total()
                state, row = step.state, row + 1
                if progress is not None:
                    progress(row, budget, float(recorder.object_error[row - 1, 0]))
                watch.restart()
        except BaseException as error:  # kept with the rows; run() says or raises it
            return _LoopEnd(row, state, False, RunStop.of(error, f"iteration {row}"))
        return _LoopEnd(row, state, converged, None)

    def _record(
        self,
        configuration: hqp.Configuration,
        state: PlantState,
        plan: PlanStep,
        step: LoopStep,
    ) -> StepRecord:
        """The row of one iteration: the state at its start, the plan, the plant's answer."""
        timings = (plan.build_time, plan.solve_time, step.controller_time, step.dynamics_time)
        # StepRecord's fields in order (tuple.__new__: the NamedTuple's __new__ is a Python
        # call on top of it).
        return _TUPLE_NEW(StepRecord, (
            configuration, state.v, plan.phi, plan.residuals, self.planning.waypoint, timings,
            plan.q_d, plan.v_d, plan.lam_d, plan.normal_matrix, step.plant,
        ))  # fmt: skip


_TUPLE_NEW = tuple.__new__
