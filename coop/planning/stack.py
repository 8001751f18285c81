"""The paper's task stack (Section IV.A) for a scenario, shared by both planners.

In decreasing priority:

1. contacts between each arm tip and the object (``J_Phi qdot = -k Phi``);
2. joint limits (position limits as velocity bounds, with the velocity limits);
3. collision avoidance (velocity dampers on the nearest collision pairs
   within the influence distance);
4. move the object to its next waypoint (via points, then the goal), at a
   bounded speed.

The decision variable is the velocity of the whole system, ``qdot``
(``nv``, the object's 6 included).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
import pinocchio as pin

import hqp
from coop._checks import is_count, is_finite_real, is_positive
from coop.control.force_motion import ForceMotionGains
from coop.exceptions import PlannerError
from coop.model.contact_forces import (
    internal_contact_forces,
    load_contact_forces,
    normal_force_matrix,
)
from coop.model.poses import pose_error
from coop.planning.scenario import Scenario

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class PlannerSettings:
    """Settings shared by :class:`~coop.IterativePlanner` and :class:`~coop.TwoStagePlanner`.

    ``None`` takes the scenario's suggestion.

    Attributes:
        solver: hqp backend of the stack (any of ``hqp.available_solvers()``;
            ``pinv`` and ``dls`` solve it with the inequality levels as an
            active set, :func:`as_active_equalities`).
        dt: Planner, controller and simulation step [s].
        max_iterations: Iteration budget.
        contact_gain: ``k`` of the contact rows ``J_Phi qdot = -k Phi`` [1/s].
        joint_limit_gain: Fraction of the distance to a position limit that one
            step may cover, in (0, 1].
        goal_gain: Decay rate of the object's pose error to its waypoint [1/s].
        max_linear_speed: Cap on the object's commanded speed [m/s].
        max_angular_speed: Cap on its commanded angular speed [rad/s].
        max_linear_acceleration: Cap on the change of the commanded speed
            [m/s^2]: a step in the object's desired velocity (at the start, at
            a via point) would need an impulse the contacts cannot give.
        max_angular_acceleration: The same for the angular speed [rad/s^2].
        safety_distance: ``d_s`` of the velocity dampers [m].
        influence_distance: ``d_i`` [m], > ``d_s``.
        damper_gain: ``xi`` of the dampers [m/s].
        collision_rows: Rows of the collision level: the nearest pairs within
            ``influence_distance`` (``None``: one row per pair); a fixed count
            keeps the QPs small and their dimensions fixed. 20 is the collision
            level of the hqp benchmark's paper-shaped stack (issue 2);
            three_pa10 has 279 pairs, most of them arm against arm and far
            apart.
        via_tolerance: ``(position [m], orientation [rad])`` at which a via
            point counts as passed.
        integrator: ``"semi_implicit_euler"`` or ``"rk4"`` for the plant.
        controller_gains: Gains of the force-motion controllers (the
            scenario's :attr:`~coop.Scenario.controller_gains` if ``None``).
        hold_time: The grasp is held this long before a run [s] (see
            :meth:`coop.planning.closed_loop.ClosedLoop.hold`).
    """

    solver: str = "proxsuite"
    dt: float | None = None
    max_iterations: int | None = None
    contact_gain: float = 20.0
    joint_limit_gain: float = 0.5
    goal_gain: float = 2.0
    max_linear_speed: float = 0.1
    max_angular_speed: float = 0.5
    max_linear_acceleration: float = 0.5
    max_angular_acceleration: float = 2.5
    safety_distance: float | None = None
    influence_distance: float | None = None
    damper_gain: float = 0.05
    collision_rows: int | None = 20
    via_tolerance: tuple[float, float] = (0.01, float(np.deg2rad(5.0)))
    integrator: str = "semi_implicit_euler"
    controller_gains: ForceMotionGains | None = None
    hold_time: float = 0.3

    def __post_init__(self) -> None:
        if self.solver not in hqp.available_solvers():
            raise PlannerError(
                f"PlannerSettings: solver={self.solver!r} is not one of {hqp.available_solvers()}"
            )
        for name in ("contact_gain", "goal_gain", "max_linear_speed", "max_angular_speed",
                     "max_linear_acceleration", "max_angular_acceleration", "damper_gain"):
            value = getattr(self, name)
            if not is_positive(value):
                raise PlannerError(f"PlannerSettings: {name} must be > 0, got {value!r}")
        if not (is_positive(self.joint_limit_gain) and self.joint_limit_gain <= 1):
            raise PlannerError(
                f"PlannerSettings: joint_limit_gain must be in (0, 1], got "
                f"{self.joint_limit_gain!r}"
            )
        if self.dt is not None and not is_positive(self.dt):
            raise PlannerError(f"PlannerSettings: dt must be > 0 [s], got {self.dt!r}")
        if not (is_finite_real(self.hold_time) and self.hold_time >= 0):
            raise PlannerError(
                f"PlannerSettings: hold_time must be >= 0 [s], got {self.hold_time!r}"
            )
        if self.max_iterations is not None and not is_count(self.max_iterations):
            raise PlannerError(
                f"PlannerSettings: max_iterations must be an integer >= 1, "
                f"got {self.max_iterations!r}"
            )
        if self.collision_rows is not None and not is_count(self.collision_rows):
            raise PlannerError(
                f"PlannerSettings: collision_rows must be an integer >= 1 or None, "
                f"got {self.collision_rows!r}"
            )
        tolerance = self.via_tolerance
        if not (
            isinstance(tolerance, tuple | list | np.ndarray)
            and len(tolerance) == 2
            and all(is_positive(value) for value in tolerance)
        ):
            raise PlannerError(
                "PlannerSettings: via_tolerance must be (position > 0 [m], orientation > 0 "
                f"[rad]), got {self.via_tolerance!r}"
            )

    def resolved(self, scenario: Scenario) -> PlannerSettings:
        """These settings with the scenario's suggestions filled in."""
        values = {
            "dt": scenario.dt if self.dt is None else self.dt,
            "max_iterations": (
                scenario.max_iterations if self.max_iterations is None else self.max_iterations
            ),
            "safety_distance": (
                scenario.safety_distance if self.safety_distance is None else self.safety_distance
            ),
            "influence_distance": (
                scenario.influence_distance
                if self.influence_distance is None
                else self.influence_distance
            ),
            "controller_gains": (
                scenario.controller_gains
                if self.controller_gains is None
                else self.controller_gains
            ),
        }
        if values["safety_distance"] >= values["influence_distance"]:
            raise PlannerError(
                f"PlannerSettings: safety_distance {values['safety_distance']} m must be below "
                f"influence_distance {values['influence_distance']} m"
            )
        return PlannerSettings(**{**self.__dict__, **values})


class PlanningStack:
    """The four levels of Section IV.A for one scenario, evaluated at a configuration.

    Attributes:
        scenario: The problem.
        settings: Resolved settings.
        contacts: Contact tasks with the planner's gain, in the system's order.
        joint_limits: The joint-limit task.
        collisions: The collision-avoidance task (every pair of the system).
        goal: The object's frame task (``None`` without an object).
        waypoints: Via points then the goal.
        waypoint: Index of the waypoint the goal task pulls to.
    """

    LEVEL_NAMES = ("contacts", "joint_limits", "collision_avoidance", "object_goal")

    def __init__(self, scenario: Scenario, settings: PlannerSettings) -> None:
        system = scenario.system
        model = system.model
        self.scenario = scenario
        self.settings = settings
        self.contacts = tuple(
            hqp.ContactTask(
                model, t.frame_a, t.frame_b, t.kind, t.normal, settings.contact_gain, t.name
            )
            for t in system.contact_tasks
        )
        self.joint_limits = hqp.JointLimits(model, settings.dt, gain=settings.joint_limit_gain)
        self.collisions = hqp.CollisionAvoidance(
            model,
            system.collision_model,
            safety_distance=settings.safety_distance,
            influence_distance=settings.influence_distance,
            damper_gain=settings.damper_gain,
            max_rows=(
                None
                if settings.collision_rows is None
                else min(settings.collision_rows, len(system.collision_model.collisionPairs))
            ),
        )
        self._gravity_data = model.createData()
        self.waypoints = scenario.waypoints
        self.waypoint = 0
        self._commanded = np.zeros(6)  # last commanded goal-error rate, J_goal qdot [m/s, rad/s]
        self.goal = None
        if system.object is not None and self.waypoints:
            self.goal = hqp.FrameTask(model, "object", self.waypoints[0], settings.goal_gain)

    @property
    def level_names(self) -> tuple[str, ...]:
        """Names of the stack's levels (no goal level without an object)."""
        return self.LEVEL_NAMES[: 3 + (self.goal is not None)]

    def reset(self) -> None:
        """Start again from the first waypoint."""
        self.waypoint = 0
        self._commanded = np.zeros(6)
        if self.goal is not None:
            self.goal.set_target(self.waypoints[0])

    def advance_waypoint(self, object_pose: pin.SE3) -> bool:
        """Move on to the next waypoint once a via point is passed.

        Returns:
            Whether the goal task now pulls to the final goal.
        """
        if self.goal is None:
            return True
        last = len(self.waypoints) - 1
        while self.waypoint < last:
            position, rotation = pose_error(object_pose, self.waypoints[self.waypoint])
            position_tolerance, rotation_tolerance = self.settings.via_tolerance
            if position > position_tolerance or rotation > rotation_tolerance:
                break
            self.waypoint += 1
            self.goal.set_target(self.waypoints[self.waypoint])
        return self.waypoint == last

    def arrived(self, q: Array) -> bool:
        """Advance the waypoint; whether the object is within tolerance of the goal.

        Algorithm 2's test ``E(q_c) < tol`` on its lowest level, with the
        scenario's ``goal_tolerance``; never true without an object goal.
        """
        scenario = self.scenario
        if scenario.object_goal is None:
            return False
        pose = scenario.system.object_placement(q)
        if not self.advance_waypoint(pose):
            return False
        position, rotation = pose_error(pose, scenario.object_goal)
        return position <= scenario.goal_tolerance[0] and rotation <= scenario.goal_tolerance[1]

    def continue_from(self, configuration: hqp.Configuration, v: Array, waypoint: int) -> None:
        """Carry on from an executed state instead of starting over.

        The goal task pulls to ``waypoint`` (the one the executed state was
        heading to) and advances from there, never back to the first; the rate
        of the goal's error coordinates there, ``J_goal v``, becomes the last
        commanded one, so that a replan does not restart from rest.

        Args:
            configuration: The executed configuration (updated).
            v: Executed velocity, shape (nv,).
            waypoint: Index of the waypoint it was heading to.
        """
        system = self.scenario.system
        if system.object is None or self.goal is None:
            return
        self.waypoint = min(max(int(waypoint), 0), len(self.waypoints) - 1)
        self.goal.set_target(self.waypoints[self.waypoint])
        self.advance_waypoint(system.object_placement(configuration.q))
        # After the target is final: the goal rows are in its error's coordinates.
        self._commanded = self.goal.compute_jacobian(configuration) @ np.asarray(v, dtype=float)

    def make_solver(self, name: str) -> hqp.HierarchicalSolver:
        """The hqp backend ``name`` for this stack.

        For ``"dls"`` the per-level ``error_gain`` is this stack's: the contact
        and goal gains, and no error damping on the inequality levels (their
        active rows are not errors).
        """
        if name != "dls":
            return hqp.make_solver(name)
        gains = (self.settings.contact_gain, np.inf, np.inf, self.settings.goal_gain)
        return hqp.make_solver(name, error_gain=gains[: len(self.level_names)])

    def goal_rows(self, configuration: hqp.Configuration) -> hqp.Equality:
        """``J qdot = -k e``, the commanded error rate capped in speed and in its change.

        ``e`` is the goal task's pose error (``log6``, linear then angular
        parts), ``J`` its Jacobian. Each call is one planner step: the
        commanded rate moves toward ``-k e`` by at most the acceleration caps
        times ``dt``, each part's norm within its speed cap.
        """
        settings = self.settings
        error = self.goal.compute_error(configuration)
        jacobian = self.goal.compute_jacobian(configuration)
        target = -settings.goal_gain * error
        commanded = self._commanded
        limits = (
            (slice(0, 3), settings.max_linear_speed, settings.max_linear_acceleration),
            (slice(3, 6), settings.max_angular_speed, settings.max_angular_acceleration),
        )
        for part, speed, acceleration in limits:
            norm = float(np.linalg.norm(target[part]))
            if norm > speed:
                target[part] *= speed / norm
            change = target[part] - commanded[part]
            step = float(np.linalg.norm(change))
            largest = acceleration * settings.dt
            if step > largest:
                target[part] = commanded[part] + change * (largest / step)
        self._commanded = target
        return hqp.Equality(jacobian, target, self.goal.name)

    def build(self, configuration: hqp.Configuration) -> hqp.Stack:
        """The stack at ``configuration`` (updated, with geometry)."""
        levels: list = [
            list(self.contacts),
            self.joint_limits,
            self.collisions,
        ]
        if self.goal is not None:
            levels.append(self.goal_rows(configuration))
        return hqp.build_stack(configuration, levels, level_names=self.LEVEL_NAMES[: len(levels)])

    def force_reference(
        self, configuration: hqp.Configuration, contact_jacobian: Array | None = None
    ) -> ForceReference:
        """``lambda_d``: the squeeze plus the load share, at ``configuration``.

        Recomputed at each configuration: a squeeze computed once stops being
        internal when the object turns (see :mod:`coop.control.force_motion`).

        Args:
            configuration: The system's configuration, updated.
            contact_jacobian: ``J_Phi`` there, if the caller has it (the
                stack's first level holds it).

        Returns:
            The reference and the normal-force map at ``configuration``.
        """
        system = self.scenario.system
        normal_matrix = normal_force_matrix(system, configuration)
        reference = internal_contact_forces(
            system, configuration, self.scenario.contact_force, contact_jacobian, normal_matrix
        )
        if system.object is not None:
            reference = reference + load_contact_forces(
                system, configuration, contact_jacobian, self._gravity_data
            )
        return ForceReference(reference, normal_matrix)


EQUALITY_ONLY = frozenset({"pinv", "dls"})
"""Backends that take equalities only (the paper's Algorithm 1)."""


def as_active_equalities(
    stack: hqp.Stack, solver: hqp.HierarchicalSolver, passes: int = 4
) -> hqp.Solution:
    """Algorithm 1 with inequalities as an active set (paper Section II.A).

    The inequality rows that the current solution violates become equalities
    at the violated bound, in their level, and the equality stack is solved
    again; rows once active stay active. Stops when nothing is violated or
    after ``passes`` solves.

    Args:
        stack: A stack with inequality levels.
        solver: An equality-only backend (``"pinv"`` or ``"dls"``).
        passes: Largest number of solves.

    Returns:
        The last solution, with the residuals of the equality stack it solved.

    Raises:
        hqp.UnsupportedTask: The stack has hard bounds ``lb``/``ub`` (they are
            not rows of a level, and the equality backends cannot keep them).
    """
    if stack.has_bounds:
        raise hqp.UnsupportedTask(
            f"as_active_equalities: the stack has hard bounds lb/ub, which "
            f"{type(solver).__name__} cannot keep; use a QP backend"
        )
    active = [np.zeros(level.C.shape[0], dtype=bool) for level in stack.levels]
    target = [np.zeros(level.C.shape[0]) for level in stack.levels]
    solution = None
    for _ in range(passes):
        levels = []
        for level, on, value in zip(stack.levels, active, target, strict=True):
            tasks = list(level.equalities)
            if on.any():
                tasks.append(hqp.Equality(level.C[on], value[on], f"{level.name}:active"))
            levels.append(hqp.Level(tasks, level.name))
        solution = solver.solve(hqp.Stack(levels))
        changed = False
        for level, on, value in zip(stack.levels, active, target, strict=True):
            if not level.C.shape[0]:
                continue
            y = level.C @ solution.x
            above, below = y > level.upper, y < level.lower
            new = (above | below) & ~on
            if new.any():
                value[new & above] = level.upper[new & above]
                value[new & below] = level.lower[new & below]
                on |= new
                changed = True
        if not changed:
            break
    assert solution is not None
    return solution


def solve_stack(name: str, solver: hqp.HierarchicalSolver, stack: hqp.Stack) -> hqp.Solution:
    """``solver.solve(stack)``, through :func:`as_active_equalities` for pinv/dls."""
    return as_active_equalities(stack, solver) if name in EQUALITY_ONLY else solver.solve(stack)


class ForceReference(NamedTuple):
    """Desired contact forces at a configuration.

    Attributes:
        lam_d: Squeeze plus load share, shape (n_contact_rows,) [N, N m].
        normal_matrix: ``N``: ``N @ lam`` are the contacts' normal forces [N],
            shape (n_contacts, n_contact_rows).
    """

    lam_d: Array
    normal_matrix: Array
