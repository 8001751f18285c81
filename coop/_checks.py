"""Input checks shared by the arm controllers: each error names the array and its owner."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from coop.exceptions import ControllerError

Array = npt.NDArray[np.float64]


def checked_vector(value: npt.ArrayLike, size: int, label: str) -> Array:
    """``value`` as a finite float vector of ``size`` entries.

    Args:
        value: The input.
        size: Expected number of entries.
        label: What it is, for the error (e.g. ``"ForceMotionController 'arm0': measured.q"``).

    Raises:
        ControllerError: Another shape, or a NaN or inf entry.
    """
    array = np.asarray(value, dtype=float)
    if array.shape != (size,):
        raise ControllerError(f"{label} must have shape ({size},), got {array.shape}")
    if not np.isfinite(array).all():
        raise ControllerError(f"{label} contains NaN or inf")
    return array
