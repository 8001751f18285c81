"""Grasp matrix and desired contact forces, against closed forms and Newton-Euler."""

from __future__ import annotations

import coal
import numpy as np
import pinocchio as pin
import pytest

import coop
import hqp
from coop import ContactSpec, ObjectSpec, ObstacleSpec, build_system, pa10_arm

G_VECTOR = np.array([0.0, 0.0, -9.81])
MASS = 3.0


def yaw(angle: float, x: float, y: float) -> pin.SE3:
    return pin.SE3(pin.utils.rotate("z", angle), np.array([x, y, 0.0]))


def three_point_system(kind: str = "point") -> coop.CooperativeSystem:
    # a tilted box so that the world and object frames differ
    placement = pin.SE3(pin.rpy.rpyToMatrix(0.2, -0.1, 0.4), np.array([0.0, 0.0, 0.55]))
    box = ObjectSpec("box", (0.35, 0.40, 0.30), MASS, placement)
    arms = [
        pa10_arm(yaw(np.pi, 1.1, 0.0)),
        pa10_arm(yaw(np.pi / 2, 0.0, -1.0)),
        pa10_arm(yaw(-np.pi / 2, 0.0, 1.0)),
    ]
    contacts = [
        ContactSpec(0, (0.175, 0.05, 0.02), kind),
        ContactSpec(1, (-0.03, -0.2, 0.0), kind),
        ContactSpec(2, (0.04, 0.2, -0.05), kind),
    ]
    return build_system(arms, box, contacts)


@pytest.fixture(scope="module")
def system() -> coop.CooperativeSystem:
    return three_point_system()


@pytest.fixture(scope="module")
def configuration(system):
    q = coop.solve_initial_configuration(system)
    return system.configuration(q)


def world_points_and_normals(system, configuration):
    data = configuration.data
    placement = data.oMf[system.object.frame_id]
    points = [placement.act(c.point) for c in system.contacts]
    normals = [placement.rotation @ c.normal for c in system.contacts]
    return placement, points, normals


def moment_about(centre, points, forces):
    """Moment about ``centre`` of the forces ``-f`` the object feels at ``points``."""
    return sum(np.cross(p - centre, -f) for p, f in zip(points, forces, strict=True))


def test_grasp_matrix_is_the_closed_form(system, configuration):
    grasp = coop.grasp_matrix(system, configuration)
    assert grasp.shape == (6, 9)
    rotation = configuration.data.oMf[system.object.frame_id].rotation
    for contact in system.contacts:
        # the object feels -lambda at r: local force -R^T lambda, torque r x (-R^T lambda)
        r = contact.point
        expected = -np.vstack([rotation.T, pin.skew(r) @ rotation.T])
        np.testing.assert_allclose(grasp[:, contact.rows], expected, atol=1e-12)
    assert np.linalg.matrix_rank(grasp) == 6


def test_internal_forces_squeeze_without_moving_the_object(system, configuration):
    squeeze = np.array([10.0, 12.0, 8.0])
    lam = coop.internal_contact_forces(system, configuration, squeeze)
    np.testing.assert_allclose(coop.grasp_matrix(system, configuration) @ lam, 0.0, atol=1e-10)
    placement, points, normals = world_points_and_normals(system, configuration)
    forces = [lam[c.rows] for c in system.contacts]  # force on each tip, world frame
    # Newton-Euler on the object in the world: no net force, no net moment
    np.testing.assert_allclose(sum(-f for f in forces), 0.0, atol=1e-10)
    moment = moment_about(placement.translation, points, forces)
    np.testing.assert_allclose(moment, 0.0, atol=1e-10)
    # compression: the object pushes each tip out along its outward normal, by its magnitude
    pressing = [n @ f for n, f in zip(normals, forces, strict=True)]
    np.testing.assert_allclose(pressing, squeeze, atol=1e-10)
    np.testing.assert_allclose(
        coop.normal_force_matrix(system, configuration) @ lam, squeeze, atol=1e-10
    )


def test_three_point_squeeze_is_unique(system, configuration):
    """Three point contacts: G and the three normal rows fix all 9 components."""
    grasp = coop.grasp_matrix(system, configuration)
    normal = coop.normal_force_matrix(system, configuration)
    assert np.linalg.matrix_rank(np.vstack([grasp, normal])) == 9


def assert_minimum_norm(lam, constraints):
    """Any other solution differs by a null-space direction of the constraints: lam is
    orthogonal to all of them."""
    _, s, vt = np.linalg.svd(constraints)
    free = vt[np.sum(s > 1e-10) :]
    assert free.shape[0] > 0
    np.testing.assert_allclose(free @ lam, 0.0, atol=1e-9)


def test_load_share_holds_the_object_against_gravity(system, configuration):
    lam = coop.load_contact_forces(system, configuration)
    placement, points, _ = world_points_and_normals(system, configuration)
    forces = [lam[c.rows] for c in system.contacts]
    # Newton-Euler: contact forces on the object balance its weight about its centre
    np.testing.assert_allclose(sum(-f for f in forces) + MASS * G_VECTOR, 0.0, atol=1e-10)
    moment = moment_about(placement.translation, points, forces)
    np.testing.assert_allclose(moment, 0.0, atol=1e-10)
    # the same through pinocchio's RNEA on the object rows, and minimum norm: no internal part
    np.testing.assert_allclose(
        coop.grasp_matrix(system, configuration) @ lam,
        coop.object_gravity_wrench(system, configuration),
        atol=1e-10,
    )
    squeeze = coop.internal_contact_forces(system, configuration)
    assert abs(lam @ squeeze) < 1e-9
    local_weight = placement.rotation.T @ (-MASS * G_VECTOR)
    np.testing.assert_allclose(coop.object_gravity_wrench(system, configuration)[:3], local_weight)


def test_reference_leaves_the_object_in_static_equilibrium(system, configuration):
    lam = coop.internal_contact_forces(system, configuration) + coop.load_contact_forces(
        system, configuration
    )
    model = system.model
    zero = np.zeros(model.nv)
    gravity = pin.rnea(model, model.createData(), configuration.q, zero, zero)
    jacobian = system.contact_jacobian(configuration)
    # M qddot + h = tau + J^T lambda with qddot = 0, v = 0: the unactuated rows need no tau
    residual = gravity - jacobian.T @ lam
    np.testing.assert_allclose(residual[system.object_v], 0.0, atol=1e-10)


def test_frictionless_contacts_cannot_hold_this_box():
    """The paper's frictionless contacts, at the three_pa10 face centres: no squeeze, no hold."""
    system = frictionless_box_system()
    configuration = system.configuration(system.q_reference)
    with pytest.raises(coop.ContactForceError, match="cannot balance"):
        coop.internal_contact_forces(system, configuration)
    with pytest.raises(coop.ContactForceError, match="against gravity"):
        coop.load_contact_forces(system, configuration)


def test_two_opposite_frictionless_contacts_can_squeeze():
    box = ObjectSpec("box", (0.3, 0.3, 0.3), 1.0, pin.SE3(np.eye(3), np.array([0, 0, 0.5])))
    arms = [pa10_arm(yaw(np.pi / 2, 0.0, -0.9)), pa10_arm(yaw(-np.pi / 2, 0.0, 0.9))]
    contacts = [
        ContactSpec(0, (0, -0.15, 0), "frictionless"),
        ContactSpec(1, (0, 0.15, 0), "frictionless"),
    ]
    system = build_system(arms, box, contacts)
    lam = coop.internal_contact_forces(system, system.configuration(system.q_reference), 7.0)
    np.testing.assert_allclose(lam, [7.0, 7.0], atol=1e-12)


def test_rigid_grasps():
    box = ObjectSpec("box", (0.3, 0.3, 0.3), 2.0, pin.SE3(np.eye(3), np.array([0, 0, 0.5])))
    arms = [pa10_arm(yaw(np.pi / 2, 0.0, -0.9)), pa10_arm(yaw(-np.pi / 2, 0.0, 0.9))]
    contacts = [ContactSpec(0, (0, -0.15, 0), "rigid"), ContactSpec(1, (0, 0.15, 0), "rigid")]
    system = build_system(arms, box, contacts)
    configuration = system.configuration(coop.solve_initial_configuration(system))
    grasp = coop.grasp_matrix(system, configuration)
    assert grasp.shape == (6, 12)
    lam = coop.internal_contact_forces(system, configuration, 15.0)
    np.testing.assert_allclose(grasp @ lam, 0.0, atol=1e-10)
    for contact in system.contacts:
        force = contact.task.compute_normal_force(configuration, lam[contact.rows])
        assert force == pytest.approx(15.0, abs=1e-9)
    normal = coop.normal_force_matrix(system, configuration)
    assert_minimum_norm(lam, np.vstack([grasp, normal]))
    load = coop.load_contact_forces(system, configuration)
    np.testing.assert_allclose(
        grasp @ load, coop.object_gravity_wrench(system, configuration), atol=1e-10
    )
    assert_minimum_norm(load, grasp)


def wall_contact_system() -> coop.CooperativeSystem:
    """One PA10 pressing a wall at x = 0.8 m through a point contact, no object."""
    wall = ObstacleSpec(coal.Box(0.05, 1.0, 1.0), pin.SE3(np.eye(3), np.array([0.8, 0, 0.5])))
    return build_system(
        [pa10_arm(pin.SE3.Identity())],
        contacts=[ContactSpec(0, (-0.025, 0.0, 0.0), "point", surface="obstacle0")],
        obstacles=[wall],
    )


def test_wall_contact_gets_its_normal_force_only():
    system = wall_contact_system()
    configuration = system.configuration(system.q_reference)
    lam = coop.internal_contact_forces(system, configuration, 20.0)
    np.testing.assert_allclose(lam, [-20.0, 0.0, 0.0], atol=1e-12)  # outward normal is -x
    with pytest.raises(coop.SystemDefinitionError, match="no object"):
        coop.load_contact_forces(system, configuration)


@pytest.mark.parametrize("magnitude", [0.0, -5.0, [10.0, 10.0], np.nan])
def test_bad_magnitudes(system, configuration, magnitude):
    with pytest.raises(coop.ContactForceError, match="magnitude"):
        coop.internal_contact_forces(system, configuration, magnitude)


# SqueezeAndLoad and its kernel: the functions' numbers, bit for bit.


def frictionless_box_system() -> coop.CooperativeSystem:
    """three_pa10's box held by three frictionless point contacts at its face centres."""
    box = ObjectSpec("box", (0.35, 0.40, 0.30), MASS, pin.SE3(np.eye(3), np.array([0, 0, 0.5])))
    arms = [
        pa10_arm(yaw(np.pi, 1.175, 0.0)),
        pa10_arm(yaw(np.pi / 2, 0.0, -1.0)),
        pa10_arm(yaw(-np.pi / 2, 0.0, 1.0)),
    ]
    contacts = [
        ContactSpec(0, (0.175, 0, 0), "frictionless"),
        ContactSpec(1, (0, -0.2, 0), "frictionless"),
        ContactSpec(2, (0, 0.2, 0), "frictionless"),
    ]
    return build_system(arms, box, contacts)


def rigid_pair_system() -> coop.CooperativeSystem:
    box = ObjectSpec("box", (0.3, 0.3, 0.3), 2.0, pin.SE3(np.eye(3), np.array([0, 0, 0.5])))
    arms = [pa10_arm(yaw(np.pi / 2, 0.0, -0.9)), pa10_arm(yaw(-np.pi / 2, 0.0, 0.9))]
    contacts = [ContactSpec(0, (0, -0.15, 0), "rigid"), ContactSpec(1, (0, 0.15, 0), "rigid")]
    return build_system(arms, box, contacts)


def random_configurations(system, count, seed):
    """The closed grasp, and configurations moved off it (the contacts then open)."""
    rng = np.random.default_rng(seed)
    start = coop.solve_initial_configuration(system)
    yield system.configuration(start)
    for _ in range(count):
        step = rng.normal(scale=0.05, size=system.nv)
        yield system.configuration(pin.integrate(system.model, start, step))


@pytest.mark.parametrize("shape", [(9, 9), (6, 9), (8, 12), (6, 12), (2, 2), (7, 3)])
def test_the_kernels_least_squares_is_numpys_bit_for_bit(shape):
    from coop.model._contact_kernel import min_norm_solution

    rng = np.random.default_rng(sum(shape))
    for trial in range(200):
        matrix = rng.standard_normal(shape)
        if trial % 3 == 0 and shape[0] > 2:  # dependent rows, as two facing grasps give
            matrix[-1] = matrix[0] - 2.0 * matrix[1]
        rhs = rng.standard_normal(shape[0])
        np.testing.assert_array_equal(
            min_norm_solution(matrix, rhs), np.linalg.lstsq(matrix, rhs, rcond=None)[0]
        )


# SqueezeAndLoad solves by dgelsy, the functions by np.linalg.lstsq (dgelsd): the same
# minimum-norm solutions up to round-off, bounded here relative to the solution's size.
ROUND_OFF = 1e-10


def assert_round_off(actual, expected, bound=ROUND_OFF):
    scale = 1.0 + float(np.max(np.abs(expected), initial=0.0))
    assert float(np.max(np.abs(actual - expected), initial=0.0)) <= bound * scale


@pytest.mark.parametrize("shape", [(9, 9), (6, 9), (8, 12), (6, 12), (2, 2), (7, 3), (0, 4)])
def test_the_kernels_orthogonal_least_squares_is_numpys_up_to_round_off(shape):
    """dgelsy against np.linalg.lstsq (SVD): the minimum-norm least-squares solution and the
    rank, also with dependent rows (inconsistent right-hand sides) or columns."""
    from coop.model._contact_kernel import orthogonal_least_squares

    rng = np.random.default_rng(sum(shape) + 1)
    worst = 0.0
    for trial in range(300):
        matrix = rng.standard_normal(shape) * rng.choice([1e-3, 1.0, 1e3])
        if trial % 3 == 0 and shape[0] > 2:  # dependent rows, as two facing grasps give
            matrix[-1] = matrix[0] - 2.0 * matrix[1]
        if trial % 5 == 1 and shape[1] > 2:  # dependent columns
            matrix[:, -1] = 0.5 * matrix[:, 0] + matrix[:, 1]
        rhs = rng.standard_normal(shape[0])
        solution, rank = orthogonal_least_squares(matrix, rhs)
        expected, _, expected_rank, _ = np.linalg.lstsq(matrix, rhs, rcond=None)
        assert rank == expected_rank
        assert_round_off(solution, expected)
        scale = 1.0 + np.abs(expected).max(initial=0.0)
        worst = max(worst, np.abs(solution - expected).max(initial=0.0) / scale)
    assert shape[0] == 0 or worst > 0.0  # a different factorisation: not numpy's bits


@pytest.mark.parametrize("make", [three_point_system, rigid_pair_system])
def test_squeeze_and_load_is_the_functions_sum_up_to_round_off(make):
    system = make()
    # two facing grasps squeeze each other: only equal normal forces balance
    squeeze = np.array([8.0, 12.0, 10.0]) if len(system.contacts) == 3 else np.array([15.0, 15.0])
    forces = coop.SqueezeAndLoad(system, squeeze)
    offset = np.array([0.3, -0.2, 1.0, 0.01, 0.02, -0.03])
    for configuration in random_configurations(system, 5, seed=len(system.contacts)):
        jacobian = system.contact_jacobian(configuration)
        expected = coop.internal_contact_forces(
            system, configuration, squeeze, jacobian
        ) + coop.load_contact_forces(system, configuration, jacobian)
        result = forces(configuration, jacobian)
        assert_round_off(result.lam, expected)
        np.testing.assert_array_equal(
            result.normal_matrix, coop.normal_force_matrix(system, configuration)
        )
        np.testing.assert_array_equal(
            result.wrench, coop.object_gravity_wrench(system, configuration)
        )
        share = np.linalg.lstsq(jacobian[:, system.object_v].T, offset, rcond=None)[0]
        assert_round_off(forces(configuration, offset=offset).lam, expected + share)
    # and the closed forms: no net wrench from the squeeze, the object held
    grasp = coop.grasp_matrix(system, configuration)
    np.testing.assert_allclose(
        grasp @ result.lam, coop.object_gravity_wrench(system, configuration), atol=1e-10
    )


@pytest.mark.parametrize("make", [three_point_system, rigid_pair_system, frictionless_box_system])
def test_normal_force_matrix_is_the_tasks_rows_bit_for_bit(make):
    system = make()
    for configuration in random_configurations(system, 3, seed=7):
        normal = coop.normal_force_matrix(system, configuration)
        for i, contact in enumerate(system.contacts):
            np.testing.assert_array_equal(
                normal[i, contact.rows], contact.task.compute_normal_force_row(configuration)
            )
            assert not normal[i, : contact.rows.start].any()
            assert not normal[i, contact.rows.stop :].any()


def test_squeeze_and_load_without_an_object():
    system = wall_contact_system()
    configuration = system.configuration(system.q_reference)
    result = coop.SqueezeAndLoad(system, 20.0)(configuration)
    assert_round_off(result.lam, coop.internal_contact_forces(system, configuration, 20.0))
    assert result.wrench.shape == (0,)


def test_squeeze_and_load_raises_the_functions_errors():
    system = frictionless_box_system()
    configuration = system.configuration(system.q_reference)
    with pytest.raises(coop.ContactForceError, match="cannot balance"):
        coop.SqueezeAndLoad(system)(configuration)


@pytest.mark.parametrize("magnitude", [0.0, -5.0, [10.0, 10.0], np.nan])
def test_squeeze_and_load_checks_its_magnitudes_once(system, magnitude):
    with pytest.raises(coop.ContactForceError, match="magnitude"):
        coop.SqueezeAndLoad(system, magnitude)


def test_normal_force_matrix_of_another_models_configuration_goes_through_the_tasks(system):
    """A copy of the model: the tasks accept it (their check), the rows are the same."""
    import hqp

    q = coop.solve_initial_configuration(system)
    copied = hqp.Configuration(pin.Model(system.model), q)
    np.testing.assert_array_equal(
        coop.normal_force_matrix(system, copied),
        coop.normal_force_matrix(system, system.configuration(q)),
    )
    other = build_system([pa10_arm(pin.SE3.Identity())])
    with pytest.raises(hqp.ConfigurationError, match="model"):
        coop.normal_force_matrix(system, other.configuration(other.q_reference))


def test_the_kernels_rotation_is_numpys_product_bit_for_bit():
    """rotate: numpy's ``R @ v`` of pinocchio's (Fortran-ordered) rotations, not merely close."""
    from coop.model._contact_kernel import rotate

    rng = np.random.default_rng(5)
    count = 2000
    rotations = np.empty((count, 3, 3))
    vectors = rng.normal(size=(count, 3)) * rng.choice([1e-3, 1.0, 1e3], size=(count, 1))
    expected = np.empty((count, 3))
    for k in range(count):
        rotation = pin.SE3(pin.exp3(rng.normal(scale=2.0, size=3)), np.zeros(3)).rotation
        assert rotation.flags.f_contiguous  # what pinocchio gives, and the reference multiplies
        rotations[k] = rotation
        expected[k] = rotation @ vectors[k]
    out = np.empty((count, 3))
    for k in range(count):
        rotate(rotations, vectors, k, out)
    np.testing.assert_array_equal(out, expected)


def mixed_kinds_system() -> coop.CooperativeSystem:
    """The tilted box of three_point_system with a point, a rigid and a frictionless contact."""
    placement = pin.SE3(pin.rpy.rpyToMatrix(0.2, -0.1, 0.4), np.array([0.0, 0.0, 0.55]))
    box = ObjectSpec("box", (0.35, 0.40, 0.30), MASS, placement)
    arms = [
        pa10_arm(yaw(np.pi, 1.1, 0.0)),
        pa10_arm(yaw(np.pi / 2, 0.0, -1.0)),
        pa10_arm(yaw(-np.pi / 2, 0.0, 1.0)),
    ]
    contacts = [
        ContactSpec(0, (0.175, 0.05, 0.02), "point"),
        ContactSpec(1, (-0.03, -0.2, 0.0), "rigid"),
        ContactSpec(2, (0.04, 0.2, -0.05), "frictionless"),
    ]
    return build_system(arms, box, contacts)


def test_squeeze_and_load_of_mixed_kinds_is_the_functions_sum():
    """Each kind's rows of N (point: compiled, rigid: Python, frictionless: constant), bit
    for bit; the forces up to round-off."""
    system = mixed_kinds_system()
    assert [c.kind for c in system.contacts] == ["point", "rigid", "frictionless"]
    squeeze = np.array([8.0, 12.0, 10.0])
    forces = coop.SqueezeAndLoad(system, squeeze)
    for configuration in random_configurations(system, 4, seed=3):
        jacobian = system.contact_jacobian(configuration)
        result = forces(configuration, jacobian)
        normal = coop.normal_force_matrix(system, configuration)
        np.testing.assert_array_equal(result.normal_matrix, normal)
        for i, contact in enumerate(system.contacts):
            np.testing.assert_array_equal(
                normal[i, contact.rows], contact.task.compute_normal_force_row(configuration)
            )
        expected = coop.internal_contact_forces(
            system, configuration, squeeze, jacobian
        ) + coop.load_contact_forces(system, configuration, jacobian)
        assert_round_off(result.lam, expected)
        # a copy of the model goes through the tasks' rows: the same numbers
        copied = hqp.Configuration(pin.Model(system.model), configuration.q)
        again = forces(copied, jacobian)
        np.testing.assert_array_equal(again.normal_matrix, normal)
        np.testing.assert_array_equal(again.lam, result.lam)
