"""The differential-drive base cannot move sideways: one equality row on the step (wbc.base_kinematics).

Row: lateral_row(ψ)·[Δx, Δy, Δψ] = −sin ψ Δx + cos ψ Δy = 0 at the current yaw ψ. Optional wheel-speed rows
bound both wheels, |Δs ∓ (b/2)Δψ| ≤ r·ω_max·dt with Δs = cos ψ Δx + sin ψ Δy the forward displacement,
b the track width, r the wheel radius and ω_max the wheel speed limit (rad/s). The controller turns the
base step into a forward speed and a yaw rate, and those into wheel speeds (``base_kinematics.wheel_speeds``).
"""

from __future__ import annotations

import numpy as np

from wbc.base_kinematics import lateral_row
from wbc.constraints.base import Constraint, Rows
from wbc.errors import ConfigError
from wbc.robot import RobotModel


class NonHolonomicBase(Constraint):
    """Lateral-velocity equality row, and wheel-speed inequality rows if ``wheel_limits``."""

    def __init__(self, robot: RobotModel, wheel_limits: bool = True, name: str | None = None) -> None:
        super().__init__(name)
        if "base" not in robot.group_indices or robot.group_indices["base"].size != 3:
            raise ConfigError(f"{self.name}: robot.toml [chains] needs base = [base_x, base_y, base_yaw]")
        self.base = robot.group_indices["base"]
        self.geometry = robot.description.base
        self.wheel_limits = wheel_limits
        self._eq = np.zeros((1, robot.nv))
        self._ineq = np.zeros((4, robot.nv))
        self._h = np.zeros(4)

        byaw = self.base[2]
        half = 0.5 * self.geometry.track_width
        # Wheel rows ±(Δs ∓ (b/2)Δψ): the yaw column is fixed, the x/y columns follow the heading.
        self._ineq[:, byaw] = (-half, half, half, -half)
        self._signs = np.array([1.0, 1.0, -1.0, -1.0])
        self._zero = np.zeros(1)

    def yaw(self, robot: RobotModel) -> float:
        return float(robot.q[self.base[2]])

    def compute_qp_equalities(self, robot: RobotModel, dt: float) -> Rows:
        self._eq[0, self.base] = lateral_row(self.yaw(robot))
        return Rows(self._eq, self._zero, ("lateral",))

    def compute_qp_inequalities(self, robot: RobotModel, dt: float) -> Rows | None:
        if not self.wheel_limits:
            return None
        yaw = self.yaw(robot)
        bx, by, _ = self.base
        self._ineq[:, bx] = self._signs * np.cos(yaw)
        self._ineq[:, by] = self._signs * np.sin(yaw)
        self._h.fill(self.geometry.wheel_radius * self.geometry.max_wheel_speed * dt)
        return Rows(self._ineq, self._h, ("wheel_left+", "wheel_right+", "wheel_left-", "wheel_right-"))
