"""The per-contact arithmetic of :func:`coop.contact_force_maps` in one compiled call (numba).

:func:`force_map_layout` reads a system's contacts once (tasks, frames, normals, kinds, rows).

:func:`force_maps` computes each contact's outward normal ``R_b n`` (numpy's product,
:func:`coop.model._contact_kernel.rotate`) and calls :func:`tangent_bases_and_rows`, which
computes each contact's tangent basis (the formula of
:func:`coop.model.grasp_cones._tangent_basis`, the same operations in the same order: the
same numbers, no fused multiply-add without ``fastmath``) and writes the rows of the
frictionless and point contacts, which are copies of the normal and of the basis. The loop in
:func:`coop.model.grasp_cones.contact_force_maps_reference` stays the definition
(tests/test_grasp_forces.py checks both, bit for bit).

The kernels compile on first use and is cached on disk (``cache=True``).
"""

from __future__ import annotations

import weakref
from typing import NamedTuple

import numba
import numpy as np
import numpy.typing as npt

import hqp
from coop.model._contact_kernel import rotate
from coop.model.system import CooperativeSystem

FRICTIONLESS, POINT, RIGID = 0, 1, 2
"""The kind codes of :func:`tangent_bases_and_rows`."""


class ForceMapLayout(NamedTuple):
    """What :func:`coop.contact_force_maps` reads of a system's contacts, once per system."""

    rows: int
    tasks: tuple[hqp.ContactTask, ...]
    frames_b: tuple[int, ...]  # each contact's surface frame ``b``
    directions: npt.NDArray[np.float64]  # each task's normal in frame ``b``, (count, 3)
    kinds: npt.NDArray[np.intp]
    starts: npt.NDArray[np.intp]
    stops: npt.NDArray[np.intp]
    rigid: tuple[tuple[int, int, int, slice], ...]  # (contact, frame a, frame b, rows)


_LAYOUTS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_KIND_CODES = {"frictionless": FRICTIONLESS, "point": POINT, "rigid": RIGID}


def force_map_layout(system: CooperativeSystem) -> ForceMapLayout:
    """The contacts' tasks, kinds and rows (a system's contacts are fixed)."""
    layout = _LAYOUTS.get(system)
    if layout is None:
        contacts = system.contacts
        layout = ForceMapLayout(
            system.n_contact_rows,
            tuple(c.task for c in contacts),
            tuple(c.task.frame_b_id for c in contacts),
            np.array([c.task.normal for c in contacts], dtype=np.float64).reshape(-1, 3),
            np.array([_KIND_CODES[c.kind] for c in contacts], dtype=np.intp),
            np.array([c.rows.start for c in contacts], dtype=np.intp),
            np.array([c.rows.stop for c in contacts], dtype=np.intp),
            tuple(
                (k, c.task.frame_a_id, c.task.frame_b_id, c.rows)
                for k, c in enumerate(contacts)
                if c.kind == "rigid"
            ),
        )
        for array in (layout.directions, layout.kinds, layout.starts, layout.stops):
            array.setflags(write=False)
        _LAYOUTS[system] = layout
    return layout


@numba.njit(cache=True)
def force_maps(
    rotations: np.ndarray,
    directions: np.ndarray,
    kinds: np.ndarray,
    starts: np.ndarray,
    stops: np.ndarray,
    rows: int,
):
    """The normals, the bases and the frictionless and point contacts' rows, allocated here.

    Args:
        rotations: Each contact's frame ``b`` rotation ``R_b``, shape (count, 3, 3).
        directions: Each contact's normal ``n`` in frame ``b``, shape (count, 3).
        kinds: As for :func:`tangent_bases_and_rows`.
        starts: As for :func:`tangent_bases_and_rows`.
        stops: As for :func:`tangent_bases_and_rows`.
        rows: ``r``, the stacked rows.

    Returns:
        ``(normal, tangent, normals, bases)``: ``N`` (count, r) and ``T`` (count, 2, r) with
        the frictionless and point contacts' rows (the rigid ones' are zero, the caller's);
        ``normals = R_b n`` (numpy's product, :func:`coop.model._contact_kernel.rotate`),
        (count, 3); the tangent bases, (count, 2, 3).
    """
    count = rotations.shape[0]
    normals = np.empty((count, 3))
    for k in range(count):
        rotate(rotations, directions, k, normals)
    normal = np.zeros((count, rows))
    tangent = np.zeros((count, 2, rows))
    bases = np.empty((count, 2, 3))
    tangent_bases_and_rows(normals, kinds, starts, stops, normal, tangent, bases)
    return normal, tangent, normals, bases


@numba.njit(cache=True)
def tangent_bases_and_rows(
    normals: np.ndarray,
    kinds: np.ndarray,
    starts: np.ndarray,
    stops: np.ndarray,
    normal: np.ndarray,
    tangent: np.ndarray,
    bases: np.ndarray,
) -> None:
    """Every contact's tangent basis; the frictionless and point contacts' rows.

    Args:
        normals: Each contact's unit surface normal, world frame, shape (count, 3).
        kinds: Each contact's kind code (``FRICTIONLESS``, ``POINT``, ``RIGID``), (count,).
        starts: First row of each contact in the stacked rows, shape (count,).
        stops: One past its last row, shape (count,).
        normal: ``N``, shape (count, r), zero on entry: the rows of the frictionless (ones)
            and point (the normal) contacts are written.
        tangent: ``T``, shape (count, 2, r), zero on entry: the point contacts' rows (the
            basis) are written.
        bases: Out, each contact's basis, shape (count, 2, 3) (the rigid ones' force maps
            are the caller's).
    """
    for k in range(normals.shape[0]):
        x, y, z = normals[k, 0], normals[k, 1], normals[k, 2]
        sign = 1.0 if z >= 0.0 else -1.0
        a = -1.0 / (sign + z)
        b = x * y * a
        bases[k, 0, 0] = 1.0 + sign * x * x * a
        bases[k, 0, 1] = sign * b
        bases[k, 0, 2] = -sign * x
        bases[k, 1, 0] = b
        bases[k, 1, 1] = sign + y * y * a
        bases[k, 1, 2] = -y
        start, stop = starts[k], stops[k]
        if kinds[k] == FRICTIONLESS:
            for j in range(start, stop):
                normal[k, j] = 1.0
        elif kinds[k] == POINT:
            for j in range(3):
                normal[k, start + j] = normals[k, j]
                tangent[k, 0, start + j] = bases[k, 0, j]
                tangent[k, 1, start + j] = bases[k, 1, j]
