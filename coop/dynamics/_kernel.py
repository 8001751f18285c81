"""The solve of Eq. 12 without input checks, shared by the dynamics room.

:func:`coop.compute_constrained_dynamics` checks its input and calls :func:`constrained_dynamics`;
:class:`coop.Simulator` validates a state once per step and calls it directly. The maths is in
:mod:`coop.dynamics.constrained_dynamics`. The result types are defined here, next to the code
that fills them; the public modules re-export them.

Callers guarantee: ``configuration`` updated with a velocity, ``tau`` a finite float vector of
shape (nv,), a ``jacobian`` that is ``None`` or a finite float copy of shape (r, nv) (see
:func:`coop._checks.checked_matrix`), valid gains and settings.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, NamedTuple

import numba
import numpy as np
import numpy.typing as npt
import pinocchio as pin
from numba import types

import coop._numerics as _numerics
import hqp
from coop._numerics import (
    BUFFER,
    MATRIX_IN,
    VECTOR_IN,
    cholesky_solve,
    cholesky_solve_into,
    matmul_into,
    matvec_into,
    max_abs,
    well_factored,
)
from hqp._compiled import drop_stale_cache

# The kernels below inline coop._numerics' kernels: numba's cache does not see edits there.
drop_stale_cache(__file__, _numerics.__file__)

if TYPE_CHECKING:
    from coop.dynamics._point_contacts import PointContactTerms
    from coop.dynamics.constrained_dynamics import BaumgarteGains, ProximalSettings

Array = npt.NDArray[np.float64]

RESIDUAL_TOLERANCE = 1e-9
"""The fast solve is kept when ``|J qddot - c|_inf <= RESIDUAL_TOLERANCE (1 + |c|_inf)``."""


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


def contact_terms(
    configuration: hqp.Configuration,
    contacts: Sequence[hqp.ContactTask],
    jacobian: Array | None,
    point_terms: PointContactTerms | None = None,
) -> ContactTerms:
    """``Phi``, ``J_Phi`` (unless given) and the drift of the contacts, stacked in order.

    ``point_terms``: the contacts' :class:`~coop.dynamics._point_contacts.PointContactTerms`
    (all point contacts), which gives ``Phi`` and the drift in one call, the tasks' numbers.
    """
    if not contacts:
        return ContactTerms(np.zeros(0), np.zeros((0, configuration.nv)), np.zeros(0))
    terms = None if point_terms is None else point_terms(configuration)
    if terms is not None:
        if jacobian is None:
            jacobian = np.concatenate([c.compute_jacobian(configuration) for c in contacts])
        return ContactTerms(terms[0], jacobian, terms[1])
    if jacobian is None:
        # One pass over each contact's frames for Phi and J_Phi.
        pairs = [c.compute_error_and_jacobian(configuration) for c in contacts]
        phi = np.concatenate([pair[0] for pair in pairs])
        jacobian = np.concatenate([pair[1] for pair in pairs])
    else:
        phi = np.concatenate([c.compute_error(configuration) for c in contacts])
    drift = np.concatenate([c.compute_drift(configuration) for c in contacts])
    return ContactTerms(phi, jacobian, drift)


def constrained_dynamics(
    configuration: hqp.Configuration,
    contacts: Sequence[hqp.ContactTask],
    tau: Array,
    gains: BaumgarteGains,
    proximal: ProximalSettings,
    jacobian: Array | None = None,
    dynamics_data: pin.Data | None = None,
    point_terms: PointContactTerms | None = None,
) -> ConstrainedDynamics:
    """Accelerations and contact forces at the configuration's ``(q, v)`` under ``tau``.

    ``M^-1`` and ``h`` are computed in ``dynamics_data`` (``configuration.data`` if
    ``None``): both algorithms compute from ``(q, v)`` alone, so another data of the model
    gives the same numbers and leaves the configuration's kinematics as they were.
    ``point_terms``: as :func:`contact_terms`'.
    """
    model = configuration.model
    data = configuration.data if dynamics_data is None else dynamics_data
    terms = contact_terms(configuration, contacts, jacobian, point_terms)
    q, v = configuration.q, configuration.v
    # M^-1 straight from pinocchio (the inverse of its CRBA's M, armature included), cheaper
    # than factorising crba's M; pinocchio 4 returns it full and symmetric to Python (the
    # tests check both against inv(crba)).
    inverse_mass = pin.computeMinverse(model, data, q)
    nonlinear = pin.nonLinearEffects(model, data, q, v)
    if terms.jacobian.shape[0] >= 2:  # the compiled solve (fewer rows: other BLAS paths)
        solved, qddot, lam, phi_dot, u, residual = compiled_solve(
            inverse_mass, nonlinear, tau, terms.jacobian, v, terms.phi, terms.drift,
            gains.kp, gains.kd, proximal.rcond, RESIDUAL_TOLERANCE,
        )
        if solved:  # tuple.__new__: the NamedTuple's __new__ is a Python call on top of it
            return _TUPLE_NEW(ConstrainedDynamics, (
                qddot, lam, terms.phi, phi_dot, terms.jacobian, terms.drift, u, lam.size, False,
                residual,
            ))  # fmt: skip
    phi_dot = terms.jacobian.dot(v)
    u = -gains.kp * terms.phi - gains.kd * phi_dot
    solution = solve_schur(
        inverse_mass, tau - nonlinear, terms.jacobian, u - terms.drift, proximal
    )
    qddot, lam, rank, used, residual = solution
    return ConstrainedDynamics(
        qddot, lam, terms.phi, phi_dot, terms.jacobian, terms.drift, u, rank, used, residual
    )


_TUPLE_NEW = tuple.__new__


def solve_schur(
    inverse_mass: Array, f: Array, J: Array, c: Array, settings: ProximalSettings
) -> KKTSolution:
    """The range-space solve of ``M qddot = f + J^T lam, J qddot = c`` from ``M^-1``."""
    r = J.shape[0]
    free = inverse_mass.dot(f)
    if r == 0:
        return KKTSolution(free, np.zeros(0), 0, False, 0.0)
    minv_jt = inverse_mass.dot(J.T)
    delassus = J.dot(minv_jt)
    b = c - J.dot(free)
    # Fast path: a Cholesky factor with no tiny pivot means G is well inside full rank.
    # LAPACK's dposv factors and solves in one call; a NaN that gets through fails the
    # residual test.
    factor, lam, info = cholesky_solve(delassus, b)
    if info == 0 and min(factor.diagonal().tolist()) ** 2 > settings.rcond * max(
        delassus.diagonal().tolist()
    ):
        qddot = free + minv_jt.dot(lam)
        residual = max_abs(J.dot(qddot) - c)
        # The absolute test first: |c|_inf is needed only when it fails.
        if residual <= RESIDUAL_TOLERANCE or residual <= RESIDUAL_TOLERANCE * (
            1.0 + max(map(abs, c.tolist()))
        ):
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


@numba.njit(
    types.Tuple((types.boolean, BUFFER, BUFFER, BUFFER, BUFFER, types.float64))(
        MATRIX_IN, VECTOR_IN, VECTOR_IN, MATRIX_IN, VECTOR_IN, VECTOR_IN, VECTOR_IN,
        types.float64, types.float64, types.float64, types.float64,
    ),
    cache=True,
)
def compiled_solve(
    inverse_mass: Array,
    nonlinear: Array,
    tau: Array,
    J: Array,
    v: Array,
    phi: Array,
    drift: Array,
    kp: float,
    kd: float,
    rcond: float,
    tolerance: float,
):
    """The dense part of :func:`constrained_dynamics` and :func:`solve_schur`'s fast path, compiled.

    The same BLAS and LAPACK routines on the same memory as numpy's and scipy's calls
    (:mod:`coop._numerics`) and the same elementwise arithmetic in the same order, so the
    result is the reference's bit for bit (tests/test_constrained_dynamics.py).

    Args:
        inverse_mass: ``M^-1``, shape (nv, nv), C-ordered.
        nonlinear: ``h(q, v)``, shape (nv,).
        tau: Torques, shape (nv,).
        J: ``J_Phi``, shape (r, nv), C-ordered, ``r >= 2``.
        v: Velocity, shape (nv,).
        phi: ``Phi``, shape (r,).
        drift: ``Jdot_Phi v``, shape (r,).
        kp: Baumgarte's ``kp``.
        kd: Baumgarte's ``kd``.
        rcond: The fast path's pivot test (:class:`ProximalSettings`).
        tolerance: :data:`RESIDUAL_TOLERANCE`.

    Returns:
        ``(solved, qddot, lam, phi_dot, u, residual)``; ``solved`` false where the reference
        leaves the fast path (a refused Cholesky factor or residual) or where the products
        would not be numpy's (a matrix not C-ordered, a strided vector): then run it.
    """
    r, nv = J.shape
    qddot = np.empty(nv)
    lam = np.empty(r)
    phi_dot = np.empty(r)
    u = np.empty(r)
    if not (
        J.strides[1] == 8 and J.strides[0] == 8 * nv and inverse_mass.strides[1] == 8
        and inverse_mass.strides[0] == 8 * nv and v.strides[0] == 8
    ):
        return False, qddot, lam, phi_dot, u, 0.0
    matvec_into(J, nv, r, nv, v, phi_dot)
    c = np.empty(r)
    for i in range(r):
        u[i] = -kp * phi[i] - kd * phi_dot[i]
        c[i] = u[i] - drift[i]
    f = np.empty(nv)
    for k in range(nv):
        f[k] = tau[k] - nonlinear[k]
    free = np.empty(nv)
    matvec_into(inverse_mass, nv, nv, nv, f, free)
    minv_jt = np.empty(nv * r)  # M^-1 J^T, (nv, r) row-major
    matmul_into(inverse_mass, nv, J, nv, nv, nv, r, minv_jt, True)
    delassus = np.empty(r * r)
    matmul_into(J, nv, minv_jt, r, r, nv, r, delassus)
    j_free = np.empty(r)
    matvec_into(J, nv, r, nv, free, j_free)
    for i in range(r):
        lam[i] = c[i] - j_free[i]
    factor = np.empty(r * r)  # scipy's column-major copy of the Delassus matrix
    for i in range(r):
        for j in range(r):
            factor[j * r + i] = delassus[i * r + j]
    info = cholesky_solve_into(factor, r, lam, 1)
    if info != 0 or not well_factored(factor, delassus, r, rcond):
        return False, qddot, lam, phi_dot, u, 0.0
    matvec_into(minv_jt, r, nv, r, lam, qddot)
    for k in range(nv):
        qddot[k] = free[k] + qddot[k]
    achieved = np.empty(r)
    matvec_into(J, nv, r, nv, qddot, achieved)
    residual = 0.0  # np.maximum.reduce(np.abs(J qddot - c)): NaN propagates
    for i in range(r):
        value = abs(achieved[i] - c[i])
        if value > residual or np.isnan(value):
            residual = value
            if np.isnan(value):
                break
    if residual <= tolerance:
        return True, qddot, lam, phi_dot, u, residual
    largest = abs(c[0])  # Python's max(map(abs, c.tolist()))
    for i in range(1, r):
        if abs(c[i]) > largest:
            largest = abs(c[i])
    return residual <= tolerance * (1.0 + largest), qddot, lam, phi_dot, u, residual
