"""Similarity index, major axis and its derivative, alignment error and elongation share (method.md 7-8); the
kernels against their Python code and the former NumPy formulas."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.analysis.test_hessian import _old_numpy_hessian
from tests.conftest import central_difference, random_q
from wbc.analysis.hessian import kinematic_hessian
from wbc.analysis.similarity import (
    alignment_error,
    elongation_share,
    major_axis,
    major_axis_derivative,
    similarity_index,
)

vectors = st.lists(st.floats(-10, 10), min_size=3, max_size=3).filter(lambda v: np.linalg.norm(v) > 1e-3)


@given(vectors, vectors)
@settings(max_examples=200, deadline=None)
def test_similarity_is_a_sign_invariant_cosine(a, b):
    a, b = np.array(a), np.array(b)
    s = similarity_index(a, b)
    assert 0.0 <= s <= 1.0
    assert s == pytest.approx(similarity_index(-a, b)) == pytest.approx(similarity_index(a, -b))
    assert s == pytest.approx(abs(a @ b) / np.linalg.norm(a) / np.linalg.norm(b), abs=1e-12)


def test_similarity_extremes_and_bad_input():
    assert similarity_index([1, 0, 0], [2, 0, 0]) == 1.0
    assert similarity_index([1, 0, 0], [0, 3, 0]) == 0.0
    with pytest.raises(ValueError, match="theta_desired"):
        similarity_index([0, 0, 0], [1, 0, 0])
    with pytest.raises(ValueError, match="theta_obtained"):
        similarity_index([1, 0, 0], [np.nan, 0, 0])


def _jv_and_hessian(robot, q):
    robot.update(q)
    J = robot.hand_jacobian("left")
    return J[:3].copy(), kinematic_hessian(J)[:, :3, :]


def test_major_axis_derivative_matches_finite_differences(robot):
    rng = np.random.default_rng(40)
    cols = robot.chain_indices("left")
    for _ in range(10):
        q0 = random_q(robot, rng)
        J_v, H_v = _jv_and_hessian(robot, q0)
        theta = rng.normal(size=3)
        axis = major_axis(J_v, theta)
        if axis.eigenvalues[0] - axis.eigenvalues[1] < 0.05 * axis.eigenvalues[0]:
            continue  # FD of an eigenvector is ill-conditioned near a tie

        def v1(x, q0=q0, theta=theta):
            q = q0.copy()
            q[cols] = x
            return major_axis(_jv_and_hessian(robot, q)[0], theta).direction

        v, dv = major_axis_derivative(J_v, H_v, theta)
        np.testing.assert_allclose(v, axis.direction)
        assert v @ theta >= 0
        np.testing.assert_allclose(dv, central_difference(v1, q0[cols]), atol=1e-6)


def test_alignment_error_and_elongation_gradients(robot):
    rng = np.random.default_rng(41)
    cols = robot.chain_indices("left")
    checked = 0
    for _ in range(10):
        q0 = random_q(robot, rng)
        theta = rng.normal(size=3)
        J_v, H_v = _jv_and_hessian(robot, q0)
        lam = major_axis(J_v).eigenvalues

        def at(x, q0=q0):
            q = q0.copy()
            q[cols] = x
            return _jv_and_hessian(robot, q)

        rho, d_rho = elongation_share(J_v, H_v, theta)
        assert 0.0 <= rho <= 1.0
        np.testing.assert_allclose(d_rho, central_difference(lambda x, theta=theta: elongation_share(*at(x), theta)[0],
                                                             q0[cols]), atol=1e-7)
        if lam[0] - lam[1] > 0.05 * lam[0]:  # away from the floored gap the gradient is exact
            e, d_e = alignment_error(J_v, H_v, theta)
            assert 0.0 <= e <= 1.0
            np.testing.assert_allclose(d_e, central_difference(lambda x, theta=theta: alignment_error(*at(x), theta)[0],
                                                               q0[cols]), atol=1e-6)
            checked += 1
    assert checked >= 5


def test_repeated_eigenvalues_give_finite_bounded_derivative():
    """A round ellipsoid (λ₁ = λ₂ = λ₃): v₁ is arbitrary, the tie is flagged, and the floored-gap derivative
    is finite with the documented bound ‖∂A‖/(gap_floor·λ₁)."""
    rng = np.random.default_rng(42)
    J_v = np.hstack([np.eye(3), np.zeros((3, 2))])
    H_v = rng.normal(size=(5, 3, 5))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        axis = major_axis(J_v, [0.0, 0.0, 1.0])
        v1, dv1 = major_axis_derivative(J_v, H_v, [0.0, 0.0, 1.0], gap_floor=1e-3)
        assert v1 @ [0.0, 0.0, 1.0] >= 0
        _, d_e = alignment_error(J_v, H_v, [1.0, 0.0, 0.0])
        rho, _ = elongation_share(J_v, H_v, [1.0, 0.0, 0.0])
    assert axis.tie and axis.anisotropy == pytest.approx(1.0)
    assert np.all(np.isfinite(dv1)) and np.all(np.isfinite(d_e))
    dA = np.einsum("kin,jn->kij", H_v, J_v)
    bound = np.linalg.norm(dA + dA.transpose(0, 2, 1), axis=(1, 2)).max() / 1e-3
    assert np.abs(dv1).max() <= bound
    assert rho == pytest.approx(1 / 3)
    # a zero Jacobian: everything defined and zero
    _, dv1 = major_axis_derivative(np.zeros((3, 5)), H_v)
    assert np.all(dv1 == 0.0) and elongation_share(np.zeros((3, 5)), H_v, [1, 0, 0]) == (0.0, pytest.approx(0.0))
    assert alignment_error(np.zeros((3, 5)), H_v, [1, 0, 0]) == (1.0, pytest.approx(np.zeros(5)))  # no axis: e = 1


def test_anisotropy_and_sign_convention():
    J_v = np.diag([3.0, 1.0, 0.5])
    axis = major_axis(J_v, [-1.0, 0.1, 0.0])
    np.testing.assert_allclose(axis.direction, [-1.0, 0.0, 0.0], atol=1e-12)
    assert axis.anisotropy == pytest.approx(1 / 9) and not axis.tie


def _old_numpy_terms(J_v, H_v, theta, gap_floor):
    """The former NumPy copy of method.md 8 (the reference the kernels must match): (v₁ signed by θ, ∂v₁/∂q, e,
    ∂e/∂q, ρ, ∂ρ/∂q)."""
    theta = theta / np.linalg.norm(theta)
    lam, vec = np.linalg.eigh(J_v @ J_v.T)
    lam, vec = np.clip(lam[::-1], 0.0, None), vec[:, ::-1].copy()
    if vec[:, 0] @ theta < 0:
        vec[:, 0] = -vec[:, 0]
    v1 = vec[:, 0]
    HJ = np.einsum("kin,jn->kij", H_v, J_v)
    dA = HJ + HJ.transpose(0, 2, 1)
    if lam[0] <= 0.0:
        dv1 = np.zeros((3, J_v.shape[1]))
    else:
        gaps = np.maximum(lam[0] - lam[1:], gap_floor * lam[0])
        dv1 = vec[:, 1:] @ (np.einsum("ia,kij,j->ka", vec[:, 1:], dA, v1) / gaps).T
    c = float(theta @ v1)
    A = J_v @ J_v.T
    trace, num = float(np.trace(A)), float(theta @ A @ theta)
    d_num, d_trace = np.einsum("i,kij,j->k", theta, dA, theta), np.trace(dA, axis1=1, axis2=2)
    return v1, dv1, 1.0 - c * c, -2.0 * c * (theta @ dv1), num / trace, (d_num * trace - num * d_trace) / trace**2


@settings(max_examples=150, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from(["random", "rank1", "round", "disc"]),
       st.sampled_from([1e-3, 0.02, 0.2]))
def test_the_kernels_are_their_python_code_and_the_old_numpy_copy(seed, kind, gap_floor):
    """``major_axis_jacobian`` and ``alignment_terms`` compiled equal their Python code bit for bit, and the former
    NumPy formulas within 1e-12 (relative to max(|x|, 1); times λ₁/(10³ gap), at most 10³, at a relative gap
    below 10⁻³), on general, rank-1, round and disc-shaped ellipsoids."""
    from wbc.analysis.similarity import alignment_terms, major_axis_jacobian

    rng = np.random.default_rng(seed)
    n, m = rng.integers(3, 12), rng.integers(3, 9)
    J_v = rng.normal(size=(3, m)) * 10.0 ** rng.uniform(-2, 1)
    if kind == "rank1":
        J_v = np.outer(rng.normal(size=3), rng.normal(size=m))
    elif kind == "round":
        J_v = np.hstack([np.eye(3), np.zeros((3, m - 3))]) * rng.uniform(0.1, 2.0)
    elif kind == "disc":
        J_v = np.hstack([np.diag([1.0, 1.0 + 1e-4, 0.1]), rng.normal(size=(3, m - 3)) * 1e-3])
    H_v = rng.normal(size=(n, 3, m))
    theta = rng.normal(size=3)
    theta /= np.linalg.norm(theta)
    grad, grad_py = np.empty((2, n)), np.empty((2, n))
    e, rho, c = alignment_terms(J_v, H_v, theta, gap_floor, grad)
    dv1, dv1_py = np.empty((3, n)), np.empty((3, n))
    lam, vec = major_axis_jacobian(J_v, H_v, gap_floor, dv1)
    # near a tie v₁ is only defined to ~eps·λ₁/(λ₁ − λ₂) by A's last bits (a loop here, BLAS there; and the
    # compiled loop may fuse multiply-adds that its Python code rounds twice)
    conditioning = min(max(1.0, 1e-3 * lam[0] / max(lam[0] - lam[1], 1e-300)), 1e3)

    def close(ours, python):
        python = np.asarray(python, dtype=float)
        np.testing.assert_allclose(ours, python, rtol=0, atol=1e-12 * conditioning * max(np.abs(python).max(), 1.0))

    for ours, python in zip((e, rho, c), alignment_terms.py_func(J_v, H_v, theta, gap_floor, grad_py), strict=True):
        close(ours, python)
    close(grad, grad_py)
    lam_py, vec_py = major_axis_jacobian.py_func(J_v, H_v, gap_floor, dv1_py)
    close(lam, lam_py)
    close(np.abs(vec[:, 0] @ vec_py[:, 0]), 1.0)  # eigenvectors up to sign
    close(dv1 * np.sign(vec[:, 0] @ vec_py[:, 0]), dv1_py)
    v1, dv1 = major_axis_derivative(J_v, H_v, theta, gap_floor)
    old = _old_numpy_terms(J_v, H_v, theta, gap_floor)
    for i, ours in enumerate((v1, dv1, e, grad[0], rho, grad[1])):
        np.testing.assert_allclose(ours, old[i], rtol=0, atol=1e-12 * conditioning * max(np.abs(old[i]).max(), 1.0))
    assert c == pytest.approx(abs(theta @ v1), abs=1e-15)


@settings(max_examples=150, deadline=None)
@given(st.integers(0, 2**32 - 1), st.booleans(), st.sampled_from([1e-3, 0.02, 0.2]))
def test_alignment_rows_are_their_python_code_and_the_old_numpy_assembly(seed, weighted, gap_floor):
    """``alignment_rows`` compiled equals its Python code, and the former NumPy assembly (the translational Hessian
    over the path, J_v and H_v scaled by W^{-1/2}, the former alignment formulas, the rows scaled and scattered) within
    1e-12 as in the test above, on random Jacobians over random paths and chains."""
    from wbc.analysis.similarity import alignment_rows

    rng = np.random.default_rng(seed)
    nv = int(rng.integers(4, 20))
    path = np.sort(rng.choice(nv, size=int(rng.integers(3, nv + 1)), replace=False))
    chain = np.sort(rng.choice(path, size=int(rng.integers(3, path.size + 1)), replace=False))
    J = np.zeros((6, nv))
    J[:, path] = rng.normal(size=(6, path.size)) * 10.0 ** rng.uniform(-2, 0)
    scale = rng.uniform(0.2, 1.0, chain.size) if weighted else np.ones(chain.size)
    theta = rng.normal(size=3)
    theta /= np.linalg.norm(theta)
    axis_scale, rho_scale = rng.uniform(0.0, 3.0, 2)
    args = (J, path, np.searchsorted(path, chain), scale, theta, gap_floor, axis_scale, rho_scale)
    rows, rows_py = np.empty((2, nv)), np.full((2, nv), np.nan)
    ours = alignment_rows(*args, rows)
    python = alignment_rows.py_func(*args, rows_py)
    J_v = J[:3, chain] * scale
    H_v = _old_numpy_hessian(J[:, path], path, chain, angular=False) * scale
    _, _, e, de, rho, drho = _old_numpy_terms(J_v, H_v, theta, gap_floor)
    old_rows = np.zeros((2, nv))
    old_rows[0, path], old_rows[1, path] = axis_scale * de, rho_scale * drho
    lam = np.linalg.eigvalsh(J_v @ J_v.T)[::-1]
    conditioning = min(max(1.0, 1e-3 * lam[0] / max(lam[0] - lam[1], 1e-300)), 1e3)  # as in the test above

    def close(x, reference):
        reference = np.asarray(reference, dtype=float)
        np.testing.assert_allclose(x, reference, rtol=0, atol=1e-12 * conditioning * max(np.abs(reference).max(), 1.0))

    close(rows, rows_py)
    close(ours, python)
    close(rows, old_rows)
    close(ours[:2], (e, rho))
    assert np.all(rows[:, np.setdiff1d(np.arange(nv), path)] == 0.0)
