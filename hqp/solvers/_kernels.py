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

:func:`warm_solve` runs a whole cascade solve in one call where every level
QP is settled by a remembered active set. It lives in this module because
numba's disk cache tracks only the source file of a kernel, not those of the
kernels it inlines: a kernel in another file would keep running stale copies
of these after an edit.

The kernels compile on first use and are cached on disk (``cache=True``):
the first call in a fresh environment costs a few seconds, later processes
load the cache in well under a second.
"""

from __future__ import annotations

import math

import llvmlite.binding
import numba
import numpy as np
from numba import types
from numba.extending import get_cython_function_address

from hqp.solvers.cascade_options import SCALE_WINDOW


def _routine(
    module: str, name: str, arguments: int, returns: types.Type = types.void
) -> types.ExternalFunction:
    """A scipy Cython BLAS/LAPACK routine (Fortran style: every argument a pointer).

    Bound by symbol name (the address registered with LLVM at import), not as a
    ctypes pointer, so that the kernels that call it can be cached on disk.
    """
    symbol = f"hqp_kernels_{name}"
    address = get_cython_function_address(f"scipy.linalg.cython_{module}", name)
    llvmlite.binding.add_symbol(symbol, address)
    return types.ExternalFunction(symbol, returns(*([types.voidptr] * arguments)))


_dgesv = _routine("lapack", "dgesv", 8)
_dgeqrf = _routine("lapack", "dgeqrf", 8)
_dorgqr = _routine("lapack", "dorgqr", 9)
_dtrtri = _routine("lapack", "dtrtri", 6)
_dtrtrs = _routine("lapack", "dtrtrs", 10)
_dgetrs = _routine("lapack", "dgetrs", 9)
_dgemv = _routine("blas", "dgemv", 11)
_ddot = _routine("blas", "ddot", 5, types.float64)
_dnrm2 = _routine("blas", "dnrm2", 3, types.float64)

_NO_TRANSPOSE = ord("N")
_TRANSPOSE = ord("T")
_UPPER = ord("U")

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


# -- the whole warm path of a cascade solve ------------------------------------
#
# One compiled call for a whole cascade solve on its warm path (numba).
#
# :func:`warm_solve` runs :meth:`hqp.solvers.cascade.CascadeSolver.solve`'s
# steps for every level and the tie-break in one kernel call: the level rows
# (scale, ``l = u`` rows, normalisation), the closed-form steps, the
# inequality levels that already hold, the level QPs solved on a remembered
# active set (KKT-tested), the frozen rows and the null-space basis, and the
# residuals of the :class:`~hqp.Solution`. It calls the kernels above in the
# order the Python path calls them, and
# repeats each numpy product on memory of the same orientation (BLAS results
# do not depend on the leading dimension), so its point is the Python path's
# bit for bit (``tests/test_cascade_kernels.py`` checks it).
#
# It answers only where every QP is settled by a remembered active set: a QP
# that needs the backend, a degenerate vertex (non-negative least squares), a
# level that freezes violated rows (numpy's SVD) give up (status 0) before
# anything persistent changed, and the cascade redoes the solve in Python.

_SCALE_LOW, _SCALE_HIGH = SCALE_WINDOW

# What a level came to (``kinds`` of :func:`warm_solve`).
NO_TASKS, SKIPPED, CLOSED_FORM, REUSED = 0, 1, 2, 3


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
        ``(status, solution, counts, warm)``: status 1 when solved (0: redo in
        Python); ``solution`` holds ``x`` (shape (n,)), then each level's
        equality residual, then its inequality violation, then its scale
        (:func:`hqp.solution._level_result_and_scale`); ``counts`` holds per
        slot (levels, then the tie-break) what it came to (``kinds``), then
        per slot which set passed (0 its own, 1 the tie-break's, -1 no QP),
        then the slack offsets (shape (L + 2,)), then the freedom left;
        ``warm`` holds the slots' warm-start points (shape (L + 1, n), row by
        row), then the levels' slacks (level ``k``'s at the offsets ``k``,
        ``k + 1``).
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
    warm = np.zeros((levels + 1) * n + m_c)
    previous = warm[: (levels + 1) * n].reshape((levels + 1, n))
    slack = warm[(levels + 1) * n :]
    failed = (0, np.zeros(0), counts, warm)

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
            residual = b - _matvec(A, x)
            certified, V, gain, target, N, step = qr_step(M, residual, rtol)
            if not certified:
                V, gain, target, N, step = svd_step(M, residual, rtol)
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

    solution = np.zeros(n + 3 * levels)
    solution[:n] = x
    residuals = solution[n:].reshape((3, levels))  # equality, inequality, scale
    x_norm = _norm_of(x)
    for k in range(levels):
        A = A_all[a_ptr[k] : a_ptr[k + 1]]
        C = C_all[c_ptr[k] : c_ptr[k + 1]]
        if A.shape[0]:
            b = b_all[a_ptr[k] : a_ptr[k + 1]]
            residuals[0, k] = _norm_of(_matvec(A, x) - b)
            residuals[2, k] = _norm_of(A) * x_norm + _norm_of(b)
        if C.shape[0]:
            y_c = _matvec(C, x)
            lower = lower_all[c_ptr[k] : c_ptr[k + 1]]
            upper = upper_all[c_ptr[k] : c_ptr[k + 1]]
            v = np.empty(y_c.size)
            for i in range(y_c.size):
                v[i] = y_c[i] - _minimum(_maximum(y_c[i], lower[i]), upper[i])
            residuals[1, k] = _norm_of(v)
            residuals[2, k] += _norm_of(C) * x_norm + _norm_of(y_c - v)
    counts[-1] = dim
    return (1, solution, counts, warm)
