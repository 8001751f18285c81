r"""Tilt rows: a sphere tip keeps its orientation about the face's tangents.

A ``"point"`` contact (3 rows, :math:`p_a - p_b`) leaves the tip's orientation free, and the
lower levels use that freedom: along three_pa10's plan the probes turn 1.2 rad against the box
faces. A real tip is not a point. MuJoCo's tip is a sphere of radius :math:`r` that touches
the face at the tip point in ``q0`` (:mod:`coop.dynamics.mujoco.mjcf`). When it turns by
:math:`\theta` about a tangent of the face, the sphere rolls: the contact point moves
:math:`r\theta` over the face, and the tip point leaves the face by
:math:`r (1 - \cos\theta)`. Measured on the frictional MuJoCo plant, three_pa10's converged
run moved the contact points 11.1 mm (tip points 2.2 mm) with only 0.16 mm of true slip. The
contact was not where the plan and the force reference put it, and the side contacts reached
the edge of their cone (``|f_t| / f_n = 0.80``).

Two model changes would each keep the contact where the plan puts it. Modelling the contact
at the sphere's centre keeps the orientation free, but a sticking contact cannot turn about
a fixed centre: a turn of :math:`\theta` would then have to slip by :math:`r\theta`. The
model chosen here is the one a sticking sphere satisfies. For every sphere tip (a
``"point"`` or ``"frictionless"`` contact on a frictional plant) the contact level also
holds the two components, along the face's tangents, of the tip's rotation relative to the
object since ``q0``. Spin about the face normal stays free: it turns the sphere about the
axis through its contact point, so that point does not move (and the contact has no
torsional friction, MuJoCo ``condim`` 3). With the tilt held, three_pa10's run moves the
contact points 0.11 mm. The contacts stay inside their cones with 1.6 N of margin
(``|f_t| / f_n`` at most 0.72), and the run still converges.

The rows are kinematic. A sphere transmits no moment, so the contact's force rows stay its 3
(``lambda`` and the plant are unchanged). The controllers get only those force rows, so the
tilt is in their motion part: it is held by position control about the plan
(:class:`coop.ForceMotionController`, :math:`P = I - J^+ J` with :math:`J` the force rows).

Error, in the reference frame :math:`R_{ref} = R_b R_{ba,0}` (the tip's orientation at
``q0`` carried along by the object, :math:`R_{ba,0} = R_b^T R_a` at ``q0``):
:math:`e = T\, \log_3(R_{ref}^T R_a)` with :math:`T` (2 x 3) the face's tangents in that
frame. Jacobian:
:math:`J = T\, J_{\log_3}(E)\, (J_{a,\omega} - E^T R_{ba,0}^T J_{b,\omega})` with
:math:`E = R_{ref}^T R_a` and the angular rows of both frames' LOCAL Jacobians (checked by
finite differences on the manifold).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import pinocchio as pin

import hqp
from coop.model.system import ContactInfo, CooperativeSystem

Array = npt.NDArray[np.float64]

_LOCAL = pin.ReferenceFrame.LOCAL

SPHERE_TIP_KINDS = ("point", "frictionless")
"""The contact kinds a frictional plant models as sphere tips (rigid grasps are welds)."""


class TipTiltTask(hqp.EqualityTask):
    """Hold a tip's rotation about its face's two tangents: ``J qdot = -gain e`` (2 rows).

    Attributes:
        contact: The contact whose tip it holds.
        reference: ``R_ba,0``, the tip's orientation in the contact frame at ``q0``, (3, 3).
        tangents: The face's two tangents in the reference frame, shape (2, 3).
    """

    def __init__(
        self,
        system: CooperativeSystem,
        contact: ContactInfo,
        q0: npt.ArrayLike,
        gain: float,
    ) -> None:
        """The tilt rows of ``contact``, relative to its orientation at ``q0``.

        Args:
            system: The system.
            contact: A sphere-tip contact (``"point"`` or ``"frictionless"``).
            q0: The configuration whose tilt is held, shape (nq,).
            gain: Decay rate of the tilt error [1/s], > 0.
        """
        super().__init__(f"{contact.name}/tilt", gain)
        self.contact = contact
        self.model = system.model
        task = contact.task
        self._frame_a, self._frame_b = task.frame_a_id, task.frame_b_id
        data = self.model.createData()
        pin.framesForwardKinematics(self.model, data, np.asarray(q0, dtype=float))
        reference = data.oMf[self._frame_b].rotation.T @ data.oMf[self._frame_a].rotation
        self.reference = reference
        self.tangents = _tangents(reference.T @ task.normal)
        for array in (self.reference, self.tangents):
            array.setflags(write=False)

    def _relative(self, configuration: hqp.Configuration) -> Array:
        """``E = R_ref^T R_a``."""
        oMf = configuration.data.oMf
        return (oMf[self._frame_b].rotation @ self.reference).T @ oMf[self._frame_a].rotation

    def compute_error(self, configuration: hqp.Configuration) -> Array:
        """The tilt since ``q0`` about the face's tangents [rad], shape (2,)."""
        return self.tangents @ pin.log3(self._relative(configuration))

    def compute_jacobian(self, configuration: hqp.Configuration) -> Array:
        """The error's Jacobian on the manifold, shape (2, nv)."""
        relative = self._relative(configuration)
        model, data = self.model, configuration.data
        tip = pin.getFrameJacobian(model, data, self._frame_a, _LOCAL)[3:]
        surface = pin.getFrameJacobian(model, data, self._frame_b, _LOCAL)[3:]
        rate = tip - relative.T @ (self.reference.T @ surface)
        return self.tangents @ pin.Jlog3(relative) @ rate


def tilt_tasks(
    system: CooperativeSystem, q0: npt.ArrayLike, gain: float
) -> tuple[TipTiltTask, ...]:
    """The tilt rows of every sphere-tip contact of ``system``, held at ``q0``.

    Args:
        system: The system.
        q0: The configuration whose tilts are held, shape (nq,).
        gain: Decay rate of the tilt errors [1/s].

    Returns:
        One :class:`TipTiltTask` per ``"point"`` or ``"frictionless"`` contact, in the
        system's order.
    """
    return tuple(
        TipTiltTask(system, contact, q0, gain)
        for contact in system.contacts
        if contact.kind in SPHERE_TIP_KINDS
    )


def _tangents(normal: Array) -> Array:
    """Two orthonormal vectors perpendicular to the unit ``normal``, shape (2, 3)."""
    helper = np.eye(3)[int(np.argmin(np.abs(normal)))]
    first = helper - (helper @ normal) * normal
    first /= np.linalg.norm(first)
    second = np.cross(normal, first)
    return np.stack([first, second])
