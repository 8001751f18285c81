"""The squeeze and load solves of :mod:`coop.model.contact_forces` in one compiled call (numba).

:func:`squeeze_and_load` is :func:`coop.internal_contact_forces` plus
:func:`coop.load_contact_forces` (plus the minimum-norm share of a load estimate) without the
numpy calls around their two or three LAPACK calls, up to round-off: it solves by LAPACK
``dgelsy`` (:func:`orthogonal_least_squares`, a complete orthogonal factorisation: the same
minimum-norm least-squares solution, also for rank-deficient systems, in about half the
instructions of ``lstsq``'s SVD on these small systems), where the functions call
``np.linalg.lstsq`` (``dgelsd``). The two differ in the last bits (tests/test_contact_forces.py
bounds the difference on random, also rank-deficient, problems, and on the functions' sums).

:func:`min_norm_solution` is numpy's solve bit for bit: numba's ``np.linalg.lstsq`` is
``dgelsd`` called as numpy calls it (a workspace query, then the solve of a Fortran-ordered
copy), given numpy's ``rcond`` for ``rcond=None`` (``eps * max(m, n)``). The numpy functions
stay the definition; this module only makes them cheap.

The kernels compile on first use and are cached on disk (``cache=True``).
"""

from __future__ import annotations

import math

import llvmlite.binding as llvm
import numba
import numpy as np
from numba import types
from numba.extending import get_cython_function_address

_EPS = float(np.finfo(np.float64).eps)

# LAPACK dgelsy of scipy's cython_lapack (the library numba's lstsq calls), bound by name so
# that the kernels that call it stay cacheable: a ctypes pointer would be a dynamic global.
llvm.add_symbol(
    "coop_contact_dgelsy",
    get_cython_function_address("scipy.linalg.cython_lapack", "dgelsy"),
)
_dgelsy = types.ExternalFunction("coop_contact_dgelsy", types.void(*([types.voidptr] * 13)))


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
def orthogonal_least_squares(matrix: np.ndarray, rhs: np.ndarray):
    """The least-squares solution of least norm by LAPACK ``dgelsy``, and the rank.

    ``dgelsy`` is a complete orthogonal factorisation (QR with column pivoting, then the
    trailing columns' RZ), about half the instructions of ``lstsq``'s SVD (``dgelsd``) on
    these small systems; it gives the same solution, also for rank-deficient systems, up to
    round-off (tests/test_contact_forces.py bounds the difference from
    ``np.linalg.lstsq`` on random, also rank-deficient, problems; :func:`min_norm_solution`
    is numpy's numbers bit for bit). The rank decision uses numpy's ``rcond`` for
    ``rcond=None``, ``eps * max(m, n)``, as a bound on ``R11``'s estimated condition.

    Args:
        matrix: Shape (m, n).
        rhs: Shape (m,).

    Returns:
        ``(solution, rank)``: shape (n,), and the effective rank.
    """
    m, n = matrix.shape
    size = max(m, n, 1)
    factor = np.empty((n, m))  # Fortran order: column j of the matrix is row j here
    for i in range(m):
        for j in range(n):
            factor[j, i] = matrix[i, j]
    solution = np.zeros(size)
    solution[:m] = rhs
    # m, n, nrhs, lda, ldb, rank, lwork, info
    ints = np.array([m, n, 1, max(m, 1), size, 0, 0, 0], dtype=np.int32)
    pivots = np.zeros(max(n, 1), dtype=np.int32)
    rcond = np.array([_EPS * max(m, n)])
    smaller = min(m, n)
    # more than dgelsy's optimal size (blocks of 64), so no workspace query
    work = np.empty(max(smaller + 3 * n + 1, 2 * smaller + 1) + 64 * (n + 2) + 2 * smaller)
    ints[6] = work.size
    if smaller:
        _dgelsy(
            ints[0:].ctypes,
            ints[1:].ctypes,
            ints[2:].ctypes,
            factor.ctypes,
            ints[3:].ctypes,
            solution.ctypes,
            ints[4:].ctypes,
            pivots.ctypes,
            rcond.ctypes,
            ints[5:].ctypes,
            work.ctypes,
            ints[6:].ctypes,
            ints[7:].ctypes,
        )
    if ints[7] != 0:
        raise ValueError("orthogonal_least_squares: LAPACK dgelsy refused its arguments")
    return solution[:n].copy(), int(ints[5])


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
def rotate(rotation: np.ndarray, vector: np.ndarray, k: int, out: np.ndarray) -> None:
    """``out[k] = rotation[k] @ vector[k]`` for 3 x 3 rotations, numpy's numbers bit for bit.

    numpy multiplies a Fortran-ordered (pinocchio's) 3 x 3 matrix by a vector column by
    column (BLAS ``gemv``, no fused multiply-add): row ``i`` is
    ``(r_i0 v_0 + r_i1 v_1) + r_i2 v_2`` (tests/test_contact_forces.py checks it on random
    rotations).
    """
    for i in range(3):
        out[k, i] = (
            rotation[k, i, 0] * vector[k, 0] + rotation[k, i, 1] * vector[k, 1]
        ) + rotation[k, i, 2] * vector[k, 2]


@numba.njit(cache=True)
def write_point_rows(
    normal: np.ndarray,
    rotations: np.ndarray,
    directions: np.ndarray,
    contacts: np.ndarray,
    starts: np.ndarray,
) -> None:
    """The point contacts' rows of ``N``: ``R_b n`` at each contact's rows, in place.

    Args:
        normal: ``N``, shape (n_contacts, r): row ``contacts[j]`` gets ``R_b n`` of point
            contact ``j`` in its columns ``starts[j]:starts[j] + 3``.
        rotations: Each point contact's frame ``b`` rotation ``R_b``, shape (p, 3, 3).
        directions: Each point contact's normal ``n`` in frame ``b``, shape (p, 3).
        contacts: Their contact indices, shape (p,).
        starts: Their first rows, shape (p,).
    """
    world = np.empty((contacts.size, 3))
    for j in range(contacts.size):
        rotate(rotations, directions, j, world)
        for i in range(3):
            normal[contacts[j], starts[j] + i] = world[j, i]


@numba.njit(cache=True)
def squeeze_and_load(
    jacobian: np.ndarray,
    object_v: np.ndarray,
    normal: np.ndarray,
    rotations: np.ndarray,
    directions: np.ndarray,
    points: np.ndarray,
    starts: np.ndarray,
    forces: np.ndarray,
    gravity: np.ndarray,
    offset: np.ndarray,
    tolerance: float,
):
    r"""The squeeze, plus the load share and the share of ``offset`` when there is an object.

    It first writes the point contacts' rows of ``N`` (:func:`write_point_rows` of
    ``rotations, directions, points, starts``; none if ``points`` is empty). With
    :math:`G = J_\Phi[:, object_v]^T` (empty ``object_v``: no object, the squeeze's normal
    forces alone):

    * ``internal``: min-norm :math:`\lambda` of :math:`[G; N] \lambda = [0; f]`;
    * ``load``: min-norm :math:`\lambda` of :math:`G \lambda = g[object_v]`;
    * ``share``: min-norm :math:`\lambda` of :math:`G \lambda = offset` (empty: none).

    Args:
        jacobian: ``J_Phi``, shape (r, nv).
        object_v: The object's velocity indices, shape (6,) or (0,).
        normal: ``N``, shape (n_contacts, r), complete but for the point contacts' rows,
            which are written here (in place).
        rotations: The point contacts' ``R_b``, shape (p, 3, 3) (:func:`write_point_rows`).
        directions: Their normals ``n`` in frame ``b``, shape (p, 3).
        points: Their contact indices, shape (p,).
        starts: Their first rows, shape (p,).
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
    write_point_rows(normal, rotations, directions, points, starts)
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
    lam = orthogonal_least_squares(matrix, rhs)[0]
    internal_mismatch = _excess(_mismatch(matrix, lam, rhs), forces, tolerance)
    wrench = np.empty(grasp_rows)
    for j in range(grasp_rows):
        wrench[j] = gravity[object_v[j]]
    if grasp_rows == 0:
        return lam, internal_mismatch, 0.0, wrench
    grasp = np.ascontiguousarray(matrix[:grasp_rows])
    load = orthogonal_least_squares(grasp, wrench)[0]
    load_mismatch = _excess(_mismatch(grasp, load, wrench), wrench, tolerance)
    lam = lam + load
    if offset.size:
        lam = lam + orthogonal_least_squares(grasp, offset)[0]
    return lam, internal_mismatch, load_mismatch, wrench


@numba.njit(cache=True)
def _row_dot(a: np.ndarray, b: np.ndarray, k: int) -> float:
    """``np.einsum("ci,ci->c", a, b)[k]`` for rows of 3, bit for bit.

    numpy's two-operand sum of products runs in SIMD lanes of two doubles (its
    x86-64-v2 baseline, no FMA): lanes ``(p0 + p2, p1)``, then their sum.
    """
    return (a[k, 0] * b[k, 0] + a[k, 2] * b[k, 2]) + a[k, 1] * b[k, 1]


@numba.njit(cache=True)
def _norm_along(vectors: np.ndarray, normals: np.ndarray, k: int) -> float:
    """Row ``k`` of :func:`coop.model.contact_readings._norm_along_surface`, bit for bit."""
    along = _row_dot(vectors, normals, k)
    return math.sqrt(max(_row_dot(vectors, vectors, k) - along * along, 0.0))


@numba.njit(cache=True)
def contact_geometry(
    tangent_forces: np.ndarray,
    tip_points: np.ndarray,
    surface_points: np.ndarray,
    normals: np.ndarray,
    tip_velocity: np.ndarray,
    surface_velocity: np.ndarray,
):
    """The force magnitudes and the geometry of :func:`coop.contact_readings`, bit for bit.

    Args:
        tangent_forces: ``T @ lam``, shape (count, 2) [N].
        tip_points: ``p_a``, world, shape (count, 3) [m].
        surface_points: ``p_b``, world, shape (count, 3) [m].
        normals: The surfaces' outward unit normals ``n_w``, shape (count, 3).
        tip_velocity: The tip points' linear velocities, shape (count, 3) [m/s].
        surface_velocity: Frame ``b``'s ``[v_b, w_b]``, world-aligned, shape (count, 6).

    Returns:
        ``(tangential_force, gap, drift, slip_speed)``, shape (count,) each.
    """
    count = tip_points.shape[0]
    tangential = np.empty(count)
    gap = np.empty(count)
    drift = np.empty(count)
    slip = np.empty(count)
    offset = np.empty((count, 3))
    relative = np.empty((count, 3))
    for k in range(count):
        t0, t1 = tangent_forces[k, 0], tangent_forces[k, 1]
        tangential[k] = math.sqrt(t0 * t0 + t1 * t1)
        for i in range(3):
            offset[k, i] = tip_points[k, i] - surface_points[k, i]
        gap[k] = _row_dot(normals, offset, k)
        drift[k] = _norm_along(offset, normals, k)
        # the object's material point under the tip: v_b + w_b x offset (numpy's cross)
        w0, w1, w2 = surface_velocity[k, 3], surface_velocity[k, 4], surface_velocity[k, 5]
        o0, o1, o2 = offset[k, 0], offset[k, 1], offset[k, 2]
        relative[k, 0] = tip_velocity[k, 0] - (surface_velocity[k, 0] + (w1 * o2 - w2 * o1))
        relative[k, 1] = tip_velocity[k, 1] - (surface_velocity[k, 1] + (w2 * o0 - w0 * o2))
        relative[k, 2] = tip_velocity[k, 2] - (surface_velocity[k, 2] + (w0 * o1 - w1 * o0))
        slip[k] = _norm_along(relative, normals, k)
    return tangential, gap, drift, slip
