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
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import pinocchio as pin

import hqp
from coop._checks import is_positive
from coop.exceptions import InitialConfigurationError, SystemDefinitionError
from coop.model.system import CooperativeSystem

Array = npt.NDArray[np.float64]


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
) -> Array:
    """Configuration that satisfies every contact, within limits and free of collision.

    Args:
        system: The cooperative system.
        q_start: Starting configuration, shape (nq,); its object pose is kept. Default
            ``system.q_reference`` (arms at their preferred postures, object at its initial
            placement).
        tolerance: Largest admissible ``|Phi|`` per contact [m, rad].
        solver: hqp backend for the Newton steps.
        max_iterations: Newton steps before giving up.
        max_step: Largest change of one joint per step [rad].
        posture_gain: Fraction of the distance to the preferred posture asked per step.
        safety_distance: Pairs are kept at least this far apart [m] during the search.
        influence_distance: Pairs closer than this are damped [m].

    Returns:
        The configuration, shape (nq,): every contact within ``tolerance``, every arm joint
        within its limits, every collision pair at a positive distance.

    Raises:
        InitialConfigurationError: No such configuration was found from ``q_start``; the
            message names the worst contact, its arm and residual, or the colliding pair or
            the joint out of its limits.
        SystemDefinitionError: ``q_start`` has the wrong shape or is not finite, a
            non-positive ``tolerance`` or ``max_step``, a ``posture_gain`` outside (0, 1],
            or the system has no contact.
    """
    q = _checked_start(system, q_start, tolerance, max_step, posture_gain)
    levels, limits = _newton_levels(
        system, max_step, posture_gain, safety_distance, influence_distance
    )
    configuration = system.configuration(q)
    _newton(system, configuration, levels, limits, solver, tolerance, max_iterations)
    q = _polish(system, configuration, tolerance)
    configuration.update(q)
    _check(system, configuration, tolerance)
    return configuration.q.copy()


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


def _newton(
    system: CooperativeSystem,
    configuration: hqp.Configuration,
    levels: list[list[hqp.Task]],
    limits: hqp.JointLimits,
    solver: str,
    tolerance: float,
    max_iterations: int,
) -> None:
    """Damped Newton steps on ``configuration`` (updated in place), the object held fixed."""
    model = system.model
    fixed = system.object.v_indices if system.object is not None else np.zeros(0, dtype=int)
    object_q = system.object.q_indices if system.object is not None else np.zeros(0, dtype=int)
    object_pose = configuration.q[object_q].copy()
    q_arms, lower, upper = _arm_box(system)
    backend = hqp.make_solver(solver)
    for _ in range(max_iterations):
        lb, ub = limits.compute_bounds(configuration)
        lb[fixed] = ub[fixed] = 0.0
        stack = hqp.build_stack(configuration, levels, lb=lb, ub=ub)
        try:
            x = backend.solve(stack).x
        except hqp.SolverError as error:
            if error.partial is None:
                raise InitialConfigurationError(
                    f"solve_initial_configuration: the {solver} backend failed: {error}",
                    q=configuration.q.copy(),
                ) from error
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


def _check(system: CooperativeSystem, configuration: hqp.Configuration, tolerance: float) -> None:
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
            f"{worst.surface}): |Phi| = {worst_value:.3g} > tolerance {tolerance:.3g}; the "
            "point may be out of the arm's reach or only reachable outside its limits",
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
