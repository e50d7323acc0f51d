"""Velocity, acceleration and jerk limits as simple bounds on the step Δq (nv,) over one period dt (s).

|Δq| ≤ v_max·dt, |Δq − s₁| ≤ a_max·dt² and |Δq − (2s₁ − s₂)| ≤ j_max·dt³, with s₁, s₂ the last two commanded
displacements (command velocity × dt). The jerk box keeps the QP target a trajectory that the jerk-limited
Ruckig smoother can follow: without it the target asks for acceleration steps Ruckig can only meet by first
moving backwards. Limits come from the robot's files (``RobotModel.limits``), scaled by ``scale``.
Passed as bounds, not rows (pitfalls.md: halves daqp's time).
"""

from __future__ import annotations

import numpy as np

from wbc.constraints.constraint import Bounds, Constraint
from wbc.errors import ConfigError
from wbc.robot import RobotModel

VELOCITY_PRIORITY = 0
ACCELERATION_PRIORITY = 1


def _scale(value: float, field: str) -> float:
    if not (np.isfinite(value) and 0 < value <= 1):
        raise ConfigError(f"{field} = {value!r}: expected a number in (0, 1]")
    return float(value)


class VelocityLimit(Constraint):
    """|Δq_i| ≤ scale·v_max,i·dt for every joint, base x/y/yaw included (units of q per tick)."""

    def __init__(self, robot: RobotModel, scale: float = 1.0, name: str | None = None) -> None:
        super().__init__(name)
        self.v_max = _scale(scale, f"{self.name}.scale") * robot.limits.velocity
        self._dt = np.nan
        self._bounds: Bounds | None = None

    def compute_bounds(self, robot: RobotModel, dt: float) -> Bounds:
        if dt != self._dt:  # the box only depends on dt: built once (read-only, the QP copies it)
            step = self.v_max * dt
            lower, upper = -step, step
            lower.setflags(write=False)
            upper.setflags(write=False)
            self._bounds, self._dt = Bounds(lower, upper, priority=VELOCITY_PRIORITY), dt
        return self._bounds


class AccelerationLimit(Constraint):
    """|Δq_i − s₁,i| ≤ scale·a_max,i·dt² and, if ``jerk``, |Δq_i − (2s₁,i − s₂,i)| ≤ scale·j_max,i·dt³.

    The controller observes the start velocity before the first tick; before any ``observe`` there is no
    bound. Both boxes are relaxable: the fallback solve drops them (Ruckig still limits the command).
    """

    def __init__(self, robot: RobotModel, scale: float = 1.0, jerk: bool = False, name: str | None = None) -> None:
        super().__init__(name)
        scale = _scale(scale, f"{self.name}.scale")
        self.a_max = scale * robot.limits.acceleration
        self.j_max = scale * robot.limits.jerk if jerk else None
        self._dt = np.nan
        # The last two observed steps s₁, s₂ (swapped, not reallocated), and the box [lower; upper] (2, nv)
        # rewritten in place behind one Bounds.
        self._s1, self._s2 = np.zeros(robot.nv), np.zeros(robot.nv)
        self._box = np.zeros((2, robot.nv))
        self._bounds = Bounds(self._box[0], self._box[1], priority=ACCELERATION_PRIORITY, relaxable=True)
        self.reset()

    def compute_bounds(self, robot: RobotModel, dt: float) -> Bounds | None:
        if not self._observed:
            return None
        if dt != self._dt:
            change = self.a_max * dt * dt
            self._change = np.array([-change, change])  # s₁ + this = [s₁ − a_max dt²; s₁ + a_max dt²]
            self._band = None if self.j_max is None else self.j_max * dt**3
            self._dt = dt
        s1, box = self._s1, self._box
        np.add(s1, self._change, out=box)
        if self._band is not None:
            lower, upper = box.copy()  # [s₁ − change; s₁ + change]
            predicted, band = 2.0 * s1 - self._s2, self._band
            lo, hi = np.maximum(lower, predicted - band), np.minimum(upper, predicted + band)
            # The prediction can leave the acceleration box (after a brake): keep the box non-empty.
            lo = np.minimum(lo, upper)
            hi = np.maximum(hi, lower)
            np.minimum(lo, hi, out=box[0])
            np.maximum(lo, hi, out=box[1])
        return self._bounds

    def observe(self, step: np.ndarray) -> None:
        self._s1, self._s2 = self._s2, self._s1
        self._s1[:] = step
        if not self._observed:  # before a second step, s₂ = s₁
            self._s2[:] = step
            self._observed = True

    def reset(self) -> None:
        self._observed = False
