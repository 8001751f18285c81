"""PlanningStack.arrived through ObjectPoses against advance_waypoint and pose_error; the
recorder's object error reusing the arrival test's only at the same coordinates."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

import coop
from coop.model.poses import ObjectPoses


def reference_arrived(planning, q):
    """The arrival test as it was written: advance_waypoint, then pose_error to the goal."""
    scenario = planning.scenario
    pose = scenario.system.object_placement(q)
    if not planning.advance_waypoint(pose):
        return False
    position, rotation = coop.pose_error(pose, scenario.object_goal)
    return position <= scenario.goal_tolerance[0] and rotation <= scenario.goal_tolerance[1]


@pytest.mark.parametrize("name", ["three_pa10", "two_panda"])
def test_arrived_is_advance_waypoint_and_pose_error(name, request):
    """Along a path from the start through the via points to the goal (and back), arrived
    moves the waypoint and answers as the reference does, step for step."""
    scenario = request.getfixturevalue(name)
    system = scenario.system
    settings = coop.PlannerSettings().resolved(scenario)
    fast, slow = coop.PlanningStack(scenario, settings), coop.PlanningStack(scenario, settings)
    start = system.object_placement(scenario.q0)
    path = [start, *scenario.waypoints, scenario.object_goal, start]
    rng = np.random.default_rng(1)
    answers = []
    for before, after in zip(path, path[1:], strict=False):
        for s in np.linspace(0.0, 1.0, 25):
            pose = pin.SE3.Interpolate(before, after, s)
            pose.translation = pose.translation + rng.normal(scale=1e-3, size=3)
            q = system.with_object_placement(scenario.q0, pose)
            answer = fast.arrived(q)
            assert answer == reference_arrived(slow, q)
            assert fast.waypoint == slow.waypoint
            np.testing.assert_array_equal(
                fast.goal.transform_target_to_world.translation,
                slow.goal.transform_target_to_world.translation,
            )
            answers.append(answer)
    assert any(answers) and not all(answers)


def test_object_poses_recompute_for_other_coordinates(three_pa10):
    """The kept placement and errors serve the same coordinates only: a change of one bit, in
    a new array or the same one changed in place, is computed anew (pose_error's numbers)."""
    system = three_pa10.system
    goal = three_pa10.object_goal
    poses = ObjectPoses(system.object_q, (goal,))
    rng = np.random.default_rng(2)
    q = pin.integrate(system.model, three_pa10.q0, rng.normal(scale=0.3, size=system.nv))
    first = poses.error(q, 0)
    assert first == coop.pose_error(system.object_placement(q), goal)
    assert poses.error(q.copy(), 0) == first
    x = system.object_q[0]
    for change in (np.nextafter(q[x], np.inf), q[x] + 1e-6):
        moved = q.copy()
        moved[x] = change
        expected = coop.pose_error(system.object_placement(moved), goal)
        assert poses.error(moved, 0) == expected
        assert poses.error(q, 0) == first
        q[x], old = change, q[x]  # in place: the same array, other coordinates
        assert poses.error(q, 0) == expected
        q[x] = old
    assert expected != first


def test_the_recorders_object_error_is_computed_anew_after_the_arrival_test(three_pa10):
    """The monitor shares the planner's ObjectPoses: after arrived(q1) its object error at
    q1 is the kept one, at any other q its own, each pose_error's."""
    system = three_pa10.system
    settings = coop.PlannerSettings().resolved(three_pa10)
    planning = coop.PlanningStack(three_pa10, settings)
    monitor = coop.PlantMonitor(three_pa10, planning)
    assert monitor._poses is planning.object_poses()
    rng = np.random.default_rng(3)
    for _ in range(10):
        q1 = pin.integrate(system.model, three_pa10.q0, rng.normal(scale=0.3, size=system.nv))
        q2 = q1.copy()
        q2[system.object_q[1]] += 1e-7
        planning.arrived(q1)
        for q in (q2, q1, q2):
            expected = coop.pose_error(system.object_placement(q), three_pa10.object_goal)
            assert monitor.object_error(q) == expected
    other = coop.PlantMonitor(three_pa10, coop.PlanningStack(coop.three_pa10(), settings))
    assert other._poses is not None and other._poses.targets == (three_pa10.object_goal,)
