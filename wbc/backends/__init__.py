"""Backends behind one interface (``Backend``): MuJoCo simulation and a Dynamixel Protocol 2.0 bus.

``make_backend`` picks one by name, so a scenario script runs in simulation or on the robot by changing
one argument: ``make_backend("mujoco")`` or ``make_backend("dynamixel", port="/dev/ttyUSB0")``.
"""

from __future__ import annotations

from typing import Any

from wbc.backends.backend import BASE_JOINTS, Backend
from wbc.errors import InputError

BACKENDS = ("mujoco", "dynamixel")


def make_backend(kind: str, robot: Any = "humanoid15", **options: Any) -> Backend:
    """A backend by name: 'mujoco' (``MujocoBackend`` options) or 'dynamixel' (``DynamixelBackend``)."""
    if kind == "mujoco":
        from wbc.backends.mujoco_sim import MujocoBackend

        return MujocoBackend(robot, **options)
    if kind == "dynamixel":
        from wbc.backends.dynamixel import DynamixelBackend

        return DynamixelBackend(robot, **options)
    raise InputError(f"backend = {kind!r}: expected one of {list(BACKENDS)}")


__all__ = ["BACKENDS", "BASE_JOINTS", "Backend", "make_backend"]
