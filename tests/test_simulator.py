"""The plant: energy, Lie-group RK4 order, constraint drift, Newton-Euler, saturation."""

from __future__ import annotations

import dataclasses

import numpy as np
import pinocchio as pin
import pytest

import coop
from coop import BaumgarteGains, ConstrainedDynamics, DynamicsError, Simulator, damping_for_sampling
from coop.planning.iterative import IterativePlanner


def without_gravity(system: coop.CooperativeSystem) -> coop.CooperativeSystem:
    model = pin.Model(system.model)
    model.gravity = pin.Motion.Zero()
    return dataclasses.replace(system, model=model)


def kinetic_energy(model: pin.Model, data: pin.Data, q: np.ndarray, v: np.ndarray) -> float:
    return 0.5 * float(v @ pin.crba(model, data, q) @ v)


def constraint_consistent_velocity(system, q, rng, scale):
    configuration = system.configuration(q, geometry=False)
    J = system.contact_jacobian(configuration)
    null = np.eye(system.nv) - np.linalg.pinv(J) @ J
    v = null @ rng.normal(size=system.nv)
    return scale * v / np.abs(v).max()


def test_rk4_conserves_energy_without_gravity_control_or_damping(three_pa10):
    """Closed loops moving freely: |E - E0| / E0 < 1e-6 over 1 s (RK4, dt = 1e-4)."""
    system = without_gravity(three_pa10.system)
    model, data = system.model, system.model.createData()
    simulator = Simulator.for_system(system, integrator="rk4")
    q = three_pa10.q0.copy()
    v = constraint_consistent_velocity(system, q, np.random.default_rng(0), 0.5)
    energy0 = kinetic_energy(model, data, q, v)
    tau = np.zeros(system.nv)
    worst = 0.0
    for k in range(10_000):
        step = simulator.step(q, v, tau, 1e-4)
        q, v = step.q, step.v
        if k % 100 == 99:
            worst = max(worst, abs(kinetic_energy(model, data, q, v) - energy0) / energy0)
    assert energy0 > 0.05  # [J] a real motion
    assert worst < 1e-6
    assert pin.isNormalized(model, q, 1e-12)  # the object's quaternion stayed unit
    assert np.abs(system.contact_error(system.configuration(q, geometry=False))).max() < 1e-9


def free_box() -> pin.Model:
    model = pin.Model()
    joint = model.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), "box")
    model.appendBodyToJoint(joint, pin.Inertia.FromBox(2.0, 0.4, 0.3, 0.1), pin.SE3.Identity())
    model.gravity = pin.Motion.Zero()
    return model


def tumble(integrator: str, dt: float, duration: float = 1.0):
    model = free_box()
    simulator = Simulator(model, (), np.zeros(0, dtype=np.intp), integrator=integrator)
    q = pin.neutral(model)
    v = np.array([0.1, -0.2, 0.3, 0.2, 3.0, 0.4])  # near the unstable intermediate axis
    for _ in range(round(duration / dt)):
        step = simulator.step(q, v, np.zeros(6), dt)
        q, v = step.q, step.v
    return model, q, v


def world_angular_momentum(model: pin.Model, q: np.ndarray, v: np.ndarray) -> np.ndarray:
    rotation = pin.Quaternion(q[6], q[3], q[4], q[5]).toRotationMatrix()
    return rotation @ model.inertias[1].inertia @ v[3:]


@pytest.mark.parametrize(("integrator", "order"), [("rk4", 4), ("semi_implicit_euler", 1)])
def test_convergence_order_on_a_tumbling_rigid_body(integrator, order):
    """Torque-free free-flyer: halving dt divides the error by 2^order (on SE(3))."""
    model, reference, _ = tumble("rk4", 1 / 1600)
    errors = []
    for dt in (0.01, 0.005):
        _, q, _ = tumble(integrator, dt)
        errors.append(np.linalg.norm(pin.difference(model, reference, q)))
    ratio = errors[0] / errors[1]
    assert 0.7 * 2**order < ratio < 1.4 * 2**order


def test_rk4_keeps_the_angular_momentum_of_a_free_body():
    model, q0, v0 = free_box(), pin.neutral(free_box()), np.array([0.1, -0.2, 0.3, 0.2, 3.0, 0.4])
    _, q, v = tumble("rk4", 0.001)
    momentum0 = world_angular_momentum(model, q0, v0)
    momentum = world_angular_momentum(model, q, v)
    assert np.linalg.norm(momentum - momentum0) < 1e-9 * np.linalg.norm(momentum0)
    assert pin.isNormalized(model, q, 1e-12)


def holding_torque(system, q, v, lam_reference, data, kp, kd, q_hold):
    """Test scaffolding (model-based): gravity and load compensation plus joint PD."""
    configuration = system.configuration(q, geometry=False)
    J = system.contact_jacobian(configuration)
    gravity = pin.computeGeneralizedGravity(system.model, data, q)
    tau = gravity - J.T @ lam_reference
    arms = system.actuated_v
    tau[arms] += -kp * (q[arms] - q_hold[arms]) - kd * v[arms]
    tau[system.object_v] = 0.0
    return tau


def test_baumgarte_keeps_the_loops_closed_while_holding_still(three_pa10):
    """Default dt and gains, semi-implicit Euler: |Phi| < 1e-6 m over 10 s.

    The arms start with a small self-motion and are held by a gravity-compensating joint
    PD (test scaffolding) while the contacts carry the squeeze and the load.
    """
    system = three_pa10.system
    data = system.model.createData()
    simulator = Simulator.for_system(system)
    kd = np.tile(damping_for_sampling(coop.PA10_ARMATURE), 3)
    kp = 10.0 * kd
    q = three_pa10.q0.copy()
    v = constraint_consistent_velocity(system, q, np.random.default_rng(1), 0.05)
    worst = 0.0
    for _ in range(10_000):
        tau = holding_torque(
            system, q, v, three_pa10.lambda_reference, data, kp, kd, three_pa10.q0
        )
        step = simulator.step(q, v, tau, three_pa10.dt)
        worst = max(worst, float(np.abs(step.dynamics.phi).max()))
        q, v = step.q, step.v
    assert not step.any_saturated
    assert worst < 1e-6
    assert np.abs(v).max() < 1e-3  # it did settle: "holding still"


@pytest.mark.parametrize("seed", [0, 1])
def test_object_momentum_obeys_the_contact_forces(three_pa10, seed):
    """Newton-Euler on the free-flyer, from the states alone.

    The rate of the object's world linear momentum and of its angular momentum about the
    centre of mass (central differences of the simulated states) equals gravity plus the
    forces -lambda_k the tips exert at their world positions (point contacts: lambda is the
    world force on the tip), at the middle state.
    """
    system = three_pa10.system
    model = system.model
    rng = np.random.default_rng(seed)
    simulator = Simulator.for_system(system, integrator="rk4")
    data = model.createData()
    q = three_pa10.q0.copy()
    v = constraint_consistent_velocity(system, q, rng, 0.3)
    tau = holding_torque(
        system, q, v, three_pa10.lambda_reference, data, 0.0, 0.0, three_pa10.q0
    )
    tau[system.actuated_v] += rng.normal(0.0, 5.0, system.actuated_v.size)  # held constant
    dt = 1e-4
    inertia = model.inertias[system.object.joint_id]
    assert np.abs(inertia.lever).max() == 0.0  # the object frame is at the centre of mass

    def momenta(q, v):
        rotation = system.object_placement(q).rotation
        velocity = v[system.object_v]
        return inertia.mass * rotation @ velocity[:3], rotation @ inertia.inertia @ velocity[3:]

    states = [(q, v)]
    for _ in range(2):
        step = simulator.step(*states[-1], tau, dt)
        states.append((step.q, step.v))
    middle = simulator.dynamics(*states[1], tau)
    configuration = system.configuration(states[1][0], geometry=False)
    centre = system.object_placement(states[1][0]).translation
    force = inertia.mass * model.gravity.linear.copy()
    moment = np.zeros(3)
    for contact in system.contacts:
        on_object = -middle.lam[contact.rows]
        point = configuration.data.oMf[contact.task.frame_a_id].translation
        force += on_object
        moment += np.cross(point - centre, on_object)
    (p0, l0), (p2, l2) = momenta(*states[0]), momenta(*states[2])
    assert np.abs((p2 - p0) / (2 * dt) - force).max() < 1e-5 * (1 + np.abs(force).max())
    assert np.abs((l2 - l0) / (2 * dt) - moment).max() < 1e-5 * (1 + np.abs(moment).max())
    assert np.abs(force - inertia.mass * model.gravity.linear).max() > 1.0  # contacts work


def test_torques_saturate_at_the_effort_limits(three_pa10):
    system = three_pa10.system
    simulator = Simulator.for_system(system)
    tau = np.zeros(system.nv)
    tau[system.actuated_v] = np.linspace(-300.0, 300.0, system.actuated_v.size)
    step = simulator.step(three_pa10.q0, np.zeros(system.nv), tau, 1e-3)
    limits = system.model.effortLimit
    assert step.any_saturated
    assert np.all(np.abs(step.tau) <= limits + 1e-12)
    expected = np.abs(tau) > limits
    assert np.array_equal(step.saturated, expected)
    clipped = simulator.step(three_pa10.q0, np.zeros(system.nv), step.tau, 1e-3)
    assert not clipped.any_saturated
    assert np.array_equal(clipped.q, step.q) and np.array_equal(clipped.lam, step.lam)
    # The bounds are fixed at construction: nothing can make them disagree with the clip.
    with pytest.raises(AttributeError):
        simulator.effort_limit = limits * 2
    with pytest.raises(ValueError, match="read-only"):
        simulator.effort_limit[0] = 1.0
    lower = Simulator.for_system(system, effort_limit=limits / 2)
    halved = lower.step(three_pa10.q0, np.zeros(system.nv), tau, 1e-3)
    assert np.all(np.abs(halved.tau) <= limits / 2 + 1e-12)


def test_the_object_is_not_actuated(three_pa10):
    system = three_pa10.system
    simulator = Simulator.for_system(system)
    tau = np.zeros(system.nv)
    tau[system.object_v[2]] = 1.0
    with pytest.raises(DynamicsError, match=r"zero on the unactuated coordinates \[21, 22"):
        simulator.step(three_pa10.q0, np.zeros(system.nv), tau, 1e-3)


def test_semi_implicit_euler_and_rk4_agree_over_a_short_run(three_pa10):
    system = three_pa10.system
    data = system.model.createData()
    finals = {}
    for integrator in ("semi_implicit_euler", "rk4"):
        simulator = Simulator.for_system(
            system, integrator=integrator, baumgarte=BaumgarteGains(2500.0, 100.0)
        )
        q = three_pa10.q0.copy()
        v = constraint_consistent_velocity(system, q, np.random.default_rng(2), 0.2)
        for _ in range(100):
            tau = holding_torque(system, q, v, three_pa10.lambda_reference, data, 0, 0, q)
            step = simulator.step(q, v, tau, 1e-4)
            q, v = step.q, step.v
        finals[integrator] = q
    difference = pin.difference(system.model, finals["rk4"], finals["semi_implicit_euler"])
    assert 0.0 < np.abs(difference).max() < 1e-5


def test_bad_input_raises_clear_errors(three_pa10):
    system = three_pa10.system
    simulator = Simulator.for_system(system)
    q, v, tau = three_pa10.q0.copy(), np.zeros(system.nv), np.zeros(system.nv)
    with pytest.raises(DynamicsError, match=r"bad state.*q must have shape \(28,\), got \(27,\)"):
        simulator.step(q[:27], v, tau, 1e-3)
    bad_v = v.copy()
    bad_v[0] = np.nan
    with pytest.raises(DynamicsError, match="bad state.*v contains NaN"):
        simulator.step(q, bad_v, tau, 1e-3)
    bad_q = q.copy()
    bad_q[system.object_q[3]] += 0.1
    with pytest.raises(DynamicsError, match="bad state.*non-unit quaternion"):
        simulator.step(bad_q, v, tau, 1e-3)
    with pytest.raises(DynamicsError, match=r"tau must have shape \(27,\), got \(21,\)"):
        simulator.step(q, v, tau[:21], 1e-3)
    with pytest.raises(DynamicsError, match="dt must be finite and > 0"):
        simulator.step(q, v, tau, 0.0)
    with pytest.raises(DynamicsError, match="integrator='euler' is not one of"):
        Simulator.for_system(system, integrator="euler")
    with pytest.raises(DynamicsError, match="actuated_v must be distinct velocity indices"):
        Simulator(system.model, system.contact_tasks, [0, 0, 1])
    with pytest.raises(DynamicsError, match="effort limit > 0"):
        Simulator(system.model, system.contact_tasks, system.object_v)  # object has 0 limits


@pytest.mark.slow
def test_without_baumgarte_the_loops_drift_open(three_pa10):
    """The same 10 s hold with kp = kd = 0: |Phi| exceeds 1e-6 m (about 9e-6 m here)."""
    system = three_pa10.system
    data = system.model.createData()
    simulator = Simulator.for_system(system, baumgarte=BaumgarteGains(0.0, 0.0))
    kd = np.tile(damping_for_sampling(coop.PA10_ARMATURE), 3)
    q = three_pa10.q0.copy()
    v = constraint_consistent_velocity(system, q, np.random.default_rng(1), 0.05)
    worst = 0.0
    for _ in range(10_000):
        tau = holding_torque(
            system, q, v, three_pa10.lambda_reference, data, 10.0 * kd, kd, three_pa10.q0
        )
        step = simulator.step(q, v, tau, three_pa10.dt)
        worst = max(worst, float(np.abs(step.dynamics.phi).max()))
        q, v = step.q, step.v
    assert worst > 1e-6


@pytest.mark.parametrize("integrator", ["semi_implicit_euler", "rk4"])
def test_a_step_with_the_callers_contact_jacobian_is_the_same_step(three_pa10, integrator):
    """contact_jacobian only saves computing J_Phi at q: the step is the same, bit for bit."""
    system = three_pa10.system
    rng = np.random.default_rng(3)
    q = pin.integrate(system.model, three_pa10.q0, 0.01 * rng.normal(size=system.nv))
    v = 0.1 * rng.normal(size=system.nv)
    tau = np.zeros(system.nv)
    tau[system.actuated_v] = rng.normal(scale=20.0, size=system.actuated_v.size)
    J = system.contact_jacobian(system.configuration(q, geometry=False))
    own = Simulator.for_system(system, integrator=integrator).step(q, v, tau, 1e-3)
    simulator = Simulator.for_system(system, integrator=integrator)
    given = simulator.step(q, v, tau, 1e-3, contact_jacobian=J)
    for name in ("q", "v", "qddot", "lam", "lam_mean", "tau", "saturated"):
        assert np.array_equal(getattr(own, name), getattr(given, name)), name
    assert np.array_equal(given.dynamics.jacobian, J) and given.dynamics.jacobian is not J
    with pytest.raises(DynamicsError, match=r"contact_jacobian must be finite of shape \(9, 27\)"):
        simulator.step(q, v, tau, 1e-3, contact_jacobian=J[:6])
    J[0, 0] = np.nan
    with pytest.raises(DynamicsError, match="contact_jacobian must be finite"):
        simulator.step(q, v, tau, 1e-3, contact_jacobian=J)


def test_the_planners_contact_rows_are_the_plants_contact_jacobian(three_pa10):
    """ClosedLoop.step hands the stack's J_Phi (its contact level's A) to the dynamics step:
    that is exact only while it is bit for bit the Jacobian the plant computes at q."""
    system = three_pa10.system
    planner = IterativePlanner(three_pa10)
    rng = np.random.default_rng(4)
    for _ in range(3):
        q = pin.integrate(system.model, three_pa10.q0, 0.02 * rng.normal(size=system.nv))
        stack = planner.planning.build(system.configuration(q))
        v, tau = rng.normal(size=system.nv), np.zeros(system.nv)
        step = planner.loop.plant.step(q, v, tau, three_pa10.dt)
        assert np.array_equal(stack.levels[0].A, step.dynamics.jacobian)


@pytest.mark.parametrize("integrator", ["semi_implicit_euler", "rk4"])
@pytest.mark.parametrize("name", ["three_pa10", "two_panda"])
def test_a_step_from_the_callers_kinematics_is_the_same_step(name, integrator, request):
    """step_from reads Phi, J_Phi and the drift from the caller's configuration (a planner's,
    with geometry) instead of updating its own: the step is the same, bit for bit, and the
    caller's kinematics are left as they were (M^-1 and h go to the simulator's own data)."""
    scenario = request.getfixturevalue(name)
    system = scenario.system
    rng = np.random.default_rng(5)
    reference = Simulator.for_system(system, integrator=integrator)
    simulator = Simulator.for_system(system, integrator=integrator)
    q, v = scenario.q0, np.zeros(system.nv)
    for _ in range(3):  # the simulator's own data keeps the previous states' leftovers
        q = pin.integrate(system.model, q, 0.01 * rng.normal(size=system.nv))
        v = 0.1 * rng.normal(size=system.nv)
        tau = np.zeros(system.nv)
        tau[system.actuated_v] = rng.normal(scale=20.0, size=system.actuated_v.size)
        kinematics = system.configuration(q, v)
        placements = [kinematics.data.oMf[i].homogeneous.copy() for i in range(3, 9)]
        joint_jacobians, drift = kinematics.data.J.copy(), system.contacts[0].task
        drift = drift.compute_drift(kinematics)
        J = system.contact_jacobian(kinematics)
        own = reference.step(q, v, tau, 1e-3, contact_jacobian=J)
        given = simulator.step_from(kinematics, tau, 1e-3, contact_jacobian=J)
        for field in ("q", "v", "qddot", "lam", "lam_mean", "tau", "saturated"):
            assert np.array_equal(getattr(own, field), getattr(given, field)), field
        for field in ("phi", "drift", "baumgarte", "residual"):
            assert np.array_equal(getattr(own.dynamics, field), getattr(given.dynamics, field))
        assert np.array_equal(kinematics.data.J, joint_jacobians)
        assert all(
            np.array_equal(kinematics.data.oMf[i].homogeneous, placement)
            for i, placement in zip(range(3, 9), placements, strict=True)
        )
        assert np.array_equal(system.contacts[0].task.compute_drift(kinematics), drift)
    with pytest.raises(DynamicsError, match="updated with a velocity, got no velocity"):
        simulator.step_from(system.configuration(q), tau, 1e-3)
    other = Simulator.for_system(without_gravity(system))
    with pytest.raises(DynamicsError, match="got another model"):
        other.step_from(system.configuration(q, v), tau, 1e-3)


@pytest.mark.parametrize("integrator", ["semi_implicit_euler", "rk4"])
@pytest.mark.parametrize("name", ["three_pa10", "two_panda"])
def test_the_closed_loops_step_is_step_from(name, integrator, request):
    """_step_from_controllers (ClosedLoop's: the torques and J_Phi not checked twice, J_Phi
    not copied) is step_from bit for bit, saturated torques included; a J_Phi that is not
    finite float64 of the right shape gets step_from's checks and messages."""
    scenario = request.getfixturevalue(name)
    system = scenario.system
    rng = np.random.default_rng(9)
    reference = Simulator.for_system(system, integrator=integrator)
    simulator = Simulator.for_system(system, integrator=integrator)
    q = scenario.q0
    limit = reference.effort_limit
    for k in range(4):
        q = pin.integrate(system.model, q, 0.01 * rng.normal(size=system.nv))
        v = 0.1 * rng.normal(size=system.nv)
        tau = np.zeros(system.nv)
        scale = 3.0 if k % 2 else 0.3  # every other step saturates some joints
        tau[system.actuated_v] = scale * limit[system.actuated_v] * rng.uniform(
            -1, 1, size=system.actuated_v.size)
        kinematics = system.configuration(q, v)
        J = system.contact_jacobian(kinematics)
        own = reference.step_from(kinematics, tau, 1e-3, contact_jacobian=J)
        loop = simulator._step_from_controllers(kinematics, tau, 1e-3, J)
        assert loop.saturated.any() == bool(k % 2)
        for field in ("q", "v", "qddot", "lam", "lam_mean", "tau", "saturated"):
            assert np.array_equal(getattr(own, field), getattr(loop, field)), field
        for field in ConstrainedDynamics._fields:
            assert np.array_equal(getattr(own.dynamics, field), getattr(loop.dynamics, field))
        assert loop.dynamics.jacobian is J and own.dynamics.jacobian is not J
    bad = J.copy()
    bad[0, 0] = np.nan
    with pytest.raises(DynamicsError, match="contact_jacobian must be finite"):
        simulator._step_from_controllers(kinematics, tau, 1e-3, bad)
    with pytest.raises(DynamicsError, match="contact_jacobian must be finite of shape"):
        simulator._step_from_controllers(kinematics, tau, 1e-3, J[:-1])
    with pytest.raises(DynamicsError, match="got no velocity"):
        simulator._step_from_controllers(system.configuration(q), tau, 1e-3, J)


def test_the_closed_loop_steps_the_plant_from_the_planners_kinematics(three_pa10):
    """ClosedLoop.step with the planner's configuration (updated at the state, with the
    velocity) gives the step of the plant's own update, bit for bit; a configuration at
    another state is refused."""
    from coop.exceptions import PlannerError
    from coop.planning.closed_loop import LoopReference, PlantState

    system = three_pa10.system
    planner = IterativePlanner(three_pa10)
    rng = np.random.default_rng(6)
    q = pin.integrate(system.model, three_pa10.q0, 0.01 * rng.normal(size=system.nv))
    v = 0.05 * rng.normal(size=system.nv)
    configuration = system.configuration(q, v)
    plan = planner.planning.plan(configuration, planner.solver, velocity=v)
    state = PlantState(q, v, plan.lam_d)
    reference = LoopReference(plan.q_d, plan.v_d, plan.lam_d)
    planner.loop.reset()
    own = planner.loop.step(state, reference, plan.contact_jacobian).plant
    planner.loop.reset()
    shared = planner.loop.step(state, reference, plan.contact_jacobian, configuration).plant
    for field in ("q", "v", "qddot", "lam", "tau"):
        assert np.array_equal(getattr(own, field), getattr(shared, field)), field
    for stale in (system.configuration(q), system.configuration(q, 2 * v)):
        with pytest.raises(PlannerError, match="kinematics must be updated at the state"):
            planner.loop.step(state, reference, plan.contact_jacobian, stale)
