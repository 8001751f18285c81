import numpy as np
import pinocchio as pin
import pytest
import robot_models as rm

import hqp

INEQUALITY_SOLVERS = [s for s in ("proxsuite", "daqp-hierarchical") if s in hqp.available_solvers()]


@pytest.fixture(scope="module")
def box_system() -> rm.RobotSystem:
    return rm.arms_and_box(2)


@pytest.fixture(scope="module")
def panda() -> pin.Model:
    return rm.panda_arm()


def test_limits_cover_the_arm_joints_only(box_system):
    model = box_system.model
    limits = hqp.JointLimits(model, dt=0.01)
    arm_joints = [f"arm{k}/panda_joint{i}" for k in range(2) for i in range(1, 8)]
    assert list(limits.joints) == arm_joints
    configuration = hqp.Configuration(model, box_system.q0)
    rows = limits.compute_rows(configuration)
    assert rows.C.shape == (14, model.nv)
    object_columns = slice(model.idx_vs[model.getJointId("object")], model.nv)
    assert not rows.C[:, object_columns].any()
    assert np.array_equal(rows.C.sum(axis=1), np.ones(14))


def test_bounds_follow_the_closed_form(panda):
    """Each joint's bounds, computed joint by joint from the model's limits."""
    dt, gain = 0.02, 0.4
    rng = np.random.default_rng(0)
    q = rm.random_configuration(panda, rng)
    configuration = hqp.Configuration(panda, q)
    rows = hqp.JointLimits(panda, dt=dt, gain=gain).compute_rows(configuration)
    for i, joint in enumerate(f"panda_joint{k}" for k in range(1, 8)):
        j = panda.getJointId(joint)
        iq, iv = panda.idx_qs[j], panda.idx_vs[j]
        vmax = panda.velocityLimit[iv]
        lower = max((panda.lowerPositionLimit[iq] - q[iq]) * gain / dt, -vmax)
        upper = min((panda.upperPositionLimit[iq] - q[iq]) * gain / dt, vmax)
        assert rows.lower[i] == pytest.approx(lower)
        assert rows.upper[i] == pytest.approx(upper)
        assert rows.C[i, iv] == 1.0


def test_velocity_limits_bind_away_from_the_position_limits(panda):
    q = (panda.lowerPositionLimit + panda.upperPositionLimit) / 2
    configuration = hqp.Configuration(panda, q)
    rows = hqp.JointLimits(panda, dt=0.01, velocity_limit=0.3).compute_rows(configuration)
    assert np.allclose(rows.lower, -0.3) and np.allclose(rows.upper, 0.3)
    rows = hqp.JointLimits(panda, dt=0.01).compute_rows(configuration)
    assert np.allclose(rows.upper, panda.velocityLimit)


def test_outside_the_range_the_joint_is_driven_back(panda):
    q = panda.upperPositionLimit.copy()
    q[3] += 0.5  # joint 4 far above its upper limit
    configuration = hqp.Configuration(panda, q)
    limits = hqp.JointLimits(panda, dt=0.01)
    rows = limits.compute_rows(configuration)
    assert rows.upper[3] < 0.0 and rows.lower[3] <= rows.upper[3]
    assert rows.upper[3] == pytest.approx(-panda.velocityLimit[3])  # back at full speed
    lb, ub = limits.compute_bounds(configuration)
    assert np.allclose(lb, rows.lower) and np.allclose(ub, rows.upper)


def test_compute_bounds_puts_inf_on_the_object(box_system):
    configuration = hqp.Configuration(box_system.model, box_system.q0)
    lb, ub = hqp.JointLimits(box_system.model, dt=0.01).compute_bounds(configuration)
    assert lb.shape == ub.shape == (box_system.model.nv,)
    assert np.isneginf(lb[-6:]).all() and np.isposinf(ub[-6:]).all()
    assert np.isfinite(lb[:-6]).all() and np.isfinite(ub[:-6]).all()


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"dt": 0.0}, "dt must be finite and > 0"),
        ({"dt": -0.01}, "dt must be finite and > 0"),
        ({"gain": 0.0}, "gain must be finite and > 0"),
        ({"gain": 1.5}, r"gain must be in \(0, 1\]"),
        ({"joints": ["nope"]}, "joints holds 'nope', not a joint"),
        ({"joints": ["object"]}, "joint 'object' .* has nq=7, nv=6"),
        ({"velocity_limit": [1.0, 2.0]}, r"velocity_limit must be a scalar or have shape \(14,\)"),
        ({"velocity_limit": 0.0}, "velocity_limit must be > 0"),
    ],
)
def test_bad_arguments(box_system, kwargs, match):
    arguments = {"dt": 0.01} | kwargs
    with pytest.raises(hqp.TaskDefinitionError, match=match):
        hqp.JointLimits(box_system.model, **arguments)


@pytest.mark.parametrize("solver", INEQUALITY_SOLVERS)
def test_kinematic_loop_never_crosses_a_limit(panda, solver):
    """A posture target beyond two limits: the joints stop at them, from inside."""
    dt = 0.01  # [s]
    q = rm.PANDA_READY.copy()
    target = q.copy()
    target[3] = 0.6  # joint 4, upper limit -0.0698
    target[5] = -0.8  # joint 6, lower limit -0.0175
    configuration = hqp.Configuration(panda, q)
    limits = hqp.JointLimits(panda, dt=dt, gain=0.5)
    posture = hqp.PostureTask(panda, target, gain=2.0)
    hqp_solver = hqp.make_solver(solver)
    lower, upper = panda.lowerPositionLimit, panda.upperPositionLimit
    worst = np.inf
    for _ in range(300):
        stack = hqp.build_stack(configuration, [[limits], [posture]])
        configuration.integrate_inplace(hqp_solver.solve(stack).x, dt)
        q = configuration.q
        worst = min(worst, (q - lower).min(), (upper - q).min())
    assert worst >= -1e-9  # [rad] the QP's feasibility tolerance times dt
    assert upper[3] - q[3] < 1e-4 and q[5] - lower[5] < 1e-4  # pressed on both limits
    free = [0, 1, 2, 4, 6]
    assert np.allclose(q[free], target[free], atol=1e-3)  # the rest of the posture is reached


def test_zero_model_velocity_limit_asks_for_one():
    model = pin.buildSampleModelManipulator()
    model.velocityLimit = np.zeros(model.nv)  # what a URDF without <limit velocity> gives
    with pytest.raises(hqp.TaskDefinitionError, match="pass velocity_limit, np.inf for no limit"):
        hqp.JointLimits(model, dt=0.01)
    limits = hqp.JointLimits(model, dt=0.01, velocity_limit=np.inf)
    rows = limits.compute_rows(hqp.Configuration(model))
    assert np.allclose(rows.upper, (model.upperPositionLimit - 0.0) * 0.5 / 0.01)
