"""Where the runs execute: ``local`` (processes of this machine) or ``dask`` (a cluster).

Both run every task in a fresh worker process (:mod:`benchmarks.campaign.worker`), so a row
does not depend on the engine or on what ran before it, and yield ``(task, row)`` as runs
end, in completion order; the campaign writes each row as it comes. A worker that dies
takes its run with it: the run is tried once more, then recorded as ``solver_error`` with
the reason. A worker that outlives the run budget plus :data:`GRACE_S` is killed and its
run recorded (no retry: it would hang again); nothing waits forever.

* :class:`LocalEngine` (standard library): at most ``workers`` worker processes at a time.
* :class:`DaskEngine`: ``dask.distributed``; a ``LocalCluster`` of ``workers`` processes
  (one thread each) without an address, else the scheduler at ``address``. Each Dask task
  starts the worker process of its run, so the retry rule and the budget are the same.
"""

from __future__ import annotations

import subprocess
import time
from collections import deque
from collections.abc import Iterator, Sequence

from benchmarks.campaign.runs import CampaignConfig, failed_row
from benchmarks.campaign.variants import draw_variant
from benchmarks.campaign.worker import (
    WorkerDied,
    finish_worker,
    run_isolated,
    start_worker,
)

Task = tuple[int, str]
"""``(variant index, method)``."""

GRACE_S = 60.0
"""How long past the run budget a worker may live before it is killed [s]."""


def _params(config: CampaignConfig, index: int) -> dict:
    return draw_variant(config.ranges, config.seed, index).params


def _died(config: CampaignConfig, task: Task, reason: str) -> dict:
    return failed_row(config, *task, "solver_error", reason, _params(config, task[0]))


class LocalEngine:
    """At most ``workers`` worker processes at a time, one per run."""

    name = "local"

    def __init__(self, workers: int) -> None:
        if workers < 1:
            raise ValueError(f"--workers must be >= 1, got {workers}")
        self.workers = workers
        self.running: dict[int, subprocess.Popen] = {}
        """The worker processes now running, by pid (read by tests that kill one)."""

    def run(self, config: CampaignConfig, tasks: Sequence[Task]) -> Iterator[tuple[Task, dict]]:
        """The rows of ``tasks`` as they end."""
        pending = deque((task, 0) for task in tasks)
        active: list[tuple[Task, int, subprocess.Popen, float]] = []
        limit = config.run_time_budget + GRACE_S
        try:
            while pending or active:
                while pending and len(active) < self.workers:
                    task, attempt = pending.popleft()
                    process = start_worker(config, *task)
                    active.append((task, attempt, process, time.monotonic()))
                    self.running[process.pid] = process
                time.sleep(0.05)
                for entry in list(active):
                    task, attempt, process, start = entry
                    if process.poll() is None:
                        if time.monotonic() - start > limit:
                            process.kill()
                            process.wait()
                            _discard(process)
                            active.remove(entry)
                            del self.running[process.pid]
                            yield task, _died(config, task, (
                                f"the worker was killed after {time.monotonic() - start:.0f} "
                                f"s, past the run budget of {config.run_time_budget:.0f} s"
                            ))
                        continue
                    active.remove(entry)
                    del self.running[process.pid]
                    try:
                        yield task, finish_worker(process)
                    except WorkerDied as error:
                        if attempt == 0:
                            pending.appendleft((task, 1))  # one retry
                        else:
                            yield task, _died(config, task, f"died twice: {error}")
        finally:
            for _, _, process, _ in active:
                process.kill()
                process.wait()
                _discard(process)
            self.running.clear()


def _discard(process: subprocess.Popen) -> None:
    """Close the files of a killed worker."""
    try:
        finish_worker(process)
    except WorkerDied:
        pass


def _dask_task(config: CampaignConfig, index: int, method: str) -> dict:
    """A Dask task: the run in a fresh worker process, retried once if that process dies."""
    timeout = config.run_time_budget + GRACE_S
    for attempt in range(2):
        try:
            return run_isolated(config, index, method, timeout)
        except subprocess.TimeoutExpired:
            return _died(config, (index, method), (
                f"the worker was killed after {timeout:.0f} s, past the run budget of "
                f"{config.run_time_budget:.0f} s"
            ))
        except WorkerDied as error:
            if attempt == 1:
                return _died(config, (index, method), f"died twice: {error}")
    raise AssertionError("unreachable")


class DaskEngine:
    """The runs on a ``dask.distributed`` cluster (a LocalCluster without an address)."""

    name = "dask"

    def __init__(self, workers: int, address: str | None = None) -> None:
        if workers < 1:
            raise ValueError(f"--workers must be >= 1, got {workers}")
        self.workers = workers
        self.address = address

    def run(self, config: CampaignConfig, tasks: Sequence[Task]) -> Iterator[tuple[Task, dict]]:
        """The rows of ``tasks`` as they end."""
        import dask
        from dask.distributed import Client, LocalCluster, as_completed
        from distributed.scheduler import KilledWorker

        with dask.config.set({"distributed.scheduler.allowed-failures": 1}):
            cluster = None
            if self.address is None:
                cluster = LocalCluster(
                    n_workers=self.workers,
                    threads_per_worker=1,
                    processes=True,
                    dashboard_address=None,
                )
            client = Client(cluster if cluster is not None else self.address)
            try:
                futures = {
                    client.submit(_dask_task, config, index, method, pure=False): (index, method)
                    for index, method in tasks
                }
                for future in as_completed(futures):
                    task = futures[future]
                    try:
                        row = future.result()
                    except KilledWorker as error:
                        row = _died(config, task, f"the dask worker died twice ({error})")
                    except Exception as error:  # noqa: BLE001 - recorded, never lost
                        row = _died(config, task, f"{type(error).__name__}: {error}")
                    yield task, row
            finally:
                client.close()
                if cluster is not None:
                    cluster.close()


def make_engine(name: str, workers: int, address: str | None = None):
    """The engine called ``name`` (``"local"`` or ``"dask"``)."""
    if name == "local":
        if address is not None:
            raise ValueError("--address is for --engine dask")
        return LocalEngine(workers)
    if name == "dask":
        return DaskEngine(workers, address)
    raise ValueError(f"--engine must be 'local' or 'dask', got {name!r}")
