r"""DAQP's native hierarchy: the whole stack in one call with ``break_points``.

DAQP normalises each row: at every level it minimises
:math:`\sum_i ((a_i x - b_i)/\|a_i\|)^2`, not :math:`\|Ax - b\|^2`, so scaling
a row does not weight it. To make its optimum the same as the cascades', each
level's equality block is rewritten, before the call, as rows of one common
norm with the same residual: with :math:`A = U \Sigma V^T`, the rows of
:math:`U^T A` are orthogonal, and mixing them with an orthonormal Hadamard
matrix :math:`\mathcal{H}` (order ``p``, the next power of two, zero rows
padded) gives ``p`` rows of norm :math:`\|A\|_F/\sqrt p` and
:math:`\|\mathcal{H}U^T(Ax - b)\| = \|Ax - b\|`. DAQP's objective for that
block is then the raw one divided by a constant, which leaves the optimum
unchanged. Row combinations with a constant residual are dropped first
(:func:`rows_outside`, :func:`equal_norm_rows`): DAQP mishandles rows parallel
to others with a conflicting target, within a level or across levels.

Inequality rows cannot be rotated. DAQP measures a violated row's excess as a
distance, ``viol_i / ||c_i||``: identical to the cascades' measure when a
level's inequality rows share one norm with its equality rows (unit rows such
as joint limits, in a level without equalities), and a different (distance)
weighting otherwise. Only levels that cannot be met are affected.

DAQP softens each level with slack weight ``1/rho_soft`` before freezing it,
so a level is met only up to about ``rho_soft`` times its multiplier; the
default here is tighter than DAQP's own (1e-6). The remaining freedom goes to
``min ||x||^2`` (``H = I``, ``f = 0``), as in the cascades.
"""

from __future__ import annotations

import time
from functools import lru_cache
from typing import Any

import daqp
import numpy as np
import numpy.typing as npt
import scipy.linalg

from hqp.exceptions import SolverError
from hqp.solution import Solution, make_solution
from hqp.stack import Stack

Array = npt.NDArray[np.float64]

_INF = 1e30  # DAQP's infinity

DAQP_SETTINGS = frozenset(daqp.Model().settings)
"""Names of the settings DAQP takes (``daqp.Model().settings``)."""


@lru_cache(maxsize=16)
def _hadamard(order: int) -> Array:
    matrix = scipy.linalg.hadamard(order).astype(float) / np.sqrt(order)
    matrix.setflags(write=False)
    return matrix


def equal_norm_rows(A: Array, b: Array) -> tuple[Array, Array]:
    """Rows of one common norm with the same residual ``||A x - b||`` (+ constant).

    Args:
        A: Equality rows, shape (m, n).
        b: Targets, shape (m,).

    Returns:
        ``(A2, b2)`` with ``||A2 x - b2||^2 = ||A x - b||^2 - c`` for a constant
        ``c >= 0`` and all rows of ``A2`` of one norm: shape (p, n), ``p`` the
        next power of two at or above ``rank(A)``. Directions of zero singular
        value (zero rows, the conflicting part of parallel rows) only add a
        constant and are dropped: DAQP stops at conflicting parallel rows.
    """
    if A.shape[0] == 0:
        return A, b
    U, s, Vt = np.linalg.svd(A, full_matrices=False)
    rank = int(np.count_nonzero(s > 1e-10 * max(1.0, s[0])))
    W = s[:rank, None] * Vt[:rank]  # = U_r^T A: orthogonal rows, same residual
    c = U[:, :rank].T @ b
    if rank <= 1:
        return W, c
    order = 1 << (rank - 1).bit_length()
    mix = _hadamard(order)[:, :rank]
    return mix @ W, mix @ c


def rows_outside(A: Array, b: Array, basis: Array | None) -> tuple[Array, Array, Array | None]:
    """Drop the combinations of ``A``'s rows that lie in the span of ``basis``.

    Over the set where higher levels keep ``basis^T x`` fixed, such
    combinations have a constant residual: dropping them leaves the level's
    optimum unchanged, and keeps DAQP from meeting a row parallel to a higher
    one with a conflicting target (where it returns a wrong point).

    Args:
        A: The level's equality rows, shape (m, n).
        b: Targets, shape (m,).
        basis: Orthonormal basis of the higher levels' equality rows, shape
            (n, r), or ``None`` for none.

    Returns:
        ``(A2, b2, basis2)``: the kept combinations and the basis extended by
        this level's new row directions.
    """
    if A.shape[0] == 0:
        return A, b, basis
    projected = A if basis is None else A - (A @ basis) @ basis.T
    U, s, Vt = np.linalg.svd(projected, full_matrices=False)
    rank = int(np.count_nonzero(s > 1e-10 * max(1.0, np.linalg.norm(A, 2))))
    new_directions = Vt[:rank].T
    extended = new_directions if basis is None else np.concatenate([basis, new_directions], 1)
    if rank == A.shape[0]:
        return A, b, extended
    keep = U[:, :rank]
    return keep.T @ A, keep.T @ b, extended


class DaqpHierarchicalSolver:
    """The stack as one hierarchical DAQP problem.

    Hard bounds go first as DAQP simple bounds (always satisfied); every level
    is soft, in priority order.

    Attributes:
        name: ``"daqp-hierarchical"``.
        settings: DAQP settings passed to ``daqp.solve`` (``rho_soft``,
            ``primal_tol``, ``iter_limit``, ...).
        residual_tolerance: A level whose residual is at most this counts as met.
        supports_inequalities: ``True``: inequality rows are soft levels of DAQP's hierarchy.
    """

    name = "daqp-hierarchical"
    supports_inequalities = True

    def __init__(self, residual_tolerance: float = 1e-6, **settings: Any) -> None:
        self.residual_tolerance = residual_tolerance
        self.settings = {"rho_soft": 1e-9, "primal_tol": 1e-9, **settings}

    def reset(self) -> None:
        """DAQP keeps no state between calls here."""

    def solve(self, stack: Stack) -> Solution:
        """Solve ``stack``; see the module docstring for DAQP's row normalisation.

        Raises:
            SolverError: DAQP returned a negative exit flag.
        """
        start = time.perf_counter()
        A_all, upper, lower, break_points = _hierarchy(stack)
        sense = np.zeros(upper.size, dtype=np.int32)
        x, _, exitflag, info = daqp.solve(
            None,
            None,
            A_all,
            upper,
            lower,
            sense,
            break_points=break_points,
            **self.settings,
        )
        # Exit flag 3: a lower level failed and DAQP restored the last good
        # point, which is optimal only for the levels above the failure.
        if exitflag < 0 or exitflag == 3 or x is None or not np.all(np.isfinite(x)):
            raise SolverError(
                f"daqp-hierarchical: DAQP returned exit flag {exitflag} "
                f"({A_all.shape[0]} rows, {break_points.size - 1} levels)",
                level=None,
                status=exitflag,
                solver=self.name,
                partial=None if x is None else np.array(x, dtype=float),
            )
        elapsed = time.perf_counter() - start
        return make_solution(
            stack,
            np.array(x, dtype=float),
            solve_time=elapsed,
            solver=self.name,
            tolerance=self.residual_tolerance,
            extras={"exitflag": int(exitflag), "iterations": int(info["iterations"])},
        )


def _hierarchy(stack: Stack) -> tuple[Array, Array, Array, npt.NDArray[np.intc]]:
    """The stack as DAQP's rows ``lower <= A x <= upper`` and its ``break_points``.

    Hard bounds come first, as simple bounds; then each level's equality rows
    (:func:`rows_outside`, :func:`equal_norm_rows`) and finite inequality rows.

    Returns:
        ``(A, upper, lower, break_points)``: ``A`` shape (m, n) (the hard
        bounds are the first ``n`` entries of ``upper``/``lower``, without rows
        in ``A``), bounds clipped to DAQP's infinity, and the cumulative row
        count at the end of each priority.
    """
    n = stack.n
    blocks_A: list[Array] = []
    blocks_up: list[Array] = []
    blocks_lo: list[Array] = []
    break_points: list[int] = []
    count = 0
    if stack.has_bounds:
        lb, ub = stack.full_bounds()
        blocks_up.append(ub)
        blocks_lo.append(lb)
        count = n
    break_points.append(count)
    span = None  # orthonormal basis of the higher levels' equality rows
    for level in stack.levels:
        A, b, span = rows_outside(level.A, level.b, span)
        A, b = equal_norm_rows(A, b)
        finite = np.isfinite(level.lower) | np.isfinite(level.upper)
        C = level.C[finite]
        rows = np.concatenate([A, C]) if C.shape[0] else A
        if rows.shape[0] == 0:
            continue
        blocks_A.append(rows)
        blocks_up.extend([b, level.upper[finite]])
        blocks_lo.extend([b, level.lower[finite]])
        count += rows.shape[0]
        break_points.append(count)
    if len(break_points) == 1:  # no rows at all: the min-norm point in the bounds
        blocks_A.append(np.zeros((1, n)))
        blocks_up.append(np.zeros(1))
        blocks_lo.append(np.zeros(1))
        break_points.append(count + 1)
    upper = np.clip(np.concatenate(blocks_up), -_INF, _INF)
    lower = np.clip(np.concatenate(blocks_lo), -_INF, _INF)
    return np.concatenate(blocks_A), upper, lower, np.asarray(break_points, dtype=np.intc)
