# /// script
# dependencies = ["coop-hqp"]
# ///
"""A cooperative system of your own: two PA10 arms carry a box past a post.

Everything a planner needs from the public API: the arms (``coop.pa10_arm``), the object
(``coop.ObjectSpec``), the contacts (``coop.ContactSpec``) and the obstacles
(``coop.ObstacleSpec``) go into ``coop.build_system``; ``coop.make_scenario`` adds the goal,
searches a start that closes every contact and computes the desired forces; Algorithm 2
(``coop.IterativePlanner``) carries the box there.
"""

from __future__ import annotations

import argparse

import coal
import numpy as np
import pinocchio as pin

import coop

BOX = (0.30, 0.30, 0.30)  # full sides [m]
START = np.array([0.0, 0.0, 0.50])  # box centre at the start [m]
GOAL = pin.SE3(pin.utils.rotate("z", np.deg2rad(20.0)), np.array([0.0, 0.12, 0.62]))


def build() -> coop.CooperativeSystem:
    """The system: two PA10s, the box, two rigid grasps and a post.

    The arms stand 0.9 m out on either side of the box, facing it, and grasp its +x and -x
    faces; the post stands beside the box's path to the goal.
    """
    arms = [
        coop.pa10_arm(pin.SE3(pin.utils.rotate("z", np.pi), np.array([0.9, 0.0, 0.0])),
                      q_ref=coop.pa10_planar_posture(0.9 - BOX[0] / 2, START[2])),
        coop.pa10_arm(pin.SE3(np.eye(3), np.array([-0.9, 0.0, 0.0])),
                      q_ref=coop.pa10_planar_posture(0.9 - BOX[0] / 2, START[2])),
    ]
    box = coop.ObjectSpec("box", BOX, mass=2.0, placement=pin.SE3(np.eye(3), START))
    contacts = [
        coop.ContactSpec(arm=0, point=[BOX[0] / 2, 0.0, 0.0], kind="rigid"),
        coop.ContactSpec(arm=1, point=[-BOX[0] / 2, 0.0, 0.0], kind="rigid"),
    ]
    post_axis = pin.SE3(np.eye(3), np.array([0.0, 0.35, 0.5]))  # a vertical pole, r = 4 cm
    post = coop.ObstacleSpec(coal.Cylinder(0.04, 1.0), post_axis)
    return coop.build_system(arms, box, contacts, [post])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--headless", action="store_true", help="no animation file")
    parser.add_argument("--steps", type=int, default=None, help="iteration budget")
    parser.add_argument("--html", default="custom_system.html", help="animation file")
    args = parser.parse_args()

    system = build()
    scenario = coop.make_scenario(system, GOAL, contact_force=5.0, name="two_pa10_box")
    print(f"{len(system.arms)} arms, nv = {system.nv}, {system.n_contact_rows} contact rows, "
          f"{len(system.collision_model.collisionPairs)} collision pairs")
    settings = coop.PlannerSettings(max_iterations=args.steps)
    run = coop.IterativePlanner(scenario, settings).run()
    metrics = coop.compute_metrics(run)
    print(f"{run.status} after {metrics.iterations} iterations: "
          f"{1e3 * metrics.final_position_error_m:.1f} mm, "
          f"{np.rad2deg(metrics.final_orientation_error_rad):.2f} deg from the goal; "
          f"closest pair {1e3 * metrics.min_pair_distance_m:.1f} mm; "
          f"contact-loss steps {metrics.contact_loss_steps}")
    if not args.headless:
        path = coop.write_html_animation(scenario, {"iterative": run}, args.html)
        print(f"animation: {path}")


if __name__ == "__main__":
    main()
