r"""Base class of the robot-level tasks: rows on ``x = qdot`` from a configuration.

A task has a function :math:`e(q) \in \mathbb{R}^k` and its Jacobian
:math:`J(q) = \partial e / \partial q \in \mathbb{R}^{k \times n_v}` (on the
manifold: :math:`e(q \oplus \delta) \approx e(q) + J \delta`). Equality tasks
ask :math:`J \dot q = -k\, e(q)` so that the error decays as
:math:`e^{-k t}`; inequality tasks bound :math:`J \dot q` so that the function
stays in its admissible set.
"""

from __future__ import annotations

import abc
import math

import numpy as np
import numpy.typing as npt

from hqp.configuration import Configuration
from hqp.exceptions import TaskDefinitionError
from hqp.stack import Equality, Inequality

Array = npt.NDArray[np.float64]


class Task(abc.ABC):
    """A function of the configuration turned into rows on ``x = qdot``.

    Attributes:
        name: Label of the task's rows in the stack and in error messages.
    """

    name: str

    def __init__(self, name: str) -> None:
        if not isinstance(name, str):
            raise TaskDefinitionError(
                f"{type(self).__name__}: name must be a str, got {type(name).__name__}"
            )
        self.name = name

    @abc.abstractmethod
    def compute_error(self, configuration: Configuration) -> Array:
        """Task function at the configuration.

        For an equality task this is the error driven to zero; for an
        inequality task it is the constrained function (joint positions,
        distances).

        Args:
            configuration: The updated robot configuration.

        Returns:
            ``e(q)``, shape (k,).
        """

    @abc.abstractmethod
    def compute_jacobian(self, configuration: Configuration) -> Array:
        """Derivative of :meth:`compute_error` with respect to ``q`` on the manifold.

        Args:
            configuration: The updated robot configuration.

        Returns:
            ``J(q)``, shape (k, nv), so that ``d/dt e(q) = J(q) qdot``.
        """

    @abc.abstractmethod
    def compute_rows(self, configuration: Configuration) -> Equality | Inequality:
        """The task's rows on ``x = qdot`` at the configuration.

        Args:
            configuration: The updated robot configuration.

        Returns:
            An :class:`hqp.Equality` or :class:`hqp.Inequality` with nv columns.
        """

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r})"


def check_positive(value: float, argument: str, owner: str) -> float:
    """Return ``value`` as a float if it is finite and > 0.

    Args:
        value: The number to check.
        argument: Name of the argument, for the error message.
        owner: The task being built, for the error message.

    Returns:
        ``float(value)``.

    Raises:
        TaskDefinitionError: ``value`` is not a finite positive number.
    """
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise TaskDefinitionError(
            f"{owner}: {argument} must be a positive number, got {value!r}"
        ) from None
    if not (math.isfinite(number) and number > 0.0):
        raise TaskDefinitionError(f"{owner}: {argument} must be finite and > 0, got {value!r}")
    return number


def equality_rows(jacobian: Array, error: Array, gain: float, name: str) -> Equality:
    """Rows ``J qdot = -gain * e``.

    Args:
        jacobian: ``J``, shape (k, nv).
        error: ``e``, shape (k,).
        gain: Decay rate of the error [1/s].
        name: Name of the rows.

    Returns:
        The equality rows.
    """
    return Equality(jacobian, -gain * error, name)
