"""Bad input to hqp's tasks and configurations: clear errors naming the task (issue 14)."""

import functools

import coal
import example_robot_data as erd
import numpy as np
import pinocchio as pin
import pytest
import robot_models as rm

import hqp


@pytest.fixture(scope="module")
def panda() -> pin.Model:
    return rm.panda_arm()


@pytest.fixture(scope="module")
def obstacle_system() -> rm.RobotSystem:
    return rm.panda_and_obstacle()


# --- a task evaluated on another model's configuration ----------------------------------


@functools.cache
def _other_model(name: str) -> pin.Model:
    return erd.load(name).model


@pytest.mark.parametrize("other", ["solo12", "ur5"])
@pytest.mark.parametrize(
    "make",
    [
        lambda m: hqp.FrameTask(m, "panda_hand_tcp", target=pin.SE3.Identity()),
        lambda m: hqp.PostureTask(m, rm.PANDA_READY),
        lambda m: hqp.JointLimits(m, 0.01),
        lambda m: hqp.ConfigurationLimits(m, 0.01),
        lambda m: hqp.ComTask(m, np.zeros(3)),
        lambda m: hqp.RelativeFrameTask(m, "panda_hand_tcp", "panda_link0"),
    ],
    ids=["frame", "posture", "joint_limits", "configuration_limits", "com", "relative"],
)
def test_a_task_refuses_a_configuration_of_another_model(panda, other, make):
    task = make(panda)
    if isinstance(task, hqp.RelativeFrameTask):
        task.set_target(pin.SE3.Identity())
    configuration = hqp.Configuration(_other_model(other))
    compute = task.compute_value if isinstance(task, hqp.InequalityTask) else task.compute_error
    for method in (compute, task.compute_jacobian, task.compute_rows):
        with pytest.raises(hqp.ConfigurationError, match=r"the configuration is of model .* but "
                                                         r"the task was built on model"):
            method(configuration)


def test_a_copy_of_the_model_is_accepted_and_renamed_frames_are_not(panda):
    task = hqp.FrameTask(panda, "panda_hand_tcp", target=pin.SE3.Identity())
    copy = pin.Model(panda)
    expected = task.compute_error(hqp.Configuration(panda))
    assert np.array_equal(task.compute_error(hqp.Configuration(copy)), expected)
    renamed = rm.prefixed(panda, "other/")  # same nq and nv, other frame names
    with pytest.raises(hqp.ConfigurationError, match="the frame names differ"):
        task.compute_error(hqp.Configuration(renamed))


def test_a_collision_task_refuses_another_geometry_model(obstacle_system):
    model, geometry = obstacle_system.model, obstacle_system.geometry_model
    task = hqp.CollisionAvoidance(model, geometry)
    other = rm.panda_and_obstacle()
    shuffled = pin.GeometryModel()
    for g in reversed(list(other.geometry_model.geometryObjects)):
        shuffled.addGeometryObject(g)
    objects = other.geometry_model.geometryObjects
    for pair in reversed(list(other.geometry_model.collisionPairs)):  # the same pairs, reordered
        shuffled.addCollisionPair(pin.CollisionPair(
            shuffled.getGeometryId(objects[pair.first].name),
            shuffled.getGeometryId(objects[pair.second].name)))
    with pytest.raises(hqp.ConfigurationError, match="is not the task's: collision pair 0 is"):
        task.compute_rows(hqp.Configuration(model, obstacle_system.q0, geometry_model=shuffled))
    fewer = pin.GeometryModel(other.geometry_model)
    fewer.removeAllCollisionPairs()
    fewer.addCollisionPair(pin.CollisionPair(0, fewer.getGeometryId("obstacle0")))
    with pytest.raises(hqp.ConfigurationError, match="has 1 collision pairs, but this task"):
        task.compute_rows(hqp.Configuration(model, obstacle_system.q0, geometry_model=fewer))
    # an equal copy is accepted, with the same rows
    rows = task.compute_rows(hqp.Configuration(model, obstacle_system.q0, geometry_model=geometry))
    same = task.compute_rows(hqp.Configuration(model, obstacle_system.q0,
                                               geometry_model=other.geometry_model))
    assert np.array_equal(rows.C, same.C) and np.array_equal(rows.lower, same.lower)


# --- targets must be rigid transforms -----------------------------------------------------


@pytest.mark.parametrize(
    ("target", "match"),
    [
        (pin.SE3(np.diag([1.0, 1.0, 1.1]), np.zeros(3)), "not a rigid transform"),
        (pin.SE3(np.diag([1.0, 1.0, -1.0]), np.zeros(3)), r"det R = -1"),
        (pin.SE3(np.eye(3), np.array([0.0, np.nan, 0.0])), "contains NaN or inf"),
        (np.eye(3), "a pin.SE3 or a 4x4 homogeneous matrix"),
        (np.vstack([np.eye(4)[:3], [0.0, 0.0, 1.0, 1.0]]), r"last row .* must be \[0, 0, 0, 1\]"),
    ],
)
def test_targets_must_be_proper_rigid_transforms(panda, target, match):
    with pytest.raises(hqp.TaskDefinitionError, match=match):
        hqp.FrameTask(panda, "panda_hand_tcp", target=target)
    task = hqp.RelativeFrameTask(panda, "panda_hand_tcp", "panda_link0")
    with pytest.raises(hqp.TaskDefinitionError, match=match):
        task.set_target(target)


def test_a_homogeneous_matrix_is_a_target(panda):
    placement = pin.SE3(pin.rpy.rpyToMatrix(0.1, 0.2, 0.3), np.array([0.3, 0.1, 0.5]))
    from_matrix = hqp.FrameTask(panda, "panda_hand_tcp", target=placement.homogeneous)
    from_se3 = hqp.FrameTask(panda, "panda_hand_tcp", target=placement)
    configuration = hqp.Configuration(panda)
    assert np.array_equal(from_matrix.compute_error(configuration),
                          from_se3.compute_error(configuration))


# --- conversions: complex values, ragged lists, object arrays ------------------------------


@pytest.mark.parametrize(
    ("make", "error", "match"),
    [
        (lambda m: hqp.Equality([[1.0, 2.0j]], [1.0], "goal"), hqp.InvalidTask,
         r"Equality 'goal': A must be real, got complex"),
        (lambda m: hqp.Equality([[1.0, 2.0], [3.0]], [1.0, 2.0], "goal"), hqp.InvalidTask,
         r"Equality 'goal': A must be a rectangular array .* ragged"),
        (lambda m: hqp.Inequality([[1.0]], np.array([None], dtype=object), [1.0], "band"),
         hqp.InvalidTask, r"Inequality 'band': lower must hold real numbers"),
        (lambda m: hqp.Equality([[1.0]], ["1"], "text"), hqp.InvalidTask,
         r"Equality 'text': b must hold real numbers, got an array of dtype <U1"),
        (lambda m: hqp.PostureTask(m, rm.PANDA_READY + 0j), hqp.TaskDefinitionError,
         r"PostureTask 'posture': target must be real"),
        (lambda m: hqp.JointLimits(m, 0.01, velocity_limit=[1, 2]), hqp.TaskDefinitionError,
         r"JointLimits 'joint_limits': velocity_limit must be a scalar or have shape \(7,\)"),
        (lambda m: hqp.JointLimits(m, 0.01, velocity_limit=[[1.0], [1.0, 2.0]]),
         hqp.TaskDefinitionError, r"JointLimits 'joint_limits': velocity_limit must be a "
         r"rectangular array"),
        (lambda m: hqp.FrameTask(m, "panda_hand_tcp", mask=[1, 1, 1, 0, 0, 1j]),
         hqp.TaskDefinitionError, r"FrameTask 'frame:panda_hand_tcp': mask must be real"),
        (lambda m: hqp.ComTask(m, np.array([0.0, None, 1.0], dtype=object)),
         hqp.TaskDefinitionError, r"ComTask 'com': target must hold real numbers"),
        (lambda m: hqp.ContactTask(m, "panda_hand_tcp", "universe", normal=[0, 0, 1j]),
         hqp.TaskDefinitionError, r"ContactTask .*: normal must be real"),
        (lambda m: hqp.Configuration(m, rm.PANDA_READY + 1j), hqp.ConfigurationError,
         r"Configuration.update: q must be real"),
        (lambda m: hqp.Configuration(m, rm.PANDA_READY, [[0.0] * 3, [0.0] * 4]),
         hqp.ConfigurationError, r"Configuration.update: v must be a rectangular array"),
    ],
)
def test_conversion_errors_name_the_task(panda, make, error, match):
    with pytest.raises(error, match=match):
        make(panda)


def test_object_arrays_of_numbers_still_convert(panda):
    rows = hqp.Equality(np.array([[1, 2.5]], dtype=object), np.array([3], dtype=object))
    assert rows.A.dtype == np.float64 and np.array_equal(rows.A, [[1.0, 2.5]])


# --- which collision pairs a configuration computes; the obstacle helper -------------------


def test_configuration_computes_only_the_chosen_pairs():
    robot = erd.load("panda")  # 44 built-in mesh self-pairs
    model, geometry = robot.model, robot.collision_model
    chosen = [1, 7, 30]
    q = pin.randomConfiguration(model)
    every = hqp.Configuration(model, q, geometry_model=geometry)
    some = hqp.Configuration(model, q, geometry_model=geometry, collision_pairs=chosen)
    assert np.array_equal(np.flatnonzero(some.computed_pairs), chosen)
    assert np.array_equal(some.distances[chosen], every.distances[chosen])
    assert np.isnan(np.delete(some.distances, chosen)).all()
    some.set_collision_pairs(None)
    assert np.array_equal(some.distances, every.distances)
    assert not np.shares_memory(some.computed_pairs, every.computed_pairs)


def test_a_collision_task_refuses_pairs_the_configuration_skips(obstacle_system):
    model, geometry = obstacle_system.model, obstacle_system.geometry_model
    task = hqp.CollisionAvoidance(model, geometry, pairs=[("arm0/link4", "obstacle0"),
                                                          ("arm0/link7", "obstacle0")])
    configuration = hqp.Configuration(model, obstacle_system.q0, geometry_model=geometry,
                                      collision_pairs=[("arm0/link4", "obstacle0")])
    with pytest.raises(hqp.ConfigurationError,
                       match=r"does not compute 1 of the task's pairs \(first \('arm0/link7'"):
        task.compute_rows(configuration)
    configuration.set_collision_pairs(task.pairs)
    everything = hqp.Configuration(model, obstacle_system.q0, geometry_model=geometry)
    assert np.array_equal(task.compute_rows(configuration).lower,
                          task.compute_rows(everything).lower)
    with pytest.raises(hqp.ConfigurationError, match="'nope' is not a geometry"):
        configuration.set_collision_pairs([("nope", "obstacle0")])


@pytest.mark.parametrize(
    ("pair", "match"),
    [
        (10**6, r"collision_pairs: collision pair index 1000000 is outside \[0, \d+\)"),
        (-1, r"collision pair index -1 is outside"),
        ("arm0/link4", r"collision_pairs must hold \(name1, name2\) tuples or indices"),
        (("arm0/link4",), r"must hold \(name1, name2\) tuples or indices, got \('arm0/link4',\)"),
        (("arm0/link2", "arm0/link4"), r"\('arm0/link2', 'arm0/link4'\), which is not a collision"),
    ],
)
def test_configuration_names_the_collision_pair_it_cannot_resolve(obstacle_system, pair, match):
    configuration = hqp.Configuration(obstacle_system.model, obstacle_system.q0,
                                      geometry_model=obstacle_system.geometry_model)
    with pytest.raises(hqp.ConfigurationError, match=match):
        configuration.set_collision_pairs([pair])
    pairs = obstacle_system.geometry_model.collisionPairs
    configuration.set_collision_pairs([len(pairs) - 1])  # a valid index is taken as it is
    assert configuration.computed_pairs.tolist() == [False] * (len(pairs) - 1) + [True]


def test_add_obstacle_pairs_and_distances_against_coal():
    system = rm.panda_and_obstacle()
    geometry = system.geometry_model
    placement = pin.SE3(np.eye(3), np.array([0.3, -0.3, 0.6]))
    pairs = hqp.add_obstacle(geometry, "ball", coal.Sphere(0.05), placement,
                             collide_with=["arm0/link6", "arm0/link7"])
    assert pairs == [("arm0/link6", "ball"), ("arm0/link7", "ball")]
    configuration = hqp.Configuration(system.model, system.q0, geometry_model=geometry,
                                      collision_pairs=pairs)
    data = system.model.createData()
    pin.forwardKinematics(system.model, data, system.q0)
    for (link, _), distance in zip(pairs, configuration.distances[-2:], strict=True):
        link_object = geometry.geometryObjects[geometry.getGeometryId(link)]
        link_placement = data.oMi[link_object.parentJoint] * link_object.placement
        expected = coal.distance(
            link_object.geometry, coal.Transform3s(link_placement.rotation,
                                                   link_placement.translation),
            coal.Sphere(0.05), coal.Transform3s(np.eye(3), placement.translation),
            coal.DistanceRequest(), coal.DistanceResult())
        assert distance == pytest.approx(expected, abs=1e-9)
    every = hqp.add_obstacle(geometry, "wall", coal.Box(1.0, 0.1, 1.0), np.eye(4))
    assert len(every) == 5 and all(second == "wall" for _, second in every)
    with pytest.raises(hqp.ConfigurationError, match="already has a 'ball'"):
        hqp.add_obstacle(geometry, "ball", coal.Sphere(0.1), placement)
    with pytest.raises(hqp.ConfigurationError, match="collide_with holds 'nope'"):
        hqp.add_obstacle(geometry, "ball2", coal.Sphere(0.1), placement, collide_with=["nope"])
