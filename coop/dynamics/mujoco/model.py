"""A compiled MuJoCo model of a system (:func:`build_mujoco_model`) and the maps between the two.

Pinocchio's coordinates in MuJoCo's arrays, and where each system contact sits in the model
(the MJCF itself is :mod:`coop.dynamics.mujoco.mjcf`).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
import numpy.typing as npt

from coop._checks import is_positive
from coop.dynamics.mujoco.mjcf import compile_mjcf, system_to_mjcf
from coop.dynamics.mujoco.options import MujocoOptions
from coop.exceptions import DynamicsError
from coop.model.system import ContactInfo, CooperativeSystem

Array = npt.NDArray[np.float64]
IndexArray = npt.NDArray[np.intp]


@dataclass(frozen=True, eq=False)
class MujocoContact:
    """One contact of the system inside the MuJoCo model.

    Attributes:
        index: The system contact's index ``k``.
        kind: Its kind (``"frictionless"``, ``"point"``, ``"rigid"``).
        model: ``"connect"``, ``"weld"`` (equalities) or ``"contact"`` (a frictional or
            frictionless geom pair).
        equality_id: The equality's id, or -1.
        tip_geom_id: The tip sphere's geom id (``"contact"``), or -1.
        surface_geom_id: The surface's geom id (``"contact"``), or -1.
        tip_body_id: MuJoCo body carrying the tip.
        surface_body_id: MuJoCo body carrying the contact point (0: the world).
        tip_site_id: Site at the arm's tip frame.
        point_site_id: Site at the contact frame ``b`` (on the surface).
    """

    index: int
    kind: str
    model: str
    equality_id: int
    tip_geom_id: int
    surface_geom_id: int
    tip_body_id: int
    surface_body_id: int
    tip_site_id: int
    point_site_id: int


@dataclass(frozen=True, eq=False)
class MujocoModel:
    """A compiled MuJoCo model of a system, with the maps between the two.

    Attributes:
        system: The system it was built from.
        options: How it was built.
        model: The compiled ``mujoco.MjModel``.
        xml: Its MJCF text.
        qpos_index: ``qpos[qpos_index[i]]`` is pinocchio's ``q[i]`` for the arm joints, and
            the object's free joint is handled by :mod:`coop.dynamics.mujoco_state` (shape
            (nq,): the object's 7 entries point at MuJoCo's 7, reordered ``[p, qw, qx, qy,
            qz]`` -> ``[p, qx, qy, qz, qw]``).
        dof_index: ``qvel[dof_index[i]]`` is pinocchio's ``v[i]`` up to the free joint's
            rotation of the linear velocity, shape (nv,).
        free_joints: ``(q start, v start)`` in pinocchio of each free-flyer joint.
        contacts: The system's contacts in the model, in the system's order.
        body_of_joint: MuJoCo body id of each pinocchio joint, shape (njoints,) (0: universe).
    """

    system: CooperativeSystem
    options: MujocoOptions
    model: mujoco.MjModel
    xml: str
    qpos_index: IndexArray
    dof_index: IndexArray
    free_joints: tuple[tuple[int, int], ...]
    contacts: tuple[MujocoContact, ...]
    body_of_joint: IndexArray


def build_mujoco_model(
    system: CooperativeSystem,
    options: MujocoOptions | None = None,
    *,
    timestep: float = 1e-3,
    contact_configuration: npt.ArrayLike | None = None,
) -> MujocoModel:
    """Build and compile the MuJoCo model of ``system``.

    Args:
        system: The cooperative system.
        options: How to build it; :class:`MujocoOptions` defaults if ``None``.
        timestep: MuJoCo's ``opt.timestep`` [s], > 0 (the plant sets it per step anyway).
        contact_configuration: A configuration where the contacts hold (the scenario's
            ``q0``), shape (nq,): each frictional tip sphere is placed so that it touches
            its surface at the tip point there (its centre one radius out along the
            surface's outward normal), whatever the tip's orientation. ``None``: the
            sphere's surface point is on the tip frame's +z axis (see the module docstring),
            which touches only where that axis is along the inward normal.

    Returns:
        The :class:`MujocoModel`.

    Raises:
        MujocoModelError: A joint type, a geometry shape or a contact kind MuJoCo cannot
            express here, or MuJoCo failed to compile the model (its message and the body).
        DynamicsError: Bad options or timestep.
    """
    options = MujocoOptions() if options is None else options
    if not isinstance(options, MujocoOptions):
        raise DynamicsError(
            f"build_mujoco_model: options must be a MujocoOptions, got {type(options).__name__}"
        )
    if not is_positive(timestep):
        raise DynamicsError(f"build_mujoco_model: timestep must be > 0 [s], got {timestep!r}")
    xml, owners = system_to_mjcf(
        system, options, timestep=timestep, contact_configuration=contact_configuration
    )
    model = compile_mjcf(xml, owners)
    return _maps(system, options, model, xml)


def _maps(
    system: CooperativeSystem, options: MujocoOptions, model: mujoco.MjModel, xml: str
) -> MujocoModel:
    """Index maps between pinocchio's and MuJoCo's coordinates, and the contact ids."""
    qpos_index, dof_index, free, body_of_joint = _index_maps(system, model)
    contacts = tuple(_contact_ids(system, model, contact) for contact in system.contacts)
    for array in (qpos_index, dof_index, body_of_joint):
        array.setflags(write=False)
    return MujocoModel(
        system=system,
        options=options,
        model=model,
        xml=xml,
        qpos_index=qpos_index,
        dof_index=dof_index,
        free_joints=free,
        contacts=contacts,
        body_of_joint=body_of_joint,
    )


def _index_maps(
    system: CooperativeSystem, model: mujoco.MjModel
) -> tuple[IndexArray, IndexArray, tuple[tuple[int, int], ...], IndexArray]:
    """``qpos_index``, ``dof_index``, the free joints and the body of each pinocchio joint."""
    pin_model = system.model
    qpos_index = np.zeros(pin_model.nq, dtype=np.intp)
    dof_index = np.zeros(pin_model.nv, dtype=np.intp)
    free: list[tuple[int, int]] = []
    body_of_joint = np.zeros(pin_model.njoints, dtype=np.intp)
    for joint in range(1, pin_model.njoints):
        mj_joint = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, pin_model.names[joint])
        body_of_joint[joint] = model.jnt_bodyid[mj_joint]
        joint_model = pin_model.joints[joint]
        idx_q, idx_v, nq, nv = joint_model.idx_q, joint_model.idx_v, joint_model.nq, joint_model.nv
        adr_q, adr_v = model.jnt_qposadr[mj_joint], model.jnt_dofadr[mj_joint]
        if nq == 7:
            # pinocchio [p, qx, qy, qz, qw] <- MuJoCo [p, qw, qx, qy, qz]
            qpos_index[idx_q : idx_q + 7] = adr_q + np.array([0, 1, 2, 4, 5, 6, 3])
            free.append((idx_q, idx_v))
        else:
            qpos_index[idx_q : idx_q + nq] = adr_q + np.arange(nq)
        dof_index[idx_v : idx_v + nv] = adr_v + np.arange(nv)
    return qpos_index, dof_index, tuple(free), body_of_joint


def _contact_ids(
    system: CooperativeSystem, model: mujoco.MjModel, contact: ContactInfo
) -> MujocoContact:
    """Where one system contact sits in the compiled model."""

    def find(kind: mujoco.mjtObj, name: str) -> int:
        return int(mujoco.mj_name2id(model, kind, name))

    arm = system.arms[contact.arm]
    tip_site = find(mujoco.mjtObj.mjOBJ_SITE, arm.tip_frame)
    point_site = find(mujoco.mjtObj.mjOBJ_SITE, contact.frame)
    equality = find(mujoco.mjtObj.mjOBJ_EQUALITY, contact.name)
    if equality >= 0:
        kind_name = "weld" if contact.kind == "rigid" else "connect"
        tip_geom = surface_geom = -1
    else:
        kind_name = "contact"
        pair = find(mujoco.mjtObj.mjOBJ_PAIR, contact.name)
        tip_geom, surface_geom = int(model.pair_geom1[pair]), int(model.pair_geom2[pair])
    return MujocoContact(
        index=contact.index,
        kind=contact.kind,
        model=kind_name,
        equality_id=equality,
        tip_geom_id=tip_geom,
        surface_geom_id=surface_geom,
        tip_body_id=int(model.site_bodyid[tip_site]),
        surface_body_id=int(model.site_bodyid[point_site]),
        tip_site_id=tip_site,
        point_site_id=point_site,
    )
