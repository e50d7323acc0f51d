"""Tasks of the differential-IK QP, one class per file (see ``wbc.tasks.base``)."""

from wbc.tasks.base import Objective, Task

__all__ = ["Objective", "Task"]
