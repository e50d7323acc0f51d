"""Opening a backend by name, as ``wbc run`` does: ``mujoco`` (physics, headless unless ``viewer``) or
``dynamixel`` (the servo bus at ``port``, or the emulated bus of ``wbc.backends.emulator`` with a MuJoCo
plant behind a pty when ``emulate``).

Both lead each joint's position goal by the command's velocity times the servo's kv/kp (the MJCF's servo
model, ``robot_servo_lead``): a position servo lags a moving goal by that much, and the lag, left in, cost
the obstacle reach S p05 0.80 -> 0.39 on MuJoCo (the arm drifts in its null space while the hand task chases
the lagging hand). So the simulation and the bus see the same goals."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any

from wbc.backends import BACKENDS, Backend, make_backend
from wbc.errors import InputError
from wbc.robot import RobotModel


@contextmanager
def open_backend(name: str, robot: RobotModel, obstacles: Sequence[Any] = (), objects: Sequence[Any] = (),
                 dt: float = 0.01, port: str | None = None, emulate: bool = False,
                 viewer: bool = False) -> Iterator[tuple[Backend, Any | None]]:
    """The connected backend ``name`` (``make_backend``) and its simulation (what takes grasps and reports
    object poses: the MuJoCo backend itself, the emulator's MuJoCo plant, or None on hardware); closed on
    exit. ``dt``: the control period the emulator steps its plant by per exchange (lock-step)."""
    if name not in BACKENDS:
        raise InputError(f"backend {name!r}: expected one of {list(BACKENDS)}")
    if name == "mujoco":
        with make_backend("mujoco", robot, obstacles=obstacles, viewer=viewer, velocity_feedforward=True,
                          objects=objects) as backend:
            yield backend, backend
        return
    from wbc.backends.mujoco_sim import robot_servo_lead

    lead = robot_servo_lead(robot)
    if not emulate:
        if not port:
            raise InputError("backend dynamixel: needs a port (--port DEV) or the emulator (--emulate)")
        with make_backend("dynamixel", robot, port=port, lead=lead) as backend:
            yield backend, None
        return
    from wbc.backends.emulator import ServoEmulator

    emulator = ServoEmulator(robot=robot, plant="mujoco", lockstep=dt, obstacles=obstacles, objects=objects)
    port = emulator.start()
    try:
        with make_backend("dynamixel", robot, port=port, lead=lead) as backend:
            yield backend, EmulatedScene(emulator)
    finally:
        emulator.stop()


class EmulatedScene:
    """The emulated bus's MuJoCo plant as a scenario's simulation: grasps and object poses, each taken while
    the emulator's serving thread waits (``ServoEmulator.plant_backend``)."""

    def __init__(self, emulator: Any) -> None:
        self.emulator = emulator

    def attach(self, name: str, side: str) -> None:
        with self.emulator.plant_backend() as sim:
            sim.attach(name, side)

    def detach(self, name: str, side: str | None = None) -> None:
        with self.emulator.plant_backend() as sim:
            sim.detach(name, side)

    def place(self, q: Any) -> None:
        with self.emulator.plant_backend() as sim:
            sim.place(q)

    def object_pose(self, name: str) -> tuple[Any, Any]:
        with self.emulator.plant_backend() as sim:
            return sim.object_pose(name)
