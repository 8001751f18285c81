"""The initial configuration: contacts to 1e-8, within limits, collision-free; clear failures."""

from __future__ import annotations

import coal
import numpy as np
import pinocchio as pin
import pytest

import coop
from coop import ContactSpec, ObjectSpec, ObstacleSpec, build_system, pa10_arm


def yaw(angle: float, x: float, y: float) -> pin.SE3:
    return pin.SE3(pin.utils.rotate("z", angle), np.array([x, y, 0.0]))


def two_pa10(placement: pin.SE3, obstacles=()) -> coop.CooperativeSystem:
    box = ObjectSpec("box", (0.3, 0.3, 0.3), 2.0, placement)
    arms = [pa10_arm(yaw(np.pi / 2, 0.0, -0.9)), pa10_arm(yaw(-np.pi / 2, 0.0, 0.9))]
    contacts = [ContactSpec(0, (0, -0.15, 0)), ContactSpec(1, (0, 0.15, 0))]
    return build_system(arms, box, contacts, obstacles)


def closure_errors(system: coop.CooperativeSystem, q: np.ndarray) -> list[float]:
    """|Phi| per contact from pinocchio's frame placements, not through the tasks."""
    data = system.model.createData()
    pin.framesForwardKinematics(system.model, data, q)
    errors = []
    for contact in system.contacts:
        tip = data.oMf[system.arms[contact.arm].tip_frame_id]
        point = data.oMf[system.model.getFrameId(contact.frame)]
        if contact.kind == "rigid":
            errors.append(float(np.linalg.norm(pin.log6(point.actInv(tip)).vector)))
        elif contact.kind == "point":
            errors.append(float(np.linalg.norm(tip.translation - point.translation)))
        else:
            normal = point.rotation @ contact.task.normal
            errors.append(abs(float(normal @ (tip.translation - point.translation))))
    return errors


def assert_valid(system: coop.CooperativeSystem, q: np.ndarray) -> None:
    assert max(closure_errors(system, q)) <= 1e-8
    for arm in system.arms:
        qa = q[arm.q_indices]
        assert np.all(qa >= arm.lower_limit) and np.all(qa <= arm.upper_limit)
    geometry_data = pin.GeometryData(system.collision_model)
    pin.computeDistances(system.model, system.model.createData(), system.collision_model,
                         geometry_data, q)
    assert min(r.min_distance for r in geometry_data.distanceResults) > 0.0


def test_two_arms_close_both_contacts_from_the_reference():
    placement = pin.SE3(pin.utils.rotate("z", 0.3), np.array([0.1, 0.0, 0.6]))
    system = two_pa10(placement)
    assert max(closure_errors(system, system.q_reference)) > 0.1  # something to solve
    q = coop.solve_initial_configuration(system)
    assert_valid(system, q)
    assert (system.object_placement(q).inverse() * placement).isIdentity(1e-12)


def test_start_far_from_the_solution_and_an_obstacle_in_the_way():
    placement = pin.SE3(np.eye(3), np.array([0.0, 0.0, 0.55]))
    board = ObstacleSpec(coal.Box(0.3, 1.2, 0.03), pin.SE3(np.eye(3), np.array([0, 0, 0.9])))
    system = two_pa10(placement, [board])
    rng = np.random.default_rng(3)
    q_start = system.q_reference.copy()
    q_start[system.actuated_v] += rng.normal(0.0, 0.3, size=14)
    for arm in system.arms:
        q_start[arm.q_indices] = np.clip(q_start[arm.q_indices], arm.lower_limit, arm.upper_limit)
    q = coop.solve_initial_configuration(system, q_start)
    assert_valid(system, q)


def test_frictionless_and_rigid_contacts():
    wall = ObstacleSpec(coal.Box(0.05, 1.0, 1.0), pin.SE3(np.eye(3), np.array([0.8, 0, 0.5])))
    system = build_system(
        [pa10_arm(pin.SE3.Identity())],
        contacts=[ContactSpec(0, (-0.025, 0.2, 0.1), "frictionless", surface="obstacle0")],
        obstacles=[wall],
    )
    assert_valid(system, coop.solve_initial_configuration(system))
    box = ObjectSpec("box", (0.3, 0.3, 0.3), 2.0, pin.SE3(np.eye(3), np.array([0.0, 0.0, 0.5])))
    rigid = build_system(
        [pa10_arm(yaw(np.pi / 2, 0.0, -0.9))], box, [ContactSpec(0, (0, -0.15, 0), "rigid")]
    )
    assert_valid(rigid, coop.solve_initial_configuration(rigid))


def test_out_of_reach_names_the_contact_and_the_arm():
    far = pin.SE3(np.eye(3), np.array([0.0, 3.0, 0.6]))
    system = two_pa10(far)
    with pytest.raises(coop.InitialConfigurationError, match=r"contact\d \(arm\d tip") as info:
        coop.solve_initial_configuration(system, max_iterations=60)
    error = info.value
    assert error.contact in {"contact0", "contact1"}
    assert error.arm == {"contact0": "arm0", "contact1": "arm1"}[error.contact]
    assert error.residual > 1e-8
    assert f"{error.residual:.3g}" in str(error)
    assert error.q.shape == (system.nq,)
    assert isinstance(error, coop.CoopError)


def test_a_collision_that_cannot_be_escaped_names_the_pair():
    placement = pin.SE3(np.eye(3), np.array([0.0, 0.0, 0.6]))
    q_free = coop.solve_initial_configuration(two_pa10(placement))
    # A plate 5 cm in front of arm0's face: its probe must pierce it to touch the box.
    plate = ObstacleSpec(coal.Box(0.6, 0.02, 0.6), pin.SE3(np.eye(3), np.array([0, -0.21, 0.6])))
    system = two_pa10(placement, [plate])
    with pytest.raises(
        coop.InitialConfigurationError, match=r"arm0/\S+ and obstacle0 collide \(signed distance -"
    ):
        coop.solve_initial_configuration(system, q_free, max_iterations=30)


def test_bad_arguments():
    system = two_pa10(pin.SE3(np.eye(3), np.array([0.0, 0.0, 0.6])))
    with pytest.raises(coop.SystemDefinitionError, match="q_start"):
        coop.solve_initial_configuration(system, np.zeros(3))
    with pytest.raises(coop.SystemDefinitionError, match="tolerance"):
        coop.solve_initial_configuration(system, tolerance=0.0)
    with pytest.raises(coop.SystemDefinitionError, match="max_step"):
        coop.solve_initial_configuration(system, max_step=float("nan"))
    with pytest.raises(coop.SystemDefinitionError, match="posture_gain"):
        coop.solve_initial_configuration(system, posture_gain=2.0)
    lonely = build_system([pa10_arm(pin.SE3.Identity())])
    with pytest.raises(coop.SystemDefinitionError, match="no contact"):
        coop.solve_initial_configuration(lonely)


def tip_distances(system: coop.CooperativeSystem, arm_index: int, samples: int) -> np.ndarray:
    """Distance of an arm's tip from its first joint at random configurations (pinocchio FK)."""
    model, data = system.model, system.model.createData()
    arm = system.arms[arm_index]
    origin = model.jointPlacements[arm.joint_ids[0]].translation
    rng = np.random.default_rng(0)
    distances = []
    for _ in range(samples):
        q = system.q_reference.copy()
        q[arm.q_indices] = rng.uniform(arm.lower_limit, arm.upper_limit)
        pin.framesForwardKinematics(model, data, q)
        distances.append(np.linalg.norm(data.oMf[arm.tip_frame_id].translation - origin))
    return np.array(distances)


def test_the_reach_bound_holds_every_sampled_tip_and_refuses_before_any_search(monkeypatch):
    system = two_pa10(pin.SE3(np.eye(3), np.array([0.0, 3.0, 0.6])))
    unreachable = coop.find_unreachable_contact(system)
    assert unreachable is not None and unreachable.contact.name == "contact0"
    assert unreachable.distance > unreachable.reach
    sampled = tip_distances(system, 0, 500)
    assert sampled.max() <= unreachable.reach
    assert sampled.max() >= 0.8 * unreachable.reach  # a bound, not a guess far above
    near = two_pa10(pin.SE3(np.eye(3), np.array([0.0, 0.0, 0.6])))
    assert coop.find_unreachable_contact(near) is None

    def no_search(*args, **kwargs):
        raise AssertionError("searched")

    monkeypatch.setattr("coop.model.initial_configuration._newton", no_search)
    with pytest.raises(coop.InitialConfigurationError, match="beyond the arm's reach bound"):
        coop.solve_initial_configuration(system)


def test_an_object_placed_in_an_obstacle_is_refused_before_any_search(monkeypatch):
    block = ObstacleSpec(coal.Box(0.3, 0.3, 0.2), pin.SE3(np.eye(3), np.array([0.5, 0, 0.6])))
    system = two_pa10(pin.SE3(np.eye(3), np.array([0.0, 0.0, 0.6])), [block])
    # q_start's object pose is kept: here inside the block (build_system refuses the same
    # for the initial placement, and for an arm's base).
    inside = pin.SE3(np.eye(3), np.array([0.45, 0.0, 0.6]))
    q_start = system.with_object_placement(system.q_reference, inside)

    def no_search(*args, **kwargs):
        raise AssertionError("searched")

    monkeypatch.setattr("coop.model.initial_configuration._newton", no_search)
    with pytest.raises(
        coop.InitialConfigurationError, match=r"object and obstacle0 collide \(signed distance -"
    ):
        coop.solve_initial_configuration(system, q_start)


def test_a_search_that_fails_continues_from_nearby_placements(monkeypatch):
    """The direct search is made to fail: a solution comes back from a nearby placement."""
    from coop.model import initial_configuration as module

    placement = pin.SE3(np.eye(3), np.array([0.0, 0.0, 0.6]))
    system = two_pa10(placement)
    attempt, starts = module._Search.attempt, []

    def first_fails(search, q, budget):
        starts.append(system.object_placement(q).translation.copy())
        if len(starts) == 1:
            error = coop.InitialConfigurationError("forced", contact="contact0", q=q)
            return module._Attempt(q, error, True)
        return attempt(search, q, budget)

    monkeypatch.setattr(module._Search, "attempt", first_fails)
    q = coop.solve_initial_configuration(system)
    assert_valid(system, q)
    assert (system.object_placement(q).inverse() * placement).isIdentity(1e-12)
    # From 5 cm up, carried back in 1 cm steps to the placement.
    heights = [start[2] for start in starts[1:]]
    np.testing.assert_allclose(heights, [0.65, 0.64, 0.63, 0.62, 0.61, 0.60], atol=1e-12)


def test_two_pandas_grasp_a_box_at_045m():
    """The issue's newcomer case: two Pandas from their default postures, the box at z = 0.45 m."""
    from coop.model.arms import panda_arm

    half = np.array([0.125, 0.15, 0.10])
    wall = ObstacleSpec(coal.Box(0.04, 0.20, 0.43), pin.SE3(np.eye(3), np.array([0, 0, 0.215])))
    box = ObjectSpec("box", tuple(2 * half), 1.5, pin.SE3(np.eye(3), np.array([-0.2, 0, 0.45])))
    arms = [panda_arm(yaw(np.pi / 2, 0.0, -0.6)), panda_arm(yaw(-np.pi / 2, 0.0, 0.6))]
    contacts = [ContactSpec(0, (0, -half[1], 0), "rigid"), ContactSpec(1, (0, half[1], 0), "rigid")]
    system = build_system(arms, box, contacts, [wall])
    assert coop.find_unreachable_contact(system) is None
    assert_valid(system, coop.solve_initial_configuration(system))


def test_a_search_short_of_steps_says_so_and_does_not_blame_reach():
    system = two_pa10(pin.SE3(pin.utils.rotate("z", 0.3), np.array([0.1, 0.0, 0.6])))
    with pytest.raises(coop.InitialConfigurationError, match="its budget of 1 Newton") as info:
        coop.solve_initial_configuration(system, max_iterations=1, continuation=False)
    assert "reach" not in str(info.value)
