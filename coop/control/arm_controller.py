"""The base of both per-arm controllers: their sizes, their channel and two entry points.

:class:`ArmController` turns the arm's signals (:meth:`~ArmController.step`) or the whole
system's arrays (:meth:`~ArmController.step_in_system`, through the arm's
:class:`~coop.control.channel.ArmChannel`) into the controller's one
:class:`~coop.control.channel.ArmReading` and calls the law. Inputs are checked here, at the
boundary, once: shapes up front (one comparison of the shapes), values by result (a law that
returns ``None``, its result not finite, has its inputs diagnosed, and the error names the
bad one).
"""

from __future__ import annotations

import abc
from typing import Generic, NoReturn, TypeVar

import numpy as np
import numpy.typing as npt

from coop._checks import checked_vector, is_count
from coop._numerics import FLOAT64
from coop.control.channel import (
    ArmChannel,
    ArmReading,
    ArmSignals,
    Array,
    Index,
    IndexArray,
    check_arm_inputs,
)
from coop.exceptions import ControllerError

Command = TypeVar("Command")


class ArmController(abc.ABC, Generic[Command]):
    """The base of one arm's controller: its sizes, its channel and its two entry points.

    Both entry points fill the controller's one :class:`ArmReading` and call the law,
    :meth:`_control`, which a subclass implements; a law that returns ``None`` (a result that
    is not finite, the state unchanged) has its inputs diagnosed by :meth:`_diagnose`, which
    a subclass may extend with its law's own causes.

    Attributes:
        n_joints: ``n``, the arm's joints.
        n_rows: ``r``, the arm's contact rows.
        name: Label for error messages.
        takes_acceleration: The law has a desired-acceleration feedforward (``a_d``).
    """

    n_joints: int
    n_rows: int
    name: str
    takes_acceleration: bool = False

    def __init__(self, n_joints: int, n_rows: int, channel: ArmChannel | None, name: str) -> None:
        """Set the sizes, the reading and the channel.

        Raises:
            ControllerError: ``n_joints < 1``, ``n_rows < 0``, or a channel of other sizes.
        """
        if not is_count(n_joints, 1):
            raise ControllerError(f"{type(self).__name__}: n_joints must be >= 1, got {n_joints!r}")
        if not is_count(n_rows, 0):
            raise ControllerError(f"{type(self).__name__}: n_rows must be >= 0, got {n_rows!r}")
        n, r = self.n_joints, self.n_rows = int(n_joints), int(n_rows)
        self.name = name
        self._reading = ArmReading.empty(n, r)
        self._arm_shapes = ((n,), (n,), (r,), (r,), (n,), (n,), (r,), (r,), (r, n))
        self.channel = channel

    @property
    def label(self) -> str:
        """``"<class> '<name>'"``, the prefix of every error message."""
        return f"{type(self).__name__} {self.name!r}"

    @property
    def channel(self) -> ArmChannel | None:
        """Where the arm sits in a cooperative system (for :meth:`step_in_system`), or ``None``.

        Raises:
            ControllerError: On assignment, a channel with other joint or row counts.
        """
        return self._channel

    @channel.setter
    def channel(self, channel: ArmChannel | None) -> None:
        if channel is not None and (
            channel.v_indices.size != self.n_joints or channel.rows.size != self.n_rows
        ):
            raise ControllerError(
                f"{self.label}: channel has {channel.v_indices.size} joints and "
                f"{channel.rows.size} rows, expected {self.n_joints} and {self.n_rows}"
            )
        self._channel = channel
        self._system_shapes = None if channel is None else channel.system_shapes

    @property
    def v_indices(self) -> IndexArray:
        """Where the command's ``tau`` goes in the system's torques.

        Raises:
            ControllerError: The controller has no channel.
        """
        return self._require_channel("v_indices").v_indices

    def step(
        self,
        measured: ArmSignals,
        desired: ArmSignals,
        jacobian: npt.ArrayLike,
        dt: float,
        a_d: npt.ArrayLike | None = None,
    ) -> Command:
        """One control period: torques from the arm's measured and desired signals.

        Args:
            measured: Measured ``q, v`` (n,) [rad, rad/s], ``lam`` [N], ``p_dot`` (r,).
            desired: Desired ``q_d, v_d`` (n,), ``lam_d``, ``p_dot_d`` (r,).
            jacobian: The arm's own block of ``J_Phi`` at the measured configuration,
                shape (r, n).
            dt: Control period [s], > 0.
            a_d: Desired joint accelerations (n,) [rad/s^2] for a law with a feedforward
                (:attr:`takes_acceleration`); ``None``: zero.

        Returns:
            The law's command.

        Raises:
            ControllerError: Wrong shapes, NaN or inf in any input, ``dt <= 0``, or an
                ``a_d`` the law does not take (the state is then unchanged).
        """
        reading = self._read_signals(measured, desired, jacobian, dt)
        reading.a_d = None if a_d is None else self._acceleration(a_d, self.n_joints, slice(None))
        command = self._control(reading, dt)
        if command is None:
            self._diagnose(measured, desired, jacobian, dt)
        return command

    def step_in_system(
        self,
        q: npt.ArrayLike,
        v: npt.ArrayLike,
        lam: npt.ArrayLike,
        q_d: npt.ArrayLike,
        v_d: npt.ArrayLike,
        lam_d: npt.ArrayLike,
        contact_jacobian: npt.ArrayLike,
        dt: float,
        a_d: npt.ArrayLike | None = None,
    ) -> Command:
        """:meth:`step` from whole-system arrays, through :attr:`channel`.

        Only the arm's slices are read (:meth:`ArmChannel.read`): its ``q, v``, its rows of
        ``lam``, ``lam_d`` and ``contact_jacobian``, and
        ``J_Phi[rows, others] (v - v_d)[others]`` for ``Delta Pdot``.

        Args:
            q: Measured configuration, shape (nq,).
            v: Measured velocity, shape (nv,) [rad/s, m/s].
            lam: Measured stacked contact multipliers, shape (n_contact_rows,) [N].
            q_d: Desired configuration, shape (nq,).
            v_d: Desired velocity, shape (nv,).
            lam_d: Desired stacked multipliers, shape (n_contact_rows,) [N].
            contact_jacobian: Stacked ``J_Phi`` at ``q``, shape (n_contact_rows, nv).
            dt: Control period [s], > 0.
            a_d: Desired accelerations of the whole system (nv,), for a law with a
                feedforward (:attr:`takes_acceleration`); ``None``: zero.

        Returns:
            The command; put its ``tau`` at :attr:`v_indices` of the system's torques.

        Raises:
            ControllerError: No channel, or bad shapes or values (the state is then
                unchanged).
        """
        channel = self._channel
        if channel is None:
            channel = self._require_channel("step_in_system")
        q, v, lam, q_d, v_d, lam_d, J = self._system_arrays(
            channel, q, v, lam, q_d, v_d, lam_d, contact_jacobian
        )
        if a_d is None:
            command = self._control_in_system(q, v, lam, q_d, v_d, lam_d, J, dt)
        else:
            reading = channel.read(q, v, lam, q_d, v_d, lam_d, J, self._reading)
            reading.a_d = self._acceleration(a_d, channel.nv, channel.v_index)
            command = self._control(reading, dt)
        if command is None:
            self._diagnose(channel.signals(q, v, lam, J), channel.signals(q_d, v_d, lam_d, J),
                           channel.arm_jacobian(J), dt)
        return command

    def _system_arrays(
        self,
        channel: ArmChannel,
        q: npt.ArrayLike,
        v: npt.ArrayLike,
        lam: npt.ArrayLike,
        q_d: npt.ArrayLike,
        v_d: npt.ArrayLike,
        lam_d: npt.ArrayLike,
        contact_jacobian: npt.ArrayLike,
    ) -> tuple[Array, Array, Array, Array, Array, Array, Array]:
        """The whole-system inputs as float64 arrays, of the channel's shapes.

        Raises:
            ControllerError: A shape is not the channel's (the message names it).
        """
        q, v, lam = np.asarray(q, FLOAT64), np.asarray(v, FLOAT64), np.asarray(lam, FLOAT64)
        q_d, v_d = np.asarray(q_d, FLOAT64), np.asarray(v_d, FLOAT64)
        lam_d, J = np.asarray(lam_d, FLOAT64), np.asarray(contact_jacobian, FLOAT64)
        if (q.shape, v.shape, lam.shape, q_d.shape, v_d.shape, lam_d.shape,
                J.shape) != self._system_shapes:
            channel.check_system_shapes(self.label, (q, v, lam, q_d, v_d, lam_d, J))
        return q, v, lam, q_d, v_d, lam_d, J

    def torque_into(
        self,
        tau: Array,
        q: npt.ArrayLike,
        v: npt.ArrayLike,
        lam: npt.ArrayLike,
        q_d: npt.ArrayLike,
        v_d: npt.ArrayLike,
        lam_d: npt.ArrayLike,
        contact_jacobian: npt.ArrayLike,
        dt: float,
    ) -> None:
        """:meth:`step_in_system` (without ``a_d``) that writes only the torques.

        The same step, the same memory afterwards: the command's ``tau`` goes to
        ``tau[v_indices]`` and the rest of the command is not kept (a law with a compiled
        path skips building it: the closed loop reads only the torques).

        Args:
            tau: The system's torques, shape (nv,); the arm's entries are written.
            q: Measured configuration, shape (nq,).
            v: Measured velocity, shape (nv,) [rad/s, m/s].
            lam: Measured stacked contact multipliers, shape (n_contact_rows,) [N].
            q_d: Desired configuration, shape (nq,).
            v_d: Desired velocity, shape (nv,).
            lam_d: Desired stacked multipliers, shape (n_contact_rows,) [N].
            contact_jacobian: Stacked ``J_Phi`` at ``q``, shape (n_contact_rows, nv).
            dt: Control period [s], > 0.

        Raises:
            ControllerError: As :meth:`step_in_system` (``tau`` is then unchanged).
        """
        command = self.step_in_system(q, v, lam, q_d, v_d, lam_d, contact_jacobian, dt)
        tau[self._channel.v_index] = command.tau  # type: ignore[attr-defined, union-attr]

    @abc.abstractmethod
    def _control(self, reading: ArmReading, dt: float) -> Command | None:
        """The law: the command, or ``None`` (state unchanged) when it is not finite."""

    def _control_in_system(
        self, q: Array, v: Array, lam: Array, q_d: Array, v_d: Array, lam_d: Array, J: Array,
        dt: float,
    ) -> Command | None:
        """The law from whole-system arrays of the channel's shapes, without ``a_d``.

        :meth:`ArmChannel.read` then :meth:`_control`; a law with a compiled path that reads
        the system's arrays itself overrides this.
        """
        reading = self._channel.read(q, v, lam, q_d, v_d, lam_d, J, self._reading)
        reading.a_d = None
        return self._control(reading, dt)

    def _read_signals(
        self, measured: ArmSignals, desired: ArmSignals, jacobian: npt.ArrayLike, dt: float
    ) -> ArmReading:
        """The controller's reading, filled for :meth:`step`; misshaped inputs raise at once."""
        q, v, lam, p_dot = (np.asarray(x, FLOAT64) for x in measured)
        q_d, v_d, lam_d, p_dot_d = (np.asarray(x, FLOAT64) for x in desired)
        J = np.asarray(jacobian, FLOAT64)
        shapes = (q.shape, v.shape, lam.shape, p_dot.shape, q_d.shape, v_d.shape, lam_d.shape,
                  p_dot_d.shape, J.shape)
        if shapes != self._arm_shapes:
            self._diagnose(measured, desired, jacobian, dt)
        reading = self._reading
        np.subtract(lam, lam_d, out=reading.lam_error)
        np.subtract(p_dot, p_dot_d, out=reading.p_dot_error)
        reading.q, reading.v, reading.dq, reading.dv = q, v, q - q_d, v - v_d
        reading.lam_d, reading.jacobian = lam_d, J
        return reading

    def _acceleration(self, a_d: npt.ArrayLike, size: int, arm: Index) -> Array:
        """The arm's desired accelerations from ``a_d`` of ``size`` entries.

        Raises:
            ControllerError: The law takes no ``a_d``, or ``a_d`` is misshaped or not finite.
        """
        if not self.takes_acceleration:
            raise ControllerError(
                f"{self.label}: the law has no desired-acceleration feedforward; pass a_d=None"
            )
        return checked_vector(a_d, size, f"{self.label}: a_d")[arm]

    def _diagnose(
        self, measured: ArmSignals, desired: ArmSignals, jacobian: npt.ArrayLike, dt: float
    ) -> NoReturn:
        """Raise the error that names the bad input of a step that did not give a command.

        Subclasses add their law's own causes after the input checks.
        """
        check_arm_inputs(self.label, self.n_joints, self.n_rows, measured, desired, jacobian, dt)
        raise ControllerError(f"{self.label}: the torque overflowed (inputs too large)")

    def _require_channel(self, what: str) -> ArmChannel:
        if self._channel is None:
            raise ControllerError(
                f"{self.label}: {what} needs a channel; build the controller with "
                f"{type(self).__name__}.for_arm(system, arm)"
            )
        return self._channel
