"""MuJoCo backend: joint servos, kinematic differential-drive base, obstacles, clamping, torque, ellipsoids."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from wbc.backends import make_backend
from wbc.backends.mujoco_sim import MujocoBackend, hand_ellipsoids
from wbc.errors import InputError
from wbc.robot import RobotModel
from wbc.state import Command


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return RobotModel("humanoid15")


def command(backend, q=None, wheels=(0.0, 0.0)):
    q = backend.robot.q_home.copy() if q is None else q
    return Command(t=0.0, q=q, dq=np.zeros_like(q), wheel_speeds=np.asarray(wheels, dtype=float))


def run_for(backend, seconds, cmd):
    dt = backend.model.opt.timestep
    start = backend.read_state().t
    for k in range(1, round(seconds / dt) + 1):
        backend.send(cmd)
        backend.advance(start + k * dt)
    return backend.read_state()


def test_base_follows_differential_drive(robot):
    with MujocoBackend(robot) as backend:
        backend.enable()
        r, b = robot.description.base.wheel_radius, robot.description.base.track_width
        wheels = np.array([2.0, 3.0])
        state = run_for(backend, 2.0, command(backend, wheels=wheels))
        v, w = r * wheels.mean(), r * (wheels[1] - wheels[0]) / b
        assert state.base_twist == pytest.approx([v, w], abs=1e-3)
        x, y, yaw = state.q[:3]
        assert yaw == pytest.approx(w * 2.0, abs=0.01)  # lag of the velocity servo: ~ 15 ms
        assert np.hypot(x - v / w * np.sin(yaw), y - v / w * (1 - np.cos(yaw))) < 0.01  # on the arc
        lateral = -np.sin(yaw) * state.dq[0] + np.cos(yaw) * state.dq[1]
        assert abs(lateral) < 1e-3


def test_joint_servos_hold_and_torque_off_goes_limp(robot):
    with MujocoBackend(robot) as backend:
        backend.enable()
        q = robot.q_home.copy()
        i = robot.indices(["right_shoulder_pitch"])[0]
        q[i] = -1.0
        held = run_for(backend, 0.5, command(backend, q))
        assert held.q[i] == pytest.approx(-1.0, abs=0.01)  # gravity sag of a stiff servo
        backend.disable()
        limp = run_for(backend, 0.3, command(backend, q))
        assert abs(limp.q[i] - held.q[i]) > 0.1  # the arm falls


def test_commands_outside_limits_are_clamped_and_counted(robot):
    with MujocoBackend(robot) as backend:
        i = robot.indices(["hip_pitch"])[0]
        q = robot.q_home.copy()
        q[i] = 5.0
        backend.send(command(backend, q))
        assert backend.data.ctrl[i] == pytest.approx(robot.limits.q_max[i])
        assert backend.clamp_counts[i] == 1 and backend.clamp_counts.sum() == 1
        backend.send(command(backend, wheels=(100.0, 0.0)))
        assert backend.diagnostics() == {"clamped": 1, "wheel_clamped": 1}
        q[robot.indices(["left_elbow_pitch"])[0]] = np.nan
        with pytest.raises(InputError, match="left_elbow_pitch"):
            backend.send(command(backend, q))


def test_obstacles_are_in_the_scene(robot):
    obstacles = [{"name": "table", "shape": "box", "size": [0.3, 0.5, 0.02], "pos": [0.7, 0, 0.8]},
                 {"name": "ball", "shape": "sphere", "size": [0.1], "pos": [0.5, 0.4, 1.2]}]
    with MujocoBackend(robot, obstacles=obstacles) as backend:
        gid = mujoco.mj_name2id(backend.model, mujoco.mjtObj.mjOBJ_GEOM, "table")
        assert gid >= 0 and backend.model.geom_size[gid] == pytest.approx([0.3, 0.5, 0.02])
        assert backend.model.geom_contype[gid] == 1 and backend.model.geom_conaffinity[gid] == 2
    with pytest.raises(InputError, match=r"'cone'.*shape"):
        MujocoBackend(robot, obstacles=[{"name": "cone", "shape": "cone", "size": [1], "pos": [0, 0, 0]}]).connect()
    ball = {"name": "ball", "shape": "sphere", "size": [1, 2], "pos": [0, 0, 0]}
    with pytest.raises(InputError, match=r"'ball'.*size"):
        MujocoBackend(robot, obstacles=[ball]).connect()


def test_hand_ellipsoids_match_pinocchio(robot):
    with MujocoBackend(robot) as backend:
        q = robot.q_home.copy()
        q[3:] = np.linspace(-0.3, 0.4, 15)
        backend.data.qpos[:] = q
        mujoco.mj_forward(backend.model, backend.data)
        dofs = robot.chain_indices("left")
        [(centre, radii, axes)] = hand_ellipsoids(backend.model, backend.data, ["left_hand_tip"], dofs)
        robot.update(q)
        J = robot.hand_jacobian("left")[:3]
        assert centre == pytest.approx(robot.position(robot.hand_frame("left")), abs=1e-9)
        assert np.sort(radii) == pytest.approx(np.sort(np.linalg.svd(J, compute_uv=False)), abs=1e-9)
        assert axes.T @ axes == pytest.approx(np.eye(3), abs=1e-9)


def test_make_backend_by_name(robot):
    assert isinstance(make_backend("mujoco", robot), MujocoBackend)
    with pytest.raises(InputError, match="'gazebo'"):
        make_backend("gazebo", robot)
