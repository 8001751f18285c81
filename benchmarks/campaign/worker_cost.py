"""``python -m benchmarks.campaign.worker_cost``: what a fresh worker per run costs.

Measures, side by side in one run, the CPU time of a worker that only imports, of one
task in a fresh worker (:func:`run_isolated`) and of the same task in this process once
everything is imported, and prints the medians with the two ratios the fresh-worker model
is judged by: start / task-in-a-worker, and task-in-a-worker / task-in-process.
"""

from __future__ import annotations

import argparse
import resource
import statistics
import subprocess
import time

from benchmarks.campaign.runs import CampaignConfig, run_task
from benchmarks.campaign.worker import (
    REPOSITORY,
    prepare_workers,
    run_isolated,
    worker_command,
    worker_environment,
)


def _children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="three_pa10")
    parser.add_argument("--seed", type=int, default=5)
    parser.add_argument("--index", type=int, default=0)
    parser.add_argument("--method", default="iterative")
    parser.add_argument("--max-iterations", type=int, default=None)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    config = CampaignConfig(scenario=args.scenario, variants=args.index + 1, seed=args.seed,
                            max_iterations=args.max_iterations)
    imports_only = worker_command()[:-2] + [
        "-c", "import benchmarks.campaign.worker, benchmarks.campaign.runs"]
    prepare_workers()
    run_task(config, args.index, args.method)  # this process imports everything first
    start, in_worker, in_process = [], [], []
    for _ in range(args.repeats):
        before = _children_cpu()
        subprocess.run(imports_only, env=worker_environment(), cwd=REPOSITORY, check=True)
        start.append(_children_cpu() - before)
        before = _children_cpu()
        run_isolated(config, args.index, args.method, timeout=config.run_time_budget + 60)
        in_worker.append(_children_cpu() - before)
        before = time.process_time()
        run_task(config, args.index, args.method)
        in_process.append(time.process_time() - before)
    median = statistics.median
    print(f"{args.scenario} variant {args.index} {args.method}, max_iterations "
          f"{args.max_iterations or 'default'}, medians of {args.repeats} CPU times [s]:")
    print(f"  worker start (imports only)       {median(start):7.2f}")
    print(f"  the task in a fresh worker        {median(in_worker):7.2f}")
    print(f"  the task in this process          {median(in_process):7.2f}")
    print(f"  start / task in a worker          {median(start) / median(in_worker):7.3f}")
    print(f"  task in a worker / in process     {median(in_worker) / median(in_process):7.3f}x")


if __name__ == "__main__":
    main()
