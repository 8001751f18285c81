"""hqp.solve_ik on a Panda: reaching within the limits, strictness, the infeasible top level."""

import sys

import numpy as np
import pinocchio as pin
import pytest
import robot_models as rm

import hqp

solve_ik_module = sys.modules["hqp.solve_ik"]  # hqp.solve_ik is the function

DT = 0.01  # [s]


@pytest.fixture(scope="module")
def panda() -> pin.Model:
    return rm.panda_arm()


def _levels(model, goal, posture):
    limits = [hqp.ConfigurationLimits(model, DT), hqp.VelocityLimits(model)]
    return [limits, [goal], [posture]]


def _pose_error(task, configuration):
    error = task.compute_error(configuration)
    return float(np.linalg.norm(error[:3])), float(np.linalg.norm(error[3:]))


def test_reaches_five_targets_without_violating_a_limit(panda):
    """1 mm and 1 deg on five targets; every step within the position and velocity limits."""
    configuration = hqp.Configuration(panda, rm.PANDA_READY)
    start = configuration.get_transform_frame_to_world("panda_hand_tcp")
    goal = hqp.FrameTask(panda, "panda_hand_tcp", gain=10.0)
    posture = hqp.PostureTask(panda, rm.PANDA_READY)
    levels = _levels(panda, goal, posture)
    rng = np.random.default_rng(1)
    lower, upper = panda.lowerPositionLimit, panda.upperPositionLimit
    for _ in range(5):
        rotation = start.rotation @ pin.rpy.rpyToMatrix(*rng.uniform(-0.5, 0.5, 3))
        goal.set_target(pin.SE3(rotation, start.translation + rng.uniform(-0.2, 0.2, 3)))
        for _step in range(500):
            result = hqp.solve_ik(configuration, levels, DT)
            assert result.met[0]
            # within the cascade's feasibility tolerance (1e-8, relative to 1 + |row|)
            assert (np.abs(result.velocity) <= panda.velocityLimit + 1e-7).all()
            hqp.integrate(configuration, result.velocity, DT)
            assert ((configuration.q >= lower) & (configuration.q <= upper)).all()
            position, rotation_error = _pose_error(goal, configuration)
            if position < 1e-3 and rotation_error < np.deg2rad(1.0):
                break
        else:
            pytest.fail(f"target not reached: {position} m, {rotation_error} rad")


def test_goal_stays_exact_under_a_conflicting_posture(panda):
    """Strict priority: at steady state the goal's error is round-off while the posture pulls away.

    (The level's linear residual is round-off at every step; the pose error
    itself then decays once the posture's null-space motion has settled.)
    """
    configuration = hqp.Configuration(panda, rm.PANDA_READY)
    here = configuration.get_transform_frame_to_world("panda_hand_tcp")
    goal = hqp.FrameTask(panda, "panda_hand_tcp",
                         target=pin.SE3(here.rotation, here.translation + [0.1, -0.1, 0.05]),
                         gain=10.0)
    conflicting = rm.PANDA_READY + np.array([0.8, -0.4, 0.6, 0.5, -0.7, 0.4, 0.9])
    posture = hqp.PostureTask(panda, conflicting, gain=10.0)
    levels = _levels(panda, goal, posture)
    for _ in range(600):
        result = hqp.solve_ik(configuration, levels, DT)
        assert result.met[1] or result.solution.levels[1].residual > 1e-3  # only while reaching
        hqp.integrate(configuration, result.velocity, DT)
    position, rotation = _pose_error(goal, configuration)
    assert position < 1e-12 and rotation < 1e-12
    assert result.solution.levels[1].residual < 1e-15
    assert result.met == (True, True, False)  # the posture is not met: it does conflict
    assert np.linalg.norm(posture.compute_error(configuration)) > 0.1


def test_lower_levels_never_degrade_the_goal(panda):
    q = rm.random_configuration(panda, np.random.default_rng(0))
    configuration = hqp.Configuration(panda, q)
    goal = hqp.FrameTask(panda, "panda_hand_tcp",
                         target=pin.SE3(np.eye(3), np.array([0.4, 0.2, 0.5])), gain=5.0)
    posture = hqp.PostureTask(panda, rm.PANDA_READY, gain=3.0)
    both = hqp.solve_ik(configuration, _levels(panda, goal, posture), DT, safety_break=False)
    alone = hqp.solve_ik(configuration, _levels(panda, goal, posture)[:2], DT, safety_break=False)
    assert both.solution.levels[1].residual <= alone.solution.levels[1].residual + 1e-9


def test_matches_the_checked_path(panda):
    """solve_ik (StackBuilder, warm solver) against build_stack + a fresh solver."""
    configuration = hqp.Configuration(panda, rm.PANDA_READY)
    goal = hqp.FrameTask(panda, "panda_hand_tcp",
                         target=pin.SE3(np.eye(3), np.array([0.5, 0.1, 0.4])), gain=5.0)
    levels = _levels(panda, goal, hqp.PostureTask(panda, rm.PANDA_READY))
    for _ in range(20):
        result = hqp.solve_ik(configuration, levels, DT)
        reference = hqp.solve(hqp.build_stack(configuration, levels))
        assert np.allclose(result.velocity, reference.x, atol=1e-9)
        hqp.integrate(configuration, result.velocity, DT)


def test_workspace_is_kept_per_configuration_and_rebuilt_on_change(panda):
    configuration = hqp.Configuration(panda, rm.PANDA_READY)
    goal = hqp.FrameTask(panda, "panda_hand_tcp",
                         target=pin.SE3(np.eye(3), np.array([0.5, 0.1, 0.4])))
    levels = _levels(panda, goal, hqp.PostureTask(panda, rm.PANDA_READY))
    hqp.solve_ik(configuration, levels, DT)
    first = solve_ik_module._WORKSPACES[configuration]
    hqp.solve_ik(configuration, [list(levels[0]), [goal], levels[2]], DT)  # same tasks
    assert solve_ik_module._WORKSPACES[configuration] is first
    hqp.solve_ik(configuration, levels[:2], DT)
    assert solve_ik_module._WORKSPACES[configuration] is not first


def test_damping_is_passed_to_the_backend(panda, monkeypatch):
    calls = []

    def recording_make_solver(name, **options):
        calls.append((name, options))
        return hqp.make_solver(name)

    monkeypatch.setattr(solve_ik_module, "make_solver", recording_make_solver)
    configuration = hqp.Configuration(panda, rm.PANDA_READY)
    goal = hqp.FrameTask(panda, "panda_hand_tcp", target=pin.SE3(np.eye(3), np.ones(3) * 0.4))
    levels = _levels(panda, goal, hqp.PostureTask(panda, rm.PANDA_READY))
    hqp.solve_ik(configuration, levels, DT, solver="daqp-hierarchical", damping=1e-3)
    hqp.solve_ik(configuration, levels, DT, solver="daqp-hierarchical")
    assert calls == [("daqp-hierarchical", {"damping": 1e-3}), ("daqp-hierarchical", {})]


def test_outside_its_range_the_safety_break_refuses_and_without_it_the_joint_returns(panda):
    q = rm.PANDA_READY.copy()
    q[3] = panda.upperPositionLimit[3] + 0.05  # joint 4 beyond its upper limit
    configuration = hqp.Configuration(panda, q)
    goal = hqp.FrameTask(panda, "panda_hand_tcp", target=pin.SE3(np.eye(3), np.ones(3) * 0.4))
    levels = [[hqp.ConfigurationLimits(panda, DT, gain=0.1), hqp.VelocityLimits(panda)], [goal]]
    with pytest.raises(hqp.ConfigurationError, match=r"outside the limits.*panda_joint4 = "):
        hqp.solve_ik(configuration, levels, DT)
    result = hqp.solve_ik(configuration, levels, DT, safety_break=False)
    assert result.met[0] and result.velocity[3] < 0.0  # feasible with gain 0.1: back it goes


def test_infeasible_limits_raise_naming_the_rows_or_give_the_least_violation(panda):
    """Joint 1 runs at 2 rad/s toward a limit 5 mrad away: it can no longer brake."""
    q = rm.PANDA_READY.copy()
    q[0] = panda.upperPositionLimit[0] - 0.005
    v = np.zeros(7)
    v[0] = 2.0
    configuration = hqp.Configuration(panda, q, v)
    limits = hqp.AccelerationLimits(panda, DT, acceleration_limit=10.0)
    posture = hqp.PostureTask(panda, rm.PANDA_READY)
    with pytest.raises(hqp.InfeasibleLevel) as caught:
        hqp.solve_ik(configuration, [[limits], [posture]], DT)
    error = caught.value
    assert error.level == 0 and error.level_name == "acceleration_limits"
    assert any("panda_joint1 (acceleration)" in row for row in error.rows)
    assert any("panda_joint1 (braking)" in row for row in error.rows)
    assert "panda_joint1" in str(error) and "least violation" in str(error)
    fallback = hqp.solve_ik(configuration, [[limits], [posture]], DT, safety_break=False)
    assert fallback.met[0] is False
    assert np.allclose(fallback.velocity, error.result.velocity)
    # least violation: joint 1 between the braking bound and the window's floor
    braking = np.sqrt(2 * 10.0 * 0.005)
    assert braking - 1e-6 <= fallback.velocity[0] <= 2.0 - 10.0 * DT + 1e-6


def test_a_task_built_with_another_dt_is_refused(panda):
    configuration = hqp.Configuration(panda, rm.PANDA_READY)
    limits = hqp.ConfigurationLimits(panda, dt=0.02)
    with pytest.raises(hqp.TaskDefinitionError, match=r"looks ahead dt=0.02 s but solve_ik"):
        hqp.solve_ik(configuration, [[limits]], DT)
    with pytest.raises(hqp.TaskDefinitionError, match="non-empty list of levels"):
        hqp.solve_ik(configuration, [], DT)


def test_integrate_steps_on_the_manifold_and_keeps_the_velocity(panda):
    configuration = hqp.Configuration(panda, rm.PANDA_READY)
    v = np.linspace(-0.5, 0.5, 7)
    hqp.integrate(configuration, v, 0.1)
    assert np.allclose(configuration.q, pin.integrate(panda, rm.PANDA_READY, 0.1 * v))
    assert np.array_equal(configuration.v, v)
    with pytest.raises(hqp.ConfigurationError, match="dt must be a finite number"):
        hqp.integrate(configuration, v, float("nan"))


def test_low_acceleration_follows_the_velocity_the_configuration_carries(panda):
    configuration = hqp.Configuration(panda, rm.PANDA_READY, np.zeros(7))
    goal = hqp.FrameTask(panda, "panda_hand_tcp",
                         target=pin.SE3(np.eye(3), np.array([0.5, 0.2, 0.3])), gain=10.0)
    smooth = [[hqp.VelocityLimits(panda)], [goal, hqp.LowAccelerationTask(panda)]]
    sharp = [[hqp.VelocityLimits(panda)], [goal]]
    first = hqp.solve_ik(configuration, smooth, DT).velocity
    jump = hqp.solve_ik(configuration, sharp, DT).velocity
    assert np.linalg.norm(first) < np.linalg.norm(jump)  # the rest state holds it back
