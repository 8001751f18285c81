"""Level QPs on persistent, warm-started proxsuite dense workspaces."""

from __future__ import annotations

import time

import numpy as np
import proxsuite

from hqp.exceptions import SolverOptionError
from hqp.solvers.level_qp import LevelQP, LevelQPResult, qp_budget

_PQ = proxsuite.proxqp

# The cascade's QPs are feasible by construction (the current point is), so a
# "closest primal feasible" answer is the solution itself.
_SOLVED = (_PQ.PROXQP_SOLVED, _PQ.PROXQP_SOLVED_CLOSEST_PRIMAL_FEASIBLE)


class ProxsuiteBackend:
    """One ``proxsuite.proxqp.dense.QP`` per cascade slot, kept between calls.

    A slot whose dimensions are unchanged is ``update()``-d and warm-started
    from the cascade's primal guess and the slot's previous multipliers (the
    rows keep their meaning between calls even when the reduced basis
    rotates); a slot whose dimensions change is rebuilt. Each QP must also
    close its duality gap: small primal and dual residuals alone let a warm
    start stop at a wrong active set.

    A solve that does not converge is retried on a fresh workspace from
    ``y = 0`` (the current point, which the cascade keeps feasible): first as
    is; then with proxsuite's closest-feasible mode, because its approximate
    infeasibility test misfires on degenerate, row-dependent problems
    (proxsuite issue 445) while that mode itself can stall on others; last
    with a 100x looser tolerance. ``LevelQPResult.status`` is the answer's.

    Each QP has a budget sized to it
    (:func:`~hqp.solvers.level_qp.qp_budget`): a tenth of the budget's
    iterations as outer iterations (or ``max_iter``), 50 inner ones per outer
    iteration, and no retry starts once the budget's time is spent. (The QPs
    of the paper-shaped stacks take at most 16 inner and 13 outer
    iterations.) The cascade's data are normalised per level, so
    the absolute ``eps_abs`` is relative to the level's scale.

    Attributes:
        name: ``"proxsuite"``.
        eps_abs: Absolute tolerance of each QP (primal, dual residuals and gap).
        max_iter: Outer-iteration limit of each QP, or ``None`` for the budget's.
    """

    name = "proxsuite"

    def __init__(self, eps_abs: float = 1e-9, max_iter: int | None = None) -> None:
        real = int | float | np.integer | np.floating
        if not (isinstance(eps_abs, real) and not isinstance(eps_abs, bool) and 0 < eps_abs < 1):
            raise SolverOptionError(f"proxsuite: eps_abs must be in (0, 1), got {eps_abs!r}")
        if max_iter is not None and not (
            isinstance(max_iter, int | np.integer)
            and not isinstance(max_iter, bool)
            and max_iter >= 1
        ):
            raise SolverOptionError(
                f"proxsuite: max_iter must be an integer >= 1, got {max_iter!r}"
            )
        self.eps_abs = float(eps_abs)
        self.max_iter = None if max_iter is None else int(max_iter)
        self._workspaces: dict[int, _PQ.dense.QP] = {}
        # (eps_abs, closest-feasible mode) of the fresh attempts, in order.
        eps = self.eps_abs
        self._fallbacks = ((eps, False), (eps, True), (100.0 * eps, False))

    def reset(self) -> None:
        """Drop every workspace."""
        self._workspaces.clear()

    def _new_workspace(
        self, ny: int, nc: int, eps_abs: float, closest_feasible: bool
    ) -> _PQ.dense.QP:
        qp = _PQ.dense.QP(ny, 0, nc)
        settings = qp.settings
        settings.eps_abs = eps_abs
        settings.eps_rel = 0.0
        budget = qp_budget(ny, nc)
        settings.max_iter = budget.iterations // 10 if self.max_iter is None else self.max_iter
        settings.max_iter_in = 50
        settings.verbose = False
        settings.compute_timings = False
        settings.check_duality_gap = True
        settings.eps_duality_gap_abs = eps_abs
        settings.eps_duality_gap_rel = 0.0
        settings.primal_infeasibility_solving = closest_feasible
        # The default infeasibility test (1e-4) misfires on these feasible QPs.
        settings.eps_primal_inf = 1e-12
        settings.eps_dual_inf = 1e-12
        # No equality rows: the default equality-constrained guess misreports
        # feasible problems as infeasible; y = 0 is always feasible here.
        settings.initial_guess = _PQ.InitialGuess.WARM_START
        return qp

    def solve(self, slot: int, problem: LevelQP) -> LevelQPResult:
        """Solve ``problem`` on slot ``slot``'s workspace."""
        H, g, C, lower, upper, y0 = problem
        ny, nc = g.size, C.shape[0]
        deadline = time.perf_counter() + qp_budget(ny, nc).seconds
        qp = self._workspaces.get(slot)
        if qp is not None and qp.model.dim == ny and qp.model.n_in == nc:
            qp.update(H, g, None, None, C, lower, upper)
            qp.solve(y0 if y0 is not None and y0.size == ny else qp.results.x, None, qp.results.z)
            if qp.results.info.status in _SOLVED:
                return self._result(qp)
        for eps_abs, closest_feasible in self._fallbacks:
            qp = self._new_workspace(ny, nc, eps_abs, closest_feasible)
            qp.init(H, g, None, None, C, lower, upper)
            qp.solve(np.zeros(ny), None, np.zeros(nc))
            if qp.results.info.status in _SOLVED or time.perf_counter() > deadline:
                break
        result = self._result(qp)
        # The kept workspace warm-starts the next calls with the nominal settings.
        settings = qp.settings
        settings.eps_abs = settings.eps_duality_gap_abs = self.eps_abs
        settings.primal_infeasibility_solving = False
        self._workspaces[slot] = qp
        return result

    @staticmethod
    def _result(qp: _PQ.dense.QP) -> LevelQPResult:
        info = qp.results.info
        if info.status not in _SOLVED:
            return LevelQPResult(None, info.status, info.iter, candidate=qp.results.x.copy())
        return LevelQPResult(qp.results.x.copy(), info.status, info.iter, qp.results.z.copy())
