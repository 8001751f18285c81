"""What the cascade carries from level to level: frozen rows, the null space, each level's rows.

Split from :mod:`hqp.solvers.cascade` (whose docstring gives the method): the
frozen inequality rows (:class:`FrozenRows`), a level's normalised rows
(:func:`level_rows`), its equality step through the SVD in the current null
space (:func:`equality_step`) and the per-call state (:class:`CascadeRun`).
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt
from scipy.linalg import lapack

from hqp.solution import norm
from hqp.solvers._kernels import include_point, level_scale, rows_admit, svd_step
from hqp.solvers._step_kernels import QR_CONDITION_LIMIT, QR_WORKSPACE, qr_step
from hqp.solvers.active_set import widened, within
from hqp.solvers.cascade_options import SCALE_WINDOW
from hqp.stack import Level

Array = npt.NDArray[np.float64]


class FrozenRows:
    """Frozen inequality rows ``low <= D x <= high`` (full coordinates).

    On the pure-Python path (``compiled`` false), ``low_ok``/``high_ok`` are
    the bounds widened by the feasibility tolerance, kept so that the many
    feasibility tests are two comparisons each; the compiled kernels widen
    each bound as they test it, with the same arithmetic.
    """

    def __init__(self, n: int, tol: float, compiled: bool = True) -> None:
        self.D = np.zeros((0, n))
        self.low = np.zeros(0)
        self.high = np.zeros(0)
        self.tol = tol
        self.compiled = compiled
        self.low_ok = self.low
        self.high_ok = self.high

    def add(self, D: Array, low: Array, high: Array) -> None:
        """Append the rows ``low <= D x <= high`` (``D``: shape (m, n))."""
        if D.shape[0]:
            self.D = np.concatenate([self.D, D])
            self.low = np.concatenate([self.low, low])
            self.high = np.concatenate([self.high, high])
            if not self.compiled:
                self._widen()

    def include(self, x: Array, margin: float) -> None:
        """Relax the rows just enough that ``x`` satisfies them with ``margin``.

        A level QP meets the frozen rows only to its tolerance; without this,
        that round-off (about ``eps_abs``) could leave a lower level with an
        empty feasible set once the frozen equalities pin the null space.
        """
        if self.D.shape[0] and self.compiled:
            include_point(self.D, x, self.low, self.high, margin)
        elif self.D.shape[0]:
            y = self.D @ x
            pad = margin * (1.0 + np.abs(y))
            np.minimum(self.low, y - pad, out=self.low)
            np.maximum(self.high, y + pad, out=self.high)
            self._widen()

    def _widen(self) -> None:
        self.low_ok, self.high_ok = widened(self.low, self.high, self.tol)

    def admits(self, x: Array) -> bool:
        """Whether ``x`` satisfies every frozen row up to the tolerance."""
        if not self.D.shape[0]:
            return True
        if self.compiled:
            return rows_admit(self.D, x, self.low, self.high, self.tol)
        return within(self.D @ x, self.low_ok, self.high_ok)


def rows_hold(C: Array, x: Array, lower: Array, upper: Array, tol: float, compiled: bool) -> bool:
    """Whether ``lower <= C x <= upper`` holds up to ``tol`` (relative, as ``widened``).

    The compiled kernel takes C-contiguous rows (numpy's product on them is
    what it repeats bit for bit); other layouts take the numpy path.
    """
    if compiled and C.flags.c_contiguous:
        return rows_admit(C, x, lower, upper, tol)
    return within(C @ x, *widened(lower, upper, tol))


class LevelRows(NamedTuple):
    """A level's rows as the cascade uses them: normalised, fixed rows moved to ``A``.

    Attributes:
        A: Equality rows, then the inequality rows with ``l = u``, shape (m_eq, n).
        b: Their targets, shape (m_eq,).
        C: The other inequality rows, shape (m_in, n).
        lower: Their lower bounds, shape (m_in,).
        upper: Their upper bounds, shape (m_in,).
        damping: The damping weight ``epsilon_k s_k^2`` in these units.
    """

    A: Array
    b: Array
    C: Array
    lower: Array
    upper: Array
    damping: float


def level_rows(level: Level, damping: float, compiled: bool = True) -> LevelRows:
    """The level's rows normalised by a power of two (exact), ``l = u`` rows as equalities.

    ``compiled``: the scale and the ``l = u`` test in one kernel call (the same values).
    """
    A, b, C, lower, upper = level.A, level.b, level.C, level.lower, level.upper
    if compiled:
        size, has_fixed = level_scale(A, C, lower, upper)
        if has_fixed:
            fixed = lower == upper
            free = ~fixed
            A = np.concatenate([A, C[fixed]])
            b = np.concatenate([b, lower[fixed]])
            C, lower, upper = C[free], lower[free], upper[free]
        return _normalised(A, b, C, lower, upper, damping, size)
    if C.shape[0]:
        fixed = lower == upper
        if fixed.any():
            free = ~fixed
            A = np.concatenate([A, C[fixed]])
            b = np.concatenate([b, lower[fixed]])
            C, lower, upper = C[free], lower[free], upper[free]
    size = max(
        float(np.abs(A).max()) if A.size else 0.0, float(np.abs(C).max()) if C.size else 0.0
    )
    return _normalised(A, b, C, lower, upper, damping, size)


def _normalised(
    A: Array, b: Array, C: Array, lower: Array, upper: Array, damping: float, size: float
) -> LevelRows:
    """The rows times the power of two that brings ``size`` into [1/2, 1), if outside the window."""
    if size > 0.0 and not (SCALE_WINDOW[0] <= size <= SCALE_WINDOW[1]):
        factor = math.ldexp(1.0, -math.frexp(size)[1])  # size * factor in [1/2, 1)
        A, b, C = A * factor, b * factor, C * factor
        lower, upper = lower * factor, upper * factor
        size *= factor
    return LevelRows(A, b, C, lower, upper, damping * size * size)


class EqualityStep(NamedTuple):
    """A level's equality rows ``M`` in the current null space: their QP terms, step, null space.

    Through the SVD ``M = U S V^T`` in general; through a QR factorisation
    where ``M`` has full row rank, certified (:func:`full_rank_step`): then
    ``V = M``, ``gain = 1``, ``target = residual``, the same Hessian
    ``M^T M`` and linear cost ``-M^T residual``.

    Attributes:
        V: The rows of ``V^T`` kept (singular values above the rank tolerance),
            shape (r, nz), or ``M``.
        gain: ``S^2 + damping``, shape (r,): the reduced Hessian is
            ``V^T diag(gain) V``.
        target: ``S U^T residual - damping V Z^T x``, shape (r,): the linear
            cost is ``-V^T target``.
        null_basis: Orthonormal basis of the null space of the kept rows,
            shape (nz, nz - r).
        step: The closed-form step: the min-norm least-squares solution of
            ``M dz = residual`` on the kept directions, shape (nz,).
    """

    V: Array
    gain: Array
    target: Array
    null_basis: Array
    step: Array


def equality_step(
    M: Array,
    residual: Array,
    rtol: float,
    damping: float,
    coordinates: Array | None,
    compiled: bool = True,
) -> EqualityStep:
    """Damped least-squares step of ``M dz ~ residual`` and the null space it leaves.

    Args:
        M: The level's equality rows in reduced coordinates, shape (m, nz), m >= 1.
        residual: ``b - A x``, shape (m,).
        rtol: Relative rank tolerance.
        damping: ``epsilon_k s_k^2`` (0: the min-norm least-squares step).
        coordinates: ``Z^T x``, shape (nz,), when ``damping`` is nonzero.
        compiled: Without damping, the whole step in one kernel call
            (:func:`~hqp.solvers._step_kernels.qr_step`, else
            :func:`~hqp.solvers._kernels.svd_step`; the same values).

    Without damping, rows of certified full rank take the QR factorisation
    (:func:`full_rank_step`), the others the SVD (:func:`svd_equality_step`).
    """
    if not damping:
        qr = full_rank_step(M, residual, rtol, compiled)
        if qr is not None:
            return qr
    if compiled and not damping:
        try:
            return EqualityStep(*svd_step(M, residual, rtol))
        except np.linalg.LinAlgError:  # the SVD did not converge: the path below
            pass
    return svd_equality_step(M, residual, rtol, damping, coordinates)


def svd_equality_step(
    M: Array, residual: Array, rtol: float, damping: float, coordinates: Array | None
) -> EqualityStep:
    """:func:`equality_step` through the SVD ``M = U S V^T`` (pure Python, any rank, damped).

    Singular values at most ``rtol max(1, sigma_max)`` are dropped.
    """
    u, s, vt, info = lapack.dgesdd(M, full_matrices=1)
    if info != 0:  # LAPACK did not converge: numpy's driver as a fallback
        u, s, vt = np.linalg.svd(M, full_matrices=True)
    rank = int(np.count_nonzero(s > rtol * max(1.0, s[0]))) if s.size else 0
    V = vt[:rank]
    target = s[:rank] * (u[:, :rank].T @ residual)
    gain = s[:rank] * s[:rank]
    if damping:
        gain = gain + damping
        target = target - damping * (V @ coordinates)
    return EqualityStep(V, gain, target, vt[rank:].T, V.T @ (target / gain))


def full_rank_step(
    M: Array, residual: Array, rtol: float, compiled: bool = True
) -> EqualityStep | None:
    """The equality step through a QR factorisation, where ``M`` certifiably has full row rank.

    ``M^T = Q R`` (``Q`` square, orthogonal; ``R_1 = R[:m]`` upper triangular):
    the singular values of ``M`` are those of ``R_1``, which lie in
    ``[1 / ||R_1^{-1}||_F, ||R_1||_F]``, so ``1 / ||R_1^{-1}||_F > rtol
    max(1, ||R_1||_F)`` certifies that the SVD would keep every one of them
    (:func:`equality_step`'s rank test); ``||R_1||_F ||R_1^{-1}||_F <=``
    :data:`~hqp.solvers._step_kernels.QR_CONDITION_LIMIT` bounds the condition
    number, so that the two differ by round-off only. Then the min-norm step is
    ``Q_1 R_1^{-T} residual``, the null space ``Q[:, m:]``, and the level's
    Hessian ``M^T M``: what the SVD gives, without it (about five times
    cheaper on the paper's levels).

    Args:
        M: The level's equality rows in reduced coordinates, shape (m, nz).
        residual: ``b - A x``, shape (m,).
        rtol: Relative rank tolerance.
        compiled: Through the kernel (:func:`~hqp.solvers._step_kernels.qr_step`,
            the same values).

    Returns:
        The step (``V = M`` in column-major order, ``gain = 1``, ``target =
        residual``), or ``None`` where the test does not certify full rank
        and a condition number within the limit (more rows than freedom,
        dependent, nearly dependent or ill-conditioned rows).
    """
    m, nz = M.shape
    if m > nz or m == 0:
        return None
    if compiled:
        certified, *step = qr_step(np.ascontiguousarray(M), residual, rtol)
        return EqualityStep(*step) if certified else None
    lwork = QR_WORKSPACE * nz
    qr, tau, _, info = lapack.dgeqrf(M.T, lwork=lwork)
    if info != 0:
        return None
    R = np.asfortranarray(np.triu(qr[:m]))
    inverse, info = lapack.dtrtri(R)
    if info != 0:
        return None
    largest, inverse_norm = norm(R.ravel(order="F")), norm(inverse.ravel(order="F"))
    if not 1.0 / inverse_norm > rtol * max(1.0, largest):
        return None
    if not largest * inverse_norm <= QR_CONDITION_LIMIT:
        return None
    w, info = lapack.dtrtrs(R, residual, lower=0, trans=1)
    if info != 0:
        return None
    q = np.zeros((nz, nz), order="F")
    q[:, :m] = qr
    Q, _, info = lapack.dorgqr(q, tau, lwork=lwork)
    if info != 0:
        return None
    return EqualityStep(
        np.asfortranarray(M), np.ones(m), residual.copy(), np.ascontiguousarray(Q[:, m:]),
        Q[:, :m] @ w,
    )


def null_basis(M: Array, rtol: float) -> Array:
    """Orthonormal basis of the null space of ``M`` (shape (m, nz)), shape (nz, nz - rank)."""
    _, s, vt = np.linalg.svd(M, full_matrices=True)
    rank = int(np.count_nonzero(s > rtol * max(1.0, s[0]))) if s.size else 0
    return vt[rank:].T


class CascadeRun:
    """What one call of :meth:`CascadeSolver.solve` carries from level to level.

    The point is ``x + Z z`` over the optimal set of the levels so far. ``Z``
    starts as ``None``, which stands for the identity (nothing frozen yet):
    the methods below apply it, so that the first level skips products with
    ``I``.

    Attributes:
        x: Current point, full coordinates, shape (n,).
        Z: Orthonormal basis of the frozen equalities' null space, shape
            (n, nz), or ``None`` for the identity.
        frozen: The frozen inequality rows.
        backend_qps: Slots whose QP went to the backend, in order.
        reused_active_sets: Slots solved on their previous active set.
        polished_answers: Slots whose backend answer was polished.
        fallback_qps: Slots whose QP the backend failed on and a fallback solved.
        skipped_levels: Levels skipped for want of freedom.
        iterations: Backend iterations per slot.
    """

    __slots__ = ("x", "Z", "frozen", "backend_qps", "reused_active_sets", "polished_answers",
                 "fallback_qps", "skipped_levels", "iterations")

    def __init__(self, n: int, feasibility_tolerance: float, compiled: bool = True) -> None:
        self.x = np.zeros(n)
        self.Z: Array | None = None
        self.frozen = FrozenRows(n, feasibility_tolerance, compiled)
        self.backend_qps: list[int] = []
        self.reused_active_sets: list[int] = []
        self.polished_answers: list[int] = []
        self.fallback_qps: list[int] = []
        self.skipped_levels: list[int] = []
        self.iterations: dict[int, int] = {}

    @property
    def dim(self) -> int:
        """``nz``, the freedom left."""
        return self.x.size if self.Z is None else self.Z.shape[1]

    def reduce(self, M: Array) -> Array:
        """``M Z``: rows ``M`` (shape (m, n)) in the reduced coordinates, shape (m, nz)."""
        return M if self.Z is None else M @ self.Z

    def lift(self, z: Array) -> Array:
        """``Z z``: a reduced step (shape (nz,)) in full coordinates, shape (n,)."""
        return z if self.Z is None else self.Z @ z

    def coordinates(self, x: Array) -> Array:
        """``Z^T x``: a full vector's reduced coordinates, shape (nz,)."""
        return x if self.Z is None else self.Z.T @ x

    def min_norm_point(self) -> Array:
        """``x - Z Z^T x``: the smallest point of ``x + range(Z)``."""
        return np.zeros_like(self.x) if self.Z is None else self.x - self.Z @ (self.Z.T @ self.x)

    def restrict(self, basis: Array) -> None:
        """``Z <- Z N``: keep the null space of a level's rows too (``N``: (nz, nz'))."""
        self.Z = basis if self.Z is None else self.Z @ basis

    def extras(self) -> dict[str, Any]:
        """What :attr:`Solution.extras` reports about the solve."""
        return {
            "backend_qps": tuple(self.backend_qps),
            "reused_active_sets": tuple(self.reused_active_sets),
            "polished_answers": tuple(self.polished_answers),
            "fallback_qps": tuple(self.fallback_qps),
            "skipped_levels": tuple(self.skipped_levels),
            "iterations": self.iterations,
            "null_space_dim": self.dim,
        }
