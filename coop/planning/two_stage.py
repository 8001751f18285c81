"""The two-stage baseline the paper compares with (Section V).

Stage 1 plans the whole motion kinematically with the same stack (by
default the paper's Algorithm 1 with damping, inequalities handled by an
active set); stage 2 executes it through the same controllers and dynamics,
without replanning. Execution can break constraints the kinematic plan kept
(residual collisions, lost contacts), so the strategy iterates: from the
executed state where the first violation happened, it plans again and
executes again, up to a number of rounds.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

import hqp
from coop._checks import is_count
from coop.exceptions import PlannerError
from coop.planning.closed_loop import ClosedLoop, HoldResult, LoopReference, PlantState
from coop.planning.iterative import Progress
from coop.planning.metrics import CLOSURE_LOSS
from coop.planning.recording import PlantMonitor, StepRecord, TrajectoryRecorder
from coop.planning.scenario import Scenario
from coop.planning.settings import PlannerSettings
from coop.planning.stack import PlanningStack
from coop.planning.trajectory import RunStop, Stopwatch, Trajectory

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Round:
    """One plan-then-execute round.

    Attributes:
        index: Round number, from 0.
        start_time: Time of the executed state the round planned from [s].
        planned_iterations: Steps of the kinematic plan.
        planning_time_s: Wall time of stage 1 [s].
        plan_reached_goal: Whether the kinematic plan ends at the goal.
        plan_min_distance_m: Smallest pair distance along the plan [m].
        plan_max_closure_error_m: Largest contact closure error along the plan [m].
        executed_iterations: Steps executed before the round ended.
        execution_time_s: Wall time of stage 2 [s].
        violation: ``None``, or what ended it: ``"collision"``, ``"contact_loss"``,
            ``"joint_limit"`` or ``"goal_missed"``; ``"solver_error"`` (its plan could not
            be solved, nothing executed), ``"step_error"``, ``"interrupted"`` or ``"error"``
            when the run stopped there (:attr:`Trajectory.status`).
        violation_time: Time of the violation [s] (of the step a stop interrupted), or
            ``None``.
        final_position_error_m: Object's distance to the goal at the round's end [m].
    """

    index: int
    start_time: float
    planned_iterations: int
    planning_time_s: float
    plan_reached_goal: bool
    plan_min_distance_m: float
    plan_max_closure_error_m: float
    executed_iterations: int
    execution_time_s: float
    violation: str | None
    violation_time: float | None
    final_position_error_m: float


class _Execution(NamedTuple):
    """Where a round's execution stopped: the state there, the next row, what ended it."""

    state: PlantState
    row: int
    violation: str | None
    stop: RunStop | None = None


@dataclass(frozen=True, eq=False)
class TwoStageResult:
    """The executed motion of every round, joined, and the rounds.

    Attributes:
        trajectory: The executed trajectory (method ``"two_stage"``).
        rounds: One :class:`Round` per round.
        plans: The kinematic plan of each round (method ``"kinematic"``).
    """

    trajectory: Trajectory
    rounds: tuple[Round, ...]
    plans: tuple[Trajectory, ...]


class TwoStagePlanner:
    """Kinematic plan, then open execution, repeated from the first violation.

    Attributes:
        scenario: The problem.
        settings: Resolved settings (the same as the iterative planner's).
        kinematic_solver: Backend of stage 1 (``"dls"``: Algorithm 1 with the
            damping of Section IV.C, as the paper; any hqp backend).
        max_rounds: Largest number of rounds.
        budget_factor: The executed steps of all rounds together may reach
            ``budget_factor * settings.max_iterations`` (and a plan as many):
            Algorithm 1 with the paper's damping moves the object slower than
            the HQP, so the baseline gets more steps rather than fail on the
            iterative method's budget.
    """

    method = "two_stage"

    def __init__(
        self,
        scenario: Scenario,
        settings: PlannerSettings | None = None,
        kinematic_solver: str = "dls",
        max_rounds: int = 3,
        budget_factor: int = 3,
    ) -> None:
        if kinematic_solver not in hqp.available_solvers():
            raise PlannerError(
                f"TwoStagePlanner: kinematic_solver={kinematic_solver!r} is not one of "
                f"{hqp.available_solvers()}"
            )
        if not is_count(max_rounds):
            raise PlannerError(f"TwoStagePlanner: max_rounds must be >= 1, got {max_rounds!r}")
        self.scenario = scenario
        self.settings = (settings or PlannerSettings()).resolved(scenario)
        self.kinematic_solver = kinematic_solver
        self.max_rounds = max_rounds
        if not is_count(budget_factor):
            raise PlannerError(
                f"TwoStagePlanner: budget_factor must be an integer >= 1, got {budget_factor!r}"
            )
        self.budget_factor = budget_factor
        self.planning = PlanningStack(scenario, self.settings)
        self.loop = ClosedLoop(scenario, self.settings, self.planning)
        self.monitor = PlantMonitor(scenario, self.planning)
        self.last_run: TwoStageResult | None = None

    # -- stage 1 ----------------------------------------------------------------

    def plan(
        self,
        q_start: Array,
        budget: int,
        v_start: Array | None = None,
        waypoint: int = 0,
    ) -> Trajectory:
        """Stage 1: integrate the stack's velocity kinematically until the goal.

        Args:
            q_start: Configuration to plan from, shape (nq,).
            budget: Largest number of steps.
            v_start: The executed velocity there when replanning, shape (nv,):
                the plan then carries on (from ``waypoint``, with the goal-error
                rate ``J_goal v`` as the last commanded one) instead of starting
                over from the first waypoint at rest.
            waypoint: Waypoint the executed state was heading to (replanning).

        Returns:
            The kinematic trajectory (``q``, ``v``; no forces). A stack the backend
            cannot solve ends it: ``status="solver_error"``, the steps before it kept.
        """
        system = self.scenario.system
        solver = self.planning.make_solver(self.kinematic_solver)
        configuration = system.configuration(q_start)
        if v_start is None:
            self.planning.reset()
        else:
            self.planning.continue_from(configuration, v_start, waypoint)
        recorder = self.monitor.recorder(budget)
        q = np.array(q_start, dtype=float)
        watch = Stopwatch()
        row, reached, failure = 0, False, ""
        try:
            while not (reached := self.planning.arrived(q)) and row < budget:
                watch.restart()
                if row:
                    configuration.update(q)
                step = self.planning.plan(configuration, solver, watch, forces=False)
                timings = (step.build_time, step.solve_time, 0.0, 0.0)
                recorder.record(row, StepRecord(
                    configuration, step.v_d, step.phi, step.residuals, self.planning.waypoint,
                    timings,
                ))
                recorder.iteration_time[row] = watch.total()
                q = step.q_d
                row += 1
        except hqp.SolverError as error:
            failure = RunStop.of(error, f"plan step {row}").failure_cause
        configuration.update(q)
        # A kinematic plan ends where it stops: no velocity after the last step.
        recorder.record_final(row, configuration, np.zeros(system.nv), self.planning.waypoint)
        status = "solver_error" if failure else ("converged" if reached else "not_converged")
        return recorder.finish(
            "kinematic", self.settings.dt, {"converged": reached}, status, failure
        )

    # -- stage 2 ----------------------------------------------------------------

    def run(self, progress: Progress | None = None) -> TwoStageResult:
        """Hold the grasp, then plan and execute, round after round.

        Each round plans from the executed state where the previous one ended
        (heading to the waypoint it was heading to), then executes the plan
        until its end or the first violation.

        Args:
            progress: Called after each executed step (for a progress bar).

        Returns:
            The joined executed trajectory, the rounds and the plans, also left in
            :attr:`last_run`. The trajectory's ``status`` says how the run ended
            (:data:`~coop.planning.trajectory.RUN_STATUSES`), its ``failure_cause`` why:
            ``"solver_error"`` when a plan could not be solved (its round executes nothing;
            the rows before it kept), ``"step_error"`` when the controller or the plant
            refused a state, ``"not_converged"`` when the last round ended by a violation
            or the budget was spent.

        Raises:
            KeyboardInterrupt: The run was interrupted; :attr:`last_run` holds the rows up
                to the interrupt, with ``status="interrupted"``. Any other exception (a
                bug) is raised likewise, after the rows are kept (``status="error"``).
                During the hold, before the first row, nothing is kept (:attr:`last_run`
                stays ``None``).
        """
        scenario, settings = self.scenario, self.settings
        budget = self.budget_factor * settings.max_iterations
        self.last_run = None
        self.loop.reset()
        held = self.loop.hold(scenario.q0, settings.hold_time)
        state = held.state
        recorder = self.monitor.recorder(budget)
        configuration = scenario.system.configuration(state.q)
        rounds: list[Round] = []
        plans: list[Trajectory] = []
        row, stop = 0, None
        for index in range(self.max_rounds):
            if row >= budget:
                break
            watch = Stopwatch()
            try:
                if index == 0:
                    plan = self.plan(state.q, budget - row)
                else:
                    waypoint = int(recorder.waypoint[row - 1])
                    plan = self.plan(state.q, budget - row, state.v, waypoint)
            except BaseException as error:  # kept with the rows; said or raised below
                stop = RunStop.of(error, f"round {index}, planning")
                break
            planning_time = watch.total()
            plans.append(plan)
            watch.restart()
            if plan.status == "solver_error":
                stop = RunStop("solver_error", f"round {index}, {plan.failure_cause}", None)
                execution = _Execution(state, row, None, stop)
            else:
                # The plan's velocity before its first step: at rest in the first round
                # (it plans from rest), the executed one in a replan (it carries on).
                plan_start = state.v if index else np.zeros_like(state.v)
                execution = self._execute(
                    plan, plan_start, state, configuration, recorder, row, budget, progress
                )
            configuration.update(execution.state.q)
            rounds.append(self._round(index, plan, planning_time, row, execution, watch))
            state, row, stop = execution.state, execution.row, execution.stop
            if stop is not None or rounds[-1].violation is None:
                break
        final_waypoint = int(recorder.waypoint[row - 1]) if row else 0
        recorder.record_final(row, configuration, state.v, final_waypoint)
        extras = self._extras(rounds, held, state)
        if stop is not None:
            status, cause = stop.status, stop.failure_cause
            extras["converged"] = False
        elif extras["converged"]:
            status, cause = "converged", ""
        else:
            status, cause = "not_converged", self._shortfall(rounds, row, budget)
        trajectory = recorder.finish(self.method, settings.dt, extras, status, cause)
        self.last_run = TwoStageResult(trajectory, tuple(rounds), tuple(plans))
        if stop is not None and stop.raised is not None:
            raise stop.raised
        return self.last_run

    def _execute(
        self,
        plan: Trajectory,
        plan_start: Array,
        state: PlantState,
        configuration: hqp.Configuration,
        recorder: TrajectoryRecorder,
        row: int,
        budget: int,
        progress: Progress | None,
    ) -> _Execution:
        """Stage 2: the plan's states as the controllers' references, open loop.

        From ``state`` (recorded from row ``row``) until the plan's end or the
        first executed row that breaks a constraint (:meth:`_violation`). The force
        reference's object acceleration is the plan's own, the change of its commanded
        velocity from ``plan_start`` (the velocity it was planned from, shape (nv,)) on, not
        a difference with the measured velocity (which would turn the hold's residual
        motion, divided by ``dt``, into a commanded acceleration).
        """
        system = self.scenario.system
        planning = self.planning
        watch = Stopwatch()
        violation = None
        planning.start_motion_from(plan_start)
        try:
            for j in range(plan.iterations):
                watch.restart()
                if row:
                    configuration.update(state.q)
                jacobian = system.contact_jacobian(configuration)
                lam_d, normal_matrix = planning.force_reference(
                    configuration, jacobian, velocity=state.v,
                    object_acceleration=planning.commanded_object_acceleration(plan.v[j]),
                )
                build_time = watch.lap()
                # Open execution: the plan's next configuration and its velocity.
                desired = LoopReference(plan.q[j + 1], plan.v[j], lam_d)
                step = self.loop.step(state, desired, jacobian)
                recorder.record(row, StepRecord(
                    configuration, state.v, self.monitor.contact_error_at(configuration),
                    plan.level_residuals[j], int(plan.waypoint[j]),
                    (build_time, 0.0, step.controller_time, step.dynamics_time),
                    desired.q_d, desired.v_d, lam_d, normal_matrix, step.plant,
                ))
                recorder.iteration_time[row] = watch.total()
                violation = self._violation(recorder, row)
                state, row = step.state, row + 1
                if progress is not None:
                    progress(row, budget, float(recorder.object_error[row - 1, 0]))
                if violation is not None:
                    break
        except BaseException as error:  # kept with the rows; run() says or raises it
            return _Execution(state, row, None, RunStop.of(error, f"executed step {row}"))
        return _Execution(state, row, violation)

    def _round(
        self,
        index: int,
        plan: Trajectory,
        planning_time: float,
        start_row: int,
        execution: _Execution,
        execution_watch: Stopwatch,
    ) -> Round:
        """Round ``index`` from its plan and its execution (the configuration updated).

        An execution that ends without a violation but short of the goal is
        ``"goal_missed"``; one that a stop ended has the stop's status.
        """
        dt = self.settings.dt
        q = execution.state.q
        position = self.monitor.object_error(q)[0]
        violation, last_row = execution.violation, execution.row - 1
        if execution.stop is not None:
            violation, last_row = execution.stop.status, execution.row
        elif violation is None and not self.planning.arrived(q):
            violation = "goal_missed"
        return Round(
            index=index,
            start_time=start_row * dt,
            planned_iterations=plan.iterations,
            planning_time_s=planning_time,
            plan_reached_goal=bool(plan.extras["converged"]),
            plan_min_distance_m=float(np.nanmin(plan.min_distance)),
            plan_max_closure_error_m=float(np.nanmax(plan.closure_error)),
            executed_iterations=execution.row - start_row,
            execution_time_s=execution_watch.total(),
            violation=violation,
            violation_time=None if violation is None else last_row * dt,
            final_position_error_m=float(position),
        )

    def _shortfall(self, rounds: list[Round], row: int, budget: int) -> str:
        """Why a run that was not stopped did not converge, in words."""
        if row >= budget:
            return f"the budget of {budget} executed steps was spent in {len(rounds)} round(s)"
        last = rounds[-1]
        return (
            f"round {last.index} (of at most {self.max_rounds}) ended by {last.violation}, "
            f"the object {1e3 * last.final_position_error_m:.1f} mm from its goal"
        )

    def _extras(self, rounds: list[Round], held: HoldResult, state: PlantState) -> dict:
        """The executed trajectory's ``extras``: convergence, the rounds, the hold."""
        converged = rounds[-1].violation is None if rounds else False
        return {
            "converged": converged and self.planning.arrived(state.q),
            "scenario": self.scenario.name,
            "kinematic_solver": self.kinematic_solver,
            "rounds": [r.__dict__ for r in rounds],
            "planning_time_s": sum(r.planning_time_s for r in rounds),
            "planned_iterations": sum(r.planned_iterations for r in rounds),
            "hold": {"steps": held.steps, "min_normal_force": held.min_normal_force},
        }

    # -- checks -------------------------------------------------------------------

    @staticmethod
    def _violation(recorder: TrajectoryRecorder, row: int) -> str | None:
        if recorder.min_distance[row] < 0.0:
            return "collision"
        forces = recorder.normal_force[row]
        closure = recorder.closure_error[row]
        if forces.size and (forces.min() < 0.0 or closure.max() > CLOSURE_LOSS):
            return "contact_loss"
        if recorder.joint_limit_excess[row] > 0.0:
            return "joint_limit"
        return None
