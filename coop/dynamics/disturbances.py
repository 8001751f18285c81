r"""What the plant has that the planner's model does not: :class:`PlantDisturbances`.

A campaign (``python -m benchmarks.campaign``) runs the planners against a plant that
differs from their model. Every field's default leaves the plant exactly the model the
planner uses (a run with ``PlantDisturbances()`` is bit-identical to one without):

* the object's mass and rotational inertia in the plant, as factors of the nominal values
  the force reference uses (:func:`plant_model`);
* unmodelled joint friction on every actuated joint, viscous and Coulomb:
  :math:`\tau_f = -b\,\dot q - c \tanh(\dot q / \dot q_c)` (:func:`joint_friction_torque`);
* scaled torque limits (a factor on each joint's effort limit);
* Gaussian noise on the contact forces the controllers read (the force sensor), drawn from
  its own seeded generator;
* external wrench pulses on the object (:class:`WrenchPulse`), world frame, at the object's
  frame origin.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from coop._checks import is_count, is_finite_real, is_positive
from coop.exceptions import DynamicsError

Array = npt.NDArray[np.float64]

COULOMB_VELOCITY = 0.05
"""Joint speed at which the smoothed Coulomb friction reaches tanh(1) of its level [rad/s]."""


@dataclass(frozen=True)
class WrenchPulse:
    """A constant external wrench on the object over a time window.

    Attributes:
        start: Start time [s], counted from the start of the run's grasp hold (the
            closed loop's reset), >= 0.
        duration: Length of the pulse [s], > 0.
        force: Force in the world frame [N], 3 values.
        torque: Torque in the world frame about the object's frame origin [N m], 3 values.
    """

    start: float
    duration: float
    force: tuple[float, float, float] = (0.0, 0.0, 0.0)
    torque: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if not (is_finite_real(self.start) and self.start >= 0):
            raise DynamicsError(f"WrenchPulse: start must be >= 0 [s], got {self.start!r}")
        if not is_positive(self.duration):
            raise DynamicsError(f"WrenchPulse: duration must be > 0 [s], got {self.duration!r}")
        for name in ("force", "torque"):
            value = np.asarray(getattr(self, name), dtype=float)
            if value.shape != (3,) or not np.isfinite(value).all():
                raise DynamicsError(
                    f"WrenchPulse: {name} must be 3 finite values, got {getattr(self, name)!r}"
                )
            object.__setattr__(self, name, tuple(float(x) for x in value))

    def active(self, time: float) -> bool:
        """Whether the pulse acts at ``time`` [s] (``start <= time < start + duration``)."""
        return self.start <= time < self.start + self.duration


@dataclass(frozen=True)
class PlantDisturbances:
    """How the plant departs from the planner's model; the defaults change nothing.

    Attributes:
        object_mass_factor: The object's mass in the plant over the nominal one, > 0.
        object_inertia_factor: Its rotational inertia (about its centre of mass) in the
            plant over the nominal one, > 0.
        viscous_friction: Viscous friction ``b`` of every actuated joint [N m s/rad], >= 0.
        coulomb_friction: Coulomb friction level ``c`` of every actuated joint [N m], >= 0
            (smoothed over :data:`COULOMB_VELOCITY`).
        torque_limit_factor: Each actuated joint's effort limit in the plant over its model
            value, > 0.
        force_noise_std: Standard deviation of the Gaussian noise added to every contact
            force row the controllers read [N or N m], >= 0.
        noise_seed: Seed of the noise generator (re-seeded at every closed-loop reset, so
            both methods of one variant read the same noise sequence).
        wrench_pulses: External wrenches on the object.
    """

    object_mass_factor: float = 1.0
    object_inertia_factor: float = 1.0
    viscous_friction: float = 0.0
    coulomb_friction: float = 0.0
    torque_limit_factor: float = 1.0
    force_noise_std: float = 0.0
    noise_seed: int = 0
    wrench_pulses: tuple[WrenchPulse, ...] = ()

    def __post_init__(self) -> None:
        for name in ("object_mass_factor", "object_inertia_factor", "torque_limit_factor"):
            if not is_positive(getattr(self, name)):
                raise DynamicsError(
                    f"PlantDisturbances: {name} must be > 0, got {getattr(self, name)!r}"
                )
        for name in ("viscous_friction", "coulomb_friction", "force_noise_std"):
            value = getattr(self, name)
            if not (is_finite_real(value) and value >= 0):
                raise DynamicsError(f"PlantDisturbances: {name} must be >= 0, got {value!r}")
        if not is_count(self.noise_seed, minimum=0):
            raise DynamicsError(
                f"PlantDisturbances: noise_seed must be an integer >= 0, got {self.noise_seed!r}"
            )
        pulses = tuple(self.wrench_pulses)
        if not all(isinstance(p, WrenchPulse) for p in pulses):
            raise DynamicsError(
                f"PlantDisturbances: wrench_pulses must be WrenchPulse objects, got {pulses!r}"
            )
        object.__setattr__(self, "wrench_pulses", pulses)

    @property
    def changes_model(self) -> bool:
        """Whether the plant's object differs from the model's."""
        return self.object_mass_factor != 1.0 or self.object_inertia_factor != 1.0

    @property
    def has_friction(self) -> bool:
        """Whether any joint friction acts."""
        return self.viscous_friction > 0.0 or self.coulomb_friction > 0.0


def plant_model(
    model: pin.Model, object_joint: int, mass_factor: float, inertia_factor: float
) -> pin.Model:
    """A copy of ``model`` whose object body has another mass and rotational inertia.

    The centre of mass stays where it is; the rotational inertia about it is scaled by
    ``inertia_factor`` (independently of the mass, as a different mass distribution).

    Args:
        model: The planner's model (not modified).
        object_joint: Index of the object's free-flyer joint in ``model``.
        mass_factor: Plant mass over nominal, > 0.
        inertia_factor: Plant rotational inertia over nominal, > 0.

    Returns:
        The plant's model.

    Raises:
        DynamicsError: A factor not > 0 or a joint index out of range.
    """
    if not (is_positive(mass_factor) and is_positive(inertia_factor)):
        raise DynamicsError(
            f"plant_model: mass_factor and inertia_factor must be > 0, got {mass_factor!r}, "
            f"{inertia_factor!r}"
        )
    if not (isinstance(object_joint, int | np.integer) and 0 < object_joint < model.njoints):
        raise DynamicsError(
            f"plant_model: object_joint must be a joint index in [1, {model.njoints}), "
            f"got {object_joint!r}"
        )
    plant = model.copy()
    nominal = model.inertias[int(object_joint)]
    plant.inertias[int(object_joint)] = pin.Inertia(
        nominal.mass * mass_factor,
        nominal.lever.copy(),
        nominal.inertia * inertia_factor,
    )
    return plant


def joint_friction_torque(v: Array, viscous: Array, coulomb: Array) -> Array:
    r"""Friction torques :math:`-b\,v - c\tanh(v / \dot q_c)`, per coordinate.

    Args:
        v: Velocities, shape (n,) [rad/s].
        viscous: ``b`` per coordinate, shape (n,) [N m s/rad].
        coulomb: ``c`` per coordinate, shape (n,) [N m].

    Returns:
        The torques, shape (n,) [N m] (opposing ``v``).
    """
    return -viscous * v - coulomb * np.tanh(v / COULOMB_VELOCITY)


def object_wrench_force(
    quaternion_xyzw: Array, force: npt.ArrayLike, torque: npt.ArrayLike
) -> Array:
    """The free-flyer's generalized force of a world-frame wrench at its frame origin.

    pinocchio's free-flyer velocity is LOCAL (linear then angular, in the body frame), so
    its generalized force is the wrench expressed in the body frame: ``(R^T f, R^T m)``.

    Args:
        quaternion_xyzw: The object's orientation, shape (4,).
        force: World force [N], shape (3,).
        torque: World torque about the object's frame origin [N m], shape (3,).

    Returns:
        The 6 generalized force entries.
    """
    x, y, z, w = (float(c) for c in quaternion_xyzw)
    rotation = pin.Quaternion(w, x, y, z).normalized().matrix()
    out = np.empty(6)
    out[:3] = rotation.T @ np.asarray(force, dtype=float)
    out[3:] = rotation.T @ np.asarray(torque, dtype=float)
    return out


def pulse_wrench(pulses: tuple[WrenchPulse, ...], time: float) -> tuple[Array, Array] | None:
    """The sum of the pulses acting at ``time`` as ``(force, torque)``, or ``None``."""
    acting = [p for p in pulses if p.active(time)]
    if not acting:
        return None
    force = np.sum([p.force for p in acting], axis=0)
    torque = np.sum([p.torque for p in acting], axis=0)
    return force, torque

