r"""The paper's Algorithm 1: the pseudoinverse recursion over equality levels.

.. code-block:: text

    1: P_0 <- I;  2: qdot <- 0
    for i = 1..k:
        3: J_i, edot_i  (the level's rows A_i, b_i)
        4: Jhat_i <- J_i P_{i-1}
        5: Jhat_i^+
        6: qdot_i <- Jhat_i^+ (edot_i - J_i qdot)
        7: qdot <- qdot + qdot_i
        8: P_i <- P_{i-1} - Jhat_i^+ Jhat_i

``"pinv"`` uses the Moore-Penrose pseudoinverse, its cut-off relative to the
level's own scale (``rcond`` times the largest singular value of ``J_i``), so
that scaling a level's rows leaves the answer unchanged. ``"dls"`` replaces line 6's
pseudoinverse by the damped mixed minimisation of Section IV.C,
``(Jhat^T Jhat + W)^-1 Jhat^T`` with ``W = ||e_i|| I + W_bar``,
``W_bar = 1e-3 I``. The rows only carry the level's target ``b_i = edot_i``
(for a task ``edot = -k e``), so ``||e_i||`` is taken as ``||b_i|| / k`` with
``error_gain = k`` (default 1, as in the paper; one per level where the
levels' gains differ, ``inf`` for rows that are not errors). Line 8 keeps the exact
projector, so damping never lets a lower level disturb a higher one.

``damping`` (every backend's per-level option, off by default) damps line 6
in both: ``Jhat^T (Jhat Jhat^T + epsilon_k s_k^2 I)^-1`` for ``"pinv"`` (``s_k``
the largest entry of ``J_i``), ``epsilon_k s_k^2`` added to ``W`` for
``"dls"``; line 8 keeps the exact projector. The step of level ``k`` lies in
its own new directions, so this is the cascades' damping of ``||P_k x||``.

The recursion takes equality rows only. Inequality levels are either refused
(``inequalities="reject"``, the default: :class:`~hqp.UnsupportedTask`) or
treated by an active set (``inequalities="active_set"``, paper Section II.A):
the rows the current solution violates become equalities at the violated bound,
in their level, and the recursion runs again. That is a heuristic, not the
lexicographic optimum of the inequality stack (rows once active stay active),
which is why it is asked for by name and not the default.
"""

from __future__ import annotations

import time

import numpy as np
import numpy.typing as npt

from hqp.exceptions import SolverOptionError, UnsupportedTask
from hqp.solution import Solution, make_solution
from hqp.solvers.cascade_options import checked_damping, damping_per_level
from hqp.stack import Equality, Level, Stack

Array = npt.NDArray[np.float64]

INEQUALITY_MODES = ("reject", "active_set")
"""How :class:`PseudoinverseSolver` treats inequality levels."""


def _pinv(M: Array, cutoff: float, damping: float = 0.0) -> tuple[Array, Array]:
    """Moore-Penrose pseudoinverse dropping singular values below ``cutoff``, and its damped form.

    The cut-off comes from the scale of ``J_i`` rather than of ``J_i
    P_{i-1}``: once a level has used up the freedom, ``J_i P`` is pure
    round-off, which a cut-off relative to it would invert.

    Returns:
        ``(pinv, damped)``: ``V S^-1 U^T`` and ``V S (S^2 + damping)^-1 U^T``
        over the kept singular values (the same array when ``damping`` is 0).
    """
    U, s, Vt = np.linalg.svd(M, full_matrices=False)
    keep = s > cutoff
    pinv = (Vt[keep].T / s[keep]) @ U[:, keep].T
    if not damping:
        return pinv, pinv
    kept = s[keep]
    return pinv, (Vt[keep].T * (kept / (kept * kept + damping))) @ U[:, keep].T


class PseudoinverseSolver:
    """Algorithm 1 of the paper, exact (``"pinv"``) or damped (``"dls"``).

    Attributes:
        name: ``"pinv"`` or ``"dls"``.
        damped: Whether line 6 uses the damped mixed minimisation.
        bias: The diagonal ``W_bar`` of the damping [same units as J^T J].
        error_gain: ``k`` in ``b_i = -k e_i``, to recover ``||e_i||``: a scalar,
            or one per level, shape (levels,).
        rcond: Cut-off of the Moore-Penrose pseudoinverse, relative to the
            largest singular value of the level's own rows ``J_i``.
        damping: ``epsilon_k`` per level (or one for all; 0: none), see the
            module docstring.
        residual_tolerance: A level whose residual is at most this (relative to
            its scale) counts as met.
        inequalities: ``"reject"`` or ``"active_set"`` (see the module docstring).
        supports_inequalities: Whether :meth:`solve` takes inequality levels
            (with the active set).
        active_set_passes: Largest number of recursions of one active-set solve.
    """

    active_set_passes = 4

    def __init__(
        self,
        damped: bool,
        bias: float = 1e-3,
        error_gain: float | tuple[float, ...] = 1.0,
        rcond: float = 1e-10,
        residual_tolerance: float = 1e-6,
        inequalities: str = "reject",
        damping: float | tuple[float, ...] = 0.0,
    ) -> None:
        gains = np.atleast_1d(np.asarray(error_gain, dtype=float))
        if not (np.isfinite(bias) and bias >= 0.0):
            raise SolverOptionError(f"dls: bias must be finite and >= 0, got {bias!r}")
        if gains.ndim != 1 or np.isnan(gains).any() or (gains <= 0.0).any():
            raise SolverOptionError(
                "dls: error_gain must be > 0 (inf allowed: no error damping), a scalar or one "
                f"per level, got {error_gain!r}"
            )
        if not (np.isfinite(rcond) and 0.0 < rcond < 1.0):
            raise SolverOptionError(f"pinv/dls: rcond must be in (0, 1), got {rcond!r}")
        if inequalities not in INEQUALITY_MODES:
            raise SolverOptionError(
                f"pinv/dls: inequalities must be one of {INEQUALITY_MODES}, got {inequalities!r}"
            )
        self.damped = damped
        self.name = "dls" if damped else "pinv"
        self.bias = bias
        self.error_gain = gains
        self.rcond = rcond
        self.residual_tolerance = residual_tolerance
        self.inequalities = inequalities
        self.supports_inequalities = inequalities == "active_set"
        self.damping = checked_damping(damping, self.name)

    def reset(self) -> None:
        """Stateless."""

    def solve(self, stack: Stack) -> Solution:
        """Run the recursion on ``stack`` (through the active set if asked for).

        Args:
            stack: The prioritised stack; inequality levels only with
                ``inequalities="active_set"``.

        Returns:
            The recursion's answer. With the active set, the residuals are
            those of the last equality stack it solved (each level's equalities
            and its active rows at their bounds), and ``solve_time`` covers
            every pass.

        Raises:
            UnsupportedTask: The stack has hard bounds, or inequalities that
                this solver rejects.
            SolverOptionError: ``error_gain`` or ``damping`` has neither one entry
                nor one per level.
        """
        start = time.perf_counter()
        self._check(stack)
        damping_per_level(self.damping, len(stack.levels), self.name)
        if self.supports_inequalities:
            solved, x = self._active_set(stack)
        else:
            solved, x = stack, self._recursion(stack)
        return make_solution(
            solved,
            x,
            solve_time=time.perf_counter() - start,
            solver=self.name,
            tolerance=self.residual_tolerance,
        )

    def _check(self, stack: Stack) -> None:
        if stack.has_bounds:
            raise UnsupportedTask(f"{self.name}: hard bounds lb/ub need a QP backend")
        gains = self.error_gain
        if gains.size not in (1, len(stack.levels)):
            raise SolverOptionError(
                f"dls: error_gain has {gains.size} entries for a stack of "
                f"{len(stack.levels)} levels"
            )
        if self.supports_inequalities:
            return
        for k, level in enumerate(stack.levels):
            if level.inequalities:
                names = ", ".join(repr(t.name) for t in level.inequalities)
                raise UnsupportedTask(
                    f"{self.name}: level {k} ({level.name!r}) holds inequalities ({names}); "
                    "the pseudoinverse recursion takes equalities only: use a QP backend "
                    "or inequalities='active_set'"
                )

    def _recursion(self, stack: Stack) -> Array:
        """Algorithm 1 on an equality stack: ``qdot``, shape (n,)."""
        gains = self.error_gain
        damping = damping_per_level(self.damping, len(stack.levels), self.name)
        n = stack.n
        P = np.eye(n)  # line 1
        qdot = np.zeros(n)  # line 2
        for k, level in enumerate(stack.levels):
            J, edot = level.A, level.b  # line 3
            if J.shape[0] == 0:
                continue
            J_hat = J @ P  # line 4
            size = float(np.abs(J).max())
            eps = damping[k] * size * size
            cutoff = self.rcond * np.linalg.norm(J, 2)
            J_hat_pinv, J_hat_damped = _pinv(J_hat, cutoff, 0.0 if self.damped else eps)  # line 5
            if self.damped:
                # (Jh^T Jh + w I)^-1 Jh^T == Jh^T (Jh Jh^T + w I)^-1: the m x m form.
                gain = gains[0] if gains.size == 1 else gains[k]
                w = float(np.linalg.norm(edot)) / gain + self.bias + eps
                gram = J_hat @ J_hat.T + w * np.eye(J.shape[0])
                qdot_i = J_hat.T @ np.linalg.solve(gram, edot - J @ qdot)  # line 6, IV.C
            else:
                qdot_i = J_hat_damped @ (edot - J @ qdot)  # line 6
            qdot = qdot + qdot_i  # line 7
            P = P - J_hat_pinv @ J_hat  # line 8
        return qdot

    def _active_set(self, stack: Stack) -> tuple[Stack, Array]:
        """Inequalities as an active set: the last equality stack solved and its answer.

        The inequality rows that the current solution violates become
        equalities at the violated bound, in their level, and the equality
        stack is solved again; rows once active stay active. Stops when
        nothing is violated or after :attr:`active_set_passes` solves.
        """
        active = [np.zeros(level.C.shape[0], dtype=bool) for level in stack.levels]
        target = [np.zeros(level.C.shape[0]) for level in stack.levels]
        for _ in range(self.active_set_passes):
            levels = []
            for level, on, value in zip(stack.levels, active, target, strict=True):
                tasks = list(level.equalities)
                if on.any():
                    tasks.append(Equality(level.C[on], value[on], f"{level.name}:active"))
                levels.append(Level(tasks, level.name))
            solved = Stack(levels)
            x = self._recursion(solved)
            changed = False
            for level, on, value in zip(stack.levels, active, target, strict=True):
                if not level.C.shape[0]:
                    continue
                y = level.C @ x
                above, below = y > level.upper, y < level.lower
                new = (above | below) & ~on
                if new.any():
                    value[new & above] = level.upper[new & above]
                    value[new & below] = level.lower[new & below]
                    on |= new
                    changed = True
            if not changed:
                break
        return solved, x
