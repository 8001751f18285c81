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
from coop.model._force_map_kernel import force_map_layout
from coop.model._reader_kernel import geometry_rows, reader_inputs
from coop.model.grasp_forces import contact_force_maps
from coop.model.system import CooperativeSystem
from hqp._storage_views import SE3_WIDTH, se3_doubles, storage_view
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

    The planners record the readings at every iteration; this reads each contact's frames and
    the joints that support them once, and reuses its buffers (the kernels' inputs, not the
    results: :meth:`geometry` returns new arrays, :meth:`write_rows` writes the caller's). It
    leaves out the normal force, which the recorder has. Where pinocchio's placements can be
    viewed (:func:`placements_views`) and ``data.J`` is a view, two compiled calls
    (:mod:`coop.model._reader_kernel`) and numpy's three products do the work; otherwise the
    frames are read one at a time as :func:`contact_readings` reads them.
    ``tests/test_contact_readings.py`` checks both against :func:`contact_readings` bit for
    bit.

    Attributes:
        system: The system whose contacts it reads.
    """

    def __init__(self, system: CooperativeSystem) -> None:
        """Read the contacts' frames and allocate the buffers.

        Args:
            system: The system.
        """
        self.system = system
        model = system.model
        self._frames = tuple(
            (k, contact.task.frame_a_id, contact.task.frame_b_id)
            for k, contact in enumerate(system.contacts)
        )
        self._tip_frames = np.array([a for _, a, _ in self._frames], dtype=np.intp)
        self._surface_frames = np.array([b for _, _, b in self._frames], dtype=np.intp)
        count, nv, rows = len(system.contacts), model.nv, system.n_contact_rows
        self._layout = force_map_layout(system)
        self._tip_columns = _supporting_columns(model, self._tip_frames)
        self._surface_columns = _supporting_columns(model, self._surface_frames)
        self._frame_rotations = np.empty((count, 3, 3))
        self._normal = np.zeros((count, rows))
        self._tangent = np.zeros((count, 2, rows))
        self._normals = np.zeros((count, 3))
        self._bases = np.zeros((count, 2, 3))
        self._tip_points = np.zeros((count, 3))
        self._surface_points = np.zeros((count, 3))
        self._tip_jacobians = np.zeros((count, 3, nv))
        self._surface_jacobians = np.zeros((count, 6, nv))
        self._tangent_forces = np.empty((count, 2))
        self._tip_velocity = np.empty((count, 3))
        self._surface_velocity = np.empty((count, 6))
        self._data: pin.Data | None = None  # whose placements and J the views view (kept alive)
        self._views: tuple[Array, Array, Array] | None = None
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
        out = np.empty((5, 1, len(self._frames)))
        self.write_rows(
            configuration, np.asarray(v, dtype=float), np.asarray(lam, dtype=float), 0, *out
        )
        return out[0, 0], out[1, 0], out[2, 0], out[4, 0]

    def write_rows(
        self,
        configuration: hqp.Configuration,
        v: Array,
        lam: Array,
        row: int,
        tangential: Array,
        gap: Array,
        drift: Array,
        contact_drift: Array,
        slip: Array,
    ) -> None:
        """:meth:`geometry`'s numbers written in row ``row`` of the caller's arrays.

        Args:
            configuration: As for :func:`contact_readings`.
            v: The velocity there, float64, shape (nv,).
            lam: The contact multipliers, float64, shape (n_contact_rows,).
            row: The row to write.
            tangential: Out, shape (rows, n_contacts): the tangential force [N].
            gap: Out, likewise: the gap [m].
            drift: Out, likewise: the tangential drift [m].
            contact_drift: Out, likewise: the contact point's drift (the drift again) [m].
            slip: Out, likewise: the slip speed [m/s].
        """
        data = configuration.data
        if data is not self._data:
            self._views = _kernel_views(data)
            self._translations = translations_view(data.oMf) if self._views is None else None
            self._data = data
        views = self._views
        layout = self._layout
        if views is None:
            self._inputs_frame_by_frame(configuration)
        else:
            rotations, translations, world_jacobian = views
            reader_inputs(
                rotations, translations, world_jacobian, self._tip_frames,
                self._surface_frames, layout.directions, layout.kinds, layout.starts,
                layout.stops, self._tip_columns, self._surface_columns,
                self._frame_rotations, self._normal, self._tangent, self._normals,
                self._bases, self._tip_points, self._surface_points, self._tip_jacobians,
                self._surface_jacobians,
            )
            oMf, tangent, bases = data.oMf, self._tangent, self._bases
            for k, frame_a, frame_b, block in layout.rigid:  # contact_force_maps' rigid rows
                oMa, oMb = oMf[frame_a], oMf[frame_b]
                force_map = oMa.rotation @ pin.Jlog6(oMb.actInv(oMa)).T[:3]
                tangent[k, :, block] = bases[k].copy() @ force_map
        np.matmul(self._tangent, lam, out=self._tangent_forces)
        np.matmul(self._tip_jacobians, v, out=self._tip_velocity)
        np.matmul(self._surface_jacobians, v, out=self._surface_velocity)
        geometry_rows(
            self._tangent_forces, self._tip_points, self._surface_points, self._normals,
            self._tip_velocity, self._surface_velocity, row, tangential, gap, drift,
            contact_drift, slip,
        )

    def _inputs_frame_by_frame(self, configuration: hqp.Configuration) -> None:
        """The kernel's inputs as :func:`contact_readings` reads them, one frame at a time."""
        maps = contact_force_maps(self.system, configuration)
        self._tangent[...] = maps.tangent
        self._normals[...] = maps.normal_world
        model, data = configuration.model, configuration.data
        view, oMf = self._translations, data.oMf
        if view is None:
            for k, frame_a, frame_b in self._frames:
                self._tip_points[k] = oMf[frame_a].translation
                self._surface_points[k] = oMf[frame_b].translation
        else:
            self._tip_points[...] = view[self._tip_frames]
            self._surface_points[...] = view[self._surface_frames]
        jacobian = pin.getFrameJacobian
        for k, frame_a, frame_b in self._frames:
            self._tip_jacobians[k] = jacobian(model, data, frame_a, _LWA)[:3]
            self._surface_jacobians[k] = jacobian(model, data, frame_b, _LWA)


def _supporting_columns(model: pin.Model, frames: npt.NDArray[np.intp]) -> BoolArray:
    """Per frame, the velocity columns of the joints from the root to its parent joint."""
    columns = np.zeros((frames.size, model.nv), dtype=bool)
    for k, frame in enumerate(frames):
        joint = model.frames[int(frame)].parentJoint
        while joint > 0:
            start = model.joints[joint].idx_v
            columns[k, start : start + model.joints[joint].nv] = True
            joint = model.parents[joint]
    return columns


def _kernel_views(data: pin.Data) -> tuple[Array, Array, Array] | None:
    """``data.oMf``'s rotations and translations and ``data.J``, as views, or ``None``.

    The views follow ``data`` as pinocchio refreshes it in place (the caller keeps ``data``
    alive); ``None`` when one cannot be made (:func:`placements_views`, or ``data.J`` is a
    copy).
    """
    placements = placements_views(data.oMf)
    world_jacobian = data.J
    if placements is None or world_jacobian.flags.owndata or world_jacobian.ndim != 2:
        return None
    return placements[0], placements[1], world_jacobian


def placements_views(placements: pin.StdVec_SE3) -> tuple[Array, Array] | None:
    """The rotations (N, 3, 3) and translations (N, 3) of a vector of placements, as views.

    Read-only views of the vector's own storage (:func:`hqp._storage_views.storage_view`,
    each element's column-major rotation, then its translation). The caller keeps the
    owner of ``placements`` alive and does not resize it.

    Returns:
        ``(rotations, translations)``, or ``None`` when they cannot be viewed so.
    """
    if not isinstance(placements, pin.StdVec_SE3):
        return None
    view = storage_view(placements, SE3_WIDTH, se3_doubles)
    if view is None:
        return None
    rotations = np.lib.stride_tricks.as_strided(
        view, shape=(view.shape[0], 3, 3), strides=(view.strides[0], 8, 24), writeable=False
    )
    return rotations, view[:, 9:]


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

