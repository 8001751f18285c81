"""Level QPs through any backend of the qpsolvers package (stateless)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt
import proxsuite
import qpsolvers
import scipy.sparse

from hqp.exceptions import SolverOptionError
from hqp.solvers.level_qp import LevelQP, LevelQPBudget, LevelQPResult, qp_budget

Array = npt.NDArray[np.float64]

# Backends that factor the Hessian and need it positive definite.
_NEEDS_DEFINITE = frozenset({"cvxopt", "daqp", "hpipm", "qpalm", "qpswift", "quadprog"})

# Tolerances tight enough for a cascade: a level's optimum becomes a constraint
# of the next ones. First-order methods (osqp, scs) stay looser by nature.
DEFAULT_OPTIONS: dict[str, dict[str, Any]] = {
    "proxqp": {
        "eps_abs": 1e-9,
        "eps_rel": 0.0,
        "check_duality_gap": True,
        "initial_guess": proxsuite.proxqp.InitialGuess.WARM_START,
    },
    "daqp": {"primal_tol": 1e-9},
    "osqp": {"eps_abs": 1e-6, "eps_rel": 1e-6, "raise_error": False},
    "scs": {"eps_abs": 1e-7, "eps_rel": 1e-7},
}

# Each backend's own words for the budget of one QP (qp_budget). First-order
# methods (osqp, scs) take a hundred times more, cheaper iterations; ProxQP
# counts outer iterations, each of a few inner ones.
BUDGET_OPTIONS: dict[str, Callable[[LevelQPBudget], dict[str, Any]]] = {
    "clarabel": lambda b: {"max_iter": b.iterations, "time_limit": b.seconds},
    "daqp": lambda b: {"iter_limit": b.iterations, "time_limit": b.seconds},
    "highs": lambda b: {"time_limit": b.seconds},
    "osqp": lambda b: {"max_iter": 100 * b.iterations, "time_limit": 10 * b.seconds},
    "piqp": lambda b: {"max_iter": b.iterations},
    "proxqp": lambda b: {"max_iter": b.iterations // 10},
    "scs": lambda b: {"max_iters": 100 * b.iterations, "time_limit_secs": 10 * b.seconds},
}


class QpsolversBackend:
    """Each level QP through ``qpsolvers.solve_problem`` with one named backend.

    qpsolvers wants ``G y <= h`` and ``A y = b``: two-sided rows are split,
    rows with ``lower == upper`` become equalities and infinite sides are dropped. The
    previous primal point is passed as ``initvals``; nothing else persists.
    Each QP gets the iteration and time limits of its size
    (:data:`BUDGET_OPTIONS`, :func:`~hqp.solvers.level_qp.qp_budget`) unless
    ``solver_options`` set them.

    Attributes:
        name: ``"qpsolvers:<backend>"``.
        backend: The qpsolvers backend name.
        definite_shift: Added to the Hessian's diagonal (relative to its largest
            entry) for backends that need it positive definite; objective only,
            never frozen.
        solver_options: Passed through to the backend.
    """

    def __init__(self, backend: str, definite_shift: float = 1e-10, **solver_options: Any) -> None:
        if not (isinstance(definite_shift, int | float) and 0 <= definite_shift < 1):
            raise SolverOptionError(
                f"qpsolvers: definite_shift must be in [0, 1), got {definite_shift!r}"
            )
        self.backend = backend
        self.name = f"qpsolvers:{backend}"
        self.definite_shift = definite_shift if backend in _NEEDS_DEFINITE else 0.0
        self.solver_options = {**DEFAULT_OPTIONS.get(backend, {}), **solver_options}
        # Sparse-only backends convert dense input themselves, with a warning.
        self._sparse = backend not in qpsolvers.dense_solvers

    def reset(self) -> None:
        """Nothing persists between calls."""

    def solve(self, slot: int, problem: LevelQP) -> LevelQPResult:
        """Solve ``problem`` (``slot`` is unused: the backend is stateless)."""
        H, g, C, lower, upper, y0 = problem
        if self.definite_shift:
            H = H + self.definite_shift * max(1.0, float(np.abs(np.diag(H)).max())) * np.eye(
                g.size
            )
        equal = np.isfinite(lower) & (lower == upper)
        has_upper = np.isfinite(upper) & ~equal
        has_lower = np.isfinite(lower) & ~equal
        G = np.concatenate([C[has_upper], -C[has_lower]])
        h = np.concatenate([upper[has_upper], -lower[has_lower]])
        A = C[equal] if equal.any() else None
        G_or_none = G if G.shape[0] else None
        if self._sparse:
            H = scipy.sparse.csc_matrix(H)
            G_or_none = None if G_or_none is None else scipy.sparse.csc_matrix(G_or_none)
            A = None if A is None else scipy.sparse.csc_matrix(A)
        qp = qpsolvers.Problem(
            H,
            g,
            G_or_none,
            h if G.shape[0] else None,
            A,
            lower[equal] if equal.any() else None,
        )
        # y = 0 is the cascade's current point: a feasible start when nothing better.
        start = y0 if y0 is not None else np.zeros(g.size)
        budget = BUDGET_OPTIONS.get(self.backend)
        options = self.solver_options
        if budget is not None:
            options = {**budget(qp_budget(g.size, C.shape[0])), **options}
        solution = qpsolvers.solve_problem(qp, solver=self.backend, initvals=start, **options)
        x = solution.x
        finite = x is not None and np.isfinite(x).all()
        if solution.found and finite:
            duals = self._row_duals(solution, equal, has_upper, has_lower)
            return LevelQPResult(x, "found", -1, duals)
        return LevelQPResult(None, "not found", -1, candidate=x if finite else None)

    @staticmethod
    def _row_duals(
        solution: qpsolvers.Solution,
        equal: npt.NDArray[np.bool_],
        has_upper: npt.NDArray[np.bool_],
        has_lower: npt.NDArray[np.bool_],
    ) -> Array | None:
        """Multipliers per original row (``+`` at an upper bound), when the backend gives them.

        ``G`` stacked the upper rows, then the negated lower rows, so a row's
        multiplier is its upper one minus its lower one; rows with ``l == u``
        take the equality multiplier.
        """
        z = None if solution.z is None else np.asarray(solution.z, dtype=float)
        y = None if solution.y is None else np.asarray(solution.y, dtype=float)
        n_upper = int(has_upper.sum())
        n_rows = n_upper + int(has_lower.sum())
        if n_rows and (z is None or z.size != n_rows):
            return None
        if equal.any() and (y is None or y.size != equal.sum()):
            return None
        duals = np.zeros(equal.size)
        if z is not None and z.size:
            duals[has_upper] += z[:n_upper]
            duals[has_lower] -= z[n_upper:]
        if equal.any():
            duals[equal] = y
        return duals if np.isfinite(duals).all() else None
