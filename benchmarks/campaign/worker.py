"""The campaign's worker process (``python -c WORKER_START``): one run in a fresh interpreter.

Reads ``{"config": ..., "index": I, "method": M}`` (JSON) on stdin and prints the row as one
JSON line. Every engine runs each task this way (:func:`run_isolated`), and so does a run
alone, so that a row is bit-identical whichever engine ran it. Two things made rows differ
(measured, see docs/campaigns.md):

* The heap layout. OpenBLAS's AVX kernels (its Haswell and Sandybridge cores) round
  differently with the alignment of their arrays, which depends on everything the process
  allocated before: one run gave two different last digits in processes that differed
  only by a 56-byte allocation or one more environment variable. With OpenBLAS's SSE3
  Prescott core that metric agreed but others of the row did not: OpenBLAS is one source,
  not the only one. Every worker therefore starts alike: the same command,
  the same environment (:func:`worker_environment`, nothing inherited), no address-space
  randomisation, the same bytecode (:func:`prepare_workers`), the same numba cache
  (:func:`warm_up_compiled_kernels`), no subprocess of its own
  (``MUJOCO_GL=disable``: see :func:`worker_environment`), no entropy from the
  operating system in numpy's unseeded generators (:data:`WORKER_START`): scipy.stats
  writes random samples into its docstrings at import, and their lengths moved the heap;
  and no clarabel, whose Rust hash keys come from the OS as it loads (same place).
* The wall clock. The library bounds each level QP by time as well as by iterations
  (``hqp.solvers.level_qp.qp_budget``): proxsuite starts no further fresh attempt once a
  QP's time is spent (``hqp/solvers/proxsuite_backend.py``, ``ProxsuiteBackend.solve``) and
  DAQP stops at its ``time_limit`` (``hqp/solvers/daqp_level.py``), so a worker descheduled
  on a loaded machine could take another path. The worker keeps the iteration limits and
  drops the time limits (:func:`without_wall_clock_qp_limits`); a run's own wall-time
  budget (``--run-time-budget``) and the engines' kill past it still bound it.
"""

from __future__ import annotations

import compileall
import importlib
import json
import math
import os
import platform
import shutil
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

from benchmarks.campaign.ranges import VariantRanges
from benchmarks.campaign.runs import CampaignConfig, planner_settings
from benchmarks.campaign.variants import draw_variant
from coop import PlannerSettings

REPOSITORY = Path(__file__).resolve().parents[2]
"""The checkout the workers import ``benchmarks`` and ``coop`` from."""

TEST_KILL_VARIABLE = "COOP_CAMPAIGN_TEST_KILL"
"""Test-only hook, read by the worker alone: ``{"index": I, "method": M, "how": H,
"record": DIR}`` (JSON) makes the worker of task ``(I, M)`` write one file to ``DIR`` and
die at its start, by ``SIGKILL`` (``H = "sigkill"``) or ``os._exit(3)`` (``"exit"``).
Nothing in the campaign sets it; the engines only pass it on to their workers."""

_PASSED_ON = ("OPENBLAS_CORETYPE", TEST_KILL_VARIABLE)
"""The only variables a worker inherits, when set: a pinned OpenBLAS core (for identical
rows on a cluster of different CPUs) and the test hook."""

_QP_BUDGET_USERS = (
    "hqp.solvers.proxsuite_backend",
    "hqp.solvers.daqp_level",
    "hqp.solvers.daqp_hierarchy",
    "hqp.solvers.daqp_certified",
    "hqp.solvers.qpsolvers_backend",
)
"""The library's modules that bound their QPs with ``qp_budget`` (iterations and time)."""


FIXED_ENTROPY = 0x5EED_5EED_5EED_5EED_5EED_5EED_5EED_5EED
"""The entropy numpy's unseeded generators draw in a worker, in place of the OS's."""

WORKER_START = (
    "import json, secrets, sys\n"
    f"secrets.randbits = lambda bits: {FIXED_ENTROPY} % (1 << bits)\n"
    "task = json.loads(sys.stdin.read())\n"
    "if 'clarabel' not in task['config']['solver']:\n"
    "    sys.modules['clarabel'] = None\n"
    "from benchmarks.campaign.worker import main\n"
    "main(task)\n"
)
"""The code a worker process runs (``python -c``): numpy's entropy fixed, then :func:`main`.

``numpy.random.default_rng()`` without a seed draws its entropy from the operating system
(``secrets.randbits``). ``import scipy.stats`` calls it: it writes a random sample's
``repr`` into the docstrings of its new distributions (``_generate_example``), so the
lengths of those strings, and with them every later allocation, differed from one worker to
the next. Measured on variant 0, iterative: one worker in four to ten gave another last digit
(final orientation error 0.021615298325951667 against 0.021615298325951472 rad); with the
OS's random bytes replaced by fixed ones, 10 of 10 agreed. The entropy is fixed before
numpy binds ``secrets.randbits`` (``numpy.random`` imports it once), and before anything
imports scipy (the package's ``__init__`` does, through the summary), hence ``-c`` and not
``-m``. Nothing in a worker needs secret random numbers. Every random draw of a run is
seeded from ``(seed, index)`` (:func:`benchmarks.campaign.variants.draw_variant`); only what
nothing seeds changes.

A worker also keeps ``clarabel`` out (``qpsolvers`` then lists it as unavailable) unless
the campaign's stack solver is clarabel's (``qpsolvers:clarabel``). clarabel (Rust) takes
random hash-map keys from the OS as it loads, which Python cannot seed, and that moved the
later heap: with numpy's entropy fixed, 2 bilateral workers of 10 started in pairs still gave
another last digit, 0 of 8 with clarabel kept out; on frictional contacts 7 rows of 32, 0 of
32 with it kept out. Apart from that solver only the grasp-force optimisation's exact cone
uses it (``GraspForceSettings(cone="soc")``, ``coop/model/grasp_cones.py``), and a campaign
never asks for it: its runs take :class:`coop.PlannerSettings`' default grasp-force design,
the pyramid QP (daqp), whose infeasibility diagnosis is daqp's too. :func:`main` checks that
before the run (:func:`uses_clarabel`), so a later option cannot make a run lose its solver
silently."""


class WorkerDied(RuntimeError):
    """The worker process ended without a row (killed, crashed)."""


def worker_environment() -> dict[str, str]:
    """The environment of every worker: fixed values, inherited only for :data:`_PASSED_ON`.

    The environment is the first thing a Python process copies to its heap
    (``os.environ``), so a variable more or a longer ``PATH`` moves every later
    allocation, and with it the alignment the BLAS kernels see. One BLAS thread (the runs
    are small and the engines run one process per core), a fixed hash seed and no
    bytecode writing (:func:`prepare_workers` compiles the code before each start). No MuJoCo
    rendering: with it, ``import mujoco`` imports ``glfw``, which starts a subprocess to
    read the GLFW library's version and reads its answer through pipes, and that left the
    heap different in every worker (measured: the address of the same numpy array after
    the imports differed in 3 workers out of 3, against 10 out of 10 the same without it).
    """
    env = {
        "PATH": os.defpath,
        "LC_ALL": "C.UTF-8",
        "PYTHONPATH": str(REPOSITORY),
        "PYTHONHASHSEED": "0",
        "PYTHONDONTWRITEBYTECODE": "1",
        "OPENBLAS_NUM_THREADS": "1",
        "OMP_NUM_THREADS": "1",
        "MKL_NUM_THREADS": "1",
        "MUJOCO_GL": "disable",
    }
    env.update({name: os.environ[name] for name in _PASSED_ON if name in os.environ})
    return env


def without_wall_clock_qp_limits() -> None:
    """Bound the library's level QPs by iterations only, in this process.

    Replaces ``qp_budget`` in the modules of :data:`_QP_BUDGET_USERS` by the same budget
    with an infinite time limit. Where no QP outlives its time limit (an unloaded
    machine) the runs take the same path as with the library's budgets, so they are
    unchanged; on a loaded one they no longer depend on how the process was scheduled.

    Raises:
        RuntimeError: A module no longer takes ``qp_budget`` from
            ``hqp.solvers.level_qp`` (the library moved: the limit would stay).
    """
    from hqp.solvers import level_qp

    library_budget = level_qp.qp_budget

    def iteration_budget(variables: int, rows: int) -> level_qp.LevelQPBudget:
        return level_qp.LevelQPBudget(library_budget(variables, rows).iterations, math.inf)

    for name in _QP_BUDGET_USERS:
        module = importlib.import_module(name)
        if getattr(module, "qp_budget", None) is not library_budget:
            raise RuntimeError(
                f"{name} no longer bounds its QPs with hqp.solvers.level_qp.qp_budget: the "
                "campaign worker cannot drop their wall-clock limits (benchmarks.campaign.worker)"
            )
        module.qp_budget = iteration_budget


def task_payload(config: CampaignConfig, index: int, method: str) -> str:
    """The worker's stdin for one task."""
    return json.dumps({"config": config.identity(), "index": int(index), "method": method})


def worker_command() -> list[str]:
    """The command of a worker process: without address-space randomisation if possible.

    With ASLR the addresses of the libraries' buffers move from one process to the next,
    and with them the alignment the SIMD reductions see. Linux's ``setarch -R`` turns the
    randomisation off for the worker alone.
    """
    command = [sys.executable, "-c", WORKER_START]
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


_warmed_up = False


def warm_up_compiled_kernels() -> None:
    """Fill the on-disk cache of the library's numba kernels before any worker starts.

    ``hqp.solvers._kernels`` compiles on first use and caches the machine code on disk.
    A worker that compiles a kernel allocates far more than one that loads it from the
    cache, which moves its heap, so the first workers after an install or an edit would
    give other rows than the later ones. One warm-up process (the worker's command and
    environment) runs a few iterations of both planners on the nominal three_pa10 and
    two_panda scenarios first; then every worker loads the same cache. Once per process.
    """
    global _warmed_up
    if _warmed_up:
        return
    code = (
        "from coop import IterativePlanner, PlannerSettings, TwoStagePlanner\n"
        "from coop.scenarios import three_pa10, two_panda\n"
        "for make in (three_pa10, two_panda):\n"
        "    settings = PlannerSettings(max_iterations=3)\n"
        "    IterativePlanner(make(), settings).run()\n"
        "    TwoStagePlanner(make(), settings).run()\n"
    )
    command = worker_command()[:-2] + ["-c", code]
    subprocess.run(command, cwd=REPOSITORY, env=worker_environment(), check=True,
                   capture_output=True, timeout=900)
    _warmed_up = True


def start_worker(config: CampaignConfig, index: int, method: str) -> subprocess.Popen:
    """Start the worker process of one task (stdin, stdout, stderr on temporary files).

    The checkout is compiled first (:func:`prepare_workers`, a few ms when nothing
    changed), here and not once per campaign: on a Dask worker, or for a run alone after
    an edit, a stale bytecode file would make that worker's heap differ. So are the
    library's compiled kernels, once (:func:`warm_up_compiled_kernels`).
    """
    prepare_workers()
    warm_up_compiled_kernels()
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


def _test_kill_hook(index: int, method: str) -> None:
    """Die here if :data:`TEST_KILL_VARIABLE` names this task (tests only)."""
    text = os.environ.get(TEST_KILL_VARIABLE)
    if not text:
        return
    hook = json.loads(text)
    if (hook["index"], hook["method"]) != (index, method):
        return
    record = Path(hook["record"])
    record.mkdir(parents=True, exist_ok=True)
    (record / f"attempt-{os.getpid()}").write_text(f"{index} {method}\n")
    sys.stderr.write(f"{TEST_KILL_VARIABLE}: the worker of {index} {method} dies here\n")
    sys.stderr.flush()
    if hook["how"] == "exit":
        os._exit(3)
    os.kill(os.getpid(), signal.SIGKILL)


def uses_clarabel(settings: PlannerSettings) -> bool:
    """Whether a run with these settings may call clarabel.

    Through the stacks' solver (``qpsolvers:clarabel``) or the grasp-force design: the exact
    cone (``cone="soc"``) or a pyramid QP through clarabel. The design counts even where the
    force reference does not optimise grasp forces (bilateral contacts): an overestimate is
    safe, a worker then refuses to run.
    """
    design = settings.grasp_design
    return "clarabel" in settings.solver or design.cone == "soc" or design.solver == "clarabel"


def _check_clarabel_kept_out_only_if_unused(config: CampaignConfig, index: int) -> None:
    """Refuse a run that needs clarabel in a worker that kept it out (:data:`WORKER_START`).

    Raises:
        RuntimeError: clarabel is kept out of this process and the run would call it.
    """
    if sys.modules.get("clarabel", False) is not None:  # imported, or importable
        return
    params = draw_variant(config.ranges, config.seed, index).params
    if uses_clarabel(planner_settings(config, params)):
        raise RuntimeError(
            "benchmarks.campaign.worker: this run calls clarabel (its stack solver or its "
            "grasp-force design), which WORKER_START keeps out of the worker when the solver "
            f"{config.solver!r} does not name it; extend WORKER_START's condition"
        )


def _check_fixed_entropy() -> None:
    """Refuse to run in a process that did not start with :data:`WORKER_START`."""
    import numpy.random.bit_generator

    if numpy.random.bit_generator.randbits(128) != FIXED_ENTROPY:
        raise RuntimeError(
            "benchmarks.campaign.worker: numpy draws its entropy from the OS in this process, "
            "so its heap, and a row's last digits, would differ from other workers'; start "
            "workers with worker_command() (python -c WORKER_START), not python -m"
        )


def main(task: dict | None = None) -> None:
    """Run the task (read from stdin if not given) and print its row."""
    from benchmarks.campaign.runs import run_task
    from benchmarks.campaign.store import dumps

    _check_fixed_entropy()
    if task is None:
        task = json.loads(sys.stdin.read())
    _test_kill_hook(task["index"], task["method"])
    without_wall_clock_qp_limits()
    config = config_from_identity(task["config"])
    _check_clarabel_kept_out_only_if_unused(config, task["index"])
    row = run_task(config, task["index"], task["method"])
    sys.stdout.write(dumps(row) + "\n")
    sys.stdout.flush()


if __name__ == "__main__":
    main()
