"""Jerk-limited braking of one DoF: the brakeable step and the stop-excursion bound (method.md 10).

**Stopping distance.** A DoF moving at speed v that brakes at deceleration a, reached from zero at jerk j,
covers v·a/(2j) during the ramp (to first order: the speed barely changes while the deceleration builds up)
and v²/(2a) at full deceleration: x_stop(v) = v²/(2a) + v·a/(2j).

**Brakeable step** (``brakeable_step``, the joint-limit bounds and the obstacle rows). The QP's variable is the
step u of one tick dt, which leaves the speed v = u/dt; the step and the stop after it must fit a distance D:
u + x_stop(u/dt) ≤ D. In a tick's units (a in units per tick², j per tick³, so dt = 1) with w = 2a this is

    u²/w + 2b·u = D,   b = ½ + a/(4j) (plus any reaction time of the caller, see below),

whose positive root, written without the cancellation of −b + √(b² + D/w) for small D, is

    u = D / (b + √(b² + D/w))   (0 for D = 0, increasing in D, below both D/(2b) and √(w·D)).

``JointLimitConstraint`` adds to b the time the jerk limit needs to undo an acceleration toward the limit and
reduces D accordingly; ``ObstacleConstraint`` uses w = 2a_b of each pair's brake. Both pass D ≥ 0.

**Stop excursion bound** (``stop_reach``, the smoother's cheap safety tests). The other way round: from a state
(v, a) with limits a_max and j, the time-optimal stop never moves faster than v_peak = |v| + a²/(2j) (the ramp
of a to zero) and lasts at most |a|/j + v_peak/a_max + a_max/j (a ramp to zero, then a braking
ramp-hold-ramp: a feasible stop, and the time-optimal one is no longer), so the distance it travels (and with
it its excursion either way) is at most v_peak times that time, here with a factor 1.5 to spare rounding.

Compiled (numba): one loop each, no temporaries; ``.py_func`` is the same code in Python.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def brakeable_step_of(distance: float, half_b: float, w: float) -> float:
    """The largest step u (m) from which one DoF can still stop within ``distance`` D ≥ 0 (m) (module
    docstring): u = D/(b + √(b² + D/w)), b = ``half_b`` (the linear coefficient halved, 1), w = 2a (m per
    tick²)."""
    return distance / (half_b + math.sqrt(half_b * half_b + distance / w))


@njit(cache=True)
def brakeable_step(distance: np.ndarray, half_b: np.ndarray, w: np.ndarray, out: np.ndarray) -> np.ndarray:
    """``brakeable_step_of`` of each DoF, all (n,); written to ``out`` (n,), which may be ``distance``, and
    returned."""
    for i in range(distance.size):
        out[i] = brakeable_step_of(distance[i], half_b[i], w[i])
    return out


@njit(cache=True)
def stop_reach(velocity: np.ndarray, acceleration: np.ndarray, inv_2j: np.ndarray, reach_a: np.ndarray,
               reach_v: np.ndarray, reach_0: np.ndarray, out: np.ndarray) -> np.ndarray:
    """A bound (n,) on the distance each DoF travels during its time-optimal stop from (``velocity``,
    ``acceleration``) (n,) each (module docstring): v_peak·(1.5|a|/j + 1.5 v_peak/a_max + 1.5 a_max/j) with
    v_peak = |v| + a²/(2j), from the constants ``inv_2j`` = 1/(2j), ``reach_a`` = 1.5/j, ``reach_v`` = 1.5/a_max
    and ``reach_0`` = 1.5 a_max/j (n,) each; written to ``out`` (n,) and returned."""
    for i in range(velocity.size):
        a = abs(acceleration[i])
        peak = a * a * inv_2j[i] + abs(velocity[i])
        out[i] = (a * reach_a[i] + reach_0[i] + peak * reach_v[i]) * peak
    return out
