r"""What each contact does at a plant step: its forces against its cone, and its geometry.

:class:`ContactReadings` is what friction is judged by, one entry per contact: the normal and
tangential force on the tip, the tip's distance to the surface, how far the tip and its
contact point have moved over the surface from the designed contact point ``b``, and the slip
speed. The MuJoCo plant reports them from MuJoCo's own contacts
(:class:`coop.MujocoPlant`); :func:`contact_readings` computes them for a plant that only
gives the multipliers :math:`\lambda` (the own plant, Eq. 12), from the configuration:

* forces: :math:`f_n = N \lambda`, :math:`|f_t| = |T \lambda|` (:func:`coop.contact_force_maps`:
  the contact's force on the tip, world frame, split along the surface's outward normal);
* ``gap``: :math:`n_w \cdot (p_a - p_b)`, the tip point's height over the surface's plane;
* ``tangential_drift`` and ``contact_point_drift``: the tangential part of
  :math:`p_a - p_b` (a bilateral contact acts at the tip point: both are the same);
* ``slip_speed``: the tangential part of the tip point's velocity relative to the object's
  material point under it.

For a rigid grasp (a weld) the same numbers describe its force part: the grasp's pressing
force along the face normal, the force along the face, and the fingertip point's drift.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
import pinocchio as pin

import hqp
from coop.model._contact_kernel import contact_geometry
from coop.model.grasp_forces import contact_force_maps
from coop.model.system import CooperativeSystem
from hqp.tasks._pair_geometry import translations_view

Array = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


class ContactReadings(NamedTuple):
    """What each contact did during a step, shape (n_contacts,) each.

    On the MuJoCo plant forces are the step's mean and the geometry and velocities are read at
    the start state; :func:`contact_readings` reads all of them at one state.

    Attributes:
        normal_force: Normal force on the tip [N], > 0 compression (MuJoCo's contact normal
            for frictional contacts, the surface's outward normal otherwise).
        tangential_force: Magnitude of the tangential force on the tip [N].
        gap: Frictional: signed distance from the tip sphere to the surface [m] (< 0:
            penetration); otherwise the tip point's height over the surface plane
            ``n_w . (p_a - p_b)``.
        tangential_drift: Tangential distance of the tip point ``p_a`` from the contact
            point ``p_b`` [m].
        contact_point_drift: Tangential distance from ``p_b`` of the point where the tip
            touches the surface [m]: MuJoCo's contact point for a frictional contact (NaN
            while it does not touch), ``p_a`` otherwise.
        slip_speed: Tangential speed of the tip's material point relative to the surface's,
            at that contact point [m/s].
        in_contact: Frictional: MuJoCo reports a contact (touching); otherwise True.
    """

    normal_force: Array
    tangential_force: Array
    gap: Array
    tangential_drift: Array
    contact_point_drift: Array
    slip_speed: Array
    in_contact: BoolArray


def contact_readings(
    system: CooperativeSystem,
    configuration: hqp.Configuration,
    v: npt.ArrayLike,
    lam: npt.ArrayLike,
) -> ContactReadings:
    """The readings of contacts that act at the tip points with multipliers ``lam``.

    Args:
        system: The system.
        configuration: Its configuration, updated (joint Jacobians and frame placements).
        v: The velocity there, shape (nv,).
        lam: The contact multipliers, the project's rows, shape (n_contact_rows,).

    Returns:
        The :class:`ContactReadings` (see the module docstring).
    """
    count = len(system.contacts)
    lam = np.asarray(lam, dtype=float)
    velocity = np.asarray(v, dtype=float)
    maps = contact_force_maps(system, configuration)
    model, data = configuration.model, configuration.data
    oMf = data.oMf
    tip_points, surface_points = np.empty((count, 3)), np.empty((count, 3))
    tip_jacobians = np.empty((count, 3, model.nv))
    surface_jacobians = np.empty((count, 6, model.nv))
    for k, contact in enumerate(system.contacts):
        task = contact.task
        tip_points[k] = oMf[task.frame_a_id].translation
        surface_points[k] = oMf[task.frame_b_id].translation
        tip_jacobians[k] = pin.getFrameJacobian(model, data, task.frame_a_id, _LWA)[:3]
        surface_jacobians[k] = pin.getFrameJacobian(model, data, task.frame_b_id, _LWA)
    tangential, gap, drift, slip = contact_geometry(
        maps.tangent @ lam, tip_points, surface_points, maps.normal_world,
        tip_jacobians @ velocity, surface_jacobians @ velocity,
    )
    return ContactReadings(
        maps.normal @ lam, tangential, gap, drift, drift.copy(), slip, np.ones(count, dtype=bool)
    )


class ContactReader:
    """What :func:`contact_readings` measures of one system, its frames and buffers made once.

    The planners record the readings at every iteration; this reads each contact's frame ids
    once and reuses the gathered points and Jacobians (the kernel's inputs, not its results:
    every returned array is new). It leaves out the normal force, which the recorder has.
    ``tests/test_contact_readings.py`` checks it against :func:`contact_readings` bit for bit.

    Attributes:
        system: The system whose contacts it reads.
    """

    def __init__(self, system: CooperativeSystem) -> None:
        """Read the contacts' frames and allocate the buffers.

        Args:
            system: The system.
        """
        self.system = system
        self._frames = tuple(
            (k, contact.task.frame_a_id, contact.task.frame_b_id)
            for k, contact in enumerate(system.contacts)
        )
        self._tip_frames = np.array([a for _, a, _ in self._frames], dtype=np.intp)
        self._surface_frames = np.array([b for _, _, b in self._frames], dtype=np.intp)
        count, nv = len(system.contacts), system.model.nv
        self._tip_jacobians = np.empty((count, 3, nv))
        self._surface_jacobians = np.empty((count, 6, nv))
        self._data: pin.Data | None = None  # whose data.oMf _translations views (kept alive)
        self._translations: Array | None = None

    def geometry(
        self, configuration: hqp.Configuration, v: npt.ArrayLike, lam: npt.ArrayLike
    ) -> tuple[Array, Array, Array, Array]:
        """The readings without the normal force: what a recorder keeps of them.

        Args:
            configuration: As for :func:`contact_readings`.
            v: As for :func:`contact_readings`.
            lam: As for :func:`contact_readings`.

        Returns:
            ``(tangential_force, gap, tangential_drift, slip_speed)``, shape
            (n_contacts,) each, :class:`ContactReadings`' fields (``contact_point_drift`` is
            ``tangential_drift``).
        """
        lam = np.asarray(lam, dtype=float)
        maps = contact_force_maps(self.system, configuration)
        velocity = np.asarray(v, dtype=float)
        model, data = configuration.model, configuration.data
        tip_points, surface_points = self._points(data)
        tip_jacobians, surface_jacobians = self._tip_jacobians, self._surface_jacobians
        jacobian = pin.getFrameJacobian
        for k, frame_a, frame_b in self._frames:
            tip_jacobians[k] = jacobian(model, data, frame_a, _LWA)[:3]
            surface_jacobians[k] = jacobian(model, data, frame_b, _LWA)
        return contact_geometry(
            maps.tangent @ lam, tip_points, surface_points, maps.normal_world,
            tip_jacobians @ velocity, surface_jacobians @ velocity,
        )

    def _points(self, data: pin.Data) -> tuple[Array, Array]:
        """The tip points ``p_a`` and surface points ``p_b`` in the world, (count, 3) each.

        Gathered in one call each from a view of ``data.oMf``'s translations, which
        follows the placements as pinocchio refreshes them in place (made once per data:
        :func:`hqp.tasks._pair_geometry.translations_view`); one frame at a time when the
        placements cannot be viewed so. The same numbers either way (copies).
        """
        if data is not self._data:
            self._translations = translations_view(data.oMf)
            self._data = data
        view = self._translations
        if view is None:
            oMf = data.oMf
            return (
                np.array([oMf[a].translation for _, a, _ in self._frames]).reshape(-1, 3),
                np.array([oMf[b].translation for _, _, b in self._frames]).reshape(-1, 3),
            )
        return view[self._tip_frames], view[self._surface_frames]


def contact_geometry_reference(
    tangent_forces: Array,
    tip_points: Array,
    surface_points: Array,
    normals: Array,
    tip_velocity: Array,
    surface_velocity: Array,
) -> tuple[Array, Array, Array, Array]:
    """What :func:`coop.model._contact_kernel.contact_geometry` computes, in numpy.

    The definition the compiled kernel is tested against (its arguments and results).
    """
    tangential = np.sqrt(np.square(tangent_forces).sum(axis=1))
    offset = tip_points - surface_points
    gap = np.einsum("ci,ci->c", normals, offset)
    drift = _norm_along_surface(offset, normals)
    under_tip = surface_velocity[:, :3] + np.cross(surface_velocity[:, 3:], offset)
    slip = _norm_along_surface(tip_velocity - under_tip, normals)
    return tangential, gap, drift, slip


def _norm_along_surface(vectors: Array, normals: Array) -> Array:
    """Row-wise ``|x - (x . n) n|`` of vectors ``x`` and unit normals ``n``, (count, 3) each."""
    along = np.einsum("ci,ci->c", vectors, normals)
    return np.sqrt(np.maximum(np.einsum("ci,ci->c", vectors, vectors) - along * along, 0.0))


def tangential_norm(vector: Array, normal: Array) -> float:
    """``|vector - (vector . normal) normal|`` for a unit ``normal``."""
    along = float(vector @ normal)
    return math.sqrt(max(float(vector @ vector) - along * along, 0.0))

