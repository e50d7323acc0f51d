"""BaseCoordinates: the smoother's coordinates [s, ψ, joints] and their map to q, bit for bit the former
Controller methods (``_to_smoother``, ``_target_velocity``, the base part of ``_command``, ``_joint_path``,
``_joint_ranges``), kept here as references."""

from __future__ import annotations

import math

import numpy as np
import pytest

from wbc.base_coordinates import BaseCoordinates, joint_ranges_of
from wbc.differential_drive import base_speed_limits, base_twist_from_world, lateral_row, to_forward, to_world

BASE, JOINTS = (0, 1, 2), slice(3, 18)


def former_to_smoother(q, dq, path):
    bx, by, byaw = BASE
    yaw = float(q[byaw])
    z, v = np.empty(17), np.empty(17)
    z[0], z[1] = path, yaw
    v[0], v[1] = math.cos(yaw) * dq[bx] + math.sin(yaw) * dq[by], dq[byaw]
    z[2:], v[2:] = q[JOINTS], dq[JOINTS]
    return z, v


def former_target_velocity(q, step, dt):
    bx, by, byaw = BASE
    v = np.empty(17)
    yaw = float(q[byaw])
    v[0] = math.cos(yaw) * (float(step[bx]) / dt) + math.sin(yaw) * (float(step[by]) / dt)
    v[1] = float(step[byaw]) / dt
    v[2:] = step[JOINTS] / dt
    return v


def former_command(q, position, velocity, yaw_before, path_before):
    q_cmd, dq_cmd = np.empty(18), np.empty(18)
    q_cmd[JOINTS], dq_cmd[JOINTS] = position[2:], velocity[2:]
    bx, by, byaw = BASE
    path, yaw = float(position[0]), float(position[1])
    ds = path - path_before
    mid = 0.5 * (yaw_before + yaw)
    q_cmd[bx] = float(q[bx]) + ds * math.cos(mid)
    q_cmd[by] = float(q[by]) + ds * math.sin(mid)
    q_cmd[byaw] = yaw
    forward, yaw_rate = float(velocity[0]), float(velocity[1])
    dq_cmd[bx], dq_cmd[by], dq_cmd[byaw] = forward * math.cos(yaw), forward * math.sin(yaw), yaw_rate
    return q_cmd, dq_cmd


def former_joint_path(q, path):
    out = np.empty((path.shape[0], 18))
    out[:, JOINTS] = path[:, 2:]
    bx, by, byaw = BASE
    yaw = float(q[byaw]) + path[:, 1]
    ds, mid = np.diff(path[:, 0], prepend=0.0), 0.5 * (yaw + np.r_[yaw[0], yaw[:-1]])
    out[:, bx], out[:, by] = np.cumsum(ds * np.cos(mid)), np.cumsum(ds * np.sin(mid))
    out[:, byaw] = path[:, 1]
    return out


def former_joint_ranges(q, low, high):
    low_q, high_q = np.empty(18), np.empty(18)
    low_q[JOINTS], high_q[JOINTS] = low[2:], high[2:]
    bx, by, byaw = BASE
    yaw = float(q[byaw])
    for i, axis in ((bx, math.cos(yaw)), (by, math.sin(yaw))):
        a, b = axis * low[0], axis * high[0]
        low_q[i], high_q[i] = min(a, b), max(a, b)
    low_q[byaw], high_q[byaw] = low[1], high[1]
    return low_q, high_q


@pytest.fixture(scope="module")
def coords(robot):
    return BaseCoordinates(robot)


def test_layout_and_limits(robot, coords):
    assert coords.base == BASE and coords.joints == JOINTS and coords.offset == 2 and coords.n == 17
    np.testing.assert_array_equal(coords.dof_of_joint, np.r_[0, 0, 1, np.arange(2, 17)])
    lim = robot.limits
    v, a, j = coords.limits(robot)
    np.testing.assert_array_equal(v, np.r_[base_speed_limits(lim.velocity[0], lim.velocity[2], robot.description.base),
                                           lim.velocity[3:]])
    np.testing.assert_array_equal(a, np.r_[lim.acceleration[[0, 2]], lim.acceleration[3:]])
    np.testing.assert_array_equal(j, np.r_[lim.jerk[[0, 2]], lim.jerk[3:]])


@pytest.mark.parametrize("seed", range(5))
def test_maps_equal_the_former_controller_methods_bit_for_bit(coords, seed):
    rng = np.random.default_rng(seed)
    q, dq, step = rng.uniform(-4, 4, 18), rng.normal(size=18), 1e-2 * rng.normal(size=18)
    path = float(rng.normal())
    for ours, former in zip(coords.to_smoother(q, dq, path), former_to_smoother(q, dq, path), strict=True):
        np.testing.assert_array_equal(ours, former)
    np.testing.assert_array_equal(coords.target_velocity(q, step, 0.01, np.empty(17)),
                                  former_target_velocity(q, step, 0.01))
    position, velocity, yaw_before = rng.normal(size=17), rng.normal(size=17), float(rng.normal())
    for ours, former in zip(coords.to_q(q, position, velocity, yaw_before, path),
                            former_command(q, position, velocity, yaw_before, path), strict=True):
        np.testing.assert_array_equal(ours, former)
    stop = np.cumsum(1e-2 * rng.normal(size=(9, 17)), axis=0)
    np.testing.assert_array_equal(coords.joint_path(q, stop), former_joint_path(q, stop))
    low = -np.abs(rng.normal(size=17))
    high = np.abs(rng.normal(size=17))
    for ours, former in zip(coords.joint_ranges(q, low, high), former_joint_ranges(q, low, high), strict=True):
        np.testing.assert_array_equal(ours, former)
    python = joint_ranges_of.py_func(float(q[2]), low, high, np.array(BASE), np.arange(3, 18), 2, np.empty(18),
                                     np.empty(18))
    for ours, py in zip(coords.joint_ranges(q, low, high), python, strict=True):
        np.testing.assert_array_equal(ours, py)


def test_stop_box_holds_the_extrema_and_the_base_path_by_its_travel(coords):
    rng = np.random.default_rng(3)
    q, start, position = rng.normal(size=18), rng.normal(size=17), rng.normal(size=17)
    lowest, highest = position - rng.uniform(0, 0.1, 17), position + rng.uniform(0, 0.1, 17)
    travel = rng.uniform(0.1, 0.2, 17)
    low, high = coords.stop_box(q, start, position, lowest, highest, travel)
    step = position[0] - start[0]
    expected = former_joint_ranges(q, np.r_[step - travel[0], lowest[1:] - start[1:]],
                                   np.r_[step + travel[0], highest[1:] - start[1:]])
    for ours, former in zip((low, high), expected, strict=True):
        np.testing.assert_array_equal(ours, former)


def test_the_command_moves_the_base_along_its_heading(coords):
    """The command's base velocity has no lateral part, and the forward part is the smoother's."""
    rng = np.random.default_rng(9)
    q = rng.normal(size=18)
    position, velocity = rng.normal(size=17), rng.normal(size=17)
    q_cmd, dq_cmd = coords.to_q(q, position, velocity, float(q[2]), 0.0)
    assert abs(lateral_row(q_cmd[2]) @ dq_cmd[:3]) < 1e-15
    assert to_forward(q_cmd[2], dq_cmd[0], dq_cmd[1]) == pytest.approx(velocity[0], abs=1e-15)
    twist = base_twist_from_world(q_cmd[2], dq_cmd[:3])
    np.testing.assert_allclose(twist, [velocity[0], 0.0, velocity[1]], atol=1e-15)
    np.testing.assert_allclose(to_world(q_cmd[2], velocity[0]), dq_cmd[:2], rtol=0, atol=0)


def test_without_a_base_the_coordinates_are_q(robot, coords):
    robot_groups = robot.group_indices
    try:
        robot.group_indices = {k: v for k, v in robot_groups.items() if k != "base"}
        plain = BaseCoordinates(robot)
    finally:
        robot.group_indices = robot_groups
    assert plain.base is None and plain.offset == 0 and plain.n == 18
    q, dq = np.arange(18.0), np.ones(18)
    z, v = plain.to_smoother(q, dq, 5.0)
    np.testing.assert_array_equal(z, q)
    np.testing.assert_array_equal(plain.target_velocity(q, dq, 0.5, np.empty(18)), 2.0 * dq)
    for ours, state in zip(plain.to_q(q, z, v, 0.0, 0.0), (q, dq), strict=True):
        np.testing.assert_array_equal(ours, state)
    path = np.ones((3, 18))
    np.testing.assert_array_equal(plain.joint_path(q, path), path)
