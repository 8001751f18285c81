"""Small numeric helpers of the hot path: controllers, dynamics and simulator share them.

At the sizes of one planner iteration (vectors of 3 to 27 entries) a step spends its time
in numpy's per-call overhead, not in the arithmetic, so these do each job in fewer numpy
calls than the usual idiom (``benchmarks/controller_cost.py`` measures the step).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from scipy.linalg import lapack

Array = npt.NDArray[np.float64]

FLOAT64 = np.dtype(np.float64)
"""``float64`` as a dtype object, built once for the hot path's conversions."""

REAL_TYPES = (int, float, np.integer, np.floating)
"""The real number types, as one tuple built once for the hot path's ``isinstance``."""

cholesky_solve = lapack.dposv
"""``(factor, x, info)`` of ``a @ x = b`` for a symmetric positive definite ``a``."""


def all_finite(array: Array) -> bool:
    """No NaN or inf in ``array``."""
    return int(np.count_nonzero(np.isfinite(array))) == array.size


def max_abs(x: Array) -> float:
    """``max |x_i|`` of a non-empty vector, NaN if it holds one."""
    return float(np.maximum.reduce(np.abs(x)))


SINGULAR_RATIO = 1e-12
"""Singular to working precision: a Cholesky pivot whose square is below this times the
largest diagonal entry, or a ``|det|`` below this times the product of the row norms
(Hadamard's bound)."""


def solve_small_spd(matrix: Array, rhs: Array) -> Array:
    """``matrix^-1 rhs`` for a small Gram matrix (r x r, r = 1, 3 or 6 contact rows).

    A division for 1 row; otherwise LAPACK's Cholesky solve ``dposv`` called directly. A
    matrix that is not numerically positive definite (the factorisation fails, or a pivot's
    square is below :data:`SINGULAR_RATIO` times the largest diagonal entry) falls back to the
    closed form at 3 rows and to ``numpy.linalg.solve`` otherwise, unless it is singular to
    working precision (:data:`SINGULAR_RATIO` of Hadamard's bound): then, as for a zero 1 x 1
    matrix, the result is all NaN, never an exception, and the callers, which check their
    result, name the cause.

    Args:
        matrix: Symmetric, positive definite for the fast path, shape (r, r).
        rhs: Right-hand sides, shape (r,) or (r, k).

    Returns:
        The solution, shaped like ``rhs`` (a new array).
    """
    r = matrix.shape[0]
    if r == 1:
        pivot = matrix[0, 0]
        return rhs / pivot if pivot != 0 else np.full(np.shape(rhs), np.nan)
    factor, solution, info = cholesky_solve(matrix, rhs)
    # A tiny pivot means rounding, not the matrix, made the factor: take the slow path.
    if info == 0 and min(factor.diagonal().tolist()) ** 2 > SINGULAR_RATIO * max(
        matrix.diagonal().tolist()
    ):
        return solution
    # The slow path (not positive definite) is rare: it can afford the singularity test.
    hadamard = float(np.prod(np.linalg.norm(matrix, axis=1)))
    if r == 3:
        (a, b, c), (d, e, f), (g, h, i) = matrix.tolist()
        cofactors = np.array([
            [e * i - f * h, c * h - b * i, b * f - c * e],
            [f * g - d * i, a * i - c * g, c * d - a * f],
            [d * h - e * g, b * g - a * h, a * e - b * d],
        ])
        determinant = a * cofactors[0, 0] + b * cofactors[1, 0] + c * cofactors[2, 0]
    else:
        determinant = float(np.linalg.det(matrix))
    if not abs(determinant) > SINGULAR_RATIO * hadamard:  # also NaN
        return np.full(np.shape(rhs), np.nan)
    if r == 3:
        return (cofactors @ rhs) / determinant
    return np.linalg.solve(matrix, rhs)
