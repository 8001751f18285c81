r"""Velocity dampers on the distances of coal collision pairs.

For each pair of geometries (1, 2) with signed distance :math:`d` and witness
points :math:`p_1, p_2` (world frame, :math:`p_2 - p_1 = d\, n`), the distance
rate at fixed witness points is :math:`\dot d = n^T (J_{p_2} - J_{p_1}) \dot q`.
A pair closer than the influence distance :math:`d_i` gets the damper

.. math:: \dot d \ge -\xi \, \frac{d - d_s}{d_i - d_s},

which lets it approach the safety distance :math:`d_s` only exponentially and
pushes it back if it is closer. The row count is fixed, one per pair: a pair at
:math:`d \ge d_i` keeps a zero row with infinite bounds, so warm-started
solver workspaces keep their dimensions.

The point Jacobians come from pinocchio's world joint Jacobians ``data.J``
(spatial velocities at the world origin): for a point :math:`p` on the body of
joint :math:`j`, :math:`n^T J_p = [n;\ p \times n]^T J_{world}` restricted to
the columns of the joints supporting :math:`j`. All pairs are done in a few
matrix products instead of one pinocchio call per pair.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from hqp import _checks
from hqp.configuration import Configuration
from hqp.exceptions import TaskDefinitionError
from hqp.stack import Inequality
from hqp.tasks._pair_geometry import NearDistances, SphereBroadPhase
from hqp.tasks._pair_rows import CompiledNear, CompiledRows
from hqp.tasks.pair_distance import PairDistanceTask

__all__ = ["WARM_START_BAND", "CollisionAvoidance", "PairDistanceTask"]

Array = npt.NDArray[np.float64]

WARM_START_BAND = 0.05
"""[m] The broad phase reads the pairs whose bound is below ``d_i`` plus this (plus
``MARGIN``); a configuration that defers its distances computes only those. A pair is so
computed at every update for this much approach before its distance can be below ``d_i``
(a row, a minimum): its coal warm start (:mod:`hqp.collision_geometry`) has caught up with
an every-update one. The pairs in the band are beyond ``d_i``: the same rows and minima."""


class CollisionAvoidance(PairDistanceTask):
    """Keep collision pairs at least the safety distance apart with velocity dampers.

    Attributes:
        pairs: Geometry names of each pair, in row order.
        pair_indices: Index of each pair in ``geometry_model.collisionPairs``,
            shape (P,).
        safety_distance: ``d_s`` of each pair, shape (P,) [m].
        influence_distance: ``d_i`` of each pair, shape (P,) [m], > ``d_s``.
        damper_gain: ``xi``, the approach speed allowed at the influence
            distance [m/s].
        max_rows: Number of rows when only the nearest pairs get one, or
            ``None`` for one row per pair.
    """

    pairs: tuple[tuple[str, str], ...]
    pair_indices: npt.NDArray[np.int_]
    safety_distance: Array
    influence_distance: Array
    damper_gain: float
    max_rows: int | None

    def __init__(
        self,
        model: pin.Model,
        geometry_model: pin.GeometryModel,
        pairs: Sequence[tuple[str, str]] | None = None,
        safety_distance: npt.ArrayLike = 0.02,
        influence_distance: npt.ArrayLike = 0.10,
        damper_gain: float = 0.2,
        name: str = "collision_avoidance",
        max_rows: int | None = None,
    ) -> None:
        """Create the dampers.

        Args:
            model: The pinocchio model the geometries hang on.
            geometry_model: Geometries and collision pairs (the same object the
                :class:`hqp.Configuration` computes distances for).
            pairs: Pairs of geometry names, each a collision pair of
                ``geometry_model``; all its collision pairs if ``None``.
            safety_distance: ``d_s`` [m], a scalar or shape (P,).
            influence_distance: ``d_i`` [m], a scalar or shape (P,), >
                ``safety_distance``.
            damper_gain: ``xi``, the approach speed allowed at the influence
                distance [m/s], > 0.
            name: Name of the rows.
            max_rows: Emit this many rows, for the nearest pairs within
                ``d_i`` (row ``k`` then holds the ``k``-th of them in pair
                order; the rest are inactive), instead of one row per pair. A
                system with many pairs far apart (arm against arm) keeps a
                small, fixed-size stack this way; should more pairs than
                ``max_rows`` come within ``d_i`` at once, the farthest wait.

        Raises:
            TaskDefinitionError: Unknown geometry name, a pair that is not a
                collision pair of ``geometry_model``, a pair whose two
                geometries move with the same joint, no pair, a safety
                distance not below the influence distance, distances of the
                wrong shape, a non-positive ``damper_gain`` or a ``max_rows``
                outside [1, P].
        """
        super().__init__(name)
        self.damper_gain = _checks.positive(damper_gain, f"{self._label}: damper_gain")
        self._resolve_pairs(model, geometry_model, pairs)
        self.max_rows = self._checked_max_rows(max_rows)
        self.safety_distance, self.influence_distance = self._checked_distances(
            safety_distance, influence_distance
        )
        self._inverse_band = 1.0 / (self.influence_distance - self.safety_distance)
        self._influence_min = self.influence_distance.min()  # one for all pairs: any mask's
        self._one_influence = bool((self.influence_distance == self._influence_min).all())
        self._upper = np.full(len(self._pair_list), np.inf)
        self._support_1, self._support_2 = self._pair_supports(model, geometry_model)
        self._broad_phase = SphereBroadPhase(geometry_model, self._pair_list)
        self._reach = self._broad_phase.reach(self.influence_distance + WARM_START_BAND)
        self._near: NearDistances | None = None
        for array in (self.safety_distance, self.influence_distance, self._upper):
            array.setflags(write=False)
        self._compiled = self._compiled_rows()

    def _compiled_rows(self) -> CompiledRows:
        """The kernels' constants and buffers, this object's own (a copy makes its own)."""
        compiled = CompiledRows(
            self._broad_phase, self.pair_indices, self._reach, self.influence_distance,
            self.safety_distance, self._inverse_band, (self._support_1, self._support_2),
            self.max_rows,
        )
        compiled.owner = id(self)
        return compiled

    def _checked_max_rows(self, max_rows: int | None) -> int | None:
        """``max_rows`` as an int in [1, P], or ``None``."""
        count = len(self._pair_list)
        if max_rows is None:
            return None
        if not (isinstance(max_rows, int | np.integer) and 1 <= max_rows <= count):
            raise TaskDefinitionError(
                f"{self._label}: max_rows must be an integer in [1, {count}] (the pairs), "
                f"got {max_rows!r}"
            )
        return int(max_rows)

    def _checked_distances(
        self, safety_distance: npt.ArrayLike, influence_distance: npt.ArrayLike
    ) -> tuple[Array, Array]:
        """Both distances per pair, the safety distance below the influence distance."""
        count = len(self._pair_list)
        safety, influence = (
            _checks.scalar_or_vector(value, count, f"{self._label}: {argument}", "pair",
                                     finite=True)
            for value, argument in ((safety_distance, "safety_distance"),
                                    (influence_distance, "influence_distance"))
        )
        bad = np.flatnonzero(safety >= influence)
        if bad.size:
            k = int(bad[0])
            raise TaskDefinitionError(
                f"{self._label}: safety_distance must be < influence_distance, got "
                f"{safety[k]} >= {influence[k]} for pair {self.pairs[k]}"
            )
        return safety, influence

    def compute_rows(self, configuration: Configuration) -> Inequality:
        """Rows ``-xi (d - d_s)/(d_i - d_s) <= J_d qdot`` for pairs closer than ``d_i``.

        Pairs at ``d >= d_i`` keep a zero row with bounds ``(-inf, +inf)``
        (with ``max_rows``: the unused rows do).

        Args:
            configuration: A configuration updated with a geometry model.

        Returns:
            The inequality rows, shape (P, nv).

        Raises:
            ConfigurationError: The configuration has no geometry model.
        """
        results = self._results(configuration, current=False)
        distances = self._near_distances(configuration, results).distances
        active = self._active_pairs(distances)
        count = distances.size if self.max_rows is None else self.max_rows
        nv = configuration.nv
        if active.size == count:  # every row in use: no zero rows to lay out
            matrix = self._distance_jacobian(configuration, results, distances, active)
            return Inequality(matrix, self._damper(distances, active), self._upper[:count],
                              self.name)
        matrix = np.zeros((count, nv))
        lower = np.full(count, -np.inf)
        self._fill_rows(configuration, results, distances, active, matrix, lower)
        return Inequality(matrix, lower, self._upper[:count], self.name)

    def write_rows(
        self, configuration: Configuration, C: Array, lower: Array, upper: Array
    ) -> None:
        """The rows of :meth:`compute_rows`, written in place (the fast path).

        Args:
            configuration: A configuration updated with a geometry model.
            C: Where the matrix goes, shape (rows, nv).
            lower: Where the lower bounds go, shape (rows,).
            upper: Where the upper bounds go, shape (rows,).

        Raises:
            ConfigurationError: The configuration has no geometry model.
        """
        results = self._results(configuration, current=False)
        compiled = self._compiled
        if compiled.owner != id(self):
            compiled = self._compiled = self._compiled_rows()
        near = self._near
        if ((near is None or near.q is not configuration.q)
                and configuration.geometry_model is self._broad_phase.geometry_model):
            near = compiled.near_rows(configuration, self._broad_phase, self._all_pairs_in_order)
            if near is not None:
                self._near = near
        if near is compiled.reading and near.q is configuration.q:  # these buffers' reading
            # More pairs within d_i than rows: the reference's choice of the nearest.
            active = None if near.within <= compiled.rows else self._active_pairs(near.distances)
            if compiled.write(configuration, near, active, self.damper_gain, C, lower, upper):
                return
        distances = self._near_distances(configuration, results).distances
        active = self._active_pairs(distances)
        C.fill(0.0)
        lower.fill(-np.inf)
        upper.fill(np.inf)
        self._fill_rows(configuration, results, distances, active, C, lower)

    def smallest_distance(
        self, configuration: Configuration, among: npt.NDArray[np.bool_] | None = None
    ) -> float:
        """``min(compute_value(configuration)[among])``, exactly, reading few pairs.

        The broad phase's pairs suffice when one is within ``d_i`` (the others are farther).

        Args:
            configuration: A configuration updated with a geometry model.
            among: Which of the task's pairs, a mask of shape (P,); ``None``: every pair.

        Returns:
            The distance [m] (``inf`` for no pair).
        """
        near = self._near  # this update's, and _results would check nothing: reused
        current = (near is not None and near.q is configuration.q
                   and configuration.model is self._accepted_model
                   and configuration.geometry_model is self._accepted_geometry
                   and configuration.computed_pairs is self._checked_pairs)
        limit = self._influence_min if among is None or self._one_influence else None
        if current and type(near) is CompiledNear:
            smallest = near.answer(among, limit, self.influence_distance)
            if smallest is not None:
                return smallest
        if among is not None and not among.any():
            return float("inf")
        if not current:
            near = self._near_distances(configuration, self._results(configuration, False))
        smallest = near.smallest(self.influence_distance, among, limit)
        if smallest is None:
            distances = self._pair_distances(configuration)
            return float((distances if among is None else distances[among]).min())
        return smallest

    def _near_distances(self, configuration: Configuration, results: list) -> NearDistances:
        """The broad phase's near pairs' distances (others ``inf``), once per update.

        Every pair's when the configuration's geometry model is not the task's own.
        """
        near = self._near
        if near is not None and near.q is configuration.q:
            return near
        if configuration.geometry_model is self._broad_phase.geometry_model:
            near_pairs = self._broad_phase.near_pairs(configuration.geometry_data, self._reach)
            # Their coal results of this update (computed now if the configuration defers).
            configuration.compute_distances_of(
                near_pairs if self._all_pairs_in_order else self.pair_indices[near_pairs]
            )
            near = NearDistances.read(configuration.q, near_pairs, results)
        else:
            distances = self._pair_distances(configuration)
            near = NearDistances(configuration.q, np.arange(distances.size), distances)
        self._near = near
        return near

    def _active_pairs(self, distances: Array) -> npt.NDArray[np.intp]:
        """The pairs that get a row, in pair order: within ``d_i`` (the nearest ``max_rows``)."""
        active = np.flatnonzero(distances < self.influence_distance)
        if self.max_rows is not None and active.size > self.max_rows:
            nearest = np.argpartition(distances[active], self.max_rows - 1)[: self.max_rows]
            active = np.sort(active[nearest])
        return active

    def _damper(self, distances: Array, active: npt.NDArray[np.intp]) -> Array:
        """``-xi (d - d_s) / (d_i - d_s)`` of the pairs ``active``."""
        if active.size == distances.size:
            return -self.damper_gain * (distances - self.safety_distance) * self._inverse_band
        return (
            -self.damper_gain
            * (distances[active] - self.safety_distance[active])
            * self._inverse_band[active]
        )

    def _fill_rows(
        self,
        configuration: Configuration,
        results: list,
        distances: Array,
        active: npt.NDArray[np.intp],
        matrix: Array,
        lower: Array,
    ) -> None:
        """The active pairs' rows and bounds into zeroed ``matrix`` and ``-inf`` ``lower``.

        With ``max_rows`` the active pairs fill the first rows in pair order; otherwise
        each pair has its own row.
        """
        if not active.size:
            return
        rows = slice(0, active.size) if self.max_rows is not None else active
        matrix[rows] = self._distance_jacobian(configuration, results, distances, active)
        lower[rows] = self._damper(distances, active)

