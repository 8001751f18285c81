"""Compiled loops of the certified daqp-hierarchical path (:mod:`hqp.solvers.daqp_certified`).

Two numba kernels, one before and one after the DAQP call, each one pass
over the stacked rows: a handful of small loops that would otherwise be some
forty numpy calls, whose overhead (about a microsecond each) was most of the
path's time. They are tested against numpy and LAPACK (``tests/test_daqp_certified.py``).
"""

from __future__ import annotations

import math

import numba
import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float64]

READY = 0
""":func:`prepare`'s code: DAQP's arguments are written and the rows are certified."""
OUT_OF_RANGE = 1
"""A row's norm is outside the range (zero, NaN, too small or too large)."""
NOT_CERTIFIED = 2
"""Some level's equality rows are dependent, or conditioned beyond the limit."""

_INF = 1e30  # DAQP's infinity


@numba.njit(cache=True, nogil=True)
def prepare(
    M: Array,
    lower: Array,
    upper: Array,
    level_rows: npt.NDArray[np.int64],
    identity_level: int,
    norm_range: tuple[float, float],
    condition_limit: float,
    certify: bool,
    unit: Array,
    unit_lower: Array,
    unit_upper: Array,
    norms: Array,
    fixed: npt.NDArray[np.int64],
    scratch: Array,
) -> int:  # pragma: no cover - compiled; tested through its results
    """Unit-scale the rows for DAQP and certify each level's equality rows.

    Args:
        M: The stacked rows, shape (m, n).
        lower: Lower bounds (targets on equality rows), shape (m,).
        upper: Upper bounds, shape (m,); its entries on equality rows are
            written here, from ``lower`` (the caller gathers targets once).
        level_rows: Per level ``(start, end of equalities, end)``, shape (L, 3).
        identity_level: The last level, if it has ``n`` equality rows, else -1:
            if they are ``c I`` (a posture or damping level), they are left
            out of the certificate, which they pass by construction (module
            :mod:`hqp.solvers.daqp_certified`).
        norm_range: The row norms taken, ``(smallest, largest)``, exclusive.
        condition_limit: The largest certified spread of a level's singular
            values, projected out of the span of the levels above.
        certify: Whether to certify (``False``: only scale the rows).
        unit: Out: the rows over their norms, shape (m, n).
        unit_lower: Out: the lower bounds over the norms, clipped to DAQP's infinity.
        unit_upper: Out: the upper bounds over the norms, clipped likewise.
        norms: Out: the row norms, shape (m,).
        fixed: Scratch, shape (2, m): the ``l = u`` rows and their levels.
        scratch: Scratch, shape (2, k, k), ``k = min(m, n)``: the Cholesky
            factor and a block's inverse.

    Returns:
        :data:`READY`, :data:`OUT_OF_RANGE` or :data:`NOT_CERTIFIED`.
    """
    n = M.shape[1]
    count = _scale_rows(M, lower, upper, level_rows, norm_range, unit, unit_lower, unit_upper,
                        norms, fixed)
    if count < 0:
        return OUT_OF_RANGE
    if not certify:
        return READY
    if identity_level >= 0 and count >= n and _scaled_identity(M, fixed[0, count - n:count]):
        if fixed[1, count - n] == identity_level and (
            count == n or fixed[1, count - n - 1] != identity_level
        ):
            count -= n
    if count == 0:
        return READY
    if count > n:
        return NOT_CERTIFIED
    # Cholesky factor of the Gram matrix of the equality rows, as the stack holds
    # them: the spread is that of each level's own rows, as the rewriting judges it.
    L = scratch[0]
    _gram(M, fixed[0], count, L)
    if not _cholesky(L, count):
        return NOT_CERTIFIED
    start = 0
    while start < count:
        stop = start
        while stop < count and fixed[1, stop] == fixed[1, start]:
            stop += 1
        if stop - start > 1 and not _spread_below(
            L[start:stop, start:stop], condition_limit, scratch[1]
        ):
            return NOT_CERTIFIED
        start = stop
    return READY


@numba.njit(cache=True, nogil=True)
def _scale_rows(
    M: Array, lower: Array, upper: Array, level_rows: npt.NDArray[np.int64],
    norm_range: tuple[float, float], unit: Array, unit_lower: Array, unit_upper: Array,
    norms: Array, fixed: npt.NDArray[np.int64],
) -> int:  # pragma: no cover - compiled
    """:func:`prepare`'s scaling; the ``l = u`` rows and their levels into ``fixed``.

    Returns:
        Their count, or -1 for a row norm out of range.
    """
    count = 0
    for k in range(level_rows.shape[0]):
        for i in range(level_rows[k, 0], level_rows[k, 2]):
            if i < level_rows[k, 1]:
                upper[i] = lower[i]
            total = 0.0
            for j in range(M.shape[1]):
                total += M[i, j] * M[i, j]
            size = math.sqrt(total)
            if not (norm_range[0] < size < norm_range[1]):
                return -1
            norms[i] = size
            inverse = 1.0 / size
            for j in range(M.shape[1]):
                unit[i, j] = M[i, j] * inverse
            unit_lower[i] = max(lower[i] * inverse, -_INF)
            unit_upper[i] = min(upper[i] * inverse, _INF)
            if lower[i] == upper[i]:
                fixed[0, count] = i
                fixed[1, count] = k
                count += 1
    return count


@numba.njit(cache=True, nogil=True)
def _gram(M: Array, rows: npt.NDArray[np.int64], count: int, G: Array) -> None:  # pragma: no cover
    """The lower triangle of ``M[rows[:count]] M[rows[:count]]^T`` into ``G``.

    Four entries of a row at a time (one pass over the columns); each is
    still summed over the columns in order, so the bits are those of one
    dot product after another.
    """
    n = M.shape[1]
    for a in range(count):
        ra = rows[a]
        b = 0
        while b + 3 <= a:
            r0, r1, r2, r3 = rows[b], rows[b + 1], rows[b + 2], rows[b + 3]
            t0 = t1 = t2 = t3 = 0.0
            for j in range(n):
                v = M[ra, j]
                t0 += v * M[r0, j]
                t1 += v * M[r1, j]
                t2 += v * M[r2, j]
                t3 += v * M[r3, j]
            G[a, b], G[a, b + 1], G[a, b + 2], G[a, b + 3] = t0, t1, t2, t3
            b += 4
        while b <= a:
            rb = rows[b]
            total = 0.0
            for j in range(n):
                total += M[ra, j] * M[rb, j]
            G[a, b] = total
            b += 1


@numba.njit(cache=True, nogil=True)
def _cholesky(L: Array, count: int) -> bool:  # pragma: no cover - compiled
    """The lower Cholesky factor of the Gram matrix in ``L[:count, :count]``, in place.

    Returns:
        ``False`` if it is not positive definite.
    """
    for a in range(count):
        for b in range(a + 1):
            total = L[a, b]
            for c in range(b):
                total -= L[a, c] * L[b, c]
            if a == b:
                if not total > 0.0:
                    return False
                L[a, a] = math.sqrt(total)
            else:
                L[a, b] = total / L[b, b]
    return True


@numba.njit(cache=True, nogil=True)
def _spread_below(T: Array, limit: float, scratch: Array) -> bool:  # pragma: no cover
    """Whether ``||T||_F ||T^-1||_F < limit`` for a lower-triangular ``T``.

    The product bounds the spread of ``T``'s singular values, ``sigma_max / sigma_min``.
    ``scratch`` (at least ``T``'s shape) takes the inverse's lower triangle.
    """
    size = T.shape[0]
    inverse = scratch
    block_norm = inverse_norm = 0.0
    for a in range(size):
        inverse[a, a] = 1.0 / T[a, a]
        for b in range(a):
            total = 0.0
            for c in range(b, a):
                total += T[a, c] * inverse[c, b]
            inverse[a, b] = -total * inverse[a, a]
        for b in range(a + 1):
            block_norm += T[a, b] ** 2
            inverse_norm += inverse[a, b] ** 2
    return block_norm * inverse_norm < limit * limit


@numba.njit(cache=True, nogil=True)
def _scaled_identity(M: Array, rows: npt.NDArray[np.int64]) -> bool:  # pragma: no cover
    """Whether ``M[rows]`` is ``c I`` with ``c > 0`` (square: ``rows.size == n``)."""
    c = M[rows[0], 0]
    if not c > 0.0:
        return False
    for a in range(rows.size):
        for j in range(M.shape[1]):
            if M[rows[a], j] != (c if a == j else 0.0):
                return False
    return True


ONE_WEIGHT = 0
""":func:`weights`: the rows that leave a residual share one norm (as the cascades weigh them)."""
UNEQUAL = 1
"""Only equality rows leave a residual, of unequal norms: re-weighing mends it."""
VIOLATED = 2
"""A violated inequality row with a norm of its own (or any, in a re-weighed level)."""
MET = -1
""":func:`judge`'s code of a met level (its weights are moot)."""
NOT_FINITE = 3
""":func:`judge`: some residual or scale is not finite."""


@numba.njit(cache=True, nogil=True)
def weights(
    y: Array,
    r: Array,
    norms: Array,
    start: int,
    equalities: int,
    end: int,
    zero_residual: float,
    equal_norms: float,
    mixed: bool,
) -> int:  # pragma: no cover - compiled; tested through its results
    """How DAQP weighed the rows ``start:end`` (equalities up to ``equalities``) left unmet.

    A row leaves a residual when ``|r_i| > zero_residual (||a_i|| + |y_i|)``;
    those rows share one norm when their norms spread by at most
    ``equal_norms`` of the largest. ``mixed``: the equality rows went to
    DAQP rewritten to one norm, so only the inequality rows count.

    Returns:
        :data:`ONE_WEIGHT`, :data:`UNEQUAL` or :data:`VIOLATED`.
    """
    smallest = np.inf
    largest = 0.0
    violated = False
    for i in range(start, end):
        if abs(r[i]) > zero_residual * (norms[i] + abs(y[i])):
            if i >= equalities:
                violated = True
                if mixed:
                    return VIOLATED
            elif mixed:
                continue
            smallest = min(smallest, norms[i])
            largest = max(largest, norms[i])
    if largest == 0.0 or largest - smallest <= equal_norms * largest:
        return ONE_WEIGHT
    return VIOLATED if violated else UNEQUAL


@numba.njit(cache=True, nogil=True)
def judge(
    M: Array,
    x: Array,
    lower: Array,
    upper: Array,
    norms: Array,
    level_rows: npt.NDArray[np.int64],
    mixed: npt.NDArray[np.bool_],
    tolerances: tuple[float, float, float],
    y: Array,
    r: Array,
    results: Array,
    codes: npt.NDArray[np.int64],
) -> int:  # pragma: no cover - compiled; tested through its results
    """Each level's residuals and scale at ``x``, and how DAQP weighed the unmet ones.

    Args:
        M: The stacked rows, shape (m, n).
        x: The point, shape (n,).
        lower: Lower bounds (targets on equality rows), shape (m,).
        upper: Upper bounds, shape (m,).
        norms: The row norms, shape (m,).
        level_rows: Per level ``(start, end of equalities, end)``, shape (L, 3).
        mixed: Per level, whether its equality rows went to DAQP with one norm.
        tolerances: ``(met, zero residual, equal norms)``: a level whose
            residual is at most ``met`` times its scale is met; the others
            are judged by :func:`weights`.
        y: Out: ``M x``, shape (m,).
        r: Out: ``y - clip(y, lower, upper)``, shape (m,).
        results: Out, shape (L, 3): ``||A x - b||``, ``||viol(C x)||`` and the
            scale ``||A||_F ||x|| + ||b|| + ||C||_F ||x|| + ||clip(C x)||``
            (:func:`hqp.solution.make_solution`'s).
        codes: Out, shape (L,): :data:`MET` for a met level, else :func:`weights`' code.

    Returns:
        The largest code (:data:`MET` if every level is met), or
        :data:`NOT_FINITE` when some sum is not finite.
    """
    m, n = M.shape
    largest = MET
    x_norm = 0.0
    for j in range(n):  # in order, as np.sum(x * x) sums, without its temporary
        x_norm += x[j] * x[j]
    x_norm = math.sqrt(x_norm)
    for i in range(m):
        value = 0.0
        for j in range(n):
            value += M[i, j] * x[j]
        y[i] = value
        r[i] = value - min(max(value, lower[i]), upper[i])
    for k in range(level_rows.shape[0]):
        scale = 0.0
        for part in range(2):
            first = level_rows[k, part]
            last = level_rows[k, part + 1]
            residual = rows = kept = 0.0
            for i in range(first, last):
                residual += r[i] * r[i]
                rows += norms[i] * norms[i]
                kept += (y[i] - r[i]) * (y[i] - r[i])
            results[k, part] = math.sqrt(residual)
            if last > first:
                scale += math.sqrt(rows) * x_norm + math.sqrt(kept)
        results[k, 2] = scale
        if not (math.isfinite(results[k, 0] + results[k, 1]) and math.isfinite(scale)):
            return NOT_FINITE
        if math.hypot(results[k, 0], results[k, 1]) <= tolerances[0] * scale:
            codes[k] = MET
        else:
            codes[k] = weights(y, r, norms, level_rows[k, 0], level_rows[k, 1],
                               level_rows[k, 2], tolerances[1], tolerances[2], mixed[k])
        largest = max(largest, codes[k])
    return largest


@numba.njit(cache=True, nogil=True)
def mix(
    M: Array,
    lower: Array,
    upper: Array,
    level_rows: npt.NDArray[np.int64],
    mixed: npt.NDArray[np.bool_],
    mixed_M: Array,
    mixed_lower: Array,
    mixed_upper: Array,
) -> None:  # pragma: no cover - compiled; tested through its results
    """The rows with the equality rows of the ``mixed`` levels rewritten to one norm.

    Such a level's ``m`` rows ``A x = b`` become ``H U^T A x = H U^T b``, ``U``
    the eigenvectors of ``A A^T`` (so the rows of ``U^T A`` are orthogonal,
    with the same residual) and ``H`` the first ``m`` columns of Sylvester's
    orthonormal Hadamard matrix of order ``p``, the next power of two
    (:func:`hqp.solvers.daqp_rows.mixed_rows`): ``p`` rows of one norm.

    Args:
        M: The stacked rows, shape (m, n).
        lower: Lower bounds (targets on equality rows), shape (m,).
        upper: Upper bounds, shape (m,).
        level_rows: Per level ``(start, end of equalities, end)``, shape (L, 3).
        mixed: Per level, whether to rewrite its equality rows.
        mixed_M: Out: the rows, shape (m', n).
        mixed_lower: Out: the lower bounds, shape (m',).
        mixed_upper: Out: the upper bounds, shape (m',).
    """
    n = M.shape[1]
    row = 0
    for k in range(level_rows.shape[0]):
        start, equalities, end = level_rows[k, 0], level_rows[k, 1], level_rows[k, 2]
        m = equalities - start
        if mixed[k] and m > 1:
            A = M[start:equalities]
            _, U = np.linalg.eigh(A @ A.T)
            W = U.T @ A
            c = U.T @ lower[start:equalities]
            order = 1
            while order < m:
                order *= 2
            scale = 1.0 / math.sqrt(order)
            for i in range(order):
                target = 0.0
                for j in range(n):
                    mixed_M[row, j] = 0.0
                for a in range(m):
                    sign = scale if _even_bits(i & a) else -scale
                    target += sign * c[a]
                    for j in range(n):
                        mixed_M[row, j] += sign * W[a, j]
                mixed_lower[row] = target
                mixed_upper[row] = target
                row += 1
        else:
            for i in range(start, equalities):
                mixed_M[row] = M[i]
                mixed_lower[row] = lower[i]
                mixed_upper[row] = upper[i]
                row += 1
        for i in range(equalities, end):
            mixed_M[row] = M[i]
            mixed_lower[row] = lower[i]
            mixed_upper[row] = upper[i]
            row += 1


@numba.njit(cache=True, nogil=True)
def _even_bits(value: int) -> bool:  # pragma: no cover - compiled
    count = 0
    while value:
        count += value & 1
        value >>= 1
    return count % 2 == 0
