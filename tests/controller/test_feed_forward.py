"""Feed-forward of moving targets in closed loop with a perfect plant (q, dq ← command; method.md 10): the lag
dt·|ṙ|/gain of a moving target without it (20 mm for the hand at 0.2 m/s, gain 0.1), well under 1 mm with it.
Errors are taken against the target at the command's time (``Command.t`` = t + dt), which the step aims at."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from wbc.controller import Controller
from wbc.controller_config import standard_constraints
from wbc.robot import RobotModel
from wbc.state import RobotState
from wbc.tasks import DampingTask, FrameTask, PostureTask

DT = 0.01
Path = Callable[[float], tuple[np.ndarray, np.ndarray]]  # t -> (position (3,) m, velocity (3,) m/s)


def hand_errors(robot: RobotModel, path: Callable[[np.ndarray, float], tuple[np.ndarray, np.ndarray]],
                feed_forward: bool, ticks: int) -> np.ndarray:
    """Distance (m) per tick from the left hand to its target, the target on ``path(p_home, t)`` from home."""
    robot.update(robot.q_home)
    hand = FrameTask(robot, "left", position_weight=1e3, orientation_weight=0.0, gain=0.1)
    hand.set_target_from_configuration(robot)  # the rotation (weight 0)
    home = hand.p_world_target.copy()
    tasks = [hand, PostureTask(robot, weight=1e-3, gain=0.05), DampingTask(robot, 0.3)]
    controller = Controller(robot, tasks, standard_constraints(robot), dt=DT)
    q, dq, errors = robot.q_home.copy(), np.zeros(robot.nv), []
    for k in range(ticks):
        p, v = path(home, k * DT)
        hand.set_target(p, velocity=v if feed_forward else None)
        command = controller.tick(RobotState(t=k * DT, q=q, dq=dq))
        q, dq = command.q, command.dq
        robot.update(q)
        errors.append(np.linalg.norm(robot.position(hand.frame) - path(home, command.t)[0]))
    assert controller.failures == 0
    return np.array(errors)


def line(home: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
    """0.2 m/s up and forward from home (20 cm in 1 s)."""
    v = 0.2 * np.array([0.6, 0.0, 0.8])
    return home + t * v, v


def circle(home: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
    """r = 5 cm in the y-z plane at 0.1 m/s (ω = 2 rad/s), through home at t = 0."""
    r, w = 0.05, 2.0
    ey, ez = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])
    p = home + r * ((np.cos(w * t) - 1.0) * ey + np.sin(w * t) * ez)
    return p, r * w * (-np.sin(w * t) * ey + np.cos(w * t) * ez)


def test_a_hand_target_on_a_line_is_tracked_without_lag(robot):
    """Measured: ≤ 0.13 mm from 0.6 s on with feed-forward (the step's second-order kinematics and the smoother's
    shortfall, ~5 um a tick each, over the gain 0.1), 20.0 mm without."""
    lag = hand_errors(robot, line, feed_forward=True, ticks=100)[60:]
    assert lag.max() < 1e-3
    without = hand_errors(robot, line, feed_forward=False, ticks=100)[60:]
    assert without.min() > 5e-3
    assert without[-1] == pytest.approx(0.2 * DT / 0.1, rel=0.05)  # dt·v/gain


def test_a_hand_target_on_a_circle_is_tracked_within_a_millimetre(robot):
    """Measured over a full turn after the first second: 0.2 mm with feed-forward, 9.9 mm without."""
    errors = hand_errors(robot, circle, feed_forward=True, ticks=420)[100:]
    assert errors.max() < 1e-3
    assert hand_errors(robot, circle, feed_forward=False, ticks=420)[100:].min() > 5e-3


def posture_errors(robot: RobotModel, feed_forward: bool) -> np.ndarray:
    """Largest joint error (rad) per tick of a posture reference q0 + A sin(ωt) on four joints (A = 0.2 rad,
    0.25 Hz: 0.5 rad/s², within what the smoother follows), the robot starting on it."""
    joints = ["left_shoulder_pitch", "left_elbow_pitch", "right_shoulder_roll", "hip_yaw"]
    idx = robot.indices(joints)
    amplitude, w = np.zeros(robot.nv), 2.0 * np.pi * 0.25
    amplitude[idx] = 0.2
    q0 = robot.q_home.copy()
    q0[idx] += [-0.5, 0.6, 0.5, 0.0]

    def reference(t: float) -> tuple[np.ndarray, np.ndarray]:
        return q0 + amplitude * np.sin(w * t), amplitude * w * np.cos(w * t)

    robot.update(q0)
    posture = PostureTask(robot, weight=1.0, gain=0.1)
    controller = Controller(robot, [posture, DampingTask(robot, 1e-3)], standard_constraints(robot), dt=DT)
    (q, dq), errors = reference(0.0), []
    for k in range(400):
        target, velocity = reference(k * DT)
        posture.set_target(target, velocity=velocity if feed_forward else None)
        command = controller.tick(RobotState(t=k * DT, q=q, dq=dq))
        q, dq = command.q, command.dq
        errors.append(np.abs(q - reference(command.t)[0])[idx].max())
    assert controller.failures == 0
    return np.array(errors)


def test_a_joint_reference_is_tracked_with_feed_forward(robot):
    """Measured: at most 0.7 mrad with feed-forward, 31 mrad without (dt·Aω/gain = 31.4 mrad)."""
    lag = posture_errors(robot, feed_forward=True)[100:]
    assert lag.max() < 2e-3
    without = posture_errors(robot, feed_forward=False)[100:]
    assert without.max() > 0.025 and without.max() > 20 * lag.max()
