"""The differential-drive base cannot move sideways: one equality row on the step (wbc.differential_drive).

Row: lateral_row(ψ)·[Δx, Δy, Δψ] = −sin ψ Δx + cos ψ Δy = 0 at the current yaw ψ. Optional wheel-speed rows
bound both wheels, |Δs ∓ (b/2)Δψ| ≤ r·ω_max·dt with Δs = cos ψ Δx + sin ψ Δy the forward displacement,
b the track width, r the wheel radius and ω_max the wheel speed limit (rad/s). The controller turns the
base step into a forward speed and a yaw rate, and those into wheel speeds (``differential_drive.wheel_speeds``).
"""

from __future__ import annotations

import numpy as np

from wbc.constraints.constraint import Constraint, Rows
from wbc.differential_drive import heading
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
        self._columns = tuple(int(i) for i in self.base)
        self._dt = np.nan
        # The rows are rewritten in place every tick: one Rows each, built once.
        self._eq_rows = Rows(self._eq, np.zeros(1), ("lateral",))
        self._ineq_rows = Rows(self._ineq, self._h, ("wheel_left+", "wheel_right+", "wheel_left-", "wheel_right-"))

    def yaw(self, robot: RobotModel) -> float:
        return float(robot.q[self.base[2]])

    def compute_qp_equalities(self, robot: RobotModel, dt: float) -> Rows:
        yaw = self.yaw(robot)
        bx, by, _ = self._columns
        c, s = heading(yaw)
        self._eq[0, bx], self._eq[0, by] = -s, c  # ``lateral_row``, without an array
        return self._eq_rows

    def compute_qp_inequalities(self, robot: RobotModel, dt: float) -> Rows | None:
        if not self.wheel_limits:
            return None
        yaw = self.yaw(robot)
        bx, by, _ = self._columns
        c, s = heading(yaw)
        G = self._ineq  # only the heading columns change: rows ±(cos ψ, sin ψ)
        G[0, bx] = G[1, bx] = c
        G[2, bx] = G[3, bx] = -c
        G[0, by] = G[1, by] = s
        G[2, by] = G[3, by] = -s
        if dt != self._dt:
            self._h.fill(self.geometry.wheel_radius * self.geometry.max_wheel_speed * dt)
            self._dt = dt
        return self._ineq_rows
