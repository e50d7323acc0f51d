"""Kinematic Hessian (method.md 8) against central differences of Pinocchio's Jacobian; the kernel against its
Python code and the former NumPy formulas."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.conftest import at_columns, central_difference, random_q
from wbc.analysis.hessian import ChainHessian, chain_hessian, kinematic_hessian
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


_SKEW = np.zeros((3, 9))
for _i, _j, _l, _sign in ((0, 1, 2, -1), (0, 2, 1, 1), (1, 0, 2, 1), (1, 2, 0, -1), (2, 0, 1, -1), (2, 1, 0, 1)):
    _SKEW[_l, 3 * _i + _j] = _sign


def _old_numpy_hessian(J_path, path, chain, angular):
    """The former NumPy ``ChainHessian`` (the reference the kernel must match): all cross products as one product
    with the flattened skew matrices, masked by the chain order."""
    sub = np.searchsorted(path, chain)
    p = J_path.shape[1]
    k, i = np.arange(p)[:, None, None], np.arange(p)[None, None, :]
    a, w = J_path[:3], J_path[3:]
    skew = (w.T @ _SKEW).reshape(3 * p, 3)
    w_x_a = (skew @ a).reshape(p, 3, p)
    H = np.where(k <= i, w_x_a, w_x_a.transpose(2, 1, 0))
    if angular:
        H = np.concatenate((H, (skew @ w).reshape(p, 3, p) * (k < i)), axis=1)
    return H[:, :, sub]


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1), st.booleans())
def test_the_kernel_is_its_python_code_and_the_old_numpy_copy(seed, angular):
    """``chain_hessian`` compiled equals its Python code bit for bit and the former NumPy formulas within 1e-12
    (relative to max(|H|, 1)), on random Jacobians over random paths and chains (prismatic columns, ω = 0,
    and all-zero columns of joints off the path included)."""
    rng = np.random.default_rng(seed)
    p = int(rng.integers(1, 20))
    path = np.sort(rng.choice(40, size=p, replace=False))
    chain = np.sort(rng.choice(path, size=int(rng.integers(1, p + 1)), replace=False))
    J_path = rng.normal(size=(6, p)) * 10.0 ** rng.uniform(-2, 1)
    J_path[3:, rng.random(p) < 0.2] = 0.0  # prismatic joints
    J_path[:, rng.random(p) < 0.1] = 0.0  # joints that do not move the frame
    sub = np.searchsorted(path, chain)
    shape = (p, 6 if angular else 3, chain.size)
    H = chain_hessian(J_path, sub, np.empty(shape))
    np.testing.assert_array_equal(H, chain_hessian.py_func(J_path, sub, np.full(shape, np.nan)))
    np.testing.assert_array_equal(H, ChainHessian(path, chain, angular)(J_path))
    old = _old_numpy_hessian(J_path, path, chain, angular)
    np.testing.assert_allclose(H, old, rtol=0, atol=1e-12 * max(np.abs(old).max(), 1.0))
