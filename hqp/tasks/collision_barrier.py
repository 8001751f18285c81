r"""Control-barrier-function form of collision avoidance on coal collision pairs.

For each pair with signed distance :math:`d` and safety distance :math:`d_s`,
the barrier :math:`h = d - d_s \ge 0` is kept invariant by

.. math:: \dot d \ge -\gamma\, (d - d_s),

with :math:`\dot d = J_d \dot q` the distance rate at the witness points
(:class:`hqp.CollisionAvoidance`'s rows). The allowed approach speed shrinks
linearly with the margin at the rate :math:`\gamma` [1/s], so :math:`h` decays
at most as :math:`e^{-\gamma t}` and a pair closer than :math:`d_s` is pushed
back. The velocity damper is the same law with
:math:`\gamma = \xi / (d_i - d_s)` switched off beyond :math:`d_i`; here the
rows are active at every distance unless ``influence_distance`` is given
(pink's ``SelfCollisionBarrier`` has the same constraint, the barrier part of
its objective aside). One row per pair, inactive rows are zero with infinite
bounds, so the row count is fixed.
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
from hqp.tasks.collision_avoidance import PairDistanceTask

Array = npt.NDArray[np.float64]


class CollisionBarrier(PairDistanceTask):
    """Keep collision pairs at least ``d_s`` apart: ``J_d qdot >= -gain * (d - d_s)``.

    Attributes:
        pairs: Geometry names of each pair, in row order.
        pair_indices: Index of each pair in ``geometry_model.collisionPairs``,
            shape (P,).
        safety_distance: ``d_s`` of each pair, shape (P,) [m].
        gain: ``gamma``, the barrier's rate [1/s].
        influence_distance: Distance beyond which a pair's row is inactive,
            shape (P,) [m] (``inf``: always active).
    """

    safety_distance: Array
    gain: float
    influence_distance: Array

    def __init__(
        self,
        model: pin.Model,
        geometry_model: pin.GeometryModel,
        pairs: Sequence[tuple[str, str]] | None = None,
        safety_distance: npt.ArrayLike = 0.02,
        gain: float = 2.0,
        influence_distance: npt.ArrayLike | None = None,
        name: str = "collision_barrier",
    ) -> None:
        """Create the barrier.

        Args:
            model: The pinocchio model the geometries hang on.
            geometry_model: Geometries and collision pairs (the same object the
                :class:`hqp.Configuration` computes distances for).
            pairs: Pairs of geometry names, each a collision pair of
                ``geometry_model``; all its collision pairs if ``None``.
            safety_distance: ``d_s`` [m], a scalar or shape (P,).
            gain: ``gamma`` [1/s], > 0: the approach speed allowed at margin
                ``d - d_s`` is ``gamma (d - d_s)``.
            influence_distance: Rows of pairs at or beyond this distance [m]
                are inactive (their constraint cannot bind there when the
                step is short); a scalar or shape (P,), > ``safety_distance``;
                every row active if ``None``.
            name: Name of the rows.

        Raises:
            TaskDefinitionError: An unknown or non-collision pair, a pair on
                one joint, no pair, distances of the wrong shape or not
                finite, an influence distance not above the safety distance,
                or a non-positive gain.
        """
        super().__init__(name)
        self.gain = _checks.positive(gain, f"{self._label}: gain")
        self._resolve_pairs(model, geometry_model, pairs)
        count = len(self._pair_list)
        self.safety_distance = _checks.scalar_or_vector(
            safety_distance, count, f"{self._label}: safety_distance", "pair", finite=True
        )
        self.influence_distance = self._checked_influence(influence_distance, count)
        self._upper = np.full(count, np.inf)
        self._support_1, self._support_2 = self._pair_supports(model, geometry_model)
        for array in (self.safety_distance, self.influence_distance, self._upper):
            array.setflags(write=False)

    def _checked_influence(self, influence_distance: npt.ArrayLike | None, count: int) -> Array:
        """The influence distances, each above the safety distance (``inf`` for ``None``)."""
        if influence_distance is None:
            return np.full(count, np.inf)
        influence = _checks.scalar_or_vector(
            influence_distance, count, f"{self._label}: influence_distance", "pair", finite=True
        )
        bad = np.flatnonzero(self.safety_distance >= influence)
        if bad.size:
            k = int(bad[0])
            raise TaskDefinitionError(
                f"{self._label}: influence_distance must be > safety_distance, got "
                f"{influence[k]} <= {self.safety_distance[k]} for pair {self.pairs[k]}"
            )
        return influence

    def compute_rows(self, configuration: Configuration) -> Inequality:
        """Rows ``-gain (d - d_s) <= J_d qdot`` for the active pairs.

        Args:
            configuration: A configuration updated with a geometry model that
                computes the task's pairs.

        Returns:
            The inequality rows, shape (P, nv).

        Raises:
            ConfigurationError: No geometry model, another geometry model, a
                pair the configuration does not compute, or another model.
        """
        results = self._results(configuration)
        distances = self._pair_distances(configuration)
        count = distances.size
        barrier = -self.gain * (distances - self.safety_distance)
        active = np.flatnonzero(distances < self.influence_distance)
        if active.size == count:
            matrix = self._distance_jacobian(configuration, results, distances, active)
            lower = barrier
        else:
            matrix = np.zeros((count, configuration.nv))
            lower = np.full(count, -np.inf)
            if active.size:
                matrix[active] = self._distance_jacobian(configuration, results, distances, active)
                lower[active] = barrier[active]
        return Inequality(matrix, lower, self._upper, self.name)
