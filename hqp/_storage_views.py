"""Views of a pinocchio ``std::vector``'s own storage: every element's doubles as one array.

Hot paths read all frames' placements (or all joints' motions) from one strided, read-only
view instead of one Python access per element; the view follows the elements as pinocchio
refreshes them in place. :func:`storage_view` checks the layout it relies on and returns
``None`` where it does not hold (the callers then read element by element).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import numpy.typing as npt
import pinocchio as pin

Array = npt.NDArray[np.float64]

SE3_WIDTH = 12  # doubles of a pinocchio SE3: the rotation column-major, then the translation
MOTION_WIDTH = 6  # doubles of a pinocchio Motion: linear, then angular


def se3_doubles(placement: pin.SE3) -> tuple[Array, Array]:
    """The placement's first field (its rotation) and its doubles in storage order."""
    rotation = placement.rotation
    return rotation, np.concatenate([rotation.ravel(order="F"), placement.translation])


def motion_doubles(motion: pin.Motion) -> tuple[Array, Array]:
    """The motion's first field (its linear part) and its doubles in storage order."""
    return motion.linear, motion.vector


def storage_view(
    vector: object, width: int, doubles: Callable[[object], tuple[Array, Array]]
) -> Array | None:
    """The elements of a pinocchio ``std::vector`` as one read-only view, shape (N, ``width``).

    A view of the vector's own storage, which follows the elements as pinocchio refreshes
    them in place (a ``std::vector``'s elements lie at one stride; eigenpy's fields are views
    into them). Checked here: the first fields must be views at one stride of at least
    ``width`` doubles, C-ordered inside, and the view must read every element's doubles. The
    caller keeps the vector's owner alive while it uses the view and does not resize it.

    Args:
        vector: ``data.oMf``, ``data.oMi``, ``data.v``, ``data.a``...
        width: Doubles per element (12 for an SE3, 6 for a Motion).
        doubles: An element's first field (a view at the element's start) and its doubles
            in storage order.

    Returns:
        The view, or ``None`` when the vector's storage is not laid out so.
    """
    if not isinstance(vector, (pin.StdVec_SE3, pin.StdVec_Motion)):
        return None
    fields = [doubles(element) for element in vector]
    if len(fields) < 2 or fields[0][0].flags.owndata:
        return None
    addresses = [first.__array_interface__["data"][0] for first, _ in fields]
    steps = np.diff(addresses)
    first = fields[0][0]
    if first.dtype != np.float64 or steps[0] < 8 * width or (steps != steps[0]).any():
        return None
    view = np.lib.stride_tricks.as_strided(
        first, shape=(len(fields), width), strides=(int(steps[0]), 8), writeable=False
    )
    expected = np.array([values for _, values in fields])
    return view if expected.shape == view.shape and np.array_equal(view, expected) else None
