"""The Mitsubishi PA10-7C model shipped with the package: :func:`load_pa10`."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import coal
import numpy as np
import numpy.typing as npt
import pinocchio as pin

from coop.exceptions import ModelLoadError

Array = npt.NDArray[np.float64]

PA10_JOINTS: tuple[str, ...] = ("S1", "S2", "S3", "E1", "E2", "W1", "W2")
"""Joint names of the PA10-7C, base to wrist."""

PA10_TIP_FRAME = "tip"
"""Frame at the end of the contact probe, 0.10 m beyond the tool flange."""

PA10_ARMATURE: Array = np.array([0.75, 0.75, 0.2125, 0.2125, 0.00575, 0.00575, 0.00575])
"""Rotor inertia reflected to the link side [kg m^2], per joint S1..W2.

MHI data as quoted by NUS ("provided by manufacturer"); it equals the Choreonoid motor-side
values times 50^2, the gear ratio (shared/notes/pa10.md, section 2d).
"""


def pa10_urdf_path() -> Path:
    """Path of the packaged PA10-7C URDF (``coop/model/data/pa10.urdf``)."""
    return Path(str(resources.files("coop.model") / "data" / "pa10.urdf"))


def cylinders_to_capsules(collision_model: pin.GeometryModel) -> pin.GeometryModel:
    """Copy of ``collision_model`` with every cylinder replaced by the capsule it stands for.

    URDF has no capsule element, so the PA10 file writes each capsule as a ``<cylinder>``
    whose length is the capsule's segment length (caps excluded).

    Args:
        collision_model: Geometry model as parsed from the PA10 URDF.

    Returns:
        A new geometry model, same names, parents and placements.
    """
    out = pin.GeometryModel()
    for obj in collision_model.geometryObjects:
        shape = obj.geometry
        if isinstance(shape, coal.Cylinder):
            # coal.Capsule takes the full segment length; the cylinder stores its half
            shape = coal.Capsule(shape.radius, 2.0 * shape.halfLength)
        out.addGeometryObject(
            pin.GeometryObject(obj.name, obj.parentJoint, obj.parentFrame, obj.placement, shape)
        )
    return out


def load_pa10(
    urdf_path: str | Path | None = None, *, armature: bool = True
) -> tuple[pin.Model, pin.GeometryModel]:
    """Load the PA10-7C: its pinocchio model and its capsule collision model.

    The zero configuration is the arm straight up. Joints are ``S1 S2 S3 E1 E2 W1 W2``
    (``nq = nv = 7``); frames ``flange`` (tool flange) and ``tip`` (end of the contact probe)
    hang on ``W2``. Inertia tensors are estimates (see the URDF's header).

    Args:
        urdf_path: URDF to load; default the packaged ``coop/model/data/pa10.urdf``.
        armature: Set ``model.armature`` to the published rotor inertias
            (:data:`PA10_ARMATURE`, [kg m^2]); ``False`` leaves it zero.

    Returns:
        ``(model, collision_model)``: the fixed-base model and a geometry model whose link
        shapes are ``coal.Capsule`` (one per link, plus the base and the probe).

    Raises:
        ModelLoadError: The file does not exist or pinocchio cannot parse it.
    """
    path = Path(urdf_path) if urdf_path is not None else pa10_urdf_path()
    if not path.is_file():
        raise ModelLoadError(f"load_pa10: URDF file {str(path)!r} does not exist")
    try:
        model = pin.buildModelFromUrdf(str(path))
        geometry = pin.buildGeomFromUrdf(model, str(path), pin.GeometryType.COLLISION)
    except (RuntimeError, ValueError) as error:
        raise ModelLoadError(f"load_pa10: pinocchio cannot parse {str(path)!r}: {error}") from error
    if armature and model.nv == len(PA10_ARMATURE):
        model.armature = PA10_ARMATURE.copy()
    elif armature:
        raise ModelLoadError(
            f"load_pa10: {str(path)!r} has nv = {model.nv}, expected {len(PA10_ARMATURE)} "
            "joints for the PA10 armature; pass armature=False for another arm"
        )
    return model, cylinders_to_capsules(geometry)
