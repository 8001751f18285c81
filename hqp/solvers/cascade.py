r"""Strict priorities as a cascade of QPs in the null space of frozen equalities.

Level ``k`` solves (Kanoun, Lamiraux, Wieber, T-RO 2011)

.. math:: \min_{x, w} \tfrac12\|A_k x - b_k\|^2 + \tfrac12\|w\|^2
   \quad\text{s.t.}\quad l_k \le C_k x - w \le u_k,\;
   x \in S_{k-1},

where :math:`S_{k-1}` is the optimal set of the levels above. That set is
described exactly by frozen rows: the optimal :math:`A_k x` and slack
:math:`w^*` are unique (the objective is strictly convex in them), so

.. math:: S_k = S_{k-1} \cap \{A_k x = A_k x_k^*\}
   \cap \{l_k + w^* \le C_k x \le u_k + w^*\}.

The frozen equalities are eliminated: ``x = x_k + Z_k z`` with ``Z_k`` an
orthonormal basis of their null space (from the SVD of ``A_k Z_{k-1}``), so
every QP is small, dense and has inequality rows only. The last step is the
tie-break ``min ||x||^2`` over :math:`S_K`.

Two exact shortcuts avoid most QPs:

* a level whose unconstrained least-squares step (min-norm, in the current
  null space) already satisfies its own inequalities and every frozen
  inequality is optimal as is (its slack is zero);
* a level with no freedom left (``Z`` has no column) is skipped.

Small objective regularisation (``regularization``, for backends that need a
positive definite Hessian) applies to the reduced step only; it is never
frozen into the constraints of lower levels, because only the task's own
rows ``A_k`` are frozen (the trap of OpenSoT issue 159).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from hqp.exceptions import SolverError
from hqp.solution import Solution, make_solution
from hqp.solvers.level_qp import LevelQP, LevelQPBackend
from hqp.stack import Stack

Array = npt.NDArray[np.float64]

TIE_BREAK_SLOT = -1


@dataclass(frozen=True)
class CascadeOptions:
    """Numerical settings of the cascade.

    Attributes:
        rank_tolerance: A singular value counts when above
            ``rank_tolerance * max(1, sigma_max)``.
        feasibility_tolerance: Relative constraint violation (per row, times
            ``1 + |C x|``) accepted when a closed-form step is checked against
            the inequalities.
        freeze_margin: Frozen inequality bounds are relaxed by this (relative,
            times ``1 + |C x|``) and so as to contain the point a level QP
            returned, so that its round-off cannot make a lower level
            infeasible.
        residual_tolerance: A level whose residual is at most this counts as met
            (sets :attr:`Solution.status`).
        regularization: Added to the reduced Hessian of each level QP
            (objective only).
    """

    rank_tolerance: float = 1e-10
    feasibility_tolerance: float = 1e-8
    freeze_margin: float = 1e-9
    residual_tolerance: float = 1e-6
    regularization: float = 0.0


class _Frozen:
    """Frozen inequality rows ``low <= D x <= high`` (full coordinates)."""

    def __init__(self, n: int) -> None:
        self.D = np.zeros((0, n))
        self.low = np.zeros(0)
        self.high = np.zeros(0)

    def add(self, D: Array, low: Array, high: Array) -> None:
        if D.shape[0]:
            self.D = np.concatenate([self.D, D])
            self.low = np.concatenate([self.low, low])
            self.high = np.concatenate([self.high, high])

    def include(self, x: Array, margin: float) -> None:
        """Relax the rows just enough that ``x`` satisfies them with ``margin``.

        A level QP meets the frozen rows only to its tolerance; without this,
        that round-off (about ``eps_abs``) could leave a lower level with an
        empty feasible set once the frozen equalities pin the null space.
        """
        if self.D.shape[0]:
            y = self.D @ x
            pad = margin * (1.0 + np.abs(y))
            self.low = np.minimum(self.low, y - pad)
            self.high = np.maximum(self.high, y + pad)

    def stacked(self) -> tuple[Array, Array, Array]:
        return self.D, self.low, self.high


def _within(y: Array, low: Array, high: Array, tol: float) -> bool:
    """Whether ``low <= y <= high`` up to ``tol * (1 + |y|)`` per row."""
    slack = tol * (1.0 + np.abs(y))
    return bool(np.all(y >= low - slack) and np.all(y <= high + slack))


class CascadeSolver:
    """Strict-priority cascade with a pluggable per-level QP backend.

    Attributes:
        name: The solver name reported in :attr:`Solution.solver`.
        backend: Solves each level's reduced QP.
        options: Numerical settings.
    """

    def __init__(self, name: str, backend: LevelQPBackend, options: CascadeOptions) -> None:
        self.name = name
        self.backend = backend
        self.options = options
        # Last point of each slot in full coordinates, and its slack: warm starts.
        self._previous: dict[int, tuple[Array, Array]] = {}

    def reset(self) -> None:
        """Drop the backend's workspaces and the warm-start points."""
        self.backend.reset()
        self._previous.clear()

    def solve(self, stack: Stack) -> Solution:
        """Solve ``stack`` with strict priorities.

        Args:
            stack: The prioritised stack.

        Returns:
            The lexicographic optimum, ties broken by ``min ||x||^2``.

        Raises:
            SolverError: A level's QP failed; ``partial`` holds the best point
                for the levels above it.
        """
        start = time.perf_counter()
        opt = self.options
        n = stack.n
        x = np.zeros(n)
        Z: Array | None = None  # None stands for the identity (nothing frozen yet)
        frozen = _Frozen(n)
        self._freeze_bounds(stack, frozen)
        qp_levels: list[int] = []
        skipped: list[int] = []
        iterations: dict[int, int] = {}

        for k, level in enumerate(stack.levels):
            nz = n if Z is None else Z.shape[1]
            if nz == 0:
                skipped.append(k)
                continue
            A, b = level.A, level.b
            C, lower, upper = self._finite_rows(level.C, level.lower, level.upper)
            D, d_low, d_high = frozen.stacked()

            AZ = A if Z is None else A @ Z
            residual = b - A @ x
            null_basis, step = self._least_squares(AZ, residual, nz)
            x_try = x + (step if Z is None else Z @ step)
            if _within(C @ x_try, lower, upper, opt.feasibility_tolerance) and _within(
                D @ x_try, d_low, d_high, opt.feasibility_tolerance
            ):
                x = x_try
                self._previous[k] = (x, np.zeros(C.shape[0]))
            else:
                x, iterations[k] = self._solve_level_qp(
                    k, x, Z, AZ, residual, C, lower, upper, frozen
                )
                qp_levels.append(k)
            frozen.include(x, opt.freeze_margin)

            if A.shape[0]:
                Z = null_basis if Z is None else Z @ null_basis
            if C.shape[0]:
                y = C @ x
                slack = y - np.clip(y, lower, upper)
                margin = opt.freeze_margin * (1.0 + np.abs(y))
                frozen.add(C, lower + slack - margin, upper + slack + margin)

        x = self._tie_break(x, Z, frozen, qp_levels, iterations)
        elapsed = time.perf_counter() - start
        return make_solution(
            stack,
            x,
            solve_time=elapsed,
            solver=self.name,
            tolerance=opt.residual_tolerance,
            extras={
                "qp_levels": tuple(qp_levels),
                "skipped_levels": tuple(skipped),
                "iterations": iterations,
                "null_space_dim": n if Z is None else Z.shape[1],
            },
        )

    # -- pieces ---------------------------------------------------------------

    @staticmethod
    def _freeze_bounds(stack: Stack, frozen: _Frozen) -> None:
        """Hard bounds become the first frozen rows (identity rows, finite ones)."""
        if not stack.has_bounds:
            return
        n = stack.n
        lb = stack.lb if stack.lb is not None else np.full(n, -np.inf)
        ub = stack.ub if stack.ub is not None else np.full(n, np.inf)
        rows = np.flatnonzero(np.isfinite(lb) | np.isfinite(ub))
        frozen.add(np.eye(n)[rows], lb[rows], ub[rows])

    @staticmethod
    def _finite_rows(C: Array, lower: Array, upper: Array) -> tuple[Array, Array, Array]:
        """Drop rows with both bounds infinite: they can never be violated."""
        keep = np.isfinite(lower) | np.isfinite(upper)
        if keep.all():
            return C, lower, upper
        return C[keep], lower[keep], upper[keep]

    def _least_squares(self, AZ: Array, residual: Array, nz: int) -> tuple[Array, Array]:
        """Min-norm least-squares step and null-space basis of ``AZ``.

        Returns:
            ``(N, dz)``: ``N`` (nz, nz - rank) orthonormal basis of null(AZ),
            ``dz`` (nz,) the min-norm minimiser of ``||AZ dz - residual||``.
        """
        if AZ.shape[0] == 0:
            return np.eye(nz), np.zeros(nz)
        U, s, Vt = np.linalg.svd(AZ, full_matrices=True)
        threshold = self.options.rank_tolerance * max(1.0, s[0] if s.size else 0.0)
        rank = int(np.count_nonzero(s > threshold))
        dz = Vt[:rank].T @ ((U[:, :rank].T @ residual) / s[:rank])
        return Vt[rank:].T, dz

    def _solve_level_qp(
        self,
        k: int,
        x: Array,
        Z: Array | None,
        AZ: Array,
        residual: Array,
        C: Array,
        lower: Array,
        upper: Array,
        frozen: _Frozen,
    ) -> tuple[Array, int]:
        """Level ``k``'s QP in ``y = [z; w]``; returns the new point and iterations."""
        nz = x.size if Z is None else Z.shape[1]
        mw = C.shape[0]
        D, d_low, d_high = frozen.stacked()
        DZ = D if Z is None else D @ Z
        CZ = C if Z is None else C @ Z
        Dx, Cx = D @ x, C @ x

        H = np.zeros((nz + mw, nz + mw))
        H[:nz, :nz] = AZ.T @ AZ
        if self.options.regularization:
            H[:nz, :nz] += self.options.regularization * np.eye(nz)
        H[nz:, nz:] = np.eye(mw)
        g = np.zeros(nz + mw)
        g[:nz] = -AZ.T @ residual
        rows = np.zeros((DZ.shape[0] + mw, nz + mw))
        rows[: DZ.shape[0], :nz] = DZ
        rows[DZ.shape[0] :, :nz] = CZ
        rows[DZ.shape[0] :, nz:] = -np.eye(mw)
        low = np.concatenate([d_low - Dx, lower - Cx])
        high = np.concatenate([d_high - Dx, upper - Cx])

        y0 = self._warm_start(k, x, Z, mw)
        result = self.backend.solve(k, LevelQP(H, g, rows, low, high, y0))
        if result.y is None or not np.all(np.isfinite(result.y)):
            raise SolverError(
                f"{self.name}: the QP of level {k} failed with status {result.status!r} "
                f"(reduced variables {nz}, slacks {mw}, constraint rows {rows.shape[0]})",
                level=k,
                status=result.status,
                solver=self.name,
                partial=x,
            )
        z = result.y[:nz]
        x_new = x + (z if Z is None else Z @ z)
        self._previous[k] = (x_new, result.y[nz:])
        return x_new, result.iterations

    def _warm_start(self, slot: int, x: Array, Z: Array | None, mw: int) -> Array | None:
        """Primal guess from the previous solve of this slot, mapped to this basis.

        The null-space basis may rotate between calls, so the previous point is
        kept in full coordinates and projected: ``z0 = Z^T (x_prev - x)``.
        """
        previous = self._previous.get(slot)
        if previous is None:
            return None
        x_prev, w_prev = previous
        z0 = x_prev - x if Z is None else Z.T @ (x_prev - x)
        w0 = w_prev if w_prev.size == mw else np.zeros(mw)
        return np.concatenate([z0, w0])

    def _tie_break(
        self,
        x: Array,
        Z: Array | None,
        frozen: _Frozen,
        qp_levels: list[int],
        iterations: dict[int, int],
    ) -> Array:
        """``min ||x||^2`` over the optimal set of the last level."""
        if Z is not None and Z.shape[1] == 0:
            return x
        D, d_low, d_high = frozen.stacked()
        x_try = np.zeros_like(x) if Z is None else x - Z @ (Z.T @ x)
        if _within(D @ x_try, d_low, d_high, self.options.feasibility_tolerance):
            self._previous[TIE_BREAK_SLOT] = (x_try, np.zeros(0))
            return x_try
        nz = x.size if Z is None else Z.shape[1]
        DZ = D if Z is None else D @ Z
        Dx = D @ x
        g = x.copy() if Z is None else Z.T @ x
        y0 = self._warm_start(TIE_BREAK_SLOT, x, Z, 0)
        result = self.backend.solve(
            TIE_BREAK_SLOT, LevelQP(np.eye(nz), g, DZ, d_low - Dx, d_high - Dx, y0)
        )
        if result.y is None or not np.all(np.isfinite(result.y)):
            raise SolverError(
                f"{self.name}: the min-norm tie-break QP failed with status {result.status!r}",
                level=TIE_BREAK_SLOT,
                status=result.status,
                solver=self.name,
                partial=x,
            )
        qp_levels.append(TIE_BREAK_SLOT)
        iterations[TIE_BREAK_SLOT] = result.iterations
        x_new = x + (result.y if Z is None else Z @ result.y)
        self._previous[TIE_BREAK_SLOT] = (x_new, np.zeros(0))
        return x_new
