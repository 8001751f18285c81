"""PlantMonitor's measures: the compiled kernel and the lean object error against numpy."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

import coop
from coop.planning._monitor_kernel import limits_and_closure
from coop.planning.recording import limits_and_closure_reference


@pytest.mark.parametrize("rows", [[3, 3, 3], [6, 6], [1, 6, 3]])
def test_limits_and_closure_is_the_numpy_reference_bit_for_bit(rows):
    rng = np.random.default_rng(len(rows) + sum(rows))
    contact_of_row = np.concatenate([np.full(n, k) for k, n in enumerate(rows)]).astype(np.intp)
    linear = np.ones(contact_of_row.size, dtype=bool)
    start = 0
    for n in rows:
        if n == 6:  # a rigid grasp's angular rows
            linear[start + 3 : start + 6] = False
        start += n
    for trial in range(300):
        joints = rng.uniform(-3.0, 3.0, 14)
        lower, upper = -np.full(14, 2.5), np.full(14, 2.5)
        if trial % 4 == 0:  # within the limits: no excess
            joints = np.clip(joints, -2.4, 2.4)
        phi = rng.normal(scale=1e-3, size=contact_of_row.size)
        arguments = (joints, lower, upper, phi, contact_of_row, linear, len(rows))
        excess, error, angle = limits_and_closure(*arguments)
        expected = limits_and_closure_reference(*arguments)
        assert excess == expected[0]
        np.testing.assert_array_equal(error, expected[1])
        np.testing.assert_array_equal(angle, expected[2])


def test_pose_error_is_the_norms_of_the_translation_and_of_log3():
    """coop.pose_error against its definition with np.linalg.norm, the same numbers."""
    rng = np.random.default_rng(2)
    for _ in range(50):
        target = pin.SE3(pin.exp3(rng.normal(size=3)), rng.normal(size=3))
        offset = rng.normal(scale=10.0 ** rng.integers(-6, 2), size=3)
        current = pin.SE3(pin.exp3(rng.normal(size=3)), target.translation + offset)
        position = float(np.linalg.norm(current.translation - target.translation))
        rotation = float(np.linalg.norm(pin.log3(target.rotation.T @ current.rotation)))
        assert coop.pose_error(current, target) == (position, rotation)


@pytest.mark.parametrize("name", ["three_pa10", "two_panda"])
def test_the_monitors_object_error_is_pose_error(name, request):
    scenario = request.getfixturevalue(name)
    system = scenario.system
    settings = coop.PlannerSettings().resolved(scenario)
    monitor = coop.PlantMonitor(scenario, coop.PlanningStack(scenario, settings))
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = pin.integrate(system.model, scenario.q0, rng.normal(scale=0.3, size=system.nv))
        expected = coop.pose_error(system.object_placement(q), scenario.object_goal)
        assert monitor.object_error(q) == expected


@pytest.mark.parametrize("name", ["three_pa10", "two_panda"])
def test_a_recorded_row_keeps_the_plants_readings(name, request):
    """TrajectoryRecorder.record of an own-plant iteration: the contact columns are
    monitor.readings_of's (contact_readings) and the normal forces N lam, bit for bit."""
    scenario = request.getfixturevalue(name)
    planner = coop.IterativePlanner(scenario, coop.PlannerSettings(max_iterations=3))
    rows = []
    record = planner._record
    planner._record = lambda *args: rows.append(record(*args)) or rows[-1]
    trajectory = planner.run()
    monitor = planner.monitor
    assert len(rows) == 3
    for k, step in enumerate(rows):
        # the loop's configuration has moved on: the readings at the row's state
        configuration = scenario.system.configuration(trajectory.q[k], trajectory.v[k])
        readings = monitor.readings_of(configuration, trajectory.v[k], step.plant)
        assert np.array_equal(trajectory.tangential_force[k], readings.tangential_force)
        assert np.array_equal(trajectory.contact_gap[k], readings.gap)
        assert np.array_equal(trajectory.tip_drift[k], readings.tangential_drift)
        assert np.array_equal(trajectory.contact_drift[k], readings.contact_point_drift)
        assert np.array_equal(trajectory.slip_speed[k], readings.slip_speed)
        assert np.array_equal(trajectory.normal_force[k], step.normal_matrix @ step.plant.lam)
        assert trajectory.saturated[k] == bool(step.plant.saturated.any())
        # the compiled row writes: the step's vectors as they are (its configuration moved on)
        for column, value in ((trajectory.v, step.v),
                              (trajectory.q_d, step.q_d), (trajectory.v_d, step.v_d),
                              (trajectory.tau, step.plant.tau), (trajectory.lam, step.plant.lam),
                              (trajectory.lam_d, step.lam_d),
                              (trajectory.level_residuals, step.residuals),
                              (trajectory.timings, np.array(step.timings))):
            np.testing.assert_array_equal(column[k], value)
        assert trajectory.t[k] == k * trajectory.dt and trajectory.waypoint[k] == step.waypoint


@pytest.mark.parametrize("name", ["three_pa10", "two_panda", "wall"])
def test_the_written_state_row_is_measure(name, request):
    """PlantMonitor.write_state (one compiled call, the recorder's rows) against measure, its
    reference, bit for bit, at random states (beyond the joint limits too); other rows stay."""
    scenario = request.getfixturevalue(name)
    system = scenario.system
    settings = coop.PlannerSettings().resolved(scenario)
    monitor = coop.PlantMonitor(scenario, coop.PlanningStack(scenario, settings))
    recorder = monitor.recorder(4)
    rng = np.random.default_rng(9)
    configuration = system.configuration(scenario.q0)
    for trial in range(12):
        q = pin.integrate(system.model, scenario.q0, rng.normal(scale=0.8, size=system.nv))
        configuration.update(q)
        phi = rng.normal(scale=1e-3, size=system.n_contact_rows)
        row = trial % 3 + 1
        monitor.write_state(row, configuration, phi, recorder)
        state = monitor.measure(configuration, phi)
        assert recorder.min_distance[row] == state.min_distance
        assert recorder.min_obstacle_distance[row] == state.min_obstacle_distance
        assert recorder.joint_limit_excess[row] == state.joint_limit_excess
        np.testing.assert_array_equal(recorder.object_error[row], state.object_error)
        np.testing.assert_array_equal(recorder.closure_error[row], state.closure_error)
        np.testing.assert_array_equal(recorder.closure_angle[row], state.closure_angle)
    assert np.isnan(recorder.min_distance[0]) and np.isnan(recorder.closure_error[0]).all()
    assert recorder.joint_limit_excess[0] == 0.0 and np.isnan(recorder.object_error[0]).all()


@pytest.mark.parametrize("name", ["three_pa10", "two_panda"])
def test_a_recorded_row_keeps_the_measures_of_its_state(name, request):
    """TrajectoryRecorder.record's state columns are measure's at the row's state (but the
    distances: the loop's collision geometry has a history, a fresh one finds them anew, the
    same to ~1e-6 m; test_the_written_state_row_is_measure compares them at one geometry)."""
    scenario = request.getfixturevalue(name)
    planner = coop.IterativePlanner(scenario, coop.PlannerSettings(max_iterations=3))
    rows = []
    record = planner._record
    planner._record = lambda *args: rows.append(record(*args)) or rows[-1]
    trajectory = planner.run()
    for k, step in enumerate(rows):
        configuration = scenario.system.configuration(trajectory.q[k], trajectory.v[k])
        state = planner.monitor.measure(configuration, step.phi)
        assert trajectory.min_distance[k] == pytest.approx(state.min_distance, abs=1e-6)
        assert trajectory.joint_limit_excess[k] == state.joint_limit_excess
        np.testing.assert_array_equal(trajectory.object_error[k], state.object_error)
        np.testing.assert_array_equal(trajectory.closure_error[k], state.closure_error)
        np.testing.assert_array_equal(trajectory.closure_angle[k], state.closure_angle)

