"""The plant: constrained dynamics (paper Eq. 12) and their integration."""

from coop.dynamics.constrained_dynamics import (
    BaumgarteGains,
    ConstrainedDynamics,
    ContactTerms,
    KKTSolution,
    ProximalSettings,
    compute_constrained_dynamics,
    compute_contact_terms,
    solve_kkt,
)
from coop.dynamics.disturbances import (
    PlantDisturbances,
    WrenchPulse,
    plant_model,
)
from coop.dynamics.mujoco import (
    MujocoContact,
    MujocoModel,
    MujocoModelError,
    MujocoOptions,
    MujocoPlant,
    MujocoStep,
    build_mujoco_model,
)
from coop.dynamics.simulator import (
    INTEGRATORS,
    SimulationStep,
    Simulator,
)

__all__ = [
    "BaumgarteGains",
    "ConstrainedDynamics",
    "ContactTerms",
    "INTEGRATORS",
    "KKTSolution",
    "MujocoContact",
    "MujocoModel",
    "MujocoModelError",
    "MujocoOptions",
    "MujocoPlant",
    "MujocoStep",
    "PlantDisturbances",
    "ProximalSettings",
    "SimulationStep",
    "Simulator",
    "WrenchPulse",
    "build_mujoco_model",
    "compute_constrained_dynamics",
    "compute_contact_terms",
    "plant_model",
    "solve_kkt",
]
