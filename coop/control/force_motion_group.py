"""The arms' force-motion controllers of one system stepped together: the closed loop's path.

:meth:`ForceMotionGroup.torques_into` is each controller's
:meth:`~coop.control.force_motion.ForceMotionController.torque_into` in turn, the same torques,
memories and errors, in fewer calls: the inputs are converted and their shapes checked once
(the arms of one system share them), and the compiled law runs for all arms in one call per
stage (:func:`~coop.control._force_motion_compiled.prepare_all`, numpy's ``tanh`` over all
arms' arguments at once, :func:`~coop.control._force_motion_compiled.finish_all`) instead of
three calls per arm. The per-arm kernels are the ones the controllers run, on the arms' blocks
of the group's buffers; the controllers' memories live in the group's memory buffer (views,
re-pointed there when a controller replaces its memory). Whatever the group does not cover
(a controller without the compiled law, a ``dt`` that is not a positive float, a case the
kernels leave to the reference, an error) runs through the controllers' own
:meth:`torque_into`, from the first arm the group did not finish.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from coop.control import _force_motion_compiled as compiled
from coop.control.arm_controller import ArmController
from coop.control.channel import Array
from coop.control.force_motion import ForceMotionController

_INF = math.inf


class ForceMotionGroup:
    """The group's buffers, built for a sequence of controllers and rebuilt when it changes.

    The group holds no controller: each call names the controllers (the closed loop's list),
    and the buffers follow them (a controller replaced, new gains or a new channel rebuild
    them at the next call).
    """

    def __init__(self) -> None:
        self._built: tuple[tuple[ArmController, object], ...] | None = None
        self._usable = False
        self._views: list[Array] = []

    def torques_into(
        self,
        controllers: Sequence[ArmController],
        tau: Array,
        q: Array,
        v: Array,
        lam: Array,
        q_d: Array,
        v_d: Array,
        lam_d: Array,
        contact_jacobian: Array,
        dt: float,
    ) -> None:
        """``controller.torque_into(tau, ...)`` for each controller in order, in fewer calls.

        Args:
            controllers: The arms' controllers of one system (their channels' system).
            tau: The system's torques, shape (nv,); each arm's entries are written.
            q: Measured configuration, shape (nq,).
            v: Measured velocity, shape (nv,) [rad/s, m/s].
            lam: Measured stacked contact multipliers, shape (n_contact_rows,) [N].
            q_d: Desired configuration, shape (nq,).
            v_d: Desired velocity, shape (nv,).
            lam_d: Desired stacked multipliers, shape (n_contact_rows,) [N].
            contact_jacobian: Stacked ``J_Phi`` at ``q``, shape (n_contact_rows, nv).
            dt: Control period [s], > 0.

        Raises:
            ControllerError: As the first controller whose :meth:`torque_into` raises (the
                arms before it have stepped, as in the loop over the controllers).
        """
        done = 0
        if dt.__class__ is float and 0.0 < dt < _INF and self._ready(controllers):
            first = controllers[0]
            arrays = first._system_arrays(  # one conversion and shape check for all arms
                first._channel, q, v, lam, q_d, v_d, lam_d, contact_jacobian
            )
            q, v, lam, q_d, v_d, lam_d, contact_jacobian = arrays
            anchored, elapsed = self._anchored, self._elapsed
            for k, controller in enumerate(controllers):
                memory = controller._memory
                anchored[k] = memory.anchored
                elapsed[k] = memory.elapsed
            layout, constants, memory_buffer = self._layout, self._constants, self._memory
            scratch, tanh = self._scratch, self._tanh
            prepared = compiled.prepare_all(
                *arrays, layout, constants, memory_buffer, scratch, tanh, anchored, elapsed, dt
            )
            np.tanh(tanh, tanh)  # numpy's tanh, as each arm's (elementwise: the same values)
            done = compiled.finish_all(
                lam_d,
                layout,
                constants,
                memory_buffer,
                scratch,
                tanh,
                self._smooth,
                dt,
                self._out,
                tau,
                prepared,
            )
            for controller in controllers[:done]:
                memory = controller._memory
                memory.elapsed = (memory.elapsed if memory.anchored else 0.0) + dt
                memory.anchored = True
        for controller in controllers[done:]:
            controller.torque_into(tau, q, v, lam, q_d, v_d, lam_d, contact_jacobian, dt)

    def _ready(self, controllers: Sequence[ArmController]) -> bool:
        """Whether the group's kernels serve ``controllers``; the buffers (re)built if needed."""
        built = self._built
        if built is None or len(built) != len(controllers):
            return self._build(controllers)
        views = self._views
        for k, controller in enumerate(controllers):
            pair = built[k]
            if controller is not pair[0] or controller._compiled is not pair[1]:
                return self._build(controllers)
            if self._usable and controller._memory.buffer is not views[k]:
                controller._memory.rebind(views[k])  # reset() or set_state() replaced it
        return self._usable

    def _build(self, controllers: Sequence[ArmController]) -> bool:
        """The concatenated buffers and the layout for ``controllers``; whether they apply.

        They apply when every controller is a :class:`ForceMotionController` with the
        compiled law and all share the system's shapes (their channels' system).
        """
        self._built = tuple((c, getattr(c, "_compiled", None)) for c in controllers)
        workspaces = [ws for _, ws in self._built]
        self._usable = (
            bool(controllers)
            and all(
                isinstance(c, ForceMotionController) and ws is not None for c, ws in self._built
            )
            and len({c._system_shapes for c in controllers}) == 1
        )
        if not self._usable:
            return False
        memories = [c._memory.buffer for c in controllers]
        blocks = [
            (ws.constants, memory, ws.scratch, ws.tanh, ws.out)
            for ws, memory in zip(workspaces, memories, strict=True)
        ]
        starts = np.zeros((len(controllers), 5), dtype=np.int64)
        ends = np.zeros_like(starts)
        for column in range(5):
            sizes = np.array([block[column].size for block in blocks], dtype=np.int64)
            ends[:, column] = np.cumsum(sizes)
            starts[:, column] = ends[:, column] - sizes
        layout = np.empty((len(controllers), 16), dtype=np.int64)
        layout[:, :6] = [ws.index for ws in workspaces]
        layout[:, 6::2] = starts
        layout[:, 7::2] = ends
        self._layout = layout
        self._constants = np.concatenate([ws.constants for ws in workspaces])
        self._scratch = np.concatenate([ws.scratch for ws in workspaces])  # with rho I
        self._tanh = np.zeros(int(ends[-1, 3]))
        self._out = np.zeros(int(ends[-1, 4]))
        self._memory = np.concatenate(memories)
        self._views = [
            self._memory[int(a) : int(b)] for a, b in zip(starts[:, 1], ends[:, 1], strict=True)
        ]
        for controller, view in zip(controllers, self._views, strict=True):
            controller._memory.rebind(view)
        self._smooth = np.array([ws.smooth for ws in workspaces], dtype=bool)
        self._anchored = np.zeros(len(controllers), dtype=bool)
        self._elapsed = np.zeros(len(controllers))
        return True
