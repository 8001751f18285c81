"""Collision geometry of a :class:`hqp.Configuration`: obstacles, and coal's results on request.

:func:`add_obstacle` puts a static obstacle into a geometry model with its pairs.

With :meth:`hqp.Configuration.defer_distances` an update computes no distance; a task asks
for the pairs it reads (:func:`compute_requested`) and whatever reads every pair computes
the rest (:func:`compute_remaining`), each pair once per update, as ``pin.computeDistances``
would (the active pairs whose geometries are not disabled). Coal's results of a pair depend
on its inputs and on its warm start: pinocchio keeps each pair's last GJK guess
(``enable_cached_gjk_guess``), so a pair skipped at some updates can differ in its last
bits from the same pair computed at every update until its warm start catches up. Callers
that must reproduce an every-update computation keep a pair computed for a while before
its result matters (:data:`hqp.tasks.collision_avoidance.WARM_START_BAND`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numba
import numpy as np
import numpy.typing as npt
import pinocchio as pin

from hqp import _checks
from hqp.exceptions import ConfigurationError

if TYPE_CHECKING:
    import coal


def compute_requested(
    geometry_model: pin.GeometryModel,
    geometry_data: pin.GeometryData,
    pairs: npt.NDArray[np.intp],
    fresh: npt.NDArray[np.bool_],
    computable: npt.NDArray[np.bool_],
) -> None:
    """Run coal for each of ``pairs`` that is ``computable`` and not ``fresh``; mark them.

    An index array (``intp``, in range) is sorted out in one compiled call (:func:`_claim`),
    the pairs marked before coal runs and unmarked again from the one that raised; other
    arrays go through :func:`compute_requested_reference`, which does the same pair by pair.
    """
    if pairs.dtype == np.intp and pairs.ndim == 1:
        todo, claimed = _claim(pairs, fresh, computable)
        if claimed:
            indices = todo.tolist()
            try:
                for k in indices:
                    pin.computeDistance(geometry_model, geometry_data, k)
            except BaseException:
                fresh[todo[indices.index(k):]] = False
                raise
            return
    compute_requested_reference(geometry_model, geometry_data, pairs, fresh, computable)


def compute_requested_reference(
    geometry_model: pin.GeometryModel,
    geometry_data: pin.GeometryData,
    pairs: npt.NDArray[np.intp],
    fresh: npt.NDArray[np.bool_],
    computable: npt.NDArray[np.bool_],
) -> None:
    """:func:`compute_requested` pair by pair (the reference)."""
    for k in pairs.tolist():
        if not fresh[k] and computable[k]:
            pin.computeDistance(geometry_model, geometry_data, k)
            fresh[k] = True


@numba.njit(cache=True)
def _claim(pairs, fresh, computable):
    """Those of ``pairs`` computable and not fresh, in order, once each; marked fresh.

    Returns:
        ``(them, True)``, or ``(nothing, False)`` with nothing marked when an index is out
        of range (the reference raises numpy's error).
    """
    count = fresh.size
    for k in pairs:
        if k < -count or k >= count:
            return np.empty(0, dtype=np.intp), False
    todo = np.empty(pairs.size, dtype=np.intp)
    claimed = 0
    for k in pairs:
        if not fresh[k] and computable[k]:
            fresh[k] = True
            todo[claimed] = k
            claimed += 1
    return todo[:claimed], True


def compute_remaining(
    geometry_model: pin.GeometryModel,
    geometry_data: pin.GeometryData,
    fresh: npt.NDArray[np.bool_],
) -> None:
    """``pin.computeDistances`` for the pairs not ``fresh``; then every pair is fresh.

    The fresh pairs (active ones: :func:`compute_requested` computes no other) are switched
    off for pinocchio's loop, then on again: a second coal call would move their warm start.
    """
    done = np.flatnonzero(fresh).tolist()
    for k in done:
        geometry_data.deactivateCollisionPair(k)
    try:
        pin.computeDistances(geometry_model, geometry_data)
    finally:
        for k in done:
            geometry_data.activateCollisionPair(k)
    fresh.fill(True)


def enabled_pairs(geometry_model: pin.GeometryModel | None) -> npt.NDArray[np.bool_]:
    """The pairs ``pin.computeDistances`` computes when active: neither geometry disabled."""
    if geometry_model is None:
        return np.zeros(0, dtype=bool)
    disabled = [g.disableCollision for g in geometry_model.geometryObjects]
    return np.array(
        [not (disabled[p.first] or disabled[p.second]) for p in geometry_model.collisionPairs],
        dtype=bool,
    )


def checked_geometry_data(
    geometry_model: pin.GeometryModel | None, geometry_data: pin.GeometryData | None
) -> pin.GeometryData | None:
    """The given geometry data, or new data of ``geometry_model``, checked against it."""
    if geometry_model is None:
        if geometry_data is not None:
            raise ConfigurationError(
                "Configuration: geometry_data was given without geometry_model"
            )
        return None
    if geometry_data is None:
        return pin.GeometryData(geometry_model)
    if len(geometry_data.distanceResults) != len(geometry_model.collisionPairs):
        raise ConfigurationError(
            f"Configuration: geometry_data holds {len(geometry_data.distanceResults)} "
            f"distance results but geometry_model has {len(geometry_model.collisionPairs)} "
            "collision pairs; create the GeometryData after adding the pairs"
        )
    return geometry_data


def add_obstacle(
    geometry_model: pin.GeometryModel,
    name: str,
    geometry: coal.CollisionGeometry,
    placement: pin.SE3,
    collide_with: Sequence[str] | None = None,
) -> list[tuple[str, str]]:
    """Add a static obstacle to a geometry model, with a collision pair per robot geometry.

    Call it before creating the :class:`Configuration` (its geometry data must
    be created after the pairs exist). The returned pairs are what a
    collision task and ``Configuration(..., collision_pairs=...)`` take.

    Args:
        geometry_model: The robot's geometry model, changed in place.
        name: Name of the new geometry, not yet used.
        geometry: Its coal shape (``coal.Sphere(0.1)``, ``coal.Box(x, y, z)``
            with full sides, ``coal.Capsule(radius, length)``).
        placement: Its placement in the world, a ``pin.SE3`` or a 4x4
            homogeneous matrix.
        collide_with: Names of the geometries it may touch; every geometry
            that moves (not on the universe) if ``None``.

    Returns:
        The new pairs ``(geometry, name)``, in the order of ``collide_with``.

    Raises:
        ConfigurationError: The name is taken, a geometry in ``collide_with``
            does not exist, or the placement is not a rigid transform.
    """
    if geometry_model.existGeometryName(name):
        raise ConfigurationError(f"add_obstacle: the geometry model already has a {name!r}")
    transform = _checks.rigid_transform(
        placement, f"add_obstacle {name!r}: placement", ConfigurationError
    )
    if collide_with is None:
        collide_with = [g.name for g in geometry_model.geometryObjects if g.parentJoint != 0]
    for other in collide_with:
        if not geometry_model.existGeometryName(other):
            raise ConfigurationError(
                f"add_obstacle {name!r}: collide_with holds {other!r}, not a geometry of the "
                f"geometry model ({geometry_model.ngeoms} geometries)"
            )
    obstacle = geometry_model.addGeometryObject(pin.GeometryObject(name, 0, transform, geometry))
    pairs = []
    for other in collide_with:
        geometry_model.addCollisionPair(
            pin.CollisionPair(geometry_model.getGeometryId(other), obstacle)
        )
        pairs.append((other, name))
    return pairs
