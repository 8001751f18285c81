"""The model-based baseline: exact cancellation with the right model, not with a wrong one."""

from __future__ import annotations

import dataclasses

import numpy as np
import pinocchio as pin
import pytest

import coop
from coop import (
    ArmSignals,
    ComputedTorqueController,
    ComputedTorqueGains,
    ControllerError,
    Simulator,
)


@pytest.fixture(scope="module")
def free_arm() -> coop.CooperativeSystem:
    base = pin.SE3(np.eye(3), np.zeros(3))
    return coop.build_system([coop.pa10_arm(base, coop.pa10_planar_posture(0.6, 0.4))])


def scaled_masses(system: coop.CooperativeSystem, scale: float) -> coop.CooperativeSystem:
    model = pin.Model(system.model)
    for i in range(1, model.njoints):
        inertia = model.inertias[i]
        model.inertias[i] = pin.Inertia(inertia.mass * scale, inertia.lever,
                                        inertia.inertia * scale)
    return dataclasses.replace(system, model=model)


def test_free_arm_follows_the_reference_acceleration_exactly(free_arm):
    rng = np.random.default_rng(0)
    system = free_arm
    controller = ComputedTorqueController.for_arm(system, 0)
    q = system.q_reference + rng.normal(0, 0.1, 7)
    v = rng.normal(0, 0.5, 7)
    q_d, v_d, a_d = q + rng.normal(0, 0.05, 7), rng.normal(0, 0.5, 7), rng.normal(0, 1.0, 7)
    empty = np.zeros(0)
    command = controller.step(
        ArmSignals(q, v, empty, empty), ArmSignals(q_d, v_d, empty, empty), np.zeros((0, 7)),
        1e-3, a_d,
    )
    g = controller.gains
    expected_a = a_d - g.kv * (v - v_d) - g.kp * (q - q_d)
    assert np.abs(command.a_ref - expected_a).max() < 1e-12
    qddot = Simulator.for_system(system).dynamics(q, v, command.tau).qddot
    assert np.abs(qddot - command.a_ref).max() < 1e-9


def test_on_the_wall_the_force_is_the_reference_and_the_motion_tangent(wall):
    """At rest on the wall, a_ref in the tangent space: qddot = a_ref and lambda = lambda_ref."""
    system = wall.system
    controller = ComputedTorqueController.for_arm(system, 0)
    configuration = system.configuration(wall.q0, geometry=False)
    J = system.contact_jacobian(configuration)
    offset = np.eye(7)[0] * 0.02  # S1: a tangent (sideways) error, partly normal too
    v = np.zeros(7)
    command = controller.step_in_system(
        wall.q0, v, np.array([12.0]), wall.q0 + offset, v, wall.lambda_d, J, 1e-3
    )
    assert abs(command.lam_ref[0] - (20.0 - 0.5 * (12.0 - 20.0))) < 1e-12
    assert np.abs(J @ command.a_ref).max() < 1e-12  # tangent
    dynamics = Simulator.for_system(system).dynamics(wall.q0, v, command.tau)
    assert np.abs(dynamics.qddot - command.a_ref).max() < 1e-9
    assert abs(dynamics.lam[0] - command.lam_ref[0]) < 1e-9


def test_with_a_wrong_model_the_cancellation_is_wrong(free_arm):
    """The baseline depends on the model: on a plant twice as heavy it misses a_ref."""
    system = free_arm
    controller = ComputedTorqueController.for_arm(system, 0)
    q, v = system.q_reference.copy(), np.zeros(7)
    empty = np.zeros(0)
    command = controller.step(
        ArmSignals(q, v, empty, empty), ArmSignals(q, v, empty, empty), np.zeros((0, 7)), 1e-3
    )
    assert np.abs(command.a_ref).max() == 0.0
    heavy = scaled_masses(system, 2.0)
    qddot = Simulator.for_system(heavy).dynamics(q, v, command.tau).qddot
    assert np.abs(qddot).max() > 1.0  # [rad/s^2] it falls: gravity half compensated


def test_bad_input_raises_clear_errors(wall):
    with pytest.raises(ControllerError, match="kf must be < 1"):
        ComputedTorqueGains(kf=1.0)
    with pytest.raises(ControllerError, match="kp must be finite and >= 0"):
        ComputedTorqueGains(kp=-5.0)
    system = wall.system
    controller = ComputedTorqueController.for_arm(system, 0)
    J = np.zeros((1, 7))
    with pytest.raises(ControllerError, match=r"q must have shape \(7,\), got \(6,\)"):
        controller.step_in_system(wall.q0[:6], np.zeros(7), np.zeros(1), wall.q0,
                                  np.zeros(7), np.zeros(1), J, 1e-3)
    with pytest.raises(ControllerError, match="measured.v contains NaN"):
        controller.step_in_system(wall.q0, np.full(7, np.nan), np.zeros(1), wall.q0,
                                  np.zeros(7), np.zeros(1), J, 1e-3)
    with pytest.raises(ControllerError, match="dt must be finite and > 0"):
        controller.step_in_system(wall.q0, np.zeros(7), np.zeros(1), wall.q0,
                                  np.zeros(7), np.zeros(1), J, 0.0)
    with pytest.raises(ControllerError, match="channel is for a system of nq=7, nv=7, the model "
                                              "has nq=6, nv=6"):
        ComputedTorqueController(pin.buildSampleModelManipulator(), controller.channel)
    with pytest.raises(ControllerError, match=r"a_d must have shape \(7,\)"):
        controller.step_in_system(wall.q0, np.zeros(7), np.zeros(1), wall.q0,
                                  np.zeros(7), np.zeros(1), J, 1e-3, a_d=np.zeros(6))
    with pytest.raises(ControllerError, match="rank deficient"):  # a zero contact row
        controller.step_in_system(wall.q0, np.zeros(7), np.zeros(1), wall.q0,
                                  np.zeros(7), np.zeros(1), J, 1e-3)



@pytest.mark.parametrize("seed", range(20))
def test_dependent_contact_rows_are_named_and_leave_the_state(three_pa10, seed):
    """A repeated row makes J J^T singular, whatever rounding gives the Cholesky factor."""
    rng = np.random.default_rng(seed)
    system = three_pa10.system
    controller = ComputedTorqueController.for_arm(system, 0)
    fresh = ComputedTorqueController.for_arm(system, 0)
    q = three_pa10.q0[controller.channel.q_indices]
    measured = ArmSignals(q, rng.normal(size=7), rng.normal(size=3), rng.normal(size=3))
    desired = ArmSignals(q, np.zeros(7), np.zeros(3), np.zeros(3))
    dependent = rng.normal(size=(3, 7))
    dependent[2] = dependent[0]
    with pytest.raises(ControllerError, match="rank deficient"):
        controller.step(measured, desired, dependent, 1e-3)
    independent = rng.normal(size=(3, 7))
    after = controller.step(measured, desired, independent, 1e-3)
    np.testing.assert_array_equal(after.tau, fresh.step(measured, desired, independent, 1e-3).tau)
