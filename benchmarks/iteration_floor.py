"""One Algorithm 2 iteration against the compiled work it cannot avoid, at the same states.

``python -m benchmarks.iteration_floor [--scenario NAME ...] [--iterations N] [--json PATH]``
(``NAME``: ``three_pa10``, ``two_panda``, ``six_pa10``; default ``three_pa10``).

For each scenario, in this run:

1. :class:`coop.IterativePlanner` runs (the grasp hold, then ``N`` iterations at most, the
   scenario's settings otherwise); the *iteration* is the median of the record's
   ``iteration_time`` (the whole iteration, bookkeeping and recording included).
2. At every recorded state ``(q_k, v_k)`` of that run, the *floor* is timed: the calls into
   compiled libraries that one iteration needs and that no Python-side change can remove,
   each once, on a fresh ``pin.Data`` and ``pin.GeometryData``:

   * ``pin.forwardKinematics(model, data, q, v, 0)``, ``pin.computeJointJacobians`` and
     ``pin.updateFramePlacements``: the kinematics, the world joint Jacobians and the frame
     placements every task and the contact drift read (one pass with ``v`` serves the
     planner and the dynamics);
   * ``pin.updateGeometryPlacements`` and ``pin.computeDistances``: the coal distances of
     *all* the system's collision pairs (the ones :func:`coop.build_system` keeps);
   * ``pin.crba(model, data, q)``: the joint-space inertia matrix (the dynamics need ``M``
     or ``M^-1``; the plant calls ``computeMinverse``, which costs more, so CRBA keeps the
     floor low);
   * ``pin.rnea(model, data, q, v, 0)``: the nonlinear effects ``h(q, v)``;
   * one ``daqp.solve`` with ``break_points`` on the planner's own stack at ``q_k``: each
     level's equality rows (``b <= A x <= b``) then its finite inequality rows, in priority
     order, assembled before the clock starts (the stacks are those of a replay of the
     planner at the recorded states, which reproduces its goal-rate limiter and waypoints).

   Not in the floor (so the ratio is, if anything, too high): the small dense linear
   algebra of the controllers and of Eq. 12's Schur solve, ``pin.integrate``, and any
   Python at all. The floor is a per-state sum; its median over the states is reported,
   and the median of each part.
3. The ratio *iteration / floor* (target <= 3 on three_pa10 and two_panda), of the wall-time
   medians; and the same ratio of CPU times (``time.thread_time``: the mean CPU time of an
   iteration, between consecutive progress calls, over the mean CPU time of the floor's
   pass over the states), which other jobs on a busy machine disturb less; with
   ``six_pa10`` in the run (three_pa10 is then added), the growth of the iteration from
   three_pa10 to six_pa10 (target <= 2.5), and of the floor, for comparison.

The machine is shared (2 cores): absolute times vary by tens of percent between runs; the
ratios are of one run.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import daqp
import numpy as np
import numpy.typing as npt
import pinocchio as pin

import coop
import hqp
from coop.planning.iterative import IterativePlanner
from coop.planning.settings import PlannerSettings
from coop.planning.stack import PlanningStack
from coop.planning.trajectory import STAGES
from coop.scenarios import six_pa10, three_pa10, two_panda

Array = npt.NDArray[np.float64]

SCENARIOS: dict[str, Callable[[], coop.Scenario]] = {
    "three_pa10": three_pa10,
    "two_panda": two_panda,
    "six_pa10": six_pa10,
}
TARGET_RATIO = 3.0
TARGET_GROWTH = 2.5
FLOOR_PARTS = ("kinematics", "distances", "crba", "rnea", "daqp")
_DAQP_INFINITY = 1e30
_DAQP_SETTINGS = {"primal_tol": 1e-9, "rho_soft": 1e-9}


class _DaqpProblem:
    """The stack as one native DAQP hierarchy, assembled once; :meth:`solve` is the call."""

    def __init__(self, stack: hqp.Stack) -> None:
        blocks, upper, lower, break_points = [], [], [], [0]
        for level in stack.levels:
            finite = np.isfinite(level.lower) | np.isfinite(level.upper)
            rows = np.concatenate([level.A, level.C[finite]])
            if not rows.shape[0]:
                continue
            blocks.append(rows)
            upper.extend([level.b, level.upper[finite]])
            lower.extend([level.b, level.lower[finite]])
            break_points.append(break_points[-1] + rows.shape[0])
        self.A = np.ascontiguousarray(np.concatenate(blocks))
        self.upper = np.clip(np.concatenate(upper), -_DAQP_INFINITY, _DAQP_INFINITY)
        self.lower = np.clip(np.concatenate(lower), -_DAQP_INFINITY, _DAQP_INFINITY)
        self.sense = np.zeros(self.upper.size, dtype=np.int32)
        self.break_points = np.asarray(break_points[1:], dtype=np.intc)

    def solve(self) -> tuple[Array | None, int]:
        """One ``daqp.solve``: its point and exit flag."""
        x, _, exitflag, _ = daqp.solve(
            None, None, self.A, self.upper, self.lower, self.sense,
            break_points=self.break_points, **_DAQP_SETTINGS,
        )
        return x, int(exitflag)


class _CapturingSolver:
    """A backend that records each stack it is given (as DAQP's problem), then solves it."""

    def __init__(self, solver: hqp.HierarchicalSolver) -> None:
        self.solver = solver
        self.supports_inequalities = solver.supports_inequalities
        self.problems: list[_DaqpProblem] = []
        self.solutions: list[Array] = []

    def reset(self) -> None:
        self.solver.reset()

    def solve(self, stack: hqp.Stack) -> hqp.Solution:
        self.problems.append(_DaqpProblem(stack))
        solution = self.solver.solve(stack)
        self.solutions.append(np.array(solution.x))
        return solution


def _replayed_stacks(
    scenario: coop.Scenario, settings: PlannerSettings, states: Array, velocities: Array
) -> _CapturingSolver:
    """The planner's stacks at the recorded states, by replaying its stack."""
    planning = PlanningStack(scenario, settings)
    capture = _CapturingSolver(planning.make_solver(settings.solver))
    configuration = scenario.system.configuration(states[0])
    for k, (q, v) in enumerate(zip(states, velocities, strict=True)):
        planning.arrived(q)  # the loop's test: advances the waypoint as the run did
        if k:
            configuration.update(q)
        planning.plan(configuration, capture, velocity=v)
    return capture


def _time_floor(
    system: coop.CooperativeSystem, q: Array, v: Array, problems: Sequence[_DaqpProblem]
) -> dict[str, Array]:
    """Each part of the floor at each state, in seconds (shape (K,) per part)."""
    model, geometry_model = system.model, system.collision_model
    data, geometry_data = model.createData(), pin.GeometryData(geometry_model)
    zero = np.zeros(model.nv)
    clock = time.perf_counter
    times = np.empty((len(problems), len(FLOOR_PARTS)))
    for k, problem in enumerate(problems):
        qk, vk = q[k], v[k]
        t0 = clock()
        pin.forwardKinematics(model, data, qk, vk, zero)
        pin.computeJointJacobians(model, data)
        pin.updateFramePlacements(model, data)
        t1 = clock()
        pin.updateGeometryPlacements(model, data, geometry_model, geometry_data)
        pin.computeDistances(geometry_model, geometry_data)
        t2 = clock()
        pin.crba(model, data, qk)
        t3 = clock()
        pin.rnea(model, data, qk, vk, zero)
        t4 = clock()
        problem.solve()
        t5 = clock()
        times[k] = (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4)
    return {part: times[:, j] for j, part in enumerate(FLOOR_PARTS)}


def measure(name: str, iterations: int, solver: str = "proxsuite") -> dict:
    """Run the planner on one scenario, then time the floor at its states.

    Args:
        name: A key of :data:`SCENARIOS`.
        iterations: Iteration budget of the run (the scenario's if it converges first).
        solver: hqp backend of the planner.

    Returns:
        The scenario's figures (milliseconds): the iteration's median and its stages, the
        floor's median and its parts, the ratio, and the DAQP call's agreement with the
        planner's solutions.
    """
    start = time.perf_counter()
    scenario = SCENARIOS[name]()
    setup_s = time.perf_counter() - start
    planner = IterativePlanner(scenario, PlannerSettings(solver=solver,
                                                         max_iterations=iterations))
    cpu_marks: list[float] = []
    trajectory = planner.run(progress=lambda *_: cpu_marks.append(time.thread_time()))
    count = trajectory.iterations
    if count == 0:
        raise SystemExit(f"iteration_floor: {name}: the planner ran no iteration")
    iteration = trajectory.iteration_time[:count]
    stages = trajectory.timings[:count]
    states_q, states_v = trajectory.q[:count], trajectory.v[:count]
    capture = _replayed_stacks(scenario, planner.settings, states_q, states_v)
    cpu_start = time.thread_time()
    floor = _time_floor(scenario.system, states_q, states_v, capture.problems)
    floor_cpu_ms = 1e3 * (time.thread_time() - cpu_start) / count
    iteration_cpu_ms = (
        1e3 * (cpu_marks[-1] - cpu_marks[0]) / (count - 1) if count > 1 else float("nan")
    )
    total = sum(floor.values())
    daqp_points = [problem.solve() for problem in capture.problems]
    flags = [flag for _, flag in daqp_points]
    differences = [
        float(np.abs(x - reference).max())
        for (x, flag), reference in zip(daqp_points, capture.solutions, strict=True)
        if x is not None and flag >= 0
    ]
    iteration_ms = 1e3 * float(np.median(iteration))
    floor_ms = 1e3 * float(np.median(total))
    system = scenario.system
    return {
        "scenario": name,
        "nv": system.nv,
        "arms": len(system.arms),
        "collision_pairs": len(system.collision_model.collisionPairs),
        "contact_rows": system.n_contact_rows,
        "setup_s": setup_s,
        "iterations": count,
        "converged": bool(trajectory.extras["converged"]),
        "iteration_median_ms": iteration_ms,
        "iteration_p90_ms": 1e3 * float(np.percentile(iteration, 90)),
        "stage_median_ms": {
            stage: 1e3 * float(np.median(stages[:, j])) for j, stage in enumerate(STAGES)
        },
        "floor_median_ms": floor_ms,
        "floor_part_median_ms": {
            part: 1e3 * float(np.median(times)) for part, times in floor.items()
        },
        "ratio": iteration_ms / floor_ms,
        "iteration_cpu_mean_ms": iteration_cpu_ms,
        "floor_cpu_mean_ms": floor_cpu_ms,
        "cpu_ratio": iteration_cpu_ms / floor_cpu_ms,
        "daqp_exit_flags": sorted(set(flags)),
        "daqp_max_abs_difference_to_planner": max(differences) if differences else None,
    }


def _print_scenario(result: dict) -> None:
    print(f"\n{result['scenario']}: nv = {result['nv']}, {result['arms']} arms, "
          f"{result['collision_pairs']} collision pairs, {result['contact_rows']} contact rows;"
          f" {result['iterations']} iterations (converged: {result['converged']})")
    print(f"  {'median iteration [ms]':<40}{result['iteration_median_ms']:>10.3f}"
          f"   (p90 {result['iteration_p90_ms']:.3f})")
    for stage, value in result["stage_median_ms"].items():
        print(f"    {'stage ' + stage:<38}{value:>10.3f}")
    print(f"  {'median compiled floor [ms]':<40}{result['floor_median_ms']:>10.3f}")
    for part, value in result["floor_part_median_ms"].items():
        print(f"    {'part ' + part:<38}{value:>10.3f}")
    verdict = "met" if result["ratio"] <= TARGET_RATIO else "not met"
    print(f"  {'ratio iteration / floor':<40}{result['ratio']:>10.2f}"
          f"   (target <= {TARGET_RATIO:g}: {verdict})")
    print(f"  {'CPU time: iteration, floor [ms] (means)':<40}"
          f"{result['iteration_cpu_mean_ms']:>10.3f}{result['floor_cpu_mean_ms']:>10.3f}"
          f"   ratio {result['cpu_ratio']:.2f}")
    difference = result["daqp_max_abs_difference_to_planner"]
    print(f"  DAQP exit flags {result['daqp_exit_flags']}; max |x_daqp - x_planner| = "
          f"{'n/a' if difference is None else f'{difference:.2e}'}")


def growth(results: dict[str, dict]) -> dict | None:
    """three_pa10 -> six_pa10: the iteration's and the floor's growth, if both ran."""
    if not {"three_pa10", "six_pa10"} <= results.keys():
        return None
    three, six = results["three_pa10"], results["six_pa10"]
    return {
        "iteration": six["iteration_median_ms"] / three["iteration_median_ms"],
        "floor": six["floor_median_ms"] / three["floor_median_ms"],
        "iteration_cpu": six["iteration_cpu_mean_ms"] / three["iteration_cpu_mean_ms"],
        "stages": {
            stage: six["stage_median_ms"][stage] / three["stage_median_ms"][stage]
            for stage in STAGES
        },
        "target": TARGET_GROWTH,
    }


def main(argv: Sequence[str] | None = None) -> dict:
    """Measure, print the tables, write ``--json``."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", nargs="+", default=["three_pa10"],
                        choices=sorted(SCENARIOS), help="scenarios (six_pa10 adds three_pa10)")
    parser.add_argument("--iterations", type=int, default=1000,
                        help="iteration budget per scenario (default 1000)")
    parser.add_argument("--solver", default="proxsuite", help="hqp backend of the planner")
    parser.add_argument("--json", type=Path, help="write the figures to this file")
    args = parser.parse_args(argv)
    if args.iterations < 1:
        parser.error("--iterations must be >= 1")
    if args.solver not in hqp.available_solvers():
        parser.error(f"unknown solver {args.solver!r}; available: {hqp.available_solvers()}")
    if args.json is not None and not args.json.parent.is_dir():
        parser.error(f"--json: directory {args.json.parent} does not exist")
    names = list(dict.fromkeys(args.scenario))
    if "six_pa10" in names and "three_pa10" not in names:
        names.insert(0, "three_pa10")
    print(f"iteration_floor: {', '.join(names)}; up to {args.iterations} iterations each, "
          f"solver {args.solver}; one run on a shared 2-core machine")
    results = {name: measure(name, args.iterations, args.solver) for name in names}
    for result in results.values():
        _print_scenario(result)
    grown = growth(results)
    if grown is not None:
        verdict = "met" if grown["iteration"] <= TARGET_GROWTH else "not met"
        print(f"\nthree_pa10 -> six_pa10: iteration x{grown['iteration']:.2f} (target <= "
              f"{TARGET_GROWTH:g}: {verdict}), CPU time x{grown['iteration_cpu']:.2f}, "
              f"floor x{grown['floor']:.2f}; stages "
              + ", ".join(f"{s} x{g:.2f}" for s, g in grown["stages"].items()))
    report = {
        "machine": {
            "note": "2-core machine shared with other jobs; one run, ratios side by side",
            "python": platform.python_version(),
            "processor": platform.processor() or platform.machine(),
        },
        "floor_definition": __doc__,
        "target_ratio": TARGET_RATIO,
        "scenarios": results,
        "growth_three_to_six_pa10": grown,
    }
    if args.json is not None:
        args.json.write_text(json.dumps(report, indent=2) + "\n")
        print(f"wrote {args.json}")
    return report


if __name__ == "__main__":
    main(sys.argv[1:])
