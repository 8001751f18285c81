"""coop.viz.animation: one self-contained HTML page animating planner runs with meshcat."""

from __future__ import annotations

import base64
import re
import shutil
import subprocess
from dataclasses import fields, replace
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import umsgpack

import coop
from coop.planning.iterative import IterativePlanner
from coop.planning.stack import PlannerSettings
from coop.planning.trajectory import Trajectory
from coop.viz.animation import animation_html, frame_rows, write_html_animation
from coop.viz.meshcat_page import viewer_bundle

ROW_FIELDS = [
    f.name for f in fields(Trajectory)
    if f.name not in ("method", "dt", "level_names", "friction_coefficient", "extras")
]
FPS = 250.0  # [1/s]: a frame every 4 ms, every 4th row of the short 1 ms runs


def rows(trajectory: Trajectory, stop: int) -> Trajectory:
    """The first ``stop`` rows of a record."""
    return replace(trajectory, **{name: getattr(trajectory, name)[:stop] for name in ROW_FIELDS})


class Tags(HTMLParser):
    """Every start tag with its attributes, and the text of each script."""

    def __init__(self) -> None:
        super().__init__()
        self.tags: list[tuple[str, list[tuple[str, str | None]]]] = []
        self.scripts: list[str] = []
        self._in_script = False

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.tags.append((tag, attrs))
        if tag == "script":
            self._in_script = True
            self.scripts.append("")

    def handle_endtag(self, tag: str) -> None:
        if tag == "script":
            self._in_script = False

    def handle_data(self, data: str) -> None:
        if self._in_script:
            self.scripts[-1] += data


def parse(page: str) -> Tags:
    tags = Tags()
    tags.feed(page)
    return tags


def commands(page: str) -> list[dict]:
    """The meshcat commands embedded in the page, decoded, in order."""
    script = parse(page).scripts[-1]
    array = script.split("var commands = [")[1].split("];")[0]
    blobs = re.findall(r'"([A-Za-z0-9+/]+={0,2})"', array)
    return [umsgpack.unpackb(base64.b64decode(blob)) for blob in blobs]


@pytest.fixture(scope="module")
def scenario() -> coop.Scenario:
    return coop.three_pa10()


@pytest.fixture(scope="module")
def runs(scenario: coop.Scenario) -> dict[str, Trajectory]:
    """Two real records of different lengths, as two methods."""
    long = IterativePlanner(scenario, PlannerSettings(max_iterations=60)).run()
    return {"iterative": long, "two_stage": rows(long, 31)}


@pytest.fixture(scope="module")
def page(scenario: coop.Scenario, runs: dict[str, Trajectory]) -> str:
    return animation_html(scenario, runs, fps=FPS, spacing=3.0)


def test_writes_the_page_to_the_path(
    scenario: coop.Scenario, runs: dict[str, Trajectory], tmp_path: Path
) -> None:
    target = tmp_path / "new" / "motion.html"  # parents created
    written = write_html_animation(scenario, runs, target, fps=FPS)
    assert written == target and target.is_file()
    text = target.read_text(encoding="utf-8")
    assert text.startswith("<!DOCTYPE html>") and text.rstrip().endswith("</html>")
    assert len(commands(text)) > 2 * scenario.system.collision_model.ngeoms


def test_the_page_is_self_contained(page: str) -> None:
    tags = parse(page)
    names = {tag for tag, _ in tags.tags}
    assert not names & {"link", "iframe", "img", "object", "embed", "base", "source"}
    for tag, attrs in tags.tags:
        for key, _ in attrs:
            assert key not in {"src", "href", "data", "action", "srcset", "poster"}, (tag, key)
        if tag == "script":
            assert attrs == [], "every script is inline"
    # The viewer bundle (three.js inside) is there verbatim: nothing is fetched.
    bundle = viewer_bundle()
    assert len(bundle) > 500_000 and "MeshCat" in bundle and "REVISION" in bundle
    assert bundle in tags.scripts[0]
    # Outside the bundle there is no URL at all; inside, an XML namespace name and the
    # default address of Viewer.connect(), which the page never calls.
    url = r"(?:https?|wss?)://[^\s\"'<>()]*"
    assert re.findall(url, page.replace(bundle, "")) == []
    assert set(re.findall(url, bundle)) <= {"http://www.w3.org/1999/xhtml", "ws://${location.host}`"}
    own = tags.scripts[-1]  # our bootstrap: decodes inline data, never connects
    for call in ("connect(", "fetch(", "XMLHttpRequest", "WebSocket", "import("):
        assert call not in own
    assert "handle_command_bytearray" in own


@pytest.mark.skipif(shutil.which("node") is None, reason="node is not installed")
def test_the_inline_scripts_are_valid_javascript(page: str, tmp_path: Path) -> None:
    for k, script in enumerate(parse(page).scripts):
        path = tmp_path / f"script{k}.js"
        path.write_text(script, encoding="utf-8")
        subprocess.run(["node", "--check", str(path)], check=True, timeout=60)


def test_the_scene_has_every_geometry_of_every_run(
    scenario: coop.Scenario, page: str
) -> None:
    decoded = commands(page)
    objects = {c["path"] for c in decoded if c["type"] == "set_object"}
    transforms = {c["path"]: c["matrix"] for c in decoded if c["type"] == "set_transform"}
    system = scenario.system
    obstacles = {o.name for o in system.obstacles}
    for slug in ("iterative", "two_stage"):
        for geometry in system.collision_model.geometryObjects:
            assert f"/meshcat/{slug}/{geometry.name}" in objects
        assert f"/meshcat/{slug}/goal" in objects
        assert f"/meshcat/{slug}/via0" in objects
    # Side by side, ``spacing`` apart along y, centred on the origin.
    first = np.array(transforms["/meshcat/iterative"]).reshape(4, 4).T
    second = np.array(transforms["/meshcat/two_stage"]).reshape(4, 4).T
    np.testing.assert_allclose(second[:3, 3] - first[:3, 3], [0.0, 3.0, 0.0], atol=1e-6)
    for name in obstacles:
        assert f"/meshcat/{name}" not in objects
    camera = [c for c in decoded if c["type"] == "set_property"
              and c["path"] == "/Cameras/default/rotated/<object>"]
    assert camera and camera[0]["property"] == "position"


def test_the_animation_replays_both_records_in_sync(
    scenario: coop.Scenario, runs: dict[str, Trajectory], page: str
) -> None:
    decoded = commands(page)
    assert decoded[-1]["type"] == "set_animation"
    assert [c["type"] for c in decoded].count("set_animation") == 1
    clips = {a["path"]: a["clip"] for a in decoded[-1]["animations"]}
    system = scenario.system
    model, collision = system.model, system.collision_model
    moving = [g for g, o in enumerate(collision.geometryObjects) if o.parentJoint != 0]
    duration = max(tr.t[-1] for tr in runs.values())
    n_frames = int(np.floor(duration * FPS + 1e-9)) + 1
    times = np.arange(n_frames) / FPS
    data, geometry_data = model.createData(), pin.GeometryData(collision)
    for slug, trajectory in runs.items():
        expected_rows = frame_rows(trajectory, times)
        assert expected_rows[-1] == len(trajectory) - 1  # the final state is shown
        for g in moving:
            name = collision.geometryObjects[g].name
            clip = clips[f"/meshcat/{slug}/{name}"]
            assert clip["fps"] == pytest.approx(FPS)
            tracks = {t["name"]: t for t in clip["tracks"]}
            assert set(tracks) == {".position", ".quaternion"}
            for track in tracks.values():
                frames = [key["time"] for key in track["keys"]]
                np.testing.assert_array_equal(frames, np.arange(n_frames))
        # Poses at a few frames against forward kinematics at the rows shown.
        for frame in (0, n_frames // 2, n_frames - 1):
            pin.updateGeometryPlacements(
                model, data, collision, geometry_data, trajectory.q[expected_rows[frame]]
            )
            for g in moving:
                name = collision.geometryObjects[g].name
                tracks = {t["name"]: t for t in clips[f"/meshcat/{slug}/{name}"]["tracks"]}
                xyzquat = pin.SE3ToXYZQUAT(geometry_data.oMg[g])
                position = tracks[".position"]["keys"][frame]["value"]
                quaternion = tracks[".quaternion"]["keys"][frame]["value"]
                np.testing.assert_allclose(position, xyzquat[:3], atol=1e-5)
                np.testing.assert_allclose(quaternion, xyzquat[3:], atol=1e-5)
    # The shorter run holds its final pose while the longer one goes on.
    object_name = collision.geometryObjects[system.object.geometry_id].name
    short = {t["name"]: t for t in clips[f"/meshcat/two_stage/{object_name}"]["tracks"]}
    long = {t["name"]: t for t in clips[f"/meshcat/iterative/{object_name}"]["tracks"]}
    held = [key["value"] for key in short[".position"]["keys"]]
    moved = [key["value"] for key in long[".position"]["keys"]]
    end = int(np.ceil(runs["two_stage"].t[-1] * FPS - 1e-9))  # first frame at or after its end
    assert all(value == held[end] for value in held[end:])
    assert moved[-1] != moved[end]
    np.testing.assert_allclose(
        held[end], runs["two_stage"].q[-1, system.object_q[:3]], atol=1e-5
    )


def test_overlay_draws_the_obstacles_once(
    scenario: coop.Scenario, runs: dict[str, Trajectory]
) -> None:
    decoded = commands(animation_html(scenario, runs, fps=50.0, layout="overlay"))
    objects = [c["path"] for c in decoded if c["type"] == "set_object"]
    assert [p for p in objects if p.endswith("/obstacle0")] == ["/meshcat/_scene/obstacle0"]
    transforms = {c["path"]: c["matrix"] for c in decoded if c["type"] == "set_transform"}
    np.testing.assert_allclose(
        transforms["/meshcat/iterative"], transforms["/meshcat/two_stage"], atol=1e-12
    )


def test_frame_rows_hold_the_last_row_at_or_before_each_time(
    runs: dict[str, Trajectory],
) -> None:
    n = len(runs["iterative"])
    record = replace(runs["iterative"], t=np.array([0.0, 0.1, 0.1, 0.25] + [0.3] * (n - 4)))
    np.testing.assert_array_equal(
        frame_rows(record, [-1.0, 0.0, 0.05, 0.1, 0.2, 0.25, 9.0]), [0, 0, 0, 2, 2, 3, n - 1]
    )


def test_bad_input_names_the_argument(
    scenario: coop.Scenario, runs: dict[str, Trajectory], tmp_path: Path
) -> None:
    target = tmp_path / "a.html"
    with pytest.raises(coop.VisualizationError, match="trajectories must be a non-empty"):
        write_html_animation(scenario, {}, target)
    with pytest.raises(coop.VisualizationError, match=r"trajectories\['iterative'\] is empty"):
        write_html_animation(scenario, {"iterative": rows(runs["iterative"], 0)}, target)
    wall = coop.pa10_wall()
    with pytest.raises(coop.VisualizationError, match=r"trajectories\['iterative'\]\.q has shape"):
        write_html_animation(wall, {"iterative": runs["iterative"]}, target)
    with pytest.raises(coop.VisualizationError, match="fps must be in"):
        write_html_animation(scenario, runs, target, fps=0.0)
    with pytest.raises(coop.VisualizationError, match="layout must be"):
        write_html_animation(scenario, runs, target, layout="stacked")  # type: ignore[arg-type]
    with pytest.raises(coop.VisualizationError, match="spacing must be"):
        write_html_animation(scenario, runs, target, spacing=-1.0)
    with pytest.raises(coop.VisualizationError, match="is a directory"):
        write_html_animation(scenario, runs, tmp_path)
    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory")
    with pytest.raises(coop.VisualizationError, match="path .* cannot be written"):
        write_html_animation(scenario, runs, blocker / "a.html", fps=10.0)
    assert not target.exists()
