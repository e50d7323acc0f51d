"""BaseTask: pose Jacobian vs finite differences, yaw wrap, velocity mode step, fast objective, inputs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests.conftest import random_q
from tests.tasks.helpers import descend, fd_jacobian_error, generic_objective
from wbc.errors import InputError
from wbc.tasks.mobile_base import BaseTask


def test_pose_jacobian_objective_and_closed_loop(robot):
    rng = np.random.default_rng(40)
    task = BaseTask(robot, weight=[1.0, 2.0, 0.5], lm_damping=0.1)
    task.set_target([0.5, -0.3, 3.0])
    q = random_q(robot, rng)
    q[2] = 0.5
    assert fd_jacobian_error(task, robot, q) < 1e-8
    fast, generic = task.compute_qp_objective(robot), generic_objective(task, robot)
    assert np.allclose(fast.H, generic.H, atol=1e-14) and np.allclose(fast.c, generic.c, atol=1e-14)
    task.lm_damping = 0.0
    # the (x, y) error enters saturated at 0.2 m: linear steps of 0.2 m until within it, then exact
    before, after = descend(task, robot, q, steps=20)
    assert after < 1e-6 * before


def test_yaw_error_wraps(robot):
    task = BaseTask(robot)
    task.set_target([0.0, 0.0, math.pi - 0.1])
    q = robot.q_home.copy()
    q[2] = -math.pi + 0.1
    robot.update(q)
    assert task.compute_error(robot)[2] == pytest.approx(0.2)


def test_velocity_mode_steps_by_v_dt(robot):
    task = BaseTask(robot, dt=0.01)
    q = robot.q_home.copy()
    q[2] = math.pi / 2
    robot.update(q)
    task.set_velocity([0.3, 0.0, 0.2], frame="base", yaw=q[2])
    objective = task.compute_qp_objective(robot)
    dq = -objective.c[:3] / np.diag(objective.H)[:3]
    assert np.allclose(dq, [0.0, 0.003, 0.002], atol=1e-15)


def test_bad_inputs_name_the_field(robot):
    task = BaseTask(robot)
    with pytest.raises(InputError, match="target"):
        task.compute_error(robot)
    with pytest.raises(InputError, match="target"):
        task.set_target([0.0, np.nan, 0.0])
    with pytest.raises(InputError, match="dt"):
        task.set_velocity([0.1, 0.0, 0.0])
    with pytest.raises(InputError, match="dt"):
        BaseTask(robot, dt=-0.01)
    with pytest.raises(InputError, match="frame"):
        BaseTask(robot, dt=0.01).set_velocity([0.1, 0.0, 0.0], frame="odom")
    with pytest.raises(InputError, match="velocity"):
        BaseTask(robot, dt=0.01).set_velocity([0.1, 0.0])
    with pytest.raises(InputError, match="weight"):
        BaseTask(robot, weight=[1.0, -1.0, 1.0])
