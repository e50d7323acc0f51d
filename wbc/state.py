"""What flows between a backend and the controller: ``RobotState`` in, ``Command`` out.

Vectors are in the robot's q order (``RobotModel.joint_names``). The planar base pose is part of q
(``base_x``, ``base_y`` in metres, ``base_yaw`` in radians, world frame). Units are SI and radians.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class Health:
    """Link and device health reported with each state.

    ``ok`` is False whenever the state must not be trusted (stale, lost link, servo fault).
    ``comm_errors`` counts failed transactions (timeouts, CRC errors) since ``connect``;
    ``servo_errors`` maps a joint name to the servo's hardware-error status bits (0 = none).
    """

    ok: bool = True
    stale: bool = False
    comm_errors: int = 0
    servo_errors: dict[str, int] = field(default_factory=dict)
    message: str = ""


@dataclass
class RobotState:
    """Measured state at time ``t`` (s).

    q: joint positions, shape (nq,). dq: joint velocities, shape (nv,) (base entries are world-frame
    velocities of x, y, yaw). base_twist: [forward speed (m/s), yaw rate (rad/s)] in the base frame.
    """

    t: float
    q: np.ndarray
    dq: np.ndarray
    base_twist: np.ndarray = field(default_factory=lambda: np.zeros(2))
    health: Health = field(default_factory=Health)


@dataclass
class Command:
    """What the controller asks for at time ``t`` (s).

    q: position targets, shape (nq,) (base entries: the integrated base pose, for logging and simulation).
    dq: velocity feed-forward, shape (nv,). wheel_speeds: [left, right] wheel angular speeds (rad/s).
    braking: True when the controller is bringing the robot to rest (failed solve, bad input, watchdog).
    diagnostics: per-tick numbers (task errors, solve time, manipulability, ...), JSON-serialisable.
    """

    t: float
    q: np.ndarray
    dq: np.ndarray
    wheel_speeds: np.ndarray = field(default_factory=lambda: np.zeros(2))
    braking: bool = False
    diagnostics: dict[str, Any] = field(default_factory=dict)
