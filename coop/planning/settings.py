"""What both planners are run with: :class:`PlannerSettings`, checked once at construction."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

import hqp
from coop._checks import is_count, is_finite_real, is_positive
from coop.control.force_motion import ForceMotionGains
from coop.exceptions import PlannerError
from coop.planning.scenario import Scenario

_POSITIVE = (
    "contact_gain",
    "goal_gain",
    "max_linear_speed",
    "max_angular_speed",
    "max_linear_acceleration",
    "max_angular_acceleration",
    "damper_gain",
)
"""The fields that must be finite and > 0."""


@dataclass(frozen=True)
class PlannerSettings:
    """Settings shared by :class:`~coop.IterativePlanner` and :class:`~coop.TwoStagePlanner`.

    ``None`` takes the scenario's suggestion.

    Attributes:
        solver: hqp backend of the stack (any of ``hqp.available_solvers()``;
            a backend without inequalities, ``pinv`` or ``dls``, solves it with
            the inequality levels as an active set).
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
        problem = next(self._problems(), None)
        if problem is not None:
            raise PlannerError(f"PlannerSettings: {problem}")

    def _problems(self) -> Iterator[str]:
        """A message for each value out of its range, in field order."""
        if self.solver not in hqp.available_solvers():
            yield f"solver={self.solver!r} is not one of {hqp.available_solvers()}"
        for name in _POSITIVE:
            if not is_positive(getattr(self, name)):
                yield f"{name} must be > 0, got {getattr(self, name)!r}"
        if not (is_positive(self.joint_limit_gain) and self.joint_limit_gain <= 1):
            yield f"joint_limit_gain must be in (0, 1], got {self.joint_limit_gain!r}"
        if self.dt is not None and not is_positive(self.dt):
            yield f"dt must be > 0 [s], got {self.dt!r}"
        if not (is_finite_real(self.hold_time) and self.hold_time >= 0):
            yield f"hold_time must be >= 0 [s], got {self.hold_time!r}"
        for name in ("max_iterations", "collision_rows"):
            value = getattr(self, name)
            if value is not None and not is_count(value):
                yield f"{name} must be an integer >= 1 or None, got {value!r}"
        tolerance = self.via_tolerance
        pair = isinstance(tolerance, tuple | list | np.ndarray) and len(tolerance) == 2
        if not (pair and all(is_positive(value) for value in tolerance)):
            yield (
                "via_tolerance must be (position > 0 [m], orientation > 0 [rad]), "
                f"got {tolerance!r}"
            )

    def resolved(self, scenario: Scenario) -> PlannerSettings:
        """These settings with the scenario's suggestions filled in.

        Raises:
            PlannerError: The resolved safety distance is not below the influence distance.
        """
        def pick(value, suggestion):
            return suggestion if value is None else value

        values = {
            "dt": pick(self.dt, scenario.dt),
            "max_iterations": pick(self.max_iterations, scenario.max_iterations),
            "safety_distance": pick(self.safety_distance, scenario.safety_distance),
            "influence_distance": pick(self.influence_distance, scenario.influence_distance),
            "controller_gains": pick(self.controller_gains, scenario.controller_gains),
        }
        if values["safety_distance"] >= values["influence_distance"]:
            raise PlannerError(
                f"PlannerSettings: safety_distance {values['safety_distance']} m must be below "
                f"influence_distance {values['influence_distance']} m"
            )
        return PlannerSettings(**{**self.__dict__, **values})
