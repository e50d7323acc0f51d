"""Objective: the factored forms give the H and c they stand for, and every task's term equals the dense formula
(the least-squares base-class term included), with LM damping; copies and pickles of tasks give the same terms."""

from __future__ import annotations

import copy
import pickle

import numpy as np
import pytest

from tests.conftest import random_q
from tests.tasks.helpers import every_task, generic_objective, set_targets
from wbc.tasks import PostureTask, Task
from wbc.tasks.task import Objective


def test_factored_forms_give_their_H_and_c():
    rng = np.random.default_rng(70)
    A, r, d, c = rng.standard_normal((4, 5)), rng.standard_normal(4), rng.uniform(0, 2, 5), rng.standard_normal(5)
    term = Objective.least_squares(A, r, 0.3)
    assert term.has_c and term.d is None
    np.testing.assert_allclose(term.H, A.T @ A + 0.3 * np.eye(5), rtol=1e-14)
    np.testing.assert_allclose(term.c, A.T @ r, rtol=1e-14)
    assert np.array_equal(term.H, term.H.T) and not term.H.flags.writeable
    term = Objective.diagonal(d, c, 0.1)
    assert term.has_c and term.A is None
    np.testing.assert_array_equal(term.H, np.diag(d + 0.1))
    assert term.c is c
    term = Objective.diagonal(d)
    assert not term.has_c and not term.c.any() and term.c.shape == (5,)
    term = Objective(np.eye(2), np.ones(2))
    assert term.has_c and term.A is None and term.d is None and term.mu == 0.0 and term.rate is None
    rate = rng.standard_normal(4)
    term = Objective.least_squares(A, r, rate=rate)  # the feed-forward is the QP's (dt), not in c
    assert term.rate is rate and Objective.least_squares(A, r).rate is None
    np.testing.assert_allclose(term.c, A.T @ r, rtol=1e-14)
    assert Objective.diagonal(d, c, rate=c).rate is c and Objective.diagonal(d, c).rate is None


def test_every_task_and_the_base_class_term_match_the_dense_formula(robot):
    rng = np.random.default_rng(71)
    tasks = every_task(robot)
    posture = next(t for t in tasks if isinstance(t, PostureTask))
    for _ in range(3):
        robot.update(random_q(robot, rng))
        set_targets(tasks, robot, rng.standard_normal(3))
        robot.update(random_q(robot, rng))
        for task in tasks:
            dense = generic_objective(task, robot)
            scale = max(1.0, np.abs(dense.H).max())
            for term in (task.compute_qp_objective(robot), Task.compute_qp_objective(task, robot)):
                assert np.abs(term.H - dense.H).max() <= 1e-12 * scale, task.name
                assert np.abs(term.c - dense.c).max() <= 1e-12 * scale, task.name
        assert posture.compute_qp_objective(robot).mu > 0.0  # LM damping is exercised


def test_posture_term_follows_gain_and_weight_changes(robot):
    robot.update(random_q(robot, np.random.default_rng(72)))
    task = PostureTask(robot, weight=0.2, gain=0.3)
    for field, value in (("gain", 0.7), ("weight", 0.5), ("gain", 0.0), ("weight", 0.2)):
        task.compute_qp_objective(robot)  # builds the cached diagonal
        setattr(task, field, value)
        term, dense = task.compute_qp_objective(robot), generic_objective(task, robot)
        np.testing.assert_allclose(term.H, dense.H, rtol=0, atol=1e-15)
        np.testing.assert_allclose(term.c, dense.c, rtol=0, atol=1e-15)


@pytest.mark.parametrize("duplicate", [copy.deepcopy, lambda obj: pickle.loads(pickle.dumps(obj))])
def test_copied_tasks_and_robot_give_the_terms_of_the_originals(robot, duplicate):
    """A deep copy or a pickle of the tasks (with or without their robot) gives the original's terms, bit for bit,
    on the same configurations."""
    rng = np.random.default_rng(72)
    tasks = every_task(robot)
    robot.update(random_q(robot, rng))
    set_targets(tasks, robot, rng.standard_normal(3))
    for task in tasks:
        task.compute_qp_objective(robot)  # fill every cache before copying
    twin_robot, twin_tasks = duplicate((robot, tasks))
    lone_tasks = duplicate(tasks)  # evaluated on the original robot
    for _ in range(3):
        q = random_q(robot, rng)
        robot.update(q)
        twin_robot.update(q)
        for task, twin, lone in zip(tasks, twin_tasks, lone_tasks, strict=True):
            ours = task.compute_qp_objective(robot)
            for other in (twin.compute_qp_objective(twin_robot), lone.compute_qp_objective(robot)):
                np.testing.assert_array_equal(other.H, ours.H, err_msg=task.name)
                np.testing.assert_array_equal(other.c, ours.c, err_msg=task.name)
