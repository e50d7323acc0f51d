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

Stop check (the guard): the rows shape the QP's step, but the jerk-limited command can lag it, and a QP
whose rows were floored at what the acceleration box can do (``wbc.qp``) asks no more than the joints have.
The distance itself is held on the command: the controller's smoother asks, for its candidate state, whether
the time-optimal stop from it keeps every pair at its stop floor, d_s + ``SAMPLING_MARGIN`` (or the pair's own
distance if it is already closer: no closer than now). Per pair, in two stages:

1. ``stop_pairs``, the box: the stop's joint excursions lie in a box [low, high] around the measured q. A pair
   is cleared if one of two lower bounds on its distance over the box keeps the floor: the linear bound
   d + Σ_i min(∂d/∂q_i·low_i, ∂d/∂q_i·high_i) less a curvature allowance (as the guard always had), or the
   motion bound d − Σ_i λ_i·max(|low_i|, |high_i|), λ_i the pair's lever of joint i (``pair_levers``: no point
   of either geom moves relative to the other by more than λ_i per unit of joint i, in any configuration, so
   the signed distance of the two convex geoms drops by at most that). A pair beyond the scene's cutoff has no
   row in the query and d ≥ cutoff, so the motion bound with d = cutoff is what clears it.
2. ``stop_check``, the samples: the pairs the box does not clear are measured exactly (one ``mj_kinematics``
   per sample and one ``mj_geomDistance`` per such pair, on the scene's model) at samples of the stop itself
   (linearised at the measured q, a 0.4 rad stop of a hand toward the torso was predicted 12 mm farther than
   it came, and a box of the joints' extrema counts opposing motions of hip and arm as if they added up).

A pair fails if a sample comes below its floor; the joints that move the failing pairs then brake
(``wbc.smoothing``, guard). What it guarantees: the pairs the box clears keep their floor over the whole box,
the others keep it at every sample (``SAMPLING_MARGIN`` covering the dips between samples), so the accepted
stop keeps every pair at d_s; a braked step's stop is checked the same way, and failing everything the command
continues the stop accepted on the previous tick. By induction the command never comes closer than d_s from a
start outside it, and a pair starting inside comes no closer.

Metric: the motion-based obstacle weights o_i = 1 + |∇F_i| unless joint i last moved so as to lower the
potential F = Σ f(d) (then 1; a resting joint keeps its weight, ``REST_PRODUCT``; method.md 5, P eqs 19-22),
multiplied into the WLN metric by the controller.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
from numba import njit

from wbc.analysis.penalties import PenaltyParameters, motion_weights_from_gradient, obstacle_gradient
from wbc.braking import brakeable_step_of
from wbc.constraints.constraint import Constraint, Rows
from wbc.errors import ConfigError
from wbc.fields import number
from wbc.robot import RobotModel
from wbc.scene import Scene
from wbc.tasks.task import Objective

# The weight of the recovery cost of a pair closer than d_s (1/m²): hand tasks weigh 1e2-1e3 with residuals of
# ~1e-2 m a tick, a recovery step is ~1e-4 m, so 1e6 makes recovery dominate whatever the tasks ask.
RECOVERY_WEIGHT = 1e6
ROOT_RECOVERY_WEIGHT = math.sqrt(RECOVERY_WEIGHT)
# The floor of w = 2a_b (m per tick²): it keeps the brake root finite for a pair no joint moves (such a pair gets
# no row: h ≥ fastest = 0).
A_FLOOR = 1e-12
# A pair already inside d_s must come no closer, up to round-off: the stop from rest has a zero excursion only
# to ~1e-17, which must not read as an approach (m).
STOP_TOLERANCE = 1e-9
# The stop check samples the stop (``Smoother.stop_path``, ~40 ms apart) and can miss a dip between samples;
# measured: 0.2 mm below the samples' minimum on a base turning at 0.7 rad/s. The check keeps this much more (m).
SAMPLING_MARGIN = 1e-3
# The length (m) that scales the curvature allowance of ``stop_pairs``: a point at 1 m from a joint's axis
# moves off its tangent by ½·θ² m over θ rad. The exact check follows wherever the allowance does not clear.
CURVATURE_LENGTH = 1.0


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
        self._label_array = np.array([f"{a}|{b}" for a, b in scene.pairs], dtype=object)
        self._row_key, self._row_labels = b"", ()
        # The box stage (``stop_pairs``): each selected pair's levers as a row of the distinct lever rows.
        levers = pair_levers(scene)
        self._lever_rows, self._lever_of_pair = np.unique(levers, axis=0, return_inverse=True)
        self._lever_of_pair = self._lever_of_pair.reshape(-1)
        self._motion, self._allowance = np.empty(self._lever_rows.shape[0]), np.empty(self._lever_rows.shape[0])
        self._unclear = np.empty(len(scene.pairs), dtype=bool)
        # The sample stage (``stop_check``): the pairs' geom ids on the scene's model, and a data of its own.
        model = scene.model
        self._geoms = [(model.geom(a).id, model.geom(b).id) for a, b in scene.pairs]
        self._check_data = mujoco.MjData(model)
        self._dt = None
        # ``damper_terms``' buffers, a row per scene pair at most (the K pairs within the cutoff fill the first rows)
        P, nv = len(scene.pairs), scene.robot.nv
        self._gradient, self._weight = np.empty(nv), np.empty(nv)
        self._mine_distance, self._mine_jacobian = np.empty(P), np.empty((P, nv))
        self._row_pairs, self._G, self._h = np.empty(P, dtype=np.int64), np.empty((P, nv)), np.empty(P)
        self._recovery_A, self._recovery_r = np.empty((P, nv)), np.empty(P)
        self._terms_query = self._terms_step = None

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
        gap_i = self.d_i - self.d_s - self.lag_margin  # d_i − d_stop, m
        self._inv_gap = 1.0 / gap_i
        self._d_stop = self.d_s + self.lag_margin  # d_stop, m
        # Per joint, the share of its acceleration box (per tick²) and its velocity limit (per tick).
        self._a_share = self._a_max * (self.capacity_share * dt * dt)
        self._v_step = self._v_max * dt
        # The rows work with w = 2a_b = ξ²/(d_i − d_stop) (m per tick²), ξ·dt = min(gain·dt, √(min(a, deceleration·
        # dt²)·(d_i − d_stop))): w = min(max(a, A_FLOOR), w_cap), without taking ξ and squaring it back.
        xi_cap = min(math.sqrt(max(self.deceleration * dt * dt, A_FLOOR) * gap_i), self.gain * dt)
        self._w_cap = xi_cap * xi_cap / gap_i
        self._jerk_eighth = 0.125 / (self.jerk * dt**3)
        self._max_step = self.max_approach_speed * dt
        self._dt = dt

    def _terms(self, robot: RobotModel, dt: float) -> None:
        """This tick's rows, recovery terms and metric (``damper_terms``) into the buffers, once per query, dt and
        observed step: the QP asks for them through three hooks, and again on a fallback solve."""
        query = self.distances(robot)
        if query is self._terms_query and dt == self._dt and self._last_step is self._terms_step:
            return
        if dt != self._dt:
            self._set_dt(dt)
        moving = self._last_step is not None
        p = self.penalty
        self._n_rows, self._n_recovering, self._n_mine = damper_terms(
            query.active, query.active_distance, query.active_jacobian, self._selected, self._every_pair,
            self._a_share, self._v_step, self._inv_gap, self._d_stop, self.d_i, self.d_s, self._w_cap,
            self._jerk_eighth, self._max_step, self.weighting, p.rho, p.alpha, p.beta, p.d_min,
            self._last_step if moving else self._gradient, moving, self._mine_distance, self._mine_jacobian,
            self._row_pairs, self._G, self._h, self._recovery_A, self._recovery_r, self._gradient, self._weight)
        self._terms_query, self._terms_step = query, self._last_step

    def compute_qp_inequalities(self, robot: RobotModel, dt: float) -> Rows | None:
        """The damper rows (module docstring) of this constraint's pairs, or None if none is needed."""
        self._terms(robot, dt)
        m = self._n_rows
        if m == 0:
            return None
        # The labels are only read by diagnostics, and the rows are mostly the same pairs as on the last tick.
        key = self._row_pairs[:m].tobytes()
        if key != self._row_key:
            self._row_key, self._row_labels = key, tuple(self._label_array.take(self._row_pairs[:m]).tolist())
        return Rows(self._G[:m], self._h[:m], self._row_labels)

    def compute_qp_objective(self, robot: RobotModel, dt: float) -> Objective | None:
        """The recovery cost of the pairs closer than d_s (module docstring), or None if there are none."""
        self._terms(robot, dt)
        k = self._n_recovering
        if k == 0:
            return None
        return Objective.least_squares(self._recovery_A[:k], self._recovery_r[:k])

    def compute_metric(self, robot: RobotModel, dt: float) -> np.ndarray | None:
        """o (nv,): ``wbc.analysis.penalties.motion_weights_from_gradient`` of ``obstacle_gradient`` over this
        constraint's pairs (P eqs 19-22), the last step as the motion."""
        if not self.weighting:
            return None
        self._terms(robot, dt)
        return self._weight if self._n_mine else None

    def _stop_floor(self, dist: np.ndarray) -> np.ndarray:
        """The distance (m) a stop must keep, per pair at distance ``dist``: d_s plus the sampling margin, or the
        pair's own distance if it is already closer."""
        return np.minimum(dist, self.d_s + SAMPLING_MARGIN) - STOP_TOLERANCE

    def stop_pairs(self, robot: RobotModel, low: np.ndarray, high: np.ndarray) -> np.ndarray:
        """The indices (into ``scene.pairs``) of this constraint's pairs that the box [``low``, ``high``] (nv,) of
        joint displacements from robot.q does not clear (module docstring, stage 1; ``stop_box_unclear``)."""
        query = self.distances(robot)
        stop_box_unclear(query.active, query.active_distance, query.active_jacobian, self._selected,
                         self._lever_rows, self._lever_of_pair, low, high, self.scene.cutoff,
                         self.d_s + SAMPLING_MARGIN, STOP_TOLERANCE, CURVATURE_LENGTH, self._motion,
                         self._allowance, self._unclear)
        return np.flatnonzero(self._unclear)

    def stop_check(self, robot: RobotModel, path: np.ndarray, pairs: np.ndarray) -> np.ndarray | None:
        """None if each of ``pairs`` (K,) (indices into ``scene.pairs``, from ``stop_pairs``) keeps its
        stop floor (``_stop_floor``) at each configuration (row) of ``path`` (k, nq), samples of a stop; else the
        mask (nv,) of the joints that move the pairs that do not (every joint if such a pair is beyond the
        cutoff at robot.q). Distances are measured exactly (``mj_geomDistance`` up to the cutoff, module
        docstring), at robot.q too for the floor: the same collider on both sides, so that a pair already
        closer than d_s and not moving reads as no closer."""
        query = self.distances(robot)
        geoms = [self._geoms[p] for p in pairs.tolist()]
        floor = self._stop_floor(self._exact(robot.q, geoms))  # the cutoff beyond it: the floor there is d_s
        ahead = np.full(pairs.size, np.inf)
        for q in path:
            np.minimum(ahead, self._exact(q, geoms), out=ahead)
        failing = ahead < floor
        if not failing.any():
            return None
        rows = pairs[failing]
        active = np.flatnonzero(np.isin(query.active, rows))
        if active.size < rows.size:  # a failing pair has no Jacobian here: stop everything
            return np.ones(robot.nv, dtype=bool)
        return np.any(query.active_jacobian[active] != 0.0, axis=0)

    def _exact(self, q: np.ndarray, geoms: list[tuple[int, int]]) -> np.ndarray:
        """Signed distances (k,) (m, at most the cutoff) of the k geom pairs ``geoms`` at q (nq,): one
        ``mj_kinematics`` on the constraint's own data of the scene's model, one ``mj_geomDistance`` per pair."""
        model, data, cutoff = self.scene.model, self._check_data, self.scene.cutoff
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        return np.array([mujoco.mj_geomDistance(model, data, a, b, cutoff, None) for a, b in geoms])

    def minimum_distance(self, robot: RobotModel) -> float:
        """Smallest signed distance over this constraint's pairs, m (inf if none is within the cutoff)."""
        dist = self._pairs(robot)[1]
        return float(dist.min()) if dist.size else float("inf")

    def observe(self, step: np.ndarray) -> None:
        self._last_step = np.array(step, dtype=float)

    def reset(self) -> None:
        self._last_step = None
        self._query = None


@njit(cache=True)
def damper_terms(active: np.ndarray, distance: np.ndarray, jacobian: np.ndarray, selected: np.ndarray,
                 every_pair: bool, a_share: np.ndarray, v_step: np.ndarray, inv_gap: float, d_stop: float,
                 d_i: float, d_s: float, w_cap: float, jerk_eighth: float, max_step: float, weighting: bool,
                 rho: float, alpha: float, beta: float, d_min: float, step: np.ndarray, moving: bool,
                 mine_distance: np.ndarray, mine_jacobian: np.ndarray, row_pairs: np.ndarray, G: np.ndarray,
                 h: np.ndarray, recovery_A: np.ndarray, recovery_r: np.ndarray, gradient: np.ndarray,
                 weight: np.ndarray) -> tuple[int, int, int]:
    """The damper rows, the recovery terms and the obstacle metric (module docstring) of the K pairs within the
    cutoff; returns (m, k, p): the numbers of rows, of recovering pairs and of this constraint's pairs.

    active (K,), distance (K,) m, jacobian (K, nv): the scene query's rows; selected (P,): this constraint's pairs
    among the scene's, every_pair: all of them. a_share (nv,): capacity_share·a_max·dt² per joint, v_step (nv,):
    v_max·dt; inv_gap 1/(d_i − d_stop) 1/m, d_stop, d_i, d_s m, w_cap, jerk_eighth = 1/(8 j dt³) and max_step
    (m per tick) of ``ObstacleConstraint._set_dt``. weighting: fill the metric, from
    ``penalties.obstacle_gradient`` (ρ, α, β, d_min) and ``motion_weights_from_gradient`` with ``step`` (nv,)
    as the motion if ``moving``.
    Written: rows G Δq ≤ h into G (m, nv), h (m,), the pair of each into row_pairs (m,); recovery rows
    √W_r ∂d/∂q and residuals −√W_r (d_s − d)·rate into recovery_A (k, nv), recovery_r (k,); unless every_pair,
    the selected pairs' distances and Jacobians into mine_distance (p,) and mine_jacobian (p, nv); ∇F into
    gradient (nv,), o into weight (nv,). NaN as the former NumPy code: a NaN distance or Jacobian gives no row
    and no recovery term. Compiled (numba); ``.py_func`` is the same code in Python."""
    nv = jacobian.shape[1]
    rows = recovering = mine = 0
    for r in range(active.shape[0]):
        if not selected[active[r]]:
            continue
        d = distance[r]
        # what the acceleration box can change ḋ by, and the fastest approach the velocity limits allow
        a = 0.0
        fastest = 0.0
        for j in range(nv):
            x = abs(jacobian[r, j])
            a += x * a_share[j]
            fastest += x * v_step[j]
        # w = min(max(a, A_FLOOR), w_cap), NaN kept (the comparisons spell np.maximum and np.minimum)
        w = a if a >= A_FLOOR or a != a else A_FLOOR
        w = w if w <= w_cap or w != w else w_cap
        # damper ξ·dt·(d − d_stop)/(d_i − d_stop) = (d − d_stop)·√(w/(d_i − d_stop)): following it asks
        # ξ²/(d_i − d_stop) ≤ a on entry; no approach below d_stop (module docstring).
        rate = math.sqrt(w * inv_gap)
        g = d - d_stop
        gap = g if g >= 0.0 or g != g else 0.0
        damper = rate * gap
        # Brakeable approach step (``wbc.braking``) at a_b = ξ²/(2 (d_i − d_stop)) = w/2 in m per tick² (≤ a/2, so
        # the brake speed meets ξ at d_i): b = ½ + a_b/(4 j dt³) = ½ + w/(8 j dt³), 0 for gap ≤ 0.
        brake = brakeable_step_of(gap, w * jerk_eighth + 0.5, w)
        # h = min(brake, damper): inside d_i the damper acts; outside d_i this is the brake, the damper there
        # being larger (at d_i the brake step is below ξ·dt, and beyond it the brake step, concave in d, grows
        # slower than the linear damper).
        bound = brake if brake <= damper or brake != brake else damper
        # A pair needs a row where the damper acts or where braking could bind a fast approach (outside d_i,
        # kept only below the max approach step), and only if the velocity limits allow an approach that fast.
        if bound < fastest and (d < d_i or bound < max_step):
            row_pairs[rows] = active[r]
            h[rows] = bound
            for j in range(nv):
                G[rows, j] = -jacobian[r, j]
            rows += 1
        if d < d_s:  # recovery at the damper's rate √(w/(d_i − d_stop)), as in the rows
            for j in range(nv):
                recovery_A[recovering, j] = ROOT_RECOVERY_WEIGHT * jacobian[r, j]
            recovery_r[recovering] = -ROOT_RECOVERY_WEIGHT * (d_s - d) * rate
            recovering += 1
        if not every_pair:
            mine_distance[mine] = d
            for j in range(nv):
                mine_jacobian[mine, j] = jacobian[r, j]
        mine += 1
    if weighting and mine:
        if every_pair:
            obstacle_gradient(distance, jacobian, rho, alpha, beta, d_min, gradient)
        else:
            obstacle_gradient(mine_distance[:mine], mine_jacobian[:mine], rho, alpha, beta, d_min, gradient)
        motion_weights_from_gradient(gradient, step, moving, weight)
    return rows, recovering, mine


@njit(cache=True)
def stop_box_unclear(active: np.ndarray, distance: np.ndarray, jacobian: np.ndarray, selected: np.ndarray,
                     lever_rows: np.ndarray, lever_of_pair: np.ndarray, low: np.ndarray, high: np.ndarray,
                     cutoff: float, floor: float, tolerance: float, curvature: float, motion: np.ndarray,
                     allowance: np.ndarray, out: np.ndarray) -> np.ndarray:
    """The pairs the box [``low``, ``high``] (nv,) of joint displacements does not clear (module docstring, stage
    1), as a mask ``out`` (P,), returned.

    ``active`` (K,), ``distance`` (K,) (m) and ``jacobian`` (K, nv): the query's pairs within ``cutoff`` (m);
    ``selected`` (P,): the pairs checked (the others are never unclear); ``lever_rows`` (U, nv) (m per unit of
    each joint) and ``lever_of_pair`` (P,): each pair's levers (``pair_levers``); ``floor``: d_s plus the
    sampling margin (m), lowered to a pair's own distance if it is closer, less ``tolerance`` (m);
    ``curvature``: the length (m) of the allowance ½·curvature·E², E = Σ_i max(|low_i|, |high_i|) over the
    joints that move the pair (lever > 0: the others leave its distance as it is, to every order). ``motion``,
    ``allowance`` (U,): scratch, each lever row's largest relative motion over the box and its allowance (m).
    A NaN box clears nothing (every test is written as "not cleared unless the bound holds")."""
    nv = low.size
    for u in range(lever_rows.shape[0]):
        m = e = 0.0
        for i in range(nv):
            if lever_rows[u, i] > 0.0:
                x = max(abs(low[i]), abs(high[i]))
                m += lever_rows[u, i] * x
                e += x
        motion[u], allowance[u] = m, 0.5 * curvature * e * e
    beyond = floor - tolerance  # the floor of a pair at or beyond the cutoff, where d ≥ cutoff
    for p in range(selected.size):
        out[p] = selected[p] and not cutoff - motion[lever_of_pair[p]] >= beyond
    for r in range(active.size):
        p = active[r]
        if not selected[p]:
            continue
        d = distance[r]
        keep = min(d, floor) - tolerance
        worst = d
        for i in range(nv):
            worst += min(jacobian[r, i] * low[i], jacobian[r, i] * high[i])
        u = lever_of_pair[p]
        out[p] = not (worst - allowance[u] >= keep or d - motion[u] >= keep)
    return out


def pair_levers(scene: Scene) -> np.ndarray:
    """Levers (P, nv) (m per unit of joint, 1 for a slide) of the scene's pairs: over any configuration, a unit
    motion of joint i moves no point of pair p's geom a relative to its geom b by more than levers[p, i].

    For a geom g on a body below a hinge, a point of g lies within |anchor offset| + Σ|body offsets| along the
    chain + |geom offset| + its bounding radius (``geom_rbound``) of the joint's anchor (the triangle inequality
    over the kinematic chain, every offset fixed in its parent's frame; an anchor off its body's origin moves
    that body's origin by up to twice its offset); a slide moves it by 1 per metre. A joint moving both geoms
    of a pair moves them together, which leaves their distance as it is: lever 0. Needs hinge and slide
    joints only (one DoF each, in the robot's v order); ``ConfigError`` otherwise."""
    m = scene.model
    nv = scene.robot.nv
    hinge, slide = mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE
    if m.nv != nv or any(int(t) not in (hinge, slide) for t in m.jnt_type):
        raise ConfigError("ObstacleConstraint: the stop check's levers need hinge and slide joints only, one per "
                          "DoF of the robot")
    # each body's bound of its origin's offset from its parent's, and its joints
    offset = np.linalg.norm(m.body_pos, axis=1)
    joints: list[list[int]] = [[] for _ in range(m.nbody)]
    for j in range(m.njnt):
        body = int(m.jnt_bodyid[j])
        joints[body].append(j)
        offset[body] += 2.0 * float(np.linalg.norm(m.jnt_pos[j]))

    def geom_levers(g: int) -> np.ndarray:
        out = np.zeros(nv)
        reach = float(np.linalg.norm(m.geom_pos[g])) + float(m.geom_rbound[g])  # from its body's origin
        body = int(m.geom_bodyid[g])
        while body != 0:
            for j in joints[body]:
                dof = int(m.jnt_dofadr[j])
                out[dof] = 1.0 if int(m.jnt_type[j]) == slide else reach + float(np.linalg.norm(m.jnt_pos[j]))
            reach += offset[body]
            body = int(m.body_parentid[body])
        return out

    levers = np.zeros((len(scene.pairs), nv))
    for p, (a, b) in enumerate(scene.pairs):
        la, lb = geom_levers(m.geom(a).id), geom_levers(m.geom(b).id)
        levers[p] = np.where((la > 0) & (lb > 0), 0.0, la + lb)
    return levers
