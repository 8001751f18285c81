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

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np
import numpy.typing as npt
import pinocchio as pin
import qpsolvers
import scipy.sparse as sparse

import hqp
from coop._checks import is_count, is_finite_real, is_positive
from coop.exceptions import ContactForceError
from coop.model.contact_forces import grasp_matrix
from coop.model.system import CooperativeSystem

Array = npt.NDArray[np.float64]

ConeModel = Literal["pyramid", "soc"]
"""The friction cone of :func:`optimize_grasp_forces`: linearised or exact."""

CONE_MODELS: tuple[str, ...] = ("pyramid", "soc")


class InfeasibleGraspError(ContactForceError):
    """No contact forces balance the object inside the friction cones.

    Attributes:
        contact: Name of the contact whose cone is the binding one (the one that needs the
            largest relaxation), or ``None`` when the balance itself is impossible.
        cone: A description of that cone (``"pyramid of 8 edges, mu_design 0.5, f_min 2 N"``).
        shortfall: How much that contact misses its cone by [N] (the relaxation needed).
    """

    def __init__(
        self, message: str, *, contact: str | None, cone: str, shortfall: float
    ) -> None:
        super().__init__(message)
        self.contact = contact
        self.cone = cone
        self.shortfall = shortfall


@dataclass(frozen=True)
class GraspForceSettings:
    """The design of the grasp forces.

    Attributes:
        mu_design: Design friction coefficient [-], > 0, below the surfaces' real ``mu``.
        f_min: Smallest normal force of every contact [N], >= 0.
        f_max: Largest normal force of every contact [N], > ``f_min`` (``inf``: none), e.g.
            what the arms can press with.
        cone: ``"pyramid"`` (QP, default) or ``"soc"`` (exact cone, clarabel).
        edges: Sides of the pyramid, >= 3.
        regularization: ``rho`` [-], >= 0: the weight of the forces' own size against the
            distance to the previous solution.
        solver: The ``qpsolvers`` backend of the pyramid QP.
    """

    mu_design: float = 0.5
    f_min: float = 2.0
    f_max: float = float("inf")
    cone: ConeModel = "pyramid"
    edges: int = 8
    regularization: float = 1e-3
    solver: str = "daqp"

    def __post_init__(self) -> None:
        owner = "GraspForceSettings"
        if not is_positive(self.mu_design):
            raise ContactForceError(f"{owner}: mu_design must be finite and > 0, got "
                                    f"{self.mu_design!r}")
        for name in ("f_min", "regularization"):
            value = getattr(self, name)
            if not (is_finite_real(value) and value >= 0):
                raise ContactForceError(f"{owner}: {name} must be finite and >= 0, got {value!r}")
        if not (isinstance(self.f_max, int | float) and self.f_max > self.f_min):
            raise ContactForceError(
                f"{owner}: f_max must be > f_min = {self.f_min!r} [N] (inf for none), got "
                f"{self.f_max!r}"
            )
        if self.cone not in CONE_MODELS:
            raise ContactForceError(f"{owner}: cone={self.cone!r} is not one of "
                                    f"{list(CONE_MODELS)}")
        if not is_count(self.edges, 3):
            raise ContactForceError(f"{owner}: edges must be an int >= 3, got {self.edges!r}")
        if self.cone == "pyramid" and self.solver not in qpsolvers.available_solvers:
            raise ContactForceError(
                f"{owner}: solver={self.solver!r} is not an installed qpsolvers backend "
                f"{qpsolvers.available_solvers}"
            )

    def check_against(self, friction_coefficient: float) -> None:
        """Require ``mu_design < mu`` of the surfaces.

        Args:
            friction_coefficient: The real ``mu`` [-].

        Raises:
            ContactForceError: ``mu`` not finite and > 0, or ``mu_design >= mu``.
        """
        if not is_positive(friction_coefficient):
            raise ContactForceError(
                f"GraspForceSettings: the friction coefficient must be finite and > 0, got "
                f"{friction_coefficient!r}"
            )
        if self.mu_design >= friction_coefficient:
            raise ContactForceError(
                f"GraspForceSettings: mu_design={self.mu_design} must be below the surfaces' "
                f"friction coefficient mu={friction_coefficient} (the margin is what the "
                "controller's force errors may use)"
            )

    def describe_cone(self) -> str:
        """The cone in words, for messages."""
        shape = f"pyramid of {self.edges} edges" if self.cone == "pyramid" else "exact cone"
        bound = "" if np.isinf(self.f_max) else f", f_max {self.f_max:g} N"
        return f"{shape}, mu_design {self.mu_design:g}, f_min {self.f_min:g} N{bound}"


class GraspForces(NamedTuple):
    """The optimised contact forces at one state.

    Attributes:
        lam: Desired contact forces, the project's rows, shape (n_contact_rows,) [N, N m].
        normal_force: Each contact's normal force [N], shape (n_contacts,).
        tangential_force: Each contact's tangential force magnitude [N], shape (n_contacts,).
        cone_margin: ``mu_design * f_n - |f_t|`` per contact [N], shape (n_contacts,).
        wrench: The wrench ``w`` balanced, object LOCAL frame [N, N m], shape (6,).
        residual: ``|G lam - w|_inf`` [N, N m].
    """

    lam: Array
    normal_force: Array
    tangential_force: Array
    cone_margin: Array
    wrench: Array
    residual: float


class ContactForceMaps(NamedTuple):
    """The linear maps from the stacked rows to each contact's force, at one state.

    Attributes:
        normal: ``N``, shape (n_contacts, r): normal forces ``N @ lam`` [N].
        tangent: ``T``, shape (n_contacts, 2, r): the two tangential components.
    """

    normal: Array
    tangent: Array


def contact_force_maps(
    system: CooperativeSystem, configuration: hqp.Configuration
) -> ContactForceMaps:
    """The normal and tangential force of each contact as linear maps of ``lambda``.

    Args:
        system: The system.
        configuration: Its configuration, updated.

    Returns:
        The :class:`ContactForceMaps` (tangent basis: any orthonormal pair of the surface's
        plane; a frictionless contact's rows are zero).
    """
    count, rows = len(system.contacts), system.n_contact_rows
    normal = np.zeros((count, rows))
    tangent = np.zeros((count, 2, rows))
    oMf = configuration.data.oMf
    for k, contact in enumerate(system.contacts):
        task = contact.task
        n_world = task.compute_normal_in_world(configuration)
        if contact.kind == "frictionless":
            normal[k, contact.rows] = 1.0
            continue
        if contact.kind == "point":
            force_map = np.eye(3)
        else:
            oMa, oMb = oMf[task.frame_a_id], oMf[task.frame_b_id]
            force_map = oMa.rotation @ pin.Jlog6(oMb.actInv(oMa)).T[:3]
        basis = _tangent_basis(n_world)
        normal[k, contact.rows] = n_world @ force_map
        tangent[k, :, contact.rows] = basis @ force_map
    return ContactForceMaps(normal, tangent)


def object_wrench(
    system: CooperativeSystem,
    configuration: hqp.Configuration,
    object_acceleration: npt.ArrayLike | None = None,
    data: pin.Data | None = None,
) -> Array:
    r"""The wrench the contacts must apply to the object: :math:`M_o a_o + h_o(q, v)`.

    Args:
        system: A system with an object.
        configuration: Its configuration (its velocity, if any, gives the velocity terms).
        object_acceleration: The object's commanded acceleration, pinocchio's free-flyer
            convention (LOCAL ``[a; alpha]``), shape (6,) [m/s^2, rad/s^2]; zero if ``None``.
        data: Scratch data of ``system.model`` (created if ``None``).

    Returns:
        ``w``, object LOCAL frame ``[force; torque]`` [N, N m], shape (6,).

    Raises:
        ContactForceError: ``object_acceleration`` not 6 finite values.
        SystemDefinitionError: The system has no object.
    """
    object_v = system.object_v
    model = system.model
    scratch = model.createData() if data is None else data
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
    wrench = object_wrench(system, configuration, object_acceleration, data)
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
        lam = _solve_pyramid(system, grasp, wrench, maps, target, settings)
    else:
        lam = _solve_soc(system, grasp, wrench, maps, target, settings)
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
    ) -> GraspForces:
        """The forces at ``configuration``, as close as possible to the previous ones.

        Args:
            configuration: The system's configuration, updated.
            object_acceleration: The commanded object acceleration, shape (6,), or ``None``.
            contact_jacobian: ``J_Phi`` there, if the caller has it.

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
        )
        self.previous = result.lam
        return result


def _tangent_basis(normal: Array) -> Array:
    """Two unit vectors that complete ``normal`` to a right-handed basis, shape (2, 3).

    Duff et al.'s branchless construction (J. Comput. Graph. Tech. 6(1), 2017): no cross
    product, continuous except across ``normal_z = 0``'s sign change.
    """
    x, y, z = normal.tolist()
    sign = 1.0 if z >= 0.0 else -1.0
    a = -1.0 / (sign + z)
    b = x * y * a
    return np.array(
        [[1.0 + sign * x * x * a, sign * b, -sign * x], [b, sign + y * y * a, -y]]
    )


def _cone_rows(
    system: CooperativeSystem, maps: ContactForceMaps, settings: GraspForceSettings
) -> tuple[Array, Array, list[int]]:
    """``C lam <= d`` of the pyramids and minimum normal forces, and each row's contact."""
    edges = settings.edges
    angles = 2.0 * np.pi * np.arange(edges) / edges
    directions = np.stack([np.cos(angles), np.sin(angles)], axis=1)  # facet normals
    slope = settings.mu_design * np.cos(np.pi / edges)
    blocks, bounds, owners = [], [], []
    for k, contact in enumerate(system.contacts):
        normal = maps.normal[k]
        blocks.append(-normal[None, :])
        bounds.append([-settings.f_min])
        owners.append(k)
        if np.isfinite(settings.f_max):
            blocks.append(normal[None, :])
            bounds.append([settings.f_max])
            owners.append(k)
        if contact.kind == "frictionless":
            continue
        blocks.append(directions @ maps.tangent[k] - slope * normal[None, :])
        bounds.append(np.zeros(edges))
        owners.extend([k] * edges)
    return np.vstack(blocks), np.concatenate(bounds), owners


def _solve_pyramid(
    system: CooperativeSystem,
    grasp: Array,
    wrench: Array,
    maps: ContactForceMaps,
    target: Array,
    settings: GraspForceSettings,
) -> Array:
    rows = grasp.shape[1]
    rho = settings.regularization
    hessian = (1.0 + rho) * np.eye(rows)
    linear = -target
    inequalities, bounds, owners = _cone_rows(system, maps, settings)
    problem = qpsolvers.Problem(hessian, linear, inequalities, bounds, grasp, wrench)
    solution = qpsolvers.solve_problem(problem, solver=settings.solver)
    if solution.found and solution.x is not None and np.isfinite(solution.x).all():
        lam = np.asarray(solution.x, dtype=float)
        violation = max(
            float(np.max(inequalities @ lam - bounds, initial=0.0)),
            float(np.abs(grasp @ lam - wrench).max()),
        )
        if violation <= 1e-6 * (1.0 + float(np.abs(wrench).max()) + settings.f_min):
            return lam
    raise _infeasible(system, grasp, wrench, inequalities, bounds, owners, settings)


def _infeasible(
    system: CooperativeSystem,
    grasp: Array,
    wrench: Array,
    inequalities: Array,
    bounds: Array,
    owners: Sequence[int],
    settings: GraspForceSettings,
) -> InfeasibleGraspError:
    """The contact whose cone binds: the one that needs the largest relaxation.

    Each contact gets a slack ``s_c >= 0`` on its pyramid and normal-force rows
    (``C lam <= d + s_c``); the LP ``min sum s_c`` (with a tiny regularisation, as a QP) tells
    how much each misses by.
    """
    rows, count = grasp.shape[1], len(system.contacts)
    cone = settings.describe_cone()
    selector = np.zeros((len(owners), count))
    selector[np.arange(len(owners)), owners] = 1.0
    size = rows + count
    hessian = 1e-9 * np.eye(size)
    linear = np.concatenate([np.zeros(rows), np.ones(count)])
    inequality = np.block([[inequalities, -selector], [np.zeros((count, rows)), -np.eye(count)]])
    bound = np.concatenate([bounds, np.zeros(count)])
    equality = np.hstack([grasp, np.zeros((6, count))])
    if "clarabel" in qpsolvers.available_solvers:  # an interior point: no H > 0 needed
        solver = "clarabel"
        hessian, inequality, equality = (
            sparse.csc_matrix(m) for m in (hessian, inequality, equality)
        )
    else:
        solver = settings.solver
    problem = qpsolvers.Problem(hessian, linear, inequality, bound, equality, wrench)
    solution = qpsolvers.solve_problem(problem, solver=solver)
    if not solution.found or solution.x is None:
        return InfeasibleGraspError(
            f"optimize_grasp_forces: no contact forces can balance the object's wrench "
            f"{np.round(wrench, 4).tolist()} at all (the grasp matrix does not span it), "
            f"whatever the cones ({cone})",
            contact=None, cone=cone, shortfall=float("inf"),
        )
    slack = np.asarray(solution.x[rows:], dtype=float)
    worst = int(np.argmax(slack))
    contact = system.contacts[worst]
    return InfeasibleGraspError(
        f"optimize_grasp_forces: no contact forces balance the object inside the friction "
        f"cones; {contact.name} (arm{contact.arm} on {contact.surface}) misses its cone "
        f"({cone}) by {slack[worst]:.3g} N (relaxations per contact: "
        f"{np.round(slack, 4).tolist()} N)",
        contact=contact.name, cone=cone, shortfall=float(slack[worst]),
    )


def _solve_soc(
    system: CooperativeSystem,
    grasp: Array,
    wrench: Array,
    maps: ContactForceMaps,
    target: Array,
    settings: GraspForceSettings,
) -> Array:
    try:
        import clarabel
    except ImportError as error:  # pragma: no cover - clarabel is a dev dependency
        raise ContactForceError(
            f"optimize_grasp_forces: cone='soc' needs clarabel ({error}); use cone='pyramid'"
        ) from None
    rows = grasp.shape[1]
    rho = settings.regularization
    count = len(system.contacts)
    # The zero cone (balance), then f_n >= f_min (and f_n <= f_max) as nonnegative rows.
    blocks = [grasp, -maps.normal]
    offsets = [wrench, -settings.f_min * np.ones(count)]
    if np.isfinite(settings.f_max):
        blocks.append(maps.normal)
        offsets.append(settings.f_max * np.ones(count))
    nonnegative = count * (2 if np.isfinite(settings.f_max) else 1)
    cones = [clarabel.ZeroConeT(6), clarabel.NonnegativeConeT(nonnegative)]
    for k, contact in enumerate(system.contacts):
        if contact.kind == "frictionless":
            continue
        # (mu f_n, f_t) in the second-order cone: s = b - A x with A = -[mu N; T], b = 0.
        blocks.append(-np.vstack([settings.mu_design * maps.normal[k], maps.tangent[k]]))
        offsets.append(np.zeros(3))
        cones.append(clarabel.SecondOrderConeT(3))
    matrix = np.vstack(blocks)
    offset = np.concatenate(offsets)
    solver_settings = clarabel.DefaultSettings()
    solver_settings.verbose = False
    solver_settings.tol_gap_abs = solver_settings.tol_gap_rel = 1e-10
    solver_settings.tol_feas = 1e-10
    solver = clarabel.DefaultSolver(
        sparse.csc_matrix((1.0 + rho) * np.eye(rows)), -target, sparse.csc_matrix(matrix),
        offset, cones, solver_settings,
    )
    solution = solver.solve()
    if str(solution.status) in ("Solved", "AlmostSolved"):
        return np.asarray(solution.x, dtype=float)
    inequalities, bounds, owners = _cone_rows(system, maps, settings)
    raise _infeasible(system, grasp, wrench, inequalities, bounds, owners, settings)


def _result(
    lam: Array, grasp: Array, wrench: Array, maps: ContactForceMaps,
    settings: GraspForceSettings,
) -> GraspForces:
    normal = maps.normal @ lam
    tangential = np.linalg.norm(maps.tangent @ lam, axis=1)
    margin = settings.mu_design * normal - tangential
    residual = float(np.abs(grasp @ lam - wrench).max())
    for array in (lam, normal, tangential, margin, wrench):
        array.setflags(write=False)
    return GraspForces(lam, normal, tangential, margin, wrench, residual)
