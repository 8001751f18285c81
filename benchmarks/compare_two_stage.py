"""The paper's experiment: Algorithm 2 against the two-stage strategy, side by side.

``python -m benchmarks.compare_two_stage [--scenario three_pa10|two_panda]
[--solver NAME] [--plant own|mujoco] [--contacts bilateral|friction]
[--friction MU] [--force-reference squeeze|grasp_optimization] [--lock-tilt on|off]
[--json PATH] [--plots DIR] [--html PATH]``

Both methods run on the same scenario with the same stack, controllers and
plant, in this run, on this machine; the table has a row per metric and a
column per method (:class:`coop.Metrics`). Every figure comes from the
methods' trajectory records.

The plant is the project's own Eq. 12 by default (``--plant own``, bilateral
contacts: the paper's setting and every earlier result); ``--plant mujoco``
steps a MuJoCo model of the same system, with bilateral equalities
(``--contacts bilateral``) or real frictional tips (``--contacts friction``,
Coulomb ``--friction MU``, rigid grasps stay welds). The contact figures
(separations, cone violations, cone margin, slip) are measured at the plant,
against ``MU`` on every plant (:mod:`coop.planning.metrics`). The contacts choose the
force reference and the tilt rows (:class:`coop.PlannerSettings`);
``--force-reference`` and ``--lock-tilt`` override them, to measure what each does.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from collections.abc import Sequence
from typing import TYPE_CHECKING

from benchmarks._cli import (
    Parser,
    check_outputs,
    output_directory,
    output_file,
    run_main,
    write_outputs,
    write_text,
)

if TYPE_CHECKING:
    from coop.planning.metrics import Metrics
    from coop.planning.settings import PlannerSettings

# The library is imported in run() and main(), after the output paths are checked: its
# import takes seconds, a bad --json must not wait for it.

PROG = "compare_two_stage"
SCENARIOS = ("three_pa10", "two_panda")

ROWS = (
    ("status", "status", "{}"),
    ("converged", "converged", "{}"),
    ("final_position_error_m", "final position error [mm]", "{:.2f}", 1e3),
    ("final_orientation_error_rad", "final orientation error [deg]", "{:.2f}", 57.29577951308232),
    ("min_obstacle_distance_m", "min distance to an obstacle [mm]", "{:.1f}", 1e3),
    ("min_pair_distance_m", "min distance of any pair [mm]", "{:.1f}", 1e3),
    ("collision_steps", "steps in collision", "{}"),
    ("contact_loss_steps", "contact-loss steps", "{}"),
    ("separation_steps", "separation steps", "{}"),
    ("cone_violation_steps", "friction-cone violation steps", "{}"),
    ("min_cone_margin_N", "min cone margin mu f_n - |f_t| [N]", "{:.2f}"),
    ("max_slip_m", "max contact-point drift (slip) [mm]", "{:.3f}", 1e3),
    ("slip_distance_m", "true slip, integrated [mm]", "{:.3f}", 1e3),
    ("max_closure_error_m", "max |Phi| (linear) [mm]", "{:.4f}", 1e3),
    ("force_rms_error_N", "RMS contact-force error [N]", "{:.3f}"),
    ("max_joint_limit_excess_rad", "max joint-limit excess [rad]", "{:.2e}"),
    ("torque_saturation_steps", "torque-saturation steps", "{}"),
    ("max_closure_angle_rad", "max rigid-grasp angle error [rad]", "{:.2e}"),
    ("torque_rms_error_Nm", "RMS contact-torque error [N m]", "{:.3f}"),
    ("iterations", "iterations (executed)", "{}"),
    ("wall_time_s", "wall time of the executed iterations [s]", "{:.2f}"),
    ("ms_per_iteration", "median ms per executed iteration", "{:.3f}"),
)


class ProgressBar:
    """A one-line bar on a terminal; silent when the output is not one."""

    def __init__(self, label: str, stream=sys.stderr) -> None:
        self.label = label
        self.stream = stream
        self.enabled = stream.isatty()
        self._last = -1

    def __call__(self, done: int, total: int, error: float) -> None:
        """Redraw for ``done`` of ``total`` iterations, object error [m]."""
        if not self.enabled:
            return
        percent = int(100 * done / max(1, total))
        if percent == self._last and done != total:
            return
        self._last = percent
        bar = "#" * (percent // 4)
        self.stream.write(
            f"\r{self.label:12s} [{bar:<25s}] {done:6d}/{total}  object error {1e3 * error:7.1f} mm"
        )
        self.stream.flush()

    def close(self) -> None:
        """End the line."""
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()


def format_table(
    metrics: dict[str, Metrics], extra: dict[str, dict[str, str]] | None = None
) -> str:
    """The metrics as a table, a row per metric and a column per method.

    Args:
        metrics: Per method.
        extra: More rows: label -> {method: cell}.
    """
    names = list(metrics)
    lines = [f"{'metric':36s}" + "".join(f"{name:>16s}" for name in names)]
    for key, label, fmt, *scale in ROWS:
        cells = []
        for name in names:
            value = getattr(metrics[name], key)
            if scale and isinstance(value, float):
                value = value * scale[0]
            cells.append(fmt.format(value))
        lines.append(f"{label:36s}" + "".join(f"{cell:>16s}" for cell in cells))
    stages = list(next(iter(metrics.values())).stage_ms)
    for stage in stages:
        cells = [f"{metrics[name].stage_ms[stage]:.3f}" for name in names]
        lines.append(f"{'  median ms: ' + stage:36s}" + "".join(f"{c:>16s}" for c in cells))
    for label, row in (extra or {}).items():
        lines.append(f"{label:36s}" + "".join(f"{row.get(name, '-'):>16s}" for name in names))
    return "\n".join(lines)


def run(
    scenario_name: str,
    solver: str,
    max_iterations: int | None = None,
    kinematic_solver: str = "dls",
    rounds: int = 3,
    show_progress: bool = True,
    plant: str = "own",
    contacts: str = "bilateral",
    friction: float = 0.8,
    force_reference: str | None = None,
    lock_tilt: bool | None = None,
) -> dict:
    """Run both methods and return the report (also what ``--json`` writes)."""
    import coop.scenarios
    import hqp
    from coop.planning.iterative import IterativePlanner
    from coop.planning.metrics import compute_metrics
    from coop.planning.settings import PlannerSettings
    from coop.planning.two_stage import TwoStagePlanner

    if scenario_name not in SCENARIOS:
        raise SystemExit(f"unknown scenario {scenario_name!r}; choose from {sorted(SCENARIOS)}")
    if solver not in hqp.available_solvers():
        raise SystemExit(f"unknown solver {solver!r}; available: {hqp.available_solvers()}")
    scenario = getattr(coop.scenarios, scenario_name)()
    settings = PlannerSettings(
        solver=solver, max_iterations=max_iterations, plant=plant, contacts=contacts,
        friction_coefficient=friction, force_reference=force_reference, lock_tilt=lock_tilt,
    )
    resolved = settings.resolved(scenario)

    bar = ProgressBar("iterative") if show_progress else None
    start = time.perf_counter()
    iterative = IterativePlanner(scenario, settings).run(progress=bar)
    iterative_wall = time.perf_counter() - start
    if bar:
        bar.close()
    bar = ProgressBar("two-stage") if show_progress else None
    start = time.perf_counter()
    baseline = TwoStagePlanner(scenario, settings, kinematic_solver, rounds)
    two_stage = baseline.run(progress=bar)
    two_stage_wall = time.perf_counter() - start
    if bar:
        bar.close()

    metrics = {
        "iterative": compute_metrics(iterative),
        "two_stage": compute_metrics(two_stage.trajectory),
    }
    design = resolved.grasp_design
    report = {
        "scenario": scenario_name,
        "plant": plant,
        "contacts": contacts,
        "friction_coefficient": friction,
        "machine": {
            "note": "2-core shared machine; timings vary by about 30% between runs",
            "python": platform.python_version(),
            "processor": platform.processor() or platform.machine(),
        },
        "settings": {
            "solver": solver,
            "kinematic_solver": kinematic_solver,
            "dt_s": iterative.dt,
            "max_iterations": resolved.max_iterations,
            "max_rounds": rounds,
            "two_stage_budget_factor": baseline.budget_factor,
            "force_reference": resolved.force_reference,
            "grasp_design": (
                {"mu_design": design.mu_design, "f_min_N": design.f_min, "cone": design.cone}
                if resolved.force_reference == "grasp_optimization" else None
            ),
            "lock_tilt": resolved.lock_tilt,
            "mujoco": _mujoco_settings(resolved) if plant == "mujoco" else None,
        },
        "methods": {
            "iterative": {
                **metrics["iterative"].as_dict(),
                "total_wall_time_s": iterative_wall,
            },
            "two_stage": {
                **metrics["two_stage"].as_dict(),
                "total_wall_time_s": two_stage_wall,
                "planning_time_s": two_stage.trajectory.extras["planning_time_s"],
                "planned_iterations": two_stage.trajectory.extras["planned_iterations"],
                "rounds": [dict(r.__dict__) for r in two_stage.rounds],
            },
        },
    }
    return {"report": report, "metrics": metrics, "scenario": scenario,
            "trajectories": {"iterative": iterative, "two_stage": two_stage.trajectory}}


def _mujoco_settings(settings: PlannerSettings) -> dict:
    """The MuJoCo model's options that shape its contacts, for the report."""
    options = settings.mujoco_options
    return {
        "cone": options.cone,
        "tip_radius_m": options.tip_radius,
        "contact_solref": list(options.contact_solref),
        "contact_solimp": list(options.contact_solimp),
        "noslip_iterations": options.noslip_iterations,
    }


def _friction(text: str) -> float:
    """``--friction``: a finite coefficient > 0."""
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (math.isfinite(value) and value > 0.0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
    return value


def main(argv: Sequence[str] | None = None) -> dict:
    argv = sys.argv[1:] if argv is None else list(argv)
    check_outputs(PROG, argv, files=("--json", "--html"), directories=("--plots",))
    import hqp
    from coop.planning.settings import CONTACT_MODELS, FORCE_REFERENCES, PLANTS

    parser = Parser(prog=PROG, description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", default="three_pa10", choices=sorted(SCENARIOS))
    parser.add_argument("--solver", default="proxsuite", help="hqp backend of both stacks")
    parser.add_argument("--json", type=output_file, help="write the report to this file")
    parser.add_argument("--plots", type=output_directory,
                        help="write PNG figures to this directory")
    parser.add_argument("--html", type=output_file,
                        help="write an HTML animation of both motions to this file")
    parser.add_argument("--max-iterations", type=int, help="iteration budget (scenario's if unset)")
    parser.add_argument("--kinematic-solver", default="dls",
                        help="backend of the two-stage kinematic plan (Algorithm 1 + DLS)")
    parser.add_argument("--rounds", type=int, default=3, help="two-stage plan/execute rounds")
    parser.add_argument("--plant", default="own", choices=PLANTS,
                        help="own: Eq. 12 (bilateral); mujoco: a MuJoCo model of the system")
    parser.add_argument("--contacts", default="bilateral", choices=CONTACT_MODELS,
                        help="bilateral equalities, or frictional tips (MuJoCo only)")
    parser.add_argument("--friction", type=_friction, default=0.8,
                        help="Coulomb coefficient of frictional tips, and the cone every "
                             "plant's forces are measured against (default 0.8)")
    parser.add_argument("--force-reference", choices=FORCE_REFERENCES,
                        help="desired contact forces (default: squeeze on bilateral contacts, "
                             "grasp_optimization on frictional ones)")
    parser.add_argument("--lock-tilt", choices=("on", "off"),
                        help="hold the sphere tips' tilt in the contact level (default: on "
                             "with frictional contacts only)")
    args = parser.parse_args(argv)
    if args.contacts == "friction" and args.plant != "mujoco":
        parser.error("--contacts friction needs --plant mujoco (the own plant's contacts are "
                     "Eq. 12's bilateral ones)")
    if args.solver not in hqp.available_solvers():
        parser.error(f"unknown solver {args.solver!r}; available: {hqp.available_solvers()}")

    print(f"compare_two_stage: {args.scenario}, stack solver {args.solver}, two-stage kinematic "
          f"plan with {args.kinematic_solver}; {args.plant} plant, {args.contacts} contacts, "
          f"friction {args.friction:g}; timings on this shared 2-core machine.")
    result = run(args.scenario, args.solver, args.max_iterations, args.kinematic_solver,
                 args.rounds, plant=args.plant, contacts=args.contacts, friction=args.friction,
                 force_reference=args.force_reference,
                 lock_tilt=None if args.lock_tilt is None else args.lock_tilt == "on")
    report, metrics = result["report"], result["metrics"]
    methods = report["methods"]
    two = methods["two_stage"]
    extra = {
        "kinematic planning [s]": {"two_stage": f"{two['planning_time_s']:.2f}"},
        "planning ms per planned step": {
            "two_stage": f"{1e3 * two['planning_time_s'] / max(1, two['planned_iterations']):.3f}"
        },
        "total wall time [s]": {
            name: f"{methods[name]['total_wall_time_s']:.2f}" for name in methods
        },
    }
    print(format_table(metrics, extra))
    for r in report["methods"]["two_stage"]["rounds"]:
        print(f"two-stage round {r['index']}: planned {r['planned_iterations']} steps in "
              f"{r['planning_time_s']:.2f} s (reached goal: {r['plan_reached_goal']}), executed "
              f"{r['executed_iterations']}, ended by {r['violation'] or 'success'}")
    for name, trajectory in result["trajectories"].items():
        if trajectory.failure_cause:
            print(f"{name}: {trajectory.status}: {trajectory.failure_cause}")
    if not write_outputs(parser.prog, _writers(args, result)):
        raise SystemExit(2)
    return report


def _writers(args: argparse.Namespace, result: dict) -> list[tuple[str, object]]:
    """The requested outputs, each a ``(what, write)`` pair for :func:`write_outputs`."""
    scenario, trajectories = result["scenario"], result["trajectories"]
    writers: list[tuple[str, object]] = []
    if args.json:
        report = json.dumps(result["report"], indent=2)
        writers.append(("--json", lambda: write_text(args.json, report)))
    if args.plots:
        def plots() -> str:
            from coop.viz.plots import plot_trajectories

            written = plot_trajectories(scenario, trajectories, args.plots)
            return f"wrote {len(written)} figures to {args.plots}"

        writers.append(("--plots", plots))
    if args.html:
        def html() -> str:
            from coop.viz.animation import write_html_animation

            return f"wrote {write_html_animation(scenario, trajectories, args.html)}"

        writers.append(("--html", html))
    return writers


if __name__ == "__main__":
    sys.exit(run_main(PROG, main, sys.argv[1:]))
