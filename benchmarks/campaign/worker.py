"""``python -m benchmarks.campaign.worker``: one run in a fresh interpreter.

Reads ``{"config": ..., "index": I, "method": M}`` (JSON) on stdin and prints the row as one
JSON line. Every engine runs each task this way (:func:`run_isolated`), and so does a run
alone: the same fresh process, started with the same fixed environment and without
address-space randomisation, whatever ran before it. numpy's and OpenBLAS's SIMD reductions
depend on the alignment of their arrays, so a long-lived worker whose heap has seen other
runs differs from a fresh one in the last digits (measured: one row in six on a 3-variant
campaign, before this). A residual run-to-run difference remains, cause not found: the same
task run again in a fresh worker gave a different last digit once in four tries (final
position error 0.299705931592775 against 0.2997059315927749 m); causes, successes and
integer counts agreed in every repetition.
"""

from __future__ import annotations

import compileall
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from benchmarks.campaign.ranges import VariantRanges
from benchmarks.campaign.runs import CampaignConfig

REPOSITORY = Path(__file__).resolve().parents[2]
"""The checkout the workers import ``benchmarks`` and ``coop`` from."""

_KEPT = ("PATH", "HOME", "LANG", "LC_ALL", "TMPDIR", "VIRTUAL_ENV")


class WorkerDied(RuntimeError):
    """The worker process ended without a row (killed, crashed)."""


def worker_environment() -> dict[str, str]:
    """The fixed environment of a worker: a few variables kept, the rest set here.

    One BLAS thread (the runs are small and the engines run one process per core), a
    fixed hash seed and no bytecode writing (the code is compiled once by
    :func:`prepare_workers`), so that every worker process starts alike.
    """
    env = {name: os.environ[name] for name in _KEPT if name in os.environ}
    env.update(
        PYTHONPATH=str(REPOSITORY),
        PYTHONHASHSEED="0",
        PYTHONDONTWRITEBYTECODE="1",
        OPENBLAS_NUM_THREADS="1",
        OMP_NUM_THREADS="1",
        MKL_NUM_THREADS="1",
    )
    return env


def task_payload(config: CampaignConfig, index: int, method: str) -> str:
    """The worker's stdin for one task."""
    return json.dumps({"config": config.identity(), "index": int(index), "method": method})


def worker_command() -> list[str]:
    """The command of a worker process: without address-space randomisation if possible.

    With ASLR the addresses of the libraries' buffers move from one process to the next,
    and with them the alignment the SIMD reductions see. Linux's ``setarch -R`` turns the
    randomisation off for the worker alone (see the module's note on what remains).
    """
    command = [sys.executable, "-m", "benchmarks.campaign.worker"]
    setarch = shutil.which("setarch")
    if sys.platform.startswith("linux") and setarch is not None:
        return [setarch, platform.machine(), "--addr-no-randomize", *command]
    return command


def parse_row(stdout: str, returncode: int, stderr: str) -> dict:
    """The row a worker printed, or :class:`WorkerDied` with the reason."""
    lines = stdout.strip().splitlines()
    if returncode == 0 and lines:
        try:
            return json.loads(lines[-1])
        except ValueError:
            pass
    tail = " | ".join(stderr.strip().splitlines()[-3:])
    raise WorkerDied(f"the worker process ended without a row (exit code {returncode}) {tail}")


def prepare_workers() -> None:
    """Compile the checkout's modules, so that every worker loads the same bytecode.

    A process that compiles a changed module allocates differently from one that loads its
    cached bytecode, and that alone can move the last digit of a run (the alignment of
    the arrays numpy and OpenBLAS reduce): the first run after an edit would differ from
    the next.
    """
    for package in ("benchmarks", "coop", "hqp"):
        compileall.compile_dir(str(REPOSITORY / package), quiet=1)


def start_worker(config: CampaignConfig, index: int, method: str) -> subprocess.Popen:
    """Start the worker process of one task (stdin, stdout, stderr on temporary files)."""
    payload = tempfile.TemporaryFile("w+")  # noqa: SIM115 - closed once the child has it
    payload.write(task_payload(config, index, method))
    payload.seek(0)
    output = tempfile.TemporaryFile("w+")  # noqa: SIM115 - closed by finish_worker
    errors = tempfile.TemporaryFile("w+")  # noqa: SIM115
    process = subprocess.Popen(
        worker_command(), stdin=payload, stdout=output, stderr=errors, text=True,
        cwd=REPOSITORY, env=worker_environment(),
    )
    payload.close()
    process.files = (output, errors)  # type: ignore[attr-defined]
    return process


def finish_worker(process: subprocess.Popen) -> dict:
    """The row of a worker that has ended, or :class:`WorkerDied`."""
    texts = []
    for handle in process.files:  # type: ignore[attr-defined]
        handle.seek(0)
        texts.append(handle.read())
        handle.close()
    return parse_row(texts[0], process.returncode, texts[1])


def run_isolated(config: CampaignConfig, index: int, method: str, timeout: float) -> dict:
    """Run one task in a fresh worker process and return its row (a run alone).

    Raises:
        WorkerDied: The process died or printed no row.
        subprocess.TimeoutExpired: It outlived ``timeout`` [s] (it is killed).
    """
    process = start_worker(config, index, method)
    try:
        process.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()
        try:
            finish_worker(process)  # closes its files
        except WorkerDied:
            pass
        raise
    return finish_worker(process)


def config_from_identity(values: dict) -> CampaignConfig:
    """The :class:`CampaignConfig` of :meth:`CampaignConfig.identity`."""
    values = dict(values)
    values["ranges"] = VariantRanges.from_mapping(values["ranges"])
    return CampaignConfig(**values)


def main() -> None:
    from benchmarks.campaign.runs import run_task
    from benchmarks.campaign.store import dumps

    task = json.loads(sys.stdin.read())
    row = run_task(config_from_identity(task["config"]), task["index"], task["method"])
    sys.stdout.write(dumps(row) + "\n")
    sys.stdout.flush()


if __name__ == "__main__":
    main()
