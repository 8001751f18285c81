"""Figures (matplotlib) and an HTML animation (meshcat) of planner runs."""

from coop.viz.animation import (
    animation_html,
    write_html_animation,
)
from coop.viz.plots import (
    plot_trajectories,
)

__all__ = [
    "animation_html",
    "plot_trajectories",
    "write_html_animation",
]
