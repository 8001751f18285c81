"""The model-free force-motion law (Eq. 13): its terms, signs, state and bad input."""

from __future__ import annotations

import dataclasses

import numpy as np
import pinocchio as pin
import pytest

import coop
import coop.control._force_motion_kernel as kernel
import coop.control.force_motion as fmc
import coop.control.force_motion_law as law
from coop import (
    ArmSignals,
    ControllerError,
    ForceMotionController,
    ForceMotionGains,
    ForceMotionState,
    damping_for_sampling,
    force_motion_torque,
    smooth_sign,
)
from coop._numerics import solve_small_spd

N, R, DT = 7, 3, 1e-3
GAINS = ForceMotionGains.for_rotor_inertia(coop.PA10_ARMATURE)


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


def eq13_compact(gains, state, measured, desired, J, dt):
    """Eq. 13 in its compact form (docs/force_motion_controller.md, "The law"), written
    independently of the package: tau = -K_d s - J^T (lambda_d - tanh(nu B) - eta s_F)
    - J^T Xi_f', s = P (A + K_i int sgn A) - J^+ (s_F + C + K_ir int sgn C)."""
    n, r = J.shape[1], J.shape[0]
    Kd = np.diag(gains.kd_vector(n))
    Kd_inv = np.linalg.inv(Kd)
    pinv = Kd_inv @ J.T @ np.linalg.inv(J @ Kd_inv @ J.T + gains.pinv_damping**2 * np.eye(r))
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
    s_F = gains.gamma_p * B + gains.gamma_i * int_sgn_b
    s = P @ (A + gains.ki * int_sgn_a) - pinv @ (s_F + C + gains.ki_r * int_sgn_c)
    xi_f_rate = -gains.beta_f * xi_f
    return -Kd @ s - J.T @ (desired.lam - np.tanh(gains.nu * B) - gains.eta * s_F) - J.T @ xi_f_rate


EXACT_SIGN = {"sgn_width_q": 0.0, "sgn_width_r": 0.0}  # sgn of A and C exact, of B smooth


ALL_EXACT = {"sgn_width_q": 0.0, "sgn_width_f": 0.0, "sgn_width_r": 0.0}


def close(actual, expected, tolerance=1e-9):
    """Agreement relative to the size of the expected value."""
    actual, expected = np.asarray(actual), np.asarray(expected)
    return actual.shape == expected.shape and (
        np.abs(actual - expected).max(initial=0.0)
        <= tolerance * (1 + np.abs(expected).max(initial=0.0))
    )


@pytest.mark.parametrize(("seed", "options"), [(0, {}), (1, {}), (2, {}), (3, EXACT_SIGN)])
def test_the_package_law_is_eq13_in_its_compact_form(seed, options):
    """force_motion_torque (the expanded gain matrices) against the compact form s."""
    rng = np.random.default_rng(seed)
    gains = dataclasses.replace(GAINS, **options)
    state = random_state(rng)
    measured, desired = random_signals(rng), random_signals(rng)
    J = rng.normal(size=(R, N))
    command, _ = force_motion_torque(gains, state, measured, desired, J, DT)
    assert close(command.tau, eq13_compact(gains, state, measured, desired, J, DT))
    parts = command.tau_motion + command.tau_force + command.tau_constraint
    assert np.abs(parts - command.tau).max() < 1e-12


@pytest.mark.parametrize(("seed", "options"), [(0, {}), (1, {}), (2, {}), (3, EXACT_SIGN)])
def test_the_controller_torque_is_every_term_of_eq13(seed, options):
    """The fused controller against the independent compact form, from a restored state."""
    rng = np.random.default_rng(seed)
    gains = dataclasses.replace(GAINS, **options)
    controller = ForceMotionController(N, R, gains)
    state = random_state(rng)
    controller.set_state(state)
    measured, desired = random_signals(rng), random_signals(rng)
    J = rng.normal(size=(R, N))
    command = controller.step(measured, desired, J, DT)
    assert close(command.tau, eq13_compact(gains, state, measured, desired, J, DT))
    parts = command.tau_motion + command.tau_force + command.tau_constraint
    assert np.abs(parts - command.tau).max() < 1e-12


def test_the_independent_form_can_tell_a_wrong_sign():
    """The compact reference is sensitive: flip one sign of the law and it disagrees."""
    rng = np.random.default_rng(30)
    state, measured, desired = random_state(rng), random_signals(rng), random_signals(rng)
    J = rng.normal(size=(R, N))
    command, _ = force_motion_torque(GAINS, state, measured, desired, J, DT)
    expected = eq13_compact(GAINS, state, measured, desired, J, DT)
    assert not close(command.tau - 2 * command.tau_constraint, expected)
    assert not close(command.tau - 2 * command.tau_force, expected)


@pytest.mark.parametrize(
    ("n", "r", "options"),
    [(7, 3, {}), (7, 3, EXACT_SIGN), (7, 3, ALL_EXACT), (7, 1, {}), (7, 6, {}), (7, 0, {}),
     (7, 0, ALL_EXACT), (3, 2, {"kd": 40.0})],
)
def test_the_fused_kernel_follows_the_readable_law_step_by_step(n, r, options):
    """Many random steps, with resets (t0 anchoring, with and without a prior force
    integral) and state restores: the controller's kernel and force_motion_torque agree on
    every output and on the memory, to 1e-9."""
    rng = np.random.default_rng(100 * n + r)
    gains = dataclasses.replace(GAINS if n == 7 else ForceMotionGains(kd=1.0), **options)
    controller = ForceMotionController(n, r, gains)
    state = controller.state
    assert not state.anchored
    for k in range(300):
        if k % 97 == 50:  # a reset: the next step anchors t0 again
            prior = rng.normal(size=r) * 0.1 if k % 2 else None
            controller.reset(prior)
            state = ForceMotionState.zero(n, r, prior)
        if k == 150:  # a restored memory
            state = random_state(rng, n, r)
            controller.set_state(state)
        measured, desired = random_signals(rng, n, r), random_signals(rng, n, r)
        J = rng.normal(size=(r, n))
        command = controller.step(measured, desired, J, DT)
        expected, state = force_motion_torque(gains, state, measured, desired, J, DT)
        for name in coop.ForceMotionCommand._fields:
            assert close(getattr(command, name), getattr(expected, name)), (k, name)
        memory = controller.state
        assert memory.anchored and memory.elapsed == pytest.approx(state.elapsed, abs=1e-15)
        for name in ForceMotionState._fields[2:]:
            assert close(getattr(memory, name), getattr(state, name)), (k, name)


def test_the_fused_kernel_follows_the_readable_law_in_the_scenario(three_pa10):
    """Through step_in_system on three_pa10's arms (whole-system slicing included)."""
    system = three_pa10.system
    rng = np.random.default_rng(31)
    configuration = system.configuration(three_pa10.q0, geometry=False)
    J = system.contact_jacobian(configuration)
    for arm in range(3):
        controller = ForceMotionController.for_arm(system, arm, GAINS)
        channel = controller.channel
        state = controller.state
        for _ in range(20):
            v, v_d = rng.normal(size=system.nv), rng.normal(size=system.nv)
            lam = rng.normal(size=system.n_contact_rows)
            q_d = three_pa10.q0 + 0.01 * rng.normal(size=system.nq)
            command = controller.step_in_system(three_pa10.q0, v, lam, q_d, v_d,
                                                three_pa10.lambda_reference, J, DT)
            expected, state = force_motion_torque(
                GAINS, state, channel.signals(three_pa10.q0, v, lam, J),
                channel.signals(q_d, v_d, three_pa10.lambda_reference, J),
                channel.arm_jacobian(J), DT,
            )
            assert close(command.tau, expected.tau)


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
    controller = ForceMotionController(N, R, GAINS)
    measured, desired = random_signals(rng), random_signals(rng)
    command = controller.step(measured, desired, rng.normal(size=(R, N)), DT)
    assert np.abs(command.sliding_q).max() < 1e-15 and np.abs(command.sliding_f).max() < 1e-15
    assert np.abs(command.tau_motion).max() < 1e-12  # no reaching phase
    state = controller.state
    assert state.anchored and state.elapsed == DT
    assert np.allclose(state.xi_q0, measured.v - desired.v + 10.0 * (measured.q - desired.q))


def test_xi_f_carries_a_prior_force_integral_and_fades_at_beta_f():
    rng = np.random.default_rng(5)
    gains = GAINS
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
    gains = GAINS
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
    gains = GAINS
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
    controller = ForceMotionController(N, R, GAINS)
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
    for module in (fmc, law, kernel):
        assert not hasattr(module, "pin") and not hasattr(module, "pinocchio")

    def forbidden(*_args, **_kwargs):
        raise AssertionError("the model-free controller read the dynamic model")

    for name in ("crba", "rnea", "nonLinearEffects", "computeGeneralizedGravity", "aba",
                 "computeMinverse", "computeAllTerms"):
        monkeypatch.setattr(pin, name, forbidden)
    system = three_pa10.system
    configuration = system.configuration(three_pa10.q0, np.zeros(system.nv), geometry=False)
    J = system.contact_jacobian(configuration)
    for arm in range(3):
        controller = ForceMotionController.for_arm(system, arm, GAINS)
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
    reference = ForceMotionController(7, 3, GAINS)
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
    controller = ForceMotionController(N, R, GAINS)
    controller.set_state(state)
    controller.gains = stiffer
    reference = ForceMotionController(N, R, stiffer)
    reference.set_state(state)
    assert np.array_equal(
        controller.step(measured, desired, J, DT).tau, reference.step(measured, desired, J, DT).tau
    )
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


def test_gains_for_the_rotor_inertia_are_the_documented_ones():
    gains = ForceMotionGains.for_rotor_inertia(coop.PA10_ARMATURE)
    assert np.allclose(gains.kd, 0.5 * coop.PA10_ARMATURE / 1e-3)
    assert np.allclose(gains.kd, (375, 375, 106.25, 106.25, 2.875, 2.875, 2.875))
    assert gains.sgn_width_q == pytest.approx(10 * gains.ki * 1e-3)
    assert gains.sgn_width_r == pytest.approx(10 * gains.ki_r * 1e-3)
    assert gains.sgn_width_q > 0 and gains.sgn_width_f > 0 and gains.sgn_width_r > 0  # smooth
    assert ForceMotionGains.for_rotor_inertia([1.0, 2.0], dt=2e-3, ratio=0.2, ki=3.0) == (
        ForceMotionGains(kd=(100.0, 200.0), ki=3.0)
    )
    with pytest.raises(TypeError):  # kd belongs to the arm: no generic default
        ForceMotionGains()  # type: ignore[call-arg]


def test_the_scenarios_suggest_the_pa10_gains(three_pa10, two_panda, wall):
    """All three scenarios suggest kd from the PA10 rotor inertias; two_panda too, since the
    Panda model has no rotor inertias (its docstring says so)."""
    for scenario in (three_pa10, two_panda, wall):
        assert scenario.controller_gains == GAINS
    assert not np.any(two_panda.system.model.armature)
    settings = coop.PlannerSettings()
    assert settings.resolved(two_panda).controller_gains == GAINS
    mine = ForceMotionGains(kd=1.0)
    assert coop.PlannerSettings(controller_gains=mine).resolved(two_panda).controller_gains is mine


def test_for_arm_derives_kd_from_the_arms_rotor_inertias(three_pa10, two_panda):
    system = three_pa10.system
    for arm in range(3):
        assert ForceMotionController.for_arm(system, arm).gains == GAINS
    with pytest.raises(ControllerError, match="arm0 has no rotor inertia in the model"):
        ForceMotionController.for_arm(two_panda.system, 0)
    given = ForceMotionController.for_arm(two_panda.system, 1, GAINS)
    assert given.gains is GAINS and given.n_joints == 7


def test_bad_input_raises_clear_errors(three_pa10):
    with pytest.raises(ControllerError, match="eta must be finite and >= 0, got -1"):
        ForceMotionGains(kd=1.0, eta=-1.0)
    with pytest.raises(ControllerError, match="alpha must be finite and > 0"):
        ForceMotionGains(kd=1.0, alpha=0.0)
    with pytest.raises(ControllerError, match="kd must be > 0"):
        ForceMotionGains(kd=(1.0, -2.0))
    with pytest.raises(ControllerError, match="ki must be finite and >= 0, got 'fast'"):
        ForceMotionGains(kd=1.0, ki="fast")  # type: ignore[arg-type]
    with pytest.raises(ControllerError, match="rotor_inertia must be positive"):
        ForceMotionGains.for_rotor_inertia([0.75, 0.0])
    with pytest.raises(ControllerError, match="kd has 2 entries but the arm has 7 joints"):
        ForceMotionController(7, 3, ForceMotionGains(kd=(1.0, 2.0)))
    controller = ForceMotionController(N, R, GAINS)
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
    controller = ForceMotionController(N, R, dataclasses.replace(GAINS, pinv_damping=0.0))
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
    late = ForceMotionController(N, R, GAINS)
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
    wrong = ForceMotionController(N, 1, GAINS)
    with pytest.raises(ControllerError, match="channel has 7 joints and 3 rows, expected 7 and 1"):
        wrong.channel = late.channel
    assert wrong.channel is None


def test_the_readable_law_names_bad_input():
    rng = np.random.default_rng(40)
    state, good, J = ForceMotionState.zero(N, R), random_signals(rng), rng.normal(size=(R, N))
    with pytest.raises(ControllerError, match=r"force_motion_torque: measured.q must have shape"):
        force_motion_torque(GAINS, state, good._replace(q=np.zeros(6)), good, J, DT)
    with pytest.raises(ControllerError, match="force_motion_torque: desired.p_dot contains NaN"):
        force_motion_torque(GAINS, state, good, good._replace(p_dot=np.full(R, np.nan)), J, DT)
    with pytest.raises(ControllerError, match="state.elapsed must be >= 0"):
        force_motion_torque(GAINS, state._replace(elapsed=-1.0), good, good, J, DT)
    with pytest.raises(ControllerError, match="dt must be finite and > 0"):
        force_motion_torque(GAINS, state, good, good, J, 0.0)
    dependent = J.copy()
    dependent[2] = dependent[0]
    with pytest.raises(ControllerError, match="is singular"):
        force_motion_torque(dataclasses.replace(GAINS, pinv_damping=0.0), state, good, good,
                            dependent, DT)


def test_the_model_free_law_takes_no_desired_acceleration(three_pa10):
    rng = np.random.default_rng(41)
    controller = ForceMotionController(N, R, GAINS)
    good, J = random_signals(rng), rng.normal(size=(R, N))
    with pytest.raises(ControllerError, match="no desired-acceleration feedforward"):
        controller.step(good, good, J, DT, a_d=np.zeros(N))
    assert not controller.state.anchored  # nothing happened
    assert not ForceMotionController.takes_acceleration
    assert coop.ComputedTorqueController.takes_acceleration


def test_the_channel_reads_views_of_contiguous_indices(three_pa10):
    system = three_pa10.system
    channel = coop.ArmChannel.from_system(system, 1)
    assert channel.q_index == slice(7, 14) and channel.v_index == slice(7, 14)
    assert channel.row_index == slice(3, 6)
    assert (channel.nq, channel.nv, channel.n_contact_rows) == (28, 27, 9)
    assert channel.system_shapes == ((28,), (27,), (9,), (28,), (27,), (9,), (9, 27))
    q = np.arange(28.0)
    J = np.arange(9.0 * 27).reshape(9, 27)
    assert np.shares_memory(channel.arm_jacobian(J), J)
    signals = channel.signals(q, np.ones(27), np.arange(9.0), J)
    assert np.shares_memory(signals.q, q) and np.array_equal(signals.lam, [3.0, 4.0, 5.0])


def _random_system_inputs(rng, scenario, J):
    system = scenario.system
    return (
        scenario.q0 + 0.01 * rng.normal(size=system.nq),
        rng.normal(size=system.nv),
        10 * rng.normal(size=system.n_contact_rows),
        scenario.q0 + 0.01 * rng.normal(size=system.nq),
        rng.normal(size=system.nv),
        10 * rng.normal(size=system.n_contact_rows),
        J + 0.01 * rng.normal(size=J.shape),
    )


@pytest.mark.parametrize("options", [{}, EXACT_SIGN, ALL_EXACT])
@pytest.mark.parametrize("name", ["three_pa10", "two_panda"])
def test_the_compiled_law_is_the_reference_bit_for_bit(name, options, request, monkeypatch):
    """step_in_system's compiled kernels against the reference (ArmChannel.read and
    fused_step) on random whole-system inputs, with resets, prior force integrals and
    restored memories: every command field and the memory equal, bit for bit, and the
    reference never runs on the compiled side."""
    scenario = request.getfixturevalue(name)
    system = scenario.system
    rng = np.random.default_rng(len(name) + len(options))
    J = system.contact_jacobian(system.configuration(scenario.q0, geometry=False))
    gains = dataclasses.replace(scenario.controller_gains, **options)
    calls = []
    reference_step = fmc.fused_step
    monkeypatch.setattr(fmc, "fused_step", lambda *a: calls.append(1) or reference_step(*a))
    for arm in range(len(system.arms)):
        fast = ForceMotionController.for_arm(system, arm, gains)
        reference = ForceMotionController.for_arm(system, arm, gains)
        reference._compiled = None  # the reference path
        assert fast._compiled is not None
        r = fast.n_rows
        for k in range(120):
            if k % 41 == 20:
                prior = rng.normal(size=r) if k % 2 else None
                fast.reset(prior)
                reference.reset(prior)
            if k == 70:
                state = random_state(rng, fast.n_joints, r)
                fast.set_state(state)
                reference.set_state(state)
            inputs = _random_system_inputs(rng, scenario, J)
            before = len(calls)
            command = fast.step_in_system(*inputs, DT)
            assert len(calls) == before
            expected = reference.step_in_system(*inputs, DT)
            assert len(calls) == before + 1
            for field in coop.ForceMotionCommand._fields:
                assert np.array_equal(getattr(command, field), getattr(expected, field)), (
                    k, field)
            memory, memory_expected = fast.state, reference.state
            assert memory.anchored == memory_expected.anchored
            assert memory.elapsed == memory_expected.elapsed
            for field in ForceMotionState._fields[2:]:
                assert np.array_equal(getattr(memory, field), getattr(memory_expected, field))


def test_the_compiled_law_leaves_other_cases_to_the_reference(three_pa10, wall):
    """A J_Phi with strided columns, a dt that is not a float, and an arm with one contact
    row run the reference; a torque that overflows raises as before with the memory kept."""
    system = three_pa10.system
    rng = np.random.default_rng(8)
    J = system.contact_jacobian(system.configuration(three_pa10.q0, geometry=False))
    fast = ForceMotionController.for_arm(system, 0, GAINS)
    reference = ForceMotionController.for_arm(system, 0, GAINS)
    reference._compiled = None
    for k in range(4):
        q, v, lam, q_d, v_d, lam_d, Jk = _random_system_inputs(rng, three_pa10, J)
        strided = np.asfortranarray(Jk) if k % 2 else np.repeat(Jk, 2, axis=1)[:, ::2]
        dt = DT if k < 2 else np.float64(DT)
        command = fast.step_in_system(q, v, lam, q_d, v_d, lam_d, strided, dt)
        expected = reference.step_in_system(q, v, lam, q_d, v_d, lam_d, Jk, dt)
        assert np.array_equal(command.tau, expected.tau)
    kept = fast.state
    q, v, lam, q_d, v_d, lam_d, Jk = _random_system_inputs(rng, three_pa10, J)
    with pytest.raises(ControllerError, match="overflowed"):
        fast.step_in_system(q, v * 1e305, lam, q_d, v_d, lam_d, Jk, DT)
    assert all(np.array_equal(a, b) for a, b in zip(fast.state[2:], kept[2:], strict=True))
    one_row = [ForceMotionController.for_arm(wall.system, k) for k in range(len(wall.system.arms))]
    assert all(c._compiled is None for c in one_row if c.n_rows < 2)


@pytest.mark.parametrize("name", ["three_pa10", "two_panda"])
def test_torque_into_is_step_in_system(name, request):
    """torque_into (the closed loop's entry, the compiled law into a reused buffer) writes
    exactly step_in_system's tau at the arm's velocities, leaves the other entries alone and
    the memory equal, on the compiled path, the reference path and a strided J_Phi; bad
    input raises as step_in_system does, with tau and the memory unchanged."""
    scenario = request.getfixturevalue(name)
    system = scenario.system
    rng = np.random.default_rng(len(name))
    J = system.contact_jacobian(system.configuration(scenario.q0, geometry=False))
    for arm in range(len(system.arms)):
        into = ForceMotionController.for_arm(system, arm, scenario.controller_gains)
        stepped = ForceMotionController.for_arm(system, arm, scenario.controller_gains)
        v_index = into.channel.v_index
        for k in range(60):
            if k == 30:  # the reference path on both sides
                into._compiled = stepped._compiled = None
            inputs = list(_random_system_inputs(rng, scenario, J))
            if k % 7 == 3:
                inputs[-1] = np.asfortranarray(inputs[-1])
            tau = np.full(system.nv, 7.0)
            into.torque_into(tau, *inputs, DT)
            expected = stepped.step_in_system(*inputs, DT).tau
            assert np.array_equal(tau[v_index], expected), (arm, k)
            outside = np.ones(system.nv, dtype=bool)
            outside[v_index] = False
            assert np.all(tau[outside] == 7.0)
            for a, b in zip(into.state, stepped.state, strict=True):
                assert np.array_equal(a, b)
        into = ForceMotionController.for_arm(system, arm, scenario.controller_gains)
        into.torque_into(np.zeros(system.nv), *_random_system_inputs(rng, scenario, J), DT)
        kept, tau = into.state, np.zeros(system.nv)
        q, v, lam, q_d, v_d, lam_d, Jk = _random_system_inputs(rng, scenario, J)
        with pytest.raises(ControllerError, match="measured.v contains NaN"):
            into.torque_into(tau, q, np.full_like(v, np.nan), lam, q_d, v_d, lam_d, Jk, DT)
        with pytest.raises(ControllerError, match="shape"):
            into.torque_into(tau, q, v[:-1], lam, q_d, v_d, lam_d, Jk, DT)
        assert not tau.any()
        assert all(np.array_equal(a, b) for a, b in zip(into.state[2:], kept[2:], strict=True))
