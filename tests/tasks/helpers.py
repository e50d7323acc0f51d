"""Shared checks of the task tests: Jacobian against finite differences, closed-loop descent, base formula."""

from __future__ import annotations

import numpy as np

from tests.conftest import central_difference
from wbc.robot import RobotModel
from wbc.tasks.base import Objective, Task


def fd_jacobian_error(task: Task, robot: RobotModel, q: np.ndarray, h: float = 1e-6) -> float:
    """max |J − ∂e/∂q| with ∂e/∂q by central differences of the task's own error, at q."""
    def error(x: np.ndarray) -> np.ndarray:
        robot.update(x)
        return task.compute_error(robot).copy()

    J_fd = central_difference(error, q, h)
    robot.update(q)
    return float(np.abs(task.compute_jacobian(robot) - J_fd).max())


def generic_objective(task: Task, robot: RobotModel) -> Objective:
    """The base-class formula, to compare with a task's faster override."""
    return Task.compute_qp_objective(task, robot)


def descend(task: Task, robot: RobotModel, q: np.ndarray, steps: int = 20, damping: float = 1e-6
            ) -> tuple[float, float]:
    """‖e‖ before and after iterating Δq = −(H + damping·I)⁻¹ c from q with the task alone."""
    robot.update(q)
    start = float(np.linalg.norm(task.compute_error(robot)))
    for _ in range(steps):
        objective = task.compute_qp_objective(robot)
        dq = -np.linalg.solve(objective.H + damping * np.eye(robot.nv), objective.c)
        q = np.clip(q + dq, robot.limits.q_min, robot.limits.q_max)
        robot.update(q)
    return start, float(np.linalg.norm(task.compute_error(robot)))
