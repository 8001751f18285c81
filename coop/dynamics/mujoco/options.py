"""How a :class:`coop.CooperativeSystem` becomes a MuJoCo model: :class:`MujocoOptions`.

The contact modes, the cone types, the constants the MJCF is built with and the error MuJoCo's
refusals become. What each option does to the model is in :mod:`coop.dynamics.mujoco.mjcf`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from coop._checks import is_count, is_positive
from coop.dynamics.constrained_dynamics import BaumgarteGains
from coop.exceptions import DynamicsError

ContactMode = Literal["bilateral", "friction"]
"""How the system's contacts enter the MuJoCo model."""

ConeType = Literal["pyramidal", "elliptic"]
"""MuJoCo's friction cones: the pyramid of ``2 (condim - 1)`` edges, or the exact cone."""

CONTACT_MODES: tuple[str, ...] = ("bilateral", "friction")
CONE_TYPES: tuple[str, ...] = ("pyramidal", "elliptic")

HARDEST_IMPEDANCE = 0.9999
"""MuJoCo's largest constraint impedance ``d`` (``mjMAXIMP``): the hardest constraint."""

WELD_TORQUESCALE = 100.0
"""``torquescale`` [m] of the weld equalities. It scales the weld's rotation rows (residual and
Jacobian alike, so the Baumgarte error dynamics are unchanged) but not MuJoCo's diagonal
approximation of their inverse inertia, from which the constraint's softness is made: the
rotation rows end up 1e4 times harder relative to their inertia. Measured on two_panda: the
constrained accelerations move from 4e-2 (torquescale 1) to 2e-4 (100) of a hard solve."""

TIP_CONTACT_MARGIN = 1e-6
"""``margin`` [m] of the tip contacts. MuJoCo includes a contact when its distance is below
the margin and its reference pushes the surfaces to the margin's distance (``gap`` does not
shift that, measured on MuJoCo 4.1), so the margin acts as a 1 um thicker sphere: enough for
a tip that touches exactly (distance +-1e-16 m at the start) to be a contact from the first
step, and negligible against the contact's own compliance (about 15 um at 30 N)."""


class MujocoModelError(DynamicsError):
    """MuJoCo refused the model built from a system, or the system cannot be expressed.

    Attributes:
        body: Name of the MuJoCo body (= pinocchio joint, ``"world"`` for static geoms) the
            failure concerns, or ``None`` when MuJoCo names none.
        mujoco_message: MuJoCo's own message, or ``None`` when the failure is found before
            compiling.
    """

    def __init__(
        self, message: str, *, body: str | None = None, mujoco_message: str | None = None
    ) -> None:
        super().__init__(message)
        self.body = body
        self.mujoco_message = mujoco_message


@dataclass(frozen=True)
class MujocoOptions:
    """How a system becomes a MuJoCo model.

    Attributes:
        contacts: ``"bilateral"`` (equalities, what Eq. 12 models) or ``"friction"``
            (unilateral frictional tip contacts; rigid grasps stay welds).
        friction_coefficient: Coulomb coefficient ``mu`` of the tip contacts and of every
            collision pair [-], finite and > 0. Default 0.8 (issue 9's case).
        cone: ``"elliptic"`` (default: the exact Coulomb cone) or ``"pyramidal"`` (4 edges
            for ``condim`` 3, which inscribes the cone: a tangential force at 45 degrees
            to the pyramid's edges may only reach ``mu / sqrt(2)`` of the normal force).
        tip_radius: Radius of the tip spheres of frictional contacts [m], > 0. Default 1 cm.
        contact_solref: ``solref`` (time constant [s], damping ratio) of frictional contacts
            and collision pairs; the default, 4 ms and critical damping, is four of the
            scenarios' 1 ms steps (MuJoCo asks for at least two).
        contact_solimp: ``solimp`` ``(d0, d_width, width [m])`` of frictional contacts and
            collision pairs.
        impratio: MuJoCo's ratio of frictional to normal impedance (elliptic cones only);
            > 1 makes friction harder than the normal direction.
        noslip_iterations: Iterations of MuJoCo's noslip post-processor (0: off), which
            removes the creep that MuJoCo's soft friction allows inside the cone. Default
            20: without it the side tips of three_pa10 creep at about 0.9 mm/s while the
            grasp is held still (elliptic cones, mu 0.8), with it they move less than 1 um
            in 3 s (measured; a harder ``contact_solimp`` or ``impratio`` 10 only slows the
            creep, to 0.17 and 0.09 mm/s).
        baumgarte: Gains the equality constraints reproduce (see the module docstring).
        joint_limits: Model the joints' position limits as MuJoCo joint limits.
        solver_tolerance: MuJoCo's solver tolerance (Newton).
        solver_iterations: MuJoCo's largest number of solver iterations.
    """

    contacts: ContactMode = "bilateral"
    friction_coefficient: float = 0.8
    cone: ConeType = "elliptic"
    tip_radius: float = 0.01
    contact_solref: tuple[float, float] = (0.004, 1.0)
    contact_solimp: tuple[float, float, float] = (0.95, 0.99, 0.001)
    impratio: float = 1.0
    noslip_iterations: int = 20
    baumgarte: BaumgarteGains = field(default_factory=BaumgarteGains)
    joint_limits: bool = True
    solver_tolerance: float = 1e-12
    solver_iterations: int = 200

    def __post_init__(self) -> None:
        owner = "MujocoOptions"
        if self.contacts not in CONTACT_MODES:
            raise DynamicsError(
                f"{owner}: contacts={self.contacts!r} is not one of {list(CONTACT_MODES)}"
            )
        if self.cone not in CONE_TYPES:
            raise DynamicsError(f"{owner}: cone={self.cone!r} is not one of {list(CONE_TYPES)}")
        for name in ("friction_coefficient", "tip_radius", "impratio", "solver_tolerance"):
            value = getattr(self, name)
            if not is_positive(value):
                raise DynamicsError(f"{owner}: {name} must be finite and > 0, got {value!r}")
        for name, size in (("contact_solref", 2), ("contact_solimp", 3)):
            value = np.asarray(getattr(self, name), dtype=float)
            if value.shape != (size,) or not np.isfinite(value).all():
                raise DynamicsError(
                    f"{owner}: {name} must be {size} finite values, got {getattr(self, name)!r}"
                )
        timeconst, damping = self.contact_solref
        if timeconst <= 0 or damping <= 0:
            raise DynamicsError(
                f"{owner}: contact_solref must be (time constant > 0 [s], damping ratio > 0), "
                f"got {self.contact_solref!r}"
            )
        d0, d_width, width = self.contact_solimp
        if not (0 < d0 < 1 and 0 < d_width < 1 and width >= 0):
            raise DynamicsError(
                f"{owner}: contact_solimp must be (d0 in (0, 1), d_width in (0, 1), width >= 0 "
                f"[m]), got {self.contact_solimp!r}"
            )
        for name, least in (("noslip_iterations", 0), ("solver_iterations", 1)):
            value = getattr(self, name)
            if not is_count(value, least):
                raise DynamicsError(f"{owner}: {name} must be an int >= {least}, got {value!r}")
        if not isinstance(self.baumgarte, BaumgarteGains):
            raise DynamicsError(f"{owner}: baumgarte must be a BaumgarteGains")

