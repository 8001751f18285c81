"""The main job's CLI end to end, with a short iteration limit, and its JSON schema."""

import json

import pytest

from benchmarks import compare_two_stage

METRIC_KEYS = {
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


def test_unknown_scenario_and_solver_are_refused():
    with pytest.raises(SystemExit):
        compare_two_stage.main(["--scenario", "nowhere"])
    with pytest.raises(SystemExit, match="unknown solver"):
        compare_two_stage.main(["--solver", "gurobi", "--max-iterations", "5"])


@pytest.mark.slow
def test_full_paper_experiment(tmp_path):
    report = compare_two_stage.main(["--json", str(tmp_path / "full.json")])
    iterative = report["methods"]["iterative"]
    assert iterative["converged"] and iterative["collision_steps"] == 0
    assert iterative["contact_loss_steps"] == 0 and iterative["max_closure_error_m"] <= 1e-3
