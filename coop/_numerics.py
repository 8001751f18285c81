"""Small numeric helpers of the hot path: controllers, dynamics and simulator share them.

At the sizes of one planner iteration (vectors of 3 to 27 entries) a step spends its time
in numpy's per-call overhead, not in the arithmetic, so these do each job in fewer numpy
calls than the usual idiom (``benchmarks/controller_cost.py`` measures the step).
"""

from __future__ import annotations

import llvmlite.binding
import numba
import numpy as np
import numpy.typing as npt
from numba import types
from numba.extending import get_cython_function_address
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


# BLAS and LAPACK for the compiled kernels of the hot path (numba): scipy's Cython bindings,
# called as numpy and scipy call them (the same routine, transposition flags and sizes), so
# that a kernel's products are numpy's bit for bit (the kernels' tests check it).


def _routine(
    module: str, name: str, arguments: int, returns: types.Type = types.void
) -> types.ExternalFunction:
    """A scipy Cython BLAS/LAPACK routine (Fortran style: every argument a pointer).

    Bound by symbol name (the address registered with LLVM at import), not as a ctypes
    pointer, so that the kernels that call it can be cached on disk.
    """
    symbol = f"coop_numerics_{name}"
    address = get_cython_function_address(f"scipy.linalg.cython_{module}", name)
    llvmlite.binding.add_symbol(symbol, address)
    return types.ExternalFunction(symbol, returns(*([types.voidptr] * arguments)))


_dgemv = _routine("blas", "dgemv", 11)
_dgemm = _routine("blas", "dgemm", 13)
_dsyrk = _routine("blas", "dsyrk", 10)
_dposv = _routine("lapack", "dposv", 8)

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
def _integer(value: int) -> np.ndarray:
    out = np.empty(1, np.int32)
    out[0] = value
    return out


@numba.njit(cache=True)
def _character(code: int) -> np.ndarray:
    return np.full(1, code, np.uint8)


@numba.njit(cache=True)
def matvec_into(A: np.ndarray, lda: int, rows: int, columns: int, x: np.ndarray,
                y: np.ndarray) -> None:
    """``y = B @ x`` as numpy computes it for a row-major ``B`` (rows, columns) at ``A``.

    ``A`` is 1-D memory holding ``B`` row by row with leading dimension ``lda``; ``x``, ``y``
    contiguous. numpy's ``cblas_dgemv(RowMajor, NoTrans, ...)`` is Fortran's ``dgemv('T')``
    on the same memory. Only for ``rows > 1`` and ``columns > 1`` (numpy's other cases are a
    dot product or elementwise).
    """
    # Every pointer argument lives in a local, alive across the call.
    trans = _character(_TRANSPOSE)
    m, n, ld, one = _integer(columns), _integer(rows), _integer(lda), _integer(1)
    alpha, beta = np.ones(1), np.zeros(1)
    _dgemv(trans.ctypes, m.ctypes, n.ctypes, alpha.ctypes, A.ctypes, ld.ctypes, x.ctypes,
           one.ctypes, beta.ctypes, y.ctypes, one.ctypes)


@numba.njit(cache=True)
def matmul_into(A: np.ndarray, lda: int, B: np.ndarray, ldb: int, rows: int, inner: int,
                columns: int, C: np.ndarray, transposed_b: bool = False) -> None:
    """``C = A @ B`` as numpy computes it for row-major matrices (each dimension > 1).

    ``A`` (rows, inner) and ``C`` (rows, columns, contiguous) as 1-D row-major memory; ``B``
    (inner, columns) likewise, or, when ``transposed_b``, the row-major memory of ``B^T``
    (what numpy reads for the transposed view of a C-ordered matrix). numpy's
    ``cblas_dgemm(RowMajor, NoTrans, NoTrans or Trans, ...)`` is Fortran's ``dgemm`` of the
    transposes, ``C^T = B^T A^T``, on the same memory.
    """
    trans_a = _character(_NO_TRANSPOSE)
    trans_b = _character(_TRANSPOSE if transposed_b else _NO_TRANSPOSE)
    m, n, k = _integer(columns), _integer(rows), _integer(inner)
    ld_a, ld_b, ld_c = _integer(lda), _integer(ldb), _integer(columns)
    alpha, beta = np.ones(1), np.zeros(1)
    _dgemm(trans_b.ctypes, trans_a.ctypes, m.ctypes, n.ctypes, k.ctypes, alpha.ctypes,
           B.ctypes, ld_b.ctypes, A.ctypes, ld_a.ctypes, beta.ctypes, C.ctypes, ld_c.ctypes)


@numba.njit(cache=True)
def gram_into(A: np.ndarray, rows: int, columns: int, C: np.ndarray) -> None:
    """``C = A @ A.T`` as numpy computes it for a C-ordered ``A`` (rows > 1, columns > 1).

    numpy detects a matrix times its own transpose and calls
    ``cblas_dsyrk(RowMajor, Upper, NoTrans)`` (Fortran's ``dsyrk('L', 'T')`` on the same
    memory), then copies the upper triangle to the lower one.
    """
    uplo, trans = _character(_LOWER), _character(_TRANSPOSE)
    n, k, ld_a, ld_c = _integer(rows), _integer(columns), _integer(columns), _integer(rows)
    alpha, beta = np.ones(1), np.zeros(1)
    _dsyrk(uplo.ctypes, trans.ctypes, n.ctypes, k.ctypes, alpha.ctypes, A.ctypes, ld_a.ctypes,
           beta.ctypes, C.ctypes, ld_c.ctypes)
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
    uplo = _character(_UPPER)
    n, k, info = _integer(size), _integer(columns), _integer(0)
    _dposv(uplo.ctypes, n.ctypes, k.ctypes, factor.ctypes, n.ctypes, solution.ctypes,
           n.ctypes, info.ctypes)
    return info[0]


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
