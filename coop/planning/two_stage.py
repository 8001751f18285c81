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

import time
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pinocchio as pin

import hqp
from coop._checks import is_count
from coop.exceptions import PlannerError
from coop.planning.closed_loop import ClosedLoop
from coop.planning.iterative import Progress
from coop.planning.metrics import CLOSURE_LOSS
from coop.planning.recording import PlantMonitor
from coop.planning.scenario import Scenario
from coop.planning.stack import (
    PlannerSettings,
    PlanningStack,
    solve_stack,
)
from coop.planning.trajectory import Trajectory, TrajectoryRecorder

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
            ``"joint_limit"`` or ``"goal_missed"``.
        violation_time: Time of the violation [s], or ``None``.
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
            The kinematic trajectory (``q``, ``v``; no forces).
        """
        scenario, settings = self.scenario, self.settings
        system = scenario.system
        name = self.kinematic_solver
        solver = self.planning.make_solver(name)
        configuration = system.configuration(q_start)
        if v_start is None:
            self.planning.reset()
        else:
            self.planning.continue_from(configuration, v_start, waypoint)
        recorder = self.monitor.recorder(budget)
        q = np.array(q_start, dtype=float)
        clock = time.perf_counter
        reached = False
        k = 0
        for k in range(budget):
            if self.planning.arrived(q):
                reached = True
                break
            if k:
                configuration.update(q)
            start = clock()
            stack = self.planning.build(configuration)
            built = clock()
            solution = solve_stack(name, solver, stack)
            solved = clock()
            recorder.t[k] = k * settings.dt
            recorder.q[k], recorder.v[k] = q, solution.x
            recorder.level_residuals[k] = solution.residuals[: len(self.planning.level_names)]
            recorder.waypoint[k] = self.planning.waypoint
            recorder.timings[k] = (built - start, solved - built, 0.0, 0.0)
            recorder.iteration_time[k] = solved - start
            self.monitor.record_state(
                recorder, k, configuration, self.monitor.contact_error_from_rows(stack.levels[0])
            )
            q = pin.integrate(system.model, q, solution.x * settings.dt)
        else:
            k = budget
            reached = self.planning.arrived(q)
        configuration.update(q)
        # A kinematic plan ends where it stops: no velocity after the last step.
        self.monitor.record_final(recorder, k, configuration, np.zeros(system.nv),
                                  self.planning.waypoint)
        return recorder.finish("kinematic", settings.dt, {"converged": reached})

    # -- stage 2 ----------------------------------------------------------------

    def run(self, progress: Progress | None = None) -> TwoStageResult:
        """Hold the grasp, then plan and execute, round after round.

        Args:
            progress: Called after each executed step (for a progress bar).

        Returns:
            The joined executed trajectory, the rounds and the plans.
        """
        scenario, settings = self.scenario, self.settings
        system = scenario.system
        budget = self.budget_factor * settings.max_iterations
        self.loop.reset()
        held = self.loop.hold(scenario.q0, settings.hold_time)
        q, v, lam = held.q, held.v, held.lam
        recorder = self.monitor.recorder(budget)
        configuration = system.configuration(q)
        rounds: list[Round] = []
        plans: list[Trajectory] = []
        row = 0
        clock = time.perf_counter
        for index in range(self.max_rounds):
            if row >= budget:
                break
            planning_start = clock()
            if index == 0:
                plan = self.plan(q, budget - row)
            else:
                plan = self.plan(q, budget - row, v, int(recorder.waypoint[row - 1]))
            planning_time = clock() - planning_start
            plans.append(plan)
            execution_start = clock()
            start_row = row
            violation = None
            for j in range(plan.iterations):
                start = clock()
                if row:
                    configuration.update(q)
                jacobian = system.contact_jacobian(configuration)
                lam_d, normal_matrix = self.planning.force_reference(configuration, jacobian)
                built = clock()
                # Open execution: the plan's next configuration and its velocity.
                q_d, v_d = plan.q[j + 1], plan.v[j]
                step = self.loop.step(q, v, lam, q_d, v_d, lam_d, jacobian)
                plant = step.plant
                self.monitor.record_step(
                    recorder, row, configuration, v, q_d, v_d, lam_d, normal_matrix, plant,
                    self.monitor.contact_error_at(configuration), plan.level_residuals[j],
                    (built - start, 0.0, step.controller_time, step.dynamics_time),
                    int(plan.waypoint[j]),
                )
                recorder.iteration_time[row] = clock() - start
                violation = self._violation(recorder, row)
                q, v, lam = plant.q, plant.v, plant.lam
                row += 1
                if progress is not None:
                    progress(row, budget, float(recorder.object_error[row - 1, 0]))
                if violation is not None:
                    break
            configuration.update(q)
            position = self.monitor.object_error(q)[0]
            if violation is None and not self.planning.arrived(q):
                violation = "goal_missed"
            rounds.append(
                Round(
                    index=index,
                    start_time=start_row * settings.dt,
                    planned_iterations=plan.iterations,
                    planning_time_s=planning_time,
                    plan_reached_goal=bool(plan.extras["converged"]),
                    plan_min_distance_m=float(np.nanmin(plan.min_distance)),
                    plan_max_closure_error_m=float(np.nanmax(plan.closure_error)),
                    executed_iterations=row - start_row,
                    execution_time_s=clock() - execution_start,
                    violation=violation,
                    violation_time=None if violation is None else (row - 1) * settings.dt,
                    final_position_error_m=float(position),
                )
            )
            if violation is None:
                break
        final_waypoint = int(recorder.waypoint[row - 1]) if row else 0
        self.monitor.record_final(recorder, row, configuration, v, final_waypoint)
        converged = rounds[-1].violation is None if rounds else False
        extras = {
            "converged": converged and self.planning.arrived(q),
            "scenario": scenario.name,
            "kinematic_solver": self.kinematic_solver,
            "rounds": [r.__dict__ for r in rounds],
            "planning_time_s": sum(r.planning_time_s for r in rounds),
            "planned_iterations": sum(r.planned_iterations for r in rounds),
            "hold": {"steps": held.steps, "min_normal_force": held.min_normal_force},
        }
        trajectory = recorder.finish(self.method, settings.dt, extras)
        return TwoStageResult(trajectory, tuple(rounds), tuple(plans))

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
