"""How a planner run ends: its status and failure cause, and the rows kept up to a failure."""

from dataclasses import replace

import numpy as np
import pinocchio as pin
import pytest

import hqp
from coop.planning.iterative import IterativePlanner
from coop.planning.metrics import compute_metrics
from coop.planning.settings import PlannerSettings
from coop.planning.two_stage import TwoStagePlanner


@pytest.fixture(scope="module")
def short(two_panda):
    """two_panda with a goal 3 cm up and a budget of 8 iterations: a run that stops short."""
    start = two_panda.system.object_placement(two_panda.q0)
    goal = pin.SE3(start.rotation, start.translation + np.array([0.0, 0.0, 0.03]))
    return replace(two_panda, object_goal=goal, via_points=(), max_iterations=8)


class FailingSolver:
    """Delegates to ``solver`` and raises a SolverError at call ``fail_at`` (from 0)."""

    def __init__(self, solver: hqp.HierarchicalSolver, fail_at: int) -> None:
        self.solver, self.fail_at, self.calls = solver, fail_at, 0

    def __getattr__(self, name: str):
        return getattr(self.solver, name)

    def solve(self, stack):
        self.calls += 1
        if self.calls - 1 == self.fail_at:
            raise hqp.SolverError(
                "the test's backend gave up", level=1, status="test", solver="test"
            )
        return self.solver.solve(stack)


def interrupt_after(count: int):
    def progress(done: int, total: int, error: float) -> None:
        if done == count:
            raise KeyboardInterrupt

    return progress


def test_a_budget_spent_is_not_converged_with_its_cause(short):
    run = IterativePlanner(short).run()
    assert run.status == "not_converged" and run.iterations == 8
    assert "budget of 8 iterations" in run.failure_cause and "mm from its goal" in run.failure_cause
    metrics = compute_metrics(run)
    assert (metrics.status, metrics.failure_cause) == (run.status, run.failure_cause)
    assert metrics.hold_min_normal_force_N == run.extras["hold"]["min_normal_force"] > 0.0


def test_a_solver_error_keeps_the_rows_before_it(short):
    planner = IterativePlanner(short)
    planner.solver = FailingSolver(planner.solver, fail_at=3)
    run = planner.run()
    assert run.status == "solver_error" and planner.last_run is run
    assert run.iterations == 3 and len(run) == 4  # three iterations and the state they left
    assert run.failure_cause.startswith("iteration 3: SolverError: the test's backend gave up")
    assert run.extras["solver_error"] == run.failure_cause and not run.extras["converged"]
    # The rows kept are those of a run that was not stopped.
    reference = IterativePlanner(short, PlannerSettings(max_iterations=3)).run()
    np.testing.assert_array_equal(run.q, reference.q)
    np.testing.assert_array_equal(run.tau, reference.tau, strict=True)
    metrics = compute_metrics(run).as_dict()
    assert metrics["status"] == "solver_error" and "SolverError" in metrics["failure_cause"]
    assert metrics["iterations"] == 3


def test_a_step_too_large_for_the_plant_is_reported_not_raised(two_panda):
    """dt = 0.1 s: the state after one step is one the plant or the solver refuses."""
    settings = PlannerSettings(dt=0.1, max_iterations=50, solver="daqp-hierarchical")
    run = IterativePlanner(two_panda, settings).run()
    assert run.status in ("solver_error", "step_error"), run.failure_cause
    assert 1 <= run.iterations < 50 and len(run) == run.iterations + 1
    assert np.isfinite(run.q).all() and np.isfinite(run.tau[:-1]).all()  # last: no command
    assert run.failure_cause.startswith(f"iteration {run.iterations}: ")
    assert compute_metrics(run).status == run.status


def test_an_interrupted_run_keeps_its_rows_and_raises_again(short):
    planner = IterativePlanner(short)
    with pytest.raises(KeyboardInterrupt):
        planner.run(progress=interrupt_after(5))
    run = planner.last_run
    assert run is not None and run.status == "interrupted"
    assert run.failure_cause.startswith("iteration 5: KeyboardInterrupt")
    assert run.iterations == 5 and len(run) == 6
    reference = IterativePlanner(short, PlannerSettings(max_iterations=5)).run()
    np.testing.assert_array_equal(run.q, reference.q)
    np.testing.assert_array_equal(run.lam, reference.lam, strict=True)
    assert compute_metrics(run).status == "interrupted"


def test_an_interrupted_two_stage_run_keeps_its_rows(short):
    planner = TwoStagePlanner(short, max_rounds=1)
    with pytest.raises(KeyboardInterrupt):
        planner.run(progress=interrupt_after(4))
    result = planner.last_run
    assert result is not None and result.trajectory.status == "interrupted"
    assert result.trajectory.iterations == 4 and len(result.trajectory) == 5
    assert [r.violation for r in result.rounds] == ["interrupted"]
    assert result.rounds[0].executed_iterations == 4
    np.testing.assert_array_equal(result.trajectory.q_d[:4], result.plans[0].q[1:5])


def test_a_two_stage_plan_the_solver_fails_on_ends_the_run(short, monkeypatch):
    planner = TwoStagePlanner(short)
    make_solver = planner.planning.make_solver
    monkeypatch.setattr(
        planner.planning, "make_solver", lambda name: FailingSolver(make_solver(name), 2)
    )
    result = planner.run()
    trajectory, (plan,) = result.trajectory, result.plans
    assert plan.status == "solver_error" and plan.iterations == 2
    assert plan.failure_cause.startswith("plan step 2: SolverError")
    assert trajectory.status == "solver_error" and trajectory.iterations == 0
    assert trajectory.failure_cause.startswith("round 0, plan step 2: SolverError")
    assert [r.violation for r in result.rounds] == ["solver_error"]
    assert not trajectory.extras["converged"]
    assert compute_metrics(trajectory).status == "solver_error"



def test_a_bug_in_a_run_is_raised_again_with_its_rows_kept(short):
    def broken(done: int, total: int, error: float) -> None:
        if done == 2:
            raise RuntimeError("the test's progress bar is broken")

    planner = IterativePlanner(short)
    with pytest.raises(RuntimeError, match="progress bar is broken"):
        planner.run(progress=broken)
    run = planner.last_run
    assert run.status == "error" and run.iterations == 2
    assert run.failure_cause == "iteration 2: RuntimeError: the test's progress bar is broken"


def test_a_sigint_is_an_interrupt_with_the_rows_kept(short):
    import signal

    # Python's own handler, as in a terminal: a shell starts background jobs (a CI runner's
    # too) with SIGINT ignored, and Python then installs none.
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)

    def sigint(done: int, total: int, error: float) -> None:
        if done == 3:
            signal.raise_signal(signal.SIGINT)

    planner = IterativePlanner(short)
    try:
        with pytest.raises(KeyboardInterrupt):
            planner.run(progress=sigint)
    finally:
        signal.signal(signal.SIGINT, previous)
    assert planner.last_run.status == "interrupted" and planner.last_run.iterations == 3
