"""The scenarios: counts, a valid start, the obstacle geometry that needs a via point, and a
goal the arms can reach while keeping every contact."""

from __future__ import annotations

import dataclasses

import coal
import numpy as np
import pinocchio as pin
import pytest

import coop


def object_clearance(scenario: coop.Scenario, pose: pin.SE3) -> float:
    """Signed distance of the object at ``pose`` to the nearest obstacle, with coal."""
    shape = scenario.system.object.shape
    best = np.inf
    for obstacle in scenario.system.obstacles:
        best = min(
            best,
            coal.distance(
                shape,
                coal.Transform3s(pose.rotation, pose.translation),
                obstacle.shape,
                coal.Transform3s(obstacle.placement.rotation, obstacle.placement.translation),
                coal.DistanceRequest(),
                coal.DistanceResult(),
            ),
        )
    return best


def segment_clearance(scenario: coop.Scenario, a: pin.SE3, b: pin.SE3, n: int = 401) -> float:
    poses = (pin.SE3.Interpolate(a, b, t) for t in np.linspace(0, 1, n))
    return min(object_clearance(scenario, pose) for pose in poses)


def closure_error(system: coop.CooperativeSystem, q: np.ndarray) -> float:
    data = system.model.createData()
    pin.framesForwardKinematics(system.model, data, q)
    worst = 0.0
    for contact in system.contacts:
        tip = data.oMf[system.arms[contact.arm].tip_frame_id]
        point = data.oMf[system.model.getFrameId(contact.frame)]
        if contact.kind == "rigid":
            value = np.linalg.norm(pin.log6(point.actInv(tip)).vector)
        elif contact.kind == "point":
            value = np.linalg.norm(tip.translation - point.translation)
        else:
            normal = point.rotation @ contact.task.normal
            value = abs(normal @ (tip.translation - point.translation))
        worst = max(worst, float(value))
    return worst


def assert_feasible(system: coop.CooperativeSystem, q: np.ndarray) -> None:
    assert closure_error(system, q) <= 1e-8
    for arm in system.arms:
        qa = q[arm.q_indices]
        assert np.all(qa >= arm.lower_limit) and np.all(qa <= arm.upper_limit)
    assert system.compute_distances(q).min() > 0.0


def reach_along(scenario: coop.Scenario, poses: list[pin.SE3]) -> np.ndarray:
    """Solve the grasp at each object pose in turn, warm-started; assert each is feasible."""
    q = scenario.q0.copy()
    for pose in poses:
        q = coop.solve_initial_configuration(
            scenario.system, scenario.system.with_object_placement(q, pose)
        )
        assert_feasible(scenario.system, q)
        assert (scenario.system.object_placement(q).inverse() * pose).isIdentity(1e-12)
    return q


def path(start: pin.SE3, waypoints: tuple[pin.SE3, ...], per_segment: int) -> list[pin.SE3]:
    poses, previous = [], start
    for target in waypoints:
        poses += [pin.SE3.Interpolate(previous, target, t) for t in
                  np.linspace(0, 1, per_segment + 1)[1:]]
        previous = target
    return poses


# --- three_pa10: the paper's experiment ------------------------------------------------------


def test_three_pa10_counts(three_pa10):
    system = three_pa10.system
    assert (system.nv, system.nq) == (27, 28)
    assert len(system.arms) == 3 and system.n_contact_rows == 9
    assert all(c.kind == "point" for c in system.contacts)
    jacobian = system.contact_jacobian(system.configuration(three_pa10.q0))
    assert np.linalg.matrix_rank(jacobian) == 9
    assert np.linalg.matrix_rank(jacobian[:, system.object_v]) == 6  # the box is held
    assert len(system.obstacles) == 1


def test_three_pa10_start_is_valid_and_tight(three_pa10):
    system = three_pa10.system
    assert_feasible(system, three_pa10.q0)
    start = system.object_placement(three_pa10.q0)
    assert (start.inverse() * system.object.placement).isIdentity(1e-12)
    clearance = object_clearance(three_pa10, start)
    assert 0.01 < clearance < 0.05  # a few centimetres under the shelf
    assert system.compute_distances(three_pa10.q0).min() == pytest.approx(clearance, abs=1e-6)


def test_three_pa10_straight_line_collides_but_the_via_point_clears(three_pa10):
    start = three_pa10.system.object.placement
    (via,) = three_pa10.via_points
    goal = three_pa10.object_goal
    assert segment_clearance(three_pa10, start, goal) < 0.0
    assert segment_clearance(three_pa10, start, via) > 0.02
    assert segment_clearance(three_pa10, via, goal) > 0.02
    assert three_pa10.waypoints == (via, goal)
    # the goal is slightly beyond the obstacle: close, but clear
    assert 0.0 < object_clearance(three_pa10, goal) < 0.06


def test_three_pa10_goal_is_reachable_keeping_the_contacts(three_pa10):
    q_goal = reach_along(three_pa10, [three_pa10.via_points[0], three_pa10.object_goal])
    assert three_pa10.system.compute_distances(q_goal).min() > 0.01


def test_three_pa10_arms_can_follow_the_via_path(three_pa10):
    start = three_pa10.system.object.placement
    reach_along(three_pa10, path(start, three_pa10.waypoints, per_segment=4))


def test_three_pa10_forces(three_pa10):
    system = three_pa10.system
    configuration = system.configuration(three_pa10.q0)
    grasp = coop.grasp_matrix(system, configuration)
    np.testing.assert_allclose(grasp @ three_pa10.lambda_d, 0.0, atol=1e-10)
    np.testing.assert_allclose(
        coop.normal_force_matrix(system, configuration) @ three_pa10.lambda_d, 10.0, atol=1e-10
    )
    np.testing.assert_allclose(three_pa10.contact_force, [10.0, 10.0, 10.0])
    weight = system.object.mass * 9.81
    # the contacts lift the object: the forces on the tips sum to its weight downward
    total = sum(three_pa10.lambda_load[c.rows] for c in system.contacts)
    np.testing.assert_allclose(total, [0.0, 0.0, -weight], atol=1e-10)
    np.testing.assert_allclose(
        three_pa10.lambda_reference, three_pa10.lambda_d + three_pa10.lambda_load
    )


def test_three_pa10_squeeze_is_configurable():
    scenario = coop.three_pa10(contact_force=25.0)
    configuration = scenario.system.configuration(scenario.q0)
    normal = coop.normal_force_matrix(scenario.system, configuration)
    np.testing.assert_allclose(normal @ scenario.lambda_d, 25.0, atol=1e-10)


def test_scenario_is_frozen(three_pa10):
    with pytest.raises(dataclasses.FrozenInstanceError):
        three_pa10.dt = 1.0  # type: ignore[misc]
    with pytest.raises(ValueError, match="read-only"):
        three_pa10.q0[0] = 1.0
    assert three_pa10.dt > 0 and three_pa10.max_iterations > 0
    clearance = object_clearance(three_pa10, three_pa10.system.object.placement)
    assert three_pa10.safety_distance < clearance
    assert three_pa10.safety_distance < three_pa10.influence_distance
    assert "shelf" in three_pa10.description and "3.0 kg" in three_pa10.description


# --- two_panda ---------------------------------------------------------------------------------


@pytest.mark.parametrize(("horizontal", "height"), [(0.8, 0.5), (0.6, 0.3), (0.7, 0.7)])
def test_pa10_planar_posture_puts_the_tip_there_with_the_probe_level(horizontal, height):
    q = coop.pa10_planar_posture(horizontal, height)
    model, _ = coop.load_pa10()
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    tip = data.oMf[model.getFrameId("tip")]
    np.testing.assert_allclose(tip.translation, [horizontal, 0.0, height], atol=1e-9)
    # The probe (the tip frame's z axis) points horizontally along the base's +x.
    np.testing.assert_allclose(tip.rotation[:, 2], [1.0, 0.0, 0.0], atol=1e-9)
    assert np.all(q >= model.lowerPositionLimit) and np.all(q <= model.upperPositionLimit)


def test_pa10_planar_posture_out_of_reach_raises():
    with pytest.raises(coop.SystemDefinitionError, match="out of reach"):
        coop.pa10_planar_posture(3.0, 0.5)


def test_two_panda_counts_and_start(two_panda):
    system = two_panda.system
    assert (system.nv, system.nq) == (20, 21)
    assert system.n_contact_rows == 12 and all(c.kind == "rigid" for c in system.contacts)
    jacobian = system.contact_jacobian(system.configuration(two_panda.q0))
    assert np.linalg.matrix_rank(jacobian) == 12
    assert_feasible(system, two_panda.q0)
    assert system.model.names[system.arms[0].joint_ids[0]] == "arm0/panda_joint1"


def test_two_panda_needs_its_via_point(two_panda):
    start = two_panda.system.object.placement
    (via,) = two_panda.via_points
    assert segment_clearance(two_panda, start, two_panda.object_goal) < 0.0
    assert segment_clearance(two_panda, start, via) > 0.01
    assert segment_clearance(two_panda, via, two_panda.object_goal) > 0.01
    assert object_clearance(two_panda, two_panda.object_goal) > 0.0


def test_two_panda_arms_can_follow_the_via_path(two_panda):
    start = two_panda.system.object.placement
    reach_along(two_panda, path(start, two_panda.waypoints, per_segment=3))


def test_two_panda_forces(two_panda):
    system = two_panda.system
    configuration = system.configuration(two_panda.q0)
    grasp = coop.grasp_matrix(system, configuration)
    np.testing.assert_allclose(grasp @ two_panda.lambda_d, 0.0, atol=1e-10)
    np.testing.assert_allclose(
        grasp @ two_panda.lambda_load, coop.object_gravity_wrench(system, configuration), atol=1e-10
    )


# --- pa10_wall ---------------------------------------------------------------------------------


def test_pa10_wall(wall):
    system = wall.system
    assert system.object is None and wall.object_goal is None and wall.waypoints == ()
    assert (system.nq, system.nv) == (7, 7)
    (contact,) = system.contacts
    assert contact.kind == "frictionless" and contact.surface == "obstacle0"
    assert_feasible(system, wall.q0)
    np.testing.assert_allclose(wall.lambda_d, [20.0])
    np.testing.assert_allclose(wall.lambda_load, [0.0])
    world_normal = system.obstacles[0].placement.rotation @ contact.normal
    assert np.linalg.norm(wall.tangent) == pytest.approx(1.0)
    assert abs(wall.tangent @ world_normal) < 1e-12
    # the tip really is on the wall's face
    data = system.model.createData()
    pin.framesForwardKinematics(system.model, data, wall.q0)
    tip = data.oMf[system.arms[0].tip_frame_id].translation
    assert tip[0] == pytest.approx(0.775, abs=1e-8)


@pytest.mark.parametrize("slide", [-0.15, 0.15])
def test_pa10_wall_tip_can_slide_along_the_tangent(wall, slide):
    """A point contact at the slid position on the same face is reachable from q0."""
    obstacle = wall.system.obstacles[0]
    contact = wall.system.contacts[0]
    local_tangent = obstacle.placement.rotation.T @ wall.tangent
    moved = coop.build_system(
        [coop.pa10_arm(wall.system.arms[0].base, wall.system.arms[0].q_ref)],
        contacts=[coop.ContactSpec(0, contact.point + slide * local_tangent, "point",
                                   surface="obstacle0")],
        obstacles=[coop.ObstacleSpec(obstacle.shape, obstacle.placement)],
    )
    q = coop.solve_initial_configuration(moved, wall.q0)
    assert_feasible(moved, q)


# --- feasibility for a planner: a kinematic HQP loop through the waypoints -------------------


def kinematic_plan(scenario: coop.Scenario, steps: int = 1500) -> dict[str, float]:
    """The paper's stack (contacts, joint limits, collision avoidance, object goal) plus a
    posture level, integrated kinematically at 10 x the scenario's dt, through the waypoints.
    """
    import hqp

    system, model = scenario.system, scenario.system.model
    dt = 10 * scenario.dt
    arm_joints = [name for arm in system.arms for name in arm.joint_names]
    contacts = [
        hqp.ContactTask(model, c.task.frame_a, c.task.frame_b, c.kind, c.task.normal, 20.0)
        for c in system.contacts
    ]
    limits = hqp.JointLimits(model, dt=dt, gain=0.5, joints=arm_joints)
    collisions = hqp.CollisionAvoidance(
        model, system.collision_model, safety_distance=scenario.safety_distance,
        influence_distance=scenario.influence_distance, damper_gain=0.2,
    )
    waypoints = list(scenario.waypoints)
    goal = hqp.FrameTask(model, "object", waypoints[0], gain=2.0)
    posture = hqp.PostureTask(model, system.q_reference, gain=0.5, joints=arm_joints)
    backend = hqp.make_solver("proxsuite")
    configuration = system.configuration(scenario.q0)
    reached, worst_distance, worst_closure = 0, np.inf, 0.0
    for _ in range(steps):
        error = goal.compute_error(configuration)
        last = reached == len(waypoints) - 1
        if np.linalg.norm(error[:3]) < (0.002 if last else 0.02):
            reached += 1
            if reached == len(waypoints):
                break
            goal.set_target(waypoints[reached])
        lb, ub = limits.compute_bounds(configuration)
        stack = hqp.build_stack(
            configuration, [contacts, [collisions], [goal], [posture]], lb=lb, ub=ub
        )
        x = backend.solve(stack).x
        configuration.update(pin.integrate(model, configuration.q, x * dt))
        worst_distance = min(worst_distance, system.compute_distances(configuration.q).min())
        worst_closure = max(worst_closure, np.abs(system.contact_error(configuration)).max())
        for arm in system.arms:
            qa = configuration.q[arm.q_indices]
            assert np.all(qa >= arm.lower_limit - 1e-9) and np.all(qa <= arm.upper_limit + 1e-9)
    final = system.object_placement(configuration.q).actInv(scenario.object_goal)
    return {
        "reached": reached,
        "position_error": float(np.linalg.norm(final.translation)),
        "orientation_error": float(np.linalg.norm(pin.log3(final.rotation))),
        "min_distance": float(worst_distance),
        "max_closure": float(worst_closure),
    }


@pytest.mark.parametrize("name", ["three_pa10", "two_panda"])
def test_a_kinematic_plan_reaches_the_goal_through_the_via_point(name, request):
    scenario = request.getfixturevalue(name)
    result = kinematic_plan(scenario)
    assert result["reached"] == len(scenario.waypoints)
    assert result["position_error"] < scenario.goal_tolerance[0]
    assert result["orientation_error"] < scenario.goal_tolerance[1]
    assert result["min_distance"] > 0.5 * scenario.safety_distance
    assert result["max_closure"] < 1e-3


@pytest.mark.parametrize("name", ["three_pa10", "two_panda", "wall"])
def test_holding_still_at_the_start_is_within_the_effort_limits(name, request):
    """Static equilibrium at q0 with lambda_reference: M*0 + g(q) = tau + J^T lambda."""
    scenario = request.getfixturevalue(name)
    system, model = scenario.system, scenario.system.model
    zero = np.zeros(model.nv)
    gravity = pin.rnea(model, model.createData(), scenario.q0, zero, zero)
    jacobian = system.contact_jacobian(system.configuration(scenario.q0))
    tau = gravity - jacobian.T @ scenario.lambda_reference
    if system.object is not None:
        np.testing.assert_allclose(tau[system.object_v], 0.0, atol=1e-9)  # unactuated
    for arm in system.arms:
        assert np.all(np.abs(tau[arm.v_indices]) < 0.6 * arm.effort_limit)


# --- six_pa10: twice the paper's arms ----------------------------------------------------------


@pytest.fixture(scope="module")
def six_pa10() -> coop.Scenario:
    return coop.six_pa10()


def test_six_pa10_counts(six_pa10):
    system = six_pa10.system
    assert (system.nv, system.nq) == (48, 49)
    assert len(system.arms) == 6 and all(c.kind == "point" for c in system.contacts)
    assert system.n_contact_rows == 18
    jacobian = system.contact_jacobian(system.configuration(six_pa10.q0))
    assert np.linalg.matrix_rank(jacobian) == 18
    assert "shelf" in six_pa10.description and "6.0 kg" in six_pa10.description


def test_six_pa10_start_is_valid_and_tight(six_pa10):
    system = six_pa10.system
    assert_feasible(system, six_pa10.q0)
    clearance = object_clearance(six_pa10, system.object_placement(six_pa10.q0))
    assert clearance == pytest.approx(0.03, abs=1e-6)
    assert system.compute_distances(six_pa10.q0).min() == pytest.approx(clearance, abs=1e-6)


def test_six_pa10_straight_line_collides_but_the_via_point_clears(six_pa10):
    start = six_pa10.system.object.placement
    (via,) = six_pa10.via_points
    goal = six_pa10.object_goal
    assert segment_clearance(six_pa10, start, goal) < 0.0
    assert segment_clearance(six_pa10, start, via) > 0.02
    assert segment_clearance(six_pa10, via, goal) > 0.02
    assert 0.0 < object_clearance(six_pa10, goal) < 0.06


def test_six_pa10_forces_hold_the_box(six_pa10):
    system = six_pa10.system
    configuration = system.configuration(six_pa10.q0)
    np.testing.assert_allclose(
        coop.grasp_matrix(system, configuration) @ six_pa10.lambda_d, 0.0, atol=1e-10
    )
    np.testing.assert_allclose(
        coop.normal_force_matrix(system, configuration) @ six_pa10.lambda_d, 10.0, atol=1e-10
    )
    total = sum(six_pa10.lambda_load[c.rows] for c in system.contacts)
    np.testing.assert_allclose(total, [0.0, 0.0, -6.0 * 9.81], atol=1e-10)


def test_six_pa10_arms_can_follow_the_via_path(six_pa10):
    q_goal = reach_along(six_pa10, path(six_pa10.system.object.placement, six_pa10.waypoints, 3))
    assert six_pa10.system.compute_distances(q_goal).min() > 0.01


@pytest.mark.slow
def test_six_pa10_algorithm_2_reaches_the_goal(six_pa10):
    trajectory = coop.IterativePlanner(six_pa10).run()
    assert trajectory.extras["converged"]
    assert trajectory.object_error[-1, 0] <= six_pa10.goal_tolerance[0]
    assert trajectory.min_distance.min() > six_pa10.safety_distance
    assert trajectory.closure_error.max() < 1e-4
