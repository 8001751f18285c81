r"""The MuJoCo model of a :class:`coop.CooperativeSystem`, built by program (MJCF).

One MuJoCo body per pinocchio joint, placed at ``model.jointPlacements[i]`` in its parent's
body, with the joint's axis, range and armature (``model.armature``), and pinocchio's inertia
(mass, centre of mass, full rotational inertia about it); the object's free joint; gravity;
the collision model's shapes (capsules, spheres, boxes, cylinders) as geoms; and the contacts:

* ``contacts="bilateral"`` (what Eq. 12 models): a ``connect`` equality between the tip site
  and the contact-point site for a ``"point"`` contact, a ``weld`` between the two frames for
  a ``"rigid"`` one. Their reference acceleration is the project's Baumgarte stabiliser,
  exactly: ``solref = (-kp d, -kd d)`` (MuJoCo's direct stiffness/damping form) gives
  :math:`a_{ref} = -(k_d/d) J v - (k_p/d^2)\,d\,r = -k_d J v - k_p r` with the impedance
  ``d`` constant at ``solimp = (d, d, ...)``, and ``d = 0.9999`` is the hardest MuJoCo allows
  (the constraint force is then :math:`(1 - d)` away from a hard KKT solve).
* ``contacts="friction"`` (what real tips have): every ``"point"`` contact becomes a unilateral
  frictional contact between a sphere on the tip and the surface's geom (Coulomb friction
  ``friction_coefficient``, pyramidal or elliptic cone, ``condim`` 3: sliding friction, no
  torsional or rolling resistance, as a point contact). The sphere, of radius ``tip_radius``
  (1 cm by default), is fixed on the tip's body so that it touches the surface at the tip
  point in ``contact_configuration`` (the scenario's ``q0``: its centre one radius out along
  the outward normal there), or else with its surface point on the tip frame's +z axis (the
  direction the tool approaches along, docs/architecture.md). Either way the contact point is
  the tip point only at that orientation: once the tip turns by :math:`\theta` against the
  surface the sphere rolls, the contact point moves :math:`r \sin\theta` from the tip point,
  and the tip point stands :math:`r (1 - \cos\theta)` off the surface (what
  :class:`coop.ContactReadings` reports as the two drifts and the gap). ``"rigid"`` grasps
  stay ``weld`` equalities (a grasp, not a touch: issue 9), and ``"frictionless"`` contacts
  become frictionless unilateral contacts (``condim`` 1).

Collisions: exactly the collision model's pairs (:func:`coop.build_system`'s "pairs that
matter", which leave out the link that carries a tip against the surface it touches), as
explicit MuJoCo pairs; every other geom pair is filtered out (``contype = conaffinity = 0``),
so an arm's own links never touch each other, as in the project's model.

Joint limits are MuJoCo joint limits (hard stops, a unilateral constraint) unless
``joint_limits=False``; torques are applied as generalised forces (``qfrc_applied``) by
:class:`coop.MujocoPlant`, after its own saturation, so the model has no actuators.
"""

from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET
from collections.abc import Sequence

import coal
import mujoco
import numpy as np
import numpy.typing as npt
import pinocchio as pin

from coop.dynamics.mujoco.options import (
    HARDEST_IMPEDANCE,
    TIP_CONTACT_MARGIN,
    WELD_TORQUESCALE,
    MujocoModelError,
    MujocoOptions,
)
from coop.exceptions import DynamicsError
from coop.model.system import ArmInfo, ContactInfo, CooperativeSystem

Array = npt.NDArray[np.float64]


def system_to_mjcf(
    system: CooperativeSystem,
    options: MujocoOptions,
    *,
    timestep: float = 1e-3,
    contact_configuration: npt.ArrayLike | None = None,
) -> tuple[str, dict[str, str]]:
    """The MJCF text of ``system`` and the body that owns each named element.

    Args:
        system: The cooperative system.
        options: How to build it.
        timestep: MuJoCo's ``opt.timestep`` [s].
        contact_configuration: Where the tip spheres touch (see :func:`build_mujoco_model`).

    Returns:
        ``(xml, owners)``: the MJCF, and for every body, joint, geom and site name the name of
        the body it belongs to (for error messages).

    Raises:
        MujocoModelError: A joint type, geometry shape or contact MuJoCo cannot express here.
    """
    placements = None
    if contact_configuration is not None:
        q = np.asarray(contact_configuration, dtype=float)
        if q.shape != (system.model.nq,) or not np.isfinite(q).all():
            raise DynamicsError(
                f"build_mujoco_model: contact_configuration must be finite of shape "
                f"({system.model.nq},), got {q.shape}"
            )
        data = system.model.createData()
        pin.framesForwardKinematics(system.model, data, q)
        placements = data
    builder = _MjcfBuilder(system, options, timestep, placements)
    return builder.xml(), builder.owners


def compile_mjcf(xml: str, owners: dict[str, str] | None = None) -> mujoco.MjModel:
    """Compile MJCF text, turning MuJoCo's failure into a :class:`MujocoModelError`.

    Args:
        xml: The MJCF.
        owners: Body of each element name (from :func:`system_to_mjcf`), to name the body a
            failure concerns when MuJoCo names a geom, joint or site.

    Returns:
        The compiled model.

    Raises:
        MujocoModelError: MuJoCo's message and the body it concerns.
    """
    try:
        return mujoco.MjModel.from_xml_string(xml)
    except ValueError as error:
        message = str(error).strip()
        match = re.search(r"[Ee]lement name '([^']*)'", message)
        element = match.group(1) if match else None
        body = (owners or {}).get(element, element) if element is not None else None
        where = f"body {body!r}" if body is not None else "the model (MuJoCo names no body)"
        raise MujocoModelError(
            f"build_mujoco_model: MuJoCo cannot compile {where}: {message}",
            body=body,
            mujoco_message=message,
        ) from None


class _MjcfBuilder:
    """The MJCF tree of a system, in named steps."""

    def __init__(
        self,
        system: CooperativeSystem,
        options: MujocoOptions,
        timestep: float,
        contact_data: pin.Data | None,
    ):
        self.system, self.options = system, options
        self.contact_data = contact_data
        self.model = system.model
        self.owners: dict[str, str] = {}
        self.root = ET.Element("mujoco", model="coop")
        self._compiler_and_options(timestep)
        self.world = ET.SubElement(self.root, "worldbody")
        self.bodies: dict[int, ET.Element] = {0: self.world}
        self._bodies()
        self._geoms()
        self._sites()
        self.contact = ET.SubElement(self.root, "contact")
        self.equality = ET.SubElement(self.root, "equality")
        self._collision_pairs()
        self._contacts()

    def xml(self) -> str:
        ET.indent(self.root)
        return ET.tostring(self.root, encoding="unicode")

    def _body_name(self, joint: int) -> str:
        return "world" if joint == 0 else self.model.names[joint]

    def _compiler_and_options(self, timestep: float) -> None:
        ET.SubElement(
            self.root, "compiler", angle="radian", inertiafromgeom="false", autolimits="true",
            balanceinertia="false", boundmass="0", boundinertia="0",
        )
        options = self.options
        option = ET.SubElement(
            self.root, "option",
            timestep=_num(timestep),
            gravity=_vec(self.model.gravity.linear),
            integrator="Euler",
            cone=options.cone,
            solver="Newton",
            tolerance=_num(options.solver_tolerance),
            iterations=str(int(options.solver_iterations)),
            noslip_iterations=str(int(options.noslip_iterations)),
            impratio=_num(options.impratio),
            jacobian="dense",
        )
        ET.SubElement(option, "flag", warmstart="enable")
        ET.SubElement(self.root, "size", memory="64M")

    def _bodies(self) -> None:
        model = self.model
        for joint in range(1, model.njoints):
            parent = model.parents[joint]
            if parent not in self.bodies:
                raise MujocoModelError(f"build_mujoco_model: joint {joint} comes before its parent")
            name = model.names[joint]
            placement = model.jointPlacements[joint]
            body = ET.SubElement(
                self.bodies[parent], "body", name=name,
                pos=_vec(placement.translation), quat=_quat(placement.rotation),
            )
            self.bodies[joint] = body
            self.owners[name] = name
            self._inertial(body, joint)
            self._joint(body, joint)

    def _inertial(self, body: ET.Element, joint: int) -> None:
        inertia = self.model.inertias[joint]
        rotational = np.asarray(inertia.inertia)
        ET.SubElement(
            body, "inertial",
            pos=_vec(inertia.lever),
            mass=_num(inertia.mass),
            fullinertia=" ".join(
                _num(rotational[i, j]) for i, j in ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))
            ),
        )

    def _joint(self, body: ET.Element, joint: int) -> None:
        model = self.model
        name = model.names[joint]
        joint_model = model.joints[joint]
        kind = joint_model.shortname()
        if kind == "JointModelFreeFlyer":
            if model.parents[joint] != 0:
                raise MujocoModelError(
                    f"build_mujoco_model: the free-flyer joint {name!r} must hang from the "
                    "universe (MuJoCo's free joints are children of the world)", body=name,
                )
            ET.SubElement(body, "freejoint", name=name)
            return
        axes = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}
        if kind in ("JointModelRX", "JointModelRY", "JointModelRZ"):
            joint_type, axis = "hinge", axes[kind[-1]]
        elif kind in ("JointModelPX", "JointModelPY", "JointModelPZ"):
            joint_type, axis = "slide", axes[kind[-1]]
        elif kind in ("JointModelRevoluteUnaligned", "JointModelPrismaticUnaligned"):
            joint_type = "hinge" if "Revolute" in kind else "slide"
            axis = tuple(np.asarray(joint_model.extract().axis, dtype=float))
        else:
            raise MujocoModelError(
                f"build_mujoco_model: joint {name!r} is a {kind}; the MuJoCo model supports "
                "revolute and prismatic joints (axis-aligned or not) and one free flyer",
                body=name,
            )
        idx_q, idx_v = joint_model.idx_q, joint_model.idx_v
        attributes = {
            "name": name, "type": joint_type, "axis": _vec(axis),
            "armature": _num(model.armature[idx_v]), "damping": "0", "frictionloss": "0",
        }
        lower, upper = model.lowerPositionLimit[idx_q], model.upperPositionLimit[idx_q]
        if self.options.joint_limits and math.isfinite(lower) and math.isfinite(upper):
            attributes["range"] = f"{_num(lower)} {_num(upper)}"
            attributes["limited"] = "true"
        else:
            attributes["limited"] = "false"
        ET.SubElement(body, "joint", attributes)
        self.owners[name] = name

    def _geoms(self) -> None:
        for geometry in self.system.collision_model.geometryObjects:
            parent = geometry.parentJoint
            attributes = _shape(geometry.geometry, geometry.name, self._body_name(parent))
            placement = geometry.placement
            ET.SubElement(
                self.bodies[parent], "geom", name=geometry.name,
                pos=_vec(placement.translation), quat=_quat(placement.rotation),
                contype="0", conaffinity="0", group="1", **attributes,
            )
            self.owners[geometry.name] = self._body_name(parent)

    def _sites(self) -> None:
        model = self.model
        for arm in self.system.arms:
            self._site(arm.tip_frame, arm.tip_frame_id)
        for contact in self.system.contacts:
            self._site(contact.frame, model.getFrameId(contact.frame))

    def _site(self, name: str, frame_id: int) -> None:
        frame = self.model.frames[frame_id]
        placement = frame.placement  # in its parent joint's frame
        ET.SubElement(
            self.bodies[frame.parentJoint], "site", name=name, size="0.005",
            pos=_vec(placement.translation), quat=_quat(placement.rotation),
        )
        self.owners[name] = self._body_name(frame.parentJoint)

    def _pair_attributes(self, condim: int, margin: float = 0.0) -> dict[str, str]:
        options = self.options
        mu = options.friction_coefficient
        return {
            "condim": str(condim),
            "friction": f"{_num(mu)} {_num(mu)} 0 0 0",
            "solref": f"{_num(options.contact_solref[0])} {_num(options.contact_solref[1])}",
            "solimp": " ".join(_num(x) for x in options.contact_solimp),
            "margin": _num(margin), "gap": "0",
        }

    def _collision_pairs(self) -> None:
        geometries = self.system.collision_model.geometryObjects
        for pair in self.system.collision_model.collisionPairs:
            first, second = geometries[pair.first], geometries[pair.second]
            ET.SubElement(
                self.contact, "pair", name=f"collision:{first.name}:{second.name}",
                geom1=first.name, geom2=second.name, **self._pair_attributes(3),
            )

    def _contacts(self) -> None:
        system, options = self.system, self.options
        gains = options.baumgarte
        d = HARDEST_IMPEDANCE
        equality_attributes = {
            "solref": f"{_num(-gains.kp * d)} {_num(-gains.kd * d)}",
            "solimp": f"{_num(d)} {_num(d)} 0.001 0.5 2",
        }
        for contact in system.contacts:
            arm = system.arms[contact.arm]
            if contact.kind == "rigid":
                ET.SubElement(
                    self.equality, "weld", name=contact.name, site1=arm.tip_frame,
                    site2=contact.frame, torquescale=_num(WELD_TORQUESCALE),
                    **equality_attributes,
                )
            elif options.contacts == "bilateral":
                if contact.kind == "frictionless":
                    raise MujocoModelError(
                        f"build_mujoco_model: {contact.name} is frictionless (a tip on a plane, "
                        "1 row), which MuJoCo has no bilateral equality for; use "
                        "contacts='friction' (a frictionless unilateral contact)",
                        body=self._body_name(arm.tip_joint_id),
                    )
                ET.SubElement(
                    self.equality, "connect", name=contact.name, site1=arm.tip_frame,
                    site2=contact.frame, **equality_attributes,
                )
            else:
                self._tip_contact(contact, arm)

    def _surface_geom(self, contact_surface: str) -> str:
        if contact_surface == "object":
            return self.system.collision_model.geometryObjects[
                self.system.object.geometry_id  # type: ignore[union-attr]
            ].name
        return contact_surface  # obstacles are geometries named like their surface

    def _tip_contact(self, contact: ContactInfo, arm: ArmInfo) -> None:
        model = self.model
        tip = model.frames[arm.tip_frame_id]
        radius = self.options.tip_radius
        data = self.contact_data
        if data is None:
            centre = tip.placement.act(np.array([0.0, 0.0, -radius]))
        else:
            # One radius out along the outward normal from the tip point, in the tip's body.
            normal = data.oMf[contact.task.frame_b_id].rotation @ contact.task.normal
            world = data.oMf[arm.tip_frame_id].translation + radius * normal
            centre = data.oMi[tip.parentJoint].actInv(world)
        name = f"{contact.name}/tip"
        body = self._body_name(tip.parentJoint)
        ET.SubElement(
            self.bodies[tip.parentJoint], "geom", name=name, type="sphere", size=_num(radius),
            pos=_vec(centre), contype="0", conaffinity="0", group="2", rgba="0.9 0.2 0.2 1",
        )
        self.owners[name] = body
        condim = 1 if contact.kind == "frictionless" else 3
        ET.SubElement(
            self.contact, "pair", name=contact.name,
            geom1=name, geom2=self._surface_geom(contact.surface),
            **self._pair_attributes(condim, TIP_CONTACT_MARGIN),
        )


def _shape(shape: coal.CollisionGeometry, name: str, body: str) -> dict[str, str]:
    if isinstance(shape, coal.Capsule):
        return {"type": "capsule", "size": f"{_num(shape.radius)} {_num(shape.halfLength)}"}
    if isinstance(shape, coal.Cylinder):
        return {"type": "cylinder", "size": f"{_num(shape.radius)} {_num(shape.halfLength)}"}
    if isinstance(shape, coal.Sphere):
        return {"type": "sphere", "size": _num(shape.radius)}
    if isinstance(shape, coal.Box):
        return {"type": "box", "size": _vec(shape.halfSide)}
    raise MujocoModelError(
        f"build_mujoco_model: geometry {name!r} is a {type(shape).__name__}; the MuJoCo model "
        "supports capsules, cylinders, spheres and boxes",
        body=body,
    )


def _num(value: float) -> str:
    """A float in MJCF, exactly (``repr`` round-trips a double)."""
    return repr(float(value))


def _vec(values: Sequence[float] | Array) -> str:
    return " ".join(_num(x) for x in np.asarray(values, dtype=float).ravel())


def _quat(rotation: Array) -> str:
    """MuJoCo's w-first quaternion of a rotation matrix."""
    quaternion = pin.Quaternion(np.asarray(rotation, dtype=float))
    quaternion.normalize()
    return _vec((quaternion.w, quaternion.x, quaternion.y, quaternion.z))

