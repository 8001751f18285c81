"""The main job's CLI end to end, with a short iteration limit, and its JSON schema."""

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from benchmarks import compare_two_stage

METRIC_KEYS = {
    "status",
    "failure_cause",
    "hold_min_normal_force_N",
    "converged",
    "final_position_error_m",
    "final_orientation_error_rad",
    "min_obstacle_distance_m",
    "min_pair_distance_m",
    "collision_steps",
    "contact_loss_steps",
    "separation_steps",
    "cone_violation_steps",
    "min_cone_margin_N",
    "max_slip_m",
    "slip_distance_m",
    "max_closure_error_m",
    "max_closure_angle_rad",
    "force_rms_error_N",
    "torque_rms_error_Nm",
    "max_joint_limit_excess_rad",
    "torque_saturation_steps",
    "iterations",
    "wall_time_s",
    "ms_per_iteration",
    "stage_ms",
}
ROUND_KEYS = {
    "index", "start_time", "planned_iterations", "planning_time_s", "plan_reached_goal",
    "plan_min_distance_m", "plan_max_closure_error_m", "executed_iterations",
    "execution_time_s", "violation", "violation_time", "final_position_error_m",
}


@pytest.fixture(scope="module")
def outputs(tmp_path_factory):
    directory = tmp_path_factory.mktemp("compare")
    paths = {
        "json": directory / "report.json",
        "plots": directory / "plots",
        "html": directory / "motion.html",
    }
    report = compare_two_stage.main([
        "--scenario", "two_panda", "--max-iterations", "150",
        "--json", str(paths["json"]), "--plots", str(paths["plots"]), "--html", str(paths["html"]),
    ])
    return report, paths


def test_json_has_the_schema_of_the_issue(outputs):
    report, paths = outputs
    written = json.loads(paths["json"].read_text())
    assert written == json.loads(json.dumps(report))
    assert written["scenario"] == "two_panda"
    assert (written["plant"], written["contacts"], written["friction_coefficient"]) == (
        "own", "bilateral", 0.8)
    assert written["settings"]["force_reference"] == "squeeze"
    assert set(written["methods"]) == {"iterative", "two_stage"}
    factor = written["settings"]["two_stage_budget_factor"]
    for name, method in written["methods"].items():
        assert METRIC_KEYS <= set(method)
        assert method["iterations"] <= 150 * (factor if name == "two_stage" else 1)
        assert isinstance(method["converged"], bool)
        assert set(method["stage_ms"]) == {"stack_build", "hqp", "controller", "dynamics"}
    rounds = written["methods"]["two_stage"]["rounds"]
    assert rounds and all(ROUND_KEYS <= set(r) for r in rounds)
    assert written["settings"]["max_iterations"] == 150


def test_cli_writes_plots_and_a_self_contained_animation(outputs):
    _, paths = outputs
    figures = sorted(p.name for p in paths["plots"].glob("*.png"))
    assert "comparison.png" in figures and len(figures) >= 5
    html = paths["html"].read_text()
    assert "<script" in html and "http://" not in html.split("</script>")[-1]


def test_table_has_a_row_per_metric_and_a_column_per_method(outputs, capsys):
    compare_two_stage.main(["--scenario", "two_panda", "--max-iterations", "20"])
    printed = capsys.readouterr().out
    header = next(line for line in printed.splitlines() if line.startswith("metric"))
    assert header.split()[1:] == ["iterative", "two_stage"]
    for _, label, *_ in compare_two_stage.ROWS:
        assert label in printed


def test_frictional_mujoco_plant_from_the_command_line(tmp_path, capsys):
    """--plant mujoco --contacts friction --friction MU: the report says so, and the contact
    figures are MuJoCo's against MU."""
    path = tmp_path / "friction.json"
    report = compare_two_stage.main([
        "--scenario", "two_panda", "--max-iterations", "40", "--plant", "mujoco",
        "--contacts", "friction", "--friction", "0.9", "--json", str(path),
    ])
    written = json.loads(path.read_text())
    assert written == json.loads(json.dumps(report))
    assert (written["plant"], written["contacts"], written["friction_coefficient"]) == (
        "mujoco", "friction", 0.9)
    settings = written["settings"]
    assert settings["force_reference"] == "grasp_optimization"
    assert settings["grasp_design"]["mu_design"] == pytest.approx(0.625 * 0.9)
    assert settings["mujoco"]["cone"] == "elliptic"
    for method in written["methods"].values():
        assert method["separation_steps"] == 0 and method["cone_violation_steps"] == 0
    assert "friction-cone violation steps" in capsys.readouterr().out


@pytest.mark.parametrize(
    "arguments, message",
    [
        (["--contacts", "friction"], "--contacts friction needs --plant mujoco"),
        (["--friction", "0"], "must be a finite number > 0"),
        (["--friction", "nan"], "must be a finite number > 0"),
        (["--plant", "bullet"], "invalid choice: 'bullet'"),
    ],
)
def test_bad_plant_flags_exit_with_a_message(arguments, message, capsys):
    with pytest.raises(SystemExit) as caught:
        compare_two_stage.main(["--scenario", "two_panda", *arguments])
    assert caught.value.code == 2
    assert message in capsys.readouterr().err


def test_unknown_scenario_and_solver_are_refused(capsys):
    with pytest.raises(SystemExit) as caught:
        compare_two_stage.main(["--scenario", "nowhere"])
    assert caught.value.code == 2
    with pytest.raises(SystemExit) as caught:
        compare_two_stage.main(["--solver", "gurobi", "--max-iterations", "5"])
    assert caught.value.code == 2
    assert "unknown solver 'gurobi'" in capsys.readouterr().err


@pytest.fixture
def no_run(monkeypatch):
    def run(*args, **kwargs):
        raise AssertionError("computed")

    monkeypatch.setattr(compare_two_stage, "run", run)


@pytest.mark.parametrize(
    "arguments, message",
    [
        (["--json", "/proc/no/such/dir/report.json"], "argument --json: cannot write in /proc"),
        (["--json", "{tmp}"], "is a directory, not a file"),
        (["--json", "{tmp}/file.txt/report.json"], "file.txt is not a directory"),
        (["--json", "{tmp}/file.txt/deeper/report.json"], "cannot write in"),
        (["--html", "{tmp}/file.txt/motion.html"], "argument --html: "),
        (["--plots", "{tmp}/file.txt"], "argument --plots: "),
    ],
)
def test_a_bad_output_path_exits_2_in_one_line_before_computing(
    arguments, message, tmp_path, no_run, capsys
):
    (tmp_path / "file.txt").write_text("in the way")
    arguments = [a.replace("{tmp}", str(tmp_path)) for a in arguments]
    with pytest.raises(SystemExit) as caught:
        compare_two_stage.main(["--scenario", "two_panda", *arguments])
    assert caught.value.code == 2
    captured = capsys.readouterr()
    assert captured.out == ""  # nothing computed, nothing printed
    lines = captured.err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("compare_two_stage: error: ")
    assert message in lines[0]


def test_the_program_exits_2_with_one_line_for_an_unwritable_json():
    """The acceptance: a bad --json path, run as a program (5 s is the issue's bound)."""
    started = time.perf_counter()
    process = subprocess.run(
        [sys.executable, "-m", "benchmarks.compare_two_stage", "--json", "/proc/x/report.json"],
        capture_output=True, text=True, timeout=60, cwd=Path(__file__).parents[1],
    )
    elapsed = time.perf_counter() - started
    assert process.returncode == 2, process.stderr
    assert process.stdout == "" and len(process.stderr.splitlines()) == 1
    assert "Traceback" not in process.stderr
    assert elapsed < 5.0  # the issue's bound; it checks the path before importing the library


def test_each_output_is_written_on_its_own(tmp_path, monkeypatch, capsys):
    """Plots that fail while written do not prevent the JSON and the animation."""
    import coop.viz.plots

    def broken(*args, **kwargs):
        raise coop.VisualizationError("the test's plots fail")

    monkeypatch.setattr(coop.viz.plots, "plot_trajectories", broken)
    json_path, html_path = tmp_path / "report.json", tmp_path / "motion.html"
    with pytest.raises(SystemExit) as caught:
        compare_two_stage.main([
            "--scenario", "two_panda", "--max-iterations", "5", "--json", str(json_path),
            "--plots", str(tmp_path / "plots"), "--html", str(html_path),
        ])
    assert caught.value.code == 2
    assert json.loads(json_path.read_text())["scenario"] == "two_panda"
    assert "<script" in html_path.read_text()
    err = capsys.readouterr().err.splitlines()
    assert err == ["compare_two_stage: error: could not write --plots: the test's plots fail"]


def test_the_table_and_the_json_report_each_methods_status(outputs, capsys):
    report, _ = outputs
    iterative, two_stage = report["methods"]["iterative"], report["methods"]["two_stage"]
    assert iterative["status"] == "not_converged"
    assert iterative["failure_cause"].startswith("the budget of 150 iterations was spent")
    assert two_stage["status"] == "not_converged" and two_stage["failure_cause"]
    last = two_stage["rounds"][-1]
    assert f"ended by {last['violation']}" in two_stage["failure_cause"] or (
        "budget" in two_stage["failure_cause"])
    compare_two_stage.main(["--scenario", "two_panda", "--max-iterations", "5"])
    printed = capsys.readouterr().out
    status_row = next(line for line in printed.splitlines() if line.startswith("status"))
    assert status_row.split()[1:] == ["not_converged", "not_converged"]
    assert "iterative: not_converged: the budget of 5 iterations was spent" in printed


@pytest.mark.slow
def test_full_paper_experiment(tmp_path):
    report = compare_two_stage.main(["--json", str(tmp_path / "full.json")])
    iterative = report["methods"]["iterative"]
    assert iterative["converged"] and iterative["collision_steps"] == 0
    assert iterative["contact_loss_steps"] == 0 and iterative["max_closure_error_m"] <= 1e-3


def test_a_solver_failure_is_in_the_table_and_the_json(tmp_path, monkeypatch, capsys):
    """Every backend fails at its fourth solve: both methods stop there, kept and reported."""
    import hqp
    from coop.planning.stack import PlanningStack

    make_solver = PlanningStack.make_solver

    def failing(self, name):
        solver, calls = make_solver(self, name), [0]
        solve = solver.solve

        def solve_until_the_fourth(stack):
            calls[0] += 1
            if calls[0] == 4:
                raise hqp.SolverError("the test's backend gives up", level=1, status="test",
                                      solver=name)
            return solve(stack)

        solver.solve = solve_until_the_fourth
        return solver

    monkeypatch.setattr(PlanningStack, "make_solver", failing)
    path = tmp_path / "report.json"
    compare_two_stage.main(["--scenario", "two_panda", "--max-iterations", "50",
                            "--json", str(path)])
    methods = json.loads(path.read_text())["methods"]
    assert methods["iterative"]["status"] == "solver_error"
    assert methods["iterative"]["iterations"] == 3  # the rows before the failure
    assert methods["iterative"]["failure_cause"].startswith("iteration 3: SolverError: the test's")
    assert methods["two_stage"]["status"] == "solver_error"
    assert methods["two_stage"]["failure_cause"].startswith("round 0, plan step 3: SolverError")
    assert methods["two_stage"]["rounds"][0]["violation"] == "solver_error"
    printed = capsys.readouterr().out
    status_row = next(line for line in printed.splitlines() if line.startswith("status"))
    assert status_row.split()[1:] == ["solver_error", "solver_error"]
    assert "iterative: solver_error: iteration 3: SolverError: the test's backend gives up" in (
        printed)
