"""Compiled steps of the cascade that inline :mod:`hqp.solvers._kernels` (numba).

A level's QR step (:func:`qr_step`, the twin of
:func:`hqp.solvers.cascade_state.full_rank_step`), an inequality level whose
point already holds (:func:`inequality_level`), the tie-break's min-norm try
(:func:`min_norm_point`), and the pieces of :func:`hqp.solvers._warm_kernel.warm_solve`
that repeat a numpy computation (the normalised level rows, the proximal
weight's trace, norms, products in the basis). Each repeats the Python path's
arithmetic bit for bit, as :mod:`hqp.solvers._kernels` does.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from hqp._compiled import drop_stale_cache
from hqp.solvers import _kernels
from hqp.solvers._kernels import (
    _NO_TRANSPOSE,
    _TRANSPOSE,
    _UPPER,
    _dgeqrf,
    _dnrm2,
    _dorgqr,
    _dtrtri,
    _dtrtrs,
    _integers,
    _matvec,
    _matvec_transposed,
    _product,
    frozen_intervals,
    include_point,
    level_scale,
    rows_admit,
)
from hqp.solvers.cascade_options import SCALE_WINDOW

drop_stale_cache(__file__, _kernels.__file__)

QR_WORKSPACE = 64
"""LAPACK workspace of the QR step, per column (both paths pass the same: the same blocking)."""

QR_CONDITION_LIMIT = 1e6
"""Largest bound ``||R||_F ||R^{-1}||_F`` on the condition number the QR step takes.

The QR and SVD steps are both backward stable, so they differ by about the
condition number times the unit round-off: below 1e6 that stays under 1e-10
relative, beneath every tolerance of the cascade. Worse conditioned rows keep
the SVD (so that the hard stacks' answers do not move).
"""



@numba.njit(cache=True)
def _norm(v: np.ndarray) -> float:
    """BLAS ``dnrm2`` of ``v``'s entries in memory order (``v`` contiguous)."""
    if v.size == 0:
        return 0.0
    ints = _integers(v.size, 1, 0, 0, 0)
    return _dnrm2(ints[0:].ctypes, v.ctypes, ints[1:].ctypes)


@numba.njit(cache=True)
def qr_step(M: np.ndarray, residual: np.ndarray, rtol: float):
    """:func:`hqp.solvers.cascade_state.full_rank_step`, bit for bit.

    The same LAPACK routines (``dgeqrf``, ``dtrtri``, ``dtrtrs``, ``dorgqr``)
    on the same column-major data, the same workspace.

    Args:
        M: Rows, shape (m, nz), C-ordered.
        residual: Shape (m,).
        rtol: Relative rank tolerance.

    Returns:
        ``(certified, V, gain, target, null_basis, step)``: the reference's
        fields when ``M`` is certified to have full row rank, else empty.
    """
    m, nz = M.shape
    if m > nz or m == 0:
        return False, np.asfortranarray(np.zeros((0, 0))), np.zeros(0), np.zeros(0), \
            np.zeros((0, 0)), np.zeros(0)
    qr = np.empty((m, nz))  # C memory of M: M^T column-major (nz, m)
    qr[:] = M
    tau = np.empty(m)
    lwork = QR_WORKSPACE * nz
    work = np.empty(lwork)
    ints = _integers(nz, m, lwork, 0, _UPPER)  # rows, columns, lwork, info, "U"
    rows, columns, width, info, upper = (ints[0:].ctypes, ints[1:].ctypes, ints[2:].ctypes,
                                         ints[3:].ctypes, ints[4:].ctypes)
    _dgeqrf(rows, columns, qr.ctypes, rows, tau.ctypes, work.ctypes, width, info)
    failed = (False, np.asfortranarray(np.zeros((0, 0))), np.zeros(0), np.zeros(0),
              np.zeros((0, 0)), np.zeros(0))
    if ints[3] != 0:
        return failed
    R_t = np.zeros((m, m))  # C memory of R^T: R column-major
    for j in range(m):
        for i in range(j + 1):
            R_t[j, i] = qr[j, i]
    inverse = R_t.copy()
    chars = _integers(_NO_TRANSPOSE, _TRANSPOSE, 1, 0, 0)  # "N", "T", one
    no, transpose, one = chars[0:].ctypes, chars[1:].ctypes, chars[2:].ctypes
    order = columns
    _dtrtri(upper, no, order, inverse.ctypes, order, info)
    if ints[3] != 0:
        return failed
    largest, inverse_norm = _norm(R_t), _norm(inverse)
    if not 1.0 / inverse_norm > rtol * (largest if largest > 1.0 else 1.0):
        return failed
    if not largest * inverse_norm <= QR_CONDITION_LIMIT:
        return failed
    w = np.ascontiguousarray(residual).copy()
    _dtrtrs(upper, transpose, no, order, one, R_t.ctypes, order, w.ctypes, order, info)
    if ints[3] != 0:
        return failed
    q = np.zeros((nz, nz))  # C memory of Q^T: Q column-major
    q[:m] = qr
    _dorgqr(rows, rows, columns, q.ctypes, rows, tau.ctypes, work.ctypes, width, info)
    if ints[3] != 0:
        return failed
    step = _product(q.reshape(-1), nz, nz, m, False, w)  # Q[:, :m] @ w
    return (True, np.asfortranarray(M), np.ones(m), np.ascontiguousarray(residual).copy(),
            np.ascontiguousarray(q[m:].T), step)


@numba.njit(cache=True)
def inequality_level(
    C: np.ndarray,
    x: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    D: np.ndarray,
    low: np.ndarray,
    high: np.ndarray,
    tol: float,
    margin: float,
):
    """An inequality-only level whose current point may already be optimal, in one call.

    The reference's steps, in its order: ``x`` is the level's optimum when it
    meets the level's rows and the frozen ones (:func:`rows_admit`); then the
    frozen rows are relaxed to hold it (:func:`include_point`, in place on
    ``low``, ``high``) and the level's rows are frozen
    (:func:`frozen_intervals`).

    Returns:
        ``(holds, violated, low_new, high_new)``; when ``holds`` is false
        nothing was changed and the arrays are empty.
    """
    if not rows_admit(C, x, lower, upper, tol) or not rows_admit(D, x, low, high, tol):
        return False, np.zeros(0, np.bool_), np.zeros(0), np.zeros(0)
    include_point(D, x, low, high, margin)
    violated, low_new, high_new = frozen_intervals(C, x, lower, upper, tol, margin)
    return True, violated, low_new, high_new


@numba.njit(cache=True)
def min_norm_point(
    Z: np.ndarray, x: np.ndarray, D: np.ndarray, low: np.ndarray, high: np.ndarray, tol: float
):
    """The tie-break's first try: ``x - Z Z^T x``, and whether it meets the frozen rows.

    Args:
        Z: The null-space basis, shape (n, nz), C-ordered.
        x: The current point, shape (n,).
        D: Frozen rows, shape (m, n), C-ordered.
        low: Their lower bounds, shape (m,).
        high: Their upper bounds, shape (m,).
        tol: Feasibility tolerance (relative, as :func:`rows_admit`).

    Returns:
        ``(Z^T x, x - Z Z^T x, admitted)``, the products as numpy computes them.
    """
    coordinates = _matvec_transposed(Z, x)
    point = x - _matvec(Z, coordinates)
    return coordinates, point, rows_admit(D, point, low, high, tol)


_SCALE_LOW, _SCALE_HIGH = SCALE_WINDOW


@numba.njit(cache=True)
def _norm_of(v: np.ndarray) -> float:
    """:func:`hqp.solution.norm` of ``v``'s entries in C order: scipy's BLAS ``dnrm2``."""
    return _norm(np.ascontiguousarray(v))


@numba.njit(cache=True)
def _block_sum(H: np.ndarray, start: int, count: int) -> float:
    """Numpy's pairwise sum of at most 128 entries ``H[i, i]`` from ``i = start``."""
    if count < 8:
        out = 0.0
        for i in range(start, start + count):
            out += H[i, i]
        return out
    r = np.empty(8)
    for j in range(8):
        r[j] = H[start + j, start + j]
    i = 8
    while i < count - count % 8:
        for j in range(8):
            r[j] += H[start + i + j, start + i + j]
        i += 8
    out = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]))
    while i < count:
        out += H[start + i, start + i]
        i += 1
    return out


@numba.njit(cache=True)
def _pairwise_diagonal(H: np.ndarray) -> float:
    """Numpy's pairwise sum of ``H``'s diagonal (blocks of 128 halved recursively).

    The recursion (``sum(left) + sum(right)``) is unrolled on explicit stacks:
    numba does not cache recursive functions.
    """
    count = H.shape[0]
    if count <= 128:
        return _block_sum(H, 0, count)
    ranges = np.empty((128, 3), np.int64)  # start, count, children done
    values = np.empty(128)
    top, depth = 1, 0
    ranges[0] = (0, count, 0)
    while top:
        top -= 1
        start, size, done = ranges[top]
        if size <= 128:
            values[depth] = _block_sum(H, start, size)
            depth += 1
        elif done:
            depth -= 1
            values[depth - 1] = values[depth - 1] + values[depth]
        else:
            half = size // 2
            half -= half % 8
            ranges[top] = (start, size, 1)
            ranges[top + 1] = (start + half, size - half, 0)
            ranges[top + 2] = (start, half, 0)  # popped first: the left half
            top += 3
    return values[0]


@numba.njit(cache=True)
def _proximal_weight(H: np.ndarray) -> float:
    """The active-set proximal weight; numpy's ``H.trace()`` is ``0 + pairwise sum``."""
    return 1e-10 * (1.0 + (0.0 + _pairwise_diagonal(H)) / H.shape[0])


@numba.njit(cache=True)
def _level_rows(A, b, C, lower, upper):
    """:func:`hqp.solvers.cascade_state.level_rows` without damping (fresh C-ordered arrays)."""
    size, has_fixed = level_scale(A, C, lower, upper)
    if has_fixed:
        m_fixed = 0
        for i in range(lower.size):
            if lower[i] == upper[i]:
                m_fixed += 1
        m_a, m_c = A.shape[0], C.shape[0] - m_fixed
        A_out = np.empty((m_a + m_fixed, A.shape[1]))
        b_out = np.empty(m_a + m_fixed)
        A_out[:m_a] = A
        b_out[:m_a] = b
        C_out = np.empty((m_c, C.shape[1]))
        lower_out = np.empty(m_c)
        upper_out = np.empty(m_c)
        fixed = free = 0
        for i in range(lower.size):
            if lower[i] == upper[i]:
                A_out[m_a + fixed] = C[i]
                b_out[m_a + fixed] = lower[i]
                fixed += 1
            else:
                C_out[free] = C[i]
                lower_out[free] = lower[i]
                upper_out[free] = upper[i]
                free += 1
    else:
        A_out, b_out, C_out = A.copy(), b.copy(), C.copy()
        lower_out, upper_out = lower.copy(), upper.copy()
    if size > 0.0 and not (_SCALE_LOW <= size <= _SCALE_HIGH):
        factor = math.ldexp(1.0, -math.frexp(size)[1])
        A_out *= factor
        b_out *= factor
        C_out *= factor
        lower_out *= factor
        upper_out *= factor
    return A_out, b_out, C_out, lower_out, upper_out


@numba.njit(cache=True)
def _reduce(M: np.ndarray, Z: np.ndarray, has_z: bool) -> np.ndarray:
    """``M Z`` (``M`` itself while nothing is frozen), as numpy's matmul computes it."""
    if not has_z:
        return np.ascontiguousarray(M)
    if M.shape[0] == 0:
        return np.zeros((0, Z.shape[1]))
    return np.dot(np.ascontiguousarray(M), Z)
