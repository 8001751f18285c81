"""Eq. 13 of one arm compiled (numba), bit for bit: the reference fused step and read in two calls.

The reference is :func:`~coop.control._force_motion_kernel.fused_step` after
:meth:`ArmChannel.read <coop.control.channel.ArmChannel.read>`.

:func:`prepare` slices the arm's errors out of the whole system's arrays and forms the sliding
variables and the arguments of the tanh; numpy's ``tanh`` then runs on them in place (numpy's
is a SIMD polynomial, not libm's: calling it keeps the result numpy's); :func:`finish` forms
the feedback, solves the Gram system and writes the torques. Every product is the BLAS or
LAPACK routine numpy or scipy calls, with the same flags and sizes
(:mod:`coop._numerics`), and the elementwise arithmetic repeats the reference's in its
order, so the command and the memory are the reference's bit for bit
(tests/test_force_motion_controller.py checks it on random inputs). The reference stays the
definition; a case these kernels leave to it (fewer than two rows, indices that are not
slices, a ``J_Phi`` that is not C-ordered, a Gram matrix the Cholesky fast path
refuses) runs the reference.

Layouts (``n`` joints, ``r`` rows, ``m = n + 2 r``), all float64:

* memory: ``[Xi_q(t0) (n), Xi_f(t0) (r), Delta F (r), Delta P (r), int sgn [B, C, A] (m)]``;
* constants: ``[alpha, alpha_r, beta_q, beta_f, eta, K_d (n), K_d^-1/2 (n), tanh scale
  (m + r), sliding gain (m), sgn gain (m), exact sgn (m, 1.0 or 0.0)]``;
* scratch: see :func:`_scratch`; its ``augmented`` block holds ``rho I`` from the start.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import types

import coop._numerics as _numerics
from coop._numerics import (
    BUFFER,
    MATRIX_IN,
    SINGULAR_RATIO,
    VECTOR_IN,
    cholesky_solve_into,
    gram_into,
    matmul_into,
    matvec_into,
    well_factored,
)
from hqp._compiled import drop_stale_cache

# The kernels below inline coop._numerics' kernels: numba's cache does not see edits there.
drop_stale_cache(__file__, _numerics.__file__)

DONE = 0
"""The kernels computed the step."""
FALLBACK = 1
"""A case the kernels leave to the reference: nothing was changed."""
NOT_FINITE = 2
"""The torque is not finite: nothing was changed (the caller diagnoses the inputs)."""


def memory_size(n: int, r: int) -> int:
    """Length of the memory buffer."""
    return 2 * n + 5 * r


def scratch_blocks(n: int, r: int, nv: int) -> tuple[int, ...]:
    """Lengths of the scratch buffer's blocks, in order (:func:`_sizes`)."""
    return tuple(int(size) for size in _sizes(n, r, nv))


def scratch_size(n: int, r: int, nv: int) -> int:
    """Length of the scratch buffer of an arm in a system of ``nv`` velocities."""
    return sum(scratch_blocks(n, r, nv))


def output_size(n: int, r: int) -> int:
    """Length of one command: ``[tau, tau_motion, tau_force, tau_constraint, A, B, Xi_q, Xi_f]``."""
    return 6 * n + 2 * r


@numba.njit(cache=True)
def _sizes(n: int, r: int, nv: int):
    """The lengths of the scratch buffer's blocks, in order.

    ``v - v_d`` (nv), ``J[rows] (v - v_d)`` (r), ``J[rows, arm] (v - v_d)[arm]`` (r),
    ``[lambda - lambda_d, Delta Pdot]`` (2 r), the new ``[Delta F, Delta P]`` (2 r),
    ``Delta qdot + alpha Delta q`` (n), ``Xi_q(t0)`` (n), ``Xi_f(t0)`` (r), ``Xi_q`` (n),
    ``Xi_f`` (r), ``[B, C, A, B]`` (m + r), ``[J motion, s_F, C + .., motion]`` (r + m), the
    arm's ``J`` (r n, row-major), ``[J K_d^-1/2, rho I]`` (r (n + r)), its Gram matrix
    (r r), the factor (r r), the three solutions (3 r, column by column), the new
    ``int sgn`` (m), ``J^T w`` of the three (3 n).
    """
    m = n + 2 * r
    return (nv, r, r, 2 * r, 2 * r, n, n, r, n, r, m + r, r + m, r * n, r * (n + r), r * r,
            r * r, 3 * r, m, 3 * n)


@numba.njit(cache=True)
def _scratch(s: np.ndarray, n: int, r: int, nv: int):
    """The views of the scratch buffer, in its order."""
    sizes = _sizes(n, r, nv)
    ends = np.cumsum(np.array(sizes))
    return (
        s[0 : ends[0]], s[ends[0] : ends[1]], s[ends[1] : ends[2]], s[ends[2] : ends[3]],
        s[ends[3] : ends[4]], s[ends[4] : ends[5]], s[ends[5] : ends[6]], s[ends[6] : ends[7]],
        s[ends[7] : ends[8]], s[ends[8] : ends[9]], s[ends[9] : ends[10]],
        s[ends[10] : ends[11]], s[ends[11] : ends[12]], s[ends[12] : ends[13]],
        s[ends[13] : ends[14]], s[ends[14] : ends[15]], s[ends[15] : ends[16]],
        s[ends[16] : ends[17]], s[ends[17] : ends[18]],
    )


# Explicit signatures: one compiled version whatever the inputs' layouts and write flags.
_INDEX = types.Array(types.int64, 1, "C", readonly=True)
_CONSTANTS = types.Array(types.float64, 1, "C", readonly=True)


@numba.njit(
    types.int64(VECTOR_IN, VECTOR_IN, VECTOR_IN, VECTOR_IN, VECTOR_IN, VECTOR_IN, MATRIX_IN,
                _INDEX, _CONSTANTS, BUFFER, BUFFER, BUFFER, types.boolean, types.float64,
                types.float64),
    cache=True,
)
def prepare(q, v, lam, q_d, v_d, lam_d, J, index, constants, memory, scratch, tanh, anchored,
            elapsed, dt):
    """The arm's errors and sliding variables; ``tanh`` gets the arguments of its tanh.

    Args:
        q: Measured configuration, shape (nq,) (the shapes checked by the caller).
        v: Measured velocity, shape (nv,).
        lam: Measured multipliers, shape (n_contact_rows,).
        q_d: Desired configuration, shape (nq,).
        v_d: Desired velocity, shape (nv,).
        lam_d: Desired multipliers, shape (n_contact_rows,).
        J: ``J_Phi``, shape (n_contact_rows, nv), C-ordered (else :data:`FALLBACK`).
        index: ``[first q, first v, first row, n, r, nv]`` of the arm (int64).
        constants: The constants (module docstring).
        memory: The memory (read only here).
        scratch: The scratch buffer (written).
        tanh: ``[B, C, A, B] * tanh scale``, shape (m + r,) (written).
        anchored: ``t0`` is fixed.
        elapsed: ``t - t0`` [s] (when anchored).
        dt: Control period [s].

    Returns:
        :data:`DONE` or :data:`FALLBACK`.
    """
    q0, v0, row0, n, r, nv = index[0], index[1], index[2], index[3], index[4], index[5]
    if J.strides[1] != 8 or J.strides[0] != 8 * nv:  # numpy would copy: leave it to numpy
        return FALLBACK
    m = n + 2 * r
    (velocity_error, product, arm_product, errors, integrals, surface, xi_q0, xi_f0, xi_q,
     xi_f, sliding, _, jacobian, _, _, _, _, _, _) = _scratch(scratch, n, r, nv)
    alpha, alpha_r, beta_q, beta_f = constants[0], constants[1], constants[2], constants[3]
    tanh_scale = constants[5 + 2 * n : 5 + 2 * n + m + r]
    for k in range(nv):
        velocity_error[k] = v[k] - v_d[k]
    # ArmChannel.read: Delta Pdot = J[rows] (v - v_d) - J[rows, arm] (v - v_d)[arm].
    # numpy multiplies the rows in place (contiguous) and the arm's block as a copy.
    matvec_into(J[row0 : row0 + r], nv, r, nv, velocity_error, product)
    for i in range(r):
        for j in range(n):
            jacobian[i * n + j] = J[row0 + i, v0 + j]
    matvec_into(jacobian, n, r, n, velocity_error[v0 : v0 + n], arm_product)
    for i in range(r):
        errors[i] = lam[row0 + i] - lam_d[row0 + i]
        errors[r + i] = product[i] - arm_product[i]
    for k in range(2 * r):
        integrals[k] = memory[n + r + k] + errors[k] * dt
    for j in range(n):
        surface[j] = velocity_error[v0 + j] + (q[q0 + j] - q_d[q0 + j]) * alpha
    if anchored:
        xi_q0[:] = memory[:n]
        xi_f0[:] = memory[n : n + r]
    else:  # t0: start on both sliding surfaces
        elapsed = 0.0
        xi_q0[:] = surface
        xi_f0[:] = integrals[:r]
    decay_q = math.exp(-beta_q * elapsed)
    decay_f = math.exp(-beta_f * elapsed)
    for j in range(n):
        xi_q[j] = xi_q0[j] * decay_q
        sliding[2 * r + j] = surface[j] - xi_q[j]  # A
    for i in range(r):
        xi_f[i] = xi_f0[i] * decay_f
        sliding[i] = integrals[i] - xi_f[i]  # B
        sliding[m + i] = sliding[i]
        sliding[r + i] = integrals[r + i] * alpha_r + errors[r + i]  # C
    for k in range(m + r):
        tanh[k] = sliding[k] * tanh_scale[k]
    return DONE


@numba.njit(cache=True)
def _sign(x: float) -> float:
    """``np.sign``: -1, 0 or 1, NaN for NaN."""
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    if x == 0.0:
        return 0.0
    return x


@numba.njit(
    types.int64(VECTOR_IN, _INDEX, _CONSTANTS, BUFFER, BUFFER, BUFFER, types.boolean,
                types.float64, BUFFER),
    cache=True,
)
def finish(lam_d, index, constants, memory, scratch, tanh, smooth, dt, out):
    """The feedback, the Gram solve and the torques; the memory advanced when they are finite.

    Args:
        lam_d: The system's desired multipliers.
        index: As for :func:`prepare`.
        constants: As for :func:`prepare`.
        memory: The memory, advanced in place on :data:`DONE`.
        scratch: As :func:`prepare` left it.
        tanh: :func:`prepare`'s arguments after numpy's tanh.
        smooth: No sgn is exact.
        dt: Control period [s].
        out: The command, shape (6 n + 2 r,) (written).

    Returns:
        :data:`DONE` (memory advanced), :data:`FALLBACK` or :data:`NOT_FINITE` (memory
        unchanged).
    """
    row0, n, r, nv = index[2], index[3], index[4], index[5]
    m = n + 2 * r
    (_, _, _, _, integrals, _, xi_q0, xi_f0, xi_q, xi_f, sliding, velocities, jacobian,
     augmented, gram, factor, solution, sgn_integrals, parts) = _scratch(scratch, n, r, nv)
    eta, beta_f = constants[4], constants[3]
    offset = 5
    kd = constants[offset : offset + n]
    inverse_sqrt_kd = constants[offset + n : offset + 2 * n]
    offset += 2 * n + m + r
    sliding_gain = constants[offset : offset + m]
    sgn_gain = constants[offset + m : offset + 2 * m]
    exact = constants[offset + 2 * m : offset + 3 * m]
    for k in range(m):
        sign = tanh[k]
        if not smooth and exact[k] != 0.0:
            sign = _sign(sliding[k])
        sgn_integrals[k] = memory[n + 3 * r + k] + sign * dt
        # [s_F, C + K_ir int sgn C, A + K_i int sgn A]
        velocities[r + k] = sliding[k] * sliding_gain[k] + sgn_integrals[k] * sgn_gain[k]
    motion = velocities[3 * r :]
    width = n + r
    for i in range(r):
        for j in range(n):
            augmented[i * width + j] = jacobian[i * n + j] * inverse_sqrt_kd[j]
    gram_into(augmented, r, width, gram)
    matvec_into(jacobian, n, r, n, motion, velocities[:r])
    factor[:] = gram
    solution[:] = velocities[: 3 * r]
    info = cholesky_solve_into(factor, r, solution, 3)
    if info != 0 or not well_factored(factor, gram, r, SINGULAR_RATIO):
        return FALLBACK
    for i in range(r):
        solution[r + i] = solution[r + i] + (
            (tanh[m + i] + velocities[r + i] * eta) + xi_f[i] * beta_f - lam_d[row0 + i]
        )
    # The weights' transpose (3, r) is the solution's column-major memory.
    matmul_into(solution, r, jacobian, n, 3, r, n, parts)
    finite = True
    for j in range(n):
        tau_motion = parts[j] - kd[j] * motion[j]
        tau = tau_motion + parts[n + j] + parts[2 * n + j]
        finite = finite and math.isfinite(tau)
        out[j] = tau
        out[n + j] = tau_motion
        out[2 * n + j] = parts[n + j]
        out[3 * n + j] = parts[2 * n + j]
        out[4 * n + j] = sliding[2 * r + j]
        out[5 * n + r + j] = xi_q[j]
    if not finite:
        return NOT_FINITE
    for i in range(r):
        out[5 * n + i] = sliding[i]
        out[6 * n + r + i] = xi_f[i]
    memory[:n] = xi_q0
    memory[n : n + r] = xi_f0
    memory[n + r : n + 3 * r] = integrals
    memory[n + 3 * r :] = sgn_integrals
    return DONE


# The arms of a group (coop.control.force_motion_group) in one call: per arm, a row of
# ``[index (6), constants, memory, scratch, tanh, out]``, each buffer as ``[start, end)``
# of the group's concatenated buffers.
_LAYOUT = types.Array(types.int64, 2, "C", readonly=True)
_FLAGS = types.Array(types.boolean, 1, "C", readonly=True)
_TIMES = types.Array(types.float64, 1, "C", readonly=True)


@numba.njit(
    types.int64(VECTOR_IN, VECTOR_IN, VECTOR_IN, VECTOR_IN, VECTOR_IN, VECTOR_IN, MATRIX_IN,
                _LAYOUT, _CONSTANTS, BUFFER, BUFFER, BUFFER, _FLAGS, _TIMES, types.float64),
    cache=True,
)
def prepare_all(q, v, lam, q_d, v_d, lam_d, J, layout, constants, memory, scratch, tanh,
                anchored, elapsed, dt):
    """:func:`prepare` for each arm of a group, in order, on its blocks of the buffers.

    Args:
        q: As for :func:`prepare`.
        v: As for :func:`prepare`.
        lam: As for :func:`prepare`.
        q_d: As for :func:`prepare`.
        v_d: As for :func:`prepare`.
        lam_d: As for :func:`prepare`.
        J: As for :func:`prepare`.
        layout: One row per arm, ``[index (6), constants, memory, scratch, tanh, out]``
            (each buffer's ``start, end``), int64.
        constants: The arms' constants, concatenated.
        memory: The arms' memories, concatenated (read only here).
        scratch: The arms' scratch buffers, concatenated (written).
        tanh: The arms' tanh arguments, concatenated (written).
        anchored: Each arm's ``anchored``.
        elapsed: Each arm's ``elapsed`` [s].
        dt: Control period [s].

    Returns:
        The number of arms prepared: all, or the first arm :func:`prepare` leaves to the
        reference (:data:`FALLBACK`).
    """
    arms = layout.shape[0]
    for a in range(arms):
        row = layout[a]
        status = prepare(q, v, lam, q_d, v_d, lam_d, J, row[0:6], constants[row[6] : row[7]],
                         memory[row[8] : row[9]], scratch[row[10] : row[11]],
                         tanh[row[12] : row[13]], anchored[a], elapsed[a], dt)
        if status != DONE:
            return a
    return arms


@numba.njit(
    types.int64(VECTOR_IN, _LAYOUT, _CONSTANTS, BUFFER, BUFFER, BUFFER, _FLAGS, types.float64,
                BUFFER, BUFFER, types.int64),
    cache=True,
)
def finish_all(lam_d, layout, constants, memory, scratch, tanh, smooth, dt, out, tau, arms):
    """:func:`finish` for the first ``arms`` arms of a group, in order; their torques into ``tau``.

    Args:
        lam_d: The system's desired multipliers.
        layout: As for :func:`prepare_all`.
        constants: As for :func:`prepare_all`.
        memory: The arms' memories, concatenated: each advanced in place on :data:`DONE`.
        scratch: As :func:`prepare_all` left it.
        tanh: :func:`prepare_all`'s arguments after numpy's tanh.
        smooth: Each arm's ``smooth``.
        dt: Control period [s].
        out: The arms' commands, concatenated (written).
        tau: The system's torques, shape (nv,): each finished arm's at its velocities.
        arms: How many arms :func:`prepare_all` prepared.

    Returns:
        The number of arms finished (memory advanced, torques written): ``arms``, or the
        first arm whose :func:`finish` did not give :data:`DONE` (that arm and the later
        ones unchanged).
    """
    for a in range(arms):
        row = layout[a]
        command = out[row[14] : row[15]]
        status = finish(lam_d, row[0:6], constants[row[6] : row[7]], memory[row[8] : row[9]],
                        scratch[row[10] : row[11]], tanh[row[12] : row[13]], smooth[a], dt,
                        command)
        if status != DONE:
            return a
        v0, n = row[1], row[3]
        for j in range(n):
            tau[v0 + j] = command[j]
    return arms
