"""VelocityLimit and AccelerationLimit bounds on the step."""

from __future__ import annotations

import numpy as np
import pytest

from wbc.constraints.velocity import AccelerationLimit, VelocityLimit
from wbc.errors import ConfigError

DT = 0.01


def test_velocity_bounds_are_v_max_dt(robot):
    b = VelocityLimit(robot, scale=0.5).compute_bounds(robot, DT)
    np.testing.assert_allclose(b.upper, 0.5 * robot.limits.velocity * DT)
    np.testing.assert_allclose(b.lower, -b.upper)


def test_acceleration_bounds_follow_the_last_step(robot):
    con = AccelerationLimit(robot)
    assert con.compute_bounds(robot, DT) is None  # nothing observed yet
    step = np.linspace(-0.01, 0.01, robot.nv)
    con.observe(step)
    b = con.compute_bounds(robot, DT)
    np.testing.assert_allclose(b.upper - step, robot.limits.acceleration * DT**2)
    np.testing.assert_allclose(step - b.lower, robot.limits.acceleration * DT**2)
    assert b.relaxable
    con.reset()
    assert con.compute_bounds(robot, DT) is None


def test_jerk_box_lies_inside_the_acceleration_box(robot):
    con = AccelerationLimit(robot, jerk=True)
    con.observe(np.zeros(robot.nv))
    con.observe(np.full(robot.nv, 1e-4))
    b = con.compute_bounds(robot, DT)
    predicted = 2e-4
    assert np.all(b.lower >= 1e-4 - robot.limits.acceleration * DT**2 - 1e-15)
    assert np.all(b.upper <= predicted + robot.limits.jerk * DT**3 + 1e-15) and np.all(b.lower <= b.upper)


def test_scale_is_validated(robot):
    with pytest.raises(ConfigError, match=r"VelocityLimit\.scale"):
        VelocityLimit(robot, scale=1.5)


@pytest.mark.parametrize("jerk", [False, True])
def test_acceleration_box_follows_every_observed_step(robot, jerk):
    con = AccelerationLimit(robot, jerk=jerk)
    change, band = robot.limits.acceleration * DT**2, robot.limits.jerk * DT**3
    rng = np.random.default_rng(3)
    steps = []
    for _ in range(5):
        steps.append(rng.normal(size=robot.nv) * 1e-4)
        con.observe(steps[-1])
        b = con.compute_bounds(robot, DT)  # the same Bounds, rewritten: read before the next observe
        s1, s2 = steps[-1], steps[-2] if len(steps) > 1 else steps[-1]
        lower, upper = s1 - change, s1 + change
        if jerk:
            lower = np.minimum(np.maximum(lower, 2 * s1 - s2 - band), s1 + change)
            upper = np.maximum(np.minimum(upper, 2 * s1 - s2 + band), s1 - change)
            lower, upper = np.minimum(lower, upper), np.maximum(lower, upper)
        np.testing.assert_array_equal(b.lower, lower)
        np.testing.assert_array_equal(b.upper, upper)
