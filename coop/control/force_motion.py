r"""The decentralised model-free force-motion controller of the paper (Section III, Eq. 13).

One :class:`ForceMotionController` runs per arm. It reads only that arm's joints, its own
rows of :math:`J_\Phi`, the measured :math:`q, \dot q, \lambda` and the planner's
:math:`q_d, \dot q_d, \lambda_d`; it never reads :math:`M`, :math:`h` or gravity torques
(it holds no model at all).

**The law.** For arm :math:`i` with contact rows :math:`J = J_{\Phi,i}[:, \text{arm } i]`
(:math:`r \times n`),

.. math::

   \tau = -K_d\, s \;-\; J^T\big(\lambda_d - \tanh(\nu B) - \eta\, s_F\big) \;-\; J^T \dot\Xi_f,
   \qquad
   s = P\,\big(A + K_i \textstyle\int \mathrm{sgn}(A)\big) \;-\; J^+\big(s_F + C
   + K_{ir}\textstyle\int \mathrm{sgn}(C)\big),

with

* :math:`\Delta q = q - q_d`, the sliding variable
  :math:`A = \Delta\dot q + \alpha\Delta q - \Xi_q`,
  :math:`\Xi_q = (\Delta\dot q(t_0) + \alpha\Delta q(t_0))\,e^{-\beta_q (t - t_0)}`;
* :math:`\Delta F = \int (\lambda - \lambda_d)\,dt`, :math:`B = \Delta F - \Xi_f`,
  :math:`\Xi_f = \Delta F(t_0)\,e^{-\beta_f (t - t_0)}`, and
  :math:`s_F = \gamma_p B + \gamma_i \int \mathrm{sgn}(B)`;
* :math:`\Delta\dot P = \dot P - \dot P_d`, where :math:`\dot P = J_{\Phi,i}[:, \text{others}]\,
  \dot q_{\text{others}}` is the rate of arm :math:`i`'s contact functions due to every other
  coordinate (the object, moved by the other arms: the paper's
  :math:`\dot P_i = \sum_{j \ne i} J_{\Phi j}\dot q_j`), :math:`\dot P_d` the same with the
  desired velocities, :math:`\Delta P = \int \Delta\dot P\,dt`, and the constraint sliding
  variable :math:`C = \Delta\dot P + \alpha_r \Delta P`;
* :math:`J^+ = K_d^{-1} J^T (J K_d^{-1} J^T + \rho^2 I)^{-1}` and :math:`P = I - J^+ J`.

Expanding :math:`-K_d s` gives every term of Eq. 13 with its gain matrix:
:math:`-K_v\Delta\dot q - K_p\Delta q - K_i(q)\int\mathrm{sgn}(A)` with :math:`K_v = K_d P`,
:math:`K_p = K_d P\alpha`, :math:`K_i(q) = K_d P K_i`;
:math:`+K_{pf} B + K_{if}\int\mathrm{sgn}(B)` with :math:`K_{pf} = K_d\gamma_p J^+`,
:math:`K_{if} = K_d\gamma_i J^+`; :math:`+K_{pr}\Delta\dot P + K_{dr}\Delta P` with
:math:`K_{pr} = K_d J^+`, :math:`K_{dr} = K_d\alpha_r J^+`; and :math:`+K_d P\,\Xi_q`, the
exponentially vanishing term that, with :math:`\Xi_f`, puts the arm on both sliding surfaces
at :math:`t_0` (the printed equation keeps :math:`\Xi_q` inside :math:`A` only).

**Signs** (the printed Eq. 13 lost some). Conventions: :math:`M\ddot q + h = \tau + J_\Phi^T
\lambda`, :math:`\lambda > 0` is compression, so the environment pushes the tip along
:math:`+\partial\Phi/\partial q`, and a torque :math:`-J^T f` presses the tip with :math:`f`
(against a fixed surface, at rest and without other torques, exactly :math:`\lambda = f`).
Each term is chosen as negative feedback of its own error:

* motion, :math:`-K_d P(A + \dots)`: a positive :math:`\Delta\dot q` or :math:`\Delta q` must
  meet a torque against it, hence :math:`A = \Delta\dot q + \alpha\Delta q` (the printed
  :math:`-\alpha` would make the surface :math:`A = 0` unstable,
  :math:`\Delta q \propto e^{+\alpha t}`), and :math:`\Xi_q` uses the same :math:`\alpha`
  (the paper's :math:`\alpha_q`) so that :math:`A(t_0) = 0`;
* force feedforward :math:`-J^T\lambda_d`: presses with :math:`\lambda_d`, as printed;
* force feedback: when the contact presses too hard (:math:`\lambda > \lambda_d`, so
  :math:`B` grows) the torque must pull the tip out, i.e. act along :math:`+J^T` (and along
  :math:`+K_d J^+ = +J^T (J K_d^{-1} J^T)^{-1}`): hence :math:`+\eta J^T s_F` and
  :math:`+J^T\tanh(\nu B)` (as printed inside :math:`-J^T(\lambda_d - \tanh(\nu B) -
  \eta(\dots))`) and :math:`+K_{pf}B + K_{if}\int\mathrm{sgn}(B)` (printed with a minus,
  which would be positive feedback);
* :math:`-J^T\dot\Xi_f`: at rest against the surface the normal torque gives
  :math:`\lambda \approx \lambda_d - \tanh(\nu B) - \eta s_F - \dots + \dot\Xi_f`, so
  :math:`\dot B = \Delta\lambda - \dot\Xi_f` loses the rate of :math:`\Xi_f`: as printed;
* constraint velocities: while the contact holds, :math:`J\dot q + \dot P = \dot\Phi \approx
  0`, so :math:`\Delta\dot P \approx -J\Delta\dot q` and :math:`\Delta P \approx -J\Delta q`:
  the arm's own motion error along its constrained directions. Negative feedback of it is
  :math:`-K_d J^+ J(\Delta\dot q + \alpha_r\Delta q) = +K_{pr}\Delta\dot P + K_{dr}\Delta P`
  (printed with minus signs). With it :math:`s \approx \Delta\dot q + \alpha P\Delta q +
  \alpha_r (I - P)\Delta q + \dots`: damping of the whole joint velocity error, which is how
  an arm follows (and holds) the object the arms move together.

**Two choices the paper leaves open.**

* :math:`J^+` is weighted by :math:`K_d^{-1}` (the Moore-Penrose one of Eq. 7 when
  :math:`K_d` is a scalar). With a per-joint :math:`K_d` this keeps every feedback matrix
  symmetric: :math:`K_d P = K_d - J^T\Lambda J` and :math:`K_d J^+ J = J^T \Lambda J` with
  :math:`\Lambda = (J K_d^{-1} J^T)^{-1}`, both positive semi-definite and summing to
  :math:`K_d` (a passive split of the joint damping into tangent and normal parts).
* :math:`K_{ir}\int\mathrm{sgn}(C)`, the second-order sliding term of the constraint
  part, is not printed; it mirrors :math:`K_i\int\mathrm{sgn}(A)` of the tangent part. In
  the directions that move the object, :math:`\Delta F` is only the object's momentum
  (Newton: the net force error accelerates it), so nothing else integrates the object's
  position error: without it (``ki_r = 0``, the printed law) a constant disturbance in the
  normal spaces, such as the arms' own weight pressing on the object (which a model-free
  law cannot know), leaves the object displaced by it over the proportional stiffness
  :math:`\alpha_r\Lambda`: several millimetres, still drifting after 2 s on ``three_pa10``.

**Discrete time.** :meth:`ForceMotionController.step` is called once per control period
``dt``. It first adds the current errors to the integrals :math:`\Delta F, \Delta P`
(backward rectangle rule: the latest force measurement acts at once, which halves the delay
of the force loop), anchors :math:`t_0` at the first call after
:meth:`~ForceMotionController.reset` (so :math:`A(t_0) = 0` and :math:`B(t_0) = 0`: no
reaching phase), adds :math:`\mathrm{sgn}(A), \mathrm{sgn}(B), \mathrm{sgn}(C)` to theirs,
computes :math:`\tau`, and advances :math:`t - t_0` by ``dt``.

**Smooth sgn.** :math:`\mathrm{sgn}(x)` is :math:`\tanh(x / w)` with a width :math:`w`
(:attr:`ForceMotionGains.sgn_width_q`, :attr:`~ForceMotionGains.sgn_width_f`,
:attr:`~ForceMotionGains.sgn_width_r`), so the integrals do not chatter at the sampling
rate; a width of 0 gives the exact sign. The defaults use the smooth one.

**Force references.** :math:`\lambda_d` must be consistent with the configuration it is used
at: a squeeze computed once at :math:`q_0` (world-frame forces for point contacts) stops being
internal when the object turns, and tracking it exactly then makes the object's rotation
unstable. Recompute it from the current configuration (``coop.internal_contact_forces`` and
``coop.load_contact_forces``) as the planner's reference.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import NamedTuple, NoReturn

import numpy as np
import numpy.typing as npt

from coop._checks import checked_vector
from coop._numerics import FLOAT64, REAL_TYPES, solve_small_spd
from coop.exceptions import ControllerError
from coop.model.pa10 import PA10_ARMATURE
from coop.model.system import CooperativeSystem

Array = npt.NDArray[np.float64]
IndexArray = npt.NDArray[np.intp]

_INF = math.inf
_UNREAD = object()  # no channel read yet

CONTROL_PERIOD = 1e-3
"""Control period [s] the default gains are designed for (the scenarios' ``dt``)."""


def damping_for_sampling(
    rotor_inertia: npt.ArrayLike, dt: float = CONTROL_PERIOD, ratio: float = 0.5
) -> Array:
    r"""Joint damping :math:`K_d` that keeps the sampled velocity loop stable for any load.

    :math:`K_{d,j} = \text{ratio}\cdot I_j / dt` with :math:`I_j` a lower bound of joint
    :math:`j`'s inertia (the rotor inertia reflected through the gear, a datasheet constant).
    Since :math:`M(q) \succeq \mathrm{diag}(I)` for every configuration and payload, the
    eigenvalues of :math:`dt\,M^{-1}K_d` are at most ``ratio``: the discrete velocity loop
    :math:`\dot q^+ = (I - dt\,M^{-1}K_d)\dot q` never oscillates (ratio < 1) nor diverges
    (ratio < 2), while the joints with heavy rotors get proportionally stiff damping.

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
    if not (np.isfinite(dt) and dt > 0):
        raise ControllerError(f"damping_for_sampling: dt must be > 0 [s], got {dt!r}")
    if not (0 < ratio < 2):
        raise ControllerError(f"damping_for_sampling: ratio must be in (0, 2), got {ratio!r}")
    return ratio * inertia / dt


@dataclass(frozen=True)
class ForceMotionGains:
    r"""Gains of Eq. 13 (see the module docstring for where each enters).

    The defaults are chosen once, for the PA10-7C at a 1 ms control period, from a ladder of
    time scales below the sampling rate (1000 1/s):

    * ``kd``: :func:`damping_for_sampling` of the PA10 rotor inertias (``coop.PA10_ARMATURE``,
      a lower bound of each joint's inertia whatever the links weigh) at 1 ms, ratio 0.5:
      (375, 375, 106, 106, 2.9, 2.9, 2.9) N m s/rad: the sampled velocity loop is stable for
      any link masses or payload (it depends on the rotors only); its bandwidth
      :math:`K_d / M_{jj}` is 70-500 1/s over the arm.
    * Force loop: at a rigid contact the force-error integral :math:`\Delta F` decays at
      :math:`K_f = \gamma_p(\eta + \Lambda)`, where :math:`\eta` acts through
      :math:`J^T` (static gain exactly 1 for one arm on a fixed surface, whatever the model)
      and :math:`\Lambda = (J K_d^{-1} J^T)^{-1}` is the tip damping of :math:`K_d` (through
      :math:`K_{pf}`), 20-6100 N s/m over the directions and postures of the scenarios.
      ``eta`` = 5000 N s/m dominates it so that :math:`K_f` varies by about 2 instead of
      300 across directions; ``gamma_p`` = 0.07 m/(N s^2) puts :math:`K_f\,dt` at 0.47 on
      ``pa10_wall`` (:math:`\Lambda \approx 1700`) and below 0.8 everywhere: the sampled
      first-order loop :math:`\Delta F^+ = (1 - K_f dt)\Delta F` never oscillates
      (:math:`K_f\,dt < 1`).
    * Learning integrals (the second-order sliding terms that absorb what the model-free law
      does not know, gravity above all): each builds its compensation at a saturated rate
      chosen to reach the largest PA10 disturbance in about 20 ms, and its sgn is smooth
      over 10 steps of that rate. ``ki`` = 10 rad/s^2: :math:`K_d K_i` = 3750 N m/s reaches
      the shoulder's gravity torque (about 70 N m) in 19 ms; ``sgn_width_q`` =
      :math:`10 K_i dt` = 0.1 rad/s. ``ki_r`` = 10 m/s^2: with the weakest tip damping
      :math:`\Lambda \approx 60` N s/m it reaches the 13 N by which the arm's weight loads
      the wall contact in 22 ms; ``sgn_width_r`` = 0.1 m/s. Both boundary layers thus act
      at :math:`K/w` = 100 1/s, below the force loop and the heavy joints' velocity loops.
    * ``gamma_i`` = 0.005 m/s^2 with ``sgn_width_f`` = 0.01 N s (the integral of a 1 N
      error over 10 ms): the second-order force term adds at most
      :math:`(\eta + \Lambda)\gamma_i \approx 35` N/s, a slow correction of force biases
      that does not compete with the proportional force loop. ``nu`` = 10 1/(N s): the
      bounded :math:`\tanh(\nu B)` term (at most 1 N) saturates at 0.1 N s.
      ``beta_f`` = 50 1/s: :math:`\Xi_f` fades in 20 ms.
    * Positions: ``alpha`` = ``alpha_r`` = 10 1/s, the decay rate of the joint error on the
      sliding surfaces (tangent and constrained directions alike), a decade below the
      learning integrals and at least 7 times below every velocity loop so that the cascade
      holds; ``beta_q`` = ``alpha``, so :math:`\Xi_q` fades at the same rate and the error
      decays as :math:`e^{-\alpha t}` from :math:`t_0`.
    * ``pinv_damping`` :math:`\rho` = 1e-6: negligible away from singular postures, it keeps
      :math:`J^+` finite at them.

    Another arm or period needs its own ``kd`` (:func:`damping_for_sampling` of its rotor
    inertias) and, with it, ``gamma_p`` by the same rule.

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

    kd: float | tuple[float, ...] = tuple(
        float(x) for x in damping_for_sampling(PA10_ARMATURE)
    )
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
        strictly_positive = {"alpha", "beta_q", "beta_f"}
        for field in fields(self):
            if field.name == "kd":
                continue
            value = getattr(self, field.name)
            try:
                number = float(value)
            except (TypeError, ValueError):
                raise ControllerError(
                    f"ForceMotionGains: {field.name} must be a number, got {value!r}"
                ) from None
            positive = field.name in strictly_positive
            if not np.isfinite(number) or number < 0 or (positive and number == 0):
                bound = "> 0" if positive else ">= 0"
                raise ControllerError(
                    f"ForceMotionGains: {field.name} must be finite and {bound}, got {value!r}"
                )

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


class ArmSignals(NamedTuple):
    """What one arm's controller reads, measured or desired.

    Attributes:
        q: Joint positions, shape (n,) [rad].
        v: Joint velocities, shape (n,) [rad/s].
        lam: The arm's contact multipliers, shape (r,) [N, N m].
        p_dot: Rate of the arm's contact functions due to every other coordinate (the
            object), shape (r,) [m/s, rad/s]: ``J_Phi[rows, others] @ qdot[others]``.
    """

    q: Array
    v: Array
    lam: Array
    p_dot: Array


class ForceMotionCommand(NamedTuple):
    """One control step's output.

    Attributes:
        tau: Joint torques, shape (n,) [N m] (before any saturation).
        tau_motion: Its tangent part ``-K_d P (A + K_i int sgn A)``, shape (n,).
        tau_force: Its force part (``K_pf``, ``K_if``, ``lambda_d``, ``tanh``, ``eta``,
            ``Xi_f`` terms), shape (n,).
        tau_constraint: Its constraint-velocity part (``K_pr``, ``K_dr``), shape (n,).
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
    """The controller's memory.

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


def smooth_sign(x: Array, width: float) -> Array:
    """``tanh(x / width)``, or ``sign(x)`` when ``width`` is 0."""
    if width > 0.0:
        return np.tanh(x / width)
    return np.sign(x)


def _index(indices: IndexArray) -> slice | IndexArray:
    """A slice when the indices are contiguous (a view, no copy), else the indices."""
    if indices.size and np.array_equal(indices, np.arange(indices[0], indices[0] + indices.size)):
        return slice(int(indices[0]), int(indices[0]) + int(indices.size))
    return indices


@dataclass(frozen=True, eq=False)
class ArmChannel:
    """Where one arm's signals sit in the whole system's arrays.

    Attributes:
        arm: Arm index.
        q_indices: The arm's coordinates in ``q``, shape (n,).
        v_indices: Its velocities in ``v`` (and torques in ``tau``), shape (n,).
        rows: Its contacts' rows in the stacked ``Phi``, ``J_Phi``, ``lambda``, shape (r,).
        other_v: Every other velocity index (the other arms, the object), shape (nv - n,).
    """

    arm: int
    q_indices: IndexArray
    v_indices: IndexArray
    rows: IndexArray
    other_v: IndexArray

    def __post_init__(self) -> None:
        # Slices where possible: the per-step reads are then views.
        object.__setattr__(self, "_q", _index(self.q_indices))
        object.__setattr__(self, "_v", _index(self.v_indices))
        object.__setattr__(self, "_rows", _index(self.rows))

    @classmethod
    def from_system(cls, system: CooperativeSystem, arm: int) -> ArmChannel:
        """The channel of arm ``arm`` of ``system``.

        Raises:
            ControllerError: No such arm, or an arm whose ``nq`` differs from its ``nv``.
        """
        if not (isinstance(arm, int | np.integer) and 0 <= arm < len(system.arms)):
            raise ControllerError(
                f"ArmChannel: arm={arm!r} is not an arm index in [0, {len(system.arms)})"
            )
        info = system.arms[arm]
        if info.q_indices.size != info.v_indices.size:
            raise ControllerError(
                f"ArmChannel: {info.name} has nq={info.q_indices.size} != nv="
                f"{info.v_indices.size}; the controller needs Delta q = q - q_d"
            )
        rows = [np.arange(c.rows.start, c.rows.stop) for c in system.contacts_of_arm(arm)]
        return cls(
            arm=int(arm),
            q_indices=info.q_indices,
            v_indices=info.v_indices,
            rows=np.concatenate(rows).astype(np.intp) if rows else np.zeros(0, np.intp),
            other_v=np.setdiff1d(np.arange(system.nv), info.v_indices).astype(np.intp),
        )

    def arm_jacobian(self, contact_jacobian: Array) -> Array:
        """The arm's own block ``J_Phi[rows, arm]``, shape (r, n)."""
        return np.asarray(contact_jacobian)[self._rows][:, self._v]  # type: ignore[attr-defined]

    def signals(
        self, q: npt.ArrayLike, v: npt.ArrayLike, lam: npt.ArrayLike, contact_jacobian: Array
    ) -> ArmSignals:
        """The arm's :class:`ArmSignals` from whole-system arrays.

        ``p_dot = J_Phi[rows, others] @ v[others]``, computed as
        ``J_Phi[rows] @ v - J_Phi[rows, arm] @ v[arm]`` (views only).

        Args:
            q: Configuration, shape (nq,).
            v: Velocity, shape (nv,).
            lam: Stacked contact multipliers, shape (n_contact_rows,).
            contact_jacobian: Stacked ``J_Phi``, shape (n_contact_rows, nv).

        Returns:
            The arm's positions, velocities, multipliers and ``p_dot``.
        """
        v_array = np.asarray(v, dtype=float)
        rows = np.asarray(contact_jacobian)[self._rows]  # type: ignore[attr-defined]
        v_arm = v_array[self._v]  # type: ignore[attr-defined]
        return ArmSignals(
            q=np.asarray(q, dtype=float)[self._q],  # type: ignore[attr-defined]
            v=v_arm,
            lam=np.asarray(lam, dtype=float)[self._rows],  # type: ignore[attr-defined]
            p_dot=rows @ v_array - rows[:, self._v] @ v_arm,  # type: ignore[attr-defined]
        )


class ForceMotionController:
    """Eq. 13 for one arm: model-free, decentralised, with explicit integrator state.

    Attributes:
        gains: The gains.
        n_joints: ``n``, the arm's joints.
        n_rows: ``r``, the arm's contact rows.
        channel: Where the arm sits in a cooperative system, or ``None``
            (see :meth:`for_arm`).
        name: Label for error messages.
    """

    n_joints: int
    n_rows: int
    channel: ArmChannel | None
    name: str

    def __init__(
        self,
        n_joints: int,
        n_rows: int,
        gains: ForceMotionGains | None = None,
        *,
        channel: ArmChannel | None = None,
        name: str = "arm",
    ) -> None:
        """Create the controller with zero state.

        Args:
            n_joints: Number of the arm's joints ``n``, >= 1.
            n_rows: Number of its contact rows ``r``, >= 0.
            gains: Gains; :class:`ForceMotionGains` defaults (PA10) if ``None``.
            channel: Its place in a cooperative system, for :meth:`step_in_system`.
            name: Label for error messages.

        Raises:
            ControllerError: Bad sizes or gains (e.g. ``kd`` with the wrong length).
        """
        if not (isinstance(n_joints, int | np.integer) and n_joints >= 1):
            raise ControllerError(f"ForceMotionController: n_joints must be >= 1, got {n_joints!r}")
        if not (isinstance(n_rows, int | np.integer) and n_rows >= 0):
            raise ControllerError(f"ForceMotionController: n_rows must be >= 0, got {n_rows!r}")
        self.n_joints, self.n_rows = int(n_joints), int(n_rows)
        self.name = name
        self.gains = ForceMotionGains() if gains is None else gains  # builds the workspace
        self._channel_reads: tuple = (_UNREAD,)
        self._valid_shapes: tuple = ()
        if channel is not None:
            self._read_channel(channel)
        self.channel = channel
        self.reset()

    @property
    def gains(self) -> ForceMotionGains:
        """The gains; assigning new ones rebuilds the workspace and keeps the state."""
        return self._gains

    @gains.setter
    def gains(self, gains: ForceMotionGains) -> None:
        if not isinstance(gains, ForceMotionGains):
            raise ControllerError(
                f"ForceMotionController {self.name!r}: gains must be ForceMotionGains, got "
                f"{type(gains).__name__}"
            )
        kd = gains.kd_vector(self.n_joints)  # raises before anything changes
        self._gains, self._kd = gains, kd
        self._build_workspace()

    def _read_channel(self, channel: ArmChannel) -> tuple:
        """``(channel, (q, v, rows) indices, (nv, nq needed, rows needed))``, kept.

        Read once per channel object (an :class:`ArmChannel` is frozen), not at every step.

        Raises:
            ControllerError: The channel's sizes are not the controller's.
        """
        n, r = self.n_joints, self.n_rows
        if channel.v_indices.size != n or channel.rows.size != r:
            raise ControllerError(
                f"ForceMotionController {self.name!r}: channel has {channel.v_indices.size} "
                f"joints and {channel.rows.size} rows, expected {n} and {r}"
            )
        self._valid_shapes: tuple = ()  # the whole-system shapes last checked for it
        self._channel_reads = (
            channel,
            (channel._q, channel._v, channel._rows),  # type: ignore[attr-defined]
            (
                channel.v_indices.size + channel.other_v.size,  # nv
                int(channel.q_indices.max()) + 1,  # q must reach the arm's coordinates
                int(channel.rows.max()) + 1 if channel.rows.size else 0,  # and lam its rows
            ),
        )
        return self._channel_reads

    def _build_workspace(self) -> None:
        """The constants and scratch buffers of :meth:`_law`.

        The per-step vectors are laid out [B part (r), C part (r), A part (n)] so that each
        stage is one numpy call over one buffer: at these sizes numpy's cost per call, not
        the arithmetic, is what a step spends.
        """
        g, n, r = self.gains, self.n_joints, self.n_rows
        m = n + 2 * r
        widths = np.concatenate(
            [np.full(r, g.sgn_width_f), np.full(r, g.sgn_width_r), np.full(n, g.sgn_width_q)]
        )
        self._smooth = bool(np.all(widths > 0))  # else width 0 somewhere: the exact sign there
        self._exact = widths == 0
        inverse_width = np.divide(1.0, widths, out=np.zeros_like(widths), where=~self._exact)
        # tanh of [B, C, A] / width for the sgn terms, and of nu B for the force term.
        tanh_scale = np.concatenate([inverse_width, np.full(r, g.nu)])
        # [s_F, C + K_ir int sgn C, A + K_i int sgn A] = sliding * unit + int sgn * gain.
        sliding_gain = np.concatenate([np.full(r, g.gamma_p), np.ones(r + n)])
        sgn_gain = np.concatenate([np.full(r, g.gamma_i), np.full(r, g.ki_r), np.full(n, g.ki)])
        # sliding = [B, C, A, B] (the last B for tanh(nu B)).
        sliding = np.empty(m + r)
        # velocities = [J (A + K_i int sgn A), s_F, C + K_ir int sgn C, A + K_i int sgn A]:
        # its first 3 r entries, as (3, r), are the right-hand sides of the Gram solve.
        velocities = np.empty(r + m)
        # [J K_d^-1/2, rho I]: its product with its transpose is J K_d^-1 J^T + rho^2 I.
        augmented = np.zeros((r, n + r))
        augmented[:, n:] = g.pinv_damping * np.eye(r)
        self._errors = np.empty(2 * r)  # [lambda - lambda_d, Delta Pdot], filled by the caller
        self._lam_error, self._p_dot_error = self._errors[:r], self._errors[r:]
        self._hot = (
            n, r, m, np.float64(g.alpha), np.float64(g.alpha_r), g.beta_q, np.float64(g.beta_f),
            np.float64(g.eta), self._kd, 1.0 / np.sqrt(self._kd), augmented[:, :n], augmented,
            tanh_scale, sliding_gain, sgn_gain, sliding, sliding[2 * r : m], sliding[:r],
            sliding[r : 2 * r], sliding[m:], sliding[:m], velocities[r:], velocities[3 * r :],
            velocities[:r], velocities[r : 2 * r], velocities[: 3 * r].reshape(3, r).T,
            self._errors, self._p_dot_error,
        )

    @classmethod
    def for_arm(
        cls, system: CooperativeSystem, arm: int, gains: ForceMotionGains | None = None
    ) -> ForceMotionController:
        """The controller of arm ``arm`` of a cooperative system.

        Args:
            system: The system.
            arm: Arm index.
            gains: Gains; defaults if ``None``.

        Returns:
            A controller with its :class:`ArmChannel` set.
        """
        channel = ArmChannel.from_system(system, arm)
        return cls(
            channel.v_indices.size,
            channel.rows.size,
            gains,
            channel=channel,
            name=system.arms[arm].name,
        )

    @property
    def v_indices(self) -> IndexArray:
        """Where :attr:`ForceMotionCommand.tau` goes in the system's torques.

        Raises:
            ControllerError: The controller has no channel.
        """
        return self._require_channel("v_indices").v_indices

    def reset(self, force_integral: npt.ArrayLike | None = None) -> None:
        r"""Forget the integrals; the next step is ``t0``.

        Args:
            force_integral: ``Delta F`` already accumulated before ``t0`` [N s], shape (r,);
                zero if ``None``. A non-zero one gives a non-zero :math:`\Xi_f`.

        Raises:
            ControllerError: ``force_integral`` misshaped or not finite.
        """
        n, r = self.n_joints, self.n_rows
        force = np.zeros(r) if force_integral is None else self._vector(
            force_integral, r, "force_integral"
        )
        self._anchored = False
        self._elapsed = 0.0
        self._xi_q0 = np.zeros(n)
        self._xi_f0 = np.zeros(r)
        self._integrals = np.concatenate([force, np.zeros(r)])  # [Delta F, Delta P]
        self._sgn_integrals = np.zeros(n + 2 * r)  # [int sgn B, int sgn C, int sgn A]

    @property
    def state(self) -> ForceMotionState:
        """The current memory (a snapshot: its arrays are copies)."""
        r = self.n_rows
        return ForceMotionState(
            anchored=self._anchored,
            elapsed=self._elapsed,
            xi_q0=self._xi_q0.copy(),
            xi_f0=self._xi_f0.copy(),
            sgn_a_integral=self._sgn_integrals[2 * r :].copy(),
            force_error_integral=self._integrals[:r].copy(),
            sgn_b_integral=self._sgn_integrals[:r].copy(),
            p_error_integral=self._integrals[r:].copy(),
            sgn_c_integral=self._sgn_integrals[r : 2 * r].copy(),
        )

    def set_state(self, state: ForceMotionState) -> None:
        """Restore a memory taken with :attr:`state`.

        Raises:
            ControllerError: Shapes that do not fit the arm, or non-finite values.
        """
        if not isinstance(state, ForceMotionState):
            raise ControllerError(
                f"ForceMotionController {self.name!r}: state must be a ForceMotionState, got "
                f"{type(state).__name__}"
            )
        n, r = self.n_joints, self.n_rows
        arrays = {
            name: self._vector(getattr(state, name), size, f"state.{name}")
            for name, size in (("xi_q0", n), ("xi_f0", r), ("sgn_a_integral", n),
                               ("force_error_integral", r), ("sgn_b_integral", r),
                               ("p_error_integral", r), ("sgn_c_integral", r))
        }
        elapsed = float(state.elapsed)
        if not (np.isfinite(elapsed) and elapsed >= 0):
            raise ControllerError(
                f"ForceMotionController {self.name!r}: state.elapsed must be >= 0 [s], got "
                f"{state.elapsed!r}"
            )
        self._anchored, self._elapsed = bool(state.anchored), elapsed
        self._xi_q0, self._xi_f0 = arrays["xi_q0"].copy(), arrays["xi_f0"].copy()
        self._integrals = np.concatenate(
            [arrays["force_error_integral"], arrays["p_error_integral"]]
        )
        self._sgn_integrals = np.concatenate(
            [arrays["sgn_b_integral"], arrays["sgn_c_integral"], arrays["sgn_a_integral"]]
        )

    def step(
        self, measured: ArmSignals, desired: ArmSignals, jacobian: npt.ArrayLike, dt: float
    ) -> ForceMotionCommand:
        """One control period: torques from the measured and desired signals.

        Args:
            measured: Measured ``q, v`` (n,) [rad, rad/s], ``lam`` [N], ``p_dot`` (r,).
            desired: Desired ``q_d, v_d`` (n,), ``lam_d``, ``p_dot_d`` (r,).
            jacobian: The arm's own block of ``J_Phi`` at the measured configuration,
                shape (r, n).
            dt: Control period [s], > 0: the integrals advance by it.

        Returns:
            The :class:`ForceMotionCommand`.

        Raises:
            ControllerError: Wrong shapes, NaN or inf in any input, or ``dt <= 0``; the
                state is then left unchanged.
        """
        for which, signals in (("measured", measured), ("desired", desired)):
            if not isinstance(signals, ArmSignals):
                raise ControllerError(
                    f"ForceMotionController {self.name!r}: {which} must be ArmSignals, got "
                    f"{type(signals).__name__}"
                )
        return self._step(*measured, *desired, jacobian, dt)

    def step_in_system(
        self,
        q: npt.ArrayLike,
        v: npt.ArrayLike,
        lam: npt.ArrayLike,
        q_d: npt.ArrayLike,
        v_d: npt.ArrayLike,
        lam_d: npt.ArrayLike,
        contact_jacobian: npt.ArrayLike,
        dt: float,
    ) -> ForceMotionCommand:
        """:meth:`step` from whole-system arrays, through :attr:`channel`.

        Only the arm's slices are read: its ``q, v``, its rows of ``lam``, ``lam_d`` and
        ``contact_jacobian``, and ``J_Phi[rows, others] @ v[others]`` for ``p_dot`` (and the
        same with ``v_d`` for ``p_dot_d``).

        Args:
            q: Measured configuration, shape (nq,).
            v: Measured velocity, shape (nv,) [rad/s, m/s].
            lam: Measured stacked contact multipliers, shape (n_contact_rows,) [N].
            q_d: Desired configuration, shape (nq,).
            v_d: Desired velocity, shape (nv,).
            lam_d: Desired stacked multipliers, shape (n_contact_rows,) [N].
            contact_jacobian: Stacked ``J_Phi`` at ``q``, shape (n_contact_rows, nv).
            dt: Control period [s].

        Returns:
            The command; put ``command.tau`` at :attr:`v_indices` of the system's torques.

        Raises:
            ControllerError: No channel (use :meth:`for_arm`), or bad shapes or values.
        """
        reads = self._channel_reads
        if reads[0] is not self.channel:
            reads = self._read_channel(self._require_channel("step_in_system"))
        _, (arm_q, arm_v, arm_rows), (nv, nq_needed, rows_needed) = reads
        J = np.asarray(contact_jacobian, FLOAT64)
        v, v_d = np.asarray(v, FLOAT64), np.asarray(v_d, FLOAT64)
        lam, lam_d = np.asarray(lam, FLOAT64), np.asarray(lam_d, FLOAT64)
        q, q_d = np.asarray(q, FLOAT64), np.asarray(q_d, FLOAT64)
        # The checks depend on the shapes only: the last shapes that passed are kept.
        shapes = (J.shape, v.shape, v_d.shape, lam.shape, lam_d.shape, q.shape, q_d.shape)
        if shapes != self._valid_shapes:
            self._check_system_shapes(q, v, lam, q_d, v_d, lam_d, J, nv, nq_needed, rows_needed)
            self._valid_shapes = shapes
        rows = J[arm_rows]
        jacobian = rows[:, arm_v]
        lam_d_arm = lam_d[arm_rows]
        velocity_error = v - v_d
        velocity_error_arm = velocity_error[arm_v]
        np.subtract(lam[arm_rows], lam_d_arm, out=self._lam_error)
        # Delta Pdot = p_dot - p_dot_d = J_Phi[rows, others] (v - v_d)[others], from views.
        np.subtract(
            rows.dot(velocity_error), jacobian.dot(velocity_error_arm), out=self._p_dot_error
        )
        command = self._law(q[arm_q] - q_d[arm_q], velocity_error_arm, lam_d_arm, jacobian, dt)
        if command is None:  # the slow path: the arm's signals as step() sees them
            v_arm, v_d_arm = v[arm_v], v_d[arm_v]
            self._diagnose(
                [q[arm_q], v_arm, lam[arm_rows], rows @ v - jacobian @ v_arm, q_d[arm_q],
                 v_d_arm, lam_d_arm, rows @ v_d - jacobian @ v_d_arm],
                jacobian, dt,
            )
        return command

    def _check_system_shapes(
        self,
        q: Array,
        v: Array,
        lam: Array,
        q_d: Array,
        v_d: Array,
        lam_d: Array,
        J: Array,
        nv: int,
        nq_needed: int,
        rows_needed: int,
    ) -> None:
        """Raise an error that names the first misshaped whole-system array, if any."""
        if J.ndim != 2 or J.shape[1] != nv or J.shape[0] < rows_needed:
            raise ControllerError(
                f"ForceMotionController {self.name!r}: contact_jacobian must have shape "
                f"(n_contact_rows, {nv}), got {J.shape}"
            )
        for name, array, shape in (("v", v, (nv,)), ("v_d", v_d, (nv,)),
                                   ("lam", lam, (J.shape[0],)), ("lam_d", lam_d, (J.shape[0],))):
            if array.shape != shape:
                raise ControllerError(
                    f"ForceMotionController {self.name!r}: {name} must have shape {shape} "
                    f"(contact_jacobian is {J.shape}), got {array.shape}"
                )
        for name, array in (("q", q), ("q_d", q_d)):
            if array.ndim != 1 or array.shape[0] < nq_needed:
                raise ControllerError(
                    f"ForceMotionController {self.name!r}: {name} must be a configuration "
                    f"vector (nq,), got shape {array.shape}"
                )
        if q_d.shape != q.shape:
            raise ControllerError(
                f"ForceMotionController {self.name!r}: q_d must have the shape of q "
                f"{q.shape}, got {q_d.shape}"
            )

    def _step(
        self,
        q: npt.ArrayLike,
        v: npt.ArrayLike,
        lam: npt.ArrayLike,
        p_dot: npt.ArrayLike,
        q_d: npt.ArrayLike,
        v_d: npt.ArrayLike,
        lam_d: npt.ArrayLike,
        p_dot_d: npt.ArrayLike,
        jacobian: npt.ArrayLike,
        dt: float,
    ) -> ForceMotionCommand:
        """:meth:`step` from the arm's signals: inputs checked by shape, then by result."""
        n, r = self.n_joints, self.n_rows
        inputs = [np.asarray(x, dtype=float) for x in (q, v, lam, p_dot, q_d, v_d, lam_d, p_dot_d)]
        q, v, lam, p_dot, q_d, v_d, lam_d, p_dot_d = inputs
        J = np.asarray(jacobian, dtype=float)
        if (
            q.shape != (n,) or v.shape != (n,) or q_d.shape != (n,) or v_d.shape != (n,)
            or lam.shape != (r,) or p_dot.shape != (r,) or lam_d.shape != (r,)
            or p_dot_d.shape != (r,) or J.shape != (r, n)
        ):
            self._diagnose(inputs, J, dt)
        np.subtract(lam, lam_d, out=self._lam_error)
        np.subtract(p_dot, p_dot_d, out=self._p_dot_error)
        command = self._law(q - q_d, v - v_d, lam_d, J, dt)
        if command is None:
            self._diagnose(inputs, J, dt)
        return command

    def _law(
        self, dq: Array, dv: Array, lam_d: Array, J: Array, dt: float
    ) -> ForceMotionCommand | None:
        """The law (module docstring) from the arm's errors.

        Args:
            dq: ``q - q_d``, shape (n,).
            dv: ``v - v_d``, shape (n,).
            lam_d: Desired multipliers, shape (r,).
            J: The arm's block of ``J_Phi``, shape (r, n).
            dt: Control period [s].

        ``lambda - lambda_d`` and ``Delta Pdot`` are read from ``self._errors``, which the
        caller fills.

        Returns:
            The command, or ``None`` with the state unchanged when ``dt`` is not a finite
            positive number or the torque is not finite (every input reaches it: a NaN or
            inf came in); the caller then names the bad input.
        """
        if not (
            (dt.__class__ is float and 0.0 < dt < _INF)  # the common case: one type test
            or (isinstance(dt, REAL_TYPES) and math.isfinite(dt) and dt > 0)
        ):
            return None
        # Everything the step reads, unpacked at once (attribute loads cost more than the
        # small-array arithmetic here).
        (n, r, m, alpha, alpha_r, beta_q, beta_f, eta, kd, inverse_sqrt_kd, weighted, augmented,
         tanh_scale, sliding_gain, sgn_gain, sliding, sliding_q_slot, sliding_f_slot,
         sliding_r_slot, sliding_nu_slot, sliding_sgn, feedback, motion, j_motion,
         force_velocity, rhs, errors, p_dot_error) = self._hot
        # Backward rectangle rule: the latest measurement enters the integrals at once.
        integrals = self._integrals + errors * dt
        force_error_integral, p_error_integral = integrals[:r], integrals[r:]  # Delta F, P
        surface = dv + dq * alpha
        if self._anchored:
            elapsed, xi_q0, xi_f0 = self._elapsed, self._xi_q0, self._xi_f0
        else:  # t0: put both sliding variables at zero (no reaching phase)
            elapsed, xi_q0, xi_f0 = 0.0, surface, force_error_integral.copy()
        xi_q = xi_q0 * math.exp(-beta_q * elapsed)
        xi_f = xi_f0 * math.exp(-beta_f * elapsed)
        sliding_q = surface - xi_q  # A
        sliding_f = force_error_integral - xi_f  # B
        # sliding = [B, C, A, B], C = Delta Pdot + alpha_r Delta P
        sliding_q_slot[...] = sliding_q
        sliding_f_slot[...] = sliding_f
        sliding_nu_slot[...] = sliding_f
        np.multiply(p_error_integral, alpha_r, out=sliding_r_slot)
        sliding_r_slot += p_dot_error
        # One tanh: the smooth sgn of [B, C, A] (module docstring) and tanh(nu B).
        tanh = np.tanh(sliding * tanh_scale)
        signs = tanh[:m]
        if not self._smooth:
            signs = np.where(self._exact, np.sign(sliding_sgn), signs)
        sgn_integrals = self._sgn_integrals + signs * dt
        # [s_F, C + K_ir int sgn C, A + K_i int sgn A]
        np.multiply(sliding_sgn, sliding_gain, out=feedback)
        feedback += sgn_integrals * sgn_gain
        if r:
            # K_d^-1-weighted damped pseudo-inverse: K_d J^+ x = J^T (J K_d^-1 J^T + rho^2)^-1 x
            # and K_d P y = K_d y - J^T (...)^-1 J y (module docstring); the right-hand sides
            # (columns J motion, s_F, C + ..) are views of the velocities buffer.
            # J K_d^-1 J^T + rho^2 I = W W^T with W = [J K_d^-1/2, rho I] (one product).
            np.multiply(J, inverse_sqrt_kd, out=weighted)
            gram = augmented.dot(augmented.T)
            np.dot(J, motion, out=j_motion)
            weights = solve_small_spd(gram, rhs)
            # -(lambda_d - tanh(nu B) - eta s_F) - Xi_f', with Xi_f' = -beta_f Xi_f
            weights[:, 1] += tanh[m:] + force_velocity * eta + xi_f * beta_f - lam_d
            parts = weights.T.dot(J)  # rows J^T w_k: contiguous
            tau_motion = parts[0] - kd * motion  # -K_d P (A + K_i int sgn A)
            tau_force, tau_constraint = parts[1], parts[2]
            tau = tau_motion + tau_force + tau_constraint
        else:
            tau_motion = -kd * motion
            tau_force, tau_constraint = np.zeros(n), np.zeros(n)
            tau = tau_motion
        if np.count_nonzero(np.isfinite(tau)) != n:  # (np.isfinite(tau).all() costs more)
            return None
        self._anchored = True
        self._elapsed = elapsed + dt
        self._xi_q0, self._xi_f0 = xi_q0, xi_f0
        self._integrals, self._sgn_integrals = integrals, sgn_integrals
        return ForceMotionCommand(
            tau, tau_motion, tau_force, tau_constraint, sliding_q, sliding_f, xi_q, xi_f
        )

    def _diagnose(self, inputs: list[Array], J: Array, dt: float) -> NoReturn:
        """Raise the error that names the bad input (the slow path of :meth:`_step`)."""
        n, r = self.n_joints, self.n_rows
        names = ("measured.q", "measured.v", "measured.lam", "measured.p_dot", "desired.q",
                 "desired.v", "desired.lam", "desired.p_dot")
        for name, value, size in zip(names, inputs, (n, n, r, r, n, n, r, r), strict=True):
            self._vector(value, size, name)
        if J.shape != (r, n) or not np.isfinite(J).all():
            raise ControllerError(
                f"ForceMotionController {self.name!r}: jacobian must be finite of shape "
                f"({r}, {n}), got {J.shape}"
            )
        if not (isinstance(dt, REAL_TYPES) and math.isfinite(dt) and dt > 0):
            raise ControllerError(
                f"ForceMotionController {self.name!r}: dt must be finite and > 0 [s], got "
                f"{dt!r}"
            )
        if r:
            weighted = J / np.sqrt(self._kd)
            gram = weighted @ weighted.T + self.gains.pinv_damping**2 * np.eye(r)
            if not np.isfinite(solve_small_spd(gram, np.eye(r))).all():
                raise ControllerError(
                    f"ForceMotionController {self.name!r}: J K_d^-1 J^T + rho^2 I is singular "
                    "(dependent contact rows with pinv_damping = 0)"
                )
        raise ControllerError(
            f"ForceMotionController {self.name!r}: the torque overflowed (inputs too large)"
        )

    def _require_channel(self, what: str) -> ArmChannel:
        if self.channel is None:
            raise ControllerError(
                f"ForceMotionController {self.name!r}: {what} needs a channel; build the "
                "controller with ForceMotionController.for_arm(system, arm)"
            )
        return self.channel

    def _vector(self, value: npt.ArrayLike, size: int, name: str) -> Array:
        return checked_vector(value, size, f"ForceMotionController {self.name!r}: {name}")
