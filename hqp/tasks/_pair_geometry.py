"""Geometry of collision pairs: names, joint supports, and a bounding-sphere broad phase.

Each geometry gets a sphere that contains it (centre and radius in its own frame). The
signed distance of two shapes is at least ``|c_1 - c_2| - R_1 - R_2`` (if the spheres are
apart the shapes are at least that far apart; if they overlap, moving one sphere along the
line of centres by ``R_1 + R_2 - |c_1 - c_2|`` separates them, so no penetration is deeper).
:meth:`SphereBroadPhase.lower_bounds` gives that bound for every pair from the geometry
placements pinocchio computed, in a few array operations on a view of them: a pair whose
bound is at least a threshold has a distance of at least the threshold, and its coal result
need not be read.
"""

from __future__ import annotations

import functools

import coal
import numpy as np
import numpy.typing as npt
import pinocchio as pin

from hqp._storage_views import SE3_WIDTH, se3_doubles, storage_view

Array = npt.NDArray[np.float64]

# (p x n)_i = sum_jk eps_ijk p_j n_k: _CROSS[3 j + k, i] = eps_ijk
_LEVI_CIVITA = np.zeros((3, 3, 3))
for _i, _j, _k in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
    _LEVI_CIVITA[_i, _j, _k], _LEVI_CIVITA[_i, _k, _j] = 1.0, -1.0
_CROSS = _LEVI_CIVITA.transpose(1, 2, 0).reshape(9, 3)
# _CROSS has at most one non-zero per row: row r of _CROSS @ W[3:] is _CROSS_SIGNS[r] times
# row _CROSS_ROWS[r] of W (0 for the rows j = k), which cross_weights reads instead.
_CROSS_ROWS = 3 + np.abs(_CROSS).argmax(axis=1)
_CROSS_SIGNS = _CROSS[np.arange(9), _CROSS_ROWS - 3][:, None].copy()


# Below this |d| [m] the witness points coincide and coal's normal is read
# instead of (p2 - p1) / d.
_CONTACT_DISTANCE = 1e-9


def normals(points: Array, distance: Array, results: list) -> Array:
    """Unit normals of pairs from geometry 1 to 2, shape (c, 3).

    Args:
        points: Witness points, every pair's ``p1`` then every ``p2``, shape (2c, 3) [m].
        distance: The pairs' signed distances, shape (c,) [m].
        results: Their ``coal.DistanceResult`` (whose normal is read when one touches).
    """
    if np.abs(distance).min() >= _CONTACT_DISTANCE:
        count = distance.size
        return (points[count:] - points[:count]) / distance[:, None]
    return np.array([r.normal for r in results])


def cross_weights_reference(world_jacobian: Array) -> Array:
    """``[W[:3]; _CROSS W[3:]]``, shape (12, nv): the reference of :func:`cross_weights`."""
    return np.concatenate([world_jacobian[:3], _CROSS @ world_jacobian[3:]])


def cross_weights(world_jacobian: Array, out: Array) -> Array:
    """:func:`cross_weights_reference` into ``out`` (12, nv), without a matrix product.

    Each row of ``_CROSS @ W[3:]`` has one term that is not a product with zero: the
    product gives ``+-W[3 + i]``, and ``+0`` where that is a zero of either sign (the
    other terms are zeros added to it); ``+ 0.0`` turns a ``-0`` into ``+0`` and leaves
    every other number as it is, so the two are equal bit for bit.

    Args:
        world_jacobian: ``W``, pinocchio's world joint Jacobians, shape (6, nv).
        out: Where the weights go, shape (12, nv).

    Returns:
        ``out``.
    """
    out[:3] = world_jacobian[:3]
    cross = out[3:]
    np.multiply(world_jacobian.take(_CROSS_ROWS, axis=0), _CROSS_SIGNS, out=cross)
    cross += 0.0
    return out


class CrossWeights:
    """:func:`cross_weights` into a buffer kept between calls (one per nv)."""

    def __init__(self) -> None:
        self._out: Array | None = None

    def __call__(self, world_jacobian: Array) -> Array:
        """:func:`cross_weights_reference` of ``world_jacobian`` (6, nv), in the buffer."""
        if world_jacobian.ndim != 2:  # nv = 1: eigenpy gives shape (6,)
            return cross_weights_reference(world_jacobian)
        out = self._out
        if out is None or out.shape != (12, world_jacobian.shape[1]):
            out = self._out = np.empty((12, world_jacobian.shape[1]))
        return cross_weights(world_jacobian, out)



def bounding_sphere(shape: coal.CollisionGeometry) -> tuple[Array, float]:
    """A sphere containing ``shape``: its centre in the shape's frame and its radius [m].

    Exact circumscribed spheres for the primitives pinocchio models use (capsule, sphere,
    box, cylinder); coal's local AABB sphere otherwise.
    """
    if isinstance(shape, coal.Capsule):
        return np.zeros(3), float(shape.radius + shape.halfLength)
    if isinstance(shape, coal.Sphere):
        return np.zeros(3), float(shape.radius)
    if isinstance(shape, coal.Box):
        return np.zeros(3), float(np.linalg.norm(shape.halfSide))
    if isinstance(shape, coal.Cylinder):
        return np.zeros(3), float(np.hypot(shape.radius, shape.halfLength))
    shape.computeLocalAABB()
    return np.array(shape.aabb_center, dtype=float), float(shape.aabb_radius)


class SphereBroadPhase:
    """Lower bounds on the distances of chosen collision pairs of one geometry model.

    The sphere centres are read from the geometry placements in one array operation:
    :func:`translations_view` views ``geometry_data.oMg`` as one array, made once per
    geometry data (pinocchio refreshes the data's placements in place).

    Attributes:
        geometry_model: The geometry model the spheres are of.
    """

    def __init__(self, geometry_model: pin.GeometryModel, pair_indices: list[int]) -> None:
        """Fit the spheres and lay out the pairs.

        Args:
            geometry_model: Geometries and collision pairs.
            pair_indices: Indices into ``geometry_model.collisionPairs``, in row order.
        """
        self.geometry_model = geometry_model
        objects = geometry_model.geometryObjects
        pairs = [geometry_model.collisionPairs[k] for k in pair_indices]
        self._first = np.array([p.first for p in pairs], dtype=np.intp)
        self._second = np.array([p.second for p in pairs], dtype=np.intp)
        used = np.unique(np.concatenate([self._first, self._second])).tolist()
        radii = np.zeros(geometry_model.ngeoms)
        # Geometries whose sphere is not centred on their frame (coal's AABB of a mesh).
        self._offsets: list[tuple[int, Array]] = []
        for g in used:
            centre, radii[g] = bounding_sphere(objects[g].geometry)
            if centre.any():
                self._offsets.append((g, centre))
        self._radius_sum = radii[self._first] + radii[self._second]
        self._data: pin.GeometryData | None = None
        self._translations: Array | None = None

    def lower_bounds(self, geometry_data: pin.GeometryData) -> Array:
        """``|c_1 - c_2| - R_1 - R_2`` of each pair at the placements of ``geometry_data``.

        Args:
            geometry_data: Data of :attr:`geometry_model` with updated placements.

        Returns:
            The bounds, shape (P,) [m].
        """
        centres = self._centres(geometry_data)
        difference = centres[self._first] - centres[self._second]
        return np.sqrt(np.einsum("ij,ij->i", difference, difference)) - self._radius_sum

    def reach(self, threshold: Array) -> Array:
        """What :meth:`near_pairs` compares with: ``(threshold + MARGIN + R_1 + R_2)^2``.

        Args:
            threshold: Per pair, shape (P,) [m].

        Returns:
            The squared centre distance below which each pair's bound is below its
            threshold plus :data:`MARGIN`, shape (P,) [m^2] (-1 where no bound is).
        """
        limit = threshold + MARGIN + self._radius_sum
        reach = np.where(limit > 0.0, limit * limit, -1.0)
        reach.setflags(write=False)
        return reach

    def near_pairs(self, geometry_data: pin.GeometryData, reach: Array) -> npt.NDArray[np.intp]:
        """The pairs whose bound is below their threshold plus :data:`MARGIN`.

        ``lower_bounds(geometry_data) < threshold + MARGIN`` without the square roots:
        the squared centre distances against :meth:`reach` (up to rounding, far below
        the margin).

        Args:
            geometry_data: Data of :attr:`geometry_model` with updated placements.
            reach: :meth:`reach` of the thresholds, shape (P,) [m^2].

        Returns:
            Their indices, in pair order.
        """
        centres = self._centres(geometry_data).T  # (3, geometries): coordinate rows
        difference = centres.take(self._first, axis=1)
        difference -= centres.take(self._second, axis=1)
        difference *= difference
        squared = difference[0] + difference[1]
        squared += difference[2]
        return np.flatnonzero(squared < reach)

    def _centres(self, geometry_data: pin.GeometryData) -> Array:
        """The spheres' centres in the world, shape (geometries, 3) [m]."""
        if geometry_data is not self._data:  # kept: it owns the placements viewed
            self._translations = translations_view(geometry_data.oMg)
            self._data = geometry_data
        centres = self._translations
        if centres is None:
            centres = np.array([placement.translation for placement in geometry_data.oMg])
        if self._offsets:
            centres = centres.copy()
            placements = geometry_data.oMg
            for g, offset in self._offsets:
                centres[g] = placements[g].act(offset)
        return centres


def translations_view(placements: pin.StdVec_SE3) -> Array | None:
    """The translations of a vector of placements as one read-only view, shape (N, 3) [m].

    A view of the vector's own storage (:func:`hqp._storage_views.storage_view`), which
    follows the placements as pinocchio refreshes them in place. The caller keeps the owner
    of ``placements`` alive while it uses the view, and does not resize the vector.

    Returns:
        The view, or ``None`` when ``placements`` is not such a vector or its storage is
        not laid out so (fewer than two placements, or copies): then read the
        translations one by one.
    """
    if not isinstance(placements, pin.StdVec_SE3):
        return None
    view = storage_view(placements, SE3_WIDTH, se3_doubles)
    return None if view is None else view[:, 9:]


# A coal.DistanceResult seen as float64 fields from its first member, cached_gjk_guess (coal 3:
# the GJK guess, the support guess and the timings, then min_distance, normal and
# nearest_points): the fields results_view reads.
RESULT_DISTANCE, RESULT_NORMAL, RESULT_POINT_1, RESULT_POINT_2 = 7, 8, 11, 14
_RESULT_FIELDS = 17


def _result_fields(first: coal.DistanceResult, step: int, count: int) -> Array | None:
    """``count`` results from ``first`` on, ``step`` bytes apart, as (count, 17) fields."""
    start = first.cached_gjk_guess
    if start.flags.owndata or start.strides != (start.itemsize,):
        return None
    normal = first.normal.__array_interface__["data"][0] - start.__array_interface__["data"][0]
    if normal != 8 * RESULT_NORMAL or step < 8 * _RESULT_FIELDS:  # not coal 3's layout
        return None
    return np.lib.stride_tricks.as_strided(
        start, shape=(count, _RESULT_FIELDS), strides=(step, start.itemsize), writeable=False
    )


def _fields_read(fields: Array, results: list) -> bool:
    """Whether ``fields`` hold what coal's accessors of ``results`` give, bit for bit."""
    expected = np.array([
        [r.min_distance, *r.normal, *r.getNearestPoint1(), *r.getNearestPoint2()]
        for r in results
    ])
    return fields[:, RESULT_DISTANCE:].tobytes() == expected.tobytes()


@functools.cache
def _result_layout_holds() -> bool:
    """Whether a coal result computed here reads as :data:`RESULT_DISTANCE` and the rest say.

    Two spheres apart in every coordinate: every field read differs from zero.
    """
    result = coal.DistanceResult()
    placement = coal.Transform3s()
    placement.setTranslation(np.array([0.5, 0.3, -0.2]))
    coal.distance(coal.Sphere(0.1), coal.Transform3s(), coal.Sphere(0.2), placement,
                  coal.DistanceRequest(), result)
    fields = _result_fields(result, 8 * _RESULT_FIELDS, 1)
    return fields is not None and fields[0, RESULT_DISTANCE:].all() and _fields_read(
        fields, [result])


def results_view(results: pin.StdVec_DistanceResult) -> Array | None:
    """Coal's distance results of a geometry data as one read-only view, shape (P, 17).

    Per pair ``k``: ``view[k, RESULT_DISTANCE]`` is ``min_distance``, ``view[k,
    RESULT_NORMAL:][:3]`` the normal, ``RESULT_POINT_1`` and ``RESULT_POINT_2`` the witness
    points: a view of the vector's own storage (as :func:`translations_view`), which
    follows the results as pinocchio refreshes them in place. It relies on coal's
    ``DistanceResult`` layout, checked here on a result computed for the purpose and on
    every result of ``results``, and on the results being one vector's, at one stride. The
    caller keeps the owner of ``results`` alive while it uses the view.

    Args:
        results: ``geometry_data.distanceResults``.

    Returns:
        The view, or ``None`` when ``results`` is not such a vector or coal's layout is not
        the one read (then read the results one by one).
    """
    if not isinstance(results, pin.StdVec_DistanceResult) or not _result_layout_holds():
        return None
    items = list(results)
    if not items:
        return None
    addresses = [r.cached_gjk_guess.__array_interface__["data"][0] for r in items]
    steps = np.diff(addresses)
    step = int(steps[0]) if steps.size else 8 * _RESULT_FIELDS
    if steps.size and (steps != step).any():
        return None
    fields = _result_fields(items[0], step, len(items))
    return fields if fields is not None and _fields_read(fields, items) else None


MARGIN = 1e-4
"""[m] A pair is read when its bound is below the threshold plus this: far more than
coal's distance tolerances, so that no pair closer than the threshold is skipped."""


class NearDistances:
    """The pairs that may be within a threshold at one configuration, and their distances.

    Attributes:
        q: The configuration array these are of (``Configuration.q``, a new array at each
            update, so identity tells whether they are current).
        near: Indices of the pairs read (bound below the threshold + :data:`MARGIN`).
        distances: Signed distance of each pair, shape (P,) [m]: coal's for the pairs
            ``near``, ``+inf`` for the others (each at least its threshold away).
    """

    def __init__(self, q: Array, near: npt.NDArray[np.intp], distances: Array) -> None:
        self.q, self.near, self.distances = q, near, distances

    @classmethod
    def read(cls, q: Array, near: npt.NDArray[np.intp], results: list) -> NearDistances:
        """Read coal's distance of the pairs ``near`` (:meth:`SphereBroadPhase.near_pairs`).

        Args:
            q: The configuration array the results are of.
            near: Indices of the pairs to read, in pair order.
            results: The pairs' ``coal.DistanceResult``, in row order.
        """
        distances = np.full(len(results), np.inf)
        distances[near] = [results[k].min_distance for k in near.tolist()]
        return cls(q, near, distances)

    def smallest(
        self,
        threshold: Array,
        among: npt.NDArray[np.bool_] | None,
        threshold_min: float | None = None,
    ) -> float | None:
        """The smallest distance of the pairs ``among`` (a mask; all if ``None``), if known.

        It is known when a read pair is closer than every threshold: the pairs not read
        are each farther than their threshold.

        Args:
            threshold: Each pair's threshold, shape (P,) [m].
            among: Which pairs, a mask of shape (P,), or ``None`` for all.
            threshold_min: The minimum of ``threshold`` over ``among`` (not empty) if
                the caller knows it, or ``None``.

        Returns:
            The smallest distance, or ``None`` when every pair would have to be read.
        """
        near = self.near if among is None else self.near[among[self.near]]
        if not near.size:
            return None
        smallest = float(self.distances[near].min())
        if threshold_min is not None:
            limit = threshold_min
        else:
            limit = threshold.min() if among is None else threshold[among].min()
        return smallest if smallest < limit else None


def pair_names(
    geometry_model: pin.GeometryModel, indices: list[int]
) -> tuple[tuple[str, str], ...]:
    """Geometry names of the collision pairs ``indices``."""
    objects, pairs = geometry_model.geometryObjects, geometry_model.collisionPairs
    return tuple((objects[pairs[k].first].name, objects[pairs[k].second].name) for k in indices)


def joint_supports(model: pin.Model) -> Array:
    """``supports[j, c] = 1`` when velocity coordinate ``c`` moves the body of joint ``j``.

    Returns:
        The matrix, shape (njoints, nv).
    """
    supports = np.zeros((model.njoints, model.nv))
    for joint in range(1, model.njoints):
        for ancestor in model.supports[joint][1:]:
            start = model.idx_vs[ancestor]
            supports[joint, start:start + model.nvs[ancestor]] = 1.0
    return supports
