"""Per-arm controllers.

The model-free force-motion law (paper Eq. 13; :func:`force_motion_torque` term by term,
:class:`ForceMotionController` the stateful, fused controller) and the computed-torque
baseline, both reading their arm through an :class:`ArmChannel`.
"""

from coop.control.arm_controller import ArmController
from coop.control.channel import ArmChannel, ArmReading, ArmSignals
from coop.control.computed_torque import (
    ComputedTorqueCommand,
    ComputedTorqueController,
    ComputedTorqueGains,
)
from coop.control.force_motion import ForceMotionController
from coop.control.force_motion_law import (
    ForceMotionCommand,
    ForceMotionGains,
    ForceMotionState,
    damping_for_sampling,
    force_motion_torque,
    smooth_sign,
)

__all__ = [
    "ArmChannel",
    "ArmController",
    "ArmReading",
    "ArmSignals",
    "ComputedTorqueCommand",
    "ComputedTorqueController",
    "ComputedTorqueGains",
    "ForceMotionCommand",
    "ForceMotionController",
    "ForceMotionGains",
    "ForceMotionState",
    "damping_for_sampling",
    "force_motion_torque",
    "smooth_sign",
]
