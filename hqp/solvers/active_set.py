r"""The cascade's exact optimum on a guessed active set, and the KKT test that accepts it.

A level QP of the cascade (:class:`~hqp.solvers.level_qp.LevelQP`,
``min 1/2 y'Hy + g'y  s.t.  l <= C y <= u``) is convex, so a point is its
optimum exactly when it passes the KKT test: primal feasibility of every row,
stationarity, and multipliers of the right signs on the active rows. Given a
guess of the active set (from the previous call of the same slot, or from a
backend's approximate answer), :func:`solve_on_active_set` solves the
equality-constrained QP with those rows at their bounds and keeps the answer
only if it passes the test. :class:`ActiveSetMemory` keeps, per cascade slot,
the set that passed last, and lists the guesses to try.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import scipy.optimize
from scipy.linalg import lapack

from hqp.solvers._kernels import active_set_kkt, kkt_solve
from hqp.solvers.level_qp import TIE_BREAK_SLOT, LevelQP, LevelQPResult

Array = npt.NDArray[np.float64]


class ActiveSet:
    """Rows at their upper / lower bound at a slot's optimum.

    Attributes:
        upper: Indices of the rows at their upper bound, shape (k_u,).
        lower: Indices of the rows at their lower bound, shape (k_l,).
        rows: Row count of the QP the set belongs to (a set fits only a QP with as many).
    """

    __slots__ = ("upper", "lower", "rows")

    def __init__(self, upper: Array, lower: Array, rows: int) -> None:
        self.upper, self.lower, self.rows = upper, lower, rows


def widened(low: Array, high: Array, tol: float) -> tuple[Array, Array]:
    """Bounds widened by ``tol * (1 + |bound|)`` (infinite bounds stay infinite)."""
    return low - tol * (1.0 + np.abs(low)), high + tol * (1.0 + np.abs(high))


def within(y: Array, low_ok: Array, high_ok: Array) -> bool:
    """Whether ``low_ok <= y <= high_ok`` row by row."""
    return bool((y <= high_ok).all() and (y >= low_ok).all())


def rows_at_bounds(problem: LevelQP, y: Array, tolerance: float) -> ActiveSet:
    """Rows within ``tolerance * (1 + |C y|)`` of a bound at ``y``."""
    Cy = problem.C @ y
    tol = tolerance * (1.0 + np.abs(Cy))
    return ActiveSet(
        np.flatnonzero(np.abs(Cy - problem.upper) <= tol),
        np.flatnonzero(np.abs(Cy - problem.lower) <= tol),
        problem.C.shape[0],
    )


def rows_of_duals(problem: LevelQP, duals: Array) -> ActiveSet:
    """Rows whose multiplier is clearly nonzero: ``+`` at an upper bound, ``-`` at a lower."""
    threshold = 1e-7 * (1.0 + np.abs(duals).max(initial=0.0))
    return ActiveSet(
        np.flatnonzero(duals > threshold), np.flatnonzero(duals < -threshold), problem.C.shape[0]
    )


def solve_on_active_set(
    problem: LevelQP, active: ActiveSet, center: Array, tol: float, compiled: bool = True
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

    Args:
        problem: The level QP, ``ny`` variables and ``nc`` rows.
        active: The guessed active set.
        center: Where the proximal term pulls, shape (ny,).
        tol: Feasibility tolerance of the KKT test (relative, as
            :func:`widened`).
        compiled: Solve through the compiled kernel (:func:`equality_qp`)
            rather than the reference (:func:`equality_qp_reference`); the
            answers are the same bit for bit.

    Returns:
        The optimum, shape (ny,), or ``None`` when the guess fails the test.
    """
    H, g, C, lower, upper, _ = problem
    if compiled:  # the first solve below, in one kernel call
        status, y, held = active_set_kkt(
            np.ascontiguousarray(H), g, np.ascontiguousarray(C), lower, upper, active.upper,
            active.lower, center, tol, _proximal_weight(H),
        )
        if status == 1:
            return y
        if status < 0 or held <= g.size:
            return None
    fixed = lower == upper
    up = active.upper[~fixed[active.upper]]
    low = active.lower[~fixed[active.lower]]
    equal = np.flatnonzero(fixed)
    solve = equality_qp if compiled else equality_qp_reference
    if not compiled:
        y, ok, _ = solve(problem, up, low, equal, center, tol)
        if ok or y is None or up.size + low.size + equal.size <= g.size:
            return y if ok else None
    gradient = H @ y + g
    C_equal = C[equal]
    signed = np.concatenate([C[up], -C[low], C_equal, -C_equal])
    nu, _ = scipy.optimize.nnls(signed.T, -gradient)
    used = nu > 1e-9 * (1.0 + nu.max(initial=0.0))
    n_up, n_low = up.size, low.size
    y, ok, _ = solve(
        problem, up[used[:n_up]], low[used[n_up : n_up + n_low]], equal, center, tol
    )
    return y if ok else None


def equality_qp(
    problem: LevelQP, up: Array, low: Array, equal: Array, center: Array, tol: float
) -> tuple[Array | None, bool, Array | None]:
    """:func:`equality_qp_reference` through the compiled kernel (the same answer, bit for bit).

    See :func:`hqp.solvers._kernels.kkt_solve`; the arguments and returns
    are the reference's.
    """
    H, g, C, lower, upper, _ = problem
    delta = _proximal_weight(H)
    status, y, mu = kkt_solve(
        np.ascontiguousarray(H), g, np.ascontiguousarray(C), lower, upper, up, low, equal,
        center, tol, delta,
    )
    if status < 0:
        return None, False, None
    return y, status == 1, mu


def _proximal_weight(H: Array) -> float:
    """The reference's proximal weight, as numpy computes it (its trace's summation order)."""
    return 1e-10 * (1.0 + H.trace() / H.shape[0])


def equality_qp_reference(
    problem: LevelQP, up: Array, low: Array, equal: Array, center: Array, tol: float
) -> tuple[Array | None, bool, Array | None]:
    """Solve with rows ``up``/``low``/``equal`` at their bounds; KKT-test it (pure Python).

    Args:
        problem: The level QP.
        up: Rows held at their upper bound.
        low: Rows held at their lower bound.
        equal: Rows whose bounds coincide.
        center: Where the proximal term pulls, shape (ny,).
        tol: Feasibility tolerance of the test.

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
    solution = _refined(kkt, lu, pivots, rhs, solution)
    # The proximal term biases the directions whose only curvature comes
    # through the rows (a slack that a flat direction could remove): one
    # proximal-point step, centred on the answer, removes that bias to
    # order delta^2, and leaves the directions without any curvature at
    # the centre.
    rhs[:ny] = delta * solution[:ny] - g
    again, info = lapack.dgetrs(lu, pivots, rhs)
    if info == 0 and np.isfinite(again).all():
        solution = _refined(kkt, lu, pivots, rhs, again)
    y, mu = solution[:ny], solution[ny:]
    scale = tol * (1.0 + np.abs(g).max(initial=0.0) + np.abs(mu).max(initial=0.0))
    passed = (
        within(C @ y, *widened(lower, upper, tol))
        and not (mu[:n_up] < -scale).any()
        and not (mu[n_up : n_up + n_low] > scale).any()
        and np.abs(H @ y + g + C_w.T @ mu).max(initial=0.0) <= scale
    )
    return y, passed, mu


def _refined(kkt: Array, lu: Array, pivots: Array, rhs: Array, solution: Array) -> Array:
    """One refinement step of ``solution`` against ``kkt`` (factored with the dual term).

    The dual term moves each active row off its bound by 1e-12 |mu|, which
    large multipliers make visible: one step against the system without it
    removes that (and converges at dependent rows).
    """
    correction, info = lapack.dgetrs(lu, pivots, rhs - kkt @ solution)
    if info == 0 and np.isfinite(correction).all():
        return solution + correction
    return solution


class ActiveSetMemory:
    """Per cascade slot, the active set of its last optimum, and the guesses to try.

    Attributes:
        tolerance: Feasibility tolerance of the KKT test (relative, as :func:`widened`).
        compiled: Whether the KKT solves go through the compiled kernel.
    """

    def __init__(self, tolerance: float, compiled: bool = True) -> None:
        self.tolerance = tolerance
        self.compiled = compiled
        self._sets: dict[int, ActiveSet] = {}
        self._packed: tuple[int, Array] | None = None  # packed()'s, while valid

    def clear(self) -> None:
        """Forget every slot's set."""
        self._sets.clear()
        self._packed = None

    def _store(self, slot: int, active: ActiveSet) -> None:
        if self._sets.get(slot) is not active:
            self._sets[slot] = active
            self._packed = None

    def adopt(self, slot: int, source: int) -> None:
        """Keep slot ``source``'s set as ``slot``'s too (it passed the KKT test there)."""
        self._store(slot, self._sets[source])

    def packed(self, levels: int) -> Array:
        """The sets of slots ``0 .. levels - 1`` and the tie-break's, as one array for a kernel.

        Returns:
            int64: per slot (the tie-break last) the row count of its set (-1:
            none); whether it is the tie-break's set object; the offsets of its
            rows at their upper bound, then of those at their lower bound
            (``levels + 2`` each); those rows, upper then lower.
        """
        if self._packed is not None and self._packed[0] == levels:
            return self._packed[1]
        tie = self._sets.get(TIE_BREAK_SLOT)
        sets = [self._sets.get(slot) for slot in range(levels)] + [tie]
        none = np.zeros(0, np.int64)
        uppers = [none if s is None else s.upper for s in sets]
        lowers = [none if s is None else s.lower for s in sets]
        packed = np.concatenate([
            [-1 if s is None else s.rows for s in sets],
            [s is not None and s is tie for s in sets],
            _offsets(uppers),
            _offsets(lowers),
            *uppers,
            *lowers,
        ]).astype(np.int64)
        self._packed = (levels, packed)
        return packed

    def previous(self, slot: int, rows: int) -> list[ActiveSet]:
        """The slot's last set, then the tie-break's (same frozen rows), if they fit ``rows``.

        Among a level's optimal points, the proximal term aims at the one the
        tie-break will pick (``min ||x + Z z||``), so the tie-break's active set
        is a good guess for a level whose optimum is not unique.

        Args:
            slot: The cascade slot (level index, or the tie-break's).
            rows: Row count of the slot's QP now.

        Returns:
            The candidates, in the order to try them (possibly none).
        """
        candidates: list[ActiveSet] = []
        for key in (slot, TIE_BREAK_SLOT):
            active = self._sets.get(key)
            fits = active is not None and active.rows == rows
            if fits and active not in candidates:
                candidates.append(active)
        return candidates

    @staticmethod
    def of_answer(problem: LevelQP, result: LevelQPResult, answer: Array) -> list[ActiveSet]:
        """Guesses from a backend's answer: its multipliers, then rows near a bound.

        The rows near a bound come at growing tolerances (1e-7, 1e-5, 1e-3).
        """
        candidates = []
        if result.duals is not None and result.y is not None:
            candidates.append(rows_of_duals(problem, result.duals))
        candidates += [rows_at_bounds(problem, answer, t) for t in (1e-7, 1e-5, 1e-3)]
        return candidates

    def first_optimal(
        self, slot: int, problem: LevelQP, candidates: list[ActiveSet], center: Array
    ) -> Array | None:
        """The optimum on the first candidate that passes the KKT test (kept for the slot)."""
        for active in candidates:
            y = solve_on_active_set(problem, active, center, self.tolerance, self.compiled)
            if y is not None:
                self._store(slot, active)
                return y
        return None

    def remember(self, slot: int, problem: LevelQP, y: Array) -> None:
        """Keep the rows at a bound at a backend's optimum ``y`` as the slot's set."""
        self._store(slot, rows_at_bounds(problem, y, 10.0 * self.tolerance))


def _offsets(parts: list[Array]) -> Array:
    """Where each of ``parts`` starts and ends laid end to end, shape (len(parts) + 1,)."""
    pointers = np.zeros(len(parts) + 1, np.int64)
    np.cumsum([part.size for part in parts], out=pointers[1:])
    return pointers
