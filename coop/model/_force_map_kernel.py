"""The per-contact arithmetic of :func:`coop.contact_force_maps` in one compiled call (numba).

:func:`tangent_bases_and_rows` computes each contact's tangent basis (the formula of
:func:`coop.model.grasp_cones._tangent_basis`, the same operations in the same order: the
same numbers, no fused multiply-add without ``fastmath``) and writes the rows of the
frictionless and point contacts, which are copies of the normal and of the basis. The loop in
:func:`coop.model.grasp_cones.contact_force_maps_reference` stays the definition
(tests/test_grasp_forces.py checks both, bit for bit).

The kernel compiles on first use and is cached on disk (``cache=True``).
"""

from __future__ import annotations

import numba
import numpy as np

FRICTIONLESS, POINT, RIGID = 0, 1, 2
"""The kind codes of :func:`tangent_bases_and_rows`."""


@numba.njit(cache=True)
def tangent_bases_and_rows(
    normals: np.ndarray,
    kinds: np.ndarray,
    starts: np.ndarray,
    stops: np.ndarray,
    normal: np.ndarray,
    tangent: np.ndarray,
    bases: np.ndarray,
) -> None:
    """Every contact's tangent basis; the frictionless and point contacts' rows.

    Args:
        normals: Each contact's unit surface normal, world frame, shape (count, 3).
        kinds: Each contact's kind code (``FRICTIONLESS``, ``POINT``, ``RIGID``), (count,).
        starts: First row of each contact in the stacked rows, shape (count,).
        stops: One past its last row, shape (count,).
        normal: ``N``, shape (count, r), zero on entry: the rows of the frictionless (ones)
            and point (the normal) contacts are written.
        tangent: ``T``, shape (count, 2, r), zero on entry: the point contacts' rows (the
            basis) are written.
        bases: Out, each contact's basis, shape (count, 2, 3) (the rigid ones' force maps
            are the caller's).
    """
    for k in range(normals.shape[0]):
        x, y, z = normals[k, 0], normals[k, 1], normals[k, 2]
        sign = 1.0 if z >= 0.0 else -1.0
        a = -1.0 / (sign + z)
        b = x * y * a
        bases[k, 0, 0] = 1.0 + sign * x * x * a
        bases[k, 0, 1] = sign * b
        bases[k, 0, 2] = -sign * x
        bases[k, 1, 0] = b
        bases[k, 1, 1] = sign + y * y * a
        bases[k, 1, 2] = -y
        start, stop = starts[k], stops[k]
        if kinds[k] == FRICTIONLESS:
            for j in range(start, stop):
                normal[k, j] = 1.0
        elif kinds[k] == POINT:
            for j in range(3):
                normal[k, start + j] = normals[k, j]
                tangent[k, 0, start + j] = bases[k, 0, j]
                tangent[k, 1, start + j] = bases[k, 1, j]
