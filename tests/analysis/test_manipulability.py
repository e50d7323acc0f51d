"""Yoshikawa manipulability, ellipsoids, condition number and the manipulability gradient (method.md 2, 8)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from tests.conftest import at_columns, central_difference, random_q
from wbc.analysis.hessian import kinematic_hessian
from wbc.analysis.manipulability import (
    force_ellipsoid,
    inverse_condition_number,
    manipulability_gradient,
    singular_value_product,
    singular_values,
    velocity_ellipsoid,
    yoshikawa,
)
from wbc.robot import Chain


def test_yoshikawa_equals_sqrt_det(robot):
    rng = np.random.default_rng(20)
    for _ in range(20):
        robot.update(random_q(robot, rng))
        J = robot.hand_jacobian("left")
        assert yoshikawa(J) == pytest.approx(np.sqrt(np.linalg.det(J @ J.T)), rel=1e-9)
        J_v = J[:3]
        assert yoshikawa(J_v) == pytest.approx(np.sqrt(np.linalg.det(J_v @ J_v.T)), rel=1e-9)


def test_rank_deficient_arm_only_is_zero_without_warnings(robot):
    """6×5 (arm only): det(JJᵀ) ≡ 0, so w = 0 exactly, with no NaN and no warning; ∏σ_i stays positive."""
    robot.update(random_q(robot, np.random.default_rng(21)))
    J = robot.hand_jacobian("left", Chain.ARM)
    assert J.shape == (6, 5)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert yoshikawa(J) == 0.0
        assert abs(np.linalg.det(J @ J.T)) < 1e-12
        assert singular_value_product(J) > 0.0
        assert singular_value_product(J) == pytest.approx(np.sqrt(np.linalg.det(J.T @ J)), rel=1e-6)
        assert inverse_condition_number(J, require_full_rank=True) == 0.0
        assert 0.0 < inverse_condition_number(J) <= 1.0


def test_singular_configuration(robot):
    """Straight left arm hanging down (elbow at π/2): the arm-only translational Jacobian has rank 2."""
    q = robot.q_from_dict({"left_elbow_pitch": np.pi / 2})
    robot.update(q)
    J_v = robot.hand_jacobian("left", Chain.ARM)[:3]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert yoshikawa(J_v) < 1e-12
        assert inverse_condition_number(J_v) < 1e-12
        force = force_ellipsoid(J_v)
        vel = velocity_ellipsoid(J_v)
    assert vel.axes[2] < 1e-7
    assert force.axes[2] > 1e6 or np.isinf(force.axes[2])
    assert np.all(np.isfinite(vel.directions))


def test_ellipsoids_are_eigen_decompositions(robot):
    robot.update(random_q(robot, np.random.default_rng(22)))
    J_v = robot.hand_jacobian("right")[:3]
    vel, force = velocity_ellipsoid(J_v), force_ellipsoid(J_v)
    A = J_v @ J_v.T
    assert np.all(np.diff(vel.axes) <= 0)
    for i in range(3):
        u = vel.directions[:, i]
        np.testing.assert_allclose(A @ u, vel.axes[i] ** 2 * u, atol=1e-12)
    np.testing.assert_allclose(vel.directions.T @ vel.directions, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(vel.axes, singular_values(J_v), rtol=1e-10)
    np.testing.assert_allclose(force.axes, 1.0 / vel.axes, rtol=1e-10)
    np.testing.assert_array_equal(force.directions, vel.directions)
    # the velocity ellipsoid contains every J q̇ with ‖q̇‖ = 1, touching it along the major axis
    rng = np.random.default_rng(0)
    for _ in range(50):
        dq = rng.normal(size=J_v.shape[1])
        x = vel.directions.T @ (J_v @ (dq / np.linalg.norm(dq)))
        assert np.sum((x / vel.axes) ** 2) <= 1 + 1e-9


def test_inverse_condition_number_bounds():
    assert inverse_condition_number(np.zeros((3, 4))) == 0.0
    assert inverse_condition_number(np.eye(3)) == 1.0
    assert inverse_condition_number(np.diag([2.0, 1.0, 0.5])) == pytest.approx(0.25)


@pytest.mark.parametrize(("rows", "chain"), [(slice(0, 6), Chain.HIP_ARM), (slice(0, 3), Chain.HIP_ARM),
                                              (slice(0, 6), Chain.ARM), (slice(0, 3), Chain.ARM)])
def test_manipulability_gradient_matches_finite_differences(robot, rows, chain):
    rng = np.random.default_rng(23)
    cols = robot.chain_indices("left", chain)
    for _ in range(5):
        q0 = random_q(robot, rng)

        w = at_columns(robot, q0, cols, lambda: singular_value_product(robot.hand_jacobian("left", chain)[rows]))
        robot.update(q0)
        J = robot.hand_jacobian("left", chain)
        grad = manipulability_gradient(J[rows], kinematic_hessian(J)[:, rows, :])
        np.testing.assert_allclose(grad, central_difference(w, q0[cols]), atol=1e-7, rtol=1e-5)


def test_gradient_for_full_row_rank_matches_rtb_trace_form(robot):
    """∂w/∂q_k = w·tr((JJᵀ)⁻¹ J H_kᵀ) (RTB jacobm form) for a full-row-rank J."""
    robot.update(random_q(robot, np.random.default_rng(24)))
    J = robot.hand_jacobian("left")
    H = kinematic_hessian(J)
    w = yoshikawa(J)
    trace_form = np.array([w * np.trace(np.linalg.solve(J @ J.T, J @ H[k].T)) for k in range(J.shape[1])])
    np.testing.assert_allclose(manipulability_gradient(J, H), trace_form, rtol=1e-9, atol=1e-12)
