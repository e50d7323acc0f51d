"""Feed-forward of a moving target (``wbc.tasks.task``, method.md 10): each task's rate ṙ = −∂e/∂t against
central differences of its error in time, its objective's rate against the hand-computed √W ṙ (W ṙ for the
diagonal terms), the fast objectives against the base-class formula, and bad velocities naming the field."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from tests.conftest import central_difference, random_q
from wbc.errors import InputError
from wbc.tasks import BaseTask, FrameTask, PostureTask, RelativeFrameTask, Task

TWIST = np.array([0.1, -0.2, 0.05, 0.3, -0.4, 0.2])  # [v; ω] m/s, rad/s


def moving_pose(T0: pin.SE3, t: float) -> pin.SE3:
    """T0 moved for t seconds with ``TWIST`` in the axes the target is given in: p = p0 + t v, R = exp(t ω) R0."""
    return pin.SE3(pin.exp3(t * TWIST[3:]) @ T0.rotation, T0.translation + t * TWIST[:3])


def rate_by_differences(task: FrameTask | RelativeFrameTask, robot, T0: pin.SE3) -> np.ndarray:
    """−∂e/∂t (k,) at t = 0 by central differences, the target moving as ``moving_pose``."""
    def error(t: np.ndarray) -> np.ndarray:
        task.set_target(moving_pose(T0, float(t[0])))
        return task.compute_error(robot).copy()

    return -central_difference(error, np.zeros(1), 1e-6)[:, 0]


def pose_tasks(robot) -> list[FrameTask | RelativeFrameTask]:
    weights = {"position_weight": [100.0, 50.0, 20.0], "orientation_weight": [1.0, 2.0, 3.0]}
    return [*(FrameTask(robot, "left", mode=mode, gain=0.3, **weights) for mode in ("pose", "position", "orientation")),
            *(RelativeFrameTask(robot, mode=mode, gain=0.4, **weights) for mode in ("pose", "position", "orientation"))]


def test_pose_rates_are_the_time_derivative_of_the_error(robot):
    """ṙ_R = Jlog₃(R_err) ω* exactly, far from the target too (errors up to ~2 rad)."""
    rng = np.random.default_rng(90)
    for task in pose_tasks(robot):
        for _ in range(3):
            robot.update(random_q(robot, rng))
            T0 = pin.SE3(pin.exp3(rng.uniform(-1.0, 1.0, 3)), rng.uniform(-0.5, 0.5, 3))
            expected = rate_by_differences(task, robot, T0)
            task.set_target(T0, velocity=TWIST)
            np.testing.assert_allclose(task.target_rate(robot), expected, atol=1e-8, err_msg=task.name)


def test_pose_objective_rate_is_the_weighted_rate_and_the_rest_is_unchanged(robot):
    """The fast term's rate is √W ṙ with ṙ = [v; Jlog₃(R_err) ω] written out here, equal to the base-class term's;
    rows, residual and damping are those of the target at rest (the feed-forward is not saturated either)."""
    rng = np.random.default_rng(91)
    for task in pose_tasks(robot):
        task.lm_damping = 0.1
        robot.update(random_q(robot, rng))
        T0 = pin.SE3(pin.exp3(rng.uniform(-1.0, 1.0, 3)), rng.uniform(-2.0, 2.0, 3))  # beyond the saturation
        task.set_target(T0)
        still = task.compute_qp_objective(robot)
        assert still.rate is None and Task.compute_qp_objective(task, robot).rate is None
        task.set_target(T0, velocity=TWIST)
        moving = task.compute_qp_objective(robot)
        if isinstance(task, FrameTask):
            R_err = robot.placement(task.frame).rotation @ T0.rotation.T
        else:
            R_err = robot.placement(task.root).actInv(robot.placement(task.frame)).rotation @ T0.rotation.T
        r_dot = np.concatenate((TWIST[:3], pin.Jlog3(R_err) @ TWIST[3:]))[task._rows]
        np.testing.assert_allclose(moving.rate, np.sqrt(task.weight) * r_dot, rtol=1e-12, err_msg=task.name)
        np.testing.assert_allclose(Task.compute_qp_objective(task, robot).rate, moving.rate, rtol=1e-12)
        np.testing.assert_array_equal(moving.A, still.A)
        np.testing.assert_array_equal(moving.r, still.r)
        assert moving.mu == still.mu


def test_a_linear_velocity_moves_the_position_only_and_set_target_clears_it(robot):
    robot.update(robot.q_home)
    task = FrameTask(robot, "left", position_weight=4.0, orientation_weight=9.0)
    task.set_target_from_configuration(robot)
    task.set_target(task.p_world_target, velocity=[0.1, 0.2, 0.3])
    np.testing.assert_allclose(task.compute_qp_objective(robot).rate, [0.2, 0.4, 0.6, 0.0, 0.0, 0.0])
    task.set_target(task.p_world_target)  # no velocity: at rest again
    assert task.target_rate(robot) is None and task.compute_qp_objective(robot).rate is None


def test_base_pose_target_rate_is_the_diagonal_feed_forward(robot):
    task = BaseTask(robot, weight=[1.0, 2.0, 0.5], dt=0.01, gain=0.5)
    task.set_target([0.3, -0.2, 1.0], velocity=[0.1, -0.2, 0.4])
    robot.update(random_q(robot, np.random.default_rng(92)))
    rate = np.zeros(robot.nv)
    rate[task.indices] = [1.0 * 0.1, 2.0 * -0.2, 0.5 * 0.4]
    term = task.compute_qp_objective(robot)
    np.testing.assert_allclose(term.rate, rate, rtol=1e-15)
    np.testing.assert_allclose(task.target_rate(robot), [0.1, -0.2, 0.4])
    task.set_velocity([0.2, 0.0, 0.0])  # velocity mode: no pose target, no feed-forward
    assert task.compute_qp_objective(robot).rate is None


def test_posture_rate_is_weighted_and_stops_at_a_clipped_limit(robot):
    """rate = W q̇* on the selected joints; a joint whose target is clipped at a limit keeps q̇* only inward."""
    joints = ["left_shoulder_pitch", "left_elbow_pitch", "right_elbow_pitch", "hip_yaw"]
    task = PostureTask(robot, weight=[1.0, 2.0, 3.0, 4.0], joints=joints, gain=0.2)
    idx = task.indices
    target, velocity = robot.q_home.copy(), np.zeros(robot.nv)
    target[idx] = [0.1, 9.0, 9.0, -9.0]  # the last three beyond a limit: upper, upper, lower
    velocity[idx] = [0.5, 0.5, -0.5, -0.5]  # out of the limits for the second and the fourth
    velocity[0] = 7.0  # an unselected joint: weight 0
    task.set_target(target, velocity=velocity)
    robot.update(robot.q_home)
    expected = np.zeros(robot.nv)
    expected[idx] = [1.0 * 0.5, 0.0, 3.0 * -0.5, 0.0]
    term = task.compute_qp_objective(robot)
    np.testing.assert_array_equal(term.rate, expected)
    np.testing.assert_array_equal(task.target_rate(robot), [0.5, 0.0, -0.5, 0.0])
    task.set_target(target)
    assert task.compute_qp_objective(robot).rate is None


@pytest.mark.parametrize("bad", [[0.1, 0.2], np.zeros(4), [[0.0] * 3], [0.0, np.nan, 0.0], [np.inf] * 6, "fast",
                                 [[0.0], [0.0, 1.0]]])
def test_bad_velocities_name_the_field(robot, bad):
    robot.update(robot.q_home)
    tasks = [FrameTask(robot, "left", name="hand"), RelativeFrameTask(robot, name="grasp"),
             BaseTask(robot, name="base"), PostureTask(robot, name="posture")]
    targets = [robot.placement(robot.hand_frame("left")), pin.SE3.Identity(), np.zeros(3), robot.q_home]
    for task, target in zip(tasks, targets, strict=True):
        with pytest.raises(InputError, match=rf"{task.name}\.velocity"):
            task.set_target(target, velocity=bad)
    assert tasks[0].twist_world_target is None and tasks[3].velocity_target is None  # nothing stored
