"""One run of a campaign: a variant and a method in, one JSON-ready result row out.

:func:`run_task` is what every engine executes (in a forked process of the ``local`` engine
or on a Dask worker): it depends only on its arguments, so the same ``(seed, index,
method)`` gives the same row on any engine and run alone (timings aside, which are kept
apart under ``"timing"``).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field

from benchmarks.campaign.ranges import VariantRanges
from benchmarks.campaign.variants import (
    InvalidVariant,
    build_variant,
    disturbances_of,
    draw_variant,
)
from coop import (
    IterativePlanner,
    Metrics,
    PlannerSettings,
    Trajectory,
    TwoStagePlanner,
    compute_metrics,
)

METHODS = ("iterative", "two_stage")
"""The methods a campaign compares, in the order their runs are scheduled."""

FAILURE_CAUSES = (
    "collision",
    "contact_loss",
    "joint_limit",
    "not_converged",
    "solver_error",
    "invalid",
)
"""Every ``failure_cause`` a row can have (``None`` for a success)."""

TIMING_METRICS = ("wall_time_s", "ms_per_iteration", "stage_ms")
"""The metrics that are wall times: under ``"timing"``, not compared across engines."""


@dataclass(frozen=True)
class CampaignConfig:
    """What defines a campaign's rows (a resumed campaign must have the same).

    Attributes:
        scenario: ``"three_pa10"`` or ``"two_panda"``.
        variants: Number of variants.
        seed: Campaign seed (>= 0).
        plant: ``"own"`` (:class:`coop.Simulator`) or ``"mujoco"`` (:class:`coop.MujocoPlant`).
        contacts: ``"bilateral"`` or ``"friction"`` (the MuJoCo plant only).
        ranges: What the variants are drawn from.
        solver: hqp backend of the stacks.
        max_iterations: Iteration budget of both planners (the scenario's if ``None``).
        run_time_budget: Wall-time budget of one run [s]; a run past it is stopped and
            recorded as ``solver_error`` (the only figure here that depends on the machine).
        load_filter_time: ``PlannerSettings.load_filter_time`` of both methods [s] (the
            force reference learns the object's load from the measured forces); ``None``,
            the default, the nominal load (and no key in :meth:`identity`, so that earlier
            campaigns resume).
    """

    scenario: str
    variants: int
    seed: int
    plant: str = "own"
    contacts: str = "bilateral"
    ranges: VariantRanges = field(default_factory=VariantRanges)
    solver: str = "proxsuite"
    max_iterations: int | None = None
    run_time_budget: float = 900.0
    load_filter_time: float | None = None

    def identity(self) -> dict:
        """The JSON-ready fields that fix the rows (``campaign.json``)."""
        values = asdict(self)
        values["ranges"] = self.ranges.as_dict()
        if self.load_filter_time is None:
            del values["load_filter_time"]
        return values


class RunTimeExceeded(Exception):
    """A run went past its wall-time budget."""


def run_status(metrics: Metrics, trajectory: Trajectory) -> tuple[bool, str | None]:
    """``(success, failure_cause)`` of a finished run, from its record.

    A run succeeds when it converged with no collision, no contact loss (a contact in
    tension or open, or on a frictional plant separated) and no joint-limit excess;
    otherwise the first of these that failed is the cause (in that order). A run whose
    status (:attr:`coop.Trajectory.status`) says the stack could not be solved or a step
    was refused is ``solver_error`` first.

    Args:
        metrics: The run's metrics.
        trajectory: Its record (its ``status``).

    Returns:
        The verdict and the cause (``None`` on success).
    """
    if trajectory.status in ("solver_error", "step_error", "error"):
        return False, "solver_error"
    if metrics.collision_steps > 0:
        return False, "collision"
    if metrics.contact_loss_steps > 0 or getattr(metrics, "separation_steps", 0) > 0:
        return False, "contact_loss"
    if metrics.max_joint_limit_excess_rad > 0.0:
        return False, "joint_limit"
    if not metrics.converged:
        return False, "not_converged"
    return True, None


def failed_row(
    config: CampaignConfig, index: int, method: str, cause: str, reason: str, params: dict
) -> dict:
    """The row of a run that produced no metrics (invalid variant, error, dead worker)."""
    return {
        "index": int(index),
        "seed": config.seed,
        "method": method,
        "params": params,
        "success": False,
        "failure_cause": cause,
        "reason": reason,
        "metrics": None,
        "timing": None,
    }


def run_task(config: CampaignConfig, index: int, method: str) -> dict:
    """Run one method on one variant and return its row.

    Args:
        config: The campaign.
        index: The variant.
        method: ``"iterative"`` or ``"two_stage"``.

    Returns:
        ``index``, ``seed``, ``method``, ``params``, ``success``, ``failure_cause``,
        ``reason`` (why it failed, in words, or ``None``), ``metrics`` (the non-timing
        :class:`coop.Metrics`, ``None`` without a run) and ``timing`` (the wall times).
    """
    if method not in METHODS:
        raise ValueError(f"run_task: method must be one of {METHODS}, got {method!r}")
    start = time.perf_counter()
    variant = draw_variant(config.ranges, config.seed, index)
    try:
        scenario = build_variant(config.scenario, variant.params)
    except InvalidVariant as error:
        return failed_row(config, index, method, "invalid", str(error), variant.params)
    settings = planner_settings(config, variant.params)
    try:
        trajectory = _run(scenario, settings, method, start + config.run_time_budget)
    except RunTimeExceeded as error:
        return failed_row(config, index, method, "solver_error", str(error), variant.params)
    except Exception as error:  # noqa: BLE001 - any failure of a run is recorded, not raised
        reason = f"{type(error).__name__}: {error}"
        return failed_row(config, index, method, "solver_error", reason, variant.params)
    metrics = compute_metrics(trajectory)
    success, cause = run_status(metrics, trajectory)
    values = metrics.as_dict()
    timing = {name: values.pop(name) for name in TIMING_METRICS}
    timing["run_wall_time_s"] = time.perf_counter() - start
    reason = trajectory.failure_cause or None
    return {
        "index": int(index),
        "seed": config.seed,
        "method": method,
        "params": variant.params,
        "success": success,
        "failure_cause": cause,
        "reason": reason,
        "metrics": values,
        "timing": timing,
    }


def run_trajectory(config: CampaignConfig, index: int, method: str):
    """The scenario and trajectory of one run (for ``--animate``), or raise InvalidVariant."""
    variant = draw_variant(config.ranges, config.seed, index)
    scenario = build_variant(config.scenario, variant.params)
    settings = planner_settings(config, variant.params)
    return scenario, _run(scenario, settings, method, time.perf_counter() + 1e9)


def planner_settings(config: CampaignConfig, params: dict) -> PlannerSettings:
    """The planners' settings of a variant: the plant, its contacts and disturbances.

    On a frictional plant the variant's ``friction_coefficient`` is the contacts' ``mu``.
    """
    friction = {}
    if config.contacts == "friction":
        friction = {"friction_coefficient": params["friction_coefficient"]}
    return PlannerSettings(
        solver=config.solver,
        max_iterations=config.max_iterations,
        plant=config.plant,
        contacts=config.contacts,
        disturbances=disturbances_of(params),
        load_filter_time=config.load_filter_time,
        **friction,
    )


def _run(scenario, settings: PlannerSettings, method: str, deadline: float) -> Trajectory:
    """The method's trajectory; raises :class:`RunTimeExceeded` past ``deadline``."""

    def watch(done: int, total: int, error: float) -> None:
        if done % 200 == 0 and time.perf_counter() > deadline:
            raise RunTimeExceeded(
                f"the run's wall-time budget was spent after {done} executed iterations"
            )

    if method == "iterative":
        return IterativePlanner(scenario, settings).run(progress=watch)
    return TwoStagePlanner(scenario, settings).run(progress=watch).trajectory
