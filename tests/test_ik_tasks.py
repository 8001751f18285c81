"""The IK layer's tasks and limits: Jacobians by finite differences, closed forms, references.

Two robots: two Pandas with a free-flying box (capsules and box pairs) and
Talos (example_robot_data, a free-flying humanoid, 38 velocity coordinates).
"""

from collections.abc import Callable

import example_robot_data as erd
import numpy as np
import pinocchio as pin
import pytest
import robot_models as rm

import hqp

STEP = 1e-6  # [rad, m] finite-difference step along each tangent direction


def finite_difference(function, configuration: hqp.Configuration) -> np.ndarray:
    """Central differences of ``function(configuration)`` along pin.integrate(q, +-STEP e_i)."""
    model, q, v = configuration.model, configuration.q.copy(), configuration.v
    columns = []
    for i in range(model.nv):
        tangent = np.zeros(model.nv)
        tangent[i] = STEP
        configuration.update(pin.integrate(model, q, tangent), v)
        plus = np.array(function(configuration))
        configuration.update(pin.integrate(model, q, -tangent), v)
        minus = np.array(function(configuration))
        columns.append((plus - minus) / (2 * STEP))
    configuration.update(q, v)
    return np.column_stack(columns)


@pytest.fixture(scope="module")
def box_system() -> rm.RobotSystem:
    system = rm.arms_and_box(2)
    rm.add_collision_pairs(system.geometry_model, rm.BOX_SYSTEM_PAIRS)
    return system


@pytest.fixture(scope="module")
def talos() -> rm.RobotSystem:
    robot = erd.load("talos")
    model = robot.model
    lower, upper = model.lowerPositionLimit.copy(), model.upperPositionLimit.copy()
    lower[:7], upper[:7] = -1.0, 1.0  # a bounded base pose for random states
    model.lowerPositionLimit, model.upperPositionLimit = lower, upper
    return rm.RobotSystem(model, pin.GeometryModel(), robot.q0.copy(),
                          tips=["gripper_left_joint", "gripper_right_joint"])


@pytest.fixture(scope="module")
def panda() -> pin.Model:
    return rm.panda_arm()


@pytest.fixture(scope="module")
def robots(box_system, talos) -> dict[str, rm.RobotSystem]:
    return {"box": box_system, "talos": talos}


def _target(rng) -> pin.SE3:
    return pin.SE3(pin.rpy.rpyToMatrix(*rng.uniform(-2, 2, 3)), rng.uniform(-0.5, 0.5, 3))


def _tip_frames(system):
    if system.contacts:  # the box system: tip of arm 1 in tip of arm 0
        return system.tips[1], system.tips[0]
    return "arm_left_7_link", "arm_right_7_link"


def _relative(system, rng, mask=None):
    frame, root = _tip_frames(system)
    return hqp.RelativeFrameTask(system.model, frame, root, target=_target(rng), mask=mask)


def _relative_to_moving_base(system, rng):
    root = "object" if system.contacts else "base_link"
    return hqp.RelativeFrameTask(system.model, _tip_frames(system)[0], root, target=_target(rng))


def _coupling(system, rng):
    joints = (["arm0/panda_joint2", "arm1/panda_joint4"] if system.contacts
              else ["arm_left_2_joint", "leg_right_4_joint", "torso_1_joint"])
    return hqp.JointCouplingTask(system.model, joints, rng.uniform(-2, 2, len(joints)), 0.3)


# Equality tasks whose error is a function of q: J = de/dq.
ERROR_TASKS: dict[str, Callable] = {
    "relative_frame": lambda s, rng: _relative(s, rng),
    "relative_frame_masked": lambda s, rng: _relative(s, rng, mask=[1, 0, 1, 0, 1, 1]),
    "relative_to_moving_base": _relative_to_moving_base,
    "com": lambda s, rng: hqp.ComTask(s.model, rng.uniform(-1, 1, 3)),
    "com_xy": lambda s, rng: hqp.ComTask(s.model, rng.uniform(-1, 1, 3), mask=[1, 1, 0]),
    "joint_coupling": _coupling,
}


@pytest.mark.parametrize("robot", ["box", "talos"])
@pytest.mark.parametrize("task_id", ERROR_TASKS)
@pytest.mark.parametrize("seed", [0, 1])
def test_error_jacobians_match_finite_differences(robots, robot, task_id, seed):
    system = robots[robot]
    rng = np.random.default_rng(seed)
    configuration = hqp.Configuration(system.model, rm.random_configuration(system.model, rng))
    task = ERROR_TASKS[task_id](system, rng)
    jacobian = task.compute_jacobian(configuration)
    expected = finite_difference(task.compute_error, configuration)
    assert jacobian.shape == expected.shape
    assert np.abs(expected).max() > 1e-2  # the state moves the error: the test can fail
    assert np.allclose(jacobian, expected, atol=1e-7, rtol=1e-6), np.abs(jacobian - expected).max()
    error, both = task.compute_error_and_jacobian(configuration)
    assert np.array_equal(both, jacobian)
    assert np.array_equal(error, task.compute_error(configuration))


def _joint_positions(task):
    """The function whose rate velocity-level rows set: the joints' coordinates."""
    def positions(configuration):
        model = configuration.model
        return pin.difference(model, pin.neutral(model), configuration.q)[task.v_indices]
    return positions


# Tasks whose rows set a rate directly: their Jacobian is that of the joint coordinates.
VELOCITY_TASKS: dict[str, Callable] = {
    "damping": lambda m: hqp.DampingTask(m),
    "low_acceleration": lambda m: hqp.LowAccelerationTask(m),
    "configuration_limits": lambda m: hqp.ConfigurationLimits(m, dt=0.01),
    "velocity_limits": lambda m: hqp.VelocityLimits(m, velocity_limit=2.0),
    "acceleration_limits": lambda m: hqp.AccelerationLimits(m, 0.01, acceleration_limit=5.0),
}


@pytest.mark.parametrize("robot", ["box", "talos"])
@pytest.mark.parametrize("task_id", VELOCITY_TASKS)
def test_rate_task_jacobians_are_those_of_the_joint_coordinates(robots, robot, task_id):
    system = robots[robot]
    rng = np.random.default_rng(3)
    model = system.model
    configuration = hqp.Configuration(model, rm.random_configuration(model, rng),
                                      rm.random_velocity(model, rng))
    task = VELOCITY_TASKS[task_id](model)
    jacobian = task.compute_jacobian(configuration)
    if isinstance(task, hqp.InequalityTask):
        function = task.compute_value
    else:
        function = _joint_positions(task)
    expected = finite_difference(function, configuration)
    assert np.allclose(jacobian, expected, atol=1e-7), np.abs(jacobian - expected).max()
    if isinstance(task, hqp.EqualityTask):
        rows = task.compute_rows(configuration)
        assert np.array_equal(rows.A, jacobian)


def test_relative_frame_task_with_the_world_as_root_is_the_frame_task(box_system):
    rng = np.random.default_rng(7)
    model = box_system.model
    for seed in range(3):
        configuration = hqp.Configuration(model, rm.random_configuration(
            model, np.random.default_rng(seed)))
        target = _target(rng)
        for mask in (None, hqp.tasks.POSITION_ONLY, [0, 1, 1, 1, 0, 1]):
            relative = hqp.RelativeFrameTask(model, "object", "universe", target, mask=mask)
            frame = hqp.FrameTask(model, "object", target, mask=mask)
            assert np.allclose(relative.compute_error(configuration),
                               frame.compute_error(configuration), rtol=0, atol=1e-12)
            assert np.allclose(relative.compute_jacobian(configuration),
                               frame.compute_jacobian(configuration), rtol=0, atol=1e-12)


def test_com_task_matches_pinocchio_from_scratch(talos):
    model = talos.model
    rng = np.random.default_rng(11)
    q = rm.random_configuration(model, rng)
    configuration = hqp.Configuration(model, q)
    target = np.array([0.1, -0.2, 0.9])
    task = hqp.ComTask(model, target, gain=3.0)
    data = model.createData()
    com = pin.centerOfMass(model, data, q)
    jacobian = pin.jacobianCenterOfMass(model, model.createData(), q)
    assert np.allclose(task.compute_error(configuration), com - target, atol=1e-14)
    assert np.allclose(task.compute_jacobian(configuration), jacobian, atol=1e-14)
    rows = task.compute_rows(configuration)
    assert np.allclose(rows.b, -3.0 * (com - target), atol=1e-13)
    masked = hqp.ComTask(model, target, mask=[True, False, True])
    assert np.allclose(masked.compute_error(configuration), (com - target)[[0, 2]], atol=1e-14)
    task.set_target_from_configuration(configuration)
    assert np.allclose(task.compute_error(configuration), 0.0, atol=1e-15)


def test_joint_coupling_closed_form(box_system):
    model = box_system.model
    q = box_system.q0.copy()
    j2, j4 = (model.idx_qs[model.getJointId(f"arm0/panda_joint{k}")] for k in (2, 4))
    q[j2], q[j4] = 0.4, -1.1
    task = hqp.JointCouplingTask(model, ["arm0/panda_joint2", "arm0/panda_joint4"], [2.0, 1.0],
                                 offset=0.5, gain=4.0)
    configuration = hqp.Configuration(model, q)
    assert np.allclose(task.compute_error(configuration), [2 * 0.4 - 1.1 - 0.5])
    row = np.zeros(model.nv)
    row[[model.idx_vs[model.getJointId(f"arm0/panda_joint{k}")] for k in (2, 4)]] = [2.0, 1.0]
    assert np.array_equal(task.compute_jacobian(configuration), row[None])


def test_damping_and_low_acceleration_rows(box_system):
    model = box_system.model
    rng = np.random.default_rng(2)
    v = rm.random_velocity(model, rng)
    configuration = hqp.Configuration(model, box_system.q0, v)
    damping = hqp.DampingTask(model, joints=["arm1/panda_joint3", "object"])
    rows = damping.compute_rows(configuration)
    assert rows.A.shape == (7, model.nv) and not rows.b.any()
    assert np.array_equal(rows.A @ v, v[damping.v_indices])
    low = hqp.LowAccelerationTask(model)
    rows = low.compute_rows(configuration)
    assert np.array_equal(rows.b, v[low.v_indices])  # S qdot = S v
    assert len(low.joints) == 14 and "object" not in low.joints
    with pytest.raises(hqp.ConfigurationError, match="needs the velocity"):
        low.compute_rows(hqp.Configuration(model, box_system.q0))


def test_configuration_and_velocity_limits_closed_form(panda):
    model = panda
    rng = np.random.default_rng(4)
    q = rm.random_configuration(model, rng)
    configuration = hqp.Configuration(model, q)
    dt, gain = 0.02, 0.3
    limits = hqp.ConfigurationLimits(model, dt, gain=gain)
    lower, upper = limits.compute_velocity_bounds(configuration)
    for i in range(7):
        assert lower[i] == pytest.approx(gain / dt * (model.lowerPositionLimit[i] - q[i]))
        assert upper[i] == pytest.approx(gain / dt * (model.upperPositionLimit[i] - q[i]))
    velocity = hqp.VelocityLimits(model)
    rows = velocity.compute_rows(configuration)
    assert np.array_equal(rows.upper, model.velocityLimit)
    assert np.array_equal(rows.lower, -model.velocityLimit)
    # JointLimits is their intersection (clipped; they agree inside the range)
    joint = hqp.JointLimits(model, dt, gain=gain)
    both_lower, both_upper = joint.compute_velocity_bounds(configuration)
    assert np.allclose(both_lower, np.maximum(lower, -model.velocityLimit))
    assert np.allclose(both_upper, np.minimum(upper, model.velocityLimit))


def test_acceleration_limits_closed_form(panda):
    model = panda
    rng = np.random.default_rng(5)
    q, v = rm.random_configuration(model, rng), rm.random_velocity(model, rng)
    configuration = hqp.Configuration(model, q, v)
    dt, a_max = 0.01, np.linspace(5, 11, 7)
    limits = hqp.AccelerationLimits(model, dt, a_max)
    lower, upper = limits.compute_velocity_bounds(configuration)
    assert np.allclose(lower[:7], v - a_max * dt) and np.allclose(upper[:7], v + a_max * dt)
    assert np.allclose(upper[7:], np.sqrt(2 * a_max * (model.upperPositionLimit - q)))
    assert np.allclose(lower[7:], -np.sqrt(2 * a_max * (q - model.lowerPositionLimit)))
    assert limits.describe_row(2) == "joint panda_joint3 (acceleration)"
    assert limits.describe_row(9) == "joint panda_joint3 (braking)"


@pytest.mark.parametrize("seed", [0, 1])
def test_collision_barrier_jacobian_and_the_damper_it_generalises(box_system, seed):
    model, geometry = box_system.model, box_system.geometry_model
    rng = np.random.default_rng(seed)
    configuration = hqp.Configuration(model, rm.random_configuration(model, rng),
                                      geometry_model=geometry)
    barrier = hqp.CollisionBarrier(model, geometry, safety_distance=0.03, gain=4.0)
    expected = finite_difference(barrier.compute_value, configuration)
    jacobian = barrier.compute_jacobian(configuration)
    assert np.allclose(jacobian, expected, atol=1e-6), np.abs(jacobian - expected).max()
    rows = barrier.compute_rows(configuration)  # every row active without influence_distance
    d = configuration.distances
    assert np.allclose(rows.lower, -4.0 * (d - 0.03)) and np.isinf(rows.upper).all()
    # the velocity damper xi (d - d_s)/(d_i - d_s) inside d_i is the barrier of
    # gamma = xi/(d_i - d_s)
    influence = float(np.median(d))
    damper = hqp.CollisionAvoidance(model, geometry, safety_distance=0.03,
                                    influence_distance=influence,
                                    damper_gain=4.0 * (influence - 0.03))
    limited = hqp.CollisionBarrier(model, geometry, safety_distance=0.03, gain=4.0,
                                   influence_distance=influence)
    a, b = damper.compute_rows(configuration), limited.compute_rows(configuration)
    assert np.array_equal(a.C, b.C) and np.isinf(b.lower[d >= influence]).all()
    assert np.allclose(a.lower, b.lower, rtol=1e-12)


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda m: hqp.RelativeFrameTask(m, "panda_hand_tcp", "panda_hand_tcp"), "both"),
        (lambda m: hqp.RelativeFrameTask(m, "panda_hand_tcp", "nope"), "root='nope' is not"),
        (lambda m: hqp.ComTask(m, [1.0, 2.0]), r"target must have shape \(3,\)"),
        (lambda m: hqp.ComTask(m, mask=[0, 0, 0]), "mask selects no axis"),
        (lambda m: hqp.JointCouplingTask(m, ["panda_joint1"], [1.0]), "two or more distinct"),
        (lambda m: hqp.JointCouplingTask(m, ["panda_joint1", "panda_joint2"], [0, 0]),
         "all zero"),
        (lambda m: hqp.JointCouplingTask(m, ["panda_joint1", "panda_joint2"], [1.0]),
         r"ratios must have shape \(2,\)"),
        (lambda m: hqp.DampingTask(m, joints=[]), "no joint"),
        (lambda m: hqp.ConfigurationLimits(m, 0.01, gain=1.5), r"gain must be in \(0, 1\]"),
        (lambda m: hqp.VelocityLimits(m, velocity_limit=-1.0), "velocity_limit must be > 0"),
        (lambda m: hqp.AccelerationLimits(m, 0.01, np.inf), "acceleration_limit must be"),
        (lambda m: hqp.AccelerationLimits(m, 0.0, 1.0), "dt must be finite and > 0"),
    ],
)
def test_bad_arguments(panda, make, match):
    with pytest.raises(hqp.TaskDefinitionError, match=match):
        make(panda)


def test_barrier_bad_arguments(box_system):
    with pytest.raises(hqp.TaskDefinitionError, match="influence_distance must be >"):
        hqp.CollisionBarrier(box_system.model, box_system.geometry_model,
                             safety_distance=0.05, influence_distance=0.05)
    with pytest.raises(hqp.TaskDefinitionError, match="gain must be finite and > 0"):
        hqp.CollisionBarrier(box_system.model, box_system.geometry_model, gain=0.0)
