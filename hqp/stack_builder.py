"""Turn levels of robot tasks into an :class:`hqp.Stack` at a configuration.

A planner step is::

    configuration.update(q)
    stack = build_stack(configuration, [[contacts...], [limits], [collisions], [goal]])
    solution = hqp.solve(stack, solver=...)
    configuration.integrate_inplace(solution.x, dt)  # pin.integrate, then update
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy.typing as npt

from hqp.configuration import Configuration
from hqp.exceptions import TaskDefinitionError
from hqp.stack import ROW_TYPES, Equality, Inequality, Level, Stack
from hqp.tasks.task import Task

LevelSpec = Task | Equality | Inequality | Sequence[Task | Equality | Inequality]
"""One level: a task or rows, or a sequence of them (equal priority)."""

_ENTRY_TYPES = (Task, *ROW_TYPES)


def build_stack(
    configuration: Configuration,
    levels: Sequence[LevelSpec],
    level_names: Sequence[str] | None = None,
    lb: npt.ArrayLike | None = None,
    ub: npt.ArrayLike | None = None,
) -> Stack:
    """Evaluate every task's rows at the configuration, level by level.

    Args:
        configuration: The updated robot configuration; every task reads it.
        levels: Levels in decreasing priority, each a :class:`hqp.Task`,
            ready-made :class:`hqp.Equality`/:class:`hqp.Inequality` rows, or a
            sequence of them.
        level_names: One name per level; the tasks' names joined by ``"+"``
            if ``None``.
        lb: Hard lower bounds on ``x = qdot``, shape (nv,), or ``None``.
        ub: Hard upper bounds on ``x = qdot``, shape (nv,), or ``None``.

    Returns:
        The stack, with ``n = configuration.nv`` variables.

    Raises:
        TaskDefinitionError: An entry is neither a task nor rows, the number of
            level names differs from the number of levels, or a task's rows do
            not have ``nv`` columns.
        hqp.InvalidTask: The rows or bounds are malformed (from
            :class:`hqp.Stack`).
    """
    if level_names is not None and len(level_names) != len(levels):
        raise TaskDefinitionError(
            f"build_stack: level_names has {len(level_names)} names for {len(levels)} levels"
        )
    nv = configuration.nv
    built = []
    for k, level in enumerate(levels):
        entries = (level,) if isinstance(level, _ENTRY_TYPES) else level
        rows = []
        for entry in entries:
            if isinstance(entry, Task):
                block = entry.compute_rows(configuration)
            elif isinstance(entry, ROW_TYPES):
                block = entry
            else:
                raise TaskDefinitionError(
                    f"build_stack: level {k} holds a {type(entry).__name__}, expected an "
                    "hqp.Task, hqp.Equality or hqp.Inequality"
                )
            if block.n != nv:
                raise TaskDefinitionError(
                    f"build_stack: task {block.name!r} in level {k} has rows of shape "
                    f"({block.m}, {block.n}) but the configuration has nv={nv}"
                )
            rows.append(block)
        name = level_names[k] if level_names is not None else "+".join(r.name for r in rows)
        built.append(Level(tuple(rows), name))
    return Stack(tuple(built), lb, ub)
