"""Metrics from hand-made trajectory records with known answers."""

import numpy as np
import pytest

from coop.exceptions import PlannerError
from coop.planning.metrics import CLOSURE_LOSS, SEPARATION_GAP, compute_metrics
from coop.planning.recording import TrajectoryRecorder
from coop.planning.trajectory import STAGES


def record(rows: int = 5):
    """Two frictionless contacts (one force row each), friction coefficient 0.5, the last row
    without a plant step (the final state)."""
    recorder = TrajectoryRecorder(rows - 1, nq=3, nv=2, n_rows=2, n_contacts=2,
                                  level_names=("a", "b"), linear_rows=np.ones(2, bool),
                                  friction_coefficient=0.5)
    recorder.count = rows
    recorder.t[:rows] = np.arange(rows) * 0.01
    recorder.lam[:rows] = [[1.0, 2.0]] * rows
    recorder.lam_d[:rows] = [[1.0, 2.0]] * rows
    recorder.normal_force[:rows] = 10.0
    recorder.tangential_force[: rows - 1] = 1.0
    recorder.contact_gap[: rows - 1] = 1e-6
    recorder.tip_drift[: rows - 1] = 1e-5
    recorder.contact_drift[: rows - 1] = 2e-5
    recorder.slip_speed[: rows - 1] = 1e-3
    recorder.closure_error[:rows] = 1e-6
    recorder.min_distance[:rows] = 0.05
    recorder.min_obstacle_distance[:rows] = 0.08
    recorder.object_error[:rows] = [[0.1, 0.2]] * rows
    recorder.timings[: rows - 1] = 1e-4
    recorder.iteration_time[: rows - 1] = [1e-3, 2e-3, 3e-3, 4e-3][: rows - 1]
    return recorder


def test_a_clean_run():
    recorder = record()
    recorder.object_error[4] = [0.004, 0.01]
    trajectory = recorder.finish("iterative", 0.01, {"converged": True})
    m = compute_metrics(trajectory, goal_tolerance=(0.005, np.deg2rad(2)))
    assert m.converged
    assert m.final_position_error_m == pytest.approx(0.004)
    assert m.final_orientation_error_rad == pytest.approx(0.01)
    assert m.collision_steps == 0 and m.contact_loss_steps == 0
    assert m.force_rms_error_N == 0.0
    assert m.min_pair_distance_m == pytest.approx(0.05)
    assert m.min_obstacle_distance_m == pytest.approx(0.08)
    assert m.iterations == 4
    assert m.ms_per_iteration == pytest.approx(2.5)  # median of 1, 2, 3, 4 ms
    assert m.wall_time_s == pytest.approx(0.010)
    assert set(m.stage_ms) == set(STAGES)


def test_counts_collisions_losses_saturation_and_excess():
    recorder = record()
    recorder.min_distance[1] = -0.002
    recorder.min_distance[3] = -0.001
    recorder.normal_force[2, 1] = -0.5  # tension
    recorder.closure_error[3, 0] = 2 * CLOSURE_LOSS  # open contact (same row as a collision)
    recorder.lam[:5, 0] += 3.0  # every row off by 3 N in one of two components
    recorder.saturated[[0, 2]] = True
    recorder.joint_limit_excess[2] = 0.03
    m = compute_metrics(recorder.finish("two_stage", 0.01))
    assert m.collision_steps == 2
    assert m.min_pair_distance_m == pytest.approx(-0.002)
    assert m.contact_loss_steps == 2
    assert m.max_closure_error_m == pytest.approx(2 * CLOSURE_LOSS)
    assert m.force_rms_error_N == pytest.approx(np.sqrt(9 / 2))
    assert m.torque_saturation_steps == 2
    assert m.max_joint_limit_excess_rad == pytest.approx(0.03)
    assert not m.converged  # the record's own verdict is missing


def test_converged_follows_the_tolerance_when_given():
    recorder = record()
    recorder.object_error[4] = [0.006, 0.0]
    trajectory = recorder.finish("iterative", 0.01, {"converged": True})
    assert not compute_metrics(trajectory, goal_tolerance=(0.005, 0.1)).converged
    assert compute_metrics(trajectory).converged


def test_json_values_have_no_nan():
    recorder = record()
    recorder.object_error[:] = np.nan  # no object
    values = compute_metrics(recorder.finish("iterative", 0.01)).as_dict()
    assert values["final_position_error_m"] is None
    assert values["hold_min_normal_force_N"] is None  # a hand-made record has no hold
    undefined = {"final_position_error_m", "final_orientation_error_rad",
                 "hold_min_normal_force_N"}
    assert all(v is not None for k, v in values.items() if k not in undefined)


def test_a_rigid_grasp_splits_forces_from_torques():
    """One rigid contact: rows [f_x, f_y, f_z, m_x, m_y, m_z], RMS per kind, closure angle."""
    rows = 4
    linear = np.array([True, True, True, False, False, False])
    recorder = TrajectoryRecorder(rows - 1, nq=3, nv=2, n_rows=6, n_contacts=1,
                                  level_names=("a",), linear_rows=linear)
    recorder.count = rows
    recorder.t[:rows] = np.arange(rows) * 0.01
    recorder.lam_d[:rows] = 1.0
    recorder.lam[:rows] = 1.0
    recorder.lam[:rows, 1] += 2.0  # f_y off by 2 N
    recorder.lam[:rows, 3:5] -= 0.3  # m_x, m_y off by 0.3 N m
    recorder.lam[rows - 1] = np.nan  # the final row has no command
    recorder.normal_force[:rows] = 5.0
    recorder.closure_error[:rows] = 1e-5
    recorder.closure_angle[:rows] = [[1e-4], [3e-4], [2e-4], [0.0]]
    m = compute_metrics(recorder.finish("iterative", 0.01))
    assert m.force_rms_error_N == pytest.approx(np.sqrt(4.0 / 3.0))
    assert m.torque_rms_error_Nm == pytest.approx(np.sqrt(2 * 0.09 / 3.0))
    assert m.max_closure_angle_rad == pytest.approx(3e-4)
    assert m.max_closure_error_m == pytest.approx(1e-5)


def test_the_row_kinds_must_be_a_mask_of_the_rows():
    with pytest.raises(ValueError, match=r"linear_rows must be a boolean mask of shape \(6,\)"):
        TrajectoryRecorder(3, nq=3, nv=2, n_rows=6, n_contacts=1, level_names=("a",),
                           linear_rows=np.ones(3, bool))
    with pytest.raises(ValueError, match="linear_rows"):
        TrajectoryRecorder(3, nq=3, nv=2, n_rows=2, n_contacts=1, level_names=("a",),
                           linear_rows=[1, 1])


def test_contact_figures_of_a_clean_run():
    m = compute_metrics(record().finish("iterative", 0.01))
    assert m.separation_steps == 0 and m.cone_violation_steps == 0
    assert m.min_cone_margin_N == pytest.approx(0.5 * 10.0 - 1.0)
    assert m.max_slip_m == pytest.approx(2e-5)  # the contact point's drift, not the tip's
    assert m.slip_distance_m == pytest.approx(4 * 1e-3 * 0.01)  # 4 rows of 1 mm/s, 10 ms


def test_separations_and_cone_violations_are_counted_per_row():
    recorder = record()
    recorder.normal_force[0, 1] = 0.0  # no push: separated
    recorder.contact_gap[1, 0] = 1.5 * SEPARATION_GAP  # the tip is off the surface
    recorder.tangential_force[2, 0] = 0.5 * 10.0 + 1e-3  # just outside mu * f_n
    recorder.tangential_force[2, 1] = 6.0  # the same row twice
    recorder.tangential_force[3, 1] = 0.5 * 10.0  # on the cone's edge: sliding, inside
    recorder.contact_drift[1, 1] = np.nan  # not touching: no contact point
    recorder.contact_drift[3, 0] = 3e-3
    recorder.slip_speed[1:3, 1] = 0.1
    m = compute_metrics(recorder.finish("iterative", 0.01))
    assert m.separation_steps == 2
    assert m.cone_violation_steps == 2  # row 2, and row 0: 1 N along with no normal force
    assert m.min_cone_margin_N == pytest.approx(-1.0)  # row 0: 0.5 * 0 - 1 = -1 N
    assert m.max_slip_m == pytest.approx(3e-3)
    assert m.slip_distance_m == pytest.approx((2 * 0.1 + 2 * 1e-3) * 0.01)


def test_cone_figures_follow_the_friction_coefficient():
    recorder = record()
    recorder.friction_coefficient = 0.05  # mu f_n = 0.5 N < 1 N on every row
    m = compute_metrics(recorder.finish("iterative", 0.01))
    assert m.cone_violation_steps == 4
    assert m.min_cone_margin_N == pytest.approx(-0.5)


@pytest.mark.parametrize("tolerance", [(-1.0, 0.0), (0.01,), (0.01, float("nan")), "tight"])
def test_a_bad_goal_tolerance_is_refused(tolerance):
    with pytest.raises(PlannerError, match="goal_tolerance must be"):
        compute_metrics(record().finish("iterative", 0.01), tolerance)
