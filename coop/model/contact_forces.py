r"""The grasp matrix and the desired contact forces: squeeze and load share.

With the dynamics :math:`M \ddot q + h = \tau + J_\Phi^T \lambda` (docs/architecture.md), the
contact forces act on the object's free-flyer coordinates through
:math:`J_\Phi[:, object]^T \lambda`, so the grasp matrix is

.. math:: G = J_\Phi[:, \mathrm{object}]^T \in \mathbb{R}^{6 \times r},

a wrench in the object's LOCAL frame (pinocchio's free-flyer convention: force then torque).
For a point contact at :math:`r` (object frame) the force on the tip is :math:`\lambda` and the
object feels :math:`-\lambda` there.

Two references are built from it:

* internal (squeezing) forces :math:`\lambda_{int}` with :math:`G \lambda_{int} = 0`: they
  press every tip on the surface with a chosen normal force (compression, 10 N by default)
  and leave the object's motion alone;
* the load share :math:`\lambda_{load}`, the minimum-norm solution of
  :math:`G \lambda = h_{object}(q, 0)` (the object's weight, from pinocchio's RNEA on the
  object's rows): the forces that hold the object still against gravity.

A controller that must hold the object still tracks :math:`\lambda_{int} + \lambda_{load}`;
internal forces alone cannot, since they exert no net wrench on the object.

The functions are the definition. :class:`SqueezeAndLoad` gives their sum at each step of a
planner: it checks the squeeze once and solves both systems in one compiled call
(:mod:`coop.model._contact_kernel`), with the same numbers up to round-off (LAPACK ``dgelsy``
where the functions call ``np.linalg.lstsq``'s ``dgelsd``).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import numpy.typing as npt
import pinocchio as pin

import hqp
from coop.exceptions import ContactForceError
from coop.model._contact_kernel import squeeze_and_load
from coop.model.system import CooperativeSystem

Array = npt.NDArray[np.float64]

DEFAULT_SQUEEZE = 10.0
"""Default normal force per contact of the internal forces [N]."""

BALANCE_TOLERANCE = 1e-9
"""A contact-force system is solved when its residual is at most this times ``1 + |rhs|``."""

_NO_OFFSET = np.zeros(0)
_NO_POINTS = np.zeros(0, dtype=np.intp)


def grasp_matrix(
    system: CooperativeSystem,
    configuration: hqp.Configuration,
    contact_jacobian: Array | None = None,
) -> Array:
    """``G = J_Phi[:, object_v].T``, shape (6, n_contact_rows).

    Columns of contacts on a static obstacle are zero (they do not touch the object).

    Args:
        system: A system with an object.
        configuration: The system's configuration, updated.
        contact_jacobian: ``J_Phi`` at ``configuration`` if the caller has it,
            shape (n_contact_rows, nv).

    Returns:
        ``G``: ``G @ lambda`` is the wrench of the contact forces on the object, LOCAL frame
        ``[force; torque]`` [N, N m].

    Raises:
        SystemDefinitionError: The system has no object.
    """
    object_v = system.object_v
    if contact_jacobian is None:
        contact_jacobian = system.contact_jacobian(configuration)
    return contact_jacobian[:, object_v].T


def normal_force_matrix(system: CooperativeSystem, configuration: hqp.Configuration) -> Array:
    """Linear map from the stacked ``lambda`` to each contact's normal force.

    Row ``i`` is ``hqp.ContactTask.compute_normal_force`` of contact ``i`` (which is linear
    in its own rows of ``lambda``): positive is compression.

    Args:
        system: The system.
        configuration: Its configuration, updated.

    Returns:
        ``N``, shape (n_contacts, n_contact_rows): ``N @ lambda`` are the normal forces [N].
    """
    out = np.zeros((len(system.contacts), system.n_contact_rows))
    if configuration.model is not system.model:  # the tasks' rows, with their model check
        for i, contact in enumerate(system.contacts):
            out[i, contact.rows] = contact.task.compute_normal_force_row(configuration)
        return out
    _write_normal_rows(system.contacts, configuration.data.oMf, out)
    return out


def _write_normal_rows(contacts, placements, out: Array) -> None:
    """Row ``i`` of ``out``: ``contacts[i].task.compute_normal_force_row``, the same numbers.

    Its formula read straight from ``data.oMf`` of a configuration of the tasks' own model
    (the task's goes through the configuration's checked getters, which copy each
    placement).
    """
    for i, contact in enumerate(contacts):
        task = contact.task
        if contact.kind == "frictionless":
            out[i, contact.rows] = 1.0
            continue
        if contact.kind == "point":
            out[i, contact.rows] = placements[task.frame_b_id].rotation @ task.normal
            continue
        _write_rigid_row(i, contact, placements, out)


def _write_rigid_row(i: int, contact, placements, out: Array) -> None:
    """Row ``i`` of ``out`` for the rigid grasp ``contact`` (:func:`_write_normal_rows`)."""
    task = contact.task
    oMb = placements[task.frame_b_id]
    normal_world = oMb.rotation @ task.normal
    oMa = placements[task.frame_a_id]
    direction = np.zeros(6)
    direction[:3] = oMa.rotation.T @ normal_world
    out[i, contact.rows] = pin.Jlog6(oMb.actInv(oMa)) @ direction


def _magnitudes(system: CooperativeSystem, magnitude: npt.ArrayLike) -> Array:
    count = len(system.contacts)
    values = np.array(magnitude, dtype=float)
    if values.ndim == 0:
        values = np.full(count, float(values))
    if values.shape != (count,) or not np.isfinite(values).all() or np.any(values <= 0):
        raise ContactForceError(
            f"internal_contact_forces: magnitude must be a positive scalar or {count} positive "
            f"values [N] (one per contact, compression), got {magnitude!r}"
        )
    return values


def internal_contact_forces(
    system: CooperativeSystem,
    configuration: hqp.Configuration,
    magnitude: npt.ArrayLike = DEFAULT_SQUEEZE,
    contact_jacobian: Array | None = None,
    normal_matrix: Array | None = None,
) -> Array:
    r"""Squeezing forces: each contact pushes with ``magnitude``, the object feels nothing.

    The minimum-norm :math:`\lambda` with :math:`G \lambda = 0` and normal force
    :math:`N \lambda = f` (so every contact is in compression with exactly its magnitude; the
    minimum norm keeps the tangential parts small). Contacts on a static obstacle get the
    normal force alone.

    Args:
        system: The system.
        configuration: Its configuration, updated.
        magnitude: Normal force per contact [N], > 0: a scalar or shape (n_contacts,).
        contact_jacobian: ``J_Phi`` at ``configuration`` if the caller has it.
        normal_matrix: :func:`normal_force_matrix` at ``configuration`` if the
            caller has it.

    Returns:
        ``lambda_int``, shape (n_contact_rows,) [N, N m].

    Raises:
        ContactForceError: A non-positive or misshaped magnitude, or no internal force with
            these normal forces exists (for instance frictionless contacts whose normals
            cannot balance each other).
    """
    forces = _magnitudes(system, magnitude)
    normal = normal_force_matrix(system, configuration) if normal_matrix is None else normal_matrix
    rows = [normal]
    target = [forces]
    if system.object is not None:
        rows.insert(0, grasp_matrix(system, configuration, contact_jacobian))
        target.insert(0, np.zeros(6))
    matrix, rhs = np.vstack(rows), np.concatenate(target)
    solution = _min_norm_solution(matrix, rhs)
    mismatch = float(np.linalg.norm(matrix @ solution - rhs))
    if mismatch > BALANCE_TOLERANCE * (1.0 + float(np.linalg.norm(forces))):
        _raise_no_squeeze(system, forces, mismatch)
    return solution


def _raise_no_squeeze(system: CooperativeSystem, forces: Array, mismatch: float) -> None:
    kinds = sorted({c.kind for c in system.contacts})
    raise ContactForceError(
        "internal_contact_forces: no squeezing force with normal forces "
        f"{forces.tolist()} N exists for these {kinds} contacts (the best one misses by "
        f"{mismatch:.3g}); their normals cannot balance each other on the object"
    )


def _raise_no_load(system: CooperativeSystem, mismatch: float) -> None:
    kinds = sorted({c.kind for c in system.contacts})
    raise ContactForceError(
        f"load_contact_forces: these {kinds} contacts cannot hold the object against "
        f"gravity: the best forces leave a wrench of {mismatch:.3g} unbalanced"
    )


def _min_norm_solution(matrix: Array, rhs: Array) -> Array:
    """Least-squares solution of least norm.

    Contact maps can have dependent rows (two grasps facing each other: a
    normal-force row is a combination of the grasp matrix's), so this is
    ``lstsq``'s SVD, not the normal equations.
    """
    return np.linalg.lstsq(matrix, rhs, rcond=None)[0]


def object_gravity_wrench(
    system: CooperativeSystem, configuration: hqp.Configuration, data: pin.Data | None = None
) -> Array:
    """``h_object(q, 0)``: the object's rows of pinocchio's generalised gravity, shape (6,).

    It is the wrench (LOCAL frame, [N, N m]) the contacts must apply through ``G`` to hold
    the object still (RNEA at rest: ``pin.computeGeneralizedGravity``).

    Args:
        system: A system with an object.
        configuration: Its configuration, updated.
        data: Scratch data of ``system.model`` to compute in (one is created if ``None``).

    Raises:
        SystemDefinitionError: The system has no object.
    """
    object_v = system.object_v
    model = system.model
    scratch = model.createData() if data is None else data
    return pin.computeGeneralizedGravity(model, scratch, configuration.q)[object_v].copy()


def load_contact_forces(
    system: CooperativeSystem,
    configuration: hqp.Configuration,
    contact_jacobian: Array | None = None,
    data: pin.Data | None = None,
) -> Array:
    r"""The load share: minimum-norm :math:`\lambda` with :math:`G \lambda = h_{object}(q, 0)`.

    Args:
        system: A system with an object.
        configuration: Its configuration, updated.
        contact_jacobian: ``J_Phi`` at ``configuration`` if the caller has it.
        data: Scratch data of ``system.model`` for the gravity (created if ``None``).

    Returns:
        ``lambda_load``, shape (n_contact_rows,) [N, N m].

    Raises:
        ContactForceError: The contacts cannot hold the object's weight (``G`` does not span
            it, e.g. three frictionless contacts).
        SystemDefinitionError: The system has no object.
    """
    grasp = grasp_matrix(system, configuration, contact_jacobian)
    wrench = object_gravity_wrench(system, configuration, data)
    solution = _min_norm_solution(grasp, wrench)
    mismatch = float(np.linalg.norm(grasp @ solution - wrench))
    if mismatch > BALANCE_TOLERANCE * (1.0 + float(np.linalg.norm(wrench))):
        _raise_no_load(system, mismatch)
    return solution


class SqueezeLoad(NamedTuple):
    """What :class:`SqueezeAndLoad` gives at a configuration.

    Attributes:
        lam: ``lambda_int + lambda_load`` (plus the share of the offset, if one was
            given), shape (n_contact_rows,) [N, N m].
        normal_matrix: ``N`` (:func:`normal_force_matrix`), shape (n_contacts, n_contact_rows).
        wrench: The object's gravity wrench :func:`object_gravity_wrench`, shape (6,)
            (empty without an object) [N, N m].
    """

    lam: Array
    normal_matrix: Array
    wrench: Array


class SqueezeAndLoad:
    r"""The squeeze plus the load share of one system, at each configuration.

    The sum :func:`internal_contact_forces` ``+`` :func:`load_contact_forces` (``+`` the
    minimum-norm :math:`\lambda` with :math:`G \lambda = d` of an offset wrench :math:`d`),
    the same numbers up to round-off (``N`` bit for bit; the solves by LAPACK ``dgelsy``, a
    complete orthogonal factorisation, where the functions call ``np.linalg.lstsq``'s SVD):
    the squeeze's magnitudes are checked once, here, the
    contacts' kinds and rows are read once, and the point contacts' rows of ``N`` and the
    solves run in one compiled call (a frictionless contact's row is constant; a rigid
    grasp's is :func:`normal_force_matrix`'s, in Python).

    Attributes:
        system: The system.
        forces: The squeeze's normal force per contact [N], shape (n_contacts,).
    """

    def __init__(self, system: CooperativeSystem, magnitude: npt.ArrayLike = DEFAULT_SQUEEZE):
        """Check the squeeze and keep the system's fixed structure.

        Args:
            system: The system.
            magnitude: Normal force per contact [N], > 0: a scalar or shape (n_contacts,).

        Raises:
            ContactForceError: A non-positive or misshaped magnitude.
        """
        self.system = system
        self.forces = _magnitudes(system, magnitude)
        self.forces.setflags(write=False)
        self._object_v = (np.zeros(0, np.intp) if system.object is None
                          else np.asarray(system.object_v, dtype=np.intp))
        self._data = system.model.createData()
        contacts = system.contacts
        # N's constant part: the frictionless rows (ones); the others are written per call.
        self._template = np.zeros((len(contacts), system.n_contact_rows))
        for i, contact in enumerate(contacts):
            if contact.kind == "frictionless":
                self._template[i, contact.rows] = 1.0
        self._template.setflags(write=False)
        points = [(i, c) for i, c in enumerate(contacts) if c.kind == "point"]
        self._point_frames = tuple(c.task.frame_b_id for _, c in points)
        self._points = np.array([i for i, _ in points], dtype=np.intp)
        self._point_starts = np.array([c.rows.start for _, c in points], dtype=np.intp)
        self._point_normals = np.array([c.task.normal for _, c in points]).reshape(-1, 3)
        self._rotations = np.empty((len(points), 3, 3))  # R_b of each, filled per call
        self._rigid = tuple((i, c) for i, c in enumerate(contacts) if c.kind == "rigid")

    def __call__(
        self,
        configuration: hqp.Configuration,
        contact_jacobian: Array | None = None,
        offset: Array | None = None,
    ) -> SqueezeLoad:
        """The forces at ``configuration``.

        Args:
            configuration: The system's configuration, updated.
            contact_jacobian: ``J_Phi`` there if the caller has it, shape (r, nv).
            offset: A wrench :math:`d` to share as well, object LOCAL frame, shape (6,)
                (``None``: none; ignored without an object).

        Returns:
            The forces, ``N`` and the object's gravity wrench.

        Raises:
            ContactForceError: No squeeze with these normal forces exists, or the contacts
                cannot hold the object (the functions' messages).
        """
        system = self.system
        model = system.model
        rotations, points = self._rotations, self._points
        if configuration.model is model:
            normal = self._template.copy()
            oMf = configuration.data.oMf
            for j, frame in enumerate(self._point_frames):
                rotations[j] = oMf[frame].rotation
            for i, contact in self._rigid:
                _write_rigid_row(i, contact, oMf, normal)
        else:  # the tasks' rows, with their model check
            normal, points = normal_force_matrix(system, configuration), _NO_POINTS
        if contact_jacobian is None:
            contact_jacobian = system.contact_jacobian(configuration)
        if self._object_v.size:
            gravity = pin.computeGeneralizedGravity(model, self._data, configuration.q)
        else:
            gravity = _NO_OFFSET
        lam, internal_mismatch, load_mismatch, wrench = squeeze_and_load(
            contact_jacobian,
            self._object_v,
            normal,
            rotations,
            self._point_normals,
            points,
            self._point_starts,
            self.forces,
            gravity,
            _NO_OFFSET if offset is None else offset,
            BALANCE_TOLERANCE,
        )
        if internal_mismatch:
            _raise_no_squeeze(system, self.forces, internal_mismatch)
        if load_mismatch:
            _raise_no_load(system, load_mismatch)
        return SqueezeLoad(lam, normal, wrench)
