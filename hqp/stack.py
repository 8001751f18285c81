r"""The prioritised stack: rows of equalities and inequalities grouped in levels.

A :class:`Stack` is the data every backend solves. Level ``k`` minimises its
residual

.. math:: r_k(x)^2 = \|A_k x - b_k\|^2 + \|\mathrm{viol}(C_k x)\|^2,
   \quad \mathrm{viol}(y)_i = \max(0, l_i - y_i) + \max(0, y_i - u_i),

over the set of ``x`` that keeps every higher level at its own optimum and
satisfies the hard bounds ``lb <= x <= ub``; what freedom remains after the
last level goes to ``min ||x||^2``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from hqp.exceptions import InvalidTask

Array = npt.NDArray[np.float64]


def _as_matrix(value: npt.ArrayLike, what: str, owner: str) -> Array:
    matrix = np.array(value, dtype=float)  # a copy: callers may reuse their buffers
    if matrix.ndim == 1:
        matrix = matrix.reshape(1, -1)
    if matrix.ndim != 2:
        raise InvalidTask(f"{owner}: {what} must be 2-D (m, n), got shape {matrix.shape}")
    if not np.isfinite(matrix).all():
        raise InvalidTask(f"{owner}: {what} of shape {matrix.shape} contains NaN or inf")
    matrix.setflags(write=False)
    return matrix


def _as_vector(value: npt.ArrayLike, m: int, what: str, owner: str, allow_inf: bool) -> Array:
    vector = np.array(value, dtype=float)
    if vector.ndim == 0:
        vector = np.full(m, float(vector))
    if vector.shape != (m,):
        raise InvalidTask(f"{owner}: {what} must have shape ({m},), got {vector.shape}")
    if np.isnan(vector).any():
        raise InvalidTask(f"{owner}: {what} contains NaN")
    if not allow_inf and np.isinf(vector).any():
        raise InvalidTask(f"{owner}: {what} contains inf")
    vector.setflags(write=False)
    return vector


@dataclass(frozen=True)
class Equality:
    """Rows ``A x = b``.

    Attributes:
        A: Task matrix, shape (m, n).
        b: Target, shape (m,).
        name: Label used in error messages and per-level results.
    """

    A: Array
    b: Array
    name: str = ""

    def __post_init__(self) -> None:
        owner = f"Equality {self.name!r}"
        A = _as_matrix(self.A, "A", owner)
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "b", _as_vector(self.b, A.shape[0], "b", owner, False))

    @property
    def n(self) -> int:
        """Number of variables (columns)."""
        return self.A.shape[1]

    @property
    def m(self) -> int:
        """Number of rows."""
        return self.A.shape[0]


@dataclass(frozen=True)
class Inequality:
    """Rows ``lower <= C x <= upper``; either side may be +-inf per row.

    Attributes:
        C: Task matrix, shape (m, n).
        lower: Lower bounds, shape (m,), ``-inf`` where absent.
        upper: Upper bounds, shape (m,), ``+inf`` where absent.
        name: Label used in error messages and per-level results.
    """

    C: Array
    lower: Array
    upper: Array
    name: str = ""

    def __post_init__(self) -> None:
        owner = f"Inequality {self.name!r}"
        C = _as_matrix(self.C, "C", owner)
        m = C.shape[0]
        lower = _as_vector(self.lower, m, "lower", owner, True)
        upper = _as_vector(self.upper, m, "upper", owner, True)
        bad = np.flatnonzero(lower > upper)
        if bad.size:
            i = int(bad[0])
            raise InvalidTask(
                f"{owner}: lower > upper in {bad.size} row(s), first row {i}: "
                f"{lower[i]} > {upper[i]}"
            )
        if np.isposinf(lower).any() or np.isneginf(upper).any():
            raise InvalidTask(f"{owner}: lower = +inf or upper = -inf makes a row infeasible")
        object.__setattr__(self, "C", C)
        object.__setattr__(self, "lower", lower)
        object.__setattr__(self, "upper", upper)

    @property
    def n(self) -> int:
        """Number of variables (columns)."""
        return self.C.shape[1]

    @property
    def m(self) -> int:
        """Number of rows."""
        return self.C.shape[0]


Rows = Equality | Inequality
"""Either kind of row block a :class:`Level` holds."""


@dataclass(frozen=True)
class Level:
    """Tasks of equal priority.

    Attributes:
        tasks: The tasks of the level.
        name: Label used in error messages and per-level results.
        equalities: The level's equality tasks.
        inequalities: The level's inequality tasks.
        A: Stacked equality rows, in the order of ``tasks``, shape (m_eq, n).
        b: Stacked equality targets, shape (m_eq,).
        C: Stacked inequality rows, shape (m_in, n).
        lower: Stacked lower bounds, shape (m_in,).
        upper: Stacked upper bounds, shape (m_in,).
    """

    tasks: tuple[Rows, ...]
    name: str = ""
    equalities: tuple[Equality, ...] = field(init=False, repr=False, compare=False)
    inequalities: tuple[Inequality, ...] = field(init=False, repr=False, compare=False)
    A: Array = field(init=False, repr=False, compare=False)
    b: Array = field(init=False, repr=False, compare=False)
    C: Array = field(init=False, repr=False, compare=False)
    lower: Array = field(init=False, repr=False, compare=False)
    upper: Array = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        tasks = tuple(self.tasks) if not isinstance(self.tasks, Equality | Inequality) else (
            self.tasks,
        )
        for i, task in enumerate(tasks):
            if not isinstance(task, Equality | Inequality):
                raise InvalidTask(
                    f"Level {self.name!r}: task {i} is a {type(task).__name__}, "
                    "expected hqp.Equality or hqp.Inequality"
                )
        widths = {task.n for task in tasks}
        if len(widths) > 1:
            first = tasks[0]
            other = next(t for t in tasks if t.n != first.n)
            raise InvalidTask(
                f"Level {self.name!r}: task {other.name!r} has {other.n} columns but task "
                f"{first.name!r} has {first.n}"
            )
        object.__setattr__(self, "tasks", tasks)
        self._stack_rows()

    @property
    def n(self) -> int | None:
        """Number of variables, ``None`` for a level without tasks."""
        return self.tasks[0].n if self.tasks else None

    def _stack_rows(self) -> None:
        """Stack the rows once (solvers read them on every call)."""
        equalities = tuple(t for t in self.tasks if isinstance(t, Equality))
        inequalities = tuple(t for t in self.tasks if isinstance(t, Inequality))
        n = self.n or 0
        values = {
            "equalities": equalities,
            "inequalities": inequalities,
            "A": _concatenate([t.A for t in equalities], (0, n)),
            "b": _concatenate([t.b for t in equalities], (0,)),
            "C": _concatenate([t.C for t in inequalities], (0, n)),
            "lower": _concatenate([t.lower for t in inequalities], (0,)),
            "upper": _concatenate([t.upper for t in inequalities], (0,)),
        }
        for key, value in values.items():
            object.__setattr__(self, key, value)


def _concatenate(parts: Sequence[Array], empty_shape: tuple[int, ...]) -> Array:
    if not parts:
        return np.zeros(empty_shape)
    if len(parts) == 1:
        return parts[0]
    stacked = np.concatenate(parts, axis=0)
    stacked.setflags(write=False)
    return stacked


@dataclass(frozen=True)
class Stack:
    """Levels in decreasing priority, with optional hard bounds ``lb <= x <= ub``.

    The hard bounds are always satisfied: they constrain every level.

    Attributes:
        levels: Levels, highest priority first.
        lb: Lower bounds on ``x``, shape (n,), or ``None``; ``-inf`` allowed.
        ub: Upper bounds on ``x``, shape (n,), or ``None``; ``+inf`` allowed.
        n: Number of variables, inferred from the tasks or the bounds.
    """

    levels: tuple[Level, ...]
    lb: Array | None = None
    ub: Array | None = None
    n: int = field(init=False)

    def __post_init__(self) -> None:
        levels = (self.levels,) if isinstance(self.levels, Level) else tuple(self.levels)
        for i, level in enumerate(levels):
            if not isinstance(level, Level):
                raise InvalidTask(
                    f"Stack: level {i} is a {type(level).__name__}, expected hqp.Level"
                )
        widths = {(k, level.n) for k, level in enumerate(levels) if level.n is not None}
        n_values = {n for _, n in widths}
        if len(n_values) > 1:
            k0, n0 = min(widths)
            k1, n1 = next((k, n) for k, n in sorted(widths) if n != n0)
            raise InvalidTask(
                f"Stack: level {k1} ({levels[k1].name!r}) has {n1} columns but level {k0} "
                f"({levels[k0].name!r}) has {n0}"
            )
        n = n_values.pop() if n_values else None
        for attr in ("lb", "ub"):
            value = getattr(self, attr)
            if value is not None and n is None:
                n = int(np.size(value))
        if n is None:
            raise InvalidTask("Stack: cannot infer n: no level has a task and no bounds are given")
        lb = None if self.lb is None else _as_vector(self.lb, n, "lb", "Stack", True)
        ub = None if self.ub is None else _as_vector(self.ub, n, "ub", "Stack", True)
        if lb is not None and ub is not None:
            bad = np.flatnonzero(lb > ub)
            if bad.size:
                i = int(bad[0])
                raise InvalidTask(f"Stack: lb > ub at index {i}: {lb[i]} > {ub[i]}")
        if lb is not None and np.isposinf(lb).any():
            raise InvalidTask("Stack: lb contains +inf")
        if ub is not None and np.isneginf(ub).any():
            raise InvalidTask("Stack: ub contains -inf")
        object.__setattr__(self, "levels", levels)
        object.__setattr__(self, "lb", lb)
        object.__setattr__(self, "ub", ub)
        object.__setattr__(self, "n", n)

    @property
    def has_bounds(self) -> bool:
        """Whether any hard bound is finite."""
        return any(
            v is not None and np.isfinite(v).any() for v in (self.lb, self.ub)
        )

    @property
    def has_inequalities(self) -> bool:
        """Whether any level holds an inequality task."""
        return any(level.inequalities for level in self.levels)
