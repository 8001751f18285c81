"""Ready-made cooperative problems: the paper's experiment and three companions.

* :func:`three_pa10`: three PA10-7C arms pull a box out from under a shelf (paper Section V);
* :func:`two_panda`: two Franka Panda arms lift a box over a low wall;
* :func:`six_pa10`: six PA10-7C arms, three a side, pull a long box out from under a shelf
  (the paper's problem at twice the arms, for the planner's cost per arm);
* :func:`pa10_wall`: one PA10 pressing its tip on a rigid wall, for controller tests.

Each returns a :class:`Scenario` made by :func:`coop.make_scenario`: the system, a
contact-satisfying start ``q0`` (from :func:`coop.solve_initial_configuration`), the object's
goal and via points, the squeeze, and suggested planner settings. World frame: z up, floor at
z = 0 (the floor is not an obstacle).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import coal
import numpy as np
import numpy.typing as npt
import pinocchio as pin

from coop.control.force_motion_law import ForceMotionGains
from coop.exceptions import SystemDefinitionError
from coop.model.arms import ArmSpec, pa10_arm, panda_arm
from coop.model.build import build_system
from coop.model.initial_configuration import solve_initial_configuration
from coop.model.pa10 import PA10_ARMATURE, load_pa10
from coop.model.specs import ContactSpec, ObjectSpec, ObstacleSpec
from coop.model.system import CooperativeSystem
from coop.planning.scenario import Scenario, make_scenario

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class LayoutChange:
    """Moves of a scenario's obstacle, goal and via point (a campaign's variant).

    Attributes:
        obstacle_offset: Translation of the obstacle's centre, world frame [m], 3 values.
        obstacle_scale: Factors on the obstacle box's three side lengths (about its
            centre), each > 0.
        goal_offset: Translation of the goal position [m], 3 values.
        via_offset: Translation of the via point's position [m], 3 values.
    """

    obstacle_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    obstacle_scale: tuple[float, float, float] = (1.0, 1.0, 1.0)
    goal_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    via_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        for name in ("obstacle_offset", "obstacle_scale", "goal_offset", "via_offset"):
            value = np.asarray(getattr(self, name), dtype=float)
            if value.shape != (3,) or not np.isfinite(value).all():
                raise SystemDefinitionError(
                    f"LayoutChange: {name} must be 3 finite values, got {getattr(self, name)!r}"
                )
            if name == "obstacle_scale" and (value <= 0).any():
                raise SystemDefinitionError(
                    f"LayoutChange: obstacle_scale must be > 0, got {self.obstacle_scale!r}"
                )

    def moved_obstacle(self, obstacle: ObstacleSpec) -> ObstacleSpec:
        """The box obstacle moved and resized about its centre (a ``coal.Box`` only)."""
        if not isinstance(obstacle.shape, coal.Box):
            raise SystemDefinitionError("LayoutChange: only a coal.Box obstacle can be resized")
        size = 2 * np.asarray(obstacle.shape.halfSide) * np.asarray(self.obstacle_scale)
        placement = pin.SE3(
            obstacle.placement.rotation,
            obstacle.placement.translation + np.asarray(self.obstacle_offset),
        )
        return ObstacleSpec(coal.Box(*size), placement)

    def moved_goal(self, goal: pin.SE3) -> pin.SE3:
        """The goal translated by :attr:`goal_offset`."""
        return pin.SE3(goal.rotation, goal.translation + np.asarray(self.goal_offset))

    def moved_via(self, via: pin.SE3) -> pin.SE3:
        """The via point translated by :attr:`via_offset`."""
        return pin.SE3(via.rotation, via.translation + np.asarray(self.via_offset))


def _paragraph(function: object) -> str:
    """The paragraph after a docstring's summary line: the scenario in words."""
    parts = (getattr(function, "__doc__", None) or "").split("\n\n")
    return " ".join(parts[1].split()) if len(parts) > 1 else ""


def _yaw(angle: float, x: float, y: float) -> pin.SE3:
    return pin.SE3(pin.utils.rotate("z", angle), np.array([x, y, 0.0]))


def _pa10_gains() -> ForceMotionGains:
    """The force-motion gains the scenarios suggest: ``kd`` from the PA10 rotor inertias.

    :meth:`ForceMotionGains.for_rotor_inertia` of :data:`coop.PA10_ARMATURE` at 1 ms, ratio
    0.5, the other gains at their defaults (docs/force_motion_controller.md).
    """
    return ForceMotionGains.for_rotor_inertia(PA10_ARMATURE)


def _paper_loop(max_iterations: int = 10000) -> dict:
    """The loop settings every scenario here shares.

    The paper's step and clearances, and fresh PA10 gains (so that no two scenarios share
    their arrays).
    """
    return {
        "dt": 1e-3,
        "max_iterations": max_iterations,
        "safety_distance": 0.01,
        "influence_distance": 0.05,
        "controller_gains": _pa10_gains(),
    }


def _shelf_scenario(
    name: str,
    system: CooperativeSystem,
    goal: pin.SE3,
    via: pin.SE3,
    contact_force: float,
    solver: str,
    description: str,
) -> Scenario:
    """A PA10 shelf problem (three_pa10, six_pa10): one via point, the shared settings."""
    return make_scenario(
        system,
        goal,
        (via,),
        contact_force=contact_force,
        name=name,
        solver=solver,
        **_paper_loop(),
        description=description,
    )


def pa10_planar_posture(horizontal: float, height: float) -> Array:
    """PA10 joints that put the probe horizontal with its tip at a reach and a height.

    The arm stays in its base's x-z plane (S1 = S3 = E2 = W2 = 0): S2, E1 and W1 solve the
    two-link problem of the upper arm and forearm for the wrist (W1) centre, elbow up, and W1
    levels the probe. The lengths are read from the packaged model.

    Args:
        horizontal: Distance of the tip from the base's z axis, along the base's x [m].
        height: Height of the tip above the base [m].

    Returns:
        Joint positions ``S1..W2`` [rad], shape (7,).

    Raises:
        SystemDefinitionError: The wrist centre is out of the arm's reach.
    """
    model, _ = load_pa10(armature=False)
    data = model.createData()
    pin.framesForwardKinematics(model, data, np.zeros(7))
    z = {n: data.oMi[model.getJointId(n)].translation[2] for n in ("S2", "E1", "W1")}
    tip = data.oMf[model.getFrameId("tip")].translation[2]
    upper, fore, probe = z["E1"] - z["S2"], z["W1"] - z["E1"], tip - z["W1"]
    wx, wz = horizontal - probe, height - z["S2"]
    cos_elbow = (wx * wx + wz * wz - upper**2 - fore**2) / (2 * upper * fore)
    if abs(cos_elbow) > 1:
        raise SystemDefinitionError(
            f"pa10_planar_posture: a tip {horizontal} m out and {height} m up is out of reach"
        )
    elbow = float(np.arccos(cos_elbow))
    shoulder = float(
        np.arctan2(wx, wz) - np.arctan2(fore * np.sin(elbow), upper + fore * np.cos(elbow))
    )
    return np.array([0.0, shoulder, 0.0, elbow, 0.0, np.pi / 2 - shoulder - elbow, 0.0])


def three_pa10(
    contact_force: float = 10.0,
    solver: str = "proxsuite",
    *,
    layout: LayoutChange | None = None,
) -> Scenario:
    """The paper's experiment: three PA10-7C arms pull a box out from under a shelf.

    A 0.35 x 0.40 x 0.30 m box of 3.0 kg (uniform) starts with its centre at
    (-0.075, 0, 0.50) m, its top 3 cm under a static shelf board (obstacle0, 0.60 x 0.44 x
    0.04 m, centred at (-0.30, 0, 0.70) m: edge at x = 0, underside at z = 0.68 m), 10 cm of
    it sticking out past the edge. The goal pulls it out and up to (0.215, 0, 0.60) m, 4 cm
    beyond the edge with its top above the board; a straight line there drags it through
    the edge. The via point (0.215, 0, 0.50) m slides it out first (top 3 cm under the
    board), then lifts it (4 cm from the edge): both segments are collision-free.

    Arms: arm0 based at (1.10, 0, 0) m facing -x presses the +x face at its centre; arm1 at
    (0.07, -1.0, 0) and arm2 at (0.07, 1.0, 0) m face +y and -y and press the -y and +y
    faces at their centres; preferred postures put each probe horizontal at the contact.
    Contacts are 3D point contacts ("point", 9 rows): three frictionless contacts, as the
    paper assumes, have normals in one horizontal plane here and could not hold the box
    against gravity at all; bilateral point contacts carry the weight tangentially. The
    whole system has nv = 27 (3 x 7 + 6) and nq = 28, and 18 dof once the 9 closure rows
    hold.

    Args:
        contact_force: Squeeze per contact [N].
        solver: hqp backend of the initial-configuration search.
        layout: Moves of the shelf, the goal and the via point (a campaign's variant);
            ``None``: the paper's layout above.

    Returns:
        The scenario.
    """
    half = np.array([0.175, 0.20, 0.15])
    start = np.array([-0.075, 0.0, 0.50])
    clearance_top, clearance_edge, lift = 0.03, 0.04, 0.10
    edge_x, board = 0.0, 0.04
    goal_x = edge_x + half[0] + clearance_edge
    shelf = ObstacleSpec(
        coal.Box(0.60, 2 * half[1] + 0.04, board),
        pin.SE3(
            np.eye(3),
            np.array([edge_x - 0.30, 0.0, start[2] + half[2] + clearance_top + board / 2]),
        ),
    )
    if layout is not None:
        shelf = layout.moved_obstacle(shelf)
    box = ObjectSpec("box", tuple(2 * half), 3.0, pin.SE3(np.eye(3), start))
    middle_x = 0.5 * (start[0] + goal_x)
    front_reach = 1.0  # arm0's base axis to its contact point, horizontally [m]
    side_base = 1.0  # |y| of the side arms' bases [m]
    side_posture = pa10_planar_posture(side_base - half[1], start[2])
    arms = [
        pa10_arm(
            _yaw(np.pi, start[0] + half[0] + front_reach, 0.0),
            pa10_planar_posture(front_reach, start[2]),
        ),
        pa10_arm(_yaw(np.pi / 2, middle_x, -side_base), side_posture),
        pa10_arm(_yaw(-np.pi / 2, middle_x, side_base), side_posture),
    ]
    contacts = [
        ContactSpec(0, (half[0], 0.0, 0.0), "point"),
        ContactSpec(1, (0.0, -half[1], 0.0), "point"),
        ContactSpec(2, (0.0, half[1], 0.0), "point"),
    ]
    system = build_system(arms, box, contacts, [shelf])
    goal = pin.SE3(np.eye(3), np.array([goal_x, 0.0, start[2] + lift]))
    via = pin.SE3(np.eye(3), np.array([goal_x, 0.0, start[2]]))
    if layout is not None:
        goal, via = layout.moved_goal(goal), layout.moved_via(via)
    return _shelf_scenario(
        "three_pa10", system, goal, via, contact_force, solver, _paragraph(three_pa10)
    )


def six_pa10(contact_force: float = 10.0, solver: str = "proxsuite") -> Scenario:
    """Six PA10-7C arms, three on each long side, pull a long box out from under a shelf.

    A 0.80 x 0.40 x 0.30 m box of 6.0 kg (uniform) starts with its centre at
    (-0.25, 0, 0.50) m, its top 3 cm under a static shelf board (obstacle0, 0.60 x 0.44 x
    0.04 m, centred at (-0.75, 0, 0.70) m: edge at x = -0.45 m, underside at z = 0.68 m),
    its last 20 cm under the board. The goal pulls it out and up to (-0.01, 0, 0.60) m, its
    -x face 4 cm beyond the edge with its top above the board; a straight line there drags
    it through the edge. The via point (-0.01, 0, 0.50) m slides it out first (top 3 cm
    under the board), then lifts it: both segments are collision-free.

    Arms: arm0-arm2 based at y = -1.0 m and arm3-arm5 at y = +1.0 m, facing +y and -y, at
    x = -0.43, -0.13 and 0.17 m (the box's path middle plus -0.30, 0 and 0.30 m); each
    presses the -y or +y face at x = -0.30, 0 or 0.30 m from the box's centre with a 3D
    point contact ("point", 18 rows in all); preferred postures put each probe horizontal at
    the contact, 0.30 m from its neighbours (link capsules of radius <= 0.06 m, bases 0.115
    m). The whole system has nv = 48 (6 x 7 + 6) and nq = 49.

    Args:
        contact_force: Squeeze per contact [N].
        solver: hqp backend of the initial-configuration search.

    Returns:
        The scenario.
    """
    half = np.array([0.40, 0.20, 0.15])
    start = np.array([-0.25, 0.0, 0.50])
    clearance_top, clearance_edge, lift, under = 0.03, 0.04, 0.10, 0.20
    board = 0.04
    edge_x = start[0] - half[0] + under
    goal_x = edge_x + half[0] + clearance_edge
    shelf = ObstacleSpec(
        coal.Box(0.60, 2 * half[1] + 0.04, board),
        pin.SE3(
            np.eye(3),
            np.array([edge_x - 0.30, 0.0, start[2] + half[2] + clearance_top + board / 2]),
        ),
    )
    box = ObjectSpec("box", tuple(2 * half), 6.0, pin.SE3(np.eye(3), start))
    middle_x = 0.5 * (start[0] + goal_x)
    side_base = 1.0  # |y| of the bases [m]
    spacing = 0.30  # along x between neighbouring contacts and bases [m]
    posture = pa10_planar_posture(side_base - half[1], start[2])
    offsets = (-spacing, 0.0, spacing)
    arms = [pa10_arm(_yaw(np.pi / 2, middle_x + dx, -side_base), posture) for dx in offsets]
    arms += [pa10_arm(_yaw(-np.pi / 2, middle_x + dx, side_base), posture) for dx in offsets]
    contacts = [ContactSpec(k, (dx, -half[1], 0.0), "point") for k, dx in enumerate(offsets)]
    contacts += [
        ContactSpec(3 + k, (dx, half[1], 0.0), "point") for k, dx in enumerate(offsets)
    ]
    system = build_system(arms, box, contacts, [shelf])
    goal = pin.SE3(np.eye(3), np.array([goal_x, 0.0, start[2] + lift]))
    via = pin.SE3(np.eye(3), np.array([goal_x, 0.0, start[2]]))
    return _shelf_scenario(
        "six_pa10", system, goal, via, contact_force, solver, _paragraph(six_pa10)
    )


def two_panda(
    contact_force: float = 10.0,
    solver: str = "proxsuite",
    *,
    layout: LayoutChange | None = None,
) -> Scenario:
    """Two Franka Panda arms (example-robot-data) lift a box over a low wall.

    A 0.25 x 0.30 x 0.20 m box of 1.5 kg starts at (-0.20, 0, 0.50) m, 5.5 cm from a wall
    (obstacle0, 0.04 x 0.20 x 0.43 m standing on the floor at x = 0) whose top is 3 cm above
    the box's underside; the goal (0.20, 0, 0.50) m is the mirror place on the other side, so
    a straight line goes through the wall. The via point (0, 0, 0.70) m passes over it.

    The arms stand at (0, -0.6, 0) and (0, 0.6, 0) m facing each other and grasp the -y and
    +y faces at their centres with rigid 6D grasps (12 rows; two point contacts would leave
    the box free to spin about the line through them). Fingers are locked closed; the tips
    are the fingertips. Preferred postures are the grasp solved with the box at the middle of
    its path, from the Panda's "default" posture. nv = 20 (2 x 7 + 6).

    The suggested controller gains are the PA10's (``kd`` from the PA10 rotor inertias), not
    gains derived for the Panda: its example-robot-data model has no rotor inertias (zero
    armature), from which :meth:`coop.ForceMotionGains.for_rotor_inertia` would derive them.
    They are the gains every two_panda result so far was produced with.

    Args:
        contact_force: Squeeze per contact [N].
        solver: hqp backend of the initial-configuration search.
        layout: Moves of the wall, the goal and the via point (a campaign's variant);
            ``None``: the layout above.

    Returns:
        The scenario.
    """
    half = np.array([0.125, 0.15, 0.10])
    start = np.array([-0.20, 0.0, 0.50])
    wall = ObstacleSpec(coal.Box(0.04, 0.20, 0.43), pin.SE3(np.eye(3), np.array([0, 0, 0.215])))
    via = pin.SE3(np.eye(3), np.array([0.0, 0.0, 0.70]))
    goal = pin.SE3(np.eye(3), np.array([0.20, 0.0, 0.50]))
    if layout is not None:
        wall = layout.moved_obstacle(wall)
        goal, via = layout.moved_goal(goal), layout.moved_via(via)
    contacts = [
        ContactSpec(0, (0.0, -half[1], 0.0), "rigid"),
        ContactSpec(1, (0.0, half[1], 0.0), "rigid"),
    ]
    bases = [_yaw(np.pi / 2, 0.0, -0.6), _yaw(-np.pi / 2, 0.0, 0.6)]

    def make(arms: list[ArmSpec], placement: pin.SE3) -> CooperativeSystem:
        box = ObjectSpec("box", tuple(2 * half), 1.5, placement)
        return build_system(arms, box, contacts, [wall])

    # Preferred postures: the grasp with the box halfway up its path, which keeps the
    # arms away from their limits at both ends.
    middle = pin.SE3(np.eye(3), 0.5 * (start + via.translation))
    arms = [panda_arm(base) for base in bases]
    probe = make(arms, middle)
    q_middle = solve_initial_configuration(probe, solver=solver)
    arms = [
        replace(spec, q_ref=tuple(q_middle[info.q_indices]))
        for spec, info in zip(arms, probe.arms, strict=True)
    ]
    system = make(arms, pin.SE3(np.eye(3), start))
    return make_scenario(
        system,
        goal,
        (via,),
        contact_force=contact_force,
        name="two_panda",
        solver=solver,
        **_paper_loop(),
        description=_paragraph(two_panda),
    )


def pa10_wall(contact_force: float = 20.0, solver: str = "proxsuite") -> Scenario:
    """One PA10-7C pressing its probe tip on a rigid wall, free to slide along it.

    The arm stands at the origin facing +x; the wall (obstacle0, 0.05 x 1.20 x 1.00 m,
    centred at (0.80, 0, 0.50) m) has its face at x = 0.775 m. The contact is frictionless
    (1 row) at (0.775, 0, 0.50) m with outward normal -x, on a frame fixed to the world; the
    tip may slide along the face, and ``tangent`` is world +y. There is no object.

    Args:
        contact_force: Normal force the tip presses with [N].
        solver: hqp backend of the initial-configuration search.

    Returns:
        The scenario (``object_goal`` is ``None``).
    """
    face_x, height = 0.775, 0.50
    wall = ObstacleSpec(
        coal.Box(0.05, 1.20, 1.00), pin.SE3(np.eye(3), np.array([face_x + 0.025, 0.0, 0.50]))
    )
    arm = pa10_arm(_yaw(0.0, 0.0, 0.0), pa10_planar_posture(face_x, height))
    contact = ContactSpec(
        0, (-0.025, 0.0, height - 0.50), "frictionless", surface="obstacle0"
    )
    system = build_system([arm], None, [contact], [wall])
    return make_scenario(
        system,
        None,
        contact_force=contact_force,
        name="pa10_wall",
        solver=solver,
        **_paper_loop(max_iterations=5000),
        tangent=np.array([0.0, 1.0, 0.0]),
        description=_paragraph(pa10_wall),
    )
