"""Build the cooperative system from its specs: :func:`build_system`.

The builder is a sequence of steps on one pinocchio model and one coal geometry model:
check the specs, append the arms, add the object (a free-flyer), the obstacles, the contact
frames and their tasks, then the collision pairs that matter and the static clearance, and
last the reference configuration. Names follow docs/architecture.md (see
:mod:`coop.model.system`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import coal
import numpy as np
import numpy.typing as npt
import pinocchio as pin

import hqp
from coop._checks import checked_vector, is_count
from coop.exceptions import SystemDefinitionError
from coop.model.arms import ArmSpec, LoadedArm, load_arm
from coop.model.collision_pairs import bounding_sphere, can_come_close, geometry_reach
from coop.model.specs import CONTACT_KINDS, ContactSpec, ObjectSpec, ObstacleSpec
from coop.model.surfaces import SURFACE_TOLERANCE, frame_from_normal, surface_normals
from coop.model.system import ArmInfo, ContactInfo, CooperativeSystem, ObjectInfo, ObstacleInfo

Array = npt.NDArray[np.float64]
IndexArray = npt.NDArray[np.intp]

OBJECT_TRANSLATION_LIMIT = 10.0
"""Bound [m] on each coordinate of the object's position, so that
``pinocchio.randomConfiguration`` stays finite (the free-flyer default is +-1.8e308)."""


def build_system(
    arms: Sequence[ArmSpec],
    object: ObjectSpec | None = None,  # noqa: A002 - the paper's word
    contacts: Sequence[ContactSpec] = (),
    obstacles: Sequence[ObstacleSpec] = (),
    *,
    pair_margin: float = 0.1,
) -> CooperativeSystem:
    """Build the cooperative system: one model, one geometry model, contacts and pairs.

    Collision pairs (the pairs that matter): every geometry of each arm against every
    obstacle and against every geometry of each other arm; the object against every
    obstacle; every arm geometry against the object except those on the link that carries
    the arm's tip when that arm touches the object (the tip is in contact by design); the
    same exception for an obstacle an arm's tip touches. Pairs of two static geometries are
    left out, and so is any pair that a reach bound proves always farther apart than
    ``pair_margin`` (see :mod:`coop.model.collision_pairs`).

    Args:
        arms: The arms, in order: arm ``k`` gets the prefix ``arm{k}/``.
        object: The held object, or ``None``.
        contacts: Contacts between arm tips and the object or an obstacle; their rows are
            stacked in this order.
        obstacles: Static obstacles, named ``obstacle{j}`` in this order.
        pair_margin: Pairs that may come within this distance [m] are kept; it should be at
            least the collision-avoidance influence distance.

    Returns:
        The :class:`CooperativeSystem`.

    Raises:
        ModelLoadError: An arm's URDF is missing or unreadable, or its robot unknown.
        SystemDefinitionError: No arm, a negative ``pair_margin``, an unknown tip frame, a
            contact point off its surface or with a wrong normal, a contact on a missing
            object or obstacle or by a missing arm, a bad object size, mass or inertia, or
            an object or an arm base inside (or touching) an obstacle.
    """
    arms, contacts, obstacles = tuple(arms), tuple(contacts), tuple(obstacles)
    _check_specs(arms, object, contacts, obstacles, pair_margin)
    loaded = [load_arm(spec, owner=f"arm {k}") for k, spec in enumerate(arms)]
    model, geometry, arm_infos = _append_arms(arms, loaded)
    object_info = _add_object(model, geometry, object)
    obstacle_infos = _add_obstacles(geometry, obstacles)
    frames = _add_contact_frames(model, contacts, object_info, obstacle_infos)
    contact_infos = _make_contacts(model, contacts, frames, arm_infos)
    reaches = [geometry_reach(arm.model, arm.collision_model) for arm in loaded]
    _add_collision_pairs(
        geometry, arm_infos, reaches, object_info, obstacle_infos, contact_infos, pair_margin
    )
    _check_static_clearance(geometry, arm_infos, object_info, obstacle_infos)
    return CooperativeSystem(
        model=model,
        collision_model=geometry,
        arms=tuple(arm_infos),
        object=object_info,
        contacts=tuple(contact_infos),
        obstacles=tuple(obstacle_infos),
        q_reference=_reference_configuration(model, arm_infos, object_info),
    )


def _check_specs(
    arms: tuple[ArmSpec, ...],
    object_spec: ObjectSpec | None,
    contacts: tuple[ContactSpec, ...],
    obstacles: tuple[ObstacleSpec, ...],
    pair_margin: float,
) -> None:
    """The checks that need no model: counts, the margin, each contact's arm, kind, surface."""
    if not arms:
        raise SystemDefinitionError("build_system: arms is empty; give at least one ArmSpec")
    if not np.isfinite(pair_margin) or pair_margin < 0:
        raise SystemDefinitionError(
            f"build_system: pair_margin must be >= 0 [m], got {pair_margin}"
        )
    obstacle_names = [f"obstacle{j}" for j in range(len(obstacles))]
    for c, spec in enumerate(contacts):
        owner = f"contact {c}"
        if not (is_count(spec.arm, 0) and spec.arm < len(arms)):
            raise SystemDefinitionError(
                f"{owner}: arm={spec.arm!r} is not an arm index in [0, {len(arms)})"
            )
        if spec.kind not in CONTACT_KINDS:
            raise SystemDefinitionError(
                f"{owner}: kind={spec.kind!r} is not one of {list(CONTACT_KINDS)}"
            )
        if spec.surface == "object" and object_spec is None:
            raise SystemDefinitionError(f"{owner}: surface 'object' but the system has no object")
        if spec.surface != "object" and spec.surface not in obstacle_names:
            raise SystemDefinitionError(
                f"{owner}: surface={spec.surface!r} is neither 'object' nor an obstacle name "
                f"{obstacle_names}"
            )


def _append_arms(
    specs: tuple[ArmSpec, ...], loaded: list[LoadedArm]
) -> tuple[pin.Model, pin.GeometryModel, list[ArmInfo]]:
    """The arms in one model, each at its base, and what each one is inside it."""
    model, geometry = pin.Model(), pin.GeometryModel()
    for k, (spec, arm) in enumerate(zip(specs, loaded, strict=True)):
        # appendModel refuses duplicate names: prefix every name first.
        arm_model, arm_geometry = _prefixed(arm, f"arm{k}/")
        model, geometry = pin.appendModel(model, arm_model, geometry, arm_geometry, 0, spec.base)
    infos = [
        _describe_arm(model, geometry, k, spec, arm)
        for k, (spec, arm) in enumerate(zip(specs, loaded, strict=True))
    ]
    return model, geometry, infos


def _prefixed(loaded: LoadedArm, prefix: str) -> tuple[pin.Model, pin.GeometryModel]:
    model = pin.Model(loaded.model)
    for i in range(1, model.njoints):
        model.names[i] = prefix + model.names[i]
    # m.frames[1:] would be a copy: rename through indices (pinocchio-api.md section 1).
    for i in range(1, model.nframes):
        model.frames[i].name = prefix + model.frames[i].name
    geometry = pin.GeometryModel(loaded.collision_model)
    for obj in geometry.geometryObjects:
        obj.name = prefix + obj.name
    return model, geometry


def _describe_arm(
    model: pin.Model, geometry: pin.GeometryModel, k: int, spec: ArmSpec, arm: LoadedArm
) -> ArmInfo:
    """Arm ``k``'s indices, limits and tip frame; restores its armature (appendModel drops it)."""
    prefix = f"arm{k}/"
    joint_ids = tuple(
        model.getJointId(prefix + arm.model.names[i]) for i in range(1, arm.model.njoints)
    )
    q_idx, v_idx = _joint_coordinates(model, joint_ids)
    armature = np.array(model.armature)
    armature[v_idx] = np.array(arm.model.armature)
    model.armature = armature
    tip_id = _add_tip_frame(model, k, spec)
    return ArmInfo(
        name=f"arm{k}",
        index=k,
        joint_ids=joint_ids,
        joint_names=tuple(model.names[j] for j in joint_ids),
        q_indices=q_idx,
        v_indices=v_idx,
        tip_frame=f"arm{k}/tip",
        tip_frame_id=tip_id,
        tip_joint_id=model.frames[tip_id].parentJoint,
        geometry_ids=tuple(
            g for g, obj in enumerate(geometry.geometryObjects) if obj.name.startswith(prefix)
        ),
        base=spec.base.copy(),
        lower_limit=model.lowerPositionLimit[q_idx].copy(),
        upper_limit=model.upperPositionLimit[q_idx].copy(),
        velocity_limit=model.velocityLimit[v_idx].copy(),
        effort_limit=model.effortLimit[v_idx].copy(),
        q_ref=arm.q_ref.copy(),
    )


def _joint_coordinates(
    model: pin.Model, joint_ids: tuple[int, ...]
) -> tuple[IndexArray, IndexArray]:
    """The indices in ``q`` and in ``v`` of the coordinates of ``joint_ids``, in order."""
    joints = [model.joints[j] for j in joint_ids]
    q_idx = np.concatenate([np.arange(j.idx_q, j.idx_q + j.nq) for j in joints])
    v_idx = np.concatenate([np.arange(j.idx_v, j.idx_v + j.nv) for j in joints])
    return q_idx.astype(np.intp), v_idx.astype(np.intp)


def _add_tip_frame(model: pin.Model, k: int, spec: ArmSpec) -> int:
    """The frame ``arm{k}/tip``: the arm's own ``tip`` or a new frame at the offset."""
    tip_name = f"arm{k}/tip"
    own_tip = model.getFrameId(f"arm{k}/{spec.tip_frame}")
    if spec.tip_frame == "tip" and spec.tip_offset.isIdentity():
        return own_tip
    if model.existFrame(tip_name):
        raise SystemDefinitionError(
            f"arm {k}: the arm has its own frame 'tip' but tip_frame is "
            f"{spec.tip_frame!r} with an offset; the name {tip_name!r} is taken"
        )
    parent = model.frames[own_tip]
    return model.addFrame(
        pin.Frame(
            tip_name,
            parent.parentJoint,
            own_tip,
            parent.placement * spec.tip_offset,
            pin.FrameType.OP_FRAME,
        )
    )


def _add_object(
    model: pin.Model, geometry: pin.GeometryModel, spec: ObjectSpec | None
) -> ObjectInfo | None:
    """The object: a free-flyer with finite translation limits and no actuation."""
    if spec is None:
        return None
    shape = spec.coal_shape()
    inertia = spec.pin_inertia()
    joint = model.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), "object")
    model.appendBodyToJoint(joint, inertia, pin.SE3.Identity())
    joint_frame = model.addJointFrame(joint, 0)
    body_frame = model.addBodyFrame("object", joint, pin.SE3.Identity(), joint_frame)
    idx_q, idx_v = model.joints[joint].idx_q, model.joints[joint].idx_v
    lower, upper = np.array(model.lowerPositionLimit), np.array(model.upperPositionLimit)
    lower[idx_q : idx_q + 3] = -OBJECT_TRANSLATION_LIMIT
    upper[idx_q : idx_q + 3] = OBJECT_TRANSLATION_LIMIT
    lower[idx_q + 3 : idx_q + 7], upper[idx_q + 3 : idx_q + 7] = -1.0, 1.0
    model.lowerPositionLimit, model.upperPositionLimit = lower, upper
    effort = np.array(model.effortLimit)
    effort[idx_v : idx_v + 6] = 0.0  # unactuated
    model.effortLimit = effort
    geometry_id = geometry.addGeometryObject(
        pin.GeometryObject("object", joint, body_frame, pin.SE3.Identity(), shape)
    )
    return ObjectInfo(
        joint_id=joint,
        frame_id=body_frame,
        q_indices=np.arange(idx_q, idx_q + 7, dtype=np.intp),
        v_indices=np.arange(idx_v, idx_v + 6, dtype=np.intp),
        geometry_id=geometry_id,
        shape=shape,
        spec=spec,
    )


def _add_obstacles(
    geometry: pin.GeometryModel, obstacles: tuple[ObstacleSpec, ...]
) -> list[ObstacleInfo]:
    """Each obstacle a geometry ``obstacle{j}`` fixed to the world."""
    infos = []
    for j, spec in enumerate(obstacles):
        gid = geometry.addGeometryObject(
            pin.GeometryObject(f"obstacle{j}", 0, 0, spec.placement, spec.shape)
        )
        infos.append(ObstacleInfo(f"obstacle{j}", gid, spec.shape, spec.placement.copy()))
    return infos


class _ContactFrame(NamedTuple):
    """A contact frame added to the model, in its surface body's frame."""

    name: str
    point: Array
    normal: Array
    rotation: Array


def _add_contact_frames(
    model: pin.Model,
    contacts: tuple[ContactSpec, ...],
    object_info: ObjectInfo | None,
    obstacles: list[ObstacleInfo],
) -> list[_ContactFrame]:
    """Contact frames ``{surface}/contact{c}``: z along -normal (see ContactSpec.rotation)."""
    # Per surface: its shape, its body's placement, parent joint and frame.
    surfaces = {o.name: (o.shape, o.placement, 0, 0) for o in obstacles}
    if object_info is not None:
        surfaces["object"] = (
            object_info.shape, pin.SE3.Identity(), object_info.joint_id, object_info.frame_id
        )
    frames = []
    for c, spec in enumerate(contacts):
        shape, body_placement, parent_joint, parent_frame = surfaces[spec.surface]
        point, normal, rotation = _contact_frame(spec, shape, f"contact {c}")
        name = f"{spec.surface}/contact{c}"
        model.addFrame(
            pin.Frame(
                name,
                parent_joint,
                parent_frame,
                body_placement * pin.SE3(rotation, point),
                pin.FrameType.OP_FRAME,
            )
        )
        frames.append(_ContactFrame(name, point, normal, rotation))
    return frames


def _contact_frame(
    spec: ContactSpec, shape: coal.CollisionGeometry, owner: str
) -> tuple[Array, Array, Array]:
    """Point, outward normal and frame rotation of a contact, in the surface body's frame."""
    point = checked_vector(spec.point, 3, f"{owner}: point", SystemDefinitionError)
    normals = surface_normals(shape, point)
    if not normals:
        raise SystemDefinitionError(
            f"{owner}: point {point.tolist()} is not on the surface of {spec.surface!r} "
            f"(a {type(shape).__name__}; tolerance {SURFACE_TOLERANCE} m)"
        )
    if spec.normal is None:
        if len(normals) > 1:
            raise SystemDefinitionError(
                f"{owner}: point {point.tolist()} is on an edge of {spec.surface!r}; give the "
                f"normal of the face to use, one of {[n.tolist() for n in normals]}"
            )
        normal = normals[0]
    else:
        normal = checked_vector(spec.normal, 3, f"{owner}: normal", SystemDefinitionError)
        normal = normal / max(np.linalg.norm(normal), 1e-300)
        if not any(np.linalg.norm(normal - n) < 1e-6 for n in normals):
            raise SystemDefinitionError(
                f"{owner}: normal {normal.tolist()} is not the outward normal of "
                f"{spec.surface!r} at {point.tolist()}, which is "
                f"{' or '.join(str(n.tolist()) for n in normals)}"
            )
    if spec.rotation is None:
        return point, normal, frame_from_normal(normal)
    rotation = np.asarray(spec.rotation, dtype=float)
    if (
        rotation.shape != (3, 3)
        or not np.allclose(rotation.T @ rotation, np.eye(3), atol=1e-9)
        or np.linalg.det(rotation) < 0
    ):
        raise SystemDefinitionError(f"{owner}: rotation must be a (3, 3) rotation matrix")
    return point, normal, rotation


def _make_contacts(
    model: pin.Model,
    contacts: tuple[ContactSpec, ...],
    frames: list[_ContactFrame],
    arms: list[ArmInfo],
) -> list[ContactInfo]:
    """Each contact's task (arm tip against its frame) and its rows in the stacked ``Phi``."""
    infos = []
    row = 0
    for c, (spec, frame) in enumerate(zip(contacts, frames, strict=True)):
        task = hqp.ContactTask(
            model,
            arms[spec.arm].tip_frame,
            frame.name,
            kind=spec.kind,
            normal=frame.rotation.T @ frame.normal,  # the task wants the normal in frame b
            gain=spec.gain,
            name=f"contact{c}",
        )
        rows = CONTACT_KINDS[spec.kind]
        infos.append(
            ContactInfo(
                name=f"contact{c}",
                index=c,
                arm=spec.arm,
                task=task,
                kind=spec.kind,
                frame=frame.name,
                surface=spec.surface,
                point=frame.point,
                normal=frame.normal,
                rows=slice(row, row + rows),
            )
        )
        row += rows
    return infos


def _add_collision_pairs(
    geometry: pin.GeometryModel,
    arms: list[ArmInfo],
    reaches: list[Array],
    object_info: ObjectInfo | None,
    obstacles: list[ObstacleInfo],
    contacts: list[ContactInfo],
    margin: float,
) -> None:
    """The pairs that matter (see :func:`build_system`), in a fixed order."""
    objects = geometry.geometryObjects
    # Per arm geometry: the ball (root origin, reach) that contains it for every q.
    balls = [
        {gid: (arm.base.translation, reaches[k][i]) for i, gid in enumerate(arm.geometry_ids)}
        for k, arm in enumerate(arms)
    ]
    spheres = {o.geometry_id: bounding_sphere(o.shape, o.placement) for o in obstacles}
    candidates: list[tuple[int, int]] = []
    for a, arm in enumerate(arms):
        for obstacle in obstacles:
            skip = _tip_link(objects, arm, contacts, obstacle.name)
            centre, radius = spheres[obstacle.geometry_id]
            candidates += [
                (gid, obstacle.geometry_id)
                for gid, (base, reach) in balls[a].items()
                if gid not in skip and can_come_close(base, reach, centre, radius, margin)
            ]
        for other in arms[a + 1 :]:
            candidates += [
                (gid_a, gid_b)
                for gid_a, (base_a, reach_a) in balls[a].items()
                for gid_b, (base_b, reach_b) in balls[other.index].items()
                if can_come_close(base_a, reach_a, base_b, reach_b, margin)
            ]
        if object_info is not None:
            skip = _tip_link(objects, arm, contacts, "object")
            candidates += [(g, object_info.geometry_id) for g in arm.geometry_ids if g not in skip]
    if object_info is not None:
        candidates += [(object_info.geometry_id, o.geometry_id) for o in obstacles]
    for first, second in candidates:
        if objects[first].parentJoint == 0 and objects[second].parentJoint == 0:
            continue  # two static bodies: their distance never changes
        geometry.addCollisionPair(pin.CollisionPair(first, second))


def _tip_link(
    objects: Sequence[pin.GeometryObject], arm: ArmInfo, contacts: list[ContactInfo], surface: str
) -> set[int]:
    """Geometries of the link that carries the arm's tip when the arm touches ``surface``."""
    if not any(c.arm == arm.index and c.surface == surface for c in contacts):
        return set()
    return {gid for gid in arm.geometry_ids if objects[gid].parentJoint == arm.tip_joint_id}


def _check_static_clearance(
    geometry: pin.GeometryModel,
    arms: list[ArmInfo],
    object_info: ObjectInfo | None,
    obstacles: list[ObstacleInfo],
) -> None:
    """Reject an object (at its initial pose) or an arm base inside or touching an obstacle."""
    objects = geometry.geometryObjects
    bodies: list[tuple[str, coal.CollisionGeometry, pin.SE3]] = []
    if object_info is not None:
        bodies.append(("the object", object_info.shape, object_info.placement))
    for arm in arms:
        for gid in arm.geometry_ids:
            if objects[gid].parentJoint == 0:  # fixed to the world: the arm's base
                bodies.append(
                    (f"{arm.name}'s base geometry {objects[gid].name!r}",
                     objects[gid].geometry, objects[gid].placement)
                )
    for label, shape, placement in bodies:
        for obstacle in obstacles:
            result = coal.DistanceResult()
            distance = coal.distance(
                shape,
                coal.Transform3s(placement.rotation, placement.translation),
                obstacle.shape,
                coal.Transform3s(obstacle.placement.rotation, obstacle.placement.translation),
                coal.DistanceRequest(),
                result,
            )
            if distance <= 0.0:
                raise SystemDefinitionError(
                    f"build_system: {label} is inside or touching {obstacle.name} "
                    f"(signed distance {distance:.4g} m)"
                )


def _reference_configuration(
    model: pin.Model, arms: list[ArmInfo], object_info: ObjectInfo | None
) -> Array:
    """Arms at their preferred postures, the object at its initial placement; read-only."""
    q_reference = pin.neutral(model)
    for arm in arms:
        q_reference[arm.q_indices] = arm.q_ref
    if object_info is not None:
        q_reference[object_info.q_indices] = pin.SE3ToXYZQUAT(object_info.placement)
    q_reference.setflags(write=False)
    return q_reference
