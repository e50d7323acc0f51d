"""Kinematic Hessian (method.md 8) against central differences of Pinocchio's Jacobian."""

from __future__ import annotations

import numpy as np
import pytest

from tests.conftest import at_columns, central_difference, random_q
from wbc.analysis.hessian import ChainHessian, kinematic_hessian
from wbc.robot import Chain


@pytest.mark.parametrize("side", ["left", "right"])
@pytest.mark.parametrize("chain", list(Chain))
def test_hessian_matches_finite_differences(robot, side, chain):
    rng = np.random.default_rng(10)
    cols = robot.chain_indices(side, chain)
    for _ in range(5):
        q0 = random_q(robot, rng)

        jac = at_columns(robot, q0, cols, lambda: robot.hand_jacobian(side, chain).copy())
        H_fd = np.moveaxis(central_difference(jac, q0[cols]), -1, 0)  # (n, 6, n)
        robot.update(q0)
        H = kinematic_hessian(robot.hand_jacobian(side, chain))
        assert H.shape == (cols.size, 6, cols.size)
        np.testing.assert_allclose(H, H_fd, atol=1e-8)


def test_full_hessian_includes_prismatic_base_and_zero_off_path(robot):
    """Over all 18 joints: slide joints (ω = 0) and joints off the hand's path (neck, other arm) are exact."""
    q0 = random_q(robot, np.random.default_rng(11))

    def jac(q):
        robot.update(q)
        return robot.jacobian("left_hand_tip").copy()

    H_fd = np.moveaxis(central_difference(jac, q0), -1, 0)
    robot.update(q0)
    H = kinematic_hessian(robot.jacobian("left_hand_tip"))
    np.testing.assert_allclose(H, H_fd, atol=1e-8)
    off = np.concatenate([robot.group_indices["neck"], robot.group_indices["right_arm"]])
    assert np.all(H[off] == 0.0) and np.all(H[:, :, off] == 0.0)
    assert np.any(H[2] != 0.0)  # base yaw swings the hand
    assert np.all(H[:2] == 0.0)  # base translation changes no Jacobian column


@pytest.mark.parametrize("side", ["left", "right"])
@pytest.mark.parametrize("chain", list(Chain))
def test_chain_hessian_differentiates_over_the_whole_path(robot, side, chain):
    """ChainHessian: columns of ``chain``, derivatives over every joint that moves the hand (base + hip + arm),
    against central differences; ``angular=False`` gives the translational rows."""
    rng = np.random.default_rng(12)
    path = robot.chain_indices(side, Chain.BASE_HIP_ARM)
    cols = robot.chain_indices(side, chain)
    full, linear = ChainHessian(path, cols), ChainHessian(path, cols, angular=False)
    for _ in range(3):
        q0 = random_q(robot, rng)

        jac = at_columns(robot, q0, path, lambda: robot.hand_jacobian(side, chain).copy())
        H_fd = np.moveaxis(central_difference(jac, q0[path]), -1, 0)  # (p, 6, m)
        robot.update(q0)
        J_path = robot.jacobian(robot.hand_frame(side))[:, path]
        np.testing.assert_allclose(full(J_path), H_fd, atol=1e-8)
        np.testing.assert_allclose(linear(J_path), H_fd[:, :3], atol=1e-8)
