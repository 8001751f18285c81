"""The KKT solve of Eq. 12 against pinocchio, finite differences and an independent solve."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
import robot_models as rm
import scipy.linalg

import coop
import hqp
from coop import (
    BaumgarteGains,
    DynamicsError,
    ProximalSettings,
    compute_constrained_dynamics,
    solve_kkt,
)

LOCAL, LWA = pin.ReferenceFrame.LOCAL, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
KINDS = ["frictionless", "point", "rigid"]




@pytest.fixture(scope="module")
def box_system() -> rm.RobotSystem:
    return rm.arms_and_box(2)


def random_torque(system: coop.CooperativeSystem, rng: np.random.Generator) -> np.ndarray:
    tau = np.zeros(system.nv)
    tau[system.actuated_v] = rng.normal(scale=10.0, size=system.actuated_v.size)
    return tau


def pinocchio_constraints(system, contact_type, reference_frame, gains):
    """pinocchio's RigidConstraintModel for each contact: joint a = the tip side."""
    model = system.model
    models = []
    for contact in system.contacts:
        frame_a = model.frames[contact.task.frame_a_id]
        frame_b = model.frames[contact.task.frame_b_id]
        constraint = pin.RigidConstraintModel(
            contact_type, model, frame_a.parentJoint, frame_a.placement,
            frame_b.parentJoint, frame_b.placement, reference_frame,
        )
        constraint.setBaumgarteCorrectorParameters(
            pin.BaumgarteCorrectorParameters(gains.kp, gains.kd)
        )
        models.append(constraint)
    return models


def pinocchio_dynamics(system, constraints, q, v, tau, proximal=None):
    model = system.model
    data = model.createData()
    datas = [c.createData() for c in constraints]
    pin.initConstraintDynamics(model, data, constraints, datas)
    if proximal is None:
        qddot = pin.constraintDynamics(model, data, q, v, tau, constraints, datas)
    else:
        qddot = pin.constraintDynamics(model, data, q, v, tau, constraints, datas, proximal)
    return qddot.copy(), data.lambda_c.copy()


def test_minverse_is_the_inverse_of_crba_and_symmetric(three_pa10):
    """The solve uses pinocchio's computeMinverse as M^-1 (armature included, full matrix)."""
    model = three_pa10.system.model
    data = model.createData()
    q = pin.integrate(model, three_pa10.q0, np.random.default_rng(0).normal(0, 0.3, model.nv))
    mass = pin.crba(model, data, q).copy()
    inverse = pin.computeMinverse(model, data, q).copy()
    assert np.abs(inverse - inverse.T).max() == 0.0
    assert np.abs(inverse @ mass - np.eye(model.nv)).max() < 1e-10
    assert np.all(np.diag(mass)[three_pa10.system.actuated_v] > model.armature[:21])


@pytest.mark.parametrize("gains", [BaumgarteGains(), BaumgarteGains(50.0, 10.0)])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_point_contacts_match_pinocchio_off_the_manifold(three_pa10, gains, seed):
    """Point contact == CONTACT_3D with LOCAL_WORLD_ALIGNED (pinocchio-api.md section 2)."""
    system = three_pa10.system
    rng = np.random.default_rng(seed)
    q = pin.integrate(system.model, three_pa10.q0, rng.normal(0, 0.02, system.nv))
    v = rng.normal(0, 0.3, system.nv)
    tau = random_torque(system, rng)
    configuration = system.configuration(q, v, geometry=False)
    result = compute_constrained_dynamics(configuration, system.contact_tasks, tau, baumgarte=gains)
    assert np.abs(result.phi).max() > 1e-4  # really off the manifold
    constraints = pinocchio_constraints(system, pin.ContactType.CONTACT_3D, LWA, gains)
    qddot, lam = pinocchio_dynamics(system, constraints, q, v, tau)
    assert np.abs(result.qddot - qddot).max() < 1e-8
    assert np.abs(result.lam - lam).max() < 1e-8
    assert (result.rank, result.proximal) == (9, False)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_rigid_contacts_match_pinocchio_on_the_manifold(two_panda, seed):
    """Rigid contact vs CONTACT_6D LOCAL, with any velocity.

    The two agree where Phi = 0: there J_log6 = I and d/dt J_log6 along the relative twist
    vanishes (ad(xi) xi = 0), so both the Jacobians and the drifts coincide. Off the manifold
    they are different (equally valid) constraint parametrisations, J_ours = J_log6 J_pin,
    so their Baumgarte terms differ; the finite-difference test below covers that case.
    """
    system = two_panda.system
    rng = np.random.default_rng(seed)
    v = rng.normal(0, 0.3, system.nv)  # J v != 0: the contacts are being violated
    tau = random_torque(system, rng)
    gains = BaumgarteGains(50.0, 10.0)
    configuration = system.configuration(two_panda.q0, v, geometry=False)
    result = compute_constrained_dynamics(configuration, system.contact_tasks, tau, baumgarte=gains)
    assert np.abs(result.phi_dot).max() > 1e-2
    constraints = pinocchio_constraints(system, pin.ContactType.CONTACT_6D, LOCAL, gains)
    qddot, lam = pinocchio_dynamics(system, constraints, two_panda.q0, v, tau)
    assert np.abs(result.qddot - qddot).max() < 1e-8
    assert np.abs(result.lam - lam).max() < 1e-8


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("seed", [0, 1])
def test_constraint_acceleration_equals_baumgarte_target_by_finite_differences(
    box_system, kind, seed
):
    """d^2/dt^2 Phi(q(t)) with q(t) = q (+) (t v + t^2/2 qddot) equals u = -kp Phi - kd J v.

    Independent of pinocchio's constraint models: the contact functions of hqp and central
    differences on the manifold, at a random state off the manifold, every kind.
    """
    model = box_system.model
    rng = np.random.default_rng(seed)
    q = rm.random_configuration(model, rng)
    v = rm.random_velocity(model, rng)
    contacts = [
        hqp.ContactTask(model, tip, frame, kind=kind, normal=normal)
        for tip, frame, normal in zip(
            box_system.tips, box_system.contacts, box_system.normals, strict=True
        )
    ]
    tau = rng.normal(0, 5.0, model.nv)
    gains = BaumgarteGains(30.0, 7.0)
    result = compute_constrained_dynamics(
        hqp.Configuration(model, q, v), contacts, tau, baumgarte=gains
    )

    def phi(t: float) -> np.ndarray:
        configuration = hqp.Configuration(
            model, pin.integrate(model, q, t * v + 0.5 * t * t * result.qddot)
        )
        return np.concatenate([c.compute_error(configuration) for c in contacts])

    h = 1e-4
    second = (phi(h) - 2 * phi(0.0) + phi(-h)) / h**2
    first = (phi(h) - phi(-h)) / (2 * h)
    target = -gains.kp * result.phi - gains.kd * result.phi_dot
    assert np.abs(first - result.phi_dot).max() < 1e-6
    assert np.abs(second - target).max() < 1e-4 * (1 + np.abs(target).max())
    assert np.abs(result.baumgarte - target).max() < 1e-12


def test_frictionless_solve_is_gauss_least_constraint(box_system):
    """Frictionless (no pinocchio counterpart) against an independent null-space solve.

    Gauss: qddot minimises (qddot - a_free)^T M (qddot - a_free) subject to
    J qddot = u - drift; solved here with scipy's null space of J and crba's M, then
    lambda from the first block row, J^T lambda = M qddot + h - tau.
    """
    model = box_system.model
    rng = np.random.default_rng(4)
    q, v = rm.random_configuration(model, rng), rm.random_velocity(model, rng)
    contacts = [
        hqp.ContactTask(model, tip, frame, kind="frictionless", normal=normal)
        for tip, frame, normal in zip(
            box_system.tips, box_system.contacts, box_system.normals, strict=True
        )
    ]
    tau = rng.normal(0, 5.0, model.nv)
    configuration = hqp.Configuration(model, q, v)
    result = compute_constrained_dynamics(configuration, contacts, tau)

    data = model.createData()
    mass = pin.crba(model, data, q).copy()
    bias = pin.rnea(model, data, q, v, np.zeros(model.nv)).copy()
    J = np.vstack([c.compute_jacobian(configuration) for c in contacts])
    drift = np.concatenate([c.compute_drift(configuration) for c in contacts])
    phi = np.concatenate([c.compute_error(configuration) for c in contacts])
    gains = BaumgarteGains()
    target = -gains.kp * phi - gains.kd * J @ v - drift
    particular = np.linalg.lstsq(J, target, rcond=None)[0]
    basis = scipy.linalg.null_space(J)
    free = np.linalg.solve(mass, tau - bias)
    coefficients = np.linalg.solve(
        basis.T @ mass @ basis, basis.T @ mass @ (free - particular)
    )
    qddot = particular + basis @ coefficients
    lam = np.linalg.lstsq(J.T, mass @ qddot + bias - tau, rcond=None)[0]
    assert np.abs(result.qddot - qddot).max() < 1e-8 * (1 + np.abs(qddot).max())
    assert np.abs(result.lam - lam).max() < 1e-8 * (1 + np.abs(lam).max())
    assert result.residual < 1e-9


def test_duplicated_contact_uses_the_proximal_solve_like_pinocchio(three_pa10):
    """A redundant loop (contact 0 twice): no NaN, proximal flagged, minimum-norm split."""
    system = three_pa10.system
    rng = np.random.default_rng(5)
    q = pin.integrate(system.model, three_pa10.q0, rng.normal(0, 0.02, system.nv))
    v = rng.normal(0, 0.3, system.nv)
    tau = random_torque(system, rng)
    contacts = [*system.contact_tasks, system.contact_tasks[0]]
    gains = BaumgarteGains(50.0, 10.0)
    result = compute_constrained_dynamics(
        system.configuration(q, v, geometry=False), contacts, tau, baumgarte=gains
    )
    assert np.isfinite(result.qddot).all() and np.isfinite(result.lam).all()
    assert result.proximal and result.rank == 9
    assert result.residual < 1e-9
    assert np.abs(result.lam[0:3] - result.lam[9:12]).max() < 1e-9  # equal halves

    constraints = pinocchio_constraints(system, pin.ContactType.CONTACT_3D, LWA, gains)
    constraints += pinocchio_constraints(system, pin.ContactType.CONTACT_3D, LWA, gains)[:1]
    settings = pin.ProximalSettings(1e-14, 1e-3, 1000)
    qddot, lam = pinocchio_dynamics(system, constraints, q, v, tau, settings)
    assert np.abs(result.qddot - qddot).max() < 1e-8
    # pinocchio's own iteration stops at its relative residual (about 3e-12 here)
    assert np.abs(result.lam - lam).max() < 1e-7


def test_plain_kkt_solve_would_fail_on_the_redundant_loop(three_pa10):
    """Why the proximal path exists: the direct KKT matrix is singular there."""
    system = three_pa10.system
    configuration = system.configuration(three_pa10.q0, np.zeros(system.nv), geometry=False)
    J = system.contact_jacobian(configuration)
    J = np.vstack([J, J[:3]])
    mass = pin.crba(system.model, system.model.createData(), three_pa10.q0)
    kkt = np.block([[mass, J.T], [J, np.zeros((12, 12))]])
    assert np.linalg.matrix_rank(kkt) < kkt.shape[0]


def test_inconsistent_redundant_rows_stay_finite_and_report_the_residual():
    """Two copies of a row asking for different accelerations: least squares, no blow-up."""
    mass = np.diag([2.0, 1.0, 3.0])
    J = np.array([[1.0, 1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    c = np.array([1.0, 3.0, -1.0])
    solution = solve_kkt(mass, np.array([0.5, 0.0, 0.0]), J, c)
    assert solution.proximal and solution.rank == 2
    assert np.isfinite(solution.qddot).all() and np.isfinite(solution.lam).all()
    assert abs(solution.lam[0] - solution.lam[1]) < 1e-12  # nothing along ker J^T
    achieved = J @ solution.qddot
    assert abs(achieved[0] - 2.0) < 1e-9 and abs(achieved[2] + 1.0) < 1e-9  # mean, exact
    assert abs(solution.residual - 1.0) < 1e-9


def test_zero_jacobian_rows_carry_no_force():
    solution = solve_kkt(np.eye(2), np.array([1.0, 2.0]), np.zeros((1, 2)), np.array([0.0]))
    assert solution.proximal and solution.rank == 0
    assert np.allclose(solution.qddot, [1.0, 2.0]) and np.allclose(solution.lam, 0.0)


def test_without_contacts_it_is_the_forward_dynamics(three_pa10):
    system = three_pa10.system
    rng = np.random.default_rng(6)
    v = rng.normal(0, 0.5, system.nv)
    tau = random_torque(system, rng)
    result = compute_constrained_dynamics(
        system.configuration(three_pa10.q0, v, geometry=False), (), tau
    )
    expected = pin.aba(system.model, system.model.createData(), three_pa10.q0, v, tau)
    assert np.abs(result.qddot - expected).max() < 1e-9
    assert result.lam.shape == (0,) and result.rank == 0 and not result.proximal


def test_bad_input_raises_clear_errors(three_pa10):
    system = three_pa10.system
    configuration = system.configuration(three_pa10.q0, np.zeros(system.nv), geometry=False)
    with pytest.raises(DynamicsError, match=r"tau must have shape \(27,\), got \(21,\)"):
        compute_constrained_dynamics(configuration, system.contact_tasks, np.zeros(21))
    tau = np.zeros(system.nv)
    tau[3] = np.nan
    with pytest.raises(DynamicsError, match="tau contains NaN"):
        compute_constrained_dynamics(configuration, system.contact_tasks, tau)
    without_velocity = system.configuration(three_pa10.q0, geometry=False)
    with pytest.raises(DynamicsError, match="compute_constrained_dynamics.*no velocity"):
        compute_constrained_dynamics(without_velocity, system.contact_tasks, np.zeros(system.nv))
    with pytest.raises(DynamicsError, match="kp must be finite and >= 0"):
        BaumgarteGains(kp=-1.0)
    with pytest.raises(DynamicsError, match="rcond must be finite"):
        ProximalSettings(rcond=0.0)
    with pytest.raises(DynamicsError, match=r"jacobian \(r, nv\).*\(3, 3\), \(3,\), \(2, 4\)"):
        solve_kkt(np.eye(3), np.zeros(3), np.zeros((2, 4)), np.zeros(2))
    with pytest.raises(DynamicsError, match="mass_matrix of shape"):
        solve_kkt(np.full((2, 2), np.inf), np.zeros(2), np.zeros((1, 2)), np.zeros(1))


@pytest.mark.parametrize("kind", KINDS)
def test_one_pass_error_and_jacobian_equal_the_separate_ones(box_system, kind):
    """ContactTask.compute_error_and_jacobian is compute_error and compute_jacobian at once."""
    model = box_system.model
    rng = np.random.default_rng(7)
    configuration = hqp.Configuration(model, rm.random_configuration(model, rng))
    for tip, frame, normal in zip(
        box_system.tips, box_system.contacts, box_system.normals, strict=True
    ):
        contact = hqp.ContactTask(model, tip, frame, kind=kind, normal=normal)
        phi, jacobian = contact.compute_error_and_jacobian(configuration)
        assert phi.shape == (contact.dim,) and jacobian.shape == (contact.dim, model.nv)
        assert np.abs(phi - contact.compute_error(configuration)).max() <= 1e-12
        assert np.abs(jacobian - contact.compute_jacobian(configuration)).max() <= 1e-12


@pytest.mark.parametrize("kind", KINDS)
def test_contact_terms_from_a_given_jacobian_are_the_computed_ones(box_system, kind):
    """A caller's exact J_Phi gives the same terms and the same dynamics, bit for bit."""
    model = box_system.model
    rng = np.random.default_rng(8)
    q, v = rm.random_configuration(model, rng), rm.random_velocity(model, rng)
    contacts = [
        hqp.ContactTask(model, tip, frame, kind=kind, normal=normal)
        for tip, frame, normal in zip(
            box_system.tips, box_system.contacts, box_system.normals, strict=True
        )
    ]
    configuration = hqp.Configuration(model, q, v)
    computed = coop.compute_contact_terms(configuration, contacts)
    separate = np.vstack([c.compute_jacobian(configuration) for c in contacts])
    assert np.array_equal(computed.jacobian, separate)
    given = coop.compute_contact_terms(configuration, contacts, contact_jacobian=separate)
    assert all(np.array_equal(a, b) for a, b in zip(computed, given, strict=True))
    assert given.jacobian is not separate  # a copy: the caller may reuse its buffer
    tau = rng.normal(0, 5.0, model.nv)
    plain = compute_constrained_dynamics(configuration, contacts, tau)
    reused = compute_constrained_dynamics(configuration, contacts, tau, contact_jacobian=separate)
    assert np.array_equal(plain.qddot, reused.qddot) and np.array_equal(plain.lam, reused.lam)


def test_a_bad_given_jacobian_raises(three_pa10):
    system = three_pa10.system
    configuration = system.configuration(three_pa10.q0, np.zeros(system.nv), geometry=False)
    contacts = system.contact_tasks
    with pytest.raises(DynamicsError, match=r"contact_jacobian must be finite of shape \(9, 27\)"):
        coop.compute_contact_terms(configuration, contacts, contact_jacobian=np.zeros((9, 26)))
    bad = system.contact_jacobian(configuration)
    bad[4, 10] = np.inf
    with pytest.raises(DynamicsError, match="contact_jacobian must be finite"):
        compute_constrained_dynamics(
            configuration, contacts, np.zeros(system.nv), contact_jacobian=bad
        )


def test_rank_deficient_solve_is_the_minimum_norm_one_even_near_the_threshold():
    """A redundant pair plus a row weakly independent of it (singular value 3e-5)."""
    J = np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 3e-5, 0.0]])
    c = np.array([1.0, 1.0, 1.0 + 3e-5])  # consistent: qddot = (1, 1, 0)
    result = solve_kkt(np.eye(3), np.zeros(3), J, c)
    assert result.proximal and result.rank == 2
    # qddot_1 is set through the 3e-5 direction only: round-off grows by 1/3e-5 there.
    np.testing.assert_allclose(result.qddot, [1.0, 1.0, 0.0], atol=1e-6)
    assert result.residual < 1e-9



@pytest.mark.parametrize("name", ["three_pa10", "two_panda"])
def test_the_compiled_solve_is_the_reference_bit_for_bit(name, request, monkeypatch):
    """constrained_dynamics with its compiled dense solve against the numpy reference
    (compiled_solve refused: the reference path) at random states and torques off the
    manifold: every field equal, bit for bit; and the compiled path does run."""
    import coop.dynamics._kernel as kernel

    scenario = request.getfixturevalue(name)
    system = scenario.system
    rng = np.random.default_rng(len(name))
    simulator = coop.Simulator.for_system(system)
    compiled = kernel.compiled_solve
    solved = []

    def counted(*args):
        result = compiled(*args)
        solved.append(result[0])
        return result

    for _ in range(40):
        q = pin.integrate(system.model, scenario.q0, 0.05 * rng.normal(size=system.nv))
        v = rng.normal(size=system.nv)
        tau = random_torque(system, rng)
        monkeypatch.setattr(kernel, "compiled_solve", counted)
        fast = simulator.dynamics(q, v, tau)
        monkeypatch.setattr(kernel, "compiled_solve", lambda *args: (False,) + (None,) * 5)
        reference = simulator.dynamics(q, v, tau)
        for field in coop.ConstrainedDynamics._fields:
            assert np.array_equal(getattr(fast, field), getattr(reference, field)), field
    assert len(solved) == 40 and all(solved)


def test_the_compiled_solve_leaves_a_singular_delassus_matrix_to_the_reference(three_pa10):
    """A duplicated contact (rank-deficient J_Phi): the compiled fast path refuses it and the
    proximal reference answers, as before."""
    import coop.dynamics._kernel as kernel

    system = three_pa10.system
    contacts = system.contact_tasks + system.contact_tasks[:1]
    configuration = system.configuration(three_pa10.q0, np.zeros(system.nv), geometry=False)
    J = np.concatenate([c.compute_jacobian(configuration) for c in contacts])
    phi = np.concatenate([c.compute_error(configuration) for c in contacts])
    drift = np.concatenate([c.compute_drift(configuration) for c in contacts])
    model, data = system.model, configuration.data
    tau = random_torque(system, np.random.default_rng(0))
    solved, *_ = kernel.compiled_solve(
        pin.computeMinverse(model, data, configuration.q),
        pin.nonLinearEffects(model, data, configuration.q, configuration.v), tau, J,
        configuration.v, phi, drift, 100.0, 20.0, ProximalSettings().rcond,
        kernel.RESIDUAL_TOLERANCE,
    )
    assert not solved
    result = compute_constrained_dynamics(configuration, contacts, tau)
    assert result.proximal and result.rank == 9
