r"""The decentralised model-free force-motion controller of the paper (Section III, Eq. 13).

One :class:`ForceMotionController` runs per arm. It reads only that arm's joints, its own
rows of :math:`J_\Phi`, the measured :math:`q, \dot q, \lambda` and the planner's
:math:`q_d, \dot q_d, \lambda_d`; it holds no model (no :math:`M`, :math:`h` or gravity):

.. math::

   \tau = -K_d\, s - J^T\big(\lambda_d - \tanh(\nu B) - \eta\, s_F\big) - J^T \dot\Xi_f,
   \qquad
   s = P\,\big(A + K_i \textstyle\int \mathrm{sgn}(A)\big)
       - J^+\big(s_F + C + K_{ir}\textstyle\int \mathrm{sgn}(C)\big).

The law term by term is :func:`~coop.control.force_motion_law.force_motion_torque`; the
controller runs the same law fused (``coop/control/_force_motion_kernel.py``) and keeps its
memory. The derivation of every sign, the discrete-time scheme and the gain tuning are in
``docs/force_motion_controller.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NoReturn

import numpy as np
import numpy.typing as npt

from coop._checks import checked_vector, is_positive
from coop.control import _force_motion_compiled as compiled
from coop.control._force_motion_kernel import Memory, Workspace, build_workspace, fused_step
from coop.control.arm_controller import ArmController
from coop.control.channel import ArmChannel, ArmReading, ArmSignals, Array
from coop.control.force_motion_law import (
    ForceMotionCommand,
    ForceMotionGains,
    ForceMotionState,
    check_state,
    diagnose_step,
)
from coop.exceptions import ControllerError
from coop.model.system import CooperativeSystem

__all__ = ["ForceMotionCommand", "ForceMotionController", "ForceMotionGains", "ForceMotionState"]

_INF = math.inf


class ForceMotionController(ArmController[ForceMotionCommand]):
    """Eq. 13 for one arm: model-free, decentralised, with explicit integrator state.

    :meth:`step` and :meth:`step_in_system` (from :class:`ArmController`) run the fused law;
    :attr:`state` and :meth:`set_state` read and restore its memory.

    Attributes:
        gains: The gains (assignable; see the property).
        n_joints: ``n``, the arm's joints.
        n_rows: ``r``, the arm's contact rows.
        channel: Where the arm sits in a cooperative system, or ``None``
            (see :meth:`for_arm`).
        name: Label for error messages.
    """

    def __init__(
        self,
        n_joints: int,
        n_rows: int,
        gains: ForceMotionGains,
        *,
        channel: ArmChannel | None = None,
        name: str = "arm",
    ) -> None:
        """Create the controller with zero state.

        Args:
            n_joints: Number of the arm's joints ``n``, >= 1.
            n_rows: Number of its contact rows ``r``, >= 0.
            gains: Gains (``ForceMotionGains.for_rotor_inertia`` of the arm).
            channel: Its place in a cooperative system, for :meth:`step_in_system`.
            name: Label for error messages.

        Raises:
            ControllerError: Bad sizes, a channel of other sizes, or ``kd`` of another
                length than ``n_joints``.
        """
        super().__init__(n_joints, n_rows, channel, name)
        self.gains = gains
        self.reset()

    @classmethod
    def for_arm(
        cls, system: CooperativeSystem, arm: int, gains: ForceMotionGains | None = None
    ) -> ForceMotionController:
        """The controller of arm ``arm`` of a cooperative system.

        Args:
            system: The system.
            arm: Arm index.
            gains: Gains; if ``None``, :meth:`ForceMotionGains.for_rotor_inertia` of the
                arm's rotor inertias in ``system.model`` (``model.armature``).

        Returns:
            A controller with its :class:`ArmChannel` set.

        Raises:
            ControllerError: No such arm, or ``gains`` is ``None`` and the model gives the
                arm no rotor inertia (a zero armature, as the example-robot-data Panda).
        """
        channel = ArmChannel.from_system(system, arm)
        name = system.arms[arm].name
        if gains is None:
            armature = np.asarray(system.model.armature)[channel.v_indices]
            if not np.all(armature > 0):
                raise ControllerError(
                    f"ForceMotionController.for_arm: {name} has no rotor inertia in the model "
                    f"(armature {armature.tolist()}); pass gains, e.g. "
                    "ForceMotionGains.for_rotor_inertia(lower bounds of its joint inertias)"
                )
            gains = ForceMotionGains.for_rotor_inertia(armature)
        return cls(channel.v_indices.size, channel.rows.size, gains, channel=channel, name=name)

    @property
    def gains(self) -> ForceMotionGains:
        """The gains; assigning new ones rebuilds the workspace and keeps the state.

        Raises:
            ControllerError: On assignment, ``kd`` of another length than the arm's joints
                (the controller is then unchanged).
        """
        return self._gains

    @gains.setter
    def gains(self, gains: ForceMotionGains) -> None:
        kd = gains.kd_vector(self.n_joints)
        self._gains = gains
        self._workspace = build_workspace(gains, kd, self.n_joints, self.n_rows)
        self._compiled = _compiled_workspace(self._workspace, self._channel)

    def reset(self, force_integral: npt.ArrayLike | None = None) -> None:
        r"""Forget the integrals; the next step is ``t0``.

        Args:
            force_integral: ``Delta F`` already accumulated before ``t0`` [N s], shape (r,);
                zero if ``None``. A non-zero one gives a non-zero :math:`\Xi_f`.

        Raises:
            ControllerError: ``force_integral`` misshaped or not finite.
        """
        if force_integral is not None:
            force_integral = checked_vector(
                force_integral, self.n_rows, f"{self.label}: force_integral"
            )
        self._memory = Memory.from_state(
            ForceMotionState.zero(self.n_joints, self.n_rows, force_integral)
        )

    @property
    def state(self) -> ForceMotionState:
        """The current memory (a snapshot: its arrays are copies)."""
        return self._memory.to_state()

    def set_state(self, state: ForceMotionState) -> None:
        """Restore a memory taken with :attr:`state`.

        Raises:
            ControllerError: Shapes that do not fit the arm, or non-finite values.
        """
        checked = check_state(self.label, state, self.n_joints, self.n_rows)
        self._memory = Memory.from_state(checked)

    @ArmController.channel.setter
    def channel(self, channel: ArmChannel | None) -> None:
        """Set the channel (:attr:`ArmController.channel`) and the compiled law's buffers."""
        ArmController.channel.fset(self, channel)
        workspace = getattr(self, "_workspace", None)  # None while __init__ runs
        self._compiled = None if workspace is None else _compiled_workspace(workspace, channel)

    def _control(self, reading: ArmReading, dt: float) -> ForceMotionCommand | None:
        if not ((dt.__class__ is float and 0.0 < dt < _INF) or is_positive(dt)):
            return None  # (a float tested first: the common case costs one type test)
        return fused_step(self._workspace, self._memory, reading, dt)

    def _control_in_system(
        self, q: Array, v: Array, lam: Array, q_d: Array, v_d: Array, lam_d: Array, J: Array,
        dt: float,
    ) -> ForceMotionCommand | None:
        """The compiled law (:mod:`coop.control._force_motion_compiled`), or the reference."""
        ws = self._compiled
        if ws is None or not (dt.__class__ is float and 0.0 < dt < _INF):
            return super()._control_in_system(q, v, lam, q_d, v_d, lam_d, J, dt)
        out = np.empty(ws.output_size)
        status = self._compiled_step(ws, q, v, lam, q_d, v_d, lam_d, J, dt, out)
        if status == compiled.DONE:
            # tuple.__new__: the NamedTuple's own __new__ adds a Python call.
            return tuple.__new__(ForceMotionCommand, [out[part] for part in ws.parts])
        if status == compiled.NOT_FINITE:
            return None
        return super()._control_in_system(q, v, lam, q_d, v_d, lam_d, J, dt)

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
        """:meth:`ArmController.torque_into`: the compiled law into a reused command buffer.

        Where the compiled law does not apply or does not finish (:meth:`step_in_system`'s
        cases), :meth:`step_in_system` runs it, and raises its errors.
        """
        ws = self._compiled
        if ws is not None and dt.__class__ is float and 0.0 < dt < _INF:
            arrays = self._system_arrays(
                self._channel, q, v, lam, q_d, v_d, lam_d, contact_jacobian
            )  # raises on a shape that is not the channel's, as step_in_system does
            if self._compiled_step(ws, *arrays, dt, ws.out) == compiled.DONE:
                tau[ws.v_index] = ws.torque
                return
        super().torque_into(tau, q, v, lam, q_d, v_d, lam_d, contact_jacobian, dt)

    def _compiled_step(
        self, ws: _CompiledWorkspace, q: Array, v: Array, lam: Array, q_d: Array, v_d: Array,
        lam_d: Array, J: Array, dt: float, out: Array,
    ) -> int:
        """The compiled law's step into ``out``; the memory advanced on ``DONE`` only."""
        memory = self._memory
        status = compiled.prepare(q, v, lam, q_d, v_d, lam_d, J, ws.index, ws.constants,
                                  memory.buffer, ws.scratch, ws.tanh, memory.anchored,
                                  memory.elapsed, dt)
        if status != compiled.DONE:
            return status
        tanh = ws.tanh
        np.tanh(tanh, tanh)  # numpy's tanh, as the reference's
        status = compiled.finish(lam_d, ws.index, ws.constants, memory.buffer, ws.scratch,
                                 tanh, ws.smooth, dt, out)
        if status == compiled.DONE:
            memory.elapsed = (memory.elapsed if memory.anchored else 0.0) + dt
            memory.anchored = True
        return status

    def _diagnose(
        self, measured: ArmSignals, desired: ArmSignals, jacobian: npt.ArrayLike, dt: float
    ) -> NoReturn:
        diagnose_step(
            self.label, self._gains, self.n_joints, self.n_rows, measured, desired, jacobian, dt
        )


@dataclass(frozen=True, eq=False)
class _CompiledWorkspace:
    """The buffers of the compiled law (layouts in :mod:`coop.control._force_motion_compiled`).

    Attributes:
        index: ``[first q, first v, first row, n, r, nv]`` (int64).
        constants: The gains and per-entry constants.
        scratch: The scratch buffer (its ``rho I`` block filled).
        tanh: The tanh's arguments, then its values, shape (m + r,).
        smooth: No sgn is exact.
        output_size: Length of one command's buffer.
        parts: The command's fields as slices of that buffer.
        out: A command's buffer reused by :meth:`ForceMotionController.torque_into`.
        torque: Its ``tau`` (a view).
        v_index: The arm's velocities in the system (a slice).
    """

    index: npt.NDArray[np.int64]
    constants: Array
    scratch: Array
    tanh: Array
    smooth: bool
    output_size: int
    parts: tuple[slice, ...]
    out: Array
    torque: Array
    v_index: slice


def _compiled_workspace(ws: Workspace, channel: ArmChannel | None) -> _CompiledWorkspace | None:
    """The compiled law's buffers for an arm in a system, or ``None`` where it does not apply.

    It applies to an arm with a channel of slices (contiguous indices) and at least two
    contact rows (with fewer, numpy's products take other BLAS paths: the reference runs).
    """
    if channel is None or ws.r < 2 or not all(
        isinstance(index, slice) for index in (channel.q_index, channel.v_index, channel.row_index)
    ):
        return None
    n, r, nv = ws.n, ws.r, channel.nv
    index = np.array([channel.q_index.start, channel.v_index.start, channel.row_index.start,
                      n, r, nv], dtype=np.int64)
    constants = np.concatenate([
        [ws.alpha, ws.alpha_r, ws.beta_q, ws.beta_f, ws.eta], ws.kd, ws.inverse_sqrt_kd,
        ws.tanh_scale, ws.sliding_gain, ws.sgn_gain, ws.exact.astype(float),
    ])
    scratch = np.zeros(compiled.scratch_size(n, r, nv))
    sizes = np.cumsum((0, *compiled.scratch_blocks(n, r, nv)))
    augmented = scratch[sizes[13] : sizes[14]].reshape(r, n + r)
    augmented[:, n:] = ws.augmented[:, n:]  # rho I
    bounds = np.cumsum((0, n, n, n, n, n, r, n, r))
    out = np.empty(compiled.output_size(n, r))
    return _CompiledWorkspace(
        index=index, constants=constants, scratch=scratch, tanh=np.empty(ws.m + r),
        smooth=ws.smooth, output_size=compiled.output_size(n, r),
        parts=tuple(slice(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:], strict=True)),
        out=out, torque=out[:n], v_index=channel.v_index,
    )
