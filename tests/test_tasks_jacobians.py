"""Every task's Jacobian against central finite differences on the manifold."""

from collections.abc import Callable

import numpy as np
import pinocchio as pin
import pytest
import robot_models as rm

import hqp
from hqp.tasks import ORIENTATION_ONLY, POSITION_ONLY

STEP = 1e-6  # [rad, m] finite-difference step along each tangent direction


def task_function(task: hqp.Task) -> Callable[[hqp.Configuration], np.ndarray]:
    """The function a task's Jacobian differentiates: its error or its bounded value."""
    return task.compute_error if isinstance(task, hqp.EqualityTask) else task.compute_value


def finite_difference_jacobian(task: hqp.Task, configuration: hqp.Configuration) -> np.ndarray:
    """Central differences of the task's function along pin.integrate(q, +-STEP e_i)."""
    model, q = configuration.model, configuration.q.copy()
    function = task_function(task)
    columns = []
    for i in range(model.nv):
        tangent = np.zeros(model.nv)
        tangent[i] = STEP
        configuration.update(pin.integrate(model, q, tangent))
        plus = function(configuration)
        configuration.update(pin.integrate(model, q, -tangent))
        minus = function(configuration)
        columns.append((plus - minus) / (2 * STEP))
    configuration.update(q)
    return np.column_stack(columns)


@pytest.fixture(scope="module")
def box_system() -> rm.RobotSystem:
    system = rm.arms_and_box(2)
    rm.add_collision_pairs(system.geometry_model, rm.BOX_SYSTEM_PAIRS)
    return system


def _frame_task(system, **kwargs):
    task = hqp.FrameTask(system.model, "object", **kwargs)
    task.set_target(pin.SE3(pin.rpy.rpyToMatrix(0.3, -0.5, 1.1), np.array([0.2, 0.1, 0.7])))
    return task


def _tip_frame_task(system):
    return hqp.FrameTask(
        system.model, system.tips[1],
        target=pin.SE3(pin.rpy.rpyToMatrix(2.0, 0.2, -0.4), np.array([0.4, 0.3, 0.2])),
    )


def _contact(kind):
    def make(system):
        return hqp.ContactTask(system.model, system.tips[0], system.contacts[0], kind=kind,
                               normal=(0.3, -0.2, -1.0))
    return make


def _wall_contact(system):
    # frame b on the universe: a wall
    return hqp.ContactTask(system.model, system.tips[1], "universe", kind="frictionless",
                           normal=(1.0, 0.0, 0.0))


def _posture_with_object(system):
    target = rm.random_configuration(system.model, np.random.default_rng(99))
    return hqp.PostureTask(system.model, target, joints=["object", "arm1/panda_joint3"])


TASKS: dict[str, Callable[[rm.RobotSystem], hqp.Task]] = {
    "frame_object": _frame_task,
    "frame_object_position": lambda s: _frame_task(s, mask=POSITION_ONLY),
    "frame_object_orientation": lambda s: _frame_task(s, mask=ORIENTATION_ONLY),
    "frame_object_xz_yaw": lambda s: _frame_task(s, mask=[1, 0, 1, 0, 0, 1]),
    "frame_tip": _tip_frame_task,
    "contact_frictionless": _contact("frictionless"),
    "contact_point": _contact("point"),
    "contact_rigid": _contact("rigid"),
    "contact_wall": _wall_contact,
    "posture_arms": lambda s: hqp.PostureTask(s.model, s.q0),
    "posture_object": _posture_with_object,
    "joint_limits": lambda s: hqp.JointLimits(s.model, dt=0.01),
    # d_i large: every pair is active, so every row is checked
    "collision": lambda s: hqp.CollisionAvoidance(s.model, s.geometry_model,
                                                  influence_distance=10.0),
}


# tasks whose function does not depend on the object's free-flyer
WITHOUT_OBJECT = {"frame_tip", "contact_wall", "posture_arms", "joint_limits"}
EQUALITIES = [k for k in TASKS if k not in ("joint_limits", "collision")]


@pytest.mark.parametrize("task_id", TASKS)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_jacobian_matches_finite_differences(box_system, task_id, seed):
    rng = np.random.default_rng(seed)
    configuration = hqp.Configuration(box_system.model,
                                      rm.random_configuration(box_system.model, rng),
                                      geometry_model=box_system.geometry_model)
    task = TASKS[task_id](box_system)
    jacobian = task.compute_jacobian(configuration)
    expected = finite_difference_jacobian(task, configuration)
    assert jacobian.shape == expected.shape == (task_function(task)(configuration).size,
                                                box_system.model.nv)
    # the free-flyer block must carry information, or the test proves nothing about it
    object_columns = slice(box_system.model.nv - 6, box_system.model.nv)
    if task_id not in WITHOUT_OBJECT:
        assert np.abs(expected[:, object_columns]).max() > 1e-3
    assert np.allclose(jacobian, expected, atol=1e-7, rtol=1e-6), np.abs(jacobian - expected).max()


@pytest.mark.parametrize("task_id", EQUALITIES)
def test_rows_are_jacobian_and_gain_times_error(box_system, task_id):
    configuration = hqp.Configuration(box_system.model, box_system.q0)
    task = TASKS[task_id](box_system)
    rows = task.compute_rows(configuration)
    assert isinstance(task, hqp.EqualityTask) and isinstance(rows, hqp.Equality)
    assert rows.name == task.name
    assert np.array_equal(rows.A, task.compute_jacobian(configuration))
    assert np.allclose(rows.b, -task.gain * task.compute_error(configuration))


@pytest.mark.parametrize("task_id", EQUALITIES)
def test_one_pass_error_and_jacobian_are_the_separate_ones(box_system, task_id):
    """FrameTask and ContactTask compute both at once: the same numbers as one at a time."""
    rng = np.random.default_rng(5)
    configuration = hqp.Configuration(box_system.model,
                                      rm.random_configuration(box_system.model, rng))
    task = TASKS[task_id](box_system)
    error, jacobian = task.compute_error_and_jacobian(configuration)
    assert np.allclose(error, task.compute_error(configuration), rtol=0, atol=1e-15)
    assert np.allclose(jacobian, task.compute_jacobian(configuration), rtol=0, atol=1e-15)


@pytest.mark.parametrize("task_id", ["joint_limits", "collision"])
def test_inequality_tasks_bound_their_value(box_system, task_id):
    """The rows' matrix is the value's Jacobian where a row is active."""
    configuration = hqp.Configuration(box_system.model, box_system.q0,
                                      geometry_model=box_system.geometry_model)
    task = TASKS[task_id](box_system)
    rows = task.compute_rows(configuration)
    assert isinstance(task, hqp.InequalityTask) and isinstance(rows, hqp.Inequality)
    assert rows.C.shape == (task.compute_value(configuration).size, box_system.model.nv)
    np.testing.assert_array_equal(rows.C, task.compute_jacobian(configuration))


# --- task construction and semantics (FrameTask, PostureTask) ---------------------------


def test_frame_error_is_zero_at_the_target_and_masks_split_it(box_system):
    model = box_system.model
    configuration = hqp.Configuration(model, box_system.q0)
    task = hqp.FrameTask(model, "object")
    task.set_target_from_configuration(configuration)
    assert np.allclose(task.compute_error(configuration), 0.0, atol=1e-12)
    here = configuration.get_transform_frame_to_world(task.frame_id)
    # same position, rotated target: the position-only error vanishes, the full one does not
    rotated = pin.SE3(here.rotation @ pin.rpy.rpyToMatrix(0.4, -0.2, 0.9), here.translation)
    position = hqp.FrameTask(model, "object", target=rotated, mask=POSITION_ONLY)
    orientation = hqp.FrameTask(model, "object", target=rotated, mask=ORIENTATION_ONLY)
    assert np.allclose(position.compute_error(configuration), 0.0, atol=1e-12)
    assert np.allclose(orientation.compute_error(configuration),
                       pin.log3(rotated.rotation.T @ here.rotation), atol=1e-12)
    # same orientation, shifted target: the orientation-only error vanishes
    shifted = pin.SE3(here.rotation, here.translation + np.array([0.1, -0.2, 0.3]))
    orientation.set_target(shifted)
    assert np.allclose(orientation.compute_error(configuration), 0.0, atol=1e-12)


def test_posture_error_is_the_difference_of_joint_positions(box_system):
    model = box_system.model
    target = box_system.q0.copy()
    target[2] += 0.3
    q = box_system.q0.copy()
    q[-7:] = [0.1, 0.2, 0.3, 0.0, 0.0, np.sin(0.2), np.cos(0.2)]  # move the object
    configuration = hqp.Configuration(model, q)
    task = hqp.PostureTask(model, target)
    assert len(task.joints) == 14 and "object" not in task.joints
    expected = np.zeros(14)
    expected[2] = -0.3
    assert np.allclose(task.compute_error(configuration), expected)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"frame": "nope"}, "frame='nope' is not a frame"),
        ({"mask": [1, 1, 1]}, r"mask must have shape \(6,\) \(\[linear; angular\]\), got \(3,\)"),
        ({"mask": [0.5] * 6}, "mask must hold booleans or 0/1"),
        ({"mask": [False] * 6}, "mask selects no row"),
        ({"gain": 0.0}, "gain must be finite and > 0"),
        ({"gain": float("nan")}, "gain must be finite and > 0"),
    ],
)
def test_frame_task_bad_arguments(box_system, kwargs, match):
    arguments = {"frame": "object"} | kwargs
    with pytest.raises(hqp.TaskDefinitionError, match=match):
        hqp.FrameTask(box_system.model, **arguments)


def test_frame_task_without_target(box_system):
    task = hqp.FrameTask(box_system.model, "object")
    with pytest.raises(hqp.TaskDefinitionError, match="no target; call set_target"):
        task.compute_rows(hqp.Configuration(box_system.model))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"joints": ["nope"]}, "joints holds 'nope', not a joint"),
        ({"joints": []}, "no joint in the task"),
        ({"gain": -1.0}, "gain must be finite and > 0"),
        ({"target": np.zeros(3)}, r"target must have shape \(21,\), got \(3,\)"),
        ({"target": np.zeros(21)}, "target has a non-unit quaternion"),
        ({"target": np.full(21, np.nan)}, "target contains NaN or inf"),
    ],
)
def test_posture_task_bad_arguments(box_system, kwargs, match):
    with pytest.raises(hqp.TaskDefinitionError, match=match):
        hqp.PostureTask(box_system.model, **kwargs)


def test_posture_task_without_target(box_system):
    task = hqp.PostureTask(box_system.model)
    with pytest.raises(hqp.TaskDefinitionError, match="no target; call set_target"):
        task.compute_error(hqp.Configuration(box_system.model))
