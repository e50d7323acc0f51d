"""PostureTask: Jacobian vs finite differences, fast objective = base formula, inputs, closed loop."""

from __future__ import annotations

import mink
import mujoco
import numpy as np
import pytest

from tests.conftest import random_q
from tests.tasks.helpers import descend, fd_jacobian_error, generic_objective
from wbc.errors import InputError
from wbc.tasks.posture import PostureTask


def test_jacobian_and_objective(robot):
    rng = np.random.default_rng(10)
    task = PostureTask(robot, weight=rng.uniform(0.5, 2.0, robot.nv - 3), lm_damping=0.2, gain=0.5)
    assert task.indices.tolist() == list(range(3, robot.nv))  # the base is not pulled home by default
    for _ in range(3):
        q = random_q(robot, rng)
        assert fd_jacobian_error(task, robot, q) < 1e-8
        fast, generic = task.compute_qp_objective(robot), generic_objective(task, robot)
        assert np.allclose(fast.H, generic.H, atol=1e-14) and np.allclose(fast.c, generic.c, atol=1e-14)


def test_selected_joints_and_closed_loop(robot):
    rng = np.random.default_rng(11)
    task = PostureTask(robot, joints=["hip_yaw", "left_elbow_pitch"], target=random_q(robot, rng))
    assert task.compute_jacobian(robot).shape == (2, robot.nv)
    before, after = descend(task, robot, random_q(robot, rng), steps=3)
    assert after < 1e-5 * before


def test_bad_inputs_name_the_field(robot):
    with pytest.raises(InputError, match="target"):
        PostureTask(robot, target=np.full(robot.nv, np.nan))
    with pytest.raises(InputError, match="target"):
        PostureTask(robot, target=np.zeros(3))
    with pytest.raises(InputError, match="joints"):
        PostureTask(robot, joints=["no_such_joint"])
    with pytest.raises(InputError, match="weight"):
        PostureTask(robot, weight=-1.0)
    with pytest.raises(InputError, match="weight"):
        PostureTask(robot, weight=np.ones(4))


def test_matches_mink_posture_task(robot):
    configuration = mink.Configuration(mujoco.MjModel.from_xml_path(str(robot.description.mjcf_path)))
    rng = np.random.default_rng(12)
    q, q_target = random_q(robot, rng), random_q(robot, rng)
    robot.update(q)
    configuration.update(q)
    ours = PostureTask(robot, weight=4.0, target=q_target)
    theirs = mink.PostureTask(configuration.model, cost=2.0)  # mink's cost is √weight
    theirs.set_target(q_target)
    idx = ours.indices
    assert np.allclose(ours.compute_error(robot), theirs.compute_error(configuration)[idx], atol=1e-14)
    H_mink = theirs.compute_qp_objective(configuration).H
    assert np.allclose(ours.compute_qp_objective(robot).H[np.ix_(idx, idx)], H_mink[np.ix_(idx, idx)])
