"""Per-call results of a hierarchical solve and the residuals they report."""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from hqp.stack import Level, Stack

Array = npt.NDArray[np.float64]


class Status(str, enum.Enum):
    """Outcome of a solve that returned a point (failures raise SolverError).

    Attributes:
        OPTIMAL: Every level is met: each residual is below the tolerance.
        RESIDUAL: The lexicographic optimum leaves some level unmet (the levels
            conflict or a level cannot be met); higher levels keep priority.
    """

    OPTIMAL = "optimal"
    RESIDUAL = "residual"


class LevelResult(NamedTuple):
    """Residuals of one level at the returned ``x``.

    Attributes:
        name: The level's name.
        residual: ``sqrt(equality_residual**2 + inequality_violation**2)``.
        equality_residual: ``||A x - b||`` over the level's equality rows.
        inequality_violation: ``||viol(C x)||`` over its inequality rows.
    """

    name: str
    residual: float
    equality_residual: float
    inequality_violation: float


@dataclass(frozen=True)
class Solution:
    """Result of :func:`hqp.solve` or ``solver.solve(stack)``.

    Attributes:
        x: The solution, shape (n,).
        levels: Residuals per level, highest priority first.
        status: :class:`Status` of the solve.
        solve_time: Wall time of the solve [s].
        solver: Name of the backend that produced it.
        bound_violation: ``||viol(x)||`` of the hard bounds ``lb <= x <= ub``.
        extras: Backend-specific details (iterations, skipped levels, ...).
    """

    x: Array
    levels: tuple[LevelResult, ...]
    status: Status
    solve_time: float
    solver: str
    bound_violation: float = 0.0
    extras: Mapping[str, Any] = field(default_factory=dict)

    @property
    def residuals(self) -> Array:
        """Per-level residuals, shape (n_levels,)."""
        return np.array([level.residual for level in self.levels])


def violation(y: Array, lower: Array, upper: Array) -> Array:
    """Per-row violation ``max(0, lower - y) + max(0, y - upper)`` (signed: + above)."""
    return y - np.minimum(np.maximum(y, lower), upper)


def level_result(level: Level, x: Array) -> LevelResult:
    """Residuals of ``level`` at ``x``."""
    eq = ineq = 0.0
    if level.A.shape[0]:
        r = level.A @ x - level.b
        eq = math.sqrt(r @ r)
    if level.C.shape[0]:
        v = violation(level.C @ x, level.lower, level.upper)
        ineq = math.sqrt(v @ v)
    return LevelResult(level.name, math.hypot(eq, ineq), eq, ineq)


def bound_violation(stack: Stack, x: Array) -> float:
    """``||viol(x)||`` of the stack's hard bounds."""
    if stack.lb is None and stack.ub is None:
        return 0.0
    lb, ub = stack.full_bounds()
    v = violation(x, lb, ub)
    return math.sqrt(v @ v)


def make_solution(
    stack: Stack,
    x: Array,
    *,
    solve_time: float,
    solver: str,
    tolerance: float,
    extras: Mapping[str, Any] | None = None,
) -> Solution:
    """Evaluate every level at ``x`` and package the result.

    Args:
        stack: The stack that was solved.
        x: The solution, shape (n,).
        solve_time: Wall time of the solve [s].
        solver: Backend name.
        tolerance: A level whose residual is at most this counts as met.
        extras: Backend-specific details.

    Returns:
        The :class:`Solution`.
    """
    x = np.asarray(x, dtype=float)
    x.setflags(write=False)
    levels = tuple(level_result(level, x) for level in stack.levels)
    met = all(level.residual <= tolerance for level in levels)
    return Solution(
        x=x,
        levels=levels,
        status=Status.OPTIMAL if met else Status.RESIDUAL,
        solve_time=solve_time,
        solver=solver,
        bound_violation=bound_violation(stack, x),
        extras=dict(extras or {}),
    )
