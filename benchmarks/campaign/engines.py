"""Where the runs execute: ``local`` (processes of this machine) or ``dask`` (a cluster).

Both yield ``(task, row)`` as runs end, in completion order; the campaign writes each row
as it comes. A worker that dies takes its run with it: the run is tried once more, then
recorded as ``solver_error`` with the reason; nothing waits for it forever.

* :class:`LocalEngine` (standard library): a pool of at most ``workers`` forked processes,
  one per run (a fresh process per run, so a crash, a leak or a kill costs that run only).
  A process that outlives the run budget plus a grace period is killed (``solver_error``,
  no retry: it would hang again).
* :class:`DaskEngine`: ``dask.distributed``; a ``LocalCluster`` of ``workers`` processes
  (one thread each) without an address, else the scheduler at ``address``. A worker's
  death is retried by the scheduler once (``distributed.scheduler.allowed-failures = 1``
  on a LocalCluster; set it on your scheduler), then the run is recorded.
"""

from __future__ import annotations

import multiprocessing
import multiprocessing.connection
import time
from collections import deque
from collections.abc import Iterator, Sequence

from benchmarks.campaign.runs import CampaignConfig, failed_row, run_task
from benchmarks.campaign.variants import draw_variant

Task = tuple[int, str]
"""``(variant index, method)``."""

GRACE_S = 60.0
"""How long past the run budget a local worker may live before it is killed [s]."""


def _params(config: CampaignConfig, index: int) -> dict:
    return draw_variant(config.ranges, config.seed, index).params


def _child(connection, config: CampaignConfig, task: Task) -> None:
    """A local worker: run one task and send its row."""
    connection.send(run_task(config, *task))
    connection.close()


class LocalEngine:
    """A pool of forked processes, one run each, at most ``workers`` at a time."""

    name = "local"

    def __init__(self, workers: int) -> None:
        if workers < 1:
            raise ValueError(f"--workers must be >= 1, got {workers}")
        self.workers = workers
        self._context = multiprocessing.get_context("fork")

    def run(self, config: CampaignConfig, tasks: Sequence[Task]) -> Iterator[tuple[Task, dict]]:
        """The rows of ``tasks`` as they end."""
        pending = deque((task, 0) for task in tasks)
        running: dict = {}  # connection -> (task, attempt, process, start)
        limit = config.run_time_budget + GRACE_S
        try:
            while pending or running:
                while pending and len(running) < self.workers:
                    task, attempt = pending.popleft()
                    receive, send = self._context.Pipe(duplex=False)
                    process = self._context.Process(
                        target=_child, args=(send, config, task), daemon=True
                    )
                    process.start()
                    send.close()
                    running[receive] = (task, attempt, process, time.monotonic())
                ready = multiprocessing.connection.wait(list(running), timeout=1.0)
                for connection in ready:
                    task, attempt, process, _ = running.pop(connection)
                    try:
                        row = connection.recv()
                    except (EOFError, OSError):
                        row = None
                    connection.close()
                    process.join()
                    if row is not None:
                        yield task, row
                    elif attempt == 0:
                        pending.appendleft((task, 1))  # one retry
                    else:
                        reason = (
                            f"the worker process died twice (exit code {process.exitcode})"
                        )
                        yield task, failed_row(
                            config, *task, "solver_error", reason, _params(config, task[0])
                        )
                now = time.monotonic()
                for connection, (task, _, process, start) in list(running.items()):
                    if now - start > limit:
                        process.kill()
                        process.join()
                        connection.close()
                        del running[connection]
                        reason = (
                            f"the worker was killed after {now - start:.0f} s, past the run "
                            f"budget of {config.run_time_budget:.0f} s"
                        )
                        yield task, failed_row(
                            config, *task, "solver_error", reason, _params(config, task[0])
                        )
        finally:
            for connection, (_, _, process, _) in running.items():
                process.kill()
                process.join()
                connection.close()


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
                    client.submit(run_task, config, index, method, pure=False): (index, method)
                    for index, method in tasks
                }
                for future in as_completed(futures):
                    task = futures[future]
                    try:
                        row = future.result()
                    except KilledWorker as error:
                        row = failed_row(
                            config, *task, "solver_error",
                            f"the worker died twice (dask KilledWorker: {error})",
                            _params(config, task[0]),
                        )
                    except Exception as error:  # noqa: BLE001 - recorded, never lost
                        row = failed_row(
                            config, *task, "solver_error",
                            f"{type(error).__name__}: {error}", _params(config, task[0]),
                        )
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
