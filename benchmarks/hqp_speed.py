"""Solve time of every hqp backend on stacks shaped like the paper's.

``python -m benchmarks.hqp_speed [--json PATH] [--count N] [--quick]``

Stages, all measured in this run on this machine:

1. Every backend on a slowly varying sequence of ``count`` (default 1000)
   problems with n = 27 and the paper's levels: 9 contact equalities, 21
   joint-limit inequalities, 20 collision inequalities, 6 goal equalities
   (:mod:`benchmarks.paper_shaped_stacks`). One solver object per backend
   solves the whole sequence, so stateful backends warm-start. Backends
   without inequalities (``supports_inequalities`` false: ``pinv``, ``dls``)
   solve the same sequence without its inequality levels. ``proxsuite (every
   QP)`` is the proxsuite cascade with active-set reuse and polishing off:
   every QP through proxsuite alone.
2. A scaling sweep, n = 14, 27, 41, 55 (2 to 7 arms), for the proxsuite cascade
   and DAQP's native hierarchy.
3. The stack-build stage of a planner step on three_pa10
   (:func:`benchmarks.stack_build_speed.measure_stack_build`).
4. Issue 11's ratios: the ``proxsuite`` cascade and ``daqp-hierarchical``
   against one direct ``daqp.solve`` call with ``break_points`` on the same
   paper-shaped sequence, array assembly from the ``Stack`` included
   (:func:`daqp_direct`). The three are interleaved problem by problem, so
   that the machine's noise falls on all alike; the ratio of the medians is
   printed with its targets (<= 2 and <= 1.5).

Each solve's residuals are compared with the proxsuite cascade's; the table
prints the largest difference. Failures are counted, not hidden.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Sequence

import daqp
import numpy as np

import hqp
from benchmarks._cli import Parser, output_file, run_main, write_outputs, write_text
from benchmarks.paper_shaped_stacks import level_sizes, paper_shaped_stacks
from benchmarks.stack_build_speed import measure_stack_build

TARGET_MEDIAN_MS = 0.3  # proxsuite at n = 27
TARGET_RATIO = 2.0  # proxsuite median / daqp-hierarchical median
# Issue 11: medians over one direct daqp.solve call (assembly included).
TARGET_PROXSUITE_OVER_DAQP = 2.0
TARGET_HIERARCHICAL_OVER_DAQP = 1.5
_DAQP_INF = 1e30


def equality_levels(stack: hqp.Stack) -> hqp.Stack:
    """The stack without its inequality levels (for the equality-only backends)."""
    return hqp.Stack([level for level in stack.levels if not level.inequalities])


def measure(
    name: str, stacks: Sequence[hqp.Stack], reference: Sequence[np.ndarray] | None, **options
) -> dict:
    """Time one solver object over ``stacks``.

    Returns:
        Median and p95 [ms], failures, largest residual difference with
        ``reference`` and, for cascades, QPs per solve by where they were solved.
    """
    solver = hqp.make_solver(name, **options)
    times, errors, failures = [], [], 0
    counts = {"backend_qps": 0, "reused_active_sets": 0, "polished_answers": 0}
    for k, stack in enumerate(stacks):
        start = time.perf_counter()
        try:
            solution = solver.solve(stack)
        except hqp.SolverError:
            failures += 1
            solver.reset()
            continue
        times.append(time.perf_counter() - start)
        for key in counts:
            counts[key] += len(solution.extras.get(key, ()))
        if reference is not None and reference[k] is not None:
            errors.append(float(np.abs(solution.residuals - reference[k]).max()))
    samples = np.array(times) * 1e3
    solved = max(1, len(times))
    return {
        "median_ms": float(np.median(samples)) if times else float("nan"),
        "p95_ms": float(np.percentile(samples, 95)) if times else float("nan"),
        "failures": failures,
        "problems": len(stacks),
        "max_residual_difference": max(errors) if errors else None,
        **{f"{key}_per_solve": value / solved for key, value in counts.items()},
    }


def daqp_direct(stack: hqp.Stack) -> np.ndarray:
    """One ``daqp.solve`` call on the stack as it is: the floor issue 11 measures against.

    Every level's rows in order (equalities as ``l = u``), ``break_points`` at
    the end of each level, no bounds, ``H = I``: DAQP's own hierarchy with its
    own row normalisation (a violated inequality row weighed by ``1/||c_i||``,
    unlike the cascades), so it is a time floor, not a reference.

    Args:
        stack: The stack (levels without hard bounds).

    Returns:
        DAQP's point, shape (n,).
    """
    rows, upper, lower, break_points, count = [], [], [], [], 0
    for level in stack.levels:
        A, C = level.A, level.C
        rows += [A, C]
        upper += [level.b, level.upper]
        lower += [level.b, level.lower]
        count += A.shape[0] + C.shape[0]
        break_points.append(count)
    up = np.clip(np.concatenate(upper), -_DAQP_INF, _DAQP_INF)
    x, _, _, _ = daqp.solve(
        None,
        None,
        np.concatenate(rows),
        up,
        np.clip(np.concatenate(lower), -_DAQP_INF, _DAQP_INF),
        np.zeros(up.size, dtype=np.int32),
        break_points=np.asarray(break_points, dtype=np.intc),
    )
    return np.asarray(x)


def ratio_stage(count: int) -> dict:
    """The proxsuite cascade, daqp-hierarchical and :func:`daqp_direct`, interleaved.

    Returns:
        Medians [ms] of each, and the two ratios of issue 11 with their targets.
    """
    stacks = list(paper_shaped_stacks(27, count, seed=1))
    solvers = {name: hqp.make_solver(name) for name in ("proxsuite", "daqp-hierarchical")}
    calls = {
        "daqp.solve (direct)": daqp_direct,
        **{name: solver.solve for name, solver in solvers.items()},
    }
    for stack in stacks[: min(50, count)]:  # warm-up, not counted
        for call in calls.values():
            call(stack)
    for solver in solvers.values():  # the timed sequence starts cold, as in stage 1
        solver.reset()
    times: dict[str, list[float]] = {name: [] for name in calls}
    for stack in stacks:
        for name, call in calls.items():
            start = time.perf_counter()
            call(stack)
            times[name].append(time.perf_counter() - start)
    medians = {name: float(np.median(t)) * 1e3 for name, t in times.items()}
    floor = medians["daqp.solve (direct)"]
    return {
        "problems": count,
        "median_ms": medians,
        "proxsuite_over_daqp": medians["proxsuite"] / floor,
        "daqp_hierarchical_over_daqp": medians["daqp-hierarchical"] / floor,
        "targets": {
            "proxsuite_over_daqp": TARGET_PROXSUITE_OVER_DAQP,
            "daqp_hierarchical_over_daqp": TARGET_HIERARCHICAL_OVER_DAQP,
        },
    }


def backends_stage(count: int) -> dict[str, dict]:
    stacks = list(paper_shaped_stacks(27, count))
    # Warm-up (imports, caches, CPU clock) so that the first backend timed is
    # not penalised; these solves are not counted.
    for name in ("proxsuite", "daqp-hierarchical"):
        measure(name, stacks[: min(100, count)], None)
    reference = []
    cascade = hqp.make_solver("proxsuite")
    for stack in stacks:
        try:
            reference.append(cascade.solve(stack).residuals)
        except hqp.SolverError:
            reference.append(None)
    equality_stacks = [equality_levels(stack) for stack in stacks]
    equality_reference = [hqp.solve(s, solver="pinv").residuals for s in equality_stacks]
    results: dict[str, dict] = {}
    for name in hqp.available_solvers():
        if not hqp.make_solver(name).supports_inequalities:
            results[f"{name} (equalities only)"] = measure(
                name, equality_stacks, equality_reference if name == "pinv" else None
            )
        else:
            results[name] = measure(name, stacks, reference)
        if name == "proxsuite":
            results["proxsuite (every QP)"] = measure(
                name, stacks, reference, reuse_active_set=False, polish=False
            )
    return results


def scaling_stage(count: int) -> list[dict]:
    rows = []
    for n in (14, 27, 41, 55):
        stacks = list(paper_shaped_stacks(n, count, seed=n))
        row = {"n": n, "levels": level_sizes(n)}
        for name in ("proxsuite", "daqp-hierarchical"):
            row[name] = measure(name, stacks, None)
        rows.append(row)
    return rows


def print_table(results: dict[str, dict]) -> None:
    print(f"{'backend':30s} {'median ms':>10s} {'p95 ms':>9s} {'fail':>5s} "
          f"{'QPs/solve':>9s} {'reused':>7s} {'polished':>8s} {'max |dres|':>11s}")
    for name, r in results.items():
        diff = r["max_residual_difference"]
        print(
            f"{name:30s} {r['median_ms']:10.3f} {r['p95_ms']:9.3f} {r['failures']:5d} "
            f"{r['backend_qps_per_solve']:9.2f} {r['reused_active_sets_per_solve']:7.2f} "
            f"{r['polished_answers_per_solve']:8.2f} "
            f"{'-' if diff is None else f'{diff:11.1e}':>11s}"
        )


def main(argv: Sequence[str] | None = None) -> dict:
    parser = Parser(prog="hqp_speed", description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", type=output_file, help="write the results to this file")
    parser.add_argument("--count", type=int, default=1000, help="problems per sequence")
    parser.add_argument("--quick", action="store_true", help="100 problems, short sweep")
    args = parser.parse_args(argv)
    count = 100 if args.quick else args.count

    print(f"hqp_speed: {count} slowly varying paper-shaped problems per backend "
          f"(n = 27: {level_sizes(27)}); medians on this machine, which is shared and noisy.")
    results = backends_stage(count)
    print_table(results)
    proxsuite = results["proxsuite"]["median_ms"]
    daqp = results["daqp-hierarchical"]["median_ms"]
    ratio = proxsuite / daqp
    print(f"\nproxsuite median {proxsuite:.3f} ms (target <= {TARGET_MEDIAN_MS} ms): "
          f"{'met' if proxsuite <= TARGET_MEDIAN_MS else 'NOT met'}; "
          f"{ratio:.2f} x daqp-hierarchical (target <= {TARGET_RATIO}): "
          f"{'met' if ratio <= TARGET_RATIO else 'NOT met'}")

    sweep_count = max(50, count // 5)
    print(f"\nscaling sweep ({sweep_count} problems each): median [p95] ms")
    sweep = scaling_stage(sweep_count)
    print(f"{'n':>4s} {'rows per level':>24s} {'proxsuite':>18s} {'daqp-hierarchical':>20s}")
    for row in sweep:
        sizes = "/".join(str(v) for v in row["levels"].values())
        cells = [f"{row[k]['median_ms']:.3f} [{row[k]['p95_ms']:.3f}]"
                 for k in ("proxsuite", "daqp-hierarchical")]
        print(f"{row['n']:4d} {sizes:>24s} {cells[0]:>18s} {cells[1]:>20s}")

    print("\nstack build (configuration.update + build_stack), three_pa10:")
    build = measure_stack_build(repeats=count, system="three_pa10")
    print(f"  median {build['median_ms']:.3f} ms, p95 {build['p95_ms']:.3f} ms "
          f"({build['collision_pairs']} collision pairs, nv {build['nv']}; "
          f"target <= {build['target_ms']} ms)")

    print(f"\nissue 11 ratios ({count} problems, interleaved; n = 27, seed 1):")
    ratios = ratio_stage(count)
    for name, median in ratios["median_ms"].items():
        print(f"  {name:22s} median {median:.3f} ms")
    for key, label in (("proxsuite_over_daqp", "proxsuite / daqp.solve"),
                       ("daqp_hierarchical_over_daqp", "daqp-hierarchical / daqp.solve")):
        target = ratios["targets"][key]
        print(f"  {label:32s} {ratios[key]:6.2f} (target <= {target}): "
              f"{'met' if ratios[key] <= target else 'NOT met'}")

    report = {
        "machine_note": "2-core shared machine; medians vary by about 30% between runs",
        "count": count,
        "backends": results,
        "targets": {
            "proxsuite_median_ms": TARGET_MEDIAN_MS,
            "ratio_to_daqp_hierarchical": TARGET_RATIO,
            "measured_ratio": ratio,
        },
        "scaling": sweep,
        "stack_build": build,
        "issue_11_ratios": ratios,
    }
    if args.json:
        text = json.dumps(report, indent=2, default=float)
        if not write_outputs(parser.prog, [("--json", lambda: write_text(args.json, text))]):
            raise SystemExit(2)
    return report


if __name__ == "__main__":
    sys.exit(run_main("hqp_speed", main, sys.argv[1:]))
