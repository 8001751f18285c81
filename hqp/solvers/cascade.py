r"""Strict priorities as a cascade of QPs in the null space of frozen equalities.

Level ``k`` solves (Kanoun, Lamiraux, Wieber, T-RO 2011)

.. math:: \min_{x, w} \tfrac12\|A_k x - b_k\|^2 + \tfrac12\|w\|^2
   \quad\text{s.t.}\quad l_k \le C_k x - w \le u_k,\;
   x \in S_{k-1},

where :math:`S_{k-1}` is the optimal set of the levels above. That set is
described exactly by frozen rows: the optimal :math:`A_k x` and slack
:math:`w^*` are unique (the objective is strictly convex in them), so

.. math:: S_k = S_{k-1} \cap \{A_k x = A_k x_k^*\}
   \cap \{l_k + w^* \le C_k x \le u_k + w^*\},

and a row with :math:`w^*_i \ne 0` holds with equality on :math:`S_k`
(a point of :math:`S_k` off it would violate the row less, so that
:math:`w^*` would not be optimal).

The frozen equalities are eliminated: ``x = x_k + Z_k z`` with ``Z_k`` an
orthonormal basis of their null space (from the SVD of ``A_k Z_{k-1}``), so
every QP is small, dense and has inequality rows only. Three exact
rewritings keep those QPs well posed:

* an inequality row with ``l_i = u_i`` is an equality row of its level (its
  violation is ``|c_i x - l_i|``), eliminated like the others;
* a row whose optimal slack is nonzero is frozen as an equality (eliminated
  too), not as an interval whose width is round-off: such intervals made
  degenerate QPs on which first-order backends stall;
* each level is normalised (its rows and bounds times a power of two, exact)
  so that its largest entry is of order one: every rank and feasibility
  decision is then relative to the level's own scale, and scaling a level's
  rows by any positive factor leaves the solution unchanged.

A level's equality rows enter its QP through their SVD in the current null
space, ``A_k Z = U S V^T``: singular values below ``rank_tolerance`` (times
the level's scale) are dropped, both from the closed-form step and from the
QP's Hessian, so that both paths agree on what the level can move. Rows
certified to have full row rank and a condition number of at most 1e6 (a
triangular factor's norms bound both) take a QR factorisation instead: the
same Hessian ``M^T M``, min-norm step and null space up to round-off, at a
fifth of the cost. The last step is the tie-break ``min ||x||^2`` over
:math:`S_K`.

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
* fallback: a QP that the backend fails on, or whose answer cannot be
  polished, goes to DAQP (a dual active-set method, exact on these small
  dense QPs), then to a fresh proxsuite workspace (proximal, robust where
  DAQP's infeasibility test misfires at degenerate vertices), each answer
  through the same polish. Where the backend failed and a fallback succeeded
  but its answer cannot be polished (a vertex whose active rows are too
  ill-conditioned for the KKT test), the fallback's own answer is taken, as
  it gave it; only if every one fails does the solve raise
  :class:`~hqp.SolverError`.

``Solution.extras`` lists which slots went which way.

The warm path in one call: with the compiled kernels on (and no damping or
regularisation), :meth:`CascadeSolver.solve` first runs the whole solve, every
level, the tie-break and the residuals, in one kernel call
(:class:`~hqp.solvers.warm_path.OneCallPath`), which repeats the steps below
bit for bit. It answers where every QP is settled by a remembered active set;
otherwise it gives up with nothing changed and the steps below run in Python.

Damping (``damping``, per level, off by default) keeps the strict order and
damps each level's own directions: level ``k`` minimises
:math:`r_k(x)^2 + \epsilon_k s_k^2 \|P_k x\|^2`, with :math:`s_k` the largest
entry of its rows and :math:`P_k` the orthogonal projector onto the
directions its equality rows move in the freedom the levels above leave
(``Z V``). Only ``A_k x`` is frozen, so the lower levels keep the same
freedom. Small objective regularisation (``regularization``, for backends
that need a positive definite Hessian) applies to the reduced step only; it
is never frozen into the constraints of lower levels, because only the
task's own rows ``A_k`` are frozen (the trap of OpenSoT issue 159).
"""

from __future__ import annotations

import time

import numpy as np
import numpy.typing as npt

from hqp.exceptions import SolverError
from hqp.solution import Solution, make_solution
from hqp.solvers._kernels import frozen_intervals
from hqp.solvers._step_kernels import inequality_level, min_norm_point
from hqp.solvers.active_set import ActiveSetMemory
from hqp.solvers.cascade_options import (
    CascadeOptions,
    damping_per_level,
)
from hqp.solvers.cascade_state import (
    CascadeRun,
    EqualityStep,
    FrozenRows,
    LevelRows,
    equality_step,
    level_rows,
    null_basis,
    rows_hold,
)
from hqp.solvers.daqp_level import DaqpLevelBackend
from hqp.solvers.level_qp import TIE_BREAK_SLOT, LevelQP, LevelQPBackend, LevelQPResult
from hqp.solvers.proxsuite_backend import ProxsuiteBackend
from hqp.solvers.warm_path import OneCallPath
from hqp.stack import Stack

Array = npt.NDArray[np.float64]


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
        self._active = ActiveSetMemory(options.feasibility_tolerance, options.compiled)
        fallbacks = (DaqpLevelBackend(), ProxsuiteBackend()) if options.fallback else ()
        self._fallbacks = tuple(b for b in fallbacks if b.name != backend.name)
        fused = options.compiled and options.reuse_active_set and not options.regularization
        self._one_call = OneCallPath(name, options, self._active, self._previous) if fused else None
        # The default: no level damped, whatever the stack (the one-call path's case).
        self._undamped = isinstance(options.damping, int | float) and options.damping == 0

    def _damping(self, stack: Stack) -> tuple[float, ...]:
        """One damping value per level of ``stack``."""
        return damping_per_level(self.options.damping, len(stack.levels), self.name)

    def reset(self) -> None:
        """Drop the backend's workspaces, warm-start points and active sets."""
        self.backend.reset()
        self._previous.clear()
        if self._one_call is not None:
            self._one_call.clear()
        self._active.clear()

    def solve(self, stack: Stack) -> Solution:
        """Solve ``stack`` with strict priorities.

        Args:
            stack: The prioritised stack.

        Returns:
            The lexicographic optimum, ties broken by ``min ||x||^2``.

        Raises:
            SolverError: A level's QP failed (backend and fallback); ``partial``
                holds the best point for the levels above it.
            SolverOptionError: ``damping`` has neither one entry nor one per level.
        """
        start = time.perf_counter()
        if self._one_call is not None:
            if self._undamped or not any(self._damping(stack)):
                solution = self._one_call.solve(stack, start)
                if solution is not None:
                    return solution
            self._one_call.flush()
        damping = self._damping(stack)
        run = CascadeRun(stack.n, self.options.feasibility_tolerance, self.options.compiled)
        self._freeze_bounds(stack, run.frozen)
        for k, level in enumerate(stack.levels):
            if not level.tasks:
                continue
            if run.dim == 0:
                run.skipped_levels.append(k)
                continue
            self._solve_level(k, level_rows(level, damping[k], self.options.compiled), run)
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
    def _freeze_bounds(stack: Stack, frozen: FrozenRows) -> None:
        """Hard bounds become the first frozen rows (identity rows, finite ones)."""
        if not stack.has_bounds:
            return
        n = stack.n
        lb, ub = stack.full_bounds()
        rows = np.flatnonzero(np.isfinite(lb) | np.isfinite(ub))
        frozen.add(np.eye(n)[rows], lb[rows], ub[rows])

    def _solve_level(self, k: int, rows: LevelRows, run: CascadeRun) -> None:
        """Level ``k``: its optimum over the set of the levels above, then freeze it.

        The closed-form step (least squares in the null space) is kept when it
        meets the level's and the frozen inequalities (its slack is then
        zero); else the level's QP decides.
        """
        opt = self.options
        x = run.x
        # Rows with both bounds infinite stay: a fixed row count keeps the
        # warm-started workspaces' dimensions from one call to the next.
        A, C, lower, upper = rows.A, rows.C, rows.lower, rows.upper
        if not A.shape[0] and C.shape[0] and opt.compiled and C.flags.c_contiguous:
            frozen = run.frozen
            holds, violated, low, high = inequality_level(
                C, x, lower, upper, frozen.D, frozen.low, frozen.high,
                opt.feasibility_tolerance, opt.freeze_margin,
            )
            if holds:  # the steps below, fused
                self._previous[k] = (x, np.zeros(C.shape[0]))
                self._freeze_rows(C, violated, low, high, run, True)
                return
        if A.shape[0]:
            coordinates = run.coordinates(x) if rows.damping else None
            equalities = equality_step(
                run.reduce(A), rows.b - A @ x, opt.rank_tolerance, rows.damping, coordinates,
                opt.compiled,
            )
            x_try = x + run.lift(equalities.step)
        else:
            equalities, x_try = None, x
        exact = True
        tol = opt.feasibility_tolerance
        level_holds = not C.shape[0] or rows_hold(C, x_try, lower, upper, tol, opt.compiled)
        if level_holds and run.frozen.admits(x_try):
            self._previous[k] = (x_try, np.zeros(C.shape[0]))  # the next warm start
        else:
            x_try, exact = self._solve_level_qp(k, run, equalities, rows)
        run.x = x = x_try
        if equalities is not None:
            run.restrict(equalities.null_basis)
        run.frozen.include(x, opt.freeze_margin)
        if C.shape[0]:
            self._freeze_inequalities(rows, run, exact)

    def _freeze_inequalities(self, rows: LevelRows, run: CascadeRun, exact: bool) -> None:
        """Rows with a nonzero optimal slack become equalities, the others shifted intervals.

        Only an exact answer (closed form, or an active-set solve that passed
        the KKT test) tells a nonzero slack from the backend's tolerance; an
        answer accepted as the backend gave it freezes every row as an interval.
        """
        opt = self.options
        C, lower, upper = rows.C, rows.lower, rows.upper
        if opt.compiled and C.flags.c_contiguous:
            violated, low, high = frozen_intervals(
                C, run.x, lower, upper, opt.feasibility_tolerance, opt.freeze_margin
            )
            self._freeze_rows(C, violated, low, high, run, exact)
            return
        y = C @ run.x
        slack = y - np.minimum(np.maximum(y, lower), upper)
        scale = 1.0 + np.abs(y)
        violated = np.abs(slack) > 10.0 * opt.feasibility_tolerance * scale
        if exact and violated.any() and run.dim:
            run.restrict(null_basis(run.reduce(C[violated]), opt.rank_tolerance))
            kept = ~violated
            C, lower, upper = C[kept], lower[kept], upper[kept]
            slack, scale = slack[kept], scale[kept]
        margin = opt.freeze_margin * scale
        run.frozen.add(C, lower + slack - margin, upper + slack + margin)

    def _freeze_rows(
        self, C: Array, violated: Array, low: Array, high: Array, run: CascadeRun, exact: bool
    ) -> None:
        """Freeze rows ``C`` (:func:`~hqp.solvers._kernels.frozen_intervals`' answer)."""
        if exact and violated.any() and run.dim:
            run.restrict(null_basis(run.reduce(C[violated]), self.options.rank_tolerance))
            kept = ~violated
            C, low, high = C[kept], low[kept], high[kept]
        run.frozen.add(C, low, high)

    def _solve_level_qp(
        self, k: int, run: CascadeRun, equalities: EqualityStep | None, rows: LevelRows
    ) -> tuple[Array, bool]:
        """Level ``k``'s QP in ``y = [z; w]``: the new full-space point, and whether exact."""
        x, frozen = run.x, run.frozen
        C, lower, upper = rows.C, rows.lower, rows.upper
        nz, mw = run.dim, C.shape[0]
        DZ = run.reduce(frozen.D)
        Dx = frozen.D @ x
        H = np.zeros((nz + mw, nz + mw))
        g = np.zeros(nz + mw)
        if equalities is not None and equalities.V.shape[0]:
            V = equalities.V
            H[:nz, :nz] = (V.T * equalities.gain) @ V
            g[:nz] = -V.T @ equalities.target
        if self.options.regularization:
            H[:nz, :nz] += self.options.regularization * np.eye(nz)
        if mw == 0:  # equality level under frozen inequalities: no slack block
            problem = LevelQP(H, g, DZ, frozen.low - Dx, frozen.high - Dx, None)
        else:
            H[nz:, nz:] = np.eye(mw)
            m_d = DZ.shape[0]
            constraint = np.zeros((m_d + mw, nz + mw))
            constraint[:m_d, :nz] = DZ
            constraint[m_d:, :nz] = run.reduce(C)
            constraint[m_d:, nz:] = -np.eye(mw)
            Cx = C @ x
            low = np.concatenate([frozen.low - Dx, lower - Cx])
            high = np.concatenate([frozen.high - Dx, upper - Cx])
            problem = LevelQP(H, g, constraint, low, high, None)
        y, exact = self._solve_qp(k, problem, run, mw)
        x_new = x + run.lift(y[:nz])
        self._previous[k] = (x_new, y[nz:])
        return x_new, exact

    def _solve_qp(
        self, slot: int, problem: LevelQP, run: CascadeRun, mw: int
    ) -> tuple[Array, bool]:
        """Active-set reuse, else the backend (warm-started), a polish and the fallback.

        Returns:
            ``y``, and whether it is exact (KKT-tested on its active set) rather
            than the backend's answer as it is.
        """
        if self.options.reuse_active_set:
            y = self._reuse_active_sets(slot, problem, run, mw)
            if y is not None:
                run.reused_active_sets.append(slot)
                return y, True
        problem = problem._replace(y0=self._warm_start(slot, run, mw))
        result = self.backend.solve(slot, problem)
        run.backend_qps.append(slot)
        run.iterations[slot] = result.iterations
        y = self._polished(slot, problem, result, run, mw)
        if y is not None:
            return y, True
        succeeded = result.y is not None and bool(np.isfinite(result.y).all())
        if not (succeeded and not self.options.polish):
            # The backend failed, or its answer did not pass the KKT test.
            for fallback in self._fallbacks:
                fallback.reset()
                answer = fallback.solve(slot, problem)
                y = self._polished(slot, problem, answer, run, mw, True)
                if y is not None:
                    run.fallback_qps.append(slot)
                    return y, True
                if not succeeded and answer.y is not None and np.isfinite(answer.y).all():
                    # The fallback solved what the backend could not, at a
                    # vertex too ill-conditioned for the polish (active rows
                    # of very different norms): its own answer, as it gave it.
                    run.fallback_qps.append(slot)
                    self._active.remember(slot, problem, answer.y)
                    return answer.y, False
        if succeeded:
            self._active.remember(slot, problem, result.y)
            return result.y, False
        what = f"the QP of level {slot}" if slot != TIE_BREAK_SLOT else "the tie-break QP"
        raise SolverError(
            f"{self.name}: {what} failed with status {result.status!r} "
            f"({problem.g.size} variables, {mw} slacks, {problem.C.shape[0]} rows)"
            + (f"; so did {', '.join(b.name for b in self._fallbacks)}" if self._fallbacks else ""),
            level=slot,
            status=result.status,
            solver=self.name,
            partial=run.x,
        )

    def _polished(
        self,
        slot: int,
        problem: LevelQP,
        result: LevelQPResult,
        run: CascadeRun,
        mw: int,
        always: bool = False,
    ) -> Array | None:
        """A backend's answer made exact on its active set, or ``None``.

        The polish is tried when ``polish`` is on, ``always``, or when the
        backend reported a failure (its candidate point may still reveal the
        active set).
        """
        answer = result.y if result.y is not None else result.candidate
        wanted = self.options.polish or always or result.y is None
        if not (wanted and answer is not None and np.isfinite(answer).all()):
            return None
        polished = self._polish(slot, problem, result, answer, run, mw)
        if polished is not None:
            run.polished_answers.append(slot)
        return polished

    def _polish(
        self,
        slot: int,
        problem: LevelQP,
        result: LevelQPResult,
        answer: Array,
        run: CascadeRun,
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
        self, slot: int, problem: LevelQP, run: CascadeRun, mw: int
    ) -> Array | None:
        """Try the slot's last active set, then the tie-break's (KKT-tested)."""
        candidates = self._active.previous(slot, problem.C.shape[0])
        if not candidates:
            return None
        center = self._center(slot, problem, run, mw)
        return self._active.first_optimal(slot, problem, candidates, center)

    @staticmethod
    def _center(slot: int, problem: LevelQP, run: CascadeRun, mw: int) -> Array:
        """Where the proximal term of an active-set solve pulls: the tie-break's aim."""
        center = np.zeros(problem.g.size)
        if slot != TIE_BREAK_SLOT:
            center[: center.size - mw] = -run.coordinates(run.x)
        return center

    def _warm_start(self, slot: int, run: CascadeRun, mw: int) -> Array | None:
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

    def _tie_break(self, run: CascadeRun) -> Array:
        """``min ||x||^2`` over the optimal set of the last level."""
        x, frozen = run.x, run.frozen
        if run.Z is not None and run.dim == 0:
            return x
        Z = run.Z
        if Z is not None and self.options.compiled and Z.flags.c_contiguous:
            g, x_try, admitted = min_norm_point(
                Z, x, frozen.D, frozen.low, frozen.high, frozen.tol
            )
        else:
            x_try = run.min_norm_point()
            admitted = frozen.admits(x_try)
            g = None
        if admitted:
            self._previous[TIE_BREAK_SLOT] = (x_try, np.zeros(0))
            return x_try
        Dx = frozen.D @ x
        if g is None:
            g = x.copy() if Z is None else run.coordinates(x)
        problem = LevelQP(
            np.eye(run.dim), g, run.reduce(frozen.D), frozen.low - Dx, frozen.high - Dx, None
        )
        y, _ = self._solve_qp(TIE_BREAK_SLOT, problem, run, 0)
        x_new = x + run.lift(y)
        self._previous[TIE_BREAK_SLOT] = (x_new, np.zeros(0))
        return x_new
