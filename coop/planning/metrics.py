r"""Figures of merit of a planner run, computed from its trajectory record alone.

The contact figures of issue 9 read what each contact did at the plant
(:class:`coop.ContactReadings`, recorded per row: MuJoCo's own contacts on a
MuJoCo run), against the run's friction coefficient :math:`\mu`:

* ``separation_steps``: rows where some contact's normal force is :math:`\le 0`
  or its tip is more than :data:`SEPARATION_GAP` off the surface;
* ``cone_violation_steps``: rows where some contact has
  :math:`|\lambda_t| > \mu \lambda_n` (beyond :data:`CONE_TOLERANCE`: a sliding
  contact sits on the cone's edge to rounding);
* ``min_cone_margin_N``: the smallest :math:`\mu \lambda_n - |\lambda_t|`;
* ``max_slip_m``: the largest tangential distance, over the rows and the contacts, between
  where the tip touches the object's surface and its designed contact point ``b`` (a point of
  the surface, carried with the object). On the frictional MuJoCo plant "where it touches" is
  MuJoCo's contact point of the sphere tip, so the figure counts rolling as well as sliding:
  it is how far the contact really moved over the face. On bilateral contacts and the own
  plant it is the tip point's tangential offset from ``b``;
* ``slip_distance_m``: true slip, the largest over the contacts of the integral of the slip
  speed (the tangential speed of the tip's material point relative to the surface's, at
  the contact point) over the run. It is the sliding part of the drift: with the tilt rows
  (:mod:`coop.planning.tilt`) no rolling is left, and the two agree in size.

Rigid grasps (welds) transmit any wrench: they cannot separate or slip at the plant.
There the figures describe the grasp's force part: its normal force is the pads' pressing
force along the face normal, ``cone_violation_steps`` counts the rows where a friction grip
of coefficient :math:`\mu` would have slipped, and the drift is the weld's compliance.
On bilateral point contacts likewise: the cone figures say what a real contact of
:math:`\mu` would have needed.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from coop._checks import is_positive
from coop.exceptions import PlannerError
from coop.planning.trajectory import STAGES, Trajectory

CLOSURE_LOSS = 1e-3
"""A contact counts as lost when its closure error exceeds this [m]."""

SEPARATION_GAP = 1e-3
"""A tip farther than this from its surface has separated [m]."""

CONE_TOLERANCE = 1e-6
"""How far past ``mu * lambda_n`` a tangential force counts as outside the cone [N]."""


@dataclass(frozen=True)
class Metrics:
    """Shared by both methods; the field names are the JSON keys.

    Attributes:
        converged: The object ended within the goal tolerance.
        status: How the run ended, :attr:`coop.Trajectory.status`: one of
            :data:`coop.RUN_STATUSES` (``"converged"``, ``"not_converged"``,
            ``"solver_error"``, ``"step_error"``, ``"interrupted"``, ``"error"``). The
            record's own outcome, independent of ``goal_tolerance``.
        failure_cause: Why the run stopped short, in words
            (:attr:`coop.Trajectory.failure_cause`); empty for a converged run.
        final_position_error_m: Object's distance to the goal at the end [m].
        final_orientation_error_rad: Its rotation angle to the goal at the end [rad].
        min_obstacle_distance_m: Smallest signed distance of any pair with a static
            obstacle [m] (< 0: penetration).
        min_pair_distance_m: Smallest signed distance of any collision pair [m].
        collision_steps: Rows with some pair in penetration (distance < 0).
        contact_loss_steps: Rows where some contact pulls (normal force < 0) or its
            closure error exceeds :data:`CLOSURE_LOSS`.
        separation_steps: Rows where some contact's normal force is <= 0 or its tip is
            more than :data:`SEPARATION_GAP` off the surface (the module docstring).
        cone_violation_steps: Rows where some contact has ``|lambda_t| > mu lambda_n``.
        min_cone_margin_N: Smallest ``mu lambda_n - |lambda_t|`` of any contact [N].
        max_slip_m: Largest tangential drift of where a tip touches the surface from its
            contact point on it [m] (rolling and sliding; the module docstring).
        slip_distance_m: Largest integrated true slip of a contact over the run [m].
        max_closure_error_m: Largest linear closure error ``||Phi_c||`` [m].
        max_closure_angle_rad: Largest angular closure error of a rigid grasp [rad].
        hold_min_normal_force_N: Smallest normal force of any contact during the grasp hold
            before the record (``extras["hold"]``) [N] (< 0: a contact pulled; NaN if the
            run has no hold).
        force_rms_error_N: RMS of ``lambda - lambda_d`` over rows and force components [N].
        torque_rms_error_Nm: The same over a rigid grasp's torque components [N m]
            (0 without).
        max_joint_limit_excess_rad: Largest excess of a joint beyond its limits [rad].
        torque_saturation_steps: Rows with a torque clipped at its effort limit.
        iterations: Iterations run.
        wall_time_s: Wall time of the iterations [s].
        ms_per_iteration: Median wall time of an iteration, bookkeeping included [ms].
        stage_ms: Median time per stage (:data:`coop.planning.trajectory.STAGES`) [ms].
    """

    converged: bool
    status: str
    failure_cause: str
    final_position_error_m: float
    final_orientation_error_rad: float
    min_obstacle_distance_m: float
    min_pair_distance_m: float
    collision_steps: int
    contact_loss_steps: int
    separation_steps: int
    cone_violation_steps: int
    min_cone_margin_N: float
    max_slip_m: float
    slip_distance_m: float
    max_closure_error_m: float
    max_closure_angle_rad: float
    hold_min_normal_force_N: float
    force_rms_error_N: float
    torque_rms_error_Nm: float
    max_joint_limit_excess_rad: float
    torque_saturation_steps: int
    iterations: int
    wall_time_s: float
    ms_per_iteration: float
    stage_ms: dict[str, float]

    def as_dict(self) -> dict:
        """JSON-ready values (NaN becomes ``None``)."""

        def clean(value):
            if isinstance(value, dict):
                return {k: clean(v) for k, v in value.items()}
            if isinstance(value, float) and not math.isfinite(value):
                return None
            return value

        return {k: clean(v) for k, v in asdict(self).items()}


def _check_tolerance(goal_tolerance: object) -> None:
    pair = isinstance(goal_tolerance, tuple | list | np.ndarray) and len(goal_tolerance) == 2
    if not (pair and all(is_positive(value) for value in goal_tolerance)):  # type: ignore[union-attr]
        raise PlannerError(
            "compute_metrics: goal_tolerance must be (position > 0 [m], orientation > 0 [rad]), "
            f"got {goal_tolerance!r}"
        )


def _finite_max(values: np.ndarray, empty: float = 0.0) -> float:
    finite = values[np.isfinite(values)]
    return float(finite.max()) if finite.size else empty


def _finite_min(values: np.ndarray, empty: float = math.inf) -> float:
    finite = values[np.isfinite(values)]
    return float(finite.min()) if finite.size else empty


def compute_metrics(
    trajectory: Trajectory, goal_tolerance: tuple[float, float] | None = None
) -> Metrics:
    """The :class:`Metrics` of a run, from its record alone.

    Args:
        trajectory: The record.
        goal_tolerance: ``(position [m], orientation [rad])`` for ``converged``; the
            run's own verdict (``extras["converged"]``) if ``None``.

    Returns:
        The metrics.

    Raises:
        PlannerError: ``goal_tolerance`` is not two finite values > 0.
    """
    if goal_tolerance is not None:
        _check_tolerance(goal_tolerance)
    final_error = trajectory.object_error[-1] if len(trajectory) else np.full(2, np.nan)
    if goal_tolerance is None:
        converged = bool(trajectory.extras.get("converged", False))
    else:
        converged = bool(
            np.all(np.isfinite(final_error))
            and final_error[0] <= goal_tolerance[0]
            and final_error[1] <= goal_tolerance[1]
        )
    commanded = np.isfinite(trajectory.timings).all(axis=1)
    tension = np.nan_to_num(trajectory.normal_force, nan=np.inf) < 0.0
    open_contact = np.nan_to_num(trajectory.closure_error, nan=0.0) > CLOSURE_LOSS
    loss = (tension | open_contact).any(axis=1) if trajectory.normal_force.size else np.zeros(
        len(trajectory), bool
    )
    error = trajectory.lam - trajectory.lam_d
    error = error[np.isfinite(error).all(axis=1)]
    force_error = error[:, trajectory.linear_rows]
    torque_error = error[:, ~trajectory.linear_rows]
    iteration_s = trajectory.iteration_time[commanded]
    stage = (
        np.median(trajectory.timings[commanded], axis=0) * 1e3
        if commanded.any()
        else np.full(len(STAGES), np.nan)
    )
    contacts = _contact_figures(trajectory)
    return Metrics(
        converged=converged,
        status=trajectory.status,
        failure_cause=trajectory.failure_cause,
        final_position_error_m=float(final_error[0]),
        final_orientation_error_rad=float(final_error[1]),
        min_obstacle_distance_m=_finite_min(trajectory.min_obstacle_distance),
        min_pair_distance_m=_finite_min(trajectory.min_distance),
        collision_steps=int(np.sum(np.nan_to_num(trajectory.min_distance, nan=np.inf) < 0.0)),
        contact_loss_steps=int(loss.sum()),
        **contacts,
        max_closure_error_m=_finite_max(trajectory.closure_error),
        max_closure_angle_rad=_finite_max(trajectory.closure_angle),
        hold_min_normal_force_N=float(
            trajectory.extras.get("hold", {}).get("min_normal_force", math.nan)
        ),
        force_rms_error_N=float(np.sqrt(np.mean(force_error**2))) if force_error.size else 0.0,
        torque_rms_error_Nm=(
            float(np.sqrt(np.mean(torque_error**2))) if torque_error.size else 0.0
        ),
        max_joint_limit_excess_rad=_finite_max(trajectory.joint_limit_excess),
        torque_saturation_steps=int(trajectory.saturated.sum()),
        iterations=trajectory.iterations,
        wall_time_s=float(iteration_s.sum()),
        ms_per_iteration=float(np.median(iteration_s) * 1e3) if iteration_s.size else math.nan,
        stage_ms={name: float(value) for name, value in zip(STAGES, stage, strict=True)},
    )


def _contact_figures(trajectory: Trajectory) -> dict[str, float | int]:
    """The contact figures of the module docstring, over the rows with a plant step."""
    measured = np.isfinite(trajectory.tangential_force).all(axis=1)
    normal = trajectory.normal_force[measured]
    tangential = trajectory.tangential_force[measured]
    gap = trajectory.contact_gap[measured]
    mu = trajectory.friction_coefficient
    separated = (normal <= 0.0) | (np.nan_to_num(gap, nan=np.inf) > SEPARATION_GAP)
    outside = tangential > mu * normal + CONE_TOLERANCE
    slip = np.nan_to_num(trajectory.slip_speed[measured], nan=0.0).sum(axis=0) * trajectory.dt
    return {
        "separation_steps": int(separated.any(axis=1).sum()),
        "cone_violation_steps": int(outside.any(axis=1).sum()),
        "min_cone_margin_N": _finite_min(mu * normal - tangential),
        "max_slip_m": _finite_max(trajectory.contact_drift[measured]),
        "slip_distance_m": float(slip.max()) if slip.size else 0.0,
    }
