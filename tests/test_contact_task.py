import numpy as np
import pinocchio as pin
import pytest
import robot_models as rm

import hqp

KINDS = ["frictionless", "point", "rigid"]
LOCAL, LWA = pin.ReferenceFrame.LOCAL, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


@pytest.fixture(scope="module")
def box_system() -> rm.RobotSystem:
    return rm.arms_and_box(2)


def _contact(system, kind, **kwargs):
    kwargs.setdefault("normal", (0.3, -0.2, -1.0))
    return hqp.ContactTask(system.model, system.tips[0], system.contacts[0], kind=kind, **kwargs)


def _random_state(system, seed):
    rng = np.random.default_rng(seed)
    return rm.random_configuration(system.model, rng), rm.random_velocity(system.model, rng)


@pytest.mark.parametrize("kind", KINDS)
def test_rows_per_kind(box_system, kind):
    task = _contact(box_system, kind)
    configuration = hqp.Configuration(box_system.model, box_system.q0)
    assert task.dim == {"frictionless": 1, "point": 3, "rigid": 6}[kind]
    assert task.compute_rows(configuration).A.shape == (task.dim, box_system.model.nv)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_drift_is_the_rate_of_jacobian_times_velocity(box_system, kind, seed):
    """drift = d/dt (J(q(t)) v) along q(t) = integrate(q, t v), i.e. at qddot = 0."""
    model = box_system.model
    q, v = _random_state(box_system, seed)
    task = _contact(box_system, kind)
    configuration = hqp.Configuration(model, q, v)
    drift = task.compute_drift(configuration)
    h = 1e-5  # [s]
    configuration.update(pin.integrate(model, q, h * v))
    plus = task.compute_jacobian(configuration) @ v
    configuration.update(pin.integrate(model, q, -h * v))
    minus = task.compute_jacobian(configuration) @ v
    expected = (plus - minus) / (2 * h)
    assert drift.shape == (task.dim,)
    assert np.abs(expected).max() > 1e-2  # a state where the drift matters
    assert np.allclose(drift, expected, atol=1e-7, rtol=1e-6), np.abs(drift - expected).max()


@pytest.mark.parametrize("kind", KINDS)
def test_second_derivative_of_phi(box_system, kind):
    """Phi(q(t)) = Phi + t J v + t^2/2 drift + O(t^3) along the constant-velocity curve."""
    model = box_system.model
    q, v = _random_state(box_system, 7)
    task = _contact(box_system, kind)
    configuration = hqp.Configuration(model, q, v)
    phi, drift = task.compute_error(configuration), task.compute_drift(configuration)
    h = 1e-3  # [s]
    configuration.update(pin.integrate(model, q, h * v))
    plus = task.compute_error(configuration)
    configuration.update(pin.integrate(model, q, -h * v))
    minus = task.compute_error(configuration)
    assert np.allclose((plus - 2 * phi + minus) / h**2, drift, atol=1e-4, rtol=1e-4)


def test_drift_needs_velocity(box_system):
    configuration = hqp.Configuration(box_system.model, box_system.q0)
    with pytest.raises(hqp.ConfigurationError, match="needs the velocity"):
        _contact(box_system, "point").compute_drift(configuration)


def _rigid_constraint(system, kind, reference_frame):
    model = system.model
    frame_a = model.frames[model.getFrameId(system.tips[0])]
    frame_b = model.frames[model.getFrameId(system.contacts[0])]
    contact_type = pin.ContactType.CONTACT_6D if kind == "rigid" else pin.ContactType.CONTACT_3D
    constraint = pin.RigidConstraintModel(contact_type, model, frame_a.parentJoint,
                                          frame_a.placement, frame_b.parentJoint,
                                          frame_b.placement, reference_frame)
    return constraint, constraint.createData()


def test_rigid_matches_pinocchio_constraint(box_system):
    """Phi = pinocchio's 6D residual -log6(c1Mc2) and J_Phi = Jlog6(bMa) J_pinocchio."""
    model = box_system.model
    q, _ = _random_state(box_system, 4)
    configuration = hqp.Configuration(model, q)
    task = _contact(box_system, "rigid")
    constraint, constraint_data = _rigid_constraint(box_system, "rigid", LOCAL)
    data = model.createData()
    pin.computeJointJacobians(model, data, q)
    constraint.calc(model, data, constraint_data)
    jacobian_pinocchio = pin.getConstraintJacobian(model, data, constraint, constraint_data)
    phi = task.compute_error(configuration)
    assert np.linalg.norm(phi) > 0.1
    assert np.allclose(phi, -pin.log6(constraint_data.c1Mc2).vector, atol=1e-12)
    b_M_a = configuration.data.oMf[task.frame_b_id].actInv(configuration.data.oMf[task.frame_a_id])
    assert np.allclose(task.compute_jacobian(configuration),
                       pin.Jlog6(b_M_a) @ jacobian_pinocchio, atol=1e-12)


def test_point_matches_pinocchio_constraint(box_system):
    """Phi = R1 e_pinocchio (pinocchio's 3D residual is in frame c1) and J = J_3D,LWA."""
    model = box_system.model
    q, _ = _random_state(box_system, 5)
    configuration = hqp.Configuration(model, q)
    task = _contact(box_system, "point")
    constraint, constraint_data = _rigid_constraint(box_system, "point", LWA)
    data = model.createData()
    pin.computeJointJacobians(model, data, q)
    constraint.calc(model, data, constraint_data)
    jacobian_pinocchio = pin.getConstraintJacobian(model, data, constraint, constraint_data)
    residual_c1 = -constraint_data.c1Mc2.translation
    assert np.allclose(task.compute_error(configuration),
                       constraint_data.oMc1.rotation @ residual_c1, atol=1e-12)
    assert np.allclose(task.compute_jacobian(configuration), jacobian_pinocchio, atol=1e-12)


def test_frictionless_is_height_over_the_surface_plane(box_system):
    """Phi = coordinate of the tip along the normal, in frame b (a closed form)."""
    model = box_system.model
    q, _ = _random_state(box_system, 6)
    configuration = hqp.Configuration(model, q)
    normal = np.array([0.3, -0.2, -1.0])
    task = _contact(box_system, "frictionless", normal=normal)
    data = configuration.data
    tip_in_b = data.oMf[task.frame_b_id].actInv(data.oMf[task.frame_a_id]).translation
    assert np.isclose(task.compute_error(configuration)[0],
                      tip_in_b @ normal / np.linalg.norm(normal), atol=1e-12)


@pytest.mark.parametrize("kind", KINDS)
def test_projector(box_system, kind):
    q, _ = _random_state(box_system, 8)
    configuration = hqp.Configuration(box_system.model, q)
    task = _contact(box_system, kind)
    projector = task.compute_projector(configuration)
    jacobian = task.compute_jacobian(configuration)
    nv = box_system.model.nv
    assert projector.shape == (nv, nv)
    assert np.abs(jacobian @ projector).max() < 1e-12
    assert np.allclose(projector @ projector, projector, atol=1e-12)
    assert np.allclose(projector, projector.T, atol=1e-12)
    assert np.linalg.matrix_rank(projector) == nv - task.dim


@pytest.mark.parametrize("kind", KINDS)
def test_normal_force_is_the_tip_force_along_the_normal(box_system, kind):
    """Recover the tip's wrench from J_Phi^T lam on the arm's joints (least squares)."""
    model = box_system.model
    q, _ = _random_state(box_system, 9)
    configuration = hqp.Configuration(model, q)
    task = _contact(box_system, kind)
    lam = np.random.default_rng(10).normal(size=task.dim)
    generalized = task.compute_jacobian(configuration).T @ lam
    arm = slice(0, 7)  # arm0 carries frame a; the object's columns are not on its chain
    jacobian_tip = pin.getFrameJacobian(model, configuration.data, task.frame_a_id, LWA)[:, arm]
    wrench = np.linalg.lstsq(jacobian_tip.T, generalized[arm], rcond=None)[0]  # world-aligned
    assert np.allclose(jacobian_tip.T @ wrench, generalized[arm], atol=1e-10)
    normal_world = task.compute_normal_in_world(configuration)
    if kind == "frictionless":  # a pure force along n: 6 equations, rank 6, exact
        assert np.allclose(wrench[:3], lam[0] * normal_world, atol=1e-9)
    assert np.isclose(task.compute_normal_force(configuration, lam), normal_world @ wrench[:3],
                      atol=1e-9)


def test_normal_force_sign_is_compression_when_pushing_out(box_system):
    """A lam pushing the tip outwards along n has a positive normal force."""
    configuration = hqp.Configuration(box_system.model, box_system.q0)
    task = _contact(box_system, "point")
    normal_world = task.compute_normal_in_world(configuration)
    assert task.compute_normal_force(configuration, 5.0 * normal_world) == pytest.approx(5.0)
    assert task.compute_normal_force(configuration, -2.0 * normal_world) == pytest.approx(-2.0)


def test_normal_force_bad_lam(box_system):
    configuration = hqp.Configuration(box_system.model, box_system.q0)
    with pytest.raises(hqp.TaskDefinitionError, match=r"shape \(6,\) for a rigid contact"):
        _contact(box_system, "rigid").compute_normal_force(configuration, np.zeros(3))
    with pytest.raises(hqp.TaskDefinitionError, match="lam must be a finite"):
        _contact(box_system, "frictionless").compute_normal_force(configuration, [np.nan])


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"frame_a": "nope"}, "frame_a='nope' is not a frame"),
        ({"frame_b": "nope"}, "frame_b='nope' is not a frame"),
        ({"frame_b": "arm0/panda_hand_tcp"}, "frame_a and frame_b are both"),
        ({"kind": "sticky"}, "kind='sticky' is not one of"),
        ({"normal": (0.0, 0.0)}, "normal must be a finite vector of shape"),
        ({"normal": (0.0, 0.0, 0.0)}, "normal must be non-zero"),
        ({"gain": 0.0}, "gain must be finite and > 0"),
        ({"gain": -1.0}, "gain must be finite and > 0"),
    ],
)
def test_bad_arguments(box_system, kwargs, match):
    arguments = {"frame_a": box_system.tips[0], "frame_b": box_system.contacts[0]} | kwargs
    with pytest.raises(hqp.TaskDefinitionError, match=match):
        hqp.ContactTask(box_system.model, **arguments)


# --- the per-step methods: model check and placements read in place ---------------------


@pytest.mark.parametrize("kind", KINDS)
def test_the_per_step_methods_refuse_another_model_and_accept_a_copy(box_system, kind):
    """The model check inlined in compute_error, compute_error_and_jacobian and compute_drift."""
    model = box_system.model
    task = _contact(box_system, kind)
    q, v = _random_state(box_system, 11)
    methods = ("compute_error", "compute_error_and_jacobian", "compute_drift", "compute_rows")
    renamed = hqp.Configuration(rm.prefixed(model, "other/"), q, v)  # same nq, nv
    other = hqp.Configuration(pin.buildSampleModelManipulator())
    for name in methods:
        for configuration, message in ((renamed, "the frame names differ"),
                                       (other, "the task was built on model")):
            with pytest.raises(hqp.ConfigurationError, match=message):
                getattr(task, name)(configuration)
    copy = hqp.Configuration(pin.Model(model), q, v)
    own = hqp.Configuration(model, q, v)
    for name in methods[:3]:
        got, expected = getattr(task, name)(copy), getattr(task, name)(own)
        if isinstance(expected, tuple):
            assert all(np.array_equal(a, b) for a, b in zip(got, expected, strict=True))
        else:
            assert np.array_equal(got, expected)


@pytest.mark.parametrize("kind", KINDS)
def test_results_do_not_alias_the_configuration(box_system, kind):
    """Phi, J_Phi and the drift keep their values when the configuration moves on."""
    task = _contact(box_system, kind)
    q, v = _random_state(box_system, 12)
    q2, v2 = _random_state(box_system, 13)
    configuration = hqp.Configuration(box_system.model, q, v)
    results = [task.compute_error(configuration), *task.compute_error_and_jacobian(configuration),
               task.compute_drift(configuration)]
    saved = [r.copy() for r in results]
    configuration.update(q2, v2)
    moved = [task.compute_error(configuration), task.compute_drift(configuration)]
    assert not np.allclose(moved[0], saved[0]) and not np.allclose(moved[1], saved[3])
    for result, copy in zip(results, saved, strict=True):
        assert np.array_equal(result, copy)
