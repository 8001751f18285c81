"""MuJoCo as the plant: the model of a system built by program, the state maps and the plant.

* :mod:`~coop.dynamics.mujoco.options`: :class:`MujocoOptions` (contacts, friction, cones);
* :mod:`~coop.dynamics.mujoco.mjcf`: the MJCF of a system and how each part is modelled;
* :mod:`~coop.dynamics.mujoco.model`: :func:`build_mujoco_model`, the compiled model and maps;
* :mod:`~coop.dynamics.mujoco.state`: the exact maps between pinocchio's state and MuJoCo's;
* :mod:`~coop.dynamics.mujoco.plant`: :class:`MujocoPlant`, stepped where the own
  :class:`coop.Simulator` is, with the forces in the project's rows
  (:mod:`~coop.dynamics.mujoco.forces`) and per-contact readings.
"""

from coop.dynamics.mujoco.model import MujocoContact, MujocoModel, build_mujoco_model
from coop.dynamics.mujoco.options import (
    CONE_TYPES,
    CONTACT_MODES,
    MujocoModelError,
    MujocoOptions,
)
from coop.dynamics.mujoco.plant import MujocoPlant, MujocoStep

__all__ = [
    "CONE_TYPES",
    "CONTACT_MODES",
    "MujocoContact",
    "MujocoModel",
    "MujocoModelError",
    "MujocoOptions",
    "MujocoPlant",
    "MujocoStep",
    "build_mujoco_model",
]
