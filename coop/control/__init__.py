"""Per-arm controllers.

The model-free force-motion law (paper Eq. 13) and the computed-torque baseline.
"""

from coop.control.computed_torque import (
    ComputedTorqueCommand,
    ComputedTorqueController,
    ComputedTorqueGains,
)
from coop.control.force_motion import (
    ArmChannel,
    ArmSignals,
    ForceMotionCommand,
    ForceMotionController,
    ForceMotionGains,
    ForceMotionState,
    damping_for_sampling,
    smooth_sign,
)

__all__ = [
    "ArmChannel",
    "ArmSignals",
    "ComputedTorqueCommand",
    "ComputedTorqueController",
    "ComputedTorqueGains",
    "ForceMotionCommand",
    "ForceMotionController",
    "ForceMotionGains",
    "ForceMotionState",
    "damping_for_sampling",
    "smooth_sign",
]
