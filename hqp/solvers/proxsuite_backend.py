"""Level QPs on persistent, warm-started proxsuite dense workspaces."""

from __future__ import annotations

import numpy as np
import proxsuite

from hqp.solvers.level_qp import LevelQP, LevelQPResult

_PQ = proxsuite.proxqp

# The cascade's QPs are feasible by construction (the current point is), so
# proxsuite's "closest primal feasible" answer is the solution itself: it comes
# back when proxsuite's approximate infeasibility test misfires on degenerate,
# row-dependent problems (proxsuite issue 445), which it does often here.
_SOLVED = (_PQ.PROXQP_SOLVED, _PQ.PROXQP_SOLVED_CLOSEST_PRIMAL_FEASIBLE)


class ProxsuiteBackend:
    """One ``proxsuite.proxqp.dense.QP`` per cascade slot, kept between calls.

    A slot whose dimensions are unchanged is ``update()``-d and warm-started
    from the cascade's primal guess and the slot's previous inequality duals
    (the rows keep their meaning between calls even when the reduced basis
    rotates); a slot whose dimensions change is rebuilt. A warm start that does
    not converge is retried once on a fresh workspace from ``y = 0`` (the
    current point, which the cascade keeps feasible), then once more with a
    100x looser tolerance; ``LevelQPResult.status`` tells which answered.

    Attributes:
        name: ``"proxsuite"``.
        eps_abs: Absolute tolerance of each QP (primal, dual residuals and gap).
        max_iter: Iteration limit of each QP.
    """

    name = "proxsuite"

    def __init__(self, eps_abs: float = 1e-9, max_iter: int = 1000) -> None:
        self.eps_abs = eps_abs
        self.max_iter = max_iter
        self._workspaces: dict[int, _PQ.dense.QP] = {}

    def reset(self) -> None:
        """Drop every workspace."""
        self._workspaces.clear()

    def _new_workspace(self, ny: int, nc: int, eps_abs: float) -> _PQ.dense.QP:
        qp = _PQ.dense.QP(ny, 0, nc)
        settings = qp.settings
        settings.eps_abs = eps_abs
        settings.eps_rel = 0.0
        settings.max_iter = self.max_iter
        settings.verbose = False
        settings.compute_timings = False
        # Small primal and dual residuals alone let a warm start stop at a wrong
        # active set (complementarity is not tested): also require a small gap.
        settings.check_duality_gap = True
        settings.eps_duality_gap_abs = eps_abs
        settings.eps_duality_gap_rel = 0.0
        settings.primal_infeasibility_solving = True
        settings.eps_primal_inf = 1e-12
        settings.eps_dual_inf = 1e-12
        return qp

    def solve(self, slot: int, problem: LevelQP) -> LevelQPResult:
        """Solve ``problem`` on slot ``slot``'s workspace."""
        H, g, C, lower, upper, y0 = problem
        ny, nc = g.size, C.shape[0]
        qp = self._workspaces.get(slot)
        if qp is not None and qp.model.dim == ny and qp.model.n_in == nc:
            qp.update(H, g, None, None, C, lower, upper)
            qp.settings.initial_guess = _PQ.InitialGuess.WARM_START
            qp.solve(y0 if y0 is not None and y0.size == ny else qp.results.x, None, qp.results.z)
            info = qp.results.info
            if info.status in _SOLVED:
                return LevelQPResult(qp.results.x.copy(), info.status, info.iter)
        for eps_abs in (self.eps_abs, 100.0 * self.eps_abs):
            qp = self._new_workspace(ny, nc, eps_abs)
            qp.init(H, g, None, None, C, lower, upper)
            # No equality rows: the default equality-constrained guess misreports
            # feasible problems as infeasible here; y = 0 is always feasible.
            qp.settings.initial_guess = _PQ.InitialGuess.WARM_START
            qp.solve(np.zeros(ny), None, np.zeros(nc))
            if qp.results.info.status in _SOLVED:
                break
        self._workspaces[slot] = qp
        status = qp.results.info.status
        y = qp.results.x.copy() if status in _SOLVED else None
        return LevelQPResult(y, status, qp.results.info.iter)
