"""The task-rate cap (``ControllerConfig.max_task_rate``): mink-style gain 1 must converge, not limit-cycle."""

from __future__ import annotations

import numpy as np
import pytest

from wbc.controller import Controller
from wbc.controller_config import ControllerConfig, standard_constraints
from wbc.errors import ConfigError
from wbc.robot import RobotModel
from wbc.state import RobotState
from wbc.tasks import DampingTask, FrameTask, PostureTask
from wbc.tasks.mobile_base import BaseTask

REACH = np.array([0.06, 0.03, 0.05])  # m


def reach_errors(robot: RobotModel, gain: float, max_task_rate: float, ticks: int = 300) -> np.ndarray:
    """Left-hand position error (m) per tick of a reach with a perfect plant."""
    robot.update(robot.q_home)
    hand = FrameTask(robot, "left", position_weight=100.0, orientation_weight=0.0, gain=gain)
    hand.set_target_from_configuration(robot)
    target = hand.p_world_target + REACH
    hand.set_target(target)
    config = ControllerConfig(dt=0.01, diagnostics_every=0, max_task_rate=max_task_rate)
    tasks = [hand, PostureTask(robot, weight=1e-2, gain=0.05), DampingTask(robot, 0.1)]
    controller = Controller(robot, tasks, standard_constraints(robot, config), config=config)
    q, dq, errors = robot.q_home.copy(), np.zeros(robot.nv), []
    for k in range(ticks):
        command = controller.tick(RobotState(t=k * config.dt, q=q, dq=dq))
        q, dq = command.q, command.dq
        robot.update(q)
        errors.append(np.linalg.norm(robot.position(robot.hand_frame("left")) - target))
    return np.array(errors)


@pytest.mark.parametrize("gain", [1.0, 0.5])
def test_high_gains_converge_without_overshoot(robot, gain):
    errors = reach_errors(robot, gain, max_task_rate=10.0)
    assert errors.max() <= np.linalg.norm(REACH) + 1e-3  # never further than at the start
    assert errors[150:].max() < 1e-3


def test_without_the_cap_gain_one_limit_cycles(robot):
    """The cap is what makes gain 1 work: uncapped, the acceleration-limited command overshoots and rings."""
    errors = reach_errors(robot, 1.0, max_task_rate=float("inf"))
    assert errors[150:].max() > 0.02


def test_base_velocity_requests_are_not_capped(robot):
    """A BaseTask in velocity mode asks for a per-tick motion: gain 1 must give the full requested speed."""
    config = ControllerConfig(dt=0.01, diagnostics_every=0)
    base = BaseTask(robot, weight=10.0, dt=config.dt, gain=1.0)
    base.set_velocity([0.2, 0.0, 0.0])
    controller = Controller(robot, [base, DampingTask(robot, 1e-3)], standard_constraints(robot, config),
                            config=config)
    q, dq = robot.q_home.copy(), np.zeros(robot.nv)
    for k in range(200):
        command = controller.tick(RobotState(t=k * config.dt, q=q, dq=dq))
        q, dq = command.q, command.dq
    assert dq[0] == pytest.approx(0.2, rel=0.05)


def test_max_task_rate_is_validated():
    with pytest.raises(ConfigError, match="max_task_rate"):
        ControllerConfig(max_task_rate=0.0)
    assert ControllerConfig.from_dict({"max_task_rate": float("inf")}).max_task_rate == float("inf")
