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

Each task belongs to the model it was built on: its frame, joint and row
indices mean nothing on another. Every public computation first checks that
the configuration's model is that model (the same object, or one with the same
``nq``, ``nv`` and frame names) and raises :class:`hqp.ConfigurationError`
otherwise; the check costs one identity test once a model was accepted.

:class:`hqp.StackBuilder` evaluates tasks through ``write_rows``, which writes
the rows into preallocated views instead of returning new checked row objects;
the bases implement it from ``compute_*`` and subclasses override it where
that saves work.
"""

from __future__ import annotations

import abc
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from hqp import _checks
from hqp.configuration import Configuration
from hqp.exceptions import ConfigurationError, TaskDefinitionError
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
        self._model: pin.Model | None = None
        self._accepted_model: pin.Model | None = None

    @property
    def _label(self) -> str:
        """How error messages name the task: ``<class> '<name>'``."""
        return f"{type(self).__name__} {self.name!r}"

    def _bind_model(self, model: pin.Model) -> None:
        """Record the model the task's indices refer to (called by every constructor)."""
        self._model = self._accepted_model = model

    def _check_model(self, configuration: Configuration) -> None:
        """Raise unless ``configuration`` is of this task's model."""
        if configuration.model is not self._accepted_model:
            self._accept_model(configuration.model)

    def _accept_model(self, model: pin.Model) -> None:
        """Accept another model object with the same ``nq``, ``nv`` and frame names."""
        own = self._model
        if own is None:  # a subclass that did not bind: nothing to compare against
            self._accepted_model = model
            return
        if (model.nq, model.nv) == (own.nq, own.nv) and _frame_names(model) == _frame_names(own):
            self._accepted_model = model
            return
        raise ConfigurationError(
            f"{self._label}: the configuration is of model {model.name!r} (nq={model.nq}, "
            f"nv={model.nv}, {model.nframes} frames) but the task was built on model "
            f"{own.name!r} (nq={own.nq}, nv={own.nv}, {own.nframes} frames); build the task "
            "on the configuration's model"
            + ("" if (model.nq, model.nv) != (own.nq, own.nv) else " (the frame names differ)")
        )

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

    def describe_row(self, row: int) -> str:
        """What row ``row`` of the task's rows is about, for messages (``"row 3"``).

        Args:
            row: Row index within the task's rows.

        Returns:
            A short description; tasks on joints or pairs name them.
        """
        return f"row {row}"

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

        Raises:
            ConfigurationError: The configuration is of another model.
        """
        error, jacobian = self.compute_error_and_jacobian(configuration)
        return Equality(jacobian, -self.gain * error, self.name)

    def write_rows(self, configuration: Configuration, A: Array, b: Array) -> None:
        """Write the rows of :meth:`compute_rows` in place, unchecked (the fast path).

        Args:
            configuration: The updated robot configuration.
            A: Where ``J`` goes, shape (k, nv).
            b: Where ``-gain * e`` goes, shape (k,).

        Raises:
            ConfigurationError: The configuration is of another model.
        """
        error, jacobian = self.compute_error_and_jacobian(configuration)
        A[...] = jacobian
        np.multiply(error, -self.gain, out=b)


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

    def write_rows(
        self, configuration: Configuration, C: Array, lower: Array, upper: Array
    ) -> None:
        """Write the rows of :meth:`compute_rows` in place (the fast path).

        This default copies the checked rows; subclasses write them directly.

        Args:
            configuration: The updated robot configuration.
            C: Where the matrix goes, shape (k, nv).
            lower: Where the lower bounds go, shape (k,).
            upper: Where the upper bounds go, shape (k,).
        """
        rows = self.compute_rows(configuration)
        C[...] = rows.C
        lower[...] = rows.lower
        upper[...] = rows.upper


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


def joint_velocity_indices(
    model: pin.Model, joints: Sequence[str] | None, label: str
) -> tuple[tuple[str, ...], npt.NDArray[np.int_]]:
    """The named joints (every joint but the free-flyers if ``None``) and their velocity indices.

    Args:
        model: The pinocchio model.
        joints: Joint names, or ``None``.
        label: The task, for the message.

    Returns:
        ``(names, v_indices)``: the joints' names and their velocity
        coordinates, shape (m,), in order.

    Raises:
        TaskDefinitionError: An unknown joint, or no joint.
    """
    if joints is None:
        ids = [
            j for j in range(1, model.njoints)
            if model.joints[j].shortname() != "JointModelFreeFlyer"
        ]
    else:
        ids = _checks.joint_ids(model, joints, f"{label}: joints")
    if not ids:
        raise TaskDefinitionError(f"{label}: no joint in the task")
    indices = np.concatenate(
        [np.arange(model.idx_vs[j], model.idx_vs[j] + model.nvs[j]) for j in ids]
    )
    return tuple(model.names[j] for j in ids), indices


def _frame_names(model: pin.Model) -> list[str]:
    """Names of the model's frames, in order."""
    return [frame.name for frame in model.frames]
