"""Per-call results of a hierarchical solve and the residuals they report."""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from operator import attrgetter
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt
from scipy.linalg.blas import dnrm2

from hqp.stack import Level, Stack

Array = npt.NDArray[np.float64]


class Status(str, enum.Enum):
    """Outcome of a solve that returned a point (failures raise SolverError).

    Attributes:
        OPTIMAL: Every level is met: each residual is below the tolerance,
            relative to the level's scale (:func:`make_solution`).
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
        return np.array(list(map(_RESIDUAL, self.levels)), dtype=float)


def violation(y: Array, lower: Array, upper: Array) -> Array:
    """Per-row violation ``max(0, lower - y) + max(0, y - upper)`` (signed: + above)."""
    return y - np.minimum(np.maximum(y, lower), upper)


def norm(v: Array) -> float:
    """``||v||`` by BLAS ``dnrm2``, which scales as it sums: no overflow, no underflow."""
    return float(dnrm2(v)) if v.size else 0.0


def level_result(level: Level, x: Array) -> LevelResult:
    """Residuals of ``level`` at ``x``."""
    return _level_result_and_scale(level, x)[0]


def _level_result_and_scale(level: Level, x: Array) -> tuple[LevelResult, float]:
    """Residuals of ``level`` at ``x``, and the scale its residual is judged against.

    The scale is ``||A||_F ||x|| + ||b||`` for the equality rows and
    ``||C||_F ||x|| + ||clip(C x, l, u)||`` for the inequality rows: it grows
    with the level's rows, so that a level scaled by any factor is met or not
    alike.
    """
    eq = ineq = scale = 0.0
    x_norm = norm(x)
    if level.A.shape[0]:
        eq = norm(level.A @ x - level.b)
        scale = norm(level.A.reshape(-1)) * x_norm + norm(level.b)
    if level.C.shape[0]:
        y = level.C @ x
        v = violation(y, level.lower, level.upper)
        ineq = norm(v)
        scale += norm(level.C.reshape(-1)) * x_norm + norm(y - v)
    return LevelResult(level.name, math.hypot(eq, ineq), eq, ineq), scale


def bound_violation(stack: Stack, x: Array) -> float:
    """``||viol(x)||`` of the stack's hard bounds."""
    if stack.lb is None and stack.ub is None:
        return 0.0
    lb, ub = stack.full_bounds()
    return norm(violation(x, lb, ub))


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
        tolerance: A level whose residual is at most this times its scale
            counts as met (relative, see :func:`_level_result_and_scale`).
        extras: Backend-specific details.

    Returns:
        The :class:`Solution`.
    """
    x = np.asarray(x, dtype=float)
    x.setflags(write=False)
    judged = [_level_result_and_scale(level, x) for level in stack.levels]
    levels = tuple(result for result, _ in judged)
    met = all(result.residual <= tolerance * scale for result, scale in judged)
    return _packaged(stack, x, levels, met, solve_time, solver, dict(extras or {}))


def solution_of_residuals(
    stack: Stack,
    x: Array,
    residuals: Sequence[Sequence[float]],
    *,
    solve_time: float,
    solver: str,
    tolerance: float,
    extras: dict[str, Any],
) -> Solution:
    """:func:`make_solution` from residuals computed elsewhere (a compiled kernel).

    Args:
        stack: The stack that was solved.
        x: The solution, shape (n,) (made read-only).
        residuals: Per level, ``||A x - b||``, ``||viol(C x)||`` and the scale
            of :func:`_level_result_and_scale`, computed as it computes them.
        solve_time: Wall time of the solve [s].
        solver: Backend name.
        tolerance: As :func:`make_solution`'s.
        extras: Backend-specific details (kept, not copied).
    """
    x.setflags(write=False)
    results = []
    met = True
    for level, eq, ineq, scale in zip(stack.levels, *residuals, strict=True):
        residual = math.hypot(eq, ineq)
        # tuple.__new__: the NamedTuple's own __new__ is a Python call on top of it.
        results.append(_TUPLE_NEW(LevelResult, (level.name, residual, eq, ineq)))
        met = met and residual <= tolerance * scale
    # _packaged, inlined (the one-call path's per-solve packaging).
    violated = 0.0 if stack.lb is None and stack.ub is None else bound_violation(stack, x)
    solution = _OBJECT_NEW(Solution)
    _SET_FIELD(
        solution,
        "__dict__",
        {
            "x": x,
            "levels": tuple(results),
            "status": _OPTIMAL if met else _RESIDUAL_STATUS,
            "solve_time": solve_time,
            "solver": solver,
            "bound_violation": violated,
            "extras": extras,
        },
    )
    return solution


_TUPLE_NEW = tuple.__new__
_RESIDUAL = attrgetter("residual")
_OPTIMAL = Status.OPTIMAL
_RESIDUAL_STATUS = Status.RESIDUAL


def _packaged(
    stack: Stack,
    x: Array,
    levels: tuple[LevelResult, ...],
    met: bool,
    solve_time: float,
    solver: str,
    extras: dict[str, Any],
) -> Solution:
    status = Status.OPTIMAL if met else Status.RESIDUAL
    violated = 0.0 if stack.lb is None and stack.ub is None else bound_violation(stack, x)
    # The frozen dataclass's __init__ sets each field by object.__setattr__ (seven
    # calls); its instance dict set at once holds the same fields, in field order.
    solution = _OBJECT_NEW(Solution)
    _SET_FIELD(
        solution,
        "__dict__",
        {
            "x": x,
            "levels": levels,
            "status": status,
            "solve_time": solve_time,
            "solver": solver,
            "bound_violation": violated,
            "extras": extras,
        },
    )
    return solution


_OBJECT_NEW = object.__new__
_SET_FIELD = object.__setattr__
