r"""MuJoCo as the plant: :class:`MujocoPlant` steps where :class:`coop.Simulator` does.

``step(q, v, tau, dt, contact_jacobian=...)`` takes and returns pinocchio's state (the maps of
:mod:`coop.dynamics.mujoco_state`), saturates the torques as the simulator does, and reports
the contact forces it applied in the project's row convention (the rows of ``J_Phi``,
docs/architecture.md):

* ``connect`` (bilateral point contact): MuJoCo's three equality forces, which are the world
  force on the tip, exactly the project's ``lambda`` of a point contact;
* ``weld`` (rigid grasp): the project's 6 rows are the least-squares ``lambda`` with
  :math:`J_\Phi^T \lambda = \tau_c`, :math:`\tau_c` the generalised force of the weld's
  equality rows (MuJoCo's rows span the same 6 relative directions as ``J_Phi``, so this is
  exact up to the first order of the contact error);
* frictional contact of a ``point`` contact: the world force MuJoCo's contact puts on the tip
  (normal and tangential together: the project's 3 rows, compression
  :math:`n_w \cdot \lambda > 0`); a ``frictionless`` one: its normal part.

Time: a step of ``dt`` is ``substeps`` MuJoCo steps of ``dt / substeps`` (semi-implicit Euler,
as the own plant's default) under the same torques (the controller's zero-order hold); the
reported forces are their mean over the step, so that ``dt * lam`` is the step's contact
impulse (``lam`` and ``lam_mean`` are that mean); ``qddot`` is the first substep's. With one
substep (the default) a step is exactly one MuJoCo step from the given state. The only
memory between steps is MuJoCo's solver warm start (:meth:`MujocoPlant.reset` clears it).

Per contact the step also reports what friction is judged by (:class:`ContactReadings`): the
normal and tangential force, the tip's distance to the surface, the tip point's tangential
drift from its contact point ``b``, where MuJoCo's contact point lies, and the slip speed.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import mujoco
import numpy as np
import numpy.typing as npt

import hqp
from coop._checks import checked_vector, is_count, is_positive
from coop.dynamics.mujoco.forces import ForceSum, point_velocity
from coop.dynamics.mujoco.model import MujocoModel, build_mujoco_model
from coop.dynamics.mujoco.options import MujocoOptions
from coop.dynamics.mujoco.state import (
    acceleration_from_mujoco,
    force_to_mujoco,
    from_mujoco,
    to_mujoco,
)
from coop.exceptions import DynamicsError
from coop.model.contact_readings import ContactReadings, tangential_norm
from coop.model.system import CooperativeSystem

Array = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


class MujocoStep(NamedTuple):
    """The outcome of one :meth:`MujocoPlant.step`.

    The fields of ``SimulationStep`` that the planners read, and the contact readings.

    Attributes:
        q: Configuration at the end of the step, pinocchio's convention, shape (nq,).
        v: Velocity at the end of the step, pinocchio's convention, shape (nv,).
        qddot: Acceleration of the first substep, pinocchio's convention, shape (nv,).
        lam: Contact forces in the project's row convention, mean over the step, (r,).
        lam_mean: The same (``dt * lam_mean`` is the step's contact impulse).
        tau: Torques applied after saturation, shape (nv,) [N m].
        saturated: Which coordinates were clipped at their effort limit, shape (nv,).
        contacts: Per-contact forces and geometry.
    """

    q: Array
    v: Array
    qddot: Array
    lam: Array
    lam_mean: Array
    tau: Array
    saturated: BoolArray
    contacts: ContactReadings

    @property
    def any_saturated(self) -> bool:
        """``True`` when at least one joint torque was clipped."""
        return bool(self.saturated.any())


class MujocoPlant:
    """A MuJoCo model of a system, stepped in pinocchio's coordinates.

    Attributes:
        system: The cooperative system.
        mujoco_model: The compiled model and its maps.
        substeps: MuJoCo steps per :meth:`step`.
        effort_limit: Torque bound per coordinate [N m], shape (nv,); 0 on the object's.
    """

    system: CooperativeSystem
    mujoco_model: MujocoModel
    substeps: int

    def __init__(
        self,
        system: CooperativeSystem,
        options: MujocoOptions | None = None,
        *,
        substeps: int = 1,
        effort_limit: npt.ArrayLike | None = None,
        contact_configuration: npt.ArrayLike | None = None,
        viscous_friction: float = 0.0,
        coulomb_friction: float = 0.0,
    ) -> None:
        """Build the MuJoCo model of ``system``.

        Args:
            system: The cooperative system (its arms are actuated, its object not).
            options: How to build the model; :class:`coop.MujocoOptions` defaults if ``None``.
            substeps: MuJoCo steps per :meth:`step`, >= 1.
            effort_limit: Torque bounds [N m], shape (nv,); ``model.effortLimit`` if ``None``.
            contact_configuration: Where the frictional tip spheres touch their surfaces at
                the tip points (the scenario's ``q0``); see :func:`coop.build_mujoco_model`.
            viscous_friction: Unmodelled viscous friction of every actuated joint
                [N m s/rad], >= 0: MuJoCo's ``dof_damping`` (integrated implicitly).
            coulomb_friction: Unmodelled Coulomb friction of every actuated joint [N m],
                >= 0: MuJoCo's ``dof_frictionloss`` (a friction constraint, not smoothed).

        Raises:
            DynamicsError: Bad substeps or effort limits; :class:`coop.MujocoModelError` when
                MuJoCo cannot build the model.
        """
        if not is_count(substeps, 1):
            raise DynamicsError(f"MujocoPlant: substeps must be an int >= 1, got {substeps!r}")
        self.system = system
        self.substeps = int(substeps)
        self.mujoco_model = build_mujoco_model(
            system, options, contact_configuration=contact_configuration
        )
        self._data = mujoco.MjData(self.mujoco_model.model)
        self._configuration = hqp.Configuration(system.model)
        self._set_limits(effort_limit)
        self._set_contact_rows()
        self._set_friction(viscous_friction, coulomb_friction)

    @classmethod
    def for_system(
        cls,
        system: CooperativeSystem,
        *,
        substeps: int = 1,
        contact_configuration: npt.ArrayLike | None = None,
        **options: object,
    ) -> MujocoPlant:
        """The plant of a system, with :class:`coop.MujocoOptions` given by keyword.

        Args:
            system: The cooperative system.
            substeps: MuJoCo steps per :meth:`step`.
            contact_configuration: Where the tip spheres touch (the scenario's ``q0``).
            **options: Fields of :class:`coop.MujocoOptions` (``contacts``,
                ``friction_coefficient``, ``cone``...).

        Returns:
            The plant.
        """
        return cls(
            system,
            MujocoOptions(**options),  # type: ignore[arg-type]
            substeps=substeps,
            contact_configuration=contact_configuration,
        )

    @property
    def options(self) -> MujocoOptions:
        """How the model was built."""
        return self.mujoco_model.options

    @property
    def effort_limit(self) -> Array:
        """Torque bounds [N m], shape (nv,), read-only."""
        return self._effort_limit

    def _set_limits(self, effort_limit: npt.ArrayLike | None) -> None:
        model = self.system.model
        nv = model.nv
        limits = np.array(model.effortLimit if effort_limit is None else effort_limit, float)
        if limits.shape != (nv,):
            raise DynamicsError(
                f"MujocoPlant: effort_limit must have shape ({nv},), got {limits.shape}"
            )
        actuated = self.system.actuated_v
        if np.isnan(limits[actuated]).any() or (limits[actuated] <= 0).any():
            raise DynamicsError(
                "MujocoPlant: every actuated coordinate needs an effort limit > 0 [N m] "
                f"(inf for none), got {limits[actuated].tolist()}"
            )
        self._unactuated = np.setdiff1d(np.arange(nv), actuated)
        limits[self._unactuated] = 0.0
        limits.setflags(write=False)
        self._effort_limit = limits

    def _set_friction(self, viscous: float, coulomb: float) -> None:
        """Joint friction on the actuated dofs, as MuJoCo's own damping and friction loss."""
        for name, value in (("viscous_friction", viscous), ("coulomb_friction", coulomb)):
            if not (is_positive(value) or value == 0.0):
                raise DynamicsError(f"MujocoPlant: {name} must be >= 0, got {value!r}")
        if viscous == 0.0 and coulomb == 0.0:
            return
        model = self.mujoco_model.model
        dofs = self.mujoco_model.dof_index[self.system.actuated_v]
        model.dof_damping[dofs] = viscous
        model.dof_frictionloss[dofs] = coulomb

    def _set_contact_rows(self) -> None:
        system = self.system
        self.contact_rows = [contact.rows for contact in system.contacts]
        # The system contact of each MuJoCo geom that is a tip sphere (-1 for the others).
        self._contact_of_geom = np.full(self.mujoco_model.model.ngeom, -1, dtype=np.intp)
        for k, info in enumerate(self.mujoco_model.contacts):
            if info.tip_geom_id >= 0:
                self._contact_of_geom[info.tip_geom_id] = k

    def reset(self) -> None:
        """Forget MuJoCo's solver warm start (the plant holds no other state)."""
        mujoco.mj_resetData(self.mujoco_model.model, self._data)

    def saturate(self, tau: npt.ArrayLike) -> tuple[Array, BoolArray]:
        """Clip torques at the effort limits.

        Args:
            tau: Requested torques, shape (nv,) [N m]; zero on the object's coordinates.

        Returns:
            ``(applied, saturated)``, both shape (nv,).

        Raises:
            DynamicsError: Wrong shape, NaN or inf, or torque on an unactuated coordinate.
        """
        nv = self.system.model.nv
        tau_array = np.asarray(tau, dtype=float)
        if tau_array.shape != (nv,):
            raise DynamicsError(f"MujocoPlant: tau must have shape ({nv},), got {tau_array.shape}")
        if not np.isfinite(tau_array).all():
            raise DynamicsError("MujocoPlant: tau contains NaN or inf")
        if np.count_nonzero(tau_array[self._unactuated]):
            raise DynamicsError(
                "MujocoPlant: tau must be zero on the unactuated coordinates "
                f"{self._unactuated.tolist()} (the object), got "
                f"{tau_array[self._unactuated].tolist()}"
            )
        applied = np.clip(tau_array, -self._effort_limit, self._effort_limit)
        return applied, applied != tau_array

    def step(
        self,
        q: npt.ArrayLike,
        v: npt.ArrayLike,
        tau: npt.ArrayLike,
        dt: float,
        *,
        contact_jacobian: npt.ArrayLike | None = None,
        external_force: npt.ArrayLike | None = None,
    ) -> MujocoStep:
        """Advance the state by ``dt`` under the (saturated) torques.

        Args:
            q: Configuration, pinocchio's convention, shape (nq,).
            v: Velocity, pinocchio's convention, shape (nv,).
            tau: Requested torques, shape (nv,) [N m]; zero on the object's coordinates.
            dt: Step [s], > 0; ``substeps`` MuJoCo steps of ``dt / substeps``.
            contact_jacobian: ``J_Phi`` at ``q`` if the caller has it, shape (r, nv): used
                to express weld forces in the project's rows (computed here if ``None``).
            external_force: A generalized force in pinocchio's coordinates added to the
                applied torques (not saturated), shape (nv,); e.g. a wrench on the object.

        Returns:
            The :class:`MujocoStep`.

        Raises:
            DynamicsError: Bad shapes, NaN, a non-unit quaternion, torque on the object, a
                non-positive ``dt``, or a state MuJoCo could not step (its warning).
        """
        if not is_positive(dt):
            raise DynamicsError(f"MujocoPlant.step: dt must be finite and > 0 [s], got {dt!r}")
        applied, saturated = self.saturate(tau)
        configuration = self._update(q, v)
        q0, v0 = configuration.q, configuration.v
        mj, data = self.mujoco_model, self._data
        model = mj.model
        model.opt.timestep = dt / self.substeps
        data.qpos[:], data.qvel[:] = to_mujoco(mj, q0, v0)
        drive = applied
        if external_force is not None:
            drive = applied + checked_vector(
                external_force, applied.size, "MujocoPlant.step: external_force", DynamicsError
            )
        data.qfrc_applied[:] = force_to_mujoco(mj, q0, drive)
        forces = ForceSum(self, q0)
        qddot = np.zeros(0)
        readings = None
        for substep in range(self.substeps):
            mujoco.mj_step1(model, data)
            touches = self._touches()
            if substep == 0:
                geometry = self._geometry(configuration, touches)
            mujoco.mj_step2(model, data)
            self._check_solver(dt)
            if substep == 0:
                qddot = acceleration_from_mujoco(mj, q0, v0, data.qacc)
            forces.add(data, touches)
        lam, normal, tangential = forces.mean(configuration, contact_jacobian)
        readings = ContactReadings(normal, tangential, *geometry)
        q_next, v_next = from_mujoco(mj, data.qpos, data.qvel)
        return MujocoStep(q_next, v_next, qddot, lam, lam, applied, saturated, readings)

    def _update(self, q: npt.ArrayLike, v: npt.ArrayLike) -> hqp.Configuration:
        try:
            self._configuration.update(q, v)
        except hqp.ConfigurationError as error:
            model = self.system.model
            raise DynamicsError(
                f"MujocoPlant: bad state (q must have shape ({model.nq},) with unit "
                f"quaternions, v ({model.nv},), both finite): {error}"
            ) from None
        return self._configuration

    def _check_solver(self, dt: float) -> None:
        data = self._data
        if not (np.isfinite(data.qacc).all() and np.isfinite(data.qvel).all()):
            warnings = [
                mujoco.mjtWarning(i).name for i, w in enumerate(data.warning) if w.number > 0
            ]
            raise DynamicsError(
                f"MujocoPlant.step: MuJoCo's step of {dt / self.substeps:g} s diverged "
                f"(non-finite accelerations; MuJoCo's warnings: {warnings or 'none'})"
            )

    def _geometry(
        self, configuration: hqp.Configuration, touches: dict[int, list[tuple[int, float]]]
    ) -> tuple[Array, Array, Array, Array, BoolArray]:
        """Gap, drifts, slip speed and touch of every contact at the start state.

        Read after MuJoCo's position and velocity stages of the first substep.
        """
        mj, data = self.mujoco_model, self._data
        model = mj.model
        count = len(mj.contacts)
        gap, drift, point_drift, slip = (np.zeros(count) for _ in range(4))
        touching = np.ones(count, dtype=bool)
        oMf = configuration.data.oMf
        positions, distances = data.contact.pos, data.contact.dist
        for k, (contact, info) in enumerate(zip(self.system.contacts, mj.contacts, strict=True)):
            task = contact.task
            normal = task.compute_normal_in_world(configuration)
            p_b = oMf[task.frame_b_id].translation
            offset = oMf[task.frame_a_id].translation - p_b
            drift[k] = tangential_norm(offset, normal)
            where = p_b
            if info.model != "contact":
                gap[k] = float(normal @ offset)
                point_drift[k] = drift[k]
            elif k in touches:  # the deepest of its MuJoCo contacts
                deepest = min(touches[k], key=lambda pair: distances[pair[0]])[0]
                gap[k] = float(distances[deepest])
                where = np.array(positions[deepest])
                point_drift[k] = tangential_norm(where - p_b, normal)
            else:
                touching[k] = False
                gap[k] = mujoco.mj_geomDistance(
                    model, data, info.tip_geom_id, info.surface_geom_id, 1.0, None
                )
                point_drift[k] = math.nan
            relative = point_velocity(model, data, info.tip_body_id, where) - point_velocity(
                model, data, info.surface_body_id, where
            )
            slip[k] = tangential_norm(relative, normal)
        return gap, drift, point_drift, slip, touching

    def _touches(self) -> dict[int, list[tuple[int, float]]]:
        """The MuJoCo contacts of each touching tip: ``{k: [(index, sign)]}``.

        ``sign`` is -1 when the tip is geom1 (MuJoCo's contact force acts on geom2, along the
        normal from geom1 to geom2), +1 when it is geom2.
        """
        data = self._data
        if data.ncon == 0:
            return {}
        first = self._contact_of_geom[data.contact.geom1]
        second = self._contact_of_geom[data.contact.geom2]
        touches: dict[int, list[tuple[int, float]]] = {}
        for i in np.flatnonzero((first >= 0) | (second >= 0)).tolist():
            k, sign = (int(first[i]), -1.0) if first[i] >= 0 else (int(second[i]), 1.0)
            touches.setdefault(k, []).append((i, sign))
        return touches

