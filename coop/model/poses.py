"""Distances between rigid poses: :func:`pose_error`, and :class:`ObjectPoses` to targets."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
import pinocchio as pin


def pose_error(current: pin.SE3, target: pin.SE3) -> tuple[float, float]:
    """Position [m] and orientation [rad] distance between two poses.

    The Euclidean norms of the translation difference and of ``log3(R_t^T R_c)``, as
    ``sqrt(x.dot(x))``: what ``np.linalg.norm`` of a vector computes, without its wrapper.
    """
    position = current.translation - target.translation
    rotation = pin.log3(target.rotation.T @ current.rotation)
    return math.sqrt(position.dot(position)), math.sqrt(rotation.dot(rotation))


class ObjectPoses:
    """The object's placement at a configuration and its :func:`pose_error` to fixed targets.

    :func:`pose_error`'s numbers (the same operations on the same operands: each target's
    translation and transposed rotation are read once), with the placement and the errors
    kept for the object's coordinates they were computed from: a call with the same
    coordinates, bit for bit (compared as bytes, so any change, a signed zero's too, is
    computed anew), returns them again. The planner's arrival test and the recorder's
    object error share one (the same computation on the same ``q``).

    Attributes:
        targets: The target poses, in the order their indices name them.
    """

    def __init__(self, object_q: npt.NDArray[np.intp], targets: Sequence[pin.SE3]) -> None:
        """Read the targets' parts.

        Args:
            object_q: The object's free-flyer coordinates in ``q``, shape (7,).
            targets: The targets.
        """
        indices = np.asarray(object_q, dtype=np.intp)
        run = indices.size == 7 and bool((np.diff(indices) == 1).all())
        self._index: slice | npt.NDArray[np.intp] = (
            slice(int(indices[0]), int(indices[0]) + 7) if run else indices
        )
        self.targets = tuple(targets)
        self._parts = tuple((t.translation, t.rotation.T) for t in self.targets)
        self._key: bytes | None = None
        self._pose: pin.SE3 | None = None
        self._errors: dict[int, tuple[float, float]] = {}

    def placement(self, q: npt.NDArray[np.float64]) -> pin.SE3:
        """The object's placement at ``q`` (float64, shape (nq,)), ``XYZQUATToSE3``'s."""
        coordinates = q[self._index]
        key = coordinates.tobytes()
        if key != self._key:
            self._pose = pin.XYZQUATToSE3(coordinates)
            self._errors = {}
            self._key = key
        return self._pose

    def error(self, q: npt.NDArray[np.float64], target: int) -> tuple[float, float]:
        """``pose_error(placement(q), targets[target])``: position [m], orientation [rad]."""
        coordinates = q[self._index]  # placement's steps, inline (once or twice a step)
        key = coordinates.tobytes()
        if key == self._key:
            errors = self._errors
            value = errors.get(target)
            if value is not None:
                return value
            current = self._pose
        else:
            self._pose = current = pin.XYZQUATToSE3(coordinates)
            self._errors = errors = {}
            self._key = key
        translation, rotation_t = self._parts[target]
        position = current.translation - translation
        rotation = pin.log3(rotation_t @ current.rotation)
        value = errors[target] = (
            math.sqrt(position.dot(position)),
            math.sqrt(rotation.dot(rotation)),
        )
        return value
