"""Panda differential IK per step: hqp against pink's ``solve_ik``, same tasks, same states.

``python -m benchmarks.ik_speed [--json PATH] [--steps N] [--repeats R] [--pink-solver NAME]``

The problem of issue 11: a 7-dof Panda (example_robot_data, fingers locked),
joint limits > frame goal > posture, ``dt = 10 ms``.

* hqp: ``hqp.solve_ik(configuration, [[ConfigurationLimits, VelocityLimits],
  [FrameTask], [PostureTask]], dt, solver=...)``, strict priorities, with
  the backend an IK user should pick, ``daqp-hierarchical`` (by default; its
  certified path, :mod:`hqp.solvers.daqp_certified`, takes these stacks),
  and with the default backend (``proxsuite``) beside it.
* pink: ``pink.solve_ik(configuration, [FrameTask, PostureTask], dt,
  solver=..., limits=[ConfigurationLimit, VelocityLimit])``, the same limits
  as constraints and the two tasks weighted 1 and 1e-3, its fastest backend
  (daqp) by default.

The states are those of one hqp run through five targets; both libraries are
timed at each of them in turn (interleaved, so that the machine's noise hits
both alike). One step is what a user's loop pays: ``configuration.update(q)``
then the solve call (which builds the problem). hqp's step is also split into
its update, the stack build (the ``StackBuilder`` refill) and the solve, and
the checked build (``hqp.build_stack``, the path of before) is timed beside
it. The ratios printed are hqp's median step over pink's, measured in this
run, for the chosen backend and for the default one.

A second table gives the strictness the speed buys: the same goal under a
conflicting posture, run to steady state by both; hqp keeps the goal to
round-off where the weighted problem trades it against the posture.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Sequence

import example_robot_data as erd
import numpy as np
import pinocchio as pin

import hqp
from benchmarks._cli import Parser, output_file, run_main, write_outputs, write_text

DT = 0.01  # [s]
READY = np.array([0.0, -0.785398, 0.0, -2.356194, 0.0, 1.570796, 0.785398])  # [rad]
GOAL_GAIN = 10.0  # [1/s]; pink's gain is GOAL_GAIN * DT (its tasks act on displacements)
POSTURE_GAIN = 1.0  # [1/s]
POSTURE_COST = 1e-3  # pink's posture weight against the frame task's 1
FRAME = "panda_hand_tcp"
DEFAULT_SOLVER = "proxsuite"  # hqp.solve_ik's default backend
CONFLICT = np.array([0.8, -0.4, 0.6, 0.5, -0.7, 0.4, 0.9])  # [rad] posture offset of table 2


def panda() -> pin.Model:
    robot = erd.load("panda")
    fingers = [robot.model.getJointId(f"panda_finger_joint{k}") for k in (1, 2)]
    return pin.buildReducedModel(robot.model, fingers, robot.q0)


class HqpIK:
    """hqp's side: a configuration, the three levels, solve_ik."""

    def __init__(
        self, model: pin.Model, posture_target: np.ndarray, solver: str = "proxsuite"
    ) -> None:
        self.solver = solver
        self.configuration = hqp.Configuration(model, READY)
        self.goal = hqp.FrameTask(model, FRAME, gain=GOAL_GAIN)
        self.posture = hqp.PostureTask(model, posture_target, gain=POSTURE_GAIN)
        limits = [hqp.ConfigurationLimits(model, DT, gain=0.5), hqp.VelocityLimits(model)]
        self.levels = [limits, [self.goal], [self.posture]]
        self.checked_solver = hqp.make_solver(solver)

    def step(self, q: np.ndarray) -> np.ndarray:
        """Update to ``q`` and solve: the velocity [rad/s]."""
        self.configuration.update(q)
        return hqp.solve_ik(self.configuration, self.levels, DT, solver=self.solver).velocity

    def checked_step(self, q: np.ndarray) -> np.ndarray:
        """The path of before: build_stack (new checked rows) and a solve."""
        self.configuration.update(q)
        stack = hqp.build_stack(self.configuration, self.levels)
        return self.checked_solver.solve(stack).x


class PinkIK:
    """pink's side: the same limits as constraints, the tasks weighted."""

    def __init__(self, model: pin.Model, posture_target: np.ndarray, solver: str) -> None:
        import pink
        from pink.limits import ConfigurationLimit, VelocityLimit
        from pink.tasks import FrameTask, PostureTask

        self._pink = pink
        self.solver = solver
        self.configuration = pink.Configuration(model, model.createData(), READY)
        self.goal = FrameTask(FRAME, position_cost=1.0, orientation_cost=1.0, gain=GOAL_GAIN * DT)
        self.posture = PostureTask(cost=POSTURE_COST, gain=POSTURE_GAIN * DT)
        self.posture.set_target(posture_target)
        self.limits = [ConfigurationLimit(model, 0.5), VelocityLimit(model)]

    def step(self, q: np.ndarray) -> np.ndarray:
        """Update to ``q`` and solve: the velocity [rad/s]."""
        self.configuration.update(q)
        return self._pink.solve_ik(self.configuration, [self.goal, self.posture], DT,
                                   solver=self.solver, limits=self.limits)


def record_states(model: pin.Model, steps: int) -> tuple[list[np.ndarray], list[pin.SE3]]:
    """The states (and targets) of one hqp run through five targets."""
    ik = HqpIK(model, READY)
    start = ik.configuration.get_transform_frame_to_world(FRAME)
    rng = np.random.default_rng(0)
    targets = [pin.SE3(start.rotation @ pin.rpy.rpyToMatrix(*rng.uniform(-0.4, 0.4, 3)),
                       start.translation + rng.uniform(-0.2, 0.2, 3)) for _ in range(5)]
    states, goals = [], []
    for k in range(steps):
        target = targets[k * len(targets) // steps]
        ik.goal.set_target(target)
        states.append(ik.configuration.q.copy())
        goals.append(target)
        hqp.integrate(ik.configuration, ik.step(ik.configuration.q), DT)
    return states, goals


def time_steps(
    model: pin.Model, states, goals, repeats: int, solver: str, pink_solver: str
) -> dict:
    """Per-step wall times [s] of every path at every state, interleaved."""
    ours, theirs = HqpIK(model, READY, solver), PinkIK(model, READY, pink_solver)
    checked = HqpIK(model, READY, solver)
    default = HqpIK(model, READY, DEFAULT_SOLVER)
    ours.goal.set_target(goals[0])
    workspace = hqp.IKSolver(ours.configuration, ours.levels, DT, solver)  # for the split
    times: dict[str, list[float]] = {key: [] for key in (
        "hqp_step", "pink_step", "hqp_checked_step", "hqp_update", "hqp_build", "hqp_solve",
        "hqp_checked_build", "hqp_default_step")}
    clock = time.perf_counter
    for _ in range(repeats):
        for q, target in zip(states, goals, strict=True):
            for task in (ours.goal, checked.goal, default.goal):
                task.set_target(target)
            theirs.goal.set_target(target)
            t0 = clock()
            ours.step(q)
            t1 = clock()
            theirs.step(q)
            t2 = clock()
            checked.checked_step(q)
            t3 = clock()
            configuration = ours.configuration
            configuration.update(q)
            t4 = clock()
            stack = workspace.builder.update(configuration)
            t5 = clock()
            workspace.solver.solve(stack)
            t6 = clock()
            hqp.build_stack(configuration, ours.levels)
            t7 = clock()
            default.step(q)
            t8 = clock()
            for key, value in (("hqp_step", t1 - t0), ("pink_step", t2 - t1),
                               ("hqp_checked_step", t3 - t2), ("hqp_update", t4 - t3),
                               ("hqp_build", t5 - t4), ("hqp_solve", t6 - t5),
                               ("hqp_checked_build", t7 - t6), ("hqp_default_step", t8 - t7)):
                times[key].append(value)
    return times


def strictness(model: pin.Model, steps: int, pink_solver: str) -> dict:
    """Frame-goal error at steady state under a conflicting posture, hqp and pink [m, rad]."""
    posture_target = READY + CONFLICT
    ours, theirs = HqpIK(model, posture_target), PinkIK(model, posture_target, pink_solver)
    ours.posture.gain = 10.0  # [1/s] settles the null-space motion within the run
    theirs.posture.gain = 10.0 * DT
    start = ours.configuration.get_transform_frame_to_world(FRAME)
    target = pin.SE3(start.rotation, start.translation + np.array([0.1, -0.1, 0.05]))
    ours.goal.set_target(target)
    theirs.goal.set_target(target)
    q_ours, q_theirs = READY.copy(), READY.copy()
    for _ in range(steps):
        q_ours = pin.integrate(model, q_ours, ours.step(q_ours) * DT)
        q_theirs = pin.integrate(model, q_theirs, theirs.step(q_theirs) * DT)
    errors = {}
    for name, q in (("hqp", q_ours), ("pink", q_theirs)):
        ours.configuration.update(q)
        error = ours.goal.compute_error(ours.configuration)
        errors[name] = {"position_m": float(np.linalg.norm(error[:3])),
                        "orientation_rad": float(np.linalg.norm(error[3:])),
                        "posture_error_rad": float(np.linalg.norm(q - posture_target))}
    return errors


def main(argv: Sequence[str] | None = None) -> dict:
    parser = Parser(prog="ik_speed", description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", type=output_file, help="write the results to this file")
    parser.add_argument("--steps", type=int, default=300, help="states of the recorded run")
    parser.add_argument("--repeats", type=int, default=3, help="passes over the states")
    parser.add_argument("--solver", default="daqp-hierarchical", help="hqp's backend")
    parser.add_argument("--pink-solver", default="daqp", help="pink's QP backend")
    args = parser.parse_args(argv)
    model = panda()
    states, goals = record_states(model, args.steps)
    times = time_steps(model, states, goals, args.repeats, args.solver, args.pink_solver)
    medians = {key: float(np.median(value)) for key, value in times.items()}
    ratio = medians["hqp_step"] / medians["pink_step"]
    default_ratio = medians["hqp_default_step"] / medians["pink_step"]
    rows = [
        ("hqp step (update + solve_ik)", "hqp_step"),
        ("  update", "hqp_update"),
        ("  stack build (StackBuilder)", "hqp_build"),
        (f"  solve ({args.solver})", "hqp_solve"),
        ("hqp step, checked build (before)", "hqp_checked_step"),
        ("  build_stack alone", "hqp_checked_build"),
        (f"hqp step, default backend ({DEFAULT_SOLVER})", "hqp_default_step"),
        (f"pink step (update + solve_ik, {args.pink_solver})", "pink_step"),
    ]
    print(f"Panda differential IK, {len(states)} states x {args.repeats} passes, medians [ms]")
    for label, key in rows:
        print(f"  {label:44s} {1e3 * medians[key]:8.4f}")
    print(f"  ratio hqp / pink step: {ratio:.2f} with {args.solver} (target <= 1: "
          f"{'met' if ratio <= 1 else 'NOT met'}); {default_ratio:.2f} with {DEFAULT_SOLVER}")
    build_ratio = medians["hqp_build"] / medians["hqp_checked_build"]
    print(f"  ratio StackBuilder refill / build_stack: {build_ratio:.2f}")
    strict = strictness(model, 600, args.pink_solver)
    print("\nFrame goal under a conflicting posture, steady state after 600 steps")
    for name, values in strict.items():
        print(f"  {name:5s} goal error {1e3 * values['position_m']:.3e} mm, "
              f"{np.rad2deg(values['orientation_rad']):.3e} deg; posture off by "
              f"{values['posture_error_rad']:.3f} rad")
    report = {
        "states": len(states), "repeats": args.repeats, "solver": args.solver,
        "pink_solver": args.pink_solver,
        "median_s": medians, "ratio_hqp_over_pink": ratio,
        "default_solver": DEFAULT_SOLVER, "ratio_default_over_pink": default_ratio,
        "ratio_builder_over_build_stack": build_ratio, "strictness": strict,
        "python": sys.version.split()[0],
    }
    if args.json:
        text = json.dumps(report, indent=2)
        if not write_outputs(parser.prog, [("--json", lambda: write_text(args.json, text))]):
            raise SystemExit(2)
    return report


if __name__ == "__main__":
    sys.exit(run_main("ik_speed", main, sys.argv[1:]))
