"""Exceptions raised by :mod:`hqp`, all under one base class :class:`HQPError`."""

from __future__ import annotations

from typing import Any


class HQPError(Exception):
    """Base class of every error raised by the hqp package."""


class ConfigurationError(HQPError, ValueError):
    """A :class:`hqp.Configuration` was given a bad state or lacks what a computation needs.

    Raised for a ``q`` or ``v`` of the wrong shape, with NaN/inf or a non-unit
    quaternion, an unknown frame name, geometry data out of step with its
    model, or a missing velocity or geometry model.
    """


class InvalidTask(HQPError, ValueError):
    """A task's rows are malformed: wrong shapes, NaN/inf in matrices, lower > upper."""


class TaskDefinitionError(HQPError, ValueError):
    """A robot-level task was built with a bad argument (unknown frame, bad gain...)."""


class SolverOptionError(HQPError, ValueError):
    """A solver was asked for with a bad option: an unknown name, or a value out of range."""


class UnsupportedTask(HQPError):
    """A backend cannot take a kind of task (e.g. inequalities in the pinv recursion)."""


class SolverError(HQPError):
    """A backend failed on one level of the stack.

    Attributes:
        level: Index of the level that failed (``-1`` for the final min-norm
            tie-break, ``None`` when the failure is not tied to one level).
        status: The backend's own status (enum, code or string).
        solver: Name of the backend.
        partial: The best point computed before the failure (``None`` if none):
            it satisfies every level above ``level`` at its optimum, so a
            caller can still use it.
    """

    def __init__(
        self,
        message: str,
        *,
        level: int | None,
        status: Any,
        solver: str,
        partial: Any = None,
    ) -> None:
        super().__init__(message)
        self.level = level
        self.status = status
        self.solver = solver
        self.partial = partial


class InfeasibleLevel(HQPError):
    """The highest level of an IK problem (its hard limits) cannot be met.

    Raised by :func:`hqp.solve_ik` with ``safety_break=True`` when the
    least-violation point of level 0 still violates some of its rows, for
    instance a joint outside its range that its velocity limit cannot bring
    back in one step, or acceleration limits that can no longer brake before a
    position limit.

    Attributes:
        level: Index of the level (0).
        level_name: Its name.
        rows: One description per violated row (task, row, value, bounds).
        result: The least-violation :class:`hqp.IKResult`, usable as a fallback.
    """

    def __init__(
        self, message: str, *, level: int, level_name: str, rows: tuple[str, ...], result: Any
    ) -> None:
        super().__init__(message)
        self.level = level
        self.level_name = level_name
        self.rows = rows
        self.result = result
