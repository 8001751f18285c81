"""Compiled kernels of the cascade (numba), each the twin of a pure-Python reference.

:func:`kkt_solve` is :func:`hqp.solvers.active_set.equality_qp_reference`
(the exact optimum on a guessed active set and its KKT test) without the
thirty-odd numpy calls around its LAPACK calls. It calls the same LAPACK
(``dgesv``, ``dgetrs``) and BLAS (``dgemv``) routines as the reference, on the
same data in the same memory layout, through scipy's Cython bindings, and
repeats the reference's elementwise arithmetic in the same order, so that its
answer is the reference's bit for bit (``tests/test_cascade_kernels.py``
checks it on random problems). The reference stays the definition; this
module only makes it cheap.

The cascade's other kernels, which inline these, are in
:mod:`hqp.solvers._step_kernels` and :mod:`hqp.solvers._warm_kernel`; numba's
disk cache tracks a kernel's own file only, so :func:`hqp._compiled.drop_stale_cache` drops
their cached copies when this file is newer.

The kernels compile on first use and are cached on disk (``cache=True``):
the first call in a fresh environment costs a few seconds, later processes
load the cache in well under a second.
"""

from __future__ import annotations

import numba
import numpy as np
from numba import types

from hqp._compiled import lapack_routine

_dgesv = lapack_routine("lapack", "dgesv", 8)
_dgeqrf = lapack_routine("lapack", "dgeqrf", 8)
_dorgqr = lapack_routine("lapack", "dorgqr", 9)
_dtrtri = lapack_routine("lapack", "dtrtri", 6)
_dtrtrs = lapack_routine("lapack", "dtrtrs", 10)
_dgetrs = lapack_routine("lapack", "dgetrs", 9)
_dgemv = lapack_routine("blas", "dgemv", 11)
_ddot = lapack_routine("blas", "ddot", 5, types.float64)
_dnrm2 = lapack_routine("blas", "dnrm2", 3, types.float64)

_NO_TRANSPOSE = ord("N")
_TRANSPOSE = ord("T")
_UPPER = ord("U")

@numba.njit(cache=True)
def _integers(a: int, b: int, c: int, d: int, e: int) -> np.ndarray:
    """Scalar arguments of a Fortran routine in one allocation (``.ctypes`` of its views).

    A character argument is an entry holding its code: Fortran reads its first
    byte, the low one (little-endian).
    """
    out = np.empty(5, np.int32)
    out[0], out[1], out[2], out[3], out[4] = a, b, c, d, e
    return out


_UNIT = np.array([1.0, 0.0])  # alpha, beta of the products


@numba.njit(cache=True)
def _gemv(
    trans: int, rows: int, columns: int, A: np.ndarray, lda: int, x: np.ndarray, y: np.ndarray
) -> None:
    """Fortran ``dgemv(trans, rows, columns, 1, A, lda, x, 1, 0, y, 1)`` on ``A``'s memory."""
    # The pointers' owners stay alive across the call (ctypes keeps the meminfo).
    ints = _integers(trans, rows, columns, lda, 1)
    _dgemv(ints[0:].ctypes, ints[1:].ctypes, ints[2:].ctypes, _UNIT[0:].ctypes, A.ctypes,
           ints[3:].ctypes, x.ctypes, ints[4:].ctypes, _UNIT[1:].ctypes, y.ctypes,
           ints[4:].ctypes)


@numba.njit(cache=True)
def _dot(size: int, a: np.ndarray, stride: int, x: np.ndarray) -> float:
    """The numpy.dot of ``a[0], a[stride], ...`` (``size`` entries) and ``x``: ``0 + ddot``."""
    ints = _integers(size, stride, 1, 0, 0)
    return 0.0 + _ddot(ints[0:].ctypes, a.ctypes, ints[1:].ctypes, x.ctypes, ints[2:].ctypes)


@numba.njit(cache=True)
def _product(
    A: np.ndarray, lda: int, rows: int, inner: int, transposed: bool, x: np.ndarray
) -> np.ndarray:
    """``B @ x`` as numpy computes it, on column-major memory ``A`` (leading dimension ``lda``).

    ``B`` (shape (rows, inner)) is ``A``'s first ``inner`` columns transposed
    when ``transposed`` (``B[i, j] = A[j, i]``), else its first ``rows`` rows
    (``B[i, j] = A[i, j]``). numpy's cases, each repeated: one output entry
    is a ``ddot``, an inner dimension of one an elementwise product, the rest
    one ``dgemv``.
    """
    y = np.zeros(rows)
    if rows == 0 or inner == 0:
        return y
    if rows == 1:  # numpy: a dot product
        y[0] = _dot(inner, A, 1 if transposed else lda, x)
    elif inner == 1:  # numpy: elementwise products
        for i in range(rows):
            y[i] = A[i * lda] * x[0] if transposed else A[i] * x[0]
    elif transposed:
        _gemv(_TRANSPOSE, inner, rows, A, lda, x, y)
    else:
        _gemv(_NO_TRANSPOSE, rows, inner, A, lda, x, y)
    return y


@numba.njit(cache=True)
def _matvec(A: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``A @ x`` for a C-ordered ``A`` (m, n), as numpy computes it."""
    A = np.ascontiguousarray(A)
    x = np.ascontiguousarray(x)
    m, n = A.shape
    # C-ordered A is the column-major (n, m) matrix A^T, leading dimension n.
    return _product(A.reshape(-1), n, m, n, True, x)


@numba.njit(cache=True)
def _matvec_transposed(A: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``A.T @ x`` for a C-ordered ``A`` (m, n), as numpy computes it."""
    A = np.ascontiguousarray(A)
    x = np.ascontiguousarray(x)
    m, n = A.shape
    return _product(A.reshape(-1), n, n, m, False, x)


@numba.njit(cache=True)
def _lu_solve(lu: np.ndarray, pivots: np.ndarray, rhs: np.ndarray) -> tuple[np.ndarray, int]:
    """``dgetrs``: solve with the factors of :func:`kkt_solve`'s ``dgesv`` (a copy of ``rhs``)."""
    out = rhs.copy()
    ints = _integers(_NO_TRANSPOSE, rhs.size, 1, 0, 0)  # trans, n, nrhs, info
    _dgetrs(ints[0:].ctypes, ints[1:].ctypes, ints[2:].ctypes, lu.ctypes, ints[1:].ctypes,
            pivots.ctypes, out.ctypes, ints[1:].ctypes, ints[3:].ctypes)
    return out, ints[3]


@numba.njit(cache=True)
def _all_finite(v: np.ndarray) -> bool:
    for value in v:
        if not np.isfinite(value):
            return False
    return True


@numba.njit(cache=True)
def _refined(
    kkt: np.ndarray, lu: np.ndarray, pivots: np.ndarray, rhs: np.ndarray, solution: np.ndarray
) -> np.ndarray:
    """The reference's ``_refined``: one refinement step against ``kkt``."""
    correction, info = _lu_solve(lu, pivots, rhs - _matvec(kkt, solution))
    if info == 0 and _all_finite(correction):
        return solution + correction
    return solution


@numba.njit(cache=True)
def _abs_max(v: np.ndarray) -> float:
    """``np.abs(v).max(initial=0.0)``, NaN propagating as numpy's does."""
    out = 0.0
    for value in v:
        magnitude = abs(value)
        if np.isnan(magnitude):
            return magnitude
        if magnitude > out:
            out = magnitude
    return out


@numba.njit(cache=True)
def kkt_solve(
    H: np.ndarray,
    g: np.ndarray,
    C: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    up: np.ndarray,
    low: np.ndarray,
    equal: np.ndarray,
    center: np.ndarray,
    tol: float,
    delta: float,
) -> tuple[int, np.ndarray, np.ndarray]:
    """The exact optimum with rows ``up``/``low``/``equal`` at their bounds, KKT-tested.

    Args:
        H: Hessian, shape (ny, ny), C-contiguous.
        g: Linear cost, shape (ny,).
        C: Rows, shape (nc, ny), C-contiguous.
        lower: Lower bounds, shape (nc,).
        upper: Upper bounds, shape (nc,).
        up: Rows held at their upper bound, int64.
        low: Rows held at their lower bound, int64.
        equal: Rows whose bounds coincide, int64.
        center: Where the proximal term pulls, shape (ny,).
        tol: Feasibility tolerance of the test.
        delta: The proximal weight (the reference's ``1e-10 (1 + trace(H) / ny)``).

    Returns:
        ``(status, y, mu)``: status -1 when the solve failed (``y``, ``mu``
        empty), 1 when the answer passed the test, 0 when it did not.
    """
    ny = g.size
    n_up, n_low, n_eq = up.size, low.size, equal.size
    na = n_up + n_low + n_eq
    size = ny + na
    rows = np.empty(na, np.int64)
    rows[:n_up] = up
    rows[n_up : n_up + n_low] = low
    rows[n_up + n_low :] = equal
    C_w = np.empty((na, ny))
    targets = np.empty(na)
    for i in range(na):
        C_w[i] = C[rows[i]]
        targets[i] = lower[rows[i]] if n_up <= i < n_up + n_low else upper[rows[i]]
    kkt = np.zeros((size, size))
    kkt[:ny, :ny] = H
    kkt[:ny, ny:] = C_w.T
    kkt[ny:, :ny] = C_w
    for i in range(ny):
        kkt[i, i] += delta
    rhs = np.empty(size)
    rhs[:ny] = delta * center - g
    rhs[ny:] = targets
    # dgesv on the regularised matrix in column-major order (what scipy's
    # wrapper copies a C-ordered matrix to): the transpose's memory.
    lu = np.empty((size, size))
    for i in range(size):
        for j in range(size):
            lu[j, i] = kkt[i, j]
    for i in range(ny, size):
        lu[i, i] -= 1e-12
    pivots = np.empty(size, np.int32)
    solution = rhs.copy()
    ints = _integers(size, 1, 0, 0, 0)  # n, nrhs, info
    _dgesv(ints[0:].ctypes, ints[1:].ctypes, lu.ctypes, ints[0:].ctypes, pivots.ctypes,
           solution.ctypes, ints[0:].ctypes, ints[2:].ctypes)
    if ints[2] != 0 or not _all_finite(solution):
        return -1, np.empty(0), np.empty(0)
    solution = _refined(kkt, lu, pivots, rhs, solution)
    rhs[:ny] = delta * solution[:ny] - g
    again, status = _lu_solve(lu, pivots, rhs)
    if status == 0 and _all_finite(again):
        solution = _refined(kkt, lu, pivots, rhs, again)
    y = solution[:ny].copy()
    mu = solution[ny:].copy()
    scale = tol * (1.0 + _abs_max(g) + _abs_max(mu))
    if not rows_admit(C, y, lower, upper, tol):  # primal feasibility of every row
        return 0, y, mu
    for i in range(n_up):
        if mu[i] < -scale:
            return 0, y, mu
    for i in range(n_up, n_up + n_low):
        if mu[i] > scale:
            return 0, y, mu
    stationarity = _matvec(H, y) + g + _matvec_transposed(C_w, mu)
    return (1 if _abs_max(stationarity) <= scale else 0), y, mu


@numba.njit(cache=True)
def rows_admit(D: np.ndarray, x: np.ndarray, low: np.ndarray, high: np.ndarray, tol: float) -> bool:
    """``within(D @ x, *widened(low, high, tol))`` of :mod:`hqp.solvers.active_set`.

    Args:
        D: Rows, shape (m, n), C-contiguous (as numpy's product, bit for bit).
        x: The point, shape (n,).
        low: Lower bounds, shape (m,), ``-inf`` allowed.
        high: Upper bounds, shape (m,), ``+inf`` allowed.
        tol: Relative tolerance: a row may exceed a bound by ``tol (1 + |bound|)``.
    """
    y = _matvec(D, x)
    for i in range(y.size):
        high_ok = high[i] + tol * (1.0 + abs(high[i]))
        low_ok = low[i] - tol * (1.0 + abs(low[i]))
        if not (y[i] <= high_ok and y[i] >= low_ok):
            return False
    return True


@numba.njit(cache=True)
def _minimum(a: float, b: float) -> float:
    """``np.minimum`` of two floats (NaN propagating)."""
    if np.isnan(a) or np.isnan(b):
        return np.nan
    return a if a <= b else b


@numba.njit(cache=True)
def _maximum(a: float, b: float) -> float:
    """``np.maximum`` of two floats (NaN propagating)."""
    if np.isnan(a) or np.isnan(b):
        return np.nan
    return a if a >= b else b


@numba.njit(cache=True)
def include_point(
    D: np.ndarray, x: np.ndarray, low: np.ndarray, high: np.ndarray, margin: float
) -> None:
    """:meth:`FrozenRows.include`'s update: ``low``, ``high`` relaxed in place to hold ``x``."""
    y = _matvec(D, x)
    for i in range(y.size):
        pad = margin * (1.0 + abs(y[i]))
        low[i] = _minimum(low[i], y[i] - pad)
        high[i] = _maximum(high[i], y[i] + pad)


@numba.njit(cache=True)
def frozen_intervals(
    C: np.ndarray,
    x: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    tol: float,
    margin: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A level's inequality rows at its optimum ``x``: which are violated, and their frozen bounds.

    The reference is :meth:`CascadeSolver._freeze_inequalities`: ``slack`` is
    the violation of ``l <= C x <= u``, ``scale = 1 + |C x|``, a row is
    violated when ``|slack| > 10 tol scale``, and its frozen interval is
    ``[l + slack - margin scale, u + slack + margin scale]``.

    Returns:
        ``(violated, low, high)``, each shape (m,).
    """
    y = _matvec(C, x)
    m = y.size
    violated = np.empty(m, np.bool_)
    low = np.empty(m)
    high = np.empty(m)
    threshold = 10.0 * tol
    for i in range(m):
        slack = y[i] - _minimum(_maximum(y[i], lower[i]), upper[i])
        scale = 1.0 + abs(y[i])
        violated[i] = abs(slack) > threshold * scale
        pad = margin * scale
        low[i] = lower[i] + slack - pad
        high[i] = upper[i] + slack + pad
    return violated, low, high


@numba.njit(cache=True)
def _unfixed(rows: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """The entries of ``rows`` whose bounds differ, in order (int64)."""
    count = 0
    for i in rows:
        if lower[i] != upper[i]:
            count += 1
    out = np.empty(count, np.int64)
    count = 0
    for i in rows:
        if lower[i] != upper[i]:
            out[count] = i
            count += 1
    return out


@numba.njit(cache=True)
def active_set_kkt(
    H: np.ndarray,
    g: np.ndarray,
    C: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    upper_rows: np.ndarray,
    lower_rows: np.ndarray,
    center: np.ndarray,
    tol: float,
    delta: float,
) -> tuple[int, np.ndarray, int]:
    """The first solve of :func:`~hqp.solvers.active_set.solve_on_active_set`.

    Rows whose bounds coincide are equalities (always active); the other
    guessed rows are held at the bound they are listed for; then
    :func:`kkt_solve` with the proximal weight ``delta``.

    Returns:
        ``(status, y, count)``: :func:`kkt_solve`'s status and point, and the
        number of rows held (the reference tries its degenerate-vertex step
        when the test failed and they outnumber the variables).
    """
    up = _unfixed(upper_rows, lower, upper)
    low = _unfixed(lower_rows, lower, upper)
    n_equal = 0
    for i in range(lower.size):
        if lower[i] == upper[i]:
            n_equal += 1
    equal = np.empty(n_equal, np.int64)
    n_equal = 0
    for i in range(lower.size):
        if lower[i] == upper[i]:
            equal[n_equal] = i
            n_equal += 1
    status, y, _ = kkt_solve(H, g, C, lower, upper, up, low, equal, center, tol, delta)
    return status, y, up.size + low.size + equal.size


@numba.njit(cache=True)
def level_scale(A: np.ndarray, C: np.ndarray, lower: np.ndarray, upper: np.ndarray):
    """A level's largest entry ``max(|A|, |C|)`` and whether any row has ``l = u``.

    Returns:
        ``(size, has_fixed_rows)``, ``size`` 0 for a level without rows.
    """
    largest_a = 0.0
    for i in range(A.shape[0]):
        for j in range(A.shape[1]):
            magnitude = abs(A[i, j])
            if np.isnan(magnitude) or magnitude > largest_a:
                largest_a = magnitude
    largest_c = 0.0
    for i in range(C.shape[0]):
        for j in range(C.shape[1]):
            magnitude = abs(C[i, j])
            if np.isnan(magnitude) or magnitude > largest_c:
                largest_c = magnitude
    # Python's max(a, c): c only when c > a
    size = largest_c if largest_c > largest_a else largest_a
    has_fixed = False
    for i in range(lower.size):
        if lower[i] == upper[i]:
            has_fixed = True
    return size, has_fixed


@numba.njit(cache=True)
def svd_step(M: np.ndarray, residual: np.ndarray, rtol: float):
    """:func:`hqp.solvers.cascade_state.equality_step` without damping, bit for bit.

    numba's ``np.linalg.svd`` is LAPACK ``dgesdd`` as scipy's wrapper calls it
    (Fortran-ordered factors, the same values); the products repeat numpy's
    on the same memory.

    Returns:
        ``(V, gain, target, null_basis, step)`` as the reference's fields.
    """
    u, s, vt = np.linalg.svd(M, full_matrices=True)
    m, nz = M.shape
    rank = 0
    if s.size:
        threshold = rtol * (s[0] if s[0] > 1.0 else 1.0)  # Python's max(1.0, s[0])
        for value in s:
            if value > threshold:
                rank += 1
    flat_u = u.T.reshape(-1)  # u's column-major memory
    flat_vt = vt.T.reshape(-1)
    # u[:, :rank].T @ residual
    projected = _product(flat_u, m, rank, m, True, np.ascontiguousarray(residual))
    kept = s[:rank]
    target = kept * projected
    gain = kept * kept
    # V.T @ (target / gain), V = vt[:rank]
    step = _product(flat_vt, nz, nz, rank, True, target / gain)
    return vt[:rank], gain, target, vt[rank:].T, step


