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
(:func:`~hqp.solvers.daqp_rows.rows_outside`,
:func:`~hqp.solvers.daqp_rows.equal_norm_rows`): DAQP mishandles rows parallel
to others with a conflicting target, within a level or across levels. The
rank decisions are the cascade's: each level normalised by the same power of
two, singular values below ``rank_tolerance * max(1, sigma_max)`` dropped. An
inequality row with ``l = u`` is an equality row of its level.

Inequality rows cannot be rotated: DAQP measures a violated row's excess as a
distance, ``viol_i / ||c_i||``. That equals the cascades' weighting (up to the
level's constant) only when the level's violated rows share one norm with its
equality block. So after the call, a level that has a violated inequality
row and where those norms differ is solved again, exactly: each of its
inequality rows gets a variable ``s_i`` and becomes ``l <= c_i x - rho s_i <=
u`` in a level of its own just above (always satisfiable, so it only states
the constraint), and the level's objective takes the rows ``s_i = 0`` beside
its equality block of norm ``rho``: DAQP then minimises
:math:`(\|Ax - b\|^2 + \sum_i \mathrm{viol}_i^2) / \rho^2`, the cascades'
objective, and freezing ``s`` freezes the violations as the cascades do.

Every row is scaled to unit norm before the call (which leaves DAQP's
objective unchanged) so that DAQP's absolute tolerances are relative to the
rows: rows of norm 1e-9 are as good as rows of norm 1.

DAQP softens each level with slack weight ``1/rho_soft`` before freezing it,
so a level is met only up to about ``rho_soft`` times its multiplier, while
the point of a level that stays unmet is accurate only to about round-off
over ``rho_soft`` (its residual is flat there). The default, 1e-8, balances
the two: on 300 random integer stacks, 1e-9 left one such point 2e-6 off the
exact one (relative), 1e-8 at most 2e-7, with met levels to about 1e-10 of
their scale on the shared Panda stacks (DAQP's own default is 1e-6). The
remaining freedom goes to
``min ||x||^2`` (``H = I``, ``f = 0``), as in the cascades. Damping
(``damping``) adds, to a level's equality block, the rows
``sqrt(epsilon_k) s_k P_k x = 0`` in the directions the level's rows move
(the cascades' damping, see :mod:`hqp.solvers.cascade`); they span the same
directions as the level's rows, so freezing them takes no freedom from the
levels below.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any, NamedTuple

import daqp
import numpy as np
import numpy.typing as npt

from hqp.exceptions import SolverError, SolverOptionError
from hqp.solution import Solution, make_solution
from hqp.solvers.cascade import CascadeSolver
from hqp.solvers.cascade_options import (
    SCALE_WINDOW,
    CascadeOptions,
    checked_damping,
    damping_per_level,
)
from hqp.solvers.daqp_certified import SOLVER_NAME, StructureCache, certified_solve
from hqp.solvers.daqp_level import DaqpLevelBackend
from hqp.solvers.daqp_rows import RANK_TOLERANCE, mixed_rows, orthogonal_rows, rows_outside
from hqp.solvers.level_qp import qp_budget
from hqp.stack import Level, Stack

Array = npt.NDArray[np.float64]

_INF = 1e30  # DAQP's infinity

DAQP_SETTINGS = frozenset(daqp.Model().settings)
"""Names of the settings DAQP takes (``daqp.Model().settings``)."""


class _LevelBlock(NamedTuple):
    """One level's rows as they go to DAQP (before the final unit scaling).

    Attributes:
        W: The orthogonal equality rows ``U_r^T A``, shape (r, n).
        c: Their targets, shape (r,).
        A: The same rows mixed to one common norm, shape (p, n).
        b: Their targets, shape (p,).
        rho: Their common norm (0 without equality rows).
        C: The finite inequality rows with ``l < u``, shape (q, n).
        lower: Their lower bounds, shape (q,).
        upper: Their upper bounds, shape (q,).
        ill_conditioned: Whether the equality rows' singular values, in the
            freedom the higher levels' equalities leave, span more than
            :data:`CONDITION_LIMIT`.
    """

    W: Array
    c: Array
    A: Array
    b: Array
    rho: float
    C: Array
    lower: Array
    upper: Array
    ill_conditioned: bool


CONDITION_LIMIT = 1e4
"""Largest spread of a level's singular values that DAQP's hierarchy is trusted with.

DAQP factors the active rows' Gram matrix, so its accuracy falls with the
square of their condition: a feasible level whose rows' singular values
spread by 1e4 is met to 4e-10 of its target, by 1e5 to 4e-6, by 1e6 not at
all (measured on random 5 x 8 levels; no DAQP setting changes it, and
neither does a variable per row, whose rows carry the same condition). A
stack with such a level goes to the cascade with DAQP level QPs instead
(``Solution.extras["fallback"]``).
"""


class DaqpHierarchicalSolver:
    """The stack as one hierarchical DAQP problem.

    Hard bounds go first as DAQP simple bounds (always satisfied); every level
    is soft, in priority order. Each call gets DAQP iteration and time limits
    sized to the whole problem (:func:`~hqp.solvers.level_qp.qp_budget`)
    unless ``settings`` give them.

    Attributes:
        name: ``"daqp-hierarchical"``.
        settings: DAQP settings passed to ``daqp.solve`` (``rho_soft``,
            ``primal_tol``, ``iter_limit``, ...).
        residual_tolerance: A level whose residual is at most this (relative to
            its scale) counts as met.
        damping: ``epsilon_k`` per level (or one for all; 0: exact).
        rank_tolerance: Relative rank tolerance, as the cascade's.
        certify: Try the certified call on the stack's own rows first
            (:mod:`hqp.solvers.daqp_certified`); ``False``: always rewrite the
            levels (the reference that path is tested against).
        supports_inequalities: ``True``: inequality rows are soft levels of DAQP's hierarchy.
    """

    name = SOLVER_NAME
    supports_inequalities = True

    def __init__(
        self,
        residual_tolerance: float = 1e-6,
        damping: float | tuple[float, ...] = 0.0,
        rank_tolerance: float = RANK_TOLERANCE,
        certify: bool = True,
        **settings: Any,
    ) -> None:
        if not (isinstance(rank_tolerance, int | float) and 0 <= rank_tolerance < 1):
            raise SolverOptionError(
                f"daqp-hierarchical: rank_tolerance must be in [0, 1), got {rank_tolerance!r}"
            )
        self.residual_tolerance = residual_tolerance
        self.damping = checked_damping(damping, self.name)
        self.rank_tolerance = float(rank_tolerance)
        self.certify = bool(certify)
        self._structures = StructureCache()
        self._per_level: dict[tuple[Any, int], tuple[float, ...]] = {}  # (damping, levels)
        self.settings = {"rho_soft": 1e-8, "primal_tol": 1e-9, **settings}

    def reset(self) -> None:
        """Forget the certified path's per-structure memory (DAQP itself keeps no state)."""
        self._structures = StructureCache()

    def solve(self, stack: Stack) -> Solution:
        """Solve ``stack``; see the module docstring for DAQP's row normalisation.

        A stack with an ill-conditioned level (:data:`CONDITION_LIMIT`), or
        whose DAQP call fails (a negative exit flag, or 3: a level failed),
        is solved by the cascade with DAQP level QPs instead;
        ``Solution.extras["fallback"]`` then says so, with the reason.

        Raises:
            SolverError: The fallback cascade failed too.
            SolverOptionError: ``damping`` has neither one entry nor one per level.
        """
        start = time.perf_counter()
        # A float damping of 0 (the default) leaves every level undamped, at no cost.
        if self.certify and (self.damping == 0.0 or not any(self._damping(stack))):
            certified = certified_solve(stack, self._structures, self.settings,
                                        CONDITION_LIMIT, self.residual_tolerance, start)
            if certified is not None:
                return certified
        damping = self._damping(stack)
        blocks = _level_blocks(stack, damping, self.rank_tolerance)
        ill = [k for k, block in enumerate(blocks) if block is not None and block.ill_conditioned]
        if ill:
            return self._cascade_fallback(stack, start, ill_conditioned_levels=tuple(ill))
        augmented: set[int] = set()
        try:
            x, info = self._call(stack, blocks, augmented)
            augmented = _levels_to_weigh(blocks, x)
            if augmented:
                x, info = self._call(stack, blocks, augmented)
        except SolverError as error:
            return self._cascade_fallback(stack, start, daqp_exitflag=error.status)
        elapsed = time.perf_counter() - start
        return make_solution(
            stack,
            x,
            solve_time=elapsed,
            solver=self.name,
            tolerance=self.residual_tolerance,
            extras={**info, "augmented_levels": tuple(sorted(augmented))},
        )

    def _damping(self, stack: Stack) -> tuple[float, ...]:
        """``epsilon_k`` per level of ``stack`` (kept per level count)."""
        key = (self.damping, len(stack.levels))
        damping = self._per_level.get(key)
        if damping is None:
            damping = self._per_level[key] = damping_per_level(*key, self.name)
        return damping

    def _cascade_fallback(self, stack: Stack, start: float, **why: Any) -> Solution:
        """The stack through the cascade with DAQP level QPs.

        Used for a level DAQP's hierarchy cannot be trusted with
        (:data:`CONDITION_LIMIT`) and when its call fails; ``why`` goes to
        the extras.
        """
        options = CascadeOptions(
            rank_tolerance=self.rank_tolerance,
            residual_tolerance=self.residual_tolerance,
            damping=self.damping,
        )
        solution = CascadeSolver(self.name, DaqpLevelBackend(), options).solve(stack)
        return dataclasses.replace(
            solution,
            solve_time=time.perf_counter() - start,
            extras={**solution.extras, "fallback": "cascade", **why},
        )

    def _call(
        self, stack: Stack, blocks: list[_LevelBlock | None], augmented: set[int]
    ) -> tuple[Array, dict[str, Any]]:
        """One DAQP call; the levels in ``augmented`` get a variable per row (module docstring)."""
        A_all, upper, lower, break_points = _hierarchy(stack, blocks, augmented)
        budget = qp_budget(A_all.shape[1], A_all.shape[0])
        settings = {"iter_limit": budget.iterations, "time_limit": budget.seconds,
                    **self.settings}
        x, _, exitflag, info = daqp.solve(
            None,
            None,
            A_all,
            upper,
            lower,
            np.zeros(upper.size, dtype=np.int32),
            break_points=break_points,
            **settings,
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
                partial=None if x is None else np.array(x[: stack.n], dtype=float),
            )
        info = {"exitflag": int(exitflag), "iterations": int(info["iterations"])}
        return np.array(x[: stack.n], dtype=float), info


def _level_blocks(
    stack: Stack, damping: tuple[float, ...], rtol: float
) -> list[_LevelBlock | None]:
    """Each level's DAQP rows (``None`` for a level without any)."""
    blocks: list[_LevelBlock | None] = []
    span = None  # orthonormal basis of the higher levels' equality rows
    for level, eps in zip(stack.levels, damping, strict=True):
        A, b, C, lower, upper, size = _normalised(level)
        A, b, span, new, singular = rows_outside(A, b, span, rtol)
        if eps and new.shape[1]:
            # Damping rows in the level's own directions (P_k = new new^T).
            weight = math.sqrt(eps) * size
            A = np.concatenate([A, weight * new.T])
            b = np.concatenate([b, np.zeros(new.shape[1])])
        W, c = orthogonal_rows(A, b, rtol)
        A, b = mixed_rows(W, c)
        rho = float(np.linalg.norm(A[0])) if A.shape[0] else 0.0
        if A.shape[0] + C.shape[0] == 0:
            blocks.append(None)
            continue
        ill = bool(singular.size) and singular[-1] < singular[0] / CONDITION_LIMIT
        blocks.append(_LevelBlock(W, c, A, b, rho, C, lower, upper, ill))
    return blocks


def _normalised(level: Level) -> tuple[Array, Array, Array, Array, Array, float]:
    """The level's rows as the cascade normalises them (``l = u`` rows as equalities).

    Inequality rows with both bounds infinite or a zero row are dropped
    (constant violation). Returns ``(A, b, C, lower, upper, size)``, ``size``
    the largest entry after normalisation.
    """
    A, b, C, lower, upper = level.A, level.b, level.C, level.lower, level.upper
    if C.shape[0]:
        fixed = lower == upper
        useful = (np.isfinite(lower) | np.isfinite(upper)) & C.any(axis=1)
        if fixed.any():
            A = np.concatenate([A, C[fixed]])
            b = np.concatenate([b, lower[fixed]])
        keep = useful & ~fixed
        C, lower, upper = C[keep], lower[keep], upper[keep]
    size = max(
        float(np.abs(A).max()) if A.size else 0.0, float(np.abs(C).max()) if C.size else 0.0
    )
    if size > 0.0 and not (SCALE_WINDOW[0] <= size <= SCALE_WINDOW[1]):
        factor = math.ldexp(1.0, -math.frexp(size)[1])
        A, b, C = A * factor, b * factor, C * factor
        lower, upper = lower * factor, upper * factor
        size *= factor
    return A, b, C, lower, upper, size


def _levels_to_weigh(blocks: list[_LevelBlock | None], x: Array) -> set[int]:
    """Levels whose violated inequality rows DAQP weighed unlike the cascades.

    DAQP weighs a violated row by ``1 / ||c_i||^2`` and the level's equality
    block by ``1 / rho^2``: the same optimum as the cascades' only when every
    violated row of the level has the norm ``rho`` (or, without equalities,
    when they share one norm).
    """
    redo = set()
    for k, block in enumerate(blocks):
        if block is None or block.C.shape[0] == 0:
            continue
        y = block.C @ x
        excess = y - np.minimum(np.maximum(y, block.lower), block.upper)
        violated = np.abs(excess) > 1e-9 * (1.0 + np.abs(y))
        if not violated.any():
            continue
        norms = np.linalg.norm(block.C[violated], axis=1)
        reference = block.rho if block.A.shape[0] else norms[0]
        if np.abs(norms - reference).max() > 1e-12 * reference:
            redo.add(k)
    return redo


def _hierarchy(
    stack: Stack, blocks: list[_LevelBlock | None], augmented: set[int]
) -> tuple[Array, Array, Array, npt.NDArray[np.intc]]:
    """The stack as DAQP's rows ``lower <= A x <= upper`` and its ``break_points``.

    Hard bounds come first, as simple bounds; then each level's equality rows
    and finite inequality rows, every row scaled to unit norm. A level in
    ``augmented`` becomes two, with one variable per row (appended after
    ``x``): first ``W x - t = c`` and ``l <= C x - s <= u`` (always
    satisfiable), then ``t = 0`` and ``s = 0``, whose residual is the level's
    ``||W x - c||^2 + ||viol(C x)||^2``.

    Returns:
        ``(A, upper, lower, break_points)``: ``A`` shape (m, n + extra) (the
        hard bounds are the first ``n + extra`` entries of ``upper``/``lower``,
        without rows in ``A``, when the stack has bounds), bounds clipped to
        DAQP's infinity, and the cumulative row count at the end of each
        priority.
    """
    n = stack.n
    extra = sum(blocks[k].W.shape[0] + blocks[k].C.shape[0] for k in augmented)
    width = n + extra
    rows_A: list[Array] = []
    rows_up: list[Array] = []
    rows_lo: list[Array] = []
    break_points: list[int] = []
    count = 0
    if stack.has_bounds:
        lb, ub = stack.full_bounds()
        rows_up.append(np.concatenate([ub, np.full(extra, np.inf)]))
        rows_lo.append(np.concatenate([lb, np.full(extra, -np.inf)]))
        count = width
    break_points.append(count)

    def add(rows: Array, up: Array, lo: Array) -> None:
        nonlocal count
        if rows.shape[0] == 0:
            return
        norms = np.linalg.norm(rows, axis=1)
        rows_A.append(rows / norms[:, None])
        rows_up.append(up / norms)
        rows_lo.append(lo / norms)
        count += rows.shape[0]
        break_points.append(count)

    column = n
    for k, block in enumerate(blocks):
        if block is None:
            continue
        if k not in augmented:
            rows = _widen(np.concatenate([block.A, block.C]), width)
            add(rows, np.concatenate([block.b, block.upper]),
                np.concatenate([block.b, block.lower]))
            continue
        q = block.W.shape[0] + block.C.shape[0]
        rows = _widen(np.concatenate([block.W, block.C]), width)
        rows[:, column : column + q] = -np.eye(q)
        add(rows, np.concatenate([block.c, block.upper]), np.concatenate([block.c, block.lower]))
        own = np.zeros((q, width))
        own[:, column : column + q] = np.eye(q)
        add(own, np.zeros(q), np.zeros(q))
        column += q
    if len(break_points) == 1:  # no rows at all: the min-norm point in the bounds
        rows_A.append(np.zeros((1, width)))
        rows_up.append(np.zeros(1))
        rows_lo.append(np.zeros(1))
        break_points.append(count + 1)
    upper = np.clip(np.concatenate(rows_up), -_INF, _INF)
    lower = np.clip(np.concatenate(rows_lo), -_INF, _INF)
    return np.concatenate(rows_A), upper, lower, np.asarray(break_points, dtype=np.intc)


def _widen(rows: Array, width: int) -> Array:
    """``rows`` with zero columns appended up to ``width``."""
    if rows.shape[1] == width:
        return rows
    wide = np.zeros((rows.shape[0], width))
    wide[:, : rows.shape[1]] = rows
    return wide
