"""NonHolonomicBase: the lateral row and the wheel-speed rows."""

from __future__ import annotations

import numpy as np

from wbc.constraints.nonholonomic import NonHolonomicBase
from wbc.differential_drive import base_twist_from_world, wheel_speeds

DT = 0.01


def test_lateral_row_zero_means_no_sideways_motion(robot):
    con = NonHolonomicBase(robot)
    q = robot.q_home.copy()
    q[2] = 0.7
    robot.update(q)
    rows = con.compute_qp_equalities(robot, DT)
    step = np.zeros(robot.nv)
    step[:3] = [np.cos(0.7), np.sin(0.7), 0.3]  # forward along the heading
    assert abs(rows.matrix @ step) < 1e-15
    step[:3] = [-np.sin(0.7), np.cos(0.7), 0.0]  # sideways
    assert abs(rows.matrix @ step - 1.0) < 1e-15


def test_wheel_rows_bound_both_wheels(robot):
    con = NonHolonomicBase(robot)
    q = robot.q_home.copy()
    q[2] = -1.2
    robot.update(q)
    rows = con.compute_qp_inequalities(robot, DT)
    g = robot.description.base
    rng = np.random.default_rng(3)
    for _ in range(100):
        step = np.zeros(robot.nv)
        forward, turn = rng.uniform(-0.01, 0.01), rng.uniform(-0.03, 0.03)
        step[:3] = [forward * np.cos(-1.2), forward * np.sin(-1.2), turn]
        twist = base_twist_from_world(-1.2, step[:3] / DT)
        wheels = wheel_speeds(twist[0], twist[2], g)
        inside = np.all(np.abs(wheels) <= g.max_wheel_speed + 1e-12)
        assert inside == np.all(rows.matrix @ step <= rows.vector + 1e-15)
