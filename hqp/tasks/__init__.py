"""Robot-level tasks: each turns a :class:`hqp.Configuration` into hqp rows."""

from hqp.tasks.contact_task import CONTACT_ROWS, ContactKind, ContactTask
from hqp.tasks.frame_task import ORIENTATION_ONLY, POSITION_ONLY, FrameTask
from hqp.tasks.task import Task

__all__ = [
    "CONTACT_ROWS",
    "ContactKind",
    "ContactTask",
    "FrameTask",
    "ORIENTATION_ONLY",
    "POSITION_ONLY",
    "Task",
]
