# /// script
# dependencies = ["coop-hqp"]
# ///
"""One PA10 reaching past an obstacle with hqp's robot tasks, strict priorities, no coop.

The stack, in decreasing priority: joint limits (position limits as velocity bounds),
collision avoidance (velocity dampers between the arm's links and a box), the tip's frame
goal, and a posture below everything. Each step updates the configuration, builds the stack
from the tasks and solves it with a warm-started backend, then integrates on the manifold.
"""

from __future__ import annotations

import argparse

import coal
import numpy as np
import pinocchio as pin

import coop
import hqp


def arm_with_obstacle() -> tuple[pin.Model, pin.GeometryModel, list[tuple[str, str]]]:
    """The packaged PA10, a 20 cm box in front of it, and the link-box pairs."""
    model, geometry = coop.load_pa10()
    box = pin.GeometryObject(
        "box", 0, pin.SE3(np.eye(3), np.array([0.45, 0.12, 0.65])), coal.Box(0.2, 0.2, 0.2)
    )
    box_id = geometry.addGeometryObject(box)
    links = [k for k, g in enumerate(geometry.geometryObjects) if g.parentJoint > 1]
    for link in links:  # only the pairs the task watches are computed
        geometry.addCollisionPair(pin.CollisionPair(link, box_id))
    names = [g.name for g in geometry.geometryObjects]
    return model, geometry, [(names[link], "box") for link in links]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--headless", action="store_true", help="print only (no viewer exists)")
    parser.add_argument("--steps", type=int, default=1500, help="control steps")
    parser.add_argument("--solver", default="proxsuite", help="hqp backend")
    args = parser.parse_args()

    dt = 0.01  # [s]
    model, geometry, pairs = arm_with_obstacle()
    q = coop.pa10_planar_posture(0.5, 0.3)  # tip 0.5 m out, 0.3 m up: below the box
    configuration = hqp.Configuration(model, q, geometry_model=geometry)
    # Above the box, beside it: the straight path grazes it.
    target = pin.SE3(pin.utils.rotate("y", np.pi / 2), np.array([0.45, 0.0, 0.95]))
    levels = [
        hqp.JointLimits(model, dt),
        hqp.CollisionAvoidance(
            model, geometry, pairs, safety_distance=0.03, influence_distance=0.15,
            damper_gain=0.5,
        ),
        hqp.FrameTask(model, "tip", target, gain=1.0),
        hqp.PostureTask(model, q, gain=0.1),
    ]
    solver = hqp.make_solver(args.solver)
    closest, steps = np.inf, 0
    while steps < args.steps:
        steps += 1
        stack = hqp.build_stack(configuration, levels)
        v = solver.solve(stack).x
        configuration.integrate_inplace(v, dt)
        closest = min(closest, float(configuration.distances.min()))
        error = levels[2].compute_error(configuration)
        if np.linalg.norm(error[:3]) < 1e-3 and np.linalg.norm(error[3:]) < np.deg2rad(1):
            break
    print(f"after {steps} steps of {1e3 * dt:.0f} ms: tip error "
          f"{1e3 * np.linalg.norm(error[:3]):.2f} mm, {np.rad2deg(np.linalg.norm(error[3:])):.2f}"
          f" deg; closest link-box distance {1e3 * closest:.1f} mm (safety 30 mm)")


if __name__ == "__main__":
    main()
