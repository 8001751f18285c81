"""The recorder's contact readings of the own plant in two compiled calls (numba).

:class:`coop.model.contact_readings.ContactReader` reads a row's contacts in three steps:
:func:`reader_inputs` gathers each contact's frame placements from views of ``data.oMf``,
computes the normals ``R_b n``, the tangent bases and the point contacts' rows of ``T``
(:func:`coop.model._force_map_kernel.tangent_bases_and_rows`, the arithmetic of
:func:`coop.contact_force_maps`) and the tip and surface frames' Jacobians in
``LOCAL_WORLD_ALIGNED`` from pinocchio's joint Jacobians ``data.J``; numpy then computes the
BLAS products ``T lambda`` and ``J v`` (their sums cannot be repeated here bit for bit); and
:func:`geometry_rows` writes :func:`coop.model._contact_kernel.contact_geometry`'s numbers
into the recorder's rows.

A frame's ``LOCAL_WORLD_ALIGNED`` Jacobian is pinocchio's ``getFrameJacobian``: the columns
of the joints that support the frame are ``data.J``'s, the linear part shifted to the frame's
point ``p``, ``v - p x w`` (``translateJointJacobian``: the cross product's three
differences, then the subtraction), the other columns zero; the same numbers
(tests/test_contact_readings.py checks them against ``pin.getFrameJacobian``).

The kernels compile on first use and are cached on disk (``cache=True``).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from coop.model._contact_kernel import _norm_along, _row_dot, rotate
from coop.model._force_map_kernel import tangent_bases_and_rows


@numba.njit(cache=True)
def _lwa_jacobian(
    world: np.ndarray,
    points: np.ndarray,
    k: int,
    columns: np.ndarray,
    out: np.ndarray,
) -> None:
    """``out[k]``: rows of the frame Jacobian at ``points[k]`` (3: linear, 6: both)."""
    p0, p1, p2 = points[k, 0], points[k, 1], points[k, 2]
    angular = out.shape[1] == 6
    for j in range(columns.shape[1]):
        if not columns[k, j]:
            continue
        w0, w1, w2 = world[3, j], world[4, j], world[5, j]
        out[k, 0, j] = world[0, j] - (p1 * w2 - p2 * w1)
        out[k, 1, j] = world[1, j] - (p2 * w0 - p0 * w2)
        out[k, 2, j] = world[2, j] - (p0 * w1 - p1 * w0)
        if angular:
            out[k, 3, j] = w0
            out[k, 4, j] = w1
            out[k, 5, j] = w2


@numba.njit(cache=True)
def reader_inputs(
    rotations: np.ndarray,
    translations: np.ndarray,
    world_jacobian: np.ndarray,
    tip_frames: np.ndarray,
    surface_frames: np.ndarray,
    directions: np.ndarray,
    kinds: np.ndarray,
    starts: np.ndarray,
    stops: np.ndarray,
    tip_columns: np.ndarray,
    surface_columns: np.ndarray,
    frame_rotations: np.ndarray,
    normal: np.ndarray,
    tangent: np.ndarray,
    normals: np.ndarray,
    bases: np.ndarray,
    tip_points: np.ndarray,
    surface_points: np.ndarray,
    tip_jacobians: np.ndarray,
    surface_jacobians: np.ndarray,
) -> None:
    """The contacts' points, normals, bases, point rows of ``T`` and Jacobians, in place.

    Args:
        rotations: Every frame's rotation ``R`` (a view of ``data.oMf``), (n_frames, 3, 3).
        translations: Every frame's translation (a view of ``data.oMf``), (n_frames, 3).
        world_jacobian: ``data.J``, the joints' Jacobians in the world, shape (6, nv).
        tip_frames: Each contact's tip frame ``a``, shape (count,).
        surface_frames: Each contact's surface frame ``b``, shape (count,).
        directions: Each contact's normal ``n`` in frame ``b``, shape (count, 3).
        kinds: As for :func:`~coop.model._force_map_kernel.tangent_bases_and_rows`.
        starts: As for it.
        stops: As for it.
        tip_columns: The velocity columns of the joints that support each tip frame,
            shape (count, nv), boolean.
        surface_columns: Those of each surface frame, shape (count, nv).
        frame_rotations: Out, each contact's ``R_b``, shape (count, 3, 3).
        normal: ``N`` as ``tangent_bases_and_rows`` writes it (count, r), zero but for
            the rows it writes.
        tangent: ``T``, shape (count, 2, r), zero but for the rows written here (the point
            contacts') and the rigid grasps' blocks (the caller's).
        normals: Out, ``R_b n``, shape (count, 3).
        bases: Out, the tangent bases, shape (count, 2, 3).
        tip_points: Out, ``p_a``, shape (count, 3) [m].
        surface_points: Out, ``p_b``, shape (count, 3) [m].
        tip_jacobians: The tips' linear Jacobians, shape (count, 3, nv), zero outside the
            supporting columns (written here).
        surface_jacobians: The surface frames' Jacobians, shape (count, 6, nv), likewise.
    """
    for k in range(tip_frames.size):
        a, b = tip_frames[k], surface_frames[k]
        for i in range(3):
            tip_points[k, i] = translations[a, i]
            surface_points[k, i] = translations[b, i]
            for j in range(3):
                frame_rotations[k, i, j] = rotations[b, i, j]
        rotate(frame_rotations, directions, k, normals)
    tangent_bases_and_rows(normals, kinds, starts, stops, normal, tangent, bases)
    for k in range(tip_frames.size):
        _lwa_jacobian(world_jacobian, tip_points, k, tip_columns, tip_jacobians)
        _lwa_jacobian(world_jacobian, surface_points, k, surface_columns, surface_jacobians)


@numba.njit(cache=True)
def geometry_rows(
    tangent_forces: np.ndarray,
    tip_points: np.ndarray,
    surface_points: np.ndarray,
    normals: np.ndarray,
    tip_velocity: np.ndarray,
    surface_velocity: np.ndarray,
    row: int,
    tangential: np.ndarray,
    gap: np.ndarray,
    drift: np.ndarray,
    contact_drift: np.ndarray,
    slip: np.ndarray,
) -> None:
    """:func:`~coop.model._contact_kernel.contact_geometry`'s numbers, written in row ``row``.

    Args:
        tangent_forces: As for ``contact_geometry``, and the next five.
        tip_points: As for it.
        surface_points: As for it.
        normals: As for it.
        tip_velocity: As for it.
        surface_velocity: As for it.
        row: The row of the outputs to write.
        tangential: Out, the tangential forces, shape (rows, count): row ``row`` written.
        gap: Out, likewise.
        drift: Out, the tangential drift, likewise.
        contact_drift: Out, the drift again (a bilateral contact's contact point is the tip's).
        slip: Out, the slip speeds, likewise.
    """
    count = tip_points.shape[0]
    offset = np.empty((count, 3))
    relative = np.empty((count, 3))
    for k in range(count):
        t0, t1 = tangent_forces[k, 0], tangent_forces[k, 1]
        tangential[row, k] = math.sqrt(t0 * t0 + t1 * t1)
        for i in range(3):
            offset[k, i] = tip_points[k, i] - surface_points[k, i]
        gap[row, k] = _row_dot(normals, offset, k)
        along = _norm_along(offset, normals, k)
        drift[row, k] = along
        contact_drift[row, k] = along
        w0, w1, w2 = surface_velocity[k, 3], surface_velocity[k, 4], surface_velocity[k, 5]
        o0, o1, o2 = offset[k, 0], offset[k, 1], offset[k, 2]
        relative[k, 0] = tip_velocity[k, 0] - (surface_velocity[k, 0] + (w1 * o2 - w2 * o1))
        relative[k, 1] = tip_velocity[k, 1] - (surface_velocity[k, 1] + (w2 * o0 - w0 * o2))
        relative[k, 2] = tip_velocity[k, 2] - (surface_velocity[k, 2] + (w0 * o1 - w1 * o0))
        slip[row, k] = _norm_along(relative, normals, k)
