"""Variants: drawn from ``(seed, index)`` alone, built into a scenario and a disturbed plant.

:func:`draw_variant` uses its own ``numpy.random.Generator`` seeded by
``SeedSequence([seed, index])`` (never global state), so a variant is the same on any
machine, engine or worker, whatever else ran before. :func:`build_variant` turns its
parameters into the scenario the planners get (obstacle, goal and via point moved) and the
:class:`coop.PlantDisturbances` the plant gets; a variant that cannot be built raises
:class:`InvalidVariant` with the reason (the campaign records it, it does not stop).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
import pinocchio as pin

from benchmarks.campaign.ranges import VariantRanges
from coop import (
    CoopError,
    LayoutChange,
    PlantDisturbances,
    Scenario,
    WrenchPulse,
    solve_initial_configuration,
    three_pa10,
    two_panda,
)

SCENARIOS = {"three_pa10": three_pa10, "two_panda": two_panda}
"""The scenarios a campaign can vary."""

_PULSE_FIELDS = (
    "wrench_pulse_count",
    "wrench_pulse_start",
    "wrench_pulse_duration",
    "wrench_pulse_force",
    "wrench_pulse_torque",
)


class InvalidVariant(Exception):
    """A variant that cannot be built (the message is the reason recorded)."""


@dataclass(frozen=True)
class Variant:
    """One drawn problem.

    Attributes:
        index: Its index in the campaign.
        seed: The campaign's seed.
        params: The drawn values (JSON-ready): every scalar range by name, plus
            ``noise_seed`` and ``wrench_pulses`` (a list of ``{start, duration, force,
            torque}``).
    """

    index: int
    seed: int
    params: dict


def draw_variant(ranges: VariantRanges, seed: int, index: int) -> Variant:
    """The variant ``index`` of the campaign seeded ``seed``.

    Args:
        ranges: What to draw from.
        seed: Campaign seed, an integer >= 0.
        index: Variant index, an integer >= 0.

    Returns:
        The variant; the same for the same arguments, in any process.

    Raises:
        ValueError: A negative or non-integer seed or index.
    """
    for name, value in (("seed", seed), ("index", index)):
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 0:
            raise ValueError(f"draw_variant: {name} must be an integer >= 0, got {value!r}")
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(index)]))
    params: dict = {}
    for field in fields(ranges):
        if field.name in _PULSE_FIELDS:
            continue
        low, high = getattr(ranges, field.name)
        params[field.name] = float(rng.uniform(low, high))
    params["noise_seed"] = int(rng.integers(2**31))
    low, high = ranges.wrench_pulse_count
    pulses = []
    for _ in range(int(rng.integers(low, high + 1))):
        start = float(rng.uniform(*ranges.wrench_pulse_start))
        duration = float(rng.uniform(*ranges.wrench_pulse_duration))
        force = float(rng.uniform(*ranges.wrench_pulse_force)) * _direction(rng)
        torque = float(rng.uniform(*ranges.wrench_pulse_torque)) * _direction(rng)
        pulses.append(
            {"start": start, "duration": duration, "force": force.tolist(),
             "torque": torque.tolist()}
        )
    params["wrench_pulses"] = pulses
    return Variant(int(index), int(seed), params)


def _direction(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random unit vector in 3D."""
    vector = rng.normal(size=3)
    return vector / np.linalg.norm(vector)


def disturbances_of(params: dict) -> PlantDisturbances:
    """The plant's departures from the model in a variant's parameters."""
    return PlantDisturbances(
        object_mass_factor=params["object_mass_factor"],
        object_inertia_factor=params["object_inertia_factor"],
        viscous_friction=params["viscous_friction"],
        coulomb_friction=params["coulomb_friction"],
        torque_limit_factor=params["torque_limit_factor"],
        force_noise_std=params["force_noise_std"],
        noise_seed=params["noise_seed"],
        wrench_pulses=tuple(
            WrenchPulse(p["start"], p["duration"], tuple(p["force"]), tuple(p["torque"]))
            for p in params["wrench_pulses"]
        ),
    )


def layout_of(params: dict) -> LayoutChange:
    """The moves of the obstacle, goal and via point in a variant's parameters."""

    def triple(prefix: str) -> tuple[float, float, float]:
        return tuple(float(params[f"{prefix}_{axis}"]) for axis in "xyz")  # type: ignore[return-value]

    return LayoutChange(
        obstacle_offset=triple("obstacle_offset"),
        obstacle_scale=triple("obstacle_scale"),
        goal_offset=triple("goal_offset"),
        via_offset=triple("via_offset"),
    )


def build_variant(scenario_name: str, params: dict) -> Scenario:
    """The scenario of a variant, checked: obstacle clear of the start, goal and via reachable.

    Args:
        scenario_name: ``"three_pa10"`` or ``"two_panda"``.
        params: The variant's parameters (:func:`draw_variant`).

    Returns:
        The scenario (the plant's disturbances are :func:`disturbances_of`).

    Raises:
        InvalidVariant: No contact-closing start, the obstacle within the safety distance of
            the start, or a waypoint where the arms cannot hold the object (out of reach, or
            the object on the obstacle there).
        KeyError: An unknown scenario name.
    """
    make = SCENARIOS[scenario_name]
    try:
        scenario = make(layout=layout_of(params))
    except CoopError as error:
        raise InvalidVariant(f"the scenario cannot be built: {error}") from None
    system = scenario.system
    configuration = system.configuration(scenario.q0)
    obstacle_ids = {o.geometry_id for o in system.obstacles}
    pairs = system.collision_model.collisionPairs
    distances = configuration.distances
    near = [
        float(distances[k])
        for k, pair in enumerate(pairs)
        if pair.first in obstacle_ids or pair.second in obstacle_ids
    ]
    if near and min(near) <= scenario.safety_distance:
        raise InvalidVariant(
            f"the obstacle is {1e3 * min(near):.1f} mm from the start, within the safety "
            f"distance {1e3 * scenario.safety_distance:.0f} mm"
        )
    for label, pose in (("via point", scenario.via_points[0]), ("goal", scenario.object_goal)):
        q_there = scenario.q0.copy()
        q_there[system.object.q_indices] = pin.SE3ToXYZQUAT(pose)
        try:
            solve_initial_configuration(system, q_there)
        except CoopError as error:
            raise InvalidVariant(
                f"the arms cannot hold the object at the {label} "
                f"{np.round(pose.translation, 4).tolist()} m: {error}"
            ) from None
    return scenario
