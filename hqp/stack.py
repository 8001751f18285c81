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

from hqp import _checks
from hqp.exceptions import InvalidTask

Array = npt.NDArray[np.float64]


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
        try:
            A = _checks.matrix(self.A, "A")
            b = _checks.vector(self.b, A.shape[0], "b")
            # One reduction; the sum of finite entries may overflow, hence the exact test.
            if not math.isfinite(b.sum()) and not np.isfinite(b).all():
                raise InvalidTask(f"b contains {'NaN' if np.isnan(b).any() else 'inf'}")
        except InvalidTask as error:
            raise InvalidTask(f"Equality {self.name!r}: {error}") from None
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
        try:
            C = _checks.matrix(self.C, "C")
            lower = _checks.vector(self.lower, C.shape[0], "lower")
            upper = _checks.vector(self.upper, C.shape[0], "upper")
            # NaN fails every comparison, so one fused test covers all the cases.
            if not ((lower <= upper) & (lower < np.inf) & (upper > -np.inf)).all():
                _explain_bounds(lower, upper)
        except InvalidTask as error:
            raise InvalidTask(f"Inequality {self.name!r}: {error}") from None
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


def _explain_bounds(lower: Array, upper: Array) -> None:
    """Raise the first reason why some row of ``lower <= C x <= upper`` is unusable."""
    for what, vector in (("lower", lower), ("upper", upper)):
        if np.isnan(vector).any():
            raise InvalidTask(f"{what} contains NaN")
    bad = np.flatnonzero(lower > upper)
    if bad.size:
        i = int(bad[0])
        raise InvalidTask(
            f"lower > upper in {bad.size} row(s), first row {i}: {lower[i]} > {upper[i]}"
        )
    raise InvalidTask("lower = +inf or upper = -inf makes a row infeasible")


Rows = Equality | Inequality
"""Either kind of row block a :class:`Level` holds."""

# isinstance takes a tuple faster than the union, which `|` would also build at each call.
ROW_TYPES = (Equality, Inequality)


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
        tasks = (tasks,) if isinstance(tasks, ROW_TYPES) else tuple(tasks)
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
            if not isinstance(level, Level):  # an Equality has .n too: it would fail late
                raise InvalidTask(
                    f"Stack: level {i} is a {type(level).__name__}, expected hqp.Level"
                )
        n = _common_width(levels)
        if n is None:
            n = next((int(np.size(v)) for v in (self.lb, self.ub) if v is not None), None)
        if n is None:
            raise InvalidTask("Stack: cannot infer n: no level has a task and no bounds are given")
        lb, ub = self.lb, self.ub
        if lb is not None or ub is not None:
            try:
                lb, ub = _hard_bounds(lb, ub, n)
            except InvalidTask as error:
                raise InvalidTask(f"Stack: {error}") from None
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


def _common_width(levels: tuple[Level, ...]) -> int | None:
    """The number of columns every level with tasks shares, ``None`` if none has tasks.

    Raises:
        InvalidTask: Two levels differ in width.
    """
    widths = [(k, level.n) for k, level in enumerate(levels) if level.n is not None]
    if not widths:
        return None
    k0, n0 = widths[0]
    for k1, n1 in widths:
        if n1 != n0:
            raise InvalidTask(
                f"Stack: level {k1} ({levels[k1].name!r}) has {n1} columns but level {k0} "
                f"({levels[k0].name!r}) has {n0}"
            )
    return n0


def _hard_bounds(
    lb: npt.ArrayLike | None, ub: npt.ArrayLike | None, n: int
) -> tuple[Array | None, Array | None]:
    """``lb`` and ``ub`` as read-only vectors of ``n`` entries (``None`` stays ``None``).

    Raises:
        InvalidTask: A bound of another shape, with NaN, ``lb > ub``, ``lb = +inf``
            or ``ub = -inf``.
    """
    lb = None if lb is None else _checks.vector(lb, n, "lb")
    ub = None if ub is None else _checks.vector(ub, n, "ub")
    for what, vector in (("lb", lb), ("ub", ub)):
        if vector is not None and np.isnan(vector).any():
            raise InvalidTask(f"{what} contains NaN")
    if lb is not None and ub is not None:
        bad = np.flatnonzero(lb > ub)
        if bad.size:
            i = int(bad[0])
            raise InvalidTask(f"lb > ub at index {i}: {lb[i]} > {ub[i]}")
    if lb is not None and np.isposinf(lb).any():
        raise InvalidTask("lb contains +inf")
    if ub is not None and np.isneginf(ub).any():
        raise InvalidTask("ub contains -inf")
    return lb, ub
