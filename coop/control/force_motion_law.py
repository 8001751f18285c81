r"""Eq. 13 of the paper, the model-free force-motion law, readable term by term.

For arm :math:`i` with contact rows :math:`J` (:math:`r \times n`),

.. math::

   \tau = -K_v\Delta\dot q - K_p\Delta q - K_i(q)\textstyle\int\mathrm{sgn}(A) + K_d P\,\Xi_q
          + K_{pf} B + K_{if}\textstyle\int\mathrm{sgn}(B)
          - J^T\big(\lambda_d - \tanh(\nu B) - \eta\, s_F\big) - J^T\dot\Xi_f
          + K_{pr}\Delta\dot P + K_{dr}\Delta P + K_{ir}\textstyle\int\mathrm{sgn}(C),

with the sliding variables :math:`A = \Delta\dot q + \alpha\Delta q - \Xi_q`,
:math:`B = \Delta F - \Xi_f`, :math:`C = \Delta\dot P + \alpha_r\Delta P`,
:math:`s_F = \gamma_p B + \gamma_i\int\mathrm{sgn}(B)` and every gain matrix built from
:math:`K_d`, :math:`J^+ = K_d^{-1}J^T(JK_d^{-1}J^T + \rho^2 I)^{-1}` and :math:`P = I - J^+J`.
:func:`force_motion_torque` is that sum, one line per term. The signs (the printed equation
lost some), the two choices the paper leaves open and the gain tuning are derived in
``docs/force_motion_controller.md``.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import NamedTuple, NoReturn

import numpy as np
import numpy.typing as npt

from coop._checks import checked_vector, is_finite_real, is_positive
from coop._numerics import solve_small_spd
from coop.control.channel import ArmSignals, check_arm_inputs
from coop.exceptions import ControllerError

Array = npt.NDArray[np.float64]

CONTROL_PERIOD = 1e-3
"""Control period [s] the default gains are designed for (the scenarios' ``dt``)."""


def damping_for_sampling(
    rotor_inertia: npt.ArrayLike, dt: float = CONTROL_PERIOD, ratio: float = 0.5
) -> Array:
    r"""Joint damping :math:`K_d` that keeps the sampled velocity loop stable for any load.

    :math:`K_{d,j} = \text{ratio}\cdot I_j / dt` with :math:`I_j` a lower bound of joint
    :math:`j`'s inertia (the rotor inertia reflected through the gear). Since
    :math:`M(q) \succeq \mathrm{diag}(I)`, the eigenvalues of :math:`dt\,M^{-1}K_d` are at
    most ``ratio`` for every configuration and payload (docs/force_motion_controller.md).

    Args:
        rotor_inertia: Lower bounds of the joint inertias [kg m^2], shape (n,), > 0.
        dt: Control period [s], > 0.
        ratio: Largest :math:`dt\,\lambda(M^{-1}K_d)` allowed, in (0, 2).

    Returns:
        :math:`K_d` [N m s/rad], shape (n,).

    Raises:
        ControllerError: Non-positive inertias, ``dt`` or a ratio outside (0, 2).
    """
    inertia = np.asarray(rotor_inertia, dtype=float)
    if inertia.ndim != 1 or not np.isfinite(inertia).all() or np.any(inertia <= 0):
        raise ControllerError(
            f"damping_for_sampling: rotor_inertia must be positive values [kg m^2] of shape "
            f"(n,), got {rotor_inertia!r}"
        )
    if not is_positive(dt):
        raise ControllerError(f"damping_for_sampling: dt must be > 0 [s], got {dt!r}")
    if not (is_finite_real(ratio) and 0 < ratio < 2):
        raise ControllerError(f"damping_for_sampling: ratio must be in (0, 2), got {ratio!r}")
    return ratio * inertia / dt


_STRICTLY_POSITIVE = frozenset({"alpha", "beta_q", "beta_f"})


@dataclass(frozen=True)
class ForceMotionGains:
    r"""Gains of Eq. 13.

    ``kd`` belongs to the arm and has no default: derive it from the arm's rotor inertias
    with :meth:`for_rotor_inertia`. The other defaults are rates chosen for a 1 ms control
    period (:data:`CONTROL_PERIOD`), sized on the PA10-7C scenarios; the reasoning behind
    each is in docs/force_motion_controller.md ("Choosing the gains").

    Attributes:
        kd: :math:`K_d` [N m s/rad], scalar or per joint (n,), > 0.
        alpha: :math:`\alpha` [1/s], > 0.
        ki: :math:`K_i` [rad/s^2], >= 0.
        beta_q: :math:`\beta_q` [1/s], > 0.
        gamma_p: :math:`\gamma_p` [m/(N s^2)], >= 0.
        gamma_i: :math:`\gamma_i` [m/s^2], >= 0.
        eta: :math:`\eta` [N s/m], >= 0.
        nu: :math:`\nu` [1/(N s)], >= 0.
        beta_f: :math:`\beta_f` [1/s], > 0.
        alpha_r: :math:`\alpha_r` [1/s], >= 0.
        ki_r: :math:`K_{ir}` [m/s^2], >= 0 (0: the printed Eq. 13).
        sgn_width_q: Width of the smooth sgn of :math:`A` [rad/s], >= 0 (0: exact sign).
        sgn_width_f: Width of the smooth sgn of :math:`B` [N s], >= 0 (0: exact sign).
        sgn_width_r: Width of the smooth sgn of :math:`C` [m/s], >= 0 (0: exact sign).
        pinv_damping: :math:`\rho` of the damped pseudo-inverse [m/rad], >= 0.
    """

    kd: float | tuple[float, ...]
    alpha: float = 10.0
    ki: float = 10.0
    beta_q: float = 10.0
    gamma_p: float = 0.07
    gamma_i: float = 0.005
    eta: float = 5000.0
    nu: float = 10.0
    beta_f: float = 50.0
    alpha_r: float = 10.0
    ki_r: float = 10.0
    sgn_width_q: float = 0.1
    sgn_width_f: float = 0.01
    sgn_width_r: float = 0.1
    pinv_damping: float = 1e-6

    def __post_init__(self) -> None:
        kd = np.atleast_1d(np.asarray(self.kd, dtype=float))
        if kd.ndim != 1 or not np.isfinite(kd).all() or np.any(kd <= 0):
            raise ControllerError(
                f"ForceMotionGains: kd must be > 0 [N m s/rad], a scalar or one per joint, "
                f"got {self.kd!r}"
            )
        if kd.size > 1:
            object.__setattr__(self, "kd", tuple(float(x) for x in kd))
        for field in fields(self)[1:]:
            value = getattr(self, field.name)
            positive = field.name in _STRICTLY_POSITIVE
            if not (is_finite_real(value) and (value > 0 if positive else value >= 0)):
                raise ControllerError(
                    f"ForceMotionGains: {field.name} must be finite and "
                    f"{'> 0' if positive else '>= 0'}, got {value!r}"
                )

    @classmethod
    def for_rotor_inertia(
        cls,
        rotor_inertia: npt.ArrayLike,
        dt: float = CONTROL_PERIOD,
        ratio: float = 0.5,
        **gains: float,
    ) -> ForceMotionGains:
        """The gains of an arm: ``kd`` from its rotor inertias, the others default or given.

        Args:
            rotor_inertia: The arm's rotor inertias [kg m^2], shape (n,), > 0 (for the PA10,
                ``coop.PA10_ARMATURE``).
            dt: Control period [s] (the other defaults are designed for 1 ms).
            ratio: See :func:`damping_for_sampling`.
            **gains: Any other field of :class:`ForceMotionGains`.

        Returns:
            ``ForceMotionGains(kd=damping_for_sampling(rotor_inertia, dt, ratio), **gains)``.

        Raises:
            ControllerError: Bad inertias, ``dt``, ratio or gains.
        """
        kd = damping_for_sampling(rotor_inertia, dt, ratio)
        return cls(kd=tuple(float(x) for x in kd), **gains)

    def kd_vector(self, n: int) -> Array:
        """``K_d`` as a vector of ``n`` joints.

        Raises:
            ControllerError: ``kd`` has neither 1 nor ``n`` entries.
        """
        kd = np.atleast_1d(np.asarray(self.kd, dtype=float))
        if kd.size == 1:
            return np.full(n, float(kd[0]))
        if kd.size != n:
            raise ControllerError(
                f"ForceMotionGains: kd has {kd.size} entries but the arm has {n} joints"
            )
        return kd.copy()


class ForceMotionCommand(NamedTuple):
    """One control step's output.

    Attributes:
        tau: Joint torques, shape (n,) [N m] (before any saturation).
        tau_motion: Its tangent part ``-K_d P (A + K_i int sgn A)``, shape (n,).
        tau_force: Its force part (``K_pf``, ``K_if``, ``lambda_d``, ``tanh``, ``eta``,
            ``Xi_f`` terms), shape (n,).
        tau_constraint: Its constraint-velocity part (``K_pr``, ``K_dr``, ``K_ir``),
            shape (n,).
        sliding_q: ``A``, shape (n,) [rad/s].
        sliding_f: ``B``, shape (r,) [N s].
        xi_q: ``Xi_q``, shape (n,) [rad/s].
        xi_f: ``Xi_f``, shape (r,) [N s].
    """

    tau: Array
    tau_motion: Array
    tau_force: Array
    tau_constraint: Array
    sliding_q: Array
    sliding_f: Array
    xi_q: Array
    xi_f: Array


class ForceMotionState(NamedTuple):
    """The law's memory between control periods.

    Attributes:
        anchored: ``False`` until the first step after a reset fixes ``t0``.
        elapsed: ``t - t0`` at the next step [s].
        xi_q0: ``Delta qdot(t0) + alpha Delta q(t0)``, shape (n,) [rad/s].
        xi_f0: ``Delta F(t0)``, shape (r,) [N s].
        sgn_a_integral: ``int sgn(A) dt``, shape (n,) [s].
        force_error_integral: ``Delta F = int (lambda - lambda_d) dt``, shape (r,) [N s].
        sgn_b_integral: ``int sgn(B) dt``, shape (r,) [s].
        p_error_integral: ``Delta P = int (Pdot - Pdot_d) dt``, shape (r,) [m, rad].
        sgn_c_integral: ``int sgn(C) dt``, shape (r,) [s].
    """

    anchored: bool
    elapsed: float
    xi_q0: Array
    xi_f0: Array
    sgn_a_integral: Array
    force_error_integral: Array
    sgn_b_integral: Array
    p_error_integral: Array
    sgn_c_integral: Array

    @classmethod
    def zero(cls, n: int, r: int, force_integral: Array | None = None) -> ForceMotionState:
        """The memory after a reset: nothing integrated, ``t0`` not yet anchored.

        Args:
            n: The arm's joints.
            r: Its contact rows.
            force_integral: ``Delta F`` accumulated before ``t0`` [N s], shape (r,); zero if
                ``None``.
        """
        force = np.zeros(r) if force_integral is None else np.array(force_integral, dtype=float)
        return cls(False, 0.0, np.zeros(n), np.zeros(r), np.zeros(n), force, np.zeros(r),
                   np.zeros(r), np.zeros(r))


def check_state(label: str, state: ForceMotionState, n: int, r: int) -> ForceMotionState:
    """``state`` with float arrays, checked for an arm of ``n`` joints and ``r`` rows.

    Raises:
        ControllerError: A misshaped or non-finite array, or ``elapsed < 0``.
    """
    sizes = {"xi_q0": n, "xi_f0": r, "sgn_a_integral": n, "force_error_integral": r,
             "sgn_b_integral": r, "p_error_integral": r, "sgn_c_integral": r}
    arrays = {
        name: checked_vector(getattr(state, name), size, f"{label}: state.{name}")
        for name, size in sizes.items()
    }
    if not (is_finite_real(state.elapsed) and state.elapsed >= 0):
        raise ControllerError(f"{label}: state.elapsed must be >= 0 [s], got {state.elapsed!r}")
    return state._replace(anchored=bool(state.anchored), elapsed=float(state.elapsed), **arrays)


def smooth_sign(x: Array, width: float) -> Array:
    """``tanh(x / width)``, or ``sign(x)`` when ``width`` is 0."""
    if width > 0.0:
        return np.tanh(x / width)
    return np.sign(x)


def weighted_pseudo_inverse(jacobian: Array, kd: Array, damping: float) -> Array:
    r""":math:`J^+ = K_d^{-1} J^T (J K_d^{-1} J^T + \rho^2 I)^{-1}`, shape (n, r).

    All NaN when :math:`J K_d^{-1} J^T + \rho^2 I` is singular.
    """
    weighted = jacobian / kd  # J K_d^-1
    gram = weighted @ jacobian.T + damping**2 * np.eye(len(jacobian))
    try:
        return np.linalg.solve(gram, weighted).T
    except np.linalg.LinAlgError:
        return np.full(jacobian.T.shape, np.nan)


def force_motion_torque(
    gains: ForceMotionGains,
    state: ForceMotionState,
    measured: ArmSignals,
    desired: ArmSignals,
    jacobian: npt.ArrayLike,
    dt: float,
) -> tuple[ForceMotionCommand, ForceMotionState]:
    r"""One control period of Eq. 13, term by term (the module docstring's sum).

    The reference implementation: :class:`~coop.ForceMotionController` computes the same
    with fused buffers (``coop/control/_force_motion_kernel.py``), and the tests hold the two
    together.

    Args:
        gains: The gains.
        state: The memory before this period; its arrays fix ``n`` and ``r``.
        measured: Measured ``q, v`` (n,) [rad, rad/s], ``lam`` [N], ``p_dot`` (r,).
        desired: Desired ``q_d, v_d`` (n,), ``lam_d``, ``p_dot_d`` (r,).
        jacobian: The arm's own block of ``J_Phi`` at the measured configuration, (r, n).
        dt: Control period [s], > 0.

    Returns:
        The command and the memory after this period.

    Raises:
        ControllerError: Bad shapes or values, or no finite torque (the error names why).
    """
    n, r = np.size(state.xi_q0), np.size(state.xi_f0)
    state = check_state("force_motion_torque", state, n, r)
    check_arm_inputs("force_motion_torque", n, r, measured, desired, jacobian, dt)
    g, J, kd = gains, np.asarray(jacobian, dtype=float), gains.kd_vector(n)
    K_d = np.diag(kd)
    J_plus = weighted_pseudo_inverse(J, kd, g.pinv_damping)
    P = np.eye(n) - J_plus @ J
    dq, dv = measured.q - desired.q, measured.v - desired.v
    dP_dot = measured.p_dot - desired.p_dot  # Delta Pdot
    dF = state.force_error_integral + dt * (measured.lam - desired.lam)  # Delta F
    dP = state.p_error_integral + dt * dP_dot  # Delta P
    if state.anchored:
        elapsed, xi_q0, xi_f0 = state.elapsed, state.xi_q0, state.xi_f0
    else:  # t0: start on both sliding surfaces, A(t0) = 0 and B(t0) = 0
        elapsed, xi_q0, xi_f0 = 0.0, dv + g.alpha * dq, dF
    xi_q = xi_q0 * np.exp(-g.beta_q * elapsed)
    xi_f = xi_f0 * np.exp(-g.beta_f * elapsed)
    xi_f_rate = -g.beta_f * xi_f
    A = dv + g.alpha * dq - xi_q
    B = dF - xi_f
    C = dP_dot + g.alpha_r * dP
    int_sgn_A = state.sgn_a_integral + dt * smooth_sign(A, g.sgn_width_q)
    int_sgn_B = state.sgn_b_integral + dt * smooth_sign(B, g.sgn_width_f)
    int_sgn_C = state.sgn_c_integral + dt * smooth_sign(C, g.sgn_width_r)
    s_F = g.gamma_p * B + g.gamma_i * int_sgn_B
    K_v, K_p, K_i = K_d @ P, g.alpha * K_d @ P, g.ki * K_d @ P
    K_pf, K_if = g.gamma_p * K_d @ J_plus, g.gamma_i * K_d @ J_plus
    K_pr, K_dr, K_ir = K_d @ J_plus, g.alpha_r * K_d @ J_plus, g.ki_r * K_d @ J_plus
    tau_motion = -K_v @ dv - K_p @ dq - K_i @ int_sgn_A + K_d @ P @ xi_q
    tau_force = (
        K_pf @ B + K_if @ int_sgn_B
        - J.T @ (desired.lam - np.tanh(g.nu * B) - g.eta * s_F)
        - J.T @ xi_f_rate
    )
    tau_constraint = K_pr @ dP_dot + K_dr @ dP + K_ir @ int_sgn_C
    tau = tau_motion + tau_force + tau_constraint
    if not np.isfinite(tau).all():
        diagnose_step("force_motion_torque", g, n, r, measured, desired, J, dt)
    command = ForceMotionCommand(tau, tau_motion, tau_force, tau_constraint, A, B, xi_q, xi_f)
    after = ForceMotionState(True, elapsed + dt, xi_q0, xi_f0, int_sgn_A, dF, int_sgn_B, dP,
                             int_sgn_C)
    return command, after


def diagnose_step(
    label: str,
    gains: ForceMotionGains,
    n: int,
    r: int,
    measured: ArmSignals,
    desired: ArmSignals,
    jacobian: npt.ArrayLike,
    dt: float,
) -> NoReturn:
    r"""Raise the error that explains why a step of Eq. 13 gave no finite torque.

    In order: a bad input (:func:`~coop.control.channel.check_arm_inputs`), a singular
    :math:`J K_d^{-1} J^T + \rho^2 I` (dependent contact rows without damping), else an
    overflow.

    Args:
        label: Who failed, for the message.
        gains: The gains of the step.
        n: The arm's joints.
        r: Its contact rows.
        measured: The step's measured signals.
        desired: Its desired signals.
        jacobian: Its arm block of ``J_Phi``, shape (r, n).
        dt: Its control period [s].

    Raises:
        ControllerError: Always.
    """
    check_arm_inputs(label, n, r, measured, desired, jacobian, dt)
    if r:
        weighted = np.asarray(jacobian, dtype=float) / np.sqrt(gains.kd_vector(n))
        gram = weighted @ weighted.T + gains.pinv_damping**2 * np.eye(r)
        if not np.isfinite(solve_small_spd(gram, np.eye(r))).all():
            raise ControllerError(
                f"{label}: J K_d^-1 J^T + rho^2 I is singular (dependent contact rows with "
                "pinv_damping = 0)"
            )
    raise ControllerError(f"{label}: the torque overflowed (inputs too large)")
