"""ManipulabilityTask: Jacobian vs finite differences (rows, chains, penalised), inactive row, inputs, loop."""

from __future__ import annotations

import numpy as np
import pytest

from tests.analysis.test_hessian import _old_numpy_hessian
from tests.conftest import random_q
from tests.tasks.helpers import descend, fd_jacobian_error
from wbc.analysis.hessian import kinematic_hessian
from wbc.analysis.manipulability import manipulability_gradient, singular_value_product
from wbc.errors import InputError
from wbc.robot import Chain
from wbc.tasks.manipulability import ManipulabilityTask


@pytest.mark.parametrize(("chain", "rows"), [(Chain.HIP_ARM, "full"), (Chain.ARM, "full"),
                                             (Chain.HIP_ARM, "translation")])
@pytest.mark.parametrize("penalised", [False, True])
def test_jacobian_matches_finite_differences(robot, chain, rows, penalised):
    rng = np.random.default_rng(60)
    task = ManipulabilityTask(robot, target=1e3, side="right", chain=chain, rows=rows, kappa_rot=0.15)
    worst = 0.0
    for _ in range(4):
        task.set_joint_weights(rng.uniform(1.0, 5.0, robot.nv) if penalised else None)
        q = random_q(robot, rng)
        error = fd_jacobian_error(task, robot, q)
        # near-singular samples have gradients of ~50: compare relative to the gradient's size
        worst = max(worst, error / max(1.0, np.abs(task.compute_jacobian(robot)).max()))
    assert worst < 1e-7


def test_error_is_log_ratio_and_row_is_inactive_above_target(robot):
    robot.update(random_q(robot, np.random.default_rng(61)))
    task = ManipulabilityTask(robot, target=1.0, rows="translation")
    w = singular_value_product(robot.hand_jacobian("left")[:3])
    assert task.manipulability(robot) == pytest.approx(w)
    assert task.compute_error(robot)[0] == pytest.approx(-np.log(w))
    task.set_target(0.5 * w)
    assert task.compute_error(robot)[0] == 0.0 and not task.compute_jacobian(robot).any()


def test_closed_loop_raises_manipulability(robot):
    rng = np.random.default_rng(62)
    task = ManipulabilityTask(robot, target=1.0, gain=0.2, lm_damping=1e-2)
    for _ in range(3):
        q = random_q(robot, rng)
        robot.update(q)
        w_start = task.manipulability(robot)
        task.set_target(1.5 * w_start)
        before, after = descend(task, robot, q, steps=30, damping=1e-3)
        assert after < 0.2 * before and task.manipulability(robot) > 1.4 * w_start


def test_bad_inputs_name_the_field(robot):
    with pytest.raises(InputError, match="target"):
        ManipulabilityTask(robot, target=np.nan)
    with pytest.raises(InputError, match="target"):
        ManipulabilityTask(robot, target=-1.0)
    with pytest.raises(InputError, match="rows"):
        ManipulabilityTask(robot, target=1.0, rows="rotation")
    with pytest.raises(InputError, match="kappa_rot"):
        ManipulabilityTask(robot, target=1.0, kappa_rot=0.0)
    with pytest.raises(InputError, match="weight"):
        ManipulabilityTask(robot, target=1.0, weight=-2.0)
    with pytest.raises(InputError, match="joint_weights"):
        ManipulabilityTask(robot, target=1.0).set_joint_weights(np.ones(3))


def test_gradient_agrees_with_analysis(robot):
    rng = np.random.default_rng(63)
    task = ManipulabilityTask(robot, target=1e3, side="left", kappa_rot=0.5)
    weights = rng.uniform(1.0, 4.0, robot.nv)
    task.set_joint_weights(weights)
    robot.update(random_q(robot, rng))
    idx = task.chain_indices
    J = robot.jacobian(task.frame)[:, idx] * np.array([1, 1, 1, 0.5, 0.5, 0.5])[:, None] / np.sqrt(weights[idx])
    H = kinematic_hessian(robot.jacobian(task.frame)[:, idx]) * np.array([1, 1, 1, 0.5, 0.5, 0.5])[:, None]
    H = H / np.sqrt(weights[idx])
    w = singular_value_product(J)
    assert task.manipulability(robot) == pytest.approx(w, rel=1e-12)
    expected = -manipulability_gradient(J, H) / w
    assert np.abs(task.compute_jacobian(robot)[0, idx] - expected).max() < 1e-9 * np.abs(expected).max()


def _old_error_and_jacobian(robot, task):
    """The task's (e, J) by its former NumPy formulas (the reference the kernel must match): the Hessian scaled by
    S and W^{-1/2}, contracted with K = J̃⁺ᵀ = U Σ⁻¹ Vᵀ."""
    J_chain = robot.jacobian(task.frame)[:, task.chain_indices]
    row_scale = task._row_scale[:, None]
    scale = np.ones(task.chain_indices.size) if task._scale is None else task._scale
    J = J_chain[task._rows] * row_scale * scale
    U, s, Vt = np.linalg.svd(J, full_matrices=False)
    w = float(np.prod(s))
    jacobian = np.zeros((1, robot.nv))
    e = task.log_target - np.log(max(w, 1e-12))
    if e > 0.0 and w > 1e-12:
        H = _old_numpy_hessian(J_chain, task.chain_indices, task.chain_indices, angular=True)[:, task._rows]
        H = H * row_scale * scale
        jacobian[0, task.chain_indices] = -(H.reshape(H.shape[0], -1) @ ((U / s) @ Vt).ravel())
    return np.array([max(e, 0.0)]), jacobian


def test_error_and_jacobian_match_the_former_numpy_formulas(robot):
    """(e, J) within 1e-12 (relative to max(|x|, 1)) of the former formulas, on random configurations, sides,
    chains, rows, κ_rot and joint weights."""
    rng = np.random.default_rng(64)
    for case in range(60):
        task = ManipulabilityTask(robot, target=rng.choice([1e-3, 1e3]), side=("left", "right")[case % 2],
                                  chain=(Chain.HIP_ARM, Chain.ARM, Chain.BASE_HIP_ARM)[case % 3],
                                  rows=("full", "translation")[case % 4 // 2], kappa_rot=rng.uniform(0.1, 1.0))
        task.set_joint_weights(rng.uniform(1.0, 5.0, robot.nv) if case % 5 else None)
        robot.update(random_q(robot, rng))
        e, J = task.compute_error_and_jacobian(robot)
        old_e, old_J = _old_error_and_jacobian(robot, task)
        np.testing.assert_allclose(e, old_e, rtol=1e-15, atol=0)
        np.testing.assert_allclose(J, old_J, rtol=0, atol=1e-12 * max(np.abs(old_J).max(), 1.0))
