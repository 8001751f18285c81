"""The collision task's rows on the kernels of :mod:`hqp.tasks._pair_kernels`: buffers and calls.

:class:`CompiledRows` holds, for one :class:`hqp.CollisionAvoidance`, its pairs' constants
packed for the kernels, buffers sized to its pairs and rows, and the view of coal's
results (:func:`~hqp.tasks._pair_geometry.results_view`) of the geometry data it last
read. An update's rows then take four compiled calls and numpy's product, where the
reference (the task's ``_near_distances`` and ``_fill_rows``) makes some forty numpy calls;
:class:`CompiledNear` answers the recorder's minima from what the kernels read.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from hqp.configuration import Configuration
from hqp.tasks import _pair_kernels
from hqp.tasks._pair_geometry import NearDistances, SphereBroadPhase, results_view

Array = npt.NDArray[np.float64]

_BOOL, _FLOAT = np.dtype(np.bool_), np.dtype(np.float64)  # builtin dtypes are singletons


class CompiledNear(NearDistances):
    """:class:`NearDistances` read by the kernels: with the active pairs and the minimum.

    Attributes:
        within: How many pairs are within their influence distance (the first
            ``min(within, rows)`` are in ``active``).
        active: Buffer of the active pairs, in pair order.
        rows_ready: Whether the kernels' row buffers hold this update's rows (made with
            the distances; taken by the first :meth:`CompiledRows.write`).
    """

    def __init__(
        self,
        q: Array,
        near: npt.NDArray[np.intp],
        distances: Array,
        active: npt.NDArray[np.intp],
        within: int,
        smallest: float,
    ) -> None:
        super().__init__(q, near, distances)
        self.active, self.within, self._smallest = active, within, smallest
        self.rows_ready = True

    def answer(
        self, among: npt.NDArray[np.bool_] | None, limit: float | None, threshold: Array
    ) -> float | None:
        """``smallest_distance``'s answer from the kernels' reading, when it is sure.

        Args:
            among: A mask of shape (P,) or ``None`` (every pair).
            limit: The threshold's minimum over ``among``, or ``None``.
            threshold: Each pair's threshold, shape (P,) [m].

        Returns:
            ``inf`` for an empty mask, the smallest distance when a near pair is closer
            than ``limit``; ``None`` otherwise (a mask that is not a boolean array of shape
            (P,), a smallest distance of zero, whose sign numpy's ``min`` chooses, or one
            the near pairs do not settle): then the reference answers.
        """
        if among is None:
            found, smallest = self.near.size, self._smallest
        elif (
            type(among) is np.ndarray
            and among.dtype is _BOOL
            and among.shape == self.distances.shape
        ):
            any_pair, found, smallest = _pair_kernels.smallest_among(
                self.near, self.near.size, self.distances, among
            )
            if not any_pair:
                return np.inf
        else:
            return None
        if not found or smallest == 0.0:
            return None
        if limit is None:
            limit = threshold.min() if among is None else threshold[among].min()
        return smallest if smallest < limit else None


class CompiledRows:
    """A collision task's constants and buffers for the kernels.

    Args:
        broad_phase: The task's broad phase.
        pair_indices: Each pair's index among the collision pairs, shape (P,).
        reach: :meth:`SphereBroadPhase.reach` of the task, shape (P,) [m^2].
        influence: ``d_i``, shape (P,) [m].
        safety: ``d_s``, shape (P,) [m].
        inverse_band: ``1 / (d_i - d_s)``, shape (P,) [1/m].
        supports: The pairs' supports of their first and second body, shapes (P, nv).
        max_rows: The task's ``max_rows``.

    Attributes:
        rows: The task's row count.
        owner: ``id`` of the task whose buffers these are (a copy of it makes its own).
        reading: The :class:`CompiledNear` :meth:`near_rows` refreshes and returns (of
            these buffers: :meth:`write` takes no other).
    """

    def __init__(
        self,
        broad_phase: SphereBroadPhase,
        pair_indices: npt.NDArray[np.int_],
        reach: Array,
        influence: Array,
        safety: Array,
        inverse_band: Array,
        supports: tuple[Array, Array],
        max_rows: int | None,
    ) -> None:
        count = pair_indices.size
        self._pairs = np.array(
            [broad_phase._first, broad_phase._second, pair_indices], dtype=np.intp
        )
        self._floats = np.array([reach, influence, safety, inverse_band], dtype=np.float64)
        self._supports = np.array(supports, dtype=np.float64)
        self._compact = max_rows is not None
        self.rows = count if max_rows is None else max_rows
        self._near = np.empty(count, dtype=np.intp)
        self._distances = np.empty(count)
        self._active = np.empty(self.rows, dtype=np.intp)
        self._left = np.empty((2 * self.rows, 12))
        self._weights = np.empty((12, self._supports.shape[2]))
        nv = self._supports.shape[2]
        self._no_rows = np.empty((0, nv))
        self._shapes = ((6, nv), (self.rows, nv), (self.rows,))  # data.J, C, the bounds
        self.reading = CompiledNear(None, self._near[:0], self._distances, self._active, 0, np.inf)
        self._data: pin.GeometryData | None = None
        self._view: Array | None = None
        self.owner = 0

    def near_rows(
        self, configuration: Configuration, broad_phase: SphereBroadPhase, all_in_order: bool
    ) -> CompiledNear | None:
        """The near pairs' distances (computed now if deferred) and the active pairs' rows.

        Returns:
            The reading, or ``None`` where the kernels do not apply (no view of coal's
            results, ``data.J`` of another shape): then the reference reads.
        """
        geometry_data = configuration.geometry_data
        if geometry_data is not self._data:  # kept: it owns the results viewed
            self._view = results_view(geometry_data.distanceResults)
            self._data = geometry_data
        world = configuration.data.J
        if self._view is None or world.shape != self._shapes[0]:
            return None
        near = self._near
        count = _pair_kernels.select_near(
            broad_phase._centres(geometry_data), self._pairs, self._floats, near
        )
        pairs = near[:count]
        configuration.compute_distances_of(pairs if all_in_order else self._pairs[2, pairs])
        within, smallest = _pair_kernels.near_rows(
            self._view,
            self._pairs,
            self._floats,
            near,
            count,
            self._distances,
            self._active,
            world,
            self._left,
            self._weights,
        )
        reading = self.reading  # one object, refreshed: the last update's is stale anyway
        reading.q, reading.near, reading.within, reading._smallest = (
            configuration.q,
            pairs,
            within,
            smallest,
        )
        reading.rows_ready = True
        return reading

    def write(
        self,
        configuration: Configuration,
        near: CompiledNear,
        active: npt.NDArray[np.intp] | None,
        gain: float,
        C: Array,
        lower: Array,
        upper: Array,
    ) -> bool:
        """Write the rows of ``near`` (of this update, of :meth:`near_rows`).

        Args:
            configuration: The configuration ``near`` is of.
            near: The reading.
            active: The active pairs when more are within ``d_i`` than there are rows
                (the task's choice), else ``None``.
            gain: ``xi`` [m/s].
            C: The task's matrix, shape (rows, nv).
            lower: Its lower bounds, shape (rows,).
            upper: Its upper bounds, shape (rows,).

        Returns:
            Whether it wrote them (not for buffers of other shapes or types: the
            reference then does).
        """
        world_shape, matrix_shape, bound_shape = self._shapes
        if not (
            C.shape == matrix_shape
            and lower.shape == bound_shape
            and upper.shape == bound_shape
            and C.dtype is _FLOAT
            and lower.dtype is _FLOAT
            and upper.dtype is _FLOAT
        ):
            return False
        if active is None:
            active, count = near.active, near.within
        else:
            count = active.size
        if active is not near.active or not near.rows_ready:
            world = configuration.data.J
            if world.shape != world_shape:
                return False
            _pair_kernels.pair_rows(
                self._view,
                self._pairs,
                active,
                count,
                near.distances,
                world,
                self._left,
                self._weights,
            )
        near.rows_ready = False
        point_rows = self._left[: 2 * count] @ self._weights if count else self._no_rows
        _pair_kernels.write_rows(
            point_rows,
            active,
            count,
            self._compact,
            self._supports,
            near.distances,
            self._floats,
            gain,
            C,
            lower,
            upper,
        )
        return True
