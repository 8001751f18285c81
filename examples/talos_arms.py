# /// script
# dependencies = ["coop-hqp"]
# ///
"""Talos reaches with both hands, feet fixed, its centre of mass and posture below."""

from __future__ import annotations

import argparse

import example_robot_data as erd
import numpy as np
import pinocchio as pin

import hqp

DT = 0.01  # [s]
HANDS = ("gripper_left_base_link", "gripper_right_base_link")
FEET = ("left_sole_link", "right_sole_link")
REACH = (np.array([0.25, 0.05, 0.15]), np.array([0.25, -0.05, -0.05]))  # [m] from each hand


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--headless", action="store_true", help="accepted; this one only prints")
    parser.add_argument("--steps", type=int, default=300, help="IK steps")
    parser.add_argument("--solver", default="proxsuite", help="hqp backend")
    args = parser.parse_args()

    robot = erd.load("talos")  # 32 actuated joints on a free-flying base (nv = 38)
    model = robot.model
    configuration = hqp.Configuration(model, robot.q0)  # half-sitting
    feet = [hqp.FrameTask(model, foot, gain=1.0 / DT) for foot in FEET]
    hands = [hqp.FrameTask(model, hand, gain=2.0) for hand in HANDS]  # [1/s]
    for task in feet + hands:
        task.set_target_from_configuration(configuration)
    for hand, offset in zip(hands, REACH, strict=True):
        here = hand.transform_target_to_world
        hand.set_target(pin.SE3(here.rotation, here.translation + offset))
    # Keep the centre of mass over the feet (x, y); its height is free.
    com = hqp.ComTask(model, gain=2.0, mask=(True, True, False))
    com.set_target_from_configuration(configuration)
    levels = [
        [hqp.ConfigurationLimits(model, DT), hqp.VelocityLimits(model)],
        feet,
        hands,
        [com],
        [hqp.PostureTask(model, robot.q0, gain=1.0)],
    ]
    feet_drift = 0.0
    for _ in range(args.steps):
        result = hqp.solve_ik(configuration, levels, DT, solver=args.solver)
        hqp.integrate(configuration, result.velocity, DT)
        feet_drift = max(feet_drift, *(float(np.linalg.norm(f.compute_error(configuration)))
                                       for f in feet))
    hand_errors = [1e3 * np.linalg.norm(h.compute_error(configuration)[:3]) for h in hands]
    print(f"after {args.steps} steps: hands {hand_errors[0]:.2f} mm and {hand_errors[1]:.2f} mm "
          f"from their targets; feet moved at most {feet_drift:.1e} (m, rad); centre of mass "
          f"{1e3 * np.linalg.norm(com.compute_error(configuration)):.2f} mm off in x-y; "
          f"levels met {result.met}")


if __name__ == "__main__":
    main()
