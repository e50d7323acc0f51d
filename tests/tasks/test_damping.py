"""DampingTask: H = diag(W), c = 0 (its error is identically 0, so no finite-difference check applies)."""

from __future__ import annotations

import mink
import mujoco
import numpy as np
import pytest

from tests.conftest import random_q
from tests.tasks.helpers import generic_objective
from wbc.errors import InputError
from wbc.tasks.damping import DampingTask


def test_objective(robot):
    robot.update(random_q(robot, np.random.default_rng(20)))
    weight = np.linspace(0.1, 2.0, robot.nv)
    task = DampingTask(robot, weight)
    fast, generic = task.compute_qp_objective(robot), generic_objective(task, robot)
    assert np.array_equal(fast.H, np.diag(weight)) and not fast.c.any()
    assert np.allclose(fast.H, generic.H) and np.allclose(fast.c, generic.c)
    assert np.array_equal(DampingTask(robot, 0.5).compute_qp_objective(robot).H, 0.5 * np.eye(robot.nv))


def test_bad_weight_names_the_field(robot):
    with pytest.raises(InputError, match="weight"):
        DampingTask(robot, -1.0)
    with pytest.raises(InputError, match="weight"):
        DampingTask(robot, np.ones(3))
    with pytest.raises(InputError, match="weight"):
        DampingTask(robot, np.nan)


def test_matches_mink_damping_task(robot):
    model = mujoco.MjModel.from_xml_path(str(robot.description.mjcf_path))
    configuration = mink.Configuration(model)
    theirs = mink.DampingTask(model, cost=0.3).compute_qp_objective(configuration)  # mink's cost is √weight
    ours = DampingTask(robot, 0.09).compute_qp_objective(robot)
    assert np.allclose(ours.H, theirs.H) and np.allclose(ours.c, theirs.c)
