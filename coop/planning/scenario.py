"""A cooperative problem ready for a planner: :class:`Scenario`."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from coop.control.force_motion_law import ForceMotionGains
from coop.model.system import CooperativeSystem

Array = npt.NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class Scenario:
    """A cooperative problem ready for a planner.

    Attributes:
        name: ``"three_pa10"``, ``"two_panda"`` or ``"pa10_wall"``.
        system: The cooperative system.
        q0: Start configuration, shape (nq,): every contact closed to 1e-8, within limits,
            collision-free.
        object_goal: Goal pose of the object in the world, or ``None`` (no object).
        via_points: Object poses to pass through before the goal, in order.
        contact_force: Normal force per contact of the squeeze [N], shape (n_contacts,).
        lambda_d: Desired internal (squeezing) contact forces at ``q0``, shape
            (n_contact_rows,): ``G lambda_d = 0``, each contact in compression with
            ``contact_force`` (see :func:`coop.internal_contact_forces`).
        lambda_load: Load share at ``q0``, shape (n_contact_rows,): the minimum-norm forces
            that hold the object against gravity (zero without an object).
        dt: Suggested planner and controller step [s].
        max_iterations: Suggested iteration budget of a planner.
        goal_tolerance: ``(position [m], orientation [rad])`` at which the object has arrived.
        safety_distance: Suggested collision-avoidance safety distance ``d_s`` [m].
        influence_distance: Suggested influence distance ``d_i`` [m].
        controller_gains: Suggested gains of the force-motion controllers, one set for every
            arm; ``None``: each arm's :meth:`~coop.ForceMotionGains.for_rotor_inertia` of its
            rotor inertias in the model (:meth:`coop.ForceMotionController.for_arm`).
        tangent: For a wall contact, a unit direction in the wall's plane along which the tip
            may slide (world frame), shape (3,); ``None`` otherwise.
        description: What the scenario is, in words, with its numbers.
    """

    name: str
    system: CooperativeSystem
    q0: Array
    object_goal: pin.SE3 | None
    via_points: tuple[pin.SE3, ...]
    contact_force: Array
    lambda_d: Array
    lambda_load: Array
    dt: float
    max_iterations: int
    goal_tolerance: tuple[float, float] = (0.005, float(np.deg2rad(2.0)))
    safety_distance: float = 0.01
    influence_distance: float = 0.05
    controller_gains: ForceMotionGains | None = None
    tangent: Array | None = None
    description: str = ""

    @property
    def lambda_reference(self) -> Array:
        """``lambda_d + lambda_load``: the force reference for holding the object [N]."""
        return self.lambda_d + self.lambda_load

    @property
    def waypoints(self) -> tuple[pin.SE3, ...]:
        """The via points then the goal (empty without a goal)."""
        if self.object_goal is None:
            return ()
        return (*self.via_points, self.object_goal)
