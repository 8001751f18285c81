"""The kinematic state every robot task reads: one pinocchio/coal update per step.

A configuration with a geometry model computes, at each update, the distances
of its collision pairs: all of them by default, or only those chosen with
``collision_pairs`` (the pairs the tasks use: a Panda's 44 built-in mesh
self-pairs cost milliseconds that a few capsule or obstacle pairs do not), or, with
:meth:`Configuration.defer_distances`, only those a task asks for (a collision task's
broad phase: the planners' stacks read a tenth of the pairs this way).
:func:`add_obstacle` puts a static obstacle into a geometry model with its
pairs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from operator import attrgetter
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from hqp import _checks
from hqp.collision_geometry import (  # add_obstacle: re-exported, it was defined here
    add_obstacle,  # noqa: F401
    checked_geometry_data,
    compute_remaining,
    compute_requested,
    enabled_pairs,
)
from hqp.exceptions import ConfigurationError

if TYPE_CHECKING:
    import coal

Array = npt.NDArray[np.float64]


class Configuration:
    """A robot model at a configuration ``q`` (and optionally a velocity ``v``).

    :meth:`update` runs, once, everything the tasks read: forward kinematics,
    the joint Jacobians in the world frame (``data.J``), the frame placements
    (``data.oMf``) and, when a geometry model is given, the geometry
    placements and the distances of all its collision pairs
    (``geometry_data.distanceResults``), or of the pairs chosen with
    ``collision_pairs`` (with :meth:`defer_distances`, on request instead). When ``v``
    is given it also computes
    the joint velocities and the accelerations at ``qddot = 0``
    (``data.v``, ``data.a``), which the contact drift ``Jdot qdot`` needs.
    Tasks only read this object; they never run kinematics themselves.

    Attributes:
        model: The pinocchio model.
        data: The pinocchio data the kinematics are written to.
        geometry_model: The coal geometries and collision pairs, or ``None``.
        geometry_data: The geometry data (placements and distance results), or
            ``None``.
        distance_results: The ``coal.DistanceResult`` of each collision pair
            (a property: see its docstring).
    """

    model: pin.Model
    data: pin.Data
    geometry_model: pin.GeometryModel | None
    geometry_data: pin.GeometryData | None

    def __init__(
        self,
        model: pin.Model,
        q: npt.ArrayLike | None = None,
        v: npt.ArrayLike | None = None,
        *,
        data: pin.Data | None = None,
        geometry_model: pin.GeometryModel | None = None,
        geometry_data: pin.GeometryData | None = None,
        collision_pairs: Sequence[tuple[str, str] | int] | None = None,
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
            collision_pairs: The collision pairs whose distances each update
                computes, as pairs of geometry names or indices into
                ``geometry_model.collisionPairs`` (a task's ``pairs``, for
                instance); every active pair of ``geometry_data`` (all of them
                for new data) if ``None``. See :meth:`set_collision_pairs`.

        Raises:
            ConfigurationError: Bad shapes, non-finite values, a non-unit
                quaternion, geometry data without a geometry model or
                created before its collision pairs, or an unknown pair.
        """
        self.model = model
        self.data = model.createData() if data is None else data
        self.geometry_model = geometry_model
        self.geometry_data = checked_geometry_data(geometry_model, geometry_data)
        self._results: list[coal.DistanceResult] = (
            [] if self.geometry_data is None else list(self.geometry_data.distanceResults)
        )
        self._deferred = False  # defer_distances(): coal runs per pair, on request
        self._pending = False  # some computed pairs' results are not of this update yet
        self._fresh = np.zeros(len(self._results), dtype=bool)  # of this update (deferred)
        self._enabled_pairs = enabled_pairs(geometry_model)  # pairs computeDistances runs
        self._computed_pairs = self._read_active_pairs()
        if collision_pairs is not None:
            self._select_pairs(collision_pairs)
        self._zero_acceleration = np.zeros(model.nv)
        self._com_jacobian: Array | None = None
        self._com_position: Array | None = None
        self._q: Array = np.empty(0)
        self._v: Array | None = None
        self.update(pin.neutral(model) if q is None else q, v)

    # Read-only properties whose getters are C callables (operator.attrgetter): a task reads
    # q and v a score of times per planner iteration, and a Python getter is a frame each.
    q: Array = property(  # type: ignore[assignment]
        attrgetter("_q"), doc="""Configuration, shape (nq,), read-only."""
    )
    v: Array | None = property(  # type: ignore[assignment]
        attrgetter("_v"),
        doc="""Velocity, shape (nv,), read-only, or ``None`` if the last update had none.""",
    )
    nq: int = property(  # type: ignore[assignment]
        attrgetter("model.nq"), doc="""Dimension of the configuration."""
    )
    nv: int = property(  # type: ignore[assignment]
        attrgetter("model.nv"),
        doc="""Dimension of the velocity, i.e. of the decision variable ``x = qdot``.""",
    )

    def update(self, q: npt.ArrayLike, v: npt.ArrayLike | None = None) -> None:
        """Move to ``q`` (and ``v``) and recompute the kinematics and distances.

        Args:
            q: Configuration, shape (nq,).
            v: Velocity, shape (nv,), or ``None`` to skip velocities and the
                accelerations at ``qddot = 0``.

        Raises:
            ConfigurationError: ``q`` or ``v`` has the wrong shape, a non-finite
                entry, or ``q`` a non-unit quaternion.
        """
        # Our own copies: the caller may reuse its buffers. The full checks run only
        # when the cheap per-step test fails: they raise or convert. The cheap test is
        # _checks.finite_float64_copy's, inlined, its finiteness as a count of isfinite
        # (cheaper than logical_and.reduce at these sizes, callgrind; a sum would warn on
        # an overflow).
        model = self.model
        q_new = v_new = None
        if type(q) is _NDARRAY and q.shape == (model.nq,) and q.dtype == _FLOAT64:
            q_new = q.copy()
            finite = _COUNT(_ISFINITE(q_new)) == q_new.size
            if not (finite and pin.isNormalized(model, q_new, 1e-9)):
                q_new = None
        if q_new is None:
            q_new = _checks.configuration_vector(
                model, q, "Configuration.update: q", ConfigurationError
            )
        if type(v) is _NDARRAY and v.shape == (model.nv,) and v.dtype == _FLOAT64:
            v_new = v.copy()
            if _COUNT(_ISFINITE(v_new)) != v_new.size:
                v_new = None
        if v is not None and v_new is None:
            label = "Configuration.update: v"
            v_new = _checks.finite_vector(v, model.nv, label, ConfigurationError)
        if v_new is not None:
            v_new.setflags(write=False)
        q_new.setflags(write=False)

        data = self.data
        if v_new is None:
            pin.forwardKinematics(model, data, q_new)
        else:
            # a = 0: data.a then holds the bias accelerations, i.e. Jdot v.
            pin.forwardKinematics(model, data, q_new, v_new, self._zero_acceleration)
        pin.computeJointJacobians(model, data)  # reuses the placements just computed
        pin.updateFramePlacements(model, data)
        if self.geometry_model is not None:
            pin.updateGeometryPlacements(model, data, self.geometry_model, self.geometry_data)
            if self._deferred:
                self._fresh.fill(False)
                self._pending = True
            else:
                pin.computeDistances(self.geometry_model, self.geometry_data)
        self._q = q_new
        self._v = v_new
        self._distances: Array | None = None
        self._com_jacobian = None

    def integrate(self, v: npt.ArrayLike, dt: float) -> Array:
        """The configuration reached from ``q`` at velocity ``v`` after ``dt``, on the manifold.

        ``pin.integrate(model, q, v * dt)``: never add velocities to ``q`` by
        hand (the object's quaternion would leave the unit sphere).

        Args:
            v: Velocity, shape (nv,) [rad/s, m/s].
            dt: Duration [s], finite (negative integrates backwards).

        Returns:
            The new configuration, shape (nq,); this object is unchanged.

        Raises:
            ConfigurationError: ``v`` has the wrong shape or a non-finite
                entry, or ``dt`` is not finite.
        """
        velocity = _checks.finite_vector(
            v, self.model.nv, "Configuration.integrate: v", ConfigurationError
        )
        if not math.isfinite(dt):
            raise ConfigurationError(f"Configuration.integrate: dt must be finite, got {dt!r}")
        return pin.integrate(self.model, self._q, velocity * dt)

    def integrate_inplace(self, v: npt.ArrayLike, dt: float) -> None:
        """Move to :meth:`integrate` ``(v, dt)`` and update the kinematics (without velocity).

        Args:
            v: Velocity, shape (nv,) [rad/s, m/s].
            dt: Duration [s], finite.

        Raises:
            ConfigurationError: ``v`` has the wrong shape or a non-finite
                entry, or ``dt`` is not finite.
        """
        self.update(self.integrate(v, dt))

    @property
    def distance_results(self) -> list[coal.DistanceResult]:
        """The ``coal.DistanceResult`` of each collision pair, of this update.

        In the order of ``geometry_model.collisionPairs``: references into
        ``geometry_data.distanceResults``, refreshed in place by :meth:`update` (a Python
        list reads them about ten times faster than indexing the pinocchio vector). With
        :meth:`defer_distances`, reading this computes the pairs not computed yet. Empty
        without geometry.
        """
        if self._pending:
            self._compute_pending()
        return self._results

    def defer_distances(self, defer: bool = True) -> None:
        """Compute the distances on request instead of at each :meth:`update`.

        Coal then runs for the pairs asked for with :meth:`compute_distances_of` (a
        collision task's near pairs), and for the others once :attr:`distance_results` or
        :attr:`distances` are read, each pair at most once per update (see
        :mod:`hqp.collision_geometry` on coal's warm start). ``geometry_data.distanceResults``
        read directly may be stale.

        Args:
            defer: Whether to defer (``False`` computes what is pending and stops).

        Raises:
            ConfigurationError: ``defer`` without a geometry model.
        """
        if defer:
            self.require_geometry("Configuration.defer_distances")
        elif self._pending:
            self._compute_pending()
        self._deferred = bool(defer)

    @property
    def distances_deferred(self) -> bool:
        """Whether :meth:`defer_distances` is on."""
        return self._deferred

    def compute_distances_of(self, pairs: npt.NDArray[np.intp]) -> list[coal.DistanceResult]:
        """Make the results of ``pairs`` those of this update; every pair's result, as a list.

        Coal runs for those of ``pairs`` this (deferred) update has not computed; only
        their results, and those computed earlier at this update, are current in the list.

        Args:
            pairs: Indices into ``geometry_model.collisionPairs`` among the
                :attr:`computed_pairs`.

        Returns:
            The list of every pair's ``coal.DistanceResult`` (as :attr:`distance_results`).
        """
        if self._pending and pairs.size:  # no pairs: only the list (a task's checks)
            compute_requested(
                self.geometry_model, self.geometry_data, pairs, self._fresh, self._computable
            )
        return self._results

    def _compute_pending(self) -> None:
        """Compute the pairs ``pin.computeDistances`` would that this update has not."""
        compute_remaining(self.geometry_model, self.geometry_data, self._fresh)
        self._pending = False

    @property
    def distances(self) -> Array:
        """Signed distance of every collision pair at this configuration [m], shape (P,).

        Read once per update from :attr:`distance_results` (in pair order) and
        kept; NaN for the pairs this configuration does not compute (see
        :attr:`computed_pairs`); empty without a geometry model.
        """
        if self._distances is None:
            self._distances = np.array([r.min_distance for r in self.distance_results])
            if not self._all_pairs_computed:
                self._distances[~self._computed_pairs] = np.nan
            self._distances.setflags(write=False)
        return self._distances

    @property
    def computed_pairs(self) -> npt.NDArray[np.bool_]:
        """Which collision pairs each update computes, shape (P,) of bool, read-only.

        A new array whenever the choice changes (:meth:`set_collision_pairs`),
        so a task that checked its pairs against one can skip the check while
        it is the same object.
        """
        return self._computed_pairs

    def set_collision_pairs(self, pairs: Sequence[tuple[str, str] | int] | None) -> None:
        """Choose the collision pairs whose distances each update computes, and compute them.

        The other pairs are skipped by ``pin.computeDistances`` (through
        ``geometry_data.activeCollisionPairs``); their entries of
        :attr:`distances` read NaN and tasks that need them raise.

        Args:
            pairs: Pairs of geometry names or indices into
                ``geometry_model.collisionPairs``; all pairs if ``None``.

        Raises:
            ConfigurationError: No geometry model, or an unknown pair.
        """
        self.require_geometry("Configuration.set_collision_pairs")
        if pairs is None:
            for k in range(len(self._results)):
                self.geometry_data.activateCollisionPair(k)
            self._computed_pairs = self._read_active_pairs()
        else:
            self._select_pairs(pairs)
        self.update(self._q, self._v)

    def _select_pairs(self, pairs: Sequence[tuple[str, str] | int]) -> None:
        """Activate exactly ``pairs`` in the geometry data."""
        geometry_model, geometry_data = self.require_geometry("Configuration: collision_pairs")
        chosen = np.zeros(len(self._results), dtype=bool)
        label = "Configuration: collision_pairs"
        for pair in pairs:
            index = _checks.collision_pair_index(
                geometry_model, pair, label, ConfigurationError, allow_index=True
            )
            chosen[index] = True
        for k, on in enumerate(chosen.tolist()):
            if on:
                geometry_data.activateCollisionPair(k)
            else:
                geometry_data.deactivateCollisionPair(k)
        self._computed_pairs = self._read_active_pairs()

    def _read_active_pairs(self) -> npt.NDArray[np.bool_]:
        """The geometry data's active pairs, as a new read-only mask."""
        if self.geometry_data is None:
            mask = np.zeros(0, dtype=bool)
        else:
            mask = np.array(list(self.geometry_data.activeCollisionPairs), dtype=bool)
        mask.setflags(write=False)
        self._all_pairs_computed = bool(mask.all())
        self._computable = mask & self._enabled_pairs
        return mask

    def get_com_position(self) -> Array:
        """Position of the centre of mass in the world [m], shape (3,), read-only.

        Computed on first request after an update, with the Jacobian
        (pinocchio's ``jacobianCenterOfMass`` on the joint Jacobians of the
        update), and kept until the next update.
        """
        self._compute_com()
        return self._com_position

    def get_com_jacobian(self) -> Array:
        """Jacobian of the centre of mass, ``dc/dq`` in the world frame, shape (3, nv), read-only.

        Computed on first request after an update and kept until the next.
        """
        self._compute_com()
        return self._com_jacobian

    def _compute_com(self) -> None:
        if self._com_jacobian is None:
            # Reads data.J from the update (computeJointJacobians); fills data.com[0].
            jacobian = np.array(pin.jacobianCenterOfMass(self.model, self.data, False))
            position = np.array(self.data.com[0])
            jacobian.setflags(write=False)
            position.setflags(write=False)
            self._com_jacobian, self._com_position = jacobian, position

    def get_frame_id(self, frame: str) -> int:
        """Index of a frame of the model.

        Args:
            frame: Frame name.

        Returns:
            The frame index.

        Raises:
            ConfigurationError: No frame has this name.
        """
        return _checks.frame_id(self.model, frame, "Configuration: frame", ConfigurationError)

    def get_transform_frame_to_world(self, frame: str | int) -> pin.SE3:
        """Placement ``oMf`` of a frame in the world, a copy.

        Args:
            frame: Frame name or index.

        Returns:
            The frame-to-world transform.

        Raises:
            ConfigurationError: No frame has this name.
        """
        if isinstance(frame, str):
            frame = self.get_frame_id(frame)
        return self.data.oMf[frame].copy()

    def get_frame_jacobian(
        self,
        frame: str | int,
        reference_frame: pin.ReferenceFrame = pin.ReferenceFrame.LOCAL,
    ) -> Array:
        """Jacobian of a frame's spatial velocity ``[v; w]``.

        Args:
            frame: Frame name or index.
            reference_frame: ``LOCAL``, ``WORLD`` or ``LOCAL_WORLD_ALIGNED``.

        Returns:
            The Jacobian, shape (6, nv).

        Raises:
            ConfigurationError: No frame has this name.
        """
        if isinstance(frame, str):
            frame = self.get_frame_id(frame)
        return pin.getFrameJacobian(self.model, self.data, frame, reference_frame)

    def require_velocity(self, owner: str) -> Array:
        """The velocity of the last update, for quantities that need it.

        Args:
            owner: Who asks, for the error message.

        Returns:
            ``v``, shape (nv,).

        Raises:
            ConfigurationError: The last update had no velocity.
        """
        if self._v is None:
            raise ConfigurationError(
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
            ConfigurationError: The configuration has no geometry model.
        """
        if self.geometry_model is None or self.geometry_data is None:
            raise ConfigurationError(
                f"{owner}: the configuration has no geometry model; build it with "
                "Configuration(model, q, geometry_model=...)"
            )
        return self.geometry_model, self.geometry_data


_NDARRAY = np.ndarray
_FLOAT64 = np.dtype(np.float64)
_ISFINITE = np.isfinite
_COUNT = np.count_nonzero
