# /// script
# dependencies = ["coop-hqp"]
# ///
"""Two Pandas hold their hands' relative pose (a carried bar) while the first hand moves."""

from __future__ import annotations

import argparse

import example_robot_data as erd
import numpy as np
import pinocchio as pin

import hqp

DT = 0.01  # [s]
READY = np.array([0.0, -0.785398, 0.0, -2.356194, 0.0, 1.570796, 0.785398])  # [rad]
SPACING = 0.8  # [m] between the two bases, along y


def two_pandas() -> pin.Model:
    """Two 7-dof Pandas (fingers locked), ``left/`` at y = +SPACING/2 and ``right/`` at -."""
    robot = erd.load("panda")
    fingers = [robot.model.getJointId(f"panda_finger_joint{k}") for k in (1, 2)]
    arm = pin.buildReducedModel(robot.model, fingers, robot.q0)
    model = pin.Model()
    for prefix, y in (("left/", SPACING / 2), ("right/", -SPACING / 2)):
        renamed = pin.Model(arm)
        for i in range(1, renamed.njoints):
            renamed.names[i] = prefix + renamed.names[i]
        for i in range(1, renamed.nframes):
            renamed.frames[i].name = prefix + renamed.frames[i].name  # slices are copies
        model = pin.appendModel(model, renamed, 0, pin.SE3(np.eye(3), np.array([0.0, y, 0.0])))
    return model


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--headless", action="store_true", help="accepted; this one only prints")
    parser.add_argument("--steps", type=int, default=400, help="IK steps")
    parser.add_argument("--solver", default="proxsuite", help="hqp backend")
    args = parser.parse_args()

    model = two_pandas()
    configuration = hqp.Configuration(model, np.concatenate([READY, READY]))
    # dead-beat gain [1/s]: what one step's linearisation misses is corrected at the next
    hold = hqp.RelativeFrameTask(model, "right/panda_hand_tcp", "left/panda_hand_tcp",
                                 gain=1.0 / DT)
    hold.set_target_from_configuration(configuration)  # the bar between the hands
    lead = hqp.FrameTask(model, "left/panda_hand_tcp", gain=3.0)  # [1/s]
    start = configuration.get_transform_frame_to_world("left/panda_hand_tcp")
    other_start = configuration.get_transform_frame_to_world("right/panda_hand_tcp").translation
    lead.set_target(pin.SE3(start.rotation @ pin.utils.rotate("x", 0.3),
                            start.translation + np.array([0.1, -0.15, 0.15])))
    levels = [
        [hqp.ConfigurationLimits(model, DT), hqp.VelocityLimits(model)],
        [hold],  # the relative pose first: the lead hand moves only as the other can follow
        [lead],
        [hqp.PostureTask(model, configuration.q)],
    ]
    worst = 0.0
    for _ in range(args.steps):
        result = hqp.solve_ik(configuration, levels, DT, solver=args.solver)
        hqp.integrate(configuration, result.velocity, DT)
        worst = max(worst, float(np.linalg.norm(hold.compute_error(configuration))))
    error = lead.compute_error(configuration)
    moved = configuration.get_transform_frame_to_world("right/panda_hand_tcp")
    print(f"after {args.steps} steps: lead hand {1e3 * np.linalg.norm(error[:3]):.3f} mm, "
          f"{np.rad2deg(np.linalg.norm(error[3:])):.3f} deg from its target; relative pose "
          f"error at most {worst:.2e} (m, rad); the other hand moved "
          f"{1e3 * np.linalg.norm(moved.translation - other_start):.0f} mm with it")


if __name__ == "__main__":
    main()
