"""Planar pose or velocity of the mobile base (paper section 5 cup pick: drive to the table, then stop).

The base is three joints of q: base_x, base_y (world slides, metres) and base_yaw (radians), the
``base`` group of robot.toml. The differential-drive (no sideways motion) rule is a constraint, not this
task's business.

- Pose mode (``set_target``): e = [x − x*, y − y*, wrap(ψ − ψ*)] (3,), wrap to (−π, π]; J = I[base] (3, nv).
  A moving pose target may carry its rate ṙ = (ẋ*, ẏ*, ψ̇*) (m/s, m/s, rad/s, world axes), the feed-forward of
  ``wbc.tasks.task``.
- Velocity mode (``set_velocity``): the pose task whose target is re-anchored every tick at the current base
  pose plus v*·dt, i.e. e = −v*·dt (3,) with the same J; with gain 1 the objective alone gives
  Δq_base = v*·dt. v* = (ẋ, ẏ, ψ̇) in world axes, or (forward, left, ψ̇) in base axes with ``frame='base'``.

The mode is the one of the last setter. Weight (3,) or a number: 1/m² on x, y and 1/rad² on yaw. The QP term
uses the (x, y) error saturated at ``max_position_error`` (``wbc.tasks.task``), so a goal or a velocity request
however large asks for the same step as one that far in its direction.
"""

from __future__ import annotations

import math

import numpy as np

from wbc.differential_drive import heading
from wbc.errors import InputError
from wbc.robot import RobotModel
from wbc.tasks.task import (
    MAX_POSITION_ERROR,
    Objective,
    Task,
    check_limit,
    finite_array,
    saturate,
    selection_objective,
)


class BaseTask(Task):
    """Base pose or velocity task; see the module docstring. ``dt`` (s) is needed for velocity mode."""

    def __init__(self, robot: RobotModel, weight: float | np.ndarray = 1.0, dt: float | None = None,
                 gain: float = 1.0, lm_damping: float = 0.0, name: str | None = None,
                 max_position_error: float = MAX_POSITION_ERROR) -> None:
        name = name or "BaseTask"
        self.max_position_error = check_limit(max_position_error, f"{name}.max_position_error")
        if "base" not in robot.group_indices or robot.group_indices["base"].size != 3:
            raise InputError(f"{name}: robot {robot.description.name!r} has no 3-joint 'base' group")
        if np.asarray(weight, dtype=float).shape not in ((), (3,)):
            raise InputError(f"{name}.weight = {weight!r}: expected a number or 3 numbers")
        if dt is not None and not (math.isfinite(dt) and dt > 0.0):
            raise InputError(f"{name}.dt = {dt!r}: expected a positive number of seconds")
        super().__init__(weight, gain, lm_damping, name)
        self.dt = dt
        self.indices = robot.group_indices["base"]
        self.nv = robot.nv
        self._J = np.eye(robot.nv)[self.indices]
        self._J.setflags(write=False)
        self.mode: str | None = None
        self.pose_target = np.zeros(3)
        self.pose_target_rate: np.ndarray | None = None  # (3,) of a moving pose target, None: at rest
        self.velocity_world = np.zeros(3)

    def set_target(self, pose: np.ndarray, velocity: np.ndarray | None = None) -> None:
        """Pose mode: target (x, y, ψ) in the world, metres and radians; ``velocity`` (3,) its rate (ẋ*, ẏ*, ψ̇*)
        (m/s, m/s, rad/s, world axes; module docstring), held until the next ``set_target`` (None: at rest)."""
        target = finite_array(pose, (3,), f"{self.name}.target")
        rate = None if velocity is None else finite_array(velocity, (3,), f"{self.name}.velocity")
        self.pose_target, self.pose_target_rate = target, rate
        self.mode = "pose"

    def set_target_from_configuration(self, robot: RobotModel) -> None:
        """Pose mode: hold the current base pose."""
        self.set_target(robot.q[self.indices])

    def set_velocity(self, velocity: np.ndarray, frame: str = "world", yaw: float | None = None) -> None:
        """Velocity mode: v* (3,) m/s, m/s, rad/s. ``frame='base'`` needs the current ``yaw`` to rotate it."""
        v = finite_array(velocity, (3,), f"{self.name}.velocity")
        if self.dt is None:
            raise InputError(f"{self.name}.dt: required for velocity mode (pass dt to the constructor)")
        if frame == "base":
            if yaw is None or not math.isfinite(yaw):
                raise InputError(f"{self.name}.yaw = {yaw!r}: a finite yaw is needed with frame='base'")
            c, s = heading(yaw)
            v = np.array([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]])
        elif frame != "world":
            raise InputError(f"{self.name}.frame = {frame!r}: expected 'world' or 'base'")
        self.velocity_world = v
        self.mode = "velocity"

    @property
    def rate_limited(self) -> bool:
        """A velocity request is a per-tick motion, not a distance to close: the gain cap does not apply."""
        return self.mode != "velocity"

    def compute_error(self, robot: RobotModel) -> np.ndarray:
        if self.mode is None:
            raise InputError(f"{self.name}.target: not set (call set_target or set_velocity)")
        if self.mode == "velocity":
            return -self.dt * self.velocity_world
        e = robot.q[self.indices] - self.pose_target
        e[2] = math.remainder(e[2], 2.0 * math.pi)
        return e

    def compute_jacobian(self, robot: RobotModel) -> np.ndarray:
        return self._J

    def target_rate(self, robot: RobotModel) -> np.ndarray | None:
        return self.pose_target_rate if self.mode == "pose" else None

    def compute_qp_objective(self, robot: RobotModel) -> Objective:
        e = self.saturated_error(self.compute_error(robot))
        return selection_objective(self.nv, self.indices, e, self.weight, self.gain, self.lm_damping,
                                   self.target_rate(robot))

    def saturated_error(self, e: np.ndarray) -> np.ndarray:
        saturate(e[:2], self.max_position_error)
        return e
