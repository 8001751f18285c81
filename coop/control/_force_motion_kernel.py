"""Eq. 13 fused into a few numpy calls over preallocated buffers: the controller's hot path.

At an arm's sizes (n = 7 joints, r = 1 to 6 rows) numpy's cost per call, not the arithmetic,
is what a step spends (``python -m benchmarks.controller_cost``). So the per-step vectors are
laid out ``[B part (r), C part (r), A part (n)]`` and each stage of the law is one call over
one buffer: one tanh for the three smooth signs and ``tanh(nu B)``, one Gram solve for the
three right-hand sides of ``J^+``. :func:`fused_step` computes exactly
:func:`coop.control.force_motion_law.force_motion_torque`
(tests/test_force_motion_controller.py holds them together to 1e-9); read that one to read
the law.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from coop._numerics import solve_small_spd
from coop.control.channel import ArmReading
from coop.control.force_motion_law import ForceMotionCommand, ForceMotionGains, ForceMotionState

Array = npt.NDArray[np.float64]


@dataclass(slots=True, eq=False)
class Memory:
    """The law's state in the kernels' layout (:class:`ForceMotionState` in another order).

    The arrays are views of one buffer, ``[xi_q0, xi_f0, integrals, sgn_integrals]``, which
    both this module and :mod:`coop.control._force_motion_compiled` advance in place.

    Attributes:
        anchored: ``t0`` is fixed.
        elapsed: ``t - t0`` at the next step [s].
        buffer: The four arrays below, in this order, shape (2 n + 5 r,).
        xi_q0: ``Xi_q(t0)``, shape (n,).
        xi_f0: ``Xi_f(t0)``, shape (r,).
        integrals: ``[Delta F, Delta P]``, shape (2 r,).
        sgn_integrals: ``[int sgn B, int sgn C, int sgn A]``, shape (n + 2 r,).
    """

    anchored: bool
    elapsed: float
    buffer: Array
    xi_q0: Array
    xi_f0: Array
    integrals: Array
    sgn_integrals: Array

    @classmethod
    def from_state(cls, state: ForceMotionState) -> Memory:
        """The kernels' copy of a (checked) :class:`ForceMotionState`."""
        n, r = np.size(state.xi_q0), np.size(state.xi_f0)
        buffer = np.concatenate([
            state.xi_q0, state.xi_f0, state.force_error_integral, state.p_error_integral,
            state.sgn_b_integral, state.sgn_c_integral, state.sgn_a_integral,
        ]).astype(float)
        return cls(
            anchored=bool(state.anchored),
            elapsed=float(state.elapsed),
            buffer=buffer,
            xi_q0=buffer[:n],
            xi_f0=buffer[n : n + r],
            integrals=buffer[n + r : n + 3 * r],
            sgn_integrals=buffer[n + 3 * r :],
        )

    def rebind(self, buffer: Array) -> None:
        """Move the memory into ``buffer`` (its values copied, the views re-pointed there).

        Args:
            buffer: A float64 vector of the memory's length, C-contiguous (a group's block).
        """
        n, r = self.xi_q0.size, self.xi_f0.size
        buffer[:] = self.buffer
        self.buffer = buffer
        self.xi_q0 = buffer[:n]
        self.xi_f0 = buffer[n : n + r]
        self.integrals = buffer[n + r : n + 3 * r]
        self.sgn_integrals = buffer[n + 3 * r :]

    def to_state(self) -> ForceMotionState:
        """A snapshot as :class:`ForceMotionState` (its arrays are copies)."""
        r = self.xi_f0.size
        return ForceMotionState(
            anchored=self.anchored,
            elapsed=self.elapsed,
            xi_q0=self.xi_q0.copy(),
            xi_f0=self.xi_f0.copy(),
            sgn_a_integral=self.sgn_integrals[2 * r :].copy(),
            force_error_integral=self.integrals[:r].copy(),
            sgn_b_integral=self.sgn_integrals[:r].copy(),
            p_error_integral=self.integrals[r:].copy(),
            sgn_c_integral=self.sgn_integrals[r : 2 * r].copy(),
        )


@dataclass(slots=True, eq=False)
class Workspace:
    """The constants and scratch buffers of :func:`fused_step` for one arm and its gains.

    Buffers are ``[B (r), C (r), A (n)]`` ordered; the names say what each view holds.

    Attributes:
        n: Joints.
        r: Contact rows.
        m: ``n + 2 r``, the length of the ``[B, C, A]`` vectors.
        alpha: ``alpha`` [1/s].
        alpha_r: ``alpha_r`` [1/s].
        beta_q: ``beta_q`` [1/s].
        beta_f: ``beta_f`` [1/s].
        eta: ``eta`` [N s/m].
        kd: ``K_d`` per joint, shape (n,).
        inverse_sqrt_kd: ``K_d^-1/2``, shape (n,).
        augmented: ``[J K_d^-1/2, rho I]``, shape (r, n + r): its product with its
            transpose is ``J K_d^-1 J^T + rho^2 I``.
        augmented_t: Its transpose (a view).
        weighted: Its first ``n`` columns, ``J K_d^-1/2``.
        tanh_scale: ``[1/w_f, 1/w_r, 1/w_q, nu]`` per entry (0 where a width is 0).
        tanh: ``tanh(sliding * tanh_scale)``, shape (m + r,): the smooth sgn of
            ``[B, C, A]`` then ``tanh(nu B)``.
        tanh_sgn: Its first ``m`` entries.
        tanh_nu_b: Its last ``r``.
        exact: Entries of ``[B, C, A]`` whose sgn is exact (width 0), shape (m,).
        smooth: No entry is exact.
        sliding_gain: ``[gamma_p, 1, 1]`` per entry, shape (m,).
        sgn_gain: ``[gamma_i, K_ir, K_i]`` per entry, shape (m,).
        sliding: ``[B, C, A, B]``, shape (m + r,) (the last ``B`` for ``tanh(nu B)``).
        sliding_sgn: ``[B, C, A]``, its first ``m`` entries.
        sliding_b: ``B``, its first block.
        sliding_c: ``C``.
        sliding_a: ``A``.
        sliding_nu_b: The last ``B``.
        velocities: ``[J (A + K_i int sgn A), s_F, C + K_ir int sgn C, A + K_i int sgn A]``,
            shape (r + m,).
        feedback: ``[s_F, C + K_ir int sgn C, A + K_i int sgn A]``, its last ``m`` entries.
        s_force: ``s_F``.
        motion: ``A + K_i int sgn A``.
        j_motion: ``J (A + K_i int sgn A)``.
        rhs: The first ``3 r`` entries as (r, 3): the right-hand sides of the Gram solve.
    """

    n: int
    r: int
    m: int
    alpha: np.float64
    alpha_r: np.float64
    beta_q: float
    beta_f: np.float64
    eta: np.float64
    kd: Array
    inverse_sqrt_kd: Array
    augmented: Array
    augmented_t: Array
    weighted: Array
    tanh_scale: Array
    tanh: Array
    tanh_sgn: Array
    tanh_nu_b: Array
    exact: npt.NDArray[np.bool_]
    smooth: bool
    sliding_gain: Array
    sgn_gain: Array
    sliding: Array
    sliding_sgn: Array
    sliding_b: Array
    sliding_c: Array
    sliding_a: Array
    sliding_nu_b: Array
    velocities: Array
    feedback: Array
    s_force: Array
    motion: Array
    j_motion: Array
    rhs: Array


def build_workspace(gains: ForceMotionGains, kd: Array, n: int, r: int) -> Workspace:
    """The workspace of an arm of ``n`` joints and ``r`` contact rows.

    Args:
        gains: The gains.
        kd: ``K_d`` per joint, shape (n,) (``gains.kd_vector(n)``).
        n: Joints.
        r: Contact rows.
    """
    g = gains
    m = n + 2 * r
    widths = np.concatenate(
        [np.full(r, g.sgn_width_f), np.full(r, g.sgn_width_r), np.full(n, g.sgn_width_q)]
    )
    exact = widths == 0
    inverse_width = np.divide(1.0, widths, out=np.zeros_like(widths), where=~exact)
    sliding, tanh = np.empty(m + r), np.empty(m + r)
    velocities = np.empty(r + m)
    augmented = np.zeros((r, n + r))
    augmented[:, n:] = g.pinv_damping * np.eye(r)
    return Workspace(
        n=n, r=r, m=m,
        alpha=np.float64(g.alpha), alpha_r=np.float64(g.alpha_r), beta_q=g.beta_q,
        beta_f=np.float64(g.beta_f), eta=np.float64(g.eta),
        kd=kd, inverse_sqrt_kd=1.0 / np.sqrt(kd), augmented=augmented,
        augmented_t=augmented.T, weighted=augmented[:, :n],
        tanh_scale=np.concatenate([inverse_width, np.full(r, g.nu)]),
        tanh=tanh, tanh_sgn=tanh[:m], tanh_nu_b=tanh[m:],
        exact=exact, smooth=bool(np.all(widths > 0)),
        sliding_gain=np.concatenate([np.full(r, g.gamma_p), np.ones(r + n)]),
        sgn_gain=np.concatenate([np.full(r, g.gamma_i), np.full(r, g.ki_r), np.full(n, g.ki)]),
        sliding=sliding, sliding_sgn=sliding[:m], sliding_b=sliding[:r],
        sliding_c=sliding[r : 2 * r], sliding_a=sliding[2 * r : m], sliding_nu_b=sliding[m:],
        velocities=velocities, feedback=velocities[r:], s_force=velocities[r : 2 * r],
        motion=velocities[3 * r :], j_motion=velocities[:r],
        rhs=velocities[: 3 * r].reshape(3, r).T,
    )


def fused_step(
    ws: Workspace, memory: Memory, reading: ArmReading, dt: float
) -> ForceMotionCommand | None:
    """One period of Eq. 13 from the arm's errors.

    Args:
        ws: The workspace.
        memory: The state, advanced in place when the torque is finite.
        reading: The arm's errors.
        dt: Control period [s], > 0 (not checked here).

    Returns:
        The command, or ``None`` with ``memory`` unchanged when the torque is not finite.
    """
    dq, dv, lam_d, J = reading.dq, reading.dv, reading.lam_d, reading.jacobian
    r = ws.r
    # Backward rectangle rule: the latest measurement enters the integrals at once.
    integrals = memory.integrals + reading.errors * dt  # [Delta F, Delta P]
    force_error_integral = integrals[:r]
    surface = dv + dq * ws.alpha
    if memory.anchored:
        elapsed, xi_q0, xi_f0 = memory.elapsed, memory.xi_q0, memory.xi_f0
    else:  # t0: start on both sliding surfaces (no reaching phase)
        elapsed, xi_q0, xi_f0 = 0.0, surface, force_error_integral.copy()
    xi_q = xi_q0 * math.exp(-ws.beta_q * elapsed)
    xi_f = xi_f0 * math.exp(-ws.beta_f * elapsed)
    sliding_q = surface - xi_q  # A
    sliding_f = force_error_integral - xi_f  # B
    ws.sliding_a[...] = sliding_q
    ws.sliding_b[...] = sliding_f
    ws.sliding_nu_b[...] = sliding_f
    sliding_c = ws.sliding_c  # C = Delta Pdot + alpha_r Delta P
    np.multiply(integrals[r:], ws.alpha_r, out=sliding_c)
    sliding_c += reading.p_dot_error
    tanh = ws.tanh  # the smooth sgn of [B, C, A], and tanh(nu B): one tanh
    np.multiply(ws.sliding, ws.tanh_scale, tanh)
    np.tanh(tanh, tanh)
    signs = ws.tanh_sgn
    if not ws.smooth:
        signs = np.where(ws.exact, np.sign(ws.sliding_sgn), signs)
    sgn_integrals = memory.sgn_integrals + signs * dt
    feedback = ws.feedback  # [s_F, C + K_ir int sgn C, A + K_i int sgn A]
    np.multiply(ws.sliding_sgn, ws.sliding_gain, out=feedback)
    feedback += sgn_integrals * ws.sgn_gain
    motion, kd = ws.motion, ws.kd
    if r:
        # K_d J^+ x = J^T G^-1 x and K_d P y = K_d y - J^T G^-1 J y with
        # G = J K_d^-1 J^T + rho^2 I = W W^T, W = [J K_d^-1/2, rho I]: one solve for the
        # three right-hand sides (J motion, s_F, C + ..), views of the velocities buffer.
        np.multiply(J, ws.inverse_sqrt_kd, out=ws.weighted)
        gram = ws.augmented.dot(ws.augmented_t)
        np.dot(J, motion, out=ws.j_motion)
        weights = solve_small_spd(gram, ws.rhs)
        # -(lambda_d - tanh(nu B) - eta s_F) - Xi_f', with Xi_f' = -beta_f Xi_f
        weights[:, 1] += ws.tanh_nu_b + ws.s_force * ws.eta + xi_f * ws.beta_f - lam_d
        parts = weights.T.dot(J)  # rows J^T w_k
        tau_motion = parts[0] - kd * motion  # -K_d P (A + K_i int sgn A)
        tau_force, tau_constraint = parts[1], parts[2]
        tau = tau_motion + tau_force + tau_constraint
    else:
        tau_motion = -kd * motion
        tau_force, tau_constraint = np.zeros(ws.n), np.zeros(ws.n)
        tau = tau_motion
    if np.count_nonzero(np.isfinite(tau)) != ws.n:
        return None
    memory.anchored, memory.elapsed = True, elapsed + dt
    memory.xi_q0[...], memory.xi_f0[...] = xi_q0, xi_f0  # in place: the buffer is shared
    memory.integrals[...], memory.sgn_integrals[...] = integrals, sgn_integrals
    # tuple.__new__: the NamedTuple's own __new__ adds a Python call to every step.
    return tuple.__new__(
        ForceMotionCommand,
        (tau, tau_motion, tau_force, tau_constraint, sliding_q, sliding_f, xi_q, xi_f),
    )
