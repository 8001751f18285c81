"""Exceptions raised by :mod:`coop`, all under one base class :class:`CoopError`."""

from __future__ import annotations


class CoopError(Exception):
    """Base class of every error raised by the coop package."""


class ModelLoadError(CoopError, ValueError):
    """A robot description could not be loaded (missing file, unknown robot, parse error)."""


class SystemDefinitionError(CoopError, ValueError):
    """A cooperative system, or a function of the model on it, got a bad argument.

    Examples: an unknown tip frame, a contact point off the object's surface, an object
    placed inside an obstacle, a non-positive mass, a start configuration of the wrong shape
    for :func:`coop.solve_initial_configuration`, a PA10 posture out of reach.
    """


class InitialConfigurationError(CoopError):
    """No configuration satisfying every contact within limits and free of collision was found.

    Attributes:
        contact: Name of the worst contact (``None`` when the failure is not a contact residual).
        arm: Name of the arm of that contact (``None`` likewise).
        residual: Norm of that contact's residual ``|Phi|`` at the best configuration found
            [m, or m and rad for rigid contacts].
        q: The best configuration found, shape (nq,).
    """

    def __init__(
        self,
        message: str,
        *,
        contact: str | None = None,
        arm: str | None = None,
        residual: float | None = None,
        q: object = None,
    ) -> None:
        super().__init__(message)
        self.contact = contact
        self.arm = arm
        self.residual = residual
        self.q = q


class ContactForceError(CoopError, ValueError):
    """Desired contact forces cannot be built (no compressive internal force, bad magnitudes)."""


class DynamicsError(CoopError, ValueError):
    """Constrained dynamics or a simulator step got bad input (shapes, NaN, gains, torques)."""


class ControllerError(CoopError, ValueError):
    """A controller got bad input: wrong shapes, NaN in the measured state, bad gains."""


class PlannerError(CoopError, ValueError):
    """A planner was given a bad setting or scenario."""


class VisualizationError(CoopError, ValueError):
    """Figures or an animation cannot be made from the given input.

    Examples: no trajectories or an empty one, a record that does not match the scenario's
    system, a bad option, an output path that cannot be written.
    """
