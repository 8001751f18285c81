# /// script
# dependencies = ["coop-hqp"]
# ///
"""A Panda reaches three targets around a ball with strict priorities: limits and barrier first."""

from __future__ import annotations

import argparse

import coal
import example_robot_data as erd
import numpy as np
import pinocchio as pin

import hqp

DT = 0.01  # [s]
READY = np.array([0.0, -0.785398, 0.0, -2.356194, 0.0, 1.570796, 0.785398])  # [rad]
BALL = np.array([0.45, 0.0, 0.45])  # [m] centre of the obstacle, between the arm and its goals
BALL_RADIUS = 0.08  # [m]
SAFETY_DISTANCE = 0.02  # [m]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--headless", action="store_true", help="accepted; this one only prints")
    parser.add_argument("--steps", type=int, default=300, help="steps per target")
    parser.add_argument("--solver", default="proxsuite", help="hqp backend")
    args = parser.parse_args()

    robot = erd.load("panda")
    fingers = [robot.model.getJointId(f"panda_finger_joint{k}") for k in (1, 2)]
    model, geometry = pin.buildReducedModel(robot.model, robot.collision_model, fingers, robot.q0)
    # The built-in meshes have 44 self-pairs; compute only the ball against the forearm and hand.
    geometry.removeAllCollisionPairs()
    pairs = hqp.add_obstacle(
        geometry, "ball", coal.Sphere(BALL_RADIUS), pin.SE3(np.eye(3), BALL),
        collide_with=["panda_link5_0", "panda_link6_0", "panda_link7_0", "panda_hand_0"],
    )
    configuration = hqp.Configuration(model, READY, geometry_model=geometry, collision_pairs=pairs)

    limits = [
        hqp.ConfigurationLimits(model, DT, gain=0.5),
        hqp.VelocityLimits(model),  # the URDF's [rad/s]
        barrier := hqp.CollisionBarrier(model, geometry, pairs=pairs,
                                        safety_distance=SAFETY_DISTANCE, gain=5.0),
    ]
    goal = hqp.FrameTask(model, "panda_hand_tcp", gain=5.0)  # [1/s]
    posture = hqp.PostureTask(model, READY, gain=1.0)
    levels = [limits, [goal], [posture]]

    start = configuration.get_transform_frame_to_world("panda_hand_tcp")
    targets = [
        pin.SE3(start.rotation, np.array([0.55, 0.25, 0.35])),
        pin.SE3(start.rotation, np.array([0.55, -0.25, 0.35])),  # across, past the ball
        pin.SE3(start.rotation @ pin.utils.rotate("z", 0.6), np.array([0.35, 0.0, 0.65])),
    ]
    closest = np.inf
    for k, target in enumerate(targets):
        goal.set_target(target)
        steps = 0
        while steps < args.steps:
            steps += 1
            result = hqp.solve_ik(configuration, levels, DT, solver=args.solver)
            hqp.integrate(configuration, result.velocity, DT)
            closest = min(closest, float(barrier.compute_value(configuration).min()))
            error = goal.compute_error(configuration)
            if np.linalg.norm(error[:3]) < 1e-3 and np.linalg.norm(error[3:]) < np.deg2rad(1.0):
                break
        print(f"target {k}: {1e3 * np.linalg.norm(error[:3]):7.3f} mm, "
              f"{np.rad2deg(np.linalg.norm(error[3:])):6.3f} deg after {steps} steps; "
              f"levels met {result.met}")
    print(f"closest approach to the ball {1e3 * closest:.1f} mm "
          f"(safety distance {1e3 * SAFETY_DISTANCE:.0f} mm); "
          f"joints within limits: {bool(_within(model, configuration.q))}")


def _within(model: pin.Model, q: np.ndarray) -> bool:
    return bool(((q >= model.lowerPositionLimit) & (q <= model.upperPositionLimit)).all())


if __name__ == "__main__":
    main()
