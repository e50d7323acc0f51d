"""ChainHessian equals wbc.analysis.hessian.kinematic_hessian (itself checked against Pinocchio)."""

from __future__ import annotations

import numpy as np
import pytest

from tests.conftest import random_q
from wbc.analysis.hessian import kinematic_hessian
from wbc.robot import Chain
from wbc.tasks.chain_hessian import ChainHessian


@pytest.mark.parametrize("side", ["left", "right"])
@pytest.mark.parametrize("chain", list(Chain))
def test_matches_reference(robot, side, chain):
    rng = np.random.default_rng(70)
    path = robot.chain_indices(side, Chain.BASE_HIP_ARM)
    columns = robot.chain_indices(side, chain)
    sub = np.searchsorted(path, columns)
    full, linear = ChainHessian(path, columns), ChainHessian(path, columns, angular=False)
    for _ in range(5):
        robot.update(random_q(robot, rng))
        J_path = robot.jacobian(robot.hand_frame(side))[:, path]
        expected = kinematic_hessian(J_path)[:, :, sub]
        assert np.abs(full(J_path) - expected).max() < 1e-14
        assert np.abs(linear(J_path) - expected[:, :3]).max() < 1e-14
