"""Small numeric helpers of the hot path: controllers, dynamics and simulator share them.

At the sizes of one planner iteration (vectors of 3 to 27 entries) a step spends its time
in numpy's per-call overhead, not in the arithmetic, so these do each job in fewer numpy
calls than the usual idiom (``benchmarks/controller_cost.py`` measures the step).
"""

from __future__ import annotations

import numba
import numpy as np
import numpy.typing as npt
from numba import types
from scipy.linalg import lapack

from hqp._compiled import lapack_routine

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


# BLAS and LAPACK for the compiled kernels of the hot path (numba): scipy's Cython bindings,
# called as numpy and scipy call them (the same routine, transposition flags and sizes), so
# that a kernel's products are numpy's bit for bit (the kernels' tests check it).


_dgemv = lapack_routine("blas", "dgemv", 11)
_dgemm = lapack_routine("blas", "dgemm", 13)
_dsyrk = lapack_routine("blas", "dsyrk", 10)
_dposv = lapack_routine("lapack", "dposv", 8)

VECTOR_IN = types.Array(types.float64, 1, "A", readonly=True)
"""A kernel's input vector: any float64 vector (a writable or contiguous one converts)."""
MATRIX_IN = types.Array(types.float64, 2, "A", readonly=True)
"""A kernel's input matrix: any float64 matrix (kernels check the strides they need)."""
BUFFER = types.Array(types.float64, 1, "C")
"""A kernel's contiguous float64 buffer, written in place."""

_NO_TRANSPOSE = ord("N")
_TRANSPOSE = ord("T")
_UPPER = ord("U")
_LOWER = ord("L")


@numba.njit(cache=True)
def _arguments(a: int, b: int, c: int, d: int, e: int, f: int, g: int, h: int) -> np.ndarray:
    """The integer and character arguments of one call, in one int32 array.

    Fortran takes every argument by address: ``arguments[k:].ctypes`` is the ``k``-th. A
    character argument is its code (little-endian: the entry's first byte is the code).
    """
    out = np.empty(8, np.int32)
    out[0], out[1], out[2], out[3], out[4], out[5], out[6], out[7] = a, b, c, d, e, f, g, h
    return out


@numba.njit(cache=True)
def _one_and_zero() -> np.ndarray:
    """``[alpha, beta] = [1, 0]``: the products are plain ``C = A B``."""
    out = np.empty(2)
    out[0], out[1] = 1.0, 0.0
    return out


@numba.njit(cache=True)
def matvec_into(A: np.ndarray, lda: int, rows: int, columns: int, x: np.ndarray,
                y: np.ndarray) -> None:
    """``y = B @ x`` as numpy computes it for a row-major ``B`` (rows, columns) at ``A``.

    ``A`` is memory holding ``B`` row by row with leading dimension ``lda``; ``x``, ``y``
    contiguous. numpy's ``cblas_dgemv(RowMajor, NoTrans, ...)`` is Fortran's ``dgemv('T')``
    on the same memory. Only for ``rows > 1`` and ``columns > 1`` (numpy's other cases are a
    dot product or elementwise).
    """
    # The argument arrays live in locals, alive across the call.
    a = _arguments(_TRANSPOSE, columns, rows, lda, 1, 0, 0, 0)
    scalars = _one_and_zero()
    _dgemv(a.ctypes, a[1:].ctypes, a[2:].ctypes, scalars.ctypes, A.ctypes, a[3:].ctypes,
           x.ctypes, a[4:].ctypes, scalars[1:].ctypes, y.ctypes, a[4:].ctypes)


@numba.njit(cache=True)
def matmul_into(A: np.ndarray, lda: int, B: np.ndarray, ldb: int, rows: int, inner: int,
                columns: int, C: np.ndarray, transposed_b: bool = False) -> None:
    """``C = A @ B`` as numpy computes it for row-major matrices (each dimension > 1).

    ``A`` (rows, inner) and ``C`` (rows, columns, contiguous) as row-major memory; ``B``
    (inner, columns) likewise, or, when ``transposed_b``, the row-major memory of ``B^T``
    (what numpy reads for the transposed view of a C-ordered matrix). numpy's
    ``cblas_dgemm(RowMajor, NoTrans, NoTrans or Trans, ...)`` is Fortran's ``dgemm`` of the
    transposes, ``C^T = B^T A^T``, on the same memory.
    """
    trans_b = _TRANSPOSE if transposed_b else _NO_TRANSPOSE
    a = _arguments(trans_b, _NO_TRANSPOSE, columns, rows, inner, ldb, lda, columns)
    scalars = _one_and_zero()
    _dgemm(a.ctypes, a[1:].ctypes, a[2:].ctypes, a[3:].ctypes, a[4:].ctypes, scalars.ctypes,
           B.ctypes, a[5:].ctypes, A.ctypes, a[6:].ctypes, scalars[1:].ctypes, C.ctypes,
           a[7:].ctypes)


@numba.njit(cache=True)
def gram_into(A: np.ndarray, rows: int, columns: int, C: np.ndarray) -> None:
    """``C = A @ A.T`` as numpy computes it for a C-ordered ``A`` (rows > 1, columns > 1).

    numpy detects a matrix times its own transpose and calls
    ``cblas_dsyrk(RowMajor, Upper, NoTrans)`` (Fortran's ``dsyrk('L', 'T')`` on the same
    memory), then copies the upper triangle to the lower one.
    """
    a = _arguments(_LOWER, _TRANSPOSE, rows, columns, columns, rows, 0, 0)
    scalars = _one_and_zero()
    _dsyrk(a.ctypes, a[1:].ctypes, a[2:].ctypes, a[3:].ctypes, scalars.ctypes, A.ctypes,
           a[4:].ctypes, scalars[1:].ctypes, C.ctypes, a[5:].ctypes)
    for i in range(rows):
        for j in range(i + 1, rows):
            C[j * rows + i] = C[i * rows + j]


@numba.njit(cache=True)
def cholesky_solve_into(factor: np.ndarray, size: int, solution: np.ndarray,
                        columns: int) -> int:
    """LAPACK ``dposv('U')`` in place, as scipy's ``dposv(matrix, rhs)`` calls it.

    ``factor`` holds the symmetric matrix (size, size) on entry (either order) and the
    factor on return, as scipy's copy does; ``solution`` the right-hand sides column by
    column (column-major, what scipy copies ``rhs`` to) on entry, the solution on return.

    Returns:
        LAPACK's ``info`` (0: factored and solved).
    """
    a = _arguments(_UPPER, size, columns, 0, 0, 0, 0, 0)
    _dposv(a.ctypes, a[1:].ctypes, a[2:].ctypes, factor.ctypes, a[1:].ctypes,
           solution.ctypes, a[1:].ctypes, a[3:].ctypes)
    return a[3]


@numba.njit(cache=True)
def well_factored(factor: np.ndarray, matrix: np.ndarray, size: int, ratio: float) -> bool:
    """``min(factor.diagonal().tolist()) ** 2 > ratio * max(matrix.diagonal().tolist())``.

    Python's ``min`` and ``max`` over the lists, NaN included: each keeps its first entry
    until a later one compares smaller (larger).
    """
    smallest, largest = factor[0], matrix[0]
    for i in range(1, size):
        value = factor[i * size + i]
        if value < smallest:
            smallest = value
        value = matrix[i * size + i]
        if value > largest:
            largest = value
    return smallest * smallest > ratio * largest
