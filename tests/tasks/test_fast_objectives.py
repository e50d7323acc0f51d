"""The tasks' fast ``compute_qp_objective`` overrides equal the base-class formula (error, Jacobian, weights)."""

from __future__ import annotations

import numpy as np
import pytest

from tests.conftest import random_q
from tests.tasks.helpers import generic_objective
from wbc.errors import InputError
from wbc.tasks import FrameTask, PostureTask, RelativeFrameTask
from wbc.tasks.ellipsoid_alignment import EllipsoidAlignmentTask


def _tasks(robot, mode):
    frame = FrameTask(robot, "left", position_weight=[100.0, 50.0, 20.0], orientation_weight=[1.0, 2.0, 3.0],
                      mode=mode, gain=0.3, lm_damping=0.1)
    relative = RelativeFrameTask(robot, position_weight=[100.0, 50.0, 20.0], orientation_weight=[1.0, 2.0, 3.0],
                                 mode=mode, gain=0.3, lm_damping=0.1)
    return frame, relative


@pytest.mark.parametrize("mode", ["pose", "position", "orientation"])
def test_pose_objectives_match_the_base_formula(robot, mode):
    rng = np.random.default_rng(60)
    frame, relative = _tasks(robot, mode)
    robot.update(random_q(robot, rng))
    frame.set_target_from_configuration(robot)
    relative.set_target_from_configuration(robot)
    k = frame.weight.size  # the rows of the mode
    for weight, gain in ((None, None), (7.0, None), (7.0, 0.6), (np.linspace(1.0, 2.0, k), 0.6)):
        for task in (frame, relative):  # set between evaluations: the terms follow
            if weight is not None:
                task.weight = weight
            if gain is not None:
                task.gain = gain
        for _ in range(3):
            robot.update(random_q(robot, rng))
            for task in (frame, relative):
                fast, generic = task.compute_qp_objective(robot), generic_objective(task, robot)
                assert np.allclose(fast.H, generic.H, rtol=1e-12, atol=1e-10)
                assert np.allclose(fast.c, generic.c, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("hold", [True, False])
def test_alignment_and_posture_objectives_match_the_base_formula(robot, hold):
    rng = np.random.default_rng(61)
    align = EllipsoidAlignmentTask(robot, "left", axis_weight=2.0, elongation_weight=0.5, rho_target=0.9,
                                   hold_elongation=hold, gain=0.2, lm_damping=0.05)
    posture = PostureTask(robot, weight=0.3, gain=0.1)
    for i in range(6):
        if i == 3:  # set between evaluations: the cached √W must follow
            align.weight, align.gain, posture.weight = np.array([3.0, 0.25]), 0.6, 0.9
        robot.update(random_q(robot, rng))
        align.set_direction(rng.standard_normal(3))
        for task in (align, posture):
            fast, generic = task.compute_qp_objective(robot), generic_objective(task, robot)
            assert np.allclose(fast.H, generic.H, rtol=1e-12, atol=1e-14)
            assert np.allclose(fast.c, generic.c, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("kind", [FrameTask, RelativeFrameTask])
def test_pose_objectives_need_the_target_parts_their_mode_uses(robot, kind):
    robot.update(random_q(robot, np.random.default_rng(63)))
    for mode in ("pose", "orientation", "position"):
        task = FrameTask(robot, "left", mode=mode) if kind is FrameTask else RelativeFrameTask(robot, mode=mode)
        with pytest.raises(InputError, match=r"target: not set"):
            task.compute_qp_objective(robot)
        task.set_target(np.array([0.1, 0.2, 0.3]))
        if mode != "position":
            with pytest.raises(InputError, match=r"target\.rotation: not set"):
                task.compute_qp_objective(robot)
            continue
        fast, generic = task.compute_qp_objective(robot), generic_objective(task, robot)
        np.testing.assert_allclose(fast.H, generic.H, rtol=1e-12, atol=1e-10)
        np.testing.assert_allclose(fast.c, generic.c, rtol=1e-12, atol=1e-12)
