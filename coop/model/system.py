"""The cooperative system: one pinocchio model of all arms and the held object.

:class:`CooperativeSystem` and its parts (:class:`ArmInfo`, :class:`ObjectInfo`,
:class:`ContactInfo`, :class:`ObstacleInfo`: the built counterparts of the specs) are made
by :func:`coop.build_system` (:mod:`coop.model.build`). The object is a free-flying body and
every arm a fixed-base branch of the same kinematic tree (paper Section IV.A), so ``q`` is
the configuration of the whole system and the planner's decision variable is ``x = qdot`` of
shape ``(nv,)``. Names follow docs/architecture.md: arm ``k``'s joints and frames are
prefixed ``arm{k}/`` (``arm0/S1``, ``arm0/tip``), the object's free-flyer joint and body frame
are ``object``, contact frames ``object/contact{k}`` (or ``obstacle{j}/contact{k}`` on a
static obstacle), obstacles are geometries ``obstacle{j}``.

The object joint comes after every arm, so the object's 6 velocities are the last ones.
"""

from __future__ import annotations

from dataclasses import dataclass

import coal
import numpy as np
import numpy.typing as npt
import pinocchio as pin

import hqp
from coop.exceptions import SystemDefinitionError
from coop.model.specs import CONTACT_KINDS, ObjectSpec

Array = npt.NDArray[np.float64]
IndexArray = npt.NDArray[np.intp]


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
class ContactInfo:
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
class ObstacleInfo:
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
            :func:`coop.build_system`).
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
    contacts: tuple[ContactInfo, ...]
    obstacles: tuple[ObstacleInfo, ...]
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

    def contacts_of_arm(self, arm: int) -> tuple[ContactInfo, ...]:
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
