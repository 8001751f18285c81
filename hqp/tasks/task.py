r"""Base classes of the robot-level tasks: rows on ``x = qdot`` from a configuration.

Every task has a function of the configuration and its Jacobian
:math:`J(q) \in \mathbb{R}^{k \times n_v}` on the manifold
(:math:`f(q \oplus \delta) \approx f(q) + J \delta`), and turns them into rows.
There are two kinds, each with its own word for the function:

* :class:`EqualityTask`: an *error* :math:`e(q)` driven to zero,
  :math:`J \dot q = -k\, e(q)`, so that it decays as :math:`e^{-k t}`. The
  base holds the gain :math:`k` and builds the rows once; a subclass supplies
  :meth:`~EqualityTask.compute_error` and :meth:`~Task.compute_jacobian`.
* :class:`InequalityTask`: a *value* :math:`g(q)` (joint positions,
  distances) kept in its admissible set by bounds on :math:`J \dot q`. How the
  bounds follow from the value differs from task to task (a look-ahead over
  ``dt``, velocity dampers), so each subclass builds its own rows. This is
  pink's separate ``Limit`` abstraction, kept inside ``tasks`` because in a
  strict hierarchy an inequality is a level like any other.
"""

from __future__ import annotations

import abc

import numpy as np
import numpy.typing as npt

from hqp import _checks
from hqp.configuration import Configuration
from hqp.stack import Equality, Inequality

Array = npt.NDArray[np.float64]


class Task(abc.ABC):
    """A function of the configuration turned into rows on ``x = qdot``.

    Attributes:
        name: Label of the task's rows in the stack and in error messages.
    """

    name: str

    def __init__(self, name: str) -> None:
        self.name = name

    @property
    def _label(self) -> str:
        """How error messages name the task: ``<class> '<name>'``."""
        return f"{type(self).__name__} {self.name!r}"

    @abc.abstractmethod
    def compute_jacobian(self, configuration: Configuration) -> Array:
        """Derivative of the task's function with respect to ``q`` on the manifold.

        Args:
            configuration: The updated robot configuration.

        Returns:
            ``J(q)``, shape (k, nv), so that the function's rate is ``J(q) qdot``.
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


class EqualityTask(Task):
    """Drive an error to zero: ``J(q) qdot = -gain * e(q)``.

    Attributes:
        gain: Decay rate of the error [1/s].
    """

    gain: float

    def __init__(self, name: str, gain: float) -> None:
        """Name the task and check its gain.

        Args:
            name: Name of the rows.
            gain: Decay rate of the error [1/s], > 0.

        Raises:
            TaskDefinitionError: ``gain`` is not finite and > 0.
        """
        super().__init__(name)
        self.gain = _checks.positive(gain, f"{self._label}: gain")

    @abc.abstractmethod
    def compute_error(self, configuration: Configuration) -> Array:
        """The error the task drives to zero.

        Args:
            configuration: The updated robot configuration.

        Returns:
            ``e(q)``, shape (k,).
        """

    def compute_error_and_jacobian(self, configuration: Configuration) -> tuple[Array, Array]:
        """The error and its Jacobian together.

        Subclasses that share work between the two override this.

        Args:
            configuration: The updated robot configuration.

        Returns:
            ``(e, J)``: shapes (k,) and (k, nv).
        """
        return self.compute_error(configuration), self.compute_jacobian(configuration)

    def compute_rows(self, configuration: Configuration) -> Equality:
        """Rows ``J qdot = -gain * e``.

        Args:
            configuration: The updated robot configuration.

        Returns:
            The equality rows, shape (k, nv).
        """
        error, jacobian = self.compute_error_and_jacobian(configuration)
        return Equality(jacobian, -self.gain * error, self.name)


class InequalityTask(Task):
    """Keep a value in its admissible set with bounds on its rate ``J(q) qdot``."""

    @abc.abstractmethod
    def compute_value(self, configuration: Configuration) -> Array:
        """The value the task bounds (joint positions, distances).

        Args:
            configuration: The updated robot configuration.

        Returns:
            ``g(q)``, shape (k,).
        """

    @abc.abstractmethod
    def compute_rows(self, configuration: Configuration) -> Inequality:
        """Rows ``lower <= J qdot <= upper`` at the configuration.

        Args:
            configuration: The updated robot configuration.

        Returns:
            The inequality rows, with nv columns.
        """


def selection_matrix(indices: npt.NDArray[np.int_], nv: int) -> Array:
    """Rows of the identity that pick velocity coordinates: ``S qdot = qdot[indices]``.

    Args:
        indices: Velocity coordinates, shape (m,).
        nv: Number of velocity coordinates.

    Returns:
        ``S``, shape (m, nv), read-only.
    """
    selection = np.zeros((indices.size, nv))
    selection[np.arange(indices.size), indices] = 1.0
    selection.setflags(write=False)
    return selection
