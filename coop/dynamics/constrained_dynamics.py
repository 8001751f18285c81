r"""Constrained dynamics of the whole system: the KKT solve of the paper's Eq. 12.

With the contacts :math:`\Phi(q) = 0` of the ``hqp.ContactTask`` s (any mix of the three
kinds, docs/architecture.md) the motion obeys (paper Eq. 9-12)

.. math::

   \begin{pmatrix} M & J_\Phi^T \\ J_\Phi & 0 \end{pmatrix}
   \begin{pmatrix} \ddot q \\ -\lambda \end{pmatrix} =
   \begin{pmatrix} \tau - h \\ -\dot J_\Phi \dot q + u \end{pmatrix},
   \qquad u = -K_p \Phi - K_d J_\Phi \dot q,

i.e. :math:`M \ddot q + h = \tau + J_\Phi^T \lambda` and
:math:`\ddot\Phi = J_\Phi \ddot q + \dot J_\Phi \dot q = u`: the Baumgarte stabiliser turns
the constraint into the critically damped error dynamics :math:`\ddot\Phi + K_d \dot\Phi +
K_p \Phi = 0` (critically damped for the default gains). ``M`` is pinocchio's (the CRBA
inertia with the rotor armature; the solve takes its inverse straight from
``pinocchio.computeMinverse``, which the tests check against ``inv(crba)``), ``h`` (Coriolis,
centrifugal, gravity) is its RNEA (``nonLinearEffects``), and ``J_Phi``, ``Phi`` and the drift
``Jdot_Phi qdot`` come from the contact tasks. ``lambda > 0`` on a frictionless contact is
compression.

The solve is the Schur complement (range space) form of the KKT system:
:math:`\ddot q = a_0 + M^{-1} J_\Phi^T \lambda` with :math:`a_0 = M^{-1}(\tau - h)`, and the
Delassus system :math:`G \lambda = b`, :math:`G = J_\Phi M^{-1} J_\Phi^T`,
:math:`b = u - \dot J_\Phi \dot q - J_\Phi a_0`. When :math:`J_\Phi` is rank deficient
(redundant loops: :math:`G` singular), the plain solve would give NaN or garbage; the solve
then takes the limit of the proximal method of pinocchio's ``ProximalSettings``
(:math:`(G + \mu I) \lambda_{k+1} = b + \mu \lambda_k` from :math:`\lambda_0 = 0`, which
converges to the minimum-norm multipliers) in closed form: in the eigenbasis of :math:`G` that
iteration is diagonal, its limit is :math:`b_i / w_i` on the range of :math:`G`, and it
leaves the directions of :math:`\ker G = \ker J_\Phi^T` at zero, so that a right-hand side
with a component there (inconsistent redundant constraints) cannot make :math:`\lambda` grow
without bound. The result says which path was taken.

pinocchio's own ``constraintDynamics`` has no 1-row (frictionless) constraint, which is one
reason to own this solve; for the 3D and 6D kinds the tests check this solve against it.

The public functions here check their input, then run the unchecked solve of
:mod:`coop.dynamics._kernel`, which :class:`coop.Simulator` shares (it checks a state once
per step); the result types live there and are re-exported here.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

import hqp
from coop._checks import checked_matrix, checked_vector, is_finite_real
from coop.dynamics._kernel import (
    ConstrainedDynamics,
    ContactTerms,
    KKTSolution,
    constrained_dynamics,
    contact_terms,
    solve_schur,
)
from coop.exceptions import DynamicsError

Array = npt.NDArray[np.float64]



@dataclass(frozen=True)
class BaumgarteGains:
    r"""Gains of the Baumgarte stabiliser :math:`u = -K_p \Phi - K_d J_\Phi \dot q`.

    The defaults make the constraint error critically damped with natural frequency
    :math:`\omega = 50` rad/s (:math:`K_p = \omega^2`, :math:`K_d = 2\omega`): a violation
    decays with a time constant of 20 ms, i.e. 20 steps of the scenarios' 1 ms step, so that
    the discrete loop is far from its stability limit (:math:`\omega\,dt = 0.05 \ll 1`) while
    the integration error of each step is corrected long before it accumulates.

    Attributes:
        kp: Stiffness [1/s^2], >= 0.
        kd: Damping [1/s], >= 0.
    """

    kp: float = 2500.0
    kd: float = 100.0

    def __post_init__(self) -> None:
        for name in ("kp", "kd"):
            value = getattr(self, name)
            if not (is_finite_real(value) and value >= 0.0):
                raise DynamicsError(
                    f"BaumgarteGains: {name} must be finite and >= 0, got {value!r}"
                )


@dataclass(frozen=True)
class ProximalSettings:
    r"""When the rank-deficient (minimum-norm) solve runs.

    Attributes:
        rcond: The Delassus matrix :math:`G` is treated as singular when its smallest
            eigenvalue is below ``rcond`` times its largest; eigen-directions below that
            threshold get no multiplier (minimum norm).
    """

    rcond: float = 1e-10

    def __post_init__(self) -> None:
        if not (np.isfinite(self.rcond) and 0.0 < self.rcond < 1.0):
            raise DynamicsError(
                f"ProximalSettings: rcond must be finite and in (0, 1), got {self.rcond!r}"
            )


def compute_contact_terms(
    configuration: hqp.Configuration,
    contacts: Sequence[hqp.ContactTask],
    contact_jacobian: npt.ArrayLike | None = None,
) -> ContactTerms:
    """Stack ``Phi``, ``J_Phi`` and the drift of the contacts, in their order.

    Args:
        configuration: Updated with a velocity, ``configuration.update(q, v)``.
        contacts: The contact tasks.
        contact_jacobian: ``J_Phi`` of these contacts at ``configuration.q``, in their order,
            if the caller already has it, shape (r, nv); it is copied and used as given (only
            its shape and finiteness are checked), so only ``Phi`` and the drift are computed
            here. ``None``: computed here too.

    Returns:
        The stacked terms (``r = 0`` rows without contacts).

    Raises:
        DynamicsError: The configuration has no velocity, or ``contact_jacobian`` is not
            finite of shape (r, nv).
    """
    _require_velocity(configuration, "compute_contact_terms")
    jacobian = _given_jacobian(
        contact_jacobian, contacts, configuration.nv, "compute_contact_terms"
    )
    return contact_terms(configuration, contacts, jacobian)


def _require_velocity(configuration: hqp.Configuration, owner: str) -> None:
    if configuration.v is None:
        raise DynamicsError(
            f"{owner}: the configuration has no velocity; call configuration.update(q, v) first"
        )


def _given_jacobian(
    jacobian: npt.ArrayLike | None, contacts: Sequence[hqp.ContactTask], nv: int, owner: str
) -> Array | None:
    """A checked copy of a caller's ``J_Phi`` (finite, shape (r, nv)), or ``None``."""
    if jacobian is None:
        return None
    rows = sum(c.dim for c in contacts)
    return checked_matrix(jacobian, (rows, nv), f"{owner}: contact_jacobian", DynamicsError)


def solve_kkt(
    mass_matrix: npt.ArrayLike,
    rhs_dynamics: npt.ArrayLike,
    jacobian: npt.ArrayLike,
    rhs_constraint: npt.ArrayLike,
    proximal: ProximalSettings | None = None,
) -> KKTSolution:
    r"""Solve :math:`M \ddot q = f + J^T \lambda,\; J \ddot q = c` for ``(qddot, lam)``.

    This is Eq. 12 with :math:`f = \tau - h` and :math:`c = -\dot J \dot q + u`, for any
    matrices (it does not call pinocchio).

    Args:
        mass_matrix: ``M``, shape (nv, nv), symmetric positive definite.
        rhs_dynamics: ``f``, shape (nv,).
        jacobian: ``J``, shape (r, nv).
        rhs_constraint: ``c``, shape (r,).
        proximal: Settings of the rank-deficient solve; defaults if ``None``.

    Returns:
        The :class:`KKTSolution`.

    Raises:
        DynamicsError: Mismatched shapes, non-finite entries, or a singular ``M``.
    """
    M = np.asarray(mass_matrix, dtype=float)
    f = np.asarray(rhs_dynamics, dtype=float)
    J = np.asarray(jacobian, dtype=float)
    c = np.asarray(rhs_constraint, dtype=float)
    nv = f.shape[0] if f.ndim == 1 else -1
    if M.shape != (nv, nv) or J.ndim != 2 or J.shape[1] != nv or c.shape != (J.shape[0],):
        raise DynamicsError(
            "solve_kkt: expected mass_matrix (nv, nv), rhs_dynamics (nv,), jacobian (r, nv) "
            f"and rhs_constraint (r,); got {M.shape}, {f.shape}, {J.shape} and {c.shape}"
        )
    for name, value in (("mass_matrix", M), ("rhs_dynamics", f), ("jacobian", J),
                        ("rhs_constraint", c)):
        if not np.isfinite(value).all():
            raise DynamicsError(f"solve_kkt: {name} of shape {value.shape} contains NaN or inf")
    try:
        inverse = np.linalg.inv(M)
    except np.linalg.LinAlgError as error:
        raise DynamicsError(f"solve_kkt: mass_matrix {M.shape} is singular: {error}") from None
    return solve_schur(inverse, f, J, c, ProximalSettings() if proximal is None else proximal)


def compute_constrained_dynamics(
    configuration: hqp.Configuration,
    contacts: Sequence[hqp.ContactTask],
    tau: npt.ArrayLike,
    *,
    baumgarte: BaumgarteGains | None = None,
    proximal: ProximalSettings | None = None,
    contact_jacobian: npt.ArrayLike | None = None,
) -> ConstrainedDynamics:
    """Accelerations and contact forces of the whole system (paper Eq. 12).

    Args:
        configuration: The system at ``(q, v)``, updated with the velocity
            (``configuration.update(q, v)``); its model gives ``M`` (CRBA) and ``h`` (RNEA).
        contacts: The contact tasks whose rows are stacked, in order (all three kinds).
        tau: Generalised forces, shape (nv,) [N m, N] (zero on unactuated coordinates such
            as the object's; this function does not enforce it, see
            :class:`coop.Simulator`).
        baumgarte: Stabiliser gains; :class:`BaumgarteGains` defaults if ``None``.
        proximal: Settings of the rank-deficient solve; defaults if ``None``.
        contact_jacobian: ``J_Phi`` of ``contacts`` at ``configuration.q`` if the caller
            already has it, shape (r, nv): see :func:`compute_contact_terms`. The result is
            the same when it is exactly the contacts' Jacobian.

    Returns:
        The :class:`ConstrainedDynamics` (``qddot``, ``lam`` and the contact terms).

    Raises:
        DynamicsError: ``tau`` of the wrong shape or not finite, a configuration without
            velocity, or a ``contact_jacobian`` that is not finite of shape (r, nv).
    """
    gains = BaumgarteGains() if baumgarte is None else baumgarte
    nv = configuration.model.nv
    tau_array = checked_vector(tau, nv, "compute_constrained_dynamics: tau", DynamicsError)
    _require_velocity(configuration, "compute_constrained_dynamics")
    jacobian = _given_jacobian(contact_jacobian, contacts, nv, "compute_constrained_dynamics")
    return constrained_dynamics(
        configuration,
        contacts,
        tau_array,
        gains,
        ProximalSettings() if proximal is None else proximal,
        jacobian,
    )
