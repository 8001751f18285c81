r"""Grasp-force optimisation: contact forces inside friction cones that balance the object.

At a state, the desired contact forces :math:`\lambda` (the project's rows: the rows of
:math:`J_\Phi`, docs/architecture.md) solve

.. math::

   \min_\lambda\; \tfrac12 \|\lambda - \lambda_{prev}\|^2 + \tfrac{\rho}{2} \|\lambda\|^2
   \quad\text{s.t.}\quad G \lambda = w,\qquad
   f_{n,c} \ge f_{min},\qquad \|f_{t,c}\| \le \mu_d f_{n,c}\quad \text{(every contact } c),

with the grasp matrix :math:`G = J_\Phi[:, object]^T` (:func:`coop.grasp_matrix`) and the
wrench the contacts must supply, :math:`w = M_o a_o + h_o(q, v)` (the object's rows of
pinocchio's RNEA: gravity, the velocity terms, and the inertial wrench of the commanded
object acceleration :math:`a_o` when one is given; the object is unactuated, so
:math:`M \ddot q + h = \tau + J_\Phi^T \lambda` leaves exactly this on its rows). Without a
previous solution the objective is the smallest forces (:math:`\lambda_{prev} = 0`); with one,
the reference moves as little as the balance and the cones require, so a squeeze once found
is kept along the motion rather than recomputed.

Each contact's force on the tip, world frame, is linear in its rows: :math:`f_c = F_c
\lambda_c` (point: :math:`F_c = I`; frictionless: the normal; rigid: :math:`R_a
[J_{\log_6}^T]_{lin}`), with normal part :math:`f_{n,c} = n_w^T f_c` (> 0 compression) and
tangential part :math:`f_{t,c}` in the surface's plane.

The cone. ``cone="pyramid"`` (the default, a QP for ``qpsolvers``' ``daqp``): the regular
polygon of ``edges`` sides *inscribed* in the circle of radius :math:`\mu_d f_n` (facet
constraints :math:`a_j^T f_t \le \mu_d \cos(\pi/N) f_n`), so that a force inside the pyramid
is inside the Coulomb cone of :math:`\mu_d` (conservative by at most
:math:`1 - \cos(\pi/N)`: 7.6 % for the default 8 edges). ``cone="soc"``: the exact second-order
cone (clarabel). The design coefficient :math:`\mu_d` is below the surface's real
:math:`\mu`: the margin :math:`(\mu - \mu_d) f_n` is what the controller's force errors may use.

A rigid grasp (a ``weld``) transmits any wrench; here its cone is that of the grasp's contact
force: the pads press with :math:`f_n \ge f_{min}` along the face normal and the tangential
force stays within :math:`\mu_d f_n`, as a friction grip's would; its moment is left free (a
weld holds it, and the objective keeps it small). A frictionless contact has no tangential
force: only :math:`f_n \ge f_{min}` applies.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import numpy.typing as npt
import pinocchio as pin

import hqp
from coop.exceptions import ContactForceError
from coop.model.contact_forces import grasp_matrix
from coop.model.grasp_cones import (
    CONE_MODELS,
    ConeModel,
    ContactForceMaps,
    GraspForceSettings,
    InfeasibleGraspError,
    contact_force_maps,
    solve_pyramid,
    solve_soc,
)
from coop.model.system import CooperativeSystem

__all__ = [
    "CONE_MODELS",
    "ConeModel",
    "ContactForceMaps",
    "GraspForceOptimizer",
    "GraspForceSettings",
    "GraspForces",
    "InfeasibleGraspError",
    "contact_force_maps",
    "object_wrench",
    "optimize_grasp_forces",
]

Array = npt.NDArray[np.float64]


class GraspForces(NamedTuple):
    """The optimised contact forces at one state.

    Attributes:
        lam: Desired contact forces, the project's rows, shape (n_contact_rows,) [N, N m].
        normal_force: Each contact's normal force [N], shape (n_contacts,).
        tangential_force: Each contact's tangential force magnitude [N], shape (n_contacts,).
        cone_margin: ``mu_design * f_n - |f_t|`` per contact [N], shape (n_contacts,).
        wrench: The wrench ``w`` balanced, object LOCAL frame [N, N m], shape (6,).
        residual: ``|G lam - w|_inf`` [N, N m].
        normal_map: ``N`` at the state: ``N @ lam`` are the normal forces [N], shape
            (n_contacts, n_contact_rows) (:func:`coop.normal_force_matrix`'s map).
    """

    lam: Array
    normal_force: Array
    tangential_force: Array
    cone_margin: Array
    wrench: Array
    residual: float
    normal_map: Array



def object_wrench(
    system: CooperativeSystem,
    configuration: hqp.Configuration,
    object_acceleration: npt.ArrayLike | None = None,
    data: pin.Data | None = None,
    velocity: npt.ArrayLike | None = None,
) -> Array:
    r"""The wrench the contacts must apply to the object: :math:`M_o a_o + h_o(q, v)`.

    Args:
        system: A system with an object.
        configuration: Its configuration (its velocity, if any, gives the velocity terms).
        object_acceleration: The object's commanded acceleration, pinocchio's free-flyer
            convention (LOCAL ``[a; alpha]``), shape (6,) [m/s^2, rad/s^2]; zero if ``None``.
        data: Scratch data of ``system.model`` (created if ``None``).
        velocity: The system's velocity for the velocity terms, shape (nv,); the
            configuration's (or rest) if ``None``.

    Returns:
        ``w``, object LOCAL frame ``[force; torque]`` [N, N m], shape (6,).

    Raises:
        ContactForceError: ``object_acceleration`` not 6 finite values, or ``velocity`` not
            nv finite values.
        SystemDefinitionError: The system has no object.
    """
    object_v = system.object_v
    model = system.model
    scratch = model.createData() if data is None else data
    if velocity is not None:
        v = np.asarray(velocity, dtype=float)
        if v.shape != (model.nv,) or not np.isfinite(v).all():
            raise ContactForceError(
                f"object_wrench: velocity must be {model.nv} finite values, got shape {v.shape}"
            )
    else:
        v = np.zeros(model.nv) if configuration.v is None else configuration.v
    a = np.zeros(model.nv)
    if object_acceleration is not None:
        acceleration = np.asarray(object_acceleration, dtype=float)
        if acceleration.shape != (6,) or not np.isfinite(acceleration).all():
            raise ContactForceError(
                "object_wrench: object_acceleration must be 6 finite values [m/s^2, rad/s^2], "
                f"got shape {acceleration.shape}"
            )
        a[object_v] = acceleration
    # The object is its own subtree: its rows of the RNEA depend on its own motion only.
    return pin.rnea(model, scratch, configuration.q, v, a)[object_v].copy()


def optimize_grasp_forces(
    system: CooperativeSystem,
    configuration: hqp.Configuration,
    settings: GraspForceSettings | None = None,
    *,
    previous: npt.ArrayLike | None = None,
    object_acceleration: npt.ArrayLike | None = None,
    contact_jacobian: npt.ArrayLike | None = None,
    data: pin.Data | None = None,
    velocity: npt.ArrayLike | None = None,
) -> GraspForces:
    """Contact forces that balance the object inside the friction cones (module docstring).

    Args:
        system: A system with an object.
        configuration: Its configuration, updated (with a velocity for the velocity terms).
        settings: The design; :class:`GraspForceSettings` defaults if ``None``.
        previous: The previous solution, shape (n_contact_rows,), or ``None``.
        object_acceleration: The commanded object acceleration (see :func:`object_wrench`).
        contact_jacobian: ``J_Phi`` at ``configuration`` if the caller has it.
        data: Scratch data of ``system.model`` (created if ``None``).
        velocity: The velocity of the velocity terms (see :func:`object_wrench`).

    Returns:
        The :class:`GraspForces`.

    Raises:
        InfeasibleGraspError: No forces satisfy the balance and the cones; names the contact
            whose cone binds and the cone.
        ContactForceError: Bad ``previous`` or ``object_acceleration``.
    """
    settings = GraspForceSettings() if settings is None else settings
    rows = system.n_contact_rows
    jacobian = None if contact_jacobian is None else np.asarray(contact_jacobian, dtype=float)
    grasp = grasp_matrix(system, configuration, jacobian)
    wrench = object_wrench(system, configuration, object_acceleration, data, velocity)
    maps = contact_force_maps(system, configuration)
    target = np.zeros(rows)
    if previous is not None:
        target = np.asarray(previous, dtype=float)
        if target.shape != (rows,) or not np.isfinite(target).all():
            raise ContactForceError(
                f"optimize_grasp_forces: previous must be finite of shape ({rows},), got "
                f"{target.shape}"
            )
    if settings.cone == "pyramid":
        lam = solve_pyramid(system, grasp, wrench, maps, target, settings)
    else:
        lam = solve_soc(system, grasp, wrench, maps, target, settings)
    return _result(lam, grasp, wrench, maps, settings)


class GraspForceOptimizer:
    """:func:`optimize_grasp_forces` that remembers its previous solution.

    Attributes:
        system: The system.
        settings: The design.
        previous: The last solution, or ``None`` (after :meth:`reset`).
    """

    system: CooperativeSystem
    settings: GraspForceSettings
    previous: Array | None

    def __init__(
        self,
        system: CooperativeSystem,
        settings: GraspForceSettings | None = None,
        *,
        friction_coefficient: float | None = None,
    ) -> None:
        """Create the optimiser.

        Args:
            system: A system with an object.
            settings: The design; defaults if ``None``.
            friction_coefficient: The surfaces' real ``mu``, if known: ``mu_design`` must be
                below it.

        Raises:
            ContactForceError: ``mu_design >= friction_coefficient``, or a bad coefficient.
            SystemDefinitionError: The system has no object.
        """
        system.object_v  # noqa: B018 - raises for a system without an object
        self.system = system
        self.settings = GraspForceSettings() if settings is None else settings
        if friction_coefficient is not None:
            self.settings.check_against(friction_coefficient)
        self.previous = None
        self._data = system.model.createData()

    def reset(self) -> None:
        """Forget the previous solution (the next one is the smallest forces)."""
        self.previous = None

    def compute(
        self,
        configuration: hqp.Configuration,
        *,
        object_acceleration: npt.ArrayLike | None = None,
        contact_jacobian: npt.ArrayLike | None = None,
        velocity: npt.ArrayLike | None = None,
    ) -> GraspForces:
        """The forces at ``configuration``, as close as possible to the previous ones.

        Args:
            configuration: The system's configuration, updated.
            object_acceleration: The commanded object acceleration, shape (6,), or ``None``.
            contact_jacobian: ``J_Phi`` there, if the caller has it.
            velocity: The velocity of the velocity terms (see :func:`object_wrench`).

        Returns:
            The :class:`GraspForces` (remembered for the next call).

        Raises:
            InfeasibleGraspError: See :func:`optimize_grasp_forces`.
        """
        result = optimize_grasp_forces(
            self.system,
            configuration,
            self.settings,
            previous=self.previous,
            object_acceleration=object_acceleration,
            contact_jacobian=contact_jacobian,
            data=self._data,
            velocity=velocity,
        )
        self.previous = result.lam
        return result


def _result(
    lam: Array, grasp: Array, wrench: Array, maps: ContactForceMaps,
    settings: GraspForceSettings,
) -> GraspForces:
    normal = maps.normal @ lam
    tangential = np.linalg.norm(maps.tangent @ lam, axis=1)
    margin = settings.mu_design * normal - tangential
    residual = float(np.abs(grasp @ lam - wrench).max())
    normal_map = maps.normal
    for array in (lam, normal, tangential, margin, wrench, normal_map):
        array.setflags(write=False)
    return GraspForces(lam, normal, tangential, margin, wrench, residual, normal_map)

