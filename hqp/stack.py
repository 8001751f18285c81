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

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from hqp.exceptions import InvalidTask

Array = npt.NDArray[np.float64]


def _as_matrix(value: npt.ArrayLike, what: str, owner: str) -> Array:
    matrix = np.array(value, dtype=float)  # a copy: callers may reuse their buffers
    if matrix.ndim != 2:
        if matrix.ndim != 1:
            raise InvalidTask(f"{owner}: {what} must be 2-D (m, n), got shape {matrix.shape}")
        matrix = matrix.reshape(1, -1)
    # One reduction: a NaN or inf anywhere makes the sum non-finite (overflow
    # of finite entries is told apart by the exact test).
    if not math.isfinite(matrix.sum()) and not np.isfinite(matrix).all():
        raise InvalidTask(f"{owner}: {what} of shape {matrix.shape} contains NaN or inf")
    matrix.setflags(write=False)
    return matrix


def _as_vector(value: npt.ArrayLike, m: int, what: str, owner: str) -> Array:
    vector = np.array(value, dtype=float)
    if vector.shape != (m,):
        if vector.ndim != 0:
            raise InvalidTask(f"{owner}: {what} must have shape ({m},), got {vector.shape}")
        vector = np.full(m, float(vector))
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
        b = _as_vector(self.b, A.shape[0], "b", owner)
        if not math.isfinite(b.sum()):
            what = "NaN" if np.isnan(b).any() else "inf"
            raise InvalidTask(f"{owner}: b contains {what}")
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "b", b)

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
        lower = _as_vector(self.lower, m, "lower", owner)
        upper = _as_vector(self.upper, m, "upper", owner)
        # NaN fails every comparison, so one fused test covers all the cases.
        if not ((lower <= upper) & (lower < np.inf) & (upper > -np.inf)).all():
            self._explain_bounds(owner, lower, upper)
        object.__setattr__(self, "C", C)
        object.__setattr__(self, "lower", lower)
        object.__setattr__(self, "upper", upper)

    @staticmethod
    def _explain_bounds(owner: str, lower: Array, upper: Array) -> None:
        for what, vector in (("lower", lower), ("upper", upper)):
            if np.isnan(vector).any():
                raise InvalidTask(f"{owner}: {what} contains NaN")
        bad = np.flatnonzero(lower > upper)
        if bad.size:
            i = int(bad[0])
            raise InvalidTask(
                f"{owner}: lower > upper in {bad.size} row(s), first row {i}: "
                f"{lower[i]} > {upper[i]}"
            )
        raise InvalidTask(f"{owner}: lower = +inf or upper = -inf makes a row infeasible")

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
        tasks = self.tasks
        tasks = (tasks,) if isinstance(tasks, Equality | Inequality) else tuple(tasks)
        equalities: list[Equality] = []
        inequalities: list[Inequality] = []
        first: Rows | None = None
        for i, task in enumerate(tasks):
            if isinstance(task, Equality):
                equalities.append(task)
            elif isinstance(task, Inequality):
                inequalities.append(task)
            else:
                raise InvalidTask(
                    f"Level {self.name!r}: task {i} is a {type(task).__name__}, "
                    "expected hqp.Equality or hqp.Inequality"
                )
            if first is None:
                first = task
            elif task.n != first.n:
                raise InvalidTask(
                    f"Level {self.name!r}: task {task.name!r} has {task.n} columns but task "
                    f"{first.name!r} has {first.n}"
                )
        # Stacked once: solvers read them on every call.
        n = 0 if first is None else first.n
        set_field = object.__setattr__
        set_field(self, "tasks", tasks)
        set_field(self, "equalities", tuple(equalities))
        set_field(self, "inequalities", tuple(inequalities))
        set_field(self, "A", _concatenate([t.A for t in equalities], (0, n)))
        set_field(self, "b", _concatenate([t.b for t in equalities], (0,)))
        set_field(self, "C", _concatenate([t.C for t in inequalities], (0, n)))
        set_field(self, "lower", _concatenate([t.lower for t in inequalities], (0,)))
        set_field(self, "upper", _concatenate([t.upper for t in inequalities], (0,)))

    @property
    def n(self) -> int | None:
        """Number of variables, ``None`` for a level without tasks."""
        return self.tasks[0].n if self.tasks else None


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
        lb = None if self.lb is None else _as_vector(self.lb, n, "lb", "Stack")
        ub = None if self.ub is None else _as_vector(self.ub, n, "ub", "Stack")
        for what, vector in (("lb", lb), ("ub", ub)):
            if vector is not None and np.isnan(vector).any():
                raise InvalidTask(f"Stack: {what} contains NaN")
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

    def full_bounds(self) -> tuple[Array, Array]:
        """``(lb, ub)`` as arrays of shape (n,), infinite where absent."""
        lb = self.lb if self.lb is not None else np.full(self.n, -np.inf)
        ub = self.ub if self.ub is not None else np.full(self.n, np.inf)
        return lb, ub
