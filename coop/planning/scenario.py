"""A cooperative problem ready for a planner: :class:`Scenario`, and :func:`make_scenario`.

A :class:`Scenario` checks itself once, when it is made (also by ``dataclasses.replace``):
the goal and via points, the start, the forces and the suggested settings. Every check is
cheap (one forward kinematics and one distance computation at ``q0``, a reach bound per
waypoint), so a problem no planner could run is refused before any expensive work.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from functools import cached_property

import coal
import numpy as np
import numpy.typing as npt
import pinocchio as pin

import hqp
from coop._checks import is_count, is_positive
from coop.control.force_motion_law import ForceMotionGains
from coop.exceptions import PlannerError
from coop.model.contact_forces import (
    DEFAULT_SQUEEZE,
    internal_contact_forces,
    load_contact_forces,
)
from coop.model.initial_configuration import solve_initial_configuration
from coop.model.reach import find_unreachable_contact
from coop.model.system import CooperativeSystem

Array = npt.NDArray[np.float64]

START_CLOSURE_TOLERANCE = (1e-4, 1e-3)
"""Largest open contact at ``q0``: ``(linear [m], angular [rad])`` part of ``Phi`` per contact.

The planners hold the grasp from ``q0`` before they record (see
:meth:`coop.planning.closed_loop.ClosedLoop.hold`): a contact open at the start is snapped
shut during the hold (one open by 14 cm pulled with -126 N), and the record, which starts
after the hold, would not show it (:attr:`coop.Metrics.hold_min_normal_force_N` does)."""

DEFAULT_GOAL_TOLERANCE = (0.005, float(np.deg2rad(2.0)))
"""``(position [m], orientation [rad])`` at which the object has arrived, by default."""


@dataclass(frozen=True, eq=False)
class Scenario:
    """A cooperative problem ready for a planner.

    Made by :func:`make_scenario` (or the ready-made :func:`coop.three_pa10`,
    :func:`coop.two_panda`, :func:`coop.pa10_wall`); every field is checked when it is made.

    Attributes:
        name: A name for the problem (``"three_pa10"``, ``"two_panda"``, ``"pa10_wall"``...).
        system: The cooperative system.
        q0: Start configuration, shape (nq,), read-only: every contact closed within
            :data:`START_CLOSURE_TOLERANCE` (the ready-made ones to 1e-8), every arm joint
            within its limits, every collision pair apart.
        object_goal: Goal pose of the object in the world; ``None`` exactly when the system
            has no object.
        via_points: Object poses to pass through before the goal, in order.
        contact_force: Normal force per contact of the squeeze [N], shape (n_contacts,),
            read-only.
        dt: Suggested planner and controller step [s].
        max_iterations: Suggested iteration budget of a planner.
        goal_tolerance: ``(position [m], orientation [rad])`` at which the object has arrived.
        safety_distance: Suggested collision-avoidance safety distance ``d_s`` [m].
        influence_distance: Suggested influence distance ``d_i`` [m], > ``d_s``.
        controller_gains: Suggested gains of the force-motion controllers, one set for every
            arm; ``None``: each arm's :meth:`~coop.ForceMotionGains.for_rotor_inertia` of its
            rotor inertias in the model (:meth:`coop.ForceMotionController.for_arm`).
        tangent: For a wall contact, a unit direction in the wall's plane along which the tip
            may slide (world frame), shape (3,); ``None`` otherwise.
        description: What the scenario is, in words, with its numbers.

    Raises:
        PlannerError: A field is out of its range (the message names it): see
            :func:`make_scenario`.
    """

    name: str
    system: CooperativeSystem
    q0: Array
    object_goal: pin.SE3 | None
    via_points: tuple[pin.SE3, ...]
    contact_force: Array
    dt: float
    max_iterations: int
    goal_tolerance: tuple[float, float] = DEFAULT_GOAL_TOLERANCE
    safety_distance: float = 0.01
    influence_distance: float = 0.05
    controller_gains: ForceMotionGains | None = None
    tangent: Array | None = None
    description: str = ""

    def __post_init__(self) -> None:
        _check_system(self.system, f"Scenario {self.name!r}")
        set_field = object.__setattr__  # frozen: the normalised values, once
        set_field(self, "via_points", tuple(self.via_points))
        set_field(self, "contact_force", _contact_forces(self.system, self.contact_force))
        if self.tangent is not None:
            set_field(self, "tangent", _unit_tangent(self.tangent))
        problem = _first_problem(
            self.system, self.object_goal, self.via_points, self.dt, self.max_iterations,
            self.goal_tolerance, self.safety_distance, self.influence_distance,
            self.controller_gains,
        )
        if problem is not None:
            raise PlannerError(f"Scenario {self.name!r}: {problem}")
        set_field(self, "q0", _checked_start(self.system, self.q0, self.name))

    @cached_property
    def lambda_d(self) -> Array:
        """Desired internal (squeezing) contact forces at ``q0``, shape (n_contact_rows,).

        ``G lambda_d = 0``, each contact in compression with ``contact_force`` (see
        :func:`coop.internal_contact_forces`); the planners recompute it at each state.
        """
        configuration = hqp.Configuration(self.system.model, self.q0)
        return _read_only(internal_contact_forces(self.system, configuration, self.contact_force))

    @cached_property
    def lambda_load(self) -> Array:
        """Load share at ``q0``, shape (n_contact_rows,) [N, N m].

        The minimum-norm forces that hold the object against gravity (zero without an
        object); see :func:`coop.load_contact_forces`.
        """
        system = self.system
        if system.object is None:
            return _read_only(np.zeros(system.n_contact_rows))
        configuration = hqp.Configuration(system.model, self.q0)
        return _read_only(load_contact_forces(system, configuration))

    @property
    def lambda_reference(self) -> Array:
        """``lambda_d + lambda_load``: the force reference for holding the object at ``q0``."""
        return self.lambda_d + self.lambda_load

    @property
    def waypoints(self) -> tuple[pin.SE3, ...]:
        """The via points then the goal (empty without a goal)."""
        if self.object_goal is None:
            return ()
        return (*self.via_points, self.object_goal)


def make_scenario(
    system: CooperativeSystem,
    goal: pin.SE3 | None,
    via_points: Sequence[pin.SE3] = (),
    q0: npt.ArrayLike | None = None,
    contact_force: npt.ArrayLike = DEFAULT_SQUEEZE,
    *,
    name: str = "scenario",
    dt: float = 1e-3,
    max_iterations: int = 10000,
    goal_tolerance: tuple[float, float] = DEFAULT_GOAL_TOLERANCE,
    safety_distance: float = 0.01,
    influence_distance: float = 0.05,
    controller_gains: ForceMotionGains | None = None,
    tangent: npt.ArrayLike | None = None,
    description: str = "",
    solver: str = "proxsuite",
) -> Scenario:
    """A :class:`Scenario` with everything a planner needs, checked before any search.

    Args:
        system: The cooperative system (:func:`coop.build_system`).
        goal: Goal pose of the object in the world, a ``pinocchio.SE3``; ``None`` exactly
            when the system has no object (e.g. an arm pressing on a wall).
        via_points: Object poses to pass through before the goal, in order.
        q0: Start configuration, shape (nq,); ``None``: :func:`coop.solve_initial_configuration`
            from ``system.q_reference`` with ``solver`` (the object at its initial placement).
        contact_force: Normal force of the squeeze per contact [N], > 0: one value for every
            contact or one per contact.
        name: A name for the problem.
        dt: Suggested planner and controller step [s], > 0.
        max_iterations: Suggested iteration budget, >= 1.
        goal_tolerance: ``(position [m], orientation [rad])`` at which the object has
            arrived, both > 0.
        safety_distance: Suggested ``d_s`` [m], > 0.
        influence_distance: Suggested ``d_i`` [m], > ``safety_distance``.
        controller_gains: Suggested force-motion gains (``None``: each arm's from its rotor
            inertias).
        tangent: For a wall contact, a unit direction in the wall's plane (world frame).
        description: The problem in words.
        solver: hqp backend of the initial-configuration search (when ``q0`` is ``None``).

    Returns:
        The scenario.

    Raises:
        PlannerError: A bad argument, named: a goal or via point that is not a finite
            ``pin.SE3`` with a rotation matrix (a 4x4 array is refused), a goal with no
            object or none with one, a waypoint at which a contact is beyond its arm's reach
            bound or the object touches an obstacle, a ``q0`` of the wrong shape, not finite,
            with a contact open beyond :data:`START_CLOSURE_TOLERANCE`, a joint beyond its
            limits or a collision pair touching, non-positive forces or settings out of
            range. All but the ``q0`` checks come before the initial-configuration search.
        InitialConfigurationError: ``q0`` is ``None`` and no start closes the contacts.
    """
    via_points = tuple(via_points)
    if q0 is None:
        # Every check but the start's first: a bad goal must not wait for the search.
        _check_system(system, f"make_scenario {name!r}")
        _contact_forces(system, contact_force)
        problem = _first_problem(
            system, goal, via_points, dt, max_iterations, goal_tolerance, safety_distance,
            influence_distance, controller_gains,
        )
        if problem is not None:
            raise PlannerError(f"make_scenario {name!r}: {problem}")
        q0 = solve_initial_configuration(system, solver=solver)
    return Scenario(  # type: ignore[arg-type]  (converted and checked by Scenario)
        name=name, system=system, q0=q0, object_goal=goal, via_points=via_points,
        contact_force=contact_force, dt=dt, max_iterations=max_iterations,
        goal_tolerance=goal_tolerance, safety_distance=safety_distance,
        influence_distance=influence_distance, controller_gains=controller_gains,
        tangent=tangent, description=description,
    )


# -- checks -------------------------------------------------------------------------------


def _read_only(array: Array) -> Array:
    array.setflags(write=False)
    return array


def _contact_forces(system: CooperativeSystem, value: npt.ArrayLike) -> Array:
    """One positive finite force per contact [N], read-only."""
    count = len(system.contacts)
    try:
        forces = np.array(value, dtype=float)
    except (TypeError, ValueError) as error:
        raise PlannerError(f"Scenario: contact_force must be numbers [N], got {value!r}") from error
    if forces.ndim == 0:
        forces = np.full(count, float(forces))
    if forces.shape != (count,) or not np.isfinite(forces).all() or np.any(forces <= 0.0):
        raise PlannerError(
            f"Scenario: contact_force must be one value > 0 [N] or {count} (one per contact), "
            f"got {value!r}"
        )
    return _read_only(forces)


def _unit_tangent(value: npt.ArrayLike) -> Array:
    tangent = np.array(value, dtype=float)
    if tangent.shape != (3,) or not np.isfinite(tangent).all():
        raise PlannerError(f"Scenario: tangent must be 3 finite values, got {value!r}")
    if abs(float(np.linalg.norm(tangent)) - 1.0) > 1e-9:
        raise PlannerError(f"Scenario: tangent must be a unit vector, got norm "
                           f"{np.linalg.norm(tangent):.6g}")
    return _read_only(tangent)


def _check_system(system: object, owner: str) -> None:
    if not isinstance(system, CooperativeSystem):
        raise PlannerError(
            f"{owner}: system must be a CooperativeSystem, got {type(system).__name__}"
        )


def _first_problem(
    system: CooperativeSystem,
    goal: object,
    via_points: tuple[object, ...],
    dt: object,
    max_iterations: object,
    goal_tolerance: object,
    safety_distance: object,
    influence_distance: object,
    controller_gains: object,
) -> str | None:
    """The first argument out of its range, in words (the start aside), or ``None``."""
    problems = (
        *_waypoint_problems(system, goal, via_points),
        *_setting_problems(
            dt, max_iterations, goal_tolerance, safety_distance, influence_distance
        ),
    )
    if problems:
        return problems[0]
    if controller_gains is not None and not isinstance(controller_gains, ForceMotionGains):
        return (
            "controller_gains must be ForceMotionGains or None, got "
            f"{type(controller_gains).__name__}"
        )
    return None


def _setting_problems(
    dt: object,
    max_iterations: object,
    goal_tolerance: object,
    safety_distance: object,
    influence_distance: object,
) -> Iterator[str]:
    """A message for each suggested setting out of its range."""
    if not is_positive(dt):
        yield f"dt must be > 0 [s], got {dt!r}"
    if not is_count(max_iterations):
        yield f"max_iterations must be an integer >= 1, got {max_iterations!r}"
    pair = isinstance(goal_tolerance, tuple | list | np.ndarray) and len(goal_tolerance) == 2
    if not (pair and all(is_positive(v) for v in goal_tolerance)):  # type: ignore[union-attr]
        yield (
            "goal_tolerance must be (position > 0 [m], orientation > 0 [rad]), "
            f"got {goal_tolerance!r}"
        )
    if not (is_positive(safety_distance) and is_positive(influence_distance)):
        yield (
            "safety_distance and influence_distance must be > 0 [m], got "
            f"{safety_distance!r} and {influence_distance!r}"
        )
    elif safety_distance >= influence_distance:  # type: ignore[operator]
        yield (
            f"safety_distance {safety_distance} m must be below influence_distance "
            f"{influence_distance} m"
        )


def _pose_problem(pose: object, label: str) -> str | None:
    """Why ``pose`` is not a finite rigid transform, or ``None``."""
    if not isinstance(pose, pin.SE3):
        hint = (
            " (a 4x4 homogeneous matrix: pass pinocchio.SE3(matrix))"
            if np.shape(pose) == (4, 4) else ""
        )
        return f"{label} must be a pinocchio.SE3, got {type(pose).__name__}{hint}"
    rotation, translation = pose.rotation, pose.translation
    if not np.isfinite(translation).all():
        return f"{label} must be finite, got translation {translation}"
    if not np.isfinite(rotation).all():
        return f"{label} must be finite, got a rotation with NaN or inf"
    if not np.allclose(rotation.T @ rotation, np.eye(3), atol=1e-6) or np.linalg.det(
        rotation
    ) < 0:
        return f"{label}'s rotation is not a rotation matrix (R^T R != I or det R < 0)"
    return None


def _waypoint_problems(
    system: CooperativeSystem, goal: object, via_points: tuple[object, ...]
) -> Iterator[str]:
    """A message for each goal or via point no planner could reach."""
    if system.object is None:
        if goal is not None or via_points:
            yield "the system has no object: object_goal must be None and via_points empty"
        return
    if goal is None:
        yield "the system has an object: object_goal must be its goal pose, got None"
        return
    labelled = [(f"via_points[{k}]", pose) for k, pose in enumerate(via_points)]
    for label, pose in [*labelled, ("object_goal", goal)]:
        problem = _pose_problem(pose, label)
        if problem is None:
            problem = _unreachable_pose_problem(system, pose, label)  # type: ignore[arg-type]
        if problem is not None:
            yield problem


def _unreachable_pose_problem(
    system: CooperativeSystem, pose: pin.SE3, label: str
) -> str | None:
    """Whether the object at ``pose`` is out of an arm's reach or touches an obstacle."""
    unreachable = find_unreachable_contact(system, pose)
    if unreachable is not None:
        contact = unreachable.contact
        return (
            f"{label} is out of reach: there {contact.name}'s point is "
            f"{unreachable.distance:.3f} m from {system.arms[contact.arm].name}'s first joint, "
            f"beyond the arm's reach bound of {unreachable.reach:.3f} m"
        )
    shape = system.object.shape  # type: ignore[union-attr]
    placed = coal.Transform3s(pose.rotation, pose.translation)
    for obstacle in system.obstacles:
        distance = coal.distance(
            shape, placed, obstacle.shape,
            coal.Transform3s(obstacle.placement.rotation, obstacle.placement.translation),
            coal.DistanceRequest(), coal.DistanceResult(),
        )
        if distance <= 0.0:
            return (
                f"{label} puts the object inside or against {obstacle.name} (signed distance "
                f"{distance:.4g} m)"
            )
    return None


def _checked_start(system: CooperativeSystem, value: npt.ArrayLike, name: str) -> Array:
    """``q0`` as a read-only copy: closed contacts, within limits, collision-free."""
    owner = f"Scenario {name!r}: q0"
    try:
        q0 = np.array(value, dtype=float)
    except (TypeError, ValueError) as error:
        raise PlannerError(f"{owner} must be {system.nq} numbers, got {value!r}") from error
    if q0.shape != (system.nq,) or not np.isfinite(q0).all():
        raise PlannerError(f"{owner} must be {system.nq} finite values, got shape {q0.shape}")
    if system.object is not None:
        norm = float(np.linalg.norm(q0[system.object_q][3:]))
        if abs(norm - 1.0) > 1e-6:
            raise PlannerError(f"{owner}: the object's quaternion has norm {norm:.6g}, not 1")
    configuration = system.configuration(q0)
    problem = _open_contact(system, configuration) or _limit_or_collision(system, configuration)
    if problem is not None:
        raise PlannerError(f"{owner}: {problem}")
    return _read_only(q0)


def _open_contact(system: CooperativeSystem, configuration: hqp.Configuration) -> str | None:
    """The first contact open beyond :data:`START_CLOSURE_TOLERANCE`, in words."""
    linear_tolerance, angular_tolerance = START_CLOSURE_TOLERANCE
    for contact in system.contacts:
        phi = contact.task.compute_error(configuration)
        linear = float(np.linalg.norm(phi[:3]))
        angular = float(np.linalg.norm(phi[3:]))
        if linear > linear_tolerance or angular > angular_tolerance:
            return (
                f"{contact.name} ({system.arms[contact.arm].name} tip on {contact.surface}) is "
                f"open by {linear:.3g} m and {angular:.3g} rad (tolerance {linear_tolerance} m, "
                f"{angular_tolerance} rad): start from a configuration that closes every "
                "contact (coop.solve_initial_configuration)"
            )
    return None


def _limit_or_collision(
    system: CooperativeSystem, configuration: hqp.Configuration
) -> str | None:
    """The first arm joint beyond its limits or collision pair touching, in words."""
    q = configuration.q
    for arm in system.arms:
        qa = q[arm.q_indices]
        bad = np.flatnonzero((qa < arm.lower_limit) | (qa > arm.upper_limit))
        if bad.size:
            i = int(bad[0])
            return (
                f"joint {arm.joint_names[i]} is at {qa[i]:.6g}, outside "
                f"[{arm.lower_limit[i]:.6g}, {arm.upper_limit[i]:.6g}]"
            )
    distances = configuration.distances
    if distances.size and distances.min() <= 0.0:
        k = int(np.argmin(distances))
        first, second = system.collision_pair_names()[k]
        return f"{first} and {second} collide (signed distance {distances[k]:.4g} m)"
    return None
