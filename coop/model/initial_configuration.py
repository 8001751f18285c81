r"""Arm configurations that close every contact with the object held where it is.

Given the base placements and the object's pose (both fixed), find the arms' joints such that
every contact holds (:math:`\Phi(q) = 0` to ``tolerance``), every joint is within its limits
and no collision pair touches. The search is a damped Newton iteration on the manifold with
the hqp stack, one solve per step ``q <- integrate(q, x)``:

1. contacts: :math:`J_\Phi x = -\Phi` (a full Newton step on the closure);
2. collision avoidance: velocity dampers with a unit step, so no pair crosses ``d_s``;
3. posture: :math:`x = -k (q - q_{ref})` on the arm joints, for the residual redundancy;

with hard bounds on ``x``: the object's 6 coordinates fixed, each arm joint covering at most
half the distance to its limits and at most ``max_step`` per iteration. A final Gauss-Newton
polish on the contact residual alone (object still fixed) brings it to machine precision.

Before the search, a reach bound (:func:`find_unreachable_contact`) rejects a contact point
that no configuration of its arm can touch. When the search from the start leaves a contact
open (or its backend gives up), it continues from nearby problems: the object moved by 5 cm,
then 10 cm, along each axis; the first of these that closes is carried back to the object's
pose in 1 cm steps, each search starting from the last solution. Only when that fails too
does it give up, and the error says what held the search: the joints at their limits, a pair
held at the safety distance, the backend's failures, or the iteration budget.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
import pinocchio as pin

import hqp
from coop._checks import is_positive
from coop.exceptions import InitialConfigurationError, SystemDefinitionError
from coop.model.reach import find_unreachable_contact
from coop.model.system import CooperativeSystem

Array = npt.NDArray[np.float64]

NEARBY_OFFSETS = (0.05, 0.10)
"""Distances [m] the object is moved along each axis to find a nearby problem that closes."""

CONTINUATION_STEP = 0.01
"""Largest move of the object [m] between two searches when carrying a solution back."""

_AXES = np.array([[0, 0, 1], [0, 0, -1], [1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0]], float)


def solve_initial_configuration(
    system: CooperativeSystem,
    q_start: npt.ArrayLike | None = None,
    *,
    tolerance: float = 1e-8,
    solver: str = "proxsuite",
    max_iterations: int = 300,
    max_step: float = 0.2,
    posture_gain: float = 0.2,
    safety_distance: float = 0.005,
    influence_distance: float = 0.05,
    continuation: bool = True,
) -> Array:
    """Configuration that satisfies every contact, within limits and free of collision.

    Args:
        system: The cooperative system.
        q_start: Starting configuration, shape (nq,); its object pose is kept. Default
            ``system.q_reference`` (arms at their preferred postures, object at its initial
            placement).
        tolerance: Largest admissible ``|Phi|`` per contact [m, rad].
        solver: hqp backend for the Newton steps.
        max_iterations: Newton steps before giving up on one search (a nearby problem
            gets a third of them, at least 30).
        max_step: Largest change of one joint per step [rad].
        posture_gain: Fraction of the distance to the preferred posture asked per step.
        safety_distance: Pairs are kept at least this far apart [m] during the search.
        influence_distance: Pairs closer than this are damped [m].
        continuation: When the search from ``q_start`` leaves a contact open, search from
            nearby object placements and carry a solution back (see the module's docstring).

    Returns:
        The configuration, shape (nq,): every contact within ``tolerance``, every arm joint
        within its limits, every collision pair at a positive distance.

    Raises:
        InitialConfigurationError: Before any search: a contact point is beyond its arm's
            reach bound (:func:`find_unreachable_contact`), or two geometries that cannot
            move in the search (an arm's base, an obstacle, the object) collide. After it:
            no such configuration was found; the message names the worst
            contact, its arm and residual and what held the search, or the colliding pair
            or the joint out of its limits.
        SystemDefinitionError: ``q_start`` has the wrong shape or is not finite, a
            non-positive ``tolerance`` or ``max_step``, a ``posture_gain`` outside (0, 1],
            or the system has no contact.
    """
    q = _checked_start(system, q_start, tolerance, max_step, posture_gain)
    _check_reach(system, q)
    _check_fixed_pairs(system, q)
    search = _Search(
        system, solver, tolerance, max_step, posture_gain, safety_distance, influence_distance
    )
    first = search.attempt(q, max_iterations)
    if first.error is None:
        return first.q
    tried = 0
    # Nearby problems help a search that could not close a contact (or whose backend gave
    # up), not one that closed them into a collision or beyond a limit.
    if continuation and system.object is not None and first.nearby_may_help:
        solution, tried = _continue_from_nearby(search, q, max(30, max_iterations // 3))
        if solution is not None:
            return solution
    error = first.error
    if tried:
        raise InitialConfigurationError(
            f"{error} (searched from q_start and from {tried} nearby object placements)",
            contact=error.contact, arm=error.arm, residual=error.residual, q=error.q,
        )
    raise error


class _Attempt(NamedTuple):
    """One search: the configuration it ended at, and why it is not a solution (or ``None``).

    ``nearby_may_help``: the search left a contact open or its backend gave up.
    """

    q: Array
    error: InitialConfigurationError | None
    nearby_may_help: bool = False


class _Search:
    """The damped Newton search and its checks, for one system and one set of options."""

    def __init__(
        self,
        system: CooperativeSystem,
        solver: str,
        tolerance: float,
        max_step: float,
        posture_gain: float,
        safety_distance: float,
        influence_distance: float,
    ) -> None:
        self.system, self.solver, self.tolerance = system, solver, tolerance
        self.safety_distance = safety_distance
        self.levels, self.limits = _newton_levels(
            system, max_step, posture_gain, safety_distance, influence_distance
        )

    def attempt(self, q: Array, budget: int) -> _Attempt:
        """Newton steps from ``q`` (object held where ``q`` puts it), polish, check."""
        system = self.system
        configuration = system.configuration(q)
        end = _newton(
            system, configuration, self.levels, self.limits, self.solver, self.tolerance, budget
        )
        if end.aborted is not None:
            return _Attempt(configuration.q.copy(), end.aborted, True)
        q = _polish(system, configuration, self.tolerance)
        configuration.update(q)
        try:
            _check(system, configuration, self.tolerance, lambda: self._cause(configuration, end))
        except InitialConfigurationError as error:
            return _Attempt(configuration.q.copy(), error, error.contact is not None)
        return _Attempt(configuration.q.copy(), None)

    def _cause(self, configuration: hqp.Configuration, end: _NewtonEnd) -> str:
        """What held a search that left a contact open, from where it stopped."""
        system, causes = self.system, []
        q = configuration.q
        for arm in system.arms:
            qa = q[arm.q_indices]
            margin = 1e-6 * np.maximum(1.0, arm.upper_limit - arm.lower_limit)
            stuck = (qa - arm.lower_limit <= margin) | (arm.upper_limit - qa <= margin)
            if stuck.any():
                names = ", ".join(np.asarray(arm.joint_names)[stuck])
                causes.append(f"{arm.name}'s joints {names} at their limits")
        if configuration.geometry_data is not None and len(system.collision_model.collisionPairs):
            distances = np.array(
                [r.min_distance for r in configuration.geometry_data.distanceResults]
            )
            k = int(np.argmin(distances))
            if distances[k] <= 2.0 * self.safety_distance:
                first, second = system.collision_pair_names()[k]
                causes.append(
                    f"{first} and {second} held {1e3 * distances[k]:.1f} mm apart (safety "
                    f"distance {1e3 * self.safety_distance:.1f} mm)"
                )
        if end.solver_failures:
            causes.append(
                f"the {self.solver} backend failed at {end.solver_failures} of {end.steps} "
                f"steps (last: {end.last_solver_error})"
            )
        if not causes:
            causes.append(f"the search spent its budget of {end.steps} Newton steps")
        return "; ".join(causes)


def _check_fixed_pairs(system: CooperativeSystem, q: Array) -> None:
    """Raise before any search when two geometries that cannot move collide at ``q``."""
    collision = _fixed_collision(system, q)
    if collision is not None:
        first, second, distance = collision
        raise InitialConfigurationError(
            f"solve_initial_configuration: {first} and {second} collide (signed distance "
            f"{distance:.4g} m) and neither can move during the search (an arm's base, an "
            "obstacle or the object held at its placement): move the obstacle or the object",
            q=q.copy(),
        )


def _check_reach(system: CooperativeSystem, q: Array) -> None:
    """Raise before any search when a contact point is beyond its arm's reach bound."""
    placement = system.object_placement(q) if system.object is not None else None
    unreachable = find_unreachable_contact(system, placement)
    if unreachable is None:
        return
    contact = unreachable.contact
    arm = system.arms[contact.arm].name
    residual = float(np.linalg.norm(contact.task.compute_error(system.configuration(q))))
    raise InitialConfigurationError(
        f"solve_initial_configuration: {contact.name} ({arm} tip on {contact.surface}) is out "
        f"of reach: its point is {unreachable.distance:.3f} m from {arm}'s first joint, "
        f"beyond the arm's reach bound of {unreachable.reach:.3f} m (|Phi| = {residual:.3g} "
        "at the start)",
        contact=contact.name,
        arm=arm,
        residual=residual,
        q=q.copy(),
    )


def _continue_from_nearby(
    search: _Search, q: Array, budget: int
) -> tuple[Array | None, int]:
    """A solution carried back from a nearby object placement, and how many were tried.

    Nearby: the object moved by each of :data:`NEARBY_OFFSETS` along each axis (those with a
    contact out of reach or the object touching an obstacle are skipped). The first nearby
    problem that closes is carried back to the object's pose in steps of at most
    :data:`CONTINUATION_STEP`, each search from the last solution.
    """
    system = search.system
    target = system.object_placement(q)
    tried = 0
    for offset in NEARBY_OFFSETS:
        for axis in _AXES:
            near = pin.SE3(target.rotation, target.translation + offset * axis)
            q_near = system.with_object_placement(q, near)
            if find_unreachable_contact(system, near) is not None or _fixed_collision(
                system, q_near
            ):
                continue
            tried += 1
            attempt = search.attempt(q_near, budget)
            steps = int(np.ceil(offset / CONTINUATION_STEP))
            for k in range(1, steps + 1):
                if attempt.error is not None:
                    break
                placement = pin.SE3(target.rotation, near.translation + k / steps * (
                    target.translation - near.translation
                ))
                attempt = search.attempt(system.with_object_placement(attempt.q, placement), budget)
            if attempt.error is None:
                return attempt.q, tried
    return None, tried


def _fixed_collision(system: CooperativeSystem, q: Array) -> tuple[str, str, float] | None:
    """A colliding pair that no search can separate, with its signed distance [m], or ``None``.

    Fixed during the search: the obstacles, the object (held at its placement) and every
    geometry on an arm's fixed base (no joint above it).
    """
    geometry = system.collision_model
    fixed = {o.geometry_id for o in system.obstacles}
    if system.object is not None:
        fixed.add(system.object.geometry_id)
    fixed |= {k for k, g in enumerate(geometry.geometryObjects) if g.parentJoint == 0}
    pairs = [k for k, p in enumerate(geometry.collisionPairs) if {p.first, p.second} <= fixed]
    if not pairs:
        return None
    distances = system.compute_distances(q)
    names = system.collision_pair_names()
    k = min(pairs, key=lambda index: distances[index])
    if distances[k] > 0.0:
        return None
    return (*names[k], float(distances[k]))


def _checked_start(
    system: CooperativeSystem,
    q_start: npt.ArrayLike | None,
    tolerance: float,
    max_step: float,
    posture_gain: float,
) -> Array:
    """The normalised start, once the arguments are checked."""
    model = system.model
    q = np.array(system.q_reference if q_start is None else q_start, dtype=float)
    if q.shape != (model.nq,) or not np.isfinite(q).all():
        raise SystemDefinitionError(
            f"solve_initial_configuration: q_start must be {model.nq} finite values, "
            f"got shape {q.shape}"
        )
    for value, what in ((tolerance, "tolerance"), (max_step, "max_step")):
        if not is_positive(value):
            raise SystemDefinitionError(
                f"solve_initial_configuration: {what} must be finite and > 0, got {value}"
            )
    if not 0 < posture_gain <= 1:
        raise SystemDefinitionError(
            f"solve_initial_configuration: posture_gain must be in (0, 1], got {posture_gain}"
        )
    if not system.contacts:
        raise SystemDefinitionError(
            "solve_initial_configuration: the system has no contact to satisfy"
        )
    return pin.normalize(model, q)


def _newton_levels(
    system: CooperativeSystem,
    max_step: float,
    posture_gain: float,
    safety_distance: float,
    influence_distance: float,
) -> tuple[list[list[hqp.Task]], hqp.JointLimits]:
    """The stack of the search (contacts, collision avoidance, posture) and the step bounds."""
    model = system.model
    # Unit-gain copies: with a unit step, J x = -Phi is exactly a Newton step.
    contacts = [
        hqp.ContactTask(
            model, c.task.frame_a, c.task.frame_b, c.kind, c.task.normal, 1.0, name=c.name
        )
        for c in system.contacts
    ]
    arm_joints = [name for arm in system.arms for name in arm.joint_names]
    limits = hqp.JointLimits(
        model, dt=1.0, gain=0.5, velocity_limit=max_step, joints=arm_joints
    )
    posture = hqp.PostureTask(model, system.q_reference, gain=posture_gain, joints=arm_joints)
    levels: list[list[hqp.Task]] = [contacts]
    if len(system.collision_model.collisionPairs):
        levels.append(
            [
                hqp.CollisionAvoidance(
                    model,
                    system.collision_model,
                    safety_distance=safety_distance,
                    influence_distance=influence_distance,
                    damper_gain=0.5 * (influence_distance - safety_distance),  # half the gap a step
                )
            ]
        )
    levels.append([posture])
    return levels, limits


class _NewtonEnd(NamedTuple):
    """How a Newton search ended: steps taken, the backend's failures, an abort."""

    steps: int
    solver_failures: int
    last_solver_error: str
    aborted: InitialConfigurationError | None


def _newton(
    system: CooperativeSystem,
    configuration: hqp.Configuration,
    levels: list[list[hqp.Task]],
    limits: hqp.JointLimits,
    solver: str,
    tolerance: float,
    max_iterations: int,
) -> _NewtonEnd:
    """Damped Newton steps on ``configuration`` (updated in place), the object held fixed.

    A step the backend fails on moves by its partial solution; a failure without one
    aborts the search.
    """
    model = system.model
    fixed = system.object.v_indices if system.object is not None else np.zeros(0, dtype=int)
    object_q = system.object.q_indices if system.object is not None else np.zeros(0, dtype=int)
    object_pose = configuration.q[object_q].copy()
    q_arms, lower, upper = _arm_box(system)
    backend = hqp.make_solver(solver)
    failures, last_error, steps = 0, "", 0
    for steps in range(1, max_iterations + 1):
        lb, ub = limits.compute_bounds(configuration)
        lb[fixed] = ub[fixed] = 0.0
        stack = hqp.build_stack(configuration, levels, lb=lb, ub=ub)
        try:
            x = backend.solve(stack).x
        except hqp.SolverError as error:
            if error.partial is None:
                aborted = InitialConfigurationError(
                    f"solve_initial_configuration: the {solver} backend failed: {error}",
                    q=configuration.q.copy(),
                )
                return _NewtonEnd(steps, failures + 1, str(error), aborted)
            failures, last_error = failures + 1, str(error)
            x = np.asarray(error.partial)
        q = pin.integrate(model, configuration.q, x)
        # The backend meets the bounds to its tolerance (~1e-9): clip onto the box and put
        # the object back exactly where it is held.
        q[q_arms] = np.clip(q[q_arms], lower, upper)
        q[object_q] = object_pose
        configuration.update(q)
        residual = float(np.max(np.abs(system.contact_error(configuration))))
        # Settled: the polish below removes what the backend's own tolerance leaves.
        if residual <= tolerance and float(np.max(np.abs(x))) < 1e-5:
            break
    return _NewtonEnd(steps, failures, last_error, None)


def _arm_box(system: CooperativeSystem) -> tuple[npt.NDArray[np.intp], Array, Array]:
    """Every arm coordinate's index in ``q`` and its lower and upper limits [rad]."""
    q_arms = np.concatenate([arm.q_indices for arm in system.arms])
    lower = np.concatenate([arm.lower_limit for arm in system.arms])
    upper = np.concatenate([arm.upper_limit for arm in system.arms])
    return q_arms, lower, upper


def _polish(
    system: CooperativeSystem, configuration: hqp.Configuration, tolerance: float
) -> Array:
    """Gauss-Newton on the stacked contact residual, arm joints only, inside the limits."""
    model = system.model
    actuated = system.actuated_v
    q = configuration.q.copy()
    q_arms, lower, upper = _arm_box(system)
    for _ in range(20):
        error = system.contact_error(configuration)
        if float(np.max(np.abs(error))) < 1e-3 * tolerance:
            break
        jacobian = system.contact_jacobian(configuration)[:, actuated]
        step = np.zeros(model.nv)
        step[actuated] = -np.linalg.lstsq(jacobian, error, rcond=1e-10)[0]
        candidate = pin.integrate(model, q, step)
        if np.any(candidate[q_arms] < lower) or np.any(candidate[q_arms] > upper):
            break  # the polish must not leave the limits; _check reports the residual
        q = candidate
        configuration.update(q)
    return q


def _check(
    system: CooperativeSystem,
    configuration: hqp.Configuration,
    tolerance: float,
    cause: Callable[[], str],
) -> None:
    """Raise for the first way ``configuration`` is not a solution (``cause``: what held it)."""
    q = configuration.q
    worst, worst_value = None, -1.0
    for contact in system.contacts:
        value = float(np.linalg.norm(contact.task.compute_error(configuration)))
        if value > worst_value:
            worst, worst_value = contact, value
    if worst is not None and worst_value > tolerance:
        arm = system.arms[worst.arm].name
        raise InitialConfigurationError(
            f"solve_initial_configuration: no configuration closes {worst.name} ({arm} tip on "
            f"{worst.surface}): |Phi| = {worst_value:.3g} > tolerance {tolerance:.3g}; where "
            f"the search stopped: {cause()}",
            contact=worst.name,
            arm=arm,
            residual=worst_value,
            q=q.copy(),
        )
    for arm in system.arms:
        qa = q[arm.q_indices]
        bad = np.flatnonzero((qa < arm.lower_limit) | (qa > arm.upper_limit))
        if bad.size:
            i = int(bad[0])
            raise InitialConfigurationError(
                f"solve_initial_configuration: joint {arm.joint_names[i]} is at {qa[i]:.6g}, "
                f"outside [{arm.lower_limit[i]:.6g}, {arm.upper_limit[i]:.6g}]",
                arm=arm.name,
                q=q.copy(),
            )
    if configuration.geometry_data is not None:
        results = configuration.geometry_data.distanceResults
        names = system.collision_pair_names()
        for pair, result in zip(names, results, strict=True):
            if result.min_distance <= 0.0:
                raise InitialConfigurationError(
                    f"solve_initial_configuration: {pair[0]} and {pair[1]} collide "
                    f"(signed distance {result.min_distance:.4g} m) in the best configuration",
                    q=q.copy(),
                )
