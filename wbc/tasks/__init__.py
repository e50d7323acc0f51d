"""Tasks of the differential-IK QP, one class per file (see ``wbc.tasks.task``)."""

from wbc.tasks.damping import DampingTask
from wbc.tasks.ellipsoid_alignment import EllipsoidAlignmentTask
from wbc.tasks.frame import FrameTask
from wbc.tasks.manipulability import ManipulabilityTask
from wbc.tasks.mobile_base import BaseTask
from wbc.tasks.posture import PostureTask
from wbc.tasks.relative_frame import RelativeFrameTask
from wbc.tasks.task import Objective, Task

__all__ = [
    "BaseTask",
    "DampingTask",
    "EllipsoidAlignmentTask",
    "FrameTask",
    "ManipulabilityTask",
    "Objective",
    "PostureTask",
    "RelativeFrameTask",
    "Task",
]
