"""Distances between rigid poses."""

from __future__ import annotations

import numpy as np
import pinocchio as pin


def pose_error(current: pin.SE3, target: pin.SE3) -> tuple[float, float]:
    """Position [m] and orientation [rad] distance between two poses."""
    position = float(np.linalg.norm(current.translation - target.translation))
    rotation = float(np.linalg.norm(pin.log3(target.rotation.T @ current.rotation)))
    return position, rotation
