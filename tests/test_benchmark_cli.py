"""Every benchmark's command line: one --json PATH convention, checked before any work."""

import importlib
import json

import pytest

# Each benchmark and the function its main() computes with first.
BENCHMARKS = {
    "compare_two_stage": "run",
    "hqp_speed": "backends_stage",
    "controller_cost": "measure",
    "stack_build_speed": "measure_stack_build",
    "ik_speed": "record_states",
}


@pytest.mark.parametrize("name", sorted(BENCHMARKS))
def test_a_bad_json_path_exits_2_in_one_line_before_any_work(name, monkeypatch, capsys):
    module = importlib.import_module(f"benchmarks.{name}")

    def computed(*args, **kwargs):
        raise AssertionError("computed")

    monkeypatch.setattr(module, BENCHMARKS[name], computed)
    with pytest.raises(SystemExit) as caught:
        module.main(["--json", "/proc/no/such/report.json"])
    assert caught.value.code == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.splitlines() == [
        f"{name}: error: argument --json: cannot write in /proc/no/such: No such file or directory"
    ]


def test_stack_build_speed_writes_json_to_a_path(tmp_path, capsys):
    from benchmarks import stack_build_speed

    path = tmp_path / "deeper" / "stack_build.json"
    report = stack_build_speed.main(["--repeats", "3", "--json", str(path)])
    assert json.loads(path.read_text()) == json.loads(json.dumps(report))
    assert set(report) == {"stack_build", "collision_rows"}
    printed = capsys.readouterr().out
    assert "target median" in printed and f"wrote {path}" in printed


def test_a_library_error_while_running_is_one_line_with_exit_code_2(capsys):
    import coop
    from benchmarks._cli import run_main

    def main(argv):
        raise coop.PlannerError("the test's planner refuses")

    assert run_main("demo", main, []) == 2
    assert capsys.readouterr().err == "demo: error: PlannerError: the test's planner refuses\n"

    def interrupted(argv):
        raise KeyboardInterrupt

    assert run_main("demo", interrupted, []) == 130

    def bug(argv):
        raise TypeError("a bug keeps its traceback")

    with pytest.raises(TypeError):
        run_main("demo", bug, [])
