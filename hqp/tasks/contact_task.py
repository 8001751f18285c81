r"""Contact between an arm tip (frame ``a``) and a surface point (frame ``b``).

Frame ``b`` sits at the contact point on the object (or on a wall, attached to
the universe) and ``normal`` is the outward surface normal in frame ``b``. The
contact function :math:`\Phi(q)` of the paper (Eq. 5) depends on the kind
(docs/architecture.md, "Contacts"):

==============  ====  =====================================================
kind            rows  :math:`\Phi(q)`
==============  ====  =====================================================
``frictionless``  1   :math:`n_w \cdot (p_a - p_b)`, :math:`n_w = R_b n`
``point``         3   :math:`p_a - p_b` in the world frame
``rigid``         6   :math:`\log_6({}^oM_b^{-1}\, {}^oM_a)` in frame ``a``
==============  ====  =====================================================

The task gives :math:`\Phi`, its exact Jacobian :math:`J_\Phi` (Eq. 6), the
rows :math:`J_\Phi \dot q = -k \Phi`, the drift :math:`\dot J_\Phi \dot q`
(so that :math:`\ddot\Phi = J_\Phi \ddot q + \dot J_\Phi \dot q`, Eq. 10), the
projector :math:`P_\Phi = I - J_\Phi^+ J_\Phi` (Eq. 7) and the normal force
of a multiplier :math:`\lambda` in :math:`M \ddot q + h = \tau + J_\Phi^T
\lambda`: positive is compression, negative tension (pulling).
"""

from __future__ import annotations

from typing import Literal, get_args

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from hqp import _checks
from hqp.configuration import Configuration
from hqp.exceptions import TaskDefinitionError
from hqp.tasks.task import EqualityTask

Array = npt.NDArray[np.float64]

ContactKind = Literal["frictionless", "point", "rigid"]
"""The three contact models."""

CONTACT_ROWS: dict[str, int] = {"frictionless": 1, "point": 3, "rigid": 6}
"""Number of rows of each contact kind."""

_LOCAL = pin.ReferenceFrame.LOCAL
_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED

# compute_error, compute_error_and_jacobian and compute_drift run for every contact at
# every dynamics step (Eq. 12): they read data.oMf and pinocchio's frame Jacobians in place
# and inline the model check, as the drift reads the frame velocities. Through
# Configuration's getters and _check_model the step took 29k more instructions (5%, callgrind).

# Step [rad or m] of the central difference of Jlog6 along the relative motion
# in the rigid drift: the cube root of machine epsilon balances truncation
# (h^2) and round-off (eps / h) errors.
_JLOG6_STEP = 6e-6


class ContactTask(EqualityTask):
    """Keep frame ``a`` in contact with frame ``b``: ``J_Phi qdot = -gain * Phi``.

    Attributes:
        frame_a: Name of the arm-tip frame.
        frame_b: Name of the frame at the contact point on the surface.
        frame_a_id: Index of ``frame_a``.
        frame_b_id: Index of ``frame_b``.
        kind: ``"frictionless"``, ``"point"`` or ``"rigid"``.
        normal: Unit outward surface normal in frame ``b``, shape (3,).
        gain: Decay rate of ``Phi`` [1/s].
    """

    frame_a: str
    frame_b: str
    frame_a_id: int
    frame_b_id: int
    kind: ContactKind
    normal: Array

    def __init__(
        self,
        model: pin.Model,
        frame_a: str,
        frame_b: str,
        kind: ContactKind = "frictionless",
        normal: npt.ArrayLike = (0.0, 0.0, 1.0),
        gain: float = 1.0,
        name: str | None = None,
    ) -> None:
        """Create the contact.

        Args:
            model: The pinocchio model holding both frames.
            frame_a: Arm-tip frame.
            frame_b: Frame at the contact point, on the object or the universe.
            kind: ``"frictionless"`` (1 row), ``"point"`` (3) or ``"rigid"`` (6).
            normal: Outward surface normal in frame ``b``, shape (3,); it is
                normalised.
            gain: Decay rate of ``Phi`` [1/s], > 0.
            name: Name of the rows; ``"contact:<frame_a>-<frame_b>"`` if ``None``.

        Raises:
            TaskDefinitionError: Unknown frame or kind, the same frame twice, a
                normal that is not a finite non-zero 3-vector, or a
                non-positive gain.
        """
        super().__init__(f"contact:{frame_a}-{frame_b}" if name is None else name, gain)
        if kind not in CONTACT_ROWS:
            raise TaskDefinitionError(
                f"{self._label}: kind={kind!r} is not one of {list(get_args(ContactKind))}"
            )
        self._bind_model(model)
        self.frame_a, self.frame_b, self.kind = frame_a, frame_b, kind
        self.frame_a_id = _checks.frame_id(model, frame_a, f"{self._label}: frame_a")
        self.frame_b_id = _checks.frame_id(model, frame_b, f"{self._label}: frame_b")
        if self.frame_a_id == self.frame_b_id:
            raise TaskDefinitionError(f"{self._label}: frame_a and frame_b are both {frame_a!r}")
        self.normal = self._unit_normal(normal)

    def _unit_normal(self, normal: npt.ArrayLike) -> Array:
        """``normal`` scaled to unit length, read-only."""
        normal_array = _checks.float_array(normal, f"{self._label}: normal", TaskDefinitionError)
        if normal_array.shape != (3,) or not np.isfinite(normal_array).all():
            raise TaskDefinitionError(
                f"{self._label}: normal must be a finite vector of shape (3,), got {normal!r}"
            )
        norm = float(np.linalg.norm(normal_array))
        if norm < 1e-12:
            raise TaskDefinitionError(f"{self._label}: normal must be non-zero, got {normal!r}")
        unit = normal_array / norm
        unit.setflags(write=False)
        return unit

    @property
    def dim(self) -> int:
        """Number of rows of ``Phi``: 1, 3 or 6."""
        return CONTACT_ROWS[self.kind]

    def compute_normal_in_world(self, configuration: Configuration) -> Array:
        """Outward normal in the world frame, ``R_b n``.

        Args:
            configuration: The updated robot configuration.

        Returns:
            The unit normal, shape (3,).
        """
        self._check_model(configuration)
        return configuration.get_transform_frame_to_world(self.frame_b_id).rotation @ self.normal

    def compute_error(self, configuration: Configuration) -> Array:
        """``Phi(q)`` [m, rad] (see the module docstring).

        Args:
            configuration: The updated robot configuration.

        Returns:
            ``Phi``, shape (dim,).
        """
        if configuration.model is not self._accepted_model:  # _check_model, inlined
            self._accept_model(configuration.model)
        placements = configuration.data.oMf
        oMa, oMb = placements[self.frame_a_id], placements[self.frame_b_id]
        if self.kind == "rigid":
            return pin.log6(oMb.actInv(oMa)).vector
        offset = oMa.translation - oMb.translation
        if self.kind == "point":
            return offset
        return np.array([(oMb.rotation @ self.normal) @ offset])

    def compute_jacobian(self, configuration: Configuration) -> Array:
        r"""``J_Phi = dPhi/dq``, exact, including the rotation of the normal.

        frictionless: :math:`n_w^T (J_a - J_b)_{lin} + (n_w \times (p_a - p_b))^T
        J_{b,ang}`; point: :math:`(J_a - J_b)_{lin}` (world-aligned);
        rigid: :math:`J_{\log_6}({}^bM_a)\,(J_a - {}^aX_b J_b)` (LOCAL).

        Args:
            configuration: The updated robot configuration.

        Returns:
            ``J_Phi``, shape (dim, nv).
        """
        return self.compute_error_and_jacobian(configuration)[1]

    def compute_error_and_jacobian(self, configuration: Configuration) -> tuple[Array, Array]:
        """``Phi(q)`` and ``J_Phi`` in one pass over the frames.

        The same values as :meth:`compute_error` and :meth:`compute_jacobian`,
        without reading the frame placements twice.

        Args:
            configuration: The updated robot configuration.

        Returns:
            ``(Phi, J_Phi)``: shapes (dim,) [m, rad] and (dim, nv).
        """
        if configuration.model is not self._accepted_model:  # _check_model, inlined
            self._accept_model(configuration.model)
        model, data = configuration.model, configuration.data
        fa, fb = self.frame_a_id, self.frame_b_id
        oMa, oMb = data.oMf[fa], data.oMf[fb]
        if self.kind == "rigid":
            bMa = oMb.actInv(oMa)
            jacobian_a = pin.getFrameJacobian(model, data, fa, _LOCAL)
            jacobian_b = pin.getFrameJacobian(model, data, fb, _LOCAL)
            relative = jacobian_a - bMa.inverse().action @ jacobian_b
            return pin.log6(bMa).vector, pin.Jlog6(bMa) @ relative
        jacobian_a = pin.getFrameJacobian(model, data, fa, _LWA)
        jacobian_b = pin.getFrameJacobian(model, data, fb, _LWA)
        linear = jacobian_a[:3] - jacobian_b[:3]
        offset = oMa.translation - oMb.translation
        if self.kind == "point":
            return offset, linear
        normal_world = oMb.rotation @ self.normal
        row = normal_world @ linear + _cross(normal_world, offset) @ jacobian_b[3:]
        return np.array([normal_world @ offset]), row.reshape(1, -1)

    def write_rows(self, configuration: Configuration, A: Array, b: Array) -> None:
        """The rows of :meth:`compute_rows` written in place: the products straight into them.

        The operations of :meth:`compute_error_and_jacobian`, in its order, with the
        last of each written into ``A`` and ``b`` (the same numbers, bit for bit,
        without the intermediate arrays and their copies).

        Args:
            configuration: The updated robot configuration.
            A: Where ``J_Phi`` goes, shape (dim, nv).
            b: Where ``-gain * Phi`` goes, shape (dim,).

        Raises:
            ConfigurationError: The configuration is of another model.
        """
        if configuration.model is not self._accepted_model:  # _check_model, inlined
            self._accept_model(configuration.model)
        model, data = configuration.model, configuration.data
        fa, fb = self.frame_a_id, self.frame_b_id
        oMa, oMb = data.oMf[fa], data.oMf[fb]
        if self.kind == "rigid":
            bMa = oMb.actInv(oMa)
            jacobian_a = pin.getFrameJacobian(model, data, fa, _LOCAL)
            jacobian_b = pin.getFrameJacobian(model, data, fb, _LOCAL)
            relative = jacobian_a - bMa.inverse().action @ jacobian_b
            np.multiply(pin.log6(bMa).vector, -self.gain, out=b)
            np.matmul(pin.Jlog6(bMa), relative, out=A)
            return
        jacobian_a = pin.getFrameJacobian(model, data, fa, _LWA)
        jacobian_b = pin.getFrameJacobian(model, data, fb, _LWA)
        if self.kind == "point":
            np.subtract(jacobian_a[:3], jacobian_b[:3], out=A)
            np.subtract(oMa.translation, oMb.translation, out=b)
            b *= -self.gain
            return
        super().write_rows(configuration, A, b)

    def compute_drift(self, configuration: Configuration) -> Array:
        r"""``Jdot_Phi qdot``, the acceleration of ``Phi`` at ``qddot = 0``.

        Built from pinocchio's frame velocities and accelerations at
        ``qddot = 0``; for the rigid kind the rate of :math:`J_{\log_6}` along
        the relative motion is a central difference of pinocchio's ``Jlog6``
        (about 1e-10 relative accuracy), as pinocchio has no closed form of it.

        Args:
            configuration: A configuration updated with a velocity,
                ``configuration.update(q, v)``.

        Returns:
            The drift, shape (dim,), so that ``Phi_ddot = J_Phi qddot + drift``.

        Raises:
            ConfigurationError: The configuration has no velocity.
        """
        if configuration.model is not self._accepted_model:  # _check_model, inlined
            self._accept_model(configuration.model)
        if configuration.v is None:  # the message is built only when it is raised
            configuration.require_velocity(f"{self._label}.compute_drift")
        model, data = configuration.model, configuration.data
        fa, fb = self.frame_a_id, self.frame_b_id
        if self.kind == "rigid":
            oMa, oMb = data.oMf[fa], data.oMf[fb]
            bMa = oMb.actInv(oMa)
            aMb = bMa.inverse()
            velocity_a = pin.getFrameVelocity(model, data, fa, _LOCAL)
            velocity_b_in_a = aMb.act(pin.getFrameVelocity(model, data, fb, _LOCAL))
            acceleration_a = pin.getFrameAcceleration(model, data, fa, _LOCAL)
            acceleration_b_in_a = aMb.act(pin.getFrameAcceleration(model, data, fb, _LOCAL))
            # Body velocity of a relative to b, in a, and its rate at qddot = 0.
            relative = (velocity_a - velocity_b_in_a).vector
            relative_rate = (
                acceleration_a - acceleration_b_in_a + velocity_a.cross(velocity_b_in_a)
            ).vector
            drift = pin.Jlog6(bMa) @ relative_rate
            speed = float(np.linalg.norm(relative))
            if speed > 0.0:
                h = _JLOG6_STEP / speed
                step = pin.exp6(pin.Motion(h * relative))
                jlog_rate = (pin.Jlog6(bMa * step) - pin.Jlog6(bMa * step.inverse())) / (2 * h)
                drift = drift + jlog_rate @ relative
            return drift
        acceleration_a = pin.getFrameClassicalAcceleration(model, data, fa, _LWA).linear
        acceleration_b = pin.getFrameClassicalAcceleration(model, data, fb, _LWA).linear
        if self.kind == "point":
            return acceleration_a - acceleration_b
        oMa, oMb = data.oMf[fa], data.oMf[fb]
        velocity_a = pin.getFrameVelocity(model, data, fa, _LWA)
        velocity_b = pin.getFrameVelocity(model, data, fb, _LWA)
        # Spatial and classical angular accelerations coincide.
        angular_acceleration_b = pin.getFrameAcceleration(model, data, fb, _LWA).angular
        omega_b = velocity_b.angular
        normal_world = oMb.rotation @ self.normal
        normal_rate = _cross(omega_b, normal_world)
        normal_acceleration = _cross(angular_acceleration_b, normal_world) + _cross(
            omega_b, normal_rate
        )
        offset = oMa.translation - oMb.translation
        offset_rate = velocity_a.linear - velocity_b.linear
        value = (
            normal_world @ (acceleration_a - acceleration_b)
            + 2.0 * normal_rate @ offset_rate
            + normal_acceleration @ offset
        )
        return np.array([value])

    def compute_projector(self, configuration: Configuration, rcond: float = 1e-12) -> Array:
        """Null-space projector ``P_Phi = I - J_Phi^+ J_Phi`` (paper Eq. 7).

        Args:
            configuration: The updated robot configuration.
            rcond: Relative cut-off of small singular values in the
                pseudo-inverse.

        Returns:
            ``P_Phi``, shape (nv, nv): ``J_Phi P_Phi = 0``.
        """
        jacobian = self.compute_jacobian(configuration)
        return np.eye(jacobian.shape[1]) - np.linalg.pinv(jacobian, rcond=rcond) @ jacobian

    def compute_normal_force(self, configuration: Configuration, lam: npt.ArrayLike) -> float:
        r"""Normal force on the tip of the multiplier ``lam`` of this contact.

        ``lam`` are this contact's rows of :math:`\lambda` in
        :math:`M \ddot q + h = \tau + J_\Phi^T \lambda`. The force on the tip is
        :math:`\lambda n_w` (frictionless), :math:`\lambda` (point, world) or
        :math:`R_a [J_{\log_6}^T \lambda]_{lin}` (rigid); its component along
        the outward normal :math:`n_w` is returned.

        Args:
            configuration: The updated robot configuration.
            lam: The contact's multipliers, shape (dim,) [N, N m].

        Returns:
            The normal force [N]: > 0 the object pushes the tip out
            (compression), < 0 the contact pulls (tension).

        Raises:
            TaskDefinitionError: ``lam`` does not have shape (dim,) or is not finite.
        """
        lam_array = np.atleast_1d(
            _checks.float_array(lam, f"{self._label}: lam", TaskDefinitionError)
        )
        if lam_array.shape != (self.dim,) or not np.isfinite(lam_array).all():
            raise TaskDefinitionError(
                f"{self._label}: lam must be a finite vector of shape "
                f"({self.dim},) for a {self.kind} contact, got {np.shape(lam)}"
            )
        return float(self.compute_normal_force_row(configuration) @ lam_array)

    def compute_normal_force_row(self, configuration: Configuration) -> Array:
        """The linear map of :meth:`compute_normal_force`: ``row @ lam`` [N].

        Args:
            configuration: The updated robot configuration.

        Returns:
            ``row``, shape (dim,).
        """
        self._check_model(configuration)
        if self.kind == "frictionless":
            return np.ones(1)
        normal_world = self.compute_normal_in_world(configuration)
        if self.kind == "point":
            return normal_world
        # n_w . R_a [Jlog6^T lam]_lin = (Jlog6 [R_a^T n_w; 0]) . lam
        oMa = configuration.get_transform_frame_to_world(self.frame_a_id)
        oMb = configuration.get_transform_frame_to_world(self.frame_b_id)
        direction = np.zeros(6)
        direction[:3] = oMa.rotation.T @ normal_world
        return pin.Jlog6(oMb.actInv(oMa)) @ direction


def _cross(a: Array, b: Array) -> Array:
    """Cross product of two 3-vectors (np.cross costs about 15 us of overhead)."""
    a0, a1, a2 = a.tolist()
    b0, b1, b2 = b.tolist()
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])
