"""The cascade's numerical settings, its damping values and the scale window of its levels."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from hqp.exceptions import SolverOptionError

# A level whose largest entry lies in this range is used as it is; outside, it
# is multiplied by the power of two that brings that entry into [1/2, 1).
SCALE_WINDOW = (2.0**-4, 2.0**4)


def damping_per_level(
    damping: float | Sequence[float], levels: int, owner: str
) -> tuple[float, ...]:
    """``damping`` as one value per level (a scalar applies to every level).

    Args:
        damping: A number >= 0, or one per level.
        levels: Number of levels of the stack.
        owner: Solver name, for the message.

    Returns:
        One value per level.

    Raises:
        SolverOptionError: A sequence of another length.
    """
    if isinstance(damping, int | float):
        return (float(damping),) * levels
    if len(damping) != levels:
        raise SolverOptionError(
            f"{owner}: damping has {len(damping)} entries for a stack of {levels} levels"
        )
    return tuple(float(value) for value in damping)


def checked_damping(damping: Any, owner: str) -> float | tuple[float, ...]:
    """``damping`` validated: a finite number >= 0, or a sequence of them.

    Raises:
        SolverOptionError: Anything else.
    """
    values = damping if isinstance(damping, list | tuple | np.ndarray) else [damping]
    for value in values:
        real = isinstance(value, int | float | np.integer | np.floating)
        if not (real and not isinstance(value, bool) and math.isfinite(value) and value >= 0):
            raise SolverOptionError(
                f"{owner}: damping must be a finite number >= 0 or one per level, "
                f"got {damping!r}"
            )
    if isinstance(damping, list | tuple | np.ndarray):
        return tuple(float(value) for value in damping)
    return float(damping)


@dataclass(frozen=True)
class CascadeOptions:
    """Numerical settings of the cascade.

    Every tolerance is relative to the level's own scale (its rows are
    normalised first, see the module docstring).

    Attributes:
        rank_tolerance: A singular value of a level's reduced rows counts when
            above ``rank_tolerance * max(1, sigma_max)`` (normalised units).
            Below 1e-9 the level's residual changes by less than the backends'
            accuracy over a unit motion: a step along such a direction is a
            round-off decision, left to the tie-break.
        feasibility_tolerance: Relative constraint violation (per row, times
            ``1 + |C x|``) accepted when a closed-form step is checked against
            the inequalities.
        freeze_margin: Frozen inequality bounds are relaxed by this (relative,
            times ``1 + |C x|``) and so as to contain the point a level QP
            returned, so that its round-off cannot make a lower level
            infeasible.
        residual_tolerance: A level whose residual is at most this counts as met
            (sets :attr:`Solution.status`).
        regularization: Added to the reduced Hessian of each level QP
            (objective only).
        damping: ``epsilon_k`` of the damped levels (module docstring): one
            number for every level or one per level; 0 (default) is the exact
            lexicographic optimum.
        reuse_active_set: Try the slot's previous active set (KKT-checked)
            before calling the backend.
        polish: Replace a backend's successful answer by the exact optimum on
            its active set when that passes the KKT test (an answer the
            backend reports as failed is always tried this way).
        fallback: Send a QP the backend failed on (or whose answer could not
            be polished) to DAQP, then to a fresh proxsuite workspace, before
            giving up.
        compiled: Run the active-set KKT solves through the compiled kernel
            (:mod:`hqp.solvers._kernels`); ``False`` runs the pure-Python
            reference, which gives the same answers bit for bit.
    """

    rank_tolerance: float = 1e-9
    feasibility_tolerance: float = 1e-8
    freeze_margin: float = 1e-9
    residual_tolerance: float = 1e-6
    regularization: float = 0.0
    damping: float | tuple[float, ...] = 0.0
    reuse_active_set: bool = True
    polish: bool = True
    fallback: bool = True
    compiled: bool = True

    def __post_init__(self) -> None:
        for name in ("rank_tolerance", "feasibility_tolerance", "freeze_margin",
                     "residual_tolerance", "regularization"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise SolverOptionError(
                    f"cascade option {name} must be a finite number >= 0, got {value!r}"
                )
        object.__setattr__(self, "damping", checked_damping(self.damping, "cascade"))
        for name in ("reuse_active_set", "polish", "fallback", "compiled"):
            if not isinstance(getattr(self, name), bool):
                raise SolverOptionError(f"cascade option {name} must be True or False")
