"""One compiled call for a whole cascade solve on its warm path (numba).

:func:`warm_solve` runs :meth:`hqp.solvers.cascade.CascadeSolver.solve`'s
steps for every level and the tie-break in one kernel call: the level rows
(scale, ``l = u`` rows, normalisation), the closed-form steps, the
inequality levels that already hold, the level QPs solved on a remembered
active set (KKT-tested), the frozen rows and the null-space basis, and the
residuals of the :class:`~hqp.Solution`. It calls the kernels of
:mod:`hqp.solvers._kernels` in the order the Python path calls them, and
repeats each numpy product on memory of the same orientation (BLAS results
do not depend on the leading dimension), so its point is the Python path's
bit for bit (``tests/test_cascade_kernels.py`` checks it).

It answers only where every QP is settled by a remembered active set: a QP
that needs the backend, a degenerate vertex (non-negative least squares), a
level that freezes violated rows (numpy's SVD) give up (status 0) before
anything persistent changed, and the cascade redoes the solve in Python.
"""

from __future__ import annotations

import math

import llvmlite.binding
import numba
import numpy as np
from numba import types
from numba.extending import get_cython_function_address

from hqp.solvers._kernels import (
    _int,
    _matvec,
    _matvec_transposed,
    _maximum,
    _minimum,
    active_set_kkt,
    frozen_intervals,
    include_point,
    inequality_level,
    level_scale,
    min_norm_point,
    rows_admit,
    svd_step,
)
from hqp.solvers.cascade_options import SCALE_WINDOW

_SYMBOL = "hqp_warm_kernel_dnrm2"
llvmlite.binding.add_symbol(
    _SYMBOL, get_cython_function_address("scipy.linalg.cython_blas", "dnrm2")
)
_dnrm2 = types.ExternalFunction(_SYMBOL, types.float64(*([types.voidptr] * 3)))

_SCALE_LOW, _SCALE_HIGH = SCALE_WINDOW

# What a level came to (``kinds`` of :func:`warm_solve`).
NO_TASKS, SKIPPED, CLOSED_FORM, REUSED = 0, 1, 2, 3


@numba.njit(cache=True)
def _norm(v: np.ndarray) -> float:
    """:func:`hqp.solution.norm` of ``v``'s entries in C order: scipy's BLAS ``dnrm2``."""
    if v.size == 0:
        return 0.0
    v = np.ascontiguousarray(v)
    n = _int(v.size)
    one = _int(1)
    return _dnrm2(n.ctypes, v.ctypes, one.ctypes)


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


@numba.njit(cache=True)
def _reuse(
    slot: int,
    H: np.ndarray,
    g: np.ndarray,
    C: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    center: np.ndarray,
    sets: np.ndarray,
    tie: int,
    tol: float,
):
    """:meth:`ActiveSetMemory.previous` and ``first_optimal``: the slot's set, then the tie-break's.

    ``sets`` is :meth:`ActiveSetMemory.packed`'s array (``tie + 1`` slots).

    Returns:
        ``(used, y)``: 0 the slot's own set passed, 1 the tie-break's, -1
        neither (or one needs the degenerate-vertex step: the Python path's).
    """
    count = tie + 1
    set_rows, set_alias = sets[:count], sets[count : 2 * count]
    up_ptr = sets[2 * count : 3 * count + 1]
    low_ptr = sets[3 * count + 1 : 4 * count + 2]
    up_idx = sets[4 * count + 2 : 4 * count + 2 + up_ptr[count]]
    low_idx = sets[4 * count + 2 + up_ptr[count] :]
    rows = C.shape[0]
    delta = _proximal_weight(H)
    for choice in range(2):
        source = slot if choice == 0 else tie
        if set_rows[source] != rows:
            continue
        if choice == 1 and (slot == tie or (set_alias[slot] and set_rows[slot] == rows)):
            continue  # the same set object, tried already
        status, y, held = active_set_kkt(
            H, g, C, lower, upper, up_idx[up_ptr[source] : up_ptr[source + 1]],
            low_idx[low_ptr[source] : low_ptr[source + 1]], center, tol, delta,
        )
        if status == 1:
            return choice, y
        if status >= 0 and held > g.size:  # the reference's nnls step: not here
            return -1, y
    return -1, np.zeros(0)


@numba.njit(cache=True)
def warm_solve(
    rows: np.ndarray,
    vectors: np.ndarray,
    shape: np.ndarray,
    bound_rows: int,
    sets: np.ndarray,
    rtol: float,
    tol: float,
    margin: float,
):
    """A cascade solve (no damping, no regularisation) if every QP's remembered set passes.

    Args:
        rows: Every level's equality rows, then every level's inequality
            rows, then the hard bounds' frozen rows, C-ordered, shape (m, n).
        vectors: The equality targets, the lower bounds, the upper bounds
            (level by level each), then the bound rows' lower and upper bounds.
        shape: Per level, its equality and inequality row counts and whether
            it has tasks (1) or not (0), shape (L, 3).
        bound_rows: The number of hard-bound rows.
        sets: The remembered active sets (:meth:`ActiveSetMemory.packed`).
        rtol: The cascade's rank tolerance.
        tol: Its feasibility tolerance.
        margin: Its freeze margin.

    Returns:
        ``(status, x, counts, previous, slack, residuals)``: status 1 when
        solved (0: redo in Python); ``counts`` holds per slot (levels, then
        the tie-break) what it came to (``kinds``), then per slot which set
        passed (0 its own, 1 the tie-break's, -1 no QP), then the slack
        offsets (shape (L + 2,)), then the freedom left; rows of
        ``previous`` are the slots' warm-start points, ``slack[offsets[k]:
        offsets[k + 1]]`` level ``k``'s slack; ``residuals`` (3, L) each
        level's equality residual, inequality violation and scale
        (:func:`hqp.solution._level_result_and_scale`).
    """
    n = rows.shape[1]
    levels = shape.shape[0]
    tie = levels
    a_ptr = np.zeros(levels + 1, np.int64)
    c_ptr = np.zeros(levels + 1, np.int64)
    for k in range(levels):
        a_ptr[k + 1] = a_ptr[k] + shape[k, 0]
        c_ptr[k + 1] = c_ptr[k] + shape[k, 1]
    m_a, m_c = a_ptr[levels], c_ptr[levels]
    A_all, C_all = rows[:m_a], rows[m_a : m_a + m_c]
    b_all = vectors[:m_a]
    lower_all, upper_all = vectors[m_a : m_a + m_c], vectors[m_a + m_c : m_a + 2 * m_c]
    counts = np.zeros(3 * levels + 5, np.int64)
    kinds = counts[: levels + 1]
    used = counts[levels + 1 : 2 * levels + 2]
    used[:] = -1
    slack_ptr = counts[2 * levels + 2 : 3 * levels + 4]
    previous = np.zeros((levels + 1, n))
    slack = np.zeros(m_c)
    empty = np.zeros(0)
    failed = (0, empty, counts, previous, slack, np.zeros((3, 0)))

    m = bound_rows
    D_buf = np.empty((m + m_c, n))
    low_buf = np.empty(m + m_c)
    high_buf = np.empty(m + m_c)
    D_buf[:m] = rows[m_a + m_c :]
    low_buf[:m] = vectors[m_a + 2 * m_c : m_a + 2 * m_c + m]
    high_buf[:m] = vectors[m_a + 2 * m_c + m :]
    x = np.zeros(n)
    Z = np.zeros((n, 0))
    has_z = False
    dim = n
    for k in range(levels):
        slack_ptr[k + 1] = slack_ptr[k]
        if not shape[k, 2]:
            continue
        if dim == 0:
            kinds[k] = SKIPPED
            continue
        A, b, C, lower, upper = _level_rows(
            A_all[a_ptr[k] : a_ptr[k + 1]], b_all[a_ptr[k] : a_ptr[k + 1]],
            C_all[c_ptr[k] : c_ptr[k + 1]], lower_all[c_ptr[k] : c_ptr[k + 1]],
            upper_all[c_ptr[k] : c_ptr[k + 1]],
        )
        m_a, m_c = A.shape[0], C.shape[0]
        D, low, high = D_buf[:m], low_buf[:m], high_buf[:m]
        kinds[k] = CLOSED_FORM
        if m_a == 0 and m_c:
            holds, violated, low_new, high_new = inequality_level(
                C, x, lower, upper, D, low, high, tol, margin
            )
            if holds:
                previous[k] = x
                slack_ptr[k + 1] += m_c  # zeros
                if violated.any():  # numpy's SVD would restrict the basis: Python's
                    return failed
                D_buf[m : m + m_c] = C
                low_buf[m : m + m_c] = low_new
                high_buf[m : m + m_c] = high_new
                m += m_c
                continue
        N = np.zeros((0, 0))
        if m_a:
            M = _reduce(A, Z, has_z)
            V, gain, target, N, step = svd_step(M, b - _matvec(A, x), rtol)
            x_try = x + (_matvec(Z, step) if has_z else step)
        else:
            V = np.zeros((0, dim))
            gain = target = np.zeros(0)
            x_try = x
        level_holds = m_c == 0 or rows_admit(C, x_try, lower, upper, tol)
        if level_holds and (m == 0 or rows_admit(D, x_try, low, high, tol)):
            previous[k] = x_try
            slack_ptr[k + 1] += m_c
        else:
            kinds[k] = REUSED
            ny = dim + m_c
            H = np.zeros((ny, ny))
            g = np.zeros(ny)
            if V.shape[0]:
                H[:dim, :dim] = np.dot(V.T * gain, np.asfortranarray(V))
                g[:dim] = _matvec(-V.T, target)
            DZ = _reduce(D, Z, has_z)
            Dx = _matvec(D, x)
            if m_c == 0:
                Cq, lq, uq = DZ, low - Dx, high - Dx
            else:
                for i in range(dim, ny):
                    H[i, i] = 1.0
                Cq = np.zeros((m + m_c, ny))
                Cq[:m, :dim] = DZ
                Cq[m:, :dim] = _reduce(C, Z, has_z)
                for i in range(m_c):
                    Cq[m + i, dim + i] = -1.0
                Cx = _matvec(C, x)
                lq = np.concatenate((low - Dx, lower - Cx))
                uq = np.concatenate((high - Dx, upper - Cx))
            center = np.zeros(ny)
            center[:dim] = -(_matvec_transposed(Z, x) if has_z else x)
            choice, y = _reuse(k, H, g, Cq, lq, uq, center, sets, tie, tol)
            if choice < 0:
                return failed
            used[k] = choice
            x_try = x + (_matvec(Z, y[:dim].copy()) if has_z else y[:dim].copy())
            previous[k] = x_try
            slack[slack_ptr[k] : slack_ptr[k] + m_c] = y[dim:]
            slack_ptr[k + 1] += m_c
        x = x_try
        if m_a:
            if N.shape[1] == 0:
                Z = np.zeros((n, 0))
            elif has_z:
                Z = np.dot(Z, np.ascontiguousarray(N))
            else:
                Z = np.ascontiguousarray(N)
            has_z = True
            dim = Z.shape[1]
        if m:
            include_point(D, x, low, high, margin)
        if m_c:
            violated, low_new, high_new = frozen_intervals(C, x, lower, upper, tol, margin)
            if violated.any() and dim:
                return failed
            D_buf[m : m + m_c] = C
            low_buf[m : m + m_c] = low_new
            high_buf[m : m + m_c] = high_new
            m += m_c
    slack_ptr[levels + 1] = slack_ptr[levels]

    D, low, high = D_buf[:m], low_buf[:m], high_buf[:m]
    if not (has_z and dim == 0):
        kinds[tie] = CLOSED_FORM
        if has_z:
            g, x_try, admitted = min_norm_point(Z, x, D, low, high, tol)
        else:
            g = x.copy()
            x_try = np.zeros(n)
            admitted = m == 0 or rows_admit(D, x_try, low, high, tol)
        if not admitted:
            kinds[tie] = REUSED
            Dx = _matvec(D, x)
            H = np.eye(dim)
            choice, y = _reuse(tie, H, g, _reduce(D, Z, has_z), low - Dx, high - Dx,
                               np.zeros(dim), sets, tie, tol)
            if choice < 0:
                return failed
            used[tie] = choice
            x_try = x + (_matvec(Z, y) if has_z else y)
        previous[tie] = x_try
        x = x_try

    residuals = np.zeros((3, levels))  # equality, inequality, scale
    x_norm = _norm(x)
    for k in range(levels):
        A = A_all[a_ptr[k] : a_ptr[k + 1]]
        C = C_all[c_ptr[k] : c_ptr[k + 1]]
        if A.shape[0]:
            b = b_all[a_ptr[k] : a_ptr[k + 1]]
            residuals[0, k] = _norm(_matvec(A, x) - b)
            residuals[2, k] = _norm(A) * x_norm + _norm(b)
        if C.shape[0]:
            y_c = _matvec(C, x)
            lower = lower_all[c_ptr[k] : c_ptr[k + 1]]
            upper = upper_all[c_ptr[k] : c_ptr[k + 1]]
            v = np.empty(y_c.size)
            for i in range(y_c.size):
                v[i] = y_c[i] - _minimum(_maximum(y_c[i], lower[i]), upper[i])
            residuals[1, k] = _norm(v)
            residuals[2, k] += _norm(C) * x_norm + _norm(y_c - v)
    counts[-1] = dim
    return (1, x, counts, previous, slack, residuals)
