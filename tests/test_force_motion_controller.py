"""The model-free force-motion law (Eq. 13): its terms, signs, state and bad input."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

import coop
import coop.control.force_motion as fmc
from coop import (
    ArmSignals,
    ControllerError,
    ForceMotionController,
    ForceMotionGains,
    ForceMotionState,
    damping_for_sampling,
    smooth_sign,
)
from coop._numerics import solve_small_spd

N, R, DT = 7, 3, 1e-3



def random_signals(rng: np.random.Generator, n: int = N, r: int = R) -> ArmSignals:
    return ArmSignals(
        q=rng.normal(size=n), v=rng.normal(size=n), lam=rng.normal(size=r) * 5,
        p_dot=rng.normal(size=r) * 0.1,
    )


def random_state(rng: np.random.Generator, n: int = N, r: int = R) -> ForceMotionState:
    return ForceMotionState(
        anchored=True, elapsed=0.037, xi_q0=rng.normal(size=n), xi_f0=rng.normal(size=r),
        sgn_a_integral=rng.normal(size=n), force_error_integral=rng.normal(size=r),
        sgn_b_integral=rng.normal(size=r), p_error_integral=rng.normal(size=r) * 0.01,
        sgn_c_integral=rng.normal(size=r),
    )


def eq13_torque(gains, state, measured, desired, J, dt):
    """Eq. 13 term by term, from the module docstring's expansion (independent code)."""
    n = J.shape[1]
    Kd = np.diag(gains.kd_vector(n))
    Kd_inv = np.linalg.inv(Kd)
    pinv = Kd_inv @ J.T @ np.linalg.inv(J @ Kd_inv @ J.T + gains.pinv_damping**2 * np.eye(len(J)))
    P = np.eye(n) - pinv @ J
    dq, dv = measured.q - desired.q, measured.v - desired.v
    dlam, dpdot = measured.lam - desired.lam, measured.p_dot - desired.p_dot
    force_integral = state.force_error_integral + dt * dlam
    p_integral = state.p_error_integral + dt * dpdot
    xi_q = state.xi_q0 * np.exp(-gains.beta_q * state.elapsed)
    xi_f = state.xi_f0 * np.exp(-gains.beta_f * state.elapsed)
    A = dv + gains.alpha * dq - xi_q
    B = force_integral - xi_f
    C = dpdot + gains.alpha_r * p_integral
    int_sgn_a = state.sgn_a_integral + dt * smooth_sign(A, gains.sgn_width_q)
    int_sgn_b = state.sgn_b_integral + dt * smooth_sign(B, gains.sgn_width_f)
    int_sgn_c = state.sgn_c_integral + dt * smooth_sign(C, gains.sgn_width_r)
    K_v, K_p, K_i = Kd @ P, Kd @ P * gains.alpha, Kd @ P * gains.ki
    K_pf, K_if = Kd @ pinv * gains.gamma_p, Kd @ pinv * gains.gamma_i
    K_pr, K_dr, K_ir = Kd @ pinv, Kd @ pinv * gains.alpha_r, Kd @ pinv * gains.ki_r
    xi_f_rate = -gains.beta_f * xi_f
    return (
        -K_p @ dq - K_v @ dv - K_i @ int_sgn_a + Kd @ P @ xi_q
        + K_pf @ B + K_if @ int_sgn_b
        - J.T @ (desired.lam - np.tanh(gains.nu * B)
                 - gains.eta * (gains.gamma_p * B + gains.gamma_i * int_sgn_b))
        - J.T @ xi_f_rate
        + K_pr @ dpdot + K_dr @ p_integral + K_ir @ int_sgn_c
    )


EXACT_SIGN = {"sgn_width_q": 0.0, "sgn_width_r": 0.0}  # sgn of A and C exact, of B smooth


@pytest.mark.parametrize(("seed", "options"), [(0, {}), (1, {}), (2, {}), (3, EXACT_SIGN)])
def test_torque_is_every_term_of_eq13(seed, options):
    rng = np.random.default_rng(seed)
    gains = ForceMotionGains(**options)
    controller = ForceMotionController(N, R, gains)
    state = random_state(rng)
    controller.set_state(state)
    measured, desired = random_signals(rng), random_signals(rng)
    J = rng.normal(size=(R, N))
    command = controller.step(measured, desired, J, DT)
    expected = eq13_torque(gains, state, measured, desired, J, DT)
    assert np.abs(command.tau - expected).max() < 1e-9 * (1 + np.abs(expected).max())
    parts = command.tau_motion + command.tau_force + command.tau_constraint
    assert np.abs(parts - command.tau).max() < 1e-12


def test_scalar_kd_gives_the_moore_penrose_projector():
    """With a scalar K_d, J^+ is the Moore-Penrose one and P the projector of Eq. 7."""
    rng = np.random.default_rng(3)
    J = rng.normal(size=(R, N))
    gains = ForceMotionGains(kd=50.0, ki=0.0, alpha=1e-9, beta_q=1.0, pinv_damping=0.0)
    controller = ForceMotionController(N, R, gains)
    controller.set_state(random_state(rng)._replace(xi_q0=np.zeros(N)))
    zero = ArmSignals(np.zeros(N), np.zeros(N), np.zeros(R), np.zeros(R))
    velocity = rng.normal(size=N)
    command = controller.step(zero._replace(v=velocity), zero, J, DT)
    projector = np.eye(N) - np.linalg.pinv(J) @ J
    assert np.abs(command.tau_motion - (-50.0 * projector @ velocity)).max() < 1e-6


def test_t0_starts_on_both_sliding_surfaces():
    rng = np.random.default_rng(4)
    controller = ForceMotionController(N, R)
    measured, desired = random_signals(rng), random_signals(rng)
    command = controller.step(measured, desired, rng.normal(size=(R, N)), DT)
    assert np.abs(command.sliding_q).max() < 1e-15 and np.abs(command.sliding_f).max() < 1e-15
    assert np.abs(command.tau_motion).max() < 1e-12  # no reaching phase
    state = controller.state
    assert state.anchored and state.elapsed == DT
    assert np.allclose(state.xi_q0, measured.v - desired.v + 10.0 * (measured.q - desired.q))


def test_xi_f_carries_a_prior_force_integral_and_fades_at_beta_f():
    rng = np.random.default_rng(5)
    gains = ForceMotionGains()
    controller = ForceMotionController(N, R, gains)
    prior = np.array([0.3, -0.2, 0.1])  # [N s] accumulated before t0
    controller.reset(force_integral=prior)
    signals = random_signals(rng)
    J = rng.normal(size=(R, N))
    first = controller.step(signals, signals, J, DT)  # zero force error at t0
    assert np.allclose(first.xi_f, prior) and np.abs(first.sliding_f).max() < 1e-15
    for _ in range(9):
        command = controller.step(signals, signals, J, DT)
    assert np.allclose(command.xi_f, prior * np.exp(-gains.beta_f * 9 * DT), rtol=1e-12)
    assert np.allclose(command.sliding_f, prior - command.xi_f)  # B = Delta F - Xi_f


def test_motion_feedback_opposes_the_error():
    """No contact (r = 0): a positive position or velocity error meets a negative torque."""
    controller = ForceMotionController(3, 0, ForceMotionGains(kd=(5.0, 2.0, 1.0)))
    zero = ArmSignals(np.zeros(3), np.zeros(3), np.zeros(0), np.zeros(0))
    controller.step(zero, zero, np.zeros((0, 3)), DT)  # t0 with zero error
    for error in (np.array([0.01, -0.02, 0.03]),):
        command = controller.step(zero._replace(q=error), zero, np.zeros((0, 3)), DT)
        assert np.all(np.sign(command.tau) == -np.sign(error))
        command = controller.step(zero._replace(v=error), zero, np.zeros((0, 3)), DT)
        assert np.all(np.sign(command.tau) == -np.sign(error))


def normal_force(command_tau, J, kd):
    """The normal force a torque presses with: -(J Kd^-1 J^T)^-1 J Kd^-1 tau."""
    weighted = J / kd
    return -np.linalg.solve(weighted @ J.T, weighted @ command_tau)


def test_force_feedback_presses_less_when_the_contact_presses_too_hard():
    rng = np.random.default_rng(6)
    gains = ForceMotionGains()
    kd = gains.kd_vector(N)
    J = rng.normal(size=(1, N))
    controller = ForceMotionController(N, 1, gains)
    desired = ArmSignals(np.zeros(N), np.zeros(N), np.array([20.0]), np.zeros(1))
    first = controller.step(desired, desired, J, DT)
    assert abs(normal_force(first.tau, J, kd)[0] - 20.0) < 1e-9  # the feedforward alone
    pressed = desired._replace(lam=np.array([25.0]))
    forces = [normal_force(controller.step(pressed, desired, J, DT).tau, J, kd)[0]
              for _ in range(5)]
    assert np.all(np.diff(forces) < 0) and forces[0] < 20.0


def test_constraint_feedback_follows_the_normal_motion_error():
    """C > 0 (the arm lags along its normal: J dq < 0) gives a torque along +J^T."""
    rng = np.random.default_rng(7)
    gains = ForceMotionGains()
    J = rng.normal(size=(R, N))
    controller = ForceMotionController(N, R, gains)
    zero = ArmSignals(np.zeros(N), np.zeros(N), np.zeros(R), np.zeros(R))
    controller.step(zero, zero, J, DT)
    rate = np.array([0.01, -0.02, 0.005])
    command = controller.step(zero._replace(p_dot=rate), zero, J, DT)
    # tau_constraint = J^T (J Kd^-1 J^T)^-1 x, so J Kd^-1 tau_constraint = x, a positive
    # multiple of the rate row by row (C + K_ir int sgn C with C = rate (1 + alpha_r dt))
    along_normal = (J / gains.kd_vector(N)) @ command.tau_constraint
    assert np.all(np.sign(along_normal) == np.sign(rate))


def test_state_snapshot_and_restore_replay_exactly():
    rng = np.random.default_rng(8)
    controller = ForceMotionController(N, R)
    J = rng.normal(size=(R, N))
    inputs = [(random_signals(rng), random_signals(rng)) for _ in range(10)]
    for measured, desired in inputs[:5]:
        controller.step(measured, desired, J, DT)
    snapshot = controller.state
    first = [controller.step(m, d, J, DT).tau for m, d in inputs[5:]]
    controller.set_state(snapshot)
    second = [controller.step(m, d, J, DT).tau for m, d in inputs[5:]]
    assert all(np.array_equal(a, b) for a, b in zip(first, second, strict=True))
    controller.reset()
    assert not controller.state.anchored
    assert np.abs(controller.step(*inputs[0], J, DT).sliding_q).max() < 1e-15


def test_the_controller_never_calls_the_dynamics_model(three_pa10, monkeypatch):
    """Model-free: no pinocchio in the module, and the dynamics entry points are never hit."""
    assert not hasattr(fmc, "pin") and not hasattr(fmc, "pinocchio")

    def forbidden(*_args, **_kwargs):
        raise AssertionError("the model-free controller read the dynamic model")

    for name in ("crba", "rnea", "nonLinearEffects", "computeGeneralizedGravity", "aba",
                 "computeMinverse", "computeAllTerms"):
        monkeypatch.setattr(pin, name, forbidden)
    system = three_pa10.system
    configuration = system.configuration(three_pa10.q0, np.zeros(system.nv), geometry=False)
    J = system.contact_jacobian(configuration)
    for arm in range(3):
        controller = ForceMotionController.for_arm(system, arm)
        command = controller.step_in_system(
            three_pa10.q0, np.zeros(system.nv), three_pa10.lambda_reference, three_pa10.q0,
            np.zeros(system.nv), three_pa10.lambda_reference, J, DT,
        )
        assert command.tau.shape == (7,)


def test_step_in_system_reads_only_the_arms_slices(three_pa10):
    system = three_pa10.system
    rng = np.random.default_rng(9)
    configuration = system.configuration(three_pa10.q0, geometry=False)
    J = system.contact_jacobian(configuration)
    q, v = three_pa10.q0.copy(), rng.normal(size=system.nv)
    lam, lam_d = rng.normal(size=9), three_pa10.lambda_reference
    controller = ForceMotionController.for_arm(system, 1)
    reference = ForceMotionController.for_arm(system, 1)
    command = controller.step_in_system(q, v, lam, q, np.zeros(system.nv), lam_d, J, DT)
    channel = controller.channel
    measured = ArmSignals(
        q[channel.q_indices], v[channel.v_indices], lam[3:6], J[3:6, 21:] @ v[21:]
    )
    desired = ArmSignals(q[channel.q_indices], np.zeros(7), lam_d[3:6], np.zeros(3))
    direct = reference.step(measured, desired, J[3:6][:, 7:14], DT)
    assert np.array_equal(channel.rows, [3, 4, 5]) and np.array_equal(channel.v_indices,
                                                                       np.arange(7, 14))
    assert np.abs(command.tau - direct.tau).max() < 1e-12


def test_step_in_system_uses_the_arms_position_error(three_pa10):
    """A desired configuration that differs from the measured one on the arm's joints only."""
    system = three_pa10.system
    rng = np.random.default_rng(10)
    configuration = system.configuration(three_pa10.q0, geometry=False)
    J = system.contact_jacobian(configuration)
    q, lam_d = three_pa10.q0.copy(), three_pa10.lambda_reference
    controller = ForceMotionController.for_arm(system, 2)
    channel = controller.channel
    q_d = q.copy()
    q_d[channel.q_indices] += rng.normal(size=7) * 0.05
    zero_v = np.zeros(system.nv)
    controller.step_in_system(q, zero_v, lam_d, q_d, zero_v, lam_d, J, DT)
    second = controller.step_in_system(q, zero_v, lam_d, q_d, zero_v, lam_d, J, DT)
    reference = ForceMotionController(7, 3)
    arm_J = J[channel.rows][:, channel.v_indices]
    measured = ArmSignals(q[channel.q_indices], np.zeros(7), lam_d[channel.rows], np.zeros(3))
    desired = ArmSignals(q_d[channel.q_indices], np.zeros(7), lam_d[channel.rows], np.zeros(3))
    reference.step(measured, desired, arm_J, DT)
    expected = reference.step(measured, desired, arm_J, DT)
    assert np.abs(expected.tau).max() > 1e-3  # the position error does act
    assert np.abs(second.tau - expected.tau).max() < 1e-12


def test_assigned_gains_take_effect_and_keep_the_state():
    rng = np.random.default_rng(11)
    J = rng.normal(size=(R, N))
    state = random_state(rng)
    measured, desired = random_signals(rng), random_signals(rng)
    stiffer = ForceMotionGains(kd=np.linspace(40.0, 90.0, N), alpha=4.0, eta=0.3)
    controller = ForceMotionController(N, R)
    controller.set_state(state)
    controller.gains = stiffer
    reference = ForceMotionController(N, R, stiffer)
    reference.set_state(state)
    assert np.array_equal(
        controller.step(measured, desired, J, DT).tau, reference.step(measured, desired, J, DT).tau
    )
    with pytest.raises(ControllerError, match="gains must be ForceMotionGains"):
        controller.gains = {"kd": 1.0}
    with pytest.raises(ControllerError, match="kd has 2 entries"):
        controller.gains = ForceMotionGains(kd=[1.0, 2.0])
    assert controller.gains is stiffer


@pytest.mark.parametrize("scale", [0.5, 1.0, 2.0, 5.0])
def test_damping_for_sampling_bounds_the_sampled_velocity_loop(scale):
    """eig(dt M^-1 K_d) <= ratio for any configuration and any link masses (pinocchio's M)."""
    model, _ = coop.load_pa10()
    for i in range(1, model.njoints):
        inertia = model.inertias[i]
        model.inertias[i] = pin.Inertia(inertia.mass * scale, inertia.lever,
                                        inertia.inertia * scale)
    data = model.createData()
    kd = damping_for_sampling(coop.PA10_ARMATURE, dt=1e-3, ratio=0.5)
    rng = np.random.default_rng(10)
    for _ in range(20):
        q = rng.uniform(model.lowerPositionLimit, model.upperPositionLimit)
        mass = pin.crba(model, data, q)
        eigenvalues = np.linalg.eigvals(1e-3 * np.linalg.solve(mass, np.diag(kd))).real
        assert eigenvalues.max() <= 0.5 + 1e-12


def test_smooth_sign():
    x = np.array([-1.0, 0.0, 0.02, 3.0])
    assert np.array_equal(smooth_sign(x, 0.0), np.sign(x))
    assert np.allclose(smooth_sign(x, 0.1), np.tanh(x / 0.1))


def test_default_gains_are_the_documented_ones():
    gains = ForceMotionGains()
    assert np.allclose(gains.kd, 0.5 * coop.PA10_ARMATURE / 1e-3)
    assert gains.sgn_width_q == pytest.approx(10 * gains.ki * 1e-3)
    assert gains.sgn_width_r == pytest.approx(10 * gains.ki_r * 1e-3)
    assert gains.sgn_width_q > 0 and gains.sgn_width_f > 0 and gains.sgn_width_r > 0  # smooth


def test_bad_input_raises_clear_errors(three_pa10):
    with pytest.raises(ControllerError, match="eta must be finite and >= 0, got -1"):
        ForceMotionGains(eta=-1.0)
    with pytest.raises(ControllerError, match="alpha must be finite and > 0"):
        ForceMotionGains(alpha=0.0)
    with pytest.raises(ControllerError, match="kd must be > 0"):
        ForceMotionGains(kd=(1.0, -2.0))
    with pytest.raises(ControllerError, match="kd has 2 entries but the arm has 7 joints"):
        ForceMotionController(7, 3, ForceMotionGains(kd=(1.0, 2.0)))
    controller = ForceMotionController(N, R)
    rng = np.random.default_rng(11)
    good, J = random_signals(rng), rng.normal(size=(R, N))
    with pytest.raises(ControllerError, match=r"measured.q must have shape \(7,\), got \(6,\)"):
        controller.step(good._replace(q=np.zeros(6)), good, J, DT)
    with pytest.raises(ControllerError, match="measured.v contains NaN"):
        controller.step(good._replace(v=np.full(N, np.nan)), good, J, DT)
    with pytest.raises(ControllerError, match="desired.lam contains NaN"):
        controller.step(good, good._replace(lam=np.array([1.0, np.nan, 0.0])), J, DT)
    with pytest.raises(ControllerError, match=r"jacobian must be finite of shape \(3, 7\)"):
        controller.step(good, good, J.T, DT)
    with pytest.raises(ControllerError, match="dt must be finite and > 0"):
        controller.step(good, good, J, -1e-3)
    with pytest.raises(ControllerError, match="must be ArmSignals"):
        controller.step(tuple(good), good, J, DT)
    with pytest.raises(ControllerError, match="step_in_system needs a channel"):
        controller.step_in_system(*(np.zeros(1),) * 7, DT)
    system = three_pa10.system
    with pytest.raises(ControllerError, match=r"arm=3 is not an arm index in \[0, 3\)"):
        ForceMotionController.for_arm(system, 3)
    arm = ForceMotionController.for_arm(system, 0)
    J_full = np.zeros((9, system.nv))
    with pytest.raises(ControllerError, match=r"v must have shape \(27,\)"):
        arm.step_in_system(three_pa10.q0, np.zeros(26), np.zeros(9), three_pa10.q0,
                           np.zeros(27), np.zeros(9), J_full, DT)
    with pytest.raises(ControllerError, match=r"lam_d must have shape \(9,\)"):
        arm.step_in_system(three_pa10.q0, np.zeros(27), np.zeros(9), three_pa10.q0,
                           np.zeros(27), np.zeros(3), J_full, DT)


@pytest.mark.parametrize("rows", [1, 2, 3, 6])
def test_small_spd_solve_matches_numpy(rows):
    rng = np.random.default_rng(rows)
    factor = rng.normal(size=(rows, rows))
    matrix = factor @ factor.T + 0.1 * np.eye(rows)
    rhs = rng.normal(size=(rows, 3))
    expected = np.linalg.solve(matrix, rhs)
    assert np.abs(solve_small_spd(matrix, rhs) - expected).max() < 1e-10 * (
        1 + np.abs(expected).max()
    )


@pytest.mark.parametrize("rows", [2, 3, 6])
def test_small_spd_solve_falls_back_when_the_cholesky_factor_fails(rows):
    """Not positive definite (here indefinite but invertible): the Cholesky solve reports it
    and the fallback (closed form at 3 rows, LU otherwise) still solves exactly."""
    rng = np.random.default_rng(10 + rows)
    basis, _ = np.linalg.qr(rng.normal(size=(rows, rows)))
    eigenvalues = np.linspace(1.0, 2.0, rows) * np.where(np.arange(rows) % 2, -1.0, 1.0)
    matrix = basis @ np.diag(eigenvalues) @ basis.T
    matrix = 0.5 * (matrix + matrix.T)
    rhs = rng.normal(size=(rows, 3))
    expected = np.linalg.solve(matrix, rhs)
    assert np.abs(solve_small_spd(matrix, rhs) - expected).max() < 1e-10 * (
        1 + np.abs(expected).max()
    )


@pytest.mark.parametrize("rows", [1, 2, 3, 6])
@pytest.mark.parametrize("kind", ["zero_row", "repeated_row", "indefinite"])
@pytest.mark.parametrize("seed", range(5))
def test_small_spd_solve_of_a_singular_matrix_gives_nan(rows, kind, seed):
    """No exception: the callers check their result and name the cause."""
    rng = np.random.default_rng(20 + rows + 100 * seed)
    if kind in ("zero_row", "repeated_row"):  # J J^T of a J with a zero or a repeated row
        factor = rng.normal(size=(rows, 7))
        factor[-1] = 0.0 if kind == "zero_row" or rows == 1 else factor[0]
        matrix = factor @ factor.T
    else:  # rotated diag(1, -1, .., 0): not positive definite, rank r - 1 in floating point
        basis, _ = np.linalg.qr(rng.normal(size=(rows, rows)))
        eigenvalues = np.where(np.arange(rows) % 2, -1.0, 1.0)
        eigenvalues[-1] = 0.0
        matrix = basis @ np.diag(eigenvalues) @ basis.T
        matrix = 0.5 * (matrix + matrix.T)
    result = solve_small_spd(matrix, rng.normal(size=(rows, 2)))
    assert result.shape == (rows, 2) and np.isnan(result).all()


@pytest.mark.parametrize("seed", range(10))
def test_a_singular_undamped_gram_matrix_is_named(seed):
    """Dependent contact rows without damping: named, and the state is unchanged."""
    rng = np.random.default_rng(21 + seed)
    controller = ForceMotionController(N, R, ForceMotionGains(pinv_damping=0.0))
    J = rng.normal(size=(R, N))
    J[2] = J[0]  # a repeated row: J K_d^-1 J^T is singular
    with pytest.raises(ControllerError, match="J K_d\\^-1 J\\^T \\+ rho\\^2 I is singular"):
        controller.step(random_signals(rng), random_signals(rng), J, DT)
    assert not controller.state.anchored


def test_a_channel_set_after_construction_is_read(three_pa10):
    system = three_pa10.system
    configuration = system.configuration(three_pa10.q0, geometry=False)
    J = system.contact_jacobian(configuration)
    rng = np.random.default_rng(12)
    v, v_d, lam = rng.normal(size=system.nv), rng.normal(size=system.nv), rng.normal(size=9)
    arguments = (three_pa10.q0, v, lam, three_pa10.q0, v_d, three_pa10.lambda_reference, J, DT)
    late = ForceMotionController(N, R)
    late.channel = coop.ArmChannel.from_system(system, 2)
    direct = ForceMotionController.for_arm(system, 2)
    assert np.array_equal(late.step_in_system(*arguments).tau,
                          direct.step_in_system(*arguments).tau)
    late.channel = coop.ArmChannel.from_system(system, 0)  # a new channel is read again
    late.reset()
    assert np.abs(late.step_in_system(*arguments).tau).max() > 1.0
    late.reset()
    assert np.array_equal(late.step_in_system(*arguments).tau,
                          ForceMotionController.for_arm(system, 0).step_in_system(*arguments).tau)
    wrong = ForceMotionController(N, 1)
    wrong.channel = late.channel
    with pytest.raises(ControllerError, match="channel has 7 joints and 3 rows, expected 7 and 1"):
        wrong.step_in_system(*arguments)
