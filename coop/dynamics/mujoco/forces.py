"""The contact forces of a MuJoCo step in the project's rows.

Summed over the step's substeps and mapped to the rows of ``J_Phi`` (the conventions are in
:mod:`coop.dynamics.mujoco.plant`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import mujoco
import numpy as np
import numpy.typing as npt
import pinocchio as pin

import hqp
from coop.dynamics.mujoco.state import force_from_mujoco
from coop.model.contact_readings import tangential_norm

if TYPE_CHECKING:
    from coop.dynamics.mujoco.plant import MujocoPlant

Array = npt.NDArray[np.float64]

_EQUALITY = int(mujoco.mjtConstraint.mjCNSTR_EQUALITY)


class ForceSum:
    """The contact forces of the substeps, summed, then mapped to the project's rows."""

    def __init__(self, plant: MujocoPlant, q: Array) -> None:
        self.plant, self.q = plant, q
        mj = plant.mujoco_model
        self.count = 0
        self.rows = plant.system.n_contact_rows
        self.direct = np.zeros(self.rows)  # connect rows and frictional tip forces (world)
        self.generalised = {  # weld: generalised force of its rows, MuJoCo coordinates
            k: np.zeros(mj.model.nv) for k, c in enumerate(mj.contacts) if c.model == "weld"
        }
        self.equalities = [
            (k, c.equality_id, c.model == "weld")
            for k, c in enumerate(mj.contacts) if c.equality_id >= 0
        ]
        self.tip_force = np.zeros((len(mj.contacts), 3))
        self.normal = np.zeros(len(mj.contacts))
        self.tangential_force = np.zeros((len(mj.contacts), 3))
        self._f6 = np.zeros(6)

    def add(self, data: mujoco.MjData, touches: dict[int, list[tuple[int, float]]]) -> None:
        """Add one substep's equality forces and the forces of the tips' MuJoCo contacts."""
        plant = self.plant
        mj = plant.mujoco_model
        model = mj.model
        self.count += 1
        if self.equalities:
            nefc = data.nefc
            rows = np.flatnonzero(data.efc_type[:nefc] == _EQUALITY)
            ids = data.efc_id[rows]
            for k, equality_id, is_weld in self.equalities:
                mine = rows[ids == equality_id]
                force = data.efc_force[mine]
                if is_weld:
                    jacobian = data.efc_J.reshape(-1, model.nv)[mine]
                    self.generalised[k] += jacobian.T @ force
                else:
                    self.direct[plant.contact_rows[k]] += force
        frames = data.contact.frame
        for k, found in touches.items():
            for i, sign in found:
                if data.contact.efc_address[i] < 0:
                    continue
                mujoco.mj_contactForce(model, data, i, self._f6)
                frame = frames[i].reshape(3, 3)
                world = sign * (frame.T @ self._f6[:3])
                self.tip_force[k] += world
                self.normal[k] += self._f6[0]
                self.tangential_force[k] += world - (world @ frame[0]) * frame[0]

    def mean(
        self, configuration: hqp.Configuration, contact_jacobian: npt.ArrayLike | None
    ) -> tuple[Array, Array, Array]:
        """``(lam, normal, tangential)``: the mean forces in the project's rows, per contact."""
        plant = self.plant
        system = plant.system
        mj = plant.mujoco_model
        scale = 1.0 / max(self.count, 1)
        lam = self.direct * scale
        normal = np.zeros(len(mj.contacts))
        tangential = np.zeros(len(mj.contacts))
        jacobian = None
        if self.generalised:
            jacobian = (
                system.contact_jacobian(configuration)
                if contact_jacobian is None
                else np.asarray(contact_jacobian, dtype=float)
            )
        for k, (contact, info) in enumerate(zip(system.contacts, mj.contacts, strict=True)):
            rows = plant.contact_rows[k]
            if info.model == "contact":
                force = self.tip_force[k] * scale
                normal[k] = self.normal[k] * scale
                tangential[k] = float(np.linalg.norm(self.tangential_force[k] * scale))
                if contact.kind == "frictionless":
                    lam[rows] = contact.task.compute_normal_in_world(configuration) @ force
                else:
                    lam[rows] = force
                continue
            if info.model == "weld":
                tau_c = force_from_mujoco(mj, self.q, self.generalised[k] * scale)
                lam[rows] = np.linalg.lstsq(jacobian[rows].T, tau_c, rcond=None)[0]
            task = contact.task
            normal_row = task.compute_normal_force_row(configuration)
            normal[k] = float(normal_row @ lam[rows])
            force = _tip_force_world(contact.kind, task, configuration, lam[rows])
            tangential[k] = tangential_norm(force, task.compute_normal_in_world(configuration))
        return lam, normal, tangential


def _tip_force_world(
    kind: str, task: hqp.ContactTask, configuration: hqp.Configuration, lam: Array
) -> Array:
    """The force on the tip of a contact's multipliers, world frame [N]."""
    if kind == "point":
        return lam
    oMa = configuration.data.oMf[task.frame_a_id]
    oMb = configuration.data.oMf[task.frame_b_id]
    return oMa.rotation @ (pin.Jlog6(oMb.actInv(oMa)).T @ lam)[:3]


def point_velocity(
    model: mujoco.MjModel, data: mujoco.MjData, body: int, point: Sequence[float]
) -> Array:
    """World velocity of the material point of ``body`` at world ``point`` [m/s]."""
    if body == 0:
        return np.zeros(3)
    jacobian = np.zeros((3, model.nv))
    mujoco.mj_jac(model, data, jacobian, None, np.asarray(point, dtype=float), body)
    return jacobian @ data.qvel

