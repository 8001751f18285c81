"""A Scenario checks its inputs once, when it is made; make_scenario fills what a planner needs."""

from dataclasses import replace

import coal
import numpy as np
import pinocchio as pin
import pytest

import coop
from coop.exceptions import PlannerError


@pytest.fixture(scope="module")
def goal(two_panda):
    return two_panda.object_goal


def moved(pose: pin.SE3, offset) -> pin.SE3:
    return pin.SE3(pose.rotation, pose.translation + np.asarray(offset, dtype=float))


@pytest.mark.parametrize(
    ("bad", "match"),
    [
        (np.eye(4), r"object_goal must be a pinocchio.SE3, got ndarray \(a 4x4 homogeneous"),
        ("up", "object_goal must be a pinocchio.SE3, got str"),
        (pin.SE3(np.eye(3), np.array([0.2, np.nan, 0.5])), "object_goal must be finite"),
        (pin.SE3(2.0 * np.eye(3), np.array([0.2, 0.0, 0.5])), "not a rotation matrix"),
        (None, "the system has an object: object_goal must be its goal pose, got None"),
        (pin.SE3(np.eye(3), np.array([3.0, 0.0, 0.5])), r"object_goal is out of reach: there "
         r"contact\d's point is \d\.\d+ m from arm\d's first joint, beyond the arm's reach"),
        (pin.SE3(np.eye(3), np.array([0.0, 0.0, 0.3])), "object_goal puts the object inside or "
         "against obstacle0"),
    ],
)
def test_a_bad_goal_is_refused_with_its_reason(two_panda, bad, match):
    with pytest.raises(PlannerError, match=match):
        replace(two_panda, object_goal=bad)


def test_a_bad_via_point_is_named_by_its_index(two_panda, goal):
    via = (moved(goal, (0, 0, 0.1)), pin.SE3(np.eye(3), np.array([np.inf, 0.0, 0.5])))
    with pytest.raises(PlannerError, match=r"via_points\[1\] must be finite"):
        replace(two_panda, via_points=via)


def test_no_object_means_no_goal(wall, goal):
    with pytest.raises(PlannerError, match="the system has no object: object_goal must be None"):
        replace(wall, object_goal=goal)


def test_a_start_with_an_open_contact_is_refused(two_panda):
    """A q0 14 cm open would snap shut with a pulling force during the unrecorded hold."""
    system = two_panda.system
    placement = moved(system.object_placement(two_panda.q0), (0.0, 0.0, 0.14))
    open_q0 = system.with_object_placement(two_panda.q0, placement)
    with pytest.raises(PlannerError, match=r"contact\d \(arm\d tip on object\) is open by 0.14"):
        replace(two_panda, q0=open_q0)
    shifted = system.with_object_placement(two_panda.q0, moved(placement, (0, 0, -0.1395)))
    with pytest.raises(PlannerError, match=r"open by 0\.0005"):  # 0.5 mm > 0.1 mm
        replace(two_panda, q0=shifted)
    with pytest.raises(PlannerError, match="q0 must be 21 finite values, got shape"):
        replace(two_panda, q0=np.zeros(7))


def test_a_start_with_an_arm_in_an_obstacle_is_refused_before_any_run(two_panda, goal):
    """A sphere at arm0's fourth link: the start collides, refused when the scenario is made."""
    model, data = two_panda.system.model, two_panda.system.model.createData()
    pin.framesForwardKinematics(model, data, two_panda.q0)
    elbow = data.oMf[model.getFrameId("arm0/panda_link4")].translation
    ball = coop.ObstacleSpec(coal.Sphere(0.03), pin.SE3(np.eye(3), elbow))
    # two_panda's system (scenarios.py) with the ball added: same arms, box, grasps and wall.
    from coop.model.arms import panda_arm

    half = np.array([0.125, 0.15, 0.10])
    box = coop.ObjectSpec("box", tuple(2 * half), 1.5, pin.SE3(np.eye(3), np.array([-0.2, 0, 0.5])))
    wall = coop.ObstacleSpec(two_panda.system.obstacles[0].shape,
                             two_panda.system.obstacles[0].placement)
    bases = [pin.SE3(pin.utils.rotate("z", a), np.array([0.0, y, 0.0]))
             for a, y in ((np.pi / 2, -0.6), (-np.pi / 2, 0.6))]
    contacts = [coop.ContactSpec(0, (0, -half[1], 0), "rigid"),
                coop.ContactSpec(1, (0, half[1], 0), "rigid")]
    free = coop.build_system([panda_arm(b) for b in bases], box, contacts, [wall])
    coop.make_scenario(free, goal, q0=two_panda.q0, name="without the ball")  # accepted
    crowded = coop.build_system([panda_arm(b) for b in bases], box, contacts, [wall, ball])
    with pytest.raises(PlannerError, match=r"q0: arm0/\S+ and obstacle1 collide"):
        coop.make_scenario(crowded, goal, q0=two_panda.q0)


def test_the_forces_follow_the_start_and_are_not_inputs(two_panda):
    with pytest.raises(TypeError, match="lambda_d"):
        replace(two_panda, lambda_d=np.zeros(3))
    assert not two_panda.lambda_d.flags.writeable
    lifted = moved(two_panda.system.object_placement(two_panda.q0), (0.0, 0.0, 0.02))
    q1 = coop.solve_initial_configuration(
        two_panda.system, two_panda.system.with_object_placement(two_panda.q0, lifted)
    )
    other = replace(two_panda, q0=q1)
    system, configuration = two_panda.system, two_panda.system.configuration(q1)
    grasp = coop.grasp_matrix(system, configuration)
    np.testing.assert_allclose(grasp @ other.lambda_d, 0.0, atol=1e-10)
    normal = coop.normal_force_matrix(system, configuration)
    np.testing.assert_allclose(normal @ other.lambda_d, 10.0, atol=1e-10)
    np.testing.assert_allclose(
        grasp @ other.lambda_load, coop.object_gravity_wrench(system, configuration), atol=1e-10
    )


@pytest.mark.parametrize(
    ("option", "match"),
    [
        ({"contact_force": -1.0}, "contact_force must be one value > 0"),
        ({"contact_force": [1.0, 2.0, 3.0]}, r"contact_force must be .* or 2 \(one per contact"),
        ({"dt": 0.0}, "dt must be > 0"),
        ({"max_iterations": 0}, "max_iterations must be an integer >= 1"),
        ({"goal_tolerance": (-1.0, 0.0)}, "goal_tolerance must be"),
        ({"safety_distance": 0.1}, "safety_distance 0.1 m must be below influence_distance"),
        ({"tangent": (1.0, 1.0, 0.0)}, "tangent must be a unit vector"),
    ],
)
def test_bad_settings_are_named(two_panda, goal, option, match):
    with pytest.raises(PlannerError, match=match):
        coop.make_scenario(two_panda.system, goal, q0=two_panda.q0, **option)


def test_make_scenario_checks_before_it_searches(two_panda, monkeypatch):
    def no_search(*args, **kwargs):
        raise AssertionError("searched")

    monkeypatch.setattr("coop.planning.scenario.solve_initial_configuration", no_search)
    with pytest.raises(PlannerError, match="a 4x4 homogeneous matrix"):
        coop.make_scenario(two_panda.system, np.eye(4))
    with pytest.raises(PlannerError, match="contact_force"):
        coop.make_scenario(two_panda.system, two_panda.object_goal, contact_force=0.0)


def test_make_scenario_fills_the_start_and_the_forces(two_panda):
    made = coop.make_scenario(
        two_panda.system, two_panda.object_goal, two_panda.via_points, contact_force=10.0
    )
    np.testing.assert_array_equal(made.q0, two_panda.q0)  # the same search from q_reference
    np.testing.assert_allclose(made.lambda_reference, two_panda.lambda_reference, atol=1e-12)
    np.testing.assert_array_equal(made.contact_force, [10.0, 10.0])
    assert made.waypoints == two_panda.waypoints
