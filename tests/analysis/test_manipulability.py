"""Yoshikawa manipulability, ellipsoids, condition number and the manipulability gradient (method.md 2, 8); the
singular-value gradient kernel against its Python code and the former NumPy formulas."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.conftest import at_columns, central_difference, random_q
from wbc.analysis.hessian import kinematic_hessian
from wbc.analysis.manipulability import (
    force_ellipsoid,
    inverse_condition_number,
    manipulability_gradient,
    singular_value_gradient,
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


def _old_numpy_gradient(J, H):
    """The former NumPy ``manipulability_gradient`` (the reference the kernel must match)."""
    U, s, Vt = np.linalg.svd(J, full_matrices=False)
    others = np.array([np.prod(np.delete(s, i)) for i in range(s.size)])
    return np.einsum("mi,kmn,in->ki", U, H, Vt) @ others


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from(["wide", "tall", "near-singular"]))
def test_the_kernel_is_its_python_code_and_the_old_numpy_copies(seed, kind):
    """``singular_value_gradient`` compiled equals its Python code bit for bit; within 1e-12 (relative to
    max(|x|, 1)) of the former ``manipulability_gradient`` and of ``ManipulabilityTask``'s former log gradient
    ⟨J̃⁺ᵀ, S H_k C⟩, on wide, tall (a 5-joint arm's 6 rows) and near-singular Jacobians."""
    rng = np.random.default_rng(seed)
    rows = int(rng.choice([3, 6]))
    m = int(rng.integers(rows, 10)) if kind != "tall" else int(rng.integers(2, rows))
    n = int(rng.integers(1, 12))
    J = rng.normal(size=(rows, m))
    if kind == "near-singular":
        U, s, Vt = np.linalg.svd(J, full_matrices=False)
        J = (U * np.append(s[:-1], 10.0 ** rng.uniform(-6, -2))) @ Vt
    H = rng.normal(size=(n, rows, m))
    row_scale, column_scale = rng.uniform(0.1, 2.0, rows), rng.uniform(0.2, 1.0, m)
    U, s, Vt = np.linalg.svd(J * row_scale[:, None] * column_scale, full_matrices=False)
    df_ds = rng.normal(size=s.size)
    ours = singular_value_gradient(U, df_ds, Vt, H, row_scale, column_scale, np.empty(n))
    python = singular_value_gradient.py_func(U, df_ds, Vt, H, row_scale, column_scale, np.full(n, np.nan))
    np.testing.assert_array_equal(ours, python)
    H_scaled = H * row_scale[:, None] * column_scale
    old_log = H_scaled.reshape(n, -1) @ ((U / s) @ Vt).ravel()
    log = singular_value_gradient(U, 1.0 / s, Vt, H, row_scale, column_scale, np.empty(n))
    np.testing.assert_allclose(log, old_log, rtol=0, atol=1e-12 * max(np.abs(old_log).max(), 1.0))
    old = _old_numpy_gradient(J, H)
    np.testing.assert_allclose(manipulability_gradient(J, H), old, rtol=0, atol=1e-12 * max(np.abs(old).max(), 1.0))
