"""Row rewritings that make DAQP's row-normalised objective the cascades' one.

DAQP measures each row's violation as a distance (see
:mod:`hqp.solvers.daqp_hierarchy`): these helpers rewrite a level's equality
rows, exactly, as rows of one common norm with the same residual, after
dropping the combinations whose residual is constant where the higher levels
hold.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import numpy.typing as npt
import scipy.linalg
from scipy.linalg import lapack

Array = npt.NDArray[np.float64]

RANK_TOLERANCE = 1e-9
"""The cascade's default ``rank_tolerance`` (relative, on normalised levels)."""


@lru_cache(maxsize=16)
def _hadamard(order: int) -> Array:
    matrix = scipy.linalg.hadamard(order).astype(float) / np.sqrt(order)
    matrix.setflags(write=False)
    return matrix


def thin_svd(M: Array) -> tuple[Array, Array, Array]:
    """``U, s, V^T`` of ``M`` (shape (m, n)), thin: LAPACK's dgesdd without numpy's wrapper.

    The same driver as ``np.linalg.svd(M, full_matrices=False)`` (equal to
    the last bit here) for a third of its call overhead; numpy's is the
    fallback should LAPACK not converge.
    """
    U, s, Vt, info = lapack.dgesdd(M, compute_uv=1, full_matrices=0)
    if info != 0:
        return np.linalg.svd(M, full_matrices=False)
    return U, s, Vt


def rank_of(s: Array, rtol: float) -> int:
    """Singular values (descending) above ``rtol * max(1, s[0])``: the cascade's rank."""
    return int(np.count_nonzero(s > rtol * max(1.0, s[0]))) if s.size else 0


def equal_norm_rows(A: Array, b: Array, rtol: float = RANK_TOLERANCE) -> tuple[Array, Array]:
    """Rows of one common norm with the same residual ``||A x - b||`` (+ constant).

    Args:
        A: Equality rows, shape (m, n).
        b: Targets, shape (m,).
        rtol: Relative rank tolerance.

    Returns:
        ``(A2, b2)`` with ``||A2 x - b2||^2 = ||A x - b||^2 - c`` for a constant
        ``c >= 0`` and all rows of ``A2`` of one norm: shape (p, n), ``p`` the
        next power of two at or above ``rank(A)``. Directions of zero singular
        value (zero rows, the conflicting part of parallel rows) only add a
        constant and are dropped: DAQP stops at conflicting parallel rows.
    """
    W, c = orthogonal_rows(A, b, rtol)
    return mixed_rows(W, c)


def orthogonal_rows(A: Array, b: Array, rtol: float = RANK_TOLERANCE) -> tuple[Array, Array]:
    """``(U_r^T A, U_r^T b)`` from the SVD ``A = U S V^T``: orthogonal rows, same residual.

    Directions of singular value below ``rtol * max(1, sigma_max)`` are
    dropped (they only add a constant to the residual).
    """
    if A.shape[0] == 0:
        return A, b
    U, s, Vt = thin_svd(A)
    rank = rank_of(s, rtol)
    return s[:rank, None] * Vt[:rank], U[:, :rank].T @ b


def mixed_rows(W: Array, c: Array) -> tuple[Array, Array]:
    """Orthogonal rows mixed by a Hadamard matrix into rows of one norm (same residual)."""
    rank = W.shape[0]
    if rank <= 1:
        return W, c
    order = 1 << (rank - 1).bit_length()
    mix = _hadamard(order)[:, :rank]
    return mix @ W, mix @ c


def rows_outside(
    A: Array, b: Array, basis: Array | None, rtol: float = RANK_TOLERANCE
) -> tuple[Array, Array, Array | None, Array]:
    """Drop the combinations of ``A``'s rows that lie in the span of ``basis``.

    Over the set where higher levels keep ``basis^T x`` fixed, such
    combinations have a constant residual: dropping them leaves the level's
    optimum unchanged, and keeps DAQP from meeting a row parallel to a higher
    one with a conflicting target (where it returns a wrong point).

    Args:
        A: The level's equality rows, shape (m, n).
        b: Targets, shape (m,).
        basis: Orthonormal basis of the higher levels' equality rows, shape
            (n, r), or ``None`` for none.
        rtol: Relative rank tolerance, on the singular values of ``A``
            projected out of the span of ``basis``.

    Returns:
        ``(A2, b2, basis2, new, s)``: the kept combinations, the basis
        extended by this level's new row directions, those new directions,
        shape (n, rank), and the kept singular values of the projected rows,
        shape (rank,).
    """
    n = A.shape[1]
    if A.shape[0] == 0:
        return A, b, basis, np.zeros((n, 0)), np.zeros(0)
    projected = A if basis is None else A - (A @ basis) @ basis.T
    U, s, Vt = thin_svd(projected)
    rank = rank_of(s, rtol)
    new_directions = Vt[:rank].T
    extended = new_directions if basis is None else np.concatenate([basis, new_directions], 1)
    if rank == A.shape[0]:
        return A, b, extended, new_directions, s[:rank]
    keep = U[:, :rank]
    return keep.T @ A, keep.T @ b, extended, new_directions, s[:rank]
