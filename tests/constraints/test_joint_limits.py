"""JointLimitConstraint: brakeable bounds, a feasible way back from outside, the Chan–Dubey metric."""

from __future__ import annotations

import types

import numpy as np
import pytest

from tests.conftest import random_q
from wbc.analysis.penalties import motion_joint_limit_weights
from wbc.bounds import merge_bounds
from wbc.constraints.joint_limits import JointLimitConstraint
from wbc.constraints.velocity import VelocityLimit
from wbc.errors import ConfigError

DT = 0.01


def test_bounds_keep_the_step_inside_the_margin_and_brakeable(robot):
    con = JointLimitConstraint(robot, margin=0.01, braking=0.5)
    rng = np.random.default_rng(0)
    b = con.index
    for _ in range(50):
        q = random_q(robot, rng, margin=0.02)
        robot.update(q)
        bounds = con.compute_bounds(robot, DT)
        upper, lower = bounds.upper[b], bounds.lower[b]
        room_up = robot.limits.q_max[b] - 0.01 - q[b]
        room_down = q[b] - robot.limits.q_min[b] - 0.01
        assert np.all(0 <= upper) and np.all(upper <= room_up) and np.all(-lower <= room_down)
        # the velocity left after the largest step still stops in the remaining room at a_b
        a = 0.5 * robot.limits.acceleration[b]
        v = upper / DT
        assert np.all(v**2 / (2 * a) <= room_up - upper + 1e-12)
    assert np.all(np.isinf(bounds.upper[robot.group_indices["base"]]))


def test_start_outside_the_limits_moves_back_at_the_velocity_limit(robot):
    con, vel = JointLimitConstraint(robot), VelocityLimit(robot)
    q = robot.q_home.copy()
    j = robot.indices(["left_elbow_pitch"])[0]
    q[j] = robot.limits.q_max[j] + 0.2
    robot.update(q)
    lb, ub = merge_bounds([con.compute_bounds(robot, DT), vel.compute_bounds(robot, DT)], robot.nv)
    assert np.all(lb <= ub)
    assert ub[j] == pytest.approx(-robot.limits.velocity[j] * DT) and lb[j] == ub[j]


def test_metric_is_the_chan_dubey_weight(robot):
    con = JointLimitConstraint(robot)
    rng = np.random.default_rng(1)
    lim = robot.limits
    for step in (None, rng.normal(size=robot.nv)):
        if step is not None:
            con.observe(step)
        q = random_q(robot, rng, margin=0.001)
        robot.update(q)
        expected = motion_joint_limit_weights(q, step, lim.q_min, lim.q_max)
        np.testing.assert_allclose(con.compute_metric(robot, DT), expected, rtol=1e-12)
    con.reset()
    assert JointLimitConstraint(robot, weighting=False).compute_metric(robot, DT) is None


def test_a_resting_joint_keeps_its_weight_through_round_off_steps(robot):
    """Near its upper limit a joint is weighted; a step away of round-off size (the smoother's ~1e-20 of a
    resting joint) keeps the weight as an exact zero step does, a real step away drops it to 1."""
    con = JointLimitConstraint(robot)
    j = robot.indices(["left_elbow_pitch"])[0]
    q = robot.q_home.copy()
    q[j] = robot.limits.q_max[j] - 0.02
    robot.update(q)
    weights = []
    for size in (0.0, 1e-20, 1e-6):
        step = np.zeros(robot.nv)
        step[j] = -size
        con.reset()
        con.observe(step)
        weights.append(con.compute_metric(robot, DT)[j])
    assert weights[0] > 10.0
    assert weights[1] == weights[0]
    assert weights[2] == 1.0


def test_bad_parameters_name_the_field(robot):
    with pytest.raises(ConfigError, match="margin"):
        JointLimitConstraint(robot, margin=-1.0)
    with pytest.raises(ConfigError, match="braking"):
        JointLimitConstraint(robot, braking=0.0)


def test_a_gap_in_the_bounded_joints_changes_no_joint_bound(robot):
    """Bounded joints that are not one contiguous block (read and written by index, not by slice) get the
    same bounds and weights as in the contiguous case; the unbounded joint stays free."""
    free = robot.indices(["left_elbow_pitch"])[0]
    lim = robot.limits
    q_min, q_max = lim.q_min.copy(), lim.q_max.copy()
    q_min[free], q_max[free] = -np.inf, np.inf
    gapped = types.SimpleNamespace(nv=robot.nv, q=None, limits=types.SimpleNamespace(
        q_min=q_min, q_max=q_max, acceleration=lim.acceleration, jerk=lim.jerk))
    whole, split = JointLimitConstraint(robot), JointLimitConstraint(gapped)
    assert whole._contiguous and not split._contiguous
    other = np.setdiff1d(whole.index, [free])
    rng = np.random.default_rng(2)
    for k in range(20):
        q = random_q(robot, rng, margin=0.001)
        if k % 5 == 0:  # beyond a limit: the way back
            q[other[k % other.size]] = q_max[other[k % other.size]] + 0.05
        robot.update(q)
        gapped.q = robot.q
        b_whole, b_split = whole.compute_bounds(robot, DT), split.compute_bounds(gapped, DT)
        np.testing.assert_array_equal(b_split.upper[other], b_whole.upper[other])
        np.testing.assert_array_equal(b_split.lower[other], b_whole.lower[other])
        assert b_split.upper[free] == np.inf and b_split.lower[free] == -np.inf
        w_whole, w_split = whole.compute_metric(robot, DT), split.compute_metric(gapped, DT)
        np.testing.assert_array_equal(w_split[other], w_whole[other])
        assert w_split[free] == 1.0
        step = rng.normal(size=robot.nv) * 1e-3
        whole.observe(step)
        split.observe(step)
