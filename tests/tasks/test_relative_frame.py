"""RelativeFrameTask: Jacobian vs finite differences, objective vs its former world-axes form, mink parity, inputs,
closed loop."""

from __future__ import annotations

import mink
import numpy as np
import pinocchio as pin
import pytest

from tests.conftest import random_q
from tests.tasks.helpers import descend, fd_jacobian_error, worst_mink_mismatch
from wbc.errors import InputError
from wbc.tasks.frame import POSE_ROWS, pose_target_rate
from wbc.tasks.relative_frame import RelativeFrameTask
from wbc.tasks.task import saturate


def _random_target(robot, rng) -> pin.SE3:
    robot.update(random_q(robot, rng))
    return robot.placement("left_hand_tip").actInv(robot.placement("right_hand_tip"))


def test_jacobian_matches_finite_differences(robot):
    rng = np.random.default_rng(30)
    task = RelativeFrameTask(robot)
    worst = 0.0
    for _ in range(10):
        task.set_target(_random_target(robot, rng))
        q = random_q(robot, rng)
        robot.update(q)
        J_rel = task.relative_jacobian(robot)
        assert np.abs(J_rel[:, robot.group_indices["hip"]]).max() < 1e-12  # method.md 1: exact zero block
        if np.linalg.norm(task.compute_error(robot)[3:]) > 2.8:
            continue
        worst = max(worst, fd_jacobian_error(task, robot, q))
    assert worst < 1e-7


def _former_objective(task, robot):
    """(A, r, μ, rate) as the task built them before J_rel moved to ``wbc.analysis.relative`` (issue 12), kept as
    the reference: D = J_R − J_L + [r]× J_L,ω in world axes, Ω = blkdiag(Rᵀ, Rᵀ) folded into the row transform."""
    T_left, T_right = robot.placement(task.root), robot.placement(task.frame)
    R_left_world = T_left.rotation.T
    r_world = T_right.translation - T_left.translation
    J_left = robot.jacobian(task.root)
    D = robot.jacobian(task.frame) - J_left
    D[:3] += pin.skew(r_world) @ J_left[3:]
    R_target = task.R_left_target if task.R_left_target is not None else np.eye(3)
    R_err = R_left_world @ T_right.rotation @ R_target.T
    J_log = pin.Jlog3(R_err)
    e = np.concatenate((saturate(R_left_world @ r_world - task.p_left_target, task.max_position_error),
                        pin.log3(R_err)))
    B = np.zeros((6, 6))
    B[:3, :3], B[3:, 3:] = R_left_world, J_log.T @ R_left_world
    rows = POSE_ROWS[task.mode]
    sw = np.sqrt(np.broadcast_to(task.weight, (rows.stop - rows.start,)))
    sw_e = sw * e[rows]
    rate = None if task.twist_left_target is None else sw * pose_target_rate(J_log, task.twist_left_target, rows)
    return (sw[:, None] * B[rows]) @ D, task.gain * sw_e, task.lm_damping * float(sw_e @ sw_e), rate


@pytest.mark.parametrize("mode", ["pose", "position", "orientation"])
def test_objective_matches_its_former_world_axes_form(robot, mode):
    rng = np.random.default_rng(34)
    task = RelativeFrameTask(robot, position_weight=[100.0, 50.0, 20.0], orientation_weight=[1.0, 2.0, 3.0],
                             mode=mode, gain=0.3, lm_damping=0.1, max_position_error=0.05)
    for i in range(100):
        robot.update(random_q(robot, rng))
        target = pin.SE3(pin.exp3(rng.standard_normal(3)), 0.4 * rng.standard_normal(3))
        task.set_target(target, velocity=rng.standard_normal(6) if i % 2 else None)
        term = task.compute_qp_objective(robot)
        A, r, mu, rate = _former_objective(task, robot)
        np.testing.assert_allclose(term.A, A, rtol=0, atol=1e-12)
        np.testing.assert_allclose(term.r, r, rtol=0, atol=1e-12)
        assert abs(term.mu - mu) < 1e-12
        if rate is None:
            assert term.rate is None
        else:
            np.testing.assert_allclose(term.rate, rate, rtol=0, atol=1e-12)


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
