"""Value checks shared by hqp: each returns the checked value or raises a library error.

Every check takes a ``label`` that names the value in full for the message
(``"FrameTask 'frame:object': gain"``) and the :class:`hqp.HQPError` subclass
to raise. The checks are on values (shapes, NaN/inf, signs, names of the
model); the types the annotations state are not re-checked at run time.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from hqp.exceptions import HQPError, InvalidTask, TaskDefinitionError

Array = npt.NDArray[np.float64]

# A name shared by several frames (a joint frame and its body frame, as the
# object's "object") resolves to the first of these types.
_FRAME_TYPE_PREFERENCE = (
    pin.FrameType.BODY,
    pin.FrameType.OP_FRAME,
    pin.FrameType.FIXED_JOINT,
    pin.FrameType.JOINT,
    pin.FrameType.SENSOR,
)


def positive(value: float, label: str, error: type[HQPError] = TaskDefinitionError) -> float:
    """``value`` as a float if it is finite and > 0.

    Args:
        value: The number to check.
        label: What it is, for the message.
        error: The exception class to raise.

    Returns:
        ``float(value)``.

    Raises:
        HQPError: ``error``, when ``value`` is not a finite positive number.
    """
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise error(f"{label} must be a positive number, got {value!r}") from None
    if not (math.isfinite(number) and number > 0.0):
        raise error(f"{label} must be finite and > 0, got {value!r}")
    return number


def matrix(value: npt.ArrayLike, label: str, error: type[HQPError] = InvalidTask) -> Array:
    """``value`` as a finite, read-only 2-D copy; a 1-D input is one row.

    Args:
        value: The matrix, shape (m, n), or one row, shape (n,).
        label: What it is, for the message.
        error: The exception class to raise.

    Returns:
        The matrix, shape (m, n) (a copy: callers may reuse their buffers).

    Raises:
        HQPError: ``error``, for more than 2 dimensions or a NaN or inf entry.
    """
    array = np.array(value, dtype=float)
    if array.ndim != 2:
        if array.ndim != 1:
            raise error(f"{label} must be 2-D (m, n), got shape {array.shape}")
        array = array.reshape(1, -1)
    # One reduction: a NaN or inf anywhere makes the sum non-finite (overflow
    # of finite entries is told apart by the exact test).
    if not math.isfinite(array.sum()) and not np.isfinite(array).all():
        raise error(f"{label} of shape {array.shape} contains NaN or inf")
    array.setflags(write=False)
    return array


def vector(
    value: npt.ArrayLike, size: int, label: str, error: type[HQPError] = InvalidTask
) -> Array:
    """``value`` as a read-only vector of ``size`` entries; a scalar is broadcast.

    Infinite and NaN entries pass: the caller decides what they mean.

    Args:
        value: The vector, shape (size,), or a scalar.
        size: Expected number of entries.
        label: What it is, for the message.
        error: The exception class to raise.

    Returns:
        The vector, shape (size,), a copy.

    Raises:
        HQPError: ``error``, for another shape.
    """
    array = np.array(value, dtype=float)
    if array.shape != (size,):
        if array.ndim != 0:
            raise error(f"{label} must have shape ({size},), got {array.shape}")
        array = np.full(size, float(array))
    array.setflags(write=False)
    return array


def scalar_or_vector(
    value: npt.ArrayLike,
    size: int,
    label: str,
    per: str,
    *,
    finite: bool,
    error: type[HQPError] = TaskDefinitionError,
) -> Array:
    """A parameter given once for all items or once per item, as a vector.

    Args:
        value: A scalar or shape (size,).
        size: Number of items.
        label: What it is, for the message.
        per: What an item is (``"pair"``, ``"joint"``), for the message.
        finite: Whether NaN and inf are rejected.
        error: The exception class to raise.

    Returns:
        The vector, shape (size,), a writable copy.

    Raises:
        HQPError: ``error``, for another shape or (with ``finite``) a NaN or
            inf entry.
    """
    array = np.array(value, dtype=float)
    if array.ndim == 0:
        array = np.full(size, float(array))
    if array.shape != (size,) or (finite and not np.isfinite(array).all()):
        kind = "a finite scalar" if finite else "a scalar"
        raise error(
            f"{label} must be {kind} or have shape ({size},) (one per {per}), "
            f"got {np.shape(value)}"
        )
    return array


def finite_vector(
    value: npt.ArrayLike, size: int, label: str, error: type[HQPError]
) -> Array:
    """``value`` as a finite vector of ``size`` entries, a writable copy.

    Args:
        value: The vector, shape (size,).
        size: Expected number of entries.
        label: What it is, for the message.
        error: The exception class to raise.

    Returns:
        The vector, shape (size,) (a copy: callers may reuse their buffers).

    Raises:
        HQPError: ``error``, for another shape or a NaN or inf entry.
    """
    array = np.array(value, dtype=float)
    if array.shape != (size,):
        raise error(f"{label} must have shape ({size},), got {array.shape}")
    if not np.isfinite(array).all():
        raise error(f"{label} contains NaN or inf")
    return array


def configuration_vector(
    model: pin.Model, q: npt.ArrayLike, label: str, error: type[HQPError]
) -> Array:
    """``q`` as a finite configuration of ``model`` with unit quaternions, a copy.

    Args:
        model: The pinocchio model.
        q: The configuration, shape (model.nq,).
        label: What it is, for the message.
        error: The exception class to raise.

    Returns:
        The configuration, shape (nq,), writable.

    Raises:
        HQPError: ``error``, for another shape, a NaN or inf entry or a
            non-unit quaternion.
    """
    array = finite_vector(q, model.nq, label, error)
    if not pin.isNormalized(model, array, 1e-9):
        raise error(
            f"{label} has a non-unit quaternion; integrate with pin.integrate or "
            "normalise with pin.normalize"
        )
    return array


def frame_id(
    model: pin.Model, frame: str, label: str, error: type[HQPError] = TaskDefinitionError
) -> int:
    """Index of a named frame.

    Args:
        model: The pinocchio model.
        frame: Frame name.
        label: What held the name (``"FrameTask 'goal': frame"``), for the message.
        error: The exception class to raise.

    Returns:
        The frame index. A name shared by several frames (a joint frame and
        its body frame) resolves to the first of BODY, OP_FRAME, FIXED_JOINT,
        JOINT and SENSOR frames.

    Raises:
        HQPError: ``error``, when no frame has this name.
    """
    if not model.existFrame(frame):
        raise error(
            f"{label}={frame!r} is not a frame of model {model.name!r} ({model.nframes} frames)"
        )
    for frame_type in _FRAME_TYPE_PREFERENCE:
        if model.existFrame(frame, frame_type):
            return model.getFrameId(frame, frame_type)
    return model.getFrameId(frame)  # pragma: no cover - every frame has one of the types


def joint_ids(
    model: pin.Model,
    joints: Sequence[str],
    label: str,
    error: type[HQPError] = TaskDefinitionError,
) -> list[int]:
    """Indices of named joints, in the given order.

    Args:
        model: The pinocchio model.
        joints: Joint names.
        label: What held the names (``"PostureTask 'posture': joints"``).
        error: The exception class to raise.

    Returns:
        The joint indices.

    Raises:
        HQPError: ``error``, when a name is not a joint of the model.
    """
    for joint in joints:
        if not model.existJointName(joint):
            raise error(f"{label} holds {joint!r}, not a joint")
    return [model.getJointId(joint) for joint in joints]
