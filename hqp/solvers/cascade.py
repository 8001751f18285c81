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

Exact shortcuts avoid most backend calls; each returns the QP's optimum:

* a level whose unconstrained least-squares step (min-norm, in the current
  null space) already satisfies its own inequalities and every frozen
  inequality is optimal as is (its slack is zero);
* a level with no freedom left (``Z`` has no column) is skipped;
* active-set reuse: a QP whose rows are those of the slot's previous call is
  first solved as the equality-constrained QP on the previous active set; the
  answer is kept only if it passes the KKT test (primal feasibility of every
  row, multiplier signs), which makes it the optimum of the convex QP.
  Otherwise the backend solves it, and its answer is polished the same way:
  the exact optimum on the answer's active set, if that passes the test. The
  backend's job is then to find the active set; an approximate answer (or one
  reported as a failure: false infeasibility reports, iteration limits at
  degenerate vertices) still yields the exact optimum.
  ``Solution.extras`` lists which slots went which way.

Small objective regularisation (``regularization``, for backends that need a
positive definite Hessian) applies to the reduced step only; it is never
frozen into the constraints of lower levels, because only the task's own
rows ``A_k`` are frozen (the trap of OpenSoT issue 159).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.linalg import lapack

from hqp.exceptions import SolverError, SolverOptionError
from hqp.solution import Solution, make_solution
from hqp.solvers.active_set import ActiveSetMemory, widened, within
from hqp.solvers.level_qp import TIE_BREAK_SLOT, LevelQP, LevelQPBackend, LevelQPResult
from hqp.stack import Level, Stack

Array = npt.NDArray[np.float64]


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
        reuse_active_set: Try the slot's previous active set (KKT-checked)
            before calling the backend.
        polish: Replace a backend's successful answer by the exact optimum on
            its active set when that passes the KKT test (an answer the
            backend reports as failed is always tried this way).
    """

    rank_tolerance: float = 1e-10
    feasibility_tolerance: float = 1e-8
    freeze_margin: float = 1e-9
    residual_tolerance: float = 1e-6
    regularization: float = 0.0
    reuse_active_set: bool = True
    polish: bool = True

    def __post_init__(self) -> None:
        for name in ("rank_tolerance", "feasibility_tolerance", "freeze_margin",
                     "residual_tolerance", "regularization"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise SolverOptionError(
                    f"cascade option {name} must be a finite number >= 0, got {value!r}"
                )
        for name in ("reuse_active_set", "polish"):
            if not isinstance(getattr(self, name), bool):
                raise SolverOptionError(f"cascade option {name} must be True or False")


class _Frozen:
    """Frozen inequality rows ``low <= D x <= high`` (full coordinates).

    ``low_ok``/``high_ok`` are the bounds widened by the feasibility tolerance,
    kept so that the many feasibility tests are two comparisons each.
    """

    def __init__(self, n: int, tol: float) -> None:
        self.D = np.zeros((0, n))
        self.low = np.zeros(0)
        self.high = np.zeros(0)
        self.tol = tol
        self.low_ok = self.low
        self.high_ok = self.high

    def add(self, D: Array, low: Array, high: Array) -> None:
        if D.shape[0]:
            self.D = np.concatenate([self.D, D])
            self.low = np.concatenate([self.low, low])
            self.high = np.concatenate([self.high, high])
            self._widen()

    def include(self, x: Array, margin: float) -> None:
        """Relax the rows just enough that ``x`` satisfies them with ``margin``.

        A level QP meets the frozen rows only to its tolerance; without this,
        that round-off (about ``eps_abs``) could leave a lower level with an
        empty feasible set once the frozen equalities pin the null space.
        """
        if self.D.shape[0]:
            y = self.D @ x
            pad = margin * (1.0 + np.abs(y))
            np.minimum(self.low, y - pad, out=self.low)
            np.maximum(self.high, y + pad, out=self.high)
            self._widen()

    def _widen(self) -> None:
        self.low_ok, self.high_ok = widened(self.low, self.high, self.tol)

    def admits(self, x: Array) -> bool:
        """Whether ``x`` satisfies every frozen row up to the tolerance."""
        return within(self.D @ x, self.low_ok, self.high_ok) if self.D.shape[0] else True


def _null_space_step(M: Array, r: Array, rtol: float) -> tuple[Array, Array]:
    """Min-norm least-squares step of ``M dz ~ r`` and an orthonormal basis of null(M).

    Args:
        M: Shape (m, nz), m >= 1.
        r: Shape (m,).
        rtol: Relative rank tolerance.

    Returns:
        ``(N, dz)``: ``N`` shape (nz, nz - rank), ``dz`` shape (nz,).
    """
    u, s, vt, info = lapack.dgesdd(M, full_matrices=1)
    if info != 0:  # LAPACK did not converge: numpy's driver as a fallback
        u, s, vt = np.linalg.svd(M, full_matrices=True)
    rank = int(np.count_nonzero(s > rtol * max(1.0, s[0])))
    dz = vt[:rank].T @ ((u[:, :rank].T @ r) / s[:rank])
    return vt[rank:].T, dz


class _Solve:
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
        skipped_levels: Levels skipped for want of freedom.
        iterations: Backend iterations per slot.
    """

    __slots__ = ("x", "Z", "frozen", "backend_qps", "reused_active_sets", "polished_answers",
                 "skipped_levels", "iterations")

    def __init__(self, n: int, feasibility_tolerance: float) -> None:
        self.x = np.zeros(n)
        self.Z: Array | None = None
        self.frozen = _Frozen(n, feasibility_tolerance)
        self.backend_qps: list[int] = []
        self.reused_active_sets: list[int] = []
        self.polished_answers: list[int] = []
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
        """``Z <- Z N``: keep the null space of a level's rows too (``N``: (nz, nz')).."""
        self.Z = basis if self.Z is None else self.Z @ basis

    def extras(self) -> dict[str, Any]:
        """What :attr:`Solution.extras` reports about the solve."""
        return {
            "backend_qps": tuple(self.backend_qps),
            "reused_active_sets": tuple(self.reused_active_sets),
            "polished_answers": tuple(self.polished_answers),
            "skipped_levels": tuple(self.skipped_levels),
            "iterations": self.iterations,
            "null_space_dim": self.dim,
        }


class CascadeSolver:
    """Strict-priority cascade with a pluggable per-level QP backend.

    Attributes:
        name: The solver name reported in :attr:`Solution.solver`.
        backend: Solves each level's reduced QP.
        options: Numerical settings.
        supports_inequalities: ``True``: inequality levels are QPs of the cascade.
    """

    supports_inequalities = True

    def __init__(self, name: str, backend: LevelQPBackend, options: CascadeOptions) -> None:
        self.name = name
        self.backend = backend
        self.options = options
        # Per slot: last point in full coordinates and slack (warm starts), and
        # last active set (reuse).
        self._previous: dict[int, tuple[Array, Array]] = {}
        self._active = ActiveSetMemory(options.feasibility_tolerance)

    def reset(self) -> None:
        """Drop the backend's workspaces, warm-start points and active sets."""
        self.backend.reset()
        self._previous.clear()
        self._active.clear()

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
        run = _Solve(stack.n, self.options.feasibility_tolerance)
        self._freeze_bounds(stack, run.frozen)
        for k, level in enumerate(stack.levels):
            if not level.tasks:
                continue
            if run.dim == 0:
                run.skipped_levels.append(k)
                continue
            self._solve_level(k, level, run)
        x = self._tie_break(run)
        elapsed = time.perf_counter() - start
        return make_solution(
            stack,
            x,
            solve_time=elapsed,
            solver=self.name,
            tolerance=self.options.residual_tolerance,
            extras=run.extras(),
        )

    # -- pieces ---------------------------------------------------------------

    @staticmethod
    def _freeze_bounds(stack: Stack, frozen: _Frozen) -> None:
        """Hard bounds become the first frozen rows (identity rows, finite ones)."""
        if not stack.has_bounds:
            return
        n = stack.n
        lb, ub = stack.full_bounds()
        rows = np.flatnonzero(np.isfinite(lb) | np.isfinite(ub))
        frozen.add(np.eye(n)[rows], lb[rows], ub[rows])

    def _solve_level(self, k: int, level: Level, run: _Solve) -> None:
        """Level ``k``: its optimum over the set of the levels above, then freeze it.

        The closed-form step (min-norm least squares in the null space) is
        kept when it meets the level's and the frozen inequalities (its slack
        is then zero); else the level's QP decides.
        """
        opt = self.options
        x = run.x
        # Rows with both bounds infinite stay: a fixed row count keeps the
        # warm-started workspaces' dimensions from one call to the next.
        A, b = level.A, level.b
        C, lower, upper = level.C, level.lower, level.upper
        residual = b - A @ x
        if A.shape[0]:
            AZ = run.reduce(A)
            null_basis, step = _null_space_step(AZ, residual, opt.rank_tolerance)
            x_try = x + run.lift(step)
        else:
            AZ, null_basis, x_try = A, None, x
        level_ok = widened(lower, upper, opt.feasibility_tolerance) if C.shape[0] else None
        if (level_ok is None or within(C @ x_try, *level_ok)) and run.frozen.admits(x_try):
            self._previous[k] = (x_try, np.zeros(C.shape[0]))  # the next warm start
        else:
            x_try = self._solve_level_qp(k, run, AZ, residual, level)
        run.x = x = x_try
        if null_basis is not None:
            run.restrict(null_basis)
        run.frozen.include(x, opt.freeze_margin)
        if C.shape[0]:
            y = C @ x
            slack = y - np.minimum(np.maximum(y, lower), upper)
            margin = opt.freeze_margin * (1.0 + np.abs(y))
            run.frozen.add(C, lower + slack - margin, upper + slack + margin)

    def _solve_level_qp(
        self, k: int, run: _Solve, AZ: Array, residual: Array, level: Level
    ) -> Array:
        """Level ``k``'s QP in ``y = [z; w]``; returns the new full-space point."""
        x, frozen = run.x, run.frozen
        C, lower, upper = level.C, level.lower, level.upper
        nz, mw = run.dim, C.shape[0]
        DZ = run.reduce(frozen.D)
        Dx = frozen.D @ x
        if mw == 0:  # equality level under frozen inequalities: no slack block
            H = AZ.T @ AZ
            if self.options.regularization:
                H = H + self.options.regularization * np.eye(nz)
            g = -AZ.T @ residual
            problem = LevelQP(H, g, DZ, frozen.low - Dx, frozen.high - Dx, None)
        else:
            H = np.zeros((nz + mw, nz + mw))
            if AZ.shape[0]:
                H[:nz, :nz] = AZ.T @ AZ
            if self.options.regularization:
                H[:nz, :nz] += self.options.regularization * np.eye(nz)
            H[nz:, nz:] = np.eye(mw)
            g = np.zeros(nz + mw)
            if AZ.shape[0]:
                g[:nz] = -AZ.T @ residual
            m_d = DZ.shape[0]
            rows = np.zeros((m_d + mw, nz + mw))
            rows[:m_d, :nz] = DZ
            rows[m_d:, :nz] = run.reduce(C)
            rows[m_d:, nz:] = -np.eye(mw)
            Cx = C @ x
            low = np.concatenate([frozen.low - Dx, lower - Cx])
            high = np.concatenate([frozen.high - Dx, upper - Cx])
            problem = LevelQP(H, g, rows, low, high, None)
        y = self._solve_qp(k, problem, run, mw)
        x_new = x + run.lift(y[:nz])
        self._previous[k] = (x_new, y[nz:])
        return x_new

    def _solve_qp(self, slot: int, problem: LevelQP, run: _Solve, mw: int) -> Array:
        """Active-set reuse, else the backend (warm-started) and a polish; returns ``y``."""
        if self.options.reuse_active_set:
            y = self._reuse_active_sets(slot, problem, run, mw)
            if y is not None:
                run.reused_active_sets.append(slot)
                return y
        problem = problem._replace(y0=self._warm_start(slot, run, mw))
        result = self.backend.solve(slot, problem)
        run.backend_qps.append(slot)
        run.iterations[slot] = result.iterations
        answer = result.y if result.y is not None else result.candidate
        wanted = self.options.polish or result.y is None
        if wanted and answer is not None and np.isfinite(answer).all():
            polished = self._polish(slot, problem, result, answer, run, mw)
            if polished is not None:
                run.polished_answers.append(slot)
                return polished
        if result.y is None or not np.isfinite(result.y).all():
            what = f"the QP of level {slot}" if slot != TIE_BREAK_SLOT else "the tie-break QP"
            raise SolverError(
                f"{self.name}: {what} failed with status {result.status!r} "
                f"({problem.g.size} variables, {mw} slacks, {problem.C.shape[0]} rows)",
                level=slot,
                status=result.status,
                solver=self.name,
                partial=run.x,
            )
        self._active.remember(slot, problem, result.y)
        return result.y

    def _polish(
        self,
        slot: int,
        problem: LevelQP,
        result: LevelQPResult,
        answer: Array,
        run: _Solve,
        mw: int,
    ) -> Array | None:
        """The exact optimum on the active set of the backend's answer, if KKT-optimal.

        The backend's job is then to find the active set: its answer may be
        approximate (first-order methods, ill-conditioned factorisations) or
        even reported as a failure (false infeasibility reports, iteration
        limits at degenerate vertices). Candidate sets come from its
        multipliers when it gives them, then from the rows near a bound at
        growing tolerances; the first that passes the KKT test is kept.
        """
        center = self._center(slot, problem, run, mw)
        candidates = self._active.of_answer(problem, result, answer)
        return self._active.first_optimal(slot, problem, candidates, center)

    def _reuse_active_sets(
        self, slot: int, problem: LevelQP, run: _Solve, mw: int
    ) -> Array | None:
        """Try the slot's last active set, then the tie-break's (KKT-tested)."""
        candidates = self._active.previous(slot, problem.C.shape[0])
        if not candidates:
            return None
        center = self._center(slot, problem, run, mw)
        return self._active.first_optimal(slot, problem, candidates, center)

    @staticmethod
    def _center(slot: int, problem: LevelQP, run: _Solve, mw: int) -> Array:
        """Where the proximal term of an active-set solve pulls: the tie-break's aim."""
        center = np.zeros(problem.g.size)
        if slot != TIE_BREAK_SLOT:
            center[: center.size - mw] = -run.coordinates(run.x)
        return center

    def _warm_start(self, slot: int, run: _Solve, mw: int) -> Array | None:
        """Primal guess from the previous solve of this slot, mapped to this basis.

        The null-space basis may rotate between calls, so the previous point is
        kept in full coordinates and projected: ``z0 = Z^T (x_prev - x)``.
        """
        previous = self._previous.get(slot)
        if previous is None:
            return None
        x_prev, w_prev = previous
        if x_prev.size != run.x.size:  # another stack's point: no guess
            return None
        z0 = run.coordinates(x_prev - run.x)
        w0 = w_prev if w_prev.size == mw else np.zeros(mw)
        return np.concatenate([z0, w0])

    def _tie_break(self, run: _Solve) -> Array:
        """``min ||x||^2`` over the optimal set of the last level."""
        x, frozen = run.x, run.frozen
        if run.Z is not None and run.dim == 0:
            return x
        x_try = run.min_norm_point()
        if frozen.admits(x_try):
            self._previous[TIE_BREAK_SLOT] = (x_try, np.zeros(0))
            return x_try
        Dx = frozen.D @ x
        g = x.copy() if run.Z is None else run.coordinates(x)
        problem = LevelQP(
            np.eye(run.dim), g, run.reduce(frozen.D), frozen.low - Dx, frozen.high - Dx, None
        )
        y = self._solve_qp(TIE_BREAK_SLOT, problem, run, 0)
        x_new = x + run.lift(y)
        self._previous[TIE_BREAK_SLOT] = (x_new, np.zeros(0))
        return x_new
