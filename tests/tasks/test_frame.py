"""FrameTask: Jacobian vs finite differences, mink parity (exact mapping), inputs, closed loop."""

from __future__ import annotations

import mink
import mujoco
import numpy as np
import pinocchio as pin
import pytest

from tests.conftest import random_q
from tests.tasks.helpers import descend, fd_jacobian_error, generic_objective, worst_mink_mismatch
from wbc.errors import InputError
from wbc.tasks.frame import POSE_ROWS, FrameTask, weighted_pose_rows


def _random_target(robot, rng) -> pin.SE3:
    robot.update(random_q(robot, rng))
    return robot.placement(robot.hand_frame("right")).copy()


@pytest.mark.parametrize("mode", ["pose", "position", "orientation"])
def test_jacobian_matches_finite_differences(robot, mode):
    rng = np.random.default_rng(1)
    task = FrameTask(robot, "right", mode=mode)
    worst = 0.0
    for _ in range(10):
        task.set_target(_random_target(robot, rng))
        q = random_q(robot, rng)
        robot.update(q)
        if mode != "position" and np.linalg.norm(task.compute_error(robot)[-3:]) > 2.8:
            continue  # log₃ is discontinuous at π: no derivative there
        worst = max(worst, fd_jacobian_error(task, robot, q))
    assert worst < 1e-7


def _mink_map(e: np.ndarray, R_target: np.ndarray) -> np.ndarray:
    """The documented map from our error to mink's: −log₆(SE3(R*ᵀ exp₃(e_R) R*, R*ᵀ e_p))."""
    T_target_frame = pin.SE3(R_target.T @ pin.exp3(e[3:]) @ R_target, R_target.T @ e[:3])
    return -pin.log6(T_target_frame).vector


def test_matches_mink_up_to_documented_mapping(robot):
    theirs = mink.FrameTask("left_hand_tip", "site", position_cost=1.0, orientation_cost=1.0)
    worst_e, worst_J = worst_mink_mismatch(FrameTask(robot, "left_hand_tip"), theirs, robot, _random_target, _mink_map,
                                           np.random.default_rng(2))
    assert worst_e < 1e-10
    assert worst_J < 1e-6


def test_at_target_jacobian_is_rotated_minus_minks(robot):
    model = mujoco.MjModel.from_xml_path(str(robot.description.mjcf_path))
    configuration = mink.Configuration(model)
    q = random_q(robot, np.random.default_rng(3))
    robot.update(q)
    configuration.update(q)
    ours = FrameTask(robot, "right")
    ours.set_target_from_configuration(robot)
    theirs = mink.FrameTask("right_hand_tip", "site", position_cost=1.0, orientation_cost=1.0)
    theirs.set_target_from_configuration(configuration)
    R = robot.placement("right_hand_tip").rotation
    Omega = np.kron(np.eye(2), R.T)
    assert np.abs(ours.compute_error(robot)).max() < 1e-12
    assert np.abs(-Omega @ ours.compute_jacobian(robot) - theirs.compute_jacobian(configuration)).max() < 1e-10


def test_objective_is_the_base_formula_and_position_mode_ignores_rotation(robot):
    rng = np.random.default_rng(4)
    robot.update(random_q(robot, rng))
    target = _random_target(robot, rng)
    robot.update(random_q(robot, rng))
    pose = FrameTask(robot, "right", position_weight=[1.0, 2.0, 3.0], orientation_weight=0.0, lm_damping=0.1)
    position = FrameTask(robot, "right", position_weight=[1.0, 2.0, 3.0], mode="position", lm_damping=0.1)
    pose.set_target(target)
    position.set_target(target.translation)
    a, b = pose.compute_qp_objective(robot), position.compute_qp_objective(robot)
    g = generic_objective(pose, robot)
    assert np.allclose(a.H, g.H) and np.allclose(a.c, g.c)
    # orientation weight 0 leaves only the (decoupled) position rows; LM damping differs only via e_R
    assert np.allclose(a.c, b.c)


@pytest.mark.parametrize("mode", ["pose", "position"])
def test_closed_loop_reduces_error(robot, mode):
    rng = np.random.default_rng(5)
    task = FrameTask(robot, "left", mode=mode, lm_damping=1e-3)
    robot.update(random_q(robot, rng))
    start_q = robot.q.copy()
    robot.update(robot.q + 0.2 * rng.standard_normal(robot.nv) * (np.arange(robot.nv) > 2))
    task.set_target_from_configuration(robot)
    before, after = descend(task, robot, start_q)
    assert after < 1e-3 * before


def test_bad_inputs_name_the_field(robot):
    task = FrameTask(robot, "left")
    with pytest.raises(InputError, match="target"):
        task.compute_error(robot)
    with pytest.raises(InputError, match=r"target\.position"):
        task.set_target(np.array([0.1, np.nan, 0.2]))
    with pytest.raises(InputError, match=r"target\.translation"):
        task.set_target(pin.SE3(np.eye(3), np.array([np.inf, 0.0, 0.0])))
    with pytest.raises(InputError, match=r"target\.position"):
        task.set_target(np.zeros(4))
    with pytest.raises(InputError, match=r"target\.rotation"):
        task.set_target(np.zeros(3), 2.0 * np.eye(3))
    with pytest.raises(InputError, match=r"target\.rotation"):
        task.set_target(np.zeros(3))
        task.compute_error(robot)
    with pytest.raises(InputError, match=r"frame: frame 'no_such_frame'"):
        FrameTask(robot, "no_such_frame")
    with pytest.raises(InputError, match="position_weight"):
        FrameTask(robot, "left", position_weight=-1.0)
    with pytest.raises(InputError, match="orientation_weight"):
        FrameTask(robot, "left", orientation_weight=[1.0, 2.0])
    with pytest.raises(InputError, match="mode"):
        FrameTask(robot, "left", mode="twist")
    with pytest.raises(InputError, match="gain"):
        FrameTask(robot, "left", gain=2.0)


@pytest.mark.parametrize("mode", ["pose", "position", "orientation"])
def test_weighted_pose_rows_is_the_row_transform_of_the_error_and_jacobian(mode):
    """The kernel gives √W L J, gain·√W e and ‖√W e‖² with L = blkdiag(I₃, Jlog₃ᵀ) over the mode's rows, the compiled
    and the Python code alike; the inputs of the rows a mode lacks are not read (NaN here)."""
    rng = np.random.default_rng(6)
    rows = POSE_ROWS[mode]
    k = rows.stop - rows.start
    for _ in range(20):
        J = rng.standard_normal((6, 18))
        J_log = pin.Jlog3(pin.exp3(rng.standard_normal(3)))
        e = rng.standard_normal(6)
        sw, gain = rng.uniform(0.0, 3.0, k), rng.uniform()
        L = np.eye(6)
        L[3:, 3:] = J_log.T
        if rows.start == 3:
            e[:3] = np.nan
        if rows.stop == 3:
            e[3:], J_log = np.nan, np.full((3, 3), np.nan)
        args = (J, J_log, e[:3], e[3:], sw, gain, rows.start, rows.stop)
        A, r, squared = weighted_pose_rows(*args)
        np.testing.assert_allclose(A, sw[:, None] * (L @ J)[rows], rtol=0, atol=1e-12)
        np.testing.assert_allclose(r, gain * sw * e[rows], rtol=0, atol=1e-15)
        assert abs(squared - float(np.sum((sw * e[rows]) ** 2))) < 1e-12
        A_py, r_py, squared_py = weighted_pose_rows.py_func(*args)
        np.testing.assert_allclose(A_py, A, rtol=0, atol=1e-15)
        np.testing.assert_array_equal(r_py, r)
        assert abs(squared_py - squared) < 1e-15
