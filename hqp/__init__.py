"""hqp: strict-priority hierarchical quadratic programs for redundant robots.

A :class:`Stack` holds :class:`Level` s of :class:`Equality` and
:class:`Inequality` rows in decreasing priority; :func:`solve` (or a solver
from :func:`make_solver`) returns the lexicographic optimum as a
:class:`Solution`. Robot-level tasks on pinocchio and coal turn a
configuration into such rows.
"""

from hqp.configuration import Configuration
from hqp.exceptions import (
    ConfigurationError,
    HQPError,
    InvalidTask,
    SolverError,
    SolverOptionError,
    TaskDefinitionError,
    UnsupportedTask,
)
from hqp.solution import LevelResult, Solution, Status
from hqp.solvers import HierarchicalSolver, available_solvers, make_solver, solve
from hqp.stack import Equality, Inequality, Level, Rows, Stack
from hqp.stack_builder import build_stack
from hqp.tasks import (
    CollisionAvoidance,
    ContactTask,
    EqualityTask,
    FrameTask,
    InequalityTask,
    JointLimits,
    PostureTask,
    Task,
)

__all__ = [
    "CollisionAvoidance",
    "Configuration",
    "ConfigurationError",
    "ContactTask",
    "Equality",
    "EqualityTask",
    "FrameTask",
    "HQPError",
    "HierarchicalSolver",
    "Inequality",
    "InequalityTask",
    "InvalidTask",
    "JointLimits",
    "Level",
    "LevelResult",
    "PostureTask",
    "Rows",
    "Solution",
    "SolverError",
    "SolverOptionError",
    "Stack",
    "Status",
    "Task",
    "TaskDefinitionError",
    "UnsupportedTask",
    "available_solvers",
    "build_stack",
    "make_solver",
    "solve",
]
