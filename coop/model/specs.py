"""Descriptions of the held object, its contacts and the static obstacles.

These are the inputs of :func:`coop.build_system` besides the arms (:class:`coop.ArmSpec`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import coal
import numpy as np
import numpy.typing as npt
import pinocchio as pin

from coop.exceptions import SystemDefinitionError

Array = npt.NDArray[np.float64]

ContactKind = Literal["frictionless", "point", "rigid"]
"""Contact models of ``hqp.ContactTask``: 1, 3 and 6 rows."""

CONTACT_KINDS: dict[str, int] = {"frictionless": 1, "point": 3, "rigid": 6}
"""Rows per contact kind."""


@dataclass(frozen=True, eq=False)
class ObjectSpec:
    """The held object, a free-flying rigid body.

    Attributes:
        shape: ``"box"`` or ``"cylinder"`` (axis along the object's z).
        size: Box: full sides ``(lx, ly, lz)`` [m]; cylinder: ``(radius, length)`` [m].
        mass: Mass [kg], > 0.
        placement: Pose of the object frame (its centre) in the world at the start.
        inertia: Rotational inertia about the centre in the object frame [kg m^2],
            shape (3, 3); default a uniform solid of that shape.
    """

    shape: Literal["box", "cylinder"]
    size: tuple[float, ...]
    mass: float
    placement: pin.SE3
    inertia: npt.ArrayLike | None = None

    def coal_shape(self) -> coal.CollisionGeometry:
        """The coal geometry of the object, centred on the object frame.

        Raises:
            SystemDefinitionError: Unknown shape or a bad size.
        """
        size = np.asarray(self.size, dtype=float)
        expected = {"box": 3, "cylinder": 2}
        if self.shape not in expected:
            raise SystemDefinitionError(
                f"ObjectSpec: shape={self.shape!r} is not one of {list(expected)}"
            )
        if size.shape != (expected[self.shape],) or not np.all(np.isfinite(size)) or np.any(
            size <= 0
        ):
            what = "(lx, ly, lz)" if self.shape == "box" else "(radius, length)"
            raise SystemDefinitionError(
                f"ObjectSpec: a {self.shape} needs size {what} of positive lengths [m], "
                f"got {self.size!r}"
            )
        if self.shape == "box":
            return coal.Box(*size)
        return coal.Cylinder(size[0], size[1])

    def pin_inertia(self) -> pin.Inertia:
        """Spatial inertia of the object about its frame's origin.

        Raises:
            SystemDefinitionError: A non-positive mass, or an inertia that is not a finite
                symmetric positive-definite (3, 3) matrix.
        """
        mass = float(self.mass)
        if not np.isfinite(mass) or mass <= 0:
            raise SystemDefinitionError(f"ObjectSpec: mass must be > 0 [kg], got {self.mass!r}")
        size = np.asarray(self.size, dtype=float)
        if self.inertia is None:
            if self.shape == "box":
                return pin.Inertia.FromBox(mass, *size)  # full side lengths
            return pin.Inertia.FromCylinder(mass, size[0], size[1])
        rotational = np.asarray(self.inertia, dtype=float)
        if (
            rotational.shape != (3, 3)
            or not np.isfinite(rotational).all()
            or not np.allclose(rotational, rotational.T)
            or np.linalg.eigvalsh(rotational).min() <= 0
        ):
            raise SystemDefinitionError(
                "ObjectSpec: inertia must be a symmetric positive-definite (3, 3) matrix "
                f"[kg m^2], got {self.inertia!r}"
            )
        return pin.Inertia(mass, np.zeros(3), rotational)


@dataclass(frozen=True, eq=False)
class ContactSpec:
    """A contact between an arm's tip and a point on the object or on a static obstacle.

    Attributes:
        arm: Index of the arm whose tip frame ``arm{k}/tip`` makes the contact.
        point: Contact point in the surface body's frame (the object frame, or the
            obstacle's own frame), shape (3,) [m]; it must lie on the surface.
        kind: ``"frictionless"`` (1 row), ``"point"`` (3 rows) or ``"rigid"`` (6 rows).
        normal: Outward unit normal in the same frame, shape (3,); default the surface's
            normal at ``point`` (needed only on an edge, to pick a face).
        surface: ``"object"`` or the name of an obstacle, ``"obstacle{j}"``.
        rotation: Orientation of the contact frame in the surface body's frame, shape (3, 3);
            default z along ``-normal`` (the direction the tool approaches along, as the PA10
            probe's and the Panda's tip z axes do). It matters only for rigid contacts.
        gain: Decay rate [1/s] of the contact task ``J_Phi qdot = -gain Phi``.
    """

    arm: int
    point: npt.ArrayLike
    kind: ContactKind = "point"
    normal: npt.ArrayLike | None = None
    surface: str = "object"
    rotation: npt.ArrayLike | None = None
    gain: float = 1.0


@dataclass(frozen=True, eq=False)
class ObstacleSpec:
    """A static obstacle.

    Attributes:
        shape: A coal geometry in its own frame (``coal.Box``, ``coal.Cylinder``, ...).
        placement: Its pose in the world.
    """

    shape: coal.CollisionGeometry
    placement: pin.SE3
