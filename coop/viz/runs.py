"""The runs a figure or an animation shows: their checks, colours and file names.

:func:`check_trajectories` is the input check of :func:`coop.plot_trajectories` and
:func:`coop.write_html_animation`: every run must be a non-empty record of the scenario's
system, with a name that makes its own file name (:func:`method_slug`).
"""

from __future__ import annotations

import re
from collections.abc import Mapping

import numpy as np

from coop.exceptions import VisualizationError
from coop.planning.scenario import Scenario
from coop.planning.trajectory import Trajectory

METHOD_COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b")
"""Colour of the ``i``-th run (in the mapping's order), in the figures and the animation."""


SLIP_LIMIT = 2e-3
"""The largest contact-point drift issue 9 accepts [m]: a threshold in the figures and the
animation (not a metric: :mod:`coop.planning.metrics` reports the drift itself)."""


def method_slug(name: str) -> str:
    """A file-name-safe form of a run's name (``"two stage"`` -> ``"two_stage"``)."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("._") or "run"


def check_trajectories(
    scenario: Scenario, trajectories: Mapping[str, Trajectory], owner: str
) -> dict[str, Trajectory]:
    """Check that every run is a non-empty record of the scenario's system.

    Args:
        scenario: The scenario the runs were made on.
        trajectories: Run name -> record.
        owner: The calling function, for error messages.

    Returns:
        The runs, in the mapping's order.

    Raises:
        VisualizationError: No run, a blank name, an empty record, an array whose shape does
            not fit the scenario's system (a record of another system), a non-finite or
            decreasing time, a non-finite configuration, or two names that give the same
            file name.
    """
    if not trajectories:
        raise VisualizationError(
            f"{owner}: trajectories must be a non-empty mapping of method name to "
            f"coop.Trajectory, got {trajectories!r:.80}"
        )
    widths = _record_widths(scenario)
    runs: dict[str, Trajectory] = {}
    slugs: dict[str, str] = {}
    for name, trajectory in trajectories.items():
        label = f"trajectories[{name!r}]"
        if not name.strip():
            raise VisualizationError(f"{owner}: {label}: method names must be non-empty strings")
        _check_record(scenario, trajectory, widths, f"{owner}: {label}")
        slug = method_slug(name)
        if slug in slugs:
            raise VisualizationError(
                f"{owner}: trajectories[{slugs[slug]!r}] and {label} share the file name "
                f"{slug!r}; rename one"
            )
        slugs[slug] = name
        runs[name] = trajectory
    return runs


_COLUMNS = ("t", "min_distance", "min_obstacle_distance", "waypoint", "saturated")
"""The record's fields of one value per row."""


def _record_widths(scenario: Scenario) -> dict[str, int]:
    """The record's vector fields, (N, width) each, and their widths for this system."""
    system = scenario.system
    nc, rows = len(system.contacts), system.n_contact_rows
    return {
        "q": system.nq, "v": system.nv, "q_d": system.nq, "v_d": system.nv,
        "tau": system.nv, "lam": rows, "lam_d": rows, "normal_force": nc,
        "closure_error": nc, "object_error": 2, "tangential_force": nc, "contact_gap": nc,
        "tip_drift": nc, "contact_drift": nc, "slip_speed": nc,
    }


def _check_record(
    scenario: Scenario, trajectory: Trajectory, widths: Mapping[str, int], label: str
) -> None:
    """One record: not empty, every field's shape, finite non-decreasing ``t``, finite ``q``."""
    n = len(trajectory)
    if n == 0:
        raise VisualizationError(f"{label} is empty (0 rows)")
    system = scenario.system
    for field, width in widths.items():
        shape = np.shape(getattr(trajectory, field))
        if shape != (n, width):
            raise VisualizationError(
                f"{label}.{field} has shape {shape}, expected ({n}, {width}) for scenario "
                f"{scenario.name!r} (nq={system.nq}, nv={system.nv}, "
                f"{system.n_contact_rows} contact rows, {len(system.contacts)} contacts): is "
                "it a record of another system?"
            )
    for field in _COLUMNS:
        shape = np.shape(getattr(trajectory, field))
        if shape != (n,):
            raise VisualizationError(f"{label}.{field} has shape {shape}, expected ({n},)")
    t = trajectory.t
    if not np.isfinite(t).all() or np.any(np.diff(t) < 0):
        raise VisualizationError(f"{label}.t must be finite and non-decreasing [s]")
    if not np.isfinite(trajectory.q).all():
        raise VisualizationError(f"{label}.q has NaN or inf entries")
