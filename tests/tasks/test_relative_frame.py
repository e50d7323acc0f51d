"""RelativeFrameTask: Jacobian vs finite differences, J_rel vs wbc.analysis, mink parity, inputs, closed loop."""

from __future__ import annotations

import mink
import numpy as np
import pinocchio as pin
import pytest

from tests.conftest import random_q
from tests.tasks.helpers import descend, fd_jacobian_error, worst_mink_mismatch
from wbc.analysis.relative import relative_jacobian
from wbc.errors import InputError
from wbc.tasks.relative_frame import RelativeFrameTask


def _random_target(robot, rng) -> pin.SE3:
    robot.update(random_q(robot, rng))
    return robot.placement("left_hand_tip").actInv(robot.placement("right_hand_tip"))


def test_jacobian_matches_finite_differences_and_analysis(robot):
    rng = np.random.default_rng(30)
    task = RelativeFrameTask(robot)
    worst = 0.0
    for _ in range(10):
        task.set_target(_random_target(robot, rng))
        q = random_q(robot, rng)
        robot.update(q)
        J_rel = task.relative_jacobian(robot)
        expected = relative_jacobian(robot.placement("left_hand_tip"), robot.placement("right_hand_tip"),
                                     robot.jacobian("left_hand_tip", "local"),
                                     robot.jacobian("right_hand_tip", "local"))
        assert np.abs(J_rel - expected).max() < 1e-12
        assert np.abs(J_rel[:, robot.group_indices["hip"]]).max() < 1e-12  # method.md 1: exact zero block
        if np.linalg.norm(task.compute_error(robot)[3:]) > 2.8:
            continue
        worst = max(worst, fd_jacobian_error(task, robot, q))
    assert worst < 1e-7


def _mink_map(e: np.ndarray, R_target: np.ndarray) -> np.ndarray:
    return pin.log6(pin.SE3(R_target.T @ pin.exp3(e[3:]) @ R_target, R_target.T @ e[:3])).vector


def test_matches_mink_up_to_documented_mapping(robot):
    theirs = mink.RelativeFrameTask("right_hand_tip", "site", "left_hand_tip", "site", 1.0, 1.0)
    worst_e, worst_J = worst_mink_mismatch(RelativeFrameTask(robot), theirs, robot, _random_target, _mink_map,
                                           np.random.default_rng(31))
    assert worst_e < 1e-10
    assert worst_J < 1e-6


def test_closed_loop_reduces_error(robot):
    rng = np.random.default_rng(32)
    task = RelativeFrameTask(robot, lm_damping=1e-3)
    q0 = random_q(robot, rng)
    robot.update(q0 + 0.2 * rng.standard_normal(robot.nv))
    task.set_target_from_configuration(robot)
    before, after = descend(task, robot, q0)
    assert after < 1e-3 * before


def test_bad_inputs_name_the_field(robot):
    task = RelativeFrameTask(robot)
    with pytest.raises(InputError, match="target"):
        task.compute_error(robot)
    with pytest.raises(InputError, match=r"target\.position"):
        task.set_target([0.0, np.nan, 0.0])
    with pytest.raises(InputError, match=r"target\.position"):
        task.set_target(np.zeros((3, 3)))
    with pytest.raises(InputError, match="root"):
        RelativeFrameTask(robot, root="no_such_frame")
    with pytest.raises(InputError, match="position_weight"):
        RelativeFrameTask(robot, position_weight=-0.1)
