"""Value checks shared by hqp: each returns the checked value or raises a library error.

Every check takes a ``label`` that names the value in full for the message
(``"FrameTask 'frame:object': gain"``) and the :class:`hqp.HQPError` subclass
to raise. The checks are on values (shapes, NaN/inf, signs, names of the
model); the types the annotations state are not re-checked at run time.
"""

from __future__ import annotations

import math
import numbers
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


# dtype kinds that convert to float exactly: floats, signed and unsigned integers, booleans.
_REAL_KINDS = frozenset("fiub")


def float_array(value: npt.ArrayLike, label: str, error: type[HQPError] = InvalidTask) -> Array:
    """``value`` as a new float64 array, refusing what would convert silently or obscurely.

    Complex values (numpy would drop the imaginary part with only a
    warning), strings, ragged nestings and object arrays holding anything but
    real numbers (numpy turns ``None`` into NaN) raise ``error`` naming
    ``label``, in place of numpy's own message.

    Args:
        value: Array-like of real numbers.
        label: What it is, for the message.
        error: The exception class to raise.

    Returns:
        The values as a float64 array, a copy.

    Raises:
        HQPError: ``error``, for complex, non-numeric or ragged input.
    """
    if isinstance(value, np.ndarray):
        array = value
    else:
        try:
            array = np.asarray(value)
        except ValueError:
            raise error(
                f"{label} must be a rectangular array of real numbers; got a ragged "
                f"{type(value).__name__} (rows of different lengths)"
            ) from None
    kind = array.dtype.kind
    if kind not in _REAL_KINDS:
        if kind == "c":
            raise error(f"{label} must be real, got complex values ({array.dtype})")
        if kind != "O" or not all(isinstance(item, numbers.Real) for item in array.flat):
            raise error(
                f"{label} must hold real numbers, got an array of dtype {array.dtype}"
                + (" holding non-numbers" if kind == "O" else "")
            )
    return np.array(array, dtype=float)


def rigid_transform(
    value: object, label: str, error: type[HQPError] = TaskDefinitionError
) -> pin.SE3:
    """``value`` as a proper rigid transform: a ``pin.SE3`` or a 4x4 homogeneous matrix.

    Args:
        value: The transform.
        label: What it is, for the message.
        error: The exception class to raise.

    Returns:
        A new ``pin.SE3``.

    Raises:
        HQPError: ``error``, when ``value`` is neither, has a non-finite
            entry, or its rotation is not orthonormal with determinant +1
            (within 1e-9), or a 4x4 matrix has a last row other than
            ``[0, 0, 0, 1]``.
    """
    if isinstance(value, pin.SE3):
        rotation, translation = value.rotation, value.translation
    else:
        matrix_4x4 = float_array(value, label, error)
        if matrix_4x4.shape != (4, 4):
            raise error(
                f"{label} must be a pin.SE3 or a 4x4 homogeneous matrix, got "
                f"{type(value).__name__} of shape {matrix_4x4.shape}"
            )
        if not np.array_equal(matrix_4x4[3], [0.0, 0.0, 0.0, 1.0]):
            raise error(f"{label}: the last row of a homogeneous matrix must be [0, 0, 0, 1], "
                        f"got {matrix_4x4[3]}")
        rotation, translation = matrix_4x4[:3, :3], matrix_4x4[:3, 3]
    if not (np.isfinite(rotation).all() and np.isfinite(translation).all()):
        raise error(f"{label} contains NaN or inf")
    orthogonality = float(np.abs(rotation.T @ rotation - np.eye(3)).max())
    if orthogonality > 1e-9 or np.linalg.det(rotation) < 0.0:
        raise error(
            f"{label} is not a rigid transform: its rotation must be orthonormal with "
            f"determinant +1 (|R^T R - I| = {orthogonality:.3g}, det R = "
            f"{np.linalg.det(rotation):.6g})"
        )
    return pin.SE3(np.array(rotation), np.array(translation))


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
    array = float_array(value, label, error)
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
        HQPError: ``error``, for another shape or non-real values.
    """
    array = float_array(value, label, error)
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
    array = float_array(value, label, error)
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
    array = float_array(value, label, error)
    if array.shape != (size,):
        raise error(f"{label} must have shape ({size},), got {array.shape}")
    if not np.isfinite(array).all():
        raise error(f"{label} contains NaN or inf")
    return array


def finite_float64_copy(value: object, size: int) -> Array | None:
    """A copy of ``value`` if it is a finite float64 vector of ``size`` entries, else ``None``.

    The per-step fast path of :func:`finite_vector`: ``None`` sends the caller to
    the full checks, which convert or raise with the message.
    """
    if type(value) is not np.ndarray or value.shape != (size,):
        return None
    dtype = value.dtype
    if dtype is not _FLOAT64 and dtype != _FLOAT64:  # numpy's float64 descriptor is shared
        return None
    copy = value.copy()
    return copy if _ALL(np.isfinite(copy)) else None


_FLOAT64 = np.dtype(np.float64)
_ALL = np.logical_and.reduce  # ndarray.all without its Python wrapper (a sum could overflow)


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


def collision_pair_index(
    geometry_model: pin.GeometryModel,
    pair: tuple[str, str] | int,
    label: str,
    error: type[HQPError] = TaskDefinitionError,
    *,
    allow_index: bool = False,
) -> int:
    """Index in ``geometry_model.collisionPairs`` of a pair named by its two geometries.

    Args:
        geometry_model: The geometry model that holds the pairs.
        pair: ``(name1, name2)``, in either order; or, with ``allow_index``, the
            pair's index.
        label: What held the pair (``"CollisionAvoidance 'collisions': pairs"``).
        error: The exception class to raise.
        allow_index: Whether an integer index is accepted.

    Returns:
        The pair's index.

    Raises:
        HQPError: ``error``, when ``pair`` is not a pair of geometry names (or an
            index in range), a name is not a geometry, or the two geometries are
            not a collision pair of the model.
    """
    count = len(geometry_model.collisionPairs)
    if allow_index and isinstance(pair, int | np.integer):
        if not 0 <= pair < count:
            raise error(f"{label}: collision pair index {pair} is outside [0, {count})")
        return int(pair)
    form = "(name1, name2) tuples or indices" if allow_index else "(name1, name2) tuples"
    if isinstance(pair, str) or len(pair) != 2 or not all(isinstance(g, str) for g in pair):
        raise error(f"{label} must hold {form}, got {pair!r}")
    for name in pair:
        if not geometry_model.existGeometryName(name):
            raise error(
                f"{label} holds {tuple(pair)!r}: {name!r} is not a geometry of the geometry "
                f"model ({geometry_model.ngeoms} geometries)"
            )
    collision_pair = pin.CollisionPair(*(geometry_model.getGeometryId(name) for name in pair))
    if not geometry_model.existCollisionPair(collision_pair):
        raise error(
            f"{label} holds {tuple(pair)!r}, which is not a collision pair of the geometry "
            "model; add it with addCollisionPair before creating the GeometryData"
        )
    return geometry_model.findCollisionPair(collision_pair)
