"""What a planner run leaves behind: one row per iteration; the wall time of its stages."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

import hqp
from coop.exceptions import CoopError

Array = npt.NDArray[np.float64]

STAGES = ("stack_build", "hqp", "controller", "dynamics")
"""The four stages of a planner iteration, in the order of :attr:`Trajectory.timings`."""

RUN_STATUSES = (
    "converged", "not_converged", "solver_error", "step_error", "interrupted", "error"
)
"""How a run ended, :attr:`Trajectory.status` (and :attr:`coop.Metrics.status`); the
reason in words is :attr:`Trajectory.failure_cause`:

* ``"converged"``: the object reached its goal within the scenario's tolerance (a system
  without an object: its contacts held to the end of the budget);
* ``"not_converged"``: the run ended without it, the budget spent (for the two-stage method
  also: its last round ended by a violation, :attr:`coop.Round.violation`);
* ``"solver_error"``: the hqp backend could not solve a stack (:class:`hqp.SolverError`);
  the rows up to that iteration are kept and the run returns;
* ``"step_error"``: the controller, the plant or the model refused the state of an iteration
  (a :class:`coop.CoopError` or :class:`hqp.HQPError`, e.g. a singular contact projection
  or a NaN state after a step too large for the dynamics); the rows up to it are kept and
  the run returns;
* ``"interrupted"``: a ``KeyboardInterrupt`` (Ctrl-C, SIGINT) stopped the run; the planner
  keeps the rows up to it in its ``last_run`` and raises the interrupt again;
* ``"error"``: any other exception (a bug) stopped the run; kept in ``last_run`` likewise,
  then raised again.
"""


class RunStop(NamedTuple):
    """Why a planner's loop stopped before its end, and what to raise once the rows are kept.

    Attributes:
        status: ``"solver_error"``, ``"step_error"``, ``"interrupted"`` or ``"error"``
            (:data:`RUN_STATUSES`).
        failure_cause: Where and why, in words: ``"<where>: <exception type>: <message>"``.
        raised: The exception to raise again once the record is closed (``None`` for a
            solver or step error, which the record reports instead).
    """

    status: str
    failure_cause: str
    raised: BaseException | None

    @classmethod
    def of(cls, error: BaseException, where: str) -> RunStop:
        """The stop for ``error`` caught at ``where`` (e.g. ``"iteration 12"``)."""
        cause = f"{where}: {type(error).__name__}: {error}".rstrip(": ")
        if isinstance(error, hqp.SolverError):
            return cls("solver_error", cause, None)
        if isinstance(error, CoopError | hqp.HQPError):
            return cls("step_error", cause, None)
        if isinstance(error, KeyboardInterrupt):
            return cls("interrupted", cause, error)
        return cls("error", cause, error)


class Stopwatch:
    """Wall time of consecutive stages of one iteration [s], from ``time.perf_counter``."""

    __slots__ = ("_start", "_mark")

    def __init__(self) -> None:
        self.restart()

    def restart(self) -> None:
        """Start again: the next lap and the total count from now."""
        self._start = self._mark = time.perf_counter()

    def lap(self) -> float:
        """Time since the last lap (or the start) [s]."""
        now = time.perf_counter()
        elapsed, self._mark = now - self._mark, now
        return elapsed

    def total(self) -> float:
        """Time since the start [s]."""
        return time.perf_counter() - self._start


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A run, row ``k`` for iteration ``k`` (the last row: the final state, no command).

    Attributes:
        method: ``"iterative"``, ``"two_stage"`` or ``"kinematic"``.
        dt: Step [s].
        t: Time [s], shape (N,).
        q: Configuration at the start of the iteration, shape (N, nq).
        v: Velocity, shape (N, nv).
        q_d: Desired configuration commanded in the iteration, shape (N, nq).
        v_d: Desired velocity, shape (N, nv).
        tau: Applied (saturated) torques, shape (N, nv) [N m].
        lam: Contact multipliers of the dynamics at the row's state, shape (N, r).
        lam_d: Desired contact forces, shape (N, r).
        level_residuals: Per-level residual of the stack, shape (N, L).
        level_names: Names of the ``L`` levels.
        closure_error: Norm of the linear part of ``Phi_c`` per contact (the
            whole ``Phi_c`` but for a rigid grasp's angular rows), shape
            (N, n_contacts) [m].
        closure_angle: Norm of the angular part (rigid grasps; 0 otherwise),
            shape (N, n_contacts) [rad].
        normal_force: Normal force per contact (> 0 compression), shape (N, n_contacts) [N].
        tangential_force: Magnitude of its tangential part at the plant, shape
            (N, n_contacts) [N] (this and the next four: :class:`coop.ContactReadings` of the
            row's plant step; NaN on rows without one).
        contact_gap: The tip's distance to the surface, shape (N, n_contacts) [m].
        tip_drift: Tangential distance of the tip point from its contact point ``b``,
            shape (N, n_contacts) [m].
        contact_drift: Tangential distance from ``b`` of where the tip touches the surface,
            shape (N, n_contacts) [m] (NaN while a frictional tip does not touch).
        slip_speed: Tangential speed of the tip's material point relative to the surface at
            that point, shape (N, n_contacts) [m/s].
        object_error: Object's position [m] and orientation [rad] distance to the
            final goal, shape (N, 2) (NaN without an object).
        waypoint: Index of the waypoint the goal task pulled to, shape (N,).
        min_distance: Smallest signed distance over every collision pair, shape (N,) [m].
        min_obstacle_distance: Smallest over the pairs with a static obstacle, shape (N,) [m].
        joint_limit_excess: Largest excess of a joint beyond its position limits,
            shape (N,) [rad] (0 within them).
        saturated: Whether any torque was clipped at its effort limit, shape (N,).
        linear_rows: Which rows of ``lam`` are forces [N] (the others are a rigid
            grasp's torques [N m]), shape (r,).
        timings: Wall time of each stage (:data:`STAGES`), shape (N, 4) [s].
        iteration_time: Wall time of the whole iteration, bookkeeping included,
            shape (N,) [s].
        friction_coefficient: The cone the contact forces are measured against [-] (the
            settings'; NaN: none).
        status: How the run ended, one of :data:`RUN_STATUSES`.
        failure_cause: Why a run that did not converge stopped, in words
            (``"<where>: <exception type>: <message>"`` for a stop by an exception, e.g.
            ``"iteration 1: SolverError: ..."``; for ``"not_converged"`` what was left);
            empty for a converged run.
        extras: Method-specific details (e.g. the two-stage rounds).
    """

    method: str
    dt: float
    t: Array
    q: Array
    v: Array
    q_d: Array
    v_d: Array
    tau: Array
    lam: Array
    lam_d: Array
    level_residuals: Array
    level_names: tuple[str, ...]
    closure_error: Array
    closure_angle: Array
    normal_force: Array
    tangential_force: Array
    contact_gap: Array
    tip_drift: Array
    contact_drift: Array
    slip_speed: Array
    object_error: Array
    waypoint: npt.NDArray[np.int_]
    min_distance: Array
    min_obstacle_distance: Array
    joint_limit_excess: Array
    saturated: npt.NDArray[np.bool_]
    linear_rows: npt.NDArray[np.bool_]
    timings: Array
    iteration_time: Array
    friction_coefficient: float = math.nan
    status: str = "not_converged"
    failure_cause: str = ""
    extras: dict = field(default_factory=dict)

    @property
    def iterations(self) -> int:
        """Iterations run (rows with a command)."""
        return max(0, self.t.size - 1)

    def __len__(self) -> int:
        return self.t.size
