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

import numpy as np
import numpy.typing as npt
import scipy.optimize
from scipy.linalg import lapack

from hqp.exceptions import SolverError
from hqp.solution import Solution, make_solution
from hqp.solvers.level_qp import LevelQP, LevelQPBackend, LevelQPResult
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
                raise ValueError(
                    f"cascade option {name} must be a finite number >= 0, got {value!r}"
                )
        for name in ("reuse_active_set", "polish"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"cascade option {name} must be True or False")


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
        self.low_ok, self.high_ok = _widened(self.low, self.high, self.tol)

    def admits(self, x: Array) -> bool:
        """Whether ``x`` satisfies every frozen row up to the tolerance."""
        return _within(self.D @ x, self.low_ok, self.high_ok) if self.D.shape[0] else True


def _widened(low: Array, high: Array, tol: float) -> tuple[Array, Array]:
    """Bounds widened by ``tol * (1 + |bound|)`` (infinite bounds stay infinite)."""
    return low - tol * (1.0 + np.abs(low)), high + tol * (1.0 + np.abs(high))


def _within(y: Array, low_ok: Array, high_ok: Array) -> bool:
    return bool((y <= high_ok).all() and (y >= low_ok).all())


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


class _ActiveSet:
    """Rows at their upper / lower bound at a slot's last optimum (of ``rows``)."""

    __slots__ = ("upper", "lower", "rows")

    def __init__(self, upper: Array, lower: Array, rows: int) -> None:
        self.upper, self.lower, self.rows = upper, lower, rows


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
        # Per slot: last point in full coordinates and slack (warm starts), and
        # last active set (reuse).
        self._previous: dict[int, tuple[Array, Array]] = {}
        self._active: dict[int, _ActiveSet] = {}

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
        opt = self.options
        n = stack.n
        x = np.zeros(n)
        Z: Array | None = None  # None stands for the identity (nothing frozen yet)
        frozen = _Frozen(n, opt.feasibility_tolerance)
        self._freeze_bounds(stack, frozen)
        stats: dict[str, list[int]] = {
            "backend_qps": [],
            "reused_active_sets": [],
            "polished_answers": [],
            "skipped_levels": [],
        }
        iterations: dict[int, int] = {}

        for k, level in enumerate(stack.levels):
            if not level.tasks:
                continue
            nz = n if Z is None else Z.shape[1]
            if nz == 0:
                stats["skipped_levels"].append(k)
                continue
            # Rows with both bounds infinite stay: a fixed row count keeps the
            # warm-started workspaces' dimensions from one call to the next.
            A, b = level.A, level.b
            C, lower, upper = level.C, level.lower, level.upper
            residual = b - A @ x
            if A.shape[0]:
                AZ = A if Z is None else A @ Z
                null_basis, step = _null_space_step(AZ, residual, opt.rank_tolerance)
                x_try = x + (step if Z is None else Z @ step)
            else:
                AZ, null_basis, x_try = A, None, x
            level_ok = _widened(lower, upper, opt.feasibility_tolerance) if C.shape[0] else None
            if (level_ok is None or _within(C @ x_try, *level_ok)) and frozen.admits(x_try):
                self._previous[k] = (x_try, np.zeros(C.shape[0]))  # the next warm start
            else:
                x_try = self._solve_level_qp(
                    k, x, Z, AZ, residual, C, lower, upper, frozen, stats, iterations
                )
            x = x_try
            if null_basis is not None:
                Z = null_basis if Z is None else Z @ null_basis
            frozen.include(x, opt.freeze_margin)
            if C.shape[0]:
                y = C @ x
                slack = y - np.minimum(np.maximum(y, lower), upper)
                margin = opt.freeze_margin * (1.0 + np.abs(y))
                frozen.add(C, lower + slack - margin, upper + slack + margin)

        x = self._tie_break(x, Z, frozen, stats, iterations)
        elapsed = time.perf_counter() - start
        return make_solution(
            stack,
            x,
            solve_time=elapsed,
            solver=self.name,
            tolerance=opt.residual_tolerance,
            extras={
                **{key: tuple(value) for key, value in stats.items()},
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
        lb, ub = stack.full_bounds()
        rows = np.flatnonzero(np.isfinite(lb) | np.isfinite(ub))
        frozen.add(np.eye(n)[rows], lb[rows], ub[rows])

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
        stats: dict[str, list[int]],
        iterations: dict[int, int],
    ) -> Array:
        """Level ``k``'s QP in ``y = [z; w]``; returns the new full-space point."""
        nz = x.size if Z is None else Z.shape[1]
        mw = C.shape[0]
        DZ = frozen.D if Z is None else frozen.D @ Z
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
            rows[m_d:, :nz] = C if Z is None else C @ Z
            rows[m_d:, nz:] = -np.eye(mw)
            Cx = C @ x
            low = np.concatenate([frozen.low - Dx, lower - Cx])
            high = np.concatenate([frozen.high - Dx, upper - Cx])
            problem = LevelQP(H, g, rows, low, high, None)
        y = self._solve_qp(k, problem, x, Z, mw, stats, iterations)
        z = y[:nz]
        x_new = x + (z if Z is None else Z @ z)
        self._previous[k] = (x_new, y[nz:])
        return x_new

    def _solve_qp(
        self,
        slot: int,
        problem: LevelQP,
        x: Array,
        Z: Array | None,
        mw: int,
        stats: dict[str, list[int]],
        iterations: dict[int, int],
    ) -> Array:
        """Active-set reuse, else the backend (warm-started) and a polish; returns ``y``."""
        if self.options.reuse_active_set:
            y = self._reuse_active_sets(slot, problem, x, Z, mw)
            if y is not None:
                stats["reused_active_sets"].append(slot)
                return y
        problem = problem._replace(y0=self._warm_start(slot, x, Z, mw))
        result = self.backend.solve(slot, problem)
        stats["backend_qps"].append(slot)
        iterations[slot] = result.iterations
        answer = result.y if result.y is not None else result.candidate
        wanted = self.options.polish or result.y is None
        if wanted and answer is not None and np.isfinite(answer).all():
            polished = self._polish(slot, problem, result, answer, x, Z, mw)
            if polished is not None:
                stats["polished_answers"].append(slot)
                return polished
        if result.y is None or not np.isfinite(result.y).all():
            what = f"the QP of level {slot}" if slot != TIE_BREAK_SLOT else "the tie-break QP"
            raise SolverError(
                f"{self.name}: {what} failed with status {result.status!r} "
                f"({problem.g.size} variables, {mw} slacks, {problem.C.shape[0]} rows)",
                level=slot,
                status=result.status,
                solver=self.name,
                partial=x,
            )
        self._active[slot] = self._rows_at_bounds(
            problem, result.y, 10.0 * self.options.feasibility_tolerance
        )
        return result.y

    def _polish(
        self,
        slot: int,
        problem: LevelQP,
        result: LevelQPResult,
        answer: Array,
        x: Array,
        Z: Array | None,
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
        center = self._center(slot, problem, x, Z, mw)
        candidates = []
        if result.duals is not None and result.y is not None:
            duals = result.duals
            threshold = 1e-7 * (1.0 + np.abs(duals).max(initial=0.0))
            candidates.append(
                _ActiveSet(
                    np.flatnonzero(duals > threshold),
                    np.flatnonzero(duals < -threshold),
                    problem.C.shape[0],
                )
            )
        candidates += [self._rows_at_bounds(problem, answer, t) for t in (1e-7, 1e-5, 1e-3)]
        return self._first_optimal(slot, problem, candidates, center)

    def _first_optimal(
        self, slot: int, problem: LevelQP, candidates: list[_ActiveSet], center: Array
    ) -> Array | None:
        """The optimum on the first candidate active set that passes the KKT test.

        The set that passes becomes the slot's guess for its next call.
        """
        for active in candidates:
            y = self._solve_on_active_set(problem, active, center)
            if y is not None:
                self._active[slot] = active
                return y
        return None

    @staticmethod
    def _rows_at_bounds(problem: LevelQP, y: Array, tolerance: float) -> _ActiveSet:
        """Rows within ``tolerance * (1 + |C y|)`` of a bound at ``y``."""
        Cy = problem.C @ y
        tol = tolerance * (1.0 + np.abs(Cy))
        return _ActiveSet(
            np.flatnonzero(np.abs(Cy - problem.upper) <= tol),
            np.flatnonzero(np.abs(Cy - problem.lower) <= tol),
            problem.C.shape[0],
        )

    def _reuse_active_sets(
        self, slot: int, problem: LevelQP, x: Array, Z: Array | None, mw: int
    ) -> Array | None:
        """Try the slot's last active set, then the tie-break's (same frozen rows).

        Among a level's optimal points, the proximal term aims at the one the
        tie-break will pick (``min ||x + Z z||``), so the tie-break's active set
        is a good guess for a level whose optimum is not unique.
        """
        candidates: list[_ActiveSet] = []
        for key in (slot, TIE_BREAK_SLOT):
            active = self._active.get(key)
            fits = active is not None and active.rows == problem.C.shape[0]
            if fits and active not in candidates:
                candidates.append(active)
        if not candidates:
            return None
        return self._first_optimal(slot, problem, candidates, self._center(slot, problem, x, Z, mw))

    @staticmethod
    def _center(slot: int, problem: LevelQP, x: Array, Z: Array | None, mw: int) -> Array:
        """Where the proximal term of an active-set solve pulls: the tie-break's aim."""
        center = np.zeros(problem.g.size)
        if slot != TIE_BREAK_SLOT:
            center[: center.size - mw] = -x if Z is None else -(Z.T @ x)
        return center

    def _solve_on_active_set(
        self, problem: LevelQP, active: _ActiveSet, center: Array
    ) -> Array | None:
        """The QP's optimum if ``active`` is its active set, else ``None``.

        Solves the equality-constrained QP with the active rows at their bounds
        and keeps the answer only if it passes the KKT test of the convex QP:
        primal feasibility of every row, stationarity, and the multipliers'
        signs (>= 0 at an upper bound, <= 0 at a lower; rows whose bounds
        coincide are equalities, always active, of either sign). A proximal
        term ``delta ||y - center||^2`` (``delta`` 1e-10 of the Hessian's scale)
        keeps the KKT matrix regular where the Hessian is singular and picks a
        point of the optimal face; a 1e-12 dual term does the same for
        linearly dependent active rows, and one step of iterative refinement
        against the system without it removes its bias.

        At a degenerate vertex (more active rows than freedom) the multipliers
        are not unique, the regularised ones may have wrong signs, and forcing
        every row onto its bound may not be consistent: non-negative least
        squares then picks sign-consistent multipliers, and the rows they
        use are solved for once more.
        """
        H, g, C, lower, upper, _ = problem
        fixed = lower == upper
        up = active.upper[~fixed[active.upper]]
        low = active.lower[~fixed[active.lower]]
        equal = np.flatnonzero(fixed)
        y, ok, multipliers = self._equality_qp(problem, up, low, equal, center)
        if ok or y is None or up.size + low.size + equal.size <= g.size:
            return y if ok else None
        gradient = H @ y + g
        C_equal = C[equal]
        signed = np.concatenate([C[up], -C[low], C_equal, -C_equal])
        nu, _ = scipy.optimize.nnls(signed.T, -gradient)
        used = nu > 1e-9 * (1.0 + nu.max(initial=0.0))
        n_up, n_low = up.size, low.size
        y, ok, _ = self._equality_qp(
            problem, up[used[:n_up]], low[used[n_up : n_up + n_low]], equal, center
        )
        return y if ok else None

    def _equality_qp(
        self, problem: LevelQP, up: Array, low: Array, equal: Array, center: Array
    ) -> tuple[Array | None, bool, Array | None]:
        """Solve with rows ``up``/``low``/``equal`` at their bounds; KKT-test it.

        Returns:
            ``(y, passed, multipliers)``; ``y`` is ``None`` when the solve failed.
        """
        H, g, C, lower, upper, _ = problem
        n_up, n_low = up.size, low.size
        rows = np.concatenate([up, low, equal])
        ny, na = g.size, rows.size
        C_w = C[rows]
        targets = np.concatenate([upper[up], lower[low], upper[equal]])
        delta = 1e-10 * (1.0 + H.trace() / ny)
        kkt = np.zeros((ny + na, ny + na))
        kkt[:ny, :ny] = H
        kkt[:ny, ny:] = C_w.T
        kkt[ny:, :ny] = C_w
        diagonal = kkt.reshape(-1)[:: ny + na + 1]  # a view
        diagonal[:ny] += delta
        rhs = np.concatenate([delta * center - g, targets])
        regular = kkt.copy()
        regular.reshape(-1)[ny * (ny + na + 1) :: ny + na + 1] -= 1e-12
        lu, pivots, solution, info = lapack.dgesv(regular, rhs)
        if info != 0 or not np.isfinite(solution).all():
            return None, False, None
        # The dual term moves each active row off its bound by 1e-12 |mu|, which
        # large multipliers make visible: one refinement step against the
        # system without it removes that (and converges at dependent rows).
        correction, info = lapack.dgetrs(lu, pivots, rhs - kkt @ solution)
        if info == 0 and np.isfinite(correction).all():
            solution = solution + correction
        y, mu = solution[:ny], solution[ny:]
        tol = self.options.feasibility_tolerance
        scale = tol * (1.0 + np.abs(g).max(initial=0.0) + np.abs(mu).max(initial=0.0))
        passed = (
            _within(C @ y, *_widened(lower, upper, tol))
            and not (mu[:n_up] < -scale).any()
            and not (mu[n_up : n_up + n_low] > scale).any()
            and np.abs(H @ y + g + C_w.T @ mu).max(initial=0.0) <= scale
        )
        return y, passed, mu

    def _warm_start(self, slot: int, x: Array, Z: Array | None, mw: int) -> Array | None:
        """Primal guess from the previous solve of this slot, mapped to this basis.

        The null-space basis may rotate between calls, so the previous point is
        kept in full coordinates and projected: ``z0 = Z^T (x_prev - x)``.
        """
        previous = self._previous.get(slot)
        if previous is None:
            return None
        x_prev, w_prev = previous
        if x_prev.size != x.size:  # another stack's point: no guess
            return None
        z0 = x_prev - x if Z is None else Z.T @ (x_prev - x)
        w0 = w_prev if w_prev.size == mw else np.zeros(mw)
        return np.concatenate([z0, w0])

    def _tie_break(
        self,
        x: Array,
        Z: Array | None,
        frozen: _Frozen,
        stats: dict[str, list[int]],
        iterations: dict[int, int],
    ) -> Array:
        """``min ||x||^2`` over the optimal set of the last level."""
        if Z is not None and Z.shape[1] == 0:
            return x
        x_try = np.zeros_like(x) if Z is None else x - Z @ (Z.T @ x)
        if frozen.admits(x_try):
            self._previous[TIE_BREAK_SLOT] = (x_try, np.zeros(0))
            return x_try
        nz = x.size if Z is None else Z.shape[1]
        DZ = frozen.D if Z is None else frozen.D @ Z
        Dx = frozen.D @ x
        g = x.copy() if Z is None else Z.T @ x
        problem = LevelQP(np.eye(nz), g, DZ, frozen.low - Dx, frozen.high - Dx, None)
        y = self._solve_qp(TIE_BREAK_SLOT, problem, x, Z, 0, stats, iterations)
        x_new = x + (y if Z is None else Z @ y)
        self._previous[TIE_BREAK_SLOT] = (x_new, np.zeros(0))
        return x_new
