r"""The QP each cascade level reduces to, and the protocol of its backends.

Every level of the cascade (and the final min-norm tie-break) becomes one
small dense QP without equality rows,

.. math:: \min_y \tfrac12 y^T H y + g^T y \quad \text{s.t.}\quad l \le C y \le u,

in the reduced coordinates of the null space of the frozen equalities. A
:class:`LevelQPBackend` solves it; stateful backends keep one workspace per
``slot`` (the level index, or ``-1`` for the tie-break) between calls.
"""

from __future__ import annotations

from typing import Any, NamedTuple, Protocol

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float64]

TIE_BREAK_SLOT = -1
"""The slot of the cascade's final min-norm tie-break (levels are slots 0, 1, ...)."""


class LevelQP(NamedTuple):
    """One level's QP: ``min 1/2 y'Hy + g'y  s.t.  l <= C y <= u``.

    Attributes:
        H: Hessian, shape (ny, ny), symmetric positive semidefinite.
        g: Linear cost, shape (ny,).
        C: Constraint matrix, shape (nc, ny).
        lower: Lower bounds ``l``, shape (nc,), ``-inf`` allowed.
        upper: Upper bounds ``u``, shape (nc,), ``+inf`` allowed.
        y0: A primal guess, shape (ny,) (warm start), or ``None``.
    """

    H: Array
    g: Array
    C: Array
    lower: Array
    upper: Array
    y0: Array | None


class LevelQPResult(NamedTuple):
    """A backend's answer.

    Attributes:
        y: The solution, shape (ny,), or ``None`` when the backend failed.
        status: The backend's own status.
        iterations: Iterations, or -1 where the backend does not report them.
        duals: Multipliers of the rows, shape (nc,), positive at an active upper
            bound and negative at an active lower bound, or ``None``.
        candidate: When the backend did not report success, the point it
            stopped at (the cascade may still accept it if its active set
            passes the KKT test), else ``None``.
    """

    y: Array | None
    status: Any
    iterations: int
    duals: Array | None = None
    candidate: Array | None = None


class LevelQPBackend(Protocol):
    """Solves the :class:`LevelQP` of one cascade slot."""

    name: str

    def solve(self, slot: int, problem: LevelQP) -> LevelQPResult:
        """Solve ``problem`` for cascade slot ``slot``."""
        ...

    def reset(self) -> None:
        """Drop every workspace kept between calls."""
        ...


class LevelQPBudget(NamedTuple):
    """What one level QP may cost a backend.

    Attributes:
        iterations: Iteration limit.
        seconds: Wall-time limit [s], where the backend takes one.
    """

    iterations: int
    seconds: float


def qp_budget(variables: int, rows: int) -> LevelQPBudget:
    """The budget of a QP with ``variables`` unknowns and ``rows`` constraint rows.

    An active-set method changes one row per iteration and visits each row a
    few times on the cascade's QPs, so ``100 + 10 (ny + nc)`` iterations is
    ample; an iteration costs at most about ``(ny + nc)^2`` flops, so the time
    limit is ``0.01 s + 1e-8 s`` times iterations times that. The QPs of the
    paper-shaped stacks (ny <= 50, nc <= 60) get 1200 iterations and 0.16 s,
    against well under 100 iterations and 1 ms when they are solved.

    Args:
        variables: ``ny``.
        rows: ``nc``.

    Returns:
        The budget.
    """
    size = variables + rows
    iterations = 100 + 10 * size
    return LevelQPBudget(iterations, 0.01 + 1e-8 * iterations * size * size)
