r"""daqp-hierarchical's common path: the rows as they are, one DAQP call, certified after.

:mod:`hqp.solvers.daqp_hierarchy` rewrites every level before its DAQP call
(an SVD per level, rows of one norm, a rank decision) because DAQP weighs
each row by its norm: level ``k`` minimises
:math:`\sum_i (r_i / \|a_i\|)^2` where the cascades minimise
:math:`\sum_i r_i^2` (``r_i`` the residual of row ``i``: ``a_i x - b_i``, or
the violation of an inequality row). That weighting changes the optimum only
where residuals are left, so this path calls DAQP on the unit-scaled rows as
the stack holds them and returns the point only when it is certified to be
the rewritten call's point, up to DAQP's tolerances:

* every level is either met (residual at most :data:`MET_TOLERANCE` of its
  scale), where weights do not matter, or every row on which it leaves a
  residual has one norm: the gradients of the two objectives are then
  proportional at the point, so it is optimal for both (both are convex and
  ``C^1`` on the set the levels above leave), and the optimal sets, on which
  the levels below are solved, are the same (the residuals at the optimum are
  unique);
* each level's equality rows (and ``l = u`` rows), projected out of the span
  of those above, are certified full rank and conditioned within the
  hierarchy's :data:`~hqp.solvers.daqp_hierarchy.CONDITION_LIMIT`: the
  rewriting would have dropped nothing and would not have handed the stack
  to the cascade. The certificate is one Cholesky factor ``L`` of the
  stacked rows' Gram matrix: level ``k``'s projected rows have the singular
  values of its diagonal block ``L_kk``, and
  :math:`\sigma_{max}/\sigma_{min} \le \|L_{kk}\|_F \|L_{kk}^{-1}\|_F`.
  A last level whose equality rows are ``c I`` over all ``n`` variables (a
  posture or damping level, as in IK) needs no factor: projected out of any
  span of rank ``r``, its singular values are exactly ``c`` (``n - r`` times)
  and 0, so the rewriting keeps ``n - r`` directions of one spread, and its
  rows share one norm;
* no damping (the caller's test), no zero row, row norms within
  :data:`NORM_RANGE` (so that the sums of squares below neither overflow nor
  underflow), and DAQP reports success.

A level left unmet on equality rows of unequal norms (and no violated
inequality row) is re-weighted as the rewriting does, without its rank
decisions, which the certificate made moot: its rows become ``U^T A`` (``U``
the eigenvectors of ``A A^T``: orthogonal rows, the same residual) mixed by a
Hadamard matrix into rows of one norm, and DAQP is called once more.

Otherwise :func:`certified_solve` returns ``None`` and the caller rewrites
the levels; that path stays the reference this one is tested against. What
depends only on the stack's structure (row counts per level, hard bounds or
not) is kept per structure in a :class:`StructureCache`.
"""

from __future__ import annotations

import math
import time
from typing import Any, NamedTuple

import daqp
import numpy as np
import numpy.typing as npt

from hqp.solution import LevelResult, Solution, Status, bound_violation
from hqp.solvers.level_qp import qp_budget
from hqp.stack import Stack

Array = npt.NDArray[np.float64]

_INF = 1e30  # DAQP's infinity

daqp_kernels: Any = None  # hqp.solvers.daqp_kernels, imported on first use (numba: about 1 s)

MET_TOLERANCE = 1e-9
"""A level left with at most this residual, relative to its scale, is met: its weights are moot."""

ZERO_RESIDUAL = 1e-9
"""A unit-scaled row whose residual is at most this (times ``1 + |y|``) leaves none."""

EQUAL_NORMS = 1e-12
"""Row norms within this relative spread are one norm."""

_TOLERANCES = (MET_TOLERANCE, ZERO_RESIDUAL, EQUAL_NORMS)

SOLVER_NAME = "daqp-hierarchical"
"""The solver that reports the certified solutions."""

NORM_RANGE = (1e-100, 1e100)
"""Row norms the certified path takes; rows outside go to the rewriting path."""


class _Structure(NamedTuple):
    """What a stack's row counts fix: DAQP's arguments and the bookkeeping of the checks."""

    rows: int
    simple: int  # DAQP simple bounds (the hard bounds): n or 0
    break_points: npt.NDArray[np.intc]
    sense: npt.NDArray[np.int32]
    settings: dict[str, Any]
    identity_level: int  # the last level if it has n equality rows, else -1
    level_rows: npt.NDArray[np.int64]  # per level: start, end of equalities, end
    buffers: _Buffers
    destinations: tuple[tuple[tuple[Array, Array] | None, tuple[Array, Array, Array] | None], ...]
    """Per level, views of ``buffers`` that take its ``(A, b)`` and its ``(C, lower,
    upper)`` (``None`` where it has no such rows): the stack's rows are copied
    straight into place (an equality row's upper bound is written by
    :func:`~hqp.solvers.daqp_kernels.prepare`)."""


class _Buffers(NamedTuple):
    """Scratch arrays of one structure, overwritten by every solve (none outlives it)."""

    M: Array
    lower: Array
    upper: Array
    unit: Array
    norms: Array
    daqp_lower: Array
    daqp_upper: Array
    fixed: npt.NDArray[np.int64]
    factor: Array
    y: Array
    r: Array
    results: Array
    codes: npt.NDArray[np.int64]
    mixed: npt.NDArray[np.bool_]
    unmixed: npt.NDArray[np.bool_]  # all False, never written


class StructureCache:
    """DAQP's arguments and the checks' bookkeeping, per stack structure (a few at most)."""

    LIMIT = 32

    def __init__(self) -> None:
        self._entries: dict[tuple[Any, ...], _Structure] = {}
        self.reweigh: dict[tuple[Any, ...], frozenset[int]] = {}
        """Per structure, the levels the last solve re-weighted and left unmet: the
        next solve (a slowly varying stack) re-weights them before its first call."""

    def get(self, key: tuple[Any, ...], settings: dict[str, Any]) -> _Structure:
        """The structure for ``key`` (``(n, bounds, (m_eq, m_in) per level[, "mixed"])``)."""
        structure = self._entries.get(key)
        if structure is None:
            if len(self._entries) >= self.LIMIT:
                self._entries.clear()
                self.reweigh.clear()
            structure = self._entries[key] = _make_structure(key, settings)
        return structure


def _make_structure(key: tuple[Any, ...], settings: dict[str, Any]) -> _Structure:
    n, bounds, counts = key[:3]
    points, level_rows = [0], []
    count = 0
    for equalities, inequalities in counts:
        level_rows.append((count, count + equalities, count + equalities + inequalities))
        count += equalities + inequalities
        if equalities + inequalities:
            points.append(count)
    simple = n if bounds else 0
    budget = qp_budget(n, count)
    levels = len(counts)
    buffers = _make_buffers(n, simple, count, levels)
    M, lower, upper = buffers.M, buffers.lower, buffers.upper
    return _Structure(
        rows=count,
        simple=simple,
        break_points=np.asarray([simple + point for point in points], dtype=np.intc),
        sense=np.zeros(simple + count, dtype=np.int32),
        settings={"iter_limit": budget.iterations, "time_limit": budget.seconds, **settings},
        identity_level=levels - 1 if counts and counts[-1][0] == n else -1,
        level_rows=np.asarray(level_rows, dtype=np.int64).reshape(levels, 3),
        buffers=buffers,
        destinations=tuple(
            (
                (M[start:middle], lower[start:middle]) if middle > start else None,
                (M[middle:end], lower[middle:end], upper[middle:end]) if end > middle else None,
            )
            for start, middle, end in level_rows
        ),
    )


def _make_buffers(n: int, simple: int, count: int, levels: int) -> _Buffers:
    size = min(count, n)
    return _Buffers(
        M=np.empty((count, n)), lower=np.empty(count), upper=np.empty(count),
        unit=np.empty((count, n)), norms=np.empty(count),
        daqp_lower=np.empty(simple + count), daqp_upper=np.empty(simple + count),
        fixed=np.empty((2, count), dtype=np.int64), factor=np.empty((2, size, size)),
        y=np.empty(count), r=np.empty(count), results=np.empty((levels, 3)),
        codes=np.empty(levels, dtype=np.int64), mixed=np.zeros(levels, dtype=np.bool_),
        unmixed=np.zeros(levels, dtype=np.bool_),
    )


def certified_solve(
    stack: Stack,
    cache: StructureCache,
    settings: dict[str, Any],
    condition_limit: float,
    tolerance: float,
    start: float,
) -> Solution | None:
    """DAQP on the stack's own rows, if its point can be certified (module docstring).

    Args:
        stack: The stack.
        cache: The structures seen so far.
        settings: DAQP settings; the iteration and time budget
            (:func:`~hqp.solvers.level_qp.qp_budget`) unless they give one.
        condition_limit: Largest certified spread of a level's projected singular values.
        tolerance: The solver's residual tolerance (relative), for the status.
        start: ``time.perf_counter()`` at the start of the solve [s].

    Returns:
        daqp-hierarchical's solution at the certified point (``x`` read-only;
        extras: DAQP's exit flag and iterations, ``certified: True``), or ``None``.
    """
    global daqp_kernels  # noqa: PLW0603 - numba is imported on the first certified solve
    if daqp_kernels is None:
        from hqp.solvers import daqp_kernels
    levels = stack.levels
    bounds = (stack.lb is not None or stack.ub is not None) and stack.has_bounds
    key = (stack.n, bounds, tuple([(lv.A.shape[0], lv.C.shape[0]) for lv in levels]))
    structure = cache.get(key, settings)
    if structure.rows == 0:
        return None
    # The key fixes every shape, so each copy is exact (no broadcasting).
    for level, (equalities, inequalities) in zip(levels, structure.destinations, strict=True):
        if equalities is not None:
            equalities[0][...] = level.A
            equalities[1][...] = level.b
        if inequalities is not None:
            inequalities[0][...] = level.C
            inequalities[1][...] = level.lower
            inequalities[2][...] = level.upper
    buffers = structure.buffers
    M, lower, upper = buffers.M, buffers.lower, buffers.upper
    if not _prepare(stack, structure, M, lower, upper, structure.identity_level,
                    condition_limit):
        return None
    reweighed = cache.reweigh.get(key, _NONE)
    iterations = 0
    for _ in range(2):  # the levels known to need it, then those found to
        if reweighed:
            called, *mixed = _mixed(stack, structure, M, lower, upper, reweighed, cache,
                                    settings)
            call = (_solve(called, stack.n)
                    if _prepare(stack, called, *mixed, -1, None) else None)
        else:
            call = _solve(structure, stack.n)
        if call is None:
            return None
        x, exitflag, more = call
        iterations += more
        judged = _judged(stack, structure, x, tolerance, reweighed)
        if not isinstance(judged, frozenset) or not judged - reweighed:
            break
        reweighed = reweighed | judged
    if judged is None or isinstance(judged, frozenset):
        return None
    results, met = judged
    if reweighed:
        cache.reweigh[key] = reweighed & _unmet(buffers.codes)
    elif key in cache.reweigh:
        del cache.reweigh[key]
    x.setflags(write=False)
    extras = {"exitflag": exitflag, "iterations": iterations, "augmented_levels": (),
              "certified": True, "reweighed_levels": tuple(sorted(reweighed)) if reweighed else ()}
    return Solution(x, results, Status.OPTIMAL if met else Status.RESIDUAL,
                    time.perf_counter() - start, SOLVER_NAME,
                    bound_violation(stack, x) if bounds else 0.0, extras)


_NONE: frozenset[int] = frozenset()


def _prepare(
    stack: Stack,
    structure: _Structure,
    M: Array,
    lower: Array,
    upper: Array,
    identity_level: int,
    condition_limit: float | None,
) -> bool:
    """DAQP's arguments into ``structure``'s buffers; whether the rows are certified.

    Without ``condition_limit`` (``None``), the rows are only scaled.
    """
    simple = structure.simple
    buffers = structure.buffers
    daqp_lower, daqp_upper = buffers.daqp_lower, buffers.daqp_upper
    if simple:
        lb, ub = stack.full_bounds()
        np.maximum(lb, -_INF, out=daqp_lower[:simple])
        np.minimum(ub, _INF, out=daqp_upper[:simple])
        daqp_lower, daqp_upper = daqp_lower[simple:], daqp_upper[simple:]
    return daqp_kernels.prepare(
        M, lower, upper, structure.level_rows, identity_level, NORM_RANGE,
        np.inf if condition_limit is None else condition_limit, condition_limit is not None,
        buffers.unit, daqp_lower, daqp_upper, buffers.norms, buffers.fixed, buffers.factor,
    ) == daqp_kernels.READY


def _solve(structure: _Structure, n: int) -> tuple[Array, int, int] | None:
    """One DAQP call on ``structure``'s prepared buffers: ``(x, exit flag, iterations)``.

    Returns:
        ``None`` when DAQP failed.
    """
    buffers = structure.buffers
    x, _, exitflag, info = daqp.solve(
        None, None, buffers.unit, buffers.daqp_upper, buffers.daqp_lower, structure.sense,
        break_points=structure.break_points, **structure.settings,
    )
    if exitflag < 0 or exitflag == 3 or x is None:
        return None
    return x[:n], int(exitflag), int(info["iterations"])  # DAQP's own new array


def _mixed(
    stack: Stack, structure: _Structure, M: Array, lower: Array, upper: Array,
    levels: frozenset[int], cache: StructureCache, settings: dict[str, Any],
) -> tuple[_Structure, Array, Array, Array]:
    """The rows with the equality rows of ``levels`` rewritten to one norm (module docstring).

    Returns:
        ``(the structure of the rewritten rows, rows, lower, upper)``.
    """
    counts = []
    for k, (start, equalities, end) in enumerate(structure.level_rows.tolist()):
        m = equalities - start
        counts.append((1 << (m - 1).bit_length() if k in levels and m > 1 else m,
                       end - equalities))
    # Its own entry (a fourth field), so that its buffers never alias the stack's own.
    mixed = cache.get((stack.n, structure.simple > 0, tuple(counts), "mixed"), settings)
    mask = structure.buffers.mixed
    mask[:] = False
    mask[list(levels)] = True
    rows, low, up = mixed.buffers.M, mixed.buffers.lower, mixed.buffers.upper
    daqp_kernels.mix(M, lower, upper, structure.level_rows, mask, rows, low, up)
    return mixed, rows, low, up


def _judged(
    stack: Stack,
    structure: _Structure,
    x: Array,
    tolerance: float,
    reweighed: frozenset[int],
) -> tuple[tuple[LevelResult, ...], bool] | frozenset[int] | None:
    """Each level's results at ``x`` and whether all are met, if certified.

    The residuals and scales are :func:`hqp.solution.make_solution`'s
    (:func:`~hqp.solvers.daqp_kernels.judge`, on the stack's own rows in
    ``structure``'s buffers; its codes stay there for :func:`_unmet`).

    Returns:
        The results; or, when DAQP weighed some unmet levels' equality rows
        unlike the cascades (and no violated inequality row of theirs), those
        levels (not those in ``reweighed``, whose rows were called with one
        norm); or ``None``.
    """
    buffers = structure.buffers
    if reweighed:
        mixed = buffers.mixed
        mixed[:] = False
        mixed[list(reweighed)] = True
    else:
        mixed = buffers.unmixed
    codes = buffers.codes
    worst = daqp_kernels.judge(
        buffers.M, x, buffers.lower, buffers.upper, buffers.norms, structure.level_rows, mixed,
        _TOLERANCES, buffers.y, buffers.r, buffers.results, codes,
    )
    if worst >= daqp_kernels.VIOLATED:  # or NOT_FINITE
        return None
    if worst == daqp_kernels.UNEQUAL:
        return frozenset(np.flatnonzero(codes == daqp_kernels.UNEQUAL).tolist())
    results = []
    met = True
    for level, (eq, ineq, scale) in zip(stack.levels, buffers.results.tolist(), strict=True):
        residual = math.hypot(eq, ineq)
        met = met and residual <= tolerance * scale
        # tuple.__new__: the NamedTuple without its Python-level __new__ (same fields).
        results.append(_new_tuple(LevelResult, (level.name, residual, eq, ineq)))
    return tuple(results), met


_new_tuple = tuple.__new__


def _unmet(codes: npt.NDArray[np.int64]) -> frozenset[int]:
    """The levels :func:`_judged`'s last call left unmet."""
    return frozenset(np.flatnonzero(codes != daqp_kernels.MET).tolist())
