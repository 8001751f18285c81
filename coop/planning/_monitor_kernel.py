"""The state measures of :class:`coop.PlantMonitor` in one compiled call (numba).

:func:`limits_and_closure` is the monitor's joint-limit excess and per-contact closure
norms, bit for bit the numpy formulas it replaced (kept as
:func:`coop.planning.monitor.limits_and_closure_reference`, which the tests compare it
with): a maximum does not depend on the order, and ``np.bincount`` adds its weights one by
one in index order, as the loop does.

The kernel compiles on first use and is cached on disk (``cache=True``).
"""

from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True)
def _largest(values: np.ndarray) -> float:
    """``np.max(values)`` of a non-empty vector (NaN if it holds one)."""
    best = values[0]
    for value in values[1:]:
        if math.isnan(value):
            return value
        if value > best:
            best = value
    return best


@numba.njit(cache=True)
def limits_and_closure(
    joints: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    phi: np.ndarray,
    contact_of_row: np.ndarray,
    linear_rows: np.ndarray,
    count: int,
):
    """The largest joint-limit excess and the closure norms of ``phi`` per contact.

    Args:
        joints: The limited joints' positions, shape (n,) (n >= 1).
        lower: Their lower limits, shape (n,).
        upper: Their upper limits, shape (n,).
        phi: ``Phi``, shape (r,) [m, rad].
        contact_of_row: The contact of each row, shape (r,).
        linear_rows: Which rows are positions [m] (the others angles [rad]), shape (r,).
        count: The number of contacts.

    Returns:
        ``(excess, closure_error, closure_angle)``: ``max(0, max(q - upper),
        max(lower - q))`` [rad] as Python's ``max`` of the two maxima, and per contact the
        norms of the linear [m] and angular [rad] rows, shape (count,) each.
    """
    above = _largest(joints - upper)
    below = _largest(lower - joints)
    excess = 0.0
    if above > excess:  # Python's max(0.0, above, below): the first of equal ones
        excess = above
    if below > excess:
        excess = below
    linear = np.zeros(count)
    angular = np.zeros(count)
    for i in range(phi.size):
        square = phi[i] * phi[i]
        if linear_rows[i]:
            linear[contact_of_row[i]] += square
            angular[contact_of_row[i]] += 0.0 * square
        else:
            linear[contact_of_row[i]] += 0.0 * square
            angular[contact_of_row[i]] += square
    return excess, np.sqrt(linear), np.sqrt(angular)


@numba.njit(cache=True)
def state_row(
    q: np.ndarray,
    limited_q: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    phi: np.ndarray,
    contact_of_row: np.ndarray,
    linear_rows: np.ndarray,
    count: int,
    distances: tuple[float, float],
    object_error: tuple[float, float],
    row: int,
    min_distance: np.ndarray,
    min_obstacle_distance: np.ndarray,
    joint_limit_excess: np.ndarray,
    object_errors: np.ndarray,
    closure_error: np.ndarray,
    closure_angle: np.ndarray,
) -> None:
    """A recorder's state columns of row ``row``: :func:`limits_and_closure` and the rest.

    Args:
        q: The configuration, shape (nq,).
        limited_q: The limited joints' indices in ``q``, shape (n,) (n >= 1).
        lower: As for :func:`limits_and_closure`, and the next four.
        upper: As for it.
        phi: As for it.
        contact_of_row: As for it.
        linear_rows: As for it.
        count: The number of contacts.
        distances: The smallest distance of any pair and of the obstacles' pairs [m].
        object_error: The object's position [m] and orientation [rad] error.
        row: The row to write.
        min_distance: Out, (rows,): ``distances[0]`` at ``row``.
        min_obstacle_distance: Out, (rows,): ``distances[1]``.
        joint_limit_excess: Out, (rows,): the excess [rad].
        object_errors: Out, (rows, 2): ``object_error``.
        closure_error: Out, (rows, count): the linear closure norms [m].
        closure_angle: Out, (rows, count): the angular ones [rad].
    """
    excess, linear, angular = limits_and_closure(
        q[limited_q], lower, upper, phi, contact_of_row, linear_rows, count
    )
    min_distance[row] = distances[0]
    min_obstacle_distance[row] = distances[1]
    joint_limit_excess[row] = excess
    object_errors[row, 0] = object_error[0]
    object_errors[row, 1] = object_error[1]
    for k in range(count):
        closure_error[row, k] = linear[k]
        closure_angle[row, k] = angular[k]
