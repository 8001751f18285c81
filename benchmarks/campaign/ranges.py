"""The ranges variants are drawn from: :class:`VariantRanges`, validated, TOML override.

Every field is a closed interval ``(min, max)``; a variant draws each one uniformly
(integers for ``wrench_pulse_count``). ``min == max`` fixes a value.
``VariantRanges.from_toml(path)`` reads a TOML file of ``name = [min, max]`` lines (top
level, or under a ``[ranges]`` table) over the defaults; unknown names, a pair that is not
two numbers, ``min > max`` and values out of a field's domain (a mass factor <= 0, a
negative friction...) raise :class:`RangesError` naming the field, before anything runs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from pathlib import Path

import tomllib

Pair = tuple[float, float]


class RangesError(ValueError):
    """A range of :class:`VariantRanges` is not valid (the message names it)."""


@dataclass(frozen=True)
class VariantRanges:
    """What a campaign varies, and over what; the defaults are the documented campaign.

    Offsets are added to the scenario's nominal values (world frame); factors multiply
    them. The obstacle is the scenario's box obstacle (three_pa10's shelf, two_panda's
    wall); a variant whose obstacle comes within the safety distance of the start, or
    whose goal or via point cannot be grasped (no contact-closing, collision-free arm
    configuration there), is recorded as ``invalid`` with the reason.

    Attributes:
        obstacle_offset_x: Obstacle centre, x offset [m].
        obstacle_offset_y: Obstacle centre, y offset [m].
        obstacle_offset_z: Obstacle centre, z offset [m].
        obstacle_scale_x: Factor on the obstacle's x side length, > 0.
        obstacle_scale_y: Factor on its y side length, > 0.
        obstacle_scale_z: Factor on its z side length (three_pa10: the board thickness),
            > 0.
        goal_offset_x: Goal position, x offset [m].
        goal_offset_y: Goal position, y offset [m].
        goal_offset_z: Goal position, z offset [m].
        via_offset_x: Via point, x offset [m].
        via_offset_y: Via point, y offset [m].
        via_offset_z: Via point, z offset [m].
        object_mass_factor: The object's mass in the plant over the nominal mass the force
            reference uses (+-30%), > 0.
        object_inertia_factor: Its rotational inertia in the plant over the nominal, > 0.
        viscous_friction: Unmodelled viscous joint friction [N m s/rad], >= 0.
        coulomb_friction: Unmodelled Coulomb joint friction [N m], >= 0.
        force_noise_std: Noise on the measured contact forces (std per row) [N], >= 0.
        torque_limit_factor: Factor on every joint's effort limit, > 0.
        wrench_pulse_count: Number of external wrench pulses on the object, integers >= 0.
        wrench_pulse_start: Start time of a pulse after the start of the hold [s], >= 0.
        wrench_pulse_duration: Length of a pulse [s], > 0.
        wrench_pulse_force: Magnitude of a pulse's force (random direction) [N], >= 0.
        wrench_pulse_torque: Magnitude of a pulse's torque (random direction) [N m], >= 0.
        friction_coefficient: Coulomb friction coefficient of the contacts on a frictional
            plant (drawn always, used with ``--contacts friction``), > 0.
    """

    obstacle_offset_x: Pair = (-0.03, 0.03)
    obstacle_offset_y: Pair = (-0.03, 0.03)
    obstacle_offset_z: Pair = (-0.01, 0.02)
    obstacle_scale_x: Pair = (0.8, 1.2)
    obstacle_scale_y: Pair = (0.9, 1.2)
    obstacle_scale_z: Pair = (0.75, 1.5)
    goal_offset_x: Pair = (-0.02, 0.05)
    goal_offset_y: Pair = (-0.05, 0.05)
    goal_offset_z: Pair = (-0.02, 0.05)
    via_offset_x: Pair = (-0.01, 0.03)
    via_offset_y: Pair = (-0.03, 0.03)
    via_offset_z: Pair = (-0.01, 0.01)
    object_mass_factor: Pair = (0.7, 1.3)
    object_inertia_factor: Pair = (0.7, 1.3)
    viscous_friction: Pair = (0.0, 2.0)
    coulomb_friction: Pair = (0.0, 1.0)
    force_noise_std: Pair = (0.0, 0.5)
    torque_limit_factor: Pair = (0.5, 1.0)
    wrench_pulse_count: Pair = (0, 2)
    wrench_pulse_start: Pair = (0.5, 6.0)
    wrench_pulse_duration: Pair = (0.05, 0.3)
    wrench_pulse_force: Pair = (0.0, 10.0)
    wrench_pulse_torque: Pair = (0.0, 1.0)
    friction_coefficient: Pair = (0.4, 1.0)

    def __post_init__(self) -> None:
        for field in fields(self):
            pair = _checked_pair(field.name, getattr(self, field.name))
            object.__setattr__(self, field.name, pair)

    @classmethod
    def from_toml(cls, path: str | Path) -> VariantRanges:
        """The defaults overridden by a TOML file of ``name = [min, max]``.

        Raises:
            RangesError: The file cannot be read or parsed, an unknown name, or a bad range.
        """
        try:
            with open(path, "rb") as handle:
                table = tomllib.load(handle)
        except (OSError, tomllib.TOMLDecodeError) as error:
            raise RangesError(f"--ranges {path}: cannot read it: {error}") from None
        if set(table) == {"ranges"} and isinstance(table["ranges"], dict):
            table = table["ranges"]
        try:
            return cls.from_mapping(table)
        except RangesError as error:
            raise RangesError(f"--ranges {path}: {error}") from None

    @classmethod
    def from_mapping(cls, values: dict) -> VariantRanges:
        """The defaults overridden by ``{name: (min, max)}``.

        Raises:
            RangesError: An unknown name or a bad range.
        """
        known = [field.name for field in fields(cls)]
        unknown = sorted(set(values) - set(known))
        if unknown:
            raise RangesError(f"unknown range name(s) {unknown}; the names are {known}")
        return cls(**{name: tuple(value) if isinstance(value, list) else value
                      for name, value in values.items()})

    def as_dict(self) -> dict[str, list[float]]:
        """``{name: [min, max]}`` (JSON-ready)."""
        return {field.name: list(getattr(self, field.name)) for field in fields(self)}


_POSITIVE = {
    "obstacle_scale_x",
    "obstacle_scale_y",
    "obstacle_scale_z",
    "object_mass_factor",
    "object_inertia_factor",
    "torque_limit_factor",
    "wrench_pulse_duration",
    "friction_coefficient",
}
"""Ranges whose values must be > 0 (the others that are not offsets must be >= 0)."""

_OFFSETS = {
    f"{what}_offset_{axis}" for what in ("obstacle", "goal", "via") for axis in "xyz"
}


def _checked_pair(name: str, value: object) -> Pair:
    """``value`` as ``(min, max)`` of finite reals within the domain of ``name``."""
    if not (isinstance(value, tuple | list) and len(value) == 2):
        raise RangesError(f"{name} must be [min, max], got {value!r}")
    low, high = value
    for bound in (low, high):
        if isinstance(bound, bool) or not isinstance(bound, int | float) or not math.isfinite(
            bound
        ):
            raise RangesError(f"{name} must be two finite numbers [min, max], got {value!r}")
    if low > high:
        raise RangesError(f"{name}: min {low} > max {high}")
    if name in _POSITIVE and low <= 0:
        raise RangesError(f"{name} must be > 0, got min {low}")
    if name not in _POSITIVE and name not in _OFFSETS and low < 0:
        raise RangesError(f"{name} must be >= 0, got min {low}")
    if name == "wrench_pulse_count":
        if not (float(low).is_integer() and float(high).is_integer()):
            raise RangesError(f"wrench_pulse_count must be integers, got {value!r}")
        return int(low), int(high)
    return float(low), float(high)
