"""Shared checks of the task tests: Jacobian against finite differences, closed-loop descent, base formula."""

from __future__ import annotations

import mink
import mujoco
import numpy as np

from tests.conftest import central_difference, random_q
from wbc.robot import RobotModel
from wbc.tasks import DampingTask, FrameTask, ManipulabilityTask, PostureTask, RelativeFrameTask
from wbc.tasks.ellipsoid_alignment import EllipsoidAlignmentTask
from wbc.tasks.mobile_base import BaseTask
from wbc.tasks.task import Objective, Task


def fd_jacobian_error(task: Task, robot: RobotModel, q: np.ndarray, h: float = 1e-6) -> float:
    """max |J − ∂e/∂q| with ∂e/∂q by central differences of the task's own error, at q."""
    def error(x: np.ndarray) -> np.ndarray:
        robot.update(x)
        return task.compute_error(robot).copy()

    J_fd = central_difference(error, q, h)
    robot.update(q)
    return float(np.abs(task.compute_jacobian(robot) - J_fd).max())


def generic_objective(task: Task, robot: RobotModel) -> Objective:
    """The dense formula of ``wbc.tasks.task`` from the task's error and Jacobian, H = JᵀWJ + μI and
    c = gain·JᵀWe, e the error the QP uses (``Task.saturated_error``), to compare with a task's objective (whatever
    its form)."""
    e, J = task.compute_error_and_jacobian(robot)
    e = task.saturated_error(e.copy())
    w = np.broadcast_to(task.weight, e.shape)
    mu = task.lm_damping * float(e @ (w * e))
    return Objective(J.T @ (w[:, None] * J) + mu * np.eye(J.shape[1]), task.gain * (J.T @ (w * e)))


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


def worst_mink_mismatch(ours: Task, theirs, robot: RobotModel, random_target, mink_map, rng: np.random.Generator,
                        samples: int = 10) -> tuple[float, float]:
    """Largest |map(e) − e_mink| and |∂map/∂e · J − J_mink| over random targets and configurations.

    ``random_target(robot, rng)`` gives a pin.SE3 target for both tasks; ``mink_map(e, R_target)`` is the
    documented map from our error to mink's. Samples with a rotation error near π (log₃ jumps) are skipped.
    """
    configuration = mink.Configuration(mujoco.MjModel.from_xml_path(str(robot.description.mjcf_path)))
    worst_e = worst_J = 0.0
    for _ in range(samples):
        T_target = random_target(robot, rng)
        ours.set_target(T_target)
        theirs.set_target(mink.SE3.from_rotation_and_translation(
            mink.SO3.from_matrix(T_target.rotation), T_target.translation))
        q = random_q(robot, rng)
        robot.update(q)
        configuration.update(q)
        e, J = ours.compute_error_and_jacobian(robot)
        if np.linalg.norm(e[3:]) > 2.8:
            continue
        D = central_difference(lambda x, R=T_target.rotation: mink_map(x, R), e, 1e-7)
        worst_e = max(worst_e, np.abs(mink_map(e, T_target.rotation) - theirs.compute_error(configuration)).max())
        worst_J = max(worst_J, np.abs(D @ J - theirs.compute_jacobian(configuration)).max())
    return worst_e, worst_J


def every_task(robot: RobotModel) -> list[Task]:
    """One task of each kind (each FrameTask mode), with per-row weights and LM damping; targets not set
    (``set_targets``)."""
    frames = [FrameTask(robot, "left", position_weight=[100.0, 50.0, 20.0], orientation_weight=[1.0, 2.0, 3.0],
                        mode=mode, gain=0.3, lm_damping=0.1) for mode in ("pose", "position", "orientation")]
    relative = RelativeFrameTask(robot, position_weight=30.0, orientation_weight=[1.0, 0.0, 2.0], gain=0.4,
                                 lm_damping=0.2)
    align = EllipsoidAlignmentTask(robot, "right", axis_weight=2.0, elongation_weight=0.5, rho_target=0.95,
                                   gain=0.2, lm_damping=0.05)
    posture = PostureTask(robot, weight=np.linspace(0.1, 1.0, robot.nv - 3), gain=0.1, lm_damping=0.3)
    base = BaseTask(robot, weight=[1.0, 2.0, 0.5], dt=0.01, gain=0.5, lm_damping=0.1)
    base.set_target([0.3, -0.2, 1.0])
    manipulability = ManipulabilityTask(robot, target=1e3, weight=0.5, gain=0.2, lm_damping=0.1)
    damping = DampingTask(robot, np.linspace(0.1, 1.0, robot.nv))
    return [*frames, relative, align, posture, base, manipulability, damping]


def set_targets(tasks: list[Task], robot: RobotModel, direction: np.ndarray) -> None:
    """Targets of ``every_task``: the frames' current poses, the alignment's ``direction`` (3,)."""
    for task in tasks:
        if isinstance(task, (FrameTask, RelativeFrameTask)):
            task.set_target_from_configuration(robot)
        elif isinstance(task, EllipsoidAlignmentTask):
            task.set_direction(direction)
