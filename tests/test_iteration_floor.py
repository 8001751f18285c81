"""benchmarks.iteration_floor: the floor's DAQP call solves the planner's own stacks, the
figures are consistent, and the CLI writes them."""

from __future__ import annotations

import json

import numpy as np
import pytest

import coop
from benchmarks import iteration_floor
from coop.planning.iterative import IterativePlanner
from coop.planning.settings import PlannerSettings
from coop.planning.trajectory import STAGES


@pytest.fixture(scope="module")
def three_pa10() -> coop.Scenario:
    return coop.three_pa10()


def test_replay_reproduces_the_planners_stacks(three_pa10):
    # The replay at the recorded states gives the run's commands (the goal-rate limiter
    # and the waypoints are replayed), and DAQP's native hierarchy solves those stacks.
    planner = IterativePlanner(three_pa10, PlannerSettings(max_iterations=8))
    trajectory = planner.run()
    count = trajectory.iterations
    capture = iteration_floor._replayed_stacks(
        three_pa10, planner.settings, trajectory.q[:count], trajectory.v[:count]
    )
    np.testing.assert_array_equal(np.array(capture.solutions), trajectory.v_d[:count])
    for problem, x in zip(capture.problems, capture.solutions, strict=True):
        point, flag = problem.solve()
        assert flag >= 0
        np.testing.assert_allclose(point, x, atol=1e-6)
    floor = iteration_floor._time_floor(
        three_pa10.system, trajectory.q[:count], trajectory.v[:count], capture.problems
    )
    assert set(floor) == set(iteration_floor.FLOOR_PARTS)
    assert all(times.shape == (count,) and (times > 0).all() for times in floor.values())


def test_cli_prints_the_ratio_and_writes_json(tmp_path, capsys):
    path = tmp_path / "floor.json"
    report = iteration_floor.main(["--scenario", "two_panda", "--iterations", "5",
                                   "--json", str(path)])
    result = report["scenarios"]["two_panda"]
    assert result["iterations"] == 5
    assert result["ratio"] == pytest.approx(
        result["iteration_median_ms"] / result["floor_median_ms"]
    )
    assert json.loads(path.read_text())["scenarios"]["two_panda"]["ratio"] == result["ratio"]
    assert result["cpu_ratio"] == pytest.approx(
        result["iteration_cpu_mean_ms"] / result["floor_cpu_mean_ms"]
    )
    assert "ratio iteration / floor" in capsys.readouterr().out
    assert report["growth_three_to_six_pa10"] is None


def test_growth_needs_both_scenarios():
    three = {"iteration_median_ms": 2.0, "floor_median_ms": 0.1, "iteration_cpu_mean_ms": 1.0,
             "stage_median_ms": dict.fromkeys(STAGES, 1.0)}
    six = {"iteration_median_ms": 5.0, "floor_median_ms": 0.3, "iteration_cpu_mean_ms": 2.0,
           "stage_median_ms": dict.fromkeys(STAGES, 2.0)}
    grown = iteration_floor.growth({"three_pa10": three, "six_pa10": six})
    assert grown["iteration"] == pytest.approx(2.5) and grown["floor"] == pytest.approx(3.0)
    assert iteration_floor.growth({"three_pa10": three}) is None


def test_bad_arguments_exit_with_a_message(tmp_path):
    with pytest.raises(SystemExit):
        iteration_floor.main(["--iterations", "0"])
    with pytest.raises(SystemExit):
        iteration_floor.main(["--json", str(tmp_path / "missing" / "x.json")])
