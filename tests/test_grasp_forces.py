"""Grasp-force optimisation: balance, cones, the exact cone vs the pyramid, closed forms."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pinocchio as pin
import pytest

import coop
from coop.model.grasp_forces import contact_force_maps, object_wrench

G = 9.81


def configuration_at_rest(scenario: coop.Scenario) -> object:
    system = scenario.system
    return system.configuration(scenario.q0, np.zeros(system.nv), geometry=False)


def tip_forces(scenario: coop.Scenario, configuration, lam):
    """World force on each tip and each contact's outward normal (independent of the maps)."""
    system = scenario.system
    forces, normals = [], []
    data = configuration.data
    for contact in system.contacts:
        task = contact.task
        normals.append(data.oMf[task.frame_b_id].rotation @ task.normal)
        part = lam[contact.rows]
        if contact.kind == "point":
            forces.append(part)
        else:  # rigid: the generalised force J^T lam of the contact, on the tip's frame
            oMa, oMb = data.oMf[task.frame_a_id], data.oMf[task.frame_b_id]
            forces.append(oMa.rotation @ (pin.Jlog6(oMb.actInv(oMa)).T @ part)[:3])
    return np.array(forces), np.array(normals)


def assert_in_cones(scenario, configuration, result, settings, slack=1e-7):
    forces, normals = tip_forces(scenario, configuration, np.asarray(result.lam))
    normal = np.einsum("ij,ij->i", forces, normals)
    tangential = np.linalg.norm(forces - normal[:, None] * normals, axis=1)
    assert np.all(normal >= settings.f_min - slack)
    assert np.all(tangential <= settings.mu_design * normal + slack)
    np.testing.assert_allclose(result.normal_force, normal, atol=1e-9)
    np.testing.assert_allclose(result.tangential_force, tangential, atol=1e-9)
    return normal, tangential


@pytest.mark.parametrize("cone", ["pyramid", "soc"])
@pytest.mark.parametrize("name", ["three_pa10", "two_panda"])
def test_forces_balance_the_object_inside_the_cones(name, cone, request):
    scenario = request.getfixturevalue(name)
    system = scenario.system
    configuration = configuration_at_rest(scenario)
    settings = coop.GraspForceSettings(mu_design=0.5, f_min=3.0, cone=cone)
    result = coop.optimize_grasp_forces(system, configuration, settings)
    # The balance, against the object's own dynamics: G lam = m (R^T (-g)) at rest, no torque
    # about the centre (the contacts are at the face centres, the centre of mass is the frame's).
    grasp = system.contact_jacobian(configuration)[:, system.object_v].T
    rotation = system.object_placement(scenario.q0).rotation
    weight = system.object.mass * rotation.T @ np.array([0.0, 0.0, G])
    np.testing.assert_allclose(grasp @ result.lam, np.concatenate([weight, np.zeros(3)]),
                               atol=1e-6)
    assert result.residual < 1e-6
    normal, tangential = assert_in_cones(scenario, configuration, result, settings)
    np.testing.assert_allclose(result.cone_margin, 0.5 * normal - tangential, atol=1e-9)


def test_the_pyramid_is_inside_the_exact_cone_and_converges_to_it(three_pa10):
    """Independent solver: clarabel's SOC. The inscribed pyramid's feasible set is inside the
    cone, so its optimum costs at least the SOC's, and 64 edges come within 1 - cos(pi/64)."""
    system = three_pa10.system
    configuration = configuration_at_rest(three_pa10)
    soc = coop.optimize_grasp_forces(
        system, configuration, coop.GraspForceSettings(cone="soc"))
    costs = {}
    for edges in (4, 8, 64):
        pyramid = coop.optimize_grasp_forces(
            system, configuration, coop.GraspForceSettings(edges=edges))
        costs[edges] = float(np.linalg.norm(pyramid.lam))
        assert costs[edges] >= np.linalg.norm(soc.lam) - 1e-6
    assert costs[4] > costs[8] > costs[64]
    pyramid = coop.optimize_grasp_forces(
        system, configuration, coop.GraspForceSettings(edges=64))
    bound = 1.0 - np.cos(np.pi / 64)
    np.testing.assert_allclose(pyramid.normal_force, soc.normal_force,
                               rtol=1.5 * bound, atol=1e-6)


def test_symmetric_squeeze_has_the_closed_form(two_panda):
    """Two grasps on opposite faces share the weight m g: each carries m g / 2 tangentially and
    presses with max(f_min, m g / (2 mu_design)) (exact cone, smallest forces)."""
    system = two_panda.system
    configuration = configuration_at_rest(two_panda)
    mass = system.object.mass
    for mu, f_min in ((0.5, 2.0), (0.8, 2.0), (0.5, 20.0)):
        settings = coop.GraspForceSettings(mu_design=mu, f_min=f_min, cone="soc")
        result = coop.optimize_grasp_forces(system, configuration, settings)
        expected_normal = max(f_min, mass * G / (2 * mu))
        np.testing.assert_allclose(result.normal_force, expected_normal, rtol=1e-6)
        np.testing.assert_allclose(result.tangential_force, mass * G / 2, rtol=1e-6)


def test_point_contacts_push_only(three_pa10):
    """three_pa10's pushing contacts: every normal force positive, in the cone, and the front
    contact (facing the two side ones' friction) at its minimum."""
    system = three_pa10.system
    configuration = configuration_at_rest(three_pa10)
    settings = coop.GraspForceSettings(mu_design=0.6, f_min=1.5, cone="soc")
    result = coop.optimize_grasp_forces(system, configuration, settings)
    normal, tangential = assert_in_cones(three_pa10, configuration, result, settings)
    assert np.all(normal > 0)
    # The side contacts carry the weight and the front push by friction: closed form.
    side_tangential = np.hypot(system.object.mass * G / 2, settings.f_min / 2)
    np.testing.assert_allclose(normal, [settings.f_min] + [side_tangential / 0.6] * 2, rtol=1e-6)


def test_inertial_wrench_of_the_commanded_motion(three_pa10):
    system = three_pa10.system
    configuration = configuration_at_rest(three_pa10)
    acceleration = np.array([0.5, -0.2, 1.0, 0.0, 0.0, 0.0])
    wrench = object_wrench(system, configuration, acceleration)
    rotation = system.object_placement(three_pa10.q0).rotation
    mass = system.object.mass
    expected = mass * (acceleration[:3] + rotation.T @ np.array([0.0, 0.0, G]))
    np.testing.assert_allclose(wrench[:3], expected, atol=1e-12)
    np.testing.assert_allclose(wrench[3:], 0.0, atol=1e-12)
    angular = np.array([0.0, 0.0, 0.0, 0.3, -1.0, 2.0])
    inertia = system.model.inertias[system.object.joint_id].inertia
    np.testing.assert_allclose(
        object_wrench(system, configuration, angular)[3:], inertia @ angular[3:], atol=1e-12)
    result = coop.optimize_grasp_forces(
        system, configuration, coop.GraspForceSettings(cone="soc"),
        object_acceleration=acceleration)
    grasp = system.contact_jacobian(configuration)[:, system.object_v].T
    np.testing.assert_allclose(grasp @ result.lam, wrench, atol=1e-6)


def test_optimizer_keeps_the_previous_squeeze(three_pa10):
    system = three_pa10.system
    configuration = configuration_at_rest(three_pa10)
    optimizer = coop.GraspForceOptimizer(system, friction_coefficient=0.8)
    cold = optimizer.compute(configuration)
    # A previous reference squeezing harder (plus the same load) is kept, not relaxed.
    squeeze = coop.internal_contact_forces(system, configuration, 15.0)
    optimizer.previous = np.asarray(cold.lam) + squeeze
    warm = optimizer.compute(configuration)
    np.testing.assert_allclose(warm.lam, (np.asarray(cold.lam) + squeeze) / (1 + 1e-3),
                               atol=0.05)
    assert np.all(warm.normal_force > cold.normal_force + 10.0)
    optimizer.reset()
    np.testing.assert_allclose(optimizer.compute(configuration).lam, cold.lam, atol=1e-6)


def test_maps_match_the_tasks_normal_force(two_panda):
    system = two_panda.system
    configuration = configuration_at_rest(two_panda)
    maps = contact_force_maps(system, configuration)
    lam = np.random.default_rng(0).normal(size=system.n_contact_rows)
    np.testing.assert_allclose(
        maps.normal @ lam, coop.normal_force_matrix(system, configuration) @ lam, atol=1e-12)
    forces, normals = tip_forces(two_panda, configuration, lam)
    tangential = forces - np.einsum("ij,ij->i", forces, normals)[:, None] * normals
    np.testing.assert_allclose(np.linalg.norm(maps.tangent @ lam, axis=1),
                               np.linalg.norm(tangential, axis=1), atol=1e-12)


@pytest.mark.parametrize("cone", ["pyramid", "soc"])
def test_infeasible_distribution_names_the_contact_and_the_cone(three_pa10, cone):
    system = three_pa10.system
    configuration = configuration_at_rest(three_pa10)
    settings = coop.GraspForceSettings(mu_design=0.2, f_max=50.0, cone=cone)
    with pytest.raises(coop.InfeasibleGraspError) as caught:
        coop.optimize_grasp_forces(system, configuration, settings)
    error = caught.value
    # The side contacts carry the weight: each needs (m g / 2) / 0.2 = 73.6 N > 50 N.
    assert error.contact in ("contact1", "contact2")
    assert error.contact in str(error)
    assert "pyramid of 8 edges" in str(error) or "exact cone" in str(error)
    assert "mu_design 0.2" in str(error) and "f_max 50 N" in str(error)
    assert error.shortfall > 0


def clarabel_slacks(scenario, configuration, settings, acceleration):
    """Independent solver: clarabel on the diagnosis's slack LP (each contact's rows relaxed
    by s_c >= 0, min sum s_c, the same 1e-9 regularisation), built here from the cone rows."""
    import qpsolvers
    import scipy.sparse as sparse

    from coop.model.grasp_cones import cone_rows
    from coop.model.grasp_forces import grasp_matrix

    system = scenario.system
    grasp = grasp_matrix(system, configuration, None)
    wrench = object_wrench(system, configuration, acceleration, None, None)
    rows, count = grasp.shape[1], len(system.contacts)
    C, d, owners = cone_rows(system, contact_force_maps(system, configuration), settings)
    relax = np.eye(count)[owners]
    inequality = np.block([[C, -relax], [np.zeros((count, rows)), -np.eye(count)]])
    problem = qpsolvers.Problem(
        sparse.csc_matrix(1e-9 * np.eye(rows + count)),
        np.concatenate([np.zeros(rows), np.ones(count)]),
        sparse.csc_matrix(inequality), np.concatenate([d, np.zeros(count)]),
        sparse.csc_matrix(np.hstack([grasp, np.zeros((6, count))])), wrench)
    solution = qpsolvers.solve_problem(problem, solver="clarabel")
    assert solution.found
    return solution.x[rows:]


@pytest.mark.parametrize(
    "name, mu_design, f_max, acceleration",
    [
        ("three_pa10", 0.2, 50.0, None),  # the test above's state
        ("three_pa10", 0.1, 20.0, [2.0, -1.0, 0.0, 0.0, 0.5, 0.0]),
        ("two_panda", 0.3, 10.0, [2.0, -1.0, 0.0, 0.0, 0.5, 0.0]),  # no tie: one contact
        ("two_panda", 0.05, 50.0, [0.0, 0.0, 3.0, 0.0, 0.0, 0.0]),
    ],
)
def test_the_diagnosis_agrees_with_clarabel(name, mu_design, f_max, acceleration, request):
    """daqp solves the diagnosis (always); clarabel, the solver it replaced, is the reference.
    Measured on 68 infeasible states: within 1e-6 N; asserted to 1e-5 N. The named contact is
    one whose relaxation is the largest (the side contacts of three_pa10 tie)."""
    scenario = request.getfixturevalue(name)
    configuration = configuration_at_rest(scenario)
    settings = coop.GraspForceSettings(mu_design=mu_design, f_min=2.0, f_max=f_max)
    acceleration = None if acceleration is None else np.array(acceleration)
    with pytest.raises(coop.InfeasibleGraspError) as caught:
        coop.optimize_grasp_forces(scenario.system, configuration, settings,
                                   object_acceleration=acceleration)
    error = caught.value
    reference = clarabel_slacks(scenario, configuration, settings, acceleration)
    assert error.shortfall == pytest.approx(reference.max(), abs=1e-5)
    largest = {contact.name for contact, slack in zip(scenario.system.contacts, reference,
                                                      strict=True)
               if slack >= reference.max() - 1e-5}
    assert error.contact in largest


def test_the_diagnosis_does_not_depend_on_clarabel_being_importable(three_pa10):
    """A process that keeps clarabel out (as a campaign worker does) gets the diagnosis of one
    that has it. Before, clarabel solved it when importable and daqp otherwise: the shortfalls
    differed by 1e-7 N. The two processes may round the inputs differently in the last digit
    (their heaps differ), hence 1e-12 N, not bit for bit."""
    import qpsolvers

    assert "clarabel" in qpsolvers.available_solvers
    code = (
        "import sys\n"
        "sys.modules['clarabel'] = None\n"
        "import numpy as np, coop, qpsolvers\n"
        "assert 'clarabel' not in qpsolvers.available_solvers\n"
        "scenario = coop.three_pa10()\n"
        "system = scenario.system\n"
        "configuration = system.configuration(scenario.q0, np.zeros(system.nv), geometry=False)\n"
        "settings = coop.GraspForceSettings(mu_design=0.2, f_max=50.0)\n"
        "try:\n"
        "    coop.optimize_grasp_forces(system, configuration, settings)\n"
        "except coop.InfeasibleGraspError as error:\n"
        "    print(error.contact, error.shortfall.hex())\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            timeout=120, check=True)
    contact, shortfall = result.stdout.split()
    with pytest.raises(coop.InfeasibleGraspError) as caught:
        coop.optimize_grasp_forces(three_pa10.system, configuration_at_rest(three_pa10),
                                   coop.GraspForceSettings(mu_design=0.2, f_max=50.0))
    assert caught.value.shortfall == pytest.approx(float.fromhex(shortfall), abs=1e-12)
    assert contact in ("contact1", "contact2") and caught.value.contact in ("contact1",
                                                                             "contact2")


def test_a_wrench_the_grasp_cannot_span_is_diagnosed_as_such(three_pa10):
    from coop.model.grasp_cones import _infeasible, cone_rows
    from coop.model.grasp_forces import grasp_matrix

    system = three_pa10.system
    configuration = configuration_at_rest(three_pa10)
    settings = coop.GraspForceSettings(mu_design=0.2, f_max=50.0)
    grasp = grasp_matrix(system, configuration, None).copy()
    grasp[5] = 0.0  # no contact force makes a torque about z ...
    wrench = np.array([0.0, 0.0, 29.43, 0.0, 0.0, 1.0])  # ... and the object needs one
    C, d, owners = cone_rows(system, contact_force_maps(system, configuration), settings)
    error = _infeasible(system, grasp, wrench, C, d, owners, settings)
    assert error.contact is None and error.shortfall == float("inf")
    assert "does not span it" in str(error)


@pytest.mark.parametrize("mu", [0.0, -0.3, float("nan"), float("inf")])
def test_bad_friction_coefficient_is_refused(three_pa10, mu):
    with pytest.raises(coop.ContactForceError, match="friction coefficient"):
        coop.GraspForceOptimizer(three_pa10.system, friction_coefficient=mu)


def test_design_coefficient_must_be_below_mu(three_pa10):
    with pytest.raises(coop.ContactForceError, match="mu_design=0.8 must be below"):
        coop.GraspForceOptimizer(
            three_pa10.system, coop.GraspForceSettings(mu_design=0.8), friction_coefficient=0.8)


@pytest.mark.parametrize(
    "options, match",
    [
        ({"mu_design": 0.0}, "mu_design"),
        ({"mu_design": float("nan")}, "mu_design"),
        ({"f_min": -1.0}, "f_min"),
        ({"f_min": 5.0, "f_max": 5.0}, "f_max"),
        ({"cone": "cylinder"}, "cone"),
        ({"edges": 2}, "edges"),
        ({"solver": "nope"}, "solver"),
    ],
)
def test_bad_settings_are_refused(options, match):
    with pytest.raises(coop.ContactForceError, match=match):
        coop.GraspForceSettings(**options)


def test_previous_of_the_wrong_shape_is_refused(three_pa10):
    configuration = configuration_at_rest(three_pa10)
    with pytest.raises(coop.ContactForceError, match=r"previous must be finite of shape \(9,\)"):
        coop.optimize_grasp_forces(three_pa10.system, configuration, previous=np.zeros(4))


@pytest.mark.parametrize("name", ["three_pa10", "two_panda", "pa10_wall"])
def test_the_compiled_force_maps_are_the_references_bit_for_bit(name):
    """contact_force_maps (bases and point/frictionless rows compiled) against the loop of
    contact_force_maps_reference, at random states: the same numbers, not merely close."""
    from coop.model.grasp_cones import contact_force_maps_reference

    scenario = getattr(coop, name)()
    system = scenario.system
    rng = np.random.default_rng(11)
    kinds = {contact.kind for contact in system.contacts}
    assert kinds <= {"point", "rigid", "frictionless"} and kinds
    for _ in range(20):
        q = pin.integrate(system.model, scenario.q0, rng.normal(scale=0.5, size=system.nv))
        configuration = system.configuration(q, geometry=False)
        fast = contact_force_maps(system, configuration)
        reference = contact_force_maps_reference(system, configuration)
        for field in ("normal", "tangent", "normal_world"):
            assert np.array_equal(getattr(fast, field), getattr(reference, field)), field


def test_the_compiled_tangent_bases_are_the_references_on_both_hemispheres():
    from coop.model._force_map_kernel import POINT, tangent_bases_and_rows
    from coop.model.grasp_cones import _tangent_basis

    rng = np.random.default_rng(12)
    normals = rng.normal(size=(200, 3))
    normals /= np.linalg.norm(normals, axis=1)[:, None]
    normals[:2] = [[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]]
    count = len(normals)
    starts = np.arange(count, dtype=np.intp) * 3
    normal, tangent = np.zeros((count, 3 * count)), np.zeros((count, 2, 3 * count))
    bases = np.empty((count, 2, 3))
    kinds = np.full(count, POINT, dtype=np.intp)
    tangent_bases_and_rows(normals, kinds, starts, starts + 3, normal, tangent, bases)
    assert (normals[:, 2] < 0).sum() > 50
    for k in range(count):
        assert np.array_equal(bases[k], _tangent_basis(normals[k]))
        assert np.array_equal(tangent[k, :, 3 * k : 3 * k + 3], bases[k])
        assert np.array_equal(normal[k, 3 * k : 3 * k + 3], normals[k])
    assert np.count_nonzero(normal) <= 3 * count
