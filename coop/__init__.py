"""coop: cooperative manipulation by redundant arms on top of :mod:`hqp`.

:func:`build_system` puts every arm (:func:`pa10_arm`, :func:`panda_arm` or any
:class:`ArmSpec`) and the held object in one pinocchio model (the object a free-flyer, the arms
branches of the same tree) with one coal geometry model, the contact tasks and the collision
pairs; :func:`solve_initial_configuration` closes the contacts; :func:`internal_contact_forces`
and :func:`load_contact_forces` give the desired contact forces; :func:`three_pa10`,
:func:`two_panda` and :func:`pa10_wall` return ready :class:`Scenario` s.
:func:`compute_constrained_dynamics` solves the constrained dynamics (paper Eq. 12) and
:class:`Simulator` integrates them; :class:`ForceMotionController` is the model-free
force-motion law (Eq. 13) and :class:`ComputedTorqueController` the model-based baseline.
:func:`plot_trajectories` draws planner runs as PNG figures and :func:`write_html_animation`
writes them as one self-contained HTML animation.
"""

from coop.animation import animation_html, write_html_animation
from coop.arms import PANDA_READY, ArmSpec, LoadedArm, load_arm, merge_capsules, pa10_arm, panda_arm
from coop.computed_torque_controller import (
    ComputedTorqueCommand,
    ComputedTorqueController,
    ComputedTorqueGains,
)
from coop.constrained_dynamics import (
    BaumgarteGains,
    ConstrainedDynamics,
    ContactTerms,
    KKTSolution,
    ProximalSettings,
    compute_constrained_dynamics,
    compute_contact_terms,
    solve_kkt,
)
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
    ControllerError,
    CoopError,
    DynamicsError,
    InitialConfigurationError,
    ModelLoadError,
    SystemDefinitionError,
    VisualizationError,
)
from coop.force_motion_controller import (
    ArmChannel,
    ArmSignals,
    ForceMotionCommand,
    ForceMotionController,
    ForceMotionGains,
    ForceMotionState,
    damping_for_sampling,
    smooth_sign,
)
from coop.initial_configuration import solve_initial_configuration
from coop.iterative_planner import IterativePlanner
from coop.metrics import Metrics, compute_metrics
from coop.pa10 import PA10_ARMATURE, PA10_JOINTS, PA10_TIP_FRAME, load_pa10, pa10_urdf_path
from coop.planning_stack import PlannerError, PlannerSettings, PlanningStack
from coop.plots import plot_trajectories
from coop.scenarios import Scenario, pa10_planar_posture, pa10_wall, three_pa10, two_panda
from coop.simulator import INTEGRATORS, SimulationStep, Simulator
from coop.specs import CONTACT_KINDS, ContactKind, ContactSpec, ObjectSpec, ObstacleSpec
from coop.system import (
    ArmInfo,
    Contact,
    CooperativeSystem,
    ObjectInfo,
    Obstacle,
    build_system,
)
from coop.trajectory import Trajectory
from coop.two_stage_planner import Round, TwoStagePlanner, TwoStageResult

__all__ = [
    "IterativePlanner",
    "Metrics",
    "PlannerError",
    "PlannerSettings",
    "PlanningStack",
    "Round",
    "Trajectory",
    "TwoStagePlanner",
    "TwoStageResult",
    "compute_metrics",
    "ArmChannel",
    "ArmSignals",
    "BaumgarteGains",
    "ComputedTorqueCommand",
    "ComputedTorqueController",
    "ComputedTorqueGains",
    "ConstrainedDynamics",
    "ContactTerms",
    "ControllerError",
    "DynamicsError",
    "ForceMotionCommand",
    "ForceMotionController",
    "ForceMotionGains",
    "ForceMotionState",
    "INTEGRATORS",
    "KKTSolution",
    "ProximalSettings",
    "SimulationStep",
    "Simulator",
    "compute_constrained_dynamics",
    "compute_contact_terms",
    "damping_for_sampling",
    "smooth_sign",
    "solve_kkt",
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
    "VisualizationError",
    "animation_html",
    "plot_trajectories",
    "write_html_animation",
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
