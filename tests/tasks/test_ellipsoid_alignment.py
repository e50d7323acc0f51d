"""EllipsoidAlignmentTask: Jacobian vs finite differences (plain and penalised), vs wbc.analysis and the former
NumPy formulas, the ρ row, preview blending, inputs, closed loop."""

from __future__ import annotations

import numpy as np
import pytest

from tests.analysis.test_hessian import _old_numpy_hessian
from tests.conftest import random_q
from tests.tasks.helpers import descend, fd_jacobian_error
from wbc.analysis.hessian import kinematic_hessian
from wbc.analysis.similarity import alignment_error, elongation_share
from wbc.errors import InputError
from wbc.robot import Chain
from wbc.tasks.ellipsoid_alignment import EllipsoidAlignmentTask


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


def _old_objective(robot, task):
    """The task's (A, r, μ) by the former NumPy formulas of method.md 8 (the reference the kernel must match): the
    full kinematic Hessian over the hand's path, the chain's columns scaled by W^{-1/2}, eigh on A."""
    J = robot.jacobian(task.frame)
    p, cols = task.path_indices, task.chain_indices
    scale = np.ones(cols.size) if task._scale is None else task._scale
    J_v = J[:3, cols] * scale
    H_v = _old_numpy_hessian(J[:, p], p, cols, angular=False) * scale
    theta = task.direction
    lam, vec = np.linalg.eigh(J_v @ J_v.T)
    lam, vec = lam[::-1], vec[:, ::-1]
    HJ = np.einsum("kin,jn->kij", H_v, J_v)
    dA = HJ + HJ.transpose(0, 2, 1)
    gaps = np.maximum(lam[0] - lam[1:], task.gap_floor * lam[0])
    dv1 = vec[:, 1:] @ (np.einsum("ia,kij,j->ka", vec[:, 1:], dA, vec[:, 0]) / gaps).T
    c = theta @ vec[:, 0]
    A = J_v @ J_v.T
    trace, num = np.trace(A), theta @ A @ theta
    d_rho = (np.einsum("i,kij,j->k", theta, dA, theta) * trace - num * np.trace(dA, axis1=1, axis2=2)) / trace**2
    rho = num / trace
    active = task.hold_elongation or rho < task.rho_target
    sw = task.row_sqrt_weights(2)
    rows = np.zeros((2, robot.nv))
    rows[0, p], rows[1, p] = sw[0] * -2.0 * c * (theta @ dv1), sw[1] * d_rho * active
    e = sw * np.array([1.0 - c * c, min(rho - task.rho_target, 0.0)])
    return rows, task.gain * e, task.lm_damping * float(e @ e)


def test_objective_matches_the_former_numpy_formulas(robot):
    """(A, r, μ) of ``compute_qp_objective`` within 1e-12 (relative to max(|x|, 1)) of the former formulas, on random
    configurations, directions (with previews), joint weights, chains, sides, gap floors and ρ rows held or not."""
    rng = np.random.default_rng(54)
    for case in range(60):
        task = EllipsoidAlignmentTask(robot, ("left", "right")[case % 2],
                                      chain=(Chain.HIP_ARM, Chain.ARM, Chain.BASE_HIP_ARM)[case % 3],
                                      axis_weight=rng.uniform(0.1, 3.0), elongation_weight=rng.uniform(0.1, 3.0),
                                      rho_target=rng.uniform(0.3, 1.0), gap_floor=rng.choice([1e-3, 0.02, 0.2]),
                                      hold_elongation=case % 4 < 2, gain=rng.uniform(0.1, 1.0),
                                      lm_damping=rng.choice([0.0, 0.05]))
        robot.update(random_q(robot, rng))
        task.set_direction(rng.standard_normal(3), [rng.standard_normal(3) for _ in range(case % 3)])
        task.set_joint_weights(rng.uniform(1.0, 5.0, robot.nv) if case % 5 else None)
        term = task.compute_qp_objective(robot)
        A, r, mu = _old_objective(robot, task)
        np.testing.assert_allclose(term.A, A, rtol=0, atol=1e-12 * max(np.abs(A).max(), 1.0))
        np.testing.assert_allclose(term.r, r, rtol=0, atol=1e-12)
        assert term.mu == pytest.approx(mu, rel=1e-12, abs=1e-15)

