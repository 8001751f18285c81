"""One pinocchio model of all arms and the held object: :func:`build_system`.

The object is a free-flying body and every arm a fixed-base branch of the same kinematic tree
(paper Section IV.A), so ``q`` is the configuration of the whole system and the planner's
decision variable is ``x = qdot`` of shape ``(nv,)``. Names follow docs/architecture.md: arm
``k``'s joints and frames are prefixed ``arm{k}/`` (``arm0/S1``, ``arm0/tip``), the object's
free-flyer joint and body frame are ``object``, contact frames ``object/contact{k}`` (or
``obstacle{j}/contact{k}`` on a static obstacle), obstacles are geometries ``obstacle{j}``.

The object joint comes after every arm, so the object's 6 velocities are the last ones.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import coal
import numpy as np
import numpy.typing as npt
import pinocchio as pin

import hqp
from coop.exceptions import SystemDefinitionError
from coop.model.arms import ArmSpec, LoadedArm, load_arm
from coop.model.collision_pairs import bounding_sphere, can_come_close, geometry_reach
from coop.model.specs import CONTACT_KINDS, ContactSpec, ObjectSpec, ObstacleSpec
from coop.model.surfaces import SURFACE_TOLERANCE, frame_from_normal, surface_normals

Array = npt.NDArray[np.float64]
IndexArray = npt.NDArray[np.intp]

OBJECT_TRANSLATION_LIMIT = 10.0
"""Bound [m] on each coordinate of the object's position, so that
``pinocchio.randomConfiguration`` stays finite (the free-flyer default is +-1.8e308)."""


@dataclass(frozen=True, eq=False)
class ArmInfo:
    """One arm inside the cooperative model.

    Attributes:
        name: ``"arm{k}"``.
        index: ``k``.
        joint_ids: Joint indices in the model, base to tip.
        joint_names: Their names (``"arm{k}/S1"``...).
        q_indices: Indices of the arm's coordinates in ``q``, shape (nq_arm,).
        v_indices: Indices of its velocities in ``v`` (and torques in ``tau``), shape (nv_arm,).
        tip_frame: Name of the tip frame, ``"arm{k}/tip"``.
        tip_frame_id: Its index.
        tip_joint_id: The joint that carries the tip (its body is the link that touches).
        geometry_ids: Indices of the arm's geometries in the collision model.
        base: Placement of the arm's root in the world.
        lower_limit: Position lower limits [rad], shape (nq_arm,).
        upper_limit: Position upper limits [rad], shape (nq_arm,).
        velocity_limit: Velocity limits [rad/s], shape (nv_arm,).
        effort_limit: Torque limits [N m], shape (nv_arm,).
        q_ref: Preferred posture, shape (nq_arm,).
    """

    name: str
    index: int
    joint_ids: tuple[int, ...]
    joint_names: tuple[str, ...]
    q_indices: IndexArray
    v_indices: IndexArray
    tip_frame: str
    tip_frame_id: int
    tip_joint_id: int
    geometry_ids: tuple[int, ...]
    base: pin.SE3
    lower_limit: Array
    upper_limit: Array
    velocity_limit: Array
    effort_limit: Array
    q_ref: Array


@dataclass(frozen=True, eq=False)
class ObjectInfo:
    """The held object inside the cooperative model.

    Attributes:
        joint_id: Index of the free-flyer joint ``object``.
        frame_id: Index of its body frame ``object``.
        q_indices: Its 7 coordinates ``[x y z qx qy qz qw]`` in ``q``.
        v_indices: Its 6 velocities ``[v; w]`` (LOCAL frame) in ``v``.
        geometry_id: Index of its geometry ``object``.
        shape: Its coal geometry.
        spec: The description it was built from (size, mass, initial placement).
    """

    joint_id: int
    frame_id: int
    q_indices: IndexArray
    v_indices: IndexArray
    geometry_id: int
    shape: coal.CollisionGeometry
    spec: ObjectSpec

    @property
    def mass(self) -> float:
        """Mass [kg]."""
        return float(self.spec.mass)

    @property
    def placement(self) -> pin.SE3:
        """Initial pose in the world."""
        return self.spec.placement


@dataclass(frozen=True, eq=False)
class Contact:
    """One contact of the system and its task.

    Attributes:
        name: ``"contact{k}"``.
        index: ``k``.
        arm: Index of the arm that makes it.
        task: The ``hqp.ContactTask`` (frame ``a`` = the arm's tip, frame ``b`` = the point).
        kind: ``"frictionless"``, ``"point"`` or ``"rigid"``.
        frame: Name of the contact frame ``b``.
        surface: ``"object"`` or ``"obstacle{j}"``.
        point: Contact point in the surface body's frame, shape (3,) [m].
        normal: Outward unit normal in the surface body's frame, shape (3,).
        rows: This contact's rows in the stacked ``Phi``, ``J_Phi`` and ``lambda``.
    """

    name: str
    index: int
    arm: int
    task: hqp.ContactTask
    kind: str
    frame: str
    surface: str
    point: Array
    normal: Array
    rows: slice


@dataclass(frozen=True, eq=False)
class Obstacle:
    """A static obstacle.

    Attributes:
        name: ``"obstacle{j}"``.
        geometry_id: Index of its geometry.
        shape: Its coal geometry.
        placement: Its pose in the world.
    """

    name: str
    geometry_id: int
    shape: coal.CollisionGeometry
    placement: pin.SE3


@dataclass(frozen=True, eq=False)
class CooperativeSystem:
    """Arms, object, contacts and obstacles in one pinocchio model and one geometry model.

    Attributes:
        model: The whole system, ``nv = sum(arm nv) + 6`` with an object.
        collision_model: Every geometry, with the collision pairs that matter (see
            :func:`build_system`).
        arms: Per-arm indices, frames and limits.
        object: The held object, or ``None`` (e.g. a single arm on a wall).
        contacts: The contacts in stacking order.
        obstacles: The static obstacles.
        q_reference: Arms at their preferred postures and the object at its initial
            placement, shape (nq,); not a contact-satisfying configuration (see
            :func:`coop.solve_initial_configuration`).
    """

    model: pin.Model
    collision_model: pin.GeometryModel
    arms: tuple[ArmInfo, ...]
    object: ObjectInfo | None
    contacts: tuple[Contact, ...]
    obstacles: tuple[Obstacle, ...]
    q_reference: Array

    @property
    def nq(self) -> int:
        """Dimension of ``q``."""
        return self.model.nq

    @property
    def nv(self) -> int:
        """Dimension of ``v`` and of the planner's variable ``x = qdot``."""
        return self.model.nv

    @property
    def n_contact_rows(self) -> int:
        """Total rows of ``Phi`` and ``lambda`` over all contacts."""
        return sum(CONTACT_KINDS[c.kind] for c in self.contacts)

    @property
    def actuated_v(self) -> IndexArray:
        """Velocity indices of every arm joint (the object's are not actuated), base order."""
        return np.concatenate([arm.v_indices for arm in self.arms])

    @property
    def object_v(self) -> IndexArray:
        """Velocity indices of the object's free-flyer, shape (6,).

        Raises:
            SystemDefinitionError: The system has no object.
        """
        if self.object is None:
            raise SystemDefinitionError("CooperativeSystem: this system has no object")
        return self.object.v_indices

    @property
    def contact_tasks(self) -> tuple[hqp.ContactTask, ...]:
        """The contacts' tasks, in stacking order."""
        return tuple(c.task for c in self.contacts)

    def contacts_of_arm(self, arm: int) -> tuple[Contact, ...]:
        """The contacts made by arm ``arm``."""
        return tuple(c for c in self.contacts if c.arm == arm)

    def configuration(
        self, q: npt.ArrayLike, v: npt.ArrayLike | None = None, *, geometry: bool = True
    ) -> hqp.Configuration:
        """A fresh ``hqp.Configuration`` of the system at ``q`` (and ``v``).

        Args:
            q: Configuration, shape (nq,).
            v: Velocity, shape (nv,), or ``None``.
            geometry: Attach the collision model (distances computed at each update).

        Returns:
            The configuration, updated.
        """
        return hqp.Configuration(
            self.model, q, v, geometry_model=self.collision_model if geometry else None
        )

    def contact_error(self, configuration: hqp.Configuration) -> Array:
        """Stacked ``Phi(q)`` of every contact, shape (n_contact_rows,) [m, rad]."""
        if not self.contacts:
            return np.zeros(0)
        return np.concatenate([c.task.compute_error(configuration) for c in self.contacts])

    def contact_jacobian(self, configuration: hqp.Configuration) -> Array:
        """Stacked ``J_Phi``, shape (n_contact_rows, nv)."""
        if not self.contacts:
            return np.zeros((0, self.nv))
        return np.vstack([c.task.compute_jacobian(configuration) for c in self.contacts])

    def object_placement(self, q: npt.ArrayLike) -> pin.SE3:
        """Pose of the object in the world at ``q``."""
        q = np.asarray(q, dtype=float)
        return pin.XYZQUATToSE3(q[self.object_q])

    @property
    def object_q(self) -> IndexArray:
        """Configuration indices of the object's free-flyer, shape (7,)."""
        if self.object is None:
            raise SystemDefinitionError("CooperativeSystem: this system has no object")
        return self.object.q_indices

    def with_object_placement(self, q: npt.ArrayLike, placement: pin.SE3) -> Array:
        """Copy of ``q`` with the object moved to ``placement`` (arms unchanged)."""
        out = np.array(q, dtype=float)
        out[self.object_q] = pin.SE3ToXYZQUAT(placement)
        return out

    def collision_pair_names(self) -> list[tuple[str, str]]:
        """Names of the geometries of every collision pair, in pair order."""
        names = [obj.name for obj in self.collision_model.geometryObjects]
        return [(names[p.first], names[p.second]) for p in self.collision_model.collisionPairs]

    def compute_distances(
        self, q: npt.ArrayLike, geometry_data: pin.GeometryData | None = None
    ) -> Array:
        """Signed distance of every collision pair at ``q`` [m] (< 0: penetration).

        Args:
            q: Configuration, shape (nq,).
            geometry_data: Reusable geometry data of :attr:`collision_model`, or ``None``.

        Returns:
            Distances, shape (n_pairs,), in pair order.
        """
        data = self.model.createData()
        if geometry_data is None:
            geometry_data = pin.GeometryData(self.collision_model)
        pin.computeDistances(self.model, data, self.collision_model, geometry_data, q)
        return np.array([r.min_distance for r in geometry_data.distanceResults])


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


def _as_vector3(value: npt.ArrayLike, what: str, owner: str) -> Array:
    array = np.asarray(value, dtype=float)
    if array.shape != (3,) or not np.isfinite(array).all():
        raise SystemDefinitionError(f"{owner}: {what} must be 3 finite values, got {value!r}")
    return array


def _contact_frame(
    spec: ContactSpec, shape: coal.CollisionGeometry, owner: str
) -> tuple[Array, Array, Array]:
    """Point, outward normal and frame rotation of a contact, in the surface body's frame."""
    point = _as_vector3(spec.point, "point", owner)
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
        normal = _as_vector3(spec.normal, "normal", owner)
        normal = normal / max(np.linalg.norm(normal), 1e-300)
        if not any(np.linalg.norm(normal - n) < 1e-6 for n in normals):
            raise SystemDefinitionError(
                f"{owner}: normal {normal.tolist()} is not the outward normal of "
                f"{spec.surface!r} at {point.tolist()}, which is "
                f"{' or '.join(str(n.tolist()) for n in normals)}"
            )
    if spec.rotation is None:
        rotation = frame_from_normal(normal)
    else:
        rotation = np.asarray(spec.rotation, dtype=float)
        if (
            rotation.shape != (3, 3)
            or not np.allclose(rotation.T @ rotation, np.eye(3), atol=1e-9)
            or np.linalg.det(rotation) < 0
        ):
            raise SystemDefinitionError(f"{owner}: rotation must be a (3, 3) rotation matrix")
    return point, normal, rotation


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
        SystemDefinitionError: An unknown tip frame, a contact point off its surface or with
            a wrong normal, a contact on a missing object or obstacle or by a missing arm,
            a bad object size, mass or inertia, an object or an arm base inside (or touching)
            an obstacle, or a bad argument type.
    """
    arms = tuple(arms)
    contacts = tuple(contacts)
    obstacles = tuple(obstacles)
    if not arms:
        raise SystemDefinitionError("build_system: arms is empty; give at least one ArmSpec")
    for k, spec in enumerate(arms):
        if not isinstance(spec, ArmSpec):
            raise SystemDefinitionError(
                f"build_system: arms[{k}] is a {type(spec).__name__}, expected coop.ArmSpec"
            )
    for j, spec in enumerate(obstacles):
        if not isinstance(spec, ObstacleSpec) or not isinstance(
            spec.shape, coal.CollisionGeometry
        ) or not isinstance(spec.placement, pin.SE3):
            raise SystemDefinitionError(
                f"build_system: obstacles[{j}] must be an ObstacleSpec of a coal shape and a "
                "pinocchio.SE3 placement"
            )
    if object is not None and not isinstance(object, ObjectSpec):
        raise SystemDefinitionError(
            f"build_system: object is a {type(object).__name__}, expected coop.ObjectSpec"
        )
    if not np.isfinite(pair_margin) or pair_margin < 0:
        raise SystemDefinitionError(
            f"build_system: pair_margin must be >= 0 [m], got {pair_margin}"
        )

    # Arms: prefix every name (appendModel refuses duplicates) and append at the base.
    model, geometry = pin.Model(), pin.GeometryModel()
    loaded = [load_arm(spec, owner=f"arm {k}") for k, spec in enumerate(arms)]
    reaches: list[Array] = []
    armatures: list[Array] = []
    for k, (spec, arm) in enumerate(zip(arms, loaded, strict=True)):
        arm_model, arm_geometry = _prefixed(arm, f"arm{k}/")
        reaches.append(geometry_reach(arm.model, arm.collision_model))
        armatures.append(np.array(arm.model.armature))
        model, geometry = pin.appendModel(model, arm_model, geometry, arm_geometry, 0, spec.base)
    # appendModel drops the armature; restore it per arm below.

    arm_infos: list[ArmInfo] = []
    for k, (spec, arm) in enumerate(zip(arms, loaded, strict=True)):
        prefix = f"arm{k}/"
        joint_ids = tuple(
            model.getJointId(prefix + arm.model.names[i]) for i in range(1, arm.model.njoints)
        )
        q_idx = np.concatenate(
            [np.arange(model.joints[j].idx_q, model.joints[j].idx_q + model.joints[j].nq)
             for j in joint_ids]
        ).astype(np.intp)
        v_idx = np.concatenate(
            [np.arange(model.joints[j].idx_v, model.joints[j].idx_v + model.joints[j].nv)
             for j in joint_ids]
        ).astype(np.intp)
        armature = np.array(model.armature)
        armature[v_idx] = armatures[k]
        model.armature = armature
        tip_name = prefix + "tip"
        own_tip = model.getFrameId(prefix + spec.tip_frame)
        offset_is_identity = spec.tip_offset.isIdentity()
        if spec.tip_frame == "tip" and offset_is_identity:
            tip_id = own_tip
        elif model.existFrame(tip_name):
            raise SystemDefinitionError(
                f"arm {k}: the arm has its own frame 'tip' but tip_frame is "
                f"{spec.tip_frame!r} with an offset; the name {tip_name!r} is taken"
            )
        else:
            parent = model.frames[own_tip]
            tip_id = model.addFrame(
                pin.Frame(
                    tip_name,
                    parent.parentJoint,
                    own_tip,
                    parent.placement * spec.tip_offset,
                    pin.FrameType.OP_FRAME,
                )
            )
        geometry_ids = tuple(
            g for g, obj in enumerate(geometry.geometryObjects) if obj.name.startswith(prefix)
        )
        arm_infos.append(
            ArmInfo(
                name=f"arm{k}",
                index=k,
                joint_ids=joint_ids,
                joint_names=tuple(model.names[j] for j in joint_ids),
                q_indices=q_idx,
                v_indices=v_idx,
                tip_frame=tip_name,
                tip_frame_id=tip_id,
                tip_joint_id=model.frames[tip_id].parentJoint,
                geometry_ids=geometry_ids,
                base=spec.base.copy(),
                lower_limit=model.lowerPositionLimit[q_idx].copy(),
                upper_limit=model.upperPositionLimit[q_idx].copy(),
                velocity_limit=model.velocityLimit[v_idx].copy(),
                effort_limit=model.effortLimit[v_idx].copy(),
                q_ref=arm.q_ref.copy(),
            )
        )

    # The object: a free-flyer with finite translation limits and no actuation.
    object_info = None
    if object is not None:
        shape = object.coal_shape()
        inertia = object.pin_inertia()
        if not isinstance(object.placement, pin.SE3):
            raise SystemDefinitionError("ObjectSpec: placement must be a pinocchio.SE3")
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
        object_info = ObjectInfo(
            joint_id=joint,
            frame_id=body_frame,
            q_indices=np.arange(idx_q, idx_q + 7, dtype=np.intp),
            v_indices=np.arange(idx_v, idx_v + 6, dtype=np.intp),
            geometry_id=geometry_id,
            shape=shape,
            spec=object,
        )

    obstacle_infos = []
    for j, spec in enumerate(obstacles):
        gid = geometry.addGeometryObject(
            pin.GeometryObject(f"obstacle{j}", 0, 0, spec.placement, spec.shape)
        )
        obstacle_infos.append(Obstacle(f"obstacle{j}", gid, spec.shape, spec.placement.copy()))
    obstacle_by_name = {o.name: o for o in obstacle_infos}

    # Contact frames: z along -normal (see ContactSpec.rotation).
    contact_frames = []
    for c, spec in enumerate(contacts):
        owner = f"contact {c}"
        if not isinstance(spec, ContactSpec):
            raise SystemDefinitionError(
                f"build_system: contacts[{c}] is a {type(spec).__name__}, expected ContactSpec"
            )
        if not (isinstance(spec.arm, int | np.integer) and 0 <= spec.arm < len(arms)):
            raise SystemDefinitionError(
                f"{owner}: arm={spec.arm!r} is not an arm index in [0, {len(arms)})"
            )
        if spec.kind not in CONTACT_KINDS:
            raise SystemDefinitionError(
                f"{owner}: kind={spec.kind!r} is not one of {list(CONTACT_KINDS)}"
            )
        if spec.surface == "object":
            if object_info is None:
                raise SystemDefinitionError(
                    f"{owner}: surface 'object' but the system has no object"
                )
            shape, body_placement = object_info.shape, pin.SE3.Identity()
            parent_joint, parent_frame = object_info.joint_id, object_info.frame_id
        elif spec.surface in obstacle_by_name:
            obstacle = obstacle_by_name[spec.surface]
            shape, body_placement = obstacle.shape, obstacle.placement
            parent_joint, parent_frame = 0, 0
        else:
            raise SystemDefinitionError(
                f"{owner}: surface={spec.surface!r} is neither 'object' nor an obstacle name "
                f"{list(obstacle_by_name)}"
            )
        point, normal, rotation = _contact_frame(spec, shape, owner)
        frame_name = f"{spec.surface}/contact{c}"
        model.addFrame(
            pin.Frame(
                frame_name,
                parent_joint,
                parent_frame,
                body_placement * pin.SE3(rotation, point),
                pin.FrameType.OP_FRAME,
            )
        )
        contact_frames.append((frame_name, point, normal, rotation))

    contact_infos = []
    row = 0
    for c, (spec, (frame_name, point, normal, rotation)) in enumerate(
        zip(contacts, contact_frames, strict=True)
    ):
        task = hqp.ContactTask(
            model,
            arm_infos[spec.arm].tip_frame,
            frame_name,
            kind=spec.kind,
            normal=rotation.T @ normal,  # the task wants the normal in frame b
            gain=spec.gain,
            name=f"contact{c}",
        )
        rows = CONTACT_KINDS[spec.kind]
        contact_infos.append(
            Contact(
                name=f"contact{c}",
                index=c,
                arm=spec.arm,
                task=task,
                kind=spec.kind,
                frame=frame_name,
                surface=spec.surface,
                point=point,
                normal=normal,
                rows=slice(row, row + rows),
            )
        )
        row += rows

    _add_collision_pairs(
        geometry, arm_infos, reaches, object_info, obstacle_infos, contact_infos, pair_margin
    )
    _check_static_clearance(model, geometry, arm_infos, object_info, obstacle_infos)

    q_reference = pin.neutral(model)
    for arm_info in arm_infos:
        q_reference[arm_info.q_indices] = arm_info.q_ref
    if object_info is not None:
        q_reference[object_info.q_indices] = pin.SE3ToXYZQUAT(object_info.placement)
    q_reference.setflags(write=False)
    return CooperativeSystem(
        model=model,
        collision_model=geometry,
        arms=tuple(arm_infos),
        object=object_info,
        contacts=tuple(contact_infos),
        obstacles=tuple(obstacle_infos),
        q_reference=q_reference,
    )


def _add_collision_pairs(
    geometry: pin.GeometryModel,
    arms: list[ArmInfo],
    reaches: list[Array],
    object_info: ObjectInfo | None,
    obstacles: list[Obstacle],
    contacts: list[Contact],
    margin: float,
) -> None:
    objects = geometry.geometryObjects
    # Per arm geometry: the ball (root origin, reach) that contains it for every q.
    balls = [
        {gid: (arm.base.translation, reaches[k][i]) for i, gid in enumerate(arm.geometry_ids)}
        for k, arm in enumerate(arms)
    ]
    spheres = {o.geometry_id: bounding_sphere(o.shape, o.placement) for o in obstacles}

    def touching(arm: ArmInfo, surface: str) -> set[int]:
        """Geometries of the tip's link when the arm touches ``surface``."""
        if not any(c.arm == arm.index and c.surface == surface for c in contacts):
            return set()
        return {gid for gid in arm.geometry_ids if objects[gid].parentJoint == arm.tip_joint_id}

    def add(first: int, second: int) -> None:
        if objects[first].parentJoint == 0 and objects[second].parentJoint == 0:
            return  # two static bodies: their distance never changes
        geometry.addCollisionPair(pin.CollisionPair(first, second))

    for a, arm_a in enumerate(arms):
        for obstacle in obstacles:
            skip = touching(arm_a, obstacle.name)
            centre, radius = spheres[obstacle.geometry_id]
            for gid in arm_a.geometry_ids:
                base, reach = balls[a][gid]
                if gid not in skip and can_come_close(base, reach, centre, radius, margin):
                    add(gid, obstacle.geometry_id)
        for arm_b in arms[a + 1 :]:
            for gid_a in arm_a.geometry_ids:
                base_a, reach_a = balls[a][gid_a]
                for gid_b in arm_b.geometry_ids:
                    base_b, reach_b = balls[arm_b.index][gid_b]
                    if can_come_close(base_a, reach_a, base_b, reach_b, margin):
                        add(gid_a, gid_b)
        if object_info is not None:
            skip = touching(arm_a, "object")
            for gid in arm_a.geometry_ids:
                if gid not in skip:
                    add(gid, object_info.geometry_id)
    if object_info is not None:
        for obstacle in obstacles:
            add(object_info.geometry_id, obstacle.geometry_id)


def _check_static_clearance(
    model: pin.Model,
    geometry: pin.GeometryModel,
    arms: list[ArmInfo],
    object_info: ObjectInfo | None,
    obstacles: list[Obstacle],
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
