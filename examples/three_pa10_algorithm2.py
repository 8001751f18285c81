# /// script
# dependencies = ["coop-hqp"]
# ///
"""Algorithm 2 on the paper's experiment: three PA10 arms pull a box out from under a shelf."""

from __future__ import annotations

import argparse

import numpy as np

import coop


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--headless", action="store_true", help="no animation file")
    parser.add_argument("--steps", type=int, default=None, help="iteration budget")
    parser.add_argument("--solver", default="proxsuite", help="hqp backend of the stack")
    parser.add_argument("--html", default="three_pa10.html", help="animation file")
    args = parser.parse_args()

    scenario = coop.three_pa10()
    print(scenario.description)
    settings = coop.PlannerSettings(solver=args.solver, max_iterations=args.steps)
    run = coop.IterativePlanner(scenario, settings).run()
    metrics = coop.compute_metrics(run)
    print(f"converged: {metrics.converged} after {metrics.iterations} iterations "
          f"({1e3 * run.dt:.0f} ms each in simulated time)")
    print(f"final error {1e3 * metrics.final_position_error_m:.1f} mm, "
          f"{np.rad2deg(metrics.final_orientation_error_rad):.2f} deg; "
          f"closest pair {1e3 * metrics.min_pair_distance_m:.1f} mm; "
          f"contact-loss steps {metrics.contact_loss_steps}; "
          f"{metrics.ms_per_iteration:.3f} ms per iteration (median)")
    if not args.headless:
        path = coop.write_html_animation(scenario, {"iterative": run}, args.html)
        print(f"animation: {path}")


if __name__ == "__main__":
    main()
