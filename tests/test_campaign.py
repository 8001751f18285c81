"""Campaigns (issue 10): ranges, variants, the results file, the summary, the engines.

Kept short: 3 variants at a reduced iteration budget.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import binomtest

from benchmarks.campaign import (
    CampaignConfig,
    LocalEngine,
    RangesError,
    VariantRanges,
    draw_variant,
    run_campaign,
    summarise,
    wilson_interval,
)
from benchmarks.campaign.store import ResultsFile, dumps
from benchmarks.campaign.variants import InvalidVariant, build_variant

ROOT = Path(__file__).resolve().parents[1]
SHORT = 150  # iterations: enough for rows that differ, cheap enough for the suite


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


# -- ranges ---------------------------------------------------------------------------


def test_ranges_defaults_and_toml_override(tmp_path):
    defaults = VariantRanges()
    assert defaults.object_mass_factor == (0.7, 1.3)
    ranges = VariantRanges.from_toml(
        write(tmp_path / "r.toml", "object_mass_factor = [0.9, 1.1]\nwrench_pulse_count = [1, 1]\n")
    )
    assert ranges.object_mass_factor == (0.9, 1.1)
    assert ranges.wrench_pulse_count == (1, 1)
    assert ranges.viscous_friction == defaults.viscous_friction
    nested = VariantRanges.from_toml(
        write(tmp_path / "n.toml", "[ranges]\nforce_noise_std = [0, 0]\n")
    )
    assert nested.force_noise_std == (0.0, 0.0)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("mass_factor = [0.9, 1.1]\n", r"unknown range name\(s\) \['mass_factor'\]"),
        ("object_mass_factor = [1.2, 0.8]\n", "object_mass_factor: min 1.2 > max 0.8"),
        ("object_mass_factor = [-0.1, 1.0]\n", "object_mass_factor must be > 0"),
        ("viscous_friction = [-1.0, 1.0]\n", "viscous_friction must be >= 0"),
        ("goal_offset_x = 0.1\n", r"goal_offset_x must be \[min, max\]"),
        ("goal_offset_x = [0, 'a']\n", "two finite numbers"),
        ("wrench_pulse_count = [0, 1.5]\n", "integers"),
        ("this is not toml", "cannot read it"),
    ],
)
def test_bad_ranges_are_named(tmp_path, text, match):
    with pytest.raises(RangesError, match=match):
        VariantRanges.from_toml(write(tmp_path / "bad.toml", text))


def test_bad_ranges_stop_the_cli_before_anything_runs(tmp_path):
    bad = write(tmp_path / "bad.toml", "object_mass_factor = [1.2, 0.8]\n")
    out = tmp_path / "out"
    result = subprocess.run(
        [sys.executable, "-m", "benchmarks.campaign", "--variants", "3", "--out", str(out),
         "--ranges", str(bad)],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )
    assert result.returncode == 2
    assert "object_mass_factor: min 1.2 > max 0.8" in result.stderr
    assert not out.exists()


# -- variants -------------------------------------------------------------------------


def test_variants_depend_on_seed_and_index_only():
    ranges = VariantRanges()
    first = draw_variant(ranges, 7, 3)
    np.random.seed(123)  # noqa: NPY002 - the global state must not matter
    draw_variant(ranges, 7, 2)
    assert draw_variant(ranges, 7, 3) == first
    assert draw_variant(ranges, 7, 4).params != first.params
    assert draw_variant(ranges, 8, 3).params != first.params
    for name, (low, high) in ranges.as_dict().items():
        if name in first.params:
            assert low <= first.params[name] <= high, name
    fixed = VariantRanges(object_mass_factor=(1.1, 1.1))
    assert draw_variant(fixed, 0, 0).params["object_mass_factor"] == 1.1
    with pytest.raises(ValueError, match="index"):
        draw_variant(ranges, 0, -1)


def test_a_variant_draws_the_same_numbers_in_another_process():
    code = (
        "import json; from benchmarks.campaign import VariantRanges, draw_variant; "
        "print(json.dumps(draw_variant(VariantRanges(), 11, 5).params, sort_keys=True))"
    )
    other = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                           text=True, check=True, timeout=120).stdout.strip()
    assert other == json.dumps(draw_variant(VariantRanges(), 11, 5).params, sort_keys=True)


def test_an_obstacle_on_the_start_is_invalid_with_its_reason():
    params = draw_variant(VariantRanges(), 0, 0).params
    params.update(obstacle_offset_x=0.0, obstacle_offset_y=0.0, obstacle_offset_z=-0.025,
                  obstacle_scale_z=1.0)  # board underside 5 mm above the box
    with pytest.raises(InvalidVariant, match="within the safety distance"):
        build_variant("three_pa10", params)


# -- results file ---------------------------------------------------------------------


def test_results_file_cuts_a_torn_last_line(tmp_path):
    store = ResultsFile(tmp_path / "results.jsonl")
    rows = [{"index": i, "method": "iterative", "value": 0.1 * i} for i in range(3)]
    for row in rows:
        store.append(row)
    with open(store.path, "ab") as handle:
        handle.write(dumps({"index": 3, "method": "iterative"}).encode()[:10])  # a kill
    loaded = ResultsFile(store.path).load()
    assert list(loaded.values()) == rows
    assert store.path.read_bytes().endswith(b"\n")
    assert len(store.path.read_bytes().splitlines()) == 3
    with open(store.path, "ab") as handle:
        handle.write(b"garbage\n" + dumps(rows[0]).encode() + b"\n")
    with pytest.raises(Exception, match="line 4 is not a result row"):
        ResultsFile(store.path).load()


# -- summary --------------------------------------------------------------------------


def test_wilson_interval_against_its_closed_form_and_limits():
    low, high = wilson_interval(8, 10)
    # (p + z^2/2n -+ z sqrt(p(1-p)/n + z^2/4n^2)) / (1 + z^2/n), z = 1.96: 0.4902, 0.9433
    assert low == pytest.approx(0.4901625, abs=1e-6)
    assert high == pytest.approx(0.9433178, abs=1e-6)
    assert wilson_interval(0, 20)[0] == 0.0 and wilson_interval(20, 20)[1] == 1.0
    assert wilson_interval(0, 0) == (0.0, 1.0)


def fake_row(index, method, success, cause=None):
    metrics = None if cause in ("invalid", "solver_error") else {
        name: float(index) for name in (
            "final_position_error_m", "final_orientation_error_rad", "min_obstacle_distance_m",
            "min_pair_distance_m", "collision_steps", "contact_loss_steps",
            "max_closure_error_m", "force_rms_error_N", "max_joint_limit_excess_rad",
            "torque_saturation_steps", "iterations")
    }
    return {"index": index, "method": method, "success": success, "failure_cause": cause,
            "metrics": metrics, "timing": {"run_wall_time_s": 1.0} if metrics else None}


def test_summary_counts_causes_and_pairs():
    rows = []
    outcomes = {0: (True, True), 1: (True, False), 2: (True, False), 3: (False, False),
                4: (True, True)}
    for i, (a, b) in outcomes.items():
        rows.append(fake_row(i, "iterative", a, None if a else "collision"))
        rows.append(fake_row(i, "two_stage", b, None if b else "contact_loss"))
    rows += [fake_row(5, "iterative", False, "invalid"), fake_row(5, "two_stage", False, "invalid")]
    summary = summarise(rows, 6)
    iterative, two_stage = summary["methods"]["iterative"], summary["methods"]["two_stage"]
    assert (iterative["trials"], iterative["successes"]) == (5, 4)
    assert iterative["wilson_95"] == list(wilson_interval(4, 5))
    assert two_stage["failures_by_cause"]["contact_loss"] == 3
    assert two_stage["failures_by_cause"]["invalid"] == 1
    assert iterative["metrics"]["iterations"]["median"] == 2.0
    assert iterative["metrics"]["iterations"]["p95"] == pytest.approx(np.percentile(range(5), 95))
    paired = summary["paired"]
    assert (paired["pairs"], paired["both"], paired["neither"]) == (5, 2, 1)
    assert paired["only_iterative_variants"] == [1, 2] and paired["only_two_stage"] == 0
    assert paired["mcnemar_exact_p"] == pytest.approx(binomtest(2, 2, 0.5).pvalue)
    assert summary["invalid_variants"] == [5]


# -- the runs and the engines ---------------------------------------------------------


def short_config(**changes) -> CampaignConfig:
    values = {"scenario": "three_pa10", "variants": 3, "seed": 5, "max_iterations": SHORT}
    values.update(changes)
    return CampaignConfig(**values)


def without_timing(rows):
    return [{k: v for k, v in row.items() if k != "timing"} for row in rows]


def assert_same_rows(rows, expected):
    """Bit-identical rows, timings aside: the same keys, and every string, bool, integer
    and float the same (floats compared by their bits, so that 0.0 and -0.0 differ)."""
    assert len(rows) == len(expected)
    for row, reference in zip(without_timing(rows), without_timing(expected), strict=True):
        _assert_same(row, reference, f"row {reference['index']} {reference['method']}")


def _assert_same(value, reference, where):
    if isinstance(reference, dict):
        assert isinstance(value, dict) and set(value) == set(reference), where
        for key in reference:
            _assert_same(value[key], reference[key], f"{where}.{key}")
    elif isinstance(reference, list):
        assert isinstance(value, list) and len(value) == len(reference), where
        for k, (a, b) in enumerate(zip(value, reference, strict=True)):
            _assert_same(a, b, f"{where}[{k}]")
    elif isinstance(reference, float):
        assert isinstance(value, float) and value.hex() == reference.hex(), (
            f"{where}: {value!r} != {reference!r}"
        )
    else:
        assert type(value) is type(reference) and value == reference, where


def read_rows(directory: Path) -> list[dict]:
    return [json.loads(line) for line in (directory / "results.jsonl").read_text().splitlines()]


@pytest.fixture(scope="module")
def local_campaign(tmp_path_factory):
    out = tmp_path_factory.mktemp("local")
    summary = run_campaign(short_config(), out, LocalEngine(2))
    return out, summary


def test_local_campaign_writes_every_row_once_and_its_summary(local_campaign):
    out, summary = local_campaign
    rows = read_rows(out)
    keys = sorted((r["index"], r["method"]) for r in rows)
    assert keys == [(i, m) for i in range(3) for m in ("iterative", "two_stage")]
    for row in rows:
        assert row["failure_cause"] in (None, "collision", "contact_loss", "joint_limit",
                                        "not_converged", "solver_error", "invalid")
        assert row["success"] == (row["failure_cause"] is None)
        if row["metrics"] is not None:
            assert row["metrics"]["iterations"] <= 3 * SHORT
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk["runs"] == 6 and on_disk["methods"] == summary["methods"]
    for name in ("report.html", "success_rates.png", "failure_causes.png", "metrics.png"):
        assert (out / name).stat().st_size > 0
    # A rerun finds everything done and writes nothing.
    again = run_campaign(short_config(), out, LocalEngine(2), report=False)
    assert again["runs_this_session"] == 0 and read_rows(out) == rows


def test_a_run_alone_gives_the_campaign_row(local_campaign):
    from benchmarks.campaign.worker import run_isolated

    out, _ = local_campaign
    ran = [r for r in read_rows(out) if r["metrics"] is not None]
    assert ran, "no valid variant to compare"
    # One after the other (the engines' concurrency is compared by the dask test).
    alone = [run_isolated(short_config(), r["index"], r["method"], timeout=600) for r in ran]
    assert [r["failure_cause"] for r in alone] == [r["failure_cause"] for r in ran]
    assert_same_rows(alone, ran)


def test_a_directory_of_another_campaign_is_refused(local_campaign):
    from benchmarks.campaign.store import CampaignDirectoryError

    out, _ = local_campaign
    with pytest.raises(CampaignDirectoryError, match="differs in"):
        run_campaign(short_config(seed=6), out, LocalEngine(1))


def test_dask_local_cluster_gives_the_local_rows(local_campaign, tmp_path):
    from benchmarks.campaign import DaskEngine

    out, _ = local_campaign
    run_campaign(short_config(), tmp_path, DaskEngine(2), report=False)
    key = lambda row: (row["index"], row["method"])  # noqa: E731
    rows, expected = sorted(read_rows(tmp_path), key=key), sorted(read_rows(out), key=key)
    assert [key(r) for r in rows] == [key(r) for r in expected]
    assert [r["failure_cause"] for r in rows] == [r["failure_cause"] for r in expected]
    assert_same_rows(rows, expected)


def test_a_killed_campaign_resumes_with_every_row_once(local_campaign, tmp_path):
    out, _ = local_campaign
    command = [sys.executable, "-m", "benchmarks.campaign", "--variants", "3", "--seed", "5",
               "--max-iterations", str(SHORT), "--workers", "1", "--out", str(tmp_path),
               "--no-report"]
    process = subprocess.Popen(command, cwd=ROOT, stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL, start_new_session=True)
    results = tmp_path / "results.jsonl"
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and not (results.exists() and results.read_bytes().count(
            b"\n") >= 2):
        time.sleep(0.2)
    os.killpg(process.pid, signal.SIGKILL)  # the campaign and its worker, mid-run
    process.wait()
    before = results.read_bytes().count(b"\n")
    assert 2 <= before < 6
    with open(results, "ab") as handle:  # as if the kill tore a line being written
        handle.write(b'{"index": 2, "meth')
    subprocess.run(command, cwd=ROOT, check=True, capture_output=True, timeout=600)
    rows = read_rows(tmp_path)
    keys = [(r["index"], r["method"]) for r in rows]
    assert sorted(keys) == sorted(set(keys)) and len(keys) == 6
    key = lambda row: (row["index"], row["method"])  # noqa: E731
    assert_same_rows(sorted(rows, key=key), sorted(read_rows(out), key=key))


def kill_hook(monkeypatch, index: int, method: str, how: str) -> Path:
    """Make the worker of ``(index, method)`` die (the worker's test hook); the directory
    where each of its attempts leaves one file.

    The workers of a campaign under the hook all have it in their environment, so that
    campaign's other rows are compared with another campaign under a hook value of the
    same length (the environment's size moves the heap: see benchmarks.campaign.worker):
    ``mkdtemp`` names of one length.
    """
    from benchmarks.campaign.worker import TEST_KILL_VARIABLE

    record = Path(tempfile.mkdtemp(prefix="kill-"))
    hook = {"index": index, "method": method, "how": how, "record": str(record)}
    monkeypatch.setenv(TEST_KILL_VARIABLE, json.dumps(hook))
    return record


def test_the_kill_hook_is_read_in_the_worker_only(monkeypatch):
    from benchmarks.campaign.worker import TEST_KILL_VARIABLE, worker_environment

    monkeypatch.setenv("PATH", "/somewhere/else:" + os.environ.get("PATH", ""))
    monkeypatch.setenv("SOME_VARIABLE", "x")
    plain = worker_environment()
    assert TEST_KILL_VARIABLE not in plain and "SOME_VARIABLE" not in plain
    assert plain["PATH"] == os.defpath and plain["MUJOCO_GL"] == "disable"
    kill_hook(monkeypatch, 0, "iterative", "sigkill")
    hooked = worker_environment()
    assert json.loads(hooked.pop(TEST_KILL_VARIABLE))["method"] == "iterative"
    assert hooked == plain
    source = (ROOT / "benchmarks" / "campaign").glob("*.py")
    readers = [path.name for path in source if "TEST_KILL_VARIABLE)" in path.read_text()]
    assert readers == ["worker.py"]


@pytest.fixture(scope="module")
def killed_campaigns(tmp_path_factory):
    """A 2-variant campaign on each engine whose worker of (0, two_stage) is SIGKILLed."""
    from benchmarks.campaign import DaskEngine

    runs = {}
    with pytest.MonkeyPatch.context() as monkeypatch:
        for name, engine in (("local", LocalEngine(2)), ("dask", DaskEngine(2))):
            record = kill_hook(monkeypatch, 0, "two_stage", "sigkill")
            out = tmp_path_factory.mktemp(f"killed_{name}")
            summary = run_campaign(short_config(variants=2), out, engine, report=False)
            runs[name] = (read_rows(out), sorted(record.iterdir()), summary)
            shutil.rmtree(record)
    return runs


@pytest.mark.parametrize("engine", ["local", "dask"])
def test_a_dying_worker_costs_its_run_after_one_retry(killed_campaigns, engine):
    rows, attempts, summary = killed_campaigns[engine]
    keys = sorted((r["index"], r["method"]) for r in rows)
    assert keys == [(i, m) for i in range(2) for m in ("iterative", "two_stage")]
    assert summary["complete"] is True
    dead = next(r for r in rows if (r["index"], r["method"]) == (0, "two_stage"))
    assert dead["failure_cause"] == "solver_error" and dead["metrics"] is None
    assert "died twice" in dead["reason"] and "exit code -9" in dead["reason"]
    assert "COOP_CAMPAIGN_TEST_KILL" in dead["reason"]  # the worker's last words
    assert len(attempts) == 2  # the first attempt and exactly one retry
    for row in rows:
        if row is not dead:
            assert row["reason"] is None or "died" not in row["reason"]


def test_the_rows_a_dying_worker_spares_agree_across_engines(killed_campaigns):
    key = lambda row: (row["index"], row["method"])  # noqa: E731
    local, dask = (sorted(killed_campaigns[e][0], key=key) for e in ("local", "dask"))
    assert any(r["metrics"] is not None for r in local)
    assert_same_rows(dask, local)


def test_a_worker_that_exits_without_a_row_is_retried_once(monkeypatch):
    record = kill_hook(monkeypatch, 0, "iterative", "exit")
    engine = LocalEngine(1)
    rows = [row for _, row in engine.run(short_config(variants=1), [(0, "iterative")])]
    assert len(rows) == 1 and rows[0]["failure_cause"] == "solver_error"
    assert "died twice" in rows[0]["reason"] and "exit code 3" in rows[0]["reason"]
    assert len(list(record.iterdir())) == 2
    shutil.rmtree(record)
    assert not math.isnan(rows[0]["params"]["object_mass_factor"])


def test_the_worker_bounds_the_qps_by_iterations_only():
    code = (
        "import math\n"
        "from hqp.solvers import daqp_level, level_qp, proxsuite_backend\n"
        "from benchmarks.campaign.worker import without_wall_clock_qp_limits\n"
        "library = level_qp.qp_budget(12, 30)\n"
        "assert proxsuite_backend.qp_budget(12, 30) == library and library.seconds < 1\n"
        "without_wall_clock_qp_limits()\n"
        "for module in (proxsuite_backend, daqp_level):\n"
        "    budget = module.qp_budget(12, 30)\n"
        "    assert budget.iterations == library.iterations, budget\n"
        "    assert math.isinf(budget.seconds), budget\n"
        "assert level_qp.qp_budget(12, 30) == library\n"
        "print('ok')\n"
    )
    result = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                            text=True, timeout=120)
    assert result.returncode == 0 and result.stdout.strip() == "ok", result.stderr


def test_every_library_module_that_takes_qp_budget_loses_its_time_limit_in_a_worker():
    """The worker's list is every module of hqp that imports ``qp_budget`` (read by AST)."""
    import ast

    from benchmarks.campaign.worker import _QP_BUDGET_USERS

    importers = set()
    for path in sorted((ROOT / "hqp").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and any(a.name == "qp_budget" for a in node.names):
                parts = path.relative_to(ROOT).with_suffix("").parts
                importers.add(".".join(parts))
    assert importers == set(_QP_BUDGET_USERS)


def test_workers_fix_the_entropy_scipy_stats_writes_into_its_docstrings():
    from benchmarks.campaign.worker import WORKER_START

    fix = WORKER_START.split("task = ")[0]  # the entropy lines alone
    code = "import scipy.stats\nprint(scipy.stats.Normal.__doc__)\n"

    def docstring(source):
        return subprocess.run([sys.executable, "-c", source], cwd=ROOT, capture_output=True,
                              text=True, check=True, timeout=120).stdout

    assert docstring(code) != docstring(code)  # a random sample's repr, new in each process
    assert docstring(fix + code) == docstring(fix + code)


def test_a_worker_started_without_the_fixed_entropy_refuses_to_run():
    from benchmarks.campaign.worker import task_payload

    result = subprocess.run(
        [sys.executable, "-m", "benchmarks.campaign.worker"], cwd=ROOT, capture_output=True,
        text=True, timeout=120, input=task_payload(short_config(variants=1), 0, "iterative"),
    )
    assert result.returncode != 0 and result.stdout == ""
    assert "start workers with worker_command() (python -c WORKER_START)" in result.stderr


def test_a_run_past_its_time_budget_is_stopped_and_recorded():
    from benchmarks.campaign.runs import run_task

    config = short_config(variants=1, max_iterations=2000, run_time_budget=1e-3)
    index = next(i for i in range(5) if _valid(config, i))
    row = run_task(config, index, "iterative")
    assert row["failure_cause"] == "solver_error" and not row["success"]
    assert "wall-time budget was spent after 200 executed iterations" in row["reason"]


def _valid(config, index):
    try:
        build_variant(config.scenario, draw_variant(config.ranges, config.seed, index).params)
    except InvalidVariant:
        return False
    return True


def test_animate_writes_the_linked_animation(local_campaign):
    from benchmarks.campaign.__main__ import main
    from benchmarks.campaign.report import animation_path

    out, summary = local_campaign
    failing = summary["methods"]["iterative"]["failing_variants"]
    valid = [r["index"] for r in read_rows(out) if r["metrics"] is not None]
    index = failing[0] if failing else valid[0]
    if failing:
        assert f"animations/variant_{index:04d}.html" in (out / "report.html").read_text()
    main(["--out", str(out), "--animate", str(index)])
    page = animation_path(out, index)
    invalid = summary["invalid_variants"]
    if invalid:
        with pytest.raises(SystemExit):
            main(["--out", str(out), "--animate", str(invalid[0])])
    assert page.stat().st_size > 10_000 and "<html" in page.read_text()[:2000].lower()


def test_a_frictional_mujoco_run_uses_the_variant_friction_coefficient():
    from benchmarks.campaign.runs import planner_settings, run_task

    config = short_config(variants=1, plant="mujoco", contacts="friction", max_iterations=60)
    index = next(i for i in range(5) if _valid(config, i))
    params = draw_variant(config.ranges, config.seed, index).params
    settings = planner_settings(config, params)
    assert settings.plant == "mujoco" and settings.contacts == "friction"
    assert settings.friction_coefficient == params["friction_coefficient"]
    row = run_task(config, index, "iterative")
    assert row["metrics"] is not None and row["metrics"]["iterations"] == 60
    assert "slip_distance_m" in row["metrics"]  # the frictional metrics of mujoco2


def frictional_config(**changes) -> CampaignConfig:
    return short_config(plant="mujoco", contacts="friction", **changes)


def test_frictional_workers_start_alike():
    """Three workers of a frictional run, started together, up to their run: the same count
    of Python allocations and the same address of a new numpy array. With clarabel loaded
    (its hash keys come from the OS) 4 workers of 4 differed in both; kept out, 4 of 4 agreed."""
    from benchmarks.campaign.worker import (
        WORKER_START,
        prepare_workers,
        task_payload,
        worker_command,
        worker_environment,
    )

    prepare_workers()  # the same bytecode for all three
    probe = WORKER_START.replace("main(task)\n", (
        "import numpy, mujoco, coop\n"
        "print(sys.getallocatedblocks(), hex(id(numpy.empty(3))),\n"
        "      'clarabel_kept_out' if sys.modules.get('clarabel', 0) is None else 'clarabel')\n"))
    assert probe != WORKER_START
    command = worker_command()[:-1] + [probe]
    workers = [subprocess.Popen(command, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                text=True, cwd=ROOT, env=worker_environment())
               for _ in range(3)]
    task = task_payload(frictional_config(variants=1), 0, "iterative")
    states = [worker.communicate(task, timeout=120)[0].split() for worker in workers]
    assert len({tuple(state) for state in states}) == 1, states
    assert states[0][2] == "clarabel_kept_out"


def test_frictional_rows_are_bit_identical_on_local_and_alone(tmp_path):
    """A frictional campaign (variant 0, both methods, run side by side on ``local``) and the
    same runs alone, bit for bit. Before clarabel was kept out of frictional workers, 7 of 32
    such rows differed in their last digits (against local: dask, alone, paired workers)."""
    from benchmarks.campaign.worker import run_isolated

    config = frictional_config(variants=1)
    run_campaign(config, tmp_path, LocalEngine(2), report=False)
    rows = sorted(read_rows(tmp_path), key=lambda row: row["method"])
    assert [row["method"] for row in rows] == ["iterative", "two_stage"]
    assert all(row["metrics"] is not None for row in rows)
    alone = [run_isolated(config, 0, row["method"], timeout=600) for row in rows]
    assert_same_rows(alone, rows)


def test_a_worker_keeps_clarabel_out_only_where_no_run_calls_it(monkeypatch):
    """WORKER_START keeps clarabel out unless the stack solver names it; a campaign's runs
    call it through that solver only (the grasp-force design is the default pyramid), and a
    worker refuses a run that would call it anyway."""
    import dataclasses

    from benchmarks.campaign import worker
    from benchmarks.campaign.runs import planner_settings
    from coop import GraspForceSettings

    for config in (short_config(), frictional_config(),
                   frictional_config(solver="qpsolvers:clarabel")):
        settings = planner_settings(config, draw_variant(config.ranges, config.seed, 0).params)
        assert worker.uses_clarabel(settings) == ("clarabel" in config.solver)
    exact_cone = dataclasses.replace(settings, solver="proxsuite",
                                     grasp_forces=GraspForceSettings(cone="soc"))
    assert worker.uses_clarabel(exact_cone)
    monkeypatch.setitem(sys.modules, "clarabel", None)
    worker._check_clarabel_kept_out_only_if_unused(frictional_config(), 0)  # the default
    monkeypatch.setattr(worker, "planner_settings", lambda config, params: exact_cone)
    with pytest.raises(RuntimeError, match="this run calls clarabel"):
        worker._check_clarabel_kept_out_only_if_unused(frictional_config(), 0)


def test_the_progress_bar_draws_on_a_terminal_only():
    import io

    from benchmarks.campaign.campaign import ProgressBar

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    terminal, pipe = Terminal(), io.StringIO()
    for stream in (terminal, pipe):
        bar = ProgressBar(10, 4, stream)
        bar.update(4)
        bar.update(5, "3 iterative: ok")
        bar.close()
    assert pipe.getvalue() == ""
    text = terminal.getvalue()
    assert "4/10 runs" in text and "5/10 runs" in text and "ETA" in text
    assert "3 iterative: ok" in text and text.endswith("\n")


def test_an_interrupted_campaign_still_summarises_its_rows(tmp_path):
    config = short_config(variants=2)

    class Interrupted:
        name, workers = "stub", 1

        def run(self, config, tasks):
            yield tasks[0], fake_row(0, "iterative", True) | {"seed": config.seed, "params": {}}
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_campaign(config, tmp_path, Interrupted())
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["runs"] == 1 and summary["runs_this_session"] == 1
    assert summary["complete"] is False
    assert len(read_rows(tmp_path)) == 1


def test_the_row_comparison_can_fail():
    row = {"index": 0, "method": "iterative", "success": False, "failure_cause": "collision",
           "metrics": {"iterations": 10, "error": 0.25, "gap": 0.0},
           "params": {"pulses": [{"f": 1.0}]}, "timing": {"run_wall_time_s": 3.0}}
    assert_same_rows([row | {"timing": {"run_wall_time_s": 9.0}}], [row])
    for changed in (
        {"metrics": {"iterations": 11, "error": 0.25, "gap": 0.0}},
        {"metrics": {"iterations": 10, "error": float(np.nextafter(0.25, 1.0)), "gap": 0.0}},
        {"metrics": {"iterations": 10, "error": 0.25, "gap": -0.0}},
        {"metrics": {"iterations": 10.0, "error": 0.25, "gap": 0.0}},
        {"failure_cause": "contact_loss"},
        {"params": {"pulses": [{"f": 1.0}, {"f": 2.0}]}},
    ):
        with pytest.raises(AssertionError):
            assert_same_rows([row | changed], [row])


def test_the_identity_check_names_what_differs():
    from benchmarks.campaign.identity import differences

    row = {"index": 0, "method": "iterative", "metrics": {"error": 0.25, "gap": 0.0, "n": 3},
           "params": {"pulses": [{"f": 1.0}]}, "timing": {"run_wall_time_s": 3.0}}
    assert differences(row | {"timing": {"run_wall_time_s": 9.0}}, row) == []
    moved = row | {"metrics": {"error": float(np.nextafter(0.25, 1.0)), "gap": -0.0, "n": 3.0}}
    assert differences(moved, row) == [
        ".metrics.error: 0.25000000000000006 != 0.25",
        ".metrics.gap: -0.0 != 0.0",
        ".metrics.n: 3.0 != 3",
    ]
    shorter = row | {"params": {"pulses": []}}
    assert differences(shorter, row) == [".params.pulses[0].f: None != 1.0"]
