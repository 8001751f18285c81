"""What both planners are run with: :class:`PlannerSettings`, checked once at construction.

The plant and its contacts are settings too (issue 9): ``plant="own"`` is the project's Eq. 12
(:class:`coop.Simulator`, bilateral contacts), ``plant="mujoco"`` a MuJoCo model of the same
system (:class:`coop.MujocoPlant`) with bilateral equalities (``contacts="bilateral"``) or real
frictional tips (``contacts="friction"``, Coulomb ``friction_coefficient``). The contacts
choose the defaults of what the planners do with them:

* the force reference (``force_reference``): on bilateral contacts ``"squeeze"``, the
  scenario's squeeze plus the minimum-norm load share (:func:`coop.internal_contact_forces`,
  :func:`coop.load_contact_forces`), the reference every result before issue 9 was made with;
  bilateral contacts can pull and have no cone, and the same reference on the own and the
  MuJoCo plant keeps the two comparable. On frictional contacts ``"grasp_optimization"``
  (:class:`coop.GraspForceOptimizer` at every state, design ``grasp_forces``): the squeeze
  reference needs ``|f_t| / f_n = 1.55`` at three_pa10's side contacts, outside any real
  cone of ``mu = 0.8``;
* the tilt rows (``lock_tilt``, on by default on frictional contacts): the planner also
  holds each sphere tip's rotation about its face's two tangents (:class:`TipTiltTask`,
  :mod:`coop.planning.tilt`, which says why).

The friction coefficient is also the cone every run's contact forces are measured against
(:func:`coop.compute_metrics`), on bilateral contacts too: there it tells what a real contact
of that coefficient would have needed.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, replace

import numpy as np

import hqp
from coop._checks import is_count, is_finite_real, is_positive
from coop.control.force_motion import ForceMotionGains
from coop.dynamics.disturbances import PlantDisturbances
from coop.dynamics.mujoco.options import MujocoOptions
from coop.exceptions import ContactForceError, PlannerError
from coop.model.grasp_cones import GraspForceSettings
from coop.planning.scenario import Scenario

PLANTS = ("own", "mujoco")
"""The plants both planners can drive."""

CONTACT_MODELS = ("bilateral", "friction")
"""How the plant's contacts act: equalities that hold in every direction, or real tips."""

FORCE_REFERENCES = ("squeeze", "grasp_optimization")
"""The planners' desired contact forces (see the module docstring)."""

DESIGN_FRICTION_FRACTION = 0.625
"""Default ``mu_design / mu`` of the grasp-force design: 0.5 at ``mu = 0.8``. The remaining
``(mu - mu_design) f_n`` is the margin the controllers' force errors may use."""

DESIGN_MIN_NORMAL_FORCE = 5.0
"""Default ``f_min`` of the grasp-force design [N]. Along three_pa10's run on the frictional
MuJoCo plant the measured normal force dips up to 2 N below the reference (the controllers'
force error), so 5 N keeps every tip pressing with about 3 N."""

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
        plant: ``"own"`` (Eq. 12, :class:`coop.Simulator`) or ``"mujoco"``
            (:class:`coop.MujocoPlant`).
        contacts: ``"bilateral"`` or ``"friction"`` (MuJoCo only: the own plant's contacts
            are Eq. 12's bilateral ones).
        friction_coefficient: Coulomb ``mu`` of frictional contacts [-], finite and > 0; on
            any plant, the cone the metrics measure the contact forces against.
        force_reference: ``"squeeze"`` or ``"grasp_optimization"``; ``None``: squeeze on
            bilateral contacts, grasp optimisation on frictional ones (module docstring).
        grasp_forces: The grasp-force design; ``None``: ``mu_design`` =
            :data:`DESIGN_FRICTION_FRACTION` ``* friction_coefficient``, ``f_min`` =
            :data:`DESIGN_MIN_NORMAL_FORCE`. Its ``mu_design`` must be below
            ``friction_coefficient``.
        lock_tilt: Hold the sphere tips' tilt in the contact level (:mod:`coop.planning.tilt`);
            ``None``: on frictional contacts only.
        mujoco: The MuJoCo model's other options (cone, tip radius, solver...); ``None``:
            :class:`coop.MujocoOptions` defaults. Its ``contacts`` and
            ``friction_coefficient`` are replaced by these settings'.
        disturbances: How the plant departs from the planner's model (object mass and
            inertia, joint friction, torque limits, force-sensor noise, wrench pulses);
            ``None``: the plant is the model.
        load_filter_time: Time constant [s], finite and > 0, of the first-order filter
            through which the force reference learns the object's load from the measured
            contact forces (:class:`coop.LoadEstimator`): ``lambda_d`` then balances the
            nominal model's wrench plus the filtered difference between the wrench the
            measured forces exert on the object and that nominal wrench, so that it stays
            reachable when the object's mass or inertia is not the model's
            (docs/real_contacts.md, "A load the model does not know"). ``None`` (the
            default): the nominal model's wrench alone, as the paper.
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
    plant: str = "own"
    contacts: str = "bilateral"
    friction_coefficient: float = 0.8
    force_reference: str | None = None
    grasp_forces: GraspForceSettings | None = None
    lock_tilt: bool | None = None
    mujoco: MujocoOptions | None = None
    disturbances: PlantDisturbances | None = None
    load_filter_time: float | None = None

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
        if self.disturbances is not None and not isinstance(
            self.disturbances, PlantDisturbances
        ):
            yield f"disturbances must be a PlantDisturbances or None, got {self.disturbances!r}"
        tolerance = self.via_tolerance
        pair = isinstance(tolerance, tuple | list | np.ndarray) and len(tolerance) == 2
        if not (pair and all(is_positive(value) for value in tolerance)):
            yield (
                "via_tolerance must be (position > 0 [m], orientation > 0 [rad]), "
                f"got {tolerance!r}"
            )
        if self.load_filter_time is not None and not is_positive(self.load_filter_time):
            yield (
                "load_filter_time must be finite and > 0 [s] or None, got "
                f"{self.load_filter_time!r}"
            )
        yield from self._plant_problems()

    def _plant_problems(self) -> Iterator[str]:
        """The messages of the plant and contact options."""
        if self.plant not in PLANTS:
            yield f"plant={self.plant!r} is not one of {list(PLANTS)}"
        if self.contacts not in CONTACT_MODELS:
            yield f"contacts={self.contacts!r} is not one of {list(CONTACT_MODELS)}"
        elif self.contacts == "friction" and self.plant == "own":
            yield (
                "contacts='friction' needs plant='mujoco' (the own plant solves Eq. 12, whose "
                "contacts are bilateral)"
            )
        if self.plant == "mujoco" and self.integrator != "semi_implicit_euler":
            yield (
                f"integrator={self.integrator!r} is the own plant's; the MuJoCo plant steps "
                "with MuJoCo's semi-implicit Euler (integrator='semi_implicit_euler')"
            )
        if not is_positive(self.friction_coefficient):
            yield f"friction_coefficient must be finite and > 0, got {self.friction_coefficient!r}"
        if self.force_reference is not None and self.force_reference not in FORCE_REFERENCES:
            yield (
                f"force_reference={self.force_reference!r} is not one of "
                f"{list(FORCE_REFERENCES)} (or None)"
            )
        if self.grasp_forces is not None:
            if not isinstance(self.grasp_forces, GraspForceSettings):
                yield f"grasp_forces must be a coop.GraspForceSettings, got {self.grasp_forces!r}"
            elif is_positive(self.friction_coefficient):
                try:
                    self.grasp_forces.check_against(self.friction_coefficient)
                except ContactForceError as error:
                    yield str(error)
        if self.lock_tilt is not None and not isinstance(self.lock_tilt, bool):
            yield f"lock_tilt must be True, False or None, got {self.lock_tilt!r}"
        if self.mujoco is not None and not isinstance(self.mujoco, MujocoOptions):
            yield f"mujoco must be a coop.MujocoOptions, got {self.mujoco!r}"

    @property
    def grasp_design(self) -> GraspForceSettings:
        """The grasp-force design: :attr:`grasp_forces`, or the default for the coefficient."""
        if self.grasp_forces is not None:
            return self.grasp_forces
        return GraspForceSettings(
            mu_design=DESIGN_FRICTION_FRACTION * self.friction_coefficient,
            f_min=DESIGN_MIN_NORMAL_FORCE,
        )

    @property
    def mujoco_options(self) -> MujocoOptions:
        """The MuJoCo model's options, with these settings' contacts and coefficient."""
        options = MujocoOptions() if self.mujoco is None else self.mujoco
        return replace(
            options, contacts=self.contacts, friction_coefficient=self.friction_coefficient
        )

    def resolved(self, scenario: Scenario) -> PlannerSettings:
        """These settings with the scenario's suggestions filled in.

        The force reference and the tilt rows get their defaults for the contacts (module
        docstring); a system without an object has no grasp to optimise, so its default
        reference is the squeeze.

        Raises:
            PlannerError: The resolved safety distance is not below the influence distance,
                or ``force_reference="grasp_optimization"`` or ``load_filter_time`` on a
                system without an object.
        """
        def pick(value, suggestion):
            return suggestion if value is None else value

        values = {
            "dt": pick(self.dt, scenario.dt),
            "max_iterations": pick(self.max_iterations, scenario.max_iterations),
            "safety_distance": pick(self.safety_distance, scenario.safety_distance),
            "influence_distance": pick(self.influence_distance, scenario.influence_distance),
            "controller_gains": pick(self.controller_gains, scenario.controller_gains),
            "force_reference": pick(self.force_reference, self._default_reference(scenario)),
            "lock_tilt": pick(self.lock_tilt, self.contacts == "friction"),
        }
        if values["force_reference"] == "grasp_optimization" and scenario.system.object is None:
            raise PlannerError(
                f"PlannerSettings: force_reference='grasp_optimization' balances an object; "
                f"scenario {scenario.name!r} has none (use 'squeeze')"
            )
        if self.load_filter_time is not None and scenario.system.object is None:
            raise PlannerError(
                f"PlannerSettings: load_filter_time estimates an object's load; scenario "
                f"{scenario.name!r} has none (leave it None)"
            )
        if values["safety_distance"] >= values["influence_distance"]:
            raise PlannerError(
                f"PlannerSettings: safety_distance {values['safety_distance']} m must be below "
                f"influence_distance {values['influence_distance']} m"
            )
        return PlannerSettings(**{**self.__dict__, **values})

    def _default_reference(self, scenario: Scenario) -> str:
        """Grasp optimisation on frictional contacts with an object, else the squeeze."""
        frictional = self.contacts == "friction" and scenario.system.object is not None
        return "grasp_optimization" if frictional else "squeeze"
