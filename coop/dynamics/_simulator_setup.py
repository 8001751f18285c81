"""The checks of :class:`coop.Simulator`'s construction: actuated indices, limits, friction."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from coop.exceptions import DynamicsError

Array = npt.NDArray[np.float64]
IndexArray = npt.NDArray[np.intp]


def actuated_indices(actuated_v: npt.ArrayLike | None, nv: int) -> IndexArray:
    """Distinct velocity indices in ``[0, nv)`` (every one if ``None``), read-only."""
    if actuated_v is None:
        actuated = np.arange(nv, dtype=np.intp)
    else:
        actuated = np.asarray(actuated_v)
        if (
            actuated.ndim != 1
            or not np.issubdtype(actuated.dtype, np.integer)
            or (actuated.size and (actuated.min() < 0 or actuated.max() >= nv))
            or np.unique(actuated).size != actuated.size
        ):
            raise DynamicsError(
                f"Simulator: actuated_v must be distinct velocity indices in [0, {nv}), "
                f"got {actuated_v!r}"
            )
        actuated = actuated.astype(np.intp)
    actuated.setflags(write=False)
    return actuated


def effort_limits(
    model: pin.Model,
    effort_limit: npt.ArrayLike | None,
    actuated: IndexArray,
    unactuated: IndexArray,
) -> Array:
    """Torque bounds [N m], shape (nv,): > 0 on the actuated coordinates, 0 elsewhere."""
    nv = model.nv
    limits = np.array(model.effortLimit if effort_limit is None else effort_limit, float)
    if limits.shape != (nv,):
        raise DynamicsError(f"Simulator: effort_limit must have shape ({nv},), got {limits.shape}")
    if np.isnan(limits[actuated]).any() or (limits[actuated] <= 0).any():
        raise DynamicsError(
            "Simulator: every actuated coordinate needs an effort limit > 0 [N m] "
            f"(inf for none), got {limits[actuated].tolist()}"
        )
    limits[unactuated] = 0.0
    limits.setflags(write=False)
    return limits


def friction_terms(
    viscous: npt.ArrayLike | None, coulomb: npt.ArrayLike | None, nv: int, unactuated: IndexArray
) -> tuple[Array, Array] | None:
    """``(b, c)`` per coordinate, zero on the unactuated ones; ``None`` when there is none."""
    if viscous is None and coulomb is None:
        return None
    values = []
    for name, value in (("viscous_friction", viscous), ("coulomb_friction", coulomb)):
        try:
            array = np.broadcast_to(np.asarray(0.0 if value is None else value, float), (nv,))
        except ValueError:
            array = np.full(nv, np.nan)  # a wrong shape: the error below names it
        if not (np.isfinite(array).all() and (array >= 0).all()):
            raise DynamicsError(
                f"Simulator: {name} must be finite and >= 0, a scalar or shape ({nv},), "
                f"got {value!r}"
            )
        array = array.copy()
        array[unactuated] = 0.0
        values.append(array)
    return values[0], values[1]


def as_slice(indices: IndexArray) -> slice | IndexArray:
    """A run of consecutive indices as a slice (a view, not a copy); others unchanged."""
    if indices.size and np.array_equal(indices, np.arange(indices[0], indices[0] + indices.size)):
        return slice(int(indices[0]), int(indices[-1]) + 1)
    return indices
