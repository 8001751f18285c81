"""hqp: strict-priority hierarchical quadratic programs for redundant robots.

A :class:`Stack` holds :class:`Level` s of :class:`Equality` and
:class:`Inequality` rows in decreasing priority; :func:`solve` (or a solver
from :func:`make_solver`) returns the lexicographic optimum as a
:class:`Solution`. Robot-level tasks on pinocchio and coal turn a
configuration into such rows; :func:`solve_ik` solves one IK step from task
objects and :func:`integrate` takes it.
"""

from hqp.collision_geometry import add_obstacle
from hqp.configuration import Configuration
from hqp.exceptions import (
    ConfigurationError,
    HQPError,
    InfeasibleLevel,
    InvalidTask,
    SolverError,
    SolverOptionError,
    TaskDefinitionError,
    UnsupportedTask,
)
from hqp.solution import LevelResult, Solution, Status
from hqp.solve_ik import IKResult, IKSolver, integrate, solve_ik
from hqp.solvers import HierarchicalSolver, available_solvers, make_solver, solve
from hqp.stack import Equality, Inequality, Level, Rows, Stack
from hqp.stack_builder import StackBuilder, build_stack
from hqp.tasks import (
    AccelerationLimits,
    CollisionAvoidance,
    CollisionBarrier,
    ComTask,
    ConfigurationLimits,
    ContactTask,
    DampingTask,
    EqualityTask,
    FrameTask,
    InequalityTask,
    JointCouplingTask,
    JointLimits,
    LowAccelerationTask,
    PostureTask,
    RelativeFrameTask,
    Task,
    VelocityLimits,
)

__all__ = [
    "AccelerationLimits",
    "CollisionAvoidance",
    "CollisionBarrier",
    "ComTask",
    "Configuration",
    "ConfigurationError",
    "ConfigurationLimits",
    "ContactTask",
    "DampingTask",
    "Equality",
    "EqualityTask",
    "FrameTask",
    "HQPError",
    "HierarchicalSolver",
    "IKResult",
    "IKSolver",
    "Inequality",
    "InequalityTask",
    "InfeasibleLevel",
    "InvalidTask",
    "JointCouplingTask",
    "JointLimits",
    "Level",
    "LevelResult",
    "LowAccelerationTask",
    "PostureTask",
    "RelativeFrameTask",
    "Rows",
    "Solution",
    "SolverError",
    "SolverOptionError",
    "Stack",
    "StackBuilder",
    "Status",
    "Task",
    "TaskDefinitionError",
    "UnsupportedTask",
    "VelocityLimits",
    "add_obstacle",
    "available_solvers",
    "build_stack",
    "integrate",
    "make_solver",
    "solve",
    "solve_ik",
]
