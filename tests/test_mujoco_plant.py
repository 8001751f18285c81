"""The MuJoCo model and plant against pinocchio and the project's own Eq. 12."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pinocchio as pin
import pytest

import coop
from coop.dynamics.mujoco import state as ms

SCENARIOS = ["three_pa10", "two_panda"]
LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


@pytest.fixture(scope="module")
def models(three_pa10, two_panda):
    """Bilateral MuJoCo models of both scenarios, built once."""
    return {
        s.name: coop.build_mujoco_model(s.system) for s in (three_pa10, two_panda)
    }


def random_state(system, rng):
    q = pin.randomConfiguration(system.model)
    return q, rng.normal(size=system.nv), rng.normal(scale=5.0, size=system.nv)


def forward(mj, q, v, tau):
    data = mujoco.MjData(mj.model)
    data.qpos[:], data.qvel[:] = ms.to_mujoco(mj, q, v)
    data.qfrc_applied[:] = ms.force_to_mujoco(mj, q, tau)
    mujoco.mj_forward(mj.model, data)
    return data


@pytest.mark.parametrize("name", SCENARIOS)
def test_mass_matrix_and_free_dynamics_match_pinocchio(name, models, request):
    scenario = request.getfixturevalue(name)
    system, mj = scenario.system, models[name]
    data = system.model.createData()
    rng = np.random.default_rng(7)
    for _ in range(20):
        q, v, tau = random_state(system, rng)
        mj_data = forward(mj, q, v, tau)
        mass = np.zeros((system.nv, system.nv))
        mujoco.mj_fullM(mj.model, mj_data, mass)
        velocity_map = ms.velocity_map(mj, q)
        expected = velocity_map.T @ pin.crba(system.model, data, q) @ velocity_map
        assert np.abs(mass - expected).max() <= 1e-10 * np.abs(expected).max()
        # qacc_smooth: MuJoCo's unconstrained acceleration (collisions and limits left out).
        free = ms.acceleration_from_mujoco(mj, q, v, mj_data.qacc_smooth)
        aba = pin.aba(system.model, data, q, v, tau)
        assert np.linalg.norm(free - aba) <= 1e-10 * np.linalg.norm(aba)


def on_contact_manifold(system, q):
    """Gauss-Newton onto Phi(q) = 0 (pinocchio-api.md section 2)."""
    for _ in range(30):
        configuration = system.configuration(q, geometry=False)
        error = system.contact_error(configuration)
        if np.abs(error).max() < 1e-13:
            return q
        step = np.linalg.lstsq(system.contact_jacobian(configuration), error, rcond=None)[0]
        q = pin.integrate(system.model, q, -step)
    raise AssertionError("projection did not converge")


@pytest.mark.parametrize("name", SCENARIOS)
def test_bilateral_accelerations_match_eq12(name, request):
    """States on the contact manifold with consistent velocities (J v = 0), random torques;
    MuJoCo's equalities as hard as it allows (d = 0.9999), no collisions or limits."""
    scenario = request.getfixturevalue(name)
    system = scenario.system
    mj = coop.build_mujoco_model(system, coop.MujocoOptions(joint_limits=False))
    mj.model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    rng = np.random.default_rng(3)
    worst = worst_force = 0.0
    for _ in range(20):
        offset = rng.normal(scale=0.05, size=system.nv)
        q = on_contact_manifold(system, pin.integrate(system.model, scenario.q0, offset))
        jacobian = system.contact_jacobian(system.configuration(q, geometry=False))
        v = rng.normal(size=system.nv)
        v -= np.linalg.pinv(jacobian) @ (jacobian @ v)
        tau = rng.normal(scale=5.0, size=system.nv)
        tau[system.object_v] = 0.0
        own = coop.compute_constrained_dynamics(
            system.configuration(q, v, geometry=False), system.contact_tasks, tau)
        data = forward(mj, q, v, tau)
        assert data.nefc == system.n_contact_rows
        qddot = ms.acceleration_from_mujoco(mj, q, v, data.qacc)
        worst = max(worst, np.linalg.norm(qddot - own.qddot) / np.linalg.norm(own.qddot))
        if system.contacts[0].kind == "point":  # connect rows are the project's lambda
            worst_force = max(worst_force,
                              np.linalg.norm(data.efc_force - own.lam) / np.linalg.norm(own.lam))
    assert worst <= 1e-3
    assert worst_force <= 2e-3


@pytest.mark.parametrize("name", SCENARIOS)
def test_state_maps_round_trip_and_agree_with_the_kinematics(name, models, request):
    scenario = request.getfixturevalue(name)
    system, mj = scenario.system, models[name]
    rng = np.random.default_rng(11)
    obj = system.object
    for _ in range(5):
        q, v, tau = random_state(system, rng)
        qpos, qvel = ms.to_mujoco(mj, q, v)
        q_back, v_back = ms.from_mujoco(mj, qpos, qvel)
        np.testing.assert_array_equal(q_back, q)
        np.testing.assert_allclose(v_back, v, atol=1e-14)
        # Power is the same in both: qfrc . qvel = tau . v.
        np.testing.assert_allclose(ms.force_to_mujoco(mj, q, tau) @ qvel, tau @ v, rtol=1e-12)
        np.testing.assert_allclose(
            ms.force_from_mujoco(mj, q, ms.force_to_mujoco(mj, q, tau)), tau, atol=1e-13)
        # MuJoCo's own kinematics: the object's pose (w-first quaternion) and world velocity.
        data = forward(mj, q, v, np.zeros(system.nv))
        pdata = system.model.createData()
        pin.forwardKinematics(system.model, pdata, q, v)
        pin.updateFramePlacements(system.model, pdata)
        body = mj.body_of_joint[obj.joint_id]
        placement = pdata.oMi[obj.joint_id]
        np.testing.assert_allclose(data.xpos[body], placement.translation, atol=1e-12)
        np.testing.assert_allclose(data.xmat[body].reshape(3, 3), placement.rotation,
                                   atol=1e-12)
        jacobian = np.zeros((3, system.nv))
        mujoco.mj_jac(mj.model, data, jacobian, None, data.xpos[body], body)
        velocity = pin.getFrameVelocity(system.model, pdata, obj.frame_id, LWA)
        np.testing.assert_allclose(jacobian @ data.qvel, velocity.linear, atol=1e-12)
        for arm in system.arms:  # the tip sites are the tip frames
            site = mujoco.mj_name2id(mj.model, mujoco.mjtObj.mjOBJ_SITE, arm.tip_frame)
            np.testing.assert_allclose(
                data.site_xpos[site], pdata.oMf[arm.tip_frame_id].translation, atol=1e-12)


def hold_torques(system, q):
    """The torques that hold the system still with the grasp forces of the optimiser."""
    configuration = system.configuration(q, np.zeros(system.nv), geometry=False)
    lam = coop.optimize_grasp_forces(system, configuration).lam
    jacobian = system.contact_jacobian(configuration)
    tau = pin.computeGeneralizedGravity(system.model, system.model.createData(), q) - (
        jacobian.T @ lam)
    tau[system.object_v] = 0.0
    return tau


@pytest.mark.parametrize("name", SCENARIOS)
def test_bilateral_plant_forces_match_the_own_plant_on_a_hold(name, request):
    """Along 20 steps of the own plant holding the grasp, the MuJoCo plant stepped from the
    same states and torques applies the same forces, in the project's rows."""
    scenario = request.getfixturevalue(name)
    system = scenario.system
    own = coop.Simulator.for_system(system)
    plant = coop.MujocoPlant(system)
    q, v = np.array(scenario.q0), np.zeros(system.nv)
    tau = hold_torques(system, q)
    normal_matrix = coop.normal_force_matrix(system, system.configuration(q, geometry=False))
    data = system.model.createData()
    for _ in range(20):
        expected = own.step(q, v, tau, 1e-3)
        step = plant.step(q, v, tau, 1e-3)
        assert np.linalg.norm(step.lam - expected.lam) <= 2e-3 * np.linalg.norm(expected.lam)
        np.testing.assert_allclose(step.lam_mean, step.lam)
        np.testing.assert_allclose(step.contacts.normal_force, normal_matrix @ step.lam,
                                   atol=1e-6)
        # The accelerations agree to MuJoCo's softness, relative to what the constraints cancel.
        free = pin.aba(system.model, data, q, v, tau)
        assert np.abs(step.qddot - expected.qddot).max() <= 1e-3 * np.abs(free).max()
        assert np.all(step.contacts.in_contact)
        q, v = expected.q, expected.v
    assert np.all(step.contacts.gap < 1e-6) and np.all(step.contacts.tangential_drift < 1e-6)


def test_substeps_split_the_step(three_pa10):
    """substeps=4 of dt is four MuJoCo steps of dt/4 under the same torques: the same state
    as four plant steps of dt/4, with the mean of their forces."""
    system = three_pa10.system
    q, v = np.array(three_pa10.q0), np.zeros(system.nv)
    tau = hold_torques(system, q)
    tau[system.actuated_v] += np.random.default_rng(5).normal(scale=5.0, size=21)
    four = coop.MujocoPlant(system, substeps=4).step(q, v, tau, 4e-3)
    single = coop.MujocoPlant(system)
    forces = []
    for _ in range(4):
        step = single.step(q, v, tau, 1e-3)
        q, v = step.q, step.v
        forces.append(step.lam)
    np.testing.assert_allclose(four.v, v, atol=1e-9)
    np.testing.assert_allclose(pin.difference(system.model, four.q, q), 0.0, atol=1e-12)
    np.testing.assert_allclose(four.lam, np.mean(forces, axis=0), atol=1e-6)
    assert np.abs(four.v).max() > 1e-3  # it moved


def frictional_hold(scenario, steps, check=None, **options):
    """Hold the scenario still on the frictional plant (1 cm spheres, mu 0.8) with the
    force-motion controllers and the optimiser's reference; the last step's readings."""
    system = scenario.system
    plant = coop.MujocoPlant.for_system(
        system, contacts="friction", friction_coefficient=0.8,
        contact_configuration=scenario.q0, **options)
    controllers = [coop.ForceMotionController.for_arm(system, k) for k in range(len(system.arms))]
    optimizer = coop.GraspForceOptimizer(system, friction_coefficient=0.8)
    q, v = np.array(scenario.q0), np.zeros(system.nv)
    zero, tau = np.zeros(system.nv), np.zeros(system.nv)
    configuration = system.configuration(q, v, geometry=False)
    lam = np.asarray(optimizer.compute(configuration).lam)
    for _ in range(steps):
        configuration.update(q, v)
        jacobian = system.contact_jacobian(configuration)
        lam_d = optimizer.compute(configuration, contact_jacobian=jacobian).lam
        for controller in controllers:
            tau[controller.v_indices] = controller.step_in_system(
                q, v, lam, scenario.q0, zero, lam_d, jacobian, 1e-3).tau
        step = plant.step(q, v, tau, 1e-3, contact_jacobian=jacobian)
        if check is not None:
            check(step.contacts)
        q, v, lam = step.q, step.v, step.lam
    return q, step.contacts


def test_short_frictional_hold_keeps_the_grasp(three_pa10):
    """Real contacts (elliptic cones): the controllers hold three_pa10 still for 0.2 s with the
    optimiser's reference; MuJoCo's forces stay pushing and inside the real cone."""
    system = three_pa10.system

    def check(readings):
        assert np.all(readings.in_contact) and np.all(readings.normal_force > 0)
        assert np.all(readings.tangential_force <= 0.8 * readings.normal_force + 1e-6)
        assert np.all(readings.gap < 1e-4)

    q, readings = frictional_hold(three_pa10, 200, check)
    assert np.all(readings.tangential_drift < 1e-4)
    start = system.object_placement(three_pa10.q0).translation
    assert np.linalg.norm(system.object_placement(q).translation - start) < 2e-3


@pytest.mark.slow
def test_noslip_removes_the_creep_of_soft_friction(three_pa10):
    """The figures of MujocoOptions.noslip_iterations: held still for 1 s, the side tips creep
    about 0.9 mm on MuJoCo's soft friction, and stay within 1 um with noslip."""
    _, soft = frictional_hold(three_pa10, 1000, noslip_iterations=0)
    _, hard = frictional_hold(three_pa10, 1000)
    assert np.all(soft.tangential_drift[1:] > 0.5e-3)
    assert np.all(hard.tangential_drift < 1e-5)


def test_rigid_grasps_stay_welds_with_friction(two_panda):
    mj = coop.build_mujoco_model(two_panda.system, coop.MujocoOptions(contacts="friction"))
    assert [c.model for c in mj.contacts] == ["weld", "weld"]
    assert mj.model.neq == 2


def test_tip_spheres_touch_at_the_tip_points(three_pa10):
    system = three_pa10.system
    options = coop.MujocoOptions(contacts="friction", tip_radius=0.02)
    mj = coop.build_mujoco_model(system, options, contact_configuration=three_pa10.q0)
    data = forward(mj, three_pa10.q0, np.zeros(system.nv), np.zeros(system.nv))
    pdata = system.model.createData()
    pin.framesForwardKinematics(system.model, pdata, three_pa10.q0)
    for contact, info in zip(system.contacts, mj.contacts, strict=True):
        assert abs(mujoco.mj_geomDistance(
            mj.model, data, info.tip_geom_id, info.surface_geom_id, 1.0, None)) < 1e-12
        normal = pdata.oMf[contact.task.frame_b_id].rotation @ contact.task.normal
        tip = pdata.oMf[system.arms[contact.arm].tip_frame_id].translation
        np.testing.assert_allclose(data.geom_xpos[info.tip_geom_id], tip + 0.02 * normal,
                                   atol=1e-12)


@pytest.mark.parametrize("mu", [0.0, -0.5, float("nan"), float("inf")])
def test_bad_friction_coefficient_is_refused(mu):
    with pytest.raises(coop.DynamicsError, match="friction_coefficient must be finite and > 0"):
        coop.MujocoOptions(contacts="friction", friction_coefficient=mu)


@pytest.mark.parametrize(
    "options, match",
    [
        ({"cone": "conical"}, "cone='conical' is not one of"),
        ({"contacts": "soft"}, "contacts='soft' is not one of"),
        ({"tip_radius": 0.0}, "tip_radius"),
        ({"contact_solref": (0.0, 1.0)}, "contact_solref"),
        ({"contact_solimp": (0.9, 1.2, 0.001)}, "contact_solimp"),
        ({"noslip_iterations": -1}, "noslip_iterations"),
    ],
)
def test_bad_options_are_refused(options, match):
    with pytest.raises(coop.DynamicsError, match=match):
        coop.MujocoOptions(**options)


def test_compile_failure_names_the_body_and_gives_mujocos_message(three_pa10):
    model = pin.Model(three_pa10.system.model)
    model.inertias[3] = pin.Inertia(1.0, np.zeros(3), np.diag([1.0, 0.1, 0.1]))
    system = dataclasses.replace(three_pa10.system, model=model)
    with pytest.raises(coop.MujocoModelError) as caught:
        coop.build_mujoco_model(system)
    error = caught.value
    assert error.body == model.names[3] == "arm0/S3"
    assert "A + B >= C" in error.mujoco_message
    assert "body 'arm0/S3'" in str(error) and error.mujoco_message in str(error)


def test_bilateral_frictionless_contact_is_refused(wall):
    with pytest.raises(coop.MujocoModelError, match="frictionless"):
        coop.build_mujoco_model(wall.system)
    mj = coop.build_mujoco_model(wall.system, coop.MujocoOptions(contacts="friction"))
    pair = mujoco.mj_name2id(mj.model, mujoco.mjtObj.mjOBJ_PAIR, "contact0")
    assert mj.contacts[0].model == "contact" and mj.model.pair_dim[pair] == 1


def test_bad_steps_are_refused(three_pa10):
    system = three_pa10.system
    plant = coop.MujocoPlant(system)
    q, v, tau = np.array(three_pa10.q0), np.zeros(system.nv), np.zeros(system.nv)
    with pytest.raises(coop.DynamicsError, match="dt must be finite and > 0"):
        plant.step(q, v, tau, 0.0)
    bad = tau.copy()
    bad[system.object_v[0]] = 1.0
    with pytest.raises(coop.DynamicsError, match="unactuated"):
        plant.step(q, v, bad, 1e-3)
    with pytest.raises(coop.DynamicsError, match="bad state"):
        plant.step(q[:-1], v, tau, 1e-3)
    not_unit = q.copy()
    not_unit[system.object_q[3:]] = [0.0, 0.0, 0.0, 2.0]
    with pytest.raises(coop.DynamicsError, match="bad state"):
        plant.step(not_unit, v, tau, 1e-3)
    with pytest.raises(coop.DynamicsError, match="substeps"):
        coop.MujocoPlant(system, substeps=0)
