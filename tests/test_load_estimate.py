"""The force reference that learns the object's load (``PlannerSettings.load_filter_time``).

Checked against independent computations: the filter's closed form, pinocchio's RNEA and
generalised gravity for the wrench the reference balances, and MuJoCo's own model (the
object's mass and gravity there) for what the estimate converges to. The 300-iteration runs
of the diagnosis (docs/real_contacts.md, "A load the model does not know") are marked slow.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pinocchio as pin
import pytest

import coop
from coop.planning.force_reference import GraspForceReference, SqueezeReference

FRICTION = {"plant": "mujoco", "contacts": "friction", "friction_coefficient": 0.8}


def test_the_filter_is_a_backward_euler_first_order_lag():
    time_constant, dt = 0.01, 1e-3
    estimator = coop.LoadEstimator(time_constant, dt)
    measured = np.array([1.0, -2.0, 5.9, 0.1, -0.3, 0.02])
    nominal = np.array([0.5, 0.0, 29.43, 0.0, 0.0, 0.0])
    for _ in range(25):
        estimator.update(measured, nominal)
    pole = time_constant / (time_constant + dt)  # d_k = x (1 - pole^k) for a constant x
    np.testing.assert_allclose(estimator.offset, (measured - nominal) * (1 - pole**25),
                               rtol=1e-12)
    estimator.reset()
    np.testing.assert_array_equal(estimator.offset, np.zeros(6))


@pytest.mark.parametrize("value", [0.0, -0.01, float("nan"), float("inf"), True, "0.01"])
def test_a_bad_filter_time_is_refused_naming_the_field(value):
    with pytest.raises(coop.PlannerError, match="load_filter_time"):
        coop.PlannerSettings(load_filter_time=value)
    with pytest.raises(coop.PlannerError, match="time_constant"):
        coop.LoadEstimator(value, 1e-3)


def test_a_scenario_without_an_object_has_no_load_to_learn(wall):
    with pytest.raises(coop.PlannerError, match="load_filter_time.*has none"):
        coop.PlannerSettings(load_filter_time=0.01).resolved(wall)


def _object_rows(scenario, settings):
    """A state off rest (object velocity and commanded acceleration) and pinocchio's RNEA."""
    system = scenario.system
    rng = np.random.default_rng(3)
    v = np.zeros(system.nv)
    v[system.object_v] = rng.normal(0.0, 0.05, 6)
    acceleration = rng.normal(0.0, 0.3, 6)
    configuration = system.configuration(scenario.q0, geometry=False)
    jacobian = system.contact_jacobian(configuration)
    a = np.zeros(system.nv)
    a[system.object_v] = acceleration
    data = system.model.createData()
    rnea = pin.rnea(system.model, data, scenario.q0, v, a)[system.object_v]
    return configuration, jacobian, v, acceleration, rnea


@pytest.mark.parametrize("name", ["three_pa10", "two_panda"])
def test_the_grasp_reference_balances_the_nominal_wrench_plus_the_estimate(name, request):
    scenario = request.getfixturevalue(name)  # point contacts, and welds
    settings = coop.PlannerSettings(**FRICTION, load_filter_time=0.01).resolved(scenario)
    reference = GraspForceReference(scenario, settings)
    configuration, jacobian, v, acceleration, rnea = _object_rows(scenario, settings)
    offset = np.array([0.4, -0.3, 5.9, 0.05, -0.08, 0.03])
    reference.load.offset = offset.copy()
    lam_d = reference(configuration, jacobian, velocity=v, object_acceleration=acceleration).lam_d
    grasp = jacobian[:, scenario.system.object_v].T
    np.testing.assert_allclose(grasp @ lam_d, rnea + offset, atol=1e-6)
    # observe() compares the measured wrench with the nominal part alone: forces that
    # balance nominal + estimate leave nothing new to learn.
    reference.observe(lam_d, jacobian)
    np.testing.assert_allclose(reference.load.offset, offset, atol=1e-6)


def test_a_zero_estimate_changes_nothing_bit_for_bit(three_pa10):
    with_load = coop.PlannerSettings(**FRICTION, load_filter_time=0.01).resolved(three_pa10)
    without = coop.PlannerSettings(**FRICTION).resolved(three_pa10)
    configuration, jacobian, v, acceleration, _ = _object_rows(three_pa10, without)
    references = [GraspForceReference(three_pa10, s) for s in (with_load, without)]
    assert references[1].load is None
    lam = [r(configuration, jacobian, velocity=v, object_acceleration=acceleration).lam_d
           for r in references]
    np.testing.assert_array_equal(lam[0], lam[1])


def test_the_squeeze_reference_adds_the_least_norm_share_of_the_estimate(three_pa10):
    settings = coop.PlannerSettings(load_filter_time=0.01).resolved(three_pa10)
    reference = SqueezeReference(three_pa10, settings)
    system = three_pa10.system
    configuration = system.configuration(three_pa10.q0, geometry=False)
    jacobian = system.contact_jacobian(configuration)
    offset = np.array([0.0, 0.2, 5.9, 0.01, 0.0, -0.02])
    plain = SqueezeReference(three_pa10)(configuration, jacobian).lam_d
    reference.load.offset = offset.copy()
    lam_d = reference(configuration, jacobian).lam_d
    grasp = jacobian[:, system.object_v].T
    gravity = pin.computeGeneralizedGravity(system.model, system.model.createData(),
                                            three_pa10.q0)[system.object_v]
    np.testing.assert_allclose(grasp @ lam_d, gravity + offset, atol=1e-9)
    np.testing.assert_allclose(lam_d - plain, np.linalg.pinv(grasp) @ offset, atol=1e-9)


def _excess_weight(scenario, plant, q):
    """MuJoCo's object mass minus the model's, times MuJoCo's gravity, object LOCAL frame.

    Returns the wrench [force; torque about the object's origin] the contacts must add.
    """
    model = plant.mujoco_model.model
    free = int(np.flatnonzero(model.jnt_type == mujoco.mjtJoint.mjJNT_FREE)[0])
    body = int(model.jnt_bodyid[free])
    system = scenario.system
    nominal = system.model.inertias[system.object.joint_id]
    excess = float(model.body_mass[body]) - nominal.mass
    rotation = pin.Quaternion(q[system.object.q_indices[3:]]).toRotationMatrix()
    force = -excess * rotation.T @ np.asarray(model.opt.gravity)  # the contacts push it up
    return np.concatenate([force, np.cross(nominal.lever, force)])


def _hold(scenario, settings):
    """The closed loop's hold, and the load estimate after each of its steps (if any)."""
    planner = coop.IterativePlanner(scenario, settings)
    forces, seen = planner.planning.forces, []
    if forces.load is not None:
        observe = forces.observe

        def recording(lam, jacobian):
            observe(lam, jacobian)
            seen.append(forces.load.offset.copy())

        forces.observe = recording
    planner.loop.reset()
    held = planner.loop.hold(scenario.q0, settings.hold_time)
    return planner, held, np.array(seen)


@pytest.mark.parametrize("mass_factor", [1.2, 0.8])
def test_the_hold_learns_the_real_load_on_the_frictional_plant(three_pa10, mass_factor):
    disturbances = coop.PlantDisturbances(object_mass_factor=mass_factor)
    position = three_pa10.system.object.q_indices[:3]
    drift = {}
    for label, filter_time in (("learnt", 0.01), ("nominal", None)):
        settings = coop.PlannerSettings(**FRICTION, disturbances=disturbances,
                                        load_filter_time=filter_time, hold_time=0.6)
        planner, held, seen = _hold(three_pa10, settings)
        drift[label] = float(np.linalg.norm(held.q[position] - three_pa10.q0[position]))
        if filter_time is not None:
            # The reading carries the object's inertial wrench too: it sways by a few cm/s
            # and pitches by ~0.15 rad/s after the default 0.3 s hold (MuJoCo's own contact
            # wrench agrees with the reading). A 0.6 s hold and the mean over its last 0.2 s
            # average the sway out.
            expected = _excess_weight(three_pa10, planner.loop.plant, held.q)
            learnt = seen[-200:].mean(axis=0)
            np.testing.assert_allclose(learnt[:3], expected[:3], atol=0.05 * abs(expected[2]))
            np.testing.assert_allclose(learnt[3:], expected[3:], atol=0.05)
    # The nominal load lets the object move: the arms yield to the force loop (docs).
    assert drift["learnt"] < 2e-3 < 1e-2 < drift["nominal"], drift


def test_the_own_plant_learns_the_load_with_the_squeeze_reference(three_pa10):
    settings = coop.PlannerSettings(
        disturbances=coop.PlantDisturbances(object_mass_factor=1.2), load_filter_time=0.01
    )
    planner, held, seen = _hold(three_pa10, settings)
    system = three_pa10.system
    nominal = system.model.inertias[system.object.joint_id]
    rotation = pin.Quaternion(held.q[system.object.q_indices[3:]]).toRotationMatrix()
    force = 0.2 * nominal.mass * rotation.T @ -system.model.gravity.linear
    np.testing.assert_allclose(seen[-100:, :3].mean(axis=0), force, atol=0.05 * abs(force[2]))


@pytest.mark.slow
@pytest.mark.parametrize("mass_factor", [1.2, 0.8])
def test_a_mass_off_the_model_keeps_the_frictional_grasp_with_the_learnt_load(
    three_pa10, mass_factor
):
    # The one-disturbance cases of docs/campaigns.md: without the option both lose the grasp.
    settings = coop.PlannerSettings(
        **FRICTION, max_iterations=300, load_filter_time=0.01,
        disturbances=coop.PlantDisturbances(object_mass_factor=mass_factor),
    )
    metrics = coop.compute_metrics(coop.IterativePlanner(three_pa10, settings).run())
    assert metrics.separation_steps == 0
    assert metrics.torque_saturation_steps == 0
    assert metrics.cone_violation_steps == 0


def test_the_campaign_passes_the_filter_time_to_both_methods():
    from benchmarks.campaign.__main__ import main
    from benchmarks.campaign.runs import CampaignConfig, planner_settings
    from benchmarks.campaign.variants import draw_variant
    from benchmarks.campaign.worker import config_from_identity

    plain = CampaignConfig("three_pa10", 1, 0, plant="mujoco", contacts="friction")
    assert "load_filter_time" not in plain.identity()  # earlier campaigns still resume
    learnt = CampaignConfig("three_pa10", 1, 0, plant="mujoco", contacts="friction",
                            load_filter_time=0.01)
    assert config_from_identity(learnt.identity()) == learnt
    params = draw_variant(learnt.ranges, 0, 0).params
    assert planner_settings(learnt, params).load_filter_time == 0.01
    assert planner_settings(plain, params).load_filter_time is None
    for bad in ("0", "-1", "nan"):
        with pytest.raises(SystemExit):
            main(["--out", "/nonexistent", "--load-filter-time", bad])
