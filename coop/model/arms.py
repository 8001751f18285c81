"""Arm descriptions (:class:`ArmSpec`) and loading them into pinocchio and coal models.

An arm is a fixed-base robot loaded from a URDF file (the packaged PA10-7C by default) or
from example-robot-data (for instance the Panda, with its fingers locked by
``pinocchio.buildReducedModel``), placed in the world by its base placement, with a tip
frame where it touches the object.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import coal
import numpy as np
import numpy.typing as npt
import pinocchio as pin

from coop.exceptions import ModelLoadError, SystemDefinitionError
from coop.model.pa10 import PA10_ARMATURE, PA10_TIP_FRAME, cylinders_to_capsules, pa10_urdf_path

Array = npt.NDArray[np.float64]

PANDA_FINGERS: tuple[str, ...] = ("panda_finger_joint1", "panda_finger_joint2")
"""The Panda's finger joints, locked in the cooperative model."""

PANDA_READY: tuple[float, ...] = (0.0, -0.785398, 0.0, -2.35619, 0.0, 1.5707, 0.785398)
"""The Panda's "default" posture of its SRDF [rad] (the neutral one violates joint 4's limits)."""

PANDA_FINGER_REACH = 0.015
"""How far [m] the Panda's closed finger capsules reach beyond ``panda_hand_tcp`` along its z."""


@dataclass(frozen=True, eq=False)
class ArmSpec:
    """How to load one arm and where to put it.

    Exactly one of ``urdf`` and ``robot`` is given.

    Attributes:
        base: Placement of the arm's root frame in the world.
        tip_frame: Name of the arm's frame that touches the object (in the arm's own model).
        urdf: Path of a URDF file.
        robot: Name of an example-robot-data robot (``example_robot_data.load(robot)``).
        locked_joints: Joints to lock (removed with ``pinocchio.buildReducedModel``).
        locked_positions: Positions of the locked joints [rad or m], one per locked joint;
            default the robot's reference posture ``q0`` (example-robot-data) or neutral.
        tip_offset: Placement of the contact point in ``tip_frame``; the cooperative model
            gets a frame ``arm{k}/tip`` there.
        capsules_from_cylinders: Read every collision ``<cylinder>`` of the URDF as a capsule
            of that segment length (the PA10 file's convention; URDF has no capsule).
        armature: Rotor inertia per joint velocity [kg m^2], shape (nv,), or ``None``.
        q_ref: Preferred arm posture, shape (nq,) of the arm; the posture task of the
            initial configuration pulls toward it. Default the neutral configuration.
    """

    base: pin.SE3
    tip_frame: str
    urdf: str | Path | None = None
    robot: str | None = None
    locked_joints: tuple[str, ...] = ()
    locked_positions: tuple[float, ...] | None = None
    tip_offset: pin.SE3 = field(default_factory=pin.SE3.Identity)
    capsules_from_cylinders: bool = False
    armature: tuple[float, ...] | None = None
    q_ref: tuple[float, ...] | None = None


def pa10_arm(base: pin.SE3, q_ref: npt.ArrayLike | None = None) -> ArmSpec:
    """The packaged PA10-7C with its contact probe, tip frame ``tip``.

    Args:
        base: Placement of the arm's base in the world.
        q_ref: Preferred posture, shape (7,) [rad]; default straight up (zero).

    Returns:
        The arm description.
    """
    return ArmSpec(
        base=base,
        tip_frame=PA10_TIP_FRAME,
        urdf=pa10_urdf_path(),
        capsules_from_cylinders=True,
        armature=tuple(float(a) for a in PA10_ARMATURE),
        q_ref=None if q_ref is None else tuple(float(x) for x in np.asarray(q_ref).ravel()),
    )


def panda_arm(
    base: pin.SE3, q_ref: npt.ArrayLike | None = None, finger_opening: float = 0.0
) -> ArmSpec:
    """The example-robot-data Panda with primitive (capsule) collisions, fingers locked.

    The tip sits on the ends of the closed fingers, :data:`PANDA_FINGER_REACH` beyond
    ``panda_hand_tcp``, so a contact there touches the object with the fingertips.

    Args:
        base: Placement of ``panda_link0`` in the world.
        q_ref: Preferred posture, shape (7,) [rad]; default :data:`PANDA_READY`.
        finger_opening: Position of each locked finger joint [m].

    Returns:
        The arm description.
    """
    return ArmSpec(
        base=base,
        tip_frame="panda_hand_tcp",
        robot="panda_collision",
        locked_joints=PANDA_FINGERS,
        locked_positions=(finger_opening, finger_opening),
        tip_offset=pin.SE3(np.eye(3), np.array([0.0, 0.0, PANDA_FINGER_REACH])),
        q_ref=PANDA_READY if q_ref is None else tuple(float(x) for x in np.asarray(q_ref).ravel()),
    )


# URDFs write rpy="1.57 0 0" for a quarter turn, which moves a cylinder's end off its
# spheres by up to 60 um on the Panda's hand.
_CAP_TOLERANCE = 1e-4  # [m]


class LoadedArm(NamedTuple):
    """An arm in its own frame, before it joins the cooperative model.

    Attributes:
        model: Fixed-base pinocchio model (locked joints removed, armature set).
        collision_model: Its coal geometries.
        q_ref: Preferred posture, shape (model.nq,).
    """

    model: pin.Model
    collision_model: pin.GeometryModel
    q_ref: Array


def merge_capsules(collision_model: pin.GeometryModel) -> pin.GeometryModel:
    """Replace each cylinder capped by two spheres of its radius with one exact capsule.

    The union of a cylinder and spheres of its radius centred on its end faces is exactly a
    capsule, so the collision geometry is unchanged (to 0.1 mm: the caps may sit that far from
    the ends) while distances need 3x fewer pairs.
    (example-robot-data's own ``panda_collision`` loader does this conversion with half the
    segment length, which shortens every capsule; we parse the URDF ourselves instead.)

    Args:
        collision_model: Geometry model as parsed from a URDF.

    Returns:
        A new geometry model.
    """
    objects = list(collision_model.geometryObjects)
    spheres_used: set[int] = set()
    capsule_of: dict[int, coal.Capsule] = {}
    for i, obj in enumerate(objects):
        shape = obj.geometry
        if not isinstance(shape, coal.Cylinder):
            continue
        axis = obj.placement.rotation[:, 2]
        ends = [obj.placement.translation + s * shape.halfLength * axis for s in (1.0, -1.0)]
        caps = []
        for end in ends:
            match = next(
                (
                    j
                    for j, other in enumerate(objects)
                    if j not in spheres_used
                    and j not in caps
                    and isinstance(other.geometry, coal.Sphere)
                    and other.parentJoint == obj.parentJoint
                    and abs(other.geometry.radius - shape.radius) < _CAP_TOLERANCE
                    and np.linalg.norm(other.placement.translation - end) < _CAP_TOLERANCE
                ),
                None,
            )
            if match is not None:
                caps.append(match)
        if len(caps) == 2:
            spheres_used.update(caps)
            capsule_of[i] = coal.Capsule(shape.radius, 2.0 * shape.halfLength)
    out = pin.GeometryModel()
    for i, obj in enumerate(objects):
        if i in spheres_used:
            continue
        shape = capsule_of.get(i, obj.geometry)
        out.addGeometryObject(
            pin.GeometryObject(obj.name, obj.parentJoint, obj.parentFrame, obj.placement, shape)
        )
    return out


def _load_urdf(spec: ArmSpec) -> tuple[pin.Model, pin.GeometryModel, Array]:
    path = Path(spec.urdf)  # type: ignore[arg-type]
    if not path.is_file():
        raise ModelLoadError(f"ArmSpec: URDF file {str(path)!r} does not exist")
    try:
        model = pin.buildModelFromUrdf(str(path))
        geometry = pin.buildGeomFromUrdf(
            model, str(path), pin.GeometryType.COLLISION, package_dirs=[str(path.parent)]
        )
    except (RuntimeError, ValueError) as error:
        raise ModelLoadError(f"ArmSpec: pinocchio cannot parse {str(path)!r}: {error}") from error
    if spec.capsules_from_cylinders:
        geometry = cylinders_to_capsules(geometry)
    return model, merge_capsules(geometry), pin.neutral(model)


def _load_example_robot(spec: ArmSpec) -> tuple[pin.Model, pin.GeometryModel, Array]:
    # example_robot_data.load would also parse every visual mesh (0.7 s for the Panda):
    # read the loader's own paths and parse only the model and its collision geometry.
    from example_robot_data import getModelPath
    from example_robot_data.robots_loader import ROBOTS

    loader = ROBOTS.get(spec.robot)  # type: ignore[arg-type]
    if loader is None:
        raise ModelLoadError(
            f"ArmSpec: example-robot-data has no robot {spec.robot!r}; robots are "
            f"{sorted(ROBOTS)}"
        )
    if not loader.urdf_filename or loader.free_flyer:
        raise ModelLoadError(
            f"ArmSpec: example-robot-data robot {spec.robot!r} is not a fixed-base URDF arm"
        )
    relative = str(Path(loader.path) / loader.urdf_subpath / loader.urdf_filename)
    try:
        root = Path(loader.model_path or getModelPath(relative))
        urdf = root / relative
        model = pin.buildModelFromUrdf(str(urdf))
        geometry = pin.buildGeomFromUrdf(
            model, str(urdf), pin.GeometryType.COLLISION, package_dirs=[str(root / ".." / "..")]
        )
    except (OSError, RuntimeError, ValueError) as error:
        raise ModelLoadError(
            f"ArmSpec: cannot load example-robot-data robot {spec.robot!r}: {error}"
        ) from error
    q0 = pin.neutral(model)
    if loader.srdf_filename:
        srdf = str(root / loader.path / loader.srdf_subpath / loader.srdf_filename)
        if loader.has_rotor_parameters:
            pin.loadRotorParameters(model, srdf, False)
            model.armature = np.multiply(
                model.rotorInertia.flat, np.square(model.rotorGearRatio.flat)
            )
        pin.loadReferenceConfigurations(model, srdf, False)
        if loader.ref_posture in model.referenceConfigurations:
            q0 = np.array(model.referenceConfigurations[loader.ref_posture])
    return model, merge_capsules(geometry), q0


def load_arm(spec: ArmSpec, owner: str = "ArmSpec") -> LoadedArm:
    """Load an arm in its own frame.

    Args:
        spec: The arm's description.
        owner: Who asks, for error messages (e.g. ``"arm 1"``).

    Returns:
        The model, its collision model and its preferred posture.

    Raises:
        ModelLoadError: The URDF file is missing or unreadable, or the robot is unknown.
        SystemDefinitionError: Not exactly one of ``urdf`` and ``robot``, an unknown locked
            joint or tip frame, or shapes of ``armature``, ``q_ref``, ``locked_positions``
            that do not match the model.
    """
    model, geometry, q_default = _load_source(spec, owner)
    if spec.locked_joints:
        model, geometry, q_default = _lock_joints(model, geometry, q_default, spec, owner)
    if not model.existFrame(spec.tip_frame):
        frames = [frame.name for frame in model.frames]
        raise SystemDefinitionError(
            f"{owner}: tip frame {spec.tip_frame!r} is not a frame of the arm; frames are "
            f"{frames}"
        )
    if spec.armature is not None:
        model.armature = _checked_armature(spec.armature, model.nv, owner)
    q_ref = q_default if spec.q_ref is None else np.asarray(spec.q_ref, dtype=float)
    _check_posture(model, q_ref, owner)
    return LoadedArm(model, geometry, q_ref)


def _load_source(spec: ArmSpec, owner: str) -> tuple[pin.Model, pin.GeometryModel, Array]:
    """The arm's model, collision model and default posture, from its URDF or robot name."""
    if (spec.urdf is None) == (spec.robot is None):
        raise SystemDefinitionError(
            f"{owner}: give exactly one of urdf and robot, got urdf={spec.urdf!r}, "
            f"robot={spec.robot!r}"
        )
    try:
        if spec.urdf is not None:
            return _load_urdf(spec)
        return _load_example_robot(spec)
    except ModelLoadError as error:
        raise ModelLoadError(f"{owner}: {error}") from error


def _lock_joints(
    model: pin.Model, geometry: pin.GeometryModel, q_default: Array, spec: ArmSpec, owner: str
) -> tuple[pin.Model, pin.GeometryModel, Array]:
    """The arm without its locked joints (held at ``locked_positions``, default ``q_default``)."""
    unknown = [name for name in spec.locked_joints if not model.existJointName(name)]
    if unknown:
        raise SystemDefinitionError(
            f"{owner}: locked joints {unknown} are not joints of the arm; joints are "
            f"{list(model.names)[1:]}"
        )
    q_lock = q_default.copy()
    if spec.locked_positions is not None:
        if len(spec.locked_positions) != len(spec.locked_joints):
            raise SystemDefinitionError(
                f"{owner}: locked_positions has {len(spec.locked_positions)} values for "
                f"{len(spec.locked_joints)} locked joints"
            )
        for name, value in zip(spec.locked_joints, spec.locked_positions, strict=True):
            joint = model.joints[model.getJointId(name)]
            q_lock[joint.idx_q] = value
    keep = [i for i in range(1, model.njoints) if model.names[i] not in spec.locked_joints]
    ids = [model.getJointId(name) for name in spec.locked_joints]
    q_kept = np.concatenate(
        [np.zeros(0)]
        + [q_default[model.joints[i].idx_q : model.joints[i].idx_q + model.joints[i].nq]
           for i in keep]
    )
    reduced, reduced_geometry = pin.buildReducedModel(model, geometry, ids, q_lock)
    return reduced, reduced_geometry, q_kept


def _checked_armature(values: tuple[float, ...], nv: int, owner: str) -> Array:
    armature = np.asarray(values, dtype=float)
    if armature.shape != (nv,) or np.any(armature < 0) or not np.isfinite(armature).all():
        raise SystemDefinitionError(
            f"{owner}: armature must be {nv} finite non-negative values [kg m^2], "
            f"got shape {armature.shape}"
        )
    return armature.copy()


def _check_posture(model: pin.Model, q_ref: Array, owner: str) -> None:
    """``q_ref`` is a finite arm posture within the joint limits."""
    if q_ref.shape != (model.nq,) or not np.isfinite(q_ref).all():
        raise SystemDefinitionError(
            f"{owner}: q_ref must be {model.nq} finite values, got shape {q_ref.shape}"
        )
    outside = np.flatnonzero(
        (q_ref < model.lowerPositionLimit - 1e-12) | (q_ref > model.upperPositionLimit + 1e-12)
    )
    if outside.size:
        raise SystemDefinitionError(
            f"{owner}: q_ref is outside the joint limits at arm q index {int(outside[0])}: "
            f"{q_ref[outside[0]]} not in [{model.lowerPositionLimit[outside[0]]}, "
            f"{model.upperPositionLimit[outside[0]]}]"
        )
