"""One compiled call for a whole cascade solve on its warm path (numba).

:func:`warm_solve` runs :meth:`hqp.solvers.cascade.CascadeSolver.solve`'s
steps for every level and the tie-break in one kernel call: the level rows
(scale, ``l = u`` rows, normalisation), the closed-form steps, the
inequality levels that already hold, the level QPs solved on a remembered
active set (KKT-tested), the frozen rows and the null-space basis, and the
residuals of the :class:`~hqp.Solution`. It calls the kernels of
:mod:`hqp.solvers._kernels` and :mod:`hqp.solvers._step_kernels` in the
order the Python path calls them, and repeats each numpy product on memory
of the same orientation (BLAS results do not depend on the leading
dimension), so its point is the Python path's bit for bit
(``tests/test_cascade_kernels.py`` checks it).

It answers only where every QP is settled by a remembered active set (at a
degenerate vertex, after the reference's non-negative least squares step,
:func:`degenerate_vertex_kkt`, which calls scipy's
``nnls`` itself): a QP that needs the backend, a level that freezes violated
rows (numpy's SVD), an ``nnls`` that raises give up (status 0) before
anything persistent changed, and the cascade redoes the solve in Python.
"""

from __future__ import annotations

import numba
import numpy as np
import scipy.optimize

from hqp._compiled import drop_stale_cache
from hqp.solvers import _kernels, _step_kernels
from hqp.solvers._kernels import (
    _matvec,
    _matvec_transposed,
    _maximum,
    _minimum,
    _unfixed,
    active_set_kkt,
    frozen_intervals,
    include_point,
    kkt_solve,
    rows_admit,
    svd_step,
)
from hqp.solvers._step_kernels import (
    _level_rows,
    _norm_of,
    _proximal_weight,
    _reduce,
    inequality_level,
    min_norm_point,
    qr_step,
)

drop_stale_cache(__file__, _kernels.__file__, _step_kernels.__file__)

# What a level came to (``kinds`` of :func:`warm_solve`).
NO_TASKS, SKIPPED, CLOSED_FORM, REUSED = 0, 1, 2, 3


def _nnls_multipliers(A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, bool]:
    """``scipy.optimize.nnls(A, b)``'s solution, and whether it raised (object mode, Python).

    The reference's very call, so that its answer is the reference's; any
    exception (an iteration limit) is reported, for the caller to leave the
    solve to the reference, which raises it.
    """
    try:
        return scipy.optimize.nnls(A, b)[0], False
    except Exception:  # noqa: BLE001 -- the reference redoes the call and raises it
        return np.zeros(A.shape[1]), True


@numba.njit(cache=True)
def degenerate_vertex_kkt(
    H: np.ndarray,
    g: np.ndarray,
    C: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    upper_rows: np.ndarray,
    lower_rows: np.ndarray,
    y: np.ndarray,
    center: np.ndarray,
    tol: float,
    delta: float,
) -> tuple[int, np.ndarray]:
    """:func:`~hqp.solvers.active_set.solve_on_active_set`'s degenerate-vertex step.

    After :func:`active_set_kkt` failed the test with more rows held than
    variables: sign-consistent multipliers by non-negative least squares
    (scipy's ``nnls``, called in object mode, the reference's call), then
    :func:`kkt_solve` on the rows they use. The arguments are
    :func:`active_set_kkt`'s, with ``y`` its point.

    Returns:
        ``(status, y)``: :func:`kkt_solve`'s status and point, or status -2
        where ``nnls`` raised (the reference raises it).
    """
    up = _unfixed(upper_rows, lower, upper)
    low = _unfixed(lower_rows, lower, upper)
    n_up, n_low = up.size, low.size
    equal = np.flatnonzero(lower == upper)
    n_eq = equal.size
    gradient = _matvec(H, y) + g
    signed = np.empty((n_up + n_low + 2 * n_eq, g.size))
    for i in range(n_up):
        signed[i] = C[up[i]]
    for i in range(n_low):
        signed[n_up + i] = -C[low[i]]
    for i in range(n_eq):
        signed[n_up + n_low + i] = C[equal[i]]
        signed[n_up + n_low + n_eq + i] = -C[equal[i]]
    signed_t, rhs = signed.T, -gradient
    with numba.objmode(nu="float64[:]", failed="boolean"):
        nu, failed = _nnls_multipliers(signed_t, rhs)
    if failed:
        return -2, y
    largest = 0.0  # nu.max(initial=0.0), NaN propagating as numpy's does
    for value in nu:
        if np.isnan(value):
            largest = value
            break
        if value > largest:
            largest = value
    threshold = 1e-9 * (1.0 + largest)
    used = nu > threshold
    kept_up, kept_low = up[used[:n_up]], low[used[n_up : n_up + n_low]]
    status, y, _ = kkt_solve(H, g, C, lower, upper, kept_up, kept_low, equal, center, tol, delta)
    return status, y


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
        neither (or ``nnls`` raised in the degenerate-vertex step).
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
        if status >= 0 and held > g.size:  # a degenerate vertex: the reference's nnls step
            up_rows = up_idx[up_ptr[source] : up_ptr[source + 1]]
            low_rows = low_idx[low_ptr[source] : low_ptr[source + 1]]
            status, y = degenerate_vertex_kkt(
                H, g, C, lower, upper, up_rows, low_rows, y, center, tol, delta
            )
            if status == 1:
                return choice, y
            if status == -2:  # nnls raised: the reference's to raise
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
    counts: np.ndarray,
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
        counts: Written (int64, shape (3 L + 5,)): per slot (levels, then the
            tie-break) what it came to (``kinds``), then per slot which set
            passed (0 its own, 1 the tie-break's, -1 no QP), then the slack
            offsets (shape (L + 2,)), then the freedom left. An output
            argument, like the answer's single array, because every array a
            kernel returns costs a boxing (about 1.7 us).

    Returns:
        ``values``, empty where the kernel gave up (redo in Python); else
        ``x`` (shape (n,)), then each level's equality residual, then its
        inequality violation, then its scale
        (:func:`hqp.solution._level_result_and_scale`), then the slots'
        warm-start points (shape (L + 1, n), row by row), then the levels'
        slacks (level ``k``'s at the offsets ``k``, ``k + 1`` of ``counts``).
    """
    n = rows.shape[1]
    levels = shape.shape[0]
    a_ptr = np.zeros(levels + 1, np.int64)
    c_ptr = np.zeros(levels + 1, np.int64)
    for k in range(levels):
        a_ptr[k + 1] = a_ptr[k] + shape[k, 0]
        c_ptr[k + 1] = c_ptr[k] + shape[k, 1]
    m_a, m_c = a_ptr[levels], c_ptr[levels]
    counts[:] = 0
    counts[levels + 1 : 2 * levels + 2] = -1  # used
    # The answer: x, the residuals (3 per level), then the warm starts.
    values = np.zeros(n + 3 * levels + (levels + 1) * n + m_c)
    warm = values[n + 3 * levels :]
    # The frozen rows, preallocated: the hard bounds' first.
    m = bound_rows
    D_buf = np.empty((m + m_c, n))
    low_buf = np.empty(m + m_c)
    high_buf = np.empty(m + m_c)
    D_buf[:m] = rows[m_a + m_c :]
    low_buf[:m] = vectors[m_a + 2 * m_c : m_a + 2 * m_c + m]
    high_buf[:m] = vectors[m_a + 2 * m_c + m :]
    frozen = (D_buf, low_buf, high_buf)
    x = np.zeros(n)
    Z = np.zeros((n, 0))
    state = np.array([m, n, 0])  # frozen rows, freedom left, whether Z is set
    for k in range(levels):
        counts[2 * levels + 3 + k] = counts[2 * levels + 2 + k]  # slack offsets
        if not shape[k, 2]:
            continue
        if state[1] == 0:
            counts[k] = SKIPPED
            continue
        level = _level_rows(
            rows[a_ptr[k] : a_ptr[k + 1]], vectors[a_ptr[k] : a_ptr[k + 1]],
            rows[m_a + c_ptr[k] : m_a + c_ptr[k + 1]],
            vectors[m_a + c_ptr[k] : m_a + c_ptr[k + 1]],
            vectors[m_a + m_c + c_ptr[k] : m_a + m_c + c_ptr[k + 1]],
        )
        ok, x, Z = _solve_level(k, level, x, Z, state, frozen, counts, warm, sets, levels,
                                rtol, tol, margin)
        if not ok:
            return np.zeros(0)
    counts[3 * levels + 3] = counts[3 * levels + 2]
    ok, x = _tie_break(x, Z, state, frozen, counts, warm, sets, levels, tol)
    if not ok:
        return np.zeros(0)
    counts[-1] = state[1]
    _solution(values[: n + 3 * levels], x, rows, vectors, a_ptr, c_ptr, m_a, m_c)
    return values


@numba.njit(cache=True)
def _solve_level(k, level, x, Z, state, frozen, counts, warm, sets, levels, rtol, tol, margin):
    """Level ``k`` of :func:`warm_solve` (``CascadeSolver._solve_level``): ``(ok, x, Z)``.

    ``state`` (frozen rows, freedom left, whether ``Z`` is set) and ``counts``
    are updated in place, the level's warm start written into ``warm``.
    """
    A, b, C, lower, upper = level
    D_buf, low_buf, high_buf = frozen
    n = x.size
    m, dim, has_z = state[0], state[1], state[2] == 1
    m_a, m_c = A.shape[0], C.shape[0]
    D, low, high = D_buf[:m], low_buf[:m], high_buf[:m]
    previous = warm[k * n : (k + 1) * n]
    slack_at = (levels + 1) * n + counts[2 * levels + 2 + k]
    counts[2 * levels + 3 + k] += m_c
    counts[k] = CLOSED_FORM
    if m_a == 0 and m_c:
        holds, violated, low_new, high_new = inequality_level(
            C, x, lower, upper, D, low, high, tol, margin
        )
        if holds:
            previous[:] = x
            if violated.any():  # numpy's SVD would restrict the basis: Python's
                return False, x, Z
            state[0] = _freeze(frozen, m, C, low_new, high_new)
            return True, x, Z
    V, gain, target, N, x_try = _equality_part(A, b, x, Z, has_z, dim, rtol)
    level_holds = m_c == 0 or rows_admit(C, x_try, lower, upper, tol)
    if not (level_holds and (m == 0 or rows_admit(D, x_try, low, high, tol))):
        counts[k] = REUSED
        H, g, Cq, lq, uq = _level_qp(V, gain, target, D, low, high, C, lower, upper, x, Z,
                                     has_z, dim)
        center = np.zeros(g.size)
        center[:dim] = -(_matvec_transposed(Z, x) if has_z else x)
        choice, y = _reuse(k, H, g, Cq, lq, uq, center, sets, levels, tol)
        if choice < 0:
            return False, x, Z
        counts[levels + 1 + k] = choice
        x_try = x + (_matvec(Z, y[:dim].copy()) if has_z else y[:dim].copy())
        warm[slack_at : slack_at + m_c] = y[dim:]
    previous[:] = x_try
    x = x_try
    if m_a:
        Z = _restricted(Z, N, has_z, n)
        state[1], state[2] = Z.shape[1], 1
    if m:
        include_point(D, x, low, high, margin)
    if m_c:
        violated, low_new, high_new = frozen_intervals(C, x, lower, upper, tol, margin)
        if violated.any() and state[1]:
            return False, x, Z
        state[0] = _freeze(frozen, m, C, low_new, high_new)
    return True, x, Z


@numba.njit(cache=True)
def _freeze(frozen, m, C, low, high) -> int:
    """Append rows ``low <= C x <= high`` after the ``m`` frozen ones; the new count."""
    D_buf, low_buf, high_buf = frozen
    m_c = C.shape[0]
    D_buf[m : m + m_c] = C
    low_buf[m : m + m_c] = low
    high_buf[m : m + m_c] = high
    return m + m_c


@numba.njit(cache=True)
def _equality_part(A, b, x, Z, has_z, dim, rtol):
    """The level's equality step (QR where certified, else SVD) and its point."""
    if not A.shape[0]:
        return np.zeros((0, dim)), np.zeros(0), np.zeros(0), np.zeros((0, 0)), x
    M = _reduce(A, Z, has_z)
    residual = b - _matvec(A, x)
    certified, V, gain, target, N, step = qr_step(M, residual, rtol)
    if not certified:
        V, gain, target, N, step = svd_step(M, residual, rtol)
    return V, gain, target, N, x + (_matvec(Z, step) if has_z else step)


@numba.njit(cache=True)
def _restricted(Z, N, has_z, n):
    """``Z <- Z N`` (``CascadeRun.restrict``), C-ordered."""
    if N.shape[1] == 0:
        return np.zeros((n, 0))
    if has_z:
        return np.dot(Z, np.ascontiguousarray(N))
    return np.ascontiguousarray(N)


@numba.njit(cache=True)
def _level_qp(V, gain, target, D, low, high, C, lower, upper, x, Z, has_z, dim):
    """``CascadeSolver._solve_level_qp``'s QP in ``y = [z; w]``: ``(H, g, C, l, u)``."""
    m, m_c = D.shape[0], C.shape[0]
    ny = dim + m_c
    H = np.zeros((ny, ny))
    g = np.zeros(ny)
    if V.shape[0]:
        H[:dim, :dim] = np.dot(V.T * gain, np.asfortranarray(V))
        g[:dim] = _matvec(-V.T, target)
    DZ = _reduce(D, Z, has_z)
    Dx = _matvec(D, x)
    if m_c == 0:
        return H, g, DZ, low - Dx, high - Dx
    for i in range(dim, ny):
        H[i, i] = 1.0
    Cq = np.zeros((m + m_c, ny))
    Cq[:m, :dim] = DZ
    Cq[m:, :dim] = _reduce(C, Z, has_z)
    for i in range(m_c):
        Cq[m + i, dim + i] = -1.0
    Cx = _matvec(C, x)
    return (H, g, Cq, np.concatenate((low - Dx, lower - Cx)),
            np.concatenate((high - Dx, upper - Cx)))


@numba.njit(cache=True)
def _tie_break(x, Z, state, frozen, counts, warm, sets, levels, tol):
    """``CascadeSolver._tie_break``: ``(ok, x)``, its warm start written into ``warm``."""
    m, dim, has_z = state[0], state[1], state[2] == 1
    if has_z and dim == 0:
        return True, x
    n = x.size
    D, low, high = frozen[0][:m], frozen[1][:m], frozen[2][:m]
    counts[levels] = CLOSED_FORM
    if has_z:
        g, x_try, admitted = min_norm_point(Z, x, D, low, high, tol)
    else:
        g = x.copy()
        x_try = np.zeros(n)
        admitted = m == 0 or rows_admit(D, x_try, low, high, tol)
    if not admitted:
        counts[levels] = REUSED
        Dx = _matvec(D, x)
        choice, y = _reuse(levels, np.eye(dim), g, _reduce(D, Z, has_z), low - Dx, high - Dx,
                           np.zeros(dim), sets, levels, tol)
        if choice < 0:
            return False, x
        counts[2 * levels + 1] = choice
        x_try = x + (_matvec(Z, y) if has_z else y)
    warm[levels * n : (levels + 1) * n] = x_try
    return True, x_try


@numba.njit(cache=True)
def _solution(solution, x, rows, vectors, a_ptr, c_ptr, m_a, m_c):
    """Write ``x``, then the levels' residuals (``hqp.solution._level_result_and_scale``)."""
    n, levels = x.size, a_ptr.size - 1
    solution[:n] = x
    residuals = solution[n:].reshape((3, levels))  # equality, inequality, scale
    x_norm = _norm_of(x)
    for k in range(levels):
        A = rows[a_ptr[k] : a_ptr[k + 1]]
        C = rows[m_a + c_ptr[k] : m_a + c_ptr[k + 1]]
        if A.shape[0]:
            b = vectors[a_ptr[k] : a_ptr[k + 1]]
            residuals[0, k] = _norm_of(_matvec(A, x) - b)
            residuals[2, k] = _norm_of(A) * x_norm + _norm_of(b)
        if C.shape[0]:
            y = _matvec(C, x)
            lower = vectors[m_a + c_ptr[k] : m_a + c_ptr[k + 1]]
            upper = vectors[m_a + m_c + c_ptr[k] : m_a + m_c + c_ptr[k + 1]]
            v = np.empty(y.size)
            for i in range(y.size):
                v[i] = y[i] - _minimum(_maximum(y[i], lower[i]), upper[i])
            residuals[1, k] = _norm_of(v)
            residuals[2, k] += _norm_of(C) * x_norm + _norm_of(y - v)
