"""The one interface every backend implements: ``RobotState`` in, ``Command`` out.

Joint order is the robot's q order (``RobotModel.joint_names``); for humanoid15
``[base_x, base_y, base_yaw, hip(3), neck(2), right_arm(5), left_arm(5)]``, nq = nv = 18.
Units: metres, radians, seconds (m/s, rad/s). The base entries of ``RobotState.q`` are the planar pose in
the world frame; the base is driven only through ``Command.wheel_speeds`` ([left, right], rad/s at the
wheel, differential drive); the base entries of ``Command.q`` are ignored by every backend.

Time belongs to the loop: it calls ``advance(t)`` once per tick before ``read_state()``. A simulator steps
its physics up to ``t``; hardware only stamps its next reading with ``t``. So one loop runs a simulator as
fast as possible or paced to the wall clock, and hardware paced, without the backend knowing which.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from types import TracebackType

import numpy as np

from wbc.errors import InputError
from wbc.robot import RobotModel
from wbc.state import Command, RobotState

BASE_JOINTS = ("base_x", "base_y", "base_yaw")


class Backend(ABC):
    """A robot the loop can drive: a simulation or a real servo bus.

    Subclasses set ``joint_names`` (q order), ``q_min``/``q_max`` (the position limits commands are clamped
    to, shape (nq,), ±inf for the base) and implement the abstract methods. ``simulated`` is True when the
    backend's time is its own (it may run faster than real time).
    """

    simulated: bool = False

    def __init__(self, robot: RobotModel, q_min: np.ndarray, q_max: np.ndarray) -> None:
        self.robot = robot
        self.joint_names: tuple[str, ...] = robot.joint_names
        self.nq: int = robot.nq
        self.q_min = np.asarray(q_min, dtype=float)
        self.q_max = np.asarray(q_max, dtype=float)
        self.base_index = robot.indices(BASE_JOINTS)
        self.joint_index = np.setdiff1d(np.arange(self.nq), self.base_index)
        self.clamp_counts = np.zeros(self.nq, dtype=int)
        self.wheel_clamp_count = 0
        self.max_wheel_speed = robot.description.base.max_wheel_speed
        self._t = 0.0

    # -- lifecycle -----------------------------------------------------------------------------------

    @abstractmethod
    def connect(self) -> None:
        """Open the link (or build the simulation); torque stays off until ``enable()``."""

    @abstractmethod
    def close(self) -> None:
        """Release the link; safe to call twice and after a failure."""

    def __enter__(self) -> Backend:
        self.connect()
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    # -- one tick ------------------------------------------------------------------------------------

    def advance(self, t: float) -> None:
        """Bring the backend to loop time ``t`` (s since the loop started); see the module docstring."""
        self._t = t

    @abstractmethod
    def read_state(self) -> RobotState:
        """The latest measured state, stamped with the loop time of the last ``advance``."""

    @abstractmethod
    def send(self, command: Command) -> None:
        """Apply a command: joint position targets (clamped to the limits) and wheel speeds."""

    # -- torque --------------------------------------------------------------------------------------

    @abstractmethod
    def enable(self) -> None:
        """Turn torque on: joints hold their present position until the next ``send``."""

    @abstractmethod
    def disable(self) -> None:
        """Turn torque off on every actuator (joints go limp, wheels free)."""

    @abstractmethod
    def emergency_stop(self) -> None:
        """Cut torque as fast as possible, best effort, never raising (used when the link may be broken)."""

    # -- shared helpers ------------------------------------------------------------------------------

    def diagnostics(self) -> dict[str, object]:
        """Backend counters for the tick log (JSON-serialisable)."""
        return {"clamped": int(self.clamp_counts.sum()), "wheel_clamped": self.wheel_clamp_count}

    def clamp(self, command: Command) -> tuple[np.ndarray, np.ndarray]:
        """``command``'s joint targets clamped to ``[q_min, q_max]`` (nq,) and wheel speeds to the limit (2,).

        Each joint whose target was outside its limits increments ``clamp_counts`` (a clamped wheel command,
        ``wheel_clamp_count``); a non-finite target is an ``InputError``: it must never reach an actuator.
        """
        q = np.array(command.q, dtype=float)
        if q.shape != (self.nq,):
            raise InputError(f"command.q: shape {q.shape}, expected ({self.nq},)")
        q[self.base_index] = 0.0  # the base moves by its wheels only
        bad = np.flatnonzero(~np.isfinite(q[self.joint_index]))
        if bad.size:
            i = int(self.joint_index[bad[0]])
            raise InputError(f"command.q[{self.joint_names[i]!r}] = {q[i]}: not finite")
        wheels = np.asarray(command.wheel_speeds, dtype=float)
        if wheels.shape != (2,) or not np.all(np.isfinite(wheels)):
            raise InputError(f"command.wheel_speeds = {command.wheel_speeds!r}: expected 2 finite numbers")
        clamped = np.clip(q, self.q_min, self.q_max)
        self.clamp_counts += clamped != q
        limited = np.clip(wheels, -self.max_wheel_speed, self.max_wheel_speed)
        self.wheel_clamp_count += int(np.any(limited != wheels))
        return clamped, limited
