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
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
import pinocchio as pin

import hqp
from coop._numerics import all_finite, cholesky_solve, max_abs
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
            if not isinstance(value, int | float | np.floating) or not (
                np.isfinite(value) and value >= 0.0
            ):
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


class ConstrainedDynamics(NamedTuple):
    """Result of one solve of Eq. 12.

    Attributes:
        qddot: Accelerations, shape (nv,) [rad/s^2, m/s^2].
        lam: Contact multipliers, shape (r,) [N, N m] (``r`` = stacked contact rows):
            ``M qddot + h = tau + J_Phi^T lam``.
        phi: ``Phi(q)``, shape (r,) [m, rad].
        phi_dot: ``J_Phi qdot``, shape (r,) [m/s, rad/s].
        jacobian: ``J_Phi``, shape (r, nv).
        drift: ``Jdot_Phi qdot``, shape (r,).
        baumgarte: ``u = -kp Phi - kd J_Phi qdot``, shape (r,), the target of
            ``J_Phi qddot + drift``.
        rank: Numerical rank of ``J_Phi`` (of the Delassus matrix), ``<= r``.
        proximal: ``True`` when ``J_Phi`` was rank deficient and the minimum-norm
            (proximal-limit) solve ran.
        residual: ``|J_Phi qddot + drift - u|_inf`` achieved (near 0 when the constraints
            are consistent; what is left of an inconsistent redundant set otherwise).
    """

    qddot: Array
    lam: Array
    phi: Array
    phi_dot: Array
    jacobian: Array
    drift: Array
    baumgarte: Array
    rank: int
    proximal: bool
    residual: float


class ContactTerms(NamedTuple):
    """The stacked contact quantities at one state.

    Attributes:
        phi: ``Phi``, shape (r,).
        jacobian: ``J_Phi``, shape (r, nv).
        drift: ``Jdot_Phi qdot``, shape (r,).
    """

    phi: Array
    jacobian: Array
    drift: Array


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
    jacobian = None
    if contact_jacobian is not None:
        jacobian = _given_jacobian(
            contact_jacobian, sum(c.dim for c in contacts), configuration.nv,
            "compute_contact_terms",
        )
    return _contact_terms(configuration, contacts, jacobian)


def _contact_terms(
    configuration: hqp.Configuration,
    contacts: Sequence[hqp.ContactTask],
    jacobian: Array | None,
) -> ContactTerms:
    """:func:`compute_contact_terms` without its checks (``jacobian``: checked, or ``None``)."""
    if not contacts:
        return ContactTerms(np.zeros(0), np.zeros((0, configuration.nv)), np.zeros(0))
    if jacobian is None:
        # One pass over each contact's frames for Phi and J_Phi.
        pairs = [c.compute_error_and_jacobian(configuration) for c in contacts]
        phi = np.concatenate([pair[0] for pair in pairs])
        jacobian = np.concatenate([pair[1] for pair in pairs])
    else:
        phi = np.concatenate([c.compute_error(configuration) for c in contacts])
    drift = np.concatenate([c.compute_drift(configuration) for c in contacts])
    return ContactTerms(phi, jacobian, drift)


def _require_velocity(configuration: hqp.Configuration, owner: str) -> None:
    if configuration.v is None:
        raise DynamicsError(
            f"{owner}: the configuration has no velocity; call configuration.update(q, v) first"
        )


def _given_jacobian(jacobian: npt.ArrayLike, rows: int, nv: int, owner: str) -> Array:
    """A copy of a caller's ``J_Phi``, checked: finite, of shape (rows, nv)."""
    copy = np.array(jacobian, dtype=float)
    if copy.shape != (rows, nv) or not all_finite(copy):
        raise DynamicsError(
            f"{owner}: contact_jacobian must be finite of shape ({rows}, {nv}), got "
            f"{copy.shape}"
        )
    return copy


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
    return _solve_schur(inverse, f, J, c, ProximalSettings() if proximal is None else proximal)


class KKTSolution(NamedTuple):
    """Solution of the KKT system of Eq. 12.

    Attributes:
        qddot: Accelerations, shape (nv,).
        lam: Multipliers, shape (r,).
        rank: Numerical rank of the Delassus matrix ``J M^-1 J^T`` (of ``J``).
        proximal: ``True`` when it was rank deficient and the minimum-norm solve ran.
        residual: ``|J qddot - c|_inf``.
    """

    qddot: Array
    lam: Array
    rank: int
    proximal: bool
    residual: float


def _solve_schur(
    inverse_mass: Array, f: Array, J: Array, c: Array, settings: ProximalSettings
) -> KKTSolution:
    """The range-space solve from ``M^-1`` (see the module docstring)."""
    r = J.shape[0]
    free = inverse_mass.dot(f)
    if r == 0:
        return KKTSolution(free, np.zeros(0), 0, False, 0.0)
    minv_jt = inverse_mass.dot(J.T)
    delassus = J.dot(minv_jt)
    b = c - J.dot(free)
    # Fast path: a Cholesky factor with no tiny pivot means G is well inside full rank.
    # LAPACK's dposv factors and solves in one call (numpy's cholesky and solve spend about
    # 15 us in their wrappers at this size); a NaN that gets through fails the residual test.
    factor, lam, info = cholesky_solve(delassus, b)
    if info == 0 and min(factor.diagonal().tolist()) ** 2 > settings.rcond * max(
        delassus.diagonal().tolist()
    ):
        qddot = free + minv_jt.dot(lam)
        residual = max_abs(J.dot(qddot) - c)
        # residual <= 1e-9 (1 + max |c|); max |c| (in Python: a NaN it would miss makes the
        # residual NaN anyway) is only needed above 1e-9.
        if residual <= 1e-9 or residual <= 1e-9 * (1.0 + max(map(abs, c.tolist()))):
            return KKTSolution(qddot, lam, r, False, residual)
    return _solve_modal(free, minv_jt, 0.5 * (delassus + delassus.T), b, J, c, settings)


def _solve_modal(
    free: Array,
    minv_jt: Array,
    delassus: Array,
    b: Array,
    J: Array,
    c: Array,
    settings: ProximalSettings,
) -> KKTSolution:
    """The eigenbasis solve: exact when G has full rank, proximal on its range otherwise."""
    r = J.shape[0]
    eigenvalues, eigenvectors = np.linalg.eigh(delassus)
    largest = float(eigenvalues[-1])
    if largest <= 0.0:  # J == 0: no row constrains anything
        lam, rank, used = np.zeros(r), 0, True
    else:
        in_range = eigenvalues > settings.rcond * largest
        rank = int(np.count_nonzero(in_range))
        # On the range, the proximal iteration's limit b_i / w_i; kernel directions
        # (J^T z = 0) carry no force.
        modal = np.zeros(r)
        modal[in_range] = (eigenvectors[:, in_range].T @ b) / eigenvalues[in_range]
        lam = eigenvectors @ modal
        used = rank < r
    qddot = free + minv_jt @ lam
    residual = float(np.abs(J @ qddot - c).max())
    return KKTSolution(qddot, lam, rank, used, residual)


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
    tau_array = np.asarray(tau, dtype=float)
    if tau_array.shape != (nv,):
        raise DynamicsError(
            f"compute_constrained_dynamics: tau must have shape ({nv},), got {tau_array.shape}"
        )
    if not np.isfinite(tau_array).all():
        raise DynamicsError("compute_constrained_dynamics: tau contains NaN or inf")
    _require_velocity(configuration, "compute_constrained_dynamics")
    jacobian = None
    if contact_jacobian is not None:
        jacobian = _given_jacobian(
            contact_jacobian, sum(c.dim for c in contacts), nv, "compute_constrained_dynamics"
        )
    return _constrained_dynamics(
        configuration,
        contacts,
        tau_array,
        gains,
        ProximalSettings() if proximal is None else proximal,
        jacobian,
    )


def _constrained_dynamics(
    configuration: hqp.Configuration,
    contacts: Sequence[hqp.ContactTask],
    tau: Array,
    gains: BaumgarteGains,
    proximal: ProximalSettings,
    jacobian: Array | None = None,
) -> ConstrainedDynamics:
    """:func:`compute_constrained_dynamics` without its checks (``jacobian``: checked)."""
    model, data = configuration.model, configuration.data
    terms = _contact_terms(configuration, contacts, jacobian)
    q, v = configuration.q, configuration.v
    # M^-1 straight from pinocchio (the inverse of its CRBA's M, armature included): three
    # times cheaper than factorising crba's M in numpy. pinocchio 4 returns it full and
    # symmetric to Python (the tests check both against inv(crba)).
    inverse_mass = pin.computeMinverse(model, data, q)
    nonlinear = pin.nonLinearEffects(model, data, q, v)
    phi_dot = terms.jacobian.dot(v)
    u = -gains.kp * terms.phi - gains.kd * phi_dot
    solution = _solve_schur(
        inverse_mass, tau - nonlinear, terms.jacobian, u - terms.drift, proximal
    )
    qddot, lam, rank, used, residual = solution
    # Positional: keyword construction of a NamedTuple costs about 1 us more.
    return ConstrainedDynamics(
        qddot, lam, terms.phi, phi_dot, terms.jacobian, terms.drift, u, rank, used, residual
    )
