"""EllipsoidAlignmentTask: Jacobian vs finite differences (plain and penalised), vs wbc.analysis, the ρ row,
preview blending, inputs, closed loop; the closed-form 3×3 eigenpairs."""

from __future__ import annotations

import numpy as np
import pytest

from tests.conftest import random_q
from tests.tasks.helpers import descend, fd_jacobian_error
from wbc.analysis.hessian import kinematic_hessian
from wbc.analysis.similarity import alignment_error, elongation_share
from wbc.errors import InputError
from wbc.robot import Chain
from wbc.tasks.ellipsoid_alignment import _TIE, EllipsoidAlignmentTask, _eigh3, _null_vector


def _gap_ok(robot, task, q, weights) -> bool:
    """True when the eigen-gap floor is inactive, so the analytic derivative is the true one."""
    robot.update(q)
    J_v = robot.jacobian(task.frame)[:3, task.chain_indices] / np.sqrt(weights[task.chain_indices])
    lam = np.linalg.eigvalsh(J_v @ J_v.T)[::-1]
    return lam[0] - lam[1] > 0.05 * lam[0]


@pytest.mark.parametrize("chain", [Chain.HIP_ARM, Chain.ARM, Chain.BASE_HIP_ARM])
@pytest.mark.parametrize("penalised", [False, True])
def test_jacobian_matches_finite_differences(robot, chain, penalised):
    rng = np.random.default_rng(50)
    task = EllipsoidAlignmentTask(robot, "right", chain=chain, rho_target=1.0)
    worst, checked = 0.0, 0
    while checked < 4:
        q = random_q(robot, rng)
        task.set_direction(rng.standard_normal(3))
        weights = rng.uniform(1.0, 5.0, robot.nv) if penalised else np.ones(robot.nv)
        task.set_joint_weights(weights)
        if not _gap_ok(robot, task, q, weights):
            continue
        worst = max(worst, fd_jacobian_error(task, robot, q, h=1e-6))
        checked += 1
    assert worst < 1e-6


def test_agrees_with_analysis_functions_on_chain_columns(robot):
    rng = np.random.default_rng(51)
    task = EllipsoidAlignmentTask(robot, "left", rho_target=1.0)
    for _ in range(5):
        robot.update(random_q(robot, rng))
        theta = rng.standard_normal(3)
        task.set_direction(theta)
        e, J = task.compute_error_and_jacobian(robot)
        J_chain = robot.jacobian(task.frame)[:, task.chain_indices]
        H_v = kinematic_hessian(J_chain)[:, :3, :]
        e_axis, g_axis = alignment_error(J_chain[:3], H_v, theta)
        rho, g_rho = elongation_share(J_chain[:3], H_v, theta)
        assert e[0] == pytest.approx(e_axis, abs=1e-12) and e[1] == pytest.approx(rho - 1.0, abs=1e-12)
        assert np.abs(J[0, task.chain_indices] - g_axis).max() < 1e-10
        assert np.abs(J[1, task.chain_indices] - g_rho).max() < 1e-10


def test_elongation_row_holds_or_releases_when_satisfied(robot):
    robot.update(random_q(robot, np.random.default_rng(52)))
    held = EllipsoidAlignmentTask(robot, rho_target=0.01)
    free = EllipsoidAlignmentTask(robot, rho_target=0.01, hold_elongation=False)
    for task in (held, free):
        task.set_direction([0.0, 0.0, 1.0])
    e, J_held = held.compute_error_and_jacobian(robot)
    assert e[1] == 0.0 and np.abs(J_held[1]).max() > 0.0
    assert not free.compute_jacobian(robot)[1].any()


def test_preview_blends_sign_aligned_directions(robot):
    task = EllipsoidAlignmentTask(robot, preview_decay=0.5)
    task.set_direction([1.0, 0.0, 0.0], preview=[[0.0, -2.0, 0.0]])
    assert np.allclose(task.direction, np.array([1.0, -0.5, 0.0]) / np.hypot(1.0, 0.5))
    task.set_direction([1.0, 0.0, 0.0], preview=[[-1.0, 0.0, 0.0]])
    assert np.allclose(task.direction, [1.0, 0.0, 0.0])


def test_closed_loop_aligns_the_major_axis(robot):
    rng = np.random.default_rng(53)
    task = EllipsoidAlignmentTask(robot, "left", gain=0.5, lm_damping=1e-2)
    improved = 0
    for _ in range(3):
        q = random_q(robot, rng, margin=0.3)
        task.set_direction(rng.standard_normal(3))
        before, after = descend(task, robot, q, steps=30, damping=1e-3)
        improved += after < 0.5 * before
    assert improved == 3


def test_bad_inputs_name_the_field(robot):
    task = EllipsoidAlignmentTask(robot)
    with pytest.raises(InputError, match="direction"):
        task.compute_error(robot)
    with pytest.raises(InputError, match="direction"):
        task.set_direction([np.nan, 0.0, 1.0])
    with pytest.raises(InputError, match="direction"):
        task.set_direction([0.0, 0.0, 0.0])
    with pytest.raises(InputError, match=r"preview\[1\]"):
        task.set_direction([1.0, 0.0, 0.0], preview=[[0.0, 1.0, 0.0], [1.0, 2.0]])
    with pytest.raises(InputError, match="joint_weights"):
        task.set_joint_weights(np.zeros(robot.nv))
    with pytest.raises(InputError, match="rho_target"):
        EllipsoidAlignmentTask(robot, rho_target=1.5)
    with pytest.raises(InputError, match="axis_weight"):
        EllipsoidAlignmentTask(robot, axis_weight=-1.0)
    with pytest.raises(InputError, match="elongation_weight"):
        EllipsoidAlignmentTask(robot, elongation_weight=np.inf)
    with pytest.raises(InputError, match="side"):
        EllipsoidAlignmentTask(robot, side="middle")


def test_closed_form_eigenpairs_match_lapack_and_defer_near_ties():
    """``_eigh3`` gives LAPACK's eigenpairs (λ descending, v₂ = v₃ × v₁) or None where the relative gap is below
    ``_TIE`` (rank-1 and round matrices included)."""
    rng = np.random.default_rng(70)
    deferred = 0
    for k in range(600):
        X = rng.standard_normal((3, 1 + k % 4)) * 10.0 ** rng.uniform(-4, 2)
        A = X @ X.T
        lam, vec = np.linalg.eigh(A)
        eig = _eigh3(A.tolist())
        if eig is None:
            deferred += 1
            assert min(lam[2] - lam[1], lam[1] - lam[0]) < 1.01 * _TIE * lam[2]
            continue
        np.testing.assert_allclose(eig[:3], lam[::-1], rtol=0, atol=1e-12 * lam[2])
        V = np.array(eig[3:]).reshape(3, 3).T  # columns v₁, v₂, v₃
        np.testing.assert_allclose(V.T @ V, np.eye(3), atol=1e-9)
        np.testing.assert_allclose(np.abs(V.T @ vec[:, ::-1]), np.eye(3), atol=1e-8)
        np.testing.assert_allclose(V[:, 1], np.cross(V[:, 2], V[:, 0]), atol=1e-12)
    assert 150 <= deferred < 300  # every rank-1 draw (a double zero eigenvalue) and a few near ties
    for A in (np.zeros((3, 3)), 2.0 * np.eye(3), np.diag([1.0, 1.0, 0.5])):
        assert _eigh3(A.tolist()) is None


def test_null_vector_takes_the_first_longest_cross_product_of_rows():
    assert _null_vector(0.0, 0.0, 0.0, 0.0, 0.0, 0.0) is None
    assert _null_vector(1.0, 1.0, 0.0, 1.0, 0.0, 0.0) is None  # rank 1: every cross product vanishes
    assert _null_vector(1.0, 0.0, 0.0, 1.0, 0.0, 0.0) == (0.0, 0.0, 1.0)
    # rows (1, 0, 1), (0, 1, 0), (1, 0, 1): r₀ × r₁ = (−1, 0, 1) and r₁ × r₂ = (1, 0, −1) tie; the first is taken
    np.testing.assert_allclose(_null_vector(1.0, 0.0, 1.0, 1.0, 0.0, 1.0), np.array([-1.0, 0.0, 1.0]) / np.sqrt(2.0),
                               rtol=0, atol=1e-16)
