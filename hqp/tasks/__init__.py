"""Robot-level tasks: each turns a :class:`hqp.Configuration` into hqp rows."""

from hqp.tasks.collision_avoidance import CollisionAvoidance
from hqp.tasks.contact_task import CONTACT_ROWS, ContactKind, ContactTask
from hqp.tasks.frame_task import ORIENTATION_ONLY, POSITION_ONLY, FrameTask
from hqp.tasks.joint_limits import JointLimits
from hqp.tasks.posture_task import PostureTask
from hqp.tasks.task import EqualityTask, InequalityTask, Task

__all__ = [
    "CONTACT_ROWS",
    "CollisionAvoidance",
    "ContactKind",
    "ContactTask",
    "EqualityTask",
    "FrameTask",
    "InequalityTask",
    "JointLimits",
    "ORIENTATION_ONLY",
    "POSITION_ONLY",
    "PostureTask",
    "Task",
]
