"""The collision task's rows in a few compiled calls (numba).

:class:`hqp.CollisionAvoidance` builds its rows from the broad phase's near pairs: which
pairs are near (:meth:`~hqp.tasks._pair_geometry.SphereBroadPhase.near_pairs`), their coal
distances (:meth:`~hqp.tasks._pair_geometry.NearDistances.read`), the pairs within the
influence distance, their normals, witness-point products and cross weights
(``PairDistanceTask._distance_jacobian``) and the dampers. These kernels do the same
arithmetic in the same order, elementwise, reading coal's results through
:func:`~hqp.tasks._pair_geometry.results_view`; the one matrix product,
``[n; p (x) n]^T W``, stays numpy's (BLAS sums in its own order). The Python methods stay
the reference (tests/test_pair_kernels.py compares them bit for bit).

The kernels compile on first use and are cached on disk (``cache=True``).
"""

from __future__ import annotations

import numba
import numpy as np

from hqp.tasks._pair_geometry import (
    _CONTACT_DISTANCE,
    _CROSS_ROWS,
    _CROSS_SIGNS,
    RESULT_DISTANCE,
    RESULT_NORMAL,
    RESULT_POINT_1,
    RESULT_POINT_2,
)

# The rows of ``floats`` (see select_near): squared reach, d_i, d_s, 1 / (d_i - d_s).
REACH, INFLUENCE, SAFETY, INVERSE_BAND = 0, 1, 2, 3
# The rows of ``pairs``: the geometries of each pair, its index among the collision pairs.
FIRST, SECOND, INDEX = 0, 1, 2

_ROWS = _CROSS_ROWS.astype(np.intp)
_SIGNS = _CROSS_SIGNS[:, 0].copy()


@numba.njit(cache=True)
def select_near(centres, pairs, floats, near):
    """:meth:`SphereBroadPhase.near_pairs` into ``near``; returns how many.

    Args:
        centres: The spheres' centres, shape (geometries, 3) [m].
        pairs: Rows FIRST, SECOND (and INDEX) of each pair, shape (3, P).
        floats: Row REACH is :meth:`SphereBroadPhase.reach`, shape (4, P).
        near: Where the near pairs' indices go, in pair order, shape (P,).
    """
    count = 0
    for k in range(pairs.shape[1]):
        a, b = pairs[FIRST, k], pairs[SECOND, k]
        d0 = centres[a, 0] - centres[b, 0]
        d1 = centres[a, 1] - centres[b, 1]
        d2 = centres[a, 2] - centres[b, 2]
        squared = d0 * d0 + d1 * d1
        squared += d2 * d2
        if squared < floats[REACH, k]:
            near[count] = k
            count += 1
    return count


@numba.njit(cache=True)
def near_distances(results, pairs, floats, near, count, distances, active):
    """:meth:`NearDistances.read` of ``near[:count]`` into ``distances``, and the active pairs.

    Args:
        results: :func:`results_view` of every collision pair's coal result.
        pairs: Row INDEX: each task pair's collision pair, shape (3, P).
        floats: Row INFLUENCE: ``d_i``, shape (4, P).
        near: The near pairs, in pair order, shape (>= count,).
        count: How many.
        distances: Out: coal's distance of the near pairs, ``inf`` for the others, (P,) [m].
        active: Out: the pairs within ``d_i``, in pair order (as many as fit).

    Returns:
        ``(how many pairs are within d_i, the smallest near distance)``: ``inf`` for no
        near pair, NaN if one is NaN (as numpy's ``min``).
    """
    distances[:] = np.inf
    smallest = np.inf
    within = 0
    for i in range(count):
        k = near[i]
        distance = results[pairs[INDEX, k], RESULT_DISTANCE]
        distances[k] = distance
        if distance < smallest or distance != distance:
            if smallest == smallest:  # a NaN stays
                smallest = distance
        if distance < floats[INFLUENCE, k]:
            if within < active.size:
                active[within] = k
            within += 1
    return within, smallest


@numba.njit(cache=True)
def pair_rows(results, pairs, active, count, distances, world, left, weights):
    """``[n; p (x) n]`` of the active pairs' witness points into ``left`` and ``W``'s weights.

    ``PairDistanceTask._distance_jacobian`` before its product: ``left[:2 count]`` are
    every active pair's ``p1`` rows, then every ``p2`` row (``_pair_geometry.normals``:
    ``(p2 - p1) / d``, coal's normals when one is within ``_CONTACT_DISTANCE``), and
    ``weights`` is :func:`cross_weights` of ``world``.

    Args:
        results: :func:`results_view`.
        pairs: Row INDEX: each task pair's collision pair, shape (3, P).
        active: The active pairs, shape (>= count,).
        count: How many.
        distances: The pairs' distances, shape (P,) [m].
        world: ``data.J``, shape (6, nv).
        left: Out, shape (>= 2 count, 12).
        weights: Out, shape (12, nv).
    """
    coal_normals = False
    for i in range(count):
        if not abs(distances[active[i]]) >= _CONTACT_DISTANCE:
            coal_normals = True
    normal = np.empty(3)
    for i in range(count):
        k = active[i]
        row = pairs[INDEX, k]
        for m in range(3):
            if coal_normals:
                normal[m] = results[row, RESULT_NORMAL + m]
            else:
                normal[m] = (
                    results[row, RESULT_POINT_2 + m] - results[row, RESULT_POINT_1 + m]
                ) / distances[k]
        for m in range(3):
            left[i, m] = normal[m]
            left[count + i, m] = normal[m]
        for j in range(3):
            for m in range(3):
                left[i, 3 + 3 * j + m] = results[row, RESULT_POINT_1 + j] * normal[m]
                left[count + i, 3 + 3 * j + m] = results[row, RESULT_POINT_2 + j] * normal[m]
    for c in range(world.shape[1]):
        for r in range(3):
            weights[r, c] = world[r, c]
        for r in range(9):
            weights[3 + r, c] = world[_ROWS[r], c] * _SIGNS[r] + 0.0


@numba.njit(cache=True)
def near_rows(results, pairs, floats, near, count, distances, active, world, left, weights):
    """:func:`near_distances`, then :func:`pair_rows` unless more pairs are active than fit.

    Returns:
        :func:`near_distances`'s; ``pair_rows`` ran when the first is at most
        ``active.size``.
    """
    within, smallest = near_distances(results, pairs, floats, near, count, distances, active)
    if within <= active.size:
        pair_rows(results, pairs, active, within, distances, world, left, weights)
    return within, smallest


@numba.njit(cache=True)
def write_rows(
    point_rows, active, count, compact, supports, distances, floats, gain, matrix, lower, upper
):
    """``CollisionAvoidance._fill_rows`` after the product, into the task's rows.

    Zeros, ``-inf`` and ``inf`` first (the inactive rows), then each active pair's row
    ``point_rows[count + i] * support_2 - point_rows[i] * support_1`` and damper
    ``-xi (d - d_s) / (d_i - d_s)``, in row ``i`` (``compact``: with ``max_rows``) or in
    its pair's row.

    Args:
        point_rows: ``left[:2 count] @ weights``, shape (2 count, nv).
        active: The active pairs, shape (>= count,).
        count: How many.
        compact: Whether the active pairs fill the first rows.
        supports: Each pair's support of its first then second body, shape (2, P, nv).
        distances: The pairs' distances, shape (P,) [m].
        floats: Rows SAFETY and INVERSE_BAND, shape (4, P).
        gain: ``xi`` [m/s].
        matrix: Out: the rows' matrix, shape (rows, nv).
        lower: Out: their lower bounds, shape (rows,).
        upper: Out: their upper bounds (``inf``), shape (rows,).
    """
    matrix[:, :] = 0.0
    lower[:] = -np.inf
    upper[:] = np.inf
    for i in range(count):
        k = active[i]
        row = i if compact else k
        for c in range(matrix.shape[1]):
            matrix[row, c] = (
                point_rows[count + i, c] * supports[1, k, c] - point_rows[i, c] * supports[0, k, c]
            )
        lower[row] = -gain * (distances[k] - floats[SAFETY, k]) * floats[INVERSE_BAND, k]


@numba.njit(cache=True)
def smallest_among(near, count, distances, among):
    """What :meth:`NearDistances.smallest` reads of a mask ``among``.

    Returns:
        ``(whether among holds a pair, how many near pairs it holds, their smallest
        distance)``: the distance ``inf`` for none, NaN if one is NaN.
    """
    any_pair = False
    for k in range(among.size):
        if among[k]:
            any_pair = True
            break
    found = 0
    smallest = np.inf
    for i in range(count):
        k = near[i]
        if among[k]:
            found += 1
            distance = distances[k]
            if distance < smallest or distance != distance:
                if smallest == smallest:
                    smallest = distance
    return any_pair, found, smallest
