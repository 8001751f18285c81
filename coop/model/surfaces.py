"""Points and outward normals on the surface of a box or a cylinder (closed forms).

The contact builder uses these to check that a contact point lies on the object's (or a
wall's) surface and to get its outward normal. Shapes are coal's, in their own frame: a
``coal.Box`` is centred with half sides ``halfSide``; a ``coal.Cylinder`` is centred with its
axis along z, ``radius`` and ``halfLength``.
"""

from __future__ import annotations

import coal
import numpy as np
import numpy.typing as npt

from coop.exceptions import SystemDefinitionError

Array = npt.NDArray[np.float64]

SURFACE_TOLERANCE = 1e-6
"""How far [m] a point may be from the surface and still count as on it."""


def surface_normals(shape: coal.CollisionGeometry, point: npt.ArrayLike) -> list[Array]:
    """Outward unit normals of the faces of ``shape`` that ``point`` lies on.

    A point inside a face gives one normal; on an edge two, on a box corner three.

    Args:
        shape: A ``coal.Box`` or ``coal.Cylinder``.
        point: Point in the shape's frame, shape (3,) [m].

    Returns:
        The normals, each shape (3,); empty when the point is off the surface (farther than
        :data:`SURFACE_TOLERANCE`).

    Raises:
        SystemDefinitionError: Another kind of shape.
    """
    p = np.asarray(point, dtype=float)
    tol = SURFACE_TOLERANCE
    normals: list[Array] = []
    if isinstance(shape, coal.Box):
        half = np.asarray(shape.halfSide, dtype=float)
        if np.any(np.abs(p) > half + tol):
            return []
        for axis in range(3):
            if abs(abs(p[axis]) - half[axis]) <= tol:
                normal = np.zeros(3)
                normal[axis] = np.sign(p[axis])
                normals.append(normal)
        return normals
    if isinstance(shape, coal.Cylinder):
        radius, half_length = float(shape.radius), float(shape.halfLength)
        rho = float(np.hypot(p[0], p[1]))
        if rho > radius + tol or abs(p[2]) > half_length + tol:
            return []
        if abs(rho - radius) <= tol:
            normals.append(np.array([p[0] / rho, p[1] / rho, 0.0]))
        if abs(abs(p[2]) - half_length) <= tol:
            normals.append(np.array([0.0, 0.0, np.sign(p[2])]))
        return normals
    raise SystemDefinitionError(
        f"contacts are supported on coal.Box and coal.Cylinder surfaces, not on "
        f"{type(shape).__name__}"
    )


def frame_from_normal(normal: npt.ArrayLike) -> Array:
    """A rotation whose z axis is ``-normal``: the direction a tool approaches the surface.

    The x axis is the body axis least aligned with the normal, made orthogonal to it, so the
    result is deterministic.

    Args:
        normal: Outward unit normal, shape (3,).

    Returns:
        Rotation matrix, shape (3, 3), columns x, y, z.
    """
    z = -np.asarray(normal, dtype=float)
    z = z / np.linalg.norm(z)
    seed = np.eye(3)[int(np.argmin(np.abs(z)))]
    x = seed - (seed @ z) * z
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])
