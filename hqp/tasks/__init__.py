"""Robot-level tasks: each turns a :class:`hqp.Configuration` into hqp rows."""

from hqp.tasks.acceleration_limits import AccelerationLimits
from hqp.tasks.collision_avoidance import CollisionAvoidance, PairDistanceTask
from hqp.tasks.collision_barrier import CollisionBarrier
from hqp.tasks.com_task import ComTask
from hqp.tasks.configuration_limits import ConfigurationLimits
from hqp.tasks.contact_task import CONTACT_ROWS, ContactKind, ContactTask
from hqp.tasks.damping_task import DampingTask
from hqp.tasks.frame_task import ORIENTATION_ONLY, POSITION_ONLY, FrameTask, PoseTask
from hqp.tasks.joint_coupling_task import JointCouplingTask
from hqp.tasks.joint_limits import JointBoundsTask, JointLimits
from hqp.tasks.low_acceleration_task import LowAccelerationTask
from hqp.tasks.posture_task import PostureTask
from hqp.tasks.relative_frame_task import RelativeFrameTask
from hqp.tasks.task import EqualityTask, InequalityTask, Task
from hqp.tasks.velocity_limits import VelocityLimits

__all__ = [
    "AccelerationLimits",
    "CONTACT_ROWS",
    "CollisionAvoidance",
    "CollisionBarrier",
    "ComTask",
    "ConfigurationLimits",
    "ContactKind",
    "ContactTask",
    "DampingTask",
    "EqualityTask",
    "FrameTask",
    "InequalityTask",
    "JointBoundsTask",
    "JointCouplingTask",
    "JointLimits",
    "LowAccelerationTask",
    "ORIENTATION_ONLY",
    "POSITION_ONLY",
    "PairDistanceTask",
    "PoseTask",
    "PostureTask",
    "RelativeFrameTask",
    "Task",
    "VelocityLimits",
]
