"""The plant-side disturbances: object mismatch, friction, wrench pulses, noise, torque limits.

Each against an independent computation: pinocchio's box inertia, the friction law added to
the torques by hand, Newton-Euler for a free body, the same run without the option.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

import coop
from coop import DynamicsError, PlannerError, PlannerSettings, PlantDisturbances, WrenchPulse
from coop.dynamics.disturbances import (
    COULOMB_VELOCITY,
    object_wrench_force,
    plant_model,
)
from coop.planning.iterative import IterativePlanner
from coop.planning.two_stage import TwoStagePlanner


def test_plant_model_scales_the_object_only(three_pa10):
    system = three_pa10.system
    joint = system.object.joint_id
    plant = plant_model(system.model, joint, 1.3, 1.3)
    size = system.object.spec.size
    box = pin.Inertia.FromBox(1.3 * system.object.mass, *size)  # pinocchio's own box
    assert np.allclose(plant.inertias[joint].matrix(), box.matrix(), atol=1e-12)
    for k in range(system.model.njoints):
        if k != joint:
            assert np.array_equal(plant.inertias[k].matrix(), system.model.inertias[k].matrix())
    # The planner's model is untouched.
    assert system.model.inertias[joint].mass == system.object.mass
    only_inertia = plant_model(system.model, joint, 1.0, 0.7)
    assert only_inertia.inertias[joint].mass == system.object.mass
    assert np.allclose(
        only_inertia.inertias[joint].inertia, 0.7 * system.model.inertias[joint].inertia
    )


def test_friction_is_the_closed_form_added_to_the_torques(three_pa10):
    system = three_pa10.system
    rng = np.random.default_rng(3)
    v = rng.normal(scale=0.2, size=system.nv)
    tau = np.zeros(system.nv)
    tau[system.actuated_v] = rng.normal(scale=5.0, size=system.actuated_v.size)
    b, c = 0.8, 1.5
    rough = coop.Simulator.for_system(system, viscous_friction=b, coulomb_friction=c)
    smooth = coop.Simulator.for_system(system)
    by_hand = tau.copy()
    by_hand[system.actuated_v] += (
        -b * v[system.actuated_v] - c * np.tanh(v[system.actuated_v] / COULOMB_VELOCITY)
    )
    expected = smooth.dynamics(three_pa10.q0, v, by_hand)
    step = rough.step(three_pa10.q0, v, tau, 1e-3)
    assert np.allclose(step.qddot, expected.qddot, rtol=1e-10, atol=1e-10)
    assert np.array_equal(step.tau, tau)  # the motors' torques, friction apart
    # Friction opposes the motion: it takes power out.
    assert float(v @ (by_hand - tau)) < 0


def free_box(mass: float = 2.0, size=(0.3, 0.2, 0.1)) -> pin.Model:
    model = pin.Model()
    joint = model.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), "object")
    model.appendBodyToJoint(joint, pin.Inertia.FromBox(mass, *size), pin.SE3.Identity())
    model.gravity = pin.Motion.Zero()
    return model


def test_an_external_wrench_moves_a_free_body_by_newton_euler():
    model = free_box()
    rotation = pin.utils.rpyToMatrix(0.3, -0.4, 1.1)
    q = pin.SE3ToXYZQUAT(pin.SE3(rotation, np.array([0.1, 0.2, 0.3])))
    force, torque = np.array([1.0, -2.0, 0.5]), np.array([0.2, 0.1, -0.3])
    simulator = coop.Simulator(model, (), np.array([], dtype=np.intp))
    external = object_wrench_force(q[3:], force, torque)
    step = simulator.step(q, np.zeros(6), np.zeros(6), 1e-3, external_force=external)
    # At rest: world linear acceleration f / m, angular I_world^-1 m (Newton-Euler).
    inertia = model.inertias[1]
    world_linear = rotation @ step.qddot[:3]
    world_angular = rotation @ step.qddot[3:]
    assert np.allclose(world_linear, force / inertia.mass, atol=1e-12)
    inertia_world = rotation @ inertia.inertia @ rotation.T
    assert np.allclose(world_angular, np.linalg.solve(inertia_world, torque), atol=1e-12)


def test_pulse_windows_and_bad_values():
    pulse = WrenchPulse(0.5, 0.1, (1.0, 0.0, 0.0))
    assert not pulse.active(0.49) and pulse.active(0.5) and pulse.active(0.599)
    assert not pulse.active(0.6)
    with pytest.raises(DynamicsError, match="duration"):
        WrenchPulse(0.0, 0.0)
    with pytest.raises(DynamicsError, match="force"):
        WrenchPulse(0.0, 1.0, (1.0, 2.0))
    with pytest.raises(DynamicsError, match="object_mass_factor"):
        PlantDisturbances(object_mass_factor=-0.1)
    with pytest.raises(DynamicsError, match="viscous_friction"):
        PlantDisturbances(viscous_friction=-1.0)
    with pytest.raises(DynamicsError, match="wrench_pulses"):
        PlantDisturbances(wrench_pulses=((0.0, 1.0),))
    with pytest.raises(PlannerError, match="disturbances"):
        PlannerSettings(disturbances={"object_mass_factor": 1.2})
    with pytest.raises(DynamicsError, match="coulomb_friction"):
        coop.Simulator(free_box(), (), [0, 1], coulomb_friction=[1.0, 2.0])


SHORT = 40


def run_iterative(scenario, disturbances, iterations=SHORT):
    settings = PlannerSettings(max_iterations=iterations, disturbances=disturbances)
    return IterativePlanner(scenario, settings).run()


def test_default_disturbances_change_nothing(three_pa10):
    plain = run_iterative(three_pa10, None)
    default = run_iterative(three_pa10, PlantDisturbances())
    for name in ("q", "v", "lam", "tau"):
        assert np.array_equal(getattr(plain, name), getattr(default, name), equal_nan=True), name


def test_each_disturbance_changes_the_run_and_noise_repeats(three_pa10):
    plain = run_iterative(three_pa10, None)
    cases = {
        "mass": PlantDisturbances(object_mass_factor=1.3),
        "friction": PlantDisturbances(viscous_friction=1.0),
        "noise": PlantDisturbances(force_noise_std=0.5, noise_seed=7),
        "pulse": PlantDisturbances(wrench_pulses=(WrenchPulse(0.0, 1.0, (0.0, 0.0, 5.0)),)),
    }
    for name, disturbances in cases.items():
        run = run_iterative(three_pa10, disturbances)
        assert not np.array_equal(run.q, plain.q), name
    noisy = cases["noise"]
    assert np.array_equal(run_iterative(three_pa10, noisy).q, run_iterative(three_pa10, noisy).q)


def test_the_loop_builds_the_disturbed_plant(three_pa10):
    disturbances = PlantDisturbances(
        object_mass_factor=0.8, torque_limit_factor=0.5, coulomb_friction=0.3
    )
    settings = PlannerSettings(max_iterations=SHORT, disturbances=disturbances)
    planner = TwoStagePlanner(three_pa10, settings)
    system = three_pa10.system
    plant = planner.loop.plant
    joint = system.object.joint_id
    assert plant.model.inertias[joint].mass == pytest.approx(0.8 * system.object.mass)
    assert planner.scenario.system.model.inertias[joint].mass == system.object.mass
    assert np.array_equal(
        plant.effort_limit[system.actuated_v], 0.5 * system.model.effortLimit[system.actuated_v]
    )


def test_the_mujoco_plant_takes_the_same_disturbances(three_pa10):
    import mujoco

    disturbances = PlantDisturbances(
        object_mass_factor=1.25, object_inertia_factor=0.8, viscous_friction=0.7,
        coulomb_friction=0.2, torque_limit_factor=0.6,
    )
    nominal = PlannerSettings(plant="mujoco", contacts="friction", max_iterations=SHORT)
    disturbed = PlannerSettings(
        plant="mujoco", contacts="friction", max_iterations=SHORT, disturbances=disturbances
    )
    system = three_pa10.system
    plain = IterativePlanner(three_pa10, nominal).loop.plant.mujoco_model
    plant = IterativePlanner(three_pa10, disturbed).loop.plant
    mj = plant.mujoco_model
    body = mujoco.mj_name2id(mj.model, mujoco.mjtObj.mjOBJ_BODY, "object")
    # MuJoCo's compiled model against the nominal one it was built like.
    assert mj.model.body_mass[body] == pytest.approx(1.25 * plain.model.body_mass[body])
    assert np.allclose(mj.model.body_inertia[body], 0.8 * plain.model.body_inertia[body])
    arm_dofs = mj.dof_index[system.actuated_v]
    assert np.all(mj.model.dof_damping[arm_dofs] == 0.7)
    assert np.all(mj.model.dof_frictionloss[arm_dofs] == 0.2)
    object_dofs = np.setdiff1d(np.arange(mj.model.nv), arm_dofs)
    assert np.all(mj.model.dof_damping[object_dofs] == 0.0)
    assert np.array_equal(
        plant.effort_limit[system.actuated_v], 0.6 * system.model.effortLimit[system.actuated_v]
    )


def test_mujoco_runs_default_disturbances_change_nothing_a_pulse_does(three_pa10):
    def run(disturbances):
        settings = PlannerSettings(
            plant="mujoco", contacts="friction", max_iterations=SHORT, disturbances=disturbances
        )
        return IterativePlanner(three_pa10, settings).run()

    plain = run(None)
    assert np.array_equal(run(PlantDisturbances()).q, plain.q)
    pushed = run(PlantDisturbances(wrench_pulses=(WrenchPulse(0.0, 1.0, (0.0, 0.0, 5.0)),)))
    assert not np.array_equal(pushed.q, plain.q)


def test_an_external_force_on_mujoco_is_mujocos_own_cartesian_wrench(three_pa10):
    """``external_force`` (pinocchio's generalized force) against MuJoCo's ``xfrc_applied``."""
    import mujoco

    system = three_pa10.system
    plant = coop.MujocoPlant(system, contact_configuration=three_pa10.q0)
    body = mujoco.mj_name2id(plant.mujoco_model.model, mujoco.mjtObj.mjOBJ_BODY, "object")
    force, torque = np.array([1.5, -2.0, 4.0]), np.array([0.3, -0.2, 0.1])
    q, v, tau = three_pa10.q0, np.zeros(system.nv), np.zeros(system.nv)
    plant.reset()
    plant._data.xfrc_applied[body] = np.concatenate([force, torque])  # world, at the COM
    by_mujoco = plant.step(q, v, tau, 1e-3)
    plant.reset()  # clears xfrc_applied
    external = np.zeros(system.nv)
    external[system.object.v_indices] = object_wrench_force(
        q[system.object.q_indices[3:]], force, torque
    )
    ours = plant.step(q, v, tau, 1e-3, external_force=external)
    plant.reset()
    untouched = plant.step(q, v, tau, 1e-3)
    assert np.allclose(ours.v, by_mujoco.v, rtol=1e-9, atol=1e-12)
    assert not np.allclose(untouched.v, by_mujoco.v, rtol=1e-6, atol=1e-9)
