"""coop.viz.plots: the PNG figures of planner runs, the decimation, the desired normal forces."""

from __future__ import annotations

from dataclasses import fields, replace
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

import coop
from coop.planning.iterative import IterativePlanner
from coop.planning.stack import PlannerSettings
from coop.planning.trajectory import Trajectory
from coop.viz.plots import decimate, desired_normal_forces, plot_trajectories

ROW_FIELDS = [
    f.name for f in fields(Trajectory)
    if f.name not in ("method", "dt", "level_names", "friction_coefficient", "extras")
]


def rows(trajectory: Trajectory, stop: int) -> Trajectory:
    """The first ``stop`` rows of a record."""
    return replace(trajectory, **{name: getattr(trajectory, name)[:stop] for name in ROW_FIELDS})


@pytest.fixture(scope="module")
def scenario() -> coop.Scenario:
    return coop.three_pa10()


@pytest.fixture(scope="module")
def runs(scenario: coop.Scenario) -> dict[str, Trajectory]:
    """Two real records of different lengths, as two methods."""
    long = IterativePlanner(scenario, PlannerSettings(max_iterations=120)).run()
    return {"iterative": long, "two stage": rows(long, 70)}


def test_writes_every_figure_as_a_png_of_sensible_size(
    scenario: coop.Scenario, runs: dict[str, Trajectory], tmp_path: Path
) -> None:
    out = tmp_path / "new" / "plots"  # created with its parent
    paths = plot_trajectories(scenario, runs, out)
    names = [p.name for p in paths]
    assert names == [
        "iterative_joints.png", "iterative_forces.png",
        "two_stage_joints.png", "two_stage_forces.png", "comparison.png",
    ]
    for path in paths:
        assert path.parent == out and path.is_file()
        with Image.open(path) as image:
            assert image.format == "PNG"
            width, height = image.size
            image.verify()
        assert width >= 1000 and height >= 600, (path.name, image.size)
        assert path.stat().st_size > 20_000  # drawn, not blank


def test_figures_change_with_the_data(
    scenario: coop.Scenario, runs: dict[str, Trajectory], tmp_path: Path
) -> None:
    record = runs["iterative"]
    first = plot_trajectories(scenario, {"iterative": record}, tmp_path / "a", dpi=50)
    pushed = replace(record, q=record.q.copy())
    pushed.q[:, scenario.system.arms[0].q_indices[1]] += 0.3  # arm0/S2 drawn 0.3 rad higher
    second = plot_trajectories(scenario, {"iterative": pushed}, tmp_path / "b", dpi=50)
    joints_a = np.asarray(Image.open(first[0]).convert("RGB"), dtype=int)
    joints_b = np.asarray(Image.open(second[0]).convert("RGB"), dtype=int)
    assert joints_a.shape == joints_b.shape
    assert np.any(joints_a != joints_b)


def test_a_scenario_without_object_plots_too(tmp_path: Path) -> None:
    wall = coop.pa10_wall()  # one arm, one frictionless wall contact, no object
    record = IterativePlanner(wall, PlannerSettings(max_iterations=20)).run()
    assert np.isnan(record.object_error).all()
    paths = plot_trajectories(wall, {"iterative": record}, tmp_path, dpi=50)
    assert [p.name for p in paths] == [
        "iterative_joints.png", "iterative_forces.png", "comparison.png",
    ]
    for path in paths:
        with Image.open(path) as image:
            assert image.format == "PNG"


def test_decimate_keeps_the_extremes_in_time_order() -> None:
    t = np.linspace(0.0, 5.0, 5001)
    y = np.column_stack([np.sin(t), np.cos(3 * t)])
    y[1234, 0] = 7.0  # a one-row spike
    y[4321, 1] = -9.0
    y[-1] = np.nan  # the final row without a command
    times, values = decimate(t, y, 400)
    assert times.shape == values.shape and times.shape[1] == 2
    assert times.shape[0] <= 400
    assert np.nanmax(values[:, 0]) == 7.0 and np.nanmin(values[:, 1]) == -9.0
    assert np.nanmin(values[:, 0]) == pytest.approx(np.nanmin(y[:, 0]))
    assert np.all(np.diff(times, axis=0) >= 0)
    for j in range(2):  # every kept point is a real sample
        index = np.searchsorted(t, times[:, j])
        np.testing.assert_array_equal(values[:, j], y[index, j])
    short_t, short_y = decimate(t[:50], y[:50, 0], 400)
    np.testing.assert_array_equal(short_t, t[:50])
    np.testing.assert_array_equal(short_y, y[:50, 0])


def test_desired_normal_force_uses_the_records_normal_map(
    scenario: coop.Scenario, runs: dict[str, Trajectory]
) -> None:
    # The record's normal_force is N(q_k) lam[k]: with lam in place of lam_d the desired
    # normal forces must be the record's normal forces, row by row.
    record = runs["iterative"]
    probe = replace(record, lam_d=record.lam)
    forces = desired_normal_forces(scenario, probe)
    commanded = np.isfinite(record.lam).all(axis=1)
    assert commanded[:-1].all() and not commanded[-1]
    np.testing.assert_allclose(forces[commanded], record.normal_force[commanded], atol=1e-9)
    assert np.isnan(forces[~commanded]).all()
    # The real reference squeezes: every contact pushes.
    desired = desired_normal_forces(scenario, record, [0, 10, 50])
    assert desired.shape == (3, len(scenario.system.contacts))
    assert np.all(desired > 0)


def test_bad_input_names_the_argument(
    scenario: coop.Scenario, runs: dict[str, Trajectory], tmp_path: Path
) -> None:
    record = runs["iterative"]
    with pytest.raises(coop.VisualizationError, match="trajectories must be a non-empty"):
        plot_trajectories(scenario, {}, tmp_path)
    with pytest.raises(coop.VisualizationError, match=r"trajectories\['iterative'\] is empty"):
        plot_trajectories(scenario, {"iterative": rows(record, 0)}, tmp_path)
    with pytest.raises(coop.VisualizationError, match="method names must be non-empty"):
        plot_trajectories(scenario, {" ": record}, tmp_path)
    wall = coop.pa10_wall()  # another system: 7 joints, no object
    with pytest.raises(coop.VisualizationError, match=r"trajectories\['iterative'\]\.q has shape"):
        plot_trajectories(wall, {"iterative": record}, tmp_path)
    backwards = replace(record, t=record.t[::-1].copy())
    with pytest.raises(coop.VisualizationError, match=r"\.t must be finite and non-decreasing"):
        plot_trajectories(scenario, {"iterative": backwards}, tmp_path)
    with pytest.raises(coop.VisualizationError, match="share the file name"):
        plot_trajectories(scenario, {"two stage": record, "two_stage": record}, tmp_path)
    with pytest.raises(coop.VisualizationError, match="max_points"):
        plot_trajectories(scenario, runs, tmp_path, max_points=3)
    with pytest.raises(coop.VisualizationError, match="dpi"):
        plot_trajectories(scenario, runs, tmp_path, dpi=0.0)
    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory")
    with pytest.raises(coop.VisualizationError, match="directory .* cannot be created"):
        plot_trajectories(scenario, runs, blocker / "plots")
    with pytest.raises(coop.VisualizationError, match="is not a directory|cannot be created"):
        plot_trajectories(scenario, runs, blocker)
