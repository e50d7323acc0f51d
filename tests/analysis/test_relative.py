"""Relative Jacobian (paper eqs 5-8, method.md 1) against finite differences of the relative pose."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from tests.conftest import central_difference, random_q
from wbc.analysis.manipulability import yoshikawa
from wbc.analysis.relative import relative_jacobian, relative_placement


def _relative(robot, q):
    robot.update(q)
    left, right = robot.hand_frame("left"), robot.hand_frame("right")
    T_wl, T_wr = robot.placement(left).copy(), robot.placement(right).copy()
    return T_wl, T_wr, robot.jacobian(left).copy(), robot.jacobian(right).copy()


def _jacobian(T_wl, T_wr, J_l, J_r):
    return relative_jacobian(T_wl.rotation, T_wl.translation, T_wr.translation, J_l, J_r)


def test_relative_jacobian_matches_relative_pose_derivative(robot):
    """Linear rows: d/dq of p_LR^L = R_WLᵀ(p_R − p_L). Angular rows: log map of R_LR(q)ᵀR_LR(q + h)."""
    rng = np.random.default_rng(30)
    for _ in range(10):
        q0 = random_q(robot, rng)
        J_rel = _jacobian(*_relative(robot, q0))
        T0 = relative_placement(*_relative(robot, q0)[:2])

        def p_rel(q):
            return relative_placement(*_relative(robot, q)[:2]).translation

        def log_rel(q, T0=T0):
            # rotation increment expressed in left-hand axes: R0 log(R0ᵀ R(q))
            return T0.rotation @ pin.log3(T0.rotation.T @ relative_placement(*_relative(robot, q)[:2]).rotation)

        np.testing.assert_allclose(J_rel[:3], central_difference(p_rel, q0), atol=1e-8)
        np.testing.assert_allclose(J_rel[3:], central_difference(log_rel, q0), atol=1e-8)


def test_relative_jacobian_is_body_twist_of_log6(robot):
    """blkdiag(R_LR, R_LR)⁻¹ J_rel is the derivative of log6(T_LR(q0)⁻¹ T_LR(q)) at q0."""
    q0 = random_q(robot, np.random.default_rng(31))
    J_rel = _jacobian(*_relative(robot, q0))
    T0 = relative_placement(*_relative(robot, q0)[:2])
    J_fd = central_difference(
        lambda q: pin.log6(T0.actInv(relative_placement(*_relative(robot, q)[:2]))).vector, q0)
    R = T0.rotation
    np.testing.assert_allclose(np.vstack([R.T @ J_rel[:3], R.T @ J_rel[3:]]), J_fd, atol=1e-8)


def test_matches_both_matrix_forms_and_torso_columns_vanish(robot):
    """J_rel = −Ψ(r^L) Ω J_L + Ω J_R (method.md 1) and = blkdiag(R_LR, R_LR)(J^b_R − Ad(T_LR⁻¹) J^b_L) with the
    LOCAL Jacobians (the adjoint form, same matrix); the compiled and the Python kernel agree; shared torso/base
    columns are 0."""
    q0 = random_q(robot, np.random.default_rng(32))
    T_wl, T_wr, J_l, J_r = _relative(robot, q0)
    J_rel = _jacobian(T_wl, T_wr, J_l, J_r)
    np.testing.assert_allclose(relative_jacobian.py_func(T_wl.rotation, T_wl.translation, T_wr.translation, J_l,
                                                         J_r), J_rel, rtol=0, atol=1e-15)
    T_lr = relative_placement(T_wl, T_wr)
    J_body = (robot.jacobian(robot.hand_frame("right"), "local")
              - T_lr.inverse().toActionMatrix() @ robot.jacobian(robot.hand_frame("left"), "local"))
    np.testing.assert_allclose(J_rel, np.kron(np.eye(2), T_lr.rotation) @ J_body, atol=1e-12)
    R = T_wl.rotation
    r_l = R.T @ (T_wr.translation - T_wl.translation)
    skew = np.array([[0, -r_l[2], r_l[1]], [r_l[2], 0, -r_l[0]], [-r_l[1], r_l[0], 0]])
    psi = np.block([[np.eye(3), -skew], [np.zeros((3, 3)), np.eye(3)]])
    omega = np.kron(np.eye(2), R.T)
    np.testing.assert_allclose(J_rel, -psi @ omega @ J_l + omega @ J_r, atol=1e-12)
    shared = np.concatenate([robot.group_indices[g] for g in ("base", "hip", "neck")])
    assert np.abs(J_rel[:, shared]).max() < 1e-12
    arms = np.concatenate([robot.group_indices["left_arm"], robot.group_indices["right_arm"]])
    assert yoshikawa(J_rel[:, arms]) > 0.0
