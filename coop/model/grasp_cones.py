r"""The friction cones of the grasp-force optimisation, and its two solvers.

:class:`GraspForceSettings` (the design: ``mu_design``, ``f_min``, the cone model), the
linear maps from the stacked rows to each contact's normal and tangential force
(:func:`contact_force_maps`), the cone rows, the pyramid QP (``qpsolvers``' ``daqp``), the
exact second-order cone (clarabel), and the diagnosis of an infeasible distribution
(:class:`InfeasibleGraspError`: which contact's cone binds, by how much; daqp). The problem they
solve is in :mod:`coop.model.grasp_forces`.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Literal, NamedTuple

import daqp
import numpy as np
import numpy.typing as npt
import pinocchio as pin
import qpsolvers
import scipy.sparse as sparse

import hqp
from coop._checks import is_count, is_finite_real, is_positive
from coop.exceptions import ContactForceError
from coop.model._force_map_kernel import force_map_layout, force_maps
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


class ContactForceMaps(NamedTuple):
    """The linear maps from the stacked rows to each contact's force, at one state.

    Attributes:
        normal: ``N``, shape (n_contacts, r): normal forces ``N @ lam`` [N].
        tangent: ``T``, shape (n_contacts, 2, r): the two tangential components.
        normal_world: Each contact's outward surface normal, world frame, shape
            (n_contacts, 3).
    """

    normal: Array
    tangent: Array
    normal_world: Array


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
    layout = force_map_layout(system)
    rotations = np.empty((len(layout.frames_b), 3, 3))
    oMf = configuration.data.oMf
    for k, frame in enumerate(layout.frames_b):
        rotations[k] = oMf[frame].rotation
    # The normals, the bases and the frictionless and point contacts' rows in one compiled
    # call (the reference's arithmetic); the rigid grasps' maps below, as the reference's.
    normal, tangent, normals, bases = force_maps(
        rotations, layout.directions, layout.kinds, layout.starts, layout.stops, layout.rows
    )
    for k, frame_a, frame_b, block in layout.rigid:
        oMa, oMb = oMf[frame_a], oMf[frame_b]
        force_map = oMa.rotation @ pin.Jlog6(oMb.actInv(oMa)).T[:3]
        normal[k, block] = normals[k].copy() @ force_map
        tangent[k, :, block] = bases[k].copy() @ force_map
    return ContactForceMaps(normal, tangent, normals)


def contact_force_maps_reference(
    system: CooperativeSystem, configuration: hqp.Configuration
) -> ContactForceMaps:
    """What :func:`contact_force_maps` computes, one contact at a time in numpy.

    The definition the compiled path is tested against (the same numbers, bit for bit).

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
    normals = np.zeros((count, 3))
    oMf = configuration.data.oMf
    for k, contact in enumerate(system.contacts):
        task, block = contact.task, contact.rows
        oMb = oMf[task.frame_b_id]
        n_world = oMb.rotation @ task.normal
        normals[k] = n_world
        if contact.kind == "frictionless":
            normal[k, block] = 1.0
            continue
        basis = _tangent_basis(n_world)
        if contact.kind == "point":  # the rows are the world force on the tip
            normal[k, block] = n_world
            tangent[k, :, block] = basis
            continue
        oMa = oMf[task.frame_a_id]
        force_map = oMa.rotation @ pin.Jlog6(oMb.actInv(oMa)).T[:3]
        normal[k, block] = n_world @ force_map
        tangent[k, :, block] = basis @ force_map
    return ContactForceMaps(normal, tangent, normals)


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


def cone_rows(
    system: CooperativeSystem, maps: ContactForceMaps, settings: GraspForceSettings
) -> tuple[Array, Array, Array]:
    """``C lam <= d`` of the minimum (and maximum) normal forces and the pyramids.

    Returns:
        ``(C, d, owners)``: the rows, their bounds, and the contact of each row (shape
        (rows,)): first every contact's ``-f_n <= -f_min``, then (with a finite ``f_max``)
        ``f_n <= f_max``, then the facets of every frictional contact's pyramid.
    """
    kinds = tuple(contact.kind for contact in system.contacts)
    frictional, bounds, owners = _cone_layout(kinds, settings.edges, settings.f_min,
                                              settings.f_max)
    normal = maps.normal
    blocks = [-normal, normal] if np.isfinite(settings.f_max) else [-normal]
    if frictional.size:
        directions, slope = _facets(settings.edges, settings.mu_design)
        # facet j of contact c: a_j . f_t <= slope f_n, i.e. (a_j T_c - slope N_c) lam <= 0
        facets = np.einsum("ej,cjr->cer", directions, maps.tangent[frictional])
        facets -= slope * normal[frictional][:, None, :]
        blocks.append(facets.reshape(-1, normal.shape[1]))
    return np.vstack(blocks), bounds, owners


@functools.lru_cache(maxsize=16)
def _cone_layout(
    kinds: tuple[str, ...], edges: int, f_min: float, f_max: float
) -> tuple[npt.NDArray[np.intp], Array, npt.NDArray[np.intp]]:
    """What :func:`cone_rows` builds from the contact kinds alone (read-only arrays).

    Returns:
        The frictional contacts' indices, the rows' bounds ``d`` and each row's contact.
    """
    count = len(kinds)
    frictional = np.flatnonzero([kind != "frictionless" for kind in kinds]).astype(np.intp)
    bounds, owners = [np.full(count, -f_min)], [np.arange(count)]
    if np.isfinite(f_max):
        bounds.append(np.full(count, f_max))
        owners.append(np.arange(count))
    bounds.append(np.zeros(frictional.size * edges))
    owners.append(np.repeat(frictional, edges))
    layout = (frictional, np.concatenate(bounds), np.concatenate(owners).astype(np.intp))
    for array in layout:
        array.setflags(write=False)
    return layout


@functools.lru_cache(maxsize=16)
def _facets(edges: int, mu_design: float) -> tuple[Array, float]:
    """The pyramid's facet normals in the tangent plane, shape (edges, 2), and its slope.

    The regular polygon of ``edges`` sides inscribed in the circle of radius
    ``mu_design f_n``: facet ``j`` at angle ``2 pi j / edges``, at distance
    ``mu_design cos(pi / edges) f_n`` from the centre.
    """
    angles = 2.0 * np.pi * np.arange(edges) / edges
    directions = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    directions.setflags(write=False)
    return directions, float(mu_design * np.cos(np.pi / edges))


def solve_pyramid(
    system: CooperativeSystem,
    grasp: Array,
    wrench: Array,
    maps: ContactForceMaps,
    target: Array,
    settings: GraspForceSettings,
) -> Array:
    """The forces of the pyramid QP, or the error that names the binding cone.

    ``settings.solver`` ``"daqp"`` (the default) calls daqp directly; any other name goes
    through ``qpsolvers``.

    Args:
        system: The system.
        grasp: ``G``, shape (6, r).
        wrench: ``w``, shape (6,) [N, N m].
        maps: The contacts' force maps at the state.
        target: ``lambda_prev`` (zero for the smallest forces), shape (r,).
        settings: The design.

    Returns:
        ``lambda``, shape (r,).

    Raises:
        InfeasibleGraspError: No forces satisfy the balance and the cones.
    """
    rows = grasp.shape[1]
    hessian = (1.0 + settings.regularization) * np.eye(rows)
    inequalities, bounds, owners = cone_rows(system, maps, settings)
    if settings.solver == "daqp":
        lam = _solve_daqp(hessian, -target, inequalities, bounds, grasp, wrench)
    else:
        problem = qpsolvers.Problem(hessian, -target, inequalities, bounds, grasp, wrench)
        solution = qpsolvers.solve_problem(problem, solver=settings.solver)
        lam = solution.x if solution.found else None
    if lam is not None and np.isfinite(lam).all():
        lam = np.asarray(lam, dtype=float)
        violation = max(
            float(np.max(inequalities @ lam - bounds, initial=0.0)),
            float(np.abs(grasp @ lam - wrench).max()),
        )
        if violation <= 1e-6 * (1.0 + float(np.abs(wrench).max()) + settings.f_min):
            return lam
    raise _infeasible(system, grasp, wrench, inequalities, bounds, owners, settings)


def _solve_daqp(
    hessian: Array, linear: Array, inequalities: Array, bounds: Array,
    equalities: Array, values: Array,
) -> Array | None:
    """``min 1/2 x^T H x + f^T x`` s.t. ``C x <= d``, ``A x = b`` with daqp.

    Returns ``None`` when daqp finds no optimum.
    """
    matrix = np.vstack([equalities, inequalities])
    upper = np.concatenate([values, bounds])
    lower = np.concatenate([values, np.full(bounds.size, -1e30)])  # daqp's -inf
    sense = np.zeros(upper.size, dtype=np.int32)
    sense[: values.size] = 5  # equality rows
    x, _, exitflag, _ = daqp.solve(hessian, linear, matrix, upper, lower, sense)
    return x if exitflag == 1 else None


def _infeasible(
    system: CooperativeSystem,
    grasp: Array,
    wrench: Array,
    inequalities: Array,
    bounds: Array,
    owners: npt.NDArray[np.intp],
    settings: GraspForceSettings,
) -> InfeasibleGraspError:
    """The contact whose cone binds: the one that needs the largest relaxation.

    Each contact gets a slack ``s_c >= 0`` on its pyramid and normal-force rows
    (``C lam <= d + s_c``); the LP ``min sum s_c`` (with a tiny regularisation, as a QP) tells
    how much each misses by. Always solved by daqp (exact, deterministic, and imported here
    anyway), whatever ``settings.solver`` and whichever solvers are installed: the same state
    gets the same diagnosis in every process, including campaign workers that keep clarabel
    out (docs/campaigns.md, "Bit-identical rows"). On 68 infeasible states of three_pa10 and
    two_panda daqp's slacks were within 1e-6 N of clarabel's.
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
    solution = _solve_daqp(hessian, linear, inequality, bound, equality, wrench)
    if solution is None:
        return InfeasibleGraspError(
            f"optimize_grasp_forces: no contact forces can balance the object's wrench "
            f"{np.round(wrench, 4).tolist()} at all (the grasp matrix does not span it), "
            f"whatever the cones ({cone})",
            contact=None, cone=cone, shortfall=float("inf"),
        )
    slack = np.asarray(solution[rows:], dtype=float)
    worst = int(np.argmax(slack))
    contact = system.contacts[worst]
    return InfeasibleGraspError(
        f"optimize_grasp_forces: no contact forces balance the object inside the friction "
        f"cones; {contact.name} (arm{contact.arm} on {contact.surface}) misses its cone "
        f"({cone}) by {slack[worst]:.3g} N (relaxations per contact: "
        f"{np.round(slack, 4).tolist()} N)",
        contact=contact.name, cone=cone, shortfall=float(slack[worst]),
    )


def solve_soc(
    system: CooperativeSystem,
    grasp: Array,
    wrench: Array,
    maps: ContactForceMaps,
    target: Array,
    settings: GraspForceSettings,
) -> Array:
    """The forces of the exact cones (clarabel), or the error that names the binding cone.

    Args:
        system: The system.
        grasp: ``G``, shape (6, r).
        wrench: ``w``, shape (6,) [N, N m].
        maps: The contacts' force maps at the state.
        target: ``lambda_prev`` (zero for the smallest forces), shape (r,).
        settings: The design.

    Returns:
        ``lambda``, shape (r,).

    Raises:
        InfeasibleGraspError: No forces satisfy the balance and the cones.
    """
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
    inequalities, bounds, owners = cone_rows(system, maps, settings)
    raise _infeasible(system, grasp, wrench, inequalities, bounds, owners, settings)


