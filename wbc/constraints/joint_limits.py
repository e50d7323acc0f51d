"""Hard joint position limits as bounds on the step, and the Chan–Dubey joint-limit metric (method.md 3).

Bounds: the step Δq (nv,) keeps q + Δq inside [q_min + margin, q_max − margin] *and* brakeable there: the
velocity v = Δq/dt left after the step must stop before the margin with deceleration a_b = ``braking``·a_max
reached at the jerk limit j, a stopping distance v²/(2a_b) + v·a_b/(2j). So the jerk-limited Ruckig command
that follows the QP never overshoots the limit (its remaining lag is absorbed by the margin). For a distance
D to the margin this gives the largest step u with u²/(2 a_b dt²) + (1 + t_r/dt)·u = D, where the reaction
time t_r = (a_b/2 + a₀⁺)/j also covers the time the jerk limit needs to undo a current acceleration a₀⁺
toward the limit (from the last two commanded steps), and D is reduced by the speed that acceleration still
adds meanwhile, (a₀⁺)²/(2j), times the stopping time.

A start outside the limits gives a box that lies beyond the current position (back to the margin); the QP's
box merge (``Bounds.priority``) then clips it to the velocity and acceleration boxes, so the QP stays
feasible and the joint moves back inside at the limits' pace (the failure of stephane-caron/pink#206 cannot
occur). Within a margin but inside the limit the box only forbids moving further toward the limit.

Metric: the motion-based Chan–Dubey weights w_i = 1 + |∂H/∂θ_i| when joint i last moved toward its nearer
limit, else 1 (P eq 13, method.md 3), the diagonal of the QP regulariser ‖Δq‖²_W.
"""

from __future__ import annotations

import numpy as np

from wbc.analysis.penalties import LIMIT_EPS, WEIGHT_CAP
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
        self.q_min, self.q_max = lim.q_min, lim.q_max
        self.index = np.flatnonzero(np.isfinite(lim.q_min) & np.isfinite(lim.q_max))
        n = self.index.size
        lo, hi = lim.q_min[self.index], lim.q_max[self.index]
        self._lo, self._hi, self._mid, self._span2 = lo, hi, 0.5 * (lo + hi), (hi - lo) ** 2
        margin_b = np.minimum(margin, 0.25 * (hi - lo))  # a margin never closes a range
        self._lo_margin, self._hi_margin = lo + margin_b, hi - margin_b
        eps = np.minimum(LIMIT_EPS, 0.25 * (hi - lo))
        self._lo_eps, self._hi_eps = lo + eps, hi - eps
        # Both sides stacked, (2n,): [distance to the upper margin; distance to the lower margin].
        a = np.tile(braking * lim.acceleration[self.index], 2)
        j = np.tile(lim.jerk[self.index], 2)
        self._a, self._j = a, j
        self._half_a = 0.5 * a
        self._inv_2j = 1.0 / (2.0 * j)
        self._inv_a = 1.0 / a
        self._inv_j = 1.0 / j
        # A contiguous index is read and written through a slice: views, no fancy-index copies.
        self._contiguous = n > 0 and self.index[-1] - self.index[0] == n - 1
        self._sel = slice(int(self.index[0]), int(self.index[-1]) + 1) if self._contiguous else self.index
        # Work buffers of the stacked sides, (2n,), reused every tick.
        self._room, self._inside, self._B, self._D = (np.empty(2 * n) for _ in range(4))
        self._step, self._t1 = np.empty(2 * n), np.empty(2 * n)
        self._change = np.empty(2 * n)  # the positive part of [s₁ − s₀; s₀ − s₁] on the bounded joints
        self._mq, self._mg, self._mt, self._mw = (np.empty(n) for _ in range(4))  # metric work buffers
        self._away = np.empty(n, dtype=bool)
        self._beyond = np.zeros(2 * n, dtype=bool)
        self._dt = np.nan
        self.weighting = weighting
        self.reset()
        self._lower = np.full(robot.nv, -np.inf)
        self._upper = np.full(robot.nv, np.inf)
        self._metric = np.ones(robot.nv)
        self._bounds = Bounds(self._lower, self._upper, priority=POSITION_PRIORITY)  # the buffers, rewritten

    def _set_dt(self, dt: float) -> None:
        self._dt = dt
        self._B0 = 1.0 + self._half_a / (self._j * dt)  # B at zero acceleration
        dt2 = dt * dt
        self._Bx = 1.0 / (self._j * dt * dt2)  # ∂B/∂x with x = a₀⁺·dt², the positive step change
        # The D reduction, gained·((a_b/2 + a₀⁺)/j + gained/a_b) with gained = (a₀⁺)²/(2j), as a polynomial
        # x²·(p₂ + p₃x + p₄x²) in x (Horner: 6 array operations instead of 11).
        inv_2j = self._inv_2j
        self._p2 = inv_2j * self._half_a * self._inv_j / dt2**2
        self._p3 = inv_2j * self._inv_j / dt2**3
        self._p4 = inv_2j * inv_2j * self._inv_a / dt2**4
        self._k = 2.0 / (self._a * dt2)

    def compute_bounds(self, robot: RobotModel, dt: float) -> Bounds:
        if dt != self._dt:
            self._set_dt(dt)
        n = self.index.size
        q = robot.q[self._sel]
        room, inside, B, D = self._room, self._inside, self._B, self._D
        np.subtract(self._hi_margin, q, out=room[:n])
        np.subtract(q, self._lo_margin, out=room[n:])
        np.maximum(room, 0.0, out=inside)
        if self._steps is None:
            B[:] = self._B0
            D[:] = inside
        else:
            x, t = self._change, self._t1  # x: the positive part of the step change, from ``observe``
            np.multiply(self._Bx, x, out=B)
            np.add(self._B0, B, out=B)
            np.multiply(self._p4, x, out=t)
            np.add(t, self._p3, out=t)
            np.multiply(t, x, out=t)
            np.add(t, self._p2, out=t)
            np.multiply(t, x, out=t)
            np.multiply(t, x, out=t)
            np.subtract(inside, t, out=D)
            np.maximum(D, 0.0, out=D)
        # Brakeable step (the positive root, cancellation-free) inside the margins; within a margin but inside
        # the limit, no step further toward it (a hard push back would override obstacle rows); beyond the
        # limit, the full way back, which the merge with the velocity box makes "back as fast as allowed".
        step, t = self._step, self._t1
        np.multiply(B, B, out=step)
        np.multiply(self._k, D, out=t)
        np.add(step, t, out=step)
        np.sqrt(step, out=step)
        np.add(B, step, out=step)
        np.multiply(2.0, D, out=t)
        np.divide(t, step, out=step)
        beyond = self._beyond
        np.less(self._hi, q, out=beyond[:n])
        np.less(q, self._lo, out=beyond[n:])
        if np.count_nonzero(beyond):  # else the term below is ±0 and adding it changes nothing
            step += np.minimum(room, 0.0) * beyond
        if self._contiguous:
            self._upper[self._sel] = step[:n]
            np.negative(step[n:], out=self._lower[self._sel])
        else:
            self._upper[self._sel] = step[:n]
            self._lower[self._sel] = -step[n:]
        return self._bounds

    def compute_metric(self, robot: RobotModel, dt: float) -> np.ndarray | None:
        """w (nv,): ``wbc.analysis.penalties.motion_joint_limit_weights`` on the bounded joints (the same
        formula, P eq 14, on precomputed ranges and reused buffers: the generic function costs ~10x more per
        tick)."""
        if not self.weighting:
            return None
        lo, hi = self._lo, self._hi
        q, g, t = self._mq, self._mg, self._mt
        np.maximum(robot.q[self._sel], self._lo_eps, out=q)
        np.minimum(q, self._hi_eps, out=q)
        # g = span²·(2q − hi − lo) / (4·((hi − q)(q − lo))²)
        np.multiply(2.0, q, out=g)
        np.subtract(g, hi, out=g)
        np.subtract(g, lo, out=g)
        np.multiply(self._span2, g, out=g)
        np.subtract(hi, q, out=t)
        np.multiply(t, np.subtract(q, lo, out=self._mw), out=t)
        np.square(t, out=t)
        np.multiply(4.0, t, out=t)
        np.divide(g, t, out=g)
        np.abs(g, out=g)
        w = self._mw
        np.minimum(g, WEIGHT_CAP, out=w)
        np.add(w, 1.0, out=w)
        if self._last_step is not None:  # no weight unless the joint last moved toward its nearer limit
            np.subtract(q, self._mid, out=t)
            np.multiply(self._last_step[self._sel], t, out=t)
            w[np.less(t, 0.0, out=self._away)] = 1.0
        self._metric[self._sel] = w
        return self._metric

    def observe(self, step: np.ndarray) -> None:
        self._last_step = np.array(step, dtype=float)
        self._steps = (self._last_step if self._steps is None else self._steps[1], self._last_step)
        n = self.index.size
        np.subtract(self._steps[1][self._sel], self._steps[0][self._sel], out=self._change[:n])
        np.negative(self._change[:n], out=self._change[n:])
        np.maximum(self._change, 0.0, out=self._change)  # only an acceleration toward a limit matters

    def reset(self) -> None:
        self._last_step = None
        self._steps: tuple[np.ndarray, np.ndarray] | None = None
