"""Velocity-damper obstacle and self-collision constraint with the obstacle metric (method.md 5, 10).

For every pair of ``wbc.scene.Scene`` (robot geom vs obstacle, and the self-collision pairs: arm vs arm,
arm vs torso) with signed distance d < d_i (influence distance), the damper (Faverjon–Tournassoud, in the
consistent displacement form of method.md 10) asks

    ḋ·dt = (∂d/∂q) Δq ≥ −ξ·dt·(d − d_s)/(d_i − d_s),   i.e.   −(∂d/∂q) Δq ≤ ξ·dt·(d − d_s)/(d_i − d_s),

with ∂d/∂q (1, nv) the scene's distance Jacobian, d_s the stop distance (m) and ξ the largest approach
speed at d = d_i (m/s). The approach speed falls linearly to zero at d_s, so d ≥ d_s holds (a margin in
metres, unlike mink's ``gain·(d − d_min)/dt`` row that mixes units).

The jerk-limited command lags the QP, so the allowed approach is also capped by a brakeable speed: the
approach left after the step must stop within d − d_stop at deceleration a_b reached at jerk ``jerk`` (m/s³),
the same bound as the joint limits' (``wbc.braking.brakeable_step``). Without it a hand entering d_i fast asks for
a stop the smoother cannot deliver, and the command overshoots d_s. The QP aims at d_stop = d_s + ``lag_margin``:
measured on the cup-pick table with 2 m/s hand targets, the jerk-limited command dips up to ~1 cm below the
QP's own stop distance, so the margin keeps the command itself at d_s.

Below d_stop the rows ask for no approach (h = 0), never for separation: separation rows were what made the
hard set infeasible (a hand near both the torso and the neck, an upper arm and a forearm both near the torso,
each asked to back away in another direction: ~70 % of the infeasible QPs of the fuzz tool's episodes), while
"no closer" rows all accept Δq = 0. Below d_s the recovery is a cost instead (``compute_qp_objective``):
‖√W_r ((∂d/∂q) Δq − s)‖², with s = (d_s − d)·√(w/(d_i − d_stop)) the damper's rate at that depth and W_r =
``RECOVERY_WEIGHT``, far above any task's, so the pair separates as fast as the rows and boxes allow.

Each row counts on the deceleration a = min(``deceleration``, ``capacity_share``·Σ|∂d/∂q_i|·a_max,i) (m/s²):
what the acceleration box can change ḋ by, shared with the tasks, the other rows and the smoother's lag. A
pair moved by few joints or short levers (a hand and its own upper arm: ~0.4 m/s² from the whole box) cannot
brake at ``deceleration``, and a cap assuming it let the approach outrun the rows (the QP infeasible for ~50
ticks, the former soft-rows fallback past d_s). The damper's ξ is capped at √(a·(d_i − d_stop)), so following it
never asks more than a, and the brake uses a_b = ξ²/(2(d_i − d_stop)) ≤ a/2, so that the brakeable speed meets
ξ at d_i: with the brake at a the cap fell by ~30 % where the damper takes over, a step that neither the box
nor the jerk-limited command can follow, and a pair entering d_i at the brakeable speed left the QP
infeasible. A row that the joints' velocity limits could not make bind (h ≥ Σ|∂d/∂q_i|·v_max,i·dt) is left out.

Stop check (``stop_check``): the rows shape the QP's step, but the jerk-limited command can lag it, and a
QP whose rows were floored at what the acceleration box can do (``wbc.qp``) asks no more than the joints
have. The distance itself is held on the command: the controller's smoother asks, for its candidate state,
whether the time-optimal stop from it keeps every pair at its stop floor, d_s + ``SAMPLING_MARGIN`` (or the
pair's own distance if it is already closer: no closer than now). First by a linear bound over a box that
holds the stop's per-joint excursions, with a curvature allowance (``surely_clear``: cheap, conservative),
else by the exact distances at samples of the stop itself (``stop_check``; linearised at the measured q, a
0.4 rad stop of a hand toward the torso was predicted 12 mm farther than it came, and a box of the joints'
extrema counts opposing motions of hip and arm as if they added up). If not, the joints that move the
failing pairs brake (``wbc.smoothing``, guard), so by induction the command never comes closer than d_s.

Metric: the motion-based obstacle weights o_i = 1 + |∇F_i| unless joint i last moved so as to lower the
potential F = Σ f(d) (then 1; a resting joint keeps its weight, ``REST_PRODUCT``; method.md 5, P eqs 19-22),
multiplied into the WLN metric by the controller.
"""

from __future__ import annotations

import math

import numpy as np

from wbc.analysis.penalties import PenaltyParameters, motion_weights_from_gradient, obstacle_gradient
from wbc.braking import brakeable_step
from wbc.constraints.constraint import Constraint, Rows
from wbc.errors import ConfigError
from wbc.fields import number
from wbc.robot import RobotModel
from wbc.scene import Scene
from wbc.tasks.task import Objective

# The weight of the recovery cost of a pair closer than d_s (1/m²): hand tasks weigh 1e2-1e3 with residuals of
# ~1e-2 m a tick, a recovery step is ~1e-4 m, so 1e6 makes recovery dominate whatever the tasks ask.
RECOVERY_WEIGHT = 1e6
# A pair already inside d_s must come no closer, up to round-off: the stop from rest has a zero excursion only
# to ~1e-17, which must not read as an approach (m).
STOP_TOLERANCE = 1e-9
# The stop check samples the stop (``Smoother.stop_path``, ~40 ms apart) and can miss a dip between samples;
# measured: 0.2 mm below the samples' minimum on a base turning at 0.7 rad/s. The check keeps this much more (m).
SAMPLING_MARGIN = 1e-3
# The length (m) that scales the curvature allowance of ``surely_clear``: a point at 1 m from a joint's axis
# moves off its tangent by ½·θ² m over θ rad. The exact check follows wherever the allowance does not clear.
CURVATURE_LENGTH = 1.0
# The farthest a robot point lies from any joint axis (m; 1 for the base's slides): a joint displacement δ moves
# no point by more than this times |δ|, which bounds the approach of pairs beyond the cutoff (``surely_clear``).
LEVER_LENGTH = 1.5


def check_parameters(influence_distance: float, stop_distance: float, gain: float, deceleration: float,
                     jerk: float, capacity_share: float, max_approach_speed: float, lag_margin: float,
                     prefix: str = "") -> None:
    """``ConfigError`` naming ``prefix`` + the field unless every damper parameter is in its range: the one
    check behind ``ObstacleConstraint`` and ``ControllerConfig.obstacles`` (so a config file fails at load)."""
    d_i = number(influence_distance, f"{prefix}influence_distance", above=0)
    d_s = number(stop_distance, f"{prefix}stop_distance", at_least=0, below=d_i)
    number(lag_margin, f"{prefix}lag_margin", at_least=0, below=d_i - d_s)
    for label, value in (("gain", gain), ("deceleration", deceleration), ("jerk", jerk),
                         ("max_approach_speed", max_approach_speed)):
        number(value, prefix + label, above=0)
    number(capacity_share, f"{prefix}capacity_share", above=0, at_most=1)


class ObstacleConstraint(Constraint):
    """Damper rows for every scene pair closer than ``influence_distance``.

    Args:
        scene: the collision scene (robot geoms, obstacles, self-collision pairs); its cutoff must reach
            ``influence_distance``.
        influence_distance: d_i, m. stop_distance: d_s, m (0 < d_s < d_i). gain: ξ, m/s.
        deceleration: the largest braking deceleration of an approach, m/s²; jerk: its jerk, m/s³.
        capacity_share: the share (0, 1] of the acceleration box's Σ|∂d/∂q_i|·a_max,i a row counts on.
        max_approach_speed: m/s, rows outside d_i are kept only below it. lag_margin: m, added to d_s.
        self_collision: include the scene's self-collision pairs.
        weighting: contribute the obstacle metric; ``penalty`` holds ρ, α, β, d_min of method.md 5.
    """

    def __init__(self, scene: Scene, influence_distance: float = 0.10, stop_distance: float = 0.02,
                 gain: float = 0.5, self_collision: bool = True, weighting: bool = True,
                 penalty: PenaltyParameters | None = None, deceleration: float = 0.5, jerk: float = 5.0,
                 max_approach_speed: float = 1.5, lag_margin: float = 0.015, capacity_share: float = 0.5,
                 name: str | None = None) -> None:
        super().__init__(name)
        check_parameters(influence_distance, stop_distance, gain, deceleration, jerk, capacity_share,
                         max_approach_speed, lag_margin, prefix=f"{self.name}.")
        if influence_distance > scene.cutoff:
            raise ConfigError(f"{self.name}.influence_distance = {influence_distance!r} exceeds the scene's "
                              f"cutoff {scene.cutoff} m")
        self.deceleration, self.jerk = float(deceleration), float(jerk)
        self.max_approach_speed = float(max_approach_speed)
        self.lag_margin = float(lag_margin)
        self.capacity_share = float(capacity_share)
        self.scene = scene
        self.d_i, self.d_s, self.gain = float(influence_distance), float(stop_distance), float(gain)
        self.weighting = weighting
        self.penalty = penalty or PenaltyParameters()
        pairs = [scene.obstacle_pairs] + ([scene.self_pairs] if self_collision else [])
        self.pairs = np.concatenate(pairs).astype(int)
        self._selected = np.zeros(len(scene.pairs), dtype=bool)
        self._selected[self.pairs] = True
        self._every_pair = bool(self._selected.all())
        self.reset()
        self._v_max = scene.robot.limits.velocity
        self._a_max = scene.robot.limits.acceleration
        self._labels = [f"{a}|{b}" for a, b in scene.pairs]
        self._dt = None
        self._zero = np.array(0.0)
        self._gradient, self._weight = np.empty(scene.robot.nv), np.empty(scene.robot.nv)  # the metric's buffers

    def distances(self, robot: RobotModel):
        """This tick's ``DistanceQuery`` (one scene query per configuration, shared with the metric)."""
        key = robot.q.tobytes()
        if self._query is None or key != self._query_key:
            # The constraint API hands over a robot already updated to robot.q: skip the scene's update.
            self._query = self.scene.query_current() if robot is self.scene.robot else self.scene.query(robot.q)
            self._query_key = key
        return self._query

    def _pairs(self, robot: RobotModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """This constraint's pairs within the cutoff: pair indices, distances (m), distance Jacobians."""
        query = self.distances(robot)
        if self._every_pair:
            return query.active, query.active_distance, query.active_jacobian
        mine = self._selected[query.active]
        return query.active[mine], query.active_distance[mine], query.active_jacobian[mine]

    def _set_dt(self, dt: float) -> None:
        # Constants that meet arrays are 0-d arrays: a Python float operand costs a conversion per ufunc call.
        gap_i = self.d_i - self.d_s - self.lag_margin  # d_i − d_stop, m
        self._inv_gap = np.array(1.0 / gap_i)
        self._d_stop = np.array(self.d_s + self.lag_margin)  # d_stop, m
        self._d_i0 = np.array(self.d_i)
        # Per joint, the share of its acceleration box (per tick²) and its velocity limit (per tick), as the two
        # columns of one matrix: a and the fastest approach come from one product.
        self._a_v_dt = np.stack((self._a_max * (self.capacity_share * dt * dt), self._v_max * dt), axis=1)
        # The rows work with w = 2a_b = ξ²/(d_i − d_stop) (m per tick²), ξ·dt = min(gain·dt, √(min(a, deceleration·
        # dt²)·(d_i − d_stop))): w = min(max(a, 1e-12), w_cap), without taking ξ and squaring it back.
        xi_cap = min(math.sqrt(max(self.deceleration * dt * dt, 1e-12) * gap_i), self.gain * dt)
        self._a_floor = np.array(1e-12)
        self._w_cap = np.array(xi_cap * xi_cap / gap_i)
        self._jerk_eighth = np.array(0.125 / (self.jerk * dt**3))
        self._half = np.array(0.5)
        self._max_step = np.array(self.max_approach_speed * dt)
        # Inside d_i, h ≤ damper ≤ its value at d = d_i and w = w_cap, in the rows' own floats (every step is
        # monotone): when that is below the max approach step, the outside rows' cap holds for every row.
        bound = (self._d_i0 - self._d_stop) * np.sqrt(self._w_cap * self._inv_gap)
        self._cap_every_row = bool(bound < self._max_step)
        self._dt = dt

    def compute_qp_inequalities(self, robot: RobotModel, dt: float) -> Rows | None:
        active, dist, jac = self._pairs(robot)
        if dist.size == 0:
            return None
        if dt != self._dt:
            self._set_dt(dt)
        a_fastest = np.abs(jac).dot(self._a_v_dt)  # (ndarray.dot: the @ operator costs ~0.3 us more)
        w = self._brake_share(a_fastest[:, 0])
        # damper ξ·dt·(d − d_stop)/(d_i − d_stop) = (d − d_stop)·√(w/(d_i − d_stop)): following it asks
        # ξ²/(d_i − d_stop) ≤ a on entry.
        g = dist - self._d_stop
        damper = w * self._inv_gap
        np.sqrt(damper, out=damper)
        damper *= np.maximum(g, self._zero)  # no approach below d_stop (module docstring)
        # Brakeable approach step (``wbc.braking.brakeable_step``) at a_b = ξ²/(2 (d_i − d_stop)) = w/2 in m per
        # tick² (≤ a/2, so the brake speed meets ξ at d_i): b = ½ + a_b/(4 j dt³) = ½ + w/(8 j dt³), 0 for gap ≤ 0.
        np.maximum(g, self._zero, out=g)
        half_b = w * self._jerk_eighth
        half_b += self._half
        brake = brakeable_step(g, half_b, w, g)
        # h = min(brake, damper): inside d_i the damper acts (negative below d_stop: separate); outside d_i this
        # is the brake, the damper there being larger (at d_i the brake step is below ξ·dt, and beyond it the
        # brake step, concave in d, grows slower than the linear damper).
        h = np.minimum(brake, damper, out=brake)
        # A pair needs a row where the damper acts or where braking could bind a fast approach (outside d_i,
        # kept only below the max approach step), and only if the velocity limits allow an approach that fast
        # at all (h ≥ Σ|∂d/∂q_i|·v_max,i·dt: no row).
        fastest = a_fastest[:, 1]
        if self._cap_every_row:
            np.minimum(fastest, self._max_step, out=fastest)
            keep = (h < fastest).nonzero()[0]
        else:
            keep = ((h < fastest) & ((dist < self._d_i0) | (h < self._max_step))).nonzero()[0]
        if keep.size == 0:
            return None
        rows = jac.take(keep, axis=0)
        np.negative(rows, out=rows)
        labels = self._labels
        return Rows(rows, h.take(keep), tuple([labels[i] for i in active.take(keep).tolist()]))

    def _brake_share(self, a: np.ndarray) -> np.ndarray:
        """w = 2a_b (m per tick², ``_set_dt``) of rows whose acceleration box delivers a (K,) along ∂d/∂q (module
        docstring), in place: a capped at w_cap and floored to keep the brake root finite (a pair no joint moves
        gets no row: h ≥ fastest = 0)."""
        np.maximum(a, self._a_floor, out=a)
        np.minimum(a, self._w_cap, out=a)
        return a

    def compute_qp_objective(self, robot: RobotModel, dt: float) -> Objective | None:
        """The recovery cost of the pairs closer than d_s (module docstring), or None if there are none."""
        _, dist, jac = self._pairs(robot)
        inside = dist < self.d_s
        if not inside.any():
            return None
        if dt != self._dt:
            self._set_dt(dt)
        # the damper's rate √(w/(d_i − d_stop)), as in the rows
        rate = np.sqrt(self._brake_share(np.abs(jac[inside]).dot(self._a_v_dt[:, 0])) * self._inv_gap)
        root_w = math.sqrt(RECOVERY_WEIGHT)
        return Objective.least_squares(root_w * jac[inside], -root_w * (self.d_s - dist[inside]) * rate)

    def compute_metric(self, robot: RobotModel, dt: float) -> np.ndarray | None:
        """o (nv,): ``wbc.analysis.penalties.motion_weights_from_gradient`` of ``obstacle_gradient`` over this
        constraint's pairs (P eqs 19-22), the last step as the motion."""
        if not self.weighting:
            return None
        _, dist, jac = self._pairs(robot)
        if dist.size == 0:
            return None
        p = self.penalty
        grad = obstacle_gradient(dist, jac, p.rho, p.alpha, p.beta, p.d_min, self._gradient)
        moving = self._last_step is not None
        return motion_weights_from_gradient(grad, self._last_step if moving else grad, moving, self._weight)

    def _stop_floor(self, dist: np.ndarray) -> np.ndarray:
        """The distance (m) a stop must keep, per pair at distance ``dist``: d_s plus the sampling margin, or the
        pair's own distance if it is already closer."""
        return np.minimum(dist, self.d_s + SAMPLING_MARGIN) - STOP_TOLERANCE

    def surely_clear(self, robot: RobotModel, low: np.ndarray, high: np.ndarray) -> bool:
        """Whether every pair surely keeps its stop floor (``_stop_floor``) for any joint displacement in the box
        [``low``, ``high``] (nv,) from robot.q: the linear bound d + Σ_i min(∂d/∂q_i·low_i, ∂d/∂q_i·high_i),
        less the curvature allowance ½·``CURVATURE_LENGTH``·E² with E = Σ_i max(|low_i|, |high_i|), at or above
        it; and E·``LEVER_LENGTH`` within the scene's cutoff less d_s, so no pair beyond the cutoff (unseen
        here) can come within d_s either (the cheap test before ``stop_check``)."""
        excursion = float(np.maximum(np.abs(low), np.abs(high)).sum())
        if excursion * LEVER_LENGTH >= self.scene.cutoff - self.d_s - SAMPLING_MARGIN:
            return False
        _, dist, jac = self._pairs(robot)
        if dist.size == 0:
            return True
        worst = dist + np.minimum(jac * low, jac * high).sum(axis=1)
        worst -= 0.5 * CURVATURE_LENGTH * excursion * excursion
        return bool(np.all(worst >= self._stop_floor(dist)))

    def stop_check(self, robot: RobotModel, path: np.ndarray) -> np.ndarray | None:
        """None if every pair keeps its stop floor (``_stop_floor``, of d at robot.q) at each configuration (row)
        of ``path`` (k, nq), samples of a stop, measured exactly (``Scene.pair_distances``); else the mask (nv,) of the
        joints that move the pairs that do not (every joint if such a pair is beyond the cutoff at robot.q)."""
        query = self.distances(robot)
        floor = self._stop_floor(query.distance)  # d is +inf beyond the cutoff: the floor there is d_s
        ahead = np.min([self.scene.pair_distances(q) for q in path], axis=0)
        failing = self._selected & (ahead < floor)
        if not failing.any():
            return None
        rows = np.flatnonzero(failing)
        active = np.flatnonzero(np.isin(query.active, rows))
        if active.size < rows.size:  # a failing pair has no Jacobian here: stop everything
            return np.ones(robot.nv, dtype=bool)
        return np.any(query.active_jacobian[active] != 0.0, axis=0)

    def minimum_distance(self, robot: RobotModel) -> float:
        """Smallest signed distance over this constraint's pairs, m (inf if none is within the cutoff)."""
        dist = self._pairs(robot)[1]
        return float(dist.min()) if dist.size else float("inf")

    def observe(self, step: np.ndarray) -> None:
        self._last_step = np.array(step, dtype=float)

    def reset(self) -> None:
        self._last_step = None
        self._query = None
