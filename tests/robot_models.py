"""Test models built in code, offline: Panda arms, a free-flying box, capsules.

Every model here comes from pinocchio's sample models or example_robot_data's
Panda (installed wheel, no network), assembled with pinocchio calls.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import coal
import example_robot_data as erd
import numpy as np
import pinocchio as pin

PANDA_READY = np.array([0.0, -0.785398, 0.0, -2.356194, 0.0, 1.570796, 0.785398])
"""Panda 'ready' joint configuration [rad]."""

LINK_RADIUS = 0.06  # [m] capsule radius around each Panda link segment
BOX_SIZE = 0.3  # [m] side of the carried box


def panda_arm() -> pin.Model:
    """The 7-dof Panda arm of example_robot_data, fingers locked."""
    robot = erd.load("panda")
    lock = [robot.model.getJointId(n) for n in ("panda_finger_joint1", "panda_finger_joint2")]
    return pin.buildReducedModel(robot.model, lock, robot.q0)


def prefixed(model: pin.Model, prefix: str) -> pin.Model:
    """A copy of ``model`` with every joint and frame name prefixed."""
    renamed = pin.Model(model)
    for i in range(1, renamed.njoints):
        renamed.names[i] = prefix + renamed.names[i]
    for i in range(1, renamed.nframes):
        renamed.frames[i].name = prefix + renamed.frames[i].name  # slices are copies
    return renamed


def _capsule_between(origin: np.ndarray, end: np.ndarray, radius: float) -> tuple[pin.SE3, object]:
    """Capsule (placement, shape) covering the segment origin-end of one body."""
    axis = end - origin
    length = float(np.linalg.norm(axis))
    rotation = pin.Quaternion.FromTwoVectors(np.array([0.0, 0.0, 1.0]), axis / length)
    return pin.SE3(rotation.matrix(), (origin + end) / 2), coal.Capsule(radius, length)


def add_link_capsules(
    model: pin.Model, geometry: pin.GeometryModel, prefix: str, radius: float = LINK_RADIUS
) -> list[str]:
    """Capsules around the Panda links of arm ``prefix``; returns their names.

    Each capsule joins a joint's origin to its child's (or, for joint 7, to the
    tool centre point), in the joint's frame; zero-length segments are skipped.
    """
    names = []
    for k in range(1, 8):
        joint = model.getJointId(f"{prefix}panda_joint{k}")
        if k < 7:
            end = model.jointPlacements[model.getJointId(f"{prefix}panda_joint{k + 1}")].translation
        else:
            end = model.frames[model.getFrameId(f"{prefix}panda_hand_tcp")].placement.translation
        if np.linalg.norm(end) < 1e-6:
            continue
        placement, shape = _capsule_between(np.zeros(3), end.copy(), radius)
        name = f"{prefix}link{k}"
        geometry.addGeometryObject(pin.GeometryObject(name, joint, placement, shape))
        names.append(name)
    return names


@dataclass
class RobotSystem:
    """A model with its geometries and the names the tests need."""

    model: pin.Model
    geometry_model: pin.GeometryModel
    q0: np.ndarray
    tips: list[str] = field(default_factory=list)
    contacts: list[str] = field(default_factory=list)
    normals: list[np.ndarray] = field(default_factory=list)


def panda_and_obstacle(obstacle_position=(0.5, 0.0, 0.35), obstacle_radius=0.08) -> RobotSystem:
    """One Panda with link capsules and a static sphere obstacle ``obstacle0``.

    Collision pairs: every link capsule of the forearm and hand with the
    obstacle.
    """
    arm = prefixed(panda_arm(), "arm0/")
    geometry = pin.GeometryModel()
    links = add_link_capsules(arm, geometry, "arm0/")
    obstacle = geometry.addGeometryObject(
        pin.GeometryObject(
            "obstacle0", 0, pin.SE3(np.eye(3), np.array(obstacle_position)),
            coal.Sphere(obstacle_radius),
        )
    )
    for name in links:
        geometry.addCollisionPair(pin.CollisionPair(geometry.getGeometryId(name), obstacle))
    return RobotSystem(arm, geometry, PANDA_READY.copy(), tips=["arm0/panda_hand_tcp"])


def arms_and_box(n_arms: int = 2, spacing: float = 0.9) -> RobotSystem:
    """``n_arms`` Pandas facing a free-flying box ``object`` between them.

    Arm ``k`` stands at ``y = (k - (n-1)/2) * spacing``; the box has one
    contact frame ``object/contact{k}`` at the centre of the face towards arm
    ``k``, with its z axis pointing into the box (the tool's approach axis), so
    the outward normal in the contact frame is ``(0, 0, -1)``. ``q0`` has the
    arms at 'ready' and the box at ``(0.45, 0, 0.45)``; contacts are not
    closed. Geometries: the link capsules and the box (no pairs).
    """
    arm = panda_arm()
    model = pin.Model()
    geometry = pin.GeometryModel()
    tips, contacts, normals = [], [], []
    for k in range(n_arms):
        y = (k - (n_arms - 1) / 2) * spacing
        model = pin.appendModel(
            model, prefixed(arm, f"arm{k}/"), 0, pin.SE3(np.eye(3), np.array([0.0, y, 0.0]))
        )
    for k in range(n_arms):
        add_link_capsules(model, geometry, f"arm{k}/")
        tips.append(f"arm{k}/panda_hand_tcp")
    joint = model.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), "object")
    model.appendBodyToJoint(
        joint, pin.Inertia.FromBox(2.0, BOX_SIZE, BOX_SIZE, BOX_SIZE), pin.SE3.Identity()
    )
    joint_frame = model.addJointFrame(joint, 0)
    body = model.addBodyFrame("object", joint, pin.SE3.Identity(), joint_frame)
    for k in range(n_arms):
        y = (k - (n_arms - 1) / 2) * spacing
        side = -1.0 if y < 0 else 1.0
        inward = np.array([0.0, -side, 0.0])
        x_axis = np.array([1.0, 0.0, 0.0])
        rotation = np.column_stack([x_axis, np.cross(inward, x_axis), inward])
        placement = pin.SE3(rotation, -inward * BOX_SIZE / 2)
        name = f"object/contact{k}"
        model.addFrame(pin.Frame(name, joint, body, placement, pin.FrameType.OP_FRAME))
        contacts.append(name)
        normals.append(np.array([0.0, 0.0, -1.0]))
    geometry.addGeometryObject(
        pin.GeometryObject(
            "object", joint, pin.SE3.Identity(), coal.Box(BOX_SIZE, BOX_SIZE, BOX_SIZE)
        )
    )
    # bounded box pose for pin.randomConfiguration (the default is +-1.8e308)
    lower, upper = model.lowerPositionLimit.copy(), model.upperPositionLimit.copy()
    index = model.idx_qs[joint]
    lower[index:index + 3], upper[index:index + 3] = -1.0, 1.0
    lower[index + 3:index + 7], upper[index + 3:index + 7] = -1.0, 1.0
    model.lowerPositionLimit, model.upperPositionLimit = lower, upper
    q0 = pin.neutral(model)
    for k in range(n_arms):
        index = model.idx_qs[model.getJointId(f"arm{k}/panda_joint1")]
        q0[index:index + 7] = PANDA_READY
    q0[model.idx_qs[joint]:model.idx_qs[joint] + 3] = (0.45, 0.0, 0.45)
    return RobotSystem(model, geometry, q0, tips=tips, contacts=contacts, normals=normals)


def random_configuration(model: pin.Model, rng: np.random.Generator) -> np.ndarray:
    """A random q within the model's position limits (unit quaternions)."""
    lower, upper = model.lowerPositionLimit, model.upperPositionLimit
    assert np.isfinite(upper - lower).all(), "set finite position limits first"
    return pin.normalize(model, rng.uniform(lower, upper))


def random_velocity(model: pin.Model, rng: np.random.Generator) -> np.ndarray:
    """A random velocity of the model, entries in [-1, 1]."""
    return rng.uniform(-1.0, 1.0, model.nv)


def add_collision_pairs(geometry: pin.GeometryModel, pairs: list[tuple[str, str]]) -> None:
    """Register collision pairs by geometry name (before creating GeometryData)."""
    for first, second in pairs:
        geometry.addCollisionPair(
            pin.CollisionPair(geometry.getGeometryId(first), geometry.getGeometryId(second))
        )


BOX_SYSTEM_PAIRS = [
    ("arm0/link4", "object"), ("arm0/link6", "object"), ("arm1/link7", "object"),
    ("arm0/link4", "arm1/link4"), ("arm0/link7", "arm1/link4"), ("arm0/link3", "arm1/link7"),
]
"""Capsule-box and capsule-capsule pairs of :func:`arms_and_box` with two arms."""


def close_contacts(
    system: RobotSystem, kind: str, tolerance: float = 1e-13, iterations: int = 50
) -> np.ndarray:
    """``system.q0`` projected onto Phi = 0 of all tip/contact pairs (Gauss-Newton).

    Uses hqp.ContactTask's Phi and J_Phi, whose consistency the Jacobian tests
    check, and pin.integrate; raises if it does not converge.
    """
    import hqp  # the tests' subject, imported late to keep the models independent of it

    model = system.model
    q = system.q0.copy()
    configuration = hqp.Configuration(model, q)
    tasks = [
        hqp.ContactTask(model, tip, contact, kind=kind, normal=normal)
        for tip, contact, normal in zip(system.tips, system.contacts, system.normals, strict=True)
    ]
    for _ in range(iterations):
        phi = np.concatenate([task.compute_error(configuration) for task in tasks])
        if np.abs(phi).max() < tolerance:
            return q
        jacobian = np.vstack([task.compute_jacobian(configuration) for task in tasks])
        q = pin.integrate(model, q, -np.linalg.pinv(jacobian) @ phi)
        configuration.update(q)
    raise RuntimeError(f"close_contacts({kind!r}) did not converge: |Phi| = {np.abs(phi).max()}")
