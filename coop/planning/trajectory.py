"""What a planner run leaves behind: one row per iteration, in preallocated arrays."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float64]

STAGES = ("stack_build", "hqp", "controller", "dynamics")
"""The four stages of a planner iteration, in the order of :attr:`Trajectory.timings`."""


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
    object_error: Array
    waypoint: npt.NDArray[np.int_]
    min_distance: Array
    min_obstacle_distance: Array
    joint_limit_excess: Array
    saturated: npt.NDArray[np.bool_]
    linear_rows: npt.NDArray[np.bool_]
    timings: Array
    iteration_time: Array
    extras: dict = field(default_factory=dict)

    @property
    def iterations(self) -> int:
        """Iterations run (rows with a command)."""
        return max(0, self.t.size - 1)

    def __len__(self) -> int:
        return self.t.size


class TrajectoryRecorder:
    """Preallocated rows, filled one iteration at a time (no appends in the loop)."""

    def __init__(
        self,
        capacity: int,
        nq: int,
        nv: int,
        n_rows: int,
        n_contacts: int,
        level_names: tuple[str, ...],
        linear_rows: npt.ArrayLike,
    ) -> None:
        """Allocate ``capacity + 1`` rows (the last for the final state).

        Args:
            capacity: Largest number of iterations.
            nq: Configuration size.
            nv: Velocity size.
            n_rows: Contact rows (of ``lam``).
            n_contacts: Contacts.
            level_names: Names of the stack's levels.
            linear_rows: Which of the ``n_rows`` rows are forces [N] (the others a rigid
                grasp's torques [N m]), shape (n_rows,).

        Raises:
            ValueError: ``linear_rows`` is not a boolean mask of shape (n_rows,).
        """
        mask = np.asarray(linear_rows)
        if mask.dtype != np.bool_ or mask.shape != (n_rows,):
            raise ValueError(
                f"TrajectoryRecorder: linear_rows must be a boolean mask of shape ({n_rows},), "
                f"got {mask.dtype} of shape {mask.shape}"
            )
        n = capacity + 1
        self.linear_rows = mask.copy()
        self.level_names = level_names
        self.count = 0
        nan = np.nan
        self.t = np.full(n, nan)
        self.q = np.full((n, nq), nan)
        self.v = np.full((n, nv), nan)
        self.q_d = np.full((n, nq), nan)
        self.v_d = np.full((n, nv), nan)
        self.tau = np.full((n, nv), nan)
        self.lam = np.full((n, n_rows), nan)
        self.lam_d = np.full((n, n_rows), nan)
        self.level_residuals = np.full((n, len(level_names)), nan)
        self.closure_error = np.full((n, n_contacts), nan)
        self.closure_angle = np.full((n, n_contacts), nan)
        self.normal_force = np.full((n, n_contacts), nan)
        self.object_error = np.full((n, 2), nan)
        self.waypoint = np.zeros(n, dtype=int)
        self.min_distance = np.full(n, nan)
        self.min_obstacle_distance = np.full(n, nan)
        self.joint_limit_excess = np.zeros(n)
        self.saturated = np.zeros(n, dtype=bool)
        self.timings = np.full((n, len(STAGES)), nan)
        self.iteration_time = np.full(n, nan)

    def finish(self, method: str, dt: float, extras: dict | None = None) -> Trajectory:
        """The rows written so far as a :class:`Trajectory`."""
        k = self.count
        return Trajectory(
            method=method,
            dt=dt,
            t=self.t[:k].copy(),
            q=self.q[:k].copy(),
            v=self.v[:k].copy(),
            q_d=self.q_d[:k].copy(),
            v_d=self.v_d[:k].copy(),
            tau=self.tau[:k].copy(),
            lam=self.lam[:k].copy(),
            lam_d=self.lam_d[:k].copy(),
            level_residuals=self.level_residuals[:k].copy(),
            level_names=self.level_names,
            closure_error=self.closure_error[:k].copy(),
            closure_angle=self.closure_angle[:k].copy(),
            normal_force=self.normal_force[:k].copy(),
            object_error=self.object_error[:k].copy(),
            waypoint=self.waypoint[:k].copy(),
            min_distance=self.min_distance[:k].copy(),
            min_obstacle_distance=self.min_obstacle_distance[:k].copy(),
            joint_limit_excess=self.joint_limit_excess[:k].copy(),
            saturated=self.saturated[:k].copy(),
            linear_rows=self.linear_rows.copy(),
            timings=self.timings[:k].copy(),
            iteration_time=self.iteration_time[:k].copy(),
            extras=dict(extras or {}),
        )
