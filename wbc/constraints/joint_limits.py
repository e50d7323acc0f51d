"""Hard joint position limits as bounds on the step, and the Chan–Dubey joint-limit metric (method.md 3).

Bounds: the step Δq (nv,) keeps q + Δq inside [q_min + margin, q_max − margin] *and* brakeable there: the
velocity v = Δq/dt left after the step must stop before the margin with deceleration a_b = ``braking``·a_max
reached at the jerk limit j, a stopping distance v²/(2a_b) + v·a_b/(2j). So the jerk-limited Ruckig command
that follows the QP never overshoots the limit (its remaining lag is absorbed by the margin). For a distance
D to the margin this gives the largest step u with u²/(2 a_b dt²) + (1 + a_b/(2 j dt))·u = D.

A start outside the limits (D < 0) gives a box that lies beyond the current position; the QP's box merge
(``Bounds.priority``) then clips it to the velocity and acceleration boxes, so the QP stays feasible and the
joint moves back inside at the limits' pace (the failure of stephane-caron/pink#206 cannot occur).

Metric: the motion-based Chan–Dubey weights w_i = 1 + |∂H/∂θ_i| when joint i last moved toward its nearer
limit, else 1 (P eq 13, method.md 3), the diagonal of the QP regulariser ‖Δq‖²_W.
"""

from __future__ import annotations

import numpy as np

from wbc.analysis.penalties import motion_joint_limit_weights
from wbc.constraints.base import Bounds, Constraint
from wbc.errors import ConfigError
from wbc.robot import RobotModel

POSITION_PRIORITY = 2


class JointLimitConstraint(Constraint):
    """Position limits of every bounded joint (unbounded base x/y/yaw are left free).

    Args:
        robot: the model whose ``limits`` (q_min, q_max, acceleration) are used.
        margin: distance kept from each limit, rad (m for prismatic joints); the QP target stays at least
            this far inside, the command (after Ruckig) stays inside the limit itself.
        braking: fraction of a_max the brakeable-step bound assumes, in (0, 1]; below 1 leaves room for the
            jerk-limited ramp of Ruckig's deceleration.
        weighting: contribute the Chan–Dubey metric (method.md 3).
    """

    def __init__(self, robot: RobotModel, margin: float = 0.01, braking: float = 0.5, weighting: bool = True,
                 name: str | None = None) -> None:
        super().__init__(name)
        if not (np.isfinite(margin) and margin >= 0):
            raise ConfigError(f"{self.name}.margin = {margin!r}: expected a non-negative number")
        if not (np.isfinite(braking) and 0 < braking <= 1):
            raise ConfigError(f"{self.name}.braking = {braking!r}: expected a number in (0, 1]")
        lim = robot.limits
        span = lim.q_max - lim.q_min
        self.margin = np.minimum(margin, 0.25 * span)  # a margin never closes a range
        self.q_min, self.q_max = lim.q_min, lim.q_max
        self.bounded = np.isfinite(lim.q_min) & np.isfinite(lim.q_max)
        self.a_brake = braking * lim.acceleration
        self.jerk = lim.jerk
        self.weighting = weighting
        self._last_step: np.ndarray | None = None
        self._lower = np.full(robot.nv, -np.inf)
        self._upper = np.full(robot.nv, np.inf)

    def _brakeable(self, distance: np.ndarray, dt: float) -> np.ndarray:
        """Largest step that ends ``distance`` (≥ 0) from the margin with a stoppable velocity."""
        a, j = self.a_brake[self.bounded], self.jerk[self.bounded]
        A = 1.0 / (2.0 * a * dt * dt)
        B = 1.0 + a / (2.0 * j * dt)
        return 2.0 * distance / (B + np.sqrt(B * B + 4.0 * A * distance))  # the positive root, cancellation-free

    def compute_bounds(self, robot: RobotModel, dt: float) -> Bounds:
        b = self.bounded
        q = robot.q[b]
        up = self.q_max[b] - self.margin[b] - q
        down = q - self.q_min[b] - self.margin[b]
        # Inside: brakeable steps. Outside (distance < 0): the box demands the full way back, and the merge
        # with the velocity box turns it into "move back as fast as allowed".
        self._upper[b] = np.where(up >= 0, self._brakeable(np.maximum(up, 0.0), dt), up)
        self._lower[b] = np.where(down >= 0, -self._brakeable(np.maximum(down, 0.0), dt), -down)
        return Bounds(self._lower, self._upper, priority=POSITION_PRIORITY)

    def compute_metric(self, robot: RobotModel, dt: float) -> np.ndarray | None:
        if not self.weighting:
            return None
        return motion_joint_limit_weights(robot.q, self._last_step, self.q_min, self.q_max)

    def observe(self, step: np.ndarray) -> None:
        self._last_step = np.array(step, dtype=float)

    def reset(self) -> None:
        self._last_step = None
