"""Saturated task errors (wbc.tasks.task.saturate): any finite target, however far, gives the QP term of a
target at the saturation radius in its direction; the reported error stays the true one."""

from __future__ import annotations

import numpy as np
import pytest

from tests.tasks.helpers import generic_objective
from wbc.controller import Controller
from wbc.controller_config import ControllerConfig, standard_constraints
from wbc.errors import InputError
from wbc.state import RobotState
from wbc.tasks import FrameTask, PostureTask, RelativeFrameTask
from wbc.tasks.mobile_base import BaseTask
from wbc.tasks.task import MAX_POSITION_ERROR, saturate


@pytest.mark.parametrize("scale", [1e-3, 0.5, 1e3, 1e12, 1e300])
def test_saturate_keeps_the_direction_and_caps_the_norm(scale):
    rng = np.random.default_rng(1)
    for _ in range(20):
        e = rng.standard_normal(3) * scale
        direction = e / np.max(np.abs(e))
        out = saturate(e.copy(), 0.2)
        assert np.all(np.isfinite(out))
        assert np.linalg.norm(out) == pytest.approx(min(0.2, np.linalg.norm(direction) * np.max(np.abs(e))), rel=1e-12)
        np.testing.assert_allclose(out / np.linalg.norm(out), direction / np.linalg.norm(direction), atol=1e-15)


def _terms(task, robot):
    term = task.compute_qp_objective(robot)
    return term.H.copy(), term.c.copy()


@pytest.mark.parametrize("distance", [1.0, 1e3, 1e12, 1e250])
def test_far_frame_targets_give_the_term_of_the_saturation_radius(robot, distance):
    robot.update(robot.q_home)
    direction = np.array([0.6, -0.3, 0.2]) / np.linalg.norm([0.6, -0.3, 0.2])
    for make in (lambda: FrameTask(robot, "left", 100.0, 1.0, gain=0.05),
                 lambda: RelativeFrameTask(robot, 10.0, 1.0, gain=0.05)):
        far, near = make(), make()
        for task in (far, near):
            task.set_target_from_configuration(robot)
        p = far.p_world_target if isinstance(far, FrameTask) else far.p_left_target
        far.set_target(p + distance * direction)
        near.set_target(p + MAX_POSITION_ERROR * direction)
        (H_far, c_far), (H_near, c_near) = _terms(far, robot), _terms(near, robot)
        np.testing.assert_allclose(H_far, H_near, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(c_far, c_near, rtol=1e-9, atol=1e-12)
        generic = generic_objective(far, robot)  # one formula: the base class term saturates the same way
        np.testing.assert_allclose(generic.c, c_far, rtol=1e-9, atol=1e-12)
        true = far.compute_error(robot)[:3] / distance  # the reported error is the true one (scaled: no overflow)
        assert np.linalg.norm(true) == pytest.approx(1.0, rel=1e-9)


def test_base_goal_and_velocity_saturate(robot):
    robot.update(robot.q_home)
    far, near = BaseTask(robot, dt=0.01, gain=0.1), BaseTask(robot, dt=0.01, gain=0.1)
    far.set_target([3e9, 4e9, 0.2])
    near.set_target([0.12, 0.16, 0.2])  # 0.2 m along (3, 4)/5
    np.testing.assert_allclose(far.compute_qp_objective(robot).c, near.compute_qp_objective(robot).c, atol=1e-15)
    far.set_velocity([1e15, 0.0, 0.0])
    c = far.compute_qp_objective(robot).c
    assert np.all(np.isfinite(c)) and np.abs(c).max() == pytest.approx(0.1 * MAX_POSITION_ERROR)
    with pytest.raises(InputError, match="max_position_error"):
        BaseTask(robot, max_position_error=0.0)


def test_posture_targets_beyond_the_limits_are_the_limits(robot):
    posture = PostureTask(robot)
    target = robot.q_home.copy()
    target[posture.indices[0]] = 1e12
    target[posture.indices[1]] = -1e12
    posture.set_target(target)
    lim = robot.limits
    assert posture.q_target[posture.indices[0]] == lim.q_max[posture.indices[0]]
    assert posture.q_target[posture.indices[1]] == lim.q_min[posture.indices[1]]
    base = PostureTask(robot, joints=["base_x", "hip_yaw"])
    base.set_target(np.r_[5e11, np.zeros(robot.nv - 1)])
    robot.update(robot.q_home)
    e = base.saturated_error(base.compute_error(robot))
    assert e[0] == pytest.approx(-MAX_POSITION_ERROR)


def test_targets_1e9_to_1e300_m_away_command_the_same_motion(robot, table_scene):
    """The command never depends on numbers near 1e12: with the left hand's target 1e9, 1e12 or 1e300 m ahead in
    one direction (beyond the radius the QP term depends on the direction alone, which the hand's motion turns
    by < 1e-9 rad here), three controllers drive the same motion (to 1e-7) among the table's rows."""
    config = ControllerConfig(dt=0.01)
    runs = []
    for distance in (1e9, 1e12, 1e300):
        robot.update(robot.q_home)
        left = FrameTask(robot, "left", 100.0, 0.0, mode="position", gain=0.05)
        left.set_target_from_configuration(robot)
        left.set_target(left.p_world_target + distance * np.array([0.8, 0.0, -0.6]))
        ctl = Controller(robot, [left, PostureTask(robot, 1e-2, gain=0.05)],
                         standard_constraints(robot, config, table_scene), config=config)
        q, dq, qs = robot.q_home.copy(), np.zeros(robot.nv), []
        for k in range(60):
            cmd = ctl.tick(RobotState(t=k * config.dt, q=q, dq=dq))
            q, dq = cmd.q, cmd.dq
            qs.append(q)
        runs.append(np.array(qs))

    np.testing.assert_allclose(runs[1], runs[0], atol=1e-7)
    np.testing.assert_allclose(runs[2], runs[0], atol=1e-7)
    assert np.abs(runs[0][-1] - robot.q_home).max() > 0.05  # it moved
