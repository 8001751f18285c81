"""The cascade's warm path in one kernel call, and the warm-start points it leaves.

:class:`OneCallPath` stacks a stack's rows into two arrays, calls
:func:`~hqp.solvers._warm_kernel.warm_solve` once and packages its answer as
the :class:`~hqp.Solution` the Python path would have returned (bit for bit).
The kernel's warm-start points are queued and written into the cascade's
``_previous`` only when the Python path needs them.
"""

from __future__ import annotations

import time
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from hqp.solution import Solution, solution_of_residuals
from hqp.solvers import _warm_kernel
from hqp.solvers.active_set import ActiveSetMemory
from hqp.solvers.cascade_options import CascadeOptions
from hqp.solvers.level_qp import TIE_BREAK_SLOT
from hqp.stack import Stack

Array = npt.NDArray[np.float64]


class OneCallPath:
    """A :class:`~hqp.solvers.cascade.CascadeSolver`'s solves in one kernel call each.

    Args:
        name: The solver's name (:attr:`Solution.solver`).
        options: The cascade's options (compiled, no regularisation).
        active: The cascade's active-set memory (read, and updated on success).
        previous: The cascade's warm-start points per slot (written by :meth:`flush`).
    """

    def __init__(
        self,
        name: str,
        options: CascadeOptions,
        active: ActiveSetMemory,
        previous: dict[int, tuple[Array, Array]],
    ) -> None:
        self._name = name
        self._options = options
        self._active = active
        self._previous = previous
        # The last solves' warm starts, not yet written into previous: (slots
        # written as bits of slot + 1, n, the kernel's counts, its warm starts).
        self._pending: list[tuple[int, int, list[int], Array]] = []
        self._pending_slots = 0
        self._arguments = KernelArgumentBuffers()
        self._counts = np.zeros(0, np.int64)  # the kernel's counts (output argument)
        # What each kernel outcome means (_record_of's answers, by outcome).
        self._records: dict[tuple[int, ...], tuple[Any, ...]] = {}

    def clear(self) -> None:
        """Forget the queued warm-start points."""
        self._pending.clear()
        self._pending_slots = 0

    def solve(self, stack: Stack, start: float) -> Solution | None:
        """The solve in one call of :func:`~hqp.solvers._warm_kernel.warm_solve`, or ``None``.

        The kernel is the Python path's steps bit for bit, where every QP is
        settled by a remembered active set; it answers ``None`` (nothing
        changed) otherwise, and for rows that are not C-ordered (numpy's
        products on them may round differently).
        """
        arguments = self._arguments.of(stack)
        if arguments is None:
            return None
        count = len(stack.levels)
        opt = self._options
        counts = self._counts
        if counts.size != 3 * count + 5:
            counts = self._counts = np.zeros(3 * count + 5, np.int64)
        try:
            values = _warm_kernel.warm_solve(
                *arguments,
                self._active.packed(count),
                opt.rank_tolerance,
                opt.feasibility_tolerance,
                opt.freeze_margin,
                counts,
            )
        except np.linalg.LinAlgError:  # an SVD did not converge: the Python path's fallback
            return None
        if not values.size:
            return None
        n = stack.n
        counts = counts.tolist()
        reused, skipped = self._record(counts, count, n, values[n + 3 * count :])
        extras = {
            "backend_qps": (),
            "reused_active_sets": reused,
            "polished_answers": (),
            "fallback_qps": (),
            "skipped_levels": skipped,
            "iterations": {},
            "null_space_dim": counts[-1],
        }
        residuals = values[n : n + 3 * count].tolist()  # equalities, inequalities, scales
        return solution_of_residuals(
            stack,
            values[:n],
            (residuals[:count], residuals[count : 2 * count], residuals[2 * count :]),
            solve_time=time.perf_counter() - start,
            solver=self._name,
            tolerance=opt.residual_tolerance,
            extras=extras,
        )

    def _record(
        self, counts: list[int], count: int, n: int, warm: Array
    ) -> tuple[tuple[int, ...], tuple[int, ...]]:
        """Keep what the kernel's solve changed: active sets, warm starts; extras' slot lists.

        The warm-start points are queued, written into ``_previous`` by :meth:`flush`.
        """
        outcome = tuple(counts[: 2 * count + 2])  # per slot its kind, then the set it used
        record = self._records.get(outcome)
        if record is None:
            if len(self._records) >= 64:  # a bound on memory; outcomes repeat in a sequence
                self._records.clear()
            record = self._records[outcome] = _record_of(outcome, count)
        reused, skipped, adopted, written = record
        for key in adopted:
            self._active.adopt(key, TIE_BREAK_SLOT)
        # Queue the solve's warm-start points (the later ones win, slot by slot).
        if written & self._pending_slots == self._pending_slots:
            self._pending.clear()  # every slot they wrote is written again
            self._pending_slots = 0
        elif len(self._pending) >= 16:
            self.flush()
        self._pending.append((written, n, counts, warm))
        self._pending_slots |= written
        return reused, skipped

    def flush(self) -> None:
        """Write the queued warm-start points into ``_previous`` (oldest first)."""
        for written, n, counts, warm in self._pending:
            count = (len(counts) - 5) // 3
            slack_ptr = [offset + (count + 1) * n for offset in counts[2 * count + 2 :]]
            for row in range(count + 1):
                key = TIE_BREAK_SLOT if row == count else row
                if written >> (key + 1) & 1:
                    w = np.zeros(0) if row == count else warm[slack_ptr[row] : slack_ptr[row + 1]]
                    self._previous[key] = (warm[row * n : (row + 1) * n], w)
        self._pending.clear()
        self._pending_slots = 0


def _record_of(
    outcome: tuple[int, ...], count: int
) -> tuple[tuple[int, ...], tuple[int, ...], tuple[int, ...], int]:
    """What a kernel outcome (per slot its kind, then the set it used) means for the cascade.

    Returns:
        The slots whose remembered set was reused, the skipped ones (both for
        the extras), the slots that adopt the tie-break's set, and the slots
        whose warm-start point the kernel wrote (as bits of ``slot + 1``).
    """
    kinds, used = outcome[: count + 1], outcome[count + 1 :]
    reused, skipped, adopted, written = [], [], [], 0
    for slot, kind in enumerate(kinds):
        key = TIE_BREAK_SLOT if slot == count else slot
        if kind == _warm_kernel.REUSED:
            reused.append(key)
            if used[slot] == 1:
                adopted.append(key)
        elif kind == _warm_kernel.SKIPPED:
            skipped.append(key)
        if kind in (_warm_kernel.CLOSED_FORM, _warm_kernel.REUSED):
            written |= 1 << (key + 1)
    return tuple(reused), tuple(skipped), tuple(adopted), written


KernelArguments = tuple[Array, Array, npt.NDArray[np.int64], int]
"""The stack's part of :func:`~hqp.solvers._warm_kernel.warm_solve`'s arguments:
rows, vectors, level shapes and the bound-row count."""


class _Layout(NamedTuple):
    """The kernel's arguments for one stack structure: buffers the rows are copied into.

    Attributes:
        key: The structure (:meth:`KernelArgumentBuffers.of`'s key).
        rows: The rows' buffer, shape (m, n).
        vectors: The vectors' buffer.
        shapes: Per level its equality and inequality row counts and whether it
            has tasks, shape (L, 3).
        bound_rows: The identity rows of the finite hard bounds, shape (k, n), or none.
        finite: The indices of those bounds, shape (k,).
    """

    key: tuple[Any, ...]
    rows: Array
    vectors: Array
    shapes: npt.NDArray[np.int64]
    bound_rows: list[Array]
    finite: npt.NDArray[np.intp]


class KernelArgumentBuffers:
    """:func:`kernel_arguments` without re-assembling what the stack's structure fixes.

    The level shapes, the hard bounds' identity rows and the two buffers are
    kept for the last structure seen (each level's row counts and whether it
    has tasks, ``n``, which hard bounds are finite); a solve on that structure
    only copies the rows and vectors into the buffers, one call each. The
    buffers are the kernel's input only (nothing it returns refers to them),
    so the next solve may overwrite them. A stack whose rows and vectors
    already lie in the kernel's order in one buffer (a
    :class:`hqp.StackBuilder`'s, without hard bounds) is handed over as two
    views of it, nothing copied. The answer is :func:`kernel_arguments`' bit
    for bit.
    """

    def __init__(self) -> None:
        self._layout: _Layout | None = None
        # The last stack and its parts: a StackBuilder hands the same stack,
        # its arrays updated in place, at every step.
        self._stack: Stack | None = None
        self._parts: tuple[list[Array], list[Array], tuple[Any, ...]] = ([], [], ())
        # Its rows and vectors as views of one buffer, where they lie in the kernel's
        # order there (a StackBuilder's stack): nothing to copy.
        self._views: tuple[Array, Array] | None = None

    def of(self, stack: Stack) -> KernelArguments | None:
        """:func:`kernel_arguments` of ``stack``, in this object's buffers (or views of its own)."""
        if stack is self._stack:
            rows, vectors, key = self._parts
        else:
            parts = _parts(stack)
            if parts is None:
                return None
            self._stack, self._parts = stack, parts
            rows, vectors, key = parts
            self._views = _views(rows, vectors, stack.n)
        bounded = stack.lb is not None or stack.ub is not None
        if bounded:  # their values may change from one solve of the stack to the next
            lb, ub = stack.full_bounds()
            key = (*key, (np.isfinite(lb) | np.isfinite(ub)).tobytes())
        layout = self._layout
        if layout is None or layout.key != key:
            layout = self._layout = _layout(stack, key)
        if not layout.rows.shape[0]:
            return None
        finite = layout.finite
        if finite.size:
            rows, vectors = rows + layout.bound_rows, [*vectors, lb[finite], ub[finite]]
        elif self._views is not None:
            return self._views[0], self._views[1], layout.shapes, 0
        np.concatenate(rows, out=layout.rows)
        if vectors:
            np.concatenate(vectors, out=layout.vectors)
        return layout.rows, layout.vectors, layout.shapes, finite.size


def _views(rows: list[Array], vectors: list[Array], n: int) -> tuple[Array, Array] | None:
    """``np.concatenate`` of the rows and of the vectors as views, where that needs no copy.

    Where each list's arrays lie end to end in one writable float64 buffer (the
    kernel reads its arguments only; a read-only array would be another
    specialisation of it), the concatenation is a view of that buffer.
    """
    if not rows:
        return None
    joined_rows, joined_vectors = _joined(rows), _joined(vectors)
    if joined_rows is None or joined_vectors is None:
        return None
    return joined_rows.reshape(-1, n), joined_vectors


def _joined(parts: list[Array]) -> Array | None:
    """The 1-D view of the one buffer the parts fill end to end, in order, or ``None``."""
    if not parts:
        return None
    base = parts[0].base
    if not (
        isinstance(base, np.ndarray)
        and base.dtype == np.float64
        and base.ndim == 1
        and base.flags.c_contiguous
        and base.flags.writeable
    ):
        return None
    first = address = parts[0].__array_interface__["data"][0]
    for part in parts:
        if (
            part.base is not base
            or part.dtype != np.float64
            or not part.flags.c_contiguous
            or part.__array_interface__["data"][0] != address
        ):
            return None
        address += part.nbytes
    start = (first - base.__array_interface__["data"][0]) // base.itemsize
    return base[start : start + (address - first) // base.itemsize]


def _parts(stack: Stack) -> tuple[list[Array], list[Array], tuple[Any, ...]] | None:
    """The stack's nonempty row blocks and their vectors, in the kernel's order; its structure.

    ``None`` where the kernel does not answer: no levels, rows that are not C-ordered.
    """
    levels = stack.levels
    if not levels:
        return None
    shape: list[int] = [stack.n]
    rows, inequality_rows, b, lower, upper = [], [], [], [], []
    for level in levels:
        A = level.A
        C = level.C
        if not (A.flags.c_contiguous and C.flags.c_contiguous):
            return None
        m = len(A)  # the row counts (both arrays are 2-D); len is the cheaper call
        p = len(C)
        shape += (m, p, 1 if level.tasks else 0)
        if m:  # a level without tasks has (0, 0) arrays
            rows.append(A)
            b.append(level.b)
        if p:
            inequality_rows.append(C)
            lower.append(level.lower)
            upper.append(level.upper)
    rows += inequality_rows  # in place: no new lists
    b += lower
    b += upper
    return rows, b, tuple(shape)


def _layout(stack: Stack, key: tuple[Any, ...]) -> _Layout:
    """The buffers and fixed arguments for ``stack``'s structure (``key``)."""
    levels, n = len(stack.levels), stack.n
    shapes = np.array(key[1 : 1 + 3 * levels], np.int64).reshape(levels, 3)
    finite = np.zeros(0, np.intp)
    if stack.lb is not None or stack.ub is not None:
        lb, ub = stack.full_bounds()
        finite = np.flatnonzero(np.isfinite(lb) | np.isfinite(ub))
    bound_rows = [np.eye(n)[finite]] if finite.size else []
    m = int(shapes[:, 0].sum() + shapes[:, 1].sum()) + finite.size
    vectors = np.empty(int(shapes[:, 0].sum() + 2 * shapes[:, 1].sum()) + 2 * finite.size)
    return _Layout(key, np.empty((m, n)), vectors, shapes, bound_rows, finite)


def kernel_arguments(stack: Stack) -> KernelArguments | None:
    """The stack's rows, vectors, level shapes and bound-row count for the kernel.

    The reference :class:`KernelArgumentBuffers` is tested against (it keeps
    buffers; this assembles everything anew).

    ``None`` where the kernel does not answer: no levels, no rows, rows that
    are not C-ordered.
    """
    levels = stack.levels
    if not levels:
        return None
    shape: list[int] = []
    rows, inequality_rows, b, lower, upper = [], [], [], [], []
    for level in levels:
        A, C = level.A, level.C
        if not (A.flags.c_contiguous and C.flags.c_contiguous):
            return None
        shape += (A.shape[0], C.shape[0], 1 if level.tasks else 0)
        if A.shape[0]:  # a level without tasks has (0, 0) arrays
            rows.append(A)
        if C.shape[0]:
            inequality_rows.append(C)
        b.append(level.b)
        lower.append(level.lower)
        upper.append(level.upper)
    rows += inequality_rows
    vectors = b + lower + upper
    bound_rows = 0
    if (stack.lb is not None or stack.ub is not None) and stack.has_bounds:
        lb, ub = stack.full_bounds()
        finite = np.flatnonzero(np.isfinite(lb) | np.isfinite(ub))
        rows.append(np.eye(stack.n)[finite])
        vectors += [lb[finite], ub[finite]]
        bound_rows = finite.size
    if not rows:
        return None
    shapes = np.array(shape, np.int64).reshape(len(levels), 3)
    return np.concatenate(rows), np.concatenate(vectors), shapes, bound_rows
