"""Hard joint position limits as bounds on the step, and the Chan–Dubey joint-limit metric (method.md 3).

Bounds: the step Δq (nv,) keeps q + Δq inside [q_min + margin, q_max − margin] *and* brakeable there: the
velocity v = Δq/dt left after the step must stop before the margin with deceleration a_b = ``braking``·a_max
reached at the jerk limit j (the stopping distance of ``wbc.braking``). So the jerk-limited Ruckig command
that follows the QP never overshoots the limit (its remaining lag is absorbed by the margin). For a distance
D to the margin this gives the largest step u with u²/(2 a_b dt²) + (1 + t_r/dt)·u = D (the root
``wbc.braking.brakeable_step``), where the reaction
time t_r = (a_b/2 + a₀⁺)/j also covers the time the jerk limit needs to undo a current acceleration a₀⁺
toward the limit (from the last two commanded steps), and D is reduced by the speed that acceleration still
adds meanwhile, (a₀⁺)²/(2j), times the stopping time.

A start outside the limits gives a box that lies beyond the current position (back to the margin); the QP's
box merge (``Bounds.priority``) then clips it to the velocity and acceleration boxes, so the QP stays
feasible and the joint moves back inside at the limits' pace (the failure of stephane-caron/pink#206 cannot
occur). Within a margin but inside the limit the box only forbids moving further toward the limit.

Metric: the motion-based Chan–Dubey weights w_i = 1 + |∂H/∂θ_i| unless joint i last moved away from its
nearer limit (then 1; P eq 13, method.md 3; a resting joint keeps its weight, ``REST_PRODUCT``), the diagonal
of the QP regulariser ‖Δq‖²_W.
"""

from __future__ import annotations

import numpy as np

from wbc.analysis.penalties import chan_dubey_weights
from wbc.braking import brakeable_step
from wbc.constraints.constraint import Bounds, Constraint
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
        self._lo, self._hi = lo, hi
        margin_b = np.minimum(margin, 0.25 * (hi - lo))  # a margin never closes a range
        self._lo_margin, self._hi_margin = lo + margin_b, hi - margin_b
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
        # Work buffers of the stacked sides, (2n,), reused every tick; constants as arrays (a Python float
        # operand costs a conversion per ufunc call).
        self._room, self._B, self._D = (np.empty(2 * n) for _ in range(3))
        self._room_hi, self._room_lo = self._room[:n], self._room[n:]
        self._step, self._t1 = np.empty(2 * n), np.empty(2 * n)
        self._D2, self._B2, self._step2 = self._D.reshape(2, n), self._B.reshape(2, n), self._step.reshape(2, n)
        self._zero = np.zeros(2 * n)
        # room ≤ _near is necessary for being beyond a limit (room is monotone in q): [hi_m − hi; lo − lo_m]
        self._near = np.concatenate((self._hi_margin - hi, lo - self._lo_margin))
        # The last two commanded steps of the bounded joints (``observe``) and the positive part x of their
        # change [s₁ − s₀; s₀ − s₁], (2n,).
        self._last, self._previous = np.zeros(n), np.zeros(n)
        self._change = np.empty(2 * n)
        self._change_hi, self._change_lo = self._change[:n], self._change[n:]
        self._mw = np.empty(n)  # the metric of the bounded joints when they are not one slice
        self._beyond = np.zeros(2 * n, dtype=bool)
        self._dt = np.nan
        self.weighting = weighting
        self.reset()
        # [upper; lower] (2, nv), rewritten in place: the box of the bounded joints is one (2, n) view.
        self._box = np.array([np.full(robot.nv, np.inf), np.full(robot.nv, -np.inf)])
        self._upper, self._lower = self._box
        self._box_sel = self._box[:, self._sel] if self._contiguous else None
        self._lower_sel = self._box_sel[1] if self._contiguous else self._step2[1]
        self._metric = np.ones(robot.nv)
        self._metric_sel = self._metric[self._sel] if self._contiguous else self._mw
        self._bounds = Bounds(self._lower, self._upper, priority=POSITION_PRIORITY)  # the buffers, rewritten

    def _set_dt(self, dt: float) -> None:
        self._dt = dt
        # B/2 of the brakeable step below (exact halves: powers of two), at zero acceleration and its slope
        # ∂(B/2)/∂x with x = a₀⁺·dt², the positive step change
        self._B0_half = 0.5 * (1.0 + self._half_a / (self._j * dt))
        dt2 = dt * dt
        self._Bx_half = 0.5 * (1.0 / (self._j * dt * dt2))
        # The D reduction, gained·((a_b/2 + a₀⁺)/j + gained/a_b) with gained = (a₀⁺)²/(2j), as a polynomial
        # x²·(p₂ + p₃x + p₄x²) in x (Horner: 6 array operations instead of 11).
        inv_2j = self._inv_2j
        self._p2 = inv_2j * self._half_a * self._inv_j / dt2**2
        self._p3 = inv_2j * self._inv_j / dt2**3
        self._p4 = inv_2j * inv_2j * self._inv_a / dt2**4
        self._w = 2.0 * self._a * dt2
        self._w2 = self._w.reshape(2, -1)

    def compute_bounds(self, robot: RobotModel, dt: float) -> Bounds:
        if dt != self._dt:
            self._set_dt(dt)
        q = robot.q[self._sel]
        room, B, D, zero = self._room, self._B, self._D, self._zero
        np.subtract(self._hi_margin, q, out=self._room_hi)
        np.subtract(q, self._lo_margin, out=self._room_lo)
        if self._observed:
            x, t = self._change, self._t1  # x: the positive part of the step change, from ``observe``
            np.multiply(self._Bx_half, x, out=B)
            B += self._B0_half
            np.multiply(self._p4, x, out=t)
            t += self._p3
            t *= x
            t += self._p2
            t *= x
            t *= x
            # D = max(max(room, 0) − t, 0), the same for t ≥ 0 as max(room − t, 0)
            np.subtract(room, t, out=D)
            np.maximum(D, zero, out=D)
        else:
            B[:] = self._B0_half
            np.maximum(room, zero, out=D)
        # Brakeable step (``wbc.braking``, w = 2a_b dt²) inside the margins; within a margin but inside the limit,
        # no step further toward it (a hard push back would override obstacle rows); beyond the limit, the full
        # way back, which the merge with the velocity box makes "back as fast as allowed".
        box = self._box_sel
        out = box if box is not None else self._step2
        for side in range(2):
            brakeable_step(self._D2[side], self._B2[side], self._w2[side], out[side])
        if np.count_nonzero(np.less_equal(room, self._near, out=self._beyond)):  # else the term below is ±0
            beyond = self._beyond
            np.less(self._hi, q, out=beyond[:self.index.size])
            np.less(q, self._lo, out=beyond[self.index.size:])
            out += (np.minimum(room, 0.0) * beyond).reshape(2, -1)
        np.negative(self._lower_sel, out=self._lower_sel)
        if box is None:
            self._box[:, self._sel] = out
        return self._bounds

    def compute_metric(self, robot: RobotModel, dt: float) -> np.ndarray | None:
        """w (nv,): ``wbc.analysis.penalties.chan_dubey_weights`` on the bounded joints, their last step as
        the motion (1 on the others)."""
        if not self.weighting:
            return None
        chan_dubey_weights(robot.q[self._sel], self._lo, self._hi, self._last, self._observed, self._metric_sel)
        if not self._contiguous:
            self._metric[self._sel] = self._metric_sel
        return self._metric

    def observe(self, step: np.ndarray) -> None:
        self._previous, self._last = self._last, self._previous
        self._last[:] = step[self._sel]
        if not self._observed:  # the first step is both of the last two: no change
            self._previous[:] = self._last
            self._observed = True
        np.subtract(self._last, self._previous, out=self._change_hi)
        np.negative(self._change_hi, out=self._change_lo)
        np.maximum(self._change, self._zero, out=self._change)  # only an acceleration toward a limit matters

    def reset(self) -> None:
        self._observed = False
