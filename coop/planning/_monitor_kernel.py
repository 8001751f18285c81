"""The state measures of :class:`coop.PlantMonitor` in one compiled call (numba).

:func:`limits_and_closure` is the monitor's joint-limit excess and per-contact closure
norms, bit for bit the numpy formulas it replaced (kept as
:func:`coop.planning.recording.limits_and_closure_reference`, which the tests compare it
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
