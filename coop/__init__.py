"""coop: cooperative manipulation by redundant arms on top of :mod:`hqp`.

:func:`build_system` puts every arm (:func:`pa10_arm`, :func:`panda_arm` or any
:class:`ArmSpec`) and the held object in one pinocchio model (the object a free-flyer, the arms
branches of the same tree) with one coal geometry model, the contact tasks and the collision
pairs; :func:`solve_initial_configuration` closes the contacts; :func:`internal_contact_forces`
and :func:`load_contact_forces` give the desired contact forces; :func:`three_pa10`,
:func:`two_panda` and :func:`pa10_wall` return ready :class:`Scenario` s.
"""

from coop.arms import PANDA_READY, ArmSpec, LoadedArm, load_arm, merge_capsules, pa10_arm, panda_arm
from coop.contact_forces import (
    DEFAULT_SQUEEZE,
    grasp_matrix,
    internal_contact_forces,
    load_contact_forces,
    normal_force_matrix,
    object_gravity_wrench,
)
from coop.exceptions import (
    ContactForceError,
    CoopError,
    InitialConfigurationError,
    ModelLoadError,
    SystemDefinitionError,
)
from coop.initial_configuration import solve_initial_configuration
from coop.pa10 import PA10_ARMATURE, PA10_JOINTS, PA10_TIP_FRAME, load_pa10, pa10_urdf_path
from coop.scenarios import Scenario, pa10_planar_posture, pa10_wall, three_pa10, two_panda
from coop.specs import CONTACT_KINDS, ContactKind, ContactSpec, ObjectSpec, ObstacleSpec
from coop.system import (
    ArmInfo,
    Contact,
    CooperativeSystem,
    ObjectInfo,
    Obstacle,
    build_system,
)

__all__ = [
    "CONTACT_KINDS",
    "DEFAULT_SQUEEZE",
    "PA10_ARMATURE",
    "PA10_JOINTS",
    "PA10_TIP_FRAME",
    "PANDA_READY",
    "ArmInfo",
    "ArmSpec",
    "Contact",
    "ContactForceError",
    "ContactKind",
    "ContactSpec",
    "CoopError",
    "CooperativeSystem",
    "InitialConfigurationError",
    "LoadedArm",
    "ModelLoadError",
    "ObjectInfo",
    "ObjectSpec",
    "Obstacle",
    "ObstacleSpec",
    "Scenario",
    "SystemDefinitionError",
    "build_system",
    "grasp_matrix",
    "internal_contact_forces",
    "load_contact_forces",
    "normal_force_matrix",
    "object_gravity_wrench",
    "load_arm",
    "load_pa10",
    "merge_capsules",
    "pa10_arm",
    "pa10_planar_posture",
    "pa10_wall",
    "pa10_urdf_path",
    "panda_arm",
    "solve_initial_configuration",
    "three_pa10",
    "two_panda",
]
