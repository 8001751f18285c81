"""Figures of planner runs: the paper's Fig. 2 for each method and a comparison of methods.

:func:`plot_trajectories` writes, for each run ``<method>`` of a scenario:

* ``<method>_joints.png``: one row per arm, joint positions [rad], velocities [rad/s] and
  torques [N m] against time; positions and velocities against their desired values ``q_d``
  and ``v_d`` (dashed), torques with the rows where some torque was clipped at its effort
  limit shaded (the record holds the applied torque only, there is no desired torque);
* ``<method>_forces.png`` (when the system has contacts): one row per contact, the normal
  force (``> 0`` compression) against the desired one, every row of ``lambda`` against
  ``lambda_d``, and the contact's friction-cone margin ``mu f_n - |f_t|`` at the plant
  against zero (``mu`` the run's friction coefficient). The desired normal force is
  ``N(q_k) lambda_d[k]``, with ``N`` the contact tasks' normal-force rows
  (:func:`coop.normal_force_matrix`) at the row's configuration: the map the planners use
  for the record's ``normal_force``;

then ``comparison.png``: all runs together, the minimum signed distances with the safety
distance, the object's position and orientation distance to the goal, the largest contact
closure error with the contact-loss threshold, the smallest normal force, the arms' joint
tracking error ``||q_d - q||``, the smallest cone margin of any contact, and the largest
contact-point drift (``max_slip_m`` of :mod:`coop.planning.metrics`) against 2 mm.

Long records are decimated for drawing: each line keeps the minimum and the maximum of each
of ``max_points / 2`` buckets of rows, so spikes (a dip of the distance, a force peak)
survive. Figures are drawn with matplotlib's Agg canvas, off-screen; no display is needed
and pyplot's global state is not touched.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt
import pinocchio as pin

import hqp
from coop._checks import is_count, is_finite_real
from coop.exceptions import VisualizationError
from coop.model.contact_forces import normal_force_matrix
from coop.planning.metrics import CLOSURE_LOSS
from coop.planning.scenario import Scenario
from coop.planning.trajectory import Trajectory
from coop.viz.runs import METHOD_COLORS, SLIP_LIMIT, check_trajectories, method_slug

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

Array = npt.NDArray[np.float64]

JOINT_COLORS = (
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2",
    "#7f7f7f", "#bcbd22", "#17becf",
)
"""Colour of the ``j``-th joint of an arm, or of the ``j``-th row of a contact force."""

DEFAULT_MAX_POINTS = 1200
"""Points drawn per line at most (see :func:`decimate`)."""


_COMPONENT_LABELS = {
    "frictionless": ("n",),
    "point": ("x", "y", "z"),  # world frame
    "rigid": ("fx", "fy", "fz", "mx", "my", "mz"),  # frame a (LOCAL)
}


def decimate(t: npt.ArrayLike, y: npt.ArrayLike, max_points: int) -> tuple[Array, Array]:
    """Keep the minimum and the maximum of each bucket of rows, in time order.

    Args:
        t: Times, shape (N,) [s].
        y: Values, shape (N,) or (N, k) (one line per column); NaN rows are kept as gaps.
        max_points: Points per line at most (>= 2).

    Returns:
        ``(T, Y)``, both of shape (M, k) (or (M,) for a 1-D ``y``), ``M <= max_points``:
        for column ``j`` the kept rows' times ``T[:, j]`` and values ``Y[:, j]``, ready for
        ``Axes.plot(T, Y)``. Records of at most ``max_points`` rows come back whole.
    """
    t = np.asarray(t, dtype=float)
    values = np.asarray(y, dtype=float)
    flat = values.ndim == 1
    values = values.reshape(len(t), -1)
    n, k = values.shape
    if n <= max_points:
        return (t.copy() if flat else np.repeat(t[:, None], k, axis=1)), (
            values[:, 0].copy() if flat else values.copy()
        )
    buckets = max(1, max_points // 2)
    size = math.ceil(n / buckets)
    m = math.ceil(n / size)
    padded = np.full((m * size, k), np.nan)
    padded[:n] = values
    blocks = padded.reshape(m, size, k)
    missing = np.isnan(blocks)
    low = np.where(missing, np.inf, blocks).argmin(axis=1)  # (m, k); all-NaN -> 0
    high = np.where(missing, -np.inf, blocks).argmax(axis=1)
    start = (np.arange(m) * size)[:, None]
    first = np.minimum(low, high) + start
    second = np.maximum(low, high) + start
    index = np.minimum(np.stack([first, second], axis=1).reshape(2 * m, k), n - 1)
    columns = np.arange(k)[None, :]
    times, kept = t[index], values[index, columns]
    if flat:
        return times[:, 0], kept[:, 0]
    return times, kept


def desired_normal_forces(
    scenario: Scenario, trajectory: Trajectory, rows: npt.ArrayLike | None = None
) -> Array:
    """``N(q_k) lambda_d[k]``: each contact's desired normal force at some rows of a record.

    Args:
        scenario: The scenario of the record.
        trajectory: The record.
        rows: Row indices, shape (M,); every row by default.

    Returns:
        Desired normal forces (> 0 compression), shape (M, n_contacts) [N]; NaN on rows
        without a command (the final row).
    """
    system = scenario.system
    index = np.arange(len(trajectory)) if rows is None else np.asarray(rows, dtype=np.intp)
    out = np.full((index.size, len(system.contacts)), np.nan)
    if not system.contacts or index.size == 0:
        return out
    model = system.model
    configuration = hqp.Configuration(model, pin.normalize(model, trajectory.q[index[0]]))
    for i, k in enumerate(index):
        lam_d = trajectory.lam_d[k]
        if not np.isfinite(lam_d).all():
            continue
        configuration.update(pin.normalize(model, trajectory.q[k]))
        out[i] = normal_force_matrix(system, configuration) @ lam_d
    return out


def plot_trajectories(
    scenario: Scenario,
    trajectories: Mapping[str, Trajectory],
    directory: str | Path,
    *,
    max_points: int = DEFAULT_MAX_POINTS,
    dpi: float = 100.0,
) -> list[Path]:
    """Write the figures of one or more runs of a scenario as PNG files.

    Args:
        scenario: The scenario the runs were made on.
        trajectories: Method name (``"iterative"``, ``"two_stage"``...) -> its record; the
            names, made file-name safe, prefix the files.
        directory: Where to write; created (with its parents) if missing.
        max_points: Points drawn per line at most (see :func:`decimate`), >= 10.
        dpi: Resolution [dots per inch], in (0, 600].

    Returns:
        The files written: per run ``<method>_joints.png`` then (with contacts)
        ``<method>_forces.png``, then ``comparison.png``.

    Raises:
        VisualizationError: Bad runs (see :func:`coop.viz.runs.check_trajectories`), a bad
            ``max_points`` or ``dpi``, or ``directory`` cannot be created or written.
    """
    owner = "plot_trajectories"
    runs = check_trajectories(scenario, trajectories, owner)
    if not is_count(max_points, 10):
        raise VisualizationError(
            f"{owner}: max_points must be an integer >= 10, got {max_points!r}"
        )
    if not (is_finite_real(dpi) and 0 < dpi <= 600):
        raise VisualizationError(f"{owner}: dpi must be in (0, 600], got {dpi!r}")
    out = Path(directory)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise VisualizationError(
            f"{owner}: directory {str(out)!r} cannot be created: {error}"
        ) from error
    if not out.is_dir():
        raise VisualizationError(f"{owner}: directory {str(out)!r} is not a directory")

    from matplotlib.figure import Figure  # late: matplotlib is slow to import

    written: list[Path] = []
    system = scenario.system
    for name, trajectory in runs.items():
        slug = method_slug(name)
        figure = Figure(figsize=(15.0, 1.0 + 2.6 * len(system.arms)), layout="constrained")
        _draw_joints(figure, scenario, name, trajectory, int(max_points))
        written.append(_save(figure, out / f"{slug}_joints.png", dpi, owner))
        if system.contacts:
            figure = Figure(
                figsize=(17.0, 1.0 + 2.6 * len(system.contacts)), layout="constrained"
            )
            _draw_forces(figure, scenario, name, trajectory, int(max_points))
            written.append(_save(figure, out / f"{slug}_forces.png", dpi, owner))
    figure = Figure(figsize=(14.0, 13.0), layout="constrained")
    _draw_comparison(figure, scenario, runs, int(max_points))
    written.append(_save(figure, out / "comparison.png", dpi, owner))
    return written


def _save(figure: Figure, path: Path, dpi: float, owner: str) -> Path:
    try:
        figure.savefig(path, dpi=dpi, format="png")
    except OSError as error:
        raise VisualizationError(
            f"{owner}: directory {str(path.parent)!r}: cannot write {path.name}: {error}"
        ) from error
    return path


def _lines(
    axes: Axes,
    t: Array,
    y: Array,
    colors: Sequence[str],
    max_points: int,
    **style: object,
) -> None:
    """One line per column of ``y``, coloured in order, decimated."""
    if y.size == 0:
        return
    times, values = decimate(t, y, max_points)
    lines = axes.plot(times, values, **style)
    for j, line in enumerate(lines):
        line.set_color(colors[j % len(colors)])


def _short(name: str) -> str:
    return name.split("/")[-1]


def _style_legend(figure: Figure, labels: Sequence[str], title: str) -> None:
    from matplotlib.lines import Line2D

    handles = [
        Line2D([], [], color=JOINT_COLORS[j % len(JOINT_COLORS)], lw=2.0, label=label)
        for j, label in enumerate(labels)
    ]
    handles += [
        Line2D([], [], color="black", lw=1.2, label="actual"),
        Line2D([], [], color="black", lw=1.2, ls="--", label="desired"),
    ]
    figure.legend(handles=handles, loc="outside lower center", ncol=len(handles), fontsize=9)
    figure.suptitle(title, fontsize=12)


def _draw_joints(
    figure: Figure, scenario: Scenario, name: str, trajectory: Trajectory, max_points: int
) -> None:
    system = scenario.system
    t = trajectory.t
    grid = figure.subplots(len(system.arms), 3, sharex=True, squeeze=False)
    for a, arm in enumerate(system.arms):
        q_axes, v_axes, tau_axes = grid[a]
        qi, vi = arm.q_indices, arm.v_indices
        _lines(q_axes, t, trajectory.q[:, qi], JOINT_COLORS, max_points, lw=1.2)
        _lines(q_axes, t, trajectory.q_d[:, qi], JOINT_COLORS, max_points, lw=1.0, ls="--")
        _lines(v_axes, t, trajectory.v[:, vi], JOINT_COLORS, max_points, lw=1.2)
        _lines(v_axes, t, trajectory.v_d[:, vi], JOINT_COLORS, max_points, lw=1.0, ls="--")
        _lines(tau_axes, t, trajectory.tau[:, vi], JOINT_COLORS, max_points, lw=1.2)
        if trajectory.saturated.any():
            tau_axes.fill_between(
                t, 0.0, 1.0, where=trajectory.saturated, step="post", color="red",
                alpha=0.15, lw=0, transform=tau_axes.get_xaxis_transform(),
                label="torque clipped",
            )
            tau_axes.legend(loc="upper right", fontsize=8)
        q_axes.set_ylabel(f"{arm.name}\nposition [rad]")
        v_axes.set_ylabel("velocity [rad/s]")
        tau_axes.set_ylabel("applied torque [N m]")
        for axes in grid[a]:
            axes.grid(True, alpha=0.3)
    for axes in grid[-1]:
        axes.set_xlabel("t [s]")
    labels = [_short(n) for n in system.arms[0].joint_names]
    _style_legend(
        figure, labels,
        f"{scenario.name}, {name}: joint positions, velocities and torques "
        f"({trajectory.iterations} iterations, dt = {trajectory.dt:g} s)",
    )


def _draw_forces(
    figure: Figure, scenario: Scenario, name: str, trajectory: Trajectory, max_points: int
) -> None:
    system = scenario.system
    t = trajectory.t
    n = len(trajectory)
    grid = figure.subplots(len(system.contacts), 3, sharex=True, squeeze=False)
    margins = cone_margins(trajectory)
    rows = np.unique(np.linspace(0, n - 1, min(n, max_points)).astype(np.intp))
    desired = desired_normal_forces(scenario, trajectory, rows)
    for c, contact in enumerate(system.contacts):
        normal_axes, rows_axes, cone_axes = grid[c]
        _lines(cone_axes, t, margins[:, c], ("black",), max_points, lw=1.2)
        cone_axes.axhline(0.0, color="red", lw=1.0, ls="--")
        cone_axes.set_ylabel(f"cone margin, mu = {trajectory.friction_coefficient:g}\n"
                             "mu f_n - |f_t| [N]")
        _lines(normal_axes, t, trajectory.normal_force[:, c], ("black",), max_points, lw=1.2,
               label="actual")
        normal_axes.plot(t[rows], desired[:, c], color="tab:green", lw=1.2, ls="--",
                         label="desired  N(q) lambda_d")
        normal_axes.axhline(0.0, color="red", lw=0.8, alpha=0.6)
        normal_axes.set_ylabel(f"{contact.name} (arm{contact.arm})\nnormal force [N]")
        normal_axes.legend(loc="upper right", fontsize=8)
        block = contact.rows
        _lines(rows_axes, t, trajectory.lam[:, block], JOINT_COLORS, max_points, lw=1.2)
        _lines(rows_axes, t, trajectory.lam_d[:, block], JOINT_COLORS, max_points, lw=1.0,
               ls="--")
        labels = _COMPONENT_LABELS.get(contact.kind, ())
        frame = "world" if contact.kind == "point" else "tip frame" if contact.kind == "rigid" \
            else "normal"
        rows_axes.set_ylabel(f"lambda, {contact.kind} ({frame}) [N, N m]")
        from matplotlib.lines import Line2D

        handles = [
            Line2D([], [], color=JOINT_COLORS[j], lw=2.0, label=label)
            for j, label in enumerate(labels)
        ]
        rows_axes.legend(handles=handles, loc="upper right", fontsize=8, ncol=len(handles))
        for axes in grid[c]:
            axes.grid(True, alpha=0.3)
    for axes in grid[-1]:
        axes.set_xlabel("t [s]")
    figure.suptitle(
        f"{scenario.name}, {name}: contact forces against lambda_d "
        "(solid: actual, dashed: desired; > 0 compression) and their friction-cone margin",
        fontsize=12,
    )


def _draw_comparison(
    figure: Figure, scenario: Scenario, runs: Mapping[str, Trajectory], max_points: int
) -> None:
    grid = figure.subplots(4, 2, sharex=True)
    actuated_q = np.concatenate([arm.q_indices for arm in scenario.system.arms])
    has_object = False
    for i, (name, trajectory) in enumerate(runs.items()):
        color = METHOD_COLORS[i % len(METHOD_COLORS)]
        has_object |= _draw_run(grid, name, trajectory, color, actuated_q, max_points)
    _label_comparison(grid, scenario, has_object)
    figure.suptitle(
        f"{scenario.name}: {' vs '.join(runs)} (verticals: dashed, next waypoint; dash-dot, "
        "a replanning round starts)",
        fontsize=12,
    )


def _draw_run(
    grid: npt.NDArray[np.object_],
    name: str,
    trajectory: Trajectory,
    color: str,
    actuated_q: npt.NDArray[np.intp],
    max_points: int,
) -> bool:
    """One run's lines on the comparison's eight axes; whether it has an object error."""
    (distance, closure), (position, normal), (orientation, tracking), (cone, slip) = grid
    t = trajectory.t
    style = {"color": color, "lw": 1.3}
    obstacle = np.where(np.isfinite(trajectory.min_obstacle_distance),
                        trajectory.min_obstacle_distance, np.nan)
    pairs = np.where(np.isfinite(trajectory.min_distance), trajectory.min_distance, np.nan)
    distance.plot(*decimate(t, obstacle, max_points), label=f"{name}: obstacles", **style)
    distance.plot(*decimate(t, pairs, max_points), ls=":", label=f"{name}: any pair", **style)
    if trajectory.closure_error.size:
        worst = np.maximum(np.max(trajectory.closure_error, axis=1) * 1e3, 1e-9)
        closure.plot(*decimate(t, worst, max_points), label=name, **style)
    if trajectory.normal_force.size:
        weakest = np.min(trajectory.normal_force, axis=1)
        normal.plot(*decimate(t, weakest, max_points), label=name, **style)
        margin = np.min(cone_margins(trajectory), axis=1)
        cone.plot(*decimate(t, margin, max_points),
                  label=f"{name} (mu = {trajectory.friction_coefficient:g})", **style)
        drift = np.max(trajectory.contact_drift, axis=1) * 1e3
        slip.plot(*decimate(t, drift, max_points), label=name, **style)
    has_object = bool(np.isfinite(trajectory.object_error).any())
    if has_object:
        position.plot(*decimate(t, trajectory.object_error[:, 0], max_points),
                      label=name, **style)
        orientation.plot(
            *decimate(t, np.rad2deg(trajectory.object_error[:, 1]), max_points),
            label=name, **style,
        )
        for k in np.flatnonzero(np.diff(trajectory.waypoint)) + 1:
            for axes in (position, orientation):
                axes.axvline(t[k], color=color, lw=0.8, ls="--", alpha=0.6)
    for start in _replanning_times(trajectory):
        for axes in (distance, position):
            axes.axvline(start, color=color, lw=1.0, ls="-.", alpha=0.8)
    error = np.linalg.norm(trajectory.q_d[:, actuated_q] - trajectory.q[:, actuated_q], axis=1)
    tracking.plot(*decimate(t, error, max_points), label=name, **style)
    return has_object


def _label_comparison(
    grid: npt.NDArray[np.object_], scenario: Scenario, has_object: bool
) -> None:
    """The comparison's thresholds, axis labels, legends and "no object/contacts" notes."""
    (distance, closure), (position, normal), (orientation, tracking), (cone, slip) = grid
    distance.axhline(scenario.safety_distance, color="red", lw=1.0, ls="--",
                     label=f"safety distance d_s = {scenario.safety_distance:g} m")
    distance.axhline(0.0, color="black", lw=0.8)
    distance.set_ylabel("minimum signed distance [m]")
    closure.axhline(CLOSURE_LOSS * 1e3, color="red", lw=1.0, ls="--",
                    label=f"contact loss {CLOSURE_LOSS * 1e3:g} mm")
    closure.set_ylabel("largest closure error |Phi_c| [mm]")
    closure.set_yscale("log")  # errors of um next to the 1 mm threshold
    normal.axhline(0.0, color="red", lw=1.0, ls="--", label="tension below")
    normal.set_ylabel("smallest normal force [N]")
    position.set_ylabel("object position error [m]")
    orientation.set_ylabel("object orientation error [deg]")
    tracking.set_ylabel("arm tracking error |q_d - q| [rad]")
    cone.axhline(0.0, color="red", lw=1.0, ls="--", label="cone edge")
    cone.set_ylabel("smallest cone margin mu f_n - |f_t| [N]")
    slip.axhline(SLIP_LIMIT * 1e3, color="red", lw=1.0, ls="--", label=f"{SLIP_LIMIT * 1e3:g} mm")
    slip.set_ylabel("largest contact-point drift [mm]")
    notes = [] if has_object else [((position, orientation), "no object")]
    if not scenario.system.contacts:
        notes.append(((closure, normal), "no contacts"))
        notes.append(((cone, slip), "no contacts"))
    for pair, text in notes:
        for axes in pair:
            axes.text(0.5, 0.5, text, ha="center", va="center", transform=axes.transAxes)
    for axes in grid.flat:
        axes.grid(True, alpha=0.3)
        if axes.get_legend_handles_labels()[0]:
            axes.legend(loc="best", fontsize=8)
    for axes in grid[-1]:
        axes.set_xlabel("t [s]")


def _replanning_times(trajectory: Trajectory) -> list[float]:
    """Start times [s] of the rounds after the first (``extras["rounds"]`` of a two-stage run)."""
    rounds = trajectory.extras.get("rounds")
    if not isinstance(rounds, Sequence):
        return []
    times = []
    for entry in rounds[1:]:
        start = entry.get("start_time") if isinstance(entry, Mapping) else None
        if isinstance(start, int | float) and math.isfinite(start):
            times.append(float(start))
    return times


def cone_margins(trajectory: Trajectory) -> Array:
    """``mu f_n - |f_t|`` per row and contact at the plant [N], shape (N, n_contacts).

    NaN on rows without a plant step (a kinematic plan, the final row).
    """
    return trajectory.friction_coefficient * trajectory.normal_force - trajectory.tangential_force
