# /// script
# dependencies = ["coop-hqp"]
# ///
"""A UR5 tool follows a circle at a fixed orientation; posture and damping take what is left."""

from __future__ import annotations

import argparse

import example_robot_data as erd
import numpy as np
import pinocchio as pin

import hqp

DT = 0.01  # [s]
START = np.array([0.0, -1.2, 1.5, -1.9, -1.57, 0.0])  # [rad] elbow up, tool pointing down
RADIUS = 0.12  # [m] of the circle
PERIOD = 4.0  # [s] per turn


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--headless", action="store_true", help="accepted; this one only prints")
    parser.add_argument("--steps", type=int, default=800, help="steps of the trajectory")
    parser.add_argument("--solver", default="proxsuite", help="hqp backend")
    args = parser.parse_args()

    model = erd.load("ur5").model
    configuration = hqp.Configuration(model, START, v=np.zeros(model.nv))
    start = configuration.get_transform_frame_to_world("tool0")
    centre = start.translation - np.array([RADIUS, 0.0, 0.0])

    limits = [hqp.ConfigurationLimits(model, DT), hqp.VelocityLimits(model),
              hqp.AccelerationLimits(model, DT, acceleration_limit=10.0)]  # [rad/s^2]
    tool = hqp.FrameTask(model, "tool0", gain=1.0 / DT)  # dead-beat [1/s]: one step to the target
    levels = [limits, [tool], [hqp.PostureTask(model, START, gain=0.5)], [hqp.DampingTask(model)]]

    errors = []
    for step in range(args.steps):
        angle = 2 * np.pi * step * DT / PERIOD
        point = centre + RADIUS * np.array([np.cos(angle), np.sin(angle), 0.0])
        tool.set_target(pin.SE3(start.rotation, point))
        result = hqp.solve_ik(configuration, levels, DT, solver=args.solver)
        hqp.integrate(configuration, result.velocity, DT)
        errors.append(np.linalg.norm(tool.compute_error(configuration)[:3]))
    settled = np.array(errors[len(errors) // 4:])
    print(f"after {args.steps} steps: tracking error median {1e6 * np.median(settled):.1f} um, "
          f"max {1e6 * settled.max():.1f} um once settled; levels met {result.met}")


if __name__ == "__main__":
    main()
