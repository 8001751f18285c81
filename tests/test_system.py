"""The cooperative model: counts, names, dynamics blocks, collision pairs and bad input."""

from __future__ import annotations

import itertools

import coal
import numpy as np
import pinocchio as pin
import pytest

import coop
from coop import ArmSpec, ContactSpec, ObjectSpec, ObstacleSpec, build_system, pa10_arm
from coop.model.arms import PANDA_FINGER_REACH, merge_capsules

BOX = (0.35, 0.40, 0.30)


def yaw(angle: float, x: float, y: float, z: float = 0.0) -> pin.SE3:
    return pin.SE3(pin.utils.rotate("z", angle), np.array([x, y, z]))


def three_arm_system(**kwargs) -> coop.CooperativeSystem:
    arms = [
        pa10_arm(yaw(np.pi, 1.1, 0.0)),
        pa10_arm(yaw(np.pi / 2, 0.0, -1.0)),
        pa10_arm(yaw(-np.pi / 2, 0.0, 1.0)),
    ]
    box = ObjectSpec("box", BOX, 3.0, pin.SE3(np.eye(3), np.array([0.0, 0.0, 0.5])))
    contacts = [
        ContactSpec(0, (0.175, 0, 0)),
        ContactSpec(1, (0, -0.2, 0)),
        ContactSpec(2, (0, 0.2, 0)),
    ]
    shelf = ObstacleSpec(coal.Box(0.6, 0.44, 0.04), pin.SE3(np.eye(3), np.array([-0.3, 0, 0.7])))
    return build_system(arms, box, contacts, [shelf], **kwargs)


@pytest.fixture(scope="module")
def system() -> coop.CooperativeSystem:
    return three_arm_system()


@pytest.fixture(scope="module")
def pa10():
    return coop.load_pa10()


def random_q(system: coop.CooperativeSystem, rng: np.random.Generator) -> np.ndarray:
    q = system.q_reference.copy()
    for arm in system.arms:
        q[arm.q_indices] = rng.uniform(arm.lower_limit, arm.upper_limit)
    return q


def test_counts_and_indices(system):
    assert (system.nq, system.nv) == (28, 27)
    assert system.n_contact_rows == 9
    arms_v = np.concatenate([arm.v_indices for arm in system.arms])
    np.testing.assert_array_equal(np.sort(arms_v), np.arange(21))
    np.testing.assert_array_equal(system.actuated_v, np.arange(21))
    np.testing.assert_array_equal(system.object_v, np.arange(21, 27))
    np.testing.assert_array_equal(system.object_q, np.arange(21, 28))
    assert [c.rows for c in system.contacts] == [slice(0, 3), slice(3, 6), slice(6, 9)]


def test_names_follow_the_architecture(system):
    model = system.model
    for k, arm in enumerate(system.arms):
        assert arm.name == f"arm{k}"
        assert arm.joint_names == tuple(f"arm{k}/{j}" for j in coop.PA10_JOINTS)
        assert arm.tip_frame == f"arm{k}/tip"
        assert model.frames[arm.tip_frame_id].name == f"arm{k}/tip"
        assert model.names[arm.tip_joint_id] == f"arm{k}/W2"
    assert model.names[system.object.joint_id] == "object"
    assert model.frames[system.object.frame_id].name == "object"
    assert model.frames[system.object.frame_id].type == pin.FrameType.BODY
    assert [c.frame for c in system.contacts] == [f"object/contact{k}" for k in range(3)]
    geometry = system.collision_model
    assert geometry.geometryObjects[system.object.geometry_id].name == "object"
    assert geometry.geometryObjects[system.obstacles[0].geometry_id].name == "obstacle0"
    for contact in system.contacts:
        assert contact.task.frame_a == system.arms[contact.arm].tip_frame
        assert contact.task.frame_b == contact.frame
        assert contact.task.kind == "point"


def test_each_arm_is_the_pa10_at_its_base(system, pa10):
    """Tip placement and dynamics blocks against standalone PA10 models."""
    arm_model, _ = pa10
    arm_data = arm_model.createData()
    data = system.model.createData()
    q = random_q(system, np.random.default_rng(0))
    placement = pin.SE3(pin.utils.rotate("x", 0.3), np.array([0.1, 0.2, 0.6]))
    q = system.with_object_placement(q, placement)
    pin.framesForwardKinematics(system.model, data, q)
    mass = pin.crba(system.model, data, q)
    gravity = pin.rnea(system.model, data, q, np.zeros(27), np.zeros(27))
    for arm in system.arms:
        qa = q[arm.q_indices]
        pin.framesForwardKinematics(arm_model, arm_data, qa)
        expected = arm.base * arm_data.oMf[arm_model.getFrameId("tip")]
        assert (data.oMf[arm.tip_frame_id].inverse() * expected).isIdentity(1e-12)
        block = mass[np.ix_(arm.v_indices, arm.v_indices)]
        np.testing.assert_allclose(block, pin.crba(arm_model, arm_data, qa), atol=1e-10)
        # no inertial coupling between arms or with the object: separate branches
        others = np.setdiff1d(np.arange(27), arm.v_indices)
        np.testing.assert_allclose(mass[np.ix_(arm.v_indices, others)], 0.0, atol=1e-12)
        # gravity with the base rotated about z only: same torques as the standalone arm
        np.testing.assert_allclose(
            gravity[arm.v_indices],
            pin.rnea(arm_model, arm_data, qa, np.zeros(7), np.zeros(7)),
            atol=1e-10,
        )
    obj = system.object_v
    expected_object = np.diag([3.0, 3.0, 3.0, 0.0, 0.0, 0.0])
    lx, ly, lz = BOX
    expected_object[3:, 3:] = np.diag([ly**2 + lz**2, lx**2 + lz**2, lx**2 + ly**2]) * 3.0 / 12
    np.testing.assert_allclose(mass[np.ix_(obj, obj)], expected_object, atol=1e-12)


def test_limits_armature_and_the_unactuated_object(system):
    model = system.model
    for arm in system.arms:
        np.testing.assert_array_equal(model.armature[arm.v_indices], coop.PA10_ARMATURE)
        np.testing.assert_allclose(arm.effort_limit, [158, 158, 68, 68, 17, 17, 17])
        np.testing.assert_allclose(arm.upper_limit[1], 1.6406)
        np.testing.assert_array_equal(arm.lower_limit, model.lowerPositionLimit[arm.q_indices])
    np.testing.assert_array_equal(model.effortLimit[system.object_v], 0.0)
    np.testing.assert_array_equal(model.armature[system.object_v], 0.0)
    q = pin.randomConfiguration(model)
    assert np.isfinite(q).all()
    assert np.all(np.abs(q[system.object_q][:3]) <= coop.model.build.OBJECT_TRANSLATION_LIMIT)


def test_object_pose_round_trip(system):
    pose = pin.SE3(pin.utils.rotate("y", 0.4), np.array([0.3, -0.1, 0.7]))
    q = system.with_object_placement(system.q_reference, pose)
    assert (system.object_placement(q).inverse() * pose).isIdentity(1e-12)
    np.testing.assert_array_equal(q[system.actuated_v], system.q_reference[system.actuated_v])


def test_contact_frames_sit_on_the_surface_with_z_into_it(system):
    data = system.model.createData()
    pin.framesForwardKinematics(system.model, data, system.q_reference)
    centre = system.object.placement.translation
    for contact in system.contacts:
        frame = data.oMf[system.model.getFrameId(contact.frame)]
        np.testing.assert_allclose(frame.translation, centre + contact.point, atol=1e-12)
        np.testing.assert_allclose(frame.rotation[:, 2], -contact.normal, atol=1e-12)
        np.testing.assert_allclose(frame.rotation @ contact.task.normal, contact.normal)


def pair_set(system) -> set[frozenset[str]]:
    return {frozenset(p) for p in system.collision_pair_names()}


def test_collision_pairs_are_the_ones_that_matter(system):
    pairs = pair_set(system)
    objects = system.collision_model.geometryObjects
    names = {k: [objects[g].name for g in arm.geometry_ids] for k, arm in enumerate(system.arms)}
    for a, b in pairs:
        assert a != b
        arm_a, arm_b = a.split("/")[0], b.split("/")[0]
        if arm_a.startswith("arm") and arm_b.startswith("arm"):
            assert arm_a != arm_b, f"pair inside one arm: {a}, {b}"
    for k, arm in enumerate(system.arms):
        for g in arm.geometry_ids:
            name = objects[g].name
            touches = objects[g].parentJoint == arm.tip_joint_id
            assert (frozenset((name, "object")) in pairs) == (not touches), name
        # the tip link is the probe and the flange
        touching = {objects[g].name for g in arm.geometry_ids
                    if objects[g].parentJoint == arm.tip_joint_id}
        assert touching == {f"arm{k}/link7_0", f"arm{k}/probe_0"}
    assert frozenset(("object", "obstacle0")) in pairs
    # static bases never pair with the static obstacle
    for k in names:
        assert frozenset((f"arm{k}/base_link_0", "obstacle0")) not in pairs
    # every arm's moving links that can reach the shelf pair with it
    assert frozenset(("arm1/probe_0", "obstacle0")) in pairs
    assert frozenset(("arm0/probe_0", "arm1/probe_0")) in pairs


def test_pruned_pairs_never_come_within_the_margin(system):
    """Every candidate pair left out stays beyond pair_margin at random configurations."""
    objects = system.collision_model.geometryObjects
    kept = pair_set(system)
    candidates = []
    static = [o.geometry_id for o in system.obstacles]
    for a, b in itertools.combinations(system.arms, 2):
        candidates += list(itertools.product(a.geometry_ids, b.geometry_ids))
    for arm in system.arms:
        candidates += list(itertools.product(arm.geometry_ids, static))
    pruned = [
        (g1, g2) for g1, g2 in candidates
        if frozenset((objects[g1].name, objects[g2].name)) not in kept
        and not (objects[g1].parentJoint == 0 and objects[g2].parentJoint == 0)
    ]
    assert len(pruned) >= 5  # the check below must check something
    geometry = pin.GeometryModel(system.collision_model)
    geometry.removeAllCollisionPairs()
    for g1, g2 in pruned:
        geometry.addCollisionPair(pin.CollisionPair(g1, g2))
    geometry_data = pin.GeometryData(geometry)
    data = system.model.createData()
    rng = np.random.default_rng(1)
    closest = np.inf
    for _ in range(300):
        pin.computeDistances(system.model, data, geometry, geometry_data, random_q(system, rng))
        closest = min(closest, min(r.min_distance for r in geometry_data.distanceResults))
    assert closest >= 0.1


def test_distances_and_configuration(system):
    distances = system.compute_distances(system.q_reference)
    assert distances.shape == (len(system.collision_model.collisionPairs),)
    configuration = system.configuration(system.q_reference)
    np.testing.assert_allclose(
        [r.min_distance for r in configuration.geometry_data.distanceResults], distances
    )
    jacobian = system.contact_jacobian(configuration)
    assert jacobian.shape == (9, 27)
    assert system.contact_error(configuration).shape == (9,)


def test_panda_arm_with_locked_fingers():
    import example_robot_data

    base = yaw(0.3, 0.2, -0.5)
    system = build_system([coop.panda_arm(base)])
    assert (system.nq, system.nv) == (7, 7)
    assert system.object is None
    arm = system.arms[0]
    assert arm.tip_frame == "arm0/tip"
    full = example_robot_data.load("panda").model
    full_data = full.createData()
    q = np.array(coop.PANDA_READY)
    pin.framesForwardKinematics(full, full_data, np.concatenate([q, [0.0, 0.0]]))
    tcp = full_data.oMf[full.getFrameId("panda_hand_tcp")]
    offset = pin.SE3(np.eye(3), np.array([0.0, 0.0, PANDA_FINGER_REACH]))
    data = system.model.createData()
    pin.framesForwardKinematics(system.model, data, q)
    assert (data.oMf[arm.tip_frame_id].inverse() * (base * tcp * offset)).isIdentity(1e-10)
    # capsules merged from the URDF's cylinder+sphere triples, hand and fingers included
    shapes = [system.collision_model.geometryObjects[g].geometry for g in arm.geometry_ids]
    assert all(isinstance(s, coal.Capsule) for s in shapes)
    link1 = system.collision_model.geometryObjects[
        system.collision_model.getGeometryId("arm0/panda_link1_0")
    ].geometry
    assert link1.halfLength == pytest.approx(0.283 / 2)  # the URDF's full cylinder


def test_merge_capsules_is_the_same_solid():
    geometry = pin.GeometryModel()
    placement = pin.SE3(pin.utils.rotate("x", 0.7), np.array([0.1, 0.0, 0.2]))
    axis = placement.rotation[:, 2]
    geometry.addGeometryObject(pin.GeometryObject("c", 0, 0, placement, coal.Cylinder(0.05, 0.3)))
    for k, s in enumerate((0.15, -0.15)):
        geometry.addGeometryObject(
            pin.GeometryObject(
                f"s{k}", 0, 0, pin.SE3(np.eye(3), placement.translation + s * axis),
                coal.Sphere(0.05),
            )
        )
    lone = pin.GeometryObject("lone", 0, 0, pin.SE3.Identity(), coal.Sphere(0.02))
    geometry.addGeometryObject(lone)
    merged = merge_capsules(geometry)
    assert [o.name for o in merged.geometryObjects] == ["c", "lone"]
    capsule = merged.geometryObjects[0]
    assert isinstance(capsule.geometry, coal.Capsule)

    def distance(shape, where, point):
        return coal.distance(
            shape, coal.Transform3s(where.rotation, where.translation), coal.Sphere(1e-12),
            coal.Transform3s(np.eye(3), point), coal.DistanceRequest(), coal.DistanceResult(),
        )

    rng = np.random.default_rng(2)
    for point in rng.uniform(-0.4, 0.5, size=(200, 3)):
        union = min(distance(o.geometry, o.placement, point) for o in geometry.geometryObjects[:3])
        assert distance(capsule.geometry, capsule.placement, point) == pytest.approx(
            union, abs=1e-9
        )


def test_wall_contact_frame_is_fixed_on_the_universe():
    wall_placement = pin.SE3(pin.utils.rotate("z", 0.2), np.array([0.8, 0.1, 0.5]))
    wall = ObstacleSpec(coal.Box(0.05, 1.0, 1.0), wall_placement)
    system = build_system(
        [pa10_arm(pin.SE3.Identity())],
        contacts=[ContactSpec(0, (-0.025, 0.1, 0.0), "frictionless", surface="obstacle0")],
        obstacles=[wall],
    )
    contact = system.contacts[0]
    assert contact.frame == "obstacle0/contact0"
    frame = system.model.frames[system.model.getFrameId(contact.frame)]
    assert frame.parentJoint == 0
    expected = wall_placement.act(np.array([-0.025, 0.1, 0.0]))
    np.testing.assert_allclose(frame.placement.translation, expected, atol=1e-12)
    np.testing.assert_allclose(contact.normal, [-1, 0, 0])
    # the touching link does not pair with the wall it presses on; the others do
    pairs = pair_set(system)
    assert frozenset(("arm0/probe_0", "obstacle0")) not in pairs
    assert frozenset(("arm0/link4_0", "obstacle0")) in pairs


# --- bad input ---------------------------------------------------------------------------


def test_missing_urdf(tmp_path):
    spec = ArmSpec(pin.SE3.Identity(), "tip", urdf=tmp_path / "missing.urdf")
    with pytest.raises(coop.ModelLoadError, match="missing.urdf"):
        build_system([spec])


def test_unknown_example_robot():
    spec = ArmSpec(pin.SE3.Identity(), "tip", robot="no_such_robot")
    with pytest.raises(coop.ModelLoadError, match="no_such_robot"):
        build_system([spec])


def test_unknown_tip_frame():
    spec = ArmSpec(pin.SE3.Identity(), "fingertip", urdf=coop.pa10_urdf_path())
    with pytest.raises(coop.SystemDefinitionError, match="'fingertip'"):
        build_system([spec])


def test_unknown_locked_joint():
    spec = ArmSpec(pin.SE3.Identity(), "tip", urdf=coop.pa10_urdf_path(), locked_joints=("X9",))
    with pytest.raises(coop.SystemDefinitionError, match="X9"):
        build_system([spec])


def test_contact_point_off_the_surface():
    box = ObjectSpec("box", BOX, 1.0, pin.SE3(np.eye(3), np.array([0.6, 0, 0.5])))
    with pytest.raises(coop.SystemDefinitionError, match=r"not on the surface.*Box"):
        build_system([pa10_arm(pin.SE3.Identity())], box, [ContactSpec(0, (0.1, 0.0, 0.0))])


def test_contact_normal_that_is_not_the_face_normal():
    box = ObjectSpec("box", BOX, 1.0, pin.SE3(np.eye(3), np.array([0.6, 0, 0.5])))
    contact = ContactSpec(0, (-0.175, 0.0, 0.0), normal=(1.0, 0.0, 0.0))
    with pytest.raises(coop.SystemDefinitionError, match="outward normal"):
        build_system([pa10_arm(pin.SE3.Identity())], box, [contact])


def test_contact_on_an_edge_needs_a_normal():
    box = ObjectSpec("box", BOX, 1.0, pin.SE3(np.eye(3), np.array([0.6, 0, 0.5])))
    edge = (-0.175, 0.2, 0.0)
    with pytest.raises(coop.SystemDefinitionError, match="edge"):
        build_system([pa10_arm(pin.SE3.Identity())], box, [ContactSpec(0, edge)])
    system = build_system(
        [pa10_arm(pin.SE3.Identity())], box, [ContactSpec(0, edge, normal=(0, 1, 0))]
    )
    np.testing.assert_allclose(system.contacts[0].normal, [0, 1, 0])


def test_cylinder_object_contacts():
    cylinder = ObjectSpec("cylinder", (0.1, 0.4), 1.0, pin.SE3(np.eye(3), np.array([0.6, 0, 0.5])))
    side = (-0.1 / np.sqrt(2), -0.1 / np.sqrt(2), 0.05)
    system = build_system(
        [pa10_arm(pin.SE3.Identity())], cylinder, [ContactSpec(0, side)]
    )
    np.testing.assert_allclose(system.contacts[0].normal, np.array([-1, -1, 0]) / np.sqrt(2))
    with pytest.raises(coop.SystemDefinitionError, match="not on the surface"):
        build_system([pa10_arm(pin.SE3.Identity())], cylinder, [ContactSpec(0, (0.0, 0.0, 0.1))])


def test_object_inside_an_obstacle():
    box = ObjectSpec("box", BOX, 1.0, pin.SE3(np.eye(3), np.array([0.6, 0, 0.5])))
    block = ObstacleSpec(coal.Box(0.2, 0.2, 0.2), pin.SE3(np.eye(3), np.array([0.6, 0.1, 0.55])))
    with pytest.raises(coop.SystemDefinitionError, match="object is inside.*obstacle0"):
        build_system([pa10_arm(pin.SE3.Identity())], box, [], [block])


def test_arm_base_inside_an_obstacle():
    block = ObstacleSpec(coal.Box(0.5, 0.5, 0.5), pin.SE3.Identity())
    with pytest.raises(coop.SystemDefinitionError, match="arm0's base"):
        build_system([pa10_arm(pin.SE3.Identity())], None, [], [block])


@pytest.mark.parametrize(
    ("spec", "match"),
    [
        (ObjectSpec("sphere", (0.1,), 1.0, pin.SE3.Identity()), "shape='sphere'"),
        (ObjectSpec("box", (0.1, 0.2), 1.0, pin.SE3.Identity()), "size"),
        (ObjectSpec("box", (0.1, -0.2, 0.3), 1.0, pin.SE3.Identity()), "size"),
        (ObjectSpec("box", (0.1, 0.2, 0.3), 0.0, pin.SE3.Identity()), "mass"),
        (ObjectSpec("box", (0.1, 0.2, 0.3), 1.0, pin.SE3.Identity(), -np.eye(3)), "inertia"),
    ],
)
def test_bad_object(spec, match):
    with pytest.raises(coop.SystemDefinitionError, match=match):
        build_system([pa10_arm(yaw(0, 2.0, 0))], spec)


@pytest.mark.parametrize(
    ("contact", "match"),
    [
        (ContactSpec(3, (0.175, 0, 0)), "arm=3"),
        (ContactSpec(0, (0.175, 0, 0), kind="sticky"), "kind='sticky'"),
        (ContactSpec(0, (0.175, 0, 0), surface="table"), "surface='table'"),
        (ContactSpec(0, (0.175, 0, 0), rotation=2 * np.eye(3)), "rotation"),
        (ContactSpec(0, (0.175, 0)), "point"),
    ],
)
def test_bad_contact(contact, match):
    box = ObjectSpec("box", BOX, 1.0, pin.SE3(np.eye(3), np.array([0.6, 0, 0.5])))
    with pytest.raises(coop.SystemDefinitionError, match=match):
        build_system([pa10_arm(pin.SE3.Identity())], box, [contact])


def test_contact_without_an_object():
    with pytest.raises(coop.SystemDefinitionError, match="no object"):
        build_system([pa10_arm(pin.SE3.Identity())], None, [ContactSpec(0, (0.1, 0, 0))])


def test_bad_arguments():
    with pytest.raises(coop.SystemDefinitionError, match="arms is empty"):
        build_system([])
    with pytest.raises(coop.SystemDefinitionError, match="exactly one of urdf and robot"):
        build_system([ArmSpec(pin.SE3.Identity(), "tip")])
    with pytest.raises(coop.SystemDefinitionError, match="q_ref"):
        build_system([pa10_arm(pin.SE3.Identity(), q_ref=np.zeros(6))])
    with pytest.raises(coop.SystemDefinitionError, match="q_ref is outside"):
        build_system([pa10_arm(pin.SE3.Identity(), q_ref=np.full(7, 3.0))])
    with pytest.raises(coop.SystemDefinitionError, match="pair_margin"):
        build_system([pa10_arm(pin.SE3.Identity())], pair_margin=-1.0)
    with pytest.raises(coop.SystemDefinitionError, match="no object"):
        _ = build_system([pa10_arm(pin.SE3.Identity())]).object_v
    assert issubclass(coop.SystemDefinitionError, coop.CoopError)
    assert issubclass(coop.SystemDefinitionError, ValueError)
