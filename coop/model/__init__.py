"""The cooperative model: one pinocchio/coal model of every arm and the object.

Arm and object specs, the system (:mod:`coop.model.system`) and its builder
(:mod:`coop.model.build`), its initial configuration, contact forces.
"""

from coop.model.arms import (
    PANDA_READY,
    ArmSpec,
    LoadedArm,
    load_arm,
    merge_capsules,
    pa10_arm,
    panda_arm,
)
from coop.model.build import (
    build_system,
)
from coop.model.contact_forces import (
    DEFAULT_SQUEEZE,
    SqueezeAndLoad,
    SqueezeLoad,
    grasp_matrix,
    internal_contact_forces,
    load_contact_forces,
    normal_force_matrix,
    object_gravity_wrench,
)
from coop.model.contact_readings import (
    ContactReadings,
    contact_readings,
)
from coop.model.grasp_forces import (
    ContactForceMaps,
    GraspForceOptimizer,
    GraspForces,
    GraspForceSettings,
    InfeasibleGraspError,
    contact_force_maps,
    object_wrench,
    optimize_grasp_forces,
)
from coop.model.initial_configuration import (
    solve_initial_configuration,
)
from coop.model.pa10 import (
    PA10_ARMATURE,
    PA10_JOINTS,
    PA10_TIP_FRAME,
    load_pa10,
    pa10_urdf_path,
)
from coop.model.poses import (
    pose_error,
)
from coop.model.reach import (
    Unreachable,
    find_unreachable_contact,
)
from coop.model.specs import (
    CONTACT_KINDS,
    ContactKind,
    ContactSpec,
    ObjectSpec,
    ObstacleSpec,
)
from coop.model.system import (
    ArmInfo,
    ContactInfo,
    CooperativeSystem,
    ObjectInfo,
    ObstacleInfo,
)

__all__ = [
    "ArmInfo",
    "ArmSpec",
    "CONTACT_KINDS",
    "ContactForceMaps",
    "ContactInfo",
    "ContactKind",
    "ContactReadings",
    "ContactSpec",
    "CooperativeSystem",
    "DEFAULT_SQUEEZE",
    "GraspForceOptimizer",
    "GraspForceSettings",
    "GraspForces",
    "InfeasibleGraspError",
    "LoadedArm",
    "ObjectInfo",
    "ObjectSpec",
    "ObstacleInfo",
    "ObstacleSpec",
    "PA10_ARMATURE",
    "PA10_JOINTS",
    "PA10_TIP_FRAME",
    "PANDA_READY",
    "SqueezeAndLoad",
    "SqueezeLoad",
    "Unreachable",
    "build_system",
    "contact_force_maps",
    "contact_readings",
    "find_unreachable_contact",
    "grasp_matrix",
    "internal_contact_forces",
    "load_arm",
    "load_contact_forces",
    "load_pa10",
    "merge_capsules",
    "normal_force_matrix",
    "object_gravity_wrench",
    "object_wrench",
    "optimize_grasp_forces",
    "pa10_arm",
    "pa10_urdf_path",
    "panda_arm",
    "pose_error",
    "solve_initial_configuration",
]
