"""Velocity, acceleration and jerk limits as simple bounds on the step Δq (nv,) over one period dt (s).

|Δq| ≤ v_max·dt, |Δq − s₁| ≤ a_max·dt² and |Δq − (2s₁ − s₂)| ≤ j_max·dt³, with s₁, s₂ the last two commanded
displacements (command velocity × dt). The jerk box keeps the QP target a trajectory that the jerk-limited
Ruckig smoother can follow: without it the target asks for acceleration steps Ruckig can only meet by first
moving backwards. Limits come from the robot's files (``RobotModel.limits``), scaled by ``scale``.
Passed as bounds, not rows (pitfalls.md: halves daqp's time).
"""

from __future__ import annotations

import numpy as np

from wbc.constraints.base import Bounds, Constraint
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
        self._steps: list[np.ndarray] = []

    def compute_bounds(self, robot: RobotModel, dt: float) -> Bounds | None:
        if not self._steps:
            return None
        s1 = self._steps[-1]
        change = self.a_max * dt * dt
        lower, upper = s1 - change, s1 + change
        if self.j_max is not None:
            s2 = self._steps[0]
            predicted, band = 2.0 * s1 - s2, self.j_max * dt**3
            lower, upper = np.maximum(lower, predicted - band), np.minimum(upper, predicted + band)
            # The prediction can leave the acceleration box (after a brake): keep the box non-empty.
            lower = np.minimum(lower, s1 + change)
            upper = np.maximum(upper, s1 - change)
            lower, upper = np.minimum(lower, upper), np.maximum(lower, upper)
        return Bounds(lower, upper, priority=ACCELERATION_PRIORITY, relaxable=True)

    def observe(self, step: np.ndarray) -> None:
        self._steps = [*self._steps[-1:], np.array(step, dtype=float)]

    def reset(self) -> None:
        self._steps = []
