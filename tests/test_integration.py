"""The whole stack: the QP controller drives the MuJoCo backend and the emulated servo bus through the loop."""

from __future__ import annotations

import dataclasses

import numpy as np

from wbc.backends import make_backend
from wbc.backends.emulator import ServoEmulator
from wbc.backends.hardware import HardwareConfig
from wbc.controller import Controller
from wbc.controller_config import ControllerConfig, standard_constraints
from wbc.logs import read_log
from wbc.loop import LoopConfig, run_loop
from wbc.robot import RobotModel
from wbc.tasks import DampingTask, FrameTask, PostureTask

RATE = 100.0
GAIN = 0.05
OFFSET = np.array([0.06, 0.03, 0.05])  # m, a reach of the left hand from home


def reach_controller(robot: RobotModel) -> tuple[Controller, np.ndarray]:
    robot.update(robot.q_home)
    left = FrameTask(robot, "left", position_weight=100.0, orientation_weight=0.0, gain=GAIN)
    left.set_target_from_configuration(robot)
    target = left.p_world_target + OFFSET
    left.set_target(target)
    right = FrameTask(robot, "right", position_weight=100.0, orientation_weight=1.0, gain=GAIN)
    right.set_target_from_configuration(robot)
    tasks = [left, right, PostureTask(robot, weight=1e-2, gain=0.05), DampingTask(robot, 0.1)]
    config = ControllerConfig(dt=1.0 / RATE, diagnostics_every=0)
    return Controller(robot, tasks, standard_constraints(robot, config), config=config), target


def hand_error(robot: RobotModel, q: np.ndarray, target: np.ndarray) -> float:
    robot.update(q)
    return float(np.linalg.norm(robot.position(robot.hand_frame("left")) - target))


def run(backend_kind: str, log_path) -> tuple[RobotModel, np.ndarray, list[dict]]:
    """The same script for both backends: only ``backend_kind`` differs. Returns the model, the target and
    the logged ticks."""
    robot = RobotModel()
    controller, target = reach_controller(robot)
    config = LoopConfig(rate_hz=RATE, duration=1.5, realtime=False, log_path=log_path)
    options = {}
    emulator = None
    if backend_kind == "dynamixel":
        # in-process emulator in lock-step with MuJoCo; a 100 ms latency timer as in test_dynamixel
        emulator = ServoEmulator(robot=robot, plant="mujoco", lockstep=1.0 / RATE).__enter__()
        options = {"port": emulator.port, "hardware": dataclasses.replace(
            HardwareConfig.load(robot.description.directory / "hardware.toml", robot), latency_timer_ms=100.0)}
    try:
        with make_backend(backend_kind, robot, **options) as backend:
            result = run_loop(backend, controller, config)
    finally:
        if emulator is not None:
            emulator.__exit__(None, None, None)
    assert result.reason == "completed", result.message
    return robot, target, read_log(log_path).ticks


def test_controller_drives_both_backends_alike(tmp_path):
    """The QP controller reaches a target through the loop on MuJoCo and over the emulated servo bus; every
    tick is logged, none brakes, and the two runs' measured joint trajectories agree within a few servo ticks
    (the bus quantises positions to 4096 ticks per turn, and the controller closes the loop on them)."""
    runs = {kind: run(kind, tmp_path / f"{kind}.mcap") for kind in ("mujoco", "dynamixel")}
    for robot, target, ticks in runs.values():
        assert [t["k"] for t in ticks] == list(range(int(1.5 * RATE)))
        assert not any(t["braking"] for t in ticks)
        assert hand_error(robot, np.array(ticks[0]["state"]["q"]), target) > 0.05
        assert hand_error(robot, np.array(ticks[-1]["state"]["q"]), target) < 3e-3
    robot = runs["mujoco"][0]
    joints = np.setdiff1d(np.arange(robot.nq), robot.group_indices["base"])
    q_sim, q_bus = (np.array([t["state"]["q"] for t in runs[k][2]])[:, joints] for k in ("mujoco", "dynamixel"))
    assert np.abs(q_sim - q_bus).max() < 3 * 2 * np.pi / 4096
