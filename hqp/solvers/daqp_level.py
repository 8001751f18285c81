"""Level QPs through DAQP's dense dual active-set solver: the cascade's fallback."""

from __future__ import annotations

import daqp
import numpy as np

from hqp.solvers.level_qp import LevelQP, LevelQPResult, qp_budget

_INF = 1e30  # DAQP's infinity


class DaqpLevelBackend:
    """Each level QP as one ``daqp.solve`` call (stateless).

    DAQP is a dual active-set method: on the cascade's small dense QPs it is
    exact and fast, and it does not stall where first-order or proximal
    methods do (degenerate vertices, nearly dependent rows), which is why the
    cascade hands it the QPs another backend failed on. The Hessian may be
    singular (the reduced rows of a rank-deficient level): a shift of 1e-10
    of its largest diagonal entry makes it definite (objective only; DAQP's
    own proximal iterations stop short of the optimum of a flat objective),
    and the cascade polishes the answer on its active set. Iterations and
    time are limited by :func:`~hqp.solvers.level_qp.qp_budget`.

    Attributes:
        name: ``"daqp"``.
    """

    name = "daqp"

    def reset(self) -> None:
        """Nothing persists between calls."""

    def solve(self, slot: int, problem: LevelQP) -> LevelQPResult:
        """Solve ``problem`` (``slot`` is unused)."""
        H, g, C, lower, upper, _ = problem
        budget = qp_budget(g.size, C.shape[0])
        shift = 1e-10 * max(1.0, float(np.abs(np.diag(H)).max(initial=0.0)))
        x, _, exitflag, info = daqp.solve(
            H + shift * np.eye(g.size),
            np.ascontiguousarray(g),
            np.ascontiguousarray(C),
            np.clip(upper, -_INF, _INF),
            np.clip(lower, -_INF, _INF),
            np.zeros(C.shape[0], dtype=np.int32),
            eps_prox=0.0,
            primal_tol=1e-9,
            iter_limit=budget.iterations,
            time_limit=budget.seconds,
        )
        x = None if x is None else np.array(x, dtype=float)
        finite = x is not None and np.isfinite(x).all()
        if exitflag >= 1 and finite:
            lam = np.asarray(info["lam"], dtype=float)
            duals = lam if lam.size == C.shape[0] and np.isfinite(lam).all() else None
            return LevelQPResult(x, exitflag, int(info["iterations"]), duals)
        return LevelQPResult(
            None, exitflag, int(info["iterations"]), candidate=x if finite else None
        )
