"""The base of the tasks on the signed distances of chosen coal collision pairs.

:class:`PairDistanceTask` resolves the pairs, checks that a configuration computes them
and gives their distances and distance Jacobian at the witness points
(:mod:`hqp.tasks.collision_avoidance` explains the Jacobian); :class:`hqp.CollisionAvoidance`
and :class:`hqp.CollisionBarrier` turn them into bounds.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from hqp import _checks
from hqp.configuration import Configuration
from hqp.exceptions import ConfigurationError, TaskDefinitionError
from hqp.tasks import _pair_geometry
from hqp.tasks._pair_geometry import joint_supports, pair_names
from hqp.tasks.task import InequalityTask

Array = npt.NDArray[np.float64]

_NO_PAIRS = np.zeros(0, dtype=np.intp)


class PairDistanceTask(InequalityTask):
    """Base of the tasks on the signed distances of chosen coal collision pairs.

    It resolves the pairs, checks that a configuration computes them (the
    same geometry model, the pairs among its computed ones) and gives the
    distances and their Jacobian at the witness points; a subclass turns
    them into bounds.

    Attributes:
        pairs: Geometry names of each pair, in row order.
        pair_indices: Index of each pair in ``geometry_model.collisionPairs``,
            shape (P,).
    """

    pairs: tuple[tuple[str, str], ...]
    pair_indices: npt.NDArray[np.int_]

    def _resolve_pairs(
        self,
        model: pin.Model,
        geometry_model: pin.GeometryModel,
        pairs: Sequence[tuple[str, str]] | None,
    ) -> None:
        """Bind the models and set the pairs and their indices."""
        self._bind_model(model)
        self._geometry_model = self._accepted_geometry = geometry_model
        self._checked_pairs: npt.NDArray[np.bool_] | None = None
        self._cross_weights = _pair_geometry.CrossWeights()
        indices = self._pair_indices(geometry_model, pairs)
        self.pair_indices = np.array(indices)
        self.pair_indices.setflags(write=False)
        self._pair_list = indices
        self._all_pairs_in_order = indices == list(range(len(geometry_model.collisionPairs)))
        self.pairs = pair_names(geometry_model, indices)

    def describe_row(self, row: int) -> str:
        """The pair of row ``row`` (with ``max_rows``, the row's slot).

        Args:
            row: Row index within the task's rows.

        Returns:
            ``"pair (<geometry>, <geometry>)"``.
        """
        if getattr(self, "max_rows", None) is not None:
            return f"row {row} (one of the nearest pairs)"
        return f"pair {self.pairs[row]}"

    def _pair_indices(
        self, geometry_model: pin.GeometryModel, pairs: Sequence[tuple[str, str]] | None
    ) -> list[int]:
        """Index in ``geometry_model.collisionPairs`` of each named pair (all if ``None``)."""
        if pairs is None:
            indices = list(range(len(geometry_model.collisionPairs)))
        else:
            label = f"{self._label}: pairs"
            indices = [_checks.collision_pair_index(geometry_model, p, label) for p in pairs]
        if not indices:
            raise TaskDefinitionError(f"{self._label}: no collision pair")
        return indices

    def _pair_supports(
        self, model: pin.Model, geometry_model: pin.GeometryModel
    ) -> tuple[Array, Array]:
        """Which velocity coordinates move each pair's first and second body.

        Returns:
            Two 0/1 matrices, shape (P, nv), one per side of the pairs.

        Raises:
            TaskDefinitionError: Both geometries of a pair are on one joint.
        """
        objects = geometry_model.geometryObjects
        joints_1, joints_2 = [], []
        for k, pair_index in enumerate(self._pair_list):
            pair = geometry_model.collisionPairs[pair_index]
            joint_1, joint_2 = objects[pair.first].parentJoint, objects[pair.second].parentJoint
            if joint_1 == joint_2:
                raise TaskDefinitionError(
                    f"{self._label}: pair {self.pairs[k]} has both geometries on joint "
                    f"{model.names[joint_1]!r}; their distance cannot change"
                )
            joints_1.append(joint_1)
            joints_2.append(joint_2)
        supports = joint_supports(model)
        return supports[joints_1], supports[joints_2]

    def _results(self, configuration: Configuration, current: bool = True) -> list:
        """The distance results of the task's pairs, once the configuration is checked.

        ``current=False``: as they are (a deferring configuration's: see _near_distances).
        """
        self._check_model(configuration)
        if configuration.geometry_model is not self._accepted_geometry:
            self._accept_geometry(configuration)
        if configuration.computed_pairs is not self._checked_pairs:
            self._check_computed_pairs(configuration)
        if current:
            results = configuration.distance_results
        else:
            results = configuration.compute_distances_of(_NO_PAIRS)
        if self._all_pairs_in_order and len(results) == self.pair_indices.size:
            return results
        return [results[k] for k in self._pair_list]

    def _accept_geometry(self, configuration: Configuration) -> None:
        """Accept another geometry model if it has the task's pairs at the task's indices."""
        geometry_model, _ = configuration.require_geometry(self._label)
        count = len(geometry_model.collisionPairs)
        if count <= int(self.pair_indices.max()):
            raise ConfigurationError(
                f"{self._label}: the configuration's geometry model has {count} collision "
                f"pairs, but this task reads pair {int(self.pair_indices.max())}: it is not the "
                "geometry model the task was built on"
            )
        theirs = pair_names(geometry_model, self._pair_list)
        for k, (mine, other) in enumerate(zip(self.pairs, theirs, strict=True)):
            if mine != other:
                raise ConfigurationError(
                    f"{self._label}: the configuration's geometry model is not the task's: "
                    f"collision pair {self._pair_list[k]} is {other} there and {mine} here"
                )
        self._accepted_geometry = geometry_model

    def _check_computed_pairs(self, configuration: Configuration) -> None:
        """Raise unless every pair of the task is among the configuration's computed ones."""
        computed = configuration.computed_pairs
        missing = [self.pairs[k] for k in np.flatnonzero(~computed[self.pair_indices]).tolist()]
        if missing:
            raise ConfigurationError(
                f"{self._label}: the configuration does not compute {len(missing)} of the "
                f"task's pairs (first {missing[0]}); pass them in "
                "Configuration(..., collision_pairs=...) or set_collision_pairs"
            )
        self._checked_pairs = computed

    def _pair_distances(self, configuration: Configuration) -> Array:
        distances = configuration.distances
        return distances if self._all_pairs_in_order else distances[self.pair_indices]

    def _distance_jacobian(
        self, configuration: Configuration, results: list, distances: Array, rows: Array
    ) -> Array:
        """Rows ``n^T (J_p2 - J_p1)`` of the pairs ``rows``, shape (len(rows), nv)."""
        count = rows.size
        every = count == len(results)  # then rows is arange(count): skip the gathers
        selected = results if every else [results[k] for k in rows.tolist()]
        points = np.array(  # p1 of every pair, then p2: shape (2 count, 3)
            [r.getNearestPoint1() for r in selected] + [r.getNearestPoint2() for r in selected]
        )
        normal = _pair_geometry.normals(points, distances if every else distances[rows], selected)
        normals = np.concatenate([normal, normal])
        # [n; p x n]^T W for all witness points in one product: p x n is the outer
        # product p n^T contracted with the Levi-Civita symbol, folded into W.
        outer = (points[:, :, None] * normals[:, None, :]).reshape(2 * count, 9)
        # data.J: (6, nv), spatial velocities at the world origin
        weights = self._cross_weights(configuration.data.J)
        point_rows = np.concatenate([normals, outer], axis=1) @ weights
        support_1 = self._support_1 if every else self._support_1.take(rows, axis=0)
        support_2 = self._support_2 if every else self._support_2.take(rows, axis=0)
        return point_rows[count:] * support_2 - point_rows[:count] * support_1

    def compute_value(self, configuration: Configuration) -> Array:
        """Signed distance of each pair.

        Args:
            configuration: A configuration updated with a geometry model.

        Returns:
            ``d``, shape (P,) [m].

        Raises:
            ConfigurationError: The configuration has no geometry model.
        """
        self._results(configuration)  # checks the geometry
        return np.array(self._pair_distances(configuration))

    def compute_jacobian(self, configuration: Configuration) -> Array:
        """Distance Jacobian of every pair at its witness points.

        Args:
            configuration: A configuration updated with a geometry model.

        Returns:
            ``dd/dq``, shape (P, nv).

        Raises:
            ConfigurationError: The configuration has no geometry model.
        """
        results = self._results(configuration)
        distances = self._pair_distances(configuration)
        return self._distance_jacobian(configuration, results, distances, np.arange(distances.size))
