r"""Differential inverse kinematics in one call: task objects in, a velocity out.

One step of an IK loop::

    result = hqp.solve_ik(configuration, [[limits...], [goal], [posture]], dt)
    hqp.integrate(configuration, result.velocity, dt)

Each level is a list of tasks of equal priority, highest first; the hard
limits go first (:class:`hqp.ConfigurationLimits`, :class:`hqp.VelocityLimits`,
:class:`hqp.AccelerationLimits`, :class:`hqp.JointLimits`, collision
barriers). The stack is solved with strict priorities: a lower level never
degrades a higher one, and :attr:`IKResult.met` says which levels were met.

When the highest level cannot be met (a joint outside its range that its
velocity limit cannot bring back in one step, acceleration limits that can no
longer brake before a position limit), the solvers return the point of least
violation of that level, with every lower level optimal under it.
``safety_break=True`` (the default) turns that into an
:class:`hqp.InfeasibleLevel` error naming the violated rows (the
least-violation result rides on it); ``safety_break=False`` returns that
result, with ``met[0]`` false. The safety break also refuses, before solving,
a configuration outside the position limits of a limit task by more than
:data:`LIMIT_TOLERANCE` (pink's ``NotWithinConfigurationLimits``): without it
the limits drive the joint back.

:func:`solve_ik` keeps, per configuration, the stack built for the last levels
it saw (a :class:`hqp.StackBuilder`: one checked construction, then rows
written in place) and the solver with its warm start; it rebuilds them when
the tasks, the solver, the damping or ``dt`` change. :class:`IKSolver` is the
same thing as an explicit object.
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from hqp import _checks
from hqp.configuration import Configuration
from hqp.exceptions import ConfigurationError, InfeasibleLevel, TaskDefinitionError
from hqp.solution import Solution, violation
from hqp.solvers import HierarchicalSolver, make_solver
from hqp.stack import Equality, Inequality
from hqp.stack_builder import LevelSpec, StackBuilder
from hqp.tasks.task import Task

Array = npt.NDArray[np.float64]

_ENTRY_TYPES = (Task, Equality, Inequality)  # a tuple: isinstance builds no union per call

MET_TOLERANCE = 1e-6
"""A level counts as met when its residual is at most this [its rows' units: m/s, rad/s]."""

LIMIT_TOLERANCE = 1e-6
"""The safety break accepts joints this far past a position limit [rad or m] (round-off of
steps that end on a limit; pink's ``check_limits`` allows the same)."""


class IKResult(NamedTuple):
    """One IK step.

    Attributes:
        velocity: The velocity to integrate over ``dt``, shape (nv,) [rad/s, m/s].
        met: Whether each level was met (residual <= :data:`MET_TOLERANCE`),
            highest first.
        solution: The solver's :class:`hqp.Solution` (per-level residuals,
            status, timing).
    """

    velocity: Array
    met: tuple[bool, ...]
    solution: Solution

    @property
    def all_met(self) -> bool:
        """Whether every level was met."""
        return all(self.met)


class IKSolver:
    """The stack of fixed levels and the warm solver of an IK loop.

    Attributes:
        levels: The levels, each a tuple of tasks (or ready-made rows).
        dt: The step the velocity is integrated over [s].
        solver_name: The hqp backend.
        damping: The per-level damping passed to the backend, or ``None``.
        builder: The stack, built once and refilled in place.
        solver: The backend, warm-started from step to step.
    """

    levels: tuple[tuple[Task | Equality | Inequality, ...], ...]
    dt: float
    solver_name: str
    damping: float | None
    builder: StackBuilder
    solver: HierarchicalSolver

    def __init__(
        self,
        configuration: Configuration,
        levels: Sequence[LevelSpec],
        dt: float,
        solver: str = "proxsuite",
        damping: float | None = None,
    ) -> None:
        """Check the levels against ``dt``, build the stack once and make the solver.

        Args:
            configuration: The updated robot configuration.
            levels: Levels in decreasing priority, each a task or a sequence of
                tasks (or ready-made :class:`hqp.Equality` /
                :class:`hqp.Inequality` rows); the hard limits first.
            dt: The step [s], > 0; every task that looks ahead over a step
                (``task.dt``) must have been built with this one.
            solver: One of :func:`hqp.available_solvers`.
            damping: Per-level damping, passed as ``make_solver(solver,
                damping=damping)``; ``None`` for the exact lexicographic step.

        Raises:
            TaskDefinitionError: No level, a task built with another ``dt``,
                or what :class:`hqp.StackBuilder` raises.
            ValueError: An unknown solver or an option it does not take.
        """
        self.dt = _checks.positive(dt, "solve_ik: dt")
        self.levels = _as_levels(levels)
        _check_steps(self.levels, self.dt)
        self.solver_name = solver
        self.damping = damping
        self.solver = make_solver(solver) if damping is None else make_solver(
            solver, damping=damping
        )
        self.builder = StackBuilder(configuration, self.levels)
        self._position_limits = [
            task for level in self.levels for task in level if hasattr(task, "find_violations")
        ]

    def matches(
        self, levels: Sequence[LevelSpec], dt: float, solver: str, damping: float | None
    ) -> bool:
        """Whether this solver was built for these very tasks, ``dt``, backend and damping."""
        if (dt, solver, damping) != (self.dt, self.solver_name, self.damping) or len(
            levels
        ) != len(self.levels):
            return False
        for given, mine in zip(levels, self.levels, strict=True):
            entries = (given,) if isinstance(given, _ENTRY_TYPES) else given
            if len(entries) != len(mine) or any(
                a is not b for a, b in zip(entries, mine, strict=True)
            ):
                return False
        return True

    def solve(self, configuration: Configuration, safety_break: bool = True) -> IKResult:
        """The IK velocity at ``configuration``.

        Args:
            configuration: The updated robot configuration.
            safety_break: Refuse a configuration outside its position limits,
                and raise when the highest level cannot be met (see the
                module docstring); otherwise return the least-violation step.

        Returns:
            The velocity, which levels were met, and the solution.

        Raises:
            ConfigurationError: With ``safety_break``, a joint is outside the
                range of a limit task.
            InfeasibleLevel: With ``safety_break``, the highest level is not met.
            hqp.SolverError: The backend failed.
        """
        if safety_break:
            self._check_within_limits(configuration)
        stack = self.builder.update(configuration)
        solution = self.solver.solve(stack)
        met = tuple(level.residual <= MET_TOLERANCE for level in solution.levels)
        result = IKResult(solution.x, met, solution)
        if safety_break and not met[0]:
            self._raise_infeasible(result)
        return result

    def _check_within_limits(self, configuration: Configuration) -> None:
        for task in self._position_limits:
            outside = task.find_violations(configuration, LIMIT_TOLERANCE)
            if outside:
                raise ConfigurationError(
                    f"solve_ik: the configuration is outside the limits of "
                    f"{type(task).__name__} {task.name!r}: {'; '.join(outside)}. Pass "
                    "safety_break=False to let the limits drive it back"
                )

    def _raise_infeasible(self, result: IKResult) -> None:
        level = self.builder.stack.levels[0]
        x = result.velocity
        rows = []
        for task, block in zip(self.levels[0], level.tasks, strict=True):
            if isinstance(block, Equality):
                gap = block.A @ x - block.b
                bad = np.flatnonzero(np.abs(gap) > MET_TOLERANCE)
                rows += [f"{_describe(task, i)}: residual {gap[i]:.3g}" for i in bad.tolist()]
            else:
                value = block.C @ x
                gap = violation(value, block.lower, block.upper)
                bad = np.flatnonzero(np.abs(gap) > MET_TOLERANCE)
                rows += [
                    f"{_describe(task, i)}: {value[i]:.6g} outside "
                    f"[{block.lower[i]:.6g}, {block.upper[i]:.6g}]"
                    for i in bad.tolist()
                ]
        residual = result.solution.levels[0].residual
        raise InfeasibleLevel(
            f"solve_ik: level 0 ({level.name!r}) cannot be met: least violation {residual:.3g} "
            f"in {len(rows)} row(s): {'; '.join(rows)}. The least-violation step is on this "
            "error's .result; solve_ik(..., safety_break=False) returns it",
            level=0, level_name=level.name, rows=tuple(rows), result=result,
        )


_WORKSPACES: weakref.WeakKeyDictionary[Configuration, IKSolver] = weakref.WeakKeyDictionary()
"""solve_ik's :class:`IKSolver` per configuration (dropped with the configuration)."""


def solve_ik(
    configuration: Configuration,
    levels: Sequence[LevelSpec],
    dt: float,
    solver: str = "proxsuite",
    damping: float | None = None,
    safety_break: bool = True,
) -> IKResult:
    """The velocity that meets the levels with strict priorities, at ``configuration``.

    Args:
        configuration: The updated robot configuration.
        levels: Levels in decreasing priority, each a task or a list of tasks
            of equal priority (or ready-made rows); the hard limits first.
        dt: The step the velocity will be integrated over [s], > 0; tasks
            that look ahead (``task.dt``) must have been built with it.
        solver: One of :func:`hqp.available_solvers`.
        damping: Per-level damping of the backend (``make_solver(solver,
            damping=...)``), ``None`` for the exact step.
        safety_break: Refuse a configuration outside a limit task's range and
            raise :class:`hqp.InfeasibleLevel` when the highest level cannot be
            met; ``False`` returns the least-violation step instead.

    Returns:
        The velocity, which levels were met, and the solver's solution.

    Raises:
        ConfigurationError: With ``safety_break``, the configuration is
            outside its position limits; or a task found the configuration of
            another model.
        InfeasibleLevel: With ``safety_break``, the highest level cannot be met.
        TaskDefinitionError: No level, a task built with another ``dt``, or a
            bad task.
        hqp.SolverError: The backend failed.
    """
    workspace = _WORKSPACES.get(configuration)
    if workspace is None or not workspace.matches(levels, dt, solver, damping):
        workspace = IKSolver(configuration, levels, dt, solver, damping)
        _WORKSPACES[configuration] = workspace
    return workspace.solve(configuration, safety_break)


def integrate(configuration: Configuration, velocity: npt.ArrayLike, dt: float) -> None:
    """Step ``configuration`` by ``velocity`` over ``dt`` on the manifold, and keep the velocity.

    ``configuration.update(pin.integrate(model, q, velocity * dt), velocity)``:
    the new configuration carries ``velocity`` as its current velocity, which
    :class:`hqp.LowAccelerationTask` and :class:`hqp.AccelerationLimits` read
    at the next step.

    Args:
        configuration: The configuration, updated in place.
        velocity: Velocity, shape (nv,) [rad/s, m/s].
        dt: Duration [s], finite.

    Raises:
        ConfigurationError: ``velocity`` has the wrong shape or a non-finite
            entry, or ``dt`` is not finite.
    """
    if not (isinstance(dt, int | float) and math.isfinite(dt)):
        raise ConfigurationError(f"integrate: dt must be a finite number, got {dt!r}")
    configuration.update(configuration.integrate(velocity, dt), velocity)


def _as_levels(levels: Sequence[LevelSpec]) -> tuple[tuple[Task | Equality | Inequality, ...], ...]:
    """Each level as a tuple of its entries."""
    if isinstance(levels, _ENTRY_TYPES) or not len(levels):
        raise TaskDefinitionError(
            "solve_ik: levels must be a non-empty list of levels, each a task or a list of tasks"
        )
    return tuple(
        (level,) if isinstance(level, _ENTRY_TYPES) else tuple(level)
        for level in levels
    )


def _check_steps(levels: tuple[tuple[object, ...], ...], dt: float) -> None:
    """Every task that looks ahead over a step was built with ``dt``."""
    for k, level in enumerate(levels):
        for task in level:
            step = getattr(task, "dt", None)
            if isinstance(task, Task) and step is not None and not math.isclose(
                step, dt, rel_tol=1e-12
            ):
                raise TaskDefinitionError(
                    f"solve_ik: {type(task).__name__} {task.name!r} in level {k} looks ahead "
                    f"dt={step} s but solve_ik steps dt={dt} s; build it with dt={dt}"
                )


def _describe(task: object, row: int) -> str:
    """``"<Class> '<name>' <row description>"``."""
    if isinstance(task, Task):
        return f"{type(task).__name__} {task.name!r} {task.describe_row(row)}"
    return f"rows {getattr(task, 'name', '')!r} row {row}"
