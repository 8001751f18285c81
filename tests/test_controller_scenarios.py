"""Closed-loop runs of the controllers on the scenarios, plant = coop.Simulator.

* ``pa10_wall``: the tip slides 10 cm along the wall in 1 s and stops, pressing with 20 N;
  the arm starts 1 cm (in the wall's plane) off the reference and measures no force at t0.
* ``three_pa10``: the three arms hold the box still against gravity from a cold start (no
  integrator state, no force measured yet), the force reference being the squeeze plus the
  load share recomputed at the measured configuration each step (as a planner gives it).

The model-free controller runs with the scenario's suggested gains throughout (``kd`` from the
PA10 rotor inertias), also on plants whose arm masses are doubled.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pinocchio as pin
import pytest

import coop
from coop import (
    ComputedTorqueController,
    ForceMotionController,
    Simulator,
)

LOCAL, LWA = pin.ReferenceFrame.LOCAL, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
DURATION = 2.0  # [s]
RATE_FLOOR = 5.0  # [1/s] alpha / 2: on the sliding surface the error decays at alpha = 10




def heavier_arms(system: coop.CooperativeSystem, scale: float = 2.0) -> coop.CooperativeSystem:
    """The same system with every arm link's mass and inertia scaled (the object unchanged)."""
    model = pin.Model(system.model)
    object_joint = system.object.joint_id if system.object is not None else -1
    for i in range(1, model.njoints):
        if i != object_joint:
            inertia = model.inertias[i]
            model.inertias[i] = pin.Inertia(inertia.mass * scale, inertia.lever,
                                            inertia.inertia * scale)
    return dataclasses.replace(system, model=model)


@pytest.fixture(scope="module")
def wall_reference(wall):
    return sliding_reference(wall)


def sliding_reference(wall: coop.Scenario) -> tuple[np.ndarray, np.ndarray]:
    """q_d(t), v_d(t) sampled at dt: on the wall, probe orientation and height fixed.

    The tip's y goes from y0 + 1 cm to y0 + 11 cm with a minimum-jerk profile over 1 s, then
    stays. Each sample is a Gauss-Newton projection (pinocchio kinematics, hqp's contact
    function), its velocity the minimum-norm joint rate of the tip's task rates.
    """
    system = wall.system
    model, task, tip = system.model, system.contacts[0].task, system.arms[0].tip_frame_id
    start = system.configuration(wall.q0, geometry=False).data.oMf[tip].copy()

    def rows(q, y):
        """Task error (contact, tip y and z, probe orientation) and its Jacobian."""
        configuration = system.configuration(q, geometry=False)
        placement = configuration.data.oMf[tip]
        error = np.concatenate([
            task.compute_error(configuration),
            placement.translation[1:] - [y, start.translation[2]],
            pin.log3(start.rotation.T @ placement.rotation),
        ])
        jacobian = np.vstack([
            task.compute_jacobian(configuration),
            pin.getFrameJacobian(model, configuration.data, tip, LWA)[1:3],
            pin.getFrameJacobian(model, configuration.data, tip, LOCAL)[3:],
        ])
        return error, jacobian

    samples = round(DURATION / wall.dt) + 1
    q_d, v_d = np.zeros((samples, model.nq)), np.zeros((samples, model.nv))
    q = wall.q0.copy()
    for k in range(samples):
        s = min(k * wall.dt / 1.0, 1.0)  # 1 s of motion
        y = start.translation[1] + 0.01 + 0.10 * (10 * s**3 - 15 * s**4 + 6 * s**5)
        y_rate = 0.10 * (30 * s**2 - 60 * s**3 + 30 * s**4) if s < 1.0 else 0.0
        for _ in range(20):
            error, jacobian = rows(q, y)
            if np.abs(error).max() < 1e-12:
                break
            q = pin.integrate(model, q, -np.linalg.lstsq(jacobian, error, rcond=None)[0])
        q_d[k] = q
        v_d[k] = np.linalg.pinv(jacobian) @ np.array([0.0, y_rate, 0.0, 0.0, 0.0, 0.0])
    return q_d, v_d


def run_wall(scenario, plant, controller, q_d, v_d):
    """Closed loop on the wall; the force sensor reads 0 N at t0 (before any torque)."""
    simulator = Simulator.for_system(plant)
    system = scenario.system
    q, v, lam = scenario.q0.copy(), np.zeros(system.nv), np.zeros(1)
    configuration = system.configuration(q, v, geometry=False)
    errors, velocity_errors, forces, phis = [], [], [], []
    saturated = 0
    for k in range(len(q_d) - 1):
        configuration.update(q, v)
        J = system.contact_jacobian(configuration)
        command = controller.step_in_system(q, v, lam, q_d[k], v_d[k], scenario.lambda_d, J,
                                            scenario.dt)
        step = simulator.step(q, v, command.tau, scenario.dt)
        q, v, lam = step.q, step.v, step.lam
        saturated += step.any_saturated
        errors.append(np.abs(q - q_d[k + 1]).max())
        velocity_errors.append(np.abs(v - v_d[k + 1]).max())
        forces.append(lam[0])
        phis.append(abs(step.dynamics.phi[0]))
    return (np.array(errors), np.array(velocity_errors), np.array(forces), max(phis),
            saturated)


def decay_rate(times: np.ndarray, errors: np.ndarray) -> float:
    """Least-squares rate k of errors ~ c exp(-k t)."""
    return -np.polyfit(times, np.log(errors), 1)[0]


def test_wall_sliding_converges_with_the_model_free_law(wall, wall_reference):
    q_d, v_d = wall_reference
    controller = ForceMotionController.for_arm(wall.system, 0, wall.controller_gains)
    errors, velocity_errors, forces, phi, saturated = run_wall(
        wall, wall.system, controller, q_d, v_d
    )
    times = wall.dt * np.arange(1, len(errors) + 1)
    window = times >= 0.1  # after the start-up: gravity learnt, on the sliding surface
    assert decay_rate(times[window], errors[window]) > RATE_FLOOR
    assert decay_rate(times[window], velocity_errors[window]) > RATE_FLOOR
    assert errors[-1] < 1e-3  # [rad]
    assert abs(forces[-1] - 20.0) < 0.5  # [N]
    assert forces.max() < 1.1 * 20.0  # overshoot under 10 % (the step is 0 -> 20 N)
    assert forces.min() > 0.0  # always pressing
    # sliding at up to 0.19 m/s, semi-implicit Euler at 1 ms keeps the tip on the wall to
    # about a micrometre (holding still it is 1e-8 m, tests/test_simulator.py)
    assert phi < 1e-5 and saturated == 0


def test_wall_sliding_model_free_on_arms_twice_as_heavy(wall, wall_reference):
    """Same gains, the plant's masses doubled: it still converges (model-free)."""
    q_d, v_d = wall_reference
    controller = ForceMotionController.for_arm(wall.system, 0, wall.controller_gains)
    errors, _, forces, _, _ = run_wall(wall, heavier_arms(wall.system), controller, q_d, v_d)
    assert errors[-1] < 1e-3
    assert abs(forces[-1] - 20.0) < 0.5


def test_wall_sliding_with_the_computed_torque_baseline(wall, wall_reference):
    q_d, v_d = wall_reference
    errors, _, forces, _, _ = run_wall(
        wall, wall.system, ComputedTorqueController.for_arm(wall.system, 0), q_d, v_d
    )
    assert errors[-1] < 1e-3
    assert abs(forces[-1] - 20.0) < 0.5


def run_hold(scenario, plant, gains=None, duration=DURATION):
    """Three arms hold the box at q0 from a cold start; returns the run's measures."""
    system = scenario.system
    simulator = Simulator.for_system(plant)
    gains = scenario.controller_gains if gains is None else gains
    controllers = [ForceMotionController.for_arm(system, k, gains) for k in range(3)]
    q, v = scenario.q0.copy(), np.zeros(system.nv)
    lam = np.zeros(system.n_contact_rows)  # nothing measured before t0
    v_d = np.zeros(system.nv)
    start = system.object_placement(q).translation.copy()
    configuration = system.configuration(q, v, geometry=False)
    displacement, saturated = [], 0
    for _ in range(round(duration / scenario.dt)):
        configuration.update(q, v)
        J = system.contact_jacobian(configuration)
        lam_d = coop.internal_contact_forces(system, configuration, scenario.contact_force)
        lam_d = lam_d + coop.load_contact_forces(system, configuration)
        tau = np.zeros(system.nv)
        for controller in controllers:
            command = controller.step_in_system(q, v, lam, scenario.q0, v_d, lam_d, J,
                                                scenario.dt)
            tau[controller.channel.v_indices] = command.tau
        step = simulator.step(q, v, tau, scenario.dt)
        q, v, lam = step.q, step.v, step.lam
        saturated += step.any_saturated
        displacement.append(np.linalg.norm(system.object_placement(q).translation - start))
    # the reference at the final configuration, against the force during the last step
    configuration.update(q, v)
    lam_d = coop.internal_contact_forces(system, configuration, scenario.contact_force)
    lam_d = lam_d + coop.load_contact_forces(system, configuration)
    force_error = np.linalg.norm(step.lam - lam_d) / np.linalg.norm(lam_d)
    return np.array(displacement), force_error, saturated, v


def test_three_pa10_holds_the_box_still_with_the_model_free_law(three_pa10):
    displacement, force_error, saturated, v = run_hold(three_pa10, three_pa10.system)
    assert force_error < 0.05
    assert displacement.max() < 1e-3  # [m] over the 2 s, start-up included
    assert saturated == 0
    assert np.abs(v[three_pa10.system.object_v]).max() < 1e-3


def test_three_pa10_model_free_on_arms_twice_as_heavy(three_pa10):
    """Doubled arm masses, same gains: it settles (the start-up sag is larger, about 3 mm,
    and saturates the shoulders for a while, since nothing knows the heavier gravity)."""
    displacement, force_error, _, v = run_hold(three_pa10, heavier_arms(three_pa10.system))
    assert force_error < 0.05
    assert displacement[-1] < 1e-3
    assert np.abs(v[three_pa10.system.object_v]).max() < 1e-3


def test_without_the_constraint_integral_the_printed_law_lets_the_box_drift(three_pa10):
    """ki_r = 0 is Eq. 13 as printed: nothing integrates the box's position error, so the
    arms' own weight on it (unknown to the law) keeps displacing it
    (docs/force_motion_controller.md)."""
    printed = dataclasses.replace(three_pa10.controller_gains, ki_r=0.0)
    displacement, force_error, _, _ = run_hold(three_pa10, three_pa10.system, printed)
    assert force_error < 0.05  # the forces are right ...
    assert displacement[-1] > 2e-3  # ... but the box is off by millimetres and moving
    assert displacement[-1] > displacement[len(displacement) // 2]


@pytest.mark.slow
def test_three_pa10_holds_the_box_for_ten_seconds(three_pa10):
    displacement, force_error, saturated, _ = run_hold(
        three_pa10, three_pa10.system, duration=10.0
    )
    assert force_error < 0.01
    assert displacement.max() < 1e-3 and displacement[-1] < 1e-3
    assert saturated == 0
