"""Turn levels of robot tasks into an :class:`hqp.Stack` at a configuration.

A planner step is::

    configuration.update(q)
    stack = build_stack(configuration, [[contacts...], [limits], [collisions], [goal]])
    solution = hqp.solve(stack, solver=...)
    configuration.integrate_inplace(solution.x, dt)  # pin.integrate, then update

:func:`build_stack` checks everything at every call: it evaluates each task
into new validated :class:`hqp.Equality`/:class:`hqp.Inequality` objects and
stacks them. A loop whose levels keep their tasks can use a
:class:`StackBuilder` instead: one such checked construction, then at each
step every task writes its rows into preallocated buffers of a stack whose
structure is fixed, followed by one finiteness test over all the matrices and
targets and one over all the bounds. The checked construction stays the
reference the fast path is tested against (equal to the last bit).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from typing import Any, TypeVar

import numpy as np
import numpy.typing as npt

from hqp.configuration import Configuration
from hqp.exceptions import HQPError, InvalidTask, TaskDefinitionError
from hqp.stack import ROW_TYPES, Equality, Inequality, Level, Stack
from hqp.tasks.task import EqualityTask, InequalityTask, Task

Array = npt.NDArray[np.float64]
_Frozen = TypeVar("_Frozen")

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


class StackBuilder:
    """A stack of fixed structure: one checked construction, then cheap updates in place.

    The constructor runs :func:`build_stack` once (every check of the
    reference path) and lays the stack's arrays out in one preallocated
    buffer, in the order the compiled cascade reads them (:meth:`_allocate`).
    :meth:`update` has each task
    write its rows into its slice (``task.write_rows``) and returns
    :attr:`stack`: the same :class:`hqp.Stack` object every time, whose
    arrays (read-only views of the buffers, at every level and in every row
    block) hold the new rows. Ready-made :class:`hqp.Equality` /
    :class:`hqp.Inequality` entries are constants of the structure.

    The arrays of :attr:`stack` change at every :meth:`update`: copy what must
    outlive a step.

    Attributes:
        stack: The stack the last :meth:`update` (or the construction) filled.
    """

    stack: Stack

    def __init__(
        self,
        configuration: Configuration,
        levels: Sequence[LevelSpec],
        level_names: Sequence[str] | None = None,
        lb: npt.ArrayLike | None = None,
        ub: npt.ArrayLike | None = None,
    ) -> None:
        """Build the stack once with every check, and lay out its buffers.

        Args:
            configuration: The updated robot configuration.
            levels: Levels in decreasing priority, as for :func:`build_stack`.
            level_names: One name per level, as for :func:`build_stack`.
            lb: Hard lower bounds on ``x = qdot``, shape (nv,), or ``None``.
            ub: Hard upper bounds on ``x = qdot``, shape (nv,), or ``None``.

        Raises:
            TaskDefinitionError: As :func:`build_stack`.
            hqp.InvalidTask: As :func:`build_stack`.
        """
        reference = build_stack(configuration, levels, level_names, lb, ub)
        self._model, self._nv = configuration.model, configuration.nv  # (the model: nv at once)
        self._allocate(reference)
        self._equality_writes: list[tuple[EqualityTask, Array, Array]] = []
        self._inequality_writes: list[tuple[InequalityTask, Array, Array, Array]] = []
        built = tuple(
            self._level_views(spec, level)
            for spec, level in zip(levels, reference.levels, strict=True)
        )
        self.stack = _replaced(reference, levels=built)

    def _allocate(self, reference: Stack) -> None:
        """One flat buffer, in the order the compiled cascade reads a stack.

        Every level's equality rows, then every level's inequality rows (one
        ``(m, nv)`` block), then every target, every lower bound, every upper
        bound (level by level each): the one-call path hands the kernel the rows
        and the vectors as two views of it instead of concatenating them
        (:mod:`hqp.solvers.warm_path`). The matrices and the targets, all finite,
        are one run (with the zero padding that starts the vectors on a 64-byte
        boundary of the buffer), and the lower and the upper bounds are two.
        """
        levels, n = reference.levels, self._nv
        m_a = sum(len(level.A) for level in levels)
        m_c = sum(len(level.C) for level in levels)
        rows_size = (m_a + m_c) * n
        start = -(-rows_size // 8) * 8
        flat = np.zeros(start + m_a + 2 * m_c)
        rows, vectors = flat[:rows_size].reshape(m_a + m_c, n), flat[start:]
        self._finite = flat[: start + m_a]
        self._lower, self._upper = vectors[m_a : m_a + m_c], vectors[m_a + m_c :]
        self._difference = np.empty(m_c)  # upper - lower, for the bounds test
        self._parts = {
            "A": rows[:m_a], "C": rows[m_a:], "b": vectors[:m_a],
            "lower": self._lower, "upper": self._upper,
        }  # fmt: skip
        self._used = dict.fromkeys(self._parts, 0)

    def _take(self, source: Array, part: str) -> Array:
        """The next free rows of a part of the buffer, shaped and filled like ``source``."""
        start = self._used[part]
        self._used[part] = start + len(source)
        view = self._parts[part][start : start + len(source)].reshape(source.shape)
        view[...] = source
        return view

    def _level_views(self, spec: LevelSpec, level: Level) -> Level:
        """``level`` with every array a read-only view of the buffers; the writes recorded."""
        A, b, C = self._take(level.A, "A"), self._take(level.b, "b"), self._take(level.C, "C")
        lower, upper = self._take(level.lower, "lower"), self._take(level.upper, "upper")
        entries = (spec,) if isinstance(spec, _ENTRY_TYPES) else tuple(spec)
        blocks: list[Equality | Inequality] = []
        equality_row = inequality_row = 0
        for entry, block in zip(entries, level.tasks, strict=True):
            if isinstance(block, Equality):
                rows = slice(equality_row, equality_row + block.m)
                equality_row = rows.stop
                if isinstance(entry, Task):
                    self._equality_writes.append((entry, A[rows], b[rows]))
                blocks.append(_replaced(block, A=_read_only(A[rows]), b=_read_only(b[rows])))
            else:
                rows = slice(inequality_row, inequality_row + block.m)
                inequality_row = rows.stop
                if isinstance(entry, Task):
                    self._inequality_writes.append((entry, C[rows], lower[rows], upper[rows]))
                blocks.append(_replaced(
                    block, C=_read_only(C[rows]), lower=_read_only(lower[rows]),
                    upper=_read_only(upper[rows]),
                ))
        return _replaced(
            level,
            tasks=tuple(blocks),
            equalities=tuple(t for t in blocks if isinstance(t, Equality)),
            inequalities=tuple(t for t in blocks if isinstance(t, Inequality)),
            A=_read_only(A), b=_read_only(b), C=_read_only(C),
            lower=_read_only(lower), upper=_read_only(upper),
        )

    def update(self, configuration: Configuration) -> Stack:
        """Every task's rows at ``configuration``, written into the stack's buffers.

        Args:
            configuration: The updated robot configuration, of the model the
                tasks were built on.

        Returns:
            :attr:`stack`, holding the new rows.

        Raises:
            TaskDefinitionError: The configuration has another ``nv``, or a
                task could not write its rows (their shape changed).
            hqp.InvalidTask: A task wrote NaN or inf into a matrix or a
                target, or unusable bounds (NaN, ``lower > upper``); the
                message names the task.
            ConfigurationError: From a task: the configuration is of another
                model, or lacks what the task needs.
        """
        if configuration.model is not self._model and configuration.nv != self._nv:
            raise TaskDefinitionError(
                f"StackBuilder.update: the configuration has nv={configuration.nv}, the "
                f"stack was built for nv={self._nv}"
            )
        task: Task | None = None
        try:
            for task, A, b in self._equality_writes:
                task.write_rows(configuration, A, b)
            for task, C, lower, upper in self._inequality_writes:
                task.write_rows(configuration, C, lower, upper)
        except ValueError as error:
            if isinstance(error, HQPError) or task is None:
                raise
            raise TaskDefinitionError(
                f"StackBuilder.update: {type(task).__name__} {task.name!r} could not write its "
                f"rows into the stack built for it ({error}); rebuild the StackBuilder when "
                "a task's row count changes"
            ) from error
        self._check_values()
        return self.stack

    def _check_values(self) -> None:
        """The checked path's value tests, over all the buffers at once."""
        finite, lower, upper = self._finite, self._lower, self._upper
        # A NaN or inf makes the sum non-finite (overflow is told apart by the exact
        # test). upper - lower >= 0 fails exactly where the checked path's fused test
        # does: NaN, lower > upper, lower = +inf or upper = -inf (inf - inf is NaN).
        # (The ufuncs' reduce: ndarray.sum and .min are Python wrappers around them.)
        if not math.isfinite(_SUM(finite)) and not np.isfinite(finite).all():
            self._raise_non_finite()
        if lower.size and not _MIN(np.subtract(upper, lower, out=self._difference)) >= 0.0:
            self._raise_bad_bounds()

    def _raise_non_finite(self) -> None:
        """Raise InvalidTask naming the first task that wrote NaN or inf into its rows."""
        written = [(task, (A, b)) for task, A, b in self._equality_writes]
        written += [(task, (C,)) for task, C, _, _ in self._inequality_writes]
        for task, arrays in written:
            if not all(np.isfinite(array).all() for array in arrays):
                raise InvalidTask(
                    f"StackBuilder.update: {type(task).__name__} {task.name!r} wrote NaN or inf "
                    "into its rows"
                )
        raise InvalidTask("StackBuilder.update: the rows hold NaN or inf")  # pragma: no cover

    def _raise_bad_bounds(self) -> None:
        """Raise InvalidTask naming the first inequality task with unusable bounds."""
        for task, C, lower, upper in self._inequality_writes:
            try:  # the checked constructor words the reason
                Inequality(C, lower, upper, task.name)
            except InvalidTask as error:
                raise InvalidTask(f"StackBuilder.update: {error}") from None
        raise InvalidTask("StackBuilder.update: unusable bounds")  # pragma: no cover


_SUM = np.add.reduce
_MIN = np.minimum.reduce


def _replaced(value: _Frozen, **fields: Any) -> _Frozen:
    """A copy of a frozen dataclass with some fields replaced, without re-running its checks.

    The copy keeps every other field (also ones a later version may add); only
    values checked once by the reference construction are replaced by views
    holding the same numbers.
    """
    replaced = copy.copy(value)
    for name, field_value in fields.items():
        object.__setattr__(replaced, name, field_value)
    return replaced


def _read_only(view: Array) -> Array:
    """A read-only view of ``view`` (the buffer behind it stays writable for the builder)."""
    read_only = view.view()
    read_only.setflags(write=False)
    return read_only
