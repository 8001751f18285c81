"""Cost per control step of both controllers and of one dynamics step, on three_pa10.

The controllers are the model-free law (Eq. 13) and the computed-torque baseline; the
dynamics step solves Eq. 12.

The three arms hold the box still (the closed loop of tests/test_controller_scenarios.py:
force reference = squeeze + load share at the measured configuration), so every timed call
sees a new state. Each step times, on the same inputs: the three force-motion controllers
(``step_in_system``, whose torques drive the plant; compiled), the same three on the numpy
reference path (timed only; the ratio of the two medians is printed), the three
computed-torque controllers (timed only), and ``Simulator.step`` with semi-implicit Euler
(the plant), the same step
given the caller's ``J_Phi`` at ``q`` (what ``coop.ClosedLoop`` does with the planner's
contact rows; the result is the same) and with RK4 (timed only). Medians and 90th
percentiles are over the steps, single thread; the machine is shared, so expect +-30 %.
Inside the planner loop every stage costs more than here (the stack build and the HQP evict
the caches between control steps; the first arm's controller pays most of it). Run
``python -m benchmarks.controller_cost [--steps N] [--json PATH]``.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Sequence

import numpy as np

import coop
from benchmarks._cli import Parser, output_file, run_main, write_outputs, write_text

STAGES = {
    "force_motion_arm": "force-motion controller (Eq. 13), one arm",
    "force_motion_3_arms": "force-motion controllers, three arms",
    "force_motion_3_arms_reference": "the same, the numpy reference path",
    "computed_torque_arm": "computed-torque baseline, one arm",
    "computed_torque_3_arms": "computed-torque baselines, three arms",
    "dynamics_step_euler": "dynamics step, semi-implicit Euler (1 solve)",
    "dynamics_step_euler_given_jacobian": "the same, given the caller's J_Phi",
    "dynamics_step_rk4": "dynamics step, RK4 (4 solves)",
}


def measure(steps: int = 2000) -> dict[str, object]:
    """Run the holding loop for ``steps`` steps and time each stage.

    Args:
        steps: Number of control steps (at the scenario's dt).

    Returns:
        ``{"scenario", "steps", "dt_s", "median_us": {stage: ...}, "p90_us": {...}}``.
    """
    scenario = coop.three_pa10()
    system = scenario.system
    dt = scenario.dt
    plant = coop.Simulator.for_system(system)
    rk4 = coop.Simulator.for_system(system, integrator="rk4")
    gains = scenario.controller_gains
    model_free = [coop.ForceMotionController.for_arm(system, k, gains) for k in range(3)]
    # The same law on the numpy reference path (ArmChannel.read + fused_step), which the
    # compiled one equals bit for bit: the same inputs give it the same states.
    reference = [coop.ForceMotionController.for_arm(system, k, gains) for k in range(3)]
    for controller in reference:
        controller._compiled = None
    baseline = [coop.ComputedTorqueController.for_arm(system, k) for k in range(3)]
    q, v = scenario.q0.copy(), np.zeros(system.nv)
    lam = np.zeros(system.n_contact_rows)
    v_d = np.zeros(system.nv)
    configuration = system.configuration(q, v, geometry=False)
    samples: dict[str, list[float]] = {name: [] for name in STAGES}
    clock = time.perf_counter
    for k in range(steps):
        configuration.update(q, v)
        J = system.contact_jacobian(configuration)
        lam_d = coop.internal_contact_forces(system, configuration, scenario.contact_force)
        lam_d = lam_d + coop.load_contact_forces(system, configuration)
        tau = np.zeros(system.nv)
        arm_times = []
        for controller in model_free:
            start = clock()
            command = controller.step_in_system(q, v, lam, scenario.q0, v_d, lam_d, J, dt)
            arm_times.append(clock() - start)
            tau[controller.channel.v_indices] = command.tau
        samples["force_motion_arm"].extend(arm_times)
        samples["force_motion_3_arms"].append(sum(arm_times))
        start = clock()
        for controller in reference:
            controller.step_in_system(q, v, lam, scenario.q0, v_d, lam_d, J, dt)
        samples["force_motion_3_arms_reference"].append(clock() - start)
        arm_times = []
        for controller in baseline:
            start = clock()
            controller.step_in_system(q, v, lam, scenario.q0, v_d, lam_d, J, dt)
            arm_times.append(clock() - start)
        samples["computed_torque_arm"].extend(arm_times)
        samples["computed_torque_3_arms"].append(sum(arm_times))
        start = clock()
        rk4.step(q, v, tau, dt)
        samples["dynamics_step_rk4"].append(clock() - start)
        # Both Euler variants (the same step), in alternating order: neither always runs
        # second, on warm caches.
        for given in (False, True) if k % 2 else (True, False):
            start = clock()
            if given:
                plant.step(q, v, tau, dt, contact_jacobian=J)
                samples["dynamics_step_euler_given_jacobian"].append(clock() - start)
            else:
                step = plant.step(q, v, tau, dt)
                samples["dynamics_step_euler"].append(clock() - start)
        q, v, lam = step.q, step.v, step.lam
    median = {k: 1e6 * float(np.median(s)) for k, s in samples.items()}
    return {
        "scenario": "three_pa10",
        "steps": steps,
        "dt_s": dt,
        "median_us": median,
        "p90_us": {k: 1e6 * float(np.percentile(s, 90)) for k, s in samples.items()},
        "force_motion_ratio": median["force_motion_3_arms"]
        / median["force_motion_3_arms_reference"],
    }


def main(argv: Sequence[str] | None = None) -> dict:
    """Print the table (and write ``--json PATH``); the results."""
    parser = Parser(prog="controller_cost", description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000, help="control steps to time")
    parser.add_argument("--json", type=output_file, default=None, help="write the results here")
    arguments = parser.parse_args(argv)
    if arguments.steps < 1:
        parser.error("--steps must be >= 1")
    results = measure(arguments.steps)
    print(f"three_pa10 (nv = 27, 3 point contacts), {arguments.steps} steps, one thread")
    print(f"{'stage':<48} {'median [us]':>12} {'p90 [us]':>10}")
    for key, label in STAGES.items():
        print(f"{label:<48} {results['median_us'][key]:>12.1f} {results['p90_us'][key]:>10.1f}")
    ratio = results["force_motion_ratio"]
    print(f"force-motion controllers, compiled / reference (medians, same run): {ratio:.2f}")
    if arguments.json is not None:
        text = json.dumps(results, indent=2) + "\n"
        if not write_outputs(parser.prog, [("--json", lambda: write_text(arguments.json, text))]):
            raise SystemExit(2)
    return results


if __name__ == "__main__":
    sys.exit(run_main("controller_cost", main, sys.argv[1:]))
