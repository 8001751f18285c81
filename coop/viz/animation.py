"""One self-contained HTML animation of several runs of a scenario: :func:`write_html_animation`.

The scene is built with meshcat's Python API (``meshcat.Visualizer``, its geometry and
materials, ``meshcat.animation.Animation`` and ``set_animation``) and pinocchio's meshcat
helpers for the coal shapes (``pinocchio.visualize.meshcat_visualizer.loadPrimitive``: boxes,
spheres, cylinders, capsules as triangle meshes), recorded in process and packed into one
self-contained page (:mod:`coop.viz.meshcat_page`: no server, no network).

Each run is a copy of the whole system (arms, object, obstacles, the object's goal and via
points as translucent boxes) in its own colour; the copies stand side by side along the world
y axis (or all in one place with ``layout="overlay"``) and move in sync: frame ``i`` shows
every run at ``t = i / fps``, at the last record row at or before that time (a finished run
holds its final pose).

A red sphere appears at a contact point while that contact is in trouble at the plant
(:func:`contact_trouble`: separated, outside its friction cone, or drifted more than 2 mm
from its contact point), and the caption gives each run's friction figures (the contact
metrics of :mod:`coop.planning.metrics`).
"""

from __future__ import annotations

import html
import math
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import coal
import numpy as np
import numpy.typing as npt
import pinocchio as pin

from coop._checks import is_finite_real, is_positive
from coop.exceptions import VisualizationError
from coop.planning.metrics import CONE_TOLERANCE, SEPARATION_GAP, compute_metrics
from coop.planning.scenario import Scenario
from coop.planning.trajectory import Trajectory
from coop.viz.meshcat_page import RecordingWindow, import_meshcat
from coop.viz.runs import METHOD_COLORS, SLIP_LIMIT, check_trajectories, method_slug

if TYPE_CHECKING:
    import meshcat

Array = npt.NDArray[np.float64]

Layout = Literal["side_by_side", "overlay"]

OBSTACLE_COLOR = 0x8C8C8C
OBJECT_COLOR = 0xD4A017
GOAL_COLOR = 0x2CA02C
TROUBLE_COLOR = 0xE02020
TROUBLE_RADIUS = 0.025
"""Radius of the sphere that marks a contact in trouble [m]."""
MAX_FRAMES = 20000
"""Frames per animation at most (``duration * fps``), to keep the file in the megabytes."""


def _shape_object(geometry: pin.GeometryObject) -> object:
    """The meshcat geometry of a coal shape (pinocchio's conversions)."""
    import_meshcat()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        from pinocchio.visualize.meshcat_visualizer import loadMesh, loadPrimitive

    shape = geometry.geometry
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # unsupported shapes: raised below
        if isinstance(shape, coal.ShapeBase):
            converted = loadPrimitive(geometry)
        elif isinstance(shape, coal.BVHModelBase | coal.ConvexBase):
            converted = loadMesh(shape)
        else:
            converted = None
    if converted is None:
        raise VisualizationError(
            f"write_html_animation: geometry {geometry.name!r} is a {type(shape).__name__}, "
            "which cannot be drawn (boxes, spheres, cylinders, capsules, cones, meshes can)"
        )
    return converted


def _material(color: int, opacity: float = 1.0) -> object:
    mg = import_meshcat().geometry
    if opacity < 1.0:
        return mg.MeshPhongMaterial(color=color, transparent=True, opacity=opacity)
    return mg.MeshPhongMaterial(color=color)


def _lighter(color: str, amount: float) -> int:
    """``#rrggbb`` mixed with white by ``amount`` in [0, 1], as an int."""
    rgb = np.array([int(color[i : i + 2], 16) for i in (1, 3, 5)], dtype=float)
    mixed = np.round(rgb + (255.0 - rgb) * amount).astype(int)
    return int(mixed[0]) << 16 | int(mixed[1]) << 8 | int(mixed[2])


def frame_rows(trajectory: Trajectory, times: npt.ArrayLike) -> npt.NDArray[np.intp]:
    """The last row of a record at or before each time (the first row before it starts).

    Args:
        trajectory: The record (``t`` non-decreasing).
        times: Frame times, shape (F,) [s].

    Returns:
        Row indices, shape (F,).
    """
    index = np.searchsorted(trajectory.t, np.asarray(times, dtype=float) + 1e-12, side="right")
    return np.clip(index - 1, 0, len(trajectory) - 1).astype(np.intp)


def contact_trouble(trajectory: Trajectory) -> npt.NDArray[np.bool_]:
    """Rows where a contact is separated, outside its cone, or has drifted past 2 mm.

    Args:
        trajectory: The record (its contact readings and friction coefficient).

    Returns:
        Shape (N, n_contacts); ``False`` on rows without a plant step.
    """
    normal, tangential = trajectory.normal_force, trajectory.tangential_force
    with np.errstate(invalid="ignore"):
        separated = (normal <= 0.0) | (trajectory.contact_gap > SEPARATION_GAP)
        outside = tangential > trajectory.friction_coefficient * normal + CONE_TOLERANCE
        drifted = trajectory.contact_drift > SLIP_LIMIT
    return np.isfinite(tangential) & (separated | outside | drifted)


def _scene_extent(scenario: Scenario, runs: Mapping[str, Trajectory]) -> tuple[Array, Array]:
    """Lower and upper corners [m] of the geometry origins over the runs' rows, padded."""
    system = scenario.system
    model, collision = system.model, system.collision_model
    data, geometry_data = model.createData(), pin.GeometryData(collision)
    points = [o.placement.translation for o in system.obstacles]
    for trajectory in runs.values():
        for k in np.unique(np.linspace(0, len(trajectory) - 1, 5).astype(np.intp)):
            pin.updateGeometryPlacements(model, data, collision, geometry_data, trajectory.q[k])
            points.extend(m.translation for m in geometry_data.oMg)
    cloud = np.array(points)
    return cloud.min(axis=0) - 0.2, cloud.max(axis=0) + 0.2


def animation_html(
    scenario: Scenario,
    trajectories: Mapping[str, Trajectory],
    *,
    fps: float = 30.0,
    layout: Layout = "side_by_side",
    spacing: float | None = None,
    loop: bool = True,
) -> str:
    """The HTML page of :func:`write_html_animation`, as a string.

    Args:
        scenario: The scenario the runs were made on.
        trajectories: Method name -> record; the ``i``-th run gets ``METHOD_COLORS[i]``.
        fps: Frames per second of the animation [1/s], in (0, 1000]; the records are sampled
            at these times (one second of animation is one second of motion).
        layout: ``"side_by_side"``: one copy of the system per run, ``spacing`` apart along
            the world y axis (the first run at the most negative y, on the left as first
            seen); ``"overlay"``: all runs in one place, the obstacles drawn once (under
            ``_scene``).
        spacing: Distance between the copies' origins [m]; by default the scene's width
            along y plus 0.4 m.
        loop: Replay the animation without end (else once, holding the final frame).

    Returns:
        The page.

    Raises:
        VisualizationError: Bad runs (see :func:`coop.viz.runs.check_trajectories`), a bad
            ``fps``, ``layout`` or ``spacing``, too many frames, or a shape that cannot
            be drawn.
    """
    owner = "write_html_animation"
    runs = check_trajectories(scenario, trajectories, owner)
    _check_options(fps, layout, spacing, owner)
    frames, times = _frame_times(runs, fps, owner)
    meshcat = import_meshcat()
    lower, upper = _scene_extent(scenario, runs)
    offsets = _copy_offsets(lower, upper, len(runs), layout, spacing)
    colors = {name: METHOD_COLORS[i % len(METHOD_COLORS)] for i, name in enumerate(runs)}
    caption = _caption(scenario, runs, colors, layout, fps)
    window = RecordingWindow(f"{scenario.name}: {' vs '.join(runs)}", caption)
    viewer = meshcat.Visualizer(window=window)
    scene = _Scene.of(scenario)
    if layout == "overlay":
        _add_static(viewer["_scene"], scene, offsets[0])  # no run's slug starts with "_"
    animation = meshcat.animation.Animation(default_framerate=fps)
    for (name, trajectory), offset in zip(runs.items(), offsets, strict=True):
        root = viewer[method_slug(name)]
        if layout == "side_by_side":
            _add_static(root, scene, offset)
        else:
            root.set_transform(pin.SE3(np.eye(3), offset).homogeneous)
        # The object is told apart by its arms' colour when overlaid.
        object_color = OBJECT_COLOR if layout == "side_by_side" else _lighter(colors[name], 0.45)
        moving = _add_run(root, scene, trajectory.q[0], int(colors[name][1:], 16), object_color)
        _animate_run(animation, root, scene, trajectory, moving, frames, times)
    _set_camera(viewer, lower, upper, offsets, layout)
    viewer.set_animation(animation, play=True, repetitions=1_000_000 if loop else 1)
    return viewer.static_html()


def _check_options(fps: float, layout: Layout, spacing: float | None, owner: str) -> None:
    if not (is_finite_real(fps) and 0 < fps <= 1000):
        raise VisualizationError(f"{owner}: fps must be in (0, 1000] [1/s], got {fps!r}")
    if layout not in ("side_by_side", "overlay"):
        raise VisualizationError(
            f"{owner}: layout must be 'side_by_side' or 'overlay', got {layout!r}"
        )
    if spacing is not None and not is_positive(spacing):
        raise VisualizationError(f"{owner}: spacing must be > 0 [m], got {spacing!r}")


def _frame_times(
    runs: Mapping[str, Trajectory], fps: float, owner: str
) -> tuple[Array, Array]:
    """Frame numbers and their times [s]: every ``1 / fps`` over the runs, then the end."""
    start = min(float(tr.t[0]) for tr in runs.values())
    duration = max(float(tr.t[-1]) for tr in runs.values()) - start
    n_frames = int(math.floor(duration * fps + 1e-9)) + 1
    if n_frames > MAX_FRAMES:
        raise VisualizationError(
            f"{owner}: {duration:.4g} s at fps={fps:g} is {n_frames} frames, more than "
            f"{MAX_FRAMES}; lower fps"
        )
    frames = np.arange(n_frames, dtype=float)
    if frames[-1] / fps < duration - 1e-9:  # show the final state too
        frames = np.append(frames, duration * fps)
    return frames, start + frames / fps


def _copy_offsets(
    lower: Array, upper: Array, count: int, layout: Layout, spacing: float | None
) -> Array:
    """Where each run's copy of the system stands [m], shape (count, 3)."""
    centre = 0.5 * (lower + upper)
    width = float(upper[1] - lower[1])
    gap = (width + 0.4) if spacing is None else float(spacing)
    offsets = np.zeros((count, 3))
    offsets[:, :2] = -centre[:2]  # the scene's middle at the origin, where the camera looks
    if layout == "side_by_side":
        offsets[:, 1] += (np.arange(count) - 0.5 * (count - 1)) * gap
    return offsets


@dataclass(frozen=True)
class _Scene:
    """What every copy draws: each geometry's meshcat shape, and where it is at a ``q``.

    Attributes:
        scenario: The scenario.
        shapes: The meshcat geometry of each collision geometry, by index.
        obstacle_ids: The obstacles' geometry indices.
        object_id: The object's geometry index, or ``None``.
        data: Scratch data of the system's model.
        geometry_data: Scratch data of its collision model.
    """

    scenario: Scenario
    shapes: dict[int, object]
    obstacle_ids: frozenset[int]
    object_id: int | None
    data: pin.Data
    geometry_data: pin.GeometryData

    @classmethod
    def of(cls, scenario: Scenario) -> _Scene:
        system = scenario.system
        model, collision = system.model, system.collision_model
        return cls(
            scenario,
            {g: _shape_object(collision.geometryObjects[g]) for g in range(collision.ngeoms)},
            frozenset(o.geometry_id for o in system.obstacles),
            system.object.geometry_id if system.object is not None else None,
            model.createData(),
            pin.GeometryData(collision),
        )

    def placements(self, q: Array) -> list[pin.SE3]:
        """Each geometry's placement in the world at ``q``."""
        system = self.scenario.system
        pin.updateGeometryPlacements(
            system.model, self.data, system.collision_model, self.geometry_data, q
        )
        return self.geometry_data.oMg


def _add_static(root: meshcat.Visualizer, scene: _Scene, offset: Array) -> None:
    """Obstacles and the object's goal and via points, under ``root``."""
    root.set_transform(pin.SE3(np.eye(3), offset).homogeneous)
    for obstacle in scene.scenario.system.obstacles:
        node = root[obstacle.name]
        node.set_object(scene.shapes[obstacle.geometry_id], _material(OBSTACLE_COLOR, 0.7))
        node.set_transform(obstacle.placement.homogeneous)
    if scene.object_id is None:
        return
    waypoints = scene.scenario.waypoints
    for k, pose in enumerate(waypoints):
        last = k == len(waypoints) - 1
        node = root["goal" if last else f"via{k}"]
        node.set_object(scene.shapes[scene.object_id], _material(GOAL_COLOR, 0.3 if last else 0.15))
        node.set_transform(pose.homogeneous)


def _add_run(
    root: meshcat.Visualizer, scene: _Scene, q: Array, arm_color: int, object_color: int
) -> list[int]:
    """A run's arms and object under ``root``, at ``q``; the geometries that move."""
    placements = scene.placements(q)
    moving = []
    for g, geometry in enumerate(scene.scenario.system.collision_model.geometryObjects):
        if g in scene.obstacle_ids:
            continue
        node = root[geometry.name]
        node.set_object(
            scene.shapes[g], _material(object_color if g == scene.object_id else arm_color)
        )
        node.set_transform(placements[g].homogeneous)
        if geometry.parentJoint != 0:
            moving.append(g)
    marker = import_meshcat().geometry.Sphere(TROUBLE_RADIUS)
    for contact in scene.scenario.system.contacts:  # placed and shown by the keyframes
        root[f"{contact.name}_trouble"].set_object(marker, _material(TROUBLE_COLOR, 0.8))
    return moving


def _animate_run(
    animation: object,
    root: meshcat.Visualizer,
    scene: _Scene,
    trajectory: Trajectory,
    moving: list[int],
    frames: Array,
    times: Array,
) -> None:
    """The keyframes of the moving geometries: the record's row at or before each time."""
    objects = scene.scenario.system.collision_model.geometryObjects
    system = scene.scenario.system
    trouble = contact_trouble(trajectory)
    for frame, k in zip(frames, frame_rows(trajectory, times), strict=True):
        placements = scene.placements(trajectory.q[k])
        keyframe = animation.at_frame(root, float(frame))  # type: ignore[attr-defined]
        for g in moving:
            xyzquat = pin.SE3ToXYZQUAT(placements[g])
            node = keyframe[objects[g].name]
            node.set_property("position", "vector3", xyzquat[:3].tolist())
            node.set_property("quaternion", "quaternion", xyzquat[3:].tolist())
        for c, contact in enumerate(system.contacts):
            frame_id = contact.task.frame_b_id
            pin.updateFramePlacement(system.model, scene.data, frame_id)
            node = keyframe[f"{contact.name}_trouble"]
            node.set_property("position", "vector3", scene.data.oMf[frame_id].translation.tolist())
            node.set_property("scale", "vector3", [1.0 if trouble[k, c] else 1e-3] * 3)


def _set_camera(
    viewer: meshcat.Visualizer, lower: Array, upper: Array, offsets: Array, layout: Layout
) -> None:
    """Look at the copies from +x, a little to the -y side and above."""
    extent = upper - lower
    span_y = float(extent[1] + np.ptp(offsets[:, 1]))
    reach = 0.5 * max(span_y, float(extent[0]), float(extent[2])) + 0.5
    position = np.array([reach, -0.3 * reach, 0.5 * (lower[2] + upper[2]) + 0.6 * reach])
    # The camera node's frame is three.js's y-up one: world (x, y, z) is (x, z, -y) there.
    viewer["/Cameras/default/rotated/<object>"].set_property(
        "position", [float(position[0]), float(position[2]), float(-position[1])]
    )


def _caption(
    scenario: Scenario,
    runs: Mapping[str, Trajectory],
    colors: Mapping[str, str],
    layout: Layout,
    fps: float,
) -> str:
    rows = []
    for i, (name, trajectory) in enumerate(runs.items()):
        where = ("left" if i == 0 else "right" if i == len(runs) - 1 else "middle") if (
            layout == "side_by_side" and len(runs) > 1
        ) else ""
        converged = trajectory.extras.get("converged")
        status = "" if converged is None else (", converged" if converged else ", not converged")
        rows.append(
            f'<div><span class="swatch" style="background:{colors[name]}"></span>'
            f"{html.escape(name)}{f' ({where})' if where else ''}: "
            f"{trajectory.iterations} iterations, {trajectory.t[-1] - trajectory.t[0]:.3g} s"
            f"{status}{_friction_caption(trajectory)}</div>"
        )
    return (
        f"<b>{html.escape(scenario.name)}</b> at {fps:g} frames/s, real time"
        f"{''.join(rows)}<div>grey: obstacles; translucent green: the object's via points "
        "and goal; red sphere: a contact separated, outside its friction cone or drifted "
        f"more than {SLIP_LIMIT * 1e3:g} mm at that moment</div>"
    )


def _friction_caption(trajectory: Trajectory) -> str:
    """``; mu 0.8: min cone margin 1.6 N, 0 cone violations, ...`` (empty without contacts)."""
    if not trajectory.normal_force.size:
        return ""
    metrics = compute_metrics(trajectory)
    return (
        f"; mu {trajectory.friction_coefficient:g}: min cone margin "
        f"{metrics.min_cone_margin_N:.2f} N, {metrics.cone_violation_steps} cone-violation and "
        f"{metrics.separation_steps} separation steps, max contact-point drift "
        f"{metrics.max_slip_m * 1e3:.3f} mm"
    )


def write_html_animation(
    scenario: Scenario,
    trajectories: Mapping[str, Trajectory],
    path: str | Path,
    *,
    fps: float = 30.0,
    layout: Layout = "side_by_side",
    spacing: float | None = None,
    loop: bool = True,
) -> Path:
    """Write one self-contained HTML animation of the runs of a scenario.

    The file needs no server and no network: open it in a browser from disk. Its panel
    (meshcat's controls, top right) plays, pauses, scrubs and changes the speed.

    Args:
        scenario: The scenario the runs were made on.
        trajectories: Method name -> record (e.g. ``{"iterative": ..., "two_stage": ...}``).
        path: The HTML file to write; its parent directories are created if missing.
        fps: Frames per second [1/s] (see :func:`animation_html`).
        layout: ``"side_by_side"`` or ``"overlay"`` (see :func:`animation_html`).
        spacing: Distance between the copies [m] (see :func:`animation_html`).
        loop: Replay without end.

    Returns:
        The path written.

    Raises:
        VisualizationError: Bad runs or options (see :func:`animation_html`), or ``path``
            cannot be written (a directory, a read-only place).
    """
    target = Path(path)
    if target.is_dir():
        raise VisualizationError(f"write_html_animation: path {str(target)!r} is a directory")
    page = animation_html(
        scenario, trajectories, fps=fps, layout=layout, spacing=spacing, loop=loop
    )
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_text(page, encoding="utf-8")
    except OSError as error:
        raise VisualizationError(
            f"write_html_animation: path {str(target)!r} cannot be written: {error}"
        ) from error
    return target
