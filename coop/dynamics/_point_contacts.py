r"""``Phi`` and the drift of point contacts in one kernel call per state (the plant's hot path).

For a ``point`` contact (:class:`hqp.ContactTask`) ``Phi = p_a - p_b`` and the drift is the
difference of the two frames' classical accelerations at ``qddot = 0``, in the world frame.
:meth:`hqp.ContactTask.compute_error` and :meth:`~hqp.ContactTask.compute_drift` read them
from pinocchio frame by frame (six Python calls per contact); :class:`PointContactTerms` reads
the same numbers for all contacts at once from views of the pinocchio data's own storage
(``oMf``, ``oMi``, ``v``, ``a``) in :func:`point_terms`, which does pinocchio's arithmetic in
pinocchio's order: the result is the tasks' bit for bit (tests/test_simulator_point_contacts.py
compares them on the scenarios and on random states). The tasks' methods stay the reference
and the path for every other kind.

pinocchio (``getFrameClassicalAcceleration``, ``LOCAL_WORLD_ALIGNED``) computes, for a frame
of placement ``(R_f, p)`` in its joint ``j`` (``oMi = (R, t)``, ``v_j``, ``a_j`` local):
:math:`v = R (v_{lin} + v_{ang} \times p)`, :math:`\omega = R v_{ang}`,
:math:`a = R (a_{lin} + a_{ang} \times p) + \omega \times v`. Eigen's 3x3 products on this
build sum rows 0 and 1 as ``(r0 x0 + r1 x1) + r2 x2`` (two rows in one SSE packet) and row 2 as
``r0 x0 + (r1 x1 + r2 x2)`` (its scalar reduction); the tests would see another order.
"""

from __future__ import annotations

from collections.abc import Sequence

import numba
import numpy as np
import numpy.typing as npt
import pinocchio as pin

import hqp
from hqp._storage_views import MOTION_WIDTH as _MOTION_WIDTH
from hqp._storage_views import SE3_WIDTH as _SE3_WIDTH
from hqp._storage_views import motion_doubles as _motion_doubles
from hqp._storage_views import se3_doubles as _se3_doubles
from hqp._storage_views import storage_view

Array = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

_VIEWS_KEPT = 8  # data objects whose views are kept (a planner's and the plant's, a few runs)


class PointContactTerms:
    """``Phi`` and the drift of a sequence of point contacts, for configurations of one model.

    Build it with :meth:`of`, which answers ``None`` where it does not apply (a contact of
    another kind, frames that are not the model's).
    """

    def __init__(self, model: pin.Model, contacts: Sequence[hqp.ContactTask]) -> None:
        self._model = model
        frames = np.array([[c.frame_a_id, c.frame_b_id] for c in contacts], dtype=np.int64)
        self._frames = frames
        self._joints = np.array(
            [[model.frames[int(f)].parentJoint for f in pair] for pair in frames], dtype=np.int64
        )
        self._offsets = np.array(
            [[model.frames[int(f)].placement.translation for f in pair] for pair in frames]
        )
        # id(data) -> (data, its views): the data kept alive while its storage is viewed.
        self._views: dict[int, tuple[pin.Data, tuple[Array, Array, Array, Array] | None]] = {}

    @classmethod
    def of(cls, model: pin.Model, contacts: Sequence[hqp.ContactTask]) -> PointContactTerms | None:
        """The terms of ``contacts`` on ``model``, or ``None`` where the tasks must compute them.

        They apply when there are contacts, every one a point contact built on ``model``
        itself (its frame indices are ``model``'s, and the tasks' model check, which this
        path skips, would always pass).
        """
        if not contacts or any(c.kind != "point" or c._model is not model for c in contacts):
            return None
        return cls(model, contacts)

    def __call__(self, configuration: hqp.Configuration) -> tuple[Array, Array] | None:
        """``(Phi, drift)`` stacked in the contacts' order, shapes (3 k,), or ``None``.

        Args:
            configuration: A configuration of this model, updated with a velocity.

        Returns:
            New arrays, the tasks' ``compute_error`` and ``compute_drift`` concatenated, bit
            for bit; ``None`` when the configuration's data cannot be viewed (then ask the
            tasks).
        """
        if configuration.model is not self._model or configuration.v is None:
            return None  # the tasks' checks name the cause
        data = configuration.data
        entry = self._views.get(id(data))
        if entry is None or entry[0] is not data:
            if len(self._views) >= _VIEWS_KEPT:
                self._views.clear()
            entry = self._views[id(data)] = (data, _data_views(self._model, data))
        views = entry[1]
        if views is None:
            return None
        placements, joint_placements, velocities, accelerations = views
        return point_terms(
            placements, joint_placements, velocities, accelerations,
            self._frames, self._joints, self._offsets,
        )  # fmt: skip


def _data_views(model: pin.Model, data: pin.Data) -> tuple[Array, Array, Array, Array] | None:
    """Read-only views of ``data.oMf``, ``oMi`` (N, 12) and ``v``, ``a`` (N, 6), or ``None``."""
    placements = storage_view(data.oMf, _SE3_WIDTH, _se3_doubles)
    joint_placements = storage_view(data.oMi, _SE3_WIDTH, _se3_doubles)
    velocities = storage_view(data.v, _MOTION_WIDTH, _motion_doubles)
    accelerations = storage_view(data.a, _MOTION_WIDTH, _motion_doubles)
    views = (placements, joint_placements, velocities, accelerations)
    if any(view is None for view in views):
        return None
    if placements.shape[0] != model.nframes or velocities.shape[0] != model.njoints:
        return None
    if joint_placements.shape[0] != model.njoints or accelerations.shape[0] != model.njoints:
        return None
    return views  # type: ignore[return-value]


@numba.njit(cache=True)
def point_terms(
    placements: Array,
    joint_placements: Array,
    velocities: Array,
    accelerations: Array,
    frames: IntArray,
    joints: IntArray,
    offsets: Array,
) -> tuple[Array, Array]:
    """``Phi`` and the drift of point contacts, pinocchio's arithmetic in its order.

    Args:
        placements: ``data.oMf`` viewed, shape (nframes, 12).
        joint_placements: ``data.oMi`` viewed, shape (njoints, 12).
        velocities: ``data.v`` viewed, shape (njoints, 6) (local, linear then angular).
        accelerations: ``data.a`` viewed, shape (njoints, 6), at ``qddot = 0``.
        frames: Per contact its frames ``a`` and ``b``, shape (k, 2).
        joints: Their parent joints, shape (k, 2).
        offsets: Their placements' translations in the joints, shape (k, 2, 3) [m].

    Returns:
        ``(phi, drift)``, shapes (3 k,): ``p_a - p_b`` and the difference of the frames'
        classical accelerations (``LOCAL_WORLD_ALIGNED``).
    """
    k = frames.shape[0]
    phi = np.empty(3 * k)
    drift = np.empty(3 * k)
    acceleration = np.empty((2, 3))
    for c in range(k):
        for side in range(2):
            _classical_acceleration(
                joint_placements[joints[c, side]], velocities[joints[c, side]],
                accelerations[joints[c, side]], offsets[c, side], acceleration[side],
            )  # fmt: skip
        fa, fb = frames[c, 0], frames[c, 1]
        for i in range(3):
            phi[3 * c + i] = placements[fa, 9 + i] - placements[fb, 9 + i]
            drift[3 * c + i] = acceleration[0, i] - acceleration[1, i]
    return phi, drift


@numba.njit(cache=True, inline="always")
def _classical_acceleration(oMi: Array, v: Array, a: Array, p: Array, out: Array) -> None:
    """The frame's classical acceleration's linear part, world-aligned, into ``out`` (3,)."""
    # v_lin + v_ang x p and a_lin + a_ang x p (Eigen's cross: x1 y2 - x2 y1, ...)
    x0 = v[0] + (v[4] * p[2] - v[5] * p[1])
    x1 = v[1] + (v[5] * p[0] - v[3] * p[2])
    x2 = v[2] + (v[3] * p[1] - v[4] * p[0])
    y0 = a[0] + (a[4] * p[2] - a[5] * p[1])
    y1 = a[1] + (a[5] * p[0] - a[3] * p[2])
    y2 = a[2] + (a[3] * p[1] - a[4] * p[0])
    # R (column-major in oMi[:9]) times each: rows 0, 1 as (r0 x0 + r1 x1) + r2 x2, row 2 as
    # r0 x0 + (r1 x1 + r2 x2).
    l0 = (oMi[0] * x0 + oMi[3] * x1) + oMi[6] * x2
    l1 = (oMi[1] * x0 + oMi[4] * x1) + oMi[7] * x2
    l2 = oMi[2] * x0 + (oMi[5] * x1 + oMi[8] * x2)
    w0 = (oMi[0] * v[3] + oMi[3] * v[4]) + oMi[6] * v[5]
    w1 = (oMi[1] * v[3] + oMi[4] * v[4]) + oMi[7] * v[5]
    w2 = oMi[2] * v[3] + (oMi[5] * v[4] + oMi[8] * v[5])
    out[0] = ((oMi[0] * y0 + oMi[3] * y1) + oMi[6] * y2) + (w1 * l2 - w2 * l1)
    out[1] = ((oMi[1] * y0 + oMi[4] * y1) + oMi[7] * y2) + (w2 * l0 - w0 * l2)
    out[2] = (oMi[2] * y0 + (oMi[5] * y1 + oMi[8] * y2)) + (w0 * l1 - w1 * l0)
