"""The squeeze and load solves of :mod:`coop.model.contact_forces` in one compiled call (numba).

:func:`squeeze_and_load` is :func:`coop.internal_contact_forces` plus
:func:`coop.load_contact_forces` (plus the minimum-norm share of a load estimate) without the
numpy calls around their two or three LAPACK calls. numba's ``np.linalg.lstsq`` is LAPACK
``dgelsd`` called as numpy calls it (a workspace query, then the solve of a Fortran-ordered
copy); given numpy's ``rcond`` for ``rcond=None`` (``eps * max(m, n)``), it returns numpy's
solution bit for bit, and the sums repeat numpy's in the same order
(tests/test_contact_forces.py checks both on random, also rank-deficient, problems). The
numpy functions stay the definition; this module only makes them cheap.

The kernels compile on first use and are cached on disk (``cache=True``).
"""

from __future__ import annotations

import math

import numba
import numpy as np

_EPS = float(np.finfo(np.float64).eps)


@numba.njit(cache=True)
def min_norm_solution(matrix: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """``np.linalg.lstsq(matrix, rhs, rcond=None)[0]``, bit for bit.

    Args:
        matrix: Shape (m, n).
        rhs: Shape (m,).

    Returns:
        The least-squares solution of least norm, shape (n,).
    """
    m, n = matrix.shape
    return np.linalg.lstsq(matrix, rhs, rcond=_EPS * max(m, n))[0]


@numba.njit(cache=True)
def _norm(vector: np.ndarray) -> float:
    total = 0.0
    for value in vector:
        total += value * value
    return math.sqrt(total)


@numba.njit(cache=True)
def _mismatch(matrix: np.ndarray, solution: np.ndarray, rhs: np.ndarray) -> float:
    """``|matrix @ solution - rhs|`` (compared with a tolerance only, not recorded)."""
    m, n = matrix.shape
    total = 0.0
    for i in range(m):
        row = 0.0
        for j in range(n):
            row += matrix[i, j] * solution[j]
        row -= rhs[i]
        total += row * row
    return math.sqrt(total)


@numba.njit(cache=True)
def _excess(mismatch: float, rhs: np.ndarray, tolerance: float) -> float:
    """``mismatch`` if it is above ``tolerance (1 + |rhs|)``, else 0."""
    return mismatch if mismatch > tolerance * (1.0 + _norm(rhs)) else 0.0


@numba.njit(cache=True)
def squeeze_and_load(
    jacobian: np.ndarray,
    object_v: np.ndarray,
    normal: np.ndarray,
    forces: np.ndarray,
    gravity: np.ndarray,
    offset: np.ndarray,
    tolerance: float,
):
    r"""The squeeze, plus the load share and the share of ``offset`` when there is an object.

    With :math:`G = J_\Phi[:, object_v]^T` (empty ``object_v``: no object, the squeeze's
    normal forces alone):

    * ``internal``: min-norm :math:`\lambda` of :math:`[G; N] \lambda = [0; f]`;
    * ``load``: min-norm :math:`\lambda` of :math:`G \lambda = g[object_v]`;
    * ``share``: min-norm :math:`\lambda` of :math:`G \lambda = offset` (empty: none).

    Args:
        jacobian: ``J_Phi``, shape (r, nv).
        object_v: The object's velocity indices, shape (6,) or (0,).
        normal: ``N``, shape (n_contacts, r).
        forces: The squeeze's normal forces ``f``, shape (n_contacts,) [N].
        gravity: The generalised gravity ``h(q, 0)``, shape (nv,).
        offset: A wrench to share as well, shape (6,), or shape (0,).
        tolerance: A system is solved when its residual norm is at most ``tolerance`` times
            ``1 + |its right-hand side|`` (the references' test).

    Returns:
        ``(lam, internal_mismatch, load_mismatch, wrench)``: ``internal + load + share``
        summed in that order (``internal`` without an object), shape (r,); the residual norms
        of the squeeze's and the load's systems when that system is not solved, else 0 (the
        load's also 0 without an object); the object's gravity wrench ``g[object_v]``, shape
        (6,) or (0,).
    """
    r = jacobian.shape[0]
    grasp_rows = object_v.size
    count = normal.shape[0]
    matrix = np.empty((grasp_rows + count, r))
    for j in range(grasp_rows):
        column = object_v[j]
        for i in range(r):
            matrix[j, i] = jacobian[i, column]
    matrix[grasp_rows:] = normal
    rhs = np.zeros(grasp_rows + count)
    rhs[grasp_rows:] = forces
    lam = min_norm_solution(matrix, rhs)
    internal_mismatch = _excess(_mismatch(matrix, lam, rhs), forces, tolerance)
    wrench = np.empty(grasp_rows)
    for j in range(grasp_rows):
        wrench[j] = gravity[object_v[j]]
    if grasp_rows == 0:
        return lam, internal_mismatch, 0.0, wrench
    grasp = np.ascontiguousarray(matrix[:grasp_rows])
    load = min_norm_solution(grasp, wrench)
    load_mismatch = _excess(_mismatch(grasp, load, wrench), wrench, tolerance)
    lam = lam + load
    if offset.size:
        lam = lam + min_norm_solution(grasp, offset)
    return lam, internal_mismatch, load_mismatch, wrench
