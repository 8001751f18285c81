"""Algorithm 2 and the two-stage baseline: short runs, the acceptance runs, bad input."""

from dataclasses import replace

import numpy as np
import pinocchio as pin
import pytest

import coop
import hqp
from coop.exceptions import PlannerError
from coop.planning.iterative import IterativePlanner
from coop.planning.metrics import compute_metrics
from coop.planning.settings import PlannerSettings
from coop.planning.stack import PlanningStack
from coop.planning.two_stage import TwoStagePlanner
from hqp.solvers.pseudoinverse import PseudoinverseSolver


def test_every_public_name_of_the_planners_is_importable_from_coop():
    import coop.planning

    for name in coop.planning.__all__:
        assert getattr(coop, name) is getattr(coop.planning, name), name
    assert set(coop.planning.__all__) <= set(coop.__all__)


@pytest.fixture(scope="module")
def near_goal(two_panda):
    """two_panda with the goal 2 cm back and 3 cm up, no via point: a short run."""
    start = two_panda.system.object_placement(two_panda.q0)
    goal = pin.SE3(start.rotation, start.translation + np.array([-0.02, 0.0, 0.03]))
    return replace(two_panda, object_goal=goal, via_points=(), max_iterations=3000)


@pytest.fixture(scope="module")
def near_run(near_goal):
    return IterativePlanner(near_goal).run()


def test_iterative_planner_reaches_a_near_goal_keeping_every_constraint(near_goal, near_run):
    metrics = compute_metrics(near_run, near_goal.goal_tolerance)
    assert metrics.converged and near_run.extras["converged"]
    assert metrics.final_position_error_m <= near_goal.goal_tolerance[0]
    assert metrics.collision_steps == 0 and metrics.contact_loss_steps == 0
    assert metrics.max_closure_error_m <= 1e-3
    assert metrics.max_closure_angle_rad <= 1e-3  # the Panda pair's rigid grasps
    assert metrics.max_joint_limit_excess_rad == 0.0
    assert metrics.iterations < near_goal.max_iterations


def test_recorded_forces_and_states_are_the_plants(near_goal, near_run):
    """Replay rows through an independent simulator: same forces, same next state."""
    simulator = coop.Simulator.for_system(near_goal.system)
    for k in (0, near_run.iterations // 2, near_run.iterations - 1):
        step = simulator.step(near_run.q[k], near_run.v[k], near_run.tau[k], near_run.dt)
        np.testing.assert_allclose(step.lam, near_run.lam[k], atol=1e-8)
        np.testing.assert_allclose(step.q, near_run.q[k + 1], atol=1e-12)
        np.testing.assert_allclose(step.v, near_run.v[k + 1], atol=1e-12)


def test_desired_configuration_is_one_step_of_the_stack_velocity(near_goal, near_run):
    """Line 3 of Algorithm 2: q_d = q + qdot_d dt on the manifold."""
    model = near_goal.system.model
    for k in (0, near_run.iterations - 1):
        expected = pin.integrate(model, near_run.q[k], near_run.v_d[k] * near_run.dt)
        np.testing.assert_allclose(near_run.q_d[k], expected, atol=1e-14)


def test_a_plan_step_is_the_stack_solved_at_the_configuration(near_goal):
    """PlanStep against independent evaluations at a perturbed configuration."""
    planner = IterativePlanner(near_goal)
    system, dt = near_goal.system, planner.settings.dt
    rng = np.random.default_rng(5)
    q = pin.integrate(system.model, near_goal.q0, 0.01 * rng.normal(size=system.nv))
    configuration = system.configuration(q)
    step = planner.planning.plan(configuration, planner.solver)
    # Phi from the contact tasks themselves; J_Phi as the plant computes it.
    phi = np.concatenate([task.compute_error(configuration) for task in planner.planning.contacts])
    np.testing.assert_allclose(step.phi, phi, rtol=1e-15, atol=0.0)
    np.testing.assert_array_equal(step.contact_jacobian, system.contact_jacobian(configuration))
    np.testing.assert_array_equal(step.q_d, pin.integrate(system.model, q, step.v_d * dt))
    expected = coop.internal_contact_forces(
        system, configuration, near_goal.contact_force
    ) + coop.load_contact_forces(system, configuration)
    np.testing.assert_allclose(step.lam_d, expected, atol=1e-9)
    normal_matrix = coop.normal_force_matrix(system, configuration)
    np.testing.assert_array_equal(step.normal_matrix, normal_matrix)
    # The same stack (a fresh goal-rate limiter) through a fresh solver of another backend.
    fresh = PlanningStack(near_goal, planner.settings)
    solution = hqp.solve(fresh.build(configuration), solver="daqp-hierarchical")
    np.testing.assert_allclose(step.v_d, solution.x, atol=1e-6)
    np.testing.assert_allclose(step.residuals, solution.residuals, atol=1e-6)
    assert step.build_time > 0.0 and step.solve_time > 0.0


def test_force_reference_is_squeeze_plus_load_at_the_state(near_goal, near_run):
    system = near_goal.system
    k = near_run.iterations // 2
    configuration = system.configuration(near_run.q[k], geometry=False)
    expected = coop.internal_contact_forces(
        system, configuration, near_goal.contact_force
    ) + coop.load_contact_forces(system, configuration)
    np.testing.assert_allclose(near_run.lam_d[k], expected, atol=1e-9)


def test_via_points_are_passed_in_order(two_panda):
    start = two_panda.system.object_placement(two_panda.q0)
    via = pin.SE3(start.rotation, start.translation + np.array([0.0, 0.0, 0.02]))
    goal = pin.SE3(start.rotation, start.translation + np.array([-0.02, 0.0, 0.02]))
    scenario = replace(two_panda, object_goal=goal, via_points=(via,), max_iterations=4000)
    run = IterativePlanner(scenario).run()
    assert run.extras["converged"]
    assert np.all(np.diff(run.waypoint) >= 0) and run.waypoint[0] == 0 and run.waypoint[-1] == 1
    switch = int(np.argmax(run.waypoint == 1))
    passed = scenario.system.object_placement(run.q[switch])
    assert np.linalg.norm(passed.translation - via.translation) <= 0.01


def test_two_stage_plans_then_executes_the_plan(near_goal):
    result = TwoStagePlanner(near_goal, max_rounds=2).run()
    first = result.rounds[0]
    assert first.plan_reached_goal and first.index == 0
    plan, executed = result.plans[0], result.trajectory
    # A kinematic plan's rows hold states and velocities, no commands or forces.
    assert np.isnan(plan.q_d).all() and np.isnan(plan.tau).all() and np.isnan(plan.lam).all()
    assert np.isfinite(plan.v[:-1]).all() and np.isfinite(plan.timings[:-1, :2]).all()
    # Open execution: the desired states are the plan's, row by row.
    for j in (0, first.executed_iterations // 2):
        np.testing.assert_array_equal(executed.q_d[j], plan.q[j + 1])
        np.testing.assert_array_equal(executed.v_d[j], plan.v[j])
    metrics = compute_metrics(executed, near_goal.goal_tolerance)
    if first.violation is None:
        assert metrics.converged and len(result.rounds) == 1
    else:  # a violation starts another round from the executed state
        assert len(result.rounds) == 2
        assert result.rounds[1].start_time == pytest.approx(first.violation_time + executed.dt)


@pytest.mark.parametrize(
    ("settings", "match"),
    [
        (dict(solver="gurobi"), "solver"),
        (dict(goal_gain=0.0), "goal_gain"),
        (dict(max_linear_speed=-1.0), "max_linear_speed"),
        (dict(joint_limit_gain=1.5), "joint_limit_gain"),
        (dict(dt=0.0), "dt"),
        (dict(max_iterations=0), "max_iterations"),
        (dict(hold_time=-0.1), "hold_time"),
        (dict(max_iterations=True), "max_iterations"),
        (dict(collision_rows=2.0), "collision_rows"),
        (dict(via_tolerance=0.01), "via_tolerance"),
        (dict(via_tolerance=(0.01, "5deg")), "via_tolerance"),
        (dict(goal_gain="fast"), "goal_gain"),
        (dict(dt=True), "dt"),
        (dict(dt="0.01"), "dt"),
        (dict(hold_time=False), "hold_time"),
        (dict(joint_limit_gain=True), "joint_limit_gain"),
    ],
)
def test_bad_settings_are_named(settings, match):
    with pytest.raises(PlannerError, match=match):
        PlannerSettings(**settings)


def test_safety_distance_must_be_below_the_influence_distance(near_goal):
    with pytest.raises(PlannerError, match="safety_distance"):
        IterativePlanner(near_goal, PlannerSettings(safety_distance=0.1, influence_distance=0.05))


def test_two_stage_bad_arguments_are_named(near_goal):
    with pytest.raises(PlannerError, match="kinematic_solver"):
        TwoStagePlanner(near_goal, kinematic_solver="nope")
    with pytest.raises(PlannerError, match="max_rounds"):
        TwoStagePlanner(near_goal, max_rounds=0)


@pytest.mark.parametrize("name", ["three_pa10", "two_panda"])
def test_acceptance_algorithm_2_reaches_the_goal_within_5mm_and_2deg(name):
    """Issue 6 acceptance: the paper's experiment and the Panda pair, whole runs."""
    scenario = getattr(coop, name)()
    run = IterativePlanner(scenario).run()
    metrics = compute_metrics(run, (0.005, np.deg2rad(2.0)))
    assert metrics.converged
    assert metrics.collision_steps == 0 and metrics.min_pair_distance_m > 0.0
    assert metrics.contact_loss_steps == 0
    assert metrics.max_closure_error_m <= 1e-3
    assert metrics.max_closure_angle_rad <= 1e-3  # the Panda pair's rigid grasps
    assert metrics.max_joint_limit_excess_rad == 0.0


def test_two_stage_replans_from_the_violation_and_keeps_the_waypoint(two_panda, monkeypatch):
    """A violation past the via point: the next round plans on to the goal, not back."""
    start = two_panda.system.object_placement(two_panda.q0)
    via = pin.SE3(start.rotation, start.translation + np.array([0.0, 0.0, 0.02]))
    goal = pin.SE3(start.rotation, start.translation + np.array([-0.02, 0.0, 0.02]))
    scenario = replace(two_panda, object_goal=goal, via_points=(via,), max_iterations=6000)
    planner = TwoStagePlanner(scenario, max_rounds=3)
    first_plan = planner.plan(scenario.q0, 6000)
    # An executed row well past the via point (1.5 cm, beyond its 1 cm tolerance):
    # a replan that started over would head back to it.
    positions = np.array([scenario.system.object_placement(q).translation for q in first_plan.q])
    far = np.linalg.norm(positions - via.translation, axis=1) > 0.015
    beyond = (first_plan.waypoint == 1) & far
    forced = int(np.argmax(beyond))
    original = TwoStagePlanner._violation

    def violation(recorder, row):
        return "collision" if row == forced else original(recorder, row)

    monkeypatch.setattr(TwoStagePlanner, "_violation", staticmethod(violation))
    result = planner.run()
    assert result.rounds[0].violation == "collision"
    assert result.rounds[0].executed_iterations == forced + 1
    second = result.plans[1]
    assert second.waypoint[0] == result.trajectory.waypoint[forced] == 1
    np.testing.assert_array_equal(second.q[0], result.trajectory.q[forced + 1])
    assert result.rounds[1].violation is None and result.trajectory.extras["converged"]
    # The replan carries on toward the goal: the object never heads back to the via point.
    errors = result.trajectory.object_error[forced + 1 :, 0]
    assert errors[-1] < errors[0]


def test_equality_only_backends_plan_through_the_active_set(near_goal, equality_only_solver):
    settings = PlannerSettings(solver=equality_only_solver, max_iterations=300)
    planner = IterativePlanner(near_goal, settings)
    assert planner.solver.supports_inequalities  # Algorithm 1 with the active set
    run = planner.run()
    metrics = compute_metrics(run)
    assert "solver_error" not in run.extras and metrics.iterations == 300
    assert metrics.contact_loss_steps == 0 and metrics.collision_steps == 0
    assert run.object_error[-1, 0] < run.object_error[0, 0]  # it moves toward the goal


def test_two_stage_budget_is_a_multiple_of_the_iterative_one(near_goal):
    planner = TwoStagePlanner(near_goal, budget_factor=2)
    assert planner.budget_factor == 2
    for bad in (0, True, 2.0):
        with pytest.raises(PlannerError, match="budget_factor"):
            TwoStagePlanner(near_goal, budget_factor=bad)
    # Too short to converge: the executed steps use the larger budget, and no more.
    result = TwoStagePlanner(
        near_goal, PlannerSettings(max_iterations=100), budget_factor=2
    ).run()
    assert not result.trajectory.extras["converged"]
    assert 100 < result.trajectory.iterations <= 200
    assert sum(r.executed_iterations for r in result.rounds) == result.trajectory.iterations


def test_a_continued_plan_starts_from_the_goal_error_rate_of_the_executed_velocity(near_goal):
    """continue_from seeds the goal rows with J_goal v: checked by finite differences."""
    settings = PlannerSettings(max_linear_acceleration=1e-9, max_angular_acceleration=1e-9)
    planning = PlanningStack(near_goal, settings.resolved(near_goal))
    system = near_goal.system
    rng = np.random.default_rng(12)
    q = near_goal.q0
    v = rng.normal(size=system.nv) * 0.01
    configuration = system.configuration(q)
    planning.continue_from(configuration, v, waypoint=0)
    commanded = planning.goal_rows(configuration).b  # the caps keep it where it was seeded
    h = 1e-7
    forward = system.configuration(pin.integrate(system.model, q, v * h))
    backward = system.configuration(pin.integrate(system.model, q, -v * h))
    rate = (planning.goal.compute_error(forward) - planning.goal.compute_error(backward)) / (2 * h)
    np.testing.assert_allclose(commanded, rate, atol=1e-6)
    assert np.linalg.norm(rate) > 1e-3


def test_both_planners_give_dls_the_stacks_per_level_error_gains(near_goal, monkeypatch):
    settings = PlannerSettings(solver="dls")
    iterative = IterativePlanner(near_goal, settings)
    resolved = iterative.settings
    expected = [resolved.contact_gain, np.inf, np.inf, resolved.goal_gain]
    np.testing.assert_array_equal(iterative.solver.error_gain, expected)
    # The two-stage plan: the solver it actually solves with.
    used = []
    original = PseudoinverseSolver.solve

    def spy(solver, stack):
        used.append(solver)
        return original(solver, stack)

    monkeypatch.setattr(PseudoinverseSolver, "solve", spy)
    TwoStagePlanner(near_goal, kinematic_solver="dls").plan(near_goal.q0, 3)
    assert used and all(solver.name == "dls" for solver in used)
    for solver in used:
        np.testing.assert_array_equal(solver.error_gain, expected)


def test_two_stage_execution_feeds_forward_the_plans_own_object_acceleration(
    near_goal, monkeypatch
):
    """The first round's force reference takes the plan's acceleration from rest.

    The object is 30% heavier in the plant than in the model, so the hold ends with the
    object moving; that measured velocity, divided by dt, must not become a commanded
    acceleration (the plan starts from rest). Checked against the finite difference of
    the plan's object velocities, zero before its first step.
    """
    settings = PlannerSettings(
        max_iterations=3000, disturbances=coop.PlantDisturbances(object_mass_factor=1.3)
    )
    planner = TwoStagePlanner(near_goal, settings, max_rounds=1)
    executing, accelerations = [False], []
    original_execute, original_reference = TwoStagePlanner._execute, PlanningStack.force_reference

    def execute(self, *args, **kwargs):
        executing[0] = True
        return original_execute(self, *args, **kwargs)

    def force_reference(self, configuration, contact_jacobian=None, **kwargs):
        if executing[0]:
            accelerations.append(np.array(kwargs["object_acceleration"]))
        return original_reference(self, configuration, contact_jacobian, **kwargs)

    def violation(recorder, row):
        return "collision" if row == 4 else None

    monkeypatch.setattr(TwoStagePlanner, "_execute", execute)
    monkeypatch.setattr(PlanningStack, "force_reference", force_reference)
    monkeypatch.setattr(TwoStagePlanner, "_violation", staticmethod(violation))
    result = planner.run()
    system = near_goal.system
    held_velocity = result.trajectory.v[0][system.object_v]
    assert np.linalg.norm(held_velocity) > 1e-4  # the hold did leave the object moving
    plan_v = result.plans[0].v[:5][:, system.object_v]
    expected = np.diff(np.vstack([np.zeros(6), plan_v]), axis=0) / planner.settings.dt
    np.testing.assert_allclose(np.array(accelerations), expected, rtol=1e-12, atol=1e-12)


def _rate_limited_reference(target, commanded, settings):
    """The goal-rate limiter written out with np.linalg.norm (the definition)."""
    target = target.copy()
    limits = (
        (slice(0, 3), settings.max_linear_speed, settings.max_linear_acceleration),
        (slice(3, 6), settings.max_angular_speed, settings.max_angular_acceleration),
    )
    for part, speed, acceleration in limits:
        norm = float(np.linalg.norm(target[part]))
        if norm > speed:
            target[part] *= speed / norm
        change = target[part] - commanded[part]
        step = float(np.linalg.norm(change))
        largest = acceleration * settings.dt
        if step > largest:
            target[part] = commanded[part] + change * (largest / step)
    return target


@pytest.mark.parametrize("acceleration", [1e-9, 0.05, 1e9])  # always, sometimes, never capped
def test_goal_rows_rate_limiter_equals_its_definition_to_the_last_bit(near_goal, acceleration):
    settings = PlannerSettings(
        max_linear_acceleration=acceleration, max_angular_acceleration=acceleration,
        max_linear_speed=0.02, max_angular_speed=0.05,
    ).resolved(near_goal)
    planning = PlanningStack(near_goal, settings)
    system = near_goal.system
    rng = np.random.default_rng(13)
    commanded = np.zeros(6)
    configuration = system.configuration(near_goal.q0)
    for _ in range(6):
        q = pin.integrate(system.model, near_goal.q0, rng.normal(size=system.nv) * 0.05)
        configuration.update(q)
        rows = planning.goal_rows(configuration)
        error = planning.goal.compute_error(configuration)
        expected = _rate_limited_reference(-settings.goal_gain * error, commanded, settings)
        np.testing.assert_array_equal(rows.b, expected)
        np.testing.assert_array_equal(rows.A, planning.goal.compute_jacobian(configuration))
        commanded = expected


def test_goal_rows_written_in_place_follow_the_checked_rows_to_the_last_bit(near_goal):
    """The StackBuilder's path (the same buffers each step) against goal_rows and the definition.

    Across a reset and a continue_from, which change the commanded rate the in-place
    limiter keeps views of.
    """
    from coop.planning.stack import _GoalRows

    settings = PlannerSettings(
        max_linear_acceleration=0.05, max_angular_acceleration=0.05,
        max_linear_speed=0.02, max_angular_speed=0.05,
    ).resolved(near_goal)
    checked, written = PlanningStack(near_goal, settings), PlanningStack(near_goal, settings)
    rows = _GoalRows(written)
    system = near_goal.system
    A, b = np.full((6, system.nv), np.nan), np.full(6, np.nan)
    rng = np.random.default_rng(14)
    commanded = np.zeros(6)
    configuration = system.configuration(near_goal.q0)
    for k in range(8):
        q = pin.integrate(system.model, near_goal.q0, rng.normal(size=system.nv) * 0.05)
        configuration.update(q)
        if k == 4:
            for planning in (checked, written):
                planning.reset()
            commanded = np.zeros(6)
        if k == 6:
            v = rng.normal(size=system.nv) * 0.01
            for planning in (checked, written):
                planning.continue_from(configuration, v, waypoint=0)
            commanded = checked.goal.compute_jacobian(configuration) @ v
        expected = checked.goal_rows(configuration)
        rows.write_rows(configuration, A, b)
        error = checked.goal.compute_error(configuration)
        definition = _rate_limited_reference(-settings.goal_gain * error, commanded, settings)
        np.testing.assert_array_equal(expected.b, definition)
        np.testing.assert_array_equal(b, expected.b)
        np.testing.assert_array_equal(A, expected.A)
        commanded = definition


# two_panda's first rows have no pair near: the monitor's minima read every pair there
@pytest.mark.parametrize(("name", "share"), [("three_pa10", 0.5), ("two_panda", 1.0)])
def test_deferred_distances_leave_every_recorded_number_unchanged(name, share, monkeypatch):
    """The stack's configuration computes only the broad phase's pairs: the same run."""
    scenario = getattr(coop, name)()
    settings = PlannerSettings(max_iterations=60)
    runs = []  # coal runs, one per pair computed
    compute, compute_every = pin.computeDistance, pin.computeDistances

    def every(model, data):
        runs.append(sum(data.activeCollisionPairs))
        return compute_every(model, data)

    monkeypatch.setattr(pin, "computeDistances", every)
    monkeypatch.setattr(pin, "computeDistance", lambda *a: runs.append(1) or compute(*a))
    deferred = IterativePlanner(scenario, settings).run()
    deferred_runs = sum(runs)
    monkeypatch.setattr(hqp.Configuration, "defer_distances", lambda self, defer=True: None)
    runs.clear()
    eager = IterativePlanner(scenario, settings).run()
    assert deferred_runs <= share * sum(runs)  # the broad phase's pairs, mostly
    for field in ("q", "v", "q_d", "v_d", "lam", "lam_d", "tau", "level_residuals",
                  "min_distance", "min_obstacle_distance", "object_error", "waypoint"):
        np.testing.assert_array_equal(getattr(deferred, field), getattr(eager, field), field)
