"""The kinematic state every robot task reads: one pinocchio/coal update per step."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from hqp.exceptions import TaskDefinitionError

if TYPE_CHECKING:
    import coal

Array = npt.NDArray[np.float64]


class Configuration:
    """A robot model at a configuration ``q`` (and optionally a velocity ``v``).

    :meth:`update` runs, once, everything the tasks read: forward kinematics,
    the joint Jacobians in the world frame (``data.J``), the frame placements
    (``data.oMf``) and, when a geometry model is given, the geometry
    placements and the distances of all its collision pairs
    (``geometry_data.distanceResults``). When ``v`` is given it also computes
    the joint velocities and the accelerations at ``qddot = 0``
    (``data.v``, ``data.a``), which the contact drift ``Jdot qdot`` needs.
    Tasks only read this object; they never run kinematics themselves.

    Attributes:
        model: The pinocchio model.
        data: The pinocchio data the kinematics are written to.
        geometry_model: The coal geometries and collision pairs, or ``None``.
        geometry_data: The geometry data (placements and distance results), or
            ``None``.
        distance_results: The ``coal.DistanceResult`` of each collision pair,
            in the order of ``geometry_model.collisionPairs``: references into
            ``geometry_data.distanceResults``, refreshed in place by
            :meth:`update` (a Python list reads them about ten times faster
            than indexing the pinocchio vector). Empty without geometry.
    """

    model: pin.Model
    data: pin.Data
    geometry_model: pin.GeometryModel | None
    geometry_data: pin.GeometryData | None
    distance_results: list[coal.DistanceResult]

    def __init__(
        self,
        model: pin.Model,
        q: npt.ArrayLike | None = None,
        v: npt.ArrayLike | None = None,
        *,
        data: pin.Data | None = None,
        geometry_model: pin.GeometryModel | None = None,
        geometry_data: pin.GeometryData | None = None,
    ) -> None:
        """Build the configuration and run :meth:`update` once.

        Args:
            model: The pinocchio model.
            q: Configuration, shape (model.nq,); the neutral configuration if
                ``None``.
            v: Velocity, shape (model.nv,) [rad/s, m/s], or ``None``.
            data: Data to write into; a new ``model.createData()`` if ``None``.
            geometry_model: Geometries and collision pairs whose distances are
                computed at each update, or ``None``.
            geometry_data: Data of ``geometry_model``; created from it if
                ``None``. Create it after adding the collision pairs.

        Raises:
            TaskDefinitionError: Bad shapes, non-finite values, a non-unit
                quaternion, or geometry data without a geometry model.
        """
        if not isinstance(model, pin.Model):
            raise TaskDefinitionError(
                f"Configuration: model must be a pinocchio.Model, got {type(model).__name__}"
            )
        if geometry_data is not None and geometry_model is None:
            raise TaskDefinitionError(
                "Configuration: geometry_data was given without geometry_model"
            )
        self.model = model
        self.data = model.createData() if data is None else data
        self.geometry_model = geometry_model
        if geometry_model is not None and geometry_data is None:
            geometry_data = pin.GeometryData(geometry_model)
        self.geometry_data = geometry_data
        if geometry_model is not None and len(self.geometry_data.distanceResults) != len(
            geometry_model.collisionPairs
        ):
            raise TaskDefinitionError(
                f"Configuration: geometry_data holds {len(self.geometry_data.distanceResults)} "
                f"distance results but geometry_model has {len(geometry_model.collisionPairs)} "
                "collision pairs; create the GeometryData after adding the pairs"
            )
        self.distance_results = (
            [] if self.geometry_data is None else list(self.geometry_data.distanceResults)
        )
        self._zero_acceleration = np.zeros(model.nv)
        self._q: Array = np.empty(0)
        self._v: Array | None = None
        self.update(pin.neutral(model) if q is None else q, v)

    @property
    def q(self) -> Array:
        """Configuration, shape (nq,), read-only."""
        return self._q

    @property
    def v(self) -> Array | None:
        """Velocity, shape (nv,), read-only, or ``None`` if the last update had none."""
        return self._v

    @property
    def nq(self) -> int:
        """Dimension of the configuration."""
        return self.model.nq

    @property
    def nv(self) -> int:
        """Dimension of the velocity, i.e. of the decision variable ``x = qdot``."""
        return self.model.nv

    def update(self, q: npt.ArrayLike, v: npt.ArrayLike | None = None) -> None:
        """Move to ``q`` (and ``v``) and recompute the kinematics and distances.

        Args:
            q: Configuration, shape (nq,).
            v: Velocity, shape (nv,), or ``None`` to skip velocities and the
                accelerations at ``qddot = 0``.

        Raises:
            TaskDefinitionError: ``q`` or ``v`` has the wrong shape, a non-finite
                entry, or ``q`` a non-unit quaternion.
        """
        q_new = np.array(q, dtype=float)  # our own copy: the caller may reuse its buffer
        if q_new.shape != (self.model.nq,):
            raise TaskDefinitionError(
                f"Configuration.update: q must have shape ({self.model.nq},), got {q_new.shape}"
            )
        if not np.isfinite(q_new).all():
            raise TaskDefinitionError("Configuration.update: q contains NaN or inf")
        if not pin.isNormalized(self.model, q_new, 1e-9):
            raise TaskDefinitionError(
                "Configuration.update: q has a non-unit quaternion; integrate with "
                "pin.integrate or normalise with pin.normalize"
            )
        v_new = None
        if v is not None:
            v_new = np.array(v, dtype=float)
            if v_new.shape != (self.model.nv,):
                raise TaskDefinitionError(
                    f"Configuration.update: v must have shape ({self.model.nv},), "
                    f"got {v_new.shape}"
                )
            if not np.isfinite(v_new).all():
                raise TaskDefinitionError("Configuration.update: v contains NaN or inf")
            v_new.setflags(write=False)
        q_new.setflags(write=False)

        model, data = self.model, self.data
        if v_new is None:
            pin.forwardKinematics(model, data, q_new)
        else:
            # a = 0: data.a then holds the bias accelerations, i.e. Jdot v.
            pin.forwardKinematics(model, data, q_new, v_new, self._zero_acceleration)
        pin.computeJointJacobians(model, data)  # reuses the placements just computed
        pin.updateFramePlacements(model, data)
        if self.geometry_model is not None:
            pin.updateGeometryPlacements(model, data, self.geometry_model, self.geometry_data)
            pin.computeDistances(self.geometry_model, self.geometry_data)
        self._q = q_new
        self._v = v_new
        self._distances: Array | None = None

    @property
    def distances(self) -> Array:
        """Signed distance of every collision pair at this configuration [m], shape (P,).

        Read once per update from :attr:`distance_results` (in pair order) and
        kept; empty without a geometry model.
        """
        if self._distances is None:
            self._distances = np.array([r.min_distance for r in self.distance_results])
            self._distances.setflags(write=False)
        return self._distances

    def get_frame_id(self, frame: str, owner: str = "Configuration") -> int:
        """Index of a frame of the model.

        Args:
            frame: Frame name.
            owner: Who asks, for the error message.

        Returns:
            The frame index.

        Raises:
            TaskDefinitionError: No frame has this name.
        """
        return frame_id(self.model, frame, "frame", owner)

    def get_transform_frame_to_world(self, frame: int) -> pin.SE3:
        """Placement ``oMf`` of a frame in the world, a copy.

        Args:
            frame: Frame index.

        Returns:
            The frame-to-world transform.
        """
        return self.data.oMf[frame].copy()

    def get_frame_jacobian(
        self, frame: int, reference_frame: pin.ReferenceFrame = pin.ReferenceFrame.LOCAL
    ) -> Array:
        """Jacobian of a frame's spatial velocity ``[v; w]``.

        Args:
            frame: Frame index.
            reference_frame: ``LOCAL``, ``WORLD`` or ``LOCAL_WORLD_ALIGNED``.

        Returns:
            The Jacobian, shape (6, nv).
        """
        return pin.getFrameJacobian(self.model, self.data, frame, reference_frame)

    def require_velocity(self, owner: str) -> Array:
        """The velocity of the last update, for quantities that need it.

        Args:
            owner: Who asks, for the error message.

        Returns:
            ``v``, shape (nv,).

        Raises:
            TaskDefinitionError: The last update had no velocity.
        """
        if self._v is None:
            raise TaskDefinitionError(
                f"{owner}: needs the velocity; call configuration.update(q, v) first"
            )
        return self._v

    def require_geometry(self, owner: str) -> tuple[pin.GeometryModel, pin.GeometryData]:
        """The geometry model and data, for tasks on distances.

        Args:
            owner: Who asks, for the error message.

        Returns:
            ``(geometry_model, geometry_data)``.

        Raises:
            TaskDefinitionError: The configuration has no geometry model.
        """
        if self.geometry_model is None or self.geometry_data is None:
            raise TaskDefinitionError(
                f"{owner}: the configuration has no geometry model; build it with "
                "Configuration(model, q, geometry_model=...)"
            )
        return self.geometry_model, self.geometry_data


def frame_id(model: pin.Model, frame: str, argument: str, owner: str) -> int:
    """Index of a named frame, with an error naming the argument and the task.

    Args:
        model: The pinocchio model.
        frame: Frame name.
        argument: Name of the argument that held ``frame``.
        owner: The task or object asking.

    Returns:
        The frame index. A name shared by several frames (a joint frame and
        its body frame, as the object's ``object``) resolves to the first of
        BODY, OP_FRAME, FIXED_JOINT, JOINT and SENSOR frames.

    Raises:
        TaskDefinitionError: No frame has this name.
    """
    if not isinstance(frame, str) or not model.existFrame(frame):
        raise TaskDefinitionError(
            f"{owner}: {argument}={frame!r} is not a frame of model {model.name!r} "
            f"({model.nframes} frames)"
        )
    for frame_type in _FRAME_TYPE_PREFERENCE:
        if model.existFrame(frame, frame_type):
            return model.getFrameId(frame, frame_type)
    return model.getFrameId(frame)  # pragma: no cover - every frame has one of the types


_FRAME_TYPE_PREFERENCE = (
    pin.FrameType.BODY,
    pin.FrameType.OP_FRAME,
    pin.FrameType.FIXED_JOINT,
    pin.FrameType.JOINT,
    pin.FrameType.SENSOR,
)
