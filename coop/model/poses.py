"""Distances between rigid poses."""

from __future__ import annotations

import math

import pinocchio as pin


def pose_error(current: pin.SE3, target: pin.SE3) -> tuple[float, float]:
    """Position [m] and orientation [rad] distance between two poses.

    The Euclidean norms of the translation difference and of ``log3(R_t^T R_c)``, as
    ``sqrt(x.dot(x))``: what ``np.linalg.norm`` of a vector computes, without its wrapper.
    """
    position = current.translation - target.translation
    rotation = pin.log3(target.rotation.T @ current.rotation)
    return math.sqrt(position.dot(position)), math.sqrt(rotation.dot(rotation))
