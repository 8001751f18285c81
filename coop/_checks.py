"""Value checks shared by every room of coop: each error names the value and its owner."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from coop._numerics import all_finite
from coop.exceptions import ControllerError, CoopError

Array = npt.NDArray[np.float64]


def is_finite_real(value: object) -> bool:
    """A finite real number (not a bool)."""
    return (
        isinstance(value, int | float | np.integer | np.floating)
        and not isinstance(value, bool)
        and bool(np.isfinite(value))
    )


def is_positive(value: object) -> bool:
    """A finite real number > 0 (not a bool)."""
    return is_finite_real(value) and value > 0  # type: ignore[operator]


def is_count(value: object, minimum: int = 1) -> bool:
    """An integer (not a bool) >= ``minimum``."""
    return (
        isinstance(value, int | np.integer) and not isinstance(value, bool) and value >= minimum
    )


def checked_vector(
    value: npt.ArrayLike, size: int, label: str, error: type[CoopError] = ControllerError
) -> Array:
    """``value`` as a finite float vector of ``size`` entries.

    Args:
        value: The input.
        size: Expected number of entries.
        label: What it is, for the error (e.g. ``"ForceMotionController 'arm0': measured.q"``).
        error: The exception class to raise.

    Raises:
        CoopError: ``error``, for another shape or a NaN or inf entry.
    """
    array = np.asarray(value, dtype=float)
    if array.shape != (size,):
        raise error(f"{label} must have shape ({size},), got {array.shape}")
    if not np.isfinite(array).all():
        raise error(f"{label} contains NaN or inf")
    return array


def checked_matrix(
    value: npt.ArrayLike, shape: tuple[int, int], label: str, error: type[CoopError]
) -> Array:
    """A float copy of ``value``, finite and of ``shape``.

    Args:
        value: The input.
        shape: Expected shape.
        label: What it is, for the error (e.g. ``"Simulator: contact_jacobian"``).
        error: The exception class to raise.

    Raises:
        CoopError: ``error``, for another shape or a NaN or inf entry.
    """
    copy = np.array(value, dtype=float)
    if copy.shape != shape or not all_finite(copy):
        raise error(f"{label} must be finite of shape {shape}, got {copy.shape}")
    return copy
